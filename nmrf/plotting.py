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
