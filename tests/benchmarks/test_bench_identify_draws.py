"""Does the coverage hold for the lab's own training draw? (run with ``./dev bench``; slow)

The guarantees of ``identify``'s calibrations are marginal: over training draws. A lab has one
draw. This benchmark repeats the identification over ``NMRF_BENCH_DRAWS`` (default 6) training
draws per kind, each of 40 collisions from ``NMRF_BENCH_TRAIN_SESSIONS`` (default 4) simulated
sessions of 10 (each session draws its own sensor bias, noise and bandwidth, each collision its
own tissue), and checks every calibrated model on the same unseen collisions of
``test_bench_identify_unseen.py`` (5 sessions of 40 per kind, ``NMRF_BENCH_UNSEEN_SESSIONS``).

Contact class: ``nmrf identify``'s default (``nmrf.conventions.CONTACT_DEFAULT``, the Zener class), which
is what a user gets; ``NMRF_BENCH_CONTACT=kelvin`` runs the paper's class (the estimator's own default).

Development draws: ``NMRF_BENCH_DEVELOPMENT=1`` runs other seeds, used by no benchmark table, on which a
calibration method is chosen before the benchmark draws are run (training draws 50, 51, ... of
``NMRF_BENCH_DRAWS``, default 8 there; unseen sessions ``UNSEEN_SEED + 50 + j`` of
``NMRF_BENCH_UNSEEN_SESSIONS``, default 4 there). Never choose a method, or a constant of one, on the
benchmark draws 0, 1, ...

Methods, all with the speed term (the CLI default), 5-fold CV, target 0.95. Two identifications
per draw, ``split`` and ``cross-fit`` (timed: ``seconds`` wall and ``*_cpu`` CPU of the whole
``fit`` including CV); the other rows re-calibrate one of their fit parts (well under a second):

- ``split-constant``, ``split-speed``, ``split-fitted``: split conformal on a random half of the cases,
  additive δ, the speed score σ(s) = 1 + s/s_ref, or σ's s_ref chosen on the fit part's held-out refit
  scores (``SpeedScale.fitted``),
- ``recordings-speed``: calibration cases from recordings the fit part has not seen, speed score,
  δ from the calibration cases alone (what the recording split does by itself),
- ``cross-fit-constant``, ``cross-fit-speed``, ``cross-fit-fitted``: the same split, δ also covering
  the fit part's held-out scores.

Each identification runs its calibration's default scale per kind (``DEFAULT_SCALE``), and its sets are
checked to be its row's.

Reported per method and kind: per-draw unseen coverage, worst miss [N], mean set width [N] on the
unseen cases, the share of draws at >= 95 %, the spread of widths, the coverage of the fastest
third of closing speeds. ``NMRF_BENCH_CACHE=DIR`` keeps the case tables;
``NMRF_BENCH_OUT=FILE.json`` writes the figures.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
from nmrf.conventions import CONTACT_DEFAULT
from nmrf.pipeline.stages import conformance
from nmrf.pipeline.stages.identify import (
    ConformantIdentification,
    SpeedScale,
    SplitConformal,
    closing_speeds,
    normalised_scores,
    width_cost,
)

from tests.benchmarks.test_bench_identify_unseen import (
    SESSION_CASES,
    UNSEEN_SEED,
    _concat,
    _session_cases,
    _training,
    write_bench_out,
)

COVERAGE = 0.95
#: first training draw and unseen-session offset of the development draws (NMRF_BENCH_DEVELOPMENT=1)
DEVELOPMENT_OFFSET = 50
METHODS = ("split-constant", "split-speed", "split-fitted", "recordings-speed", "cross-fit-constant",
           "cross-fit-speed", "cross-fit-fitted")


def _figures(model, unseen, fast) -> dict:
    chk = conformance.check(model, unseen)
    return {"coverage": float(chk.conformant.mean()),
            "worst_miss_N": float(chk.max_violation_N.max()),
            "mean_width_N": width_cost(model, unseen, chk) / (unseen.m * float(unseen.t[-1])),
            "fast_third_coverage": float(chk.conformant[fast].mean()),
            "slow_two_thirds_coverage": float(chk.conformant[~fast].mean()),
            "V": [model.V.lo, model.V.hi], "V_speed": [model.V_speed.lo, model.V_speed.hi]}


def _recalibrated(cal: SplitConformal, tr, scale: str, cross_fit: bool):
    """The sets of ``cal``'s fit part calibrated again on its calibration cases with another scale (and
    with or without the fit part's held-out scores as the floor of δ)."""
    by_id = {c: i for i, c in enumerate(tr.case_ids)}
    F = tr.subset(np.array([by_id[c] for c in cal.fit_ids_]))
    C = tr.subset(np.array([by_id[c] for c in cal.calibration_ids_]))
    sc = (SpeedScale.fitted(closing_speeds(F), cal.fit_part_heldout_, cal.shape_) if scale == "fitted"
          else SpeedScale.of(scale, F))
    floor = float(np.max(normalised_scores(*cal.fit_part_heldout_, cal.shape_, sc))) if cross_fit else 0.0
    model, _, _, _ = SplitConformal(COVERAGE).calibrate(cal.fit_model_, C, cal.shape_, scale=sc, floor=floor)
    return model


