"""`nmrf ingest`: accuracy against the simulator's ground truth, messy logs, bad input."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nmrf.cli.main import main as nmrf_main
from nmrf.pipeline.ingest import COLUMNS, IngestSettings, ingest_scan
from nmrf.pipeline.mcaplog import write_streams
from nmrf.pipeline.mcapscan import scan
from nmrf.pipeline.simulate import simulate_session
from nmrf.pipeline.topics import decode, find_channel, POSE, WRENCH
from tests.clirun import nmrf as run

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets" / "sample"
CORPUS = ROOT.parent / "shared" / "mcap-corpus"




def run_inprocess(capsys, *args) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        nmrf_main([str(a) for a in args])
    out, err = capsys.readouterr()
    return int(exc.value.code or 0), out, err


@pytest.fixture(scope="module")
def sample_cases(tmp_path_factory):
    out = tmp_path_factory.mktemp("ingest") / "cases.parquet"
    r = run("ingest", SAMPLE / "unconstrained.mcap", SAMPLE / "constrained.mcap", "--out", out)
    assert r.returncode == 0, r.stderr
    return pd.read_parquet(out), r.stdout


@pytest.mark.parametrize("kind", ["unconstrained", "constrained"])
def test_accuracy_against_truth(sample_cases, kind):
    df, stdout = sample_cases
    truth = json.loads((SAMPLE / f"{kind}.truth.json").read_text())["cases"]
    res = ingest_scan(scan(SAMPLE / f"{kind}.mcap"), IngestSettings())
    detected = np.array([c.onset_ns.iloc[0] for c in res.cases] + [r[2] for r in res.rejected])
    cases = df[df.kind == kind].groupby("case_id").first()
    ok = 0
    for tc in truth:
        err = np.abs(detected - tc["onset_ns"])
        assert err.min() <= 2_000_000, f"collision {tc['case_index']} not found within 2 ms"
        match = cases[np.abs(cases.onset_ns - tc["onset_ns"]) <= 2_000_000]
        if len(match):
            row = match.iloc[0]
            good = abs(row.v_r0 - tc["v_r0"]) <= 0.03
            if kind == "unconstrained":
                good &= abs(row.v_h0 - tc["v_h0"]) <= 0.03
            else:
                assert np.isnan(row.v_h0)
            ok += bool(good)
    assert ok >= 0.95 * len(truth) - len(res.rejected)     # the accepted ones are accurate
    assert len(cases) >= 0.9 * len(truth)


def test_output_columns_and_grid(sample_cases):
    df, stdout = sample_cases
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


def _write(tmp_path, session, streams=None, name="log.mcap", metadata=None):
    path = tmp_path / name
    write_streams(path, streams if streams is not None else session.streams,
                  session.metadata if metadata is None else metadata)
    return path


def _ingest(path, **kw):
    return ingest_scan(scan(path), IngestSettings(**kw))


def test_unsorted_duplicate_and_nan_messages_do_not_crash(tmp_path, small_session):
    clean = _ingest(_write(tmp_path, small_session, name="clean.mcap"))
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
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]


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
    data = bytearray((SAMPLE / "constrained.mcap").read_bytes())
    data[len(data) // 3:len(data) // 3 + 64] = b"\xff" * 64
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
            assert len(err.strip().splitlines()) == 1 and str(f) in err, (f, err)
            assert not out.exists()
        outcomes[code] += 1
    assert outcomes[2] == len(files)      # none of them holds collision data
