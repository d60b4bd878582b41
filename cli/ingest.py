"""``nmrf ingest``: collision test cases (Parquet) from ROS 2 recordings (MCAP, rosbag2, .db3)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated

import typer

from nmrf.conventions import (
    HORIZON_DEFAULT_S,
    KINDS,
    RATE_HZ_DEFAULT,
    STEP_S,
    TOPIC_DESIRED,
    TOPIC_HAND,
    TOPIC_ROBOT,
    TOPIC_WRENCH,
)
from nmrf.errors import InputError
from nmrf.limits import RATE_HZ, check_horizon

from .options import Kind, atomic_outputs, check_writable
from .output import current

HORIZON_HELP = ("Case length after onset [s]; default "
                + ", ".join(f"{s:g} {k}" for k, s in HORIZON_DEFAULT_S.items()) + ".")
TOML_KEYS = {"wrench", "hand", "robot", "desired", "kind", "impedance", "hand_frame", "robot_frame", "desired_frame",
             "ft_range"}


def parse_impedance(value, where: str):
    from ..models.collision import RobotImpedance
    if isinstance(value, str):
        parts = value.split(",")
    elif isinstance(value, (list, tuple)):
        parts = list(value)
    else:
        raise InputError(f"{where}: impedance must be M,D,K (kg, N·s/m, N/m)")
    if len(parts) != 3:
        raise InputError(f"{where}: impedance must be three numbers M,D,K (kg, N·s/m, N/m), got {value!r}")
    try:
        m, d, k = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise InputError(f"{where}: impedance must be three numbers M,D,K, got {value!r}") from None
    try:
        return RobotImpedance(m, d, k)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def read_topics_file(path: Path) -> dict:
    if path.exists() and not path.is_file():          # a directory, or a FIFO that would block
        raise InputError(f"{path}: not a regular file, cannot be a topics file")
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such topics file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the topics file ({exc.strerror or exc.__class__.__name__})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: malformed TOML ({exc})") from None
    unknown = set(doc) - TOML_KEYS
    if unknown:
        raise InputError(f"{path}: unknown key(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(TOML_KEYS))})")
    for key in ("wrench", "hand", "robot", "desired", "kind", "hand_frame", "robot_frame", "desired_frame"):
        if key in doc and not isinstance(doc[key], str):
            raise InputError(f"{path}: {key!r} must be a string")
    return doc


def ingest(
    logs: Annotated[list[Path], typer.Argument(metavar="LOG...", help="ROS 2 recordings, in any mix: MCAP files, rosbag2 bag directories (metadata.yaml; mcap or sqlite3 storage, split files) or .db3 files; e.g. trials/*/.")],
    *,
    out: Annotated[Path, typer.Option("--out", metavar="CASES.parquet", help="Test cases to write, one row per sample.")],
    kind: Annotated[Kind | None, typer.Option("--kind", metavar="KIND", help="unconstrained|constrained; default: the file's nmrf.experiment metadata.")] = None,
    impedance: Annotated[str | None, typer.Option("--impedance", metavar="M,D,K", help="Target impedance m_r [kg], d_r [N·s/m], k_r [N/m]; default: metadata.")] = None,
    wrench_topic: Annotated[str | None, typer.Option("--wrench-topic", metavar="T", help=f"WrenchStamped topic [default: {TOPIC_WRENCH}].")] = None,
    hand_topic: Annotated[str | None, typer.Option("--hand-topic", metavar="T", help=f"Hand pose topic, TransformStamped, PoseStamped or /tf (with --hand-frame) [default: {TOPIC_HAND}].")] = None,
    robot_topic: Annotated[str | None, typer.Option("--robot-topic", metavar="T", help=f"Impactor pose topic; its orientation is the sensor frame [default: {TOPIC_ROBOT}].")] = None,
    desired_topic: Annotated[str | None, typer.Option("--desired-topic", metavar="T", help=f"Desired pose x_d topic [default: {TOPIC_DESIRED}].")] = None,
    hand_frame: Annotated[str | None, typer.Option("--hand-frame", metavar="CHILD", help="Where the hand topic is /tf (tf2_msgs/msg/TFMessage): the hand's child frame; its pose is composed up its parents (/tf_static included) to the tree's root.")] = None,
    robot_frame: Annotated[str | None, typer.Option("--robot-frame", metavar="CHILD", help="Where the robot topic is /tf: the impactor's child frame (composed as --hand-frame).")] = None,
    desired_frame: Annotated[str | None, typer.Option("--desired-frame", metavar="CHILD", help="Where the desired topic is /tf: the desired pose's child frame.")] = None,
    topics: Annotated[Path | None, typer.Option("--topics", metavar="FILE.toml", help="TOML with keys wrench, hand, robot, desired, kind, impedance, hand_frame, robot_frame, desired_frame, ft_range; flags override it.")] = None,
    horizon: Annotated[float | None, typer.Option("--horizon", metavar="S", help=HORIZON_HELP)] = None,
    rate: Annotated[float, typer.Option("--rate", metavar="HZ", help="Sample rate of the uniform output grid [Hz].")] = RATE_HZ_DEFAULT,
    onset_threshold: Annotated[float, typer.Option("--onset-threshold", metavar="N", help="Force rise over the trailing baseline that starts a collision [N]; well above sensor noise (about 0.1-0.2 N per axis), below the smallest impact worth verifying.")] = 3.0,
    ft_range: Annotated[str | None, typer.Option("--ft-range", metavar="N|FX,FY,FZ", help="Range of the F/T sensor per force axis [N] (one number for every axis, or x,y,z; e.g. 290,290,580 for an ATI Mini45 SI-290-10): a case with a reading at 99.9 % of it or more is rejected as clipped. Without it, clipping is seen only where readings repeat an axis's extreme.")] = None,
) -> None:
    """Detect collisions in force-sensor and Vicon logs and write one test case per collision.

    Each case holds, on a uniform grid from the onset to the horizon: time t [s], the
    measured force magnitude f [N], the input u of eq. 9 along the contact normal [m/s^2],
    and the robot and hand velocities at onset v_r0, v_h0 [m/s]. Rejected collisions are
    printed and written to OUT.rejected.csv (source, case_id, onset_ns, reason).
    """
    import pandas as pd

    from ..pipeline.recordings.bags import open_recording, recording_size
    from ..pipeline.stages.ingest import DEFAULT_TOPICS, IngestSettings, assemble, drop_duplicates, ingest_scan

    conf = read_topics_file(topics) if topics is not None else {}
    if kind is None and conf.get("kind") not in (None, *KINDS):     # --kind itself is a choice click checks
        raise InputError(f"{topics}: unknown kind {conf['kind']!r} (expected {' or '.join(KINDS)})")
    chosen_kind = kind or conf.get("kind")
    imp = None
    if impedance is not None:
        imp = parse_impedance(impedance, "--impedance")
    elif "impedance" in conf:
        imp = parse_impedance(conf["impedance"], str(topics))
    if horizon is not None:
        check_horizon(horizon, "--horizon", name="horizon", min_s=STEP_S)
    if not (math.isfinite(rate) and RATE_HZ[0] <= rate <= RATE_HZ[1]):
        raise InputError(f"--rate: {rate:g} Hz is outside the plausible range {RATE_HZ[0]:g}..{RATE_HZ[1]:g} Hz")
    if not math.isfinite(onset_threshold) or onset_threshold <= 0:
        raise InputError(f"--onset-threshold: must be a positive force in N, got {onset_threshold:g}")
    if horizon is not None and abs(round(horizon * rate) - horizon * rate) > 1e-6:
        raise InputError(f"--horizon: {horizon:g} s is not a whole number of samples at {rate:g} Hz")
    names = dict(DEFAULT_TOPICS)
    for key, flag in (("wrench", wrench_topic), ("hand", hand_topic), ("robot", robot_topic), ("desired", desired_topic)):
        names[key] = flag or conf.get(key) or names[key]
    frames = {k: v for k, v in (("hand", hand_frame or conf.get("hand_frame")), ("robot", robot_frame or conf.get("robot_frame")),
                                ("desired", desired_frame or conf.get("desired_frame"))) if v}
    settings = IngestSettings(topics=names, kind=chosen_kind, impedance=imp, horizon_s=horizon, rate_hz=rate,
                              onset_threshold_n=onset_threshold, frames=frames, ft_range_n=_ft_range(ft_range, conf, topics))
    for log in logs:
        if not log.exists():
            raise InputError(f"{log}: no such file or bag directory")
        if not (log.is_file() or log.is_dir()):
            raise InputError(f"{log}: not a regular file or bag directory")
    _refuse_repeated(logs)
    check_writable(out, "--out", inputs=[*logs, topics])
    rejected_csv = out.with_name(out.name + ".rejected.csv")
    check_writable(rejected_csv, "--out", inputs=[*logs, topics])

    results = []
    stems: dict[str, int] = {}
    for log in logs:
        size_mb = recording_size(log) / 1e6
        with current().progress(f"reading {log.name or log}", total=size_mb, unit="MB") as update:
            sc = open_recording(log, progress=lambda done, total: update(done / 1e6))
            stem = log.name if log.is_dir() else log.stem
            idx = stems.get(stem, 0)
            stems[stem] = idx + 1
            results.append(ingest_scan(sc, settings, file_index=idx))
    drop_duplicates(results)
    df = assemble(results)
    if df.empty:
        raise InputError("no usable collision in " + ", ".join(str(p) for p in logs)
                         + "; every detected collision was rejected: "
                         + "; ".join(f"{c}: {why}" for r in results for c, why, _ in r.rejected[:3]))
    rej = pd.DataFrame([(r.source, c, int(on), why) for r in results for c, why, on in r.rejected],
                       columns=["source", "case_id", "onset_ns", "reason"]).astype({"onset_ns": "int64"})
    with atomic_outputs(out, rejected_csv) as (tmp, tmp_rej):
        df.to_parquet(tmp, index=False)
        rej.to_csv(tmp_rej, index=False)
    _summary(results, out, df, rejected_csv)


def _ft_range(flag: str | None, conf: dict, topics: Path | None) -> tuple[float, float, float] | None:
    """--ft-range N or FX,FY,FZ, else the settings file's ft_range (a number, [x, y, z] or "x,y,z")."""
    from ..pipeline.stages.ingest import ft_range
    if flag is not None:
        value, where = flag, "--ft-range"
    elif "ft_range" in conf:
        value, where = conf["ft_range"], f"{topics}: ft_range"
    else:
        return None
    try:
        return ft_range(value)
    except InputError as exc:
        raise InputError(exc.render(where)) from None


