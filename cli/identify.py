"""``nmrf identify``: reachset-conformant human models and uncertainty sets from test cases."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from nmrf.conventions import CALIBRATION_DEFAULT, CONTACT_DEFAULT, FOLDS_DEFAULT, SCENARIO_BETA_DEFAULT
from nmrf.errors import InputError, VerificationError
from nmrf.limits import SEED_MAX
from nmrf.outward import fmt_lower, fmt_upper

from .options import Contact, Kind, atomic_outputs, check_plot_dir, check_writable
from .output import current

#: default --coverage: the issue's goal (95 % of new collisions inside); 19 calibration cases reach it
DEFAULT_COVERAGE = 0.95
#: default --speed-term: fit V's growth with the closing speed (models/collision.py); measured narrower
#: sets and fewer misses on unseen collisions of both kinds (README, "Models that hold ...")
DEFAULT_SPEED_TERM = True
#: default --contact: the Zener class (standard linear solid). Identified from the same cases at the same
#: calibration it verified the LWA 4P runs faster in every measurement (docs/results.md, "A contact force
#: that starts at zero"): two benchmark training draws, 1.13x / 1.02x tracked and 1.49x / 1.08x untracked at
#: hand impact 0.5 m/s, unseen coverage 100 / 99.2 % against 98.3 / 92.5 % (constrained), 98.3 / 98.3 %
#: against 97.4 / 99.1 % (unconstrained); on the sample cases 22.8 s against 28.8 s tracked, 40.6 s against
#: 80.1 s untracked at the same guarantee. Its constrained transient bound at speed is the paper class's
#: within 2 %: the robot's momentum into the tissue spring binds there, not the onset jump. --contact
#: kelvin is the paper's class.
DEFAULT_CONTACT = Contact(CONTACT_DEFAULT)
#: the share below which identify warns when neither --coverage nor --require-coverage is given
DEFAULT_TARGET = 0.95
#: default --calibration: one home with the library face (nmrf.conventions)
DEFAULT_CALIBRATION = CALIBRATION_DEFAULT


def identify(
    cases: Annotated[list[Path], typer.Argument(metavar="CASES.parquet...", help="Test cases written by nmrf ingest.")],
    *,
    out: Annotated[Path, typer.Option("--out", metavar="MODEL.json", help="nmrf-model file to write.")],
    kind: Annotated[Kind | None, typer.Option("--kind", metavar="KIND", help="Identify only this kind (unconstrained|constrained); default: every kind present.")] = None,
    folds: Annotated[int, typer.Option("--folds", metavar="K", min=0, help="Cross-validation folds (0 or 1: none).")] = FOLDS_DEFAULT,
    plot: Annotated[Path | None, typer.Option("--plot", metavar="DIR", help="Also plot reachable force bands [N] against the measured cases over time [ms].")] = None,
    seed: Annotated[int, typer.Option("--seed", metavar="S", min=0, max=SEED_MAX, help="Seed of the global search (results are deterministic per seed).")] = 0,
    beta: Annotated[float, typer.Option("--beta", metavar="B", help="Confidence parameter of the scenario bound (probability that it fails).")] = SCENARIO_BETA_DEFAULT,
    coverage: Annotated[float, typer.Option("--coverage", metavar="P", help="Calibrate V so that a new collision from the same experiments conforms with probability >= P (see --calibration). 0: the plain fit of eq. 12 on all cases (no guarantee).")] = DEFAULT_COVERAGE,
    calibration: Annotated[str, typer.Option("--calibration", metavar="METHOD", help="How --coverage calibrates. cross-fit: split conformal whose calibration cases come from recordings the fit part has not seen, with the widening also covering every held-out miss of the fit part's own fold refits (score scale: fitted on the fit part for unconstrained contacts, constant for constrained); split: split conformal on a random half of the cases. Both fit on about half of the cases and state P(new case conforms) >= k/(n_c+1).")] = DEFAULT_CALIBRATION,
    speed_term: Annotated[bool, typer.Option("--speed-term/--no-speed-term", help="Also fit V_speed [N·s/m]: V widens with the closing speed at contact (absorbs the model's onset jump d_h·(v_r0 - v_h0); an extension of the paper's model class). --no-speed-term --coverage 0: exactly the paper's eq. 12.")] = DEFAULT_SPEED_TERM,
    confidence: Annotated[float | None, typer.Option("--confidence", metavar="C", help="With --coverage P: calibrate so that, with probability >= C over the draw of the calibration cases, this model's own coverage is >= P (training-conditional; needs more cases: log(1-C)/log(P) calibration cases, 45 for P = 0.95, C = 0.9). Default: the marginal guarantee.")] = None,
    contact: Annotated[Contact, typer.Option("--contact", metavar="CLASS", help="Contact class of the tissue: 'zener' (standard linear solid: a spring k_s in series with the damper, the force starts at 0; one state and one parameter more than the paper's) or 'kelvin' (the paper's spring parallel to a damper; the force jumps to d_h·v at contact).")] = DEFAULT_CONTACT,
    require_coverage: Annotated[float | None, typer.Option("--require-coverage", metavar="P", help="Exit 1 when a kind's share (the guarantee if calibrated, else the cross-validated share of held-out cases inside) is below P, or the --confidence asked is not reached; the model file is still written.")] = None,
) -> None:
    """Identify m_h [kg], d_h [N·s/m], k_h [N/m] (and k_s [N/m], --contact zener) and the uncertainty sets W and V (paper eq. 12).

    By default the sets in force are calibrated (--coverage 0.95): a new collision exchangeable
    with the cases conforms with probability >= 0.95 (finite-sample guarantee; --calibration).
    --coverage 0 gives the paper's plain fit: every sample of every case lies in its reachable
    force set and the summed width of the sets [N·s] is as small as the search can make it.
    Both report k-fold cross-validation of the plain fit and a scenario bound.
    """
    from ..models.modelfile import ModelFile
    from ..pipeline.stages.cases import read_cases
    from ..pipeline.stages.identify import CALIBRATIONS, ConformantIdentification, fit_kinds

    if not (0.0 < beta < 1.0):
        raise InputError(f"--beta: must lie in (0, 1), got {beta:g}")
    if coverage != 0.0 and not (0.0 < coverage < 1.0):
        raise InputError(f"--coverage: must be 0 (plain fit) or lie in (0, 1), got {coverage:g}")
    if require_coverage is not None and not (0.0 < require_coverage < 1.0):
        raise InputError(f"--require-coverage: must lie in (0, 1), got {require_coverage:g}")
    calibrate: float | None = coverage or None       # 0: the plain fit
    if confidence is not None and not (0.0 < confidence < 1.0):
        raise InputError(f"--confidence: must lie in (0, 1), got {confidence:g}")
    if confidence is not None and calibrate is None:
        raise InputError("--confidence: needs a calibration (--coverage P with 0 < P < 1)")
    if calibration not in CALIBRATIONS:
        raise InputError(f"--calibration: must be one of {', '.join(CALIBRATIONS)}, got {calibration!r}")
    check_writable(out, "--out", inputs=cases)
    if plot is not None:
        check_plot_dir(plot, "--plot", inputs=cases)
    sets = read_cases(cases, kind)
    robots = {(c.robot.m_r, c.robot.d_r, c.robot.k_r) for c in sets.values()}
    if len(robots) > 1:
        raise InputError(f"{', '.join(map(str, cases))}: the kinds were recorded with different robot impedances "
                         f"{sorted(robots)}; identify them separately with --kind")
    jobs = {k: (ConformantIdentification(k, seed=seed, folds=folds if folds >= 2 else 0, beta=beta,
                                         coverage=calibrate, speed_term=speed_term, confidence=confidence,
                                         calibration=calibration, contact=str(contact)), cs)
            for k, cs in sets.items()}
    what = "identifying " + ", ".join(f"{k} ({cs.m} cases)" for k, cs in sets.items())
    with current().progress(what, unit="evaluations") as update:
        counts = dict.fromkeys(jobs, 0)

        def advance(k, n, stage):
            counts[k] = n
            update(sum(counts.values()), description=f"identifying {k}: {stage}")
        try:
            ests = fit_kinds(jobs, progress=advance)
        except VerificationError as exc:
            raise InputError(f"{', '.join(map(str, cases))}: identification failed: {exc}") from None
    fitted = {k: (ests[k], cs) for k, cs in sets.items()}
    robot = next(iter(sets.values())).robot
    models = {k: est.model_ for k, (est, _) in fitted.items()}
    mf = ModelFile(robot, models.get("unconstrained"), models.get("constrained"),
                   fit={k: est.fit_record(cs) for k, (est, cs) in fitted.items()},
                   validity={k: est.validity_ for k, (est, _) in fitted.items()},
                   extra={"description": "identified by nmrf identify from " + ", ".join(p.name for p in cases)})
    with atomic_outputs(out) as (tmp,):
        mf.save(tmp)
    if plot is not None:
        from nmrf.plotting import plot_case_grid

        from ..pipeline.stages import conformance
        try:
            plot.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--plot: cannot create {plot} ({exc.strerror or exc}); the model was written "
                             f"to {out}") from None
        with current().progress("plotting", total=len(fitted), unit="figures") as update:
            for n, (k, (est, cs)) in enumerate(fitted.items()):
                chk = conformance.check(est.model_, cs)
                with atomic_outputs(plot / f"identify_{k}.png") as (tmp_png,):
                    plot_case_grid(cs, chk, tmp_png,
                                   f"identified {k} model on all {cs.m} training cases: reachable force sets (gray) "
                                   "and measurements (black)")
                update(n + 1)
    _summary(fitted, out)
    target = require_coverage if require_coverage is not None else (calibrate if calibrate is not None else DEFAULT_TARGET)
    short = _report_generalisation(fitted, target)
    current().result({"command": "identify", "out": out, "plots": plot, "target_share": target, "below_target": short,
                      "models": {k: _record(est, cs) for k, (est, cs) in fitted.items()}})
    if require_coverage is not None and short:
        raise typer.Exit(1)


def _record(est, cs) -> dict:
    """The summary table's facts with units in the key names (for --json)."""
    return {"contact": est.contact, "m_h_kg": est.params_.get("m_h"), "d_h_Nspm": est.params_["d_h"],
            "k_h_Npm": est.params_["k_h"], "k_s_Npm": est.params_.get("k_s"),
            "W_lo": est.W_.lo, "W_hi": est.W_.hi, "V_lo_N": est.V_.lo, "V_hi_N": est.V_.hi,
            "V_speed_lo_Nspm": est.model_.V_speed.lo, "V_speed_hi_Nspm": est.model_.V_speed.hi, "cost_Ns": est.cost_,
            "cases": cs.m, "samples": int(cs.f.size), "outer_evaluations": est.n_evaluations_,
            "inner_solves": est.n_inner_solves_, "seconds": est.seconds_,
            "cv_inside_share": est.cv_conformant_share_, "cv_worst_miss_N": est.cv_worst_violation_N_,
            "scenario_epsilon": est.scenario_epsilon_, "scenario_beta": est.beta,
            "sets_in_force": "in_sample" if est.calibration_ is None else "calibrated",
            "coverage_target": est.coverage, "guaranteed_coverage": est.guaranteed_coverage_,
            "calibration": None if est.calibration_ is None else est.calibration,
            "confidence_target": est.confidence,
            "achieved_confidence": None if est.calibration_ is None else est.calibration_.achieved_confidence_,
            "plain_V_lo_N": est.plain_model_.V.lo, "plain_V_hi_N": est.plain_model_.V.hi, "plain_cost_Ns": est.plain_cost_}


