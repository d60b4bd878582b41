"""Attacks on the soundness of ``nmrf.OnlineVerifier`` verdicts (a fresh-eyes review of i19-online).

Each test is an independent computation against a promise of a verified cycle: dense (0.1 ms)
samples of the executed maneuver through the robot's own capsules and the spline's derivatives,
adversarial hand tracks, new paths at awkward moments. Attacks the code withstands are plain
tests; a real hole is ``xfail(strict=True)`` with the reason, so the suite stays green and the
hole cannot close silently.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import nmrf
from nmrf.pipeline.simulation.trajectories import Q1, Q2, trapezoid
from nmrf.pipeline.verification.hand import HandMonitor
from nmrf.pipeline.verification.settings import JOINT_TOL, VerifySettings

ROBOT = nmrf.load_robot("lwa4p")
PAPER = nmrf.load_model("paper")
DENSE_S = 1e-4


def _path(share=0.8, pre=0.2, post=0.5):
    T, f = trapezoid(Q1, Q2, SimpleNamespace(qd_max=share * np.asarray(ROBOT.qd_max),
                                             qdd_max=share * np.asarray(ROBOT.qdd_max)))
    t = np.arange(0, T + pre + post, 0.01)
    return t, f(t - pre)[0]


def _dense_joint_need(path, man) -> float:
    """Largest |qd|/qd_max and |qdd|/qdd_max over the maneuver, sampled every 0.1 ms."""
    tau = np.arange(0.0, man.duration + DENSE_S, DENSE_S)
    sig, sd, sdd = man.state(tau)
    past = sig >= path.T                      # the clamped spline holds its end at rest
    s = np.minimum(sig, path.T)
    d1, d2 = path.spline(s, 1), path.spline(s, 2)
    qd = d1 * sd[:, None]
    qdd = d1 * sdd[:, None] + d2 * (sd * sd)[:, None]
    qd[past], qdd[past] = 0.0, 0.0
    return max(float((np.abs(qd) / np.asarray(ROBOT.qd_max)).max()),
               float((np.abs(qdd) / np.asarray(ROBOT.qdd_max)).max()))


def _dense_point_speed(path, man, tau_c) -> float:
    """Fastest capsule end point [m/s] over [tau_c, duration] (central differences, 0.1 ms)."""
    tau = np.arange(max(tau_c, 0.0), man.duration + DENSE_S, DENSE_S)
    sig = np.minimum(man.state(tau)[0], path.T)
    p1, p2, _ = ROBOT.capsules(path.spline(sig))
    pts = np.concatenate([p1, p2], axis=1)
    if len(tau) < 3:
        return 0.0
    vel = np.linalg.norm(np.diff(pts, axis=0), axis=-1) / DENSE_S
    return float(vel.max())


def _dense_distances(v, man, t_k, t_c, hand_at):
    """Capsule distances [m] (samples × capsules) of the commanded robot to the hand points
    ``hand_at(tau)`` (one point, or one per sample) over the maneuver before t_c, every 0.1 ms, with
    the sample times tau [s after t_k]; None if the maneuver has no time before t_c."""
    end = man.duration if not math.isfinite(t_c) else t_c - t_k
    tau = np.arange(0.0, max(end, 0.0), DENSE_S)
    if tau.size == 0:
        return None, tau
    sig = np.minimum(man.state(tau)[0], v.path.T)
    p1, p2, r = ROBOT.capsules(v.path.spline(sig))
    p = np.asarray(hand_at(tau), dtype=float)
    ab, ap = p2 - p1, p - p1
    L2 = np.einsum("...i,...i->...", ab, ab)
    u = np.clip(np.einsum("...i,...i->...", ap, ab) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    return np.linalg.norm(ap - u[..., None] * ab, axis=-1) - r, tau


def _dense_clear(v, man, t_k, t_c, t_m, p_m) -> float:
    """Smallest (capsule distance − hand reach) [m] over the maneuver before t_c, sampled every
    0.1 ms with the robot's capsules: must stay > 0 for a sound occupancy."""
    s = v.settings
    dist, tau = _dense_distances(v, man, t_k, t_c, lambda tau: p_m)
    if dist is None:
        return math.inf
    reach = (s.hand_radius + s.hand_meas_error + s.e_pos
             + s.v_hand_max * np.maximum(t_k + tau - t_m + s.hand_latency_s, 0.0))
    return float((dist.min(axis=1) - reach).min())


