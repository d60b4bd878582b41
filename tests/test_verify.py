"""LWA 4P kinematics, ISO/TS 15066 data, and the online verification (Alg. 1)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nmrf.models import iso, modelfile
from nmrf.models.collision import SpeedTerm
from nmrf.models.lwa4p import LWA4P
from nmrf.pipeline.recordings.trajectory import HandTrack
from nmrf.pipeline.simulation.trajectories import Q1, Q2, trapezoid
from nmrf.pipeline.verification.loop import run
from nmrf.pipeline.verification.maneuver import Maneuver
from nmrf.pipeline.verification.path import PathKinematics
from nmrf.pipeline.verification.settings import VerifySettings
from nmrf.pipeline.verification.verifier import Verifier

from nmrf.errors import InputError
from nmrf.reach import ExactBoxSupport, ReachProblem, SymmetricForceBound, solve
from nmrf.sets import Box, Interval
from tests.clirun import nmrf, one_line_error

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
@given(vr=st.floats(0, 2), vh=st.floats(0, 2), u=st.floats(0, 30), g_lo=st.sampled_from([0.0, 35.0]),
       g_hi=st.sampled_from([0.0, 12.0]))
def test_symmetric_force_bound_equals_general_engine(vr, vh, u, g_lo, g_hi):
    """The affine fast path against the general engine, with and without a speed term: V then
    widens by g·s for every closing speed s <= vr + vh of the box (``V_over``)."""
    alg = ExactBoxSupport()
    m = dataclasses.replace(PAPER.unconstrained, V_speed=SpeedTerm(g_lo, g_hi))
    k = alg.kernel(m.system(), m.W, 1e-3, 60)
    fb = SymmetricForceBound(k, m.V, (1, 3), (g_lo, g_hi))
    V = m.V_over(Interval(-vr, vr), Interval(-vh, vh))
    ref = solve(ReachProblem(m.system(), Box([0, -vr, 0, -vh], [0, vr, 0, vh]), Interval(-u, u), m.W, V, 0.06, 1e-3), alg)
    f_tra, f_qs = fb((vr, vh), u)
    # equal up to the floating-point pads, which both paths add (1e-9 of the magnitudes involved)
    assert f_tra == pytest.approx(ref.f_tra, rel=1e-12, abs=2e-9 * (1 + abs(V.lo) + abs(V.hi)))
    assert f_qs == pytest.approx(ref.f_qs, rel=1e-12, abs=2e-9 * (1 + abs(V.lo) + abs(V.hi)))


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
    tau = np.minimum(np.arange(0.0, man.duration + 0.5 * dt, dt), man.duration)   # the verdict covers [0, duration]
    tau = np.unique(tau)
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
    from nmrf.pipeline.verification.verifier import _segment_distance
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
    from nmrf.pipeline.recordings.trajectory import read_hand, read_trajectory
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
        lo, hi = path.accel_range(sig0, max(sd0, 1e-3))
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
    from nmrf.pipeline.recordings.trajectory import read_hand, read_trajectory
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


def test_cli_check_mode_and_outputs(sample_check):
    r, out, _ = sample_check                    # verify-trajectory RUNS --f-tra-lim 220 --f-qs-lim 140
    assert r.returncode == 1, r.stderr          # the recorded run 3 hits the hand: not all verified
    df = pd.read_csv(out / "verification.csv")
    assert list(df.columns) == ["t", "mode", "path_s", "speed_mps", "f_tra_pred", "f_qs_pred", "t_c",
                                "hand_distance_m", "verified", "dominant_term", "dominant_share", "reason",
                                "hand_fault"]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("completion_s", "nominal_s", "min_hand_distance_m", "max_f_tra_pred", "max_f_qs_pred",
                "failsafe_activations", "verified_share", "limits", "iso_ts_15066", "hand_fault_cycles",
                "hand_faults", "assumptions"):
        assert key in summary
    assert summary["limits"]["f_tra_lim_N"] == 220.0 and summary["min_hand_distance_m"] < 0.0
    assert (out / "verification.png").read_bytes()[:4] == b"\x89PNG"
    # the verdict states what it assumes of the model's sets: Table I carries no guarantee
    sets = summary["assumptions"]["model_sets"]
    assert sets["constrained"]["guaranteed_coverage"] is None and sets["unconstrained"]["V_speed_Nspm"] == [0.0, 0.0]
    assert "model: unconstrained no guarantee, training domain unknown" in r.stdout
    hz = summary["assumptions"]["force_model_horizons_s"]
    assert (hz["unconstrained"], hz["constrained"]) == (0.06, 0.5) and hz["constrained_settling"] < 0.5
    assert hz["unconstrained_impact"] < 0.06


def _l1_dense(A, y, b, T, T_end, n=400_001, block=1000):
    """∫_T^T_end |y' e^{As} b| ds by the trapezoid rule on a fine grid (independent of the Gramians).

    The states on the grid are e^{A h} applied again and again, ``block`` steps at a time: the
    powers e^{A h j} (j < block) are formed once by repeated multiplication."""
    import scipy.linalg
    s = np.linspace(T, T_end, n)
    step = scipy.linalg.expm(A * (s[1] - s[0]))
    powers = np.empty((block, *A.shape))
    powers[0] = np.eye(A.shape[0])
    for j in range(1, block):
        powers[j] = step @ powers[j - 1]
    jump = step @ powers[-1]
    x, vals = scipy.linalg.expm(A * T) @ b, np.empty(n)
    for k in range(0, n, block):
        m = min(block, n - k)
        vals[k:k + m] = np.abs((powers[:m] @ x) @ y)
        x = jump @ x
    return float(np.trapezoid(vals, s))


@pytest.mark.parametrize("kind", ["unconstrained", "constrained"])
def test_tail_bound_encloses_what_the_force_gains_after_the_horizon(kind):
    """``_tail_row``: the input, initial-velocity and W coefficients of what the force can gain after
    the horizon bound the true tails (dense quadrature out to 12 s), and are not vacuous."""
    import dataclasses

    from nmrf.pipeline.verification.bounds import _tail_row
    m = getattr(modelfile.load("paper"), kind)
    m = dataclasses.replace(m, horizon_s=0.01)
    S = m.system()
    idx = (1, 3) if kind == "unconstrained" else (1,)
    row = _tail_row(m, m.horizon_s, idx)
    u_true = _l1_dense(S.A, S.C, S.B, m.horizon_s, 12.0)
    assert u_true <= row[-1] <= 1.5 * u_true + 1e-9
    for col, i in enumerate(idx, start=1):
        v_true = _l1_dense(S.A, S.C @ S.A, np.eye(S.A.shape[0])[i], m.horizon_s, 12.0)
        assert v_true <= row[col] <= 4.0 * v_true + 1e-9          # Cauchy–Schwarz: 2.7x on the free hand's v_r


def _w_response_extremes(A, C, W, dt, T_end):
    """Per grid time t_j = j·dt: the largest and smallest force that a disturbance w(t) in the box W,
    held constant over each step and chosen at every step for that end time (bang-bang), causes from
    z(0) = 0 (the exact step response of the zero-order hold, independent of the Gramian bounds)."""
    import scipy.linalg
    n = A.shape[0]
    M = scipy.linalg.expm(np.block([[A, np.eye(n)], [np.zeros((n, 2 * n))]]) * dt)
    Phi, Gam = M[:n, :n], M[:n, n:]
    K = int(round(T_end / dt))
    q = np.empty((K, n))
    left = C.copy()
    for m in range(K):           # q_m = C Φ^m Γ: the effect of w held in the step m steps before the end
        q[m] = left @ Gam
        left = left @ Phi
    c, r = W.center, W.radius
    hi = np.concatenate([[0.0], np.cumsum(q @ c + np.abs(q) @ r)])
    lo = np.concatenate([[0.0], np.cumsum(q @ c - np.abs(q) @ r)])
    return hi, lo


@pytest.mark.parametrize("contact", ["kelvin", "zener"])
def test_tail_of_a_w_whose_entries_cancel_encloses_the_force_after_the_horizon(contact):
    """``_tail_row``'s W term on a point-like W whose entries push the force in opposite directions (what
    identification finds on the sample cases: offsets of -2450 m/s² on the robot and -112 000 N/s on
    the Zener branch): sup over t >= T of the force any disturbance in W causes stays within the bound
    at the horizon's end plus the tail, checked against exact zero-order-hold responses with a
    bang-bang disturbance for every end time out to 3 s; and the centre taken whole is far tighter than
    entry by entry."""
    from nmrf.models.collision import RobotImpedance, UnconstrainedCollision, UnconstrainedZener
    from nmrf.pipeline.verification.bounds import _l1_tail, _tail_row
    robot = RobotImpedance(5.0, 50.0, 150.0)
    if contact == "zener":
        c = np.array([0.0, -2449.6, -132.2, -561.1, -112366.8])
        m = UnconstrainedZener(robot, 0.054, 49.96, 886.1, 15839.4, Box(c - 0.05 * np.abs(c), c + 0.05 * np.abs(c)))
    else:
        c = np.array([0.0, 114.9, -0.33, -18.9])
        m = UnconstrainedCollision(robot, 0.09, 12.8, 15657.0, Box(c - 0.05 * np.abs(c), c + 0.05 * np.abs(c)))
    S, T, dt = m.system(), m.horizon_s, 1e-4
    row = _tail_row(m, T, m.uncertain)
    hi, lo = _w_response_extremes(S.A, S.C, m.W, dt, 3.0)
    k_T = int(round(T / dt))
    at_T = max(abs(hi[k_T]), abs(lo[k_T]))
    after = max(np.abs(hi[k_T:]).max(), np.abs(lo[k_T:]).max())
    assert after <= at_T + row[0] + 1e-9 * (1.0 + after)
    import scipy.linalg
    y = scipy.linalg.expm(S.A * T).T @ S.C
    per_entry = sum(max(abs(m.W.lo[j]), abs(m.W.hi[j])) * _l1_tail(S.A, y, np.eye(len(c))[j]) for j in range(len(c)))
    if contact == "zener":       # there the force does grow after the horizon (51 of the 83 N allowed)
        assert after > at_T + 0.4 * row[0] and row[0] < 0.6 * per_entry


def test_short_horizons_give_conservative_bounds_not_unsafe_ones(path):
    """The paper model cut to 2 ms: at rest under u = 20 m/s² its constrained bound over the horizon
    reads f_qs = 114 N where the model settles at 186 N, so a verdict on that file would pass
    motions the model itself puts over 140 N. With the tail after the horizon the verifier's answer
    for the cut model is never below the full model's, for either kind."""
    import dataclasses

    from nmrf.pipeline.verification.bounds import _force_bound
    full = modelfile.load("paper")
    con = full.constrained
    assert _force_bound(dataclasses.replace(con, horizon_s=0.002), 2, (1,))((0.0,), 20.0)[1] < 140.0 \
        < _force_bound(con, 500, (1,))((0.0,), 20.0)[1]                # the unsafe answer without the tail
    cut = modelfile.ModelFile(full.robot, dataclasses.replace(full.unconstrained, horizon_s=0.002),
                              dataclasses.replace(con, horizon_s=0.002), {}, {}, "cut", {})
    for hand_speed in (0.0, 2.0):
        s = VerifySettings(v_hand_impact=hand_speed)
        v_full, v_cut = Verifier(path, full, s), Verifier(path, cut, s)
        assert v_full.settling_time_s < con.horizon_s and v_full.impact_time_s < full.unconstrained.horizon_s
        for v_r, u in ((0.0, 20.0), (0.05, 20.0), (0.3, 2.0), (0.5, 50.0)):
            f_full, q_full = v_full.forces(v_r, u)
            f_cut, q_cut = v_cut.forces(v_r, u)
            assert f_cut >= f_full - 1e-6 and q_cut >= q_full - 1e-6, (hand_speed, v_r, u)
        # the tail is negligible on the paper's own horizons (< 0.1 N at these questions)
        no_tail = max(v_full.fb1((0.3, hand_speed), 2.0)[0], v_full.fb2((0.3,), 2.0)[0])
        assert v_full.forces(0.3, 2.0)[0] == pytest.approx(no_tail, abs=0.1)


