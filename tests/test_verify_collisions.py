"""Measured collisions (Fig. 4), the hand's impact speed and the model's validity domain in
verify-trajectory; the trajectory simulator's strikes that feed them."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from nmrf.models import modelfile
from nmrf.models.lwa4p import LWA4P
from nmrf.models.modelfile import Validity
from nmrf.pipeline.simulation.trajectories import (
    HAND_RADIUS_MAX_M,
    Q1,
    Q2,
    TOOL_OFFSET_M,
    V_HAND_LIMIT_MPS,
    simulate_trajectory,
    trapezoid,
)
from nmrf.pipeline.stages.events import ONSET_THRESHOLD_N, QUIET_S
from nmrf.pipeline.verification.collisions import Collision, compare, find_collisions
from nmrf.pipeline.verification.domain import UNKNOWN, domain_line, domain_report
from nmrf.pipeline.verification.maneuver import Maneuver
from nmrf.pipeline.verification.path import PathKinematics
from nmrf.pipeline.verification.settings import VerifySettings
from nmrf.pipeline.verification.verifier import Verifier

from tests.clirun import nmrf, one_line_error
from tests.conftest import SAMPLE

RUNS = SAMPLE / "lwa4p_runs.mcap"
TRUTH = SAMPLE / "lwa4p_runs.truth.json"
PAPER = modelfile.load("paper")


@pytest.fixture(scope="module")
def session():
    """A recording other than the sample (another seed: other strikes, tissue, sensor)."""
    return simulate_trajectory(seed=11)


def _stream(ses, suffix):
    return next(s for s in ses.streams if s.topic.endswith(suffix))


# ---------------------------------------------------------------- the simulator
def test_strikes_hit_with_the_collision_simulators_physics(session):
    tr = session.truth
    assert len(tr["strikes"]) == 3 and all(s["contact"] for s in tr["strikes"])
    for s, sim in zip(tr["strikes"], session.strikes):
        peak = float(np.linalg.norm(sim["fext"], axis=1).max())
        assert s["peak_force_N"] == pytest.approx(peak) and peak > 5.0
        # Hunt-Crossley: force only in compression, zero before the first contact
        before = sim["t"] < s["onset_s"] - 1e-9
        assert np.all(np.linalg.norm(sim["fext"][before], axis=1) == 0.0)
        # the hand closes on the tool: relative speed along the normal at onset is negative (towards)
        assert s["v_h0"] - s["v_r0"] < -0.1
    # the track keeps the occupancy's assumptions between strikes
    assert tr["max_hand_speed_mps"] <= V_HAND_LIMIT_MPS
    assert tr["min_hand_clearance_between_strikes_m"] >= HAND_RADIUS_MAX_M


def test_joint_log_holds_the_arms_deflection_and_returns_to_the_path(session):
    joints = _stream(session, "joint_states")
    t = (joints.stamp_ns - joints.stamp_ns[0]) * 1e-9
    imp = LWA4P(tool=(TOOL_OFFSET_M, 0.0))
    T, f = trapezoid(Q1, Q2, LWA4P())
    q_plan = np.tile(Q1, (t.size, 1))          # before run 3 the arm is exactly on its plan
    start = session.truth["moves_start_s"]
    for k, t0 in enumerate(start):
        qa, qb = (Q1, Q2) if k % 2 == 0 else (Q2, Q1)
        Tk, fk = trapezoid(qa, qb, LWA4P())
        sel = t >= t0
        q_plan[sel] = fk(t[sel] - t0)[0]
    dev = np.linalg.norm(imp.tool_point(joints.values) - imp.tool_point(q_plan), axis=1)
    first = min(s["onset_s"] for s in session.truth["strikes"])
    assert dev[t < first - 0.2].max() < 1e-9
    for s in session.truth["strikes"]:
        near = (t >= s["onset_s"]) & (t <= s["onset_s"] + 0.3)
        assert dev[near].max() == pytest.approx(s["max_deflection_m"], rel=0.35)
    assert dev[-1] < 1e-3                      # back on the path at the end


def test_trajectory_plot_and_cases_refused(tmp_path, session):
    from nmrf.plotting import plot_simulated_trajectory
    plot_simulated_trajectory(session, tmp_path / "s.png")
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
    r = nmrf("simulate", "--kind", "trajectory", "--cases", "4", "--out", tmp_path / "x.mcap")
    assert r.returncode == 2 and "--cases" in r.stderr and not (tmp_path / "x.mcap").exists()


@pytest.mark.slow
def test_simulate_cli_trajectory_cases_and_plot(tmp_path):
    out, truth, plot = tmp_path / "r.mcap", tmp_path / "r.json", tmp_path / "r.png"
    r = nmrf("simulate", "--kind", "trajectory", "--seed", "5", "--cases", "0", "--out", out, "--truth", truth,
             "--plot", plot)
    assert r.returncode == 0, r.stderr
    assert json.loads(truth.read_text())["strikes"] == [] and plot.read_bytes()[:4] == b"\x89PNG"


# ---------------------------------------------------------------- detection and comparison
def _true_events(sim, threshold=ONSET_THRESHOLD_N, quiet=QUIET_S):
    """Collisions by the detector's definition applied to the noise-free true contact force:
    (first contact instant [s], time from it to the threshold [s], peak [N]) of each run above
    the threshold that ends after ``quiet`` seconds below it."""
    f = np.linalg.norm(sim["fext"], axis=1)
    t = sim["t"]
    out, i, n = [], 0, f.size
    while i < n:
        up = np.flatnonzero(f[i:] > threshold)
        if up.size == 0:
            break
        j = i + int(up[0])
        k = j
        while k > 0 and f[k - 1] > 0.0:        # back to where this contact began
            k -= 1
        below = f[j:] <= threshold
        run = np.convolve(below.astype(int), np.ones(int(round(quiet / (t[1] - t[0])))), "valid")
        stop = np.flatnonzero(run == int(round(quiet / (t[1] - t[0]))))
        end = n if stop.size == 0 else j + int(stop[0])
        out.append((t[k], t[j] - t[k], float(f[j:end].max())))
        i = end + 1
    return out


def test_ingest_detector_finds_each_strike_at_its_onset(session):
    w = _stream(session, "wrench")
    cols, measured = find_collisions(w.stamp_ns, w.values[:, :3])
    t_log0 = w.stamp_ns[0] * 1e-9                             # the truth's clock starts at the log's first stamp
    found = np.array([c.onset_s - t_log0 for c in cols])
    assert len(cols) >= len(session.strikes)
    matched = set()
    for sim in session.strikes:
        events = _true_events(sim)
        # each strike's impact: its onset within 3 ms, its peak through the sensor's low-pass
        # (with the tool's inertia) within 20 %
        onset, _, peak = events[0]
        k = int(np.argmin(np.abs(found - onset)))
        assert abs(found[k] - onset) <= 0.003 and cols[k].peak_N == pytest.approx(peak, rel=0.2)
        matched.add(k)
        # re-contacts after a quiet spell are collisions of their own, found within their contact
        for onset, _, peak in events[1:]:
            k = int(np.argmin(np.abs(found - onset)))
            assert -0.003 <= found[k] - onset <= 0.05 and cols[k].peak_N <= 1.2 * peak + 1.0
            matched.add(k)
    assert matched == set(range(len(cols)))                   # nothing found where nothing touched
    quiet = np.ones(measured.t.size, dtype=bool)
    for c in cols:
        quiet &= ~((measured.t >= c.onset_s - 0.01) & (measured.t <= c.end_s + 0.01))
    assert np.nanmax(measured.f[quiet]) < ONSET_THRESHOLD_N   # nothing left between collisions


def test_no_strikes_no_collisions():
    ses = simulate_trajectory(seed=11, strikes=0)
    w = _stream(ses, "wrench")
    cols, _ = find_collisions(w.stamp_ns, w.values[:, :3])
    assert cols == [] and ses.truth["strikes"] == []


def test_compare_takes_the_bound_of_the_cycle_in_which_the_collision_began():
    t = np.round(np.arange(0, 1.0, 0.01), 9)
    rows = pd.DataFrame({"t": t, "f_tra_pred": 100.0 * t, "verified": t < 0.5})
    rows.loc[20, "f_tra_pred"] = math.nan                  # a cycle whose check failed
    t0 = 50.0
    cols = [Collision(t0 + 0.505, t0 + 0.6, 40.0), Collision(t0 + 0.509, t0 + 0.6, 60.0),
            Collision(t0 + 0.2, t0 + 0.3, 1.0), Collision(t0 + 5.0, t0 + 5.1, 1.0)]
    out = compare(cols, rows, t0)
    assert out[0]["f_tra_pred_N"] == pytest.approx(50.0) and out[0]["within_bound"]
    assert out[0]["margin_N"] == pytest.approx(10.0) and out[0]["cycle_verified"] is False
    assert out[1]["f_tra_pred_N"] == pytest.approx(50.0) and not out[1]["within_bound"]
    assert out[2]["f_tra_pred_N"] is None and not out[2]["within_bound"]      # NaN bound: never "within"
    assert out[3]["f_tra_pred_N"] is None and not out[3]["within_bound"]      # after the verified motion


# ---------------------------------------------------------------- the hand's speed in the force model
@pytest.fixture(scope="module")
def path():
    T, f = trapezoid(Q1, Q2, LWA4P())
    t = np.arange(0, T + 0.6, 0.01)
    q, _ = f(t - 0.3)
    return PathKinematics(t, q, LWA4P())


def test_hand_impact_speed_is_its_own_setting(path):
    man = Maneuver(0.0, 0.0, 0.0, 0.0, 0.01, path.brake_rate(0.0, 0.0), path.rest_sigma(0.0))   # standstill
    v = Verifier(path, PAPER, VerifySettings(tracking=False))     # the force kernels do not depend on settings
    res = {}
    for v_imp in (None, 2.0, 0.5, 0.0):
        v.s = VerifySettings(tracking=False, v_hand_impact=v_imp)
        res[v_imp] = v.check(man)
    assert res[None].f_tra == res[2.0].f_tra                      # the paper's default: v_max
    r0 = res[0.0]
    f2, _ = v.fb2((r0.v_r,), r0.u_bar)
    f1 = {vh: v.fb1((r0.v_r, vh), r0.u_bar)[0] for vh in (2.0, 0.5, 0.0)}
    assert f1[2.0] > f1[0.5] > f1[0.0]                             # the hand's speed drives the free impact
    for vh in (2.0, 0.5, 0.0):                                     # and the verifier uses exactly that speed
        assert res[vh].f_tra == pytest.approx(max(f1[vh], f2))
    # the occupancy's v_max does not change the force once contact is possible at t_k
    v.s = VerifySettings(tracking=False, v_hand_impact=0.5, v_hand_max=0.1)
    assert v.check(man).f_tra == res[0.5].f_tra


@pytest.mark.parametrize("text,needle", [("fast", "LO:HI"), ("1:0", "LO 1 > HI 0"), ("-1", ">= 0"), ("1:2:3", "LO:HI")])
def test_cli_hand_impact_speed_bad_input(tmp_path, text, needle):
    out = tmp_path / "v"
    r = nmrf("verify-trajectory", RUNS, "--out", out, f"--hand-impact-speed={text}")
    one_line_error(r, "--hand-impact-speed", needle)
    assert not out.exists()


# ---------------------------------------------------------------- validity domain
def _rows(v_r, u):
    return [{"v_r_asked": a, "u_asked": b} for a, b in zip(v_r, u)]


def test_domain_report_counts_cycles_outside_the_training_ranges():
    rng = np.random.default_rng(0)
    v_r = rng.uniform(0.0, 0.8, 200)
    u = rng.uniform(0.0, 30.0, 200)
    rows = _rows(v_r, u) + _rows([math.nan] * 7, [math.nan] * 7)          # cycles that asked nothing
    mf = modelfile.load("paper")
    assert domain_report(mf, rows, 2.0) == {"unconstrained": UNKNOWN, "constrained": UNKNOWN}
    assert "unknown" in domain_line(domain_report(mf, rows, 2.0))
    mf.validity = {"unconstrained": Validity(40, (-0.6, 0.6), (-20.0, 20.0), (-1.0, 1.0)),
                   "constrained": Validity(39, (-1.0, 1.0), (-40.0, 40.0))}
    rep = domain_report(mf, rows, 0.5)
    un, con = rep["unconstrained"], rep["constrained"]
    assert un["cycles_asked"] == con["cycles_asked"] == 200
    assert un["cycles_outside"] == int(np.sum((v_r > 0.6) | (u > 20.0)))
    assert un["outside_by_quantity"] == {k: n for k, n in (("v_r0_mps", int(np.sum(v_r > 0.6))),
                                                            ("u_mps2", int(np.sum(u > 20.0)))) if n}
    assert con["cycles_outside"] == 0 and con["outside_by_quantity"] == {}
    assert domain_report(mf, rows, 1.5)["unconstrained"]["outside_by_quantity"]["v_h0_mps"] == 200
    line = domain_line(rep)
    assert f"{un['cycles_outside']} of 200" in line and "constrained: 0 of 200" in line


# ---------------------------------------------------------------- the sample, check mode (conftest.sample_check)
def test_sample_collisions_are_within_the_paper_models_bounds(sample_check):
    r, out, s = sample_check
    assert r.returncode == 1, r.stderr                 # run 3 is not verified at full speed
    truth = json.loads(TRUTH.read_text())["strikes"]
    cols = s["collisions"]
    assert len(cols) >= len(truth) == 3
    for tr in truth:                                       # every strike is found at its onset
        assert min(abs(c["t_s"] - tr["onset_s"]) for c in cols) < 0.003    # both from the log's first stamp
    df = pd.read_csv(out / "verification.csv")
    for c in cols:
        assert set(c) >= {"t_s", "f_meas_peak_N", "f_tra_pred_N", "within_bound"}
        k = int(np.floor(c["t_s"] / 0.01 + 1e-9))
        assert c["f_tra_pred_N"] == pytest.approx(df.f_tra_pred[k])
        assert c["within_bound"] and c["f_meas_peak_N"] < c["f_tra_pred_N"]
    assert s["model_domain"] == {"unconstrained": UNKNOWN, "constrained": UNKNOWN}
    assert "f_tra 220 N, f_qs 140 N" in " ".join(r.stdout.split())
    assert f"measured collisions: {len(cols)} of {len(cols)} within the bound of their cycle" in r.stdout
    # ISO/TS 15066 speed with the run's transient limit, not the region's default 280 N
    assert s["iso_ts_15066"]["F_N"] == 220.0
    assert s["limits"]["hand_impact_speed_used_mps"] == [-2.0, 2.0]


def test_absent_wrench_topic_lists_no_collisions_and_says_so(tmp_path):
    """An MCAP without the wrench topic asked for (here: joint states of one move of the sample's
    path): no collisions, and the note names the topic."""
    from nmrf.models.lwa4p import JOINT_NAMES
    from tests.test_verify import _joint_mcap
    from types import SimpleNamespace
    arm = LWA4P()
    T, f = trapezoid(Q1, Q2, SimpleNamespace(qd_max=0.8 * arm.qd_max, qdd_max=0.8 * arm.qdd_max))
    t = np.arange(0, T + 0.6, 0.01)
    _joint_mcap(tmp_path / "j.mcap", t, f(t - 0.3)[0], JOINT_NAMES)
    hand = tmp_path / "hand.csv"                       # far away: the cycles need no force bound
    pd.DataFrame({"t": np.arange(0.0, T + 5.0, 0.005), "x": 2.0, "y": 2.0, "z": 2.0}).to_csv(hand, index=False)
    out = tmp_path / "v"
    r = nmrf("verify-trajectory", tmp_path / "j.mcap", "--out", out, "--human", hand, "--wrench-topic", "/nope",
             "--hand-impact-speed=-0.5:0.25")
    assert r.returncode in (0, 1), r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["collisions"] == [] and "/nope" in s["collisions_note"]
    assert s["limits"]["hand_impact_speed_mps"] == [-0.5, 0.25]
    assert s["limits"]["hand_impact_speed_used_mps"] == [-0.5, 0.5]   # the symmetric hull the bound uses


def test_plot_marks_hand_faults_of_any_flag_type(tmp_path, sample_check):
    from nmrf.plotting import _flags, plot_verification
    assert _flags(pd.Series([True, False, np.nan, "jump", "", "0", 1, 0, None])).tolist() == \
        [True, False, False, True, False, False, True, False, False]
    _, out, s = sample_check
    df = pd.read_csv(out / "verification.csv")
    df["hand_fault"] = np.where(np.arange(len(df)) % 97 == 0, "jump", "")
    plot_verification(df, s, tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