# ---------------------------------------------------------------- hand monitor


def test_duplicate_stamp_with_another_position_is_a_fault_and_starts_the_margin():
    m = HandMonitor(VerifySettings())
    for k in range(20):
        m.push(k * 0.01, (0.8, 0.0, 0.5))
    assert m.at(0.195)[2] is None
    m.push(0.19, (0.8, 0.3, 0.5))             # same stamp as the newest frame, another place
    t_m, p_m, fault = m.at(0.199)
    assert fault == "stamp" and p_m == (0.8, 0.0, 0.5)
    m.push(0.2, (0.8, 0.0, 0.5))
    assert m.at(0.205)[2] == "stamp"           # inside the recovery margin
    for k in range(21, 40):
        m.push(k * 0.01, (0.8, 0.0, 0.5))
    assert m.at(0.395)[2] is None


def test_jump_then_creep_back_stays_untrusted():
    """A wrong marker 1 m away that creeps back at 0.5 m/s into the trusted ball is never re-trusted."""
    m = HandMonitor(VerifySettings())
    a = np.array((0.8, 0.0, 0.5))
    for k in range(20):
        m.push(k * 0.01, a)
    assert m.at(0.195)[2] is None
    b = a + (0.0, 1.0, 0.0)
    faults = []
    for k in range(20, 300):
        t = k * 0.01
        p = b - (0.0, min(0.5 * (t - 0.2), 1.0), 0.0)       # back onto a after 2 s, then still
        m.push(t, p)
        t_m, p_m, f = m.at(t + 0.005)
        faults.append(f)
        assert t_m == pytest.approx(0.19)
    assert all(f == "jump" for f in faults)


def test_long_dropout_then_frame_is_a_fault_for_the_margin():
    m = HandMonitor(VerifySettings())
    m.push(0.0, (0.8, 0.0, 0.5))
    assert m.at(0.05)[2] is None
    assert m.at(0.5)[2] == "dropout"
    m.push(3.0, (0.2, 0.1, 0.4))              # anywhere is reachable after 3 s
    assert m.at(3.0)[2] == "dropout"
    for k in range(1, 9):
        m.push(3.0 + 0.01 * k, (0.2, 0.1, 0.4))
        assert m.at(3.0 + 0.01 * k)[2] == "dropout"


def test_future_stamp_blocks_but_a_later_earlier_stamp_flags_it():
    m = HandMonitor(VerifySettings())
    for k in range(20):
        m.push(k * 0.01, (0.8, 0.0, 0.5))
    m.push(1e6, (0.8, 0.0, 0.5))               # absurd stamp
    m.push(0.2, (0.8, 0.0, 0.5))
    assert m.at(0.205)[2] == "stamp"


def test_frame_delivered_with_a_stamp_ahead_of_the_robot_clock_is_a_stamp_fault():
    m = HandMonitor(VerifySettings())
    for k in range(20):
        m.push(k * 0.01, (0.8, 0.0, 0.5))
        m.at(k * 0.01)
    # at the cycle 0.20 the tracker delivers a frame stamped 0.25 (its clock is 50 ms ahead)
    m.push(0.25, (0.8, 0.0, 0.5))
    m.at(0.20)
    m.push(0.26, (0.8, 0.0, 0.5))
    m.at(0.21)
    t_m, _, fault = m.at(0.26)
    assert fault is not None or t_m <= 0.21


# ---------------------------------------------------------------- dense re-checks of verified cycles


def _approach(t_start, p0, target, v):
    """A hand moving from p0 straight at target at speed v [m/s] from t_start, then resting there."""
    p0, target = np.asarray(p0, float), np.asarray(target, float)
    d = target - p0
    L = float(np.linalg.norm(d))

    def at(t):
        s = min(max(t - t_start, 0.0) * v, L)
        return tuple(p0 + d / L * s)
    return at


