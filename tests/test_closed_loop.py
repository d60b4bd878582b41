"""The closed-loop simulation (``nmrf simulate --kind closed-loop``): determinism, the meaning of
``within_bound``, the tissue truth, and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from nmrf.pipeline.simulation import closed_loop as cl
from nmrf.pipeline.simulation import person
from nmrf.pipeline.simulation.montecarlo import (
    COLLISION_COLUMNS,
    episode_rows,
    episode_seeds,
    run_dask,
    run_local,
)
from nmrf.pipeline.simulation.sessions import _tissue_params
from tests.clirun import nmrf

PAPER = cl.Setup(model="paper", compare=False)


@pytest.fixture(scope="module")
def episodes():
    """Two episodes with the paper model, computed once (with the paper model the arm keeps moving
    near the hand, so there are collisions in verified cycles to check)."""
    return run_local(PAPER, 2, seed=7, record=False)


def _table(results):
    rows = episode_rows(results, PAPER)
    cols = [c for r in results for c in r.collisions]
    return pd.DataFrame(rows), pd.DataFrame(cols, columns=COLLISION_COLUMNS)


def test_an_episode_does_not_depend_on_the_episodes_before_it(episodes):
    """What makes the result independent of the worker count: episode i computed alone, in a fresh
    controller, from its own child seed, equals episode i computed after the others."""
    seqs = episode_seeds(7, 2)
    alone = cl.run_episode(PAPER, 1, seqs[1], False)
    a, b = _table([episodes[1]]), _table([alone])
    pd.testing.assert_frame_equal(a[0], b[0])
    pd.testing.assert_frame_equal(a[1], b[1])
    assert [r["mode"] for r in alone.rows] == [r["mode"] for r in episodes[1].rows]


def test_episodes_differ_from_each_other(episodes):
    a, b = episodes[0], episodes[1]
    assert a.truth["tissue"] != b.truth["tissue"] and a.truth["person"] != b.truth["person"]


@pytest.mark.slow
def test_same_seed_same_results_in_process_or_with_one_or_two_dask_workers():
    """``--workers 1`` runs in the command's own process (run_local); a cluster of any size must agree."""
    here = run_local(PAPER, 2, seed=3, record=False)
    one = run_dask(PAPER, 2, seed=3, workers=1, record=False)
    two = run_dask(PAPER, 2, seed=3, workers=2, record=False)
    for a, b, c in zip(_table(here), _table(one), _table(two)):
        pd.testing.assert_frame_equal(a, b)
        pd.testing.assert_frame_equal(a, c)


def test_within_bound_is_the_true_peak_against_the_bound_of_the_onset_cycle(episodes):
    """Recompute every collision's true peak from the contact states with the tissue law of
    ``person.hunt_crossley`` and compare it with the bound of the cycle in which it began."""
    n = 0
    for r in episodes:
        tissue = r.truth["tissue"]
        R = cl.IMPACTOR_RADIUS + tissue["hand_radius_m"]
        S = r.contact_states
        t = S[:, 0]
        f = np.empty(t.size)
        for i, row in enumerate(S):
            d = row[7:10] - row[1:4]
            dist = float(np.linalg.norm(d))
            f[i] = person.hunt_crossley(R - dist, float((row[4:7] - row[10:13]) @ (d / dist)), tissue)
        rows = pd.DataFrame(r.rows)
        onsets = [c["t_s"] for c in r.collisions]
        for j, c in enumerate(r.collisions):
            end = onsets[j + 1] if j + 1 < len(onsets) else math.inf
            sel = (t >= c["t_s"] - 1e-9) & (t < end - 1e-9)
            peak = float(f[sel].max())
            assert peak == pytest.approx(c["f_true_peak_N"], rel=1e-9)
            k = int(np.searchsorted(rows.t.to_numpy(), c["t_s"] + 1e-12, side="right")) - 1
            assert rows.t[k] <= c["t_s"] < rows.t[k] + 0.01 + 1e-9
            bound = float(rows.f_tra_pred[k])
            assert c["f_tra_pred_N"] == bound or (math.isnan(bound) and math.isnan(c["f_tra_pred_N"]))
            assert c["verified"] == (bool(rows.verified[k]) and math.isfinite(bound))
            assert c["within_bound"] == (math.isfinite(bound) and peak <= bound)
            n += 1
    assert n > 0, "the episodes should hold collisions"


