"""Ingest and a clipping F/T sensor: a case whose force the sensor's range cut off must not become a
test case (a model fitted to clipped peaks under-predicts the force), and a sensor that only quantizes
must not lose cases. The simulator's truth says per case what its range clipped (``clipped_readings``,
``sensor_peak_N``: the largest reading a sensor of unlimited range would have given on any axis)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from nmrf.pipeline.recordings.mcaplog import write_streams
from nmrf.pipeline.recordings.mcapscan import scan
from nmrf.pipeline.simulation.sessions import BRISK, simulate_session
from nmrf.pipeline.stages.ingest import RANGE_SHARE, IngestSettings, clipped_readings, ingest_scan

from tests.clirun import nmrf as run
from tests.clirun import one_line_error

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample"
SATURATES = "the force sensor saturates (clipped samples)"


def _session(tmp_path, kind, n, seed, closing_speed=None, ft_range=290.0, lsb=2.0 ** -5):
    """A brisk session at the sample files' rates (500 Hz wrench), written to an MCAP file."""
    ses = simulate_session(kind, n, seed, closing_speed=closing_speed, ft_range_N=ft_range, ft_lsb_N=lsb,
                           pace=BRISK, wrench_period_ms=2, desired_period_ms=10)
    path = tmp_path / f"{kind}_{seed}.mcap"
    write_streams(path, ses.streams, ses.metadata)
    return ses, path


def _saturated_onsets(res) -> list[int]:
    return [on for _, why, on in res.rejected if why == SATURATES]


def _rejected(onsets: list[int], onset_ns: int) -> bool:
    return any(abs(on - onset_ns) <= 3_000_000 for on in onsets)


@pytest.mark.parametrize("seed,closing_speed,ft_range", [(11, (0.1, 2.5), 290.0), (2, (0.1, 2.5), 290.0),
                                                          (6, (0.5, 2.5), 400.0)])
def test_short_clipping_rejects_exactly_the_clipped_cases(tmp_path, seed, closing_speed, ft_range):
    """Fast strikes at 500 Hz clip the sensor for one or two readings, too few in a row for the old
    rule: with the range unknown (repeats of an axis's extreme) and known (--ft-range), every case
    the range clipped is rejected and no other case is rejected for saturation."""
    n = 43 if seed == 11 else 30
    ses, path = _session(tmp_path, "unconstrained", n, seed, closing_speed, ft_range)
    truth = ses.truth["cases"]
    clipped = [c for c in truth if c["clipped_readings"] > 0]
    assert clipped and any(c["clipped_readings"] <= 2 for c in clipped)      # the short clips are there
    assert all(c["sensor_peak_N"] > ft_range for c in clipped)
    assert all(c["sensor_peak_N"] <= ft_range for c in truth if c["clipped_readings"] == 0)
    for settings in (IngestSettings(), IngestSettings(ft_range_n=(ft_range,) * 3)):
        res = ingest_scan(scan(path), settings)
        sat = _saturated_onsets(res)
        for c in truth:
            if c["clipped_readings"] > 0:
                assert _rejected(sat, c["onset_ns"]), (settings.ft_range_n, c["case_index"], c["sensor_peak_N"])
            elif c["sensor_peak_N"] < RANGE_SHARE * ft_range or settings.ft_range_n is None:
                assert not _rejected(sat, c["onset_ns"]), (settings.ft_range_n, c["case_index"], c["sensor_peak_N"])
        for case in res.cases:                                      # what is kept never reached the range
            assert case.f.max() < ft_range * 3 ** 0.5


def test_brief_series_figures(tmp_path):
    """The closed loop's identification series with the default 290 N sensor (seed 11, 43 strikes at
    0.1-2.5 m/s closing): 13 axis readings at 290 N (one message clips on two axes) in 12 cases, all
    of which ingest rejects."""
    ses, path = _session(tmp_path, "unconstrained", 43, 11, (0.1, 2.5))
    truth = ses.truth["cases"]
    w = ses.streams[0].values[:, :3]
    assert int(np.count_nonzero(np.abs(w) >= 290.0)) == 13
    assert int(np.count_nonzero(np.any(np.abs(w) >= 290.0, axis=1))) == 12
    assert sum(c["clipped_readings"] > 0 for c in truth) == 12
    res = ingest_scan(scan(path), IngestSettings())
    assert len(_saturated_onsets(res)) == 12


@pytest.mark.parametrize("kind,seed,closing_speed", [("constrained", 1, None), ("constrained", 2, None),
                                                     ("unconstrained", 5, (0.1, 2.5))])
def test_integer_counts_without_clipping_reject_nothing(tmp_path, kind, seed, closing_speed):
    """A sensor that reports whole newtons repeats the top reading of many a real peak (on a lightly
    loaded axis the top two readings of a strike often tie): that is no evidence of clipping when the
    neighbouring readings show a flat top at the sensor's resolution. Nothing is rejected for
    saturation; these seeds have such ties (checked), so the test fails if ties alone reject."""
    ses, path = _session(tmp_path, kind, 30, seed, closing_speed, ft_range=1e4, lsb=1.0)
    w = ses.streams[0].values[:, :3]
    assert np.all(w == np.round(w))
    ties = 0
    for j in range(3):                            # some axis repeats its extreme (a tie at a real peak)
        col = w[:, j]
        loaded = np.abs(col - np.median(col)) >= 20.0
        ties += max(np.count_nonzero((col == col.max()) & loaded), np.count_nonzero((col == col.min()) & loaded),
                    np.count_nonzero((np.abs(col) == np.abs(col).max()) & loaded)) > 1
    assert ties or kind == "unconstrained"
    res = ingest_scan(scan(path), IngestSettings())
    assert _saturated_onsets(res) == []
    assert len(res.cases) >= len(ses.truth["cases"]) - sum(c["vicon_gap_near_onset"] for c in ses.truth["cases"])