def test_model_sets_report_of_a_file_with_one_section():
    """``identify --kind`` writes one section: the report speaks of that kind alone, with its
    guarantee, and its line names only it."""
    from nmrf.pipeline.verification.domain import model_sets_line, model_sets_report
    for kind, other in (("constrained", "unconstrained"), ("unconstrained", "constrained")):
        doc = json.loads(modelfile.load("paper").dumps())
        del doc[other]
        sec = doc[kind]
        record = {"params": {k: sec[k] for k in ("m_h", "d_h", "k_h") if k in sec}, "W": sec["W"], "V": sec["V"]}
        doc["fit"] = {kind: {"sets_in_force": "calibrated", "calibrated": record, "guaranteed_coverage": 0.9,
                             "guarantee": "P(a new case conforms) >= 0.9"}}
        mf = modelfile.from_dict(doc)
        assert getattr(mf, other) is None
        rep = model_sets_report(mf)
        assert list(rep) == [kind] and rep[kind]["guaranteed_coverage"] == 0.9
        line = model_sets_line(rep)
        assert line == f"model sets: {kind} calibrated, P(new collision conforms) >= 0.900"      # that kind alone


def test_model_sets_report_states_the_guarantee_and_the_speed_term():
    """The guarantee is taken from the fit record only when the section is the one the record
    describes; a hand-edited section, or a malformed coverage, carries none."""
    from nmrf.pipeline.verification.domain import model_sets_line, model_sets_report
    doc = json.loads(modelfile.load("paper").dumps())
    sec = doc["constrained"]
    sec["V_speed"] = {"lo": 12.0, "hi": 30.0}
    doc["format"] = modelfile.FORMAT_SPEED          # a speed term is /2 (issue 20: /1 with one is refused)
    record = {"params": {"d_h": sec["d_h"], "k_h": sec["k_h"]}, "W": sec["W"], "V": sec["V"], "V_speed": sec["V_speed"]}
    doc["fit"] = {"constrained": {"sets_in_force": "calibrated", "calibrated": record, "guaranteed_coverage": 0.952,
                                  "guarantee": "P(a new case conforms) >= 0.952"}}
    rep = model_sets_report(modelfile.from_dict(doc))
    assert rep["constrained"]["V_speed_Nspm"] == [12.0, 30.0] and rep["constrained"]["guaranteed_coverage"] == 0.952
    assert rep["unconstrained"]["guaranteed_coverage"] is None
    line = model_sets_line(rep)
    assert "constrained calibrated, P(new collision conforms) >= 0.952" in line and "no coverage guarantee" in line
    # V narrowed by hand after identification: the record's guarantee no longer applies
    edited = json.loads(json.dumps(doc))
    edited["constrained"]["V"] = {"lo": -5.0, "hi": 0.0}
    rep = model_sets_report(modelfile.from_dict(edited))
    assert rep["constrained"]["guaranteed_coverage"] is None and "edited" in rep["constrained"]["sets_in_force"]
    bad = json.loads(json.dumps(doc))
    bad["fit"]["constrained"]["guaranteed_coverage"] = "0.95"
    assert model_sets_report(modelfile.from_dict(bad))["constrained"]["guaranteed_coverage"] is None


