"""Closed-loop Monte Carlo on Dask, and what it writes (episodes.csv, collisions.csv, recordings, plots, summary.json).

Why Dask: episodes are independent and take seconds each, so they run in parallel on a local
cluster (``workers``) or on a running scheduler (``scheduler``) that a lab may already have. Each
episode's randomness comes from its own child of ``SeedSequence(seed)`` (``closed_loop``), and
results are collected by episode index, so the tables do not depend on the number of workers.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path

import numpy as np

from nmrf.errors import InputError

from .closed_loop import EpisodeResult, Setup, iso_completion_s, run_episode, setup_key, shared
from .person import V_HAND_LIMIT_MPS

EPISODE_COLUMNS = ["episode", "completion_s", "nominal_s", "collisions", "completed", "tracking", "above_bound_verified",
                   "above_limit", "max_f_true_N", "failsafe_activations", "verified_share", "completion_s_switched",
                   "tracking_switched", "max_tracking_error_m", "max_tracking_error_mps", "assumed_tracking_error_m",
                   "assumed_tracking_error_mps", "tracking_error_exceeded", "assumed_v_hand_max_mps",
                   "max_hand_speed_mps"]
COLLISION_COLUMNS = ["episode", "t_s", "closing_speed_mps", "f_true_peak_N", "f_meas_peak_N", "f_tra_pred_N", "verified",
                     "within_bound", "mode", "activity", "robot_speed_mps", "hand_speed_mps", "duration_s",
                     "tracking_error_at_onset_m"]
SCHEDULER_TIMEOUT_S = 5.0          # s: a scheduler on the network answers within milliseconds
PLOTTED_EPISODES = 3


def episode_seeds(seed: int, episodes: int) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(seed).spawn(episodes)


def run_local(setup: Setup, episodes: int, seed: int, record: bool = True, progress=None) -> list[EpisodeResult]:
    """All episodes in this process, in order (what every Dask worker computes for its share)."""
    out = []
    for i, sq in enumerate(episode_seeds(seed, episodes)):
        out.append(run_episode(setup, i, sq, record))
        if progress is not None:
            progress(i + 1)
    return out


def connect(workers: int | None = None, scheduler: str | None = None, timeout_s: float = SCHEDULER_TIMEOUT_S):
    """(Dask client, local cluster or None): a local cluster of ``workers`` processes, or the running
    scheduler at ``scheduler`` (refused in one line if it does not answer within ``timeout_s``)."""
    from dask.distributed import Client, LocalCluster
    if scheduler is not None:
        try:
            return Client(scheduler, timeout=f"{timeout_s}s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"{{option}}: no Dask scheduler answered at {scheduler} within {timeout_s:g} s "
                             f"({exc.__class__.__name__})", option="scheduler") from None
    cluster = LocalCluster(n_workers=workers or 1, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_dask(setup: Setup, episodes: int, seed: int, workers: int | None = None, scheduler: str | None = None,
             record: bool = True, progress=None, client=None) -> list[EpisodeResult]:
    """The episodes on a local Dask cluster of ``workers`` processes, on the scheduler at ``scheduler``,
    or on ``client`` (which the caller closes); returned in episode order."""
    from dask.distributed import as_completed
    own = client is None
    cluster = None
    if own:
        client, cluster = connect(workers, scheduler)
    try:
        seqs = episode_seeds(seed, episodes)
        futs = [client.submit(run_episode, setup, i, sq, record, pure=False) for i, sq in enumerate(seqs)]
        done = 0
        for _ in as_completed(futs):
            done += 1
            if progress is not None:
                progress(done)
        results = client.gather(futs)
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    return sorted(results, key=lambda r: r.episode)


# ---------------------------------------------------------------- tables and headline figures
def episode_rows(results: list[EpisodeResult], setup: Setup) -> list[dict]:
    s = shared(setup_key(setup)).settings[setup.tracking]
    rows = []
    for r in results:
        cp = r.counterpart or {}
        peaks = [c["f_true_peak_N"] for c in r.collisions]
        rows.append({"episode": r.episode, "completion_s": r.completion_s if r.completed else math.nan,
                     "nominal_s": r.nominal_s, "collisions": len(r.collisions), "completed": r.completed,
                     "tracking": r.tracking,
                     "above_bound_verified": sum(1 for c in r.collisions if c["verified"] and not c["within_bound"]),
                     "above_limit": sum(1 for p in peaks if p > setup.f_tra_lim),
                     "max_f_true_N": max(peaks) if peaks else 0.0, "failsafe_activations": r.failsafe_activations,
                     "verified_share": float(np.mean([row["verified"] for row in r.rows])) if r.rows else 0.0,
                     "completion_s_switched": (cp.get("completion_s", math.nan) if cp.get("completed") else math.nan),
                     "tracking_switched": cp.get("tracking"),
                     "max_tracking_error_m": r.max_tracking_error_m, "max_tracking_error_mps": r.max_tracking_error_mps,
                     "assumed_tracking_error_m": s.e_pos, "assumed_tracking_error_mps": s.e_vel,
                     "tracking_error_exceeded": bool(r.max_tracking_error_m > s.e_pos or r.max_tracking_error_mps > s.e_vel),
                     "assumed_v_hand_max_mps": s.v_hand_max, "max_hand_speed_mps": r.max_hand_speed_mps})
    return rows


def collision_rows(results: list[EpisodeResult]) -> list[dict]:
    return [{k: c[k] for k in COLLISION_COLUMNS} for r in results for c in r.collisions]


def _ratio(num, den):
    num, den = np.asarray(num, float), np.asarray(den, float)
    ok = np.isfinite(num) & np.isfinite(den) & (den > 0)
    return float(np.mean(num[ok] / den[ok])) if np.any(ok) else None


def summary(results: list[EpisodeResult], setup: Setup, seed: int, workers_note: str, wall_s: float) -> dict:
    from ...models.iso import body_region
    sh = shared(setup_key(setup))
    region = dataclasses.replace(body_region("hands_fingers"), f_tra_lim=setup.f_tra_lim, f_qs_lim=setup.f_qs_lim)
    iso = region.pfl_speed()
    t_iso = iso_completion_s(sh.path, iso["v_max_mps"])
    ep = episode_rows(results, setup)
    cols = collision_rows(results)
    comp = np.array([e["completion_s"] for e in ep], float)
    other = np.array([e["completion_s_switched"] for e in ep], float)
    with_t, without_t = (comp, other) if setup.tracking else (other, comp)
    above = [c for c in cols if c["verified"] and not c["within_bound"]]
    v0 = sh.verifiers[True]
    f_tra0, f_qs0 = v0.standstill_forces()
    cp_above = sum((r.counterpart or {}).get("above_bound_verified", 0) for r in results)
    cp_cols = sum((r.counterpart or {}).get("collisions", 0) for r in results)
    return {
        "episodes": len(results), "seed": seed, "tracking": setup.tracking,
        "model": setup.model, "robot": setup.robot,
        "tissue": (setup.tissue.as_dict() if setup.tissue else None) or "defaults (person.TISSUE_DEFAULTS)",
        "limits": {"f_tra_lim_N": setup.f_tra_lim, "f_qs_lim_N": setup.f_qs_lim, "body_region": region.key,
                   "cycle_s": setup.cycle_s, "v_hand_max_mps": v0.s.v_hand_max, "v_hand_impact_mps": v0.v_hand_impact},
        "hand_speed_assumption": {
            "v_hand_max_mps": v0.s.v_hand_max,
            "max_hand_speed_mps": max((e["max_hand_speed_mps"] for e in ep), default=0.0),
            "note": ("the person never moves a hand faster than v_hand_max of its own accord (free motion, strikes, "
                     "the reflex pulling back), and the controller assumes the same: its occupancy grows at v_hand_max "
                     "and its force model takes hand speeds of +-v_hand_impact_mps at the impact; in contact the hand "
                     "moves as the contact pushes it. "
                     + ("ISO 13855's 2 m/s" if v0.s.v_hand_max >= V_HAND_LIMIT_MPS else
                        "below ISO 13855's 2 m/s: an assumption about this person (a slower co-worker), not a "
                        "property of people in general; the verdicts hold for hands within it only")),
        },
        "standstill_forces_N": {"f_tra": f_tra0, "f_qs": f_qs0,
                                "note": "the bound at rest within the tracking errors with the hand at its impact speed: "
                                        "if above the limits, nothing near the hand can be verified"},
        "collisions": len(cols),
        "collisions_in_verified_cycles": sum(1 for c in cols if c["verified"]),
        "above_bound_in_verified_cycles": len(above),
        "above_bound_in_verified_cycles_note": ("collisions that began in a verified cycle and whose true peak force "
                                                "exceeded that cycle's f_tra (expected 0)"),
        "above_bound_any_cycle": sum(1 for c in cols if not c["within_bound"]),
        "above_limit": sum(1 for c in cols if c["f_true_peak_N"] > setup.f_tra_lim),
        "above_limit_in_verified_cycles": sum(1 for c in cols if c["verified"] and c["f_true_peak_N"] > setup.f_tra_lim),
        "above_bound_details": above[:20],
        "completed": int(sum(e["completed"] for e in ep)),
        "completion_s_mean": float(np.nanmean(comp)) if np.any(np.isfinite(comp)) else None,
        "nominal_s": sh.path.T,
        "iso_pfl": {**iso, "completion_s": t_iso,
                    "note": "the whole path slowed so that no point of the robot exceeds v_max (nominal x max(1, peak speed / v_max))"},
        "ratio_completion_vs_nominal": _ratio(comp, [sh.path.T] * len(comp)),
        "ratio_completion_vs_iso_speed": _ratio(comp, [t_iso] * len(comp)),
        "ratio_tracking_vs_no_tracking": _ratio(with_t, without_t),
        "ratio_note": ("means over the episodes that completed of completion time / reference; tracking vs no "
                       "tracking pairs each episode with its own counterpart (same seed, tracking switched)"),
        "switched_tracking": {"completed": int(np.isfinite(other).sum()), "collisions": cp_cols,
                              "above_bound_in_verified_cycles": cp_above} if setup.compare else None,
        "max_tracking_error_m": max((e["max_tracking_error_m"] for e in ep), default=0.0),
        "max_tracking_error_mps": max((e["max_tracking_error_mps"] for e in ep), default=0.0),
        "tracking_error_bound_m_mps": [v0.s.e_pos, v0.s.e_vel],
        "tracking_error_bound_source": ("given (Setup.tracking_error)" if setup.tracking_error is not None else
                                        "closed_loop.tracking_error_bound: the simulated impedance's worst case over the "
                                        "arm truth's ranges"),
        "episodes_tracking_error_exceeded": [e["episode"] for e in ep if e["tracking_error_exceeded"]],
        "verified_collisions_onset_error_above_bound": sum(1 for c in cols if c["verified"]
                                                           and c["tracking_error_at_onset_m"] > v0.s.e_pos),
        "tracking_error_note": ("largest |x - x_cmd| and |v - v_cmd| of the impactor at the end of the contact-free "
                                "cycles the verifier stepped (the controller holds while the arm is farther from its "
                                "command than assumed), against the bound the controller assumes; an episode above "
                                "it has verdicts that rest on a violated assumption"),
        "parallel": workers_note, "wall_s": wall_s,
    }


def write_outputs(tmp: Path, results: list[EpisodeResult], setup: Setup, summ: dict, plots: int = PLOTTED_EPISODES) -> None:
    import pandas as pd

    from ..recordings.mcaplog import write_streams
    pd.DataFrame(episode_rows(results, setup), columns=EPISODE_COLUMNS).to_csv(tmp / "episodes.csv", index=False)
    pd.DataFrame(collision_rows(results), columns=COLLISION_COLUMNS).to_csv(tmp / "collisions.csv", index=False)
    rec = tmp / "recordings"
    rec.mkdir()
    for r in results:
        meta = {"kind": "closed-loop", "robot": setup.robot, "generator": "nmrf simulate", "episode": str(r.episode),
                "seed": str(summ["seed"]), "tracking": str(r.tracking).lower()}
        write_streams(rec / f"episode_{r.episode:03d}.mcap", r.streams, meta, metadata_name="nmrf.trajectory")
        (rec / f"episode_{r.episode:03d}.truth.json").write_text(json.dumps(
            {"episode": r.episode, **r.truth, "collisions": r.collisions}, indent=1, default=float) + "\n")
    plot_dir = tmp / "plots"
    plot_dir.mkdir()
    chosen = sorted(results, key=lambda r: (-len(r.collisions), r.episode))[:plots]
    for r in sorted(chosen, key=lambda r: r.episode):
        plot_episode(r, setup, plot_dir / f"episode_{r.episode:03d}.png")
    (tmp / "summary.json").write_text(json.dumps(summ, indent=1, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def plot_episode(r: EpisodeResult, setup: Setup, path: Path) -> None:
    """Fig. 4 style: path speed and mode, predicted transient bound and the contact forces, hand distance."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = np.array([row["t"] for row in r.rows])
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True, dpi=110)
    ax[0].plot(t, [row["path_speed"] for row in r.rows], color="black", lw=1, label="path speed σ'")
    ver = np.array([row["verified"] for row in r.rows])
    ax[0].fill_between(t, 0, 1.05, where=~ver, color="#f4c7c3", step="post", label="not verified (fail-safe)")
    react = np.array([row["reacting"] for row in r.rows])
    ax[0].fill_between(t, 0, 1.05, where=react, color="#c3d4f4", step="post", label="collision reaction")
    ax[0].set_ylabel("σ' [-]")
    ax[0].legend(loc="upper right", fontsize=7)
    done = f"completed in {r.completion_s:.2f} s" if r.completed else "did not complete"
    ax[0].set_title(f"episode {r.episode}: {'with' if r.tracking else 'without'} hand tracking, {done} "
                    f"(nominal {r.nominal_s:.2f} s), {len(r.collisions)} collisions", fontsize=9)
    f_tra = np.array([row["f_tra_pred"] for row in r.rows], float)
    ax[1].step(t, f_tra, where="post", color="#606060", lw=1, label="predicted f_tra of the cycle")
    ft, f_true, f_meas = r.force_trace
    ax[1].plot(ft, f_meas, color="tab:blue", lw=0.8, label="F/T force (compensated)")
    ax[1].plot(ft, f_true, color="tab:red", lw=0.8, label="true contact force")
    ax[1].axhline(setup.f_tra_lim, color="black", ls="--", lw=0.8, label=f"limit {setup.f_tra_lim:g} N")
    for c in r.collisions:
        ax[1].plot([c["t_s"]], [c["f_true_peak_N"]], "v", color="tab:green" if c["within_bound"] else "tab:red", ms=5)
    top = max([setup.f_tra_lim * 1.3] + [c["f_true_peak_N"] * 1.1 for c in r.collisions])
    ax[1].set_ylim(0, top)
    ax[1].set_ylabel("force [N]")
    ax[1].legend(loc="upper right", fontsize=7)
    ax[2].plot(t, [row["gap_m"] for row in r.rows], color="black", lw=0.8)
    ax[2].axhline(0, color="tab:red", lw=0.5)
    ax[2].set_ylabel("hand–tool gap [m]")
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
