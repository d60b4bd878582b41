"""``nmrf simulate``: synthetic collision recordings with ground truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from nmrf.cli.options import atomic_outputs, check_writable
from nmrf.errors import InputError
from nmrf.limits import SEED_MAX

KINDS = ("unconstrained", "constrained", "trajectory")


def simulate(
    kind: str = typer.Option(..., "--kind", metavar="KIND", help="'unconstrained' (free hand hit by, or hitting, the impactor), 'constrained' (hand clamped on a table) or 'trajectory' (the LWA 4P runs of the paper's Sec. V-B with a hand track)."),
    cases: Optional[int] = typer.Option(None, "--cases", metavar="N", help="Number of collisions in the recording (>= 1); not used with --kind trajectory."),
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

    if kind not in KINDS:
        raise InputError(f"--kind: unknown kind {kind!r} (expected {', '.join(KINDS)})")
    if kind == "trajectory":
        return _trajectory(seed, out, truth, robot, tip_link)
    if robot is not None or tip_link is not None:
        raise InputError("--robot, --tip-link: only for --kind trajectory")
    if cases is None:
        raise InputError("--cases: required for --kind unconstrained or constrained")
    if cases < 1:
        raise InputError(f"--cases: need at least 1 collision, got {cases}")
    if cases > 10000:
        raise InputError(f"--cases: {cases} is more than this simulator is meant for (at most 10000)")
    check_writable(out, "--out")
    for path, opt in ((truth, "--truth"), (plot, "--plot")):
        if path is not None:
            check_writable(path, opt)

    with Progress(TextColumn("simulating {task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task(f"{kind} collisions", total=cases)
        session = simulate_session(kind, cases, seed, progress=lambda i: bar.update(task, completed=i))
    with atomic_outputs(out, truth, plot) as (tmp_mcap, tmp_truth, tmp_plot):
        write_streams(tmp_mcap, session.streams, session.metadata)
        if tmp_truth is not None:
            tmp_truth.write_text(json.dumps(session.truth, indent=1) + "\n")
        if tmp_plot is not None:
            from nmrf.plotting import plot_simulated_cases
            plot_simulated_cases(session, tmp_plot)
    peaks = [c["peak_force_N"] for c in session.truth["cases"] if "peak_force_N" in c]
    n_msgs = sum(s.stamp_ns.size for s in session.streams)
    print(f"wrote {out}: {cases} {kind} collisions, {n_msgs} messages, "
          f"peak forces {min(peaks):.1f}..{max(peaks):.1f} N" + (f"; truth in {truth}" if truth else ""))


def _trajectory(seed: int, out: Path, truth, robot=None, tip_link=None) -> None:
    from nmrf.pipeline.mcaplog import write_streams
    from nmrf.pipeline.simulate_traj import simulate_trajectory
    arm = None
    if robot is not None and robot != "lwa4p" or tip_link is not None:
        from nmrf.models.urdf import default_tool, resolve_robot
        arm = resolve_robot(robot or "lwa4p", tip_link)
        arm = arm.with_tool(*default_tool(arm))
    check_writable(out, "--out")
    if truth is not None:
        check_writable(truth, "--truth")
    ses = simulate_trajectory(seed, arm)
    with atomic_outputs(out, truth) as (tmp, tmp_truth):
        write_streams(tmp, ses.streams, ses.metadata, metadata_name="nmrf.trajectory")
        if tmp_truth is not None:
            tmp_truth.write_text(json.dumps(ses.truth, indent=1) + "\n")
    print(f"wrote {out}: {ses.metadata['robot']} moving q1 -> q2 -> q1 three times ({ses.truth['duration_s']:.1f} s), "
          f"{sum(s.stamp_ns.size for s in ses.streams)} messages")