def test_cli_csv_inputs_and_limit_speed(tmp_path):
    # planned at 80 % of the limits: its clamped cubic spline (what the verifier assumes) rings up
    # to 1.18 × the planned acceleration at the trapezoid's corners, so at 100 % it would exceed them
    from types import SimpleNamespace
    T, f = trapezoid(Q1, Q2, SimpleNamespace(qd_max=0.8 * ARM.qd_max, qdd_max=0.8 * ARM.qdd_max))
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
    assert json.loads((out / "summary.json").read_text())["joint_limit_cycles"] == 0
    # planned at the limits: the spline's overshoot at the corners is refused in check mode
    T, f = trapezoid(Q1, Q2, ARM)
    t = np.arange(0, T + 0.5, 0.01)
    pd.DataFrame(np.column_stack([t, f(t - 0.2)[0]]), columns=["t", "q1", "q2", "q3", "q4", "q5", "q6"]).to_csv(traj, index=False)
    r = nmrf("verify-trajectory", traj, "--out", out, "--human", hand)
    assert r.returncode == 1 and json.loads((out / "summary.json").read_text())["joint_limit_cycles"] > 0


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
    one_line_error(r, needle)
    assert not out.exists()


def test_cli_joint_limit_and_bad_csv(tmp_path):
    bad = tmp_path / "t.csv"
    pd.DataFrame({"t": [0, 0.01], "q1": [0, 0], "q2": [0, 0], "q3": [0, 3.0], "q4": [0, 0], "q5": [0, 0],
                  "q6": [0, 0]}).to_csv(bad, index=False)
    r = nmrf("verify-trajectory", bad, "--out", tmp_path / "v")
    assert r.returncode == 2 and "joint 3" in r.stderr
    bad.write_text("time,a\n0,1\n")
    r = nmrf("verify-trajectory", bad, "--out", tmp_path / "v")
    assert r.returncode == 2 and "columns" in r.stderr


