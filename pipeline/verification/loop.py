"""The Alg. 1 loop over a whole path: check mode (as recorded) or the impact-force-limiting controller."""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from .hand import arrival_times
from .online import Decision, OnlineVerifier
from .path import PathKinematics
from .settings import VerifySettings
from .verifier import CycleResult, Verifier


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
    reasons: dict = field(default_factory=dict)           # Decision.reason -> cycles (they sum to the rows)


def run(path: PathKinematics, verifier: Verifier, settings: VerifySettings, time_cap_factor: float = 20.0,
        progress: Callable[[float], None] | None = None) -> Run:
    """Check mode (as recorded) or the impact-force-limiting controller (--limit-speed), replayed
    through ``OnlineVerifier`` exactly as a controller would run it: before the cycle at t_k every
    hand frame of the track that had arrived by t_k (``hand.arrival_times``: frames arrive in order,
    not before they are measured) is fed in the track's order, then ``step(t_k)``, with
    t_k = k × cycle_s and every stamp on the recording's clock minus path.t0.

    The controller stops when the path is done, when it is stuck (at standstill, nothing
    verifiable, and nothing new to learn: no hand track or past its end), or at the time cap
    max(20 × nominal, nominal + 10 s), which only a hand that keeps blocking the path can reach.
    ``cycle_seconds`` holds the thread CPU time of every ``step`` (everything the cycle does)."""
    out = Run()
    cap = max(path.T * time_cap_factor, path.T + 10.0)
    out.time_cap_s = cap
    # the hand track the replay feeds (``cycles``), if any, and when it ends
    hand = verifier.hand if (settings.tracking and verifier.monitor is not None) else None
    t_end = float(np.nanmax(hand.t - path.t0)) if hand is not None and hand.t.size else -math.inf
    ov: OnlineVerifier | None = None
    for ov, d, cpu_s in cycles(path, verifier, settings, cap):
        out.cycle_seconds.append(cpu_s)
        if d.mode == "done":
            out.completed, out.completion_s = True, d.t_rel_s
            break
        res = ov.last_result
        assert res is not None
        _count(out, d, res)
        if ov.last_maneuver is not None and (d.verified or not settings.limit_speed):
            out.executed.append((d.t_rel_s, ov.last_maneuver, res))
        out.rows.append(d.row())
        if progress is not None:
            progress(min(d.path_s / path.T, 1.0))
        if ov.refused_at_rest and (hand is None or d.t_s > t_end + settings.hand_dropout_s):
            # at rest, nothing verifiable, and every later cycle would ask the same question
            out.stuck = _why_stuck(ov.verifier, settings, res, d.t_rel_s, hand is not None)
            break
    assert ov is not None
    out.failsafe_activations = ov.failsafe_activations
    return out


def cycles(path: PathKinematics, verifier: Verifier, settings: VerifySettings,
           t_max: float) -> Iterator[tuple[OnlineVerifier, Decision, float]]:
    """The one driver of a replay (``run``, ``nmrf explain``): an ``OnlineVerifier`` over ``path``
    and ``verifier`` (its hand track, if tracking), on the recording's clock shifted to start at 0;
    before the cycle at t_k = k × cycle_s every hand frame that had arrived by t_k
    (``hand.arrival_times``) is fed in the track's order, then ``step(t_k)``. Yields
    (the verifier, the cycle's Decision, the thread CPU time of the step [s]) for every t_k <= t_max;
    the caller stops when it has what it needs."""
    dt = settings.cycle_s
    # stamps of a ROS log (~1.7e9 s) would otherwise leave only 0.2 µs of resolution in every cycle time
    rel = copy.copy(path)
    rel.t0 = 0.0
    ov = OnlineVerifier.from_parts(rel, verifier, settings)
    hand = verifier.hand if ov.monitor is not None else None
    ht = hand.t - path.t0 if hand is not None else np.zeros(0)
    hp = hand.p if hand is not None else np.zeros((0, 3))
    arrived = arrival_times(ht)
    n_h, i_h = ht.size, 0
    k = 0
    clock = time.thread_time_ns
    while k * dt <= t_max:
        t_s = k * dt
        while i_h < n_h and arrived[i_h] <= t_s:        # every frame that had arrived by t_k, in order
            ov.hand(ht[i_h], hp[i_h])
            i_h += 1
        c0 = clock()
        d = ov.step(t_s)
        cpu = (clock() - c0) * 1e-9
        yield ov, d, cpu
        k += 1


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


def _count(out: Run, d, res: CycleResult) -> None:
    out.joint_limit_cycles += int(res.joint_limit)
    if res.hand_fault is not None:
        out.hand_faults[res.hand_fault] = out.hand_faults.get(res.hand_fault, 0) + 1
    out.reasons[d.reason] = out.reasons.get(d.reason, 0) + 1
