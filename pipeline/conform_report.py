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


def plot_cases(results, folder: Path, workers: int | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    jobs = []
    workers = workers or min(4, os.cpu_count() or 1)
    for cases, chk in results:
        for chunk in np.array_split(np.arange(cases.m), max(1, min(workers, cases.m))):
            if chunk.size:
                jobs.append((cases, chk, chunk.tolist(), str(folder)))
    if workers <= 1 or len(jobs) <= 1:
        for j in jobs:
            _plot_chunk(j)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_plot_chunk, jobs))


def summary_picks(results) -> list:
    """The cases the summary figure shows, as (label, cases, chk, index)."""
    picks = []
    for cases, chk in results:
        mg = margins(cases, chk)
        # a violating case is never "closest to a bound": it is outside, and labelled so
        ok, bad = np.flatnonzero(chk.conformant), np.flatnonzero(~chk.conformant)
        bad = bad[np.argsort(-chk.max_violation_N[bad])]
        if bad.size:
            picks.append((f"{cases.kind}: largest violation ({chk.max_violation_N[bad[0]]:.2f} N outside)",
                          cases, chk, int(bad[0])))
        if ok.size:
            picks.append((f"{cases.kind}: inside, closest to a bound", cases, chk, int(ok[np.argmin(mg[ok])])))
            picks.append((f"{cases.kind}: inside, farthest from the bounds", cases, chk, int(ok[np.argmax(mg[ok])])))
        for i in bad[1:4]:
            picks.append((f"{cases.kind}: outside the set ({chk.max_violation_N[i]:.2f} N)", cases, chk, int(i)))
    return picks[:8]


def plot_summary(results, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nmrf.plotting import draw_case
    picks = summary_picks(results)
    all_margins = [(cases.kind, margins(cases, chk)) for cases, chk in results]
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


def _fmt(x) -> str:
    return "—" if x is None else (f"{x:.4g}" if isinstance(x, float) else html.escape(str(x)))


def model_html(mf, kinds) -> str:
    """The model the cases were checked against: parameters, W, V, and what its fit says about new
    cases (coverage target and guarantee, cross-validation, scenario ε), per kind."""
    out = ["<h2>Model</h2>"]
    for kind in kinds:
        m = mf.section(kind)
        fit = mf.fit.get(kind) if isinstance(mf.fit.get(kind), dict) else {}
        params = ([("m_h [kg]", m.m_h)] if hasattr(m, "m_h") else []) + [("d_h [N·s/m]", m.d_h), ("k_h [N/m]", m.k_h)]
        cv = fit.get("cv_conformant_share")
        rows = params + [
            ("W lo (on dz/dt)", ", ".join(f"{v:.4g}" for v in m.W.lo)),
            ("W hi (on dz/dt)", ", ".join(f"{v:.4g}" for v in m.W.hi)),
            ("V [N]", f"[{m.V.lo:.3f}, {m.V.hi:.3f}]"), ("horizon [s]", m.horizon_s),
            ("sets in force", fit.get("sets_in_force", "—" if fit else "not an identified model")),
            ("plain fit (eq. 12) V [N]", None if not isinstance(fit.get("in_sample"), dict) else
             "[{lo:.3f}, {hi:.3f}]".format(**fit["in_sample"]["V"])),
            ("coverage target", fit.get("coverage_target")),
            ("guarantee", fit.get("guarantee")),
            ("cross-validation: held-out cases inside", None if cv is None else f"{100 * cv:.0f} % "
             f"({fit.get('folds')} folds, worst miss {_fmt(fit.get('cv_worst_violation_N'))} N)"),
            ("scenario ε", None if fit.get("scenario_epsilon") is None else
             f"{fit['scenario_epsilon']:.3f} at β = {_fmt(fit.get('scenario_beta'))}"),
        ]
        val = mf.validity.get(kind) if getattr(mf, "validity", None) else None
        if val is not None:
            dom = f"{val.n_cases} cases; v_r0 {val.v_r0_mps[0]:.3f}..{val.v_r0_mps[1]:.3f} m/s"
            if val.v_h0_mps is not None:
                dom += f"; v_h0 {val.v_h0_mps[0]:.3f}..{val.v_h0_mps[1]:.3f} m/s"
            rows.append(("training domain", dom + f"; u {val.u_mps2[0]:.2f}..{val.u_mps2[1]:.2f} m/s²"))
        out.append(f"<h3>{kind}</h3><table>" + "".join(
            f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>"
            for k, v in rows) + "</table>")
    return "\n".join(out)


def write_html(df: pd.DataFrame, path: Path, model_name: str, folder: Path, with_plots: bool, model=None) -> None:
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
{model_html(model, list(dict.fromkeys(df.kind))) if model is not None else ""}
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