def _summary(fitted, out: Path) -> None:
    from rich.table import Table
    table = Table(title=f"nmrf identify → {out}")
    table.add_column("")
    for k in fitted:
        table.add_column(k, justify="right")

    def row(name, fn):
        table.add_row(name, *[fn(est, cs) for est, cs in fitted.values()])

    def w_txt(est, _):
        return "[" + ", ".join(f"{a:.3g}" if a == b else f"{fmt_lower(a, 3)}..{fmt_upper(b, 3)}"
                              for a, b in zip(est.W_.lo, est.W_.hi)) + "]"

    row("m_h [kg]", lambda e, c: f"{e.params_['m_h']:.3g}" if "m_h" in e.params_ else "—")
    row("d_h [N·s/m]", lambda e, c: f"{e.params_['d_h']:.4g}")
    row("k_h [N/m]", lambda e, c: f"{e.params_['k_h']:.4g}")
    if any("k_s" in e.params_ for e, _ in fitted.values()):
        row("k_s [N/m] (Zener)", lambda e, c: f"{e.params_['k_s']:.4g}" if "k_s" in e.params_ else "—")
    row("W (on dz/dt)", w_txt)
    row("V [N]", lambda e, c: f"[{fmt_lower(e.V_.lo, decimals=2)}, {fmt_upper(e.V_.hi, decimals=2)}]")
    if any(not e.model_.V_speed.is_zero for e, _ in fitted.values()):
        row("V grows with closing speed [N·s/m]", lambda e, c: f"-{e.model_.V_speed.lo:.1f} / +{e.model_.V_speed.hi:.1f}")
    row("sets in force", lambda e, c: "plain fit" if e.calibration_ is None else f"calibrated ({e.calibration}, {100 * e.coverage:g} %)")
    if any(e.calibration_ is not None for e, _ in fitted.values()):
        row("plain fit V [N]", lambda e, c: f"[{fmt_lower(e.plain_model_.V.lo, decimals=2)}, "
                                           f"{fmt_upper(e.plain_model_.V.hi, decimals=2)}]")
        row("fit / calibration cases", lambda e, c: "—" if e.calibration_ is None else
            f"{e.calibration_.n_fit_} / {e.calibration_.n_calibration_}")
    row("cost, eq. 12a [N·s]", lambda e, c: f"{e.cost_:.1f}" + ("" if e.calibration_ is None else f" (plain {e.plain_cost_:.1f})"))
    row("mean set width [N]", lambda e, c: f"{e.cost_ / (c.m * c.t[-1]):.1f}")
    row("cases / samples", lambda e, c: f"{c.m} / {c.f.size}")
    row("outer evaluations / LPs", lambda e, c: f"{e.n_evaluations_} / {e.n_inner_solves_}")
    row("seconds", lambda e, c: f"{e.seconds_:.1f}")
    row("CV: held-out cases inside", lambda e, c: "—" if e.cv_conformant_share_ is None else f"{100 * e.cv_conformant_share_:.0f} %")
    row("CV: worst held-out miss [N]", lambda e, c: "—" if e.cv_worst_violation_N_ is None else f"{e.cv_worst_violation_N_:.2f}")
    row("scenario ε (confidence 1-β)", lambda e, c: f"{e.scenario_epsilon_:.3f} ({1 - e.beta:g})")
    current().say(table)
    current().line(f"model written to {out}")


