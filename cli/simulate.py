"""``nmrf simulate``: synthetic collision recordings with ground truth."""

from __future__ import annotations

import json
import math
from pathlib import Path
from enum import StrEnum
from typing import Annotated

import typer

from nmrf.conventions import SESSION_PACES
from nmrf.errors import InputError
from nmrf.limits import SEED_MAX, ZSTD_LEVELS

from .options import (
    Recording,
    SimulationKind,
    StampClock,
    Storage,
    atomic_directory,
    atomic_outputs,
    check_output_dir,
    check_writable,
    parse_range,
)
from .output import current

Pace = StrEnum("Pace", {k: k for k in SESSION_PACES})  # type: ignore[misc]
#: --closing-speed: at most this [m/s] (a hand strike; ISO 13855 takes 2 m/s for a hand's approach)
CLOSING_SPEED_MAX_MPS = 5.0
#: --ft-range: at least this [N] per axis (below, the series' collisions saturate the sensor); at most
#: what ingest still takes for a force reading (ingest.FORCE_PLAUSIBLE_N)
FT_RANGE_MIN_N = 50.0


def simulate(
    *,
    kind: Annotated[SimulationKind, typer.Option("--kind", metavar="KIND", help="'unconstrained' (free hand hit by, or hitting, the impactor), 'constrained' (hand clamped on a table), 'trajectory' (the LWA 4P runs of the paper's Sec. V-B with a hand track) or 'closed-loop' (episodes of the online verification driving the arm with a person beside it; --out is a directory).")],
    cases: Annotated[int | None, typer.Option("--cases", metavar="N", min=0, max=10000, help="Number of collisions in the recording (>= 1); with --kind trajectory the number of hand strikes on the tool in run 3 (0 to 3, default 3).")] = None,
    seed: Annotated[int, typer.Option("--seed", metavar="S", min=0, max=SEED_MAX, help="Random seed; the same seed gives the same bytes.")] = 0,
    out: Annotated[Path, typer.Option("--out", metavar="FILE.mcap|DIR", help="ROS 2 MCAP log to write; a rosbag2 bag directory with --storage sqlite3; a directory of per-trial bags with --recording per-trial.")],
    truth: Annotated[Path | None, typer.Option("--truth", metavar="FILE.json", help="Also write the per-case ground truth (onset [ns], velocities [m/s], normal, peak force [N], parameters).")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", metavar="FILE.png", help="Also plot the first six collisions: true and logged force [N] over time since onset [ms]; with --kind trajectory the strikes of run 3: true and logged force [N] over time since onset [ms], logged force and hand-impactor distance [m] over time [s].")] = None,
    recording: Annotated[Recording, typer.Option("--recording", metavar="STYLE", help="continuous (one log), paused (the recorder paused between trials, lead-ins of 0.1-1.2 s) or per-trial (one rosbag2 bag per trial in the directory --out).")] = Recording["continuous"],
    retare: Annotated[bool, typer.Option("--retare", help="Re-tare the F/T sensor before each trial (its bias jumps by a few N).")] = False,
    storage: Annotated[Storage, typer.Option("--storage", metavar="S", help="mcap or sqlite3 (rosbag2 storage of the bags; sqlite3 makes --out a bag directory).")] = Storage["mcap"],
    clock: Annotated[StampClock, typer.Option("--clock", metavar="C", help="Header-stamp clock against the recorder's: synced, boot (sensor time since boot) or skewed (2.5 s ahead).")] = StampClock["synced"],
    resting_hands: Annotated[float, typer.Option("--resting-hands", metavar="FRACTION", min=0.0, max=1.0, help="Share of free-hand collisions after which the hand rests on the impactor (0..1).")] = 0.0,
    pace: Annotated[Pace, typer.Option("--pace", metavar="P", help="Contact-free time around trials: lab (1.5 s at the start, 1.0-1.8 s between trials) or brisk (0.5 s, 0.15-0.3 s; what the bodies need to settle and ingest needs before an onset); re-orienting the tool always gets its time.")] = Pace["lab"],
    wrench_rate: Annotated[int, typer.Option("--wrench-rate", metavar="HZ", min=100, max=1000, help="Rate of /ft_sensor/wrench [Hz], a divisor of 1000 (the simulated sensor and controller are unchanged; fewer readings are logged).")] = 1000,
    desired_rate: Annotated[int, typer.Option("--desired-rate", metavar="HZ", min=50, max=1000, help="Rate of /impedance_controller/desired_pose [Hz], a divisor of 1000.")] = 500,
    zstd_level: Annotated[int | None, typer.Option("--zstd-level", metavar="L", min=ZSTD_LEVELS[0], max=ZSTD_LEVELS[1], help="zstd level of the MCAP log's chunks; default: mcap's own (3). The sample files use 19: the same messages in a file about 10 % smaller, ten times slower to write. Not for rosbag2 bags (--storage sqlite3, --recording per-trial).")] = None,
    robot: Annotated[str | None, typer.Option("--robot", metavar="NAME|URDF", help="--kind trajectory or closed-loop: the robot that moves (built in lwa4p, or a URDF file); default lwa4p.")] = None,
    tip_link: Annotated[str | None, typer.Option("--tip-link", metavar="LINK", help="URDF: the chain's last link (default: the one leaf link).")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", metavar="N", min=1, max=100000, help="--kind closed-loop: number of episodes (each one pick-and-place path under the online verification with a person beside the arm).")] = None,
    model: Annotated[str | None, typer.Option("--model", metavar="paper|FILE", help="--kind closed-loop: the collision model of the controller; default: the model shipped for the closed loop, identified from simulated collision experiments on the default tissue (models/data/closed_loop_model.json).")] = None,
    tissue: Annotated[Path | None, typer.Option("--tissue", metavar="FILE.json", help="--kind closed-loop: tissue and hand truth overriding the defaults, each a number or [lo, hi] (keys: see nmrf.pipeline.simulation.person.TISSUE_DEFAULTS).")] = None,
    no_tracking: Annotated[bool, typer.Option("--no-tracking", help="--kind closed-loop: the controller ignores the hand track (contact possible at every cycle); the comparison runs with tracking.")] = False,
    workers: Annotated[int | None, typer.Option("--workers", metavar="K", min=1, max=256, help="--kind closed-loop: run the episodes on a local Dask cluster of K worker processes (default 1: in this process, no cluster).")] = None,
    hand_impact_speed: Annotated[float | None, typer.Option("--hand-impact-speed", metavar="V", min=0.0, max=10.0, help="--kind closed-loop: hand speeds [-V, V] m/s at the impact in the controller's force model (as verify-trajectory); default: --v-hand-max (2 m/s, the occupancy's hand speed, as in the paper). The person strikes with hands up to --v-hand-max whatever V is.")] = None,
    v_hand_max: Annotated[float | None, typer.Option("--v-hand-max", metavar="M/S", help="--kind closed-loop: the hand speed both sides assume [m/s]: the simulated person never moves a hand faster of its own accord, and the controller's occupancy (and, without --hand-impact-speed, its force model) take it. Default 2 (ISO 13855). A lower value is a stated assumption about the person (summary.json, episodes.csv); more than 2 is refused.")] = None,
    scheduler: Annotated[str | None, typer.Option("--scheduler", metavar="ADDRESS", help="--kind closed-loop: run the episodes on the running Dask scheduler at ADDRESS (tcp://HOST:PORT) instead of a local cluster.")] = None,
    poses_on_tf: Annotated[bool, typer.Option("--poses-on-tf", help="Write the pose topics as /tf (tf2_msgs/msg/TFMessage, each pose the transform of its child frame from a frame 'mocap') with world -> mocap on /tf_static, as motion-capture bridges do.")] = False,
    closing_speed: Annotated[str | None, typer.Option("--closing-speed", metavar="LO:HI", help="--kind unconstrained: closing speeds along the contact normal [m/s], each collision's drawn uniformly from LO:HI (0 < LO <= HI <= 5); the hand moves to make it up. Default: the sample recordings' hand speeds of -0.45..0.3 m/s along the normal against robot speeds of 0.1..0.5 m/s.")] = None,
    ft_range: Annotated[float | None, typer.Option("--ft-range", metavar="N", help="--kind unconstrained or constrained: range of the F/T sensor per force axis [N] (50..10000); default 290 (ATI Mini45 SI-290-10). Strikes at up to 2 m/s need a larger one (e.g. 580, Mini45 SI-580-20): ingest rejects cases whose force saturates the sensor.")] = None,
    poses: Annotated[Path | None, typer.Option("--poses", metavar="FILE.json", help="--kind trajectory: the pick and place poses, {\"pick\": [rad...], \"place\": [rad...]} in the robot's joint order; default: planned for the robot (tool down in front of it at mid reach, joint 1 swung by up to 135°).")] = None,
) -> None:
    """Simulate one recording session of collision experiments (paper Sec. V-A) as a ROS 2 MCAP log.

    Topics: /ft_sensor/wrench (1 kHz, --wrench-rate), /vicon/hand/hand and /vicon/impactor/impactor
    (200 Hz), /impedance_controller/desired_pose (500 Hz, --desired-rate), plus the metadata record
    nmrf.experiment (kind, m_r, d_r, k_r).
    """
    from ..pipeline.recordings.mcaplog import write_bag, write_streams
    from ..pipeline.simulation.sessions import FT_RANGE, PACES, simulate_session

    closed = {"--episodes": episodes, "--model": model, "--tissue": tissue, "--workers": workers,
              "--scheduler": scheduler, "--no-tracking": no_tracking or None, "--hand-impact-speed": hand_impact_speed,
              "--v-hand-max": v_hand_max}
    if kind == "closed-loop":
        from .closed_loop import closed_loop
        for name, val in (("--cases", cases), ("--truth", truth), ("--plot", plot), ("--zstd-level", zstd_level),
                          ("--closing-speed", closing_speed), ("--ft-range", ft_range)):
            if val is not None:
                raise InputError(f"{name}: not for --kind closed-loop (it writes its own tables, recordings and plots into --out)")
        return closed_loop(episodes=episodes, seed=seed, out=out, robot=robot, tip_link=tip_link, model=model,
                           tissue=tissue, no_tracking=no_tracking, workers=workers, scheduler=scheduler,
                           hand_impact_speed=hand_impact_speed, v_hand_max=v_hand_max)
    given = [k for k, v in closed.items() if v is not None]
    if given:
        raise InputError(f"{', '.join(given)}: only for --kind closed-loop")
    if kind == "trajectory":
        for name, val in (("--closing-speed", closing_speed), ("--ft-range", ft_range)):
            if val is not None:
                raise InputError(f"{name}: only for --kind unconstrained or constrained")
        return _trajectory(seed, out, truth, robot, tip_link, plot, cases, poses, poses_on_tf, zstd_level)
    if robot is not None or tip_link is not None or poses is not None:
        raise InputError("--robot, --tip-link, --poses: only for --kind trajectory")
    if cases is None:
        raise InputError("--cases: required for --kind unconstrained or constrained")
    closing = _closing_speed(closing_speed, kind)
    _check_ft_range(ft_range)
    if cases < 1:
        raise InputError(f"--cases: need at least 1 collision, got {cases}")
    for rate, opt in ((wrench_rate, "--wrench-rate"), (desired_rate, "--desired-rate")):
        if 1000 % rate:
            raise InputError(f"{opt}: must divide 1000 Hz evenly (a whole number of ms per message), got {rate}")
    as_dir = recording == "per-trial" or storage == "sqlite3"
    if as_dir and zstd_level is not None:
        raise InputError("--zstd-level: only for the one MCAP log nmrf writes itself, not for rosbag2 bags")
    if as_dir:
        check_output_dir(out, {f"trial_{i:03d}" for i in range(cases)} | {"metadata.yaml", f"{out.name}_0.db3",
                                                                         f"{out.name}_0.mcap"}, "nmrf simulate")
    else:
        check_writable(out, "--out")
    for path, opt in ((truth, "--truth"), (plot, "--plot")):
        if path is not None:
            check_writable(path, opt)

    with current().progress(f"simulating {kind} collisions", total=cases, unit="cases") as update:
        session = simulate_session(kind, cases, seed, progress=update, recording=recording, retare=retare,
                                   resting_fraction=resting_hands, clock=clock,
                                   early_end_fraction=0.0 if recording == "continuous" else 0.3,
                                   pace=PACES[pace], wrench_period_ms=1000 // wrench_rate,
                                   desired_period_ms=1000 // desired_rate, closing_speed=closing,
                                   ft_range_N=FT_RANGE if ft_range is None else ft_range)

    if poses_on_tf:
        from ..pipeline.simulation.variants import poses_on_tf as to_tf
        for rec in session.recordings:
            rec.streams = to_tf(rec.streams)
    with current().progress("writing " + ", ".join(str(p) for p in (out, truth, plot) if p is not None)), \
            atomic_outputs(None if as_dir else out, truth, plot) as (tmp_mcap, tmp_truth, tmp_plot):
        if as_dir:
            with atomic_directory(out) as tmp_dir:
                for rec in session.recordings:
                    if rec.name is None:     # one bag: the directory itself (rosbags creates it)
                        tmp_dir.rmdir()
                        write_bag(tmp_dir, rec.streams, session.metadata, storage)
                        _rename_storage(tmp_dir, out.name)
                    else:
                        write_bag(tmp_dir / rec.name, rec.streams, session.metadata, storage)
                        _rename_storage(tmp_dir / rec.name, rec.name)
        else:
            write_streams(tmp_mcap, session.recordings[0].streams, session.metadata, zstd_level=zstd_level)
        if tmp_truth is not None:
            tmp_truth.write_text(json.dumps(session.truth, indent=1) + "\n")
        if tmp_plot is not None:
            from nmrf.plotting import plot_simulated_cases
            plot_simulated_cases(session, tmp_plot)
    peaks = [c["peak_force_N"] for c in session.truth["cases"] if "peak_force_N" in c]
    n_msgs = sum(s.stamp_ns.size for r in session.recordings for s in r.streams)
    where = f"{len(session.recordings)} bags in {out}" if recording == "per-trial" else str(out)
    current().line(f"wrote {where}: {cases} {kind} collisions, {n_msgs} messages, "
                   f"peak forces {min(peaks):.1f}..{max(peaks):.1f} N" + (f"; truth in {truth}" if truth else ""))
    current().result({"command": "simulate", "kind": kind, "out": out, "cases": cases, "seed": seed,
                      "messages": n_msgs, "peak_force_min_N": min(peaks), "peak_force_max_N": max(peaks),
                      "truth": truth, "plot": plot, "recording": recording, "retare": retare,
                      "storage": storage, "bags": [r.name for r in session.recordings if r.name]})


def _closing_speed(text: str | None, kind: str) -> tuple[float, float] | None:
    """``--closing-speed LO:HI`` as (lo, hi) [m/s], refused in one line unless 0 < LO <= HI <= the cap."""
    if text is None:
        return None
    if kind != "unconstrained":
        raise InputError("--closing-speed: only for --kind unconstrained (a clamped hand does not move)")
    r = parse_range(text, "--closing-speed")
    if not (0.0 < r.lo and r.hi <= CLOSING_SPEED_MAX_MPS):
        raise InputError(f"--closing-speed: must lie in (0, {CLOSING_SPEED_MAX_MPS:g}] m/s, got {text}")
    return float(r.lo), float(r.hi)


def _check_ft_range(value: float | None) -> None:
    from ..pipeline.stages.ingest import FORCE_PLAUSIBLE_N
    if value is not None and not (math.isfinite(value) and FT_RANGE_MIN_N <= value <= FORCE_PLAUSIBLE_N):
        raise InputError(f"--ft-range: must be a force of {FT_RANGE_MIN_N:g}..{FORCE_PLAUSIBLE_N:g} N per axis, got {value:g}")


def _rename_storage(bag: Path, name: str) -> None:
    """rosbags names the storage file after the directory it wrote to (a temporary one here):
    rename it to the bag's final name, as ``ros2 bag record`` would, and say so in metadata.yaml."""
    meta = bag / "metadata.yaml"
    for f in bag.iterdir():
        if f.suffix in (".db3", ".mcap") and f.stem != f"{name}_0":
            new = f.with_name(f"{name}_0{f.suffix}")
            f.rename(new)
            meta.write_text(meta.read_text().replace(f.name, new.name))


def _trajectory(seed: int, out: Path, truth, robot=None, tip_link=None, plot=None, cases=None, poses=None,
                poses_on_tf: bool = False, zstd_level: int | None = None) -> None:
    from ..pipeline.recordings.mcaplog import write_streams
    from ..pipeline.simulation.trajectories import MAX_STRIKES, read_poses, simulate_trajectory
    strikes = MAX_STRIKES if cases is None else cases
    if not 0 <= strikes <= MAX_STRIKES:
        raise InputError(f"--cases: with --kind trajectory the number of strikes in run 3 is 0 to {MAX_STRIKES}, "
                         f"got {cases}")
    arm = None
    if (robot is not None and robot != "lwa4p") or tip_link is not None:
        from ..models.urdf import default_tool, resolve_robot
        arm = resolve_robot(robot or "lwa4p", tip_link)
        arm = arm.with_tool(*default_tool(arm))
    pose_pair = None
    if poses is not None:
        from ..models.lwa4p import LWA4P
        pose_pair = read_poses(poses, arm if arm is not None else LWA4P())
    for path, opt in ((out, "--out"), (truth, "--truth"), (plot, "--plot")):
        if path is not None:
            check_writable(path, opt)
    with current().progress(f"simulating the {'LWA 4P' if arm is None else arm.name} runs"):
        ses = simulate_trajectory(seed, arm, strikes, pose_pair)
    with atomic_outputs(out, truth, plot) as (tmp, tmp_truth, tmp_plot):
        streams = ses.streams
        if poses_on_tf:
            from ..pipeline.simulation.variants import poses_on_tf as to_tf
            streams = to_tf(streams)
        write_streams(tmp, streams, ses.metadata, metadata_name="nmrf.trajectory", zstd_level=zstd_level)
        if tmp_truth is not None:
            tmp_truth.write_text(json.dumps(ses.truth, indent=1) + "\n")
        if tmp_plot is not None:
            from nmrf.plotting import plot_simulated_trajectory
            plot_simulated_trajectory(ses, tmp_plot)
    peaks = [s["peak_force_N"] for s in ses.truth["strikes"] if s["contact"]]
    n_msgs = sum(s.stamp_ns.size for s in ses.streams)
    current().line(f"wrote {out}: {ses.metadata['robot']} moving q1 -> q2 -> q1 three times "
                   f"({ses.truth['duration_s']:.1f} s), {len(peaks)} hand strikes in run 3"
                   + (f" (peak contact forces {min(peaks):.1f}..{max(peaks):.1f} N)" if peaks else "")
                   + f", {n_msgs} messages" + (f"; truth in {truth}" if truth else ""))
    current().result({"command": "simulate", "kind": "trajectory", "out": out, "seed": seed, "messages": n_msgs,
                      "duration_s": ses.truth["duration_s"], "strikes": len(peaks),
                      "strike_peak_forces_N": peaks, "truth": truth, "plot": plot})
