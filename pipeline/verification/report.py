"""The verification report of one run: the per-cycle table and the summary (``summary.json``).

Why a library object: the summary is the verdict and everything it assumes; a library caller
(a controller's test bench, a notebook) needs the same record the command writes, and the
command only writes it (``VerificationReport.write``). Keys of ``summary.json`` are only ever
added, never renamed: other tools read them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .domain import domain_report, model_sets_report
from .loop import Run
from .online import REASONS
from .settings import JOINT_TOL, VerifySettings

#: the columns of verification.csv, in order (``hand_fault`` stays last: readers rely on it)
COLUMNS = ["t", "mode", "path_s", "speed_mps", "f_tra_pred", "f_qs_pred", "t_c", "hand_distance_m", "verified",
           "dominant_term", "dominant_share", "reason", "hand_fault"]


def _nanmax(x) -> float | None:
    a = np.asarray(x, dtype=float)
    return float(np.nanmax(a)) if np.any(np.isfinite(a)) else None


@dataclass
class VerificationReport:
    """A finished run as its table (``rows``, one dict per cycle with ``COLUMNS``) and ``summary``.

    What a person reads of it (the one summary line, the caveats, the figure, report.html) is
    ``pipeline.reporting.verify_report``'s, from ``table()`` and ``summary``: one home for each
    sentence, also for runs written earlier and read back from their files."""

    rows: list[dict]
    summary: dict[str, Any]
    run: Run

    @property
    def verdict(self) -> bool:
        """Check mode: every cycle verified; controller: the motion completed."""
        if self.summary["mode"] == "limit-speed":
            return bool(self.run.completed)
        return bool(self.rows) and all(r["verified"] for r in self.rows)

    @classmethod
    def from_run(cls, run: Run, *, path, settings: VerifySettings, verifier, arm, model_file, model: str,
                 trajectory: str, hand_track: str | None, region, impact_asked: tuple[float, float],
                 tool: tuple[float, float], robot_source: str, iso: dict, collisions: list | None = None,
                 collisions_note: str = "") -> VerificationReport:
        s = settings
        rows = run.rows
        v_impact = verifier.v_hand_impact
        dist = [r["hand_distance_m"] for r in rows]
        verified = [bool(r["verified"]) for r in rows]
        cyc = np.asarray(run.cycle_seconds, dtype=float) * 1e6
        reasons = {k: int(run.reasons.get(k, 0)) for k in REASONS if run.reasons.get(k, 0)}
        summary: dict[str, Any] = {
            "completion_s": run.completion_s if run.completed else None,
            "completed": run.completed,
            "nominal_s": path.T,
            "min_hand_distance_m": (float(np.nanmin(np.asarray(dist, dtype=float)))
                                    if np.any(np.isfinite(np.asarray(dist, dtype=float))) else None),
            "hand_distance_note": "hand ball to the robot's capsules at t_k; negative: they overlap (touching)",
            "max_f_tra_pred": _nanmax([r["f_tra_pred"] for r in rows]),
            "max_f_qs_pred": _nanmax([r["f_qs_pred"] for r in rows]),
            "failsafe_activations": run.failsafe_activations,
            "hand_fault_cycles": int(sum(bool(r["hand_fault"]) for r in rows)),
            "hand_faults": {k: int(v) for k, v in sorted(run.hand_faults.items())},
            "joint_limit_cycles": run.joint_limit_cycles,
            "joint_limit_note": ("cycles not verified because their maneuver (the cycle and its fail-safe, or in "
                                 "check mode the recorded motion) needs more than joint_limit_tol x the joint speed "
                                 "or acceleration limits somewhere"),
            "stopped_early": run.stuck,
            "time_cap_s": run.time_cap_s if s.limit_speed else None,
            "verified_share": float(np.mean(verified)) if rows else 0.0,
            "cycles": len(rows),
            "reasons": reasons,
            "reasons_note": ("cycles by reason (the reason column of verification.csv; they sum to cycles): "
                             "no_interaction, forces_within_limits (verified); f_tra_over_limit, f_qs_over_limit, "
                             "hand_fault (refused on force; hand_fault: the hand track was faulty, verified as "
                             "without tracking), joint_limits, numerical, standstill (at rest, no motion within "
                             "the joint limits), new_path (refused)"),
            "dominant_terms": _dominant_counts(rows),
            "mode": "limit-speed" if s.limit_speed else "check",
            "tracking": bool(s.tracking and hand_track is not None),
            "limits": {"f_tra_lim_N": s.f_tra_lim, "f_qs_lim_N": s.f_qs_lim, "body_region": region.key,
                       "v_hand_max_mps": s.v_hand_max, "tracking_error_m_mps": [s.e_pos, s.e_vel],
                       "cycle_s": s.cycle_s, "hand_impact_speed_mps": list(impact_asked),
                       "hand_impact_speed_used_mps": [-v_impact, v_impact]},
            "assumptions": _assumptions(s, verifier, arm, model_file, tool, robot_source),
            "model": str(model), "trajectory": trajectory, "hand_track": hand_track,
            "cycle_time_us": {"median": float(np.median(cyc)) if cyc.size else None,
                              "p99": float(np.percentile(cyc, 99)) if cyc.size else None,
                              "clock": "thread CPU time of one OnlineVerifier.step (the whole cycle)"},
            "iso_ts_15066": iso,
            "collisions": collisions or [],
            "collisions_note": collisions_note,
            "model_domain": domain_report(model_file, rows, v_impact),
        }
        return cls([{c: r[c] for c in COLUMNS} for r in rows], summary, run)

    def table(self):
        """verification.csv as a pandas DataFrame (``COLUMNS``)."""
        import pandas as pd
        return pd.DataFrame(self.rows, columns=COLUMNS)

    def write(self, directory: Path) -> None:
        """verification.csv and summary.json into ``directory``."""
        self.table().to_csv(directory / "verification.csv", index=False)
        (directory / "summary.json").write_text(json.dumps(_jsonable(self.summary), indent=1) + "\n")


def _dominant_counts(rows: list[dict]) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for r in rows:
        if r.get("dominant_term"):
            d = out.setdefault(r["reason"], {})
            d[r["dominant_term"]] = d.get(r["dominant_term"], 0) + 1
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _assumptions(s: VerifySettings, verifier, arm, mf, tool, robot_source: str) -> dict:
    return {"robot": arm.name, "robot_source": getattr(arm, "source", robot_source),
            "joints": list(arm.joint_names), "qdd_max": [float(x) for x in arm.qdd_max], "tool_m": list(tool),
            "qdd_max_source": list(getattr(arm, "qdd_source", ["built-in"] * arm.n_joints)),
            "occupancy": ("capsules containing every <collision> element of the URDF that moves with "
                          "the chain" if hasattr(arm, "shape_sources") else "capsules containing the "
                          "arm's public collision geometry") + " and the tool, inflated by the position "
                          "tracking error",
            "hand_dropout_s": s.hand_dropout_s, "hand_range_m": s.hand_range_m,
            "hand_recover_s": s.hand_recover_s,
            "hand_faults": "cycles with a hand fault are verified as without tracking",
            "hand_trust": ("a hand frame is trusted only if the hand can have moved there from the last trusted "
                           "frame at v_hand_max (plus latency and twice the measurement error); after a jump, "
                           "frames continuing the jumped track stay untrusted until the track breaks back to a "
                           "place consistent with the last trusted frame; faults, dropouts and the hand_recover_s "
                           "after them are verified as without tracking"),
            "hand_latency_s": s.hand_latency_s,
            "hand_clock": ("hand time stamps are on the robot's clock and each frame was measured at "
                           "most hand_latency_s before its stamp (sensing, transport, clock offset); "
                           "the reach ball grows by v_hand_max x that latency"),
            "joint_limits": ("every verified maneuver stays within joint_limit_tol x qd_max and qdd_max "
                             "over its whole duration (interval bound over 2 ms path cells); the "
                             "tolerance covers the bound's cell-wise overestimate and brake rates set "
                             "at the limit"),
            "joint_limit_tol": JOINT_TOL,
            "qd_max": [float(x) for x in arm.qd_max],
            "model_sets": model_sets_report(mf),
            "force_model_horizons_s": {"unconstrained": mf.unconstrained.horizon_s,
                                       "constrained": mf.constrained.horizon_s,
                                       "constrained_settling": verifier.settling_time_s,
                                       "unconstrained_impact": verifier.impact_time_s},
            "force_model_horizons": ("f_tra and f_qs bound the force over each model's horizon plus what it "
                                     "can still gain after it (a rigorous tail bound), so a short horizon "
                                     "makes them conservative, never smaller; the settling and impact times "
                                     "are the constrained model's slowest mode down to 0.1 % and the "
                                     "unconstrained contact's down to 5 %")}