def _report_generalisation(fitted, target: float) -> list[str]:
    """One summary line per kind (CV share and guarantee), one warning line per kind below target.
    Returns the kinds below the target."""
    short = []
    for k, (est, _cs) in fitted.items():
        cv = ("CV not run (--folds 0)" if est.cv_conformant_share_ is None else
              f"{est.folds}-fold CV{' of the plain fit' if est.calibration_ else ''}: "
              f"{100 * est.cv_conformant_share_:.0f} % of held-out cases inside (worst miss {est.cv_worst_violation_N_:.1f} N)")
        cal = est.calibration_
        if cal is None:
            g = "guarantee: none (plain fit of eq. 12)"
        else:
            g = (f"calibrated to {100 * cal.coverage:g} %: P(new case conforms) >= {cal.guaranteed_coverage_:.3f} "
                 + ("" if cal.achieved_confidence_ is None else
                    f"and P(coverage >= {cal.coverage:g}) >= {cal.achieved_confidence_:.3f} over the calibration draw ")
                 + f"({cal.summary_text()})")
        current().line(f"{k}: {cv}; {g}")
        share = est.generalisation_share_()
        if share is None or share < target - 1e-12:
            short.append(k)
            if share is None:   # --folds 0 without --coverage: nothing says how it does on new cases
                what = "no estimate of how the model does on new collisions (no cross-validation with --folds 0, no calibration)"
                hint = "; run --folds K (K >= 2) to estimate it, or calibrate with --coverage P for a guarantee"
            else:
                what = ((f"guarantee {share:.3f}" if cal is not None else f"CV share {100 * share:.0f} %")
                        + f" is below the target {100 * target:g} %")
                hint = (f"; {cal.n_calibration_} calibration cases allow at most {share:.3f}, record more"
                        if cal is not None else "; calibrate with --coverage")
            print(f"warning: {k}: {what}{hint}", file=sys.stderr, flush=True)
        elif cal is not None and cal.short_of_confidence:
            short.append(k)
            print(f"warning: {k}: confidence {cal.achieved_confidence_:.3f} is below the {cal.confidence:g} asked; "
                  f"{cal.n_calibration_} calibration cases allow at most {cal.achieved_confidence_:.3f}, record more",
                  file=sys.stderr, flush=True)
    return short
