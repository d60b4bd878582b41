"""Option parsing and output helpers shared by the commands."""

from __future__ import annotations

import math
import os
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator, overload

from enum import StrEnum

from nmrf.conventions import KINDS
from nmrf.errors import InputError

#: the collision kinds as a choice for typer (``--help`` lists them; click rejects anything else)
Kind = StrEnum("Kind", {k: k for k in KINDS})  # type: ignore[misc]  # members from conventions.KINDS
#: what ``nmrf simulate`` can record: the two collision kinds and the LWA 4P runs
SimulationKind = StrEnum("SimulationKind", {k: k for k in (*KINDS, "trajectory")})  # type: ignore[misc]

if TYPE_CHECKING:   # numpy stays unimported until a command runs: `nmrf --help` starts fast
    from nmrf.sets import Interval


def parse_range(text: str, option: str) -> Interval:
    """``LO:HI`` (or a single value X meaning X:X) → Interval, with a message naming the option."""
    from nmrf.sets import Interval
    parts = text.split(":")
    if len(parts) not in (1, 2) or any(p.strip() == "" for p in parts):
        raise InputError(f"{option}: expected LO:HI, got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{option}: expected two numbers LO:HI, got {text!r}") from None
    if any(not math.isfinite(v) for v in values):
        raise InputError(f"{option}: bounds must be finite numbers, got {text!r}")
    lo, hi = values[0], values[-1]
    if lo > hi:
        raise InputError(f"{option}: LO {lo:g} is greater than HI {hi:g}")
    return Interval(lo, hi)


@overload
def positive_seconds(value: float, option: str) -> float: ...
@overload
def positive_seconds(value: None, option: str) -> None: ...
def positive_seconds(value: float | None, option: str) -> float | None:
    if value is None:
        return None
    if not math.isfinite(value) or value <= 0.0:
        raise InputError(f"{option}: must be a positive number of seconds, got {value:g}")
    return value


def check_writable(path: Path, option: str) -> None:
    parent = path.resolve().parent
    if not parent.is_dir():
        raise InputError(f"{option}: directory {str(parent)!r} does not exist")
    if path.is_dir():
        raise InputError(f"{option}: {str(path)!r} is a directory")
    if not os.access(parent, os.W_OK):
        raise InputError(f"{option}: cannot write to {str(parent)!r}")


@contextmanager
def atomic_outputs(*paths: Path | None) -> Iterator[list[Any]]:
    """Yield temporary paths (None where the path is None); rename them into place only if the
    block succeeds.

    Output that exists is therefore complete: a failure leaves nothing that looks finished.
    """
    tmps = [None if p is None else p.with_name(f".{p.name}.part") for p in paths]
    try:
        yield tmps
    except BaseException:
        for t in tmps:
            if t is not None and t.exists():
                t.unlink()
        raise
    for t, p in zip(tmps, paths):
        if t is not None and p is not None:
            t.replace(p)


def check_output_dir(out: Path, ours: set[str], command: str) -> None:
    """An output directory may be new, empty, or an earlier result of the same command."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} exists and is not a directory")
    if out.is_dir() and any(p.name not in ours for p in out.iterdir()):
        raise InputError(f"--out: {out} holds other files; choose an empty or earlier {command} directory")
    if not out.resolve().parent.is_dir():
        raise InputError(f"--out: directory {out.resolve().parent} does not exist")


@contextmanager
def atomic_directory(out: Path) -> Iterator[Path]:
    """Yield a hidden sibling directory to fill; it replaces ``out`` only if the block succeeds."""
    import shutil
    tmp = out.with_name(f".{out.name}.part")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
