"""Do identified models hold on collisions they have not seen? (run with ``./dev bench``)

Per kind: a fresh training session of 40 collisions and unseen sessions of 40 collisions each
(``NMRF_BENCH_UNSEEN_SESSIONS``, default 5: at least 200 cases), all from ``simulate_session`` with
seeds used nowhere else, written as MCAP and ingested as a user would. ``identify`` (5-fold CV,
``--coverage 0.95``) runs on the training session; the plain fit of eq. 12 and the calibrated fit are
checked on every unseen case. Unseen sessions have their own sensor bias, noise and bandwidth (the
simulator draws them per session), so the figures include session-to-session variation.

Both model classes are fitted on the same cases: the paper's (``speed_term=False``, eq. 12) and
nmrf's extension with V growing in the closing speed (``speed_term=True``, the CLI default).

``NMRF_BENCH_DRAWS`` (default 1) repeats with other training sessions: the guarantee is marginal,
over training draws, so a single draw may fall below it. ``NMRF_BENCH_TRAIN_SESSIONS`` (default 1)
draws the 40 training cases from that many sessions instead of one (what the README recommends a
lab to do). ``NMRF_BENCH_CACHE=DIR`` keeps the simulated sessions' case tables between runs;
``NMRF_BENCH_OUT=FILE.json`` also writes the figures to a file. The README quotes them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from nmrf.pipeline.recordings.mcaplog import write_streams
from nmrf.pipeline.recordings.mcapscan import scan
from nmrf.pipeline.simulation.sessions import simulate_session
from nmrf.pipeline.stages import conformance
from nmrf.pipeline.stages.cases import CaseSet, read_cases
from nmrf.pipeline.stages.identify import ConformantIdentification, SplitConformal, _params_of, make_model, width_cost
from nmrf.pipeline.stages.ingest import IngestSettings, assemble, ingest_scan

from nmrf.sets import Interval

COVERAGE = 0.95
TRAIN_CASES = 40
SESSION_CASES = 40
TRAIN_SEED = {"unconstrained": 7100, "constrained": 7200}       # + 10 * draw
UNSEEN_SEED = {"unconstrained": 8100, "constrained": 8200}      # + session
TRAIN_SESSIONS_SEED_OFFSET = 5000                                # + 10 * draw + session, with NMRF_BENCH_TRAIN_SESSIONS
CLASSES = ("eq12", "speed_term")


def write_bench_out(key: str, value) -> None:
    """``NMRF_BENCH_OUT=FILE.json``: merge ``value`` under ``key`` into that file (the benchmarks of
    identification and of the contact classes write their figures there)."""
    out = os.environ.get("NMRF_BENCH_OUT")
    if out:
        path = Path(out)
        doc = json.loads(path.read_text()) if path.exists() else {}
        doc[key] = value
        path.write_text(json.dumps(doc, indent=1) + "\n")


def _session_cases(kind: str, n: int, seed: int, folder: Path) -> CaseSet:
    cache = os.environ.get("NMRF_BENCH_CACHE")
    folder = Path(cache) if cache else folder
    folder.mkdir(parents=True, exist_ok=True)
    pq = folder / f"{kind}_{n}_{seed}.parquet"
    if not pq.exists():
        s = simulate_session(kind, n, seed)
        mcap = folder / f"{kind}_{n}_{seed}.mcap"
        write_streams(mcap, s.streams, s.metadata)
        df = assemble([ingest_scan(scan(mcap), IngestSettings())])
        df.to_parquet(pq, index=False)
        mcap.unlink()
    return read_cases([pq])[kind]


def _training(kind: str, draw: int, sessions: int, folder: Path) -> CaseSet:
    if sessions <= 1:
        return _session_cases(kind, TRAIN_CASES, TRAIN_SEED[kind] + 10 * draw, folder)
    per = -(-TRAIN_CASES // sessions)
    # seeds clear of UNSEEN_SEED: a session's first cases depend on its seed only, so a training session
    # with an unseen session's seed would repeat that session's first collisions
    return _concat([_session_cases(kind, per, TRAIN_SEED[kind] + 10 * draw + TRAIN_SESSIONS_SEED_OFFSET + j, folder)
                    for j in range(sessions)])


def _concat(sets: list[CaseSet]) -> CaseSet:
    a = sets[0]
    return CaseSet(a.kind, [i for c in sets for i in c.case_ids], [s for c in sets for s in c.sources], a.t,
                   np.vstack([c.f for c in sets]), np.vstack([c.u for c in sets]),
                   np.concatenate([c.v_r0 for c in sets]), np.concatenate([c.v_h0 for c in sets]), a.robot)


def _figures(model, unseen: CaseSet, sessions: list[CaseSet]) -> dict:
    chk = conformance.check(model, unseen)
    per = [float(conformance.check(model, s).conformant.mean()) for s in sessions]
    return {"unseen_conformant_share": float(chk.conformant.mean()),
            "unseen_worst_violation_N": float(chk.max_violation_N.max()),
            "per_session_share": per,
            "mean_width_N": width_cost(model, unseen, chk) / (unseen.m * float(unseen.t[-1])),
            "V": [model.V.lo, model.V.hi]}


def _cv_inflated(est: ConformantIdentification, cases: CaseSet):
    """For comparison only (no finite-sample guarantee): the plain fit on all cases with V widened by
    the k-th smallest of its own cross-validated held-out scores."""
    up, dn = est.cv_scores_up_N_, est.cv_scores_down_N_
    tot = up.max() + dn.max()
    shape = (1.0, 1.0) if tot <= 0 else tuple(max(0.1, 2 * v / tot) for v in (up.max(), dn.max()))
    shape = (2 * shape[0] / sum(shape), 2 * shape[1] / sum(shape))
    scores = np.maximum(up / shape[0], dn / shape[1])
    k = SplitConformal(COVERAGE).rank(cases.m)
    d = float(np.sort(scores)[k - 1])
    m = est.plain_model_
    return make_model(cases.kind, cases.robot, _params_of(m), m.W,
                      Interval(m.V.lo - shape[1] * d, m.V.hi + shape[0] * d), m.horizon_s, m.V_speed)


@pytest.mark.parametrize("kind", ["unconstrained", "constrained"])
def test_unseen_conformance_plain_vs_calibrated(benchmark, tmp_path, kind):
    n_sessions = int(os.environ.get("NMRF_BENCH_UNSEEN_SESSIONS", "5"))
    draws = int(os.environ.get("NMRF_BENCH_DRAWS", "1"))
    train_sessions = int(os.environ.get("NMRF_BENCH_TRAIN_SESSIONS", "1"))
    sessions = [_session_cases(kind, SESSION_CASES, UNSEEN_SEED[kind] + j, tmp_path) for j in range(n_sessions)]
    unseen = _concat(sessions)
    trainings = [_training(kind, d, train_sessions, tmp_path) for d in range(draws)]
    results = []

    def run():
        return [{cls: ConformantIdentification(kind, folds=5, coverage=COVERAGE, speed_term=cls == "speed_term").fit(tr)
                 for cls in CLASSES} for tr in trainings]
    fits = benchmark.pedantic(run, rounds=1, iterations=1)
    for tr, by_class in zip(trainings, fits):
        row: dict = {"n_train": tr.m, "train_sessions": train_sessions, "n_unseen": unseen.m}
        for cls, est in by_class.items():
            cal = est.calibration_
            v = est.validity_
            inside = (unseen.v_r0 >= v.v_r0_mps[0]) & (unseen.v_r0 <= v.v_r0_mps[1]) \
                & (unseen.u.min(axis=1) >= v.u_mps2[0]) & (unseen.u.max(axis=1) <= v.u_mps2[1])
            if kind == "unconstrained":
                inside &= (unseen.v_h0 >= v.v_h0_mps[0]) & (unseen.v_h0 <= v.v_h0_mps[1])
            r = {"seconds": est.seconds_,
                 "cv_conformant_share": est.cv_conformant_share_, "cv_worst_violation_N": est.cv_worst_violation_N_,
                 "guaranteed_coverage": cal.guaranteed_coverage_, "n_calibration": cal.n_calibration_,
                 "delta_N": cal.delta_N_, "shape": list(cal.shape_),
                 "unseen_share_inside_training_domain": float(inside.mean()),
                 "plain": _figures(est.plain_model_, unseen, sessions),
                 "fit_part_uncalibrated": _figures(cal.fit_model_, unseen, sessions),
                 "calibrated": _figures(est.model_, unseen, sessions),
                 "cv_inflated_plain_no_guarantee": _figures(_cv_inflated(est, tr), unseen, sessions)}
            chk = conformance.check(est.model_, unseen)
            r["calibrated"]["share_inside_training_domain"] = float(chk.conformant[inside].mean()) if inside.any() else None
            row[cls] = r
        results.append(row)
    summary = {"kind": kind, "coverage_target": COVERAGE, "train_sessions": train_sessions, "draws": results,
               "mean_unseen_share": {cls: {k: float(np.mean([r[cls][k]["unseen_conformant_share"] for r in results]))
                                           for k in ("plain", "fit_part_uncalibrated", "calibrated",
                                                     "cv_inflated_plain_no_guarantee")} for cls in CLASSES},
               "mean_width_N": {cls: {k: float(np.mean([r[cls][k]["mean_width_N"] for r in results]))
                                      for k in ("plain", "calibrated")} for cls in CLASSES}}
    benchmark.extra_info.update(json.loads(json.dumps(summary)))
    print(json.dumps(summary, indent=1))
    write_bench_out(f"{kind}_train_sessions_{train_sessions}", summary)
    # the calibrated sets are never narrower than the fit part's, and carry their guarantee
    for r in results:
        for cls in CLASSES:
            assert r[cls]["calibrated"]["mean_width_N"] >= r[cls]["fit_part_uncalibrated"]["mean_width_N"] - 1e-9
            assert r[cls]["guaranteed_coverage"] >= COVERAGE
