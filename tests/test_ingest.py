"""`nmrf ingest`: accuracy against the simulator's ground truth, messy logs, bad input."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from nmrf.pipeline.recordings.bags import open_recording
from nmrf.pipeline.recordings.mcaplog import write_bag, write_streams
from nmrf.pipeline.recordings.mcapscan import scan
from nmrf.pipeline.recordings.topics import POSE, WRENCH, decode, find_channel
from nmrf.pipeline.simulation.sessions import simulate_session
from nmrf.pipeline.stages.cases import COLUMNS
from nmrf.pipeline.stages.events import detect_events
from nmrf.pipeline.stages.ingest import IngestSettings, ingest_scan

from tests.clirun import nmrf as run
from tests.clirun import one_line_error

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets" / "sample"
CORPUS = ROOT.parent / "shared" / "mcap-corpus"




def run_inprocess(capsys, *args) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``nmrf ARGS`` from the suite's one in-process runner."""
    r = run(*args)
    return r.returncode, r.stdout, r.stderr


@pytest.fixture(scope="module")
def sample_cases(tmp_path_factory):
    out = tmp_path_factory.mktemp("ingest") / "cases.parquet"
    r = run("ingest", SAMPLE / "unconstrained.mcap", SAMPLE / "constrained.mcap", "--out", out)
    assert r.returncode == 0, r.stderr
    return pd.read_parquet(out), r.stdout, pd.read_csv(out.with_name(out.name + ".rejected.csv"))


@pytest.mark.parametrize("kind", ["unconstrained", "constrained"])
def test_accuracy_against_truth(sample_cases, kind):
    df, stdout, rejected = sample_cases                    # every event is a case or a rejected row
    truth = json.loads((SAMPLE / f"{kind}.truth.json").read_text())["cases"]
    cases = df[df.kind == kind].groupby("case_id").first()
    rejected = rejected[rejected.case_id.str.startswith(f"{kind}-")]
    assert len(cases) + len(rejected) == len(truth)       # one collision, one event: bounces belong to it
    detected = np.concatenate([cases.onset_ns.to_numpy(), rejected.onset_ns.to_numpy()])
    ok = 0
    for tc in truth:
        err = np.abs(detected - tc["onset_ns"])
        assert err.min() <= 2_000_000, f"collision {tc['case_index']} not found within 2 ms"
        match = cases[np.abs(cases.onset_ns - tc["onset_ns"]) <= 2_000_000]
        if len(match):
            row = match.iloc[0]
            assert row.name == f"{kind}-{tc['case_index']:03d}"    # case ids count collisions
            good = abs(row.v_r0 - tc["v_r0"]) <= 0.03
            if kind == "unconstrained":
                good &= abs(row.v_h0 - tc["v_h0"]) <= 0.03
            else:
                assert np.isnan(row.v_h0)
            ok += bool(good)
    assert ok >= 0.95 * len(truth) - len(rejected)         # the accepted ones are accurate
    assert len(cases) >= 0.9 * len(truth)


def test_output_columns_and_grid(sample_cases):
    df, stdout, _ = sample_cases
    assert list(df.columns) == COLUMNS
    assert df.onset_ns.dtype == np.int64 and df.t.dtype == np.float64
    for col in ("case_id", "kind", "source"):
        assert pd.api.types.is_string_dtype(df[col])
    for case_id, g in df.groupby("case_id"):
        horizon = 0.06 if g.kind.iloc[0] == "unconstrained" else 0.5
        assert len(g) == int(round(horizon * 1000)) + 1
        np.testing.assert_allclose(np.diff(g.t.values), 1e-3, atol=1e-12)
        assert g.t.iloc[0] == 0.0 and g.f.max() > 3.0
    assert "rejected" in stdout and "cases" in stdout