def test_integer_counts_that_clip_are_rejected(tmp_path):
    """The same coarse sensor with a 290 N range: the clipped cases go, whether the range is known or not."""
    ses, path = _session(tmp_path, "unconstrained", 30, 1, (0.1, 2.5), ft_range=290.0, lsb=1.0)
    clipped = [c for c in ses.truth["cases"] if c["clipped_readings"] > 0]
    assert clipped
    for settings in (IngestSettings(), IngestSettings(ft_range_n=(290.0,) * 3)):
        sat = _saturated_onsets(ingest_scan(scan(path), settings))
        assert all(_rejected(sat, c["onset_ns"]) for c in clipped)
        assert len(sat) == len(clipped)


def _peaks(tops, width=4, rest=0.5, lsb=2.0 ** -5, n_gap=200):
    """A force axis at rest (quantized noise-free) with one triangular-ish peak per top [N]."""
    parts = []
    for top in tops:
        parts.append(np.full(n_gap, rest))
        rise = np.linspace(rest, top, width + 1)[1:]
        parts.append(np.concatenate([rise, rise[-2::-1]]))
    parts.append(np.full(n_gap, rest))
    col = np.round(np.concatenate(parts) / lsb) * lsb
    return np.column_stack([col, np.zeros_like(col), np.zeros_like(col)])


def test_clipped_readings_rules():
    """The rule on hand-made axes: one held reading at the extreme twice, a flat top, the rest level."""
    F = _peaks([150.0, 300.0, 320.0, 100.0])
    clean = clipped_readings(F)
    assert not clean.any()                                          # every peak distinct: nothing
    clip = F.copy()
    clip[:, 0] = np.minimum(clip[:, 0], 290.0)                      # two strikes clipped, one reading each
    hit = clipped_readings(clip)
    assert np.count_nonzero(hit) == 2 and np.all(clip[hit, 0] == 290.0)
    neg = clip.copy()
    neg[:, 0] = np.where(np.arange(len(neg)) > len(neg) // 2, -neg[:, 0], neg[:, 0])   # one clip each sign
    assert np.count_nonzero(clipped_readings(neg)) == 2
    assert clipped_readings(clip, np.array([1e4, 1e4, 1e4])).sum() == 2
    assert clipped_readings(F, np.array([290.0, 1e4, 1e4])).sum() == np.count_nonzero(F[:, 0] >= 0.999 * 290.0)
    once = F.copy()
    once[:, 0] = np.minimum(once[:, 0], 310.0)                      # the only clip reads once: unseen
    assert not clipped_readings(once).any()                         # (the known range is the remedy)
    flat = F.copy()
    top = int(np.argmax(flat[:, 0]))
    flat[top - 1:top + 2, 0] = flat[top, 0]                         # a real top held flat...
    flat[top - 2, 0] = flat[top + 2, 0] = flat[top, 0] - 0.5        # ...entered and left within 1 N
    assert not clipped_readings(flat).any()
    heavy = F.copy()
    heavy[:, 2] = 29.4                                              # a heavy tool's weight: rest level repeats
    assert not clipped_readings(heavy).any()


@pytest.mark.parametrize("value,needle", [("abc", "'abc'"), ("0", "0"), ("nan", "nan"), ("290,290", "290,290"),
                                          ("1e6", "1e+06"), ("-290", "-290")])
def test_bad_ft_range_is_one_line(tmp_path, value, needle):
    out = tmp_path / "c.parquet"
    r = run("ingest", SAMPLE / "constrained.mcap", "--out", out, "--ft-range", value)
    one_line_error(r, "--ft-range", needle)
    assert not out.exists()


def test_ft_range_in_the_settings_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('ft_range = [290, 290, "x"]\n')
    out = tmp_path / "c.parquet"
    one_line_error(run("ingest", SAMPLE / "constrained.mcap", "--out", out, "--topics", bad),
                   str(bad), "ft_range")
    assert not out.exists()


def test_ft_range_flag_and_file_reject_what_the_range_reaches(tmp_path):
    """Through the command: a known range (flag or settings file) rejects a case whose peak came within
    0.1 % of it; without it, that case (a single reading near the range, nothing clipped) is kept."""
    ses, path = _session(tmp_path, "unconstrained", 6, 3, (1.0, 1.6), ft_range=1e4)
    w = ses.streams[0].values[:, :3]
    peak = float(np.abs(w).max())
    near = f"{peak / 0.9995:.3f}"                 # the largest reading is at 99.95 % of this range
    outs = {}
    conf = tmp_path / "s.toml"
    conf.write_text(f"ft_range = {near}\n")
    for name, extra in (("none", []), ("flag", ["--ft-range", near]), ("file", ["--topics", conf])):
        out = tmp_path / f"{name}.parquet"
        r = run("ingest", path, "--out", out, *extra)
        assert r.returncode == 0, r.stderr
        outs[name] = sum(SATURATES in line for line in r.stdout.splitlines())
    assert outs == {"none": 0, "flag": 1, "file": 1}
