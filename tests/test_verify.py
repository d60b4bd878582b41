"""LWA 4P kinematics, ISO/TS 15066 data, and the online verification (Alg. 1)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmrf.models import iso, modelfile
from nmrf.models.lwa4p import LWA4P
from nmrf.pipeline.simulate_traj import Q1, Q2, trapezoid
from nmrf.pipeline.trajectory import HandTrack
from nmrf.pipeline.verify import Maneuver, PathKinematics, Verifier, VerifySettings, run
from nmrf.reach import ExactBoxSupport, ReachProblem, SymmetricForceBound, solve
from nmrf.sets import Box, Interval
from tests.clirun import nmrf

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "datasets" / "sample" / "lwa4p_runs.mcap"
ARM = LWA4P()
PAPER = modelfile.load("paper")


def test_forward_kinematics_known_poses():
    np.testing.assert_allclose(ARM.frames(Q1)[6, :3, 3], [-0.075, 0.439, 0.356], atol=1e-3)   # DH flange frame
    np.testing.assert_allclose(ARM.frames(np.zeros(6))[6, :3, 3], [0, 0, 0.935], atol=1e-12)  # stretched up


@settings(max_examples=30, deadline=None)
@given(q=st.lists(st.floats(-2.5, 2.5), min_size=6, max_size=6))
def test_jacobian_matches_finite_differences(q):
    q = np.asarray(q)
    J = ARM.jacobian(q)
    h = 1e-6
    num = np.column_stack([(ARM.tool_point(q + h * e) - ARM.tool_point(q - h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(J, num, atol=1e-7)


def test_tool_and_limits():
    arm = LWA4P().with_tool(0.1, 0.04)
    assert np.linalg.norm(arm.tool_point(np.zeros(6)) - [0, 0, 1.045]) < 1e-12      # flange face 0.085 + 0.1
    assert ARM.within_limits(Q1) and not ARM.within_limits([0, 0, math.radians(160), 0, 0, 0])


def test_iso_body_model_data():
    regs = iso.regions()
    assert len(regs) == 12 and sum(len(r["areas"]) for r in regs.values()) == 29
    hand = iso.body_region("hands_fingers")
    assert (hand.f_qs_lim, hand.f_tra_lim, hand.k, hand.m_h) == (140.0, 280.0, 75000.0, 0.6)
    assert iso.body_region("face").f_tra_lim == 0.0           # no transient contact permitted
    v = hand.pfl_speed(12.0)
    mu = 1 / (1 / 0.6 + 1 / 6.0)
    assert v["v_max_mps"] == pytest.approx(280.0 / math.sqrt(mu * 75000.0))


@settings(max_examples=25, deadline=None)
@given(vr=st.floats(0, 2), vh=st.floats(0, 2), u=st.floats(0, 30))
def test_symmetric_force_bound_equals_general_engine(vr, vh, u):
    alg = ExactBoxSupport()
    m = PAPER.unconstrained
    k = alg.kernel(m.system(), m.W, 1e-3, 60)
    fb = SymmetricForceBound(k, m.V, (1, 3))
    ref = solve(ReachProblem(m.system(), Box([0, -vr, 0, -vh], [0, vr, 0, vh]), Interval(-u, u), m.W, m.V, 0.06, 1e-3), alg)
    f_tra, f_qs = fb((vr, vh), u)
    assert f_tra == pytest.approx(ref.f_tra, rel=1e-12)
    assert f_qs == pytest.approx(ref.f_qs, rel=1e-12)


# ---------------------------------------------------------------- the path and its maneuvers
@pytest.fixture(scope="module")
def path():
    T, f = trapezoid(Q1, Q2, ARM)
    t = np.arange(0, T + 0.6, 0.01)
    q, _ = f(t - 0.3)
    return PathKinematics(t, q, ARM)


@pytest.mark.parametrize("sig0,sd", [(0.35, 1.0), (0.45, 1.0), (1.2, 1.0), (2.2, 1.0), (1.0, 0.4), (2.35, 0.7)])
def test_fail_safe_brakes_within_joint_limits(path, sig0, sd):
    beta = path.brake_rate(sig0 + sd * 0.01, sd)
    man = Maneuver(0.0, sig0, sd, sd, 0.01, beta, path.rest_sigma(sig0 + sd * 0.01))
    tau = np.linspace(0, man.duration, 4000)
    sig, sdot, _ = man.state(tau)
    q = path.spline(sig)
    qd = np.gradient(q, tau, axis=0)
    qdd = np.gradient(qd, tau, axis=0)
    inner = slice(5, -5)
    # never harder than the joint limits, or than the recorded path itself where the fail-safe
    # coasts along it (its cubic interpolation rings a little at the trapezoid's corners)
    recorded = np.abs(path.spline(path.sg, 2)).max(axis=0)
    allowed = np.maximum(np.asarray(ARM.qdd_max), recorded if man._coast else 0.0)
    assert np.all(np.abs(qdd[inner]) <= allowed * 1.02 + 0.05)
    # and it really ends at standstill in joint space
    assert np.linalg.norm(path.interp(path.dq, sig[-1]) * sdot[-1]) < 1e-3 or sdot[-1] == 0.0
    assert np.all(np.abs(qd) <= np.asarray(ARM.qd_max) * 1.02)


def _verifier(path, hand, **kw):
    s = VerifySettings(f_tra_lim=220.0, f_qs_lim=140.0, **kw)
    return Verifier(path, PAPER, s, hand), s


def _still(p, t0, t1, rate=200.0):
    """A hand track holding still at p from t0 to t1 [s] at ``rate`` [Hz]."""
    t = np.arange(t0, t1, 1.0 / rate)
    return HandTrack(t, np.tile(np.asarray(p, dtype=float), (t.size, 1)), "x")


def test_far_hand_means_no_interaction_and_no_tracking_means_t_c_now(path):
    far = _still([2.5, 2.5, 1.0], path.t0 - 1.0, path.t0 + 10.0)
    v, _ = _verifier(path, far)
    man = Maneuver(0.5, 0.5, 1.0, 1.0, 0.01, path.brake_rate(0.51, 1.0), path.rest_sigma(0.51))
    res = v.check(man)
    assert res.verified and math.isnan(res.t_c) and res.f_tra == 0.0 and res.hand_distance > 2.5
    v2, _ = _verifier(path, None, tracking=False)
    res2 = v2.check(man)
    assert res2.t_c == pytest.approx(0.5) and math.isnan(res2.hand_distance) and res2.f_tra > 0


def test_hand_on_the_path_at_speed_is_not_verified(path):
    p = ARM.tool_point(path.spline(1.2))
    near = _still(p, path.t0, path.t0 + 10.0)
    v, _ = _verifier(path, near)
    man = Maneuver(1.0, 1.0, 1.0, 1.0, 0.01, path.brake_rate(1.01, 1.0), path.rest_sigma(1.01))
    res = v.check(man)
    assert not res.verified and res.f_tra > 220.0 and res.t_c <= 1.2


def test_numerical_failure_is_not_verified(path, monkeypatch):
    v, _ = _verifier(path, None, tracking=False)
    man = Maneuver(0.5, 0.5, 0.2, 0.2, 0.01, path.brake_rate(0.5, 0.2), path.rest_sigma(0.5))
    assert v.check(man).verified
    monkeypatch.setattr(v.fb1, "R", v.fb1.R * np.nan)
    assert not v.check(man).verified


def _body_points(arm, n_per=6, seed=0):
    """Points fixed in the link frames: every capsule's end points and random points inside it."""
    rng = np.random.default_rng(seed)
    a = arm._arrays()
    frames, local = [], []
    for f, p1, p2, r in zip(a["frame"], a["p1"], a["p2"], a["r"]):
        e = rng.normal(size=(n_per, 3))
        e *= (r / np.linalg.norm(e, axis=1))[:, None]
        t = rng.uniform(0, 1, n_per)[:, None]
        pts = np.concatenate([[p1, p2], p1 + t * (p2 - p1) + e])
        frames += [f] * len(pts)
        local.append(pts)
    return np.array(frames), np.concatenate(local)