@pytest.mark.parametrize("limit_speed", [True, False])
def test_verified_cycles_hold_densely_against_a_hand_at_v_hand_max(limit_speed):
    """Every verified cycle: no capsule within reach before t_c (0.1 ms samples, own segment
    distances), and the maneuver within JOINT_TOL × the joint limits (spline derivatives)."""
    t, q = _path(share=0.9)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, limit_speed=limit_speed)
    mid = v.path.spline(0.5 * v.path.T)
    tip = ROBOT.tool_point(mid)
    hand = _approach(0.3, tip + np.array((0.0, 0.0, 1.2)), tip, v.settings.v_hand_max)
    worst_gap, worst_need, n_ver, n_con, worst_speed = math.inf, 0.0, 0, 0, -math.inf
    for k in range(0, 900, 1):
        ts = float(t[0]) + 0.01 * k
        v.hand(ts, hand(ts))
        d = v.step(ts)
        if d.mode == "done":
            break
        man = v.last_maneuver
        if not d.verified or man is None:
            continue
        n_ver += 1
        lt = v.monitor._lt
        if d.hand_fault is None and lt is not None:
            t_c = d.t_c_s if math.isfinite(d.t_c_s) else math.inf
            worst_gap = min(worst_gap, _dense_clear(v, man, ts, t_c, lt[0], lt[1:]))
        if k % 3 == 0:
            worst_need = max(worst_need, _dense_joint_need(v.path, man))
        if math.isfinite(d.t_c_s) and math.isfinite(d.v_r_mps):
            n_con += 1
            worst_speed = max(worst_speed, _dense_point_speed(v.path, man, d.t_c_s - ts)
                              - (d.v_r_mps - v.settings.e_vel))
        # (d) the setpoint is the verified maneuver's state at the end of the cycle
        sig1, sd1 = man.at(v.settings.cycle_s)
        q1 = v.path.spline(min(sig1, v.path.T))
        np.testing.assert_allclose(d.q, q1, atol=1e-9)
    assert n_ver > 20
    assert worst_gap > 0.0
    assert worst_need <= JOINT_TOL * (1 + 1e-6)
    assert n_con > 0 and worst_speed <= 1e-6       # (b): capsule end points no faster than v_r - e_vel


@pytest.mark.parametrize("cycle_s", [1e-3, 0.5])
def test_extreme_cycles_stay_within_the_joint_limits_densely(cycle_s):
    t, q = _path(share=1.0 if cycle_s < 0.01 else 0.5)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, cycle_s=cycle_s,
                            tracking=False)
    worst, n_ver, ts = 0.0, 0, float(t[0])
    n_max = 60 if cycle_s < 0.01 else 40
    stride = max(1, int(0.03 / cycle_s))
    for k in range(n_max * stride):
        d = v.step(ts)
        ts += cycle_s
        if d.mode == "done":
            break
        if d.verified and v.last_maneuver is not None:
            n_ver += 1
            if k % stride == 0:
                worst = max(worst, _dense_joint_need(v.path, v.last_maneuver))
    assert n_ver > 5
    assert worst <= JOINT_TOL * (1 + 1e-6)


def test_commanded_setpoints_stay_consistent_through_new_paths():
    """new_path during the fail-safe, twice in a row, to a path starting elsewhere: consecutive
    setpoints never move faster than JOINT_TOL × qd_max and their speeds change no faster than
    JOINT_TOL × qdd_max over a cycle."""
    t, q = _path(share=0.8)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, tracking=False)
    dt = v.settings.cycle_s
    t2 = np.arange(0.0, 3.0, 0.01)
    q_b = np.asarray(Q1) + 0.3 * (np.asarray(Q2) - np.asarray(Q1))
    T2, f2 = trapezoid(q_b, np.asarray(Q1), SimpleNamespace(qd_max=0.5 * np.asarray(ROBOT.qd_max),
                                                            qdd_max=0.5 * np.asarray(ROBOT.qdd_max)))
    t2 = np.arange(0.0, T2 + 0.7, 0.01)
    q2 = f2(t2 - 0.2)[0]
    Q, QD, ts = [], [], float(t[0])
    for k in range(1500):
        if k == 60:
            v.new_path(ts, t2, q2)
        if k == 61:
            v.new_path(ts, t2 + 5.0, q2)         # twice in a row, on another clock
        d = v.step(ts)
        ts += dt
        Q.append(d.q)
        QD.append(d.qd)
        if d.mode == "done":
            break
    assert d.mode == "done"
    np.testing.assert_allclose(Q[-1], q2[-1], atol=1e-6)
    Q, QD = np.array(Q), np.array(QD)
    assert np.all(np.abs(np.diff(Q, axis=0)) <= JOINT_TOL * np.asarray(ROBOT.qd_max) * dt + 1e-9)
    assert np.all(np.abs(np.diff(QD, axis=0)) <= JOINT_TOL * np.asarray(ROBOT.qdd_max) * dt + 1e-9)