def test_the_person_strikes_and_the_sensor_sees_it(episodes):
    cols = [c for r in episodes for c in r.collisions]
    strikes = [c for c in cols if c["activity"] == "strike"]
    assert strikes and max(c["closing_speed_mps"] for c in strikes) > 0.5
    big = [c for c in cols if c["f_true_peak_N"] > 50]
    # the F/T sensor (low-pass, noise, range) sees the collision, not exactly the true peak
    for c in big:
        assert 0.5 * c["f_true_peak_N"] < c["f_meas_peak_N"] < 1.2 * c["f_true_peak_N"] + 5
    # after a detected collision the arm brakes: the cycles right after the onset are reactions
    r = next(r for r in episodes if any(c["f_true_peak_N"] > 3 * cl.DETECT_N for c in r.collisions))
    c = next(c for c in r.collisions if c["f_true_peak_N"] > 3 * cl.DETECT_N)
    rows = pd.DataFrame(r.rows)
    after = rows[(rows.t > c["t_s"]) & (rows.t < c["t_s"] + 0.1)]
    assert after.reacting.any() and not after.verified[after.reacting].any()


def test_default_tissue_is_the_collision_simulators():
    """The model shipped for the closed loop is identified on the collision simulator's tissue: the
    defaults must be its ranges."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        t = _tissue_params(rng, "unconstrained")
        for k, v in t.items():
            lo, hi = person.TISSUE_DEFAULTS[k]
            assert lo <= v <= hi
    d = person.default_tissue().draw(np.random.default_rng(1))
    assert set(d) == set(person.TISSUE_DEFAULTS)


def test_tissue_overrides_fix_or_narrow_a_parameter(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"hand_mass_kg": 0.5, "exponent": [1.3, 1.4]}))
    t = person.load_tissue(p)
    draws = [t.draw(np.random.default_rng(i)) for i in range(20)]
    assert all(d["hand_mass_kg"] == 0.5 and 1.3 <= d["exponent"] <= 1.4 for d in draws)


def test_the_shipped_model_says_how_it_was_made():
    mf = cl.model_source("default")
    made = mf.extra["made_by"]
    assert any("nmrf identify" in c for c in made["commands"])
    assert mf.unconstrained is not None and mf.constrained is not None
    # identified where the closed loop asks it: collisions up to the person's strike speeds
    lo, hi = mf.validity["unconstrained"].v_h0_mps
    assert lo < -person.V_HAND_LIMIT_MPS


def _without_run_details(doc: dict) -> dict:
    """The model file less what differs between two runs of the same commands (the fit's seconds)
    and the two fields added to identify's output (description, made_by)."""
    doc = {k: v for k, v in doc.items() if k not in ("description", "made_by")}
    for kind in doc.get("fit", {}).values():
        kind.pop("seconds", None)
    return doc


@pytest.mark.slow     # simulate, ingest and identify: about 2 minutes on a quiet 2-core machine
def test_the_shipped_model_is_what_its_commands_make(tmp_path):
    """Provenance: the commands in the shipped model's made_by, run from a directory laid out as the
    repository root, make the same model (all but the run's seconds)."""
    import shlex
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    shipped = json.loads((root / "models" / "data" / cl.DEFAULT_MODEL).read_text())
    (tmp_path / "datasets" / "sample").mkdir(parents=True)
    (tmp_path / "datasets" / "sample" / "constrained.mcap").symlink_to(root / "datasets" / "sample" / "constrained.mcap")
    (tmp_path / "build" / "closed_loop_model").mkdir(parents=True)
    out = None
    for cmd in shipped["made_by"]["commands"]:
        argv = shlex.split(cmd)
        assert argv[0] == "nmrf"
        r = nmrf(*argv[1:], cwd=tmp_path)
        assert r.returncode == 0, (cmd, r.stderr)
        out = argv[argv.index("--out") + 1]
    made = json.loads((tmp_path / out).read_text())
    assert _without_run_details(made) == _without_run_details(shipped)


def test_a_slower_person_keeps_to_the_hand_speed_it_is_given():
    """--v-hand-max below 2 m/s is an assumption about the person: its hand never moves faster of its
    own accord (free legs, strikes at a moving tool); at the default its draws are the ISO person's."""
    ws = person.Workspace(0.5, 0.4, -1.0, 1.0)
    for v_max in (1.0, person.V_HAND_LIMIT_MPS):
        p = person.Person(np.random.default_rng(3), ws, v_max)
        x_prev, top, strikes = None, 0.0, 0
        dt = 1e-3
        for k in range(40000):
            t = k * dt
            tool = np.array([0.5 * math.cos(0.8 * t), 0.5 * math.sin(0.8 * t), 0.4])       # 0.4 m/s
            v_tool = 0.4 * np.array([-math.sin(0.8 * t), math.cos(0.8 * t), 0.0])
            x, v = p.intended(t, dt, tool, v_tool)
            if x_prev is not None:
                top = max(top, float(np.linalg.norm(x - x_prev)) / dt)
            x_prev = x
            if p.activity == "strike" and np.linalg.norm(x - tool) < 0.08:
                p.after_contact(t, x, v)            # as the closed loop does after a contact
                x_prev, strikes = None, strikes + 1
        assert strikes > 0 and top <= v_max * (1 + 1e-6), (v_max, top)
    a = person.Person(np.random.default_rng(5), ws)
    b = person.Person(np.random.default_rng(5), ws, person.V_HAND_LIMIT_MPS)
    for k in range(5000):
        t = k * 1e-3
        assert np.array_equal(a.intended(t, 1e-3, np.zeros(3), np.zeros(3))[0],
                              b.intended(t, 1e-3, np.zeros(3), np.zeros(3))[0])


@pytest.mark.parametrize("value", ["0", "0.1", "3", "nan", "-1"])
def test_a_hand_speed_bound_outside_the_persons_is_refused(tmp_path, value):
    out = tmp_path / "out"
    r = nmrf("simulate", "--kind", "closed-loop", "--episodes", "1", "--out", out, "--v-hand-max", value)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--v-hand-max" in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []
    r = nmrf("simulate", "--kind", "unconstrained", "--cases", "1", "--out", tmp_path / "x.mcap", "--v-hand-max", "1")
    assert r.returncode == 2 and "--v-hand-max" in r.stderr and "closed-loop" in r.stderr


@pytest.mark.parametrize("doc, words", [
    ({"k_eq_N_per_m_at_3mm": 1e12}, ["k_eq_N_per_m_at_3mm", "outside"]),
    ({"hand_mass_kg": -1}, ["hand_mass_kg", "outside"]),
    ({"exponent": [1.6, 1.2]}, ["exponent", "lo <= hi"]),
    ({"stiffness": 1}, ["unknown tissue parameter", "stiffness"]),
    ({"hand_mass_kg": "heavy"}, ["hand_mass_kg", "number"]),
    ([1, 2], ["JSON object"]),
])
def test_absurd_tissue_is_refused_in_one_line_and_nothing_is_written(tmp_path, doc, words):
    p = tmp_path / "tissue.json"
    p.write_text(json.dumps(doc))
    out = tmp_path / "out"
    r = nmrf("simulate", "--kind", "closed-loop", "--episodes", "1", "--out", out, "--tissue", p)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert str(p) in r.stderr and all(w in r.stderr for w in words), r.stderr
    assert not out.exists() and sorted(x.name for x in tmp_path.iterdir()) == ["tissue.json"]


@pytest.mark.slow     # > 3 s on a quiet 2-core machine: CI runs it with -m slow
def test_a_scheduler_that_does_not_answer_is_refused_in_one_line(tmp_path):
    out = tmp_path / "out"
    r = nmrf("simulate", "--kind", "closed-loop", "--episodes", "1", "--out", out, "--scheduler", "tcp://127.0.0.1:9")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--scheduler" in r.stderr and "tcp://127.0.0.1:9" in r.stderr and "within" in r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, words", [
    (["--robot", "ur99"], ["ur99"]),
    (["--model", "nosuch.json"], ["nosuch.json"]),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], ["--workers", "--scheduler"]),
    (["--cases", "3"], ["--cases", "closed-loop"]),
])
def test_other_bad_input_is_refused_before_any_work(tmp_path, args, words):
    out = tmp_path / "out"
    r = nmrf("simulate", "--kind", "closed-loop", "--episodes", "1", "--out", out, *args)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert all(w in r.stderr for w in words), r.stderr
    assert list(tmp_path.iterdir()) == []