# ---------------------------------------------------------------- faults and refusals
def _traj_csv(tmp_path, pre=0.3, post=0.3, rate=100.0, name="traj.csv"):
    T, f = trapezoid(Q1, Q2, ARM)
    t = np.arange(0, T + pre + post, 1.0 / rate)
    q, _ = f(t - pre)
    df = pd.DataFrame(np.column_stack([t, q]), columns=["t", "q1", "q2", "q3", "q4", "q5", "q6"])
    df.to_csv(tmp_path / name, index=False)
    return tmp_path / name, df


def _hand_csv(tmp_path, t, p, name="hand.csv"):
    p = np.broadcast_to(np.asarray(p, dtype=float), (len(t), 3))
    pd.DataFrame({"t": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}).to_csv(tmp_path / name, index=False)
    return tmp_path / name


def test_hand_monitor_flags_jumps_dropouts_and_implausible_frames():
    from nmrf.pipeline.verification.hand import TrackMonitor
    s = VerifySettings()
    t = np.arange(0.0, 2.0, 0.005)
    p = np.tile([0.5, 0.5, 0.5], (t.size, 1))
    p[200:] += [0.3, 0.0, 0.0]               # a 0.3 m jump within 5 ms at t = 1.0 s (2 m/s allows 1 cm)
    p[300:] = [500.0, 500.0, 500.0]          # millimetres from t = 1.5 s
    keep = (t < 0.5) | (t > 0.7)             # a 0.2 s dropout
    m = TrackMonitor(t[keep], p[keep], s)
    assert m.at(-0.1)[2] == "no_frame"
    assert m.at(0.2)[2] is None
    assert m.at(0.65)[2] == "dropout"
    # after the dropout the track is consistent again, but the recovery margin applies (as to every fault)
    assert m.at(0.72)[2] == "dropout" and m.at(0.81)[2] is None
    # the jumped track sits still where the hand could have walked by 1.15 s: it continues the
    # jumped track, so it stays untrusted (a swapped marker), until the implausible frames begin
    assert m.at(1.0)[2] == "jump" and m.at(1.11)[2] == "jump" and m.at(1.45)[2] == "jump"
    assert m.at(1.6)[2] == "implausible" and m.at(1.99)[2] == "implausible"


