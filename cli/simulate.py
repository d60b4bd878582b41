"""``nmrf simulate``: synthetic collision recordings with ground truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from nmrf.cli.options import SimulationKind, atomic_outputs, check_writable
from nmrf.cli.output import current
from nmrf.errors import InputError
from nmrf.limits import SEED_MAX


def simulate(
    kind: SimulationKind = typer.Option(..., "--kind", metavar="KIND", help="'unconstrained' (free hand hit by, or hitting, the impactor), 'constrained' (hand clamped on a table) or 'trajectory' (the LWA 4P runs of the paper's Sec. V-B with a hand track)."),
    cases: Optional[int] = typer.Option(None, "--cases", metavar="N", min=0, max=10000, help="Number of collisions in the recording (>= 1); with --kind trajectory the number of hand strikes on the tool in run 3 (0 to 3, default 3)."),
    seed: int = typer.Option(0, "--seed", metavar="S", min=0, max=SEED_MAX, help="Random seed; the same seed gives the same bytes."),
    out: Path = typer.Option(..., "--out", metavar="FILE.mcap", help="ROS 2 MCAP log to write."),
    truth: Optional[Path] = typer.Option(None, "--truth", metavar="FILE.json", help="Also write the per-case ground truth (onset [ns], velocities [m/s], normal, peak force [N], parameters)."),
    plot: Optional[Path] = typer.Option(None, "--plot", metavar="FILE.png", help="Also plot the first six collisions: true and logged force [N] over time since onset [ms]; with --kind trajectory the strikes of run 3: true and logged force [N] over time since onset [ms], logged force and hand-impactor distance [m] over time [s]."),
) -> None:
    """Simulate one recording session of collision experiments (paper Sec. V-A) as a ROS 2 MCAP log.

    Topics: /ft_sensor/wrench (1 kHz), /vicon/hand/hand and /vicon/impactor/impactor
    (200 Hz), /impedance_controller/desired_pose (500 Hz), plus the metadata record
    nmrf.experiment (kind, m_r, d_r, k_r).
    """
    from nmrf.pipeline.mcaplog import write_streams
    from nmrf.pipeline.simulate import simulate_session

    if kind == "trajectory":
        return _trajectory(seed, out, truth, plot, cases)
    if cases is None:
        raise InputError("--cases: required for --kind unconstrained or constrained")
    if cases < 1:
        raise InputError(f"--cases: need at least 1 collision, got {cases}")
    check_writable(out, "--out")
    for path, opt in ((truth, "--truth"), (plot, "--plot")):
        if path is not None:
            check_writable(path, opt)

    with current().progress(f"simulating {kind} collisions", total=cases, unit="cases") as update:
        session = simulate_session(kind, cases, seed, progress=update)
    with current().progress("writing " + ", ".join(str(p) for p in (out, truth, plot) if p is not None)), \
            atomic_outputs(out, truth, plot) as (tmp_mcap, tmp_truth, tmp_plot):
        write_streams(tmp_mcap, session.streams, session.metadata)
        if tmp_truth is not None:
            tmp_truth.write_text(json.dumps(session.truth, indent=1) + "\n")
        if tmp_plot is not None:
            from nmrf.plotting import plot_simulated_cases
            plot_simulated_cases(session, tmp_plot)
    peaks = [c["peak_force_N"] for c in session.truth["cases"] if "peak_force_N" in c]
    n_msgs = sum(s.stamp_ns.size for s in session.streams)
    current().line(f"wrote {out}: {cases} {kind} collisions, {n_msgs} messages, "
                   f"peak forces {min(peaks):.1f}..{max(peaks):.1f} N" + (f"; truth in {truth}" if truth else ""))
    current().result({"command": "simulate", "kind": kind, "out": out, "cases": cases, "seed": seed,
                      "messages": n_msgs, "peak_force_min_N": min(peaks), "peak_force_max_N": max(peaks),
                      "truth": truth, "plot": plot})


def _trajectory(seed: int, out: Path, truth, plot, cases) -> None:
    from nmrf.pipeline.mcaplog import write_streams
    from nmrf.pipeline.simulate_traj import MAX_STRIKES, simulate_trajectory
    strikes = MAX_STRIKES if cases is None else cases
    if not 0 <= strikes <= MAX_STRIKES:
        raise InputError(f"--cases: with --kind trajectory the number of strikes in run 3 is 0 to {MAX_STRIKES}, "
                         f"got {cases}")
    for path, opt in ((out, "--out"), (truth, "--truth"), (plot, "--plot")):
        if path is not None:
            check_writable(path, opt)
    with current().progress("simulating the LWA 4P runs"):
        ses = simulate_trajectory(seed, strikes)
    with atomic_outputs(out, truth, plot) as (tmp, tmp_truth, tmp_plot):
        write_streams(tmp, ses.streams, ses.metadata, metadata_name="nmrf.trajectory")
        if tmp_truth is not None:
            tmp_truth.write_text(json.dumps(ses.truth, indent=1) + "\n")
        if tmp_plot is not None:
            from nmrf.plotting import plot_simulated_trajectory
            plot_simulated_trajectory(ses, tmp_plot)
    peaks = [s["peak_force_N"] for s in ses.truth["strikes"] if s["contact"]]
    n_msgs = sum(s.stamp_ns.size for s in ses.streams)
    current().line(f"wrote {out}: LWA 4P moving q1 -> q2 -> q1 three times ({ses.truth['duration_s']:.1f} s), "
                   f"{len(peaks)} hand strikes in run 3"
                   + (f" (peak contact forces {min(peaks):.1f}..{max(peaks):.1f} N)" if peaks else "")
                   + f", {n_msgs} messages" + (f"; truth in {truth}" if truth else ""))
    current().result({"command": "simulate", "kind": "trajectory", "out": out, "seed": seed, "messages": n_msgs,
                      "duration_s": ses.truth["duration_s"], "strikes": len(peaks),
                      "strike_peak_forces_N": peaks, "truth": truth, "plot": plot})
