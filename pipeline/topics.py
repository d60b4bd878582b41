"""Decoding the topics ingest needs into numpy arrays, fast path first.

Messages whose bytes match one fixed CDR layout (the common case: one frame_id per
topic) decode in bulk from a structured array; anything else (big-endian CDR, frame ids
that change, extra padding) goes through mcap-ros2-support's generic decoder one message
at a time. Both give the same numbers (tests/test_ingest.py checks the fast path against
the generic decoder).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from nmrf.errors import InputError
from nmrf.pipeline.mcapscan import Channel, McapScan
from nmrf.pipeline.ros2msg import FLOAT_FIELDS, layout_of

WRENCH = ("geometry_msgs/msg/WrenchStamped",)
POSE = ("geometry_msgs/msg/TransformStamped", "geometry_msgs/msg/PoseStamped")


def normalise_type(name: str) -> str:
    """'geometry_msgs/WrenchStamped' and 'geometry_msgs/msg/WrenchStamped' are the same type."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


def find_channel(scan: McapScan, topic: str, accepted: tuple[str, ...], role: str) -> Channel:
    chans = [c for c in scan.channels.values() if c.topic == topic]
    if not chans:
        have = sorted({c.topic for c in scan.channels.values()})
        shown = ", ".join(have[:8]) + (" …" if len(have) > 8 else "")
        raise InputError(f"{scan.path}: {role} topic {topic!r} not found (topics: {shown or 'none'}); "
                         "set it with {option}", option=f"{role}_topic")
    ch = max(chans, key=lambda c: scan.message_count(c.id))
    kind = normalise_type(ch.schema_name)
    if kind not in accepted or ch.message_encoding != "cdr":
        raise InputError(f"{scan.path}: {role} topic {topic!r} carries {ch.schema_name or 'schemaless'} "
                         f"({ch.message_encoding}), expected {' or '.join(accepted)} (cdr)")
    if scan.message_count(ch.id) == 0:
        raise InputError(f"{scan.path}: {role} topic {topic!r} has no messages")
    return ch


def decode(scan: McapScan, ch: Channel) -> tuple[np.ndarray, np.ndarray, int]:
    """(stamp_ns, values (K, n_floats), number of messages that could not be decoded)."""
    datatype = normalise_type(ch.schema_name)
    payloads, lengths, _ = scan.payloads(ch.id)
    n_fields = len(FLOAT_FIELDS[datatype])
    stamps = np.empty(len(payloads), dtype=np.int64)
    values = np.full((len(payloads), n_fields), np.nan)
    done = np.zeros(len(payloads), dtype=bool)
    by_len: dict[int, list[int]] = defaultdict(list)
    for i, n in enumerate(lengths.tolist()):
        by_len[n].append(i)
    for n, idx in by_len.items():
        lay = layout_of(datatype, payloads[idx[0]])
        if lay is None:
            continue
        raw = np.frombuffer(b"".join(payloads[i] for i in idx), dtype=np.uint8).reshape(len(idx), n)
        template = np.frombuffer(lay.template(), dtype=np.uint8)
        head = slice(12, lay.float_offset + 4)
        ok = np.all(raw[:, head] == template[head], axis=1) & np.all(raw[:, :4] == template[:4], axis=1)
        sel = np.asarray(idx)[ok]
        if sel.size:
            arr = raw[ok].copy().view(lay.dtype).reshape(-1)
            stamps[sel] = arr["sec"].astype(np.int64) * 1_000_000_000 + arr["nanosec"].astype(np.int64)
            values[sel] = np.column_stack([arr[f] for f in FLOAT_FIELDS[datatype]])
            done[sel] = True
    bad = 0
    rest = np.flatnonzero(~done)
    if rest.size:
        dec = generic_decoder(ch)
        for i in rest.tolist():
            try:
                msg = dec(payloads[i])
                stamps[i], values[i] = _fields(datatype, msg)
                done[i] = True
            except Exception:  # a malformed message is dropped, not fatal
                bad += 1
    return stamps[done], values[done], bad


def generic_decoder(ch: Channel):
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    schema = Schema(id=1, name=normalise_type(ch.schema_name), encoding=ch.schema_encoding, data=ch.schema_data)
    dec = DecoderFactory().decoder_for("cdr", schema)
    if dec is None:
        raise InputError(f"{ch.topic}: no decoder for schema {ch.schema_name!r}")
    return dec


def _fields(datatype: str, m) -> tuple[int, list[float]]:
    stamp = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
    if datatype == "geometry_msgs/msg/WrenchStamped":
        f, t = m.wrench.force, m.wrench.torque
        return stamp, [f.x, f.y, f.z, t.x, t.y, t.z]
    if datatype == "geometry_msgs/msg/TransformStamped":
        p, q = m.transform.translation, m.transform.rotation
    else:
        p, q = m.pose.position, m.pose.orientation
    return stamp, [p.x, p.y, p.z, q.x, q.y, q.z, q.w]


def clean(stamps: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """Sort by header stamp, drop non-finite rows and duplicate stamps (keep the first)."""
    finite = np.all(np.isfinite(values), axis=1)
    stamps, values = stamps[finite], values[finite]
    order = np.argsort(stamps, kind="stable")
    stamps, values = stamps[order], values[order]
    keep = np.ones(stamps.size, dtype=bool)
    keep[1:] = stamps[1:] != stamps[:-1]
    info = {"non_finite": int((~finite).sum()), "duplicates": int((~keep).sum())}
    return stamps[keep], values[keep], info