def test_nan_hand_frame_never_gives_an_unrestricted_verdict():
    """A NaN frame mid-run: the cycle is verified, if at all, as without tracking (t_c = t_k)."""
    t, q = _path(share=0.8)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    ts = float(t[0])
    for k in range(80):
        v.hand(ts, (math.nan, 0.0, 0.0) if k == 50 else (1.5, 1.5, 1.5))
        d = v.step(ts)
        if 50 <= k < 55:
            assert d.hand_fault is not None
            if d.verified:
                assert d.t_c_s == pytest.approx(ts)
        ts += 0.01


def test_a_long_cycle_at_rest_tries_a_smaller_ramp():
    """cycle_s = 0.1 s on a path planned at 0.8 of the joint limits: from rest the full ramp needs
    more than the joint limits; a smaller one is verified, so the robot reaches the path's end."""
    t, q = _path(share=0.8)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, cycle_s=0.1, tracking=False)
    ts, d = float(t[0]), None
    for _ in range(int(10 * (t[-1] - t[0]) / 0.1)):
        d = v.step(ts)
        ts += 0.1
        if d.mode == "done":
            break
        man = v.last_maneuver
        if man is not None:
            assert d.verified                      # nothing unverified is executed
            assert _dense_joint_need(v.path, man) <= JOINT_TOL * (1 + 1e-6)
    assert d is not None and d.mode == "done"


@pytest.mark.parametrize("field", ["hand_meas_error", "hand_radius", "e_pos"])
def test_a_nan_setting_is_never_verified(field):
    from nmrf.pipeline.verification.maneuver import _candidate
    from nmrf.pipeline.verification.path import PathKinematics
    from nmrf.pipeline.verification.verifier import Verifier

    t, q = _path(share=0.8)
    path = PathKinematics(t, q, ROBOT)
    tip = ROBOT.tool_point(path.spline(0.0))
    hand = SimpleNamespace(t=np.arange(0.0, 1.0, 0.01) + t[0], p=np.tile(tip, (100, 1)))   # on the tool
    s = VerifySettings(f_tra_lim=220.0, f_qs_lim=140.0, **{field: math.nan})
    try:
        ver = Verifier(path, PAPER, s, hand)
    except Exception:
        return                                         # refused up front: fine
    man = _candidate(path, 0.5, 0.05, 0.0, 0.1, s.cycle_s)     # feasible: the path rests there
    r = ver.check(man)
    assert not r.verified, r


def _real_clear(v, man, t_k, t_c, hand_fn) -> float:
    """Smallest (capsule distance − hand radius − e_pos) [m] between the commanded robot and the
    REAL hand before t_c, 0.1 ms samples: must stay > 0."""
    s = v.settings
    dist, _ = _dense_distances(v, man, t_k, t_c,
                               lambda tau: np.array([hand_fn(t_k + x) for x in tau])[:, None, :])
    if dist is None:
        return math.inf
    return float((dist.min(axis=1) - s.hand_radius - s.e_pos).min())


def _real_hand_run(delay_s, stamp_offset_s, latency=0.0):
    """The real hand dives at v_hand_max onto where the tool will be; each frame (true position at
    true time τ) is delivered at τ + delay_s with stamp τ + stamp_offset_s. Returns the smallest
    real clearance over the verified cycles and how many had t_c later than t_k."""
    t, q = _path(share=0.8)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, hand_latency=latency)
    tip = ROBOT.tool_point(v.path.spline(0.45 * v.path.T))
    hand = _approach(float(t[0]) + 0.4, tip + np.array((0.0, -0.9, 0.6)), tip, v.settings.v_hand_max)
    worst, n_late, dt = math.inf, 0, v.settings.cycle_s
    for k in range(500):
        ts = float(t[0]) + dt * k
        tau = ts - delay_s                        # the frame delivered now was measured at tau
        v.hand(tau + stamp_offset_s, hand(tau))
        d = v.step(ts)
        if d.mode == "done":
            break
        if d.verified and v.last_maneuver is not None:
            t_c = d.t_c_s if math.isfinite(d.t_c_s) else math.inf
            n_late += t_c > ts + 1e-9
            worst = min(worst, _real_clear(v, v.last_maneuver, ts, t_c, hand))
    return worst, n_late