def test_faulty_track_is_verified_as_without_tracking(path):
    """A jump that puts the hand far away must not make the next cycles 'no interaction'."""
    p_on = ARM.tool_point(path.spline(1.2))
    t = np.arange(path.t0 - 1.0, path.t0 + 5.0, 0.005)
    p = np.tile(p_on, (t.size, 1))
    jump_at = path.t0 + 0.995
    p[t >= jump_at] = [1.5, 1.5, 1.5]        # the tracker jumps 2 m away within one frame
    v, _ = _verifier(path, HandTrack(t, p, "x"))
    man = Maneuver(1.0, 1.0, 1.0, 1.0, 0.01, path.brake_rate(1.01, 1.0), path.rest_sigma(1.01))
    res = v.check(man)
    assert res.hand_fault == "jump" and not res.verified and res.t_c == pytest.approx(1.0)
    v2, _ = _verifier(path, None, tracking=False)
    assert res.f_tra == pytest.approx(v2.check(man).f_tra)
    mm = HandTrack(t, np.tile([500.0, 300.0, 200.0], (t.size, 1)), "x")   # a track in millimetres
    res = _verifier(path, mm)[0].check(man)
    assert res.hand_fault == "implausible" and not res.verified


def test_cli_hand_faults_in_csv_summary_and_plot(tmp_path):
    traj, _ = _traj_csv(tmp_path)
    th = np.arange(0.0, 10.0, 0.005)
    p = np.tile([1.5, 1.5, 1.0], (th.size, 1))
    p[th > 1.0] = [100.0, 100.0, 100.0]                  # 173 m in 5 ms, then implausible
    hand = _hand_csv(tmp_path, th, p)
    out = tmp_path / "v"
    r = nmrf("verify-trajectory", traj, "--out", out, "--human", hand, "--f-tra-lim", "220", "--f-qs-lim", "140")
    df = pd.read_csv(out / "verification.csv")
    assert df.columns[-1] == "hand_fault"
    faulty = df[df.t > 1.0]
    assert faulty.hand_fault.all() and not df[df.t < 0.9].hand_fault.any()
    assert faulty.t_c.notna().all()                      # contact assumed possible: never "no interaction"
    s = json.loads((out / "summary.json").read_text())
    assert s["hand_fault_cycles"] == int(df.hand_fault.sum()) > 0 and set(s["hand_faults"]) <= {"jump", "implausible"}
    assert r.returncode == 1 and "hand-track faults" in r.stdout


@pytest.mark.parametrize("value", ["0", "-1"])
def test_cli_v_hand_max_must_be_positive(tmp_path, value):
    traj, _ = _traj_csv(tmp_path)
    r = nmrf("verify-trajectory", traj, "--out", tmp_path / "v", f"--v-hand-max={value}")
    assert r.returncode == 2 and "--v-hand-max" in r.stderr and not (tmp_path / "v").exists()


def test_horizon_not_a_whole_number_of_steps_is_refused(tmp_path):
    m = {"format": "nmrf-model/1", "robot": {"m_r": 5.0, "d_r": 50.0, "k_r": 150.0},
         "unconstrained": {"m_h": 0.29, "d_h": 55.05, "k_h": 5434.0, "W": {"lo": [0.196, 19.2, 0, 0], "hi": [0.196, 19.2, 0, 0]},
                           "V": {"lo": -79.27, "hi": 85.33}, "horizon_s": 0.06},
         "constrained": {"d_h": 719.3, "k_h": 29900.0, "W": {"lo": [-0.498, 5.459], "hi": [-0.498, 5.459]},
                         "V": {"lo": -69.67, "hi": 38.37}, "horizon_s": 0.5}}
    m["unconstrained"]["horizon_s"] = 0.0605
    (tmp_path / "m.json").write_text(json.dumps(m))
    traj, _ = _traj_csv(tmp_path)
    r = nmrf("verify-trajectory", traj, "--out", tmp_path / "v", "--model", tmp_path / "m.json", "--no-tracking")
    one_line_error(r, "horizon", "m.json")
    assert not (tmp_path / "v").exists()