def dense_truth(path, man, arm, dt=1e-4):
    """The maneuver evaluated every dt, independent of the verifier's bounds: τ, body points (N, M, 3),
    their velocities and accelerations (finite differences), and the capsules (N, k, 3) ×2."""
    tau = np.arange(0.0, man.duration + 0.5 * dt, dt)
    sig, _, _ = man.state(tau)
    q = path.spline(np.clip(sig, 0.0, path.T))
    F = arm.frames(q)
    fr, loc = _body_points(arm)
    p = np.einsum("nmij,mj->nmi", F[:, fr, :3, :3], loc) + F[:, :, :3, 3][:, fr]
    v = np.gradient(p, tau, axis=0)
    a = np.gradient(v, tau, axis=0)
    c1, c2, r = arm.capsules_from_frames(F)
    return tau, p, v, a, c1, c2, r


def _check_against_truth(path, v, s, man, res, hand_p=None, t_m=None):
    """Zero misses: contact never possible before t_c, and the speed and input bounds hold on [t_c, t_b]."""
    from nmrf.pipeline.verify import _segment_distance
    tau, p, vel, acc, c1, c2, r = dense_truth(path, man, path.arm)
    if hand_p is not None:
        d = (_segment_distance(hand_p, c1, c2) - r).min(axis=1)
        reach = s.hand_radius + s.hand_meas_error + s.e_pos + s.v_hand_max * np.maximum(path.t0 + man.t_k + tau - t_m, 0)
        hit = np.flatnonzero(d <= reach)
        if hit.size:
            assert not math.isnan(res.t_c), "contact possible but declared no interaction"
            assert res.t_c <= man.t_k + tau[hit[0]] + 1e-9
        if math.isnan(res.t_c):
            return 0
    if not res.verified and math.isnan(res.v_r):
        return 0
    sel = tau >= res.t_c - man.t_k - 1e-12
    speed = np.linalg.norm(vel[sel], axis=2)
    assert speed.max() <= res.v_r - s.e_vel + 1e-6, (speed.max(), res.v_r)
    rob = v.robot
    seg = np.linalg.norm(np.diff(p[sel], axis=0), axis=2)
    travelled = np.concatenate([np.zeros((1, seg.shape[1])), np.cumsum(seg, axis=0)])
    u = np.linalg.norm(acc[sel], axis=2) + rob.d_r / rob.m_r * speed + rob.k_r / rob.m_r * travelled
    assert u.max() <= res.u_bar - rob.k_r / rob.m_r * s.e_pos + 1e-3, (u.max(), res.u_bar)
    return 1


