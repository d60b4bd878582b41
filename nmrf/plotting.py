"""Figures for people: force bands over time, in the style of the paper's Fig. 3."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nmrf.reach import ForceBounds  # noqa: E402

BAND = "#b0b0b0"


def draw_force_band(ax, bounds: ForceBounds, label: str = "reachable force (over each interval)") -> None:
    """Interval bounds drawn as a step band: each [t_k, t_k+1] keeps its own bound."""
    t = np.repeat(bounds.t, 2)[1:-1] * 1e3
    lo = np.repeat(bounds.lo, 2)
    hi = np.repeat(bounds.hi, 2)
    ax.fill_between(t, lo, hi, color=BAND, linewidth=0, label=label)
    ax.plot(bounds.t * 1e3, bounds.point_hi, color="#606060", lw=0.8, label="bound at grid instants")
    ax.plot(bounds.t * 1e3, bounds.point_lo, color="#606060", lw=0.8)
    ax.axhline(0.0, color="black", lw=0.5)
    ax.set_xlabel("time since contact t [ms]")
    ax.set_ylabel("contact force f [N]")
    ax.grid(True, alpha=0.3)


def plot_reach(bounds: ForceBounds, path: Path, title: str, limits: dict | None = None) -> None:
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=120)
    draw_force_band(ax, bounds)
    ax.plot([], [], " ", label=f"f_tra = {bounds.f_tra:.1f} N (sup |f|)")
    for name, (value, style) in (limits or {}).items():
        ax.axhline(value, color="tab:red", ls=style, lw=1.0, label=name)
    ax.set_title(title, fontsize=10)
    ax.set_xlim(0.0, bounds.t[-1] * 1e3)
    ax.legend(loc="best", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def plot_simulated_cases(session, path: Path, n: int = 6) -> None:
    """True contact force and what the F/T sensor logged, for the first n collisions."""
    wrench = next(s for s in session.streams if s.topic.endswith("wrench"))
    cases = [(c, t0, tr) for c, t0, tr in zip(session.cases, session.case_start_ns, session.truth["cases"])
             if "onset_ns" in tr][:n]
    cols = 3
    rows = (len(cases) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), dpi=110, squeeze=False)
    window = 0.12 if session.kind == "unconstrained" else 1.0
    for ax, (case, t0, tr) in zip(axes.flat, cases):
        on = tr["onset_ns"]
        t_true = (t0 + np.round(case.t * 1e9).astype(np.int64) - on) * 1e-9
        sel = (t_true >= -0.02) & (t_true <= window)
        ax.plot(t_true[sel] * 1e3, np.linalg.norm(case.fext[sel], axis=1), color="tab:blue", lw=1.2,
                label="true contact force")
        tw = (wrench.stamp_ns - on) * 1e-9
        ws = (tw >= -0.02) & (tw <= window)
        bias = wrench.values[(tw > -0.25) & (tw < -0.05), :3].mean(axis=0)   # contact-free, same pose
        ax.plot(tw[ws] * 1e3, np.linalg.norm(wrench.values[ws, :3] - bias, axis=1), color="black", lw=0.8,
                label="logged |F| (bias removed)")
        ax.set_title(f"case {tr['case_index']}: v_r0 = {tr['v_r0']:.2f} m/s"
                     + (f", v_h0 = {tr['v_h0']:.2f} m/s" if tr.get("v_h0") is not None else ""), fontsize=9)
        ax.set_xlabel("time since onset [ms]")
        ax.set_ylabel("force [N]")
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(cases):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"simulated {session.kind} collisions (seed {session.seed})", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def _case_title(cases, i: int) -> str:
    txt = f"{cases.case_ids[i]}: v_r0 = {cases.v_r0[i]:.2f} m/s"
    if cases.kind == "unconstrained":
        txt += f", v_h0 = {cases.v_h0[i]:.2f} m/s"
    return txt


def draw_case(ax, cases, chk, i: int, legend: bool = False) -> None:
    """One test case as in the paper's Fig. 3: reachable set in gray, measurement in black."""
    t_ms = cases.t * 1e3
    ax.fill_between(t_ms, chk.lo[i], chk.hi[i], color=BAND, linewidth=0, label="reachable force set")
    ax.plot(t_ms, cases.f[i], color="black", lw=1.0, label="measured force")
    out = chk.violation[i] > 0
    if np.any(out):
        ax.plot(t_ms[out], cases.f[i][out], "o", color="tab:red", ms=3, label="outside the set")
    ax.set_title(_case_title(cases, i), fontsize=8)
    ax.set_xlabel("time since onset [ms]", fontsize=8)
    ax.set_ylabel("force [N]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_xlim(t_ms[0], t_ms[-1])
    ax.grid(True, alpha=0.3)
    if legend:
        ax.legend(fontsize=7, loc="upper right")


def plot_case_grid(cases, chk, path: Path, title: str, indices=None, ncols: int = 3) -> None:
    idx = list(range(min(cases.m, 9))) if indices is None else list(indices)
    rows = max(1, (len(idx) + ncols - 1) // ncols)
    fig, axes = plt.subplots(rows, ncols, figsize=(4.0 * ncols, 2.8 * rows), dpi=110, squeeze=False)
    for n, (ax, i) in enumerate(zip(axes.flat, idx)):
        draw_case(ax, cases, chk, i, legend=(n == 0))
    for ax in list(axes.flat)[len(idx):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def plot_verification(df, summary: dict, path: Path) -> None:
    """Like the paper's Fig. 4: predicted forces against the limits; speed and hand distance below."""
    lim = summary["limits"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9.0, 6.0), dpi=110, sharex=True,
                                   gridspec_kw={"height_ratios": [1.3, 1.0]})
    t = df.t.to_numpy(dtype=float)
    ax1.plot(t, df.f_tra_pred, color="tab:green", lw=1.0, label="predicted transient force f_tra")
    ax1.plot(t, df.f_qs_pred, color="tab:blue", lw=1.0, label="predicted quasi-static force f_qs")
    ax1.axhline(lim["f_tra_lim_N"], color="tab:green", ls="--", lw=1.0, label=f"transient limit {lim['f_tra_lim_N']:g} N")
    ax1.axhline(lim["f_qs_lim_N"], color="tab:blue", ls="--", lw=1.0, label=f"quasi-static limit {lim['f_qs_lim_N']:g} N")
    bad = ~df.verified.to_numpy(dtype=bool)
    if bad.any():
        ax1.plot(t[bad], np.full(bad.sum(), 0.0), "|", color="tab:red", ms=8, label="cycle not verified")
    if "hand_fault" in df and df.hand_fault.astype(bool).any():
        hf = df.hand_fault.to_numpy(dtype=bool)
        ax1.plot(t[hf], np.full(hf.sum(), 0.0), "x", color="tab:purple", ms=4,
                 label="hand-track fault (verified as without tracking)")
    top = np.nanmax([np.nanmax(df.f_tra_pred.to_numpy(dtype=float)) if len(df) else 0.0, lim["f_tra_lim_N"]])
    ax1.set_ylim(0, 1.15 * top if np.isfinite(top) and top > 0 else 1.0)
    ax1.set_ylabel("force [N]")
    ax1.legend(fontsize=7, loc="upper right", ncol=2)
    ax1.grid(True, alpha=0.3)
    mode = "impact-force-limiting controller" if summary["mode"] == "limit-speed" else "check as recorded"
    ax1.set_title(f"{mode}, {'with' if summary['tracking'] else 'without'} hand tracking — "
                  + (f"completed in {summary['completion_s']:.1f} s (nominal {summary['nominal_s']:.1f} s)"
                     if summary.get("completion_s") else "did not complete"), fontsize=10)
    ax2.plot(t, df.speed_mps, color="black", lw=1.0, label="flange speed")
    iso = summary["iso_ts_15066"]["v_max_mps"]
    ax2.axhline(iso, color="gray", ls=":", lw=1.2, label=f"ISO/TS 15066 PFL speed {iso:.2f} m/s")
    ax2.set_ylabel("speed [m/s]")
    ax2.set_xlabel("time [s]")
    ax2.grid(True, alpha=0.3)
    if df.hand_distance_m.notna().any():
        ax3 = ax2.twinx()
        ax3.plot(t, df.hand_distance_m, color="tab:orange", lw=1.0, label="hand–robot distance")
        ax3.set_ylabel("hand distance [m]", color="tab:orange")
        ax3.tick_params(axis="y", colors="tab:orange")
        h1, l1 = ax2.get_legend_handles_labels()
        h2, l2 = ax3.get_legend_handles_labels()
        ax2.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    else:
        ax2.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
