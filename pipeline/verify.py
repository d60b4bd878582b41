"""Online verification of impact-force limits along a robot path (paper Sec. IV, Alg. 1).

The robot follows a recorded path q(σ), σ the recorded time, at path speed σ' ∈ [0, 1]
(1 = as recorded). Every maneuver is path-consistent: only σ' changes.

Each control cycle [t_k, t_k+1]:

1. Candidate: the next cycle of the intended motion (σ' ramping towards 1 within the
   joint acceleration limits), then a fail-safe maneuver from t_k+1 that brakes along the
   path, as hard as the joint acceleration limits allow, to standstill at t_b.
2. Occupancy: the hand is a ball around its last Vicon position whose radius grows with
   v_max (ISO 13855: 2 m/s) over the time since that measurement, plus the measurement
   error and a hand radius. The robot is a chain of capsules, sampled every 5 ms along the
   maneuver, each sample interval inflated by the largest distance any point of the link
   can travel in it (for a rigid link, at most that of an end point). t_c is the start of the
   first interval in which the two may touch; none: no interaction, verified. Without
   tracking, t_c = t_k.
3. Forces (Alg. 1, lines 3–13): robot collision speeds proj(ẋ_r([t_c, t_b])) = the largest
   speed of any robot point on [t_c, t_b] plus the velocity tracking error; inputs
   U = proj(u([t_c, t_b])) with |u| <= |ẍ_d| + (d_r/m_r)|ẋ_d| + (k_r/m_r)(path length left
   after t_c + position tracking error); hand speeds [-v_max, v_max]; reachable forces of both
   models over their horizons; verified iff f_tra <= f_tra,lim and f_qs <= f_qs,lim.
   Any numerical failure (NaN, an exception) counts as not verified.
4. Execute the candidate when verified. Otherwise the previously verified fail-safe
   maneuver runs on; from it (or from standstill) a recovery, the same candidate shape,
   is tried every cycle and taken as soon as it is verified.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline

from nmrf.conventions import CYCLE_S_DEFAULT, STEP_S, TRACKING_ERROR_DEFAULT, V_HAND_MAX_MPS_DEFAULT
from nmrf.models.lwa4p import LWA4P
from nmrf.reach import ExactBoxSupport, SymmetricForceBound

SAMPLE_S = 0.005        # maneuver sampling for occupancy [s]
GRID_S = 0.002          # path grid (in recorded time) for precomputed kinematics [s]
BETA_MAX = 50.0         # cap on the path deceleration [1/s] where the path barely moves the joints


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


class PathKinematics:
    """The recorded path with kinematics precomputed on a fine grid of σ (recorded time)."""

    def __init__(self, t: np.ndarray, q: np.ndarray, arm: LWA4P):
        self.t0 = float(t[0])
        sig = t - t[0]
        self.T = float(sig[-1])
        spline = CubicSpline(sig, q, axis=0, bc_type="clamped")
        self.spline = spline
        n = int(math.ceil(self.T / GRID_S)) + 1
        self.sg = np.linspace(0.0, self.T, n)
        self.h = self.sg[1] - self.sg[0] if n > 1 else 1.0
        self.q = spline(self.sg)
        self.dq = spline(self.sg, 1)            # dq/dσ
        self.ddq = spline(self.sg, 2)
        self.P = arm.points(self.q)             # (n, 8, 3)
        dP = np.gradient(self.P, self.h, axis=0)
        ddP = np.gradient(dP, self.h, axis=0)
        self.point_speed = np.linalg.norm(dP, axis=2).max(axis=1)      # max over robot points, per unit σ'
        self.point_acc = np.linalg.norm(ddP, axis=2).max(axis=1)
        self.tool_speed = np.linalg.norm(dP[:, 7], axis=1)
        seg = np.linalg.norm(np.diff(self.P[:, 7], axis=0), axis=1)
        self.path_len = np.concatenate([[0.0], np.cumsum(seg)])     # m travelled by the tool point
        self.arm = arm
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

    def _idx(self, sig):
        x = np.clip(np.asarray(sig, dtype=float) / self.h, 0.0, self.sg.size - 1.000001)
        i = np.floor(x).astype(int)
        return i, x - i

    def interp(self, arr, sig):
        i, w = self._idx(sig)
        w = w.reshape(w.shape + (1,) * (arr.ndim - 1))
        return arr[i] * (1 - w) + arr[i + 1] * w

    def accel_range(self, sig: float, sdot: float, ahead: bool) -> tuple[float, float]:
        """Feasible path accelerations σ'' [1/s] with every joint within its acceleration limit,
        q'' = q'(σ) σ'' + q''(σ) σ'^2, for every path speed in [0, sdot] and, with ``ahead``, at
        every point of the next 0.5 s of path (braking runs that far)."""
        i = min(int(sig / self.h), self.sg.size - 1)
        j = min(self.sg.size, i + (self.window if ahead else 2))
        d1, d2 = self.dq[i:j], self.ddq[i:j] * sdot * sdot
        a = self.qdd_max
        lo, hi = -np.inf, np.inf
        moving = np.abs(d1) > 1e-9
        if np.any(moving):
            with np.errstate(divide="ignore", invalid="ignore"):
                # speed sdot:  -a <= d1 x + d2 <= a ;  speed 0:  -a <= d1 x <= a
                c1, c2 = (-a - d2) / d1, (a - d2) / d1
                c3, c4 = -a / d1, a / d1
            lows = np.where(moving, np.maximum(np.minimum(c1, c2), np.minimum(c3, c4)), -np.inf)
            highs = np.where(moving, np.minimum(np.maximum(c1, c2), np.maximum(c3, c4)), np.inf)
            lo, hi = float(lows.max()), float(highs.min())
        return max(lo, -BETA_MAX), min(hi, BETA_MAX)

    def brake_rate(self, sig: float, sdot: float) -> float:
        """Constant path deceleration β > 0 [1/s] within the joint acceleration limits along the
        braking distance (checked at the speeds the braking itself leaves: σ'^2 = sdot^2 - 2βΔσ)."""
        lo, _ = self.accel_range(sig, sdot, ahead=False)
        beta = -lo if lo < 0 else 0.0
        for _ in range(3):
            if beta <= 1e-3:
                return 1e-3
            i = min(int(sig / self.h), self.sg.size - 1)
            j = min(self.sg.size, i + int(math.ceil(sdot * sdot / (2 * beta) / self.h)) + 2)
            ds = self.sg[i:j] - self.sg[i]
            sd2 = np.maximum(sdot * sdot - 2 * beta * ds, 0.0)[:, None]
            d1, d2 = self.dq[i:j], self.ddq[i:j] * sd2
            a = self.qdd_max
            # braking σ'' = -β: -a <= -β d1 + d2 <= a, i.e. β <= (a + sign(d1) d2) / |d1|; at σ' -> 0: β <= a / |d1|
            with np.errstate(divide="ignore", invalid="ignore"):
                need = np.where(np.abs(d1) > 1e-9, np.minimum((a + np.sign(d1) * d2) / np.abs(d1),
                                                               a / np.abs(d1)), np.inf)
            b_new = max(float(np.min(need)), 0.0)
            if b_new >= beta * (1 - 1e-9):
                break
            beta = b_new
        return float(min(max(beta, 1e-3), BETA_MAX))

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
    hand_distance: float  # m, NaN without tracking


class Verifier:
    """Alg. 1 for one path, model and settings; precomputes the force bounds once."""

    def __init__(self, path: PathKinematics, model_file, settings: VerifySettings, hand=None):
        self.path, self.s = path, settings
        un, con = model_file.unconstrained, model_file.constrained
        if un is None or con is None:
            from nmrf.errors import InputError
            raise InputError("verify-trajectory needs a model with both an unconstrained and a constrained section")
        alg = ExactBoxSupport()
        self.robot = model_file.robot
        k1 = alg.kernel(un.system(), un.W, STEP_S, int(round(un.horizon_s / STEP_S)))
        k2 = alg.kernel(con.system(), con.W, STEP_S, int(round(con.horizon_s / STEP_S)))
        self.fb1 = SymmetricForceBound(k1, un.V, (1, 3))
        self.fb2 = SymmetricForceBound(k2, con.V, (1,))
        self.radii = np.asarray(path.arm.radii)[1:]          # 6 moving capsules; the base column stays
        self.hand = hand if settings.tracking else None

    def _hand_at(self, t_abs: float):
        if self.hand is None:
            return None
        i = int(np.searchsorted(self.hand.t, t_abs, side="right")) - 1
        if i < 0:
            return None
        return self.hand.t[i], self.hand.p[i]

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
        sig, sd, sdd = man.state(tau)
        t_abs0 = path.t0 + man.t_k                 # wall-clock of t_k on the trajectory's clock
        # the hand lives on the wall clock of the recording: t_k since the start of the trajectory
        meas = self._hand_at(t_abs0) if self.hand is not None else None
        hand_dist = math.nan
        i_c = 0
        gi, gw = path._idx(sig)                   # one grid lookup serves every interpolated table

        def at(arr):
            w = gw.reshape(gw.shape + (1,) * (arr.ndim - 1))
            return arr[gi] * (1 - w) + arr[gi + 1] * w
        if meas is not None:
            t_m, p_m = meas
            P = at(path.P)[:, 1:, :]                              # (n, 7, 3): frames 1..6 and the tool
            d = _segment_distance(p_m, P[:, :-1], P[:, 1:]) - self.radii[None, :]   # (n, 6)
            hand_dist = float(d[0].min() - s.hand_radius)
            move = np.linalg.norm(np.diff(P, axis=0), axis=2)    # (n-1, 7) how far each point moves
            sweep = np.maximum(move[:, :-1], move[:, 1:]) * 1.01 + 0.001
            gap = np.minimum(d[:-1], d[1:]) - sweep               # (n-1, 7) lower bound in each interval
            t_end = t_abs0 + tau[1:]
            reach = s.hand_radius + s.hand_meas_error + s.v_hand_max * np.maximum(t_end - t_m, 0.0)
            touch = np.flatnonzero(gap.min(axis=1) <= reach)
            if touch.size == 0:
                return CycleResult(True, 0.0, 0.0, math.nan, hand_dist)
            i_c = int(touch[0])
        # forces over [t_c, t_b]
        speed = at(path.point_speed)[i_c:]
        spd = speed * sd[i_c:]
        acc = at(path.point_acc)[i_c:] * sd[i_c:] ** 2 + speed * np.abs(sdd[i_c:])
        v_r = float(spd.max()) * 1.01 + s.e_vel
        plen = at(path.path_len)
        left = float(plen[-1] - plen[i_c])
        r = self.robot
        u_bar = float(acc.max()) * 1.01 + r.d_r / r.m_r * float(spd.max()) * 1.01 + r.k_r / r.m_r * (left + s.e_pos)
        f1, _ = self.fb1((v_r, s.v_hand_max), u_bar)
        f2, f_qs = self.fb2((v_r,), u_bar)
        f_tra = max(f1, f2)
        ok = f_tra <= s.f_tra_lim and f_qs <= s.f_qs_lim
        if not (math.isfinite(f_tra) and math.isfinite(f_qs)):
            ok = False
        return CycleResult(bool(ok), f_tra, f_qs, float(man.t_k + tau[i_c]), hand_dist)


@dataclass
class Run:
    rows: list = field(default_factory=list)
    completed: bool = False
    completion_s: float = math.nan
    failsafe_activations: int = 0
    cycle_seconds: list = field(default_factory=list)


def _candidate(path: PathKinematics, t: float, sig: float, sd: float, sd1: float, dt: float) -> Maneuver:
    sig1 = sig + 0.5 * (sd + sd1) * dt
    return Maneuver(t, sig, sd, sd1, dt, path.brake_rate(sig1, sd1), path.rest_sigma(sig1))


def run(path: PathKinematics, verifier: Verifier, settings: VerifySettings, time_cap_factor: float = 20.0) -> Run:
    """Check mode (as recorded) or the impact-force-limiting controller (--limit-speed)."""
    dt = settings.cycle_s
    out = Run()
    sig, sd = 0.0, (1.0 if not settings.limit_speed else 0.0)
    mode = "intended" if not settings.limit_speed else "standstill"
    stored: Maneuver | None = None
    stored_t = 0.0
    t = 0.0
    cap = max(path.T * time_cap_factor, path.T + 10.0)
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
            out.rows.append(_row(t, "intended" if moving else "standstill", path, sig, 1.0, res))
            sig, t = sig + dt, t + dt
            continue
        # candidates of the intended motion, fastest first: speed up, keep, slow down
        lo, hi = path.accel_range(sig, max(sd, 1e-3), ahead=False)
        up = min(1.0, sd + max(hi, 0.0) * dt)
        down = max(0.0, sd + min(lo, 0.0) * 0.5 * dt)
        chosen, res = None, None
        for sd1 in dict.fromkeys((up, sd, down)):
            if sd1 <= 0.0 and sd <= 0.0:
                continue
            cand = _candidate(path, t, sig, sd, sd1, dt)
            t0 = time.perf_counter()
            r = verifier.check(cand)
            out.cycle_seconds.append(time.perf_counter() - t0)
            res = res or r
            if r.verified:
                chosen, res = cand, r
                break
        if chosen is not None:
            if mode in ("fail-safe", "standstill", "recovery") and chosen.sd1 < 1.0 - 1e-9:
                new_mode = "recovery"
            else:
                new_mode = "intended"
            stored, stored_t = chosen, t
            sig_next, sd_next, _ = chosen.state(dt)
        else:
            if mode in ("intended", "recovery"):
                out.failsafe_activations += 1
            if stored is None:             # nothing verified yet: stay at rest
                sig_next, sd_next = sig, 0.0
            else:
                sig_next, sd_next, _ = stored.state(t + dt - stored_t)
            new_mode = "standstill" if float(sd_next) <= 1e-9 else "fail-safe"
        out.rows.append(_row(t, new_mode, path, sig, sd, res))
        mode = new_mode
        sig, sd = float(np.minimum(sig_next, path.T)), float(sd_next)
        t += dt
    return out


def _row(t, mode, path, sig, sd, res: CycleResult) -> dict:
    return {"t": round(t, 9), "mode": mode, "path_s": float(path.interp(path.path_len, sig)),
            "speed_mps": float(path.interp(path.tool_speed, sig) * sd), "f_tra_pred": res.f_tra,
            "f_qs_pred": res.f_qs, "t_c": res.t_c, "hand_distance_m": res.hand_distance,
            "verified": bool(res.verified)}

