"""Reading robot trajectories (JointState MCAP or CSV t,q1..q6) and hand tracks (pose MCAP or CSV t,x,y,z)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from nmrf.conventions import TOPIC_HAND, TOPIC_JOINTS
from nmrf.errors import InputError
from nmrf.models.lwa4p import JOINT_NAMES, LWA4P
from nmrf.pipeline.mcapscan import McapScan, scan
from nmrf.pipeline.tables import read_table
from nmrf.pipeline.topics import POSE, clean, decode, find_channel, generic_decoder, normalise_type


@dataclass
class Trajectory:
    t: np.ndarray        # (K,) s
    q: np.ndarray        # (K, 6) rad
    source: str


@dataclass
class HandTrack:
    t: np.ndarray        # (K,) s
    p: np.ndarray        # (K, 3) m, robot base frame
    source: str


def _csv(path: Path, columns: list[str], what: str) -> np.ndarray:
    df = read_table(path, "CSV", columns, f"a {what} CSV")
    try:
        arr = df[columns].to_numpy(dtype=float)
    except ValueError:
        raise InputError(f"{path}: {what} CSV has non-numeric values") from None
    return arr


def _sorted_unique(t, x, path, what):
    keep = np.all(np.isfinite(x), axis=1) & np.isfinite(t)
    t, x = t[keep], x[keep]
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    uniq = np.concatenate([[True], np.diff(t) > 0])
    t, x = t[uniq], x[uniq]
    if t.size < 2:
        raise InputError(f"{path}: {what} has fewer than 2 usable samples")
    return t, x


def read_trajectory(path: Path, joint_topic: str = TOPIC_JOINTS, arm: LWA4P | None = None,
                    sc: McapScan | None = None) -> Trajectory:
    arm = arm or LWA4P()
    if path.suffix.lower() == ".csv":
        arr = _csv(path, ["t", "q1", "q2", "q3", "q4", "q5", "q6"], "trajectory")
        t, q = _sorted_unique(arr[:, 0], arr[:, 1:], path, "the trajectory")
    else:
        sc = sc or scan(path)
        chans = [c for c in sc.channels.values() if c.topic == joint_topic]
        if not chans:
            raise InputError(f"{path}: joint topic {joint_topic!r} not found (set it with {{option}})",
                             option="joint_topic")
        ch = chans[0]
        if normalise_type(ch.schema_name) != "sensor_msgs/msg/JointState" or ch.message_encoding != "cdr":
            raise InputError(f"{path}: joint topic {joint_topic!r} carries {ch.schema_name or 'schemaless'}, "
                             "expected sensor_msgs/msg/JointState")
        dec = generic_decoder(ch)
        ts, qs = [], []
        for _, log_ns, data in sc.iter_messages([joint_topic]):
            try:
                m = dec(data)
            except Exception:
                continue
            names = list(m.name)
            pos = list(m.position)
            if all(n in names for n in JOINT_NAMES):
                row = [pos[names.index(n)] if names.index(n) < len(pos) else np.nan for n in JOINT_NAMES]
            elif len(pos) >= 6:
                row = pos[:6]
            else:
                continue
            stamp = int(m.header.stamp.sec) * 10**9 + int(m.header.stamp.nanosec)
            ts.append((stamp if stamp > 0 else log_ns) * 1e-9)
            qs.append(row)
        if not ts:
            raise InputError(f"{path}: no JointState message on {joint_topic!r} holds the six arm joints")
        t, q = _sorted_unique(np.asarray(ts), np.asarray(qs, dtype=float), path, "the trajectory")
    over = np.abs(q) > np.asarray(arm.q_max) + 1e-6
    if np.any(over):
        i, j = np.argwhere(over)[0]
        raise InputError(f"{path}: joint {j + 1} at {np.degrees(q[i, j]):.1f}° exceeds its limit "
                         f"±{np.degrees(arm.q_max[j]):.0f}° at t = {t[i] - t[0]:.3f} s")
    return Trajectory(t, q, path.name)


def read_hand(path: Path, topic: str = TOPIC_HAND, sc: McapScan | None = None,
              required: bool = True) -> HandTrack | None:
    if path.suffix.lower() == ".csv":
        arr = _csv(path, ["t", "x", "y", "z"], "hand track")
        t, p = _sorted_unique(arr[:, 0], arr[:, 1:], path, "the hand track")
        return HandTrack(t, p, path.name)
    sc = sc or scan(path)
    if topic not in {c.topic for c in sc.channels.values()}:
        if required:
            raise InputError(f"{path}: hand topic {topic!r} not found (set it with {{option}})", option="hand_topic")
        return None
    ch = find_channel(sc, topic, POSE, "hand")
    st, val, _ = decode(sc, ch)
    st, val, _ = clean(st, val)
    if st.size < 2:
        raise InputError(f"{path}: hand topic {topic!r} has fewer than 2 usable messages")
    return HandTrack(st * 1e-9, val[:, :3], path.name)
