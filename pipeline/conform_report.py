"""The conform-check report: table, per-case plots, summary figure and a self-contained HTML page."""

from __future__ import annotations

import base64
import html
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from nmrf.pipeline.cases import CaseSet
from nmrf.pipeline.conformance import Conformance

CSV_COLUMNS = ["case_id", "kind", "source", "n_samples", "conformant", "max_violation_N", "worst_t",
               "f_peak_meas", "f_peak_bound"]


def table(results: list[tuple[CaseSet, Conformance]]) -> pd.DataFrame:
    rows = []
    for cases, chk in results:
        for i in range(cases.m):
            rows.append({"case_id": cases.case_ids[i], "kind": cases.kind, "source": cases.sources[i],
                         "n_samples": int(cases.t.size), "conformant": bool(chk.conformant[i]),
                         "max_violation_N": float(chk.max_violation_N[i]), "worst_t": float(chk.worst_t[i]),
                         "f_peak_meas": float(chk.f_peak_meas[i]), "f_peak_bound": float(chk.f_peak_bound[i])})
    return pd.DataFrame(rows, columns=CSV_COLUMNS)


def margins(cases: CaseSet, chk: Conformance) -> np.ndarray:
    """Per case: the closest approach of the measurement to a bound [N] (negative: outside)."""
    inside = np.minimum(chk.hi - cases.f, cases.f - chk.lo).min(axis=1)
    return np.where(chk.conformant, inside, -chk.max_violation_N)


def _plot_chunk(args):
    cases, chk, idx, folder = args
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nmrf.plotting import draw_case
    fig, ax = plt.subplots(figsize=(6.0, 3.4), dpi=100)
    for i in idx:
        ax.clear()
        draw_case(ax, cases, chk, i, legend=True)
        ax.set_title(f"{cases.kind} — " + ax.get_title(), fontsize=9)
        fig.tight_layout()
        fig.savefig(Path(folder) / f"{_safe(cases.case_ids[i])}.png", format="png")
    plt.close(fig)
    return len(idx)


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_.#" else "_" for ch in name)


def plot_cases(results, folder: Path, workers: int | None = None, progress=None) -> None:
    """One PNG per case; ``progress(n_done)`` after each batch, if given."""
    folder.mkdir(parents=True, exist_ok=True)
    jobs = []
    workers = workers or min(4, os.cpu_count() or 1)
    for cases, chk in results:
        for chunk in np.array_split(np.arange(cases.m), max(1, min(workers, cases.m))):
            if chunk.size:
                jobs.append((cases, chk, chunk.tolist(), str(folder)))
    done = 0
    if workers <= 1 or len(jobs) <= 1:
        for j in jobs:
            done += _plot_chunk(j)
            if progress is not None:
                progress(done)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for n in pool.map(_plot_chunk, jobs):
            done += n
            if progress is not None:
                progress(done)


def plot_summary(results, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nmrf.plotting import draw_case
    picks = []          # (label, cases, chk, i)
    all_margins = []
    for cases, chk in results:
        mg = margins(cases, chk)
        all_margins.append((cases.kind, mg))
        order = np.argsort(mg)
        picks.append((f"{cases.kind}: closest to a bound", cases, chk, int(order[0])))
        picks.append((f"{cases.kind}: farthest from the bounds", cases, chk, int(order[-1])))
        for i in np.flatnonzero(~chk.conformant)[:4]:
            if int(i) != int(order[0]):
                picks.append((f"{cases.kind}: outside the set", cases, chk, int(i)))
    picks = picks[:8]
    n = len(picks) + 1
    cols = 3
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.3 * cols, 3.0 * rows), dpi=100, squeeze=False)
    for ax, (label, cases, chk, i) in zip(axes.flat, picks):
        draw_case(ax, cases, chk, i, legend=False)
        ax.set_title(f"{label}\n" + ax.get_title(), fontsize=8)
    hax = list(axes.flat)[len(picks)]
    for kind, mg in all_margins:
        hax.hist(mg, bins=20, alpha=0.6, label=f"{kind} ({mg.size} cases)")
    hax.axvline(0.0, color="tab:red", lw=1.0, label="bound (outside < 0)")
    hax.set_xlabel("closest approach to a bound [N]", fontsize=8)
    hax.set_ylabel("cases", fontsize=8)
    hax.set_title("margins of all cases", fontsize=8)
    hax.legend(fontsize=7)
    hax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(picks) + 1:]:
        ax.axis("off")
    if picks:
        axes.flat[0].legend(*axes.flat[0].get_legend_handles_labels(), fontsize=7, loc="upper right")
    fig.suptitle("reachset conformance: reachable force sets (gray) against measured forces (black)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(path.stem)}" src="data:image/png;base64,{data}">'


def write_html(df: pd.DataFrame, path: Path, model_name: str, folder: Path, with_plots: bool) -> None:
    n_bad = int((~df.conformant).sum())
    verdict = ("every case conforms" if n_bad == 0 else f"{n_bad} of {len(df)} cases do NOT conform")
    rows = []
    for r in df.itertuples():
        cls = "" if r.conformant else ' class="bad"'
        rows.append(f"<tr{cls}><td>{html.escape(r.case_id)}</td><td>{r.kind}</td><td>{html.escape(r.source)}</td>"
                    f"<td>{r.n_samples}</td><td>{'yes' if r.conformant else 'NO'}</td><td>{r.max_violation_N:.3f}</td>"
                    f"<td>{r.worst_t * 1e3:.1f}</td><td>{r.f_peak_meas:.1f}</td><td>{r.f_peak_bound:.1f}</td></tr>")
    figs = ""
    if with_plots:
        figs = "<h2>Summary</h2>" + _img(folder / "summary.png")
        figs += "<h2>Every case</h2><div class='grid'>" + "".join(
            _img(folder / "plots" / f"{_safe(c)}.png") for c in df.case_id) + "</div>"
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>nmrf conform-check: {html.escape(model_name)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.9em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }}
th {{ background: #eee; }} td:first-child, td:nth-child(2), td:nth-child(3) {{ text-align: left; }}
tr.bad td {{ background: #fdd; }}
.verdict {{ font-size: 1.3em; font-weight: bold; color: {'#060' if n_bad == 0 else '#a00'}; }}
img {{ max-width: 100%; }} .grid {{ display: grid; grid-template-columns: repeat(auto-fill, minmax(420px, 1fr)); gap: 0.5em; }}
</style></head><body>
<h1>Reachset conformance of model {html.escape(model_name)}</h1>
<p class="verdict">{verdict}</p>
<p>Each measured force sample must lie in the reachable force set of the model at its own instant,
computed from the case's initial velocities and recorded input with the model's uncertainty sets W and V.
Forces in N, times in ms.</p>
<table><tr><th>case</th><th>kind</th><th>source</th><th>samples</th><th>conformant</th>
<th>max violation [N]</th><th>worst t [ms]</th><th>peak measured [N]</th><th>peak bound [N]</th></tr>
{''.join(rows)}
</table>
{figs}
</body></html>
"""
    path.write_text(page)