@pytest.mark.parametrize("delay_s,latency", [(0.0, 0.0), (0.05, 0.0), (0.08, 0.08)])
def test_real_hand_at_v_hand_max_never_within_reach_before_t_c(delay_s, latency):
    """Frames on time, 50 ms late with true stamps, 80 ms late stamped at delivery with the latency
    bound set: the commanded robot never comes within the real hand's radius before t_c."""
    worst, n_late = _real_hand_run(delay_s, -delay_s if latency == 0.0 else 0.0, latency)
    assert n_late > 10
    assert worst > 0.0


def test_frames_delivered_before_their_stamp_do_not_shrink_the_reach():
    # fixed: such frames are stamp faults (the monitor sees them delivered before their stamp), so no
    # verdict rests on them: no cycle is verified on the hand track, and the real hand never gets in
    worst, n_late = _real_hand_run(0.0, 0.1)
    assert n_late == 0
    assert worst > 0.0


def test_new_path_during_the_failsafe_keeps_the_setpoints_continuous():
    """A hand dive forces the fail-safe; new_path is called in the first fail-safe cycle and again
    two cycles later: the setpoints run out the fail-safe (equal to the maneuver in force) and
    never move or change speed faster than JOINT_TOL × the joint limits."""
    t, q = _path(share=0.8)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    dt = v.settings.cycle_s
    tip = ROBOT.tool_point(v.path.spline(0.45 * v.path.T))
    hand = _approach(float(t[0]) + 0.4, tip + np.array((0.0, -0.9, 0.6)), tip + np.array((0.0, -0.3, 0.2)),
                     v.settings.v_hand_max)
    q_b = np.asarray(Q1) + 0.3 * (np.asarray(Q2) - np.asarray(Q1))
    T2, f2 = trapezoid(q_b, np.asarray(Q1), SimpleNamespace(qd_max=0.5 * np.asarray(ROBOT.qd_max),
                                                            qdd_max=0.5 * np.asarray(ROBOT.qdd_max)))
    t2 = np.arange(0.0, T2 + 0.7, 0.01)
    q2 = f2(t2 - 0.2)[0]
    Q, QD, reasons, calls, ex = [], [], [], 0, None
    for k in range(700):
        ts = float(t[0]) + dt * k
        v.hand(ts, hand(ts))
        if calls == 1 and reasons[-1] == "new_path":
            v.new_path(ts, t2, q2)
            calls = 2
        d = v.step(ts)
        if d.mode == "failsafe" and calls == 0:
            ex = v._exec
            v.new_path(ts, t2, q2)
            calls = 1
        elif d.reason == "new_path" and ex is not None:
            man, t0 = ex
            sig1 = min(man.at(ts + dt - t0)[0], v.path.T)
            np.testing.assert_allclose(d.q, v.path.spline(sig1), atol=1e-9)
        Q.append(d.q)
        QD.append(d.qd)
        reasons.append(d.reason)
        if d.mode == "done":
            break
    assert calls == 2 and "new_path" in reasons
    assert reasons[-1] != "new_path"                      # the switch happened
    Q, QD = np.array(Q), np.array(QD)
    assert np.all(np.abs(np.diff(Q, axis=0)) <= JOINT_TOL * np.asarray(ROBOT.qd_max) * dt + 1e-9)
    assert np.all(np.abs(np.diff(QD, axis=0)) <= JOINT_TOL * np.asarray(ROBOT.qdd_max) * dt + 1e-9)


def test_irregular_step_times_execute_within_the_joint_limits():
    """Steps at random intervals (0.2 to 3 cycles): the executed motion, piece by piece the
    maneuver in force between two steps, sampled every 0.1 ms, stays within JOINT_TOL × the limits
    and continuous in q and qd."""
    rng = np.random.default_rng(7)
    t, q = _path(share=0.9)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, tracking=False)
    dt = v.settings.cycle_s
    ts, pieces = float(t[0]), []
    for _ in range(400):
        d = v.step(ts)
        if d.mode == "done":
            break
        nxt = ts + dt * float(rng.uniform(0.2, 3.0))
        if v._exec is not None:
            man, t0 = v._exec
            pieces.append((man, ts - t0, nxt - t0))
        ts = nxt
    path, need, last = v.path, 0.0, None
    for man, a, b in pieces:
        tau = np.arange(a, b, DENSE_S)
        sig, sd, sdd = man.state(tau)
        s = np.minimum(sig, path.T)
        d1, d2 = path.spline(s, 1), path.spline(s, 2)
        qd = d1 * sd[:, None]
        qdd = d1 * sdd[:, None] + d2 * (sd * sd)[:, None]
        need = max(need, float((np.abs(qd) / np.asarray(ROBOT.qd_max)).max()),
                   float((np.abs(qdd) / np.asarray(ROBOT.qdd_max)).max()))
        q0 = path.spline(s[0])
        if last is not None:
            np.testing.assert_allclose(q0, last[0], atol=1e-9)
            np.testing.assert_allclose(qd[0], last[1], atol=1e-9)
        sb, sdb, _ = man.state(np.array([b]))                 # exactly where the next piece starts
        sb = min(float(sb[0]), path.T)
        last = (path.spline(sb), path.spline(sb, 1) * (float(sdb[0]) if sb < path.T else 0.0))
    assert len(pieces) > 50
    assert need <= JOINT_TOL * (1 + 1e-6)


