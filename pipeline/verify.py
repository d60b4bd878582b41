"""Online verification of impact-force limits along a robot path (paper Sec. IV, Alg. 1).

The robot follows a recorded path q(σ), σ the recorded time, at path speed σ' ∈ [0, 1]
(1 = as recorded). Every maneuver is path-consistent: only σ' changes. The recording is the
desired motion x_d; the real robot stays within the tracking error bounds of it (e_pos [m],
e_vel [m/s]), an assumption stated with every verdict.

Each control cycle [t_k, t_k+1]:

1. Candidate: the next cycle of the intended motion (σ' ramping towards 1 within the
   joint acceleration limits), then a fail-safe maneuver from t_k+1 that brakes along the
   path, as hard as the joint acceleration limits allow, to standstill at t_b.
2. Occupancy (Alg. 1 line 1): the hand is a ball around its last tracked position whose radius
   grows with v_max (ISO 13855: 2 m/s) over the time since that measurement, plus the
   measurement error and a hand radius. The robot is the set of capsules of its
   ``SerialRobot`` description (they contain the arm's public geometry and the tool), inflated
   by e_pos. Why bounds and not samples: the maneuver is cut into 5 ms intervals; over each,
   the robot lies in the capsules at the σ-grid points it passes, each inflated by the
   distance any body point can travel within half a grid cell (``PathKinematics``). t_c is the
   start of the first interval in which the two may touch; none: no interaction, verified.
   Without tracking, or while the hand track is faulty (``HandMonitor``), t_c = t_k.
3. Forces (Alg. 1, lines 3–13): robot collision speed = a bound on the speed of every body
   point over [t_c, t_b] (per-cell bounds × the largest σ' on [t_c, t_b]) plus e_vel; input
   U = [-ū, ū] with ū >= |ẍ_d| + (d_r/m_r)|ẋ_d| + (k_r/m_r)(distance any body point still
   travels after t_c + e_pos), every term a bound over the whole interval; hand speeds
   [-v_h, v_h] (v_h = v_max as in the paper, or the separate hand impact speed); reachable
   forces of both models over their horizons (whole multiples of the reach engine's step, else
   refused); verified iff f_tra <= f_tra,lim and f_qs <= f_qs,lim. Any numerical failure (NaN, an exception) counts as not verified.
4. Execute the candidate when verified. Otherwise the previously verified fail-safe
   maneuver runs on; from it (or from standstill) a recovery, the same candidate shape,
   is tried every cycle and taken as soon as it is verified. A run that is at standstill,
   cannot verify any motion and can learn nothing new (no hand track, or the track has
   ended) stops early and says why (``Run.stuck``).
"""

from __future__ import annotations

import math
import pickle
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.interpolate import CubicSpline

from nmrf.conventions import CYCLE_S_DEFAULT, STEP_S, TRACKING_ERROR_DEFAULT, V_HAND_MAX_MPS_DEFAULT
from nmrf.errors import InputError
from nmrf.limits import MAX_HAND_LATENCY_S
from nmrf.models.robot import SerialRobot
from nmrf.reach import ExactBoxSupport, SymmetricForceBound, steps_for

SAMPLE_S = 0.005        # maneuver sampling for occupancy [s]
GRID_S = 0.002          # path grid (in recorded time) for precomputed kinematics [s]
BETA_MAX = 50.0         # cap on the path deceleration [1/s] where the path barely moves the joints
MAX_PATH_S = 1800.0     # longest recording verified in one run [s] (memory: ~0.6 kB per grid point)
END_ACC_TOL = 1.02      # a stop at a path end may need at most this × the joint acceleration limit
#: a maneuver may need at most this × the joint speed / acceleration limits anywhere (``joint_ratio``).
#: Why 2 % and not 0: the ratio is an interval bound over 2 ms cells of σ, which overestimates the
#: exact need by up to h·|d³q/dσ³|·σ'² per cell, while the brake rate is set exactly at the limit at
#: grid points; a 2 % excess of qdd_max held for a whole second shifts a joint by 0.01·qdd_max·s²
#: (0.044 rad on the LWA 4P) -- in practice it lasts a few ms, far inside the tracking error bound
#: the verdicts assume. It is stated in summary.json.
JOINT_TOL = 1.02


@dataclass
class VerifySettings:
    cycle_s: float = CYCLE_S_DEFAULT
    v_hand_max: float = V_HAND_MAX_MPS_DEFAULT          # m/s
    tracking: bool = True
    e_pos: float = TRACKING_ERROR_DEFAULT[0]            # m, position tracking error bound
    e_vel: float = TRACKING_ERROR_DEFAULT[1]            # m/s, velocity tracking error bound
    hand_radius: float = 0.06        # m
    hand_meas_error: float = 0.005   # m
    f_tra_lim: float = 280.0         # N
    f_qs_lim: float = 140.0          # N
    limit_speed: bool = False
    v_hand_impact: float | None = None   # m/s, hand speeds [-v, v] in the force model; None: v_hand_max (the paper)
    #: hand-track faults: no frame for longer than this is a dropout [s]
    hand_dropout_s: float = 0.1
    #: a position farther than this from the robot base is implausible (outside any cell; a track in mm) [m]
    hand_range_m: float = 5.0
    #: after a fault, the track is trusted again once it has been consistent for this long [s]
    hand_recover_s: float = 0.1
    #: bound on how much older a hand frame is than its stamp (sensing + transport, clock offset to the
    #: robot's clock) [s]; added to every frame's age, so the reach ball grows by v_hand_max × this
    hand_latency_s: float = 0.0