def test_recording_that_ends_or_starts_in_motion_is_refused(tmp_path):
    traj, df = _traj_csv(tmp_path, post=0.0)
    cut = df[df.t <= df.t.max() * 0.6]                       # stops in the middle of the move
    cut.to_csv(traj, index=False)
    r = nmrf("verify-trajectory", traj, "--out", tmp_path / "v", "--no-tracking")
    assert r.returncode == 2 and "ends in motion" in r.stderr and "rad/s" in r.stderr, r.stderr
    df[df.t >= df.t.max() * 0.4].to_csv(traj, index=False)
    r = nmrf("verify-trajectory", traj, "--out", tmp_path / "v", "--no-tracking")
    assert r.returncode == 2 and "starts in motion" in r.stderr, r.stderr
    # at rest at both ends: accepted, and no fail-safe stop is harder than the joint limits
    traj, df = _traj_csv(tmp_path)
    tr = PathKinematics(df.t.to_numpy(), df[["q1", "q2", "q3", "q4", "q5", "q6"]].to_numpy(), ARM)
    assert tr.T > 0


@pytest.mark.parametrize("kind", ["missing", "nan"])
def test_gap_in_the_joint_data_is_refused(tmp_path, kind):
    traj, df = _traj_csv(tmp_path)
    gap = (df.t > 1.0) & (df.t < 1.6)
    if kind == "missing":
        df = df[~gap]
    else:
        df.loc[gap, "q1"] = np.nan
    df.to_csv(traj, index=False)
    r = nmrf("verify-trajectory", traj, "--out", tmp_path / "v", "--no-tracking")
    # missing rows are a gap; non-finite samples are refused where they are (issue 20), never interpolated
    word = "gap" if kind == "missing" else "column q1"
    assert r.returncode == 2 and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "v").exists()