@pytest.fixture(scope="module")
def sample_path():
    from nmrf.pipeline.trajectory import read_hand, read_trajectory
    tr = read_trajectory(RUNS)
    return PathKinematics(tr.t, tr.q, LWA4P().with_tool(0.1, 0.04)), read_hand(RUNS)


def test_bounds_hold_against_dense_evaluation_of_sample_maneuvers(sample_path):
    """Random candidate maneuvers on the sample path (ramps, brakes, coasts), evaluated every 0.1 ms:
    no contact before t_c, robot speed and input never above their bounds."""
    path, _ = sample_path
    rng = np.random.default_rng(5)
    with_contact = without = 0
    for _ in range(30):
        sig0 = rng.uniform(0.4, path.T - 0.5)
        sd0 = rng.choice([0.0, rng.uniform(0, 1), 1.0])
        lo, hi = path.accel_range(sig0, max(sd0, 1e-3), ahead=False)
        sd1 = float(np.clip(sd0 + rng.uniform(min(lo, 0) * 0.5, max(hi, 0)) * 0.01, 0.0, 1.0))
        if sd0 == 0 and sd1 == 0:
            sd1 = 0.05
        sig1 = sig0 + 0.5 * (sd0 + sd1) * 0.01
        man = Maneuver(sig0, sig0, sd0, sd1, 0.01, path.brake_rate(sig1, sd1), path.rest_sigma(sig1))
        tip = path.arm.tool_point(path.spline(min(sig1 + rng.uniform(0, 0.3), path.T)))
        p_h = tip + rng.normal(0, 0.12, 3)
        t_m = path.t0 + sig0 - rng.uniform(0, 0.05)
        hand = HandTrack(np.array([t_m - 0.01, t_m]), np.array([p_h, p_h]), "x")
        s = VerifySettings(f_tra_lim=220.0, f_qs_lim=140.0, v_hand_max=float(rng.uniform(0.2, 2.0)))
        v = Verifier(path, PAPER, s, hand)
        res = v.check(man)
        with_contact += _check_against_truth(path, v, s, man, res, p_h, t_m)
        s2 = VerifySettings(f_tra_lim=220.0, f_qs_lim=140.0, tracking=False)
        v2 = Verifier(path, PAPER, s2, None)
        without += _check_against_truth(path, v2, s2, man, v2.check(man))
    assert with_contact >= 8 and without == 30      # both branches really exercised


