"""The hand-occupancy test of one maneuver, compiled: the first sample interval whose capsules the
hand's reach may touch, and the hand's distance to the arm at the maneuver's start.

Why compiled: this test is the largest part of a control cycle. It visits tens to thousands of
grid points of the path, ten capsules each, and in numpy every one of its dozen steps is a call
with microseconds of overhead on arrays of a few hundred numbers, so that the overhead, not the
arithmetic, set the cycle time (issue 19: about 120 of 474 µs per cycle). One loop in a numba
kernel over the path's tables does the same arithmetic in a few microseconds, and it can stop at
the first touch and skip every interval the coarse ball bound clears.

What it computes is exactly what the plain definition computes (``Verifier._touch_reference``,
and ``tests/test_maneuver.py`` checks it number for number): per grid point g the gap
``min_k(|p - seg_k(g)| - r_k)`` with the same operations in the same order as the numpy
expressions of ``_capsule_gaps`` (so the same rounding: a dot product of three as numpy's einsum
sums it, (x + z) + y, tests/test_maneuver.py); per cell the lower bound
``min(gap(g), gap(g + 1)) - inflate[g]``; per sample interval the smallest of those over the cells
it passes; a touch where that is not above the reach (NaN touches). An interval whose ball bound
clears its reach by ``BALL_MARGIN_M`` is not looked at exactly: its exact gap is at least the ball
bound (``PathKinematics.ball_r``), so it cannot touch.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .path import _k_cell

#: an interval is looked at exactly unless its ball bound clears the hand's reach by this [m]:
#: far above the rounding of the bound (~1e-15 m), far below any gap
BALL_MARGIN_M = 1e-9

#: ``first_touch`` status: the ball bound cleared the reach at the maneuver's end (no touch; the
#: distance is ``PathKinematics.hand_gap``'s), the intervals were searched, the samples were unusable
CLEAR, SEARCHED, INVALID = 0, 1, -1


@njit(cache=True, nogil=True)
def _nan_min(a: float, b: float) -> float:
    """``np.minimum`` of two floats: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a < b else b


@njit(cache=True, nogil=True)
def _age(x: float) -> float:
    """``np.maximum(x, 0.0)``: NaN stays NaN (a NaN reach touches everything)."""
    return x if (x >= 0.0 or x != x) else 0.0


@njit(cache=True, nogil=True)
def _gap(px, py, pz, cap1, cap_ab, cap_L2, cap_ok, cap_r, g):
    """Distance [m] from p to the nearest capsule surface at grid point g: ``_capsule_gaps``."""
    out = 0.0
    for k in range(cap_r.size):
        ax, ay, az = px - cap1[g, k, 0], py - cap1[g, k, 1], pz - cap1[g, k, 2]
        bx, by, bz = cap_ab[g, k, 0], cap_ab[g, k, 1], cap_ab[g, k, 2]
        t = 0.0
        if cap_ok[g, k]:                               # else a degenerate axis: t = 0, its end point
            t = (ax * bx + az * bz + ay * by) / cap_L2[g, k]
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        dx, dy, dz = ax - t * bx, ay - t * by, az - t * bz
        d = math.sqrt(dx * dx + dz * dz + dy * dy) - cap_r[k]
        out = d if k == 0 else _nan_min(out, d)
    return out


@njit(cache=True, nogil=True)
def _gap_inv(px, py, pz, cap1, cap_ab, cap_inv_L2, cap_r, g):
    """``_gap`` with the axes' inverse squared lengths (``PathKinematics.hand_gap``'s numbers)."""
    out = 0.0
    for k in range(cap_r.size):
        ax, ay, az = px - cap1[g, k, 0], py - cap1[g, k, 1], pz - cap1[g, k, 2]
        bx, by, bz = cap_ab[g, k, 0], cap_ab[g, k, 1], cap_ab[g, k, 2]
        t = (ax * bx + az * bz + ay * by) * cap_inv_L2[g, k]
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        dx, dy, dz = ax - t * bx, ay - t * by, az - t * bz
        d = math.sqrt(dx * dx + dz * dz + dy * dy) - cap_r[k]
        out = d if k == 0 else _nan_min(out, d)
    return out


