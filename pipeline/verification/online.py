"""Online verification inside a control loop: ``OnlineVerifier`` and its per-cycle ``Decision``.

Why a streaming object: the paper's method runs in the robot's controller. Every cycle it gets
what the sensors delivered since the last one (hand frames, at any rate, possibly faulty) and
must return the next joint command: the intended motion if its fail-safe maneuver is verified,
else the fail-safe verified before. ``verify-trajectory`` replays a recording through exactly
this object (``loop.run``), so what the command reports is what a controller would have done.

Example (the sample recording's path; a hand resting 0.8 m beside the base, tracked at 100 Hz)::

    from collections import Counter
    from pathlib import Path
    import nmrf
    from nmrf.pipeline.recordings.trajectory import read_trajectory

    tr = read_trajectory(Path("datasets/sample/lwa4p_runs.mcap"))      # the desired path
    robot, model = nmrf.load_robot("lwa4p"), nmrf.load_model("paper")
    v = nmrf.OnlineVerifier(robot, model, tr.t, tr.q, f_tra_lim=220.0, f_qs_lim=140.0)
    t, reasons = float(tr.t[0]), Counter()
    while True:
        v.hand(t, (0.8, -0.6, 0.5))      # each hand frame as it arrives
        d = v.step(t)                    # one 10 ms cycle; d.q, d.qd: the setpoint for t + 0.01 s
        if d.mode == "done":
            break
        reasons[d.reason] += 1
        t += 0.01
    print(f"done after {t - tr.t[0]:.2f} s (path {tr.t[-1] - tr.t[0]:.2f} s):", dict(reasons))

prints ``done after 19.69 s (path 18.28 s): {'no_interaction': 1351, 'forces_within_limits': 566,
'f_tra_over_limit': 24, 'joint_limits': 28}``.

A controller that must stop for reasons of its own (a collision its force sensor detected) calls
``hold`` instead of ``step`` until the reason is gone: the verified fail-safe in force brakes the
robot along the path (``at_rest`` says when it has stopped), and the next ``step`` resumes there.

Reasons (``Decision.reason``, the ``reason`` column of verification.csv), a closed set:

``no_interaction``   verified: no contact possible before the maneuver ends (t_c empty)
``forces_within_limits``  verified: contact possible from t_c, both bounds within the limits
``f_tra_over_limit`` refused: the transient bound exceeds its limit
``f_qs_over_limit``  refused: the quasi-static bound exceeds its limit (f_tra within its own)
``hand_fault``       refused on force in a cycle whose hand track was faulty (verified as
                     without tracking, t_c = t_k)
``joint_limits``     refused: the maneuver needs more than the joint speed/acceleration limits
``numerical``        refused: a bound could not be computed (NaN, solver failure)
``standstill``       refused: at rest, and no motion along the path starts within the joint limits
``new_path``         refused: the fail-safe runs out before the robot changes to a new path
``hold``             not asked: the caller holds the robot (``hold``), the fail-safe runs out
``done``             the path is complete; the robot holds its end (nothing is asked)

For force refusals ``dominant_term`` names the term of the bound that contributes most to the
force over its limit (``constant``: the model's sets W and V; ``robot_speed``; ``hand_speed``;
``input``; see ``Verifier.terms``) and ``dominant_share`` its share of that force.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from nmrf.errors import InputError

from .hand import HandMonitor
from .maneuver import Maneuver, _candidate
from .path import PathKinematics
from .settings import VerifySettings
from .verifier import CycleResult, Verifier

#: the closed set of cycle reasons (module docstring)
REASONS = ("no_interaction", "forces_within_limits", "f_tra_over_limit", "f_qs_over_limit", "hand_fault",
           "joint_limits", "numerical", "standstill", "new_path", "hold", "done")
#: at rest with the full ramp refused, how many smaller ramps (halving the target path speed) a
#: cycle tries at most (``OnlineVerifier._smaller_ramp``)
SMALLER_RAMPS = 4
#: Decision.mode values; verification.csv writes ``failsafe`` as ``fail-safe``
MODES = ("intended", "failsafe", "recovery", "standstill", "done")
_CSV_MODE = {"failsafe": "fail-safe"}


@dataclass(frozen=True)
class Decision:
    """The outcome of one control cycle [t_s, t_s + cycle_s].

    ``q`` [rad] and ``qd`` [rad/s] are the joint setpoint for the end of the cycle (t_s + cycle_s):
    the intended motion if it was verified, else the fail-safe maneuver verified before (or rest).
    ``path_s`` [s] is where on the path that setpoint lies (a time on the path's clock) and
    ``path_speed`` [1] the path speed σ' there (1 = as planned). ``f_tra_N``, ``f_qs_N`` [N] and
    ``t_c_s`` [s on the hand's clock, NaN: no contact possible] belong to the maneuver that was
    checked; ``reason`` is one of ``REASONS``. The remaining fields are the cycle's row of
    verification.csv (``row()``), which describe the state at t_s."""

    t_s: float
    mode: str
    verified: bool
    reason: str
    path_s: float
    path_speed: float
    q: tuple[float, ...]
    qd: tuple[float, ...]
    f_tra_N: float
    f_qs_N: float
    t_c_s: float
    hand_fault: str | None = None
    hand_distance_m: float = math.nan
    dominant_term: str = ""
    dominant_share: float = math.nan
    v_r_mps: float = math.nan
    u_bar_mps2: float = math.nan
    t_rel_s: float = 0.0                 # t_s since the run began
    tool_path_m: float = math.nan        # m travelled by the tool along the path at t_s
    tool_speed_mps: float = math.nan     # tool speed at t_s
    csv_mode: str = ""                   # mode of the csv row (the mode the cycle ends in)
    t_c_rel_s: float = math.nan

    def row(self) -> dict[str, Any]:
        """The cycle's row of verification.csv (plus the bounds asked, for the model-domain report)."""
        return {"t": round(self.t_rel_s, 9), "mode": self.csv_mode, "path_s": self.tool_path_m,
                "speed_mps": self.tool_speed_mps, "f_tra_pred": self.f_tra_N, "f_qs_pred": self.f_qs_N,
                "t_c": self.t_c_rel_s, "hand_distance_m": self.hand_distance_m, "verified": bool(self.verified),
                "dominant_term": self.dominant_term, "dominant_share": self.dominant_share,
                "reason": self.reason, "hand_fault": self.hand_fault is not None,
                "v_r_asked": self.v_r_mps, "u_asked": self.u_bar_mps2}

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def _of(cls, **fields: Any) -> Decision:
        """The Decision of these fields, every one of them given: the instance ``__init__`` builds,
        without its cost (a frozen dataclass's ``__init__`` sets each of the 22 fields through
        ``object.__setattr__``: 5 µs of a cycle's 100)."""
        d = object.__new__(cls)
        d.__dict__.update(fields)
        return d


def _validate_path(path_t, path_q, robot, what: str = "path") -> tuple[np.ndarray, np.ndarray]:
    try:
        t = np.asarray(path_t, dtype=float)
        q = np.asarray(path_q, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{{option}}: {what} times and joint positions must be numbers", option="path") from None
    n = robot.n_joints
    if t.ndim != 1 or t.size < 2:
        raise InputError(f"{{option}}: {what} needs at least 2 time stamps in a 1-D array, got shape {t.shape}",
                         option="path_t")
    if q.ndim == 1 and n == 1:
        q = q[:, None]
    if q.shape != (t.size, n):
        raise InputError(f"{{option}}: {what} joint positions must have shape ({t.size}, {n}) for "
                         f"{robot.name}, got {q.shape}", option="path_q")
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise InputError(f"{{option}}: {what} time {i} is not finite", option="path_t")
    if not np.all(np.isfinite(q)):
        i, j = np.argwhere(~np.isfinite(q))[0]
        raise InputError(f"{{option}}: {what} sample {i}, joint {j + 1} is not finite", option="path_q")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise InputError(f"{{option}}: {what} times must increase strictly; time {i} ({t[i]:g} s) follows "
                         f"{t[i - 1]:g} s", option="path_t")
    lo, hi = np.asarray(robot.q_min, dtype=float), np.asarray(robot.q_max, dtype=float)
    over = (q < lo - 1e-6) | (q > hi + 1e-6)
    if np.any(over):
        i, j = np.argwhere(over)[0]
        raise InputError(f"{{option}}: {what} sample {i} (t = {t[i]:g} s) puts joint {j + 1} at {q[i, j]:.4g} "
                         f"outside its limits [{lo[j]:.4g}, {hi[j]:.4g}]", option="path_q")
    return t, q


def _connection(q_from: np.ndarray, q_to: np.ndarray, robot, share: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """A rest-to-rest joint move from q_from to q_to (minimum-jerk timing) within ``share`` × the
    joint speed and acceleration limits; the straight line stays inside the joint-limit box (a box
    is convex). Returns (t from 0, q) sampled at 100 Hz, or empty arrays when already there."""
    d = np.abs(q_to - q_from)
    if float(d.max(initial=0.0)) < 1e-9:
        return np.zeros(0), np.zeros((0, q_from.size))
    vmax = share * np.asarray(robot.qd_max, dtype=float)
    amax = share * np.asarray(robot.qdd_max, dtype=float)
    # minimum jerk: peak speed 1.875 d/T, peak acceleration 5.7735 d/T²
    T = float(max(np.max(1.875 * d / vmax), np.max(np.sqrt(5.7735 * d / amax)), 0.1))
    n = max(int(math.ceil(T / 0.01)), 10) + 1
    tau = np.linspace(0.0, 1.0, n)
    s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
    return tau * T, q_from + s[:, None] * (q_to - q_from)


class OnlineVerifier:
    """Alg. 1 in a control loop: feed hand frames with ``hand``, call ``step`` once per cycle.

    Parameters
    ----------
    robot : SerialRobot
        The arm with its tool (``nmrf.load_robot``).
    model : ModelFile or str
        Collision models with both sections (``nmrf.load_model``, or a name/path for it).
    path_t, path_q : array_like
        The desired path: strictly increasing times (K,) [s] and joint positions (K, n) [rad]
        within the joint limits, starting and ending at rest. All times, ``hand`` and ``step``
        stamps included, are seconds on this clock.
    f_tra_lim, f_qs_lim : float
        Transient and quasi-static force limits [N].
    cycle_s : float
        Control cycle [s].
    limit_speed : bool
        True: the impact-force-limiting controller (the path speed is chosen per cycle); False:
        check the path as planned (every cycle runs at σ' = 1, verified or not).
    tracking : bool
        Use hand frames (``hand``); False: contact possible at every cycle (t_c = t_k).
    v_hand_max, hand_latency, hand_impact_speed, tracking_error :
        As the options of ``nmrf verify-trajectory`` (m/s; s; m/s as a number V for [-V, V], or a
        pair (lo, hi); (m, m/s)).
    model_name : str
        Name used in messages.

    Raises
    ------
    InputError
        A path with NaN, non-increasing times, samples outside the joint limits, a start or end in
        motion; a model without both sections; settings out of range.
    """

    def __init__(self, robot, model, path_t, path_q, *, f_tra_lim: float, f_qs_lim: float,
                 cycle_s: float | None = None, limit_speed: bool = True, tracking: bool = True,
                 v_hand_max: float | None = None, hand_latency: float = 0.0,
                 hand_impact_speed: float | tuple[float, float] | None = None,
                 tracking_error: tuple[float, float] | None = None, model_name: str | None = None,
                 source: str = "path"):
        from nmrf.limits import CYCLE_S

        from ...models import modelfile
        s = VerifySettings()
        cycle_s = s.cycle_s if cycle_s is None else float(cycle_s)
        if not (math.isfinite(cycle_s) and CYCLE_S[0] <= cycle_s <= CYCLE_S[1]):
            raise InputError(f"{{option}} must lie between {CYCLE_S[0]:g} and {CYCLE_S[1]:g} s, got {cycle_s:g}",
                             option="cycle")
        for name, val in (("f_tra_lim", f_tra_lim), ("f_qs_lim", f_qs_lim)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise InputError(f"{{option}} must be a force >= 0 in N, got {val!r}", option=name)
        v_max = s.v_hand_max if v_hand_max is None else float(v_hand_max)
        e_pos, e_vel = (s.e_pos, s.e_vel) if tracking_error is None else (float(x) for x in tracking_error)
        if not all(math.isfinite(x) and x >= 0 for x in (e_pos, e_vel)):
            raise InputError(f"{{option}} values must be finite and non-negative, got {tracking_error!r}",
                             option="tracking_error")
        if hand_impact_speed is None:
            v_imp = None
        elif isinstance(hand_impact_speed, (tuple, list)):
            v_imp = max(abs(float(x)) for x in hand_impact_speed)
        else:
            v_imp = abs(float(hand_impact_speed))
        if isinstance(model, str):
            model_name = model_name or model
            model = modelfile.load(model)
        self.settings = VerifySettings(cycle_s=cycle_s, v_hand_max=v_max, tracking=bool(tracking), e_pos=e_pos,
                                       e_vel=e_vel, f_tra_lim=float(f_tra_lim), f_qs_lim=float(f_qs_lim),
                                       limit_speed=bool(limit_speed), v_hand_impact=v_imp,
                                       hand_latency_s=float(hand_latency))
        t, q = _validate_path(path_t, path_q, robot)
        path = PathKinematics(t, q, robot, source)
        verifier = Verifier(path, model, self.settings, None, model_name=model_name or "model")
        self._init(path, verifier, robot)

    @classmethod
    def from_parts(cls, path: PathKinematics, verifier: Verifier, settings: VerifySettings) -> OnlineVerifier:
        """An online verifier over an existing path and verifier (``loop.run``)."""
        self = object.__new__(cls)
        self.settings = settings
        self._init(path, verifier, path.arm, streaming=verifier.monitor is not None)
        return self

    def _init(self, path: PathKinematics, verifier: Verifier, robot, streaming: bool = True) -> None:
        s = self.settings
        self.robot = robot
        self.path = path
        self.verifier = verifier.for_path(path)         # its own copy: the monitor below is this run's
        self.monitor = HandMonitor(s) if (s.tracking and streaming) else None
        self.verifier.monitor = self.monitor
        self.t_run0: float | None = None        # t_s of the first step
        self._t_prev: float | None = None
        self._sig = 0.0
        self._sd = 1.0 if not s.limit_speed else 0.0
        self._mode = "intended" if not s.limit_speed else "standstill"
        self._exec: tuple[Maneuver, float] | None = None      # maneuver in force and its start t_s
        self._pending: PathKinematics | None = None           # a new path waiting for the robot to rest
        self.failsafe_activations = 0
        self.completed = False
        self.completion_s = math.nan
        #: the last step was at rest, verified nothing, and no motion was possible or verified
        self.refused_at_rest = False
        self.last_result: CycleResult | None = None
        #: the maneuver taken in the last step (the verified candidate; in check mode the one run)
        self.last_maneuver: Maneuver | None = None

    # ---- inputs
    def hand(self, t_s: float, xyz) -> None:
        """One hand frame as it arrives: stamp t_s [s] (when it was measured, on the path's clock)
        and position xyz (3,) [m] in the robot's base frame. Faulty frames (NaN, backward stamps,
        jumps) are allowed: the monitor turns them into hand faults. Ignored without tracking."""
        if self.monitor is not None:
            self.monitor.push(t_s, xyz)

    def new_path(self, t_s: float, path_t, path_q) -> None:
        """A new desired path while running (a new goal). The robot runs out its current fail-safe
        maneuver (or stays at rest), moves to the new path's start by a rest-to-rest joint move within
        half the joint limits, and then follows the new path as soon as a maneuver onto it is
        verified. A path with samples outside the joint limits (so that its start cannot be reached
        within them), NaN or non-increasing times is refused (InputError) and the current path stays."""
        if not self.settings.limit_speed:
            raise InputError("{option}: a new path needs the speed-limiting controller (limit_speed=True); "
                             "check mode checks one path as planned", option="new_path")
        t, q = _validate_path(path_t, path_q, self.robot, "new path")
        # where the robot comes to rest: the end of the maneuver in force, else where it is
        if self._exec is not None:
            man, _ = self._exec
            sig_stop = float(man.state(man.duration)[0])
        else:
            sig_stop = self._sig
        q_stop = self.path.spline(min(sig_stop, self.path.T))
        ct, cq = _connection(np.asarray(q_stop, dtype=float), q[0], self.robot)
        if ct.size:
            t_all = np.concatenate([t[0] - ct[-1] - 0.0 + ct[:-1], t])
            q_all = np.concatenate([cq[:-1], q])
        else:
            t_all, q_all = t, q
        self._pending = PathKinematics(t_all, q_all, self.robot, "new path")

    def terms(self, v_r: float, u_bar: float) -> dict[str, dict[str, float]]:
        """What the model's sets, robot speed, hand speed and input contribute to f_tra and f_qs [N]
        for a cycle's ``v_r_mps`` and ``u_bar_mps2`` (``Verifier.terms``)."""
        return self.verifier.terms(v_r, u_bar)

    # ---- the maneuver in force, and holding it
    @property
    def maneuver_in_force(self) -> tuple[Maneuver, float] | None:
        """The maneuver the robot is following and the t_s [s] it started at: the last verified
        candidate (its fail-safe brakes along the path to rest), in check mode the one run; None
        before the robot first moved (and once the path is done)."""
        return self._exec

    def at_rest(self, t_s: float) -> bool:
        """Whether the commanded motion is at rest at t_s [s]: the maneuver in force has come to a
        stop there (or there is none). With ``hold`` this says when a brake has ended."""
        ex = self._exec
        if ex is None:
            return True
        man, t0 = ex
        return man.at(float(t_s) - t0)[1] <= 1e-9

    def hold(self, t_s: float) -> Decision:
        """One control cycle starting at t_s [s] in which the intended motion is not asked for:
        the maneuver in force runs on, so its verified fail-safe brakes the robot along the path
        to rest and keeps it there (``mode`` ``failsafe`` while braking, then ``standstill``;
        ``reason`` ``hold``; nothing is verified, the bounds are NaN). For a controller's own
        reasons to stop, e.g. a detected collision: call ``hold`` every cycle until the reason is
        gone (``at_rest`` says when the brake has ended), then ``step`` again, which resumes from
        where the brake brought the robot. Needs the speed-limiting controller (check mode runs
        the path as planned); hand frames may keep arriving (``hand``). Like ``step``: stamps must
        increase; a path that is done gives a ``done`` decision."""
        if not self.settings.limit_speed:
            raise InputError("{option}: holding needs the speed-limiting controller (limit_speed=True); "
                             "check mode checks one path as planned", option="hold")
        t = self._advance(t_s)
        t_s = float(t_s)
        if self._sig >= self.path.T - 1e-9 and self._pending is None:
            return self._done(t_s, t)
        self.last_maneuver = None
        if self._mode in ("intended", "recovery"):
            self.failsafe_activations += 1
        mode = "standstill" if self.at_rest(t_s + self.settings.cycle_s) else "failsafe"
        self._mode = mode
        self.refused_at_rest = False
        res = CycleResult(False, math.nan, math.nan, math.nan, math.nan)
        return self._finish(t_s, t, mode, False, res, reason="hold")

    # ---- one cycle
    def _advance(self, t_s: float) -> float:
        """Check a cycle's stamp and move the state to it (where the maneuver in force has brought
        the robot; a pending path taken over at rest); returns t_s since the first cycle [s]."""
        t_s = float(t_s)
        if not math.isfinite(t_s) or (self._t_prev is not None and t_s <= self._t_prev):
            raise InputError(f"{{option}}: step times must be finite and increase, got {t_s!r}"
                             + (f" after {self._t_prev!r}" if self._t_prev is not None else ""), option="t_s")
        s = self.settings
        if self.t_run0 is None:
            self.t_run0 = t_s
        if not s.limit_speed:                     # check mode: the path runs as planned
            self._sig, self._sd = min(max(t_s - self.path.t0, 0.0), self.path.T), 1.0
        elif self._exec is not None:              # where the maneuver in force has brought the robot
            man, t0 = self._exec
            sig, sd = man.at(t_s - t0)
            self._sig, self._sd = min(sig, self.path.T), sd
        else:
            self._sd = 0.0
        self._t_prev = t_s
        if self._pending is not None and self._sd <= 1e-9:
            self._switch_path()
        return t_s - self.t_run0

    def _done(self, t_s: float, t: float) -> Decision:
        sig = self._sig
        self.last_maneuver = None
        self.completed, self.completion_s = True, t if not self.completed else self.completion_s
        self._exec = None
        self.refused_at_rest = False
        return self._decision(t_s, t, "done", True, "done", None, sig, 0.0, sig, 0.0)

    def step(self, t_s: float) -> Decision:
        """One control cycle starting at t_s [s]: the decision and the joint setpoint for t_s + cycle_s."""
        t = self._advance(t_s)
        t_s = float(t_s)
        s, dt = self.settings, self.settings.cycle_s
        path, sig, sd = self.path, self._sig, self._sd
        if sig >= path.T - 1e-9 and self._pending is None:
            return self._done(t_s, t)
        if not s.limit_speed:
            return self._check_mode(t_s, t)
        if self._pending is not None:             # the fail-safe runs out before the change of path
            self.last_maneuver = None
            return self._run_out(t_s, t)
        lo, hi = path.accel_range(sig, max(sd, 1e-3), span=dt)
        up = min(1.0, sd + max(hi, 0.0) * dt)
        down = max(0.0, sd + min(lo, 0.0) * 0.5 * dt)
        chosen: Maneuver | None = None
        first: CycleResult | None = None
        res: CycleResult | None = None
        reason: str | None = None
        hand, asked = None, False       # the hand as this cycle sees it, asked with the first check
        for sd1 in dict.fromkeys((up, sd, down)):
            if sd1 <= 0.0 and sd <= 0.0:
                continue
            try:
                cand = _candidate(path, t, sig, sd, sd1, dt)
            except Exception:          # planning failed (numerics): not verified, the fail-safe runs on
                r = CycleResult(False, math.nan, math.nan, math.nan, math.nan)
                first = first or r
                continue
            if not asked:
                hand, asked = self._hand_at(t_s), True
            r = self.verifier.check(cand, t_s, hand)
            first = first or r
            if r.verified:
                chosen, res = cand, r
                break
        if chosen is None and sd <= 1e-9 and up > 0.0:
            chosen, res = self._smaller_ramp(t, t_s, sig, sd, up, hand)
        if res is None:
            res = first
        if res is None:       # at rest with no path acceleration inside the joint limits: no candidate
            res = CycleResult(False, math.nan, math.nan, t, math.nan, joint_limit=True)
            reason = "standstill"
        self.last_maneuver = chosen
        mode = self._mode
        if chosen is not None:
            new_mode = "recovery" if mode in ("failsafe", "standstill", "recovery") and chosen.sd1 < 1.0 - 1e-9 \
                else "intended"
            self._exec = (chosen, t_s)
        else:
            if mode in ("intended", "recovery"):
                self.failsafe_activations += 1
            if self._exec is None:
                new_mode = "standstill"
            else:
                man, t0 = self._exec
                new_mode = "standstill" if man.at(t_s + dt - t0)[1] <= 1e-9 else "failsafe"
        self.refused_at_rest = chosen is None and new_mode == "standstill" and sd <= 1e-9
        self._mode = new_mode
        return self._finish(t_s, t, new_mode, chosen is not None, res, reason)

    def _hand_at(self, t_s: float) -> tuple | None:
        """The hand as this cycle sees it (``Verifier.hand_at``), for the check of every candidate;
        None also if the monitor fails, so that each check asks it and is refused on its own. Asked
        only by a cycle that checks something, as each check asked it before (the monitor's
        verdict on a frame stamped ahead of the robot's clock depends on the cycle asking)."""
        try:
            return self.verifier.hand_at(t_s)
        except Exception:
            return None

    def _smaller_ramp(self, t: float, t_s: float, sig: float, sd: float,
                      up: float, hand: tuple | None = None) -> tuple[Maneuver | None, CycleResult | None]:
        """At rest with the full ramp ``up`` refused (joint limits, forces, numerics): try ramps to
        ``up``/2, ``up``/4, ... (``SMALLER_RAMPS`` of them, so a cycle's time stays bounded). Each
        candidate goes through the same verification as any other; the first verified one is
        returned with its result, else (None, None) and the cycle keeps the full ramp's refusal.
        Why: a long cycle ramps the path speed over a long stretch of the path, so the full ramp
        may need more than the joint limits there, and from rest it is the only candidate."""
        path, dt = self.path, self.settings.cycle_s
        sd1 = up
        for _ in range(SMALLER_RAMPS):
            sd1 *= 0.5
            try:
                cand = _candidate(path, t, sig, sd, sd1, dt)
            except Exception:          # planning failed (numerics): this candidate is not verified
                continue
            r = self.verifier.check(cand, t_s, hand)
            if r.verified:
                return cand, r
        return None, None

    def _check_mode(self, t_s: float, t: float) -> Decision:
        path, sig = self.path, self._sig
        try:
            man = _candidate(path, t, sig, 1.0, 1.0, self.settings.cycle_s)
        except Exception:              # planning failed (numerics): the recorded motion is not verified
            man = Maneuver(t, sig, 1.0, 1.0, self.settings.cycle_s, 1e-3)
            res = CycleResult(False, math.nan, math.nan, t, math.nan)
        else:
            res = self.verifier.check(man, t_s)
        self._exec = (man, t_s)
        self.last_maneuver = man
        moving = path.interp1(path.tool_speed, sig) > 1e-4
        self._sd = 1.0
        return self._finish(t_s, t, "intended" if moving else "standstill", res.verified, res)

    def _run_out(self, t_s: float, t: float) -> Decision:
        self.refused_at_rest = False
        self._mode = "failsafe"
        res = CycleResult(False, math.nan, math.nan, math.nan, math.nan)
        return self._finish(t_s, t, "failsafe", False, res, reason="new_path")

    def _switch_path(self) -> None:
        assert self._pending is not None
        self.path, self._pending = self._pending, None
        self.verifier = self.verifier.for_path(self.path)
        self._sig, self._sd, self._exec = 0.0, 0.0, None
        self._mode = "standstill"
        self.completed, self.completion_s = False, math.nan

    def _finish(self, t_s: float, t: float, mode: str, verified: bool, res: CycleResult | None,
                reason: str | None = None) -> Decision:
        s, dt = self.settings, self.settings.cycle_s
        self.last_result = res
        dom, share = "", math.nan
        if reason is None:
            reason = _reason(res, verified, s)
            if res is not None and reason in ("f_tra_over_limit", "f_qs_over_limit", "hand_fault"):
                dom, share = self._dominant(res)
        if self._exec is not None:
            man, t0 = self._exec
            sig1, sd1 = man.at(t_s + dt - t0)
            sig1 = min(sig1, self.path.T)
        else:
            sig1, sd1 = self._sig, 0.0
        return self._decision(t_s, t, mode, verified, reason, res, self._sig, self._sd, sig1, sd1, dom, share)

    def _dominant(self, res: CycleResult) -> tuple[str, float]:
        s = self.settings
        if not (math.isfinite(res.v_r) and math.isfinite(res.u_bar)):
            return "", math.nan
        terms = self.verifier.terms(res.v_r, res.u_bar)
        which = "f_tra" if res.f_tra / max(s.f_tra_lim, 1e-9) >= res.f_qs / max(s.f_qs_lim, 1e-9) else "f_qs"
        part = terms[which]
        total = sum(part.values())
        name = max(part, key=lambda k: part[k])
        return name, (part[name] / total if total > 0 else math.nan)

    def _decision(self, t_s, t, mode, verified, reason, res, sig, sd, sig1, sd1, dom="", share=math.nan) -> Decision:
        path = self.path
        q1, dq1 = path.spline.at_lists(sig1)
        nan = math.nan
        f_tra = res.f_tra if res is not None else nan
        f_qs = res.f_qs if res is not None else nan
        t_c = res.t_c if res is not None else nan
        return Decision._of(
            t_s=t_s, mode=mode, verified=bool(verified), reason=reason, path_s=path.t0 + sig1, path_speed=sd1,
            q=tuple(q1), qd=tuple([float(v * sd1) for v in dq1]), f_tra_N=f_tra, f_qs_N=f_qs,
            t_c_s=(self.t_run0 or 0.0) + t_c if math.isfinite(t_c) else nan,
            hand_fault=res.hand_fault if res is not None else None,
            hand_distance_m=res.hand_distance if res is not None else nan,
            dominant_term=dom, dominant_share=share,
            v_r_mps=res.v_r if res is not None else nan, u_bar_mps2=res.u_bar if res is not None else nan,
            t_rel_s=t, tool_path_m=path.interp1(path.path_len, sig),
            tool_speed_mps=path.interp1(path.tool_speed, sig) * sd,
            csv_mode=_CSV_MODE.get(mode, mode), t_c_rel_s=t_c)


def _reason(res: CycleResult | None, verified: bool, s: VerifySettings) -> str:
    if res is None:
        return "standstill"
    if verified:
        return "no_interaction" if math.isnan(res.t_c) else "forces_within_limits"
    if res.joint_limit:
        return "joint_limits"
    if not (math.isfinite(res.f_tra) and math.isfinite(res.f_qs)):
        return "numerical"
    if res.hand_fault is not None:
        return "hand_fault"
    if res.f_tra > s.f_tra_lim:
        return "f_tra_over_limit"
    if res.f_qs > s.f_qs_lim:
        return "f_qs_over_limit"
    return "numerical"          # refused with both bounds within the limits: cannot happen otherwise
