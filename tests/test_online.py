"""The online API (``nmrf.OnlineVerifier``): behaviour, the hand rules, new paths, and that
``verify-trajectory`` is exactly a message-by-message replay through it."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import nmrf
from nmrf.errors import InputError
from nmrf.models.lwa4p import LWA4P
from nmrf.pipeline.recordings.trajectory import read_hand
from nmrf.pipeline.simulation.trajectories import Q1, Q2, trapezoid
from nmrf.pipeline.verification.hand import HandMonitor, arrival_times
from nmrf.pipeline.verification.online import MODES, REASONS
from nmrf.pipeline.verification.report import COLUMNS
from nmrf.pipeline.verification.settings import VerifySettings
from tests.clirun import nmrf as run_cli

ARM = LWA4P()
PAPER = nmrf.load_model("paper")


def _path(share=0.8, pre=0.2, post=0.5, q_a=Q1, q_b=Q2):
    """A rest-to-rest trapezoid planned at ``share`` of the joint limits (its spline stays within them)."""
    T, f = trapezoid(q_a, q_b, SimpleNamespace(qd_max=share * ARM.qd_max, qdd_max=share * ARM.qdd_max))
    t = np.arange(0, T + pre + post, 0.01)
    return t, f(t - pre)[0]


@pytest.fixture(scope="module")
def robot():
    return nmrf.load_robot("lwa4p")


@pytest.fixture(scope="module")
def planned():
    return _path()


def _run(v, t0, n, hand=None, dt=0.01):
    out = []
    for k in range(n):
        t = t0 + k * dt
        if hand is not None:
            p = hand(t)
            if p is not None:
                v.hand(t, p)
        d = v.step(t)
        out.append(d)
        if d.mode == "done":
            break
    return out


def test_api_example_runs_the_path_with_a_far_hand(robot, planned):
    t, q = planned
    v = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    ds = _run(v, float(t[0]), 2000, hand=lambda ts: (1.5, 1.5, 1.5))
    assert ds[-1].mode == "done" and ds[-1].reason == "done"
    assert all(d.mode in MODES and d.reason in REASONS for d in ds)
    # the first cycle has no frame consumed yet before its own stamp? it has: fed before step
    assert sum(d.reason == "no_interaction" for d in ds) > 0.9 * len(ds)
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    Q = np.array([d.q for d in ds])
    QD = np.array([d.qd for d in ds])
    assert np.all(Q >= lo - 1e-9) and np.all(Q <= hi + 1e-9)
    assert np.all(np.abs(QD) <= np.asarray(robot.qd_max) * 1.02)
    # the setpoints follow each other: one cycle's step never exceeds what the joint speed allows
    assert np.all(np.abs(np.diff(Q, axis=0)) <= np.asarray(robot.qd_max) * 0.01 * 1.05)
    np.testing.assert_allclose(Q[-1], q[-1], atol=1e-6)


def test_no_tracking_and_tracking_without_frames_are_the_same_question(robot, planned):
    t, q = planned
    kw = dict(f_tra_lim=220.0, f_qs_lim=140.0)
    a = _run(nmrf.OnlineVerifier(robot, PAPER, t, q, tracking=False, **kw), float(t[0]), 50)
    b = _run(nmrf.OnlineVerifier(robot, PAPER, t, q, **kw), float(t[0]), 50)
    assert all(x.hand_fault is None for x in a) and all(y.hand_fault == "no_frame" for y in b)
    assert [x.f_tra_N for x in a] == [y.f_tra_N for y in b]
    assert all(math.isclose(x.t_c_s, x.t_s) for x in a if math.isfinite(x.t_c_s))


def test_step_rows_are_exactly_the_cli_rows(tmp_path, robot):
    """verify-trajectory is a message-by-message replay through hand/step."""
    t, q = _path()
    t = t + 1.7e9                        # stamps like a ROS log's
    traj = tmp_path / "traj.csv"
    pd.DataFrame(np.column_stack([t, q]), columns=["t", "q1", "q2", "q3", "q4", "q5", "q6"]).to_csv(traj, index=False)
    # a hand that comes close to the path, with a NaN frame, a dropout and a jump in it
    th = np.arange(0.0, 3.0, 1.0 / 120.0)
    tip = ARM.tool_point(q[len(q) // 2])
    far = np.array([1.2, 1.2, 1.0])
    w = np.clip((th - 0.5) / 1.5, 0.0, 1.0)[:, None]
    ph = far + w * (tip + [0.0, 0.0, 0.25] - far)
    ph[50] = np.nan
    keep = (th < 1.0) | (th > 1.2)
    ph[300:] += [0.4, 0.0, 0.0]
    hand = tmp_path / "hand.csv"
    pd.DataFrame({"t": th[keep] + t[0], "x": ph[keep, 0], "y": ph[keep, 1], "z": ph[keep, 2]}).to_csv(hand, index=False)
    for mode in ([], ["--limit-speed"]):
        out = tmp_path / ("v" + "".join(mode))
        r = run_cli("verify-trajectory", traj, "--out", out, "--human", hand, "--f-tra-lim", "220",
                    "--f-qs-lim", "140", *mode)
        assert r.returncode in (0, 1), r.stderr
        cli = (out / "verification.csv").read_text()
        # the same messages, one at a time, through the library (the frames as the command reads them)
        tr = read_hand(hand)
        t0 = float(t[0])                 # the replay's clock starts at the path's first stamp
        ht = SimpleNamespace(t=tr.t - t0, x=tr.p[:, 0], y=tr.p[:, 1], z=tr.p[:, 2], arrived=arrival_times(tr.t - t0))
        v = nmrf.OnlineVerifier(robot, "paper", t - t0, q, f_tra_lim=220.0, f_qs_lim=140.0, limit_speed=bool(mode))
        rows, i, k = [], 0, 0
        while True:
            ts = k * 0.01
            while i < len(ht.t) and ht.arrived[i] <= ts:
                v.hand(ht.t[i], (ht.x[i], ht.y[i], ht.z[i]))
                i += 1
            d = v.step(ts)
            if d.mode == "done":
                break
            rows.append(d.row())
            k += 1
        mine = pd.DataFrame(rows, columns=COLUMNS).to_csv(index=False)
        assert mine == cli
        assert "0.00999" not in cli and pd.read_csv(out / "verification.csv").t[1] == 0.01     # exact cycle times
        df = pd.read_csv(out / "verification.csv")
        assert list(df.columns) == COLUMNS and df.columns[-1] == "hand_fault"
        assert df.columns[-2] == "reason" and set(df.reason) <= set(REASONS)
        assert df.hand_fault.any() and (~df.verified).any() == (df.reason.isin(
            ["f_tra_over_limit", "f_qs_over_limit", "hand_fault", "joint_limits", "numerical", "standstill"])).any()
        s = json.loads((out / "summary.json").read_text())
        assert sum(s["reasons"].values()) == s["cycles"] == len(df)
        assert s["reasons"] == df.reason.value_counts().to_dict()
        assert "reasons:" in r.stdout
        refused = df[df.reason.isin(["f_tra_over_limit", "f_qs_over_limit"])]
        assert refused.dominant_term.notna().all() and ((refused.dominant_share > 0)
                                                        & (refused.dominant_share <= 1 + 1e-9)).all()


def test_terms_sum_to_the_forces(robot, planned):
    t, q = planned
    v = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        v_r, u = float(rng.uniform(0, 2)), float(rng.uniform(0, 50))
        f_tra, f_qs = v.verifier.forces(v_r, u)
        parts = v.verifier.terms(v_r, u)
        assert sum(parts["f_tra"].values()) == pytest.approx(f_tra, rel=1e-9)
        assert sum(parts["f_qs"].values()) == pytest.approx(f_qs, rel=1e-9)
        assert parts["f_qs"]["hand_speed"] == 0.0


# ------------------------------------------------------------------ the hand rules
def _monitor_reasons(frames, asks, **kw):
    m = HandMonitor(VerifySettings(**kw))
    arrived = arrival_times([f[0] for f in frames])
    out, i = [], 0
    for a in asks:                       # frames are pushed as they arrive, as a replay feeds them
        while i < len(frames) and arrived[i] <= a:
            m.push(*frames[i])
            i += 1
        out.append(m.at(a)[2])
    return out


def test_nan_backward_and_duplicate_stamps_are_faults():
    p = (0.5, 0.5, 0.5)
    base = [(k * 0.01, p) for k in range(50)]
    frames = base[:20] + [(0.2, (math.nan, 0.5, 0.5))] + base[21:]
    got = _monitor_reasons(frames, [0.195, 0.205, 0.35])
    assert got[0] is None and got[1] == "implausible" and got[2] is None
    frames = base[:20] + [(0.15, p)] + base[21:]          # time runs backwards
    assert _monitor_reasons(frames, [0.145, 0.185, 0.25, 0.4]) == [None, "stamp", "stamp", None]
    frames = base[:20] + [(0.19, p)] + base[21:]          # a duplicate stamp
    assert _monitor_reasons(frames, [0.2, 0.4]) == ["stamp", None]
    frames = base[:20] + [(math.inf, p)] + base[21:]      # arrives with its predecessor (0.19 s)
    assert _monitor_reasons(frames, [0.2, 0.21, 0.4]) == ["stamp", "stamp", None]
    frames = base[:20] + [(1e9, p)] + base[21:]          # a wrong stamp far ahead does not block the track:
    assert _monitor_reasons(frames, [0.21, 0.22, 0.4]) == [None, "stamp", None]   # it arrives 10 ms after the next
    # out of order by transport (a frame stamped 5 ms before its predecessor, at a consistent place):
    # taken in stamp order, no fault; by 40 ms it is a clock running backwards (above)
    frames = base[:20] + [(0.205, p), (0.2, p)] + base[21:]
    assert _monitor_reasons(frames, [0.2, 0.21, 0.3]) == [None, None, None]
    # a late frame at a place the hand cannot have been is still a fault
    frames = base[:20] + [(0.205, p), (0.2, (1.5, 0.5, 0.5))] + base[21:]
    assert _monitor_reasons(frames, [0.21, 0.3])[0] == "stamp"
    frames = base[:20] + [(0.2, (math.inf, 0.0, 0.0))] + base[21:]
    assert _monitor_reasons(frames, [0.2])[0] == "implausible"


def test_dropouts_have_the_recovery_window():
    p = (0.5, 0.5, 0.5)
    frames = [(k * 0.01, p) for k in range(200) if not 50 <= k < 80]
    got = _monitor_reasons(frames, [0.45, 0.65, 0.8, 0.85, 0.95])
    assert got == [None, "dropout", "dropout", "dropout", None]


def test_swapped_marker_is_not_trusted_until_the_track_returns(robot):
    """The track sits 0.6 m away for 0.6 s while the real hand stays on the path."""
    t, q = _path()
    v = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    on = ARM.tool_point(q[len(q) // 2]) + np.array([0.0, 0.0, 0.3])
    wrong = on + np.array([0.6, 0.0, 0.0])
    t0 = float(t[0])
    t_swap, t_back = t0 + 0.5, t0 + 1.1

    def track(ts):
        return wrong if t_swap <= ts < t_back else on
    ds = _run(v, t0, 400, hand=track)
    inside = [d for d in ds if t_swap <= d.t_s < t_back]
    assert inside and all(d.hand_fault == "jump" for d in inside)
    assert all(d.t_c_s == pytest.approx(d.t_s) for d in inside if d.reason != "no_interaction")
    assert not any(d.reason == "no_interaction" for d in inside)
    # the real hand's return is consistent with the last trusted frame: trusted after the margin
    after = [d for d in ds if d.t_s >= t_back + 0.11]
    assert after and all(d.hand_fault is None for d in after)
    # the same wrong place ahead of time, without the swap, would have been trusted at once
    v2 = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    ds2 = _run(v2, t0, 150, hand=lambda ts: wrong)
    assert all(d.hand_fault is None for d in ds2[1:] if d.t_s > t0 + 0.2)


def test_a_lone_spike_is_trusted_again_after_the_margin():
    p = np.array([0.5, 0.5, 0.5])
    frames = [(k * 0.01, tuple(p + ([0.2, 0, 0] if k == 30 else 0))) for k in range(100)]
    got = _monitor_reasons(frames, [0.295, 0.3, 0.35, 0.45])
    assert got == [None, "jump", "jump", None]


# ------------------------------------------------------------------ new paths
def test_new_path_keeps_the_failsafe_and_then_reaches_the_new_goal(robot):
    t, q = _path()
    v = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, tracking=False)
    t0 = float(t[0])
    ds = _run(v, t0, 60)
    assert ds[-1].path_speed > 0
    q_goal = np.asarray(Q1) + np.array([0.3, -0.2, 0.2, 0.0, 0.1, 0.0])
    t2, q2 = _path(q_a=q_goal, q_b=np.asarray(Q1))
    with pytest.raises(InputError):
        v.new_path(t0 + 0.6, t2, q2 + np.array([0, 0, 10.0, 0, 0, 0]))     # outside the joint limits
    v.new_path(t0 + 0.6, t2, q2)
    rest = _run(v, t0 + 0.6, 5000)
    assert rest[0].mode == "failsafe" and rest[0].reason == "new_path" and not rest[0].verified
    first_new = next(i for i, d in enumerate(rest) if d.reason != "new_path")
    assert all(d.mode == "failsafe" for d in rest[:first_new])
    assert rest[first_new - 1].path_speed == 0.0        # at rest before the change
    assert rest[-1].mode == "done"
    np.testing.assert_allclose(rest[-1].q, q2[-1], atol=1e-6)
    Q = np.array([d.q for d in ds + rest])
    assert np.all(np.abs(np.diff(Q, axis=0)) <= np.asarray(robot.qd_max) * 0.01 * 1.05)
    assert np.all(Q >= np.asarray(robot.q_min) - 1e-9) and np.all(Q <= np.asarray(robot.q_max) + 1e-9)


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("case,needle", [
    ("robot", "nosuchbot"),
    ("nan", "not finite"),
    ("order", "increase strictly"),
    ("limits", "outside its limits"),
    ("shape", "shape"),
])
def test_bad_input_is_one_line(robot, planned, case, needle):
    t, q = planned
    t, q = t.copy(), q.copy()
    with pytest.raises(InputError) as exc:
        if case == "robot":
            nmrf.load_robot("nosuchbot")
        if case == "nan":
            q[5, 2] = np.nan
        if case == "order":
            t[7] = t[6]
        if case == "limits":
            q[:, 1] += 10.0
        if case == "shape":
            q = q[:, :5]
        nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg and "--" not in msg


def test_face_functions_are_there():
    assert callable(nmrf.reach) and callable(nmrf.identify) and callable(nmrf.conform)
    b = nmrf.reach("paper", "constrained", (0.0, 0.2), (-2.0, 2.0))
    assert b.f_tra > 0 and math.isfinite(b.f_qs)
    from nmrf.reach import SymmetricForceBound        # the module is still the module
    assert SymmetricForceBound is nmrf.reach.SymmetricForceBound


# ------------------------------------------------------------------ the brake tables (a bound changed)
def test_brake_tables_hold_densely_on_the_sample_path():
    """Every brake the per-cell tables prove stays within the joint limits at every instant: dense
    exact evaluation q'' = q'(σ) σ'' + q''(σ) σ'² along the brake, from random starts and speeds."""
    from pathlib import Path

    from nmrf.pipeline.recordings.trajectory import read_trajectory
    from nmrf.pipeline.verification.path import BRAKE_SPEEDS, PathKinematics
    from nmrf.pipeline.verification.settings import JOINT_TOL
    tr = read_trajectory(Path(__file__).resolve().parents[1] / "datasets" / "sample" / "lwa4p_runs.mcap")
    robot = nmrf.load_robot("lwa4p")
    path = PathKinematics(tr.t, tr.q, robot)
    rng = np.random.default_rng(7)
    a, vmax = np.asarray(robot.qdd_max), np.asarray(robot.qd_max)
    checked = 0
    for _ in range(400):
        sig0 = float(rng.uniform(0.0, path.T))
        sd = float(rng.choice([1.0, rng.uniform(0.0, 1.0)]))
        i = min(int(sig0 / path.h), path.sg.size - 2)
        for v, table in zip(BRAKE_SPEEDS, path.brake_tables):
            if sd > v or table[i] <= 0 or sig0 + sd * sd / (2 * table[i]) > path.T:
                continue
            beta = float(table[i])
            tau = np.linspace(0.0, sd / beta, 3000)
            sig = sig0 + sd * tau - 0.5 * beta * tau * tau
            sdot = sd - beta * tau
            qdd = -beta * path.spline(sig, 1) + path.spline(sig, 2) * (sdot * sdot)[:, None]
            qd = path.spline(sig, 1) * sdot[:, None]
            assert np.all(np.abs(qdd) <= a * (1 + 1e-9)), (sig0, sd, v, beta)
            assert np.all(np.abs(qd) <= JOINT_TOL * vmax * (1 + 1e-9))
            checked += 1
    assert checked > 300


def test_hold_brakes_along_the_verified_fail_safe_and_step_resumes_there(robot, planned):
    """``hold`` (a collision reaction) runs out the maneuver in force: the setpoints are its
    fail-safe's, which ends at rest on the path; ``at_rest`` says when; ``step`` then resumes from
    there and the path is completed; nothing is verified while holding."""
    t, q = planned
    v = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    far = (1.5, 1.5, 1.5)
    t0, dt = float(t[0]), 0.01
    k = 0
    while True:                     # run until the robot is well under way at full speed
        ts = t0 + k * dt
        v.hand(ts, far)
        d = v.step(ts)
        k += 1
        if d.mode == "intended" and d.path_speed >= 1.0 - 1e-9 and d.path_s > t0 + 0.8:
            break
    in_force = v.maneuver_in_force
    assert in_force is not None
    man, m0 = in_force
    assert not v.at_rest(ts + dt)
    held, sigmas = [], []
    for _ in range(400):
        ts = t0 + k * dt
        v.hand(ts, far)
        h = v.hold(ts)
        k += 1
        held.append(h)
        sig, sd = man.at(ts + dt - m0)          # the setpoint is the fail-safe's, for the end of the cycle
        assert h.path_s == pytest.approx(t0 + sig, abs=1e-12) and h.path_speed == pytest.approx(sd, abs=1e-12)
        sigmas.append(h.path_s)
        if v.at_rest(ts + dt):
            break
    assert v.at_rest(ts + dt) and v.maneuver_in_force == in_force      # holding chose nothing new
    assert all(h.reason == "hold" and not h.verified and math.isnan(h.f_tra_N) for h in held)
    assert held[0].mode == "failsafe" and held[-1].mode == "standstill"
    assert np.all(np.diff(sigmas) >= -1e-12)                            # along the path, never back
    assert v.failsafe_activations >= 1
    stop = held[-1]
    ts = t0 + k * dt
    v.hand(ts, far)
    d = v.step(ts)
    assert abs(d.path_s - stop.path_s) < 0.01 and d.mode in ("recovery", "intended")
    ds = _run(v, ts + dt, 3000, hand=lambda s: far)
    assert ds[-1].mode == "done"


def test_hold_needs_the_speed_limiting_controller_and_increasing_stamps(robot, planned):
    t, q = planned
    v = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0, limit_speed=False)
    with pytest.raises(InputError, match="limit_speed"):
        v.hold(float(t[0]))
    v = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    assert v.maneuver_in_force is None and v.at_rest(float(t[0]))
    d = v.hold(float(t[0]))                 # before the robot ever moved: it stays at rest
    assert d.mode == "standstill" and d.path_speed == 0.0 and d.q == tuple(np.asarray(q[0], dtype=float))
    with pytest.raises(InputError, match="increase"):
        v.hold(float(t[0]))


def test_decisions_are_what_their_init_builds(robot, planned):
    """``step`` builds its Decision without the dataclass ``__init__`` (``Decision._of``): every
    field is set, and the decision equals the one ``__init__`` builds from the same fields."""
    import dataclasses

    from nmrf.pipeline.verification.online import Decision
    t, q = planned
    v = nmrf.OnlineVerifier(robot, PAPER, t, q, f_tra_lim=220.0, f_qs_lim=140.0)
    ds = _run(v, float(t[0]), 400, hand=lambda ts: (0.5, 0.2, 0.4))
    names = [f.name for f in dataclasses.fields(Decision)]
    for d in ds:
        assert list(vars(d)) == names
        again = Decision(**{n: getattr(d, n) for n in names})
        assert repr(again) == repr(d)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ds[0].mode = "intended"         # type: ignore[misc]
