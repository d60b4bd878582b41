"""`nmrf simulate` and the committed sample datasets."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nmrf.pipeline.recordings.ros2msg import SCHEMAS
from nmrf.pipeline.simulation.sessions import TOPICS, simulate_case

from tests.clirun import nmrf, one_line_error

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = {"unconstrained": 43, "constrained": 41}
TYPES = {t: d for t, d, _, _ in TOPICS.values()}




@pytest.mark.parametrize("kind", list(SAMPLES))
def test_same_seed_same_bytes(tmp_path, kind):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    for path, seed in ((a, 7), (b, 7), (c, 8)):
        r = nmrf("simulate", "--kind", kind, "--cases", "1", "--seed", str(seed), "--out", str(path))
        assert r.returncode == 0, r.stderr
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


@pytest.mark.parametrize("kind", list(SAMPLES))
def test_samples_decode_with_ros2_types(kind):
    path = ROOT / "datasets" / "sample" / f"{kind}.mcap"
    counts: dict[str, int] = {}
    last_stamp: dict[str, int] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()} == TYPES
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["nmrf.experiment"]["kind"] == kind
        assert float(meta["nmrf.experiment"]["m_r"]) == 5.0
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            stamp = decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
            assert message.log_time >= stamp          # recorded after it was stamped
            last_stamp[channel.topic] = stamp
            if channel.topic == "/ft_sensor/wrench" and counts[channel.topic] == 1:
                assert decoded.header.frame_id == "ft_sensor"
    truth = json.loads((ROOT / "datasets" / "sample" / f"{kind}.truth.json").read_text())
    assert len(truth["cases"]) == SAMPLES[kind]
    duration = (last_stamp["/ft_sensor/wrench"] - 1_765_000_000 * 10**9) * 1e-9
    # the rates the truth states (the samples are written at 500 Hz wrench and 100 Hz desired pose,
    # datasets/README.md), Vicon at about 200 Hz less dropped frames
    rates = truth["timing"]["rates_Hz"]
    assert rates["vicon"] == 200
    assert counts["/ft_sensor/wrench"] == pytest.approx(rates["wrench"] * duration, rel=0.01)
    assert counts["/impedance_controller/desired_pose"] == pytest.approx(rates["desired"] * duration, rel=0.01)
    for topic in ("/vicon/hand/hand", "/vicon/impactor/impactor"):
        assert 0.95 * 200 * duration < counts[topic] <= 200 * duration + 1


@pytest.mark.parametrize("kind", list(SAMPLES))
def test_independent_reader_rosbags(kind):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    # the schemas themselves parse as ROS 2 message definitions
    for name, text in SCHEMAS.items():
        main = text.split("=" * 80)[0]
        assert get_types_from_msg(main, name)
    path = ROOT / "datasets" / "sample" / f"{kind}.mcap"
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items()} == TYPES
        n = 0
        for conn, _, raw in reader.messages(connections=[conns["/vicon/impactor/impactor"]]):
            msg = reader.deserialize(raw, conn.msgtype)
            q = msg.transform.rotation
            assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) < 1e-3
            assert msg.child_frame_id == "impactor"
            n += 1
        assert n > 1000


@pytest.mark.parametrize("kind", list(SAMPLES))
def test_sample_truth_is_consistent_with_the_log(kind):
    """Around each truth onset the logged force rises from the contact-free level."""
    truth = json.loads((ROOT / "datasets" / "sample" / f"{kind}.truth.json").read_text())
    stamps, forces = [], []
    with open(ROOT / "datasets" / "sample" / f"{kind}.mcap", "rb") as fh:
        for _, ch, msg in make_reader(fh).iter_messages(topics=["/ft_sensor/wrench"]):
            sec, ns = struct.unpack_from("<iI", msg.data, 4)
            stamps.append(sec * 10**9 + ns)
            forces.append(struct.unpack_from("<3d", msg.data, len(msg.data) - 48))
    stamps, forces = np.array(stamps), np.array(forces)
    order = np.argsort(stamps)
    stamps, forces = stamps[order], forces[order]
    peaks = []
    for case in truth["cases"]:
        on = case["onset_ns"]
        before = forces[(stamps > on - 200_000_000) & (stamps < on - 20_000_000)]
        after = forces[(stamps >= on) & (stamps < on + 60_000_000)]
        rise = np.linalg.norm(after - before.mean(axis=0), axis=1).max()
        assert rise > 0.5 * case["peak_force_horizon_N"]
        assert np.linalg.norm(before - before.mean(axis=0), axis=1).max() < 1.5   # contact-free
        peaks.append(case["peak_force_N"])
    assert min(peaks) < 30 and max(peaks) > 140             # spans the paper's range


def test_physics_of_one_constrained_case_settles():
    case = simulate_case(np.random.default_rng(3), "constrained", np.array([0.5, 0.0, 0.3]))
    f = np.linalg.norm(case.fext, axis=1)
    # the hold ends 0.5 s before the window does (0.35 s lift-off, then 0.15 s in the air)
    hold = slice(f.size - 8000, f.size - 5000)           # the last 0.3 s of the hold
    tail = f[hold]
    assert tail.min() > 1.0                              # still clamped
    assert tail.max() - tail.min() < 0.05 * tail.mean() + 0.2   # settled (quasi-static)
    # quasi-static force ≈ k_r * (how far x_d lies beyond the robot), the robot spring dominates
    n = -np.asarray(case.truth["normal"])
    k = f.size - 5001
    overshoot = float((case.xd[k] - case.xr[k]) @ -n)
    assert tail.mean() == pytest.approx(150.0 * overshoot, rel=0.15)
    assert f[-100:].max() == 0.0                         # and it lifts off the hand at the end


def test_unconstrained_case_can_bounce():
    bounces = 0
    rng = np.random.default_rng(11)
    for _ in range(8):
        case = simulate_case(rng, "unconstrained", np.array([0.5, 0.0, 0.3]))
        bounces += len(case.truth["contact_intervals"]) > 1
        assert np.all(np.linalg.norm(case.fext, axis=1) >= 0)
    assert bounces >= 1


@pytest.mark.parametrize("args,needle", [
    (["--kind", "sideways", "--cases", "2"], "--kind"),
    (["--kind", "constrained", "--cases", "0"], "--cases"),
    (["--kind", "constrained", "--cases", "-3"], "--cases"),
])
def test_bad_arguments(tmp_path, args, needle):
    out = tmp_path / "x.mcap"
    r = nmrf("simulate", *args, "--out", str(out), "--truth", str(tmp_path / "t.json"))
    one_line_error(r, needle)
    assert not out.exists() and not (tmp_path / "t.json").exists()


@pytest.mark.parametrize("args,needle", [
    (["--kind", "unconstrained", "--closing-speed", "0:2"], "--closing-speed"),
    (["--kind", "unconstrained", "--closing-speed", "2:1"], "--closing-speed"),
    (["--kind", "unconstrained", "--closing-speed", "fast"], "--closing-speed"),
    (["--kind", "unconstrained", "--closing-speed", "1:9"], "--closing-speed"),
    (["--kind", "constrained", "--closing-speed", "0.5:1"], "--closing-speed"),
    (["--kind", "unconstrained", "--ft-range", "10"], "--ft-range"),
    (["--kind", "unconstrained", "--ft-range", "nan"], "--ft-range"),
    (["--kind", "constrained", "--ft-range", "1e6"], "--ft-range"),
    (["--kind", "trajectory", "--ft-range", "580"], "--ft-range"),
])
def test_bad_closing_speed_or_sensor_range(tmp_path, args, needle):
    out = tmp_path / "x.mcap"
    r = nmrf("simulate", *args, "--cases", "2", "--out", str(out), "--truth", str(tmp_path / "t.json"))
    one_line_error(r, needle)
    assert not out.exists() and not (tmp_path / "t.json").exists()


def test_closing_speed_range_and_a_larger_sensor():
    """--closing-speed: the closing speed at the onset (robot minus hand velocity along the normal,
    from the truth's states) comes from the range asked for, not the samples' 0.12..0.95 m/s; the hand
    makes it up. --ft-range: fast strikes on stiff tissue exceed the default 290 N per axis, and the
    larger sensor logs them unclipped (ingest would reject a saturated case)."""
    from nmrf.pipeline.simulation.sessions import FT_RANGE, simulate_session
    ses = simulate_session("unconstrained", 8, 5, closing_speed=(1.6, 2.2), ft_range_N=600.0)
    closing = [c["v_r0"] - c["v_h0"] for c in ses.truth["cases"]]
    # the controller and the tangential hand motion move the onset a little from the plan
    assert all(1.4 < v < 2.3 for v in closing), closing
    assert ses.truth["closing_speed_mps"] == [1.6, 2.2] and ses.truth["sensor"]["range_force_N"] == 600.0
    f = ses.recordings[0].streams[0].values[:, :3]
    assert np.abs(f).max() > FT_RANGE and np.abs(f).max() <= 600.0
    default = simulate_session("unconstrained", 8, 5)
    slow = [c["v_r0"] - c["v_h0"] for c in default.truth["cases"]]
    assert max(slow) < 1.0 and "closing_speed_mps" not in default.truth


def test_unwritable_output(tmp_path):
    r = nmrf("simulate", "--kind", "constrained", "--cases", "1", "--out", str(tmp_path / "nope" / "x.mcap"))
    assert r.returncode == 2 and "--out" in r.stderr


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_per_trial_bags_read_by_rosbags(tmp_path, storage):
    """Each trial is a rosbag2 bag an independent reader opens; messages inside a trial window only."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = tmp_path / "trials"
    r = nmrf("simulate", "--kind", "unconstrained", "--cases", "2", "--seed", "4", "--recording", "per-trial",
             "--retare", "--storage", storage, "--clock", "boot", "--resting-hands", "1", "--out", out,
             "--truth", tmp_path / "t.json")
    assert r.returncode == 0, r.stderr
    truth = json.loads((tmp_path / "t.json").read_text())
    assert [c["recording"] for c in truth["cases"]] == ["trial_000", "trial_001"]
    assert all(c.get("resting_hand") for c in truth["cases"]) and len(truth["sensor"]["tares"]) == 2
    for case, (a, b) in zip(truth["cases"], truth["recording"]["windows_ns"]):
        bag = out / case["recording"]
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            conns = {c.topic: c for c in reader.connections}
            assert {t: c.msgtype for t, c in conns.items()} == TYPES
            stamps = []
            for conn, _, raw in reader.messages(connections=[conns["/ft_sensor/wrench"]]):
                m = reader.deserialize(raw, conn.msgtype)
                stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
        assert a <= min(stamps) and max(stamps) < b and a < case["onset_ns"] < b
        assert case["onset_ns"] < 2 * 10**13                      # the sensor's boot clock, not the PC's


def test_retare_and_pauses_in_a_session():
    from nmrf.pipeline.simulation.sessions import simulate_session
    ses = simulate_session("constrained", 3, 5, recording="paused", retare=True)
    w = ses.recordings[0].streams[0]
    gaps = np.diff(w.stamp_ns)
    assert np.sum(gaps > 5_000_000) == 2 and gaps.max() > 1e9        # two pauses of over a second
    tares = ses.truth["sensor"]["tares"]
    for tare, c in zip(tares, ses.truth["cases"]):
        assert 0.5e9 < c["onset_ns"] - tare["t_ns"] < 1.2e9           # tared while still, before the approach
    default = simulate_session("constrained", 1, 5)
    assert "recording" not in default.truth and "tares" not in default.truth["sensor"]


@pytest.mark.parametrize("args,needle", [(["--recording", "sometimes"], "--recording"),
                                         (["--storage", "floppy"], "--storage"),
                                         (["--clock", "sundial"], "--clock"),
                                         (["--resting-hands", "2"], "--resting-hands")])
def test_bad_style_options(tmp_path, args, needle):
    r = nmrf("simulate", "--kind", "constrained", "--cases", "1", *args, "--out", str(tmp_path / "x"))
    one_line_error(r, needle)
    assert not (tmp_path / "x").exists()


# ---------------------------------------------------------------- orientations (scipy Rotation)
def _hamilton(a, b):
    """a ⊗ b for rows (x, y, z, w), written out."""
    x1, y1, z1, w1 = a.T
    x2, y2, z2, w2 = b.T
    return np.column_stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def _matrix(q):
    """The rotation matrix of a unit quaternion (x, y, z, w), written out."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _random_quats(rng, n):
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_orientation_helpers_agree_with_the_formulas_and_keep_one_sign():
    """The simulator logs orientations as ROS does, (x, y, z, w) with the scalar last; scipy's
    Rotation orders them the same way. Checked against the formulas written out, to ~1e-12."""
    from nmrf.pipeline.simulation.sessions import _jitter_quat, quat_from_matrix, rotation_angle, slerp
    rng = np.random.default_rng(3)
    qs = _random_quats(rng, 200)
    for q in qs:
        got = quat_from_matrix(_matrix(q))
        assert got[3] >= 0.0                                    # the w >= 0 one of q and -q, always
        np.testing.assert_allclose(got, q if q[3] >= 0 else -q, atol=1e-12)
    assert np.array_equal(quat_from_matrix(np.eye(3)), [0.0, 0.0, 0.0, 1.0])
    # w = 0 (a half turn): scipy's rule, the first non-zero component positive, not a rounding accident
    assert np.allclose(quat_from_matrix(np.diag([-1.0, -1.0, 1.0])), [0.0, 0.0, 1.0, 0.0], atol=1e-15)
    assert np.allclose(quat_from_matrix(np.diag([-1.0, 1.0, -1.0])), [0.0, 1.0, 0.0, 0.0], atol=1e-15)

    a, b = qs[:100], qs[100:]
    for q0, q1 in zip(a, b):
        d = abs(float(q0 @ q1))
        assert rotation_angle(q0, q1) == pytest.approx(2 * np.arccos(min(d, 1.0)), abs=1e-12)
        assert rotation_angle(q0, -q1) == pytest.approx(rotation_angle(q0, q1), abs=1e-12)
        # slerp: unit quaternions on the shorter arc, starting at q0 as given, ending at +-q1
        s = np.linspace(0.0, 1.0, 11)
        path = slerp(q0, q1, s)
        q1n = q1 if q0 @ q1 >= 0 else -q1
        th = np.arccos(min(d, 1.0))
        ref = (np.sin((1 - s) * th)[:, None] * q0 + np.sin(s * th)[:, None] * q1n) / np.sin(th)
        np.testing.assert_allclose(path, ref, atol=1e-12)
        assert np.all(np.einsum("ij,ij->i", path[1:], path[:-1]) > 0)        # no sign flip along the way

    # the Vicon jitter: q ⊗ dq with dq = (n/2, 1) normalised, drawing exactly 3 normals per row
    sig = np.radians(0.1)
    got = _jitter_quat(qs, np.random.default_rng(9), sig)
    dq = np.column_stack([np.random.default_rng(9).normal(0, sig / 2, (qs.shape[0], 3)), np.ones(qs.shape[0])])
    ref = _hamilton(qs, dq)
    np.testing.assert_allclose(got, ref / np.linalg.norm(ref, axis=1, keepdims=True), atol=1e-12)


def test_tool_weight_in_the_sensor_frame_between_collisions():
    """Between collisions the sensor reads the tool's weight R^T m g and its torque about the
    sensor origin; the vectorised form against the per-sample matrix products."""
    from nmrf.pipeline.simulation.sessions import TOOL_MASS, G, _RestSegment
    rng = np.random.default_rng(4)
    q0, q1 = _random_quats(rng, 2)
    seg = _RestSegment(0, 2000, np.zeros(3), np.ones(3), q0, q1, np.zeros(3), np.zeros(3))
    t = np.linspace(0.0, 2.0, 41)
    w = seg.wrench(t)
    quats = seg.robot(t)[:, 3:]
    for row, q in zip(w, quats):
        R = _matrix(q)
        np.testing.assert_allclose(row[:3], TOOL_MASS * G @ R, atol=1e-12)
        np.testing.assert_allclose(row[3:], np.cross(0.04 * R[:, 2], TOOL_MASS * G) @ R, atol=1e-12)


def test_brisk_pace_and_lower_rates_keep_the_collisions_and_the_calm_ingest_needs():
    """The samples' timing (datasets/README.md): less contact-free time and lower rates of the wrench
    and the desired pose change when things happen, not the collisions; between two collisions the
    force stays calm for ingest's grouping time plus its baseline window before the next onset."""
    from nmrf.pipeline.simulation.sessions import BRISK, ROBOT, simulate_session
    from nmrf.pipeline.stages.events import BASELINE_S, grouping_time
    lab = simulate_session("unconstrained", 4, 7)
    brisk = simulate_session("unconstrained", 4, 7, pace=BRISK, wrench_period_ms=2, desired_period_ms=10)
    same = ("peak_force_N", "peak_force_horizon_N", "v_r0", "v_h0", "normal", "contact_intervals", "tissue", "hand")
    for a, b in zip(lab.truth["cases"], brisk.truth["cases"], strict=True):
        assert {k: a[k] for k in same} == {k: b[k] for k in same}
    span = {n: s.stamp_ns[-1] - s.stamp_ns[0] for n, s in (("lab", lab.streams[0]), ("brisk", brisk.streams[0]))}
    assert span["brisk"] < 0.8 * span["lab"]
    periods = {s.topic: set(np.diff(s.stamp_ns).tolist()) for s in brisk.streams}
    assert periods["/ft_sensor/wrench"] == {2_000_000} and periods["/impedance_controller/desired_pose"] == {10_000_000}
    assert brisk.truth["timing"]["rates_Hz"] == {"wrench": 500.0, "vicon": 200.0, "desired": 100.0}
    assert "timing" not in lab.truth
    calm = grouping_time(ROBOT) + BASELINE_S[0]
    for i in range(1, len(brisk.cases)):
        last_contact = brisk.case_start_ns[i - 1] + brisk.truth["cases"][i - 1]["contact_intervals"][-1][1] * 100_000
        assert brisk.truth["cases"][i]["onset_ns"] - last_contact > calm * 1e9


def test_clock_names_are_the_conventions_ones():
    from nmrf.pipeline.simulation.sessions import CLOCKS

    from nmrf.conventions import STAMP_CLOCKS
    assert tuple(CLOCKS) == STAMP_CLOCKS          # --clock offers exactly what the simulator knows
    from nmrf.pipeline.simulation.sessions import PACES

    from nmrf.conventions import SESSION_PACES
    assert tuple(PACES) == SESSION_PACES          # and --pace


def _records(path):
    """Every message (topic, log time, publish time, sequence, payload) and metadata record of an MCAP
    file: what a reader gets, independent of how the chunks were compressed."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        msgs = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                for _, ch, m in reader.iter_messages(log_time_order=False)]
        meta = [(md.name, sorted(md.metadata.items())) for md in reader.iter_metadata()]
    return msgs, meta


@pytest.mark.slow
def test_committed_paused_sample_is_what_its_command_makes(tmp_path):
    """datasets/README.md gives the command of each sample: the paused one (the smallest that
    exercises every recording option) comes out the same, message for message, truth byte for byte."""
    out, truth = tmp_path / "p.mcap", tmp_path / "p.truth.json"
    r = nmrf("simulate", "--kind", "unconstrained", "--cases", "24", "--seed", "4", "--recording", "paused",
             "--retare", "--resting-hands", "0.25", "--clock", "boot", "--pace", "brisk", "--wrench-rate", "500",
             "--desired-rate", "100", "--zstd-level", "19", "--out", out, "--truth", truth, "--quiet")
    assert r.returncode == 0, r.stderr
    sample = ROOT / "datasets" / "sample"
    assert truth.read_bytes() == (sample / "paused_retared.truth.json").read_bytes()
    assert _records(out) == _records(sample / "paused_retared.mcap")


def test_zstd_level_packs_the_same_messages_in_fewer_bytes(tmp_path):
    """--zstd-level (the samples use 19) changes how the chunks are compressed, not what they hold;
    it is refused where nmrf does not write the MCAP log itself."""
    args = ("simulate", "--kind", "constrained", "--cases", "1", "--seed", "5", "--pace", "brisk")

    def messages(path):
        with open(path, "rb") as fh:
            return [(c.topic, m.log_time, m.sequence, bytes(m.data))
                    for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]

    for level in (None, "19"):
        r = nmrf(*args, *(("--zstd-level", level) if level else ()), "--out", tmp_path / f"{level}.mcap")
        assert r.returncode == 0, r.stderr
    plain, packed = tmp_path / "None.mcap", tmp_path / "19.mcap"
    assert messages(packed) == messages(plain)
    assert packed.stat().st_size < 0.95 * plain.stat().st_size
    one_line_error(nmrf(*args, "--zstd-level", "19", "--recording", "per-trial", "--out", tmp_path / "bags"),
                   "--zstd-level")
    one_line_error(nmrf("simulate", "--kind", "closed-loop", "--episodes", "1", "--zstd-level", "19",
                        "--out", tmp_path / "cl"), "--zstd-level")
    one_line_error(nmrf(*args, "--zstd-level", "23", "--out", tmp_path / "x.mcap"), "--zstd-level")
    assert not (tmp_path / "bags").exists() and not (tmp_path / "cl").exists() and not (tmp_path / "x.mcap").exists()