def _check_ends(spline, sig, arm, source: str) -> None:
    """Refuse a recording that starts or ends in motion: the clamped spline would stop it there
    at whatever deceleration that takes, which the arm may not have."""
    a = np.asarray(arm.qdd_max)
    for name, piece, at in (("starts", slice(0, 2), sig[0]), ("ends", slice(-2, None), sig[-1])):
        acc = np.abs(spline(sig[piece], 2)).max(axis=0)          # q'' is linear on a piece: max at its ends
        bad = acc > a * END_ACC_TOL + 1e-9
        if np.any(bad):
            j = int(np.argmax(acc / a))
            i = (0, 1) if name == "starts" else (-2, -1)
            v = abs((spline(sig[i[1]])[j] - spline(sig[i[0]])[j]) / (sig[i[1]] - sig[i[0]]))
            raise InputError(f"{source}: the recording {name} in motion (joint {j + 1} at {v:.3g} rad/s "
                             f"at t = {at:.3f} s); stopping there would take {acc[j]:.3g} rad/s² against a "
                             f"limit of {a[j]:.3g}: record from and to standstill")


class HandMonitor:
    """Per-frame consistency of the hand track, and per-cycle faults.

    A frame is faulty if it is implausible (not finite, or farther than ``hand_range_m`` from the
    base: outside any cell, e.g. a track in millimetres) or a jump (farther from the previous frame
    than the hand can move at v_max in between, plus twice the measurement error). A cycle has a
    hand fault if there is no frame yet, the newest frame is older than ``hand_dropout_s``
    (dropout), or a faulty frame lies within ``hand_recover_s`` before the newest one. Faulty
    cycles are verified as without tracking (t_c = t_k): sound whatever the hand does.
    """

    REASONS = ("no_frame", "dropout", "jump", "implausible")

    def __init__(self, t: np.ndarray, p: np.ndarray, settings: VerifySettings):
        self.t = np.asarray(t, dtype=float)
        self.p = np.asarray(p, dtype=float)
        s = settings
        dist = np.linalg.norm(self.p, axis=1)
        implausible = ~np.isfinite(dist) | (dist > s.hand_range_m)
        step = np.linalg.norm(np.diff(self.p, axis=0), axis=1)
        allowed = s.v_hand_max * np.diff(self.t) + 2.0 * s.hand_meas_error
        jump = np.concatenate([[False], ~(step <= allowed)])
        bad = implausible | jump
        self.reason = np.where(implausible, 3, np.where(jump, 2, -1))
        idx = np.where(bad, np.arange(self.t.size), -1)
        self.last_bad = np.maximum.accumulate(idx)                   # newest faulty frame up to each frame
        self.s = s

    def at(self, t_abs: float):
        """(frame index or -1, fault reason or None) for the cycle starting at t_abs."""
        i = int(np.searchsorted(self.t, t_abs, side="right")) - 1
        if i < 0:
            return -1, "no_frame"
        if t_abs - self.t[i] > self.s.hand_dropout_s:
            return i, "dropout"
        b = self.last_bad[i]
        if b >= 0 and self.t[i] - self.t[b] < self.s.hand_recover_s:
            return i, self.REASONS[self.reason[b]]
        return i, None

    @property
    def t_end(self) -> float:
        return float(self.t[-1])