@njit(cache=True, nogil=True)
def _search(px, py, pz, cells, lb, reach, inflate, cap1, cap_ab, cap_L2, cap_ok, cap_r):
    """(the first sample interval i whose capsules the reach may touch, or -1; the gap [m] at the
    first sample's grid point). Interval i passes the cells ``cells[i] .. cells[i + 1]``; ``lb``:
    the ball bound of the cells ``cells[0] ..``; ``reach[i]``: the hand's reach over interval i [m]."""
    c0 = cells[0]
    m = cells[cells.size - 1] - c0 + 1
    gaps = np.empty(m + 1)             # exact gaps at the grid points c0 .. c1 + 1, when first needed
    have = np.zeros(m + 1, dtype=np.bool_)
    hit = -1
    for i in range(cells.size - 1):
        a, b = cells[i] - c0, cells[i + 1] - c0        # the interval passes cells a .. b
        r = reach[i]
        lo = lb[a]
        for g in range(a + 1, b + 1):
            lo = _nan_min(lo, lb[g])
        if lo - BALL_MARGIN_M > r:                     # cleared: cannot touch
            continue
        gap = math.inf
        for g in range(a, b + 2):
            if not have[g]:
                gaps[g] = _gap(px, py, pz, cap1, cap_ab, cap_L2, cap_ok, cap_r, c0 + g)
                have[g] = True
        for g in range(a, b + 1):
            cell = _nan_min(gaps[g], gaps[g + 1]) - inflate[c0 + g]
            gap = cell if g == a else _nan_min(gap, cell)
        if not gap > r:                                # NaN: may touch
            hit = i
            break
    d0 = gaps[0] if have[0] else _gap(px, py, pz, cap1, cap_ab, cap_L2, cap_ok, cap_r, c0)
    return hit, d0


@njit(cache=True, nogil=True)
def touch_search(px, py, pz, cells, lb, reach, inflate, cap1, cap_ab, cap_L2, cap_ok, cap_r):
    """``_search`` for given cells, ball bounds and reaches (what tests/test_maneuver.py holds to
    ``Verifier._touch_reference``)."""
    return _search(px, py, pz, cells, lb, reach, inflate, cap1, cap_ab, cap_L2, cap_ok, cap_r)


@njit(cache=True, nogil=True)
def first_touch(sig, dur, px, py, pz, base, v_max, t_abs0, t_m, latency, inv_h, n_cells,
                ball_c, ball_r, inflate, cap1, cap_ab, cap_L2, cap_ok, cap_inv_L2, cap_r):
    """(status, i, d0) for the maneuver sampled at σ = ``sig`` (n >= 2 samples, at the times
    tau_j = j × dur / (n - 1), the last one dur: ``verifier._sample_times``) and the hand at
    p = (px, py, pz) [m], last tracked at t_m [s]: the reach over sample interval i is
    ``base + v_max × max(t_abs0 + tau_{i+1} - t_m + latency, 0)`` [m]. ``i``: the first interval
    whose capsules the reach may touch, -1 if none; ``d0``: the gap [m] from p to the capsules at
    the grid point of the first sample.

    status ``CLEAR``: no cell's ball comes within the reach at the maneuver's end (i = -1; d0 as
    ``PathKinematics.hand_gap``); ``SEARCHED``: i from the intervals (d0 as ``_capsule_gaps``);
    ``INVALID``: a σ sample is negative, not finite or below its predecessor (nothing is claimed)."""
    n = sig.size
    top = n_cells - 1
    cells = np.empty(n, dtype=np.intp)     # grid cell of each sample (σ >= 0: truncation is the floor)
    for j in range(n):
        x = sig[j]
        if not (x >= 0.0 and x < math.inf):
            return INVALID, -1, math.nan
        cells[j] = _k_cell(x, inv_h, top)
        if j and cells[j] < cells[j - 1]:          # σ runs backwards: not a maneuver along the path
            return INVALID, -1, math.nan
    c0 = cells[0]
    m = cells[n - 1] - c0 + 1
    lb = np.empty(m)                       # the ball bound per cell
    low = math.inf
    for g in range(m):
        dx, dy, dz = ball_c[c0 + g, 0] - px, ball_c[c0 + g, 1] - py, ball_c[c0 + g, 2] - pz
        v = math.sqrt(dx * dx + dz * dz + dy * dy) - ball_r[c0 + g]
        lb[g] = v
        low = _nan_min(low, v)
    if low > base + v_max * _age(t_abs0 + dur - t_m + latency):       # the largest reach: the end's
        return CLEAR, -1, _gap_inv(px, py, pz, cap1, cap_ab, cap_inv_L2, cap_r, c0)
    step = dur / (n - 1)
    reach = np.empty(n - 1)
    for i in range(n - 1):
        tau = dur if i == n - 2 else (i + 1) * step
        reach[i] = base + v_max * _age(t_abs0 + tau - t_m + latency)
    hit, d0 = _search(px, py, pz, cells, lb, reach, inflate, cap1, cap_ab, cap_L2, cap_ok, cap_r)
    return SEARCHED, hit, d0
