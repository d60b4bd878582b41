"""Writing recordings as ROS 2 MCAP files, the way ``ros2 bag record -s mcap`` lays them out.

Messages are written in log-time order across topics (the order a recorder receives
them), so header stamps within a topic may be out of order in the file, as in real logs.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import mcap.writer
import numpy as np
from mcap.writer import CompressionType, Writer

from nmrf import __version__
from nmrf.conventions import EXPERIMENT_METADATA
from nmrf.limits import ZSTD_LEVELS

from .ros2msg import SCHEMAS, FixedLayout

LIBRARY = f"nmrf {__version__}"


class _ZstdAt:
    """What mcap's writer calls to compress a chunk (``zstandard.compress(data)``, zstd's default
    level 3), at another level. The writer has no setting for the level, so ``_chunk_level``
    puts this object in the place of its ``zstandard`` module while a log is written."""

    def __init__(self, level: int):
        import zstandard
        self._compressor = zstandard.ZstdCompressor(level=level)

    def compress(self, data: bytes) -> bytes:
        return self._compressor.compress(data)


@contextlib.contextmanager
def _chunk_level(level: int | None):
    if level is None:
        yield
        return
    saved = mcap.writer.zstandard
    mcap.writer.zstandard = _ZstdAt(level)  # type: ignore[assignment]
    try:
        yield
    finally:
        mcap.writer.zstandard = saved


def write_streams(path: Path, streams, metadata: dict[str, str], metadata_name: str = EXPERIMENT_METADATA,
                  zstd_level: int | None = None) -> None:
    """Write streams (objects with topic, datatype, frame_id, child_frame_id, stamp_ns, values,
    log_ns) to ``path``. Deterministic: the same streams give the same bytes.

    Chunks are zstd-compressed, at mcap's own level (3) unless ``zstd_level`` (``ZSTD_LEVELS``)
    is given: 19 makes a session's log about 10 % smaller (the messages themselves are the
    same bytes) and takes about 0.7 s of CPU per MB of messages, ten times level 3's."""
    if zstd_level is not None and not ZSTD_LEVELS[0] <= zstd_level <= ZSTD_LEVELS[1]:
        raise ValueError(f"zstd level {zstd_level} outside {ZSTD_LEVELS}")
    blobs, logs, chans, seqs = [], [], [], []
    with open(path, "wb") as fh, _chunk_level(zstd_level):
        w = Writer(fh, chunk_size=4 * 1024 * 1024, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library=LIBRARY)
        schema_ids: dict[str, int] = {}
        for s in streams:
            if s.datatype not in schema_ids:
                schema_ids[s.datatype] = w.register_schema(s.datatype, "ros2msg", SCHEMAS[s.datatype].encode())
            ch = w.register_channel(s.topic, "cdr", schema_ids[s.datatype],
                                    metadata={"offered_qos_profiles": ""})
            pre = getattr(s, "payloads", None)
            if pre is not None:              # variable-layout messages arrive encoded
                blobs.extend(pre)
            else:
                lay = FixedLayout.build(s.datatype, s.frame_id, s.child_frame_id)
                blobs.extend(lay.encode(s.stamp_ns, s.values))
            logs.append(np.asarray(s.log_ns, dtype=np.int64))
            chans.append(np.full(s.stamp_ns.size, ch, dtype=np.int64))
            seqs.append(np.arange(s.stamp_ns.size, dtype=np.int64))
        log = np.concatenate(logs)
        chan = np.concatenate(chans)
        seq = np.concatenate(seqs)
        order = np.lexsort((seq, chan, log))
        for i in order.tolist():
            w.add_message(int(chan[i]), int(log[i]), blobs[i], int(log[i]), int(seq[i]))
        w.add_metadata(metadata_name, {k: str(v) for k, v in metadata.items()})
        w.finish()


def write_bag(path: Path, streams, metadata: dict[str, str], storage: str = "mcap",
              metadata_name: str = EXPERIMENT_METADATA) -> None:
    """Write streams as a rosbag2 bag directory ``path`` (``metadata.yaml`` + one storage file),
    as ``ros2 bag record`` does, with the rosbags library. ``storage``: ``mcap`` or ``sqlite3``.

    The experiment metadata goes into the bag's ``custom_data`` as ``<metadata_name>.<key>``
    (rosbag2 has no metadata records); ``pipeline.bags`` reads it back from there.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    store = get_typestore(Stores.ROS2_HUMBLE)
    blobs, logs, conns, seqs = [], [], [], []
    with Writer(path, version=9, storage_plugin=plugin) as w:
        for k, v in metadata.items():
            w.set_custom_data(f"{metadata_name}.{k}", str(v))
        by_type: dict[str, object] = {}
        for s in streams:
            conn = w.add_connection(s.topic, s.datatype, msgdef=SCHEMAS[s.datatype],
                                    rihs01=store.hash_rihs01(s.datatype))
            pre = getattr(s, "payloads", None)
            if pre is not None:
                blobs.extend(pre)
            else:
                blobs.extend(FixedLayout.build(s.datatype, s.frame_id, s.child_frame_id).encode(s.stamp_ns, s.values))
            logs.append(np.asarray(s.log_ns, dtype=np.int64))
            conns.extend([conn] * s.stamp_ns.size)
            seqs.append(np.arange(s.stamp_ns.size, dtype=np.int64))
            by_type[s.datatype] = conn
        log = np.concatenate(logs) if logs else np.zeros(0, dtype=np.int64)
        seq = np.concatenate(seqs) if seqs else np.zeros(0, dtype=np.int64)
        order = np.lexsort((seq, log))
        for i in order.tolist():
            w.write(conns[i], int(log[i]), blobs[i])