def _refuse_repeated(logs: list[Path]) -> None:
    """The same recording twice would count its collisions twice as independent cases."""
    seen: dict[tuple[int, int], Path] = {}
    for log in logs:
        st = log.stat()
        key = (st.st_dev, st.st_ino)
        if key in seen:
            also = "" if str(seen[key]) == str(log) else f" (also as {seen[key]})"
            raise InputError(f"{log}: given twice{also}; give each log once, or its collisions "
                             "would count twice as independent cases")
        seen[key] = log


def _summary(results, out: Path, df, rejected_csv: Path) -> None:
    from rich.table import Table
    say = current().say
    table = Table(title=f"nmrf ingest → {out}")
    for col in ("file", "kind", "collisions", "cases", "rejected"):
        table.add_column(col, justify="right" if col in ("collisions", "cases", "rejected") else "left")
    for r in results:
        table.add_row(r.source, r.kind, str(r.detected), str(len(r.cases)), str(len(r.rejected)))
    say(table)
    for r in results:
        for case_id, reason, _ in r.rejected:
            say(f"  rejected {case_id}: {reason}")
        for note in r.notes:
            say(f"  {r.source}: {note}")
    n_cases = df.groupby(["source", "case_id"]).ngroups
    n_rej = sum(len(r.rejected) for r in results)
    current().line(f"{n_cases} cases, {len(df)} samples written to {out}; {n_rej} rejected listed in {rejected_csv}")
    current().result({"command": "ingest", "out": out, "cases": int(n_cases), "samples": int(len(df)),
                      "rejected_csv": rejected_csv,
                      "files": [{"file": r.source, "kind": r.kind, "collisions": r.detected, "cases": len(r.cases),
                                 "rejected": [{"case_id": c, "reason": why, "onset_ns": int(on)}
                                              for c, why, on in r.rejected],
                                 "tool_mass_kg": r.tool_mass_kg,
                                 "notes": list(r.notes)} for r in results]})
