"""Shared test fixtures and paths.

``ROOT``/``SAMPLE`` point into the project; ``SHARED`` is the workplace's ``../shared`` folder,
which a user's clone does not have: tests that read it skip when it is absent.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets" / "sample"
SHARED = ROOT.parent / "shared"


def pytest_configure(config):
    import matplotlib
    matplotlib.use("Agg")


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not beside this clone")
    return SHARED