def test_fast_decoder_matches_generic_decoder():
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    sc = scan(SAMPLE / "constrained.mcap")
    for topic, types in (("/ft_sensor/wrench", WRENCH), ("/vicon/impactor/impactor", POSE),
                         ("/impedance_controller/desired_pose", POSE)):
        st, val, bad = decode(sc, find_channel(sc, topic, types, "x"))
        assert bad == 0
        ref = []
        with open(SAMPLE / "constrained.mcap", "rb") as fh:
            for _, ch, msg, dec in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                    topics=[topic], log_time_order=False):
                s = dec.header.stamp.sec * 10**9 + dec.header.stamp.nanosec
                if topic.endswith("wrench"):
                    v = [dec.wrench.force.x, dec.wrench.force.y, dec.wrench.force.z,
                         dec.wrench.torque.x, dec.wrench.torque.y, dec.wrench.torque.z]
                elif hasattr(dec, "transform"):
                    t, q = dec.transform.translation, dec.transform.rotation
                    v = [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
                else:
                    p, q = dec.pose.position, dec.pose.orientation
                    v = [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
                ref.append([s, *v])
                if len(ref) >= 3000:
                    break
        ref = np.array(ref, dtype=object)
        np.testing.assert_array_equal(st[:len(ref)], ref[:, 0].astype(np.int64))
        np.testing.assert_array_equal(val[:len(ref)], ref[:, 1:].astype(float))


# ---------------------------------------------------------------- messy logs
@pytest.fixture(scope="module")
def small_session():
    return simulate_session("unconstrained", 4, seed=21)


@pytest.fixture(scope="module")
def clean_result(small_session, tmp_path_factory):
    """Ingest of the untouched small session, the reference of the messy-log tests."""
    return _ingest(_write(tmp_path_factory.mktemp("clean"), small_session, name="clean.mcap"))


def _write(tmp_path, session, streams=None, name="log.mcap", metadata=None):
    path = tmp_path / name
    write_streams(path, streams if streams is not None else session.streams,
                  session.metadata if metadata is None else metadata)
    return path


def _ingest(path, **kw):
    return ingest_scan(scan(path), IngestSettings(**kw))


def test_unsorted_duplicate_and_nan_messages_do_not_crash(tmp_path, small_session, clean_result):
    clean = clean_result
    streams = copy.deepcopy(small_session.streams)
    rng = np.random.default_rng(0)
    for s in streams:
        k = s.stamp_ns.size
        dup = rng.choice(k, k // 50, replace=False)               # duplicate stamps
        s.stamp_ns = np.concatenate([s.stamp_ns, s.stamp_ns[dup]])
        s.values = np.concatenate([s.values, s.values[dup] + 0.01])
        s.log_ns = np.concatenate([s.log_ns, s.log_ns[dup] + 1000])
        bad = rng.choice(s.stamp_ns.size, 20, replace=False)      # NaN fields
        s.values[bad, 0] = np.nan
        perm = rng.permutation(s.stamp_ns.size)                   # unsorted in the file
        s.stamp_ns, s.values = s.stamp_ns[perm], s.values[perm]
        s.log_ns = np.sort(s.log_ns)
    messy = _ingest(_write(tmp_path, small_session, streams, name="messy.mcap"))
    assert len(messy.cases) == len(clean.cases)
    for a, b in zip(clean.cases, messy.cases):
        assert abs(a.onset_ns.iloc[0] - b.onset_ns.iloc[0]) < 1_000_000
        assert abs(a.v_r0.iloc[0] - b.v_r0.iloc[0]) < 0.02
    assert any("non-finite" in n for n in messy.notes)


def test_clipping_and_log_end_are_rejected_with_reasons(tmp_path, small_session):
    streams = copy.deepcopy(small_session.streams)
    w = streams[0]
    w.values[:, :3] = np.clip(w.values[:, :3], -25.0, 25.0)          # a sensor with a 25 N range
    onsets = [c["onset_ns"] for c in small_session.truth["cases"]]
    cut = onsets[-1] + 10_000_000                                   # the log stops 10 ms into the last one
    for s in streams:
        keep = s.stamp_ns < cut
        s.stamp_ns, s.values, s.log_ns = s.stamp_ns[keep], s.values[keep], s.log_ns[keep]
    res = _ingest(_write(tmp_path, small_session, streams))
    reasons = {r[1] for r in res.rejected}
    assert any("saturates" in r for r in reasons)
    assert any("log ends" in r for r in reasons)
    for tc in small_session.truth["cases"][:-1]:
        if tc["peak_force_horizon_N"] > 25.0 * 3 ** 0.5:          # must have hit the range on some axis
            assert any(abs(x[2] - tc["onset_ns"]) < 2_000_000 and "saturates" in x[1] for x in res.rejected)
    for c in res.cases:
        assert c.f.max() < 25.0 * 3 ** 0.5


def test_vicon_dropout_at_onset_is_rejected(tmp_path, small_session):
    streams = copy.deepcopy(small_session.streams)
    on = small_session.truth["cases"][1]["onset_ns"]
    r = next(s for s in streams if s.topic == "/vicon/impactor/impactor")
    keep = ~((r.stamp_ns > on - 40_000_000) & (r.stamp_ns < on + 20_000_000))
    r.stamp_ns, r.values, r.log_ns = r.stamp_ns[keep], r.values[keep], r.log_ns[keep]
    res = _ingest(_write(tmp_path, small_session, streams))
    hit = [x for x in res.rejected if abs(x[2] - on) < 5_000_000]
    assert hit and "Vicon" in hit[0][1]
    assert len(res.cases) >= 2


def test_pose_stamped_topics_and_flags(tmp_path, small_session, capsys):
    streams = copy.deepcopy(small_session.streams)
    for s in streams:
        if s.topic == "/vicon/hand/hand":
            s.topic, s.datatype, s.child_frame_id = "/mocap/hand", "geometry_msgs/msg/PoseStamped", None
    path = _write(tmp_path, small_session, streams, metadata={})   # no metadata at all
    out = tmp_path / "c.parquet"
    code, _, err = run_inprocess(capsys, "ingest", path, "--out", out)
    assert code == 2 and "kind" in err and not out.exists()
    toml = tmp_path / "topics.toml"
    toml.write_text('hand = "/mocap/hand"\nkind = "unconstrained"\nimpedance = "5,50,150"\n')
    code, _, err = run_inprocess(capsys, "ingest", path, "--out", out, "--topics", toml)
    assert code == 0, err
    df = pd.read_parquet(out)
    assert df.case_id.nunique() >= 3 and (df.m_r == 5.0).all()
    code, _, err = run_inprocess(capsys, "ingest", path, "--out", out, "--topics", toml, "--impedance", "6,60,160",
                                 "--horizon", "0.04", "--rate", "500")
    assert code == 0, err
    df = pd.read_parquet(out)
    assert (df.m_r == 6.0).all() and df.groupby("case_id").size().iloc[0] == 21


# ---------------------------------------------------------------- bad input
def _one_line_error(code, err, *needles):
    one_line_error((code, err), *needles)


def test_not_an_mcap_file(tmp_path, capsys):
    p = tmp_path / "notes.mcap"
    p.write_text("hello")
    out = tmp_path / "c.parquet"
    _one_line_error(*run_inprocess(capsys, "ingest", p, "--out", out)[::2], str(p), "not an MCAP")
    assert not out.exists()


@pytest.mark.parametrize("fraction", [0.02, 0.5, 0.999])
def test_truncated_copies(tmp_path, capsys, fraction):
    data = (SAMPLE / "constrained.mcap").read_bytes()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:int(len(data) * fraction)])
    out = tmp_path / "c.parquet"
    _one_line_error(*run_inprocess(capsys, "ingest", p, "--out", out)[::2], str(p), "truncated")
    assert not out.exists() and not list(tmp_path.glob("*.part"))


def test_corrupt_chunk(tmp_path, capsys):
    from mcap.reader import make_reader
    with open(SAMPLE / "constrained.mcap", "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[1]
    data = bytearray((SAMPLE / "constrained.mcap").read_bytes())
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2        # inside the chunk's compressed records
    data[mid:mid + 64] = b"\xff" * 64
    p = tmp_path / "bad.mcap"
    p.write_bytes(bytes(data))
    code, _, err = run_inprocess(capsys, "ingest", p, "--out", tmp_path / "c.parquet")
    _one_line_error(code, err, str(p))


def test_missing_topic_and_wrong_type(tmp_path, capsys):
    out = tmp_path / "c.parquet"
    code, _, err = run_inprocess(capsys, "ingest", SAMPLE / "constrained.mcap", "--out", out,
                                 "--wrench-topic", "/nope")
    _one_line_error(code, err, "/nope", "not found")
    code, _, err = run_inprocess(capsys, "ingest", SAMPLE / "constrained.mcap", "--out", out,
                                 "--wrench-topic", "/vicon/hand/hand")
    _one_line_error(code, err, "/vicon/hand/hand", "WrenchStamped")
    assert not out.exists()


def test_no_collision(tmp_path, capsys, small_session):
    streams = copy.deepcopy(small_session.streams)
    w = streams[0]
    w.values[:, :3] = np.random.default_rng(1).normal(0, 0.1, (w.values.shape[0], 3))
    p = _write(tmp_path, small_session, streams)
    code, _, err = run_inprocess(capsys, "ingest", p, "--out", tmp_path / "c.parquet")
    _one_line_error(code, err, str(p), "no collision")


@pytest.mark.parametrize("args,needle", [(["--impedance", "5,50"], "--impedance"),
                                         (["--impedance", "5,-1,150"], "d_r"),
                                         (["--kind", "sideways"], "--kind"),
                                         (["--rate", "0"], "--rate"),
                                         (["--horizon", "-1"], "--horizon")])
def test_bad_options(tmp_path, capsys, args, needle):
    out = tmp_path / "c.parquet"
    code, _, err = run_inprocess(capsys, "ingest", SAMPLE / "constrained.mcap", "--out", out, *args)
    _one_line_error(code, err, needle)
    assert not out.exists()


@pytest.mark.slow     # > 3 s on a quiet 2-core machine: CI runs it with -m slow
@pytest.mark.skipif(not CORPUS.is_dir(), reason="../shared/mcap-corpus not present")
def test_every_corpus_file_ends_cleanly(tmp_path, capsys):
    files = sorted(CORPUS.rglob("*.mcap"))
    assert len(files) > 100
    outcomes = {0: 0, 2: 0}
    for f in files:
        out = tmp_path / "c.parquet"
        code, _, err = run_inprocess(capsys, "ingest", f, "--out", out, "--kind", "unconstrained")
        assert code in (0, 2), (f, err)
        assert "Traceback" not in err
        if code == 2:
            one_line_error((code, err), f)
            assert not out.exists()
        outcomes[code] += 1
    assert outcomes[2] == len(files)      # none of them holds collision data


# ---------------------------------------------------------------- recordings as labs make them
STYLES = ("continuous", "paused", "per-trial")
STORAGES = ("mcap", "sqlite3")


def _record(tmp: Path, ses, storage: str) -> list[Path]:
    """Write a simulated session as the recorder would: one MCAP file, one bag, or a bag per trial."""
    tmp.mkdir(parents=True, exist_ok=True)
    paths = []
    for rec in ses.recordings:
        if rec.name is None and storage == "mcap":
            paths.append(tmp / "session.mcap")
            write_streams(paths[-1], rec.streams, ses.metadata)
        else:
            paths.append(tmp / (rec.name or "session"))
            write_bag(paths[-1], rec.streams, ses.metadata, storage)
    return paths


def _score(truth: dict, results) -> dict:
    """Found, onset and velocity accuracy of ingest against the simulator's truth."""
    accepted = [(c.onset_ns.iloc[0], c.v_r0.iloc[0], c.v_h0.iloc[0]) for r in results for c in r.cases]
    onsets = np.array([a[0] for a in accepted] + [x[2] for r in results for x in r.rejected], dtype=float)
    out = {"n": 0, "found": 0, "accepted": 0, "onset_3ms": 0, "v_ok": 0,
           "events": sum(r.detected for r in results)}
    for tc in truth["cases"]:
        out["n"] += 1
        if onsets.size and np.min(np.abs(onsets - tc["onset_ns"])) <= 20e6:
            out["found"] += 1
        match = [a for a in accepted if abs(a[0] - tc["onset_ns"]) <= 20e6]
        if match:
            on, vr, vh = match[0]
            out["accepted"] += 1
            out["onset_3ms"] += abs(on - tc["onset_ns"]) <= 3e6
            out["v_ok"] += abs(vr - tc["v_r0"]) <= 0.03 and (tc["v_h0"] is None or abs(vh - tc["v_h0"]) <= 0.03)
    return out


@pytest.fixture(scope="module")
def style_sessions():
    """One short session per kind and recording style, re-tared, with resting hands and another
    clock; simulated once and written in both storages by the tests."""
    out = {}
    for kind, seed in (("unconstrained", 31), ("constrained", 32)):
        for i, style in enumerate(STYLES):
            out[kind, style] = simulate_session(kind, 3, seed + 10 * i, recording=style, retare=True,
                                                resting_fraction=0.5, clock=("boot", "skewed", "synced")[i],
                                                early_end_fraction=0.5 if style != "continuous" else 0.0)
    return out


@pytest.mark.parametrize("storage", STORAGES)
@pytest.mark.parametrize("style", STYLES)
@pytest.mark.parametrize("kind", ["unconstrained", "constrained"])
def test_recording_styles_against_truth(tmp_path, style_sessions, kind, style, storage):
    ses = style_sessions[kind, style]
    paths = _record(tmp_path, ses, storage)
    results = [ingest_scan(open_recording(p), IngestSettings()) for p in paths]
    s = _score(ses.truth, results)
    assert s["events"] == s["n"]                                 # one collision, one event
    assert s["found"] >= 0.95 * s["n"]
    assert s["onset_3ms"] >= 0.9 * s["accepted"] and s["v_ok"] >= 0.95 * s["accepted"]
    assert s["accepted"] >= s["n"] - sum(c["vicon_gap_near_onset"] for c in ses.truth["cases"])
    assert {r.source for r in results} == {p.name for p in paths}
    if style != "continuous":
        assert any("segments" in n for r in results for n in r.notes) or style == "per-trial"


@pytest.mark.slow
@pytest.mark.parametrize("retare", [False, True])
@pytest.mark.parametrize("style", STYLES)
@pytest.mark.parametrize("kind", ["unconstrained", "constrained"])
def test_recording_styles_many_cases(tmp_path, kind, style, retare):
    ses = simulate_session(kind, 12, 50 + STYLES.index(style) + 3 * retare, recording=style, retare=retare,
                           resting_fraction=0.3, clock="boot", early_end_fraction=0.3)
    for storage in STORAGES:
        results = [ingest_scan(open_recording(p), IngestSettings()) for p in _record(tmp_path / storage, ses, storage)]
        s = _score(ses.truth, results)
        assert s["events"] == s["n"] and s["found"] >= 0.95 * s["n"]
        assert s["onset_3ms"] >= 0.9 * s["accepted"] and s["v_ok"] >= 0.95 * s["accepted"]


def test_bias_step_is_not_a_collision():
    """A re-tare (a jump of the bias, flat at once) between two taps: two events, one step."""
    rng = np.random.default_rng(4)
    t = np.arange(3000) * 1_000_000
    F = rng.normal(0, 0.1, (3000, 3)) + [1.0, -2.0, 0.5]
    F[1500:] += [4.0, 1.0, -3.0]                                  # the re-tare
    for i0 in (800, 2400):                                         # two 20 ms taps of 30 N
        k = np.arange(20)
        F[i0:i0 + 20, 2] += 30 * np.sin(np.pi * k / 20)
    steps = []
    ev = detect_events(t, F, 3.0, steps=steps)
    assert [e.i_cross for e in ev] == [pytest.approx(801, abs=2), pytest.approx(2401, abs=2)]
    assert len(steps) == 1 and abs(steps[0].i - 1500) <= 1
    assert abs(ev[1].onset_ns - 2400e6) < 1.5e6
    np.testing.assert_allclose(ev[1].baseline, [5.0, -1.0, -2.5], atol=0.1)


def test_per_trial_bags_through_the_cli(tmp_path):
    trials = tmp_path / "trials"
    r = run("simulate", "--kind", "constrained", "--cases", "2", "--seed", "8", "--recording", "per-trial",
            "--retare", "--storage", "sqlite3", "--out", trials, "--truth", tmp_path / "t.json")
    assert r.returncode == 0, r.stderr
    bags = sorted(trials.iterdir())
    assert [b.name for b in bags] == ["trial_000", "trial_001"]
    assert all((b / "metadata.yaml").is_file() and list(b.glob("*.db3")) for b in bags)
    out = tmp_path / "c.parquet"
    mcap = tmp_path / "session.mcap"
    ses = simulate_session("constrained", 1, 3)
    write_streams(mcap, ses.streams, ses.metadata)
    mixed = [*bags, mcap]                                          # bags and an MCAP file in one call
    r = run("ingest", *mixed, "--out", out, "--onset-threshold", "2.5")
    assert r.returncode == 0, r.stderr
    df = pd.read_parquet(out)
    assert set(df.source) == {"trial_000", "trial_001", "session.mcap"}
    assert set(df[df.source == "trial_001"].case_id) == {"trial_001-000"}
    rej = pd.read_csv(out.with_name(out.name + ".rejected.csv"))
    assert list(rej.columns) == ["source", "case_id", "onset_ns", "reason"]
    assert set(rej.source) <= {"session.mcap"}
    assert "not determined" in r.stdout                                      # a still tool in every trial


def test_tool_weight_fit_says_when_undetermined(sample_cases, tmp_path):
    import re
    fitted = [float(x) for x in re.findall(r"tool weight fitted: ([0-9.]+) kg", sample_cases[1])]
    assert len(fitted) == 2 and all(abs(m - 0.15) < 0.03 for m in fitted)      # the truth is 0.15 kg
    ses = simulate_session("unconstrained", 2, 9, recording="per-trial")
    res = ingest_scan(open_recording(_record(tmp_path, ses, "mcap")[0]), IngestSettings())
    assert res.tool_mass_kg is None and any("not determined" in n for n in res.notes)


def test_implausible_payloads_are_dropped_with_a_note(tmp_path, small_session, clean_result):
    """A flipped exponent bit (force ×2^±512), a non-unit quaternion, a stamp off by 2^33 ns; and
    a desired pose without orientation (controllers may leave it zero; ingest never uses it)."""
    import struct
    clean = clean_result
    streams = copy.deepcopy(small_session.streams)
    next(s for s in streams if "desired" in s.topic).values[:, 3:] = 0.0
    w = next(s for s in streams if s.topic.endswith("wrench"))
    rng = np.random.default_rng(3)
    for i in rng.choice(w.values.shape[0], 5, replace=False):
        bits = struct.unpack("<Q", struct.pack("<d", w.values[i, 2]))[0] ^ (1 << 62)
        w.values[i, 2] = struct.unpack("<d", struct.pack("<Q", bits))[0]
    w.stamp_ns[rng.choice(w.stamp_ns.size, 3, replace=False)] ^= 1 << 33
    r = next(s for s in streams if s.topic.endswith("impactor"))
    r.values[rng.choice(r.values.shape[0], 5, replace=False), 3:] *= 1.7
    res = _ingest(_write(tmp_path, small_session, streams, name="flipped.mcap"))
    assert any("wrench: dropped" in n and "implausible" in n for n in res.notes)
    assert any("robot: dropped 5" in n and "implausible" in n for n in res.notes)
    assert not any("desired: dropped" in n for n in res.notes)
    assert res.detected == clean.detected and len(res.cases) == len(clean.cases)
    for a, b in zip(clean.cases, res.cases):
        assert abs(a.onset_ns.iloc[0] - b.onset_ns.iloc[0]) < 1e6 and a.f.max() < 1e3 and b.f.max() < 1e3


def _bad_inputs(tmp_path, small_session):
    notabag = tmp_path / "notabag"
    notabag.mkdir()
    (notabag / "readme.txt").write_text("x")
    bag = tmp_path / "bag"
    write_bag(bag, small_session.streams, small_session.metadata, "sqlite3")
    missing = tmp_path / "missing"
    write_bag(missing, small_session.streams, small_session.metadata, "mcap")
    for f in missing.glob("*.mcap"):
        f.unlink()
    corrupt = tmp_path / "corrupt.db3"
    data = bytearray(next(bag.glob("*.db3")).read_bytes())
    data[100:4100] = b"\xab" * 4000
    corrupt.write_bytes(bytes(data))
    notopics = tmp_path / "notopics"
    write_bag(notopics, [s for s in small_session.streams if "wrench" not in s.topic], small_session.metadata, "mcap")
    return [(notabag, "not a rosbag2 bag"), (missing, "missing"), (corrupt, "sqlite3"),
            (notopics, "'/ft_sensor/wrench' not found"), (tmp_path / "nothing", "no such")]


def test_bad_bags_end_in_one_line(tmp_path, small_session):
    for path, needle in _bad_inputs(tmp_path, small_session):
        out = tmp_path / "c.parquet"
        r = run("ingest", path, "--out", out)
        _one_line_error(r.returncode, r.stderr, str(path), needle)
        assert not out.exists() and not out.with_name(out.name + ".rejected.csv").exists()


def test_onset_threshold_option(tmp_path):
    out = tmp_path / "c.parquet"
    r = run("ingest", SAMPLE / "constrained.mcap", "--out", out, "--onset-threshold", "0")
    _one_line_error(r.returncode, r.stderr, "--onset-threshold")
    r = run("ingest", SAMPLE / "constrained.mcap", "--out", out, "--onset-threshold", "1000")
    _one_line_error(r.returncode, r.stderr, "no collision", "1000 N")
    assert not out.exists()


def test_paused_retared_sample_against_truth():
    """The committed paused, re-tared session: every collision found, case ids count them."""
    truth = json.loads((SAMPLE / "paused_retared.truth.json").read_text())
    res = ingest_scan(open_recording(SAMPLE / "paused_retared.mcap"), IngestSettings())
    s = _score(truth, [res])
    assert s["events"] == s["found"] == s["n"] == 24
    assert s["onset_3ms"] >= 0.9 * s["accepted"] and s["v_ok"] >= 0.95 * s["accepted"]
    # a case is only rejected for a Vicon dropout the truth places at its onset
    rejected = {int(cid.rsplit("-", 1)[1]): why for cid, why, _ in res.rejected}
    assert all(truth["cases"][i]["vicon_gap_near_onset"] and "Vicon frames" in why for i, why in rejected.items())
    assert s["accepted"] == 24 - len(rejected)
    assert any("bias step" in n for n in res.notes) and any("segments" in n for n in res.notes)
    for c in res.cases:
        i = int(c.case_id.iloc[0].rsplit("-", 1)[1])
        assert abs(c.onset_ns.iloc[0] - truth["cases"][i]["onset_ns"]) < 3e6


def test_retare_soon_after_a_collision_ends_it():
    """A re-tare 0.2 s after a tap (before the grouping time has passed): the tap ends there and
    the next tap, 1 s later at the new bias, is a collision of its own."""
    rng = np.random.default_rng(5)
    t = np.arange(4000) * 1_000_000
    F = rng.normal(0, 0.1, (4000, 3))
    k = np.arange(20)
    for i0 in (800, 2400):
        F[i0:i0 + 20, 0] += 25 * np.sin(np.pi * k / 20)
    F[1020:] += [0.0, 5.0, 0.0]
    ev = detect_events(t, F, 3.0)
    assert len(ev) == 2 and ev[0].i_end <= 1025 and abs(ev[1].onset_ns - 2400e6) < 1.5e6
    np.testing.assert_allclose(ev[1].baseline, [0.0, 5.0, 0.0], atol=0.1)

