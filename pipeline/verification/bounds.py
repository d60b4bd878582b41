"""Force bounds of the model sections over their horizons and after them (the Lyapunov tail rows)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import scipy.linalg
from numba import njit

from nmrf.conventions import STEP_S
from nmrf.errors import InputError
from nmrf.reach import ExactBoxSupport, SymmetricForceBound, steps_for


def _horizon_steps(section, kind: str, source: str) -> int:
    try:
        return steps_for(section.horizon_s, STEP_S)
    except InputError as exc:
        raise InputError(f"{source}: {kind} horizon_s: {exc}; the verification needs whole steps "
                         "(a shorter horizon would be the unsafe direction)") from None


#: A force bound over the model's horizon says nothing about later instants, yet a clamped contact
#: goes on (f_qs is read at the horizon's end as the quasi-static force) and an impact may outlast a
#: short horizon. ``Verifier.forces`` therefore adds what the force can still gain after the horizon
#: (``_tail_row``, rigorous): without it a model file with a horizon of 2 ms verified motions whose
#: clamping force the same model puts far above the limit (the paper model: f_qs 114 N instead of
#: 186 N for u = 20 m/s² at rest). The times below are reported next to the verdict, for people.
QS_SETTLED_FRACTION = 1e-3
IMPACT_DECAYED_FRACTION = 0.05


def _slowest_decay_rate(A: np.ndarray) -> float:
    """σ_min [1/s]: the decay rate of A's slowest mode (<= 0 if A is not Hurwitz)."""
    return float(np.min(-np.linalg.eigvals(A).real))


def settling_time_s(section) -> float:
    """Time [s] for the slowest mode of the section's dynamics to decay to QS_SETTLED_FRACTION."""
    sigma = _slowest_decay_rate(section.system().A)
    return math.log(1.0 / QS_SETTLED_FRACTION) / sigma if sigma > 0 else math.inf


def impact_time_s(section) -> float:
    """Time [s] for the unconstrained model's pole pair of largest modulus (the contact oscillation,
    when it is underdamped) to decay to IMPACT_DECAYED_FRACTION. Informational only."""
    poles = section.system().poles()
    sigma = float(-poles[np.argmax(np.abs(poles))].real)
    return math.log(1.0 / IMPACT_DECAYED_FRACTION) / sigma if sigma > 0 else math.inf


def _l1_tail(A: np.ndarray, y: np.ndarray, b: np.ndarray) -> float:
    """Upper bound of ∫_0^∞ |y' e^{As} b| ds for Hurwitz A: Cauchy–Schwarz against e^{-μs},
    ∫ |h| <= sqrt(∫ e^{-2μs} ds · ∫ e^{2μs} h² ds) = sqrt(y' X y / (2μ)), X the Gramian of
    (A + μI, b); the best of a few μ in (0, σ_min). Within 15 % of the true value on the paper's
    and the identified models."""
    sig = _slowest_decay_rate(A)
    if not sig > 0:
        return math.inf
    best = math.inf
    for frac in (0.25, 0.5, 0.75, 0.9):
        mu = frac * sig
        X = scipy.linalg.solve_continuous_lyapunov(A + mu * np.eye(A.shape[0]), -np.outer(b, b))
        best = min(best, math.sqrt(max(float(y @ X @ y), 0.0) / (2.0 * mu)))
    return best * (1.0 + 1e-6) + 1e-12


def _tail_row(section, horizon: float, uncertain: tuple) -> np.ndarray:
    """Coefficients [1, a_1.., u_bar] of how much the force bound can still grow after ``horizon``:
    W's term by ∫_T^∞ |C e^{As} c| + Σ_j r_j ∫_T^∞ |g_j| (W = c ± r: for w(s) = c + ξ(s), |ξ_j| <= r_j,
    the triangle inequality after the centre's own signed response), the initial-velocity terms by
    ∫_T^∞ |g_i'| (so sup_{t>=T} |g_i(t)| <= |g_i(T)| + that), the input term by ∫_T^∞ |C e^{As} B|.
    Added to the bound at the horizon's end, it bounds the force at every later instant (every row
    coefficient is >= 0).

    Why the centre is taken whole: identified W are often points whose entries push the force in
    opposite directions (a constant offset on the robot's acceleration balanced by one on the hand's
    or on the Zener branch force), so that their sum shapes the set's centre over the horizon. Bounded
    entry by entry, Σ_j |c_j| ∫|g_j|, those offsets add up instead of cancelling: on the sample cases'
    Zener fit 173 N of tail against 75 N for the centre taken whole (a dense evaluation of the model:
    45 N), which alone put the standstill bound over 220 N."""
    S = section.system()
    A, B, C = S.A, S.B, S.C
    n = A.shape[0]
    E = scipy.linalg.expm(A * horizon)
    y, yA = E.T @ C, E.T @ (A.T @ C)          # C e^{AT}, C A e^{AT}
    c, r = section.W.center, section.W.radius
    eye = np.eye(n)
    base = (_l1_tail(A, y, c) if np.any(c != 0.0) else 0.0) + sum(r[j] * _l1_tail(A, y, eye[j]) for j in range(n) if r[j] > 0)
    return np.array([base, *(_l1_tail(A, yA, eye[i]) for i in uncertain), _l1_tail(A, y, B)])


