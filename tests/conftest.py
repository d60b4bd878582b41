"""Shared test fixtures and paths.

``ROOT``/``SAMPLE`` point into the project; ``SHARED`` is the workplace's ``../shared`` folder,
which a user's clone does not have: tests that read it skip when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets" / "sample"
SHARED = ROOT.parent / "shared"


def pytest_configure(config):
    import matplotlib
    matplotlib.use("Agg")
    # as every nmrf command does (cli.main): small matrices, so BLAS on one thread, here and in the
    # processes the tests start
    from cli.main import _blas_on_one_thread
    _blas_on_one_thread()
    # the suite's own worker processes keep the cores busy: identify fits its kinds one after the other
    if "PYTEST_XDIST_WORKER" in os.environ:
        os.environ.setdefault("NMRF_PROCESSES", "1")


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not beside this clone")
    return SHARED


@pytest.fixture(scope="session")
def identified(tmp_path_factory) -> SimpleNamespace:
    """``nmrf identify --folds 2 --plot DIR --json`` run once on four short synthetic constrained cases.

    Identification through the CLI is the slowest step of the suite (tens of seconds); the identify,
    conform-check and output tests share this one run: ``cases``, ``model``, ``plots``, ``run``.
    """
    from tests.clirun import nmrf
    from tests.test_identify import _write_cases, synthetic_cases
    d = tmp_path_factory.mktemp("identified")
    cases = synthetic_cases("constrained", 4, 0.03, seed=2, params={"d_h": 500.0, "k_h": 25000.0})
    cpath = _write_cases(d / "c.parquet", cases)
    run = nmrf("identify", cpath, "--out", d / "m.json", "--folds", "2", "--plot", d / "plots", "--json")
    return SimpleNamespace(cases=cpath, model=d / "m.json", plots=d / "plots", run=run)


@pytest.fixture(scope="session")
def sample_check(tmp_path_factory):
    """``nmrf verify-trajectory`` of the sample LWA 4P runs in check mode with the paper's limits
    (220 N, 140 N), run once: (CompletedProcess, output directory, summary.json as a dict)."""
    import json

    from tests.clirun import nmrf
    out = tmp_path_factory.mktemp("vc") / "v"
    r = nmrf("verify-trajectory", SAMPLE / "lwa4p_runs.mcap", "--out", out, "--f-tra-lim", "220", "--f-qs-lim", "140")
    return r, out, json.loads((out / "summary.json").read_text())
