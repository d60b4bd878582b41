"""``nmrf explain``: one cycle of a finished run, its terms, and the highest path speed verified there."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest

from nmrf.pipeline.reporting import explain as ex
from nmrf.pipeline.reporting.reasons import cycle_reasons, derive_one
from tests.clirun import nmrf
from tests.conftest import SAMPLE

RUNS = SAMPLE / "lwa4p_runs.mcap"


@pytest.fixture(scope="module")
def run_dir(sample_check):
    """The paper model's check of the sample runs at 220/140 N (not every cycle is verified): the
    session's one run of it (conftest.sample_check); explain only reads the directory."""
    r, out, _ = sample_check
    assert r.returncode == 1, r.stderr
    return out


@pytest.fixture(scope="module")
def rebuilt(run_dir):
    s = json.loads((run_dir / "summary.json").read_text())
    return ex.rebuild(s, "summary.json")


def _first(df, reasons, wanted):
    idx = np.flatnonzero(reasons.to_numpy() == wanted)
    assert idx.size, f"the sample run has no {wanted} cycle"
    return int(idx[0])


def test_force_terms_add_up_to_the_verifiers_bounds(rebuilt):
    v = rebuilt.verifier
    rng = np.random.default_rng(3)
    for v_r, u in [(0.0, 0.0), (v.s.e_vel, 1.0), *rng.uniform([0, 0], [1.5, 60.0], size=(20, 2))]:
        tra, qs = ex.force_terms(v, float(v_r), float(u))
        f_tra, f_qs = v.forces(float(v_r), float(u))
        assert tra.total_N == pytest.approx(f_tra, rel=1e-9, abs=1e-9)
        assert qs.total_N == pytest.approx(f_qs, rel=1e-9, abs=1e-9)
        assert sum(tra.terms_N.values()) == pytest.approx(f_tra, rel=1e-9, abs=1e-9)
        assert qs.terms_N["hand_speed"] == 0.0                   # the clamped hand has no impact speed
        assert sum(tra.shares.values()) == pytest.approx(1.0)
    # a term without its quantity contributes nothing
    a, aq = ex.force_terms(v, 0.0, 0.0)
    assert a.terms_N["robot_speed"] == 0.0 and a.terms_N["input"] == 0.0 and aq.terms_N["robot_speed"] == 0.0


def test_refused_cycle_is_explained_and_reproduced(run_dir, rebuilt):
    df = pd.read_csv(run_dir / "verification.csv")
    s = json.loads((run_dir / "summary.json").read_text())
    reasons = cycle_reasons(df, s)
    k = _first(df, reasons, "f_tra_over_limit")
    r = nmrf("explain", run_dir, "--t", f"{df.t[k] + 0.003:.4f}", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["cycle"] == k and d["verified"] is False and d["reason"] == "f_tra_over_limit"
    assert d["reproduced"] is True
    assert d["f_tra_terms"]["total_N"] == pytest.approx(df.f_tra_pred[k], rel=1e-9)
    assert d["f_qs_terms"]["total_N"] == pytest.approx(df.f_qs_pred[k], rel=1e-9)
    # the bounds asked reproduce the recorded force through the verifier itself
    f_tra, f_qs = rebuilt.verifier.forces(d["v_r_asked_mps"], d["u_asked_mps2"])
    assert f_tra == pytest.approx(df.f_tra_pred[k], rel=1e-9) and f_qs == pytest.approx(df.f_qs_pred[k], rel=1e-9)
    assert d["f_tra_terms"]["dominant"] in ex.TERMS
    if "dominant_term" in df.columns and df.reason[k] == "f_tra_over_limit":
        assert d["f_tra_terms"]["dominant"] == df.dominant_term[k]
    # the speed found is verified by the same verifier in the same state, and the next step of the bisection is not
    s_max = d["max_path_speed"]
    assert s_max is not None and 0.0 <= s_max < 1.0
    from nmrf.pipeline.verification.maneuver import _candidate
    rp = ex.replay(rebuilt, k)
    dt = s["limits"]["cycle_s"]

    def verified(sd):
        return rp.ov.verifier.check(_candidate(rp.ov.path, rp.t_rel, rp.sig, sd, sd, dt), rp.t_s).verified
    assert verified(s_max)
    assert not verified(min(1.0, s_max + 1.01 * 0.1 / 2 ** ex.SPEED_BISECTIONS))
    assert d["max_flange_speed_mps"] == pytest.approx(s_max * rebuilt.path.interp(rebuilt.path.tool_speed, rp.sig))


def test_text_output_and_quiet(run_dir):
    df = pd.read_csv(run_dir / "verification.csv")
    k = _first(df, cycle_reasons(df, json.loads((run_dir / "summary.json").read_text())), "f_tra_over_limit")
    r = nmrf("explain", run_dir, "--cycle", k)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert 5 <= len(lines) <= 9
    assert lines[0].startswith(f"cycle {k} at t = ") and "NOT verified" in lines[0]
    assert any(line.startswith("f_tra = ") and "robot speed" in line and "hand speed" in line for line in lines)
    assert any("highest path speed verified here" in line for line in lines)
    q = nmrf("explain", run_dir, "--cycle", k, "--quiet")
    assert q.returncode == 0 and q.stdout.strip().splitlines() == lines[:1]


def test_verified_cycle_without_contact(run_dir):
    df = pd.read_csv(run_dir / "verification.csv")
    s = json.loads((run_dir / "summary.json").read_text())
    reasons = cycle_reasons(df, s)
    ok = np.flatnonzero(reasons.to_numpy() == "no_interaction")
    if not ok.size:
        pytest.skip("every cycle of the sample run has possible contact")
    d = json.loads(nmrf("explain", run_dir, "--cycle", int(ok[0]), "--json").stdout)
    assert d["verified"] and d["f_tra_terms"] is None and d["max_path_speed"] == 1.0


def test_older_output_without_reason_inputs_or_bounds(run_dir, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(run_dir, old)
    df = pd.read_csv(old / "verification.csv")
    recorded = cycle_reasons(df, json.loads((old / "summary.json").read_text()))
    df.drop(columns=[c for c in ("reason", "v_r_asked", "u_asked") if c in df.columns]).to_csv(
        old / "verification.csv", index=False)
    s = json.loads((old / "summary.json").read_text())
    s.pop("inputs", None)
    (old / "summary.json").write_text(json.dumps(s))
    k = _first(df, recorded, "f_tra_over_limit")
    r = nmrf("explain", old, "--cycle", k)
    assert r.returncode == 2 and "inputs.trajectory" in r.stderr and "--traj" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = nmrf("explain", old, "--cycle", k, "--traj", RUNS, "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["reason_recorded"] is False and d["reason"] == recorded[k]
    assert d["inputs_from"] == "the replayed cycle" and d["reproduced"] is True
    assert d["f_tra_terms"]["total_N"] == pytest.approx(df.f_tra_pred[k], rel=1e-9)


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s["limits"].pop("cycle_s"), "'limits.cycle_s'"),
    (lambda s: s.pop("assumptions"), "'assumptions'"),
    (lambda s: s["limits"].pop("tracking_error_m_mps"), "'tracking_error_m_mps'"),
])
def test_missing_summary_key_is_one_line_exit_2(run_dir, tmp_path, edit, needle):
    bad = tmp_path / "bad"
    shutil.copytree(run_dir, bad)
    s = json.loads((bad / "summary.json").read_text())
    edit(s)
    (bad / "summary.json").write_text(json.dumps(s))
    r = nmrf("explain", bad, "--cycle", 0)
    assert r.returncode == 2 and needle in r.stderr and "summary.json" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