def test_one_dropped_sample_is_tolerated_relative_to_the_data_rate(tmp_path):
    for rate in (100.0, 500.0):
        traj, df = _traj_csv(tmp_path, rate=rate)
        df.drop(index=[len(df) // 2]).to_csv(traj, index=False)
        from nmrf.pipeline.recordings.trajectory import read_trajectory
        assert read_trajectory(traj).t.size == len(df) - 1
        df.drop(index=[len(df) // 2, len(df) // 2 + 1, len(df) // 2 + 2]).to_csv(traj, index=False)
        with pytest.raises(InputError, match="gap"):
            read_trajectory(traj)


def _joint_mcap(path, t, q, names, pause=None):
    from nmrf.pipeline.recordings.mcaplog import write_streams
    from nmrf.pipeline.recordings.ros2msg import encode_joint_state
    from nmrf.pipeline.simulation.sessions import EPOCH_NS, Stream

    from nmrf.conventions import TOPIC_JOINTS
    keep = np.ones(t.size, bool) if pause is None else ~((t > pause[0]) & (t < pause[1]))
    t, q = t[keep], q[keep]
    stamps = EPOCH_NS + np.round(t * 1e9).astype(np.int64)
    s = Stream(TOPIC_JOINTS, "sensor_msgs/msg/JointState", "", None, stamps, q, stamps)
    s.payloads = [encode_joint_state(int(st), "", list(names), qq, [], []) for st, qq in zip(stamps, q)]
    write_streams(path, [s], {"kind": "trajectory"}, metadata_name="nmrf.trajectory")


def test_joint_states_by_name_reordered_renamed_and_paused(tmp_path):
    from nmrf.models.lwa4p import JOINT_NAMES
    from nmrf.pipeline.recordings.trajectory import read_trajectory
    T, f = trapezoid(Q1, Q2, ARM)
    t = np.arange(0, T + 0.6, 0.01)
    q, _ = f(t - 0.3)
    order = [3, 0, 5, 1, 4, 2]
    _joint_mcap(tmp_path / "re.mcap", t, q[:, order], [JOINT_NAMES[i] for i in order])
    np.testing.assert_allclose(read_trajectory(tmp_path / "re.mcap").q, q)      # reordered by name
    renamed = [n.replace("arm_", "lwa_") for n in JOINT_NAMES]
    _joint_mcap(tmp_path / "rn.mcap", t, q, renamed)
    r = nmrf("verify-trajectory", tmp_path / "rn.mcap", "--out", tmp_path / "v")
    assert r.returncode == 2 and "missing arm_1_joint" in r.stderr and "lwa_1_joint" in r.stderr, r.stderr
    _joint_mcap(tmp_path / "pz.mcap", t, q, JOINT_NAMES, pause=(1.0, 2.0))
    r = nmrf("verify-trajectory", tmp_path / "pz.mcap", "--out", tmp_path / "v")
    assert r.returncode == 2 and "gap" in r.stderr, r.stderr
    assert not (tmp_path / "v").exists()


def test_nothing_verifiable_stops_early_with_the_numbers(tmp_path):
    traj, _ = _traj_csv(tmp_path)
    out = tmp_path / "v"
    r = nmrf("verify-trajectory", traj, "--out", out, "--limit-speed", "--no-tracking", "--f-tra-lim", "150")
    assert r.returncode == 1
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("nothing can be verified")]
    assert len(line) == 1 and "150 N" in line[0] and "f_tra = 198.2 N" in line[0], r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert not s["completed"] and s["stopped_early"] == line[0]
    assert len(pd.read_csv(out / "verification.csv")) == 1          # stopped at once, not after the time cap


# ---------------------------------------------------------------- joint limits inside the path (F2)
def _sudden_stop(rate=100.0):
    """Joint 1 accelerates at 4 rad/s² to 0.95 qd_max, runs 0.6 s and then stops within one sample:
    the recording starts and ends at rest, but its spline needs ~40× qdd_max at the stop."""
    v, a = math.radians(72) * 0.95, 4.0
    t = np.arange(0, 3.0 + 1e-9, 1.0 / rate)
    x = np.clip(t - 0.5, 0.0, None)
    ta = v / a
    q1 = np.where(x <= ta, 0.5 * a * x * x, 0.5 * a * ta * ta + v * np.minimum(x - ta, 0.6))
    q = np.tile([0.0, 1.2, 0.3, 0.0, 0.3, 0.0], (t.size, 1))
    q[:, 0] += q1
    return t, q


def _dense_joint_need(path, man, dt=1e-4):
    """max over joints and τ (every 0.1 ms) of |q̇|/qd_max and |q̈|/qdd_max, q̈ = q'σ'' + q''σ'² exactly."""
    tau = np.arange(0.0, man.duration + dt, dt)
    sig, sd, sdd = man.state(tau)
    sig = np.minimum(sig, path.T)
    d1, d2 = path.spline(sig, 1), path.spline(sig, 2)
    qd = np.abs(d1 * sd[:, None]) / path.qd_max
    qdd = np.abs(d1 * sdd[:, None] + d2 * (sd * sd)[:, None]) / path.qdd_max
    return float(max(qd.max(), qdd.max()))


@pytest.mark.parametrize("which", ["trapezoid", "sudden_stop"])
def test_every_executed_maneuver_stays_within_the_joint_limits(path, which):
    """--limit-speed, dense: every maneuver the controller executes (ramp and fail-safe) needs at
    most JOINT_TOL × qd_max, qdd_max, and the controller still completes the path."""
    from nmrf.pipeline.verification.settings import JOINT_TOL
    p = path if which == "trapezoid" else PathKinematics(*_sudden_stop(), ARM)
    s = VerifySettings(f_tra_lim=220.0, f_qs_lim=140.0, tracking=False, limit_speed=True)
    r = run(p, Verifier(p, PAPER, s, None), s)
    assert r.completed and len(r.executed) > 50
    worst = max(_dense_joint_need(p, man) for _, man, _ in r.executed)
    assert worst <= JOINT_TOL, worst
    # the interval bound (with the brake phase looked at, not taken as proven) is never below the dense truth
    import dataclasses
    for _, man, _ in r.executed[::7]:
        assert _dense_joint_need(p, man) <= p.joint_ratio(dataclasses.replace(man, brake_proven=False)) + 1e-9


def test_sudden_stop_check_mode_refuses_the_stop_and_limit_speed_slows_for_it(tmp_path):
    t, q = _sudden_stop()
    csv = tmp_path / "traj.csv"
    pd.DataFrame(np.column_stack([t, q]), columns=["t", "q1", "q2", "q3", "q4", "q5", "q6"]).to_csv(csv, index=False)
    r = nmrf("verify-trajectory", csv, "--out", tmp_path / "c", "--no-tracking", "--f-tra-lim", "220", "--f-qs-lim", "140")
    assert r.returncode == 1, r.stderr
    summ = json.loads((tmp_path / "c" / "summary.json").read_text())
    df = pd.read_csv(tmp_path / "c" / "verification.csv")
    assert summ["joint_limit_cycles"] > 0 and summ["assumptions"]["joint_limit_tol"] == pytest.approx(1.02)
    stop = 0.5 + math.radians(72) * 0.95 / 4.0 + 0.6
    # the cycles whose fail-safe (≤ 0.5 s ahead) runs into the stop are not verified
    near = df[(df.t > stop - 0.2) & (df.t < stop)]
    assert len(near) >= 15 and not near.verified.any() and summ["joint_limit_cycles"] >= len(near) - 2
    r = nmrf("verify-trajectory", csv, "--out", tmp_path / "l", "--no-tracking", "--limit-speed",
             "--f-tra-lim", "220", "--f-qs-lim", "140")
    summ = json.loads((tmp_path / "l" / "summary.json").read_text())
    assert r.returncode == 0 and summ["completed"] and summ["completion_s"] > 3.0    # it must slow for the stop


# ---------------------------------------------------------------- hand latency (F3)
def test_hand_latency_is_added_to_the_age_of_every_frame(path):
    """A frame stamped t_m was measured up to L earlier: the reach ball grows by v_hand_max × L."""
    tip = ARM.tool_point(path.spline(0.6))
    hand = _still(tip + [0.0, 0.0, 0.9], path.t0 - 1.0, path.t0 + 10.0)
    man = Maneuver(0.5, 0.5, 1.0, 1.0, 0.01, path.brake_rate(0.51, 1.0), path.rest_sigma(0.51))
    v0, _ = _verifier(path, hand, v_hand_max=0.5)
    r0 = v0.check(man)
    assert r0.verified and math.isnan(r0.t_c) and r0.hand_distance > 0.2      # far enough: no interaction
    late = r0.hand_distance / 0.5 + 0.02                 # the hand could have covered the gap meanwhile
    v1, _ = _verifier(path, hand, v_hand_max=0.5, hand_latency_s=late)
    r1 = v1.check(man)
    assert math.isfinite(r1.t_c) and r1.t_c == pytest.approx(0.5)       # contact possible at once
    v2, _ = _verifier(path, hand, v_hand_max=0.5, hand_latency_s=0.5 * late)            # half of it: contact later, if at all
    r2 = v2.check(man)
    assert math.isnan(r2.t_c) or r2.t_c > r1.t_c
    with pytest.raises(InputError, match="latency"):
        _verifier(path, hand, v_hand_max=0.5, hand_latency_s=-0.1)


def test_cli_hand_latency_in_summary_and_bad_value(tmp_path):
    traj, _ = _traj_csv(tmp_path)
    hand = _hand_csv(tmp_path, np.arange(0.0, 5.0, 0.01), [1.5, 1.5, 1.0])
    r = nmrf("verify-trajectory", traj, "--out", tmp_path / "v", "--human", hand, "--hand-latency", "0.05")
    s = json.loads((tmp_path / "v" / "summary.json").read_text())
    assert s["assumptions"]["hand_latency_s"] == 0.05 and "clock" in s["assumptions"]["hand_clock"]
    r = nmrf("verify-trajectory", traj, "--out", tmp_path / "w", "--human", hand, "--hand-latency=-1")
    assert r.returncode == 2 and "--hand-latency" in r.stderr and not (tmp_path / "w" / "summary.json").exists()


@pytest.mark.slow     # > 3 s on a quiet 2-core machine: CI runs it with -m slow
def test_a_brake_proven_by_brake_plan_is_within_the_joint_limits_densely(sample_path):
    """The sample recording's spline needs up to 1.18 × qdd_max: a brake proven there must still be
    within JOINT_TOL × the limits at every 0.1 ms, and joint_ratio must bound the dense need."""
    import dataclasses

    from nmrf.pipeline.verification.settings import JOINT_TOL
    path, _ = sample_path
    rng = np.random.default_rng(11)
    proven = 0
    for _ in range(150):
        sig1, sd1 = float(rng.uniform(0.3, path.T - 0.3)), float(rng.uniform(0.05, 1.0))
        beta, ok = path.brake_plan(sig1, sd1)
        man = Maneuver(0.0, sig1 - sd1 * 0.01, sd1, sd1, 0.01, beta, math.inf, ok)
        need = _dense_joint_need(path, man)
        assert need <= path.joint_ratio(dataclasses.replace(man, brake_proven=False)) + 1e-9
        if ok:
            proven += 1
            assert need <= JOINT_TOL, (sig1, sd1, beta, need)
    assert proven >= 50


@pytest.mark.parametrize("fault", ["nan", "backward", "extra-joint"])
def test_joint_state_mcap_goes_through_the_same_validation_as_csv(tmp_path, fault):
    """Issue 20: one validation for every format -- a JointState log with a NaN position, a header
    stamp that goes back, or a joint beyond the robot's is refused naming the message and column."""
    from nmrf.models.lwa4p import JOINT_NAMES
    T, f = trapezoid(Q1, Q2, ARM)
    t = np.arange(0, T + 0.6, 0.01)
    q, _ = f(t - 0.3)
    names = list(JOINT_NAMES)
    if fault == "nan":
        q[40, 2] = np.nan
    elif fault == "backward":
        t = t.copy()
        t[40] = t[38]
    else:
        q = np.column_stack([q, np.zeros(len(t))])
        names = names + ["gripper_joint"]
    _joint_mcap(tmp_path / "j.mcap", t, q, names)
    r = nmrf("verify-trajectory", tmp_path / "j.mcap", "--out", tmp_path / "v")
    word = {"nan": JOINT_NAMES[2], "backward": "header stamp", "extra-joint": "gripper_joint"}[fault]
    where = "message 1 " if fault == "extra-joint" else "message 4"
    assert r.returncode == 2 and where in r.stderr and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "v").exists()
