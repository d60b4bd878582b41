"""verify-trajectory's output for people: the summary line and caveats, the figure, report.html (in a browser too)."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest

from nmrf.pipeline.reporting import verify_report
from nmrf.pipeline.reporting.reasons import cycle_reasons
from tests.clirun import nmrf
from tests.conftest import SAMPLE

RUNS = SAMPLE / "lwa4p_runs.mcap"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def check_run(sample_check):
    """The session's check of the sample runs at 220/140 N (conftest.sample_check), with its table;
    the summary is this module's own copy (tests edit what they pass on, never the run's files)."""
    r, out, _ = sample_check
    assert r.returncode == 1, r.stderr
    return r, out, pd.read_csv(out / "verification.csv"), json.loads((out / "summary.json").read_text())


def test_default_output_is_one_line_and_at_most_three_caveats(check_run, tmp_path):
    r, out, df, s = check_run
    lines = r.stdout.strip().splitlines()
    assert 1 <= len(lines) <= 1 + verify_report.MAX_CAVEATS
    last = lines[-1]
    assert last == verify_report.summary_line(df, s, out)
    share = 100 * df.verified.mean()
    assert f"{share:.1f} % of {len(df)} cycles verified" in last and "exit 1" in last
    counts = verify_report.counts_of(df, s)
    assert sum(counts.values()) == len(df)
    lead = max(counts, key=counts.get)
    assert f"reasons: {lead} {100 * counts[lead] / len(df):.0f} %" in last        # the leading reason is named
    assert "f_tra_over_limit" in last and "(mostly " in last
    assert "measured collisions:" in r.stdout                        # a caveat: they were measured here


def test_quiet_prints_the_summary_line_alone(tmp_path):
    """--quiet: the run's summary line and nothing else (a 3 s path, a hand far away: every run
    prints the model caveat, which --quiet drops)."""
    from types import SimpleNamespace

    from nmrf.models.lwa4p import LWA4P
    from nmrf.pipeline.simulation.trajectories import Q1, Q2, trapezoid
    arm = LWA4P()
    T, f = trapezoid(Q1, Q2, SimpleNamespace(qd_max=0.8 * arm.qd_max, qdd_max=0.8 * arm.qdd_max))
    t = np.arange(0, T + 0.6, 0.01)
    pd.DataFrame(np.column_stack([t, f(t - 0.3)[0]]), columns=["t", "q1", "q2", "q3", "q4", "q5", "q6"]).to_csv(
        tmp_path / "traj.csv", index=False)
    pd.DataFrame({"t": np.arange(0.0, T + 5.0, 0.005), "x": 2.0, "y": 2.0, "z": 2.0}).to_csv(tmp_path / "hand.csv",
                                                                                         index=False)
    args = ("verify-trajectory", tmp_path / "traj.csv", "--human", tmp_path / "hand.csv", "--f-tra-lim", "220",
            "--f-qs-lim", "140")
    loud = nmrf(*args, "--out", tmp_path / "v")
    q = nmrf(*args, "--out", tmp_path / "q", "--quiet")
    assert loud.returncode == q.returncode == 0, q.stderr
    df = pd.read_csv(tmp_path / "q" / "verification.csv")
    s = json.loads((tmp_path / "q" / "summary.json").read_text())
    assert q.stdout.strip().splitlines() == [verify_report.summary_line(df, s, tmp_path / "q")]
    lines = loud.stdout.strip().splitlines()
    assert len(lines) >= 2 and lines[-1] == q.stdout.strip().replace(str(tmp_path / "q"), str(tmp_path / "v"))


def test_caveats_are_short_and_capped():
    s = {"stopped_early": "stopped", "collisions": [{"within_bound": True, "margin_N": 3.0}] * 2,
         "assumptions": {"model_sets": {"unconstrained": {"guaranteed_coverage": None}}},
         "model_domain": {"unconstrained": "unknown"}, "hand_fault_cycles": 4}
    c = verify_report.caveat_lines(s)
    assert len(c) == verify_report.MAX_CAVEATS and c[0] == "stopped"
    assert c[1].startswith("measured collisions: 2 of 2")


def test_verdict_and_exit_status():
    df = pd.DataFrame({"t": [0.0, 0.01], "verified": [True, False]})
    v = verify_report.verdict(df, {"mode": "check", "tracking": True})
    assert not v.ok and v.exit_status == 1 and v.verified_share == 0.5 and "exit 1" in v.text
    v = verify_report.verdict(df, {"mode": "limit-speed", "completed": True, "completion_s": 3.0, "nominal_s": 2.0})
    assert v.ok and v.exit_status == 0 and "completed in 3.00 s" in v.text
    assert verify_report.verdict(df.iloc[:1], {"mode": "check"}).ok


def _tables(page: str) -> list[list[list[str]]]:
    out = []
    for tab in re.findall(r"<table[^>]*>(.*?)</table>", page, flags=re.S):
        rows = [[html.unescape(re.sub(r"<[^>]+>", "", c)).strip() for c in re.findall(r"<t[dh]>(.*?)</t[dh]>", row, flags=re.S)]
                for row in re.findall(r"<tr[^>]*>(.*?)</tr>", tab, flags=re.S)]
        out.append(rows)
    return out


def test_report_html_verdict_first_then_figure_reasons_collisions_assumptions(check_run):
    _, out, df, s = check_run
    page = (out / "report.html").read_text()
    order = [page.index(x) for x in ('id="verdict"', 'id="figure"', "Why cycles were", "Measured collisions",
                                     "What the verdict assumes")]
    assert order == sorted(order)
    assert "NOT VERIFIED" in page[page.index('id="verdict"'):page.index('id="figure"')]
    tabs = _tables(page)
    reasons = tabs[0]
    assert reasons[0][:3] == ["reason", "meaning", "cycles"]
    counts = {r[0]: int(r[2]) for r in reasons[1:]}
    assert sum(counts.values()) == len(df)
    assert counts == verify_report.counts_of(df, s)
    cols = tabs[1]
    assert len(cols) - 1 == len(s["collisions"]) > 0
    assert [float(r[0]) for r in cols[1:]] == pytest.approx([c["t_s"] for c in s["collisions"]], abs=1e-3)
    assert "f_tra_over_limit" in counts and f"nmrf explain {out} --t" in page
    sets = tabs[2]
    assert {r[0] for r in sets[1:]} == {"unconstrained", "constrained"}
    assert "training domain" in sets[0] and all("unknown" in r[6] for r in sets[1:])     # paper: no domain
    assert "position / velocity tracking error bound [m, m/s]" in page and "hand speeds the bound uses" in page


def test_older_output_is_reported_again_with_derived_reasons(check_run, tmp_path):
    _, out, df, s = check_run
    old = df.drop(columns=[c for c in ("reason", "v_r_asked", "u_asked") if c in df.columns])
    verify_report.write_outputs(tmp_path, old, s)
    page = (tmp_path / "report.html").read_text()
    assert "derived from the verdict" in page
    assert (tmp_path / "verification.png").read_bytes()[:4] == b"\x89PNG"
    assert sum(verify_report.counts_of(old, {k: v for k, v in s.items() if k not in ("reason_counts", "reasons")}).values()) == len(df)


def test_figure_draws_only_what_is_there_and_clips_far_predictions(check_run, tmp_path):
    from nmrf.plotting import plot_verification
    _, out, df, s = check_run
    reasons = cycle_reasons(df, s)
    drawn = plot_verification(df, s, tmp_path / "a.png", reasons=reasons.to_numpy())
    assert not any("measured" in lab for lab in drawn["forces"])        # no measurement passed
    assert drawn["reasons"] == reasons.value_counts().to_dict()
    lim = max(s["limits"]["f_tra_lim_N"], s["limits"]["f_qs_lim_N"])
    peaks = [1.1 * c["f_meas_peak_N"] for c in s["collisions"]]
    assert drawn["y_top_N"] <= max([1.5 * lim, *peaks]) * 1.001
    big = df.copy()
    big.loc[10:20, "f_tra_pred"] = 3000.0
    big.loc[40:41, "f_tra_pred"] = 2500.0
    d2 = plot_verification(big, {**s, "collisions": []}, tmp_path / "b.png")
    assert d2["y_top_N"] <= 1.5 * lim * 1.001 and d2["clipped_runs"] >= 2
    assert any("clipped (max 3000 N)" in lab for lab in d2["forces"])
    assert not any("collision" in lab for lab in d2["forces"])


def test_runs_of():
    from nmrf.plotting import runs_of
    assert runs_of([0, 1, 1, 0, 1]) == [(1, 3), (4, 5)]
    assert runs_of([]) == [] and runs_of([1, 1]) == [(0, 2)]


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on this machine (apt-get install chromium)")
def test_report_renders_in_a_headless_browser(check_run, tmp_path):
    _, out, df, s = check_run
    url = (out / "report.html").resolve().as_uri()
    base = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            f"--user-data-dir={tmp_path / 'profile'}"]
    dom = subprocess.run([*base, "--dump-dom", url], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert 'id="verdict"' in dom.stdout and "NOT VERIFIED" in dom.stdout and "</table>" in dom.stdout
    shot = tmp_path / "shot.png"
    r = subprocess.run([*base, f"--screenshot={shot}", "--window-size=1400,1600", url], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and shot.is_file(), r.stderr[-2000:]
    import matplotlib.image as mpimg
    img = mpimg.imread(shot)
    assert img.shape[0] == 1600 and img.shape[1] == 1400
    rgb = img[..., :3]
    # the verdict is drawn red near the top, and the embedded figure (green/blue lines on white) below it
    red = (rgb[..., 0] > 0.5) & (rgb[..., 1] < 0.2) & (rgb[..., 2] < 0.2)
    assert red[:400].sum() > 200
    assert (np.abs(rgb - 1.0).sum(axis=2) > 0.3).mean() > 0.05          # not a blank page