def test_closed_loop_options_belong_to_closed_loop(tmp_path):
    r = nmrf("simulate", "--kind", "constrained", "--cases", "1", "--out", tmp_path / "x.mcap", "--episodes", "3")
    assert r.returncode == 2 and "--episodes" in r.stderr and "closed-loop" in r.stderr


@pytest.mark.slow
def test_the_cli_writes_the_named_outputs_and_verify_trajectory_rechecks_a_recording(tmp_path):
    out = tmp_path / "cl"
    r = nmrf("simulate", "--kind", "closed-loop", "--episodes", "1", "--seed", "5", "--out", out, "--model", "paper")
    assert r.returncode == 0, r.stderr
    ep = pd.read_csv(out / "episodes.csv")
    assert list(ep.columns[:4]) == ["episode", "completion_s", "nominal_s", "collisions"]
    cols = pd.read_csv(out / "collisions.csv")
    assert list(cols.columns[:8]) == ["episode", "t_s", "closing_speed_mps", "f_true_peak_N", "f_meas_peak_N",
                                      "f_tra_pred_N", "verified", "within_bound"]
    assert int(ep.collisions[0]) == len(cols)
    summ = json.loads((out / "summary.json").read_text())
    for key in ("above_bound_in_verified_cycles", "above_limit", "ratio_completion_vs_nominal",
                "ratio_completion_vs_iso_speed", "ratio_tracking_vs_no_tracking"):
        assert key in summ
    assert list((out / "plots").glob("*.png"))
    rec = out / "recordings" / "episode_000.mcap"
    v = nmrf("verify-trajectory", rec, "--out", tmp_path / "v", "--model", "paper")
    assert v.returncode in (0, 1), v.stderr            # 1: not every recorded cycle verified (check mode)
    vs = json.loads((tmp_path / "v" / "summary.json").read_text())
    assert vs["tracking"] and vs["collisions"] is not None