class PathKinematics:
    """The recorded path q(σ) with rigorous per-cell bounds precomputed on a fine grid of σ.

    On every grid cell [σ_j, σ_j+1] (h ≈ GRID_S of recorded time) it stores, for every point of
    the robot's capsules (tool included) and every σ in the cell:

    - ``speed_sup[j]``: a bound on |dp/dσ| (the speed at path speed σ' = 1): the exact surface
      speed bound at both ends (``SerialRobot.surface_speed``) plus h/2 · a bound on |d²p/dσ²|;
    - ``acc_sup[j]``: a bound on |d²p/dσ²| = R (s1² + s2) with R the largest lever arm and
      s1, s2 the sums over joints of sup |q'|, sup |q''| on the cell (the spline's q'' is
      piecewise linear, so its sup over a cell is attained at the cell ends or at a knot inside);
    - ``inflate[j]`` = h/2 · speed_sup[j]: every capsule at any σ of the cell lies within this
      distance of the same capsule at one of the cell's ends.

    Nothing is sampled: maxima over a maneuver are maxima over the cells it passes.
    """

    def __init__(self, t: np.ndarray, q: np.ndarray, arm: SerialRobot, source: str = "trajectory"):
        self.t0 = float(t[0])
        sig = np.asarray(t, dtype=float) - t[0]
        self.T = float(sig[-1])
        if not (math.isfinite(self.T) and 0.0 < self.T <= MAX_PATH_S):
            raise InputError(f"{source}: the recording lasts {self.T:g} s; verify-trajectory takes 0..{MAX_PATH_S:g} s "
                             "(the path tables need about 0.6 kB per 2 ms; split longer recordings)")
        spline = CubicSpline(sig, q, axis=0, bc_type="clamped")
        self.spline = spline
        _check_ends(spline, sig, arm, source)
        n = int(math.ceil(self.T / GRID_S)) + 1
        self.sg = np.linspace(0.0, self.T, n)
        self.h = self.sg[1] - self.sg[0] if n > 1 else 1.0
        self.q = spline(self.sg)
        self.dq = spline(self.sg, 1)            # dq/dσ
        self.ddq = spline(self.sg, 2)
        self.arm = arm
        chunks = [slice(i, i + 4096) for i in range(0, n, 4096)]             # bounded temporaries
        caps = [arm.capsules(self.q[c]) for c in chunks]
        self.cap1 = np.concatenate([c[0] for c in caps])                     # (n, k, 3)
        self.cap2 = np.concatenate([c[1] for c in caps])
        self.cap_r = caps[0][2]                                              # (k,)
        # ---- rigorous per-cell bounds
        h = self.h
        knots = spline.x
        d2_knots = np.abs(spline(knots, 2))                                  # (K, 6)
        cell_of_knot = np.clip(np.floor(knots / h).astype(int), 0, n - 2)
        q2_sup = np.maximum(np.abs(self.ddq[:-1]), np.abs(self.ddq[1:]))    # (n-1, 6)
        np.maximum.at(q2_sup, cell_of_knot, d2_knots)
        q1_sup = np.maximum(np.abs(self.dq[:-1]), np.abs(self.dq[1:])) + 0.5 * h * q2_sup
        # signed per-cell intervals of q'(σ) and q''(σ) (every σ of a cell is within h/2 of an end),
        # for the joint-limit check of whole maneuvers (``joint_ratio``)
        d2k = spline(knots, 2)
        self.q2_lo = np.minimum(self.ddq[:-1], self.ddq[1:])
        self.q2_hi = np.maximum(self.ddq[:-1], self.ddq[1:])
        np.minimum.at(self.q2_lo, cell_of_knot, d2k)
        np.maximum.at(self.q2_hi, cell_of_knot, d2k)
        self.q1_lo = np.minimum(self.dq[:-1], self.dq[1:]) - 0.5 * h * q2_sup
        self.q1_hi = np.maximum(self.dq[:-1], self.dq[1:]) + 0.5 * h * q2_sup
        self.qd_max = np.asarray(arm.qd_max, dtype=float)
        R = arm.lever_arms()
        s1, s2 = q1_sup.sum(axis=1), q2_sup.sum(axis=1)
        self.acc_sup = R.max() * (s1 * s1 + s2)                              # (n-1,) |d²p/dσ²|
        S = np.concatenate([arm.surface_speed(self.q[c], self.dq[c]).max(axis=1) for c in chunks])   # exact at grid points
        self.speed_sup = np.maximum(S[:-1], S[1:]) + 0.5 * h * self.acc_sup  # (n-1,)
        self.inflate = 0.5 * h * self.speed_sup
        self.cum_len = np.concatenate([[0.0], np.cumsum(self.speed_sup * h)])   # bound on any point's path length
        # ---- for the report rows (not for bounds): the tool tip's speed and path length
        tip = np.concatenate([arm.tool_point(self.q[c]) for c in chunks])
        dP = np.gradient(tip, self.h, axis=0)
        self.tool_speed = np.linalg.norm(dP, axis=1)
        seg = np.linalg.norm(np.diff(tip, axis=0), axis=1)
        self.path_len = np.concatenate([[0.0], np.cumsum(seg)])     # m travelled by the tool tip
        self.window = max(1, int(round(0.5 / self.h)))      # braking looks 0.5 s of σ ahead
        self.qdd_max = np.asarray(arm.qdd_max)
        # next grid index at which the arm is at rest in joint space (the path itself stops)
        still = np.max(np.abs(self.dq), axis=1) < 1e-6
        nxt = np.full(self.sg.size, self.sg.size - 1)
        last = self.sg.size - 1
        for i in range(self.sg.size - 1, -1, -1):
            if still[i]:
                last = i
            nxt[i] = last
        self.rest_ahead = nxt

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

    def accel_range(self, sig: float, sdot: float, ahead: bool, span: float = 0.0) -> tuple[float, float]:
        """Feasible path accelerations σ'' [1/s] with every joint within its acceleration limit,
        q'' = q'(σ) σ'' + q''(σ) σ'^2, for every path speed in [0, sdot] and, with ``ahead``, at
        every point of the next 0.5 s of path (braking runs that far), else of the next ``span`` [s]
        of σ (a ramp over one cycle covers at most cycle × max σ')."""
        i = min(int(sig / self.h), self.sg.size - 1)
        j = min(self.sg.size, i + (self.window if ahead else int(math.ceil(span / self.h)) + 2))
        d1, d2 = self.dq[i:j], self.ddq[i:j] * sdot * sdot
        a = self.qdd_max
        lo, hi = -np.inf, np.inf
        moving = np.abs(d1) > 1e-9
        if np.any(moving):
            d1 = np.where(moving, d1, 1.0)      # rows at rest are masked below; no overflow from tiny d1
            with np.errstate(divide="ignore", invalid="ignore"):
                # speed sdot:  -a <= d1 x + d2 <= a ;  speed 0:  -a <= d1 x <= a
                c1, c2 = (-a - d2) / d1, (a - d2) / d1
                c3, c4 = -a / d1, a / d1
            lows = np.where(moving, np.maximum(np.minimum(c1, c2), np.minimum(c3, c4)), -np.inf)
            highs = np.where(moving, np.minimum(np.maximum(c1, c2), np.maximum(c3, c4)), np.inf)
            lo, hi = float(lows.max()), float(highs.min())
        return max(lo, -BETA_MAX), min(hi, BETA_MAX)

    def brake_rate(self, sig: float, sdot: float) -> float:
        return self.brake_plan(sig, sdot)[0]

    def brake_plan(self, sig: float, sdot: float) -> tuple[float, bool]:
        """Constant path deceleration β > 0 [1/s] within the joint acceleration limits along the
        braking distance, for the speeds the braking itself leaves (σ'^2 = sdot^2 - 2βΔσ), on the
        same per-cell intervals of q', q'' as ``joint_ratio`` (so a brake found here passes it).
        Where no deceleration fits (the recorded motion itself needs the limits), 1e-3: the
        maneuver then coasts, and ``joint_ratio`` decides whether that coasting is feasible.
        Returns (β, whether this braking is proven within the limits on those intervals)."""
        lo, _ = self.accel_range(sig, sdot, ahead=False)
        beta = -lo if lo < 0 else 0.0
        a = self.qdd_max
        for _ in range(6):
            if beta <= 1e-3:
                return 1e-3, False
            end = min(sig + sdot * sdot / (2 * beta), self.T)
            i0, i1 = int(self.cells(sig)), int(self.cells(end))
            e1 = np.maximum(sdot * sdot - 2 * beta * (np.maximum(self.sg[i0:i1 + 1], sig) - sig), 0.0)[:, None]
            e2 = np.maximum(sdot * sdot - 2 * beta * (np.minimum(self.sg[i0 + 1:i1 + 2], end) - sig), 0.0)[:, None]
            d1lo, d1hi = self.q1_lo[i0:i1 + 1], self.q1_hi[i0:i1 + 1]
            d2lo, d2hi = self.q2_lo[i0:i1 + 1], self.q2_hi[i0:i1 + 1]
            up = np.maximum(d2hi * e1, d2hi * e2)           # largest q''σ'^2 on the cell
            dn = np.minimum(d2lo * e1, d2lo * e2)           # smallest
            # σ'' = -β:  -β d1 + q''σ'^2 <= a  (binding at d1lo < 0),  >= -a  (binding at d1hi > 0)
            with np.errstate(divide="ignore", invalid="ignore"):
                n1 = np.where(d1lo < -1e-12, (a - up) / np.where(d1lo < -1e-12, -d1lo, 1.0), np.inf)
                n2 = np.where(d1hi > 1e-12, (a + dn) / np.where(d1hi > 1e-12, d1hi, 1.0), np.inf)
            b_new = max(float(min(n1.min(), n2.min())), 0.0)
            if b_new >= beta * (1 - 1e-9):
                # the upper bounds on β hold; check the whole need too (where the recorded motion
                # itself needs more than the limits, braking cannot fix it: not proven)
                lo = np.minimum(-beta * d1lo, -beta * d1hi) + dn
                hi = np.maximum(-beta * d1lo, -beta * d1hi) + up
                need = max(float((np.maximum(np.abs(lo), np.abs(hi)) / a).max()),
                           float((np.maximum(np.abs(d1lo), np.abs(d1hi)) * np.sqrt(np.maximum(e1, e2)) / self.qd_max).max()))
                return float(beta), (need <= JOINT_TOL and beta <= BETA_MAX
                                     and sig + sdot * sdot / (2 * beta) <= self.T)
            beta = b_new
        return float(min(max(beta, 1e-3), BETA_MAX)), False

    def joint_ratio(self, man: Maneuver) -> float:
        """Largest need of the maneuver over every instant and joint, as a multiple of the joint
        limits: max(|q'|σ' / qd_max, |q'σ'' + q''σ'²| / qdd_max). On each phase (ramp, brake,
        coast) σ'' is constant and σ'² is linear in σ, so on every grid cell the need is bounded
        by interval arithmetic on the cell's q', q'' intervals: a bound, not samples. A maneuver
        running past the recording's end holds still there (the clamped spline ends at rest, and
        the recorded end's deceleration is checked by ``_check_ends``)."""
        parts = [(man.sig0, man._sig_c, man.sd0 ** 2, man.sd1 ** 2, man._acc)]
        if man._t_stop > 0 and not (man.brake_proven and not man._coast):   # a proven brake needs no second look
            sig_end = float(man.state(man.duration)[0])
            parts.append((man._sig_c, sig_end, man.sd1 ** 2, man.sd1 ** 2 if man._coast else 0.0,
                          0.0 if man._coast else -man.beta))
        worst = 0.0
        for a, b, s2a, s2b, x in parts:
            if b <= a:
                continue
            k = (s2b - s2a) / (b - a)                   # σ'² = s2a + k (σ - a) on the phase
            if a >= self.T:
                continue
            b = min(b, self.T)
            i0, i1 = int(self.cells(a)), int(self.cells(b))
            lo_s = np.maximum(self.sg[i0:i1 + 1], a)
            hi_s = np.minimum(self.sg[i0 + 1:i1 + 2], b)
            e1 = np.maximum(s2a + k * (lo_s - a), 0.0)
            e2 = np.maximum(s2a + k * (hi_s - a), 0.0)
            s2lo, s2hi = np.minimum(e1, e2)[:, None], np.maximum(e1, e2)[:, None]
            d1lo, d1hi = self.q1_lo[i0:i1 + 1], self.q1_hi[i0:i1 + 1]
            d2lo, d2hi = self.q2_lo[i0:i1 + 1], self.q2_hi[i0:i1 + 1]
            lo = np.minimum(d1lo * x, d1hi * x) + np.minimum(d2lo * s2lo, d2lo * s2hi)
            hi = np.maximum(d1lo * x, d1hi * x) + np.maximum(d2hi * s2lo, d2hi * s2hi)
            acc = np.maximum(np.abs(lo), np.abs(hi)) / self.qdd_max
            vel = np.maximum(np.abs(d1lo), np.abs(d1hi)) * np.sqrt(s2hi) / self.qd_max
            worst = max(worst, float(acc.max()), float(vel.max()))
        return worst

    def rest_sigma(self, sig: float) -> float:
        """σ of the next point where the recorded path itself is at rest."""
        i = min(int(math.ceil(sig / self.h - 1e-9)), self.sg.size - 1)
        return float(self.sg[self.rest_ahead[i]])


