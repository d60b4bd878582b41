"""What the commands print: --json, --quiet, no wrapping in pipes, progress only at a terminal, `nmrf iso`."""

from __future__ import annotations

import io
import json

import pandas as pd
import pytest
from nmrf.cli.output import Output, jsonable
from nmrf.models import iso as isodata

from nmrf.errors import InputError
from tests.clirun import nmrf

COMMANDS = ["reach", "simulate", "ingest", "identify", "conform-check", "verify-trajectory", "iso"]
REACH = ["reach", "paper", "--collision", "constrained", "--robot-speed", "0:0.5", "--input=-2:2"]


def _one_json_object(stdout: str) -> dict:
    lines = stdout.strip().splitlines()
    assert len(lines) == 1, stdout                 # exactly one object, nothing else on stdout
    return json.loads(lines[0])


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_offers_quiet_and_json(command):
    r = nmrf(command, "--help")
    assert r.returncode == 0 and "--quiet" in r.stdout and "--json" in r.stdout, r.stdout


def test_reach_json_says_what_the_summary_line_says():
    text = nmrf(*REACH)
    doc = _one_json_object(nmrf(*REACH, "--json").stdout)
    last = text.stdout.strip().splitlines()[-1]
    f_tra, f_qs = (float(x.split("=")[1]) for x in last.split())
    # the same bounds, printed rounded outward (issue 20): never below the exact value, and within a digit
    for shown, exact in ((f_tra, doc["f_tra_N"]), (f_qs, doc["f_qs_N"])):
        assert exact <= shown <= exact * (1 + 1e-5), (shown, exact)
    assert doc["horizon_s"] == 0.5 and doc["dt_s"] == 0.001 and doc["input_mps2"] == [-2.0, 2.0]
    unconstrained = _one_json_object(nmrf("reach", "paper", "--collision", "unconstrained", "--robot-speed", "0:0.5",
                                          "--input=-2:2", "--json").stdout)
    assert unconstrained["f_qs_N"] is None         # NaN ("no quasi-static phase") is null, never NaN


def test_quiet_prints_only_the_summary_line_and_errors_stay_on_stderr():
    r = nmrf(*REACH, "--quiet")
    assert r.returncode == 0 and r.stdout.startswith("f_tra=") and len(r.stdout.splitlines()) == 1
    assert r.stderr == ""                          # not a terminal: no progress either
    bad = nmrf("reach", "paper", "--collision", "sideways", "--robot-speed", "0:1", "--input=0:1", "--quiet")
    assert bad.returncode == 2 and bad.stdout == "" and len(bad.stderr.splitlines()) == 1
    # with --json the failure is also one JSON object on stdout, for CI (issue 20)
    bad = nmrf("reach", "paper", "--collision", "sideways", "--robot-speed", "0:1", "--input=0:1", "--json")
    assert bad.returncode == 2 and len(bad.stderr.splitlines()) == 1
    doc = _one_json_object(bad.stdout)
    assert doc["exit_code"] == 2 and doc["command"] == "reach" and "--collision" in doc["error"]


def test_piped_tables_neither_wrap_nor_lose_bracketed_units(tmp_path):
    deep = tmp_path / ("a-directory-with-a-rather-long-name-" * 3)
    deep.mkdir()
    out = deep / "reach.csv"
    r = nmrf(*REACH, "--out", out)
    assert r.returncode == 0, r.stderr
    assert any(str(out) in line for line in r.stdout.splitlines())      # the title is one line
    assert "t_start [s]" in r.stdout and "f_hi [N]" in r.stdout        # "[s]" is not read as markup