def test_the_assumed_tracking_error_bounds_what_the_simulated_arm_does(episodes):
    """The controller's tracking-error bound comes from the simulated impedance (its worst case over
    the arm truth's ranges), not from the verify default: every episode's measured largest error
    lies within it, and episodes.csv states both."""
    s = cl.shared(cl.setup_key(PAPER)).settings[True]
    assert (s.e_pos, s.e_vel) == pytest.approx(cl.tracking_error_bound(
        cl.shared(cl.setup_key(PAPER)).impactor, cl.shared(cl.setup_key(PAPER)).path, cl.model_source("paper").robot))
    rows = pd.DataFrame(episode_rows(episodes, PAPER))
    assert (rows.assumed_tracking_error_m == s.e_pos).all() and (rows.assumed_tracking_error_mps == s.e_vel).all()
    assert (rows.max_tracking_error_m > 0).all()
    assert (rows.max_tracking_error_m <= s.e_pos).all() and (rows.max_tracking_error_mps <= s.e_vel).all()
    assert not rows.tracking_error_exceeded.any()


def test_the_tracking_error_bound_covers_other_arms_and_brakes():
    """The bound is chosen at the corners of the arm truth's ranges with brakes at fixed points; arm
    truths drawn inside the ranges (as episodes draw them), braked at other points and rates (up to
    the brake table's), lag less. And the margin is a margin: the corners alone come within it."""
    from nmrf.pipeline.simulation.sessions import _arm_params
    sh = cl.shared(cl.setup_key(PAPER))
    rob = cl.model_source("paper").robot
    e_pos, e_vel = cl.tracking_error_bound(sh.impactor, sh.path, rob)
    rng = np.random.default_rng(2)
    truths = [_arm_params(rng) for _ in range(12)]
    brakes = []
    for sig in rng.uniform(0.05, 0.95, 10) * sh.path.T:
        beta = float(sh.path.brake_tables[0][sh.path.cell(float(sig))])
        if beta > 0:
            brakes.append((float(sig), float(rng.uniform(0.3, 1.0)) * beta))
    e, v = cl.impedance_lag(sh.impactor, sh.path, rob, truths, brakes)
    assert 0.3 * e_pos < e <= e_pos and 0.3 * e_vel < v <= e_vel


def test_an_episode_above_the_assumed_tracking_error_is_flagged(episodes, tmp_path):
    """Told a tracking error far below what the arm does, episodes.csv and the summary flag the
    episode (the CLI turns the summary's list into its warning line)."""
    from nmrf.pipeline.simulation.montecarlo import summary
    tight = cl.Setup(model="paper", compare=False, tracking_error=(1e-4, 1e-3))
    res = run_local(tight, 1, seed=7, record=False)
    rows = episode_rows(res, tight)
    assert rows[0]["tracking_error_exceeded"] and rows[0]["assumed_tracking_error_m"] == 1e-4
    summ = summary(res, tight, 7, "local", 0.0)
    assert summ["episodes_tracking_error_exceeded"] == [0]
    assert summ["tracking_error_bound_m_mps"] == [1e-4, 1e-3]