@pytest.mark.parametrize("limit_speed", [True, False])
def test_a_path_planned_at_the_tolerance_itself_is_verified_only_within_it(limit_speed):
    """A trapezoid planned at JOINT_TOL × the limits (bang-bang at the edge), forces unlimited so
    only the joint check decides: every verified maneuver stays within JOINT_TOL, densely."""
    t, q = _path(share=JOINT_TOL)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=1e4, f_qs_lim=1e4, tracking=False,
                            limit_speed=limit_speed)
    ts, worst, n = float(t[0]), 0.0, 0
    for k in range(1500):
        d = v.step(ts)
        ts += 0.01
        if d.mode == "done":
            break
        if d.verified and v.last_maneuver is not None and k % 2 == 0:
            n += 1
            worst = max(worst, _dense_joint_need(v.path, v.last_maneuver))
    assert d.mode == "done" and n > 30
    assert worst <= JOINT_TOL * (1 + 1e-9)


@pytest.mark.slow     # > 3 s on a quiet 2-core machine: CI runs it with -m slow
@pytest.mark.xfail(strict=True, reason=(
    "unsound by the documented re-trust assumption: the tracker loses the diving hand, reports a "
    "wrong marker 1.5 m away for 50 ms (a jump: untrusted), then a marker frozen at the last trusted "
    "position. That frame breaks away from the untrusted track and is consistent with the last "
    "trusted frame, so it is trusted; after hand_recover_s the cycles are verified against a hand "
    "standing there while the real hand keeps diving into the robot (real clearance about -0.14 m). "
    "Residual by assumption, not specific to the re-trust rule: a tracker that simply freezes is "
    "trusted the same way, and the track alone cannot tell"))
def test_a_frozen_marker_after_a_jump_is_not_trusted_as_the_hand():
    t, q = _path(share=0.8)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    tip = ROBOT.tool_point(v.path.spline(0.45 * v.path.T))
    hand = _approach(float(t[0]) + 0.4, tip + np.array((0.0, -0.9, 0.6)), tip, v.settings.v_hand_max)
    dt, t_sw = v.settings.cycle_s, float(t[0]) + 0.5
    frozen = np.asarray(hand(t_sw - dt))
    worst = math.inf
    for k in range(500):
        ts = float(t[0]) + dt * k
        if ts < t_sw:
            p = hand(ts)
        elif ts < t_sw + 0.05:
            p = tuple(np.asarray(hand(ts)) + (0.0, -1.5, 0.0))
        else:
            p = tuple(frozen)
        v.hand(ts, p)
        d = v.step(ts)
        if d.mode == "done":
            break
        if d.verified and v.last_maneuver is not None:
            t_c = d.t_c_s if math.isfinite(d.t_c_s) else math.inf
            worst = min(worst, _real_clear(v, v.last_maneuver, ts, t_c, hand))
    assert worst > 0.0


def test_a_failure_while_planning_the_brake_is_a_refusal_not_an_exception(monkeypatch):
    t, q = _path(share=0.8)
    v = nmrf.OnlineVerifier(ROBOT, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, tracking=False)
    ts = float(t[0])
    for _ in range(40):
        v.step(ts)
        ts += 0.01

    def broken(*a, **k):
        raise FloatingPointError("overflow in the brake plan")
    monkeypatch.setattr(v.path, "brake_plan", broken)
    d = v.step(ts)
    assert not d.verified and d.reason == "numerical"