def test_controller_on_the_sample_runs_is_faster_with_tracking():
    from nmrf.pipeline.trajectory import read_hand, read_trajectory
    tr = read_trajectory(RUNS)
    hand = read_hand(RUNS)
    p = PathKinematics(tr.t, tr.q, ARM)
    out = {}
    for tracking in (True, False):
        s = VerifySettings(f_tra_lim=220.0, f_qs_lim=140.0, tracking=tracking, limit_speed=True)
        r = run(p, Verifier(p, PAPER, s, hand), s)
        assert r.completed
        df = pd.DataFrame(r.rows)
        executed = df[df["mode"].isin(["intended", "recovery"])]
        assert executed.verified.all()            # what runs normally is always verified
        out[tracking] = (r.completion_s, df.speed_mps.max())
    assert out[True][0] < out[False][0]
    assert out[True][1] > 0.5 and out[False][1] < 0.3    # full speed only with tracking


# ---------------------------------------------------------------- CLI


def test_cli_check_mode_and_outputs(tmp_path):
    out = tmp_path / "v"
    r = nmrf("verify-trajectory", RUNS, "--out", out, "--f-tra-lim", "220", "--f-qs-lim", "140")
    assert r.returncode == 1, r.stderr          # the recorded run 3 hits the hand: not all verified
    df = pd.read_csv(out / "verification.csv")
    assert list(df.columns) == ["t", "mode", "path_s", "speed_mps", "f_tra_pred", "f_qs_pred", "t_c",
                                "hand_distance_m", "verified", "hand_fault"]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("completion_s", "nominal_s", "min_hand_distance_m", "max_f_tra_pred", "max_f_qs_pred",
                "failsafe_activations", "verified_share", "limits", "iso_ts_15066", "hand_fault_cycles",
                "hand_faults", "assumptions"):
        assert key in summary
    assert summary["limits"]["f_tra_lim_N"] == 220.0 and summary["min_hand_distance_m"] < 0.0
    assert (out / "verification.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_csv_inputs_and_limit_speed(tmp_path):
    T, f = trapezoid(Q1, Q2, ARM)
    t = np.arange(0, T + 0.5, 0.01)
    q, _ = f(t - 0.2)
    traj = tmp_path / "traj.csv"
    pd.DataFrame(np.column_stack([t, q]), columns=["t", "q1", "q2", "q3", "q4", "q5", "q6"]).to_csv(traj, index=False)
    hand = tmp_path / "hand.csv"
    th = np.arange(0.0, 20.0, 0.005)                 # a stale track would make the hand ball grow
    pd.DataFrame({"t": th, "x": 2.0, "y": 2.0, "z": 2.0}).to_csv(hand, index=False)
    out = tmp_path / "v"
    r = nmrf("verify-trajectory", traj, "--out", out, "--human", hand, "--limit-speed")
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["completion_s"] == pytest.approx(s["nominal_s"], abs=0.5)   # nobody near: full speed
    r = nmrf("verify-trajectory", traj, "--out", out, "--human", hand)
    assert r.returncode == 0, r.stderr          # checked as recorded: every cycle verified


@pytest.mark.parametrize("args,needle", [
    (["--body-region", "elbow"], "--body-region"),
    (["--tracking-error", "0.01"], "--tracking-error"),
    (["--joint-topic", "/nope"], "/nope"),
    (["--joint-topic", "/vicon/hand/hand"], "JointState"),
    (["--cycle", "0"], "--cycle"),
    (["--model", "nosuch.json"], "nosuch.json"),
])
def test_cli_bad_input(tmp_path, args, needle):
    out = tmp_path / "v"
    r = nmrf("verify-trajectory", RUNS, "--out", out, *args)
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


def test_cli_joint_limit_and_bad_csv(tmp_path):
    bad = tmp_path / "t.csv"
    pd.DataFrame({"t": [0, 1], "q1": [0, 0], "q2": [0, 0], "q3": [0, 3.0], "q4": [0, 0], "q5": [0, 0],
                  "q6": [0, 0]}).to_csv(bad, index=False)
    r = nmrf("verify-trajectory", bad, "--out", tmp_path / "v")
    assert r.returncode == 2 and "joint 3" in r.stderr
    bad.write_text("time,a\n0,1\n")
    r = nmrf("verify-trajectory", bad, "--out", tmp_path / "v")
    assert r.returncode == 2 and "columns" in r.stderr