@dataclass
class Maneuver:
    """σ(t) from t_k: ramp σ' from sd0 to sd1 over the cycle, then the fail-safe: brake at β to
    σ' = 0, or — when the recorded motion itself decelerates at the joint limits, so that no
    extra path deceleration fits — coast at σ' = sd1 until the path comes to rest at ``sig_rest``
    (whichever ends sooner)."""

    t_k: float
    sig0: float
    sd0: float
    sd1: float
    cycle: float
    beta: float
    sig_rest: float = math.inf
    brake_proven: bool = False     # the brake (β from sig_c at sd1) is proven within the joint limits (``brake_plan``)

    def __post_init__(self):
        c = self.cycle
        acc = (self.sd1 - self.sd0) / c
        self._acc = acc
        self._sig_c = self.sig0 + self.sd0 * c + 0.5 * acc * c * c
        t_brake = self.sd1 / self.beta
        t_coast = (self.sig_rest - self._sig_c) / self.sd1 if self.sd1 > 0 else math.inf
        self._coast = t_coast < t_brake
        self._t_stop = max(0.0, t_coast if self._coast else t_brake)

    def state(self, tau):
        tau = np.asarray(tau, dtype=float)
        c, b = self.cycle, self.beta
        sd_c, sig_c, t_stop = self.sd1, self._sig_c, self._t_stop
        tb = np.clip(tau - c, 0.0, t_stop)
        in_ramp = tau < c
        tr = np.clip(tau, 0.0, c)
        if self._coast:
            sig_f = sig_c + sd_c * tb
            sd_f = np.where(tau - c < t_stop, sd_c, 0.0)
            sdd_f = np.zeros_like(tb)
        else:
            sig_f = sig_c + sd_c * tb - 0.5 * b * tb * tb
            sd_f = np.maximum(sd_c - b * tb, 0.0)
            sdd_f = np.where(tau - c < t_stop, -b, 0.0)
        sig = np.where(in_ramp, self.sig0 + self.sd0 * tr + 0.5 * self._acc * tr * tr, sig_f)
        sd = np.where(in_ramp, self.sd0 + self._acc * tr, sd_f)
        sdd = np.where(in_ramp, self._acc, sdd_f)
        return sig, sd, sdd

    @property
    def duration(self) -> float:
        return self.cycle + self._t_stop

    def rate_bounds(self, tau_c: float) -> tuple[float, float]:
        """(max σ', max |σ''|) over [tau_c, duration]: σ' is linear on the ramp [0, cycle], then
        constant (coast) or falling linearly (brake), so both maxima are exact."""
        c = self.cycle
        if tau_c < c:
            sd_c = self.sd0 + self._acc * max(tau_c, 0.0)
        elif self._coast:
            sd_c = self.sd1 if tau_c - c < self._t_stop else 0.0
        else:
            sd_c = max(self.sd1 - self.beta * min(tau_c - c, self._t_stop), 0.0)
        if tau_c < c:
            return max(sd_c, self.sd1), max(abs(self._acc), 0.0 if self._coast else self.beta)
        return sd_c, (0.0 if self._coast or self._t_stop <= 0.0 else self.beta)