_FB_CACHE: dict = {}


def _force_bound(section, n_steps: int, uncertain: tuple) -> SymmetricForceBound:
    """The force bound of one model section, built once per process (it takes ~2 s for 0.5 s horizons)."""
    key = (pickle.dumps(section), n_steps, uncertain)        # exact parameters, not a rounded repr
    fb = _FB_CACHE.get(key)
    if fb is None:
        kernel = ExactBoxSupport().kernel(section.system(), section.W, STEP_S, n_steps)
        fb = SymmetricForceBound(kernel, section.V, uncertain, (section.V_speed.lo, section.V_speed.hi))
        if len(_FB_CACHE) >= 8:
            _FB_CACHE.pop(next(iter(_FB_CACHE)))
        _FB_CACHE[key] = fb
    return fb


#: consecutive rows per block of ``largest_row``
ROW_BLOCK = 32


def row_blocks(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``largest_row``'s blocks of the rows of m (k, 4): per block of ``ROW_BLOCK`` consecutive rows
    the largest coefficient of each column, tops (blocks, 4), and the blocks' first rows, starts
    (blocks + 1,) (the last entry k). A column of a block holding a non-finite coefficient gets the top +inf:
    with a multiplier of 0 the block's bound is then NaN, as that row is (±inf or NaN times 0; a
    finite top would let the block be passed over), otherwise +inf, so its rows are all visited."""
    starts = np.append(np.arange(0, m.shape[0], ROW_BLOCK), m.shape[0]).astype(np.intp)
    if not m.shape[0]:
        return np.zeros((0, 4)), starts
    tops = np.maximum.reduceat(m, starts[:-1], axis=0)
    tops[np.logical_or.reduceat(~np.isfinite(m), starts[:-1], axis=0)] = np.inf
    return np.ascontiguousarray(tops, dtype=float), starts


@njit(cache=True, nogil=True)
def _row(m, i, v_r, v_h, u_bar):
    return (m[i, 0] + m[i, 2] * v_h) + (m[i, 1] * v_r + m[i, 3] * u_bar)


@njit(cache=True, nogil=True)
def largest_row(m, tops, starts, v_r, v_h, u_bar):
    """max_i m[i] · (1, v_r, v_h, u_bar) over the rows of m (k, 4), for v_r, v_h, u_bar >= 0: a force
    bound of ``Verifier.forces`` [N]; NaN if a row is NaN, as numpy's max (-inf without rows).

    Each row is summed as (m0 + m2 v_h) + (m1 v_r + m3 u_bar), the order in which the BLAS numpy
    ships (OpenBLAS) sums the four products of a matrix-vector product, so the numbers
    ``(m @ x).max()`` gave. Why a loop: the thousands of rows (one per step of the horizons) made
    that product and its maximum a tenth of a cycle. The rows are visited by blocks (``row_blocks``):
    a block's ``tops`` row, summed the same way, is at least every row of the block (every rounded
    operation is monotone and the multipliers are >= 0), so a block whose bound is below the largest
    row found so far is passed over: the best block first, then only blocks that can beat it."""
    nb = tops.shape[0]
    bound = np.empty(nb)
    first, top = -1, -math.inf
    for b in range(nb):
        v = _row(tops, b, v_r, v_h, u_bar)
        if v != v:                       # a NaN coefficient in the block: that row is NaN
            return math.nan
        bound[b] = v
        if first < 0 or v > top:
            first, top = b, v
    best = -math.inf
    for k in range(nb + 1):
        b = first if k == 0 else k - 1
        if b < 0 or (k > 0 and b == first) or bound[b] < best:
            continue
        for i in range(starts[b], starts[b + 1]):
            v = _row(m, i, v_r, v_h, u_bar)
            if v != v:
                return math.nan
            if v > best:
                best = v
    return best
