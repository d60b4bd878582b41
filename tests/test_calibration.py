"""Calibration of identified sets (pipeline/stages/identify.py): the recording split, the cross-fit
floor of δ (every held-out score of the fit part's refits), the speed-adaptive score scale, and the
guarantee as the model file and the summary line carry it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from nmrf.models.collision import ConstrainedCollision, SpeedTerm
from nmrf.models.modelfile import ModelFile, from_dict, load
from nmrf.pipeline.stages import conformance
from nmrf.pipeline.stages.cases import CaseSet
from nmrf.pipeline.stages.identify import (
    FITTED_SCALE_FACTORS,
    ConformantIdentification,
    SpeedScale,
    SplitConformal,
    closing_speeds,
    normalised_scores,
    widen,
)
from nmrf.pipeline.verification.domain import model_sets_report

from nmrf.errors import InputError
from nmrf.sets import Box, Interval
from tests.clirun import nmrf
from tests.test_identify import ROBOT, _offset_cases, _write_cases


def test_speed_scale_grows_with_closing_speed_and_keeps_a_floor():
    sc = SpeedScale(0.5)
    s = np.linspace(0.0, 3.0, 301)
    sig = sc(s)
    assert sig[0] == 1.0 and np.all(np.diff(sig) > 0.0) and np.all(sig >= 1.0)    # floor at standstill
    assert sc(0.5) == pytest.approx(2.0) and sc(-0.5) == sc(0.5)                    # |s|, 2 at s_ref
    assert np.all(SpeedScale()(s) == 1.0) and SpeedScale.from_speeds("speed", np.zeros(4)) == SpeedScale()
    assert SpeedScale.from_speeds("speed", [0.2, 0.6]).s_ref_mps == pytest.approx(0.4)
    # the widened model's set at closing speed s grows by a·δ·σ(s) on each side, read through the model
    # class (V_over: V plus V_speed at the speed), i.e. monotone in s, and δ at s = 0
    m = ConstrainedCollision(ROBOT, 500.0, 25000.0, Box.zeros(2), Interval(-1.0, 2.0), 0.02, SpeedTerm(3.0, 4.0))
    w = widen(m, 5.0, (1.5, 0.5), sc)
    grow_hi = np.array([w.V_over(Interval(x, x)).hi - m.V_over(Interval(x, x)).hi for x in s])
    grow_lo = np.array([m.V_over(Interval(x, x)).lo - w.V_over(Interval(x, x)).lo for x in s])
    assert grow_hi == pytest.approx(1.5 * 5.0 * sig) and grow_lo == pytest.approx(0.5 * 5.0 * sig)
    # a case's score is its miss over a·σ(s): equal to δ exactly on the widened set's edge
    sc_ = normalised_scores(np.array([1.5 * 5.0 * 3.0]), np.array([0.0]), np.array([1.0]), (1.5, 0.5), sc)
    assert sc_ == pytest.approx([5.0])


def test_speed_scale_needs_the_speed_term_and_cv_plus_is_gone():
    with pytest.raises(InputError, match="speed term"):
        ConformantIdentification("constrained", coverage=0.9, scale="speed")
    with pytest.raises(InputError, match="calibration must be one of"):
        ConformantIdentification("constrained", coverage=0.9, calibration="bootstrap")
    with pytest.raises(InputError, match="calibration must be one of"):
        ConformantIdentification("constrained", coverage=0.9, calibration="cv-plus")           # removed: unsound
    with pytest.raises(InputError, match="speed term"):
        ConformantIdentification("unconstrained", coverage=0.9, scale="fitted")
    assert ConformantIdentification("constrained", speed_term=True).scale == "speed"
    assert ConformantIdentification("unconstrained", speed_term=True).scale == "constant"      # split: measured, no gain
    # cross-fit: chosen on the development draws (DEFAULT_SCALE)
    assert ConformantIdentification("unconstrained", speed_term=True, calibration="cross-fit").scale == "fitted"
    assert ConformantIdentification("constrained", speed_term=True, calibration="cross-fit").scale == "constant"
    assert ConformantIdentification("constrained").scale == "constant"


def _grid_width(sc: SpeedScale, heldout, shape, speeds) -> float:
    """The widening that covers every held-out score with scale ``sc``, as a mean over ``speeds`` [N]."""
    return float(np.max(normalised_scores(*heldout, shape, sc), initial=0.0)) * float(np.mean(sc(speeds)))


def test_fitted_scale_follows_how_the_held_out_misses_grow_with_speed():
    speeds = np.linspace(0.1, 1.0, 10)
    ref, zero, shape = float(np.mean(speeds)), np.zeros(10), (1.2, 0.8)
    # misses in proportion to the closing speed: the steepest scale of the grid
    steep = SpeedScale.fitted(speeds, (4.0 * speeds, zero, speeds), shape)
    assert steep.s_ref_mps == pytest.approx(min(FITTED_SCALE_FACTORS) * ref) and steep.fitted_from_mps == pytest.approx(ref)
    # the same miss at every speed: the constant scale (the additive δ)
    flat = SpeedScale.fitted(speeds, (zero, np.full(10, 3.0), speeds), shape)
    assert flat.slope_per_mps == 0.0 and np.all(flat(speeds) == 1.0) and flat.fitted_from_mps == pytest.approx(ref)
    # no held-out miss: nothing to choose by, the speed scale 1 + s/s_mean
    assert SpeedScale.fitted(speeds, (zero, zero, speeds), shape).s_ref_mps == pytest.approx(ref)
    # any misses: the least covering width over the grid (brute force), and widening by it covers every miss
    rng = np.random.default_rng(11)
    for _ in range(30):
        up = rng.exponential(2.0, 10) * (rng.random(10) < 0.4) * (1.0 + rng.random() * 6.0 * speeds)
        dn = rng.exponential(1.0, 10) * (rng.random(10) < 0.2)
        held = (up, dn, speeds)
        sc = SpeedScale.fitted(speeds, held, shape)
        grid = [SpeedScale(ref * f, ref) for f in FITTED_SCALE_FACTORS]
        assert _grid_width(sc, held, shape, speeds) <= min(_grid_width(g, held, shape, speeds) for g in grid) * (1 + 1e-9)
        delta = float(np.max(normalised_scores(up, dn, speeds, shape, sc)))
        assert np.all(shape[0] * delta * sc(speeds) >= up - 1e-12) and np.all(shape[1] * delta * sc(speeds) >= dn - 1e-12)


def test_fitted_scale_is_chosen_without_the_calibration_cases_and_stated():
    """The fitted scale is a function of the fit part alone (so the split conformal bound is untouched):
    pushing the calibration cases' forces far up changes δ, never the scale; the model file and the
    guarantee say how it was chosen."""
    cases = _in_recordings(_offset_cases(14, seed=8), [5, 5, 4])
    kw = dict(folds=0, coverage=0.8, popsize=4, maxiter=4, local_maxfev=30, speed_term=True, calibration="cross-fit",
              scale="fitted")
    est = ConformantIdentification("constrained", **kw).fit(cases)
    cal = est.calibration_
    by_id = {c: i for i, c in enumerate(cases.case_ids)}
    F = cases.subset(np.array([by_id[c] for c in cal.fit_ids_]))
    assert cal.scale_ == SpeedScale.fitted(closing_speeds(F), cal.fit_part_heldout_, cal.shape_)
    assert cal.scale_.fitted_from_mps == pytest.approx(float(np.mean(closing_speeds(F))))
    pushed = CaseSet(cases.kind, cases.case_ids, cases.sources, cases.t, cases.f.copy(), cases.u, cases.v_r0,
                     cases.v_h0, cases.robot)
    cal_rows = np.array([by_id[c] for c in cal.calibration_ids_])
    pushed.f[cal_rows] += 40.0
    other = ConformantIdentification("constrained", **kw).fit(pushed).calibration_
    assert other.calibration_ids_ == cal.calibration_ids_ and other.fit_ids_ == cal.fit_ids_
    assert other.scale_ == cal.scale_ and other.delta_N_ > cal.delta_N_ + 1.0
    assert np.all(conformance.check(est.model_, cases).conformant)           # k = n_c: every case inside
    rec = est.fit_record(cases)
    assert rec["calibrated"]["score_scale"]["fitted"]["fit_part_mean_closing_speed_mps"] == pytest.approx(
        cal.scale_.fitted_from_mps)
    assert "chosen on the fit part's held-out refit scores alone" in rec["guarantee"]
    assert f"{cal.rank_}/({cal.n_calibration_}+1)" in rec["guarantee"]
    assert "fitted on the fit part" in cal.summary_text()


def _in_recordings(cases: CaseSet, sizes) -> CaseSet:
    """``cases`` as if recorded in len(sizes) recordings of the given numbers of cases."""
    sources = [f"rec{j}.mcap" for j, n in enumerate(sizes) for _ in range(n)]
    assert len(sources) == cases.m
    return CaseSet(cases.kind, cases.case_ids, sources, cases.t, cases.f, cases.u, cases.v_r0, cases.v_h0, cases.robot)


def test_recording_split_calibrates_on_recordings_the_fit_part_has_not_seen():
    cases = _in_recordings(_offset_cases(12, seed=4), [4, 3, 5])
    sc = SplitConformal(0.8, split_by="source")
    for seed in range(6):
        order = sc.split_order(cases, seed)
        assert sorted(order) == list(range(cases.m))
        src = [cases.sources[i] for i in order]
        # whole recordings one after the other: each recording's cases are contiguous in the order
        runs = [s for j, s in enumerate(src) if j == 0 or s != src[j - 1]]
        assert len(runs) == 3 == len(set(runs))
        n_cal = sc.n_calibration(cases.m)
        cal, fit = set(src[:n_cal]), set(src[n_cal:])
        assert len(cal & fit) <= 1                                   # only the recording the split cuts is in both
    # one recording: the random case split, as before the recording split existed
    one = _in_recordings(_offset_cases(12, seed=4), [12])
    assert np.array_equal(sc.split_order(one, 3), SplitConformal(0.8).split_order(one, 3))
    assert np.array_equal(SplitConformal(0.8).split_order(one, 3), np.random.default_rng(3).permutation(12))


def test_cross_fit_delta_covers_every_held_out_score_and_states_the_split_guarantee(capsys):
    """A small cross-fit identification: δ is at least the k-th calibration score and every held-out score
    of the fit part's refits, so the widening at each fit-part case's closing speed is at least the miss
    of that case from the refit that left it out (checked from the raw misses and the sets' V, V_speed), the sets contain split conformal's own, the guarantee is
    split conformal's k/(n_c + 1) and the model file and summary line say which method it was."""
    cases = _in_recordings(_offset_cases(14, seed=8), [5, 5, 4])
    est = ConformantIdentification("constrained", folds=0, coverage=0.8, popsize=4, maxiter=4, local_maxfev=30,
                                   speed_term=True, calibration="cross-fit", scale="speed").fit(cases)
    cal = est.calibration_
    assert est.scale == "speed" and cal.split_by == "source" and cal.cross_fit
    n_c, k = cal.n_calibration_, cal.rank_
    assert est.guaranteed_coverage_ == pytest.approx(k / (n_c + 1)) and k == math.ceil((n_c + 1) * 0.8)
    assert cal.delta_N_ >= np.sort(cal.scores_N_)[k - 1] and cal.delta_N_ >= cal.fit_part_scores_N_.max()
    up, dn, s = cal.fit_part_heldout_
    assert up.size == cal.n_fit_ and np.all(up >= 0.0) and np.all(dn >= 0.0)
    m, f = est.model_, cal.fit_model_
    assert np.all(m.V.hi + m.V_speed.hi * s >= f.V.hi + f.V_speed.hi * s + up - 1e-9)
    assert np.all(m.V.lo - m.V_speed.lo * s <= f.V.lo - f.V_speed.lo * s - dn + 1e-9)
    # split conformal's set on the same fit part and calibration cases lies inside
    by_id = {c: i for i, c in enumerate(cases.case_ids)}
    C = cases.subset(np.array([by_id[c] for c in cal.calibration_ids_]))
    plain, d0, _, _ = SplitConformal(0.8).calibrate(f, C, cal.shape_, scale=cal.scale_)
    assert d0 <= cal.delta_N_ and m.V.lo <= plain.V.lo and m.V.hi >= plain.V.hi
    assert m.V_speed.lo >= plain.V_speed.lo and m.V_speed.hi >= plain.V_speed.hi
    assert np.all(conformance.check(m, cases).conformant)        # k = n_c: every training case is inside
    other = load("paper").unconstrained
    mf = ModelFile(cases.robot, unconstrained=other, constrained=m, fit={"constrained": est.fit_record(cases)},
                   validity={"constrained": est.validity_})
    back = from_dict(json.loads(mf.dumps()))
    fit = back.fit["constrained"]
    assert fit["calibration"] == "cross-fit" and fit["calibrated"]["calibration"] == "cross-fit"
    assert fit["calibrated"]["split_by"] == "source"
    assert fit["guaranteed_coverage"] == pytest.approx(k / (n_c + 1))
    assert cal.unseen_recordings_ == 1 == fit["calibrated"]["calibration_recordings_unseen_by_fit"]    # 7 = 5 + 2 of 14
    assert "1 recording(s) the fit part has not seen" in fit["guarantee"] and "k/(n_c+1)" in fit["guarantee"]
    assert len(fit["calibrated"]["fit_part_heldout_scores_N"]) == cal.n_fit_
    rep = model_sets_report(back)["constrained"]
    assert rep["guaranteed_coverage"] == pytest.approx(k / (n_c + 1))
    from nmrf.cli.identify import _report_generalisation
    _report_generalisation({"constrained": (est, cases)}, 0.8)
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert f">= {k / (n_c + 1):.3f}" in line and "cross-fit split conformal" in line and "V_speed by" in line
    assert "1 recording(s) the fit part has not seen" in line


def test_cli_calibration_option_refuses_bad_values(tmp_path):
    p = _write_cases(tmp_path / "c.parquet", _offset_cases(4, seed=5))
    for args, needle in ((("--calibration", "bootstrap"), "--calibration"), (("--calibration", "cv-plus"), "--calibration")):
        bad = tmp_path / "bad.json"
        r = nmrf("identify", p, "--out", bad, "--folds", "0", *args)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, r.stderr
        assert not bad.exists()
