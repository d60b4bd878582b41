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
    cases: Optional[int] = typer.Option(None, "--cases", metavar="N", min=1, max=10000, help="Number of collisions in the recording (>= 1); not used with --kind trajectory."),
    seed: int = typer.Option(0, "--seed", metavar="S", min=0, max=SEED_MAX, help="Random seed; the same seed gives the same bytes."),
    out: Path = typer.Option(..., "--out", metavar="FILE.mcap", help="ROS 2 MCAP log to write."),
    truth: Optional[Path] = typer.Option(None, "--truth", metavar="FILE.json", help="Also write the per-case ground truth (onset [ns], velocities [m/s], normal, peak force [N], parameters)."),
    plot: Optional[Path] = typer.Option(None, "--plot", metavar="FILE.png", help="Also plot the first six collisions: true and logged force [N] over time since onset [ms]."),
    robot: Optional[str] = typer.Option(None, "--robot", metavar="NAME|URDF", help="--kind trajectory: the robot that moves (built in lwa4p, or a URDF file); default lwa4p."),
    tip_link: Optional[str] = typer.Option(None, "--tip-link", metavar="LINK", help="URDF: the chain's last link (default: the one leaf link)."),
) -> None:
    """Simulate one recording session of collision experiments (paper Sec. V-A) as a ROS 2 MCAP log.

    Topics: /ft_sensor/wrench (1 kHz), /vicon/hand/hand and /vicon/impactor/impactor
    (200 Hz), /impedance_controller/desired_pose (500 Hz), plus the metadata record
    nmrf.experiment (kind, m_r, d_r, k_r).
    """
    from nmrf.pipeline.mcaplog import write_streams
    from nmrf.pipeline.simulate import simulate_session

    if kind == "trajectory":
        return _trajectory(seed, out, truth, robot, tip_link)
    if robot is not None or tip_link is not None:
        raise InputError("--robot, --tip-link: only for --kind trajectory")
    if cases is None:
        raise InputError("--cases: required for --kind unconstrained or constrained")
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


def _trajectory(seed: int, out: Path, truth, robot=None, tip_link=None) -> None:
    from nmrf.pipeline.mcaplog import write_streams
    from nmrf.pipeline.simulate_traj import simulate_trajectory
    arm = None
    if (robot is not None and robot != "lwa4p") or tip_link is not None:
        from nmrf.models.urdf import default_tool, resolve_robot
        arm = resolve_robot(robot or "lwa4p", tip_link)
        arm = arm.with_tool(*default_tool(arm))
    check_writable(out, "--out")
    if truth is not None:
        check_writable(truth, "--truth")
    with current().progress(f"simulating the {'LWA 4P' if arm is None else arm.name} runs"):
        ses = simulate_trajectory(seed, arm)
    with atomic_outputs(out, truth) as (tmp, tmp_truth):
        write_streams(tmp, ses.streams, ses.metadata, metadata_name="nmrf.trajectory")
        if tmp_truth is not None:
            tmp_truth.write_text(json.dumps(ses.truth, indent=1) + "\n")
    n_msgs = sum(s.stamp_ns.size for s in ses.streams)
    current().line(f"wrote {out}: {ses.metadata['robot']} moving q1 -> q2 -> q1 three times ({ses.truth['duration_s']:.1f} s), "
                   f"{n_msgs} messages")
    current().result({"command": "simulate", "kind": "trajectory", "out": out, "seed": seed, "messages": n_msgs,
                      "duration_s": ses.truth["duration_s"], "truth": truth})
