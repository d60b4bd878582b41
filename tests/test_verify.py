"""LWA 4P kinematics, ISO/TS 15066 data, and the online verification (Alg. 1)."""

from __future__ import annotations

import json
import math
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
    np.testing.assert_allclose(ARM.tool_point(Q1), [-0.075, 0.439, 0.356], atol=1e-3)
    np.testing.assert_allclose(ARM.tool_point(np.zeros(6)), [0, 0, 0.935], atol=1e-12)   # stretched up


@settings(max_examples=30, deadline=None)
@given(q=st.lists(st.floats(-2.5, 2.5), min_size=6, max_size=6))
def test_jacobian_matches_finite_differences(q):
    q = np.asarray(q)
    J = ARM.jacobian(q)
    h = 1e-6
    num = np.column_stack([(ARM.tool_point(q + h * e) - ARM.tool_point(q - h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(J, num, atol=1e-7)


def test_tool_offset_and_limits():
    arm = LWA4P(tool=(0.0, 0.0, 0.1))
    assert np.linalg.norm(arm.tool_point(np.zeros(6)) - [0, 0, 1.035]) < 1e-12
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


def test_far_hand_means_no_interaction_and_no_tracking_means_t_c_now(path):
    far = HandTrack(np.array([path.t0 - 1.0, path.t0 + 100.0]), np.array([[3.0, 3.0, 3.0]] * 2), "x")
    v, _ = _verifier(path, far)
    man = Maneuver(0.5, 0.5, 1.0, 1.0, 0.01, path.brake_rate(0.51, 1.0), path.rest_sigma(0.51))
    res = v.check(man)
    assert res.verified and math.isnan(res.t_c) and res.f_tra == 0.0 and res.hand_distance > 3.0
    v2, _ = _verifier(path, None, tracking=False)
    res2 = v2.check(man)
    assert res2.t_c == pytest.approx(0.5) and math.isnan(res2.hand_distance) and res2.f_tra > 0


def test_hand_on_the_path_at_speed_is_not_verified(path):
    p = path.interp(path.P, 1.2)[7]
    near = HandTrack(np.array([path.t0, path.t0 + 100.0]), np.array([p, p]), "x")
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


@pytest.mark.parametrize("trials", [4, pytest.param(25, marks=pytest.mark.slow)])
def test_occupancy_is_sound_against_dense_sampling(path, trials):
    """If the robot ever comes within reach of the hand ball during the maneuver (checked every
    0.25 ms), contact must have been declared possible at or before that time."""
    rng = np.random.default_rng(5)
    for _ in range(trials):
        sig0 = rng.uniform(0.3, 2.3)
        t_meas = path.t0 + 0.0
        p = path.interp(path.P, min(sig0 + rng.uniform(0, 0.4), path.T))[rng.integers(3, 8)] + rng.normal(0, 0.15, 3)
        hand = HandTrack(np.array([t_meas - 1.0, t_meas]), np.array([p, p]), "x")
        v, s = _verifier(path, hand, v_hand_max=rng.uniform(0.0, 1.0))
        man = Maneuver(0.0, sig0, 1.0, 1.0, 0.01, path.brake_rate(sig0 + 0.01, 1.0), path.rest_sigma(sig0 + 0.01))
        res = v.check(man)
        tau = np.linspace(0, man.duration, int(man.duration / 0.00025) + 2)
        sig, _, _ = man.state(tau)
        P = ARM.points(path.interp(path.q, sig))[:, 1:, :]
        from nmrf.pipeline.verify import _segment_distance
        d = _segment_distance(p, P[:, :-1], P[:, 1:]) - np.asarray(ARM.radii)[1:]
        reach = s.hand_radius + s.hand_meas_error + s.v_hand_max * tau
        hit = np.flatnonzero(d.min(axis=1) <= reach)
        if hit.size:
            assert not math.isnan(res.t_c) and res.t_c <= tau[hit[0]] + 1e-9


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
                                "hand_distance_m", "verified"]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("completion_s", "nominal_s", "min_hand_distance_m", "max_f_tra_pred", "max_f_qs_pred",
                "failsafe_activations", "verified_share", "limits", "iso_ts_15066"):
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
