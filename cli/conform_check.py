"""``nmrf conform-check``: is every measured force inside its reachable set? (paper Fig. 3)"""

from __future__ import annotations

from pathlib import Path
from typing import List

import typer
from rich.console import Console

from nmrf.cli.options import atomic_directory, check_output_dir
from nmrf.errors import InputError

OUR_FILES = {"conformance.csv", "summary.png", "report.html", "plots"}


def conform_check(
    model: str = typer.Argument(..., metavar="MODEL", help="nmrf-model/1 file, or 'paper'."),
    cases: List[Path] = typer.Argument(..., metavar="CASES.parquet...", help="Test cases written by nmrf ingest."),
    out: Path = typer.Option(..., "--out", metavar="DIR", help="Directory for conformance.csv, plots/, summary.png, report.html."),
    no_plots: bool = typer.Option(False, "--no-plots", help="Only the table (and an HTML page without figures)."),
) -> None:
    """Check every case against the model: each measured force [N] must lie in the reachable
    force set at its own instant. Exit code 0 when all cases conform, 1 when any does not."""
    from nmrf.models import modelfile
    from nmrf.pipeline import conform_report, conformance
    from nmrf.pipeline.cases import read_cases

    mf = modelfile.load(model)
    sets = read_cases(cases)
    check_output_dir(out, OUR_FILES, "conform-check", inputs=[*cases, model])
    results = []
    for kind, cs in sets.items():
        m = mf.section(kind)
        if (cs.robot.m_r, cs.robot.d_r, cs.robot.k_r) != (mf.robot.m_r, mf.robot.d_r, mf.robot.k_r):
            raise InputError(f"{model}: robot impedance {mf.robot.m_r:g},{mf.robot.d_r:g},{mf.robot.k_r:g} differs "
                             f"from the {kind} cases' {cs.robot.m_r:g},{cs.robot.d_r:g},{cs.robot.k_r:g}")
        results.append((cs, conformance.check(m, cs)))

    df = conform_report.table(results)
    with atomic_directory(out) as tmp:
        df.to_csv(tmp / "conformance.csv", index=False)
        if not no_plots:
            conform_report.plot_cases(results, tmp / "plots")
            conform_report.plot_summary(results, tmp / "summary.png")
        conform_report.write_html(df, tmp / "report.html", str(model), tmp, with_plots=not no_plots)

    console = Console(highlight=False)
    for kind, g in df.groupby("kind", sort=False):
        bad = g[~g.conformant]
        console.print(f"{kind}: {len(g) - len(bad)} of {len(g)} cases conform"
                      + (f"; worst miss {bad.max_violation_N.max():.3f} N in {bad.loc[bad.max_violation_N.idxmax(), 'case_id']}"
                         if len(bad) else ""))
    console.print(f"report: {out / 'report.html'}")
    if (~df.conformant).any():
        raise typer.Exit(1)