def _segment_distance(p, a, b):
    """Distance from points p (..., 3) to segments [a, b] (..., 3), broadcast."""
    ab = b - a
    ap = p - a
    L2 = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", ap, ab)
    t = np.clip(np.divide(t, L2, out=np.zeros_like(t), where=L2 > 1e-18), 0.0, 1.0)
    diff = ap - t[..., None] * ab
    return np.sqrt(np.einsum("...i,...i->...", diff, diff))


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
    W's terms by ∫_T^∞ |g_j| |w_j|, the initial-velocity terms by ∫_T^∞ |g_i'| (so
    sup_{t>=T} |g_i(t)| <= |g_i(T)| + that), the input term by ∫_T^∞ |C e^{As} B|. Added to the bound
    at the horizon's end, it bounds the force at every later instant (every row coefficient is >= 0)."""
    S = section.system()
    A, B, C = S.A, S.B, S.C
    n = A.shape[0]
    E = scipy.linalg.expm(A * horizon)
    y, yA = E.T @ C, E.T @ (A.T @ C)          # C e^{AT}, C A e^{AT}
    w = np.maximum(np.abs(section.W.lo), np.abs(section.W.hi))
    eye = np.eye(n)
    base = sum(w[j] * _l1_tail(A, y, eye[j]) for j in range(n) if w[j] > 0)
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


