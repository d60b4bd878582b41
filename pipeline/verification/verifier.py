"""The per-cycle check of Alg. 1: occupancy, time of possible contact t_c, robot speed and input
bounds, reachable forces, verdict."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nmrf.conventions import STEP_S
from nmrf.errors import InputError, VerificationError
from nmrf.limits import MAX_HAND_LATENCY_S, MAX_SPEED_MPS, MAX_TRACKING_ERROR_M

from .bounds import _force_bound, _horizon_steps, _tail_row, impact_time_s, largest_row, row_blocks, settling_time_s
from .hand import HandMonitor, TrackMonitor
from .maneuver import Maneuver
from .occupancy import INVALID, first_touch
from .path import PathKinematics
from .settings import JOINT_TOL, SAMPLE_S, VerifySettings


def _segment_distance(p, a, b):
    """Distance from points p (..., 3) to segments [a, b] (..., 3), broadcast."""
    ab = b - a
    ap = p - a
    L2 = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", ap, ab)
    t = np.clip(np.divide(t, L2, out=np.zeros_like(t), where=L2 > 1e-18), 0.0, 1.0)
    diff = ap - t[..., None] * ab
    return np.sqrt(np.einsum("...i,...i->...", diff, diff))


@njit(cache=True, nogil=True)
def _sample_times(dur: float, n: int) -> np.ndarray:
    """``np.linspace(0, dur, n)`` (n >= 2), the same numbers (k × (dur / (n - 1)), the last one dur),
    compiled: about 0.8 µs a check, against 2 µs for numpy's slice of kept steps times the step (and
    more for linspace itself)."""
    step = dur / (n - 1)
    tau = np.empty(n)
    for k in range(n - 1):
        tau[k] = k * step
    tau[n - 1] = dur
    return tau


def _capsule_gaps(p, path: PathKinematics, g: slice) -> np.ndarray:
    """Distance [m] from p to the nearest capsule surface at each grid point of ``g``:
    ``(_segment_distance(p, cap1[g], cap2[g]) - cap_r).min(axis=1)`` with the axes, their squared
    lengths and the degenerate-axis mask taken from the path's tables (computed by the same
    operations when the path was built, so the same numbers: tests/test_maneuver.py). The
    definition the compiled test (``occupancy``) computes point by point, in the same operations."""
    ab = path.cap_ab[g]
    ap = p - path.cap1[g]
    t = np.einsum("...i,...i->...", ap, ab)
    t = np.clip(np.divide(t, path.cap_L2[g], out=np.zeros_like(t), where=path.cap_ok[g]), 0.0, 1.0)
    diff = ap - t[..., None] * ab
    return (np.sqrt(np.einsum("...i,...i->...", diff, diff)) - path.cap_r).min(axis=1)


#: the terms of a force bound (``Verifier.terms``): the model's sets (W, V), robot speed, hand speed, input
TERMS = ("constant", "robot_speed", "hand_speed", "input")


@dataclass
class CycleResult:
    verified: bool
    f_tra: float
    f_qs: float
    t_c: float            # s since start, NaN: no contact possible
    hand_distance: float  # m, NaN without tracking or with a hand fault
    hand_fault: str | None = None
    v_r: float = math.nan   # m/s, robot collision speed bound used (incl. e_vel)
    u_bar: float = math.nan  # m/s², input bound used
    joint_limit: bool = False  # refused: the maneuver needs more than JOINT_TOL × the joint limits


class Verifier:
    """Alg. 1 for one path, model and settings; precomputes the force bounds once."""

    def __init__(self, path: PathKinematics, model_file, settings: VerifySettings, hand=None,
                 model_name: str = "model"):
        self.path, self.s = path, settings
        un, con = model_file.unconstrained, model_file.constrained
        if un is None or con is None:
            raise InputError(f"{model_name}: verify-trajectory needs a model with both an unconstrained "
                             "and a constrained section")
        if not (math.isfinite(settings.v_hand_max) and 0 < settings.v_hand_max <= MAX_SPEED_MPS):
            raise InputError(f"{{option}} must be a positive speed of at most {MAX_SPEED_MPS:g} m/s, got "
                             f"{settings.v_hand_max:g}", option="v_hand_max")
        for name, val in (("hand_radius", settings.hand_radius), ("hand_meas_error", settings.hand_meas_error)):
            if not (0.0 <= val <= MAX_TRACKING_ERROR_M):      # NaN fails too: a NaN reach would touch nothing
                raise InputError(f"{{option}} must lie between 0 and {MAX_TRACKING_ERROR_M:g} m, got {val!r}", option=name)
        if not (0 <= settings.e_pos <= MAX_TRACKING_ERROR_M and 0 <= settings.e_vel <= MAX_SPEED_MPS):
            raise InputError(f"{{option}} must be at most {MAX_TRACKING_ERROR_M:g} m and {MAX_SPEED_MPS:g} m/s, got "
                             f"{settings.e_pos:g}, {settings.e_vel:g}", option="tracking_error")
        lat = settings.hand_latency_s
        if not (math.isfinite(lat) and 0.0 <= lat <= MAX_HAND_LATENCY_S):
            raise InputError(f"{{option}} must lie between 0 and {MAX_HAND_LATENCY_S:g} s, got {lat:g}", option="hand_latency")
        vi = settings.v_hand_impact
        if vi is not None and not (math.isfinite(vi) and vi >= 0):
            raise InputError(f"{{option}} must be a non-negative speed in m/s, got {vi:g}", option="hand_impact_speed")
        self.robot = model_file.robot
        n1 = _horizon_steps(un, "unconstrained", model_name)
        n2 = _horizon_steps(con, "constrained", model_name)
        # a short horizon makes the bounds conservative (tail rows), never unsafe; the times are reported
        self.settling_time_s = settling_time_s(con)
        self.impact_time_s = impact_time_s(un)
        # the initial states left uncertain come from the section (robot and hand velocity, in this
        # order; the Zener contact's branch force starts at 0), whatever its state dimension
        self.tail1 = _tail_row(un, n1 * STEP_S, un.uncertain)
        self.tail2 = _tail_row(con, n2 * STEP_S, con.uncertain)
        self.fb1 = _force_bound(un, n1, un.uncertain)
        self.fb2 = _force_bound(con, n2, con.uncertain)
        self.hand = hand if settings.tracking else None
        #: anything with ``at(t_abs) -> (t_m, p_m, fault)``: a ``TrackMonitor`` over a recorded track,
        #: or the streaming ``HandMonitor`` of an ``OnlineVerifier``; None: no tracking
        self.monitor: TrackMonitor | HandMonitor | None = (TrackMonitor(hand.t, hand.p, settings)
                                                            if self.hand is not None else None)
        # numba loads a check's kernels at their first call (``PathKinematics.warm``): here, not in
        # the first cycle (a fresh controller's first cycle took 4 ms for these two)
        _sample_times(1.0, 3)
        try:
            self.standstill_forces()
        except (VerificationError, ValueError):        # the same fault refuses every cycle that asks
            pass

    def for_path(self, path: PathKinematics) -> Verifier:
        """The same model, settings and force bounds on another path (a new goal)."""
        new = object.__new__(Verifier)
        new.__dict__.update(self.__dict__)
        new.path = path
        return new

    def _stack(self) -> tuple[np.ndarray, np.ndarray]:
        """Every bound in ``forces`` is the largest of affine rows in x = [1, v_r, v_h, u_bar]: the
        rows of both force bounds, and the rows at the horizons' ends plus the tail rows. Stacked once
        (rebuilt if a bound's rows are replaced), a query is two matrix-vector products."""
        key = (id(self.fb1.R), id(self.fb1.R_last), id(self.fb2.R), id(self.fb2.R_last))
        if getattr(self, "_stack_key", None) != key:
            def four(R):                      # [c, v_r, u] -> [c, v_r, 0, u]
                return np.column_stack([R[:, 0], R[:, 1], np.zeros(len(R)), R[:, 2]])
            qs = four(self.fb2.R_last) + four(self.tail2[None, :])
            self._m_tra = np.ascontiguousarray(np.vstack([self.fb1.R, self.fb1.R_last + self.tail1, four(self.fb2.R), qs]))
            self._m_qs = np.ascontiguousarray(qs)
            self._tra_blocks = row_blocks(self._m_tra)
            self._stack_key = key
        return self._m_tra, self._m_qs

    def forces(self, v_r: float, u_bar: float) -> tuple[float, float]:
        """(f_tra, f_qs) [N] for robot speeds [-v_r, v_r] [m/s], hand speeds ±v_h (the hand impact
        speed, by default v_hand_max) and inputs [-u_bar, u_bar] [m/s²] (Alg. 1 lines 8–13); after
        the horizons, the bound at their end plus what it can still gain (``_tail_row``).
        f_tra, the largest of thousands of rows (one per step of the horizons), by a compiled loop
        (``bounds.largest_row``: the numbers of the matrix-vector product, tests/test_maneuver.py)."""
        if not (v_r >= 0.0 and u_bar >= 0.0):
            raise ValueError("forces takes a robot speed and an input bound >= 0")
        m_tra, m_qs = self._stack()
        v_h = self.v_hand_impact
        f_tra = largest_row(m_tra, *self._tra_blocks, float(v_r), float(v_h), float(u_bar))
        x = np.array((1.0, v_r, v_h, u_bar))
        f_qs = float((m_qs @ x)[0]) if m_qs.shape[0] == 1 else float((m_qs @ x).max())
        if not (math.isfinite(f_tra) and math.isfinite(f_qs)):
            raise VerificationError("force bound is not finite")
        return f_tra, f_qs

    def terms(self, v_r: float, u_bar: float) -> dict[str, dict[str, float]]:
        """What each term contributes to f_tra and f_qs [N] for the question of ``forces``.

        Every bound is the largest of affine maps of x = [1, v_r, v_h, u_bar] (``SymmetricForceBound``
        and the tail rows), so at the maximising map the force is a sum of four contributions:
        ``constant`` (the model's sets W and V), ``robot_speed``, ``hand_speed`` and ``input``. They
        sum to ``forces(v_r, u_bar)`` (up to rounding)."""
        m_tra, m_qs = self._stack()
        x = np.array((1.0, v_r, self.v_hand_impact, u_bar))
        tra = m_tra[int(np.argmax(m_tra @ x))] * x
        qs = m_qs[int(np.argmax(m_qs @ x))] * x
        return {"f_tra": dict(zip(TERMS, map(float, tra))), "f_qs": dict(zip(TERMS, map(float, qs)))}

    def standstill_forces(self) -> tuple[float, float]:
        """The smallest question any cycle with possible contact asks: the robot at rest within its
        tracking errors (speed e_vel, input (k_r/m_r) e_pos), the hand at its impact speed."""
        r = self.robot
        return self.forces(self.s.e_vel, r.k_r / r.m_r * self.s.e_pos)

    @property
    def v_hand_impact(self) -> float:
        return self.s.v_hand_max if self.s.v_hand_impact is None else self.s.v_hand_impact

    def hand_at(self, t_abs: float) -> tuple | None:
        """The hand as the cycle at ``t_abs`` [s] sees it: the monitor's (t_m, p_m, fault), None
        without tracking. Asked once per cycle (``OnlineVerifier.step``) and given to the check of
        every candidate: the monitor answers the same for the same cycle."""
        return None if self.monitor is None else self.monitor.at(t_abs)

    def check(self, man: Maneuver, t_abs: float | None = None, hand: tuple | None = None) -> CycleResult:
        """The verdict on one maneuver; ``t_abs`` [s]: t_k on the hand's clock (default: the
        path's clock, path.t0 + t_k); ``hand``: ``hand_at(t_abs)`` if the caller has it."""
        try:
            return self._check(man, self.path.t0 + man.t_k if t_abs is None else t_abs, hand)
        except Exception:           # anything numerical going wrong: not verified, never "safe"
            return CycleResult(False, math.nan, math.nan, math.nan, math.nan)

    def _touch_reference(self, p_m: np.ndarray, c: np.ndarray, reach: np.ndarray) -> tuple[int, float]:
        """The first sample interval whose capsules the reach ``reach[i]`` may touch (-1: none) and the
        hand's gap [m] at the first sample, computed the plain way on every grid point the maneuver
        passes: the definition the tests hold the compiled search (``occupancy``) to; no cycle uses it."""
        path = self.path
        c0, c1 = int(c[0]), int(c[-1])
        d = _capsule_gaps(p_m, path, slice(c0, c1 + 2))       # at the grid points bounding the cells passed
        cell_gap = np.minimum(d[:-1], d[1:]) - path.inflate[c0:c1 + 1]        # per cell, lower bound
        loc = c - c0
        gap = np.minimum.reduceat(cell_gap, loc[:-1])                         # cells c_i .. c_i+1
        gap = np.minimum(gap, cell_gap[loc[1:]])
        touch = np.flatnonzero(~(gap > reach))     # a NaN reach may touch: never 'no interaction'
        return (int(touch[0]) if touch.size else -1), float(d[0])

    def _check(self, man: Maneuver, t_abs0: float, hand: tuple | None = None) -> CycleResult:
        s, path = self.s, self.path
        dur = man.duration
        n = max(2, int(math.ceil(dur / SAMPLE_S)) + 1)
        tau = _sample_times(dur, n)
        sig = man.sig_samples(tau)
        top = path.n_cells - 1
        sig0, sig_end = float(sig[0]), float(sig[-1])
        if not (0.0 <= sig0 <= sig_end < math.inf):          # NaN too: not a motion along the path
            raise VerificationError("maneuver samples are not a motion along the path")
        c1 = min(int(sig_end * path.inv_h), top)             # grid cell of the last sample
        hand_dist, fault = math.nan, None
        i_c = 0
        if self.monitor is not None:
            t_m, p_m, fault = self.monitor.at(t_abs0) if hand is None else hand
        # a maneuver the joints cannot follow is never verified; its force bounds are still computed
        # below, so that a measured collision in such a cycle can be compared with them
        infeasible = not path.joint_ratio(man) <= JOINT_TOL
        if self.monitor is not None and fault is None:
            # the first interval the hand's reach may touch (``occupancy``): a coarse first look with
            # one ball per cell around every capsule it can hold, then the exact capsule gaps
            status, i_touch, d0 = first_touch(
                sig, dur, float(p_m[0]), float(p_m[1]), float(p_m[2]), s.hand_radius + s.hand_meas_error + s.e_pos,
                s.v_hand_max, t_abs0,
                float(t_m), s.hand_latency_s, path.inv_h, path.n_cells, path.ball_c, path.ball_r,
                path.inflate, path.cap1, path.cap_ab, path.cap_L2, path.cap_ok, path.cap_inv_L2, path.cap_r)
            if status == INVALID:
                raise VerificationError("maneuver samples are not a motion along the path")
            hand_dist = float(d0 - s.hand_radius)
            if i_touch < 0:
                if infeasible:         # t_c = t_k: NaN would read as "no interaction"
                    return CycleResult(False, math.nan, math.nan, man.t_k, hand_dist, fault, joint_limit=True)
                return CycleResult(True, 0.0, 0.0, math.nan, hand_dist, None)
            i_c = i_touch
        # forces over [t_c, t_b]: bounds over every cell the maneuver passes after t_c
        ca = min(int(float(sig[i_c]) * path.inv_h), top)
        v_unit = path.range_max(path.speed_sup, ca, c1 + 1)      # |dp/dσ| of any body point
        a_unit = path.range_max(path.acc_sup, ca, c1 + 1)        # |d²p/dσ²|
        sd_max, sdd_max = man.rate_bounds(float(tau[i_c]))
        r = self.robot
        spd = v_unit * sd_max
        acc = a_unit * sd_max * sd_max + v_unit * sdd_max
        # a coast's final stop (``Maneuver``): its σ'' acts only on the stop's own cells, where the
        # path is at rest to within the rest threshold; without it the stop would be a velocity step
        s_a, s_b, k_stop = man.stop_phase()
        if k_stop > 0.0:
            acc += path.range_max(path.speed_sup, path.cell(max(s_a, float(sig[i_c]))), path.cell(s_b) + 1) * k_stop
        left = float(path.cum_len[c1 + 1] - path.cum_len[ca])
        v_r = spd + s.e_vel
        u_bar = acc + r.d_r / r.m_r * spd + r.k_r / r.m_r * (left + s.e_pos)
        f_tra, f_qs = self.forces(v_r, u_bar)
        ok = f_tra <= s.f_tra_lim and f_qs <= s.f_qs_lim
        if not (math.isfinite(f_tra) and math.isfinite(f_qs)) or infeasible:
            ok = False
        return CycleResult(bool(ok), f_tra, f_qs, float(man.t_k + tau[i_c]), hand_dist, fault, v_r, u_bar,
                           joint_limit=infeasible)
