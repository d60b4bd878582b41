"""Why each cycle of a verify-trajectory run was (not) verified, for the figures, reports and ``explain``.

The verifier records its own reason per cycle in the ``reason`` column of ``verification.csv`` (the
closed set ``REASONS`` of ``pipeline/verification/online.py``, documented there; the meanings below
are the same in short, with a colour each).
Output directories written before that column existed still have to be explained, so when it is
absent the reason is derived here from what every run has always written (``verified``, the two
force predictions against the limits of ``summary.json``, ``t_c``). The derivation can tell force
refusals, joint-limit refusals and numerical failures apart, but not the finer cases the verifier
knows (a joint-limit refusal whose forces were also over the limit reads as a force refusal); it
is marked as derived wherever it is shown.

Colours belong to the reasons (one home), so the figure's strip and the report's table agree.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

#: reason -> (colour, what it means). Unknown reasons written by a newer verifier are shown too,
#: in gray, under their own name.
REASONS: dict[str, tuple[str, str]] = {
    "no_interaction": ("#c7e9c0", "verified: the hand cannot reach the robot during the maneuver"),
    "forces_within_limits": ("#41ab5d", "verified: every possible impact stays within both force limits"),
    "f_tra_over_limit": ("#e6550d", "not verified: the transient force bound exceeds its limit"),
    "f_qs_over_limit": ("#fd8d3c", "not verified: the quasi-static force bound exceeds its limit"),
    "joint_limits": ("#756bb1", "not verified: the maneuver needs more than the joint speed or acceleration limits"),
    "hand_fault": ("#8c6d31", "not verified: refused on force in a cycle with a hand-track fault (verified as "
                              "without tracking)"),
    "numerical": ("#000000", "not verified: a numerical failure in the bound"),
    "standstill": ("#bdbdbd", "not verified: at rest, and no motion along the path starts within the joint limits"),
    "new_path": ("#9e9ac8", "not verified: the fail-safe runs out before the robot changes to a new path"),
    "hold": ("#6a51a3", "not asked: the controller held the robot (OnlineVerifier.hold, e.g. after a collision); "
                        "the fail-safe runs out"),
    "done": ("#f7f7f7", "the path is complete"),
}
UNKNOWN_COLOUR = "#969696"
VERIFIED_REASONS = ("no_interaction", "forces_within_limits")


def colour(reason: str) -> str:
    return REASONS.get(reason, (UNKNOWN_COLOUR, ""))[0]


def meaning(reason: str) -> str:
    return REASONS.get(reason, ("", f"{reason} (written by a newer verifier)"))[1]


def has_recorded_reasons(df: pd.DataFrame) -> bool:
    return "reason" in df.columns


def derive_one(verified: bool, f_tra: float, f_qs: float, t_c: float, f_tra_lim: float, f_qs_lim: float) -> str:
    """The reason of one cycle from the columns every run writes (see the module doc)."""
    if verified:
        return "no_interaction" if not math.isfinite(t_c) else "forces_within_limits"
    if math.isinf(f_tra) or math.isinf(f_qs):
        return "numerical"               # a bound that overflowed is a failure, not a force verdict
    if math.isfinite(f_tra) and f_tra > f_tra_lim:
        return "f_tra_over_limit"
    if math.isfinite(f_qs) and f_qs > f_qs_lim:
        return "f_qs_over_limit"
    if math.isfinite(f_tra) and math.isfinite(f_qs):
        return "joint_limits"            # forces within the limits, yet refused: only the joints refuse so
    if math.isfinite(t_c):
        return "joint_limits"            # no force bound asked, contact possible: the joint-limit early exit
    return "numerical"                   # everything NaN: the verifier's catch-all


def cycle_reasons(df: pd.DataFrame, summary: dict) -> pd.Series:
    """One reason per row of ``verification.csv``: the recorded column, else derived."""
    if has_recorded_reasons(df):
        return df["reason"].fillna("numerical").astype(str)
    lim = summary.get("limits") or {}
    lt, lq = float(lim.get("f_tra_lim_N", math.inf)), float(lim.get("f_qs_lim_N", math.inf))
    num = lambda c: df[c].to_numpy(dtype=float) if c in df.columns else np.full(len(df), np.nan)  # noqa: E731
    ver = df["verified"].to_numpy(dtype=bool)
    out = [derive_one(bool(v), a, b, c, lt, lq) for v, a, b, c in zip(ver, num("f_tra_pred"), num("f_qs_pred"), num("t_c"))]
    return pd.Series(out, index=df.index, dtype=object)


def reason_counts(reasons: pd.Series) -> dict[str, int]:
    """Cycles per reason, most frequent first (the counts sum to the cycles)."""
    vc = reasons.value_counts(sort=True)
    return {str(k): int(v) for k, v in vc.items()}