class Verifier:
    """Alg. 1 for one path, model and settings; precomputes the force bounds once."""

    def __init__(self, path: PathKinematics, model_file, settings: VerifySettings, hand=None,
                 model_name: str = "model"):
        self.path, self.s = path, settings
        un, con = model_file.unconstrained, model_file.constrained
        if un is None or con is None:
            raise InputError(f"{model_name}: verify-trajectory needs a model with both an unconstrained "
                             "and a constrained section")
        if not (math.isfinite(settings.v_hand_max) and settings.v_hand_max > 0):
            raise InputError(f"{{option}} must be a positive speed in m/s, got {settings.v_hand_max:g}", option="v_hand_max")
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
        self.tail1 = _tail_row(un, n1 * STEP_S, (1, 3))
        self.tail2 = _tail_row(con, n2 * STEP_S, (1,))
        self.fb1 = _force_bound(un, n1, (1, 3))
        self.fb2 = _force_bound(con, n2, (1,))
        self.hand = hand if settings.tracking else None
        self.monitor = HandMonitor(hand.t, hand.p, settings) if self.hand is not None else None

    def forces(self, v_r: float, u_bar: float) -> tuple[float, float]:
        """(f_tra, f_qs) [N] for robot speeds [-v_r, v_r] [m/s], hand speeds ±v_h (the hand impact
        speed, by default v_hand_max) and inputs [-u_bar, u_bar] [m/s²] (Alg. 1 lines 8–13)."""
        vh = self.v_hand_impact
        f1, f1_end = self.fb1((v_r, vh), u_bar)
        f2, f_qs = self.fb2((v_r,), u_bar)
        # after the horizons: the bound at their end plus what it can still gain (``_tail_row``)
        f1_after = f1_end + float(self.tail1 @ np.array([1.0, v_r, vh, u_bar]))
        f_qs = f_qs + float(self.tail2 @ np.array([1.0, v_r, u_bar]))
        return max(f1, f1_after, f2, f_qs), f_qs

    def standstill_forces(self) -> tuple[float, float]:
        """The smallest question any cycle with possible contact asks: the robot at rest within its
        tracking errors (speed e_vel, input (k_r/m_r) e_pos), the hand at its impact speed."""
        r = self.robot
        return self.forces(self.s.e_vel, r.k_r / r.m_r * self.s.e_pos)

    @property
    def v_hand_impact(self) -> float:
        return self.s.v_hand_max if self.s.v_hand_impact is None else self.s.v_hand_impact

    def check(self, man: Maneuver) -> CycleResult:
        try:
            return self._check(man)
        except Exception:           # anything numerical going wrong: not verified, never "safe"
            return CycleResult(False, math.nan, math.nan, math.nan, math.nan)

    def _check(self, man: Maneuver) -> CycleResult:
        s, path = self.s, self.path
        dur = man.duration
        n = max(2, int(math.ceil(dur / SAMPLE_S)) + 1)
        tau = np.linspace(0.0, dur, n)
        sig, _, _ = man.state(tau)
        c = path.cells(sig)                       # grid cell of each sample
        c0, c1 = int(c[0]), int(c[-1])
        t_abs0 = path.t0 + man.t_k                # t_k on the recording's clock (the hand's clock)
        hand_dist, fault = math.nan, None
        i_c = 0
        if self.monitor is not None:
            i_m, fault = self.monitor.at(t_abs0)
        # a maneuver the joints cannot follow is never verified; its force bounds are still computed
        # below, so that a measured collision in such a cycle can be compared with them
        infeasible = not path.joint_ratio(man) <= JOINT_TOL
        if self.monitor is not None and self.hand is not None and fault is None:   # monitor exists iff hand
            t_m, p_m = self.hand.t[i_m], self.hand.p[i_m]
            g = slice(c0, c1 + 2)                 # grid points bounding the cells passed
            d = (_segment_distance(p_m, path.cap1[g], path.cap2[g]) - path.cap_r).min(axis=1)   # (m,)
            hand_dist = float(d[0] - s.hand_radius)
            cell_gap = np.minimum(d[:-1], d[1:]) - path.inflate[c0:c1 + 1]        # per cell, lower bound
            loc = c - c0
            gap = np.minimum.reduceat(cell_gap, loc[:-1])                         # cells c_i .. c_i+1
            gap = np.minimum(gap, cell_gap[loc[1:]])
            reach = (s.hand_radius + s.hand_meas_error + s.e_pos
                     + s.v_hand_max * np.maximum(t_abs0 + tau[1:] - t_m + s.hand_latency_s, 0.0))
            touch = np.flatnonzero(gap <= reach)
            if touch.size == 0:
                if infeasible:         # t_c = t_k: NaN would read as "no interaction"
                    return CycleResult(False, math.nan, math.nan, man.t_k, hand_dist, fault, joint_limit=True)
                return CycleResult(True, 0.0, 0.0, math.nan, hand_dist, None)
            i_c = int(touch[0])
        # forces over [t_c, t_b]: bounds over every cell the maneuver passes after t_c
        ca = int(c[i_c])
        v_unit = float(path.speed_sup[ca:c1 + 1].max())          # |dp/dσ| of any body point
        a_unit = float(path.acc_sup[ca:c1 + 1].max())            # |d²p/dσ²|
        sd_max, sdd_max = man.rate_bounds(float(tau[i_c]))
        r = self.robot
        spd = v_unit * sd_max
        acc = a_unit * sd_max * sd_max + v_unit * sdd_max
        left = float(path.cum_len[c1 + 1] - path.cum_len[ca])
        v_r = spd + s.e_vel
        u_bar = acc + r.d_r / r.m_r * spd + r.k_r / r.m_r * (left + s.e_pos)
        f_tra, f_qs = self.forces(v_r, u_bar)
        ok = f_tra <= s.f_tra_lim and f_qs <= s.f_qs_lim
        if not (math.isfinite(f_tra) and math.isfinite(f_qs)) or infeasible:
            ok = False
        return CycleResult(bool(ok), f_tra, f_qs, float(man.t_k + tau[i_c]), hand_dist, fault, v_r, u_bar,
                           joint_limit=infeasible)