def test_progress_only_on_a_terminal(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    for quiet, tty, shown in ((False, True, True), (True, True, False), (False, False, False)):
        err = Tty() if tty else io.StringIO()
        monkeypatch.setattr("sys.stderr", err)
        with Output(quiet=quiet).progress("working", total=3, unit="steps") as update:
            for i in range(3):
                update(i + 1)
        assert bool(err.getvalue()) == shown, (quiet, tty)


def test_jsonable_turns_numpy_and_nonfinite_values_into_json():
    from pathlib import Path

    import numpy as np
    doc = jsonable({"a": np.float64(1.5), "b": np.array([1, 2]), "c": float("inf"), "d": Path("x/y"), "e": (np.nan,)})
    assert doc == {"a": 1.5, "b": [1, 2], "c": None, "d": "x/y", "e": [None]}
    json.dumps(doc, allow_nan=False)


def test_iso_lists_every_region_from_the_data_file():
    doc = _one_json_object(nmrf("iso", "--json").stdout)
    assert [r["key"] for r in doc["regions"]] == list(isodata.regions())
    assert sum(len(r["areas"]) for r in doc["regions"]) == 29            # Table A.2 has 29 areas
    hand = next(r for r in doc["regions"] if r["key"] == "hands_fingers")
    assert (hand["f_qs_N"], hand["f_tra_N"], hand["k_N_per_mm"], hand["m_H_kg"]) == (140.0, 280.0, 75.0, 0.6)
    face = next(r for r in doc["regions"] if r["key"] == "face")
    assert face["f_tra_N"] is None and not face["transient_contact_allowed"]
    assert all(a["p_tra_N_per_cm2"] is None for a in face["areas"])
    # the speed follows from the energy model, v = F / sqrt(mu k), independently recomputed here
    mu = 1.0 / (1.0 / 0.6 + 1.0 / (isodata.LWA4P_MOVING_MASS_KG / 2.0))
    assert hand["v_pfl_lwa4p_mps"] == pytest.approx(280.0 / (mu * 75000.0) ** 0.5, rel=1e-12)
    text = nmrf("iso", "--body-region", "chest")
    assert text.returncode == 0 and "chest" in text.stdout and "sternum 120/240" in text.stdout
    bad = nmrf("iso", "--body-region", "elbow")
    assert bad.returncode == 2 and bad.stderr.startswith("nmrf: error: --body-region: unknown region 'elbow'")


def test_library_errors_name_the_setting_and_the_cli_names_the_flag():
    with pytest.raises(InputError) as exc:
        isodata.body_region("elbow")
    assert str(exc.value).startswith("body_region: unknown region") and "--" not in str(exc.value)
    assert exc.value.render("--body-region").startswith("--body-region: unknown region")


def test_simulate_and_conform_check_json(tmp_path, identified):
    sim = _one_json_object(nmrf("simulate", "--kind", "constrained", "--cases", "1", "--seed", "3",
                                "--out", tmp_path / "s.mcap", "--json").stdout)
    assert sim["cases"] == 1 and sim["messages"] > 0 and sim["peak_force_max_N"] >= sim["peak_force_min_N"] > 0
    ing = _one_json_object(nmrf("ingest", tmp_path / "s.mcap", "--out", tmp_path / "c.parquet", "--json").stdout)
    assert ing["cases"] == 1 == len(pd.read_parquet(tmp_path / "c.parquet").case_id.unique())
    assert ing["files"][0]["collisions"] == 1 and ing["files"][0]["rejected"] == []
    ident = _one_json_object(identified.run.stdout)
    m = ident["models"]["constrained"]
    assert m["cases"] == 4 and m["m_h_kg"] is None and m["k_h_Npm"] > 0 and m["V_lo_N"] <= m["V_hi_N"]
    saved = json.loads(identified.model.read_text())["constrained"]
    assert m["k_h_Npm"] == saved["k_h"] and m["V_lo_N"] == saved["V"]["lo"]
    r = nmrf("conform-check", identified.model, identified.cases, "--out", tmp_path / "rep", "--json")
    doc = _one_json_object(r.stdout)
    assert r.returncode == 0 and doc["all_conform"] and doc["kinds"]["constrained"] == {
        "cases": 4, "conformant": 4, "worst_miss_N": None, "worst_case": None,
        "training": {"status": "training", "checked": 4, "trained_on": 4, "training_cases_checked": 4},
        "contact": "zener"}
    assert "exactly the model&#x27;s training cases" in (tmp_path / "rep" / "report.html").read_text()
    # the report: verdict, then the summary figure, then the table whose every row links to its plot
    page = (tmp_path / "rep" / "report.html").read_text()
    assert page.index('class="verdict"') < page.index("<div class='summary'>") < page.index("<table>")
    ids = pd.read_csv(tmp_path / "rep" / "conformance.csv").case_id
    for case_id in ids:
        anchor = "case-" + case_id
        assert f'href="#{anchor}"' in page and f'id="{anchor}"' in page and (tmp_path / "rep" / "plots" / f"{case_id}.png").is_file()


def test_version_and_help_import_no_numerical_stack():
    """`nmrf --version`/`--help` must start fast: no numpy, scipy, pandas, matplotlib or MCAP import."""
    import subprocess
    import sys
    code = ("import sys\nfrom nmrf.cli.main import main\n"
            "for argv in (['--version'], ['--help'], ['reach', '--help']):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            "heavy = {'numpy', 'scipy', 'pandas', 'matplotlib', 'mcap', 'pyarrow'}\n"
            "print(sorted(heavy & {m.split('.')[0] for m in sys.modules}), file=sys.stderr)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stderr.strip().splitlines()[-1] == "[]", r.stderr


def test_verify_trajectory_json_carries_the_verdict_and_the_summary(tmp_path):
    import numpy as np
    from nmrf.models.lwa4p import LWA4P
    from nmrf.pipeline.simulation.trajectories import Q1, Q2, trapezoid
    T, f = trapezoid(Q1, Q2, LWA4P())
    t = np.arange(0, T + 0.5, 0.01)
    q, _ = f(t - 0.2)
    traj = tmp_path / "traj.csv"
    pd.DataFrame(np.column_stack([t, q]), columns=["t", "q1", "q2", "q3", "q4", "q5", "q6"]).to_csv(traj, index=False)
    r = nmrf("verify-trajectory", traj, "--out", tmp_path / "v", "--no-tracking", "--json")
    doc = _one_json_object(r.stdout)
    saved = json.loads((tmp_path / "v" / "summary.json").read_text())
    assert doc["verified"] == (r.returncode == 0) == (saved["verified_share"] == 1.0)
    assert doc["verified_share"] == saved["verified_share"] and doc["limits"] == saved["limits"]