@pytest.mark.parametrize("args, needle", [
    (["--t", "1e6"], "--t: 1e+06 s is outside the run"),
    (["--cycle", "999999"], "--cycle: cycle 999999 is outside"),
    ([], "exactly one"),
    (["--t", "0", "--cycle", "0"], "exactly one"),
])
def test_bad_cycle_choice(run_dir, args, needle):
    r = nmrf("explain", run_dir, *args)
    assert r.returncode == 2 and needle in r.stderr, r.stderr


def test_not_an_output_directory(tmp_path):
    r = nmrf("explain", tmp_path, "--cycle", 0)
    assert r.returncode == 2 and "verification.csv: no such file" in r.stderr


def test_derived_reasons():
    inf = math.inf
    assert derive_one(True, 0.0, 0.0, math.nan, 220, 140) == "no_interaction"
    assert derive_one(True, 100.0, 50.0, 1.0, 220, 140) == "forces_within_limits"
    assert derive_one(False, 300.0, 150.0, 1.0, 220, 140) == "f_tra_over_limit"
    assert derive_one(False, 200.0, 150.0, 1.0, 220, 140) == "f_qs_over_limit"
    assert derive_one(False, 100.0, 50.0, 1.0, 220, 140) == "joint_limits"
    assert derive_one(False, math.nan, math.nan, 1.0, 220, 140) == "joint_limits"
    assert derive_one(False, math.nan, math.nan, math.nan, 220, 140) == "numerical"
    assert derive_one(False, inf, 0.0, 1.0, 220, 140) == "numerical"      # an overflowed bound is no force verdict


def test_replay_reproduces_every_row_of_a_controller_run(tmp_path):
    """Under --limit-speed the cycle's state (path point, speed, fail-safe in force) exists only in the
    run: the replay must reach it exactly, so each replayed row is the recorded one."""
    from tests.test_verify import _traj_csv
    traj, _ = _traj_csv(tmp_path)
    out = tmp_path / "v"
    r = nmrf("verify-trajectory", traj, "--out", out, "--limit-speed", "--no-tracking", "--f-tra-lim", "220",
             "--f-qs-lim", "140")
    assert r.returncode in (0, 1), r.stderr
    df = pd.read_csv(out / "verification.csv")
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "limit-speed"
    rb = ex.rebuild(s, "summary.json")
    last = ex.replay(rb, len(df) - 1)
    assert last.decision.row()["t"] == pytest.approx(df.t.iloc[-1])
    for k in sorted({0, len(df) // 3, len(df) // 2, len(df) - 1}):
        rp = ex.replay(rb, k)
        row = rp.decision.row()
        for col in ("f_tra_pred", "f_qs_pred", "speed_mps", "path_s"):
            assert row[col] == pytest.approx(df[col][k], rel=1e-9, abs=1e-9, nan_ok=True), (k, col)
        assert row["reason"] == df.reason[k] and row["mode"] == df["mode"][k]
    d = json.loads(nmrf("explain", out, "--cycle", len(df) // 2, "--json").stdout)
    assert d["reproduced"] is True and d["run_mode"] == "limit-speed"
    assert d["path_speed"] is not None and 0.0 <= d["path_speed"] <= 1.0