@dataclass
class Run:
    rows: list = field(default_factory=list)
    completed: bool = False
    completion_s: float = math.nan
    failsafe_activations: int = 0
    cycle_seconds: list = field(default_factory=list)
    hand_faults: dict = field(default_factory=dict)      # reason -> cycles
    stuck: str | None = None                              # why the run stopped early, if it did
    executed: list = field(default_factory=list)          # (t, Maneuver, CycleResult) of every verified candidate taken
    time_cap_s: float = math.nan
    joint_limit_cycles: int = 0                           # cycles whose reported maneuver the joints cannot follow


def _candidate(path: PathKinematics, t: float, sig: float, sd: float, sd1: float, dt: float) -> Maneuver:
    sig1 = sig + 0.5 * (sd + sd1) * dt
    beta, proven = path.brake_plan(sig1, sd1)
    man = Maneuver(t, sig, sd, sd1, dt, beta, path.rest_sigma(sig1), proven)
    if not proven and not man._coast and path.joint_ratio(man) > JOINT_TOL:
        # no brake within the limits was found: coast along the path to its next rest instead,
        # if the recorded motion itself is feasible there (the verification checks that)
        coast = Maneuver(t, sig, sd, sd1, dt, 1e-3, path.rest_sigma(sig1))
        if coast._coast:
            return coast
    return man


