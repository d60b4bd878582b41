"""The paper's Kelvin–Voigt contact against the standard linear solid (Zener), identified from the
same cases at the same calibration (run with ``./dev bench``; issue 25, README quotes the figures).

Cases: the training and unseen simulator sessions of ``test_bench_identify_unseen`` (other
sessions, sensor chains and tissue than the samples; ``NMRF_BENCH_UNSEEN_SESSIONS``, default 3
here, 40 collisions each; ``NMRF_BENCH_CACHE=DIR`` keeps them and the fitted models between runs;
``NMRF_BENCH_DRAW=d``, default 0, trains on the session with seed + 10·d, as that benchmark's draws).
Both classes are fitted as ``nmrf identify`` does by default (split conformal to 95 %, the speed
term), with the same seed and so the same fit/calibration split; only ``contact`` differs.

Figures, per class:
- unseen coverage (share of unseen cases that conform) and mean width of the sets [N];
- f_tra [N] of the question a verification cycle asks at robot speed v = 0, 0.3, 0.6 m/s: robot
  velocity within ±(v + e_vel), hand ±2 m/s (unconstrained), input within ±u_bar, u_bar =
  (d_r/m_r) v + (k_r/m_r) e_pos (steady motion; default tracking errors), over the model's horizon;
- the ``--limit-speed`` completion time [s] of the LWA 4P sample runs at 220 / 140 N, with and without
  hand tracking, at the default hand impact speed (2 m/s) and at 0.5 m/s (what the demo uses for
  identified models: their hand-speed range is the training domain's, well under 2 m/s).
- the simulator's own truth at the constrained question (``test_true_tissue_peak_...``): the peak contact
  force of its clamped Hunt–Crossley tissue when its arm hits the hand at v + e_vel with x_d e_pos
  ahead and moving on at v, over tissue and arm draws from the simulator's ranges. No model whose set
  encloses those collisions can have a smaller f_tra than their peaks, whatever its contact class.
``NMRF_BENCH_OUT=FILE.json`` writes them to a file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from nmrf.models import modelfile
from nmrf.models.lwa4p import DEFAULT_TOOL_M, LWA4P
from nmrf.pipeline.recordings.trajectory import read_hand, read_trajectory
from nmrf.pipeline.simulation import sessions
from nmrf.pipeline.stages import conformance
from nmrf.pipeline.stages.identify import ConformantIdentification, width_cost
from nmrf.pipeline.verification.bounds import _force_bound
from nmrf.pipeline.verification.loop import run
from nmrf.pipeline.verification.path import PathKinematics
from nmrf.pipeline.verification.settings import VerifySettings
from nmrf.pipeline.verification.verifier import Verifier

from nmrf.conventions import IMPACTOR_RADIUS_M, STEP_S, TRACKING_ERROR_DEFAULT, V_HAND_MAX_MPS_DEFAULT
from tests.benchmarks.test_bench_identify_unseen import (
    SESSION_CASES,
    TRAIN_CASES,
    TRAIN_SEED,
    UNSEEN_SEED,
    _concat,
    _session_cases,
    write_bench_out,
)

COVERAGE = 0.95
CONTACTS = ("kelvin", "zener")
SPEEDS_MPS = (0.0, 0.3, 0.6)
RUNS = Path(__file__).resolve().parents[2] / "datasets" / "sample" / "lwa4p_runs.mcap"
LIMITS_N = (220.0, 140.0)
_FITS: dict = {}


def _folder(tmp_path_factory) -> Path:
    cache = os.environ.get("NMRF_BENCH_CACHE")
    return Path(cache) if cache else tmp_path_factory.mktemp("zener_bench")


def _fit(kind: str, contact: str, folder: Path):
    """(model section, fit record, seconds) of one kind and class from the training session, cached."""
    key = (kind, contact)
    if key in _FITS:
        return _FITS[key]
    draw = int(os.environ.get("NMRF_BENCH_DRAW", "0"))
    train = _session_cases(kind, TRAIN_CASES, TRAIN_SEED[kind] + 10 * draw, folder)
    cached = folder / (f"model_{kind}_{contact}.json" if draw == 0 else f"model_{kind}_{contact}_draw{draw}.json")
    if cached.exists():
        mf = modelfile.load(cached)
        doc = json.loads(cached.read_text())
        _FITS[key] = (mf.section(kind), doc["fit"][kind], doc["bench_seconds"])
        return _FITS[key]
    est = ConformantIdentification(kind, folds=0, coverage=COVERAGE, speed_term=True, contact=contact).fit(train)
    mf = modelfile.ModelFile(train.robot, **{kind: est.model_}, fit={kind: est.fit_record(train)})
    doc = mf.to_dict()
    doc["bench_seconds"] = est.seconds_
    cached.write_text(json.dumps(doc, indent=1) + "\n")
    _FITS[key] = (est.model_, doc["fit"][kind], est.seconds_)
    return _FITS[key]


def _f_tra(section, v: float, v_hand: float = V_HAND_MAX_MPS_DEFAULT) -> float:
    r = section.robot
    e_pos, e_vel = TRACKING_ERROR_DEFAULT
    fb = _force_bound(section, round(section.horizon_s / STEP_S), section.uncertain)
    a = (v + e_vel, v_hand) if section.kind == "unconstrained" else (v + e_vel,)
    return fb(a, r.d_r / r.m_r * v + r.k_r / r.m_r * e_pos)[0]


@pytest.mark.parametrize("kind", ["constrained", "unconstrained"])
def test_unseen_coverage_width_and_f_tra_of_both_contacts(benchmark, tmp_path_factory, kind):
    folder = _folder(tmp_path_factory)
    n_sessions = int(os.environ.get("NMRF_BENCH_UNSEEN_SESSIONS", "3"))
    sessions = [_session_cases(kind, SESSION_CASES, UNSEEN_SEED[kind] + j, folder) for j in range(n_sessions)]
    unseen = _concat(sessions)
    fits = benchmark.pedantic(lambda: {c: _fit(kind, c, folder) for c in CONTACTS}, rounds=1, iterations=1)
    summary: dict = {"kind": kind, "n_unseen": unseen.m, "coverage_target": COVERAGE}
    for contact, (model, rec, seconds) in fits.items():
        chk = conformance.check(model, unseen)
        summary[contact] = {
            "params": rec["params"] if "params" in rec else rec["calibrated"]["params"],
            "guaranteed_coverage": rec["guaranteed_coverage"],
            "unseen_conformant_share": float(chk.conformant.mean()),
            "per_session_share": [float(conformance.check(model, s).conformant.mean()) for s in sessions],
            "unseen_worst_violation_N": float(chk.max_violation_N.max()),
            "mean_width_N": width_cost(model, unseen, chk) / (unseen.m * float(unseen.t[-1])),
            "V_N": [model.V.lo, model.V.hi], "V_speed_Nspm": [model.V_speed.lo, model.V_speed.hi],
            "f_tra_N": {f"{v:g}": _f_tra(model, v) for v in SPEEDS_MPS},
            **({"f_tra_N_hand_impact_0.5": {f"{v:g}": _f_tra(model, v, 0.5) for v in SPEEDS_MPS}}
               if kind == "unconstrained" else {}),
            "identify_seconds": seconds,
        }
        assert rec["guaranteed_coverage"] >= COVERAGE
    summary["f_tra_ratio_zener_over_kelvin"] = {f"{v:g}": summary["zener"]["f_tra_N"][f"{v:g}"]
                                                / summary["kelvin"]["f_tra_N"][f"{v:g}"] for v in SPEEDS_MPS}
    benchmark.extra_info.update(json.loads(json.dumps(summary)))
    print(json.dumps(summary, indent=1))
    write_bench_out(kind, summary)


def test_limit_speed_completion_of_the_lwa4p_runs(benchmark, tmp_path_factory):
    folder = _folder(tmp_path_factory)
    tr, hand = read_trajectory(RUNS), read_hand(RUNS)
    path = PathKinematics(tr.t, tr.q, LWA4P().with_tool(*DEFAULT_TOOL_M))
    results: dict = {"limits_N": list(LIMITS_N), "nominal_s": float(tr.t[-1] - tr.t[0])}

    def runs():
        out = {}
        for contact in CONTACTS:
            un, con = _fit("unconstrained", contact, folder)[0], _fit("constrained", contact, folder)[0]
            mf = modelfile.ModelFile(un.robot, un, con)
            out[contact] = {}
            for tracking, v_hand in ((True, None), (False, None), (True, 0.5), (False, 0.5)):
                s = VerifySettings(f_tra_lim=LIMITS_N[0], f_qs_lim=LIMITS_N[1], tracking=tracking, limit_speed=True,
                                   v_hand_impact=v_hand)
                r = run(path, Verifier(path, mf, s, hand), s)
                speeds = np.array([row["speed_mps"] for row in r.rows], dtype=float)
                mode = ("tracking" if tracking else "no_tracking") + ("" if v_hand is None else f"_hand_impact_{v_hand:g}")
                out[contact][mode] = {
                    "completion_s": r.completion_s,
                    "top_speed_mps": float(speeds.max()) if speeds.size else None}
        return out
    res = benchmark.pedantic(runs, rounds=1, iterations=1)
    results.update(res)
    for mode in res["kelvin"]:
        results[f"speedup_{mode}"] = res["kelvin"][mode]["completion_s"] / res["zener"][mode]["completion_s"]
    benchmark.extra_info.update(json.loads(json.dumps(results)))
    print(json.dumps(results, indent=1))
    write_bench_out("limit_speed", results)
    # a run that does not complete has completion NaN (the robot never gets a verified motion): reported,
    # not a failure of the benchmark; every run must at least have been decided cycle by cycle
    for contact in CONTACTS:
        for mode, r in res[contact].items():
            assert r["top_speed_mps"] is not None, (contact, mode)


TRUTH_DRAWS = 300
TRUTH_WINDOW_S = 0.12      # the peaks come at 5-13 ms (measured), the window is ten times that


def _true_clamp_peak(v: float, arm: dict, tissue: dict) -> float:
    """Peak contact force [N] of the simulator's clamped tissue (its own integrator and controller) when the
    arm reaches the hand at v + e_vel with x_d e_pos ahead and moving on at v: the verifier's constrained
    question at robot speed v, with the input at u_bar = (d_r/m_r) v + (k_r/m_r) e_pos at the onset."""
    e_pos, e_vel = TRACKING_ERROR_DEFAULT
    K = int(round(TRUTH_WINDOW_S / sessions.H)) + 1
    normal = np.array([0.0, 0.0, -1.0])                     # robot -> hand
    xr0 = np.array([0.0, 0.0, IMPACTOR_RADIUS_M])           # touching the surface point at the origin
    t = np.arange(K) * sessions.H
    xd = xr0 + np.outer(e_pos + v * t, normal)
    res = sessions._integrate("constrained", K, xr0, xd, np.outer(np.full(K, v), normal), np.zeros((K, 3)), arm,
                              tissue, {}, np.zeros(3), np.zeros(3), normal, vr0=tuple((v + e_vel) * normal))
    return float(np.linalg.norm(res[5], axis=1).max())


def test_true_tissue_peak_at_the_verifiers_constrained_question(benchmark, tmp_path_factory):
    """The lower end of any sound constrained f_tra: the simulator's own collisions at that question."""
    folder = _folder(tmp_path_factory)

    def peaks():
        out = {}
        for v in SPEEDS_MPS:
            rng = np.random.default_rng(2025)
            f = np.array([_true_clamp_peak(v, sessions._arm_params(rng), sessions._tissue_params(rng, "constrained"))
                          for _ in range(TRUTH_DRAWS)])
            out[f"{v:g}"] = {"median_N": float(np.median(f)), "p95_N": float(np.quantile(f, 0.95)), "max_N": float(f.max())}
        return out
    res = benchmark.pedantic(peaks, rounds=1, iterations=1)
    kelvin = _fit("constrained", "kelvin", folder)[0]
    zener = _fit("constrained", "zener", folder)[0]
    summary = {"draws": TRUTH_DRAWS, "true_peak": res,
               "f_tra_N": {c: {f"{v:g}": _f_tra(m, v) for v in SPEEDS_MPS} for c, m in (("kelvin", kelvin), ("zener", zener))}}
    summary["true_over_kelvin_bound"] = {k: {q: x / summary["f_tra_N"]["kelvin"][k] for q, x in r.items()}
                                         for k, r in res.items() if float(k) > 0}
    benchmark.extra_info.update(json.loads(json.dumps(summary)))
    print(json.dumps(summary, indent=1))
    write_bench_out("true_tissue", summary)
    assert all(r["median_N"] > 0 for r in res.values())