def _models(kind: str, tr, contact: str) -> tuple[dict, dict, dict]:
    """(models by method, guarantees by method, seconds by identification)"""
    c0 = time.process_time()
    split = ConformantIdentification(kind, folds=5, coverage=COVERAGE, speed_term=True, calibration="split",
                                     contact=contact).fit(tr)
    c1 = time.process_time()
    cross = ConformantIdentification(kind, folds=5, coverage=COVERAGE, speed_term=True, calibration="cross-fit",
                                     contact=contact).fit(tr)
    c2 = time.process_time()
    s_cal, x_cal = split.calibration_, cross.calibration_
    models = {"split-constant": _recalibrated(s_cal, tr, "constant", False),
              "split-speed": _recalibrated(s_cal, tr, "speed", False),
              "split-fitted": _recalibrated(s_cal, tr, "fitted", False),
              "recordings-speed": _recalibrated(x_cal, tr, "speed", False),
              "cross-fit-constant": _recalibrated(x_cal, tr, "constant", True),
              "cross-fit-speed": _recalibrated(x_cal, tr, "speed", True),
              "cross-fit-fitted": _recalibrated(x_cal, tr, "fitted", True)}
    # each identification's own sets are the re-calibration of its scale (checked, not assumed)
    for est, name in ((split, "split"), (cross, "cross-fit")):
        own = models[f"{name}-{est.scale}"]
        assert own.V == est.model_.V and own.V_speed == est.model_.V_speed
    guarantees = {m: (s_cal if m.startswith("split") else x_cal).guaranteed_coverage_ for m in METHODS}
    return models, guarantees, {"split": split.seconds_, "cross-fit": cross.seconds_,
                                "split_cpu": c1 - c0, "cross-fit_cpu": c2 - c1}


@pytest.mark.parametrize("kind", ["unconstrained", "constrained"])
def test_coverage_per_training_draw(benchmark, tmp_path, kind):
    development = os.environ.get("NMRF_BENCH_DEVELOPMENT", "") not in ("", "0")
    first = DEVELOPMENT_OFFSET if development else 0
    draws = int(os.environ.get("NMRF_BENCH_DRAWS", "8" if development else "6"))
    train_sessions = int(os.environ.get("NMRF_BENCH_TRAIN_SESSIONS", "4"))
    n_unseen = int(os.environ.get("NMRF_BENCH_UNSEEN_SESSIONS", "4" if development else "5"))
    contact = os.environ.get("NMRF_BENCH_CONTACT", CONTACT_DEFAULT)
    unseen = _concat([_session_cases(kind, SESSION_CASES, UNSEEN_SEED[kind] + first + j, tmp_path)
                      for j in range(n_unseen)])
    s = closing_speeds(unseen)
    fast = s >= np.quantile(s, 2.0 / 3.0)
    trainings = [_training(kind, first + d, train_sessions, tmp_path) for d in range(draws)]
    fits = benchmark.pedantic(lambda: [_models(kind, tr, contact) for tr in trainings], rounds=1, iterations=1)
    rows = []
    for d, (tr, (models, guarantees, seconds)) in enumerate(zip(trainings, fits), start=first):
        rows.append({"draw": d, "n_train": tr.m, "seconds": seconds,
                     **{m: {**_figures(models[m], unseen, fast), "guaranteed_coverage": guarantees[m]} for m in METHODS}})
    summary = {"kind": kind, "contact": contact, "development": development, "coverage_target": COVERAGE,
               "train_sessions": train_sessions, "n_unseen": unseen.m,
               "fast_third_from_mps": float(np.quantile(s, 2.0 / 3.0)), "draws": rows, "methods": {}}
    for m in METHODS:
        cov = np.array([r[m]["coverage"] for r in rows])
        wid = np.array([r[m]["mean_width_N"] for r in rows])
        summary["methods"][m] = {
            "draws_at_or_above_95": int(np.sum(cov >= 0.95)), "draws": len(rows),
            "mean_coverage": float(cov.mean()), "min_coverage": float(cov.min()),
            "mean_width_N": float(wid.mean()), "width_range_N": [float(wid.min()), float(wid.max())],
            "worst_miss_N": float(max(r[m]["worst_miss_N"] for r in rows)),
            "mean_fast_third_coverage": float(np.mean([r[m]["fast_third_coverage"] for r in rows])),
            "guaranteed_coverage": [r[m]["guaranteed_coverage"] for r in rows]}
    summary["seconds"] = {k: [r["seconds"][k] for r in rows] for k in ("split", "cross-fit", "split_cpu", "cross-fit_cpu")}
    benchmark.extra_info.update(json.loads(json.dumps(summary)))
    print(f"\n{kind} ({contact}{', development draws' if development else ''}): {unseen.m} unseen collisions, "
          f"training {train_sessions} sessions x {40 // train_sessions}")
    print(f"{'draw':>4} " + " ".join(f"{m:>26}" for m in METHODS))
    for r in rows:
        print(f"{r['draw']:>4} " + " ".join(f"{100 * r[m]['coverage']:5.1f}% {r[m]['worst_miss_N']:5.1f}N "
                                              f"{r[m]['mean_width_N']:6.1f}N" for m in METHODS))
    for m, v in summary["methods"].items():
        print(f"{m:>18}: {v['draws_at_or_above_95']}/{v['draws']} draws >= 95 %, mean {100 * v['mean_coverage']:.1f} %, "
              f"min {100 * v['min_coverage']:.1f} %, width {v['mean_width_N']:.1f} N "
              f"({v['width_range_N'][0]:.1f}-{v['width_range_N'][1]:.1f}), fast third {100 * v['mean_fast_third_coverage']:.1f} %")
    print("seconds:", summary["seconds"])
    write_bench_out(f"{kind}_{contact}" + ("_development" if development else ""), summary)
    for r in rows:
        for m in METHODS:
            assert r[m]["guaranteed_coverage"] >= COVERAGE - 1e-12