def run(path: PathKinematics, verifier: Verifier, settings: VerifySettings, time_cap_factor: float = 20.0) -> Run:
    """Check mode (as recorded) or the impact-force-limiting controller (--limit-speed).

    The controller stops when the path is done, when it is stuck (at standstill, nothing
    verifiable, and nothing new to learn: no hand track or past its end), or at the time cap
    max(20 × nominal, nominal + 10 s), which only a hand that keeps blocking the path can reach."""
    dt = settings.cycle_s
    out = Run()
    sig, sd = 0.0, (1.0 if not settings.limit_speed else 0.0)
    mode = "intended" if not settings.limit_speed else "standstill"
    stored: Maneuver | None = None
    stored_t = 0.0
    t = 0.0
    cap = max(path.T * time_cap_factor, path.T + 10.0)
    out.time_cap_s = cap
    monitor = verifier.monitor
    while t <= cap:
        if sig >= path.T - 1e-9:
            out.completed, out.completion_s = True, t
            break
        if not settings.limit_speed:
            man = _candidate(path, t, sig, 1.0, 1.0, dt)
            t0 = time.perf_counter()
            res = verifier.check(man)
            out.cycle_seconds.append(time.perf_counter() - t0)
            moving = path.interp(path.tool_speed, sig) > 1e-4
            _count(out, res)
            out.executed.append((t, man, res))
            out.rows.append(_row(t, "intended" if moving else "standstill", path, sig, 1.0, res))
            sig, t = sig + dt, t + dt
            continue
        # candidates of the intended motion, fastest first: speed up, keep, slow down
        lo, hi = path.accel_range(sig, max(sd, 1e-3), ahead=False, span=dt)   # the whole σ the ramp can reach
        up = min(1.0, sd + max(hi, 0.0) * dt)
        down = max(0.0, sd + min(lo, 0.0) * 0.5 * dt)
        chosen: Maneuver | None = None
        first: CycleResult | None = None
        for sd1 in dict.fromkeys((up, sd, down)):
            if sd1 <= 0.0 and sd <= 0.0:
                continue
            cand = _candidate(path, t, sig, sd, sd1, dt)
            t0 = time.perf_counter()
            r = verifier.check(cand)
            out.cycle_seconds.append(time.perf_counter() - t0)
            first = first or r
            if r.verified:
                chosen, first = cand, r
                break
        # at rest with no path acceleration inside the joint limits no candidate exists: not verified
        res = first if first is not None else CycleResult(False, math.nan, math.nan, t, math.nan, joint_limit=True)
        if chosen is not None:
            if mode in ("fail-safe", "standstill", "recovery") and chosen.sd1 < 1.0 - 1e-9:
                new_mode = "recovery"
            else:
                new_mode = "intended"
            stored, stored_t = chosen, t
            out.executed.append((t, chosen, res))
            sig_next, sd_next, _ = chosen.state(dt)
        else:
            if mode in ("intended", "recovery"):
                out.failsafe_activations += 1
            if stored is None:             # nothing verified yet: stay at rest
                sig_next, sd_next = sig, 0.0
            else:
                sig_next, sd_next, _ = stored.state(t + dt - stored_t)
            new_mode = "standstill" if float(sd_next) <= 1e-9 else "fail-safe"
        _count(out, res)
        out.rows.append(_row(t, new_mode, path, sig, sd, res))
        if (chosen is None and new_mode == "standstill" and sd <= 1e-9
                and (monitor is None or path.t0 + t > monitor.t_end + settings.hand_dropout_s)):
            # at rest, nothing verifiable, and every later cycle would ask the same question
            out.stuck = _why_stuck(verifier, settings, res, t, monitor is not None)
            break
        mode = new_mode
        sig, sd = float(np.minimum(sig_next, path.T)), float(sd_next)
        t += dt
    return out


def _why_stuck(verifier: Verifier, s: VerifySettings, res: CycleResult, t: float, had_track: bool) -> str:
    f_tra0, f_qs0 = verifier.standstill_forces()
    where = (f"at t = {t:.2f} s, after the hand track ended" if had_track else f"at t = {t:.2f} s")
    if f_tra0 > s.f_tra_lim or f_qs0 > s.f_qs_lim:
        return (f"nothing can be verified: even at standstill the predicted forces are f_tra = {f_tra0:.1f} N, "
                f"f_qs = {f_qs0:.1f} N against limits {s.f_tra_lim:g} N / {s.f_qs_lim:g} N (hand at ±{verifier.v_hand_impact:g} m/s, "
                f"robot within {s.e_vel:g} m/s and {s.e_pos:g} m of its path); stopped {where}")
    return (f"no motion from here can be verified: the slowest candidate predicts f_tra = {res.f_tra:.1f} N, "
            f"f_qs = {res.f_qs:.1f} N against limits {s.f_tra_lim:g} N / {s.f_qs_lim:g} N (at standstill: "
            f"{f_tra0:.1f} N / {f_qs0:.1f} N); stopped {where}")


def _count(out: Run, res: CycleResult) -> None:
    out.joint_limit_cycles += int(res.joint_limit)
    if res.hand_fault is not None:
        out.hand_faults[res.hand_fault] = out.hand_faults.get(res.hand_fault, 0) + 1


def _row(t, mode, path, sig, sd, res: CycleResult) -> dict:
    return {"t": round(t, 9), "mode": mode, "path_s": float(path.interp(path.path_len, sig)),
            "speed_mps": float(path.interp(path.tool_speed, sig) * sd), "f_tra_pred": res.f_tra,
            "f_qs_pred": res.f_qs, "t_c": res.t_c, "hand_distance_m": res.hand_distance,
            "verified": bool(res.verified), "hand_fault": res.hand_fault is not None,
            "v_r_asked": res.v_r, "u_asked": res.u_bar}
