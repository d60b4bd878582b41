"""The desired path q(σ) with rigorous per-cell kinematic bounds, and the joint-limit checks.

Why a piecewise-quadratic interpolant and not a cubic spline: the verifier proves things about
the interpolated motion, and refuses maneuvers that need more than the joint limits. A C² cubic
spline through samples of a motion whose acceleration jumps (a trapezoid at the limits, what
every time-optimal planner sends) rings at the jumps: 1.2-1.7 × the true acceleration, so cycles
the robot did execute were refused as ones its joints cannot follow. ``JointPath`` is C¹ and
piecewise quadratic with one free knot per sample interval: given the velocities at the samples,
the knot is placed so that the larger of the interval's two accelerations is (within
``KNOT_SLACK``) as small as it can be. For samples of any motion with |q''| <= A on the interval
that smallest value is <= A (the set of (Δq', Δq) that accelerations within ±A reach is swept by
the one-switch profiles), so a recorded motion within the limits stays within them. The velocities are the recorded ones where the log has them, else estimates.
q'' is piecewise constant and q' piecewise linear, so their per-cell bounds are exact.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

import numpy as np
from numba import njit
from scipy.interpolate import CubicSpline

from nmrf.errors import InputError

from ...models.robot import SerialRobot
from .settings import BETA_MAX, END_ACC_TOL, GRID_S, JOINT_TOL, MAX_PATH_S

#: speed buckets of the brake tables (``PathKinematics._brake_table``), fastest first
BRAKE_SPEEDS = (1.0, 0.85, 0.7, 0.55, 0.4, 0.25, 0.1)

if TYPE_CHECKING:
    from .maneuver import Maneuver


def _balanced_knot(abar: np.ndarray, r: np.ndarray) -> np.ndarray:
    """ξ in (0, 1) with a1 + a2 = 0 for a1 = abar + r/ξ, a2 = abar - r/(1-ξ): there the larger of
    |a1|, |a2| is smallest (both fall with ξ, and a1 > a2 whenever r != 0). The balance
    2·abar·ξ(1-ξ) + r(1-2ξ) = 0 is a quadratic with one root in (0, 1) (its sign changes there);
    solved in the cancellation-free form."""
    S = np.hypot(abar, r)
    qq = (abar - r) + np.where(abar - r >= 0, S, -S)
    with np.errstate(divide="ignore", invalid="ignore"):
        x1 = qq / (2.0 * abar)
        x2 = -r / qq
    xi = np.where((x2 >= 0.0) & (x2 <= 1.0), x2, x1)
    xi = np.where(np.isfinite(xi) & (r != 0), xi, 0.5)
    return np.clip(xi, 1e-9, 1.0 - 1e-9)


def _peak_acc(q0, q1, d0, d1, h):
    """max(|a1|, |a2|) of the balanced interpolant on intervals of length h (elementwise)."""
    abar = (d1 - d0) / h
    r = (2.0 * (q1 - q0) / h - d0 - d1) / h
    xi = _balanced_knot(abar, r)
    return np.maximum(np.abs(abar + r / xi), np.abs(abar - r / (1.0 - xi)))


#: the knot may raise an interval's larger |q''| to this × max(its smallest possible, the joint
#: limit) to come nearer the interval's middle (see ``_knot``); far below JOINT_TOL's 2 %
KNOT_SLACK = 1.005


def _knot(abar: np.ndarray, r: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """The knot ξ of each interval: the one nearest ξ = 1/2 (the smallest jump of q'',
    |a1 - a2| = |r| / (ξ(1-ξ))) among those whose larger |q''| is at most L = KNOT_SLACK ×
    max(the balanced knot's, the joint limit). Why not the balanced knot itself: where the data
    are a constant acceleration but for rounding (r ≈ 0), it sits at an end and flips q'' to
    -a1 on a sliver, which no motion does and which would forbid braking there. For r > 0,
    a1 <= L iff ξ >= r/(L - abar) and a2 >= -L iff ξ <= 1 - r/(L + abar) (the other two bounds
    hold since abar is a mean of a1 and a2); r < 0 is the mirror image."""
    xs = _balanced_knot(abar, r)
    best = np.maximum(np.abs(abar + r / xs), np.abs(abar - r / (1.0 - xs)))
    L = KNOT_SLACK * np.maximum(best, limit) * (1 + 1e-12) + 1e-300
    rho = np.abs(r)
    al = np.where(r >= 0, abar, -abar)
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = rho / (L - al)
        hi = 1.0 - rho / (L + al)
    xi = np.clip(0.5, lo, hi)
    ok = np.isfinite(xi) & (lo <= hi) & (r != 0)
    return np.where(ok, np.clip(xi, 1e-9, 1.0 - 1e-9), np.where(r != 0, xs, 0.5))


# ---- compiled kernels of the control cycle (numba): loops over a few grid cells and joints, where
# numpy's per-call overhead (~1 µs per operation on arrays of 7-100 elements) cost most of a cycle
# and a long brake's iterations cost milliseconds. Each evaluates the same IEEE operations in the same
# order as the array expressions they replaced (kept as references in tests/test_path_kernels.py), so
# they give the same numbers; numba compiles without fast-math, so nothing is reassociated or fused.
# Reductions propagate NaN (a NaN need or bound is never read as a small one).


@njit(cache=True)
def _py_max(x: float, y: float) -> float:
    """Python's ``max(x, y)`` (y only if y > x: NaN as x stays NaN)."""
    return y if y > x else x


@njit(cache=True)
def _py_min(x: float, y: float) -> float:
    """Python's ``min(x, y)``."""
    return y if y < x else x


@njit(cache=True)
def _nan_max(x: float, y: float) -> float:
    """np.maximum of two floats (NaN if either is)."""
    if x != x or y != y:
        return math.nan
    return x if x >= y else y


@njit(cache=True)
def _nan_min(x: float, y: float) -> float:
    """np.minimum of two floats (NaN if either is)."""
    if x != x or y != y:
        return math.nan
    return x if x <= y else y


@njit(cache=True)
def _k_range_max(arr, i, j):
    """``arr[i:j].max()``, NaN if any element is; like the slice's, an empty range is an error."""
    j = min(j, arr.size)
    if i < 0 or j <= i:
        raise ValueError("range_max: an empty range of cells")
    m = arr[i]
    for c in range(i + 1, j):
        m = _nan_max(m, arr[c])
    return m


@njit(cache=True)
def _k_cell(sig, inv_h, top):
    """``PathKinematics.cell``: index of the grid cell holding σ, clipped to 0 .. top. Clipped before
    the cast: numba's int() of a float at or above 2^63 (σ ~ 1e16 s) is undefined, not an error
    (it came out negative and read the tables from their end); below 0 and NaN give 0, as before."""
    y = sig * inv_h
    if not y >= 0.0:
        return 0
    return int(y) if y < top else top


@njit(cache=True)
def _k_accel_range(ddq, moving_rows, moving, d1, c34lo, c34hi, neg_a, a, i, j, sdot, beta_max):
    """``accel_range`` over grid points i .. j-1 at speed sdot."""
    if moving_rows[j] == moving_rows[i]:          # no joint moves on these grid points
        return -beta_max, beta_max
    lo = -math.inf
    hi = math.inf
    for r in range(i, j):
        for q in range(a.size):
            if not moving[r, q]:
                continue
            d2 = ddq[r, q] * sdot * sdot
            c1 = (neg_a[q] - d2) / d1[r, q]
            c2 = (a[q] - d2) / d1[r, q]
            lo = _nan_max(lo, _nan_max(_nan_min(c1, c2), c34lo[r, q]))
            hi = _nan_min(hi, _nan_min(_nan_max(c1, c2), c34hi[r, q]))
    return _py_max(lo, -beta_max), _py_min(hi, beta_max)


@njit(cache=True)
def _k_brake_lookup(tables, speeds, i, sig, sdot, T):
    """``brake_plan``'s table: β of the slowest speed bucket (``speeds``, fastest first) at or above
    sdot whose brake from cell i is proven and ends on the path, else 0."""
    for b in range(speeds.size - 1, -1, -1):          # slowest bucket first
        if sdot <= speeds[b]:
            beta = tables[b, i]
            if beta > 0.0 and sig + sdot * sdot / (2.0 * beta) <= T:
                return beta
    return 0.0


@njit(cache=True)
def _k_brake(sg, q1_lo, q1_hi, q2_lo, q2_hi, neg, neg_div, pos, pos_div, a, qd_max, T, inv_h,
             sig, sdot, beta, joint_tol, beta_max, finite, lb):
    """``brake_plan``'s iteration from the first guess β (see there): (β, proven).

    Two exact shortcuts where the tables are ``finite``. (1) Once the running minimum of an
    iteration's bounds is below ``cut`` = 1e-3 (1 - 1e-9), that iteration's β is too (a minimum
    only falls), so it cannot be accepted (β >= 1e-3 there) and the next β is below 1e-3: the answer
    is (1e-3, False) whatever the remaining cells hold. Where the recorded motion needs the limits
    all along, β falls so far that the brake reaches the path's end: thousands of cells per
    iteration without it. (2) A cell is skipped where σ'² <= 1 at both its ends and ``lb`` (the
    cell's bound at speed 1, ``PathKinematics._brake_cells``) is not below the running minimum:
    with e <= 1, q''_hi e <= max(q''_hi, 0) and q''_lo e >= min(q''_lo, 0) in floating point too
    (rounding is monotone), so each of the cell's bounds is >= lb and none can lower the minimum."""
    top = sg.size - 2
    nj = a.size
    s2 = sdot * sdot
    cut = 1e-3 * (1 - 1e-9)
    for _ in range(6):
        if beta <= 1e-3:
            return 1e-3, False
        end = _py_min(sig + s2 / (2 * beta), T)
        i0 = _k_cell(sig, inv_h, top)
        i1 = _k_cell(end, inv_h, top)
        if i1 < i0:
            raise ValueError("brake_plan: the brake ends before it starts")
        b_new = math.inf
        for c in range(i0, i1 + 1):
            e1 = _nan_max(s2 - 2 * beta * (_nan_max(sg[c], sig) - sig), 0.0)
            e2 = _nan_max(s2 - 2 * beta * (_nan_min(sg[c + 1], end) - sig), 0.0)
            if finite and e1 <= 1.0 and e2 <= 1.0 and lb[c] >= b_new:
                continue
            for q in range(nj):
                if neg[c, q]:
                    up = _nan_max(q2_hi[c, q] * e1, q2_hi[c, q] * e2)
                    b_new = _nan_min(b_new, (a[q] - up) / neg_div[c, q])
                if pos[c, q]:
                    dn = _nan_min(q2_lo[c, q] * e1, q2_lo[c, q] * e2)
                    b_new = _nan_min(b_new, (a[q] + dn) / pos_div[c, q])
            if finite and b_new < cut:
                return 1e-3, False
        if b_new != b_new:        # NaN: the reference's next cell index fails the same way
            raise ValueError("brake_plan: the brake bound is NaN")
        b_new = _py_max(b_new, 0.0)
        if b_new >= beta * (1 - 1e-9):
            # the upper bounds on β hold; check the whole need too (where the recorded motion
            # itself needs more than the limits, braking cannot fix it: not proven)
            need_a = -math.inf
            need_v = -math.inf
            for c in range(i0, i1 + 1):
                e1 = _nan_max(s2 - 2 * beta * (_nan_max(sg[c], sig) - sig), 0.0)
                e2 = _nan_max(s2 - 2 * beta * (_nan_min(sg[c + 1], end) - sig), 0.0)
                root = math.sqrt(_nan_max(e1, e2))
                for q in range(nj):
                    d1lo, d1hi = q1_lo[c, q], q1_hi[c, q]
                    up = _nan_max(q2_hi[c, q] * e1, q2_hi[c, q] * e2)
                    dn = _nan_min(q2_lo[c, q] * e1, q2_lo[c, q] * e2)
                    lo = _nan_min(-beta * d1lo, -beta * d1hi) + dn
                    hi = _nan_max(-beta * d1lo, -beta * d1hi) + up
                    need_a = _nan_max(need_a, _nan_max(abs(lo), abs(hi)) / a[q])
                    need_v = _nan_max(need_v, _nan_max(abs(d1lo), abs(d1hi)) * root / qd_max[q])
            need = _nan_max(need_a, need_v)
            return beta, (need <= joint_tol and beta <= beta_max and sig + s2 / (2 * beta) <= T)
        beta = b_new
    return _py_min(_py_max(beta, 1e-3), beta_max), False


@njit(cache=True)
def _k_ramp_need(need_acc1, need_acc2, need_vel, i0, i1, acc, s2):
    """``_joint_ratio``'s coarse bound of a ramp over cells i0 .. i1-1: max(|σ''| max need_acc1 +
    σ'² max need_acc2, σ' max need_vel)."""
    return _py_max(acc * _k_range_max(need_acc1, i0, i1) + s2 * _k_range_max(need_acc2, i0, i1),
                   math.sqrt(s2) * _k_range_max(need_vel, i0, i1))


@njit(cache=True)
def _k_phase_need(sg, q1_lo, q1_hi, q2_lo, q2_hi, qdd_max, qd_max, inv_h, a, b, s2a, k, x):
    """``_joint_ratio``'s interval bound on one phase over σ in [a, b] (b <= T), σ'² = s2a + k (σ - a),
    σ'' = x: the largest need over its cells and joints."""
    top = sg.size - 2
    i0 = _k_cell(a, inv_h, top)
    i1 = _k_cell(b, inv_h, top)
    if i1 < i0:
        raise ValueError("joint_ratio: a phase ends before it starts")
    worst = -math.inf
    for c in range(i0, i1 + 1):
        lo_s = _nan_max(sg[c], a)
        hi_s = _nan_min(sg[c + 1], b)
        e1 = _nan_max(s2a + k * (lo_s - a), 0.0)
        e2 = _nan_max(s2a + k * (hi_s - a), 0.0)
        s2lo = _nan_min(e1, e2)
        s2hi = _nan_max(e1, e2)
        root = math.sqrt(s2hi)
        for q in range(qdd_max.size):
            d1lo, d1hi = q1_lo[c, q], q1_hi[c, q]
            d2lo, d2hi = q2_lo[c, q], q2_hi[c, q]
            lo = _nan_min(d1lo * x, d1hi * x) + _nan_min(d2lo * s2lo, d2lo * s2hi)
            hi = _nan_max(d1lo * x, d1hi * x) + _nan_max(d2hi * s2lo, d2hi * s2hi)
            worst = _nan_max(worst, _nan_max(abs(lo), abs(hi)) / qdd_max[q])
            worst = _nan_max(worst, _nan_max(abs(d1lo), abs(d1hi)) * root / qd_max[q])
    return worst


@njit(cache=True)
def _k_joint_at(xs, c0, d, a1, tau, qk, vk, a2, x, out):
    """``JointPath.at`` at one x strictly inside (x_0, x_K): q and q' into out[0], out[1]."""
    i = np.searchsorted(xs, x, side="right") - 1
    i = min(max(i, 0), xs.size - 2)
    s = x - xs[i]
    n = c0.shape[1]
    q = out[0]
    dq = out[1]
    for j in range(n):
        if s < tau[i, j]:
            q[j] = c0[i, j] + d[i, j] * s + 0.5 * a1[i, j] * s * s
            dq[j] = d[i, j] + a1[i, j] * s
        else:
            u = s - tau[i, j]
            q[j] = qk[i, j] + vk[i, j] * u + 0.5 * a2[i, j] * u * u
            dq[j] = vk[i, j] + a2[i, j] * u


class JointPath:
    """C¹ piecewise-quadratic interpolant of samples (t_i, q_i) with velocities d_i at them: on
    every sample interval one interior knot per joint, q'' = a1 before it and a2 after it.
    Callable like scipy's splines: ``path(x, nu)`` for nu = 0, 1, 2; x outside [t_0, t_K] is held
    at the ends (at rest: the end velocities are 0). ``x`` holds the sample times."""

    def __init__(self, t: np.ndarray, q: np.ndarray, d: np.ndarray, qdd_max: np.ndarray):
        t = np.asarray(t, dtype=float)
        q = np.asarray(q, dtype=float).reshape(t.size, -1)
        d = np.asarray(d, dtype=float).reshape(q.shape)
        self.x, self.c0, self.d = t, q, d
        h = np.diff(t)[:, None]                                   # (K-1, 1)
        delta = np.diff(q, axis=0) / h
        abar = (d[1:] - d[:-1]) / h
        r = (2.0 * delta - d[:-1] - d[1:]) / h
        xi = _knot(abar, r, np.asarray(qdd_max, dtype=float))
        self.a1 = abar + r / xi                                   # (K-1, n)
        self.a2 = abar - r / (1.0 - xi)
        self.tau = xi * h                                         # knot offset from t_i [s]
        self.v_knot = d[:-1] + self.a1 * self.tau                 # q' at the knot
        self.q_knot = q[:-1] + d[:-1] * self.tau + 0.5 * self.a1 * self.tau ** 2

    def __call__(self, x, nu: int = 0) -> np.ndarray:
        xa = np.asarray(x, dtype=float)
        flat = np.clip(xa.reshape(-1), self.x[0], self.x[-1])
        i = np.clip(np.searchsorted(self.x, flat, side="right") - 1, 0, self.x.size - 2)
        s = (flat - self.x[i])[:, None]
        tau = self.tau[i]
        first = s < tau
        u = s - tau
        if nu == 0:
            out = np.where(first, self.c0[i] + self.d[i] * s + 0.5 * self.a1[i] * s * s,
                           self.q_knot[i] + self.v_knot[i] * u + 0.5 * self.a2[i] * u * u)
        elif nu == 1:
            out = np.where(first, self.d[i] + self.a1[i] * s, self.v_knot[i] + self.a2[i] * u)
        elif nu == 2:
            out = np.where(first, self.a1[i], self.a2[i])
        else:
            raise ValueError("JointPath: derivatives 0, 1 and 2 only")
        if nu:
            outside = (xa.reshape(-1) < self.x[0]) | (xa.reshape(-1) > self.x[-1])
            out = np.where(outside[:, None], 0.0, out)
        return out.reshape(xa.shape + (self.c0.shape[1],))

    def at(self, x: float) -> tuple[np.ndarray, np.ndarray]:
        """(q, q') at one x, held at the ends (at rest outside [x_0, x_K]): the fast path of a
        control cycle, the same formulas as ``__call__``."""
        xs = self.x
        if not x > xs[0]:
            return self.c0[0].copy(), np.zeros(self.c0.shape[1]) if x < xs[0] else self.d[0].copy()
        if not x < xs[-1]:
            return self.c0[-1].copy(), np.zeros(self.c0.shape[1]) if x > xs[-1] else self.d[-1].copy()
        i = min(max(int(np.searchsorted(xs, x, side="right")) - 1, 0), xs.size - 2)
        s = x - xs[i]
        tau = self.tau[i]
        u = s - tau
        first = s < tau
        q = np.where(first, self.c0[i] + self.d[i] * s + 0.5 * self.a1[i] * s * s,
                     self.q_knot[i] + self.v_knot[i] * u + 0.5 * self.a2[i] * u * u)
        dq = np.where(first, self.d[i] + self.a1[i] * s, self.v_knot[i] + self.a2[i] * u)
        return q, dq

    def at_lists(self, x: float) -> tuple[list[float], list[float]]:
        """``at`` in plain Python floats: the same expressions in a compiled loop over the joints, so
        the same numbers (tests/test_maneuver.py), without numpy's per-call cost on arrays of a few
        joints (the setpoint of every control cycle)."""
        xs = self.x
        if not (x > xs[0] and x < xs[-1]):
            q_end, dq_end = self.at(x)
            return q_end.tolist(), dq_end.tolist()
        out = np.empty((2, self.c0.shape[1]))     # allocated here: cheaper than an array made in the kernel
        _k_joint_at(xs, self.c0, self.d, self.a1, self.tau, self.q_knot, self.v_knot, self.a2, float(x), out)
        q, dq = out.tolist()
        return q, dq

    def cell_bounds(self, h: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q'_lo, q'_hi, q''_lo, q''_hi), each (n-1, joints): exact bounds of q' and q'' over every
        cell [j h, (j+1) h] of a grid of n points from x_0 = 0. q'' is constant on each quadratic
        piece, so its range on a cell is the values of the pieces overlapping it; q' is linear on
        each piece, so its range is spanned by its values at the cell's ends and at the breaks
        inside. Every piece and break is given to each cell it may touch (rounding included)."""
        x0 = self.x[:-1, None] + np.zeros_like(self.tau)          # piece starts, per joint
        xk = x0 + self.tau                                        # interior knots
        x1 = self.x[1:, None] + np.zeros_like(self.tau)
        m = n - 1

        def cell(v, side):
            return np.clip(np.floor(v / h + side * 1e-7).astype(int), 0, m - 1)

        g = np.linspace(0.0, h * m, n)
        v_grid = self(g, 1)
        q1_lo = np.minimum(v_grid[:-1], v_grid[1:])
        q1_hi = np.maximum(v_grid[:-1], v_grid[1:])
        q2_lo = np.full((m, self.c0.shape[1]), np.inf)
        q2_hi = np.full((m, self.c0.shape[1]), -np.inf)
        cols = np.broadcast_to(np.arange(self.c0.shape[1]), x0.shape)
        for a, b, acc in ((x0, xk, self.a1), (xk, x1, self.a2)):
            ca, cb = cell(a, -1), cell(b, 1)
            for k in range(int((cb - ca).max()) + 1):
                c = np.minimum(ca + k, cb)
                np.minimum.at(q2_lo, (c, cols), acc)
                np.maximum.at(q2_hi, (c, cols), acc)
        for xb, vb in ((x0, self.d[:-1]), (xk, self.v_knot), (x1, self.d[1:])):
            for side in (-1, 1):
                c = cell(xb, side)
                np.minimum.at(q1_lo, (c, cols), vb)
                np.maximum.at(q1_hi, (c, cols), vb)
        return q1_lo, q1_hi, q2_lo, q2_hi

    def end_accelerations(self) -> tuple[np.ndarray, np.ndarray]:
        """Largest |q''| per joint on the first and on the last sample interval."""
        first = np.maximum(np.abs(self.a1[0]), np.abs(self.a2[0]))
        last = np.maximum(np.abs(self.a1[-1]), np.abs(self.a2[-1]))
        return first, last


def estimate_velocities(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Velocities at the samples when the log has none: those of the clamped cubic spline through
    them (accurate to O(h³) on smooth motion; 0 at both ends, a recording from and to rest)."""
    return CubicSpline(t, q, axis=0, bc_type="clamped")(t, 1)


def sample_velocities(t: np.ndarray, q: np.ndarray, qd: np.ndarray | None,
                      qdd_max: np.ndarray) -> tuple[np.ndarray, str]:
    """The velocities the interpolant takes at the samples, and a phrase saying where they come from.

    The recorded ones where the log has them and they agree with its positions: a sample's
    recorded velocity is kept unless, on one of its two intervals, the recorded velocities need
    more acceleration than both the joint limit (× JOINT_TOL) and the estimated velocities do (no motion within
    the limits joins those samples at those velocities: the velocities are stale, filtered or of
    another signal, not the positions' derivative). Elsewhere the estimates of
    ``estimate_velocities``. Both ends are 0: the path starts and ends at rest."""
    t = np.asarray(t, dtype=float)
    est = estimate_velocities(t, q)
    if qd is None or np.shape(qd) != np.shape(q) or not np.all(np.isfinite(qd)):
        est[0] = est[-1] = 0.0
        return est, "estimated (clamped cubic spline through the positions)"
    d = np.array(qd, dtype=float)
    d[0] = d[-1] = 0.0
    est[0] = est[-1] = 0.0
    h = np.diff(t)[:, None]
    need_rec = _peak_acc(q[:-1], q[1:], d[:-1], d[1:], h)
    need_est = _peak_acc(q[:-1], q[1:], est[:-1], est[1:], h)
    # JOINT_TOL: stamps of epoch seconds in float64 carry ~0.2 µs of rounding, ~0.1 % of q'' at 100 Hz
    bad_iv = need_rec > np.maximum(np.asarray(qdd_max, dtype=float) * JOINT_TOL, need_est)
    bad = np.zeros(d.shape, dtype=bool)
    bad[:-1] |= bad_iv
    bad[1:] |= bad_iv
    d = np.where(bad, est, d)
    n_bad = int(np.any(bad, axis=1).sum())
    return d, ("recorded" if n_bad == 0 else
               f"recorded, except at {n_bad} of {t.size} samples where they disagree with the positions (estimated there)")


def _check_ends(spline: JointPath, sig, arm, source: str) -> None:
    """Refuse a recording that starts or ends in motion: the interpolant stops it there (its end
    velocities are 0) at whatever deceleration that takes, which the arm may not have."""
    a = np.asarray(arm.qdd_max)
    for name, acc, i, at in (("starts", spline.end_accelerations()[0], (0, 1), sig[0]),
                             ("ends", spline.end_accelerations()[1], (-2, -1), sig[-1])):
        bad = acc > a * END_ACC_TOL + 1e-9
        if np.any(bad):
            j = int(np.argmax(acc / a))
            v = abs((spline.c0[i[1], j] - spline.c0[i[0], j]) / (sig[i[1]] - sig[i[0]]))
            raise InputError(f"{source}: the recording {name} in motion (joint {j + 1} at {v:.3g} rad/s "
                             f"at t = {at:.3f} s); stopping there would take {acc[j]:.3g} rad/s² against a "
                             f"limit of {a[j]:.3g}: record from and to standstill")


#: bytes the path tables and the verification rows take per grid point (GRID_S of recorded time),
#: measured with the LWA 4P and its tool, rounded up: the issue's 1400 s recording grew to 1.2 GB;
#: +~330 B since the control cycle's tables (axis lengths, accel_range's and brake_plan's per-cell
#: parts) are kept: 1731 B per point for the sample path's tables, measured with tracemalloc (+8 B
#: since brake_plan's per-cell lower bounds)
BYTES_PER_GRID_POINT = 2432


def _available_bytes() -> float:
    """Memory a new allocation can get [bytes]: Linux's MemAvailable (free plus reclaimable cache)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:                                     # pragma: no cover - not Linux
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):      # pragma: no cover - not POSIX
        return math.inf


def _check_memory(T: float, source: str) -> None:
    """Refuse a recording whose path tables would not fit in the free memory, before allocating."""
    need = (T / GRID_S + 2) * BYTES_PER_GRID_POINT
    free = _available_bytes()
    if need > free:
        raise InputError(f"{source}: the recording lasts {T:g} s; its path tables need about {need / 1e9:.2g} GB, "
                         f"more than the {free / 1e9:.2g} GB free (split the recording)")


class PathKinematics:
    """The recorded path q(σ) with rigorous per-cell bounds precomputed on a fine grid of σ.

    On every grid cell [σ_j, σ_j+1] (h ≈ GRID_S of recorded time) it stores, for every point of
    the robot's capsules (tool included) and every σ in the cell:

    - ``speed_sup[j]``: a bound on |dp/dσ| (the speed at path speed σ' = 1): the exact surface
      speed bound at both ends (``SerialRobot.surface_speed``) plus h/2 · a bound on |d²p/dσ²|;
    - ``acc_sup[j]``: a bound on |d²p/dσ²| = R (s1² + s2) with R the largest lever arm and
      s1, s2 the sums over joints of sup |q'|, sup |q''| on the cell (exact: ``JointPath.cell_bounds``);
    - ``inflate[j]`` = h/2 · speed_sup[j]: every capsule at any σ of the cell lies within this
      distance of the same capsule at one of the cell's ends.

    Nothing is sampled: maxima over a maneuver are maxima over the cells it passes.
    """

    def __init__(self, t: np.ndarray, q: np.ndarray, arm: SerialRobot, source: str = "trajectory",
                 qd: np.ndarray | None = None):
        self.t0 = float(t[0])
        sig = np.asarray(t, dtype=float) - t[0]
        self.T = float(sig[-1])
        if not (math.isfinite(self.T) and 0.0 < self.T <= MAX_PATH_S):
            raise InputError(f"{source}: the recording lasts {self.T:g} s; verify-trajectory takes 0..{MAX_PATH_S:g} s "
                             "(the path tables need about 0.6 kB per 2 ms; split longer recordings)")
        _check_memory(self.T, source)
        q = np.asarray(q, dtype=float)
        #: where the velocities at the samples come from (stated in the report)
        d, self.velocity_source = sample_velocities(sig, q, qd, np.asarray(arm.qdd_max, dtype=float))
        spline = JointPath(sig, q, d, np.asarray(arm.qdd_max, dtype=float))
        self.spline = spline
        _check_ends(spline, sig, arm, source)
        n = int(math.ceil(self.T / GRID_S)) + 1
        self.sg = np.linspace(0.0, self.T, n)
        # a Python float: the control cycle's scalar arithmetic on it costs a third of numpy's (same numbers)
        self.h = float(self.sg[1] - self.sg[0]) if n > 1 else 1.0
        self.inv_h = 1.0 / self.h
        self.n_cells = self.sg.size - 1
        self.q = spline(self.sg)
        self.dq = spline(self.sg, 1)            # dq/dσ
        self.ddq = spline(self.sg, 2)
        self.arm = arm
        chunks = [slice(i, i + 4096) for i in range(0, n, 4096)]             # bounded temporaries
        caps = [arm.capsules(self.q[c]) for c in chunks]
        self.cap1 = np.concatenate([c[0] for c in caps])                     # (n, k, 3)
        self.cap2 = np.concatenate([c[1] for c in caps])
        self.cap_r = caps[0][2]                                              # (k,)
        # ---- rigorous per-cell bounds: exact ranges of q'(σ) and q''(σ) on every cell, signed for
        # the joint-limit check of whole maneuvers (``joint_ratio``)
        h = self.h
        self.q1_lo, self.q1_hi, self.q2_lo, self.q2_hi = spline.cell_bounds(h, n)
        #: the per-cell intervals are finite (``_k_brake``'s shortcut)
        self._finite_q = all(bool(np.isfinite(x).all()) for x in (self.q1_lo, self.q1_hi, self.q2_lo, self.q2_hi))
        q1_sup = np.maximum(np.abs(self.q1_lo), np.abs(self.q1_hi))
        q2_sup = np.maximum(np.abs(self.q2_lo), np.abs(self.q2_hi))
        self.qd_max = np.asarray(arm.qd_max, dtype=float)
        R = arm.lever_arms()
        s1, s2 = q1_sup.sum(axis=1), q2_sup.sum(axis=1)
        self.acc_sup = R.max() * (s1 * s1 + s2)                              # (n-1,) |d²p/dσ²|
        S = np.concatenate([arm.surface_speed(self.q[c], self.dq[c]).max(axis=1) for c in chunks])   # exact at grid points
        self.speed_sup = np.maximum(S[:-1], S[1:]) + 0.5 * h * self.acc_sup  # (n-1,)
        self.inflate = 0.5 * h * self.speed_sup
        self.cum_len = np.concatenate([[0.0], np.cumsum(self.speed_sup * h)])   # bound on any point's path length
        # per grid point, the capsules' axes and their inverse squared lengths (hand distances)
        self.cap_ab = self.cap2 - self.cap1
        L2 = np.einsum("...i,...i->...", self.cap_ab, self.cap_ab)
        self.cap_inv_L2 = np.where(L2 > 1e-18, 1.0 / np.where(L2 > 1e-18, L2, 1.0), 0.0)
        self.cap_L2, self.cap_ok = L2, L2 > 1e-18          # ``verifier._capsule_gaps``
        # one ball per cell containing every capsule at every σ of the cell (the verifier's coarse
        # first look at the hand): centred at the grid point's mean end point, radius the farthest
        # capsule surface from it at either end of the cell, plus the cell's inflation
        centre = 0.5 * (self.cap1 + self.cap2).mean(axis=1)                  # (n, 3)
        far = np.maximum(np.linalg.norm(self.cap1 - centre[:, None], axis=2),
                         np.linalg.norm(self.cap2 - centre[:, None], axis=2)) + self.cap_r   # (n, k)
        rad = far.max(axis=1)
        self.ball_c = np.ascontiguousarray(centre[:-1])
        shift = np.linalg.norm(centre[1:] - centre[:-1], axis=1)
        self.ball_r = np.maximum(rad[:-1], shift + rad[1:]) + self.inflate
        # ---- for the report rows (not for bounds): the tool tip's speed and path length
        tip = np.concatenate([arm.tool_point(self.q[c]) for c in chunks])
        dP = np.gradient(tip, self.h, axis=0)
        self.tool_speed = np.linalg.norm(dP, axis=1)
        seg = np.linalg.norm(np.diff(tip, axis=0), axis=1)
        self.path_len = np.concatenate([[0.0], np.cumsum(seg)])     # m travelled by the tool tip
        self.qdd_max = np.asarray(arm.qdd_max, dtype=float)
        # next grid index at which the arm is at rest in joint space (the path itself stops)
        still = np.max(np.abs(self.dq), axis=1) < 1e-6
        nxt = np.full(self.sg.size, self.sg.size - 1)
        last = self.sg.size - 1
        for i in range(self.sg.size - 1, -1, -1):
            if still[i]:
                last = i
            nxt[i] = last
        self.rest_sig = self.sg[nxt]            # σ there (``rest_sigma``)
        # per cell, the largest need per unit of |σ''|, of σ'² and of σ' over the joints (a coarse,
        # sign-blind bound of ``joint_ratio``'s, used only to accept a ramp quickly)
        q1abs = np.maximum(np.abs(self.q1_lo), np.abs(self.q1_hi))
        q2abs = np.maximum(np.abs(self.q2_lo), np.abs(self.q2_hi))
        self.need_acc1 = (q1abs / self.qdd_max).max(axis=1)
        self.need_acc2 = (q2abs / self.qdd_max).max(axis=1)
        self.need_vel = (q1abs / self.qd_max).max(axis=1)
        #: per speed bucket s (``BRAKE_SPEEDS``): β per cell proven for every start speed <= s
        self._accel_t: tuple | None = None       # ``_accel_tables``
        self.brake_tables = np.array([self._brake_table(v) for v in BRAKE_SPEEDS])     # (buckets, n-1)
        self._brake_speeds = np.array(BRAKE_SPEEDS)
        self._brake_lb = self._brake_cells(1.0)[0]      # ``_k_brake``'s per-cell lower bounds (speed 1)
        self.brake_table = self.brake_tables[0]
        self.warm()

    def warm(self) -> None:
        """Run every compiled kernel of the control cycle over this path's tables once (the path's,
        and the hand-occupancy test of ``occupancy``). Why: numba
        compiles (or loads from its cache) a kernel at its first call, 0.2-0.4 s of CPU in all,
        several seconds without a cache; a controller pays it when it builds its verifier, not in
        its first cycle. Nothing is kept (only the kernels' tables of ``accel_range``)."""
        from .maneuver import Maneuver
        from .occupancy import first_touch
        mid = 0.5 * self.T
        try:
            sig = np.array([mid, mid + 1e-3])
            c = self.cell(mid)
            for p in (self.ball_c[c], self.ball_c[c] + 10.0 * float(self.ball_r[c]) + 1.0):   # near, far
                first_touch(sig, 0.01, float(p[0]), float(p[1]), float(p[2]), 0.1, 1.0, 0.0, 0.0, 0.0, self.inv_h,
                            self.n_cells, self.ball_c, self.ball_r, self.inflate, self.cap1, self.cap_ab, self.cap_L2,
                            self.cap_ok, self.cap_inv_L2, self.cap_r)
            self.accel_range(mid, 0.5, span=0.01)
            self.brake_plan(mid, 0.5)
            self.brake_plan(mid, 1.5)                               # above the tables: the iteration
            self.spline.at_lists(mid)
            for beta, rest, proven in ((1e3, math.inf, True), (1e-3, self.T, False)):     # a brake, a coast
                man = Maneuver(0.0, mid, 0.5, 0.5, 0.01, beta, rest, proven)
                self.joint_ratio(man)
                self.joint_ratio(man, coarse=False)
                man.sig_samples(np.linspace(0.0, man.duration, 3))
        except (ValueError, ArithmeticError):   # fails the same way in a cycle, which then is not verified
            pass

    def _brake_cells(self, s_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Per cell, for a brake passing it at any σ'² = e in [0, s_max²] (``_brake_table``): the
        smallest over joints of the bounds (a - max(q''_hi s², 0)) / -q'_lo and (a + min(q''_lo s², 0))
        / q'_hi on β (inf where no joint bounds it), and whether the cell fits at all."""
        a = self.qdd_max
        lo1, hi1, lo2, hi2 = self.q1_lo, self.q1_hi, self.q2_lo, self.q2_hi
        s2 = s_max * s_max
        up, dn = np.maximum(hi2 * s2, 0.0), np.minimum(lo2 * s2, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            b_up = np.where(lo1 < -1e-12, (a - up) / np.where(lo1 < -1e-12, -lo1, 1.0), np.inf)
            b_dn = np.where(hi1 > 1e-12, (a + dn) / np.where(hi1 > 1e-12, hi1, 1.0), np.inf)
        b = np.minimum(b_up, b_dn).min(axis=1)
        fits = np.all(up <= a, axis=1) & np.all(dn >= -a, axis=1)
        fits &= np.all(np.maximum(np.abs(lo1), np.abs(hi1)) * s_max <= JOINT_TOL * self.qd_max, axis=1)
        return b, fits

    def _brake_table(self, s_max: float = 1.0) -> np.ndarray:
        """β_i [1/s] per cell i: a constant path deceleration proven within the joint limits for a
        brake that starts anywhere in cell i at any path speed σ' <= s_max, or 0 where none is proven.

        Why a table: ``brake_plan`` is asked every cycle and costs most of one. The condition per
        cell j the brake passes, on the same per-cell intervals of q', q'' as ``joint_ratio``, for
        every σ'² = e in [0, s_max²]: -a <= -β q' + q'' e <= a and |q'| s_max <= JOINT_TOL × qd_max
        (the tolerance ``brake_plan`` grants the path's own speed). Both sides are linear in e, so
        e in {0, s_max²} suffice: β <= (a - max(q''_hi s², 0)) / -q'_lo where q'_lo < 0, and
        β <= (a + min(q''_lo s², 0)) / q'_hi where q'_hi > 0. A brake from cell i at a speed <= s_max
        ends within s_max²/(2β) of σ past the cell, so β is proven if it is below that bound on every
        cell up to there. The largest such β of a geometric ladder (<= 4 % below the supremum) is kept.
        """
        b, fits = self._brake_cells(s_max)
        b = np.where(fits, np.maximum(b, 0.0), 0.0)                 # (n-1,), per cell
        s2 = s_max * s_max
        m = b.size
        # sparse table of forward minima: lev[k][i] = min(b[i : i + 2^k]) (inf past the end)
        lev = [np.concatenate([b, [np.inf]])]
        while (1 << len(lev)) <= m + 1:
            w, prev = 1 << (len(lev) - 1), lev[-1]
            nxt = prev.copy()
            nxt[:-w] = np.minimum(prev[:-w], prev[w:])
            nxt[-w:] = np.minimum(prev[-w:], np.inf)
            lev.append(nxt)
        idx = np.arange(m)
        out = np.zeros(m)
        for beta in np.geomspace(BETA_MAX, 0.01, 220):
            size = min(int(math.ceil(s2 / (2.0 * beta) / self.h)) + 2, m)    # cells i .. the brake's end
            k = size.bit_length() - 1
            t = lev[k]
            j = np.minimum(idx + size - (1 << k), m)
            win = np.minimum(t[idx], t[j])
            ok = (out == 0.0) & (win >= beta)
            out[ok] = beta
        return out

    def q_and_dq(self, sig: float) -> tuple[np.ndarray, np.ndarray]:
        """q(σ) and dq/dσ of the path's interpolant at one σ (``JointPath.at``: one piece, no arrays
        of samples)."""
        return self.spline.at(sig)

    def interp1(self, arr: np.ndarray, sig: float) -> float:
        """``interp`` of a 1-D table at one σ, in plain floats."""
        x = sig / self.h
        top = self.sg.size - 1.000001
        x = 0.0 if x < 0.0 else (top if x > top else x)
        i = int(x)
        w = x - i
        return float(arr[i]) * (1.0 - w) + float(arr[i + 1]) * w

    def hand_gap(self, p: np.ndarray, i: int) -> float:
        """Distance [m] from point p to the surface of the nearest capsule at grid point i
        (negative inside): ``_segment_distance`` with the axes precomputed."""
        ap = p - self.cap1[i]
        ab = self.cap_ab[i]
        t = np.einsum("ij,ij->i", ap, ab) * self.cap_inv_L2[i]
        np.clip(t, 0.0, 1.0, out=t)
        diff = ap - t[:, None] * ab
        return float((np.sqrt(np.einsum("ij,ij->i", diff, diff)) - self.cap_r).min())

    def cells(self, sig) -> np.ndarray:
        """Index of the grid cell holding each σ (σ = T falls into the last cell)."""
        i = (np.asarray(sig, dtype=float) * (1.0 / self.h)).astype(int)     # σ >= 0: truncation is floor
        return np.minimum(np.maximum(i, 0), self.sg.size - 2)

    def _idx(self, sig):
        x = np.clip(np.asarray(sig, dtype=float) / self.h, 0.0, self.sg.size - 1.000001)
        i = np.floor(x).astype(int)
        return i, x - i

    def interp(self, arr, sig):
        i, w = self._idx(sig)
        w = w.reshape(w.shape + (1,) * (arr.ndim - 1))
        return arr[i] * (1 - w) + arr[i + 1] * w

    def accel_range(self, sig: float, sdot: float, span: float = 0.0) -> tuple[float, float]:
        """Feasible path accelerations σ'' [1/s] with every joint within its acceleration limit,
        q'' = q'(σ) σ'' + q''(σ) σ'^2, for every path speed in [0, sdot] at every point of the next
        ``span`` [s] of σ (a ramp over one cycle covers at most cycle × max σ')."""
        h, size = self.h, self.n_cells + 1
        i = min(int(sig / h), size - 1)
        if i < 0:              # the kernel would read the tables from their end
            raise ValueError(f"accel_range: σ = {sig!r} lies before the path")
        j = min(size, i + int(math.ceil(span / h)) + 2)
        moving_rows, moving, d1, c34lo, c34hi = self._accel_t or self._accel_tables()
        return _k_accel_range(self.ddq, moving_rows, moving, d1, c34lo, c34hi, self._neg_qdd_max, self.qdd_max,
                              i, j, float(sdot), BETA_MAX)

    def _accel_tables(self) -> tuple:
        """What ``accel_range`` needs that does not depend on the path speed, per grid point and
        joint, built on first use: which joints move (|q'| > 1e-9), the running count of grid points
        with any moving joint, q' (1 where at rest, masked), and the bounds -a/q', a/q' of σ'' at rest.
        The same operations as computing them per call, so the same numbers."""
        t = self._accel_t
        if t is None:
            a = self.qdd_max
            moving = np.abs(self.dq) > 1e-9
            d1 = np.where(moving, self.dq, 1.0)      # rows at rest are masked; no overflow from tiny d1
            c3, c4 = -a / d1, a / d1
            rows = np.concatenate([[0], np.cumsum(np.any(moving, axis=1))])
            self._neg_qdd_max = -a
            t = self._accel_t = (rows, moving, d1, np.minimum(c3, c4), np.maximum(c3, c4))
        return t

    def brake_rate(self, sig: float, sdot: float) -> float:
        return self.brake_plan(sig, sdot)[0]

    def brake_plan(self, sig: float, sdot: float) -> tuple[float, bool]:
        """Constant path deceleration β > 0 [1/s] within the joint acceleration limits along the
        braking distance, for the speeds the braking itself leaves (σ'^2 = sdot^2 - 2βΔσ), on the
        same per-cell intervals of q', q'' as ``joint_ratio`` (so a brake found here passes it).
        Where no deceleration fits (the recorded motion itself needs the limits), 1e-3: the
        maneuver then coasts, and ``joint_ratio`` decides whether that coasting is feasible.
        Returns (β, whether this braking is proven within the limits on those intervals).
        Fast path: the per-cell table (``_brake_table``), proven for every speed <= 1."""
        if sdot <= BRAKE_SPEEDS[0]:
            i = min(max(int(sig / self.h), 0), self.sg.size - 2)
            beta = _k_brake_lookup(self.brake_tables, self._brake_speeds, i, float(sig), float(sdot), self.T)
            if beta > 0.0:
                return beta, True
        lo, _ = self.accel_range(sig, sdot)
        beta = -lo if lo < 0 else 0.0
        neg, neg_div, pos, pos_div = self._brake_masks()
        b, proven = _k_brake(self.sg, self.q1_lo, self.q1_hi, self.q2_lo, self.q2_hi, neg, neg_div, pos, pos_div,
                             self.qdd_max, self.qd_max, self.T, self.inv_h, float(sig), float(sdot), float(beta),
                             JOINT_TOL, BETA_MAX, self._finite_q, self._brake_lb)
        return float(b), bool(proven)

    def _brake_masks(self) -> tuple:
        """``brake_plan``'s per-cell masks q'_lo < -1e-12, q'_hi > 1e-12 and the divisors -q'_lo, q'_hi
        (1 where masked), built on first use: the same arrays it computed per iteration."""
        t = getattr(self, "_brake_m", None)
        if t is None:
            neg, pos = self.q1_lo < -1e-12, self.q1_hi > 1e-12
            t = self._brake_m = (neg, np.where(neg, -self.q1_lo, 1.0), pos, np.where(pos, self.q1_hi, 1.0))
        return t

    def joint_ratio(self, man: Maneuver, coarse: bool = True) -> float:
        """Largest need of the maneuver over every instant and joint, as a multiple of the joint
        limits: max(|q'|σ' / qd_max, |q'σ'' + q''σ'²| / qdd_max) (or a coarser bound of it wherever
        that is proven to fall on the same side of ``JOINT_TOL``: callers only compare it with the
        tolerance, so either way they decide the same, and the value still bounds the need). On each phase (ramp, brake,
        coast) σ'' is constant and σ'² is linear in σ, so on every grid cell the need is bounded
        by interval arithmetic on the cell's q', q'' intervals: a bound, not samples. A maneuver
        running past the recording's end holds still there (the interpolant ends at rest, and
        the recorded end's deceleration is checked by ``_check_ends``). ``coarse=False``: the
        interval bound itself, never a coarser one (tests). Kept on the maneuver for this path: a
        candidate is asked once when it is planned (``_candidate``) and again when it is checked."""
        memo = man.__dict__.get("_joint_ratio")
        if memo is not None and memo[0] is self and memo[1] == coarse:
            return memo[2]
        out = self._joint_ratio(man, coarse)
        man.__dict__["_joint_ratio"] = (self, coarse, out)
        return out

    def _joint_ratio(self, man: Maneuver, coarse: bool) -> float:
        proven = man.brake_proven and not man._coast
        sig0, sig_c, T = man.sig0, man._sig_c, self.T
        if coarse and not man._coast and (proven or man._t_stop <= 0) and sig_c > sig0 and sig0 < T:
            # the ramp alone: |q' σ'' + q'' σ'²| <= |q'| |σ''| + |q''| σ'², per joint, maximised over
            # the cells separately -- larger than the interval bound below, so if it is within the
            # tolerance, so is that; otherwise the interval bound decides
            top = self.n_cells - 1
            i0 = min(int(sig0 / self.h), top)
            i1 = min(int(min(sig_c, T) / self.h), top) + 1
            rough = _k_ramp_need(self.need_acc1, self.need_acc2, self.need_vel, i0, i1, float(abs(man._acc)),
                                 float(max(man.sd0, man.sd1) ** 2))
            if rough <= JOINT_TOL:
                return rough
        parts = [(sig0, sig_c, man.sd0 ** 2, man.sd1 ** 2, man._acc)]
        if man._coast:                       # coast at sd1, then its final stop (``Maneuver``)
            a, b, k = man.stop_phase()
            bound = self._coast_bound(man, a, b, k) if coarse else math.inf
            if bound <= JOINT_TOL:
                return bound
            if coarse and self._coast_floor(man, a) > JOINT_TOL:
                return bound                 # above the tolerance, as the interval bound is
            parts.append((man._sig_c, a, man.sd1 ** 2, man.sd1 ** 2, 0.0))
            parts.append((a, b, man.sd1 ** 2, 0.0, -k))
        elif man._t_stop > 0 and not proven:   # a proven brake needs no second look
            sig_end = man.at(man.duration)[0]             # = state(duration)[0] (tests/test_maneuver.py)
            parts.append((man._sig_c, sig_end, man.sd1 ** 2, 0.0, -man.beta))
        worst = 0.0
        tables = (self.sg, self.q1_lo, self.q1_hi, self.q2_lo, self.q2_hi, self.qdd_max, self.qd_max, self.inv_h)
        for a, b, s2a, s2b, x in parts:
            if a >= self.T:
                continue
            if b > a:
                k = (s2b - s2a) / (b - a)               # σ'² = s2a + k (σ - a) on the phase
                needs = (_k_phase_need(*tables, float(a), float(min(b, self.T)), float(s2a), float(k), float(x)),)
            else:
                # a phase within an ulp of σ (a brake from σ' ~ 1e-7 travels ~1e-16): its σ'' = x still
                # acts, at σ'² anywhere between s2a and s2b; the need is convex in σ'², so its largest
                # value over that interval is at one of its ends (k = 0: σ'² fixed over the cell)
                lo = float(min(b, a))
                needs = tuple(_k_phase_need(*tables, lo, float(min(a, self.T)), float(s2), 0.0, float(x))
                              for s2 in (s2a, s2b))
            for need in needs:
                if need > worst or need != need:        # a NaN need is kept (never read as small)
                    worst = need
        return worst

    def range_max(self, arr: np.ndarray, i: int, j: int) -> float:
        """``float(arr[i:j].max())`` of a per-cell table (j > i), NaN if any element is (a compiled
        loop: the same number, a maximum is exact)."""
        return float(_k_range_max(arr, i, j))

    def cell(self, sig: float) -> int:
        """``cells`` of one σ, in plain ints (the same arithmetic)."""
        i = int(sig * (1.0 / self.h))
        top = self.sg.size - 2
        return 0 if i < 0 else (top if i > top else i)

    def _coast_bound(self, man: Maneuver, a: float, b: float, k: float) -> float:
        """A bound of ``joint_ratio``'s interval bound for a coast (ramp, coast at sd1 from σ_c to a,
        stop at σ'' = -k from a to b), from the per-cell needs per unit of |σ''|, σ'² and σ'
        (``need_acc1``, ``need_acc2``, ``need_vel``) over the same cells: on every cell and joint
        |q' σ'' + q'' σ'²| <= |q'| |σ''| + |q''| σ'², and a sum of maxima over joints bounds the
        maximum of the sums. The factor 1 + 1e-12 covers the different rounding of the two ways."""
        out = 0.0
        s2_ramp = max(man.sd0, man.sd1) ** 2
        s2 = man.sd1 * man.sd1
        for lo, hi, x, e2, e1 in ((man.sig0, man._sig_c, abs(man._acc), s2_ramp, max(man.sd0, man.sd1)),
                                  (man._sig_c, a, 0.0, s2, man.sd1), (a, b, k, s2, man.sd1)):
            if hi <= lo or lo >= self.T:
                continue
            i0, i1 = self.cell(lo), self.cell(min(hi, self.T)) + 1
            need = e1 * self.range_max(self.need_vel, i0, i1)
            acc = e2 * self.range_max(self.need_acc2, i0, i1)
            if x > 0.0:
                acc += x * self.range_max(self.need_acc1, i0, i1)
            if not (need <= math.inf and acc <= math.inf):      # NaN: no bound
                return math.inf
            out = max(out, need, acc)
        return out * (1.0 + 1e-12)

    def _coast_floor(self, man: Maneuver, a: float) -> float:
        """A lower bound of ``joint_ratio``'s interval bound for a coast, from its phase at constant
        speed sd1 (σ_c to a) alone. There σ'' = 0 and σ'² = sd1², so the interval bound on a cell is
        max over joints of max(|q''|) sd1² / qdd_max and max(|q'|) sd1 / qd_max: the per-cell tables
        ``need_acc2``, ``need_vel`` times sd1², sd1, the same three numbers multiplied in another order
        (a few units of rounding apart; 1e-9 covers them). Why: most coasts the controller refuses
        run through a stretch the recorded motion itself cannot take at sd1, and the interval bound
        over their ~1000 cells cost 0.1-0.2 ms per candidate, several times in a cycle."""
        lo, hi = man._sig_c, min(a, self.T)
        if not (a > lo and lo < self.T):
            return 0.0
        i0, i1 = self.cell(lo), self.cell(hi) + 1
        s = man.sd1
        return max(s * self.range_max(self.need_vel, i0, i1), s * s * self.range_max(self.need_acc2, i0, i1)) * (1.0 - 1e-9)

    def rest_sigma(self, sig: float) -> float:
        """σ of the next point where the recorded path itself is at rest."""
        i = min(int(math.ceil(sig / self.h - 1e-9)), self.sg.size - 1)
        return float(self.rest_sig[i])
