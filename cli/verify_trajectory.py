"""``nmrf verify-trajectory``: online verification of LWA 4P motions (paper Sec. IV, Alg. 1, Fig. 4)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from nmrf.conventions import (
    CYCLE_S_DEFAULT,
    QDD_MAX_DEFAULT,
    TOPIC_HAND,
    TOPIC_JOINTS,
    TOPIC_WRENCH,
    TRACKING_ERROR_DEFAULT,
    V_HAND_MAX_MPS_DEFAULT,
)
from nmrf.errors import InputError
from nmrf.limits import CYCLE_S, MAX_FORCE_N, MAX_HAND_LATENCY_S, MAX_SPEED_MPS, MAX_TRACKING_ERROR_M

from .options import atomic_directory, check_output_dir
from .output import current

if TYPE_CHECKING:       # pandas is imported when the command runs (fast --help)
    import pandas as pd

OUR_FILES = {"verification.csv", "summary.json", "verification.png", "report.html"}
# verification.csv's columns: pipeline.verification.report.COLUMNS


def _pair(text: str, option: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        a, b = (float(p) for p in parts)
    except ValueError:
        raise InputError(f"{option}: expected two numbers M,M/S, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)) or a < 0 or b < 0:
        raise InputError(f"{option}: values must be finite and non-negative, got {text!r}")
    if a > MAX_TRACKING_ERROR_M or b > MAX_SPEED_MPS:
        raise InputError(f"{option}: {text!r} is implausible (position error at most {MAX_TRACKING_ERROR_M:g} m, "
                         f"velocity error at most {MAX_SPEED_MPS:g} m/s)")
    return a, b


def _hand_impact(text: str | None, v_hand_max: float) -> tuple[tuple[float, float], float]:
    """(asked interval [m/s], half-width of the symmetric interval the force bound uses)."""
    if text is None:
        return (-v_hand_max, v_hand_max), v_hand_max
    parts = text.split(":")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) not in (1, 2) or not all(math.isfinite(v) for v in vals):
        raise InputError(f"--hand-impact-speed: expected LO:HI or one speed V in m/s, got {text!r}")
    if any(abs(v) > MAX_SPEED_MPS for v in vals):
        raise InputError(f"--hand-impact-speed: {text!r} is implausible (at most {MAX_SPEED_MPS:g} m/s in magnitude)")
    if len(vals) == 1:
        if vals[0] < 0:
            raise InputError(f"--hand-impact-speed: a single speed must be >= 0 (it means -V:V), got {text!r}")
        lo, hi = -vals[0], vals[0]
    else:
        lo, hi = vals
        if lo > hi:
            raise InputError(f"--hand-impact-speed: LO {lo:g} > HI {hi:g}")
    return (lo, hi), max(abs(lo), abs(hi))


def verify_trajectory(
    traj: Annotated[Path, typer.Argument(metavar="TRAJ", help="MCAP with sensor_msgs/msg/JointState, or CSV t,q1..q6 [s, rad].")],
    *,
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Directory for verification.csv, summary.json, verification.png.")],
    model: Annotated[str, typer.Option("--model", metavar="MODEL", help="nmrf-model file with both collision models, or 'paper'.")] = "paper",
    human: Annotated[Path | None, typer.Option("--human", metavar="HUMAN", help="Hand track: MCAP (TransformStamped/PoseStamped) or CSV t,x,y,z [s, m, robot base frame]; default: TRAJ's hand topic if it has one.")] = None,
    hand_latency: Annotated[float, typer.Option("--hand-latency", metavar="S", min=0.0, max=MAX_HAND_LATENCY_S, help="Bound on how much older each hand frame is than its time stamp [s] (sensing and transport delay plus any offset between the hand and robot clocks); added to every frame's age, so the hand's reach grows by --v-hand-max × S. Default 0: stamps are true measurement times on the robot's clock.")] = 0.0,
    no_tracking: Annotated[bool, typer.Option("--no-tracking", help="Ignore any hand track: assume contact is possible at every cycle (t_c = t_k).")] = False,
    limit_speed: Annotated[bool, typer.Option("--limit-speed", help="Run the impact-force-limiting controller on the recorded path instead of checking it as recorded.")] = False,
    cycle: Annotated[float, typer.Option("--cycle", metavar="S", min=CYCLE_S[0], max=CYCLE_S[1], help="Control/verification cycle [s].")] = CYCLE_S_DEFAULT,
    body_region: Annotated[str, typer.Option("--body-region", metavar="R", help="ISO/TS 15066 body region whose force limits apply (see 'nmrf iso'). It changes only the limits (and the ISO speed shown for reference), not the collision model: m_h, k_h, W and V come from --model, identified together.")] = "hands_fingers",
    f_tra_lim: Annotated[float | None, typer.Option("--f-tra-lim", metavar="N", min=0.0, max=MAX_FORCE_N, help="Transient force limit [N]; default: 2x the region's quasi-static limit (the paper used 220 N).")] = None,
    f_qs_lim: Annotated[float | None, typer.Option("--f-qs-lim", metavar="N", min=0.0, max=MAX_FORCE_N, help="Quasi-static force limit [N]; default: the region's (the paper used 140 N).")] = None,
    joint_topic: Annotated[str, typer.Option("--joint-topic", metavar="T", help="JointState topic in TRAJ.")] = TOPIC_JOINTS,
    hand_topic: Annotated[str, typer.Option("--hand-topic", metavar="T", help="Hand pose topic.")] = TOPIC_HAND,
    v_hand_max: Annotated[float, typer.Option("--v-hand-max", metavar="M/S", help="Largest hand speed [m/s] for the hand's occupancy: how far the hand can get between two measurements (ISO 13855: 2.0); must be > 0.")] = V_HAND_MAX_MPS_DEFAULT,
    hand_impact_speed: Annotated[str | None, typer.Option("--hand-impact-speed", metavar="LO:HI|V", help="Hand speeds [m/s] at the impact in the unconstrained force model (its initial hand speed v_h0; V means -V:V; the bound is computed over the symmetric interval [-max|LO|,|HI|, max], which contains LO:HI). Default: -v:v with v = --v-hand-max, as in the paper. ISO/TS 15066 Annex A instead takes the body region at rest (0) and the robot's speed as the relative speed. Write negative ranges as --hand-impact-speed=-1:1.")] = None,
    hand_frame: Annotated[str | None, typer.Option("--hand-frame", metavar="CHILD", help="Where the hand topic is /tf (tf2_msgs/msg/TFMessage): the hand's child frame, composed up its parents (/tf_static included) to the tree's root, which must be the robot's base frame.")] = None,
    wrench_topic: Annotated[str, typer.Option("--wrench-topic", metavar="T", help="WrenchStamped topic of the F/T sensor in TRAJ; in check mode the collisions found on it are compared with the transient bound of the cycle in which each began (none listed if TRAJ has no such topic).")] = TOPIC_WRENCH,
    tool: Annotated[str | None, typer.Option("--tool", metavar="L,R", help="Tool on the flange axis, length and radius [m]; default: a URDF's tool link, else 0.10,0.04 (an F/T sensor plus a blunt impactor); 0,0 for none.")] = None,
    tracking_error: Annotated[str, typer.Option("--tracking-error", metavar="M,M/S", help="Bounds on the robot's position [m] and velocity [m/s] tracking errors.")] = ",".join(map(str, TRACKING_ERROR_DEFAULT)),
    robot: Annotated[str, typer.Option("--robot", metavar="NAME|URDF", help="Robot: built in (lwa4p) or a URDF file (kinematics, limits and collision geometry from it).")] = "lwa4p",
    tip_link: Annotated[str | None, typer.Option("--tip-link", metavar="LINK", help="URDF: the chain's last link, where the tool mounts (default: the one leaf link).")] = None,
    joint_map: Annotated[str | None, typer.Option("--joint-map", metavar="OLD=NEW,...", help="Rename recorded JointState names to the robot's joint names.")] = None,
    acc_limit: Annotated[float, typer.Option("--acc-limit", metavar="RAD/S2", help="URDF: acceleration limit of joints whose URDF gives none (nmrf:acceleration) [rad/s², m/s²]; low is cautious (braking plans stay feasible).")] = QDD_MAX_DEFAULT,
) -> None:
    """Decide at every cycle whether a fail-safe maneuver exists whose every possible impact stays
    within the transient and quasi-static force limits [N]. Check mode exits 1 if any cycle is
    not verified; --limit-speed runs the robot as fast as the verification allows and exits 0
    when the motion completes (exit 1, with one line saying why, when it stops early because
    nothing can be verified any more). The occupancy contains the arm's public geometry and the
    tool (--tool); hand-track faults (jumps faster than --v-hand-max, dropouts, implausible
    positions) are flagged per cycle and verified as without tracking. Recordings with gaps,
    unknown joint names or ends in motion are refused."""
    import pandas as pd

    from ..models.iso import pfl_speed_for
    from ..pipeline.reporting import verify_report
    from ..pipeline.verification.loop import run
    from ..pipeline.verification.path import PathKinematics
    from ..pipeline.verification.report import COLUMNS, VerificationReport
    from ..pipeline.verification.settings import VerifySettings
    from ..pipeline.verification.verifier import Verifier

    o = _resolve(traj, out, model, human, v_hand_max, joint_topic, hand_topic, wrench_topic, acc_limit, joint_map,
                 robot, tip_link, tool, tracking_error, hand_impact_speed, body_region, f_tra_lim, f_qs_lim)
    arm = o.base_arm.with_tool(*o.tool)
    sc, trajectory, hand = _read_inputs(traj, human, arm, joint_topic, hand_topic, hand_frame, o.joint_map, no_tracking)
    settings = VerifySettings(cycle_s=cycle, v_hand_max=v_hand_max, tracking=hand is not None, e_pos=o.tracking_error[0],
                              e_vel=o.tracking_error[1], f_tra_lim=o.f_tra_lim, f_qs_lim=o.f_qs_lim,
                              limit_speed=limit_speed, v_hand_impact=o.v_impact, hand_latency_s=hand_latency)
    path = PathKinematics(trajectory.t, trajectory.q, arm, str(traj), qd=trajectory.qd)
    verifier = Verifier(path, o.model_file, settings, hand, model_name=str(model))
    with current().progress("verifying cycles: path done", total=100.0, unit="%") as update:
        result = run(path, verifier, settings, progress=lambda f: update(100.0 * f))
    df = pd.DataFrame(result.rows, columns=COLUMNS)
    # the ISO speed with the run's limits and the arm's mass
    iso = pfl_speed_for(dataclasses.replace(o.region, f_tra_lim=o.f_tra_lim, f_qs_lim=o.f_qs_lim), o.base_arm)
    collisions, measured, coll_note = _collisions(traj, sc, wrench_topic, limit_speed, df, float(trajectory.t[0]))
    report = VerificationReport.from_run(
        result, path=path, settings=settings, verifier=verifier, arm=arm, model_file=o.model_file, model=str(model),
        trajectory=trajectory.source, hand_track=hand.source if hand else None, region=o.region,
        impact_asked=o.impact_asked, tool=o.tool, robot_source=robot, iso=iso, collisions=collisions,
        collisions_note=coll_note)
    summary = report.summary
    summary["assumptions"]["joint_velocities"] = path.velocity_source
    summary["inputs"] = _inputs_record(traj, human, model, robot, tip_link, acc_limit, joint_topic, hand_topic,
                                       hand_frame, o.joint_map)
    with atomic_directory(out) as tmp:
        report.write(tmp)
        verify_report.write_outputs(tmp, report.table(), summary, measured=measured, t0_s=float(trajectory.t[0]),
                                    name=out)
    for text in verify_report.caveat_lines(summary):     # at most three short lines; the rest is in summary.json
        current().say(text)
    current().line(verify_report.summary_line(report.table(), summary, out))
    current().result({"command": "verify-trajectory", "verified": report.verdict, "out": out, **summary})
    if not report.verdict:
        raise typer.Exit(1)


@dataclasses.dataclass
class _Resolved:
    """What the options name, checked before any recording is read."""

    joint_map: dict | None
    base_arm: Any
    tool: tuple[float, float]            # length, radius [m]
    tracking_error: tuple[float, float]  # position [m], velocity [m/s]
    impact_asked: tuple[float, float]    # hand speeds at the impact asked [m/s]
    v_impact: float                      # half-width of the symmetric interval the bound uses [m/s]
    region: Any
    f_tra_lim: float
    f_qs_lim: float
    model_file: Any


def _resolve(traj: Path, out: Path, model: str, human: Path | None, v_hand_max: float, joint_topic: str,
             hand_topic: str, wrench_topic: str, acc_limit: float, joint_map: str | None, robot: str,
             tip_link: str | None, tool: str | None, tracking_error: str, hand_impact_speed: str | None,
             body_region: str, f_tra_lim: float | None, f_qs_lim: float | None) -> _Resolved:
    """Every option checked, in the order a user reads them, then the input files and --out."""
    from ..models import modelfile
    from ..models.iso import body_region as region_of
    if not (math.isfinite(v_hand_max) and 0 < v_hand_max <= MAX_SPEED_MPS):
        raise InputError(f"--v-hand-max: must be a positive speed of at most {MAX_SPEED_MPS:g} m/s, got {v_hand_max:g}")
    for option, topic in (("--joint-topic", joint_topic), ("--hand-topic", hand_topic), ("--wrench-topic", wrench_topic)):
        if not topic.strip() or any(c.isspace() for c in topic):
            raise InputError(f"{option}: must be a topic name without blanks, got {topic!r}")
    from ..models.urdf import default_tool, resolve_robot
    from ..pipeline.recordings.trajectory import parse_joint_map
    from .occupancy import parse_tool
    if not (math.isfinite(acc_limit) and acc_limit > 0):
        raise InputError(f"--acc-limit: must be a positive acceleration, got {acc_limit:g}")
    names = parse_joint_map(joint_map, "--joint-map")
    base_arm = resolve_robot(robot, tip_link, acc_limit)
    tool_l, tool_r = parse_tool(tool) if tool is not None else default_tool(base_arm)
    errors = _pair(tracking_error, "--tracking-error")
    impact_asked, v_impact = _hand_impact(hand_impact_speed, v_hand_max)
    region = region_of(body_region)
    lim_tra = region.f_tra_lim if f_tra_lim is None else f_tra_lim
    lim_qs = region.f_qs_lim if f_qs_lim is None else f_qs_lim
    mf = modelfile.load(model)
    if mf.unconstrained is None or mf.constrained is None:
        raise InputError(f"{model}: verify-trajectory needs both an unconstrained and a constrained model")
    for what, named in (("", traj), ("--human: ", human)):
        if named is not None and not named.is_file():
            raise InputError(f"{what}{named}: " + ("not a regular file" if named.exists() else "no such file"))
    check_output_dir(out, OUR_FILES, "verify-trajectory", inputs=[traj, human, model])
    return _Resolved(names, base_arm, (tool_l, tool_r), errors, impact_asked, v_impact, region, lim_tra, lim_qs, mf)


def _read_inputs(traj: Path, human: Path | None, arm, joint_topic: str, hand_topic: str, hand_frame: str | None,
                 names, no_tracking: bool):
    """(the MCAP's scan or None for a CSV, the trajectory, the hand track or None)."""
    from ..pipeline.recordings.mcapscan import scan
    from ..pipeline.recordings.trajectory import read_hand, read_trajectory
    sc = scan(traj) if traj.suffix.lower() != ".csv" else None
    trajectory = read_trajectory(traj, joint_topic, arm=arm, sc=sc, joint_map=names)
    hand = None
    if not no_tracking:
        if human is not None:
            hand = read_hand(human, hand_topic, frame=hand_frame)
        elif sc is not None:
            hand = read_hand(traj, hand_topic, sc=sc, required=False, frame=hand_frame)
    return sc, trajectory, hand


def _inputs_record(traj: Path, human: Path | None, model: str, robot: str, tip_link: str | None, acc_limit: float,
                   joint_topic: str, hand_topic: str, hand_frame: str | None, names) -> dict:
    """What ``nmrf explain`` needs to rebuild this verifier (absolute paths: it may run elsewhere)."""
    return {"trajectory": str(traj.resolve()), "human": str(human.resolve()) if human else None,
            "model": str(Path(model).resolve()) if Path(model).is_file() else str(model),
            "robot": str(Path(robot).resolve()) if Path(robot).is_file() else robot,
            "tip_link": tip_link, "acc_limit": acc_limit, "joint_topic": joint_topic,
            "hand_topic": hand_topic, "hand_frame": hand_frame, "joint_map": names}


def _collisions(traj: Path, sc, topic: str, limit_speed: bool, df: pd.DataFrame, t0_s: float):
    """(collisions for summary.json, measured force for the plot or None, note)."""
    if sc is None:
        return [], None, f"{traj.name} is a CSV trajectory: no force measurements"
    if topic not in {c.topic for c in sc.channels.values()}:
        return [], None, f"{traj.name} has no wrench topic {topic!r}: no collisions measured"
    if limit_speed:
        return [], None, (f"forces on {topic!r} belong to the recorded timing, not to the controller's: "
                          "collisions are compared in check mode only")
    from ..pipeline.verification.collisions import compare, find_collisions, read_wrench
    w = read_wrench(traj, topic, sc)
    if w is None:
        return [], None, f"{traj.name}: wrench topic {topic!r} has fewer than 10 usable messages: no collisions measured"
    cols, measured = find_collisions(w[0], w[1], traj.name, topic)
    return compare(cols, df, t0_s), measured, f"{len(cols)} collisions found on {topic!r} (ingest detector)"
