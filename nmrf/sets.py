"""The two convex sets the collision models need, as validated immutable values.

Axis-aligned boxes (initial states, state disturbances W) and intervals (inputs U,
force disturbances V). The reachability engine reads their centers and radii, cached
here, and evaluates the support function ``rho(d) = d.c + |d|.r`` of a box in its own
vectorised kernels (``nmrf.reach``) rather than one query at a time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nmrf.errors import InputError


def _finite_array(values, what: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    if arr.ndim != 1:
        raise InputError(f"{what}: expected a vector, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what}: values must be finite numbers, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class Box:
    """The box ``{x : lo <= x <= hi}`` (componentwise)."""

    lo: np.ndarray
    hi: np.ndarray
    center: np.ndarray = field(init=False, repr=False, compare=False)
    radius: np.ndarray = field(init=False, repr=False, compare=False)

    def __init__(self, lo, hi, what: str = "box"):
        lo_a = _finite_array(lo, f"{what} lower bound")
        hi_a = _finite_array(hi, f"{what} upper bound")
        if lo_a.shape != hi_a.shape:
            raise InputError(f"{what}: lower bound has {lo_a.size} entries, upper bound {hi_a.size}")
        if np.any(lo_a > hi_a):
            bad = int(np.argmax(lo_a > hi_a))
            raise InputError(f"{what}: lower bound {lo_a[bad]} exceeds upper bound {hi_a[bad]} (entry {bad})")
        center, radius = 0.5 * (lo_a + hi_a), 0.5 * (hi_a - lo_a)
        for arr in (lo_a, hi_a, center, radius):
            arr.setflags(write=False)
        object.__setattr__(self, "lo", lo_a)
        object.__setattr__(self, "hi", hi_a)
        # cached: the reachability hot path asks for them on every query
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "radius", radius)

    @classmethod
    def point(cls, x) -> Box:
        return cls(x, x)

    @classmethod
    def zeros(cls, n: int) -> Box:
        return cls(np.zeros(n), np.zeros(n))

    @property
    def dim(self) -> int:
        return self.lo.size

    def contains(self, x, tol: float = 0.0) -> bool:
        x = np.asarray(x, dtype=float)
        return bool(np.all(x >= self.lo - tol) and np.all(x <= self.hi + tol))

    def vertices(self) -> np.ndarray:
        """All 2^n corners (n small: at most the 4 states of the models)."""
        n = self.dim
        signs = ((np.arange(2**n)[:, None] >> np.arange(n)) & 1).astype(bool)
        return np.where(signs, self.hi, self.lo)


@dataclass(frozen=True)
class Interval:
    """The closed interval ``[lo, hi]`` of the reals."""

    lo: float
    hi: float

    def __init__(self, lo, hi, what: str = "interval"):
        lo_f, hi_f = float(lo), float(hi)
        if not (np.isfinite(lo_f) and np.isfinite(hi_f)):
            raise InputError(f"{what}: bounds must be finite numbers, got [{lo_f}, {hi_f}]")
        if lo_f > hi_f:
            raise InputError(f"{what}: lower bound {lo_f} exceeds upper bound {hi_f}")
        object.__setattr__(self, "lo", lo_f)
        object.__setattr__(self, "hi", hi_f)

    @classmethod
    def point(cls, x) -> Interval:
        return cls(x, x)

    @property
    def center(self) -> float:
        return 0.5 * (self.lo + self.hi)

    @property
    def radius(self) -> float:
        return 0.5 * (self.hi - self.lo)

    def contains(self, x: float, tol: float = 0.0) -> bool:
        return self.lo - tol <= x <= self.hi + tol