def test_no_verdict_rests_on_an_arm_farther_from_its_command_than_assumed(episodes):
    """The controller holds while the arm lags its command by more than the assumed tracking error
    (pushed below the detection threshold, or recovering from a collision): such cycles verify
    nothing, and every collision that began in a verified cycle began with the arm within it."""
    s = cl.shared(cl.setup_key(PAPER)).settings[True]
    held = verified = 0
    for r in episodes:
        rows = pd.DataFrame(r.rows)
        lag = rows.lag_hold.to_numpy(bool)
        assert not rows.verified.to_numpy(bool)[lag].any()
        held += int(lag.sum())
        for c in r.collisions:
            if c["verified"]:
                verified += 1
                assert c["tracking_error_at_onset_m"] <= s.e_pos
    assert verified > 0


def test_the_free_hand_never_outruns_the_assumed_hand_speed():
    """The episode (seed 0, episode 18, default model) where the hand, let go by the reflex after a
    contact, ran on at the reflex's speed to the next 1 kHz update and was snapped onto the person's
    next leg: one millisecond at 2.29 m/s, above the 2 m/s the controller assumes."""
    seq = episode_seeds(0, 19)[18]
    r = cl.run_episode(cl.Setup(compare=False), 18, seq, False)
    assert r.collisions and 1.5 < r.max_hand_speed_mps <= person.V_HAND_LIMIT_MPS * (1 + 1e-9)


def test_a_2_mps_strike_on_the_arm_at_rest_exceeds_the_hand_limit_on_the_default_tissue():
    """Why a verifier cannot verify near a 2 m/s hand on this tissue, whatever its model: the tissue
    truth at its mid values, struck at 2 m/s by the hand on an arm at rest, already feels more than
    the hands' 280 N (ISO/TS 15066's body model says ~400 N), and at the stiff corner of the ranges
    far more; at 1 m/s the mid tissue stays well below the limit (docs/results.md)."""
    from nmrf.pipeline.simulation.sessions import ARM_RANGES, HAND_RANGES, TISSUE_RANGES_UNCONSTRAINED, strike_at_rest_peak

    def corner(f):       # every range at the fraction f of its way from lo to hi
        pick = {k: lo + f * (hi - lo) for k, (lo, hi) in {**TISSUE_RANGES_UNCONSTRAINED, **HAND_RANGES}.items()}
        tissue = {k: pick[k] for k in TISSUE_RANGES_UNCONSTRAINED}
        hand = {"mass_kg": pick["hand_mass_kg"], "radius_m": pick["hand_radius_m"],
                "arm_stiffness_N_per_m": pick["arm_stiffness_N_per_m"], "arm_damping_Ns_per_m": pick["arm_damping_Ns_per_m"],
                "reaction_time_s": pick["reaction_time_s"], "retreat_speed_mps": pick["retreat_speed_rel_mps"]}
        lo, hi = ARM_RANGES["apparent_mass_kg"]
        arm = {"apparent_mass_kg": lo + f * (hi - lo), "mass_estimate_error": 0.0, "delay_cycles": 1,
               "joint_friction_Ns_per_m": 0.0}
        return tissue, hand, arm
    mid, stiff = corner(0.5), corner(1.0)
    f2, f1 = strike_at_rest_peak(2.0, *mid), strike_at_rest_peak(1.0, *mid)
    assert f2 > 280.0 and strike_at_rest_peak(2.0, *stiff) > 1.5 * 280.0
    assert f1 < 0.75 * 280.0 < f2
    # the force grows with the closing speed (the hand's momentum into a stiffening tissue)
    assert strike_at_rest_peak(1.5, *mid) > f1


def test_the_closed_loops_contact_law_is_the_collision_simulators():
    """The model is identified on the collision simulator's contact force and checked against the
    closed loop's (``person.hunt_crossley``, which the episodes' peaks are recomputed with above): the
    two laws must give the same force for the same tissue, compression and compression rate."""
    from nmrf.pipeline.simulation.sessions import IMPACTOR_RADIUS, _free_hand_contact
    rng = np.random.default_rng(4)
    for _ in range(50):
        tissue = person.default_tissue().draw(rng)
        law = _free_hand_contact(tissue, {"radius_m": tissue["hand_radius_m"]})
        R = IMPACTOR_RADIUS + tissue["hand_radius_m"]
        for delta in (-1e-3, 2e-4, 1e-3, 4e-3):
            v_r, v_h = float(rng.uniform(-0.5, 2.0)), float(rng.uniform(-2.0, 0.5))
            F, *_ = law(0.0, 0.0, 0.0, v_r, 0.0, 0.0, R - delta, 0.0, 0.0, v_h, 0.0, 0.0)
            assert F == pytest.approx(person.hunt_crossley(delta, v_r - v_h, tissue), rel=1e-12, abs=1e-12)
