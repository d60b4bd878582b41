"""Why one cycle of a finished verify-trajectory run was (not) verified (``nmrf explain``).

A verdict of "not verified" is only useful if a person can see what to change: the robot's speed,
the hand's, the input, or the model. For one cycle this module reads what the run wrote
(``verification.csv``, ``summary.json``), rebuilds the same ``Verifier`` from the settings the run
recorded, and reports

* the cycle's maneuver, t_c, the hand distance, the robot speed and input bounds it asked about;
* each term's part in f_tra and f_qs. Both bounds are maxima of affine maps in
  x = [1, v_r, v_h, u] (``SymmetricForceBound``, plus the rigorous tail after the horizons), so the
  row that attains the maximum splits the bound exactly into a constant part (W and V), a robot
  speed part, a hand speed part and an input part;
* the highest path speed that would have been verified at the same point of the path and the same
  hand state: the maneuver "one cycle at constant path speed σ', then the fail-safe brake", checked
  by the same Verifier over a grid of σ' and refined by bisection above the best grid point. The
  verdict need not be monotone in σ' (joint limits, brake plans), so this is the highest speed
  *found*, with the grid resolution it was searched at.

The run is replayed, not guessed: the rebuilt verifier is driven through ``OnlineVerifier`` exactly
as ``verify-trajectory`` drove it (hand frames as they had arrived, one ``step`` per cycle) up to
the cycle asked for, so its state there (path point, path speed, hand monitor) is the run's. The
replayed cycle must give the recorded row (f_tra, f_qs, verdict, reason); a mismatch (the
recording, model or nmrf changed since) is said, never hidden.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from nmrf.errors import InputError

from .reasons import cycle_reasons, has_recorded_reasons, meaning

TERMS = ("constant", "robot_speed", "hand_speed", "input")
TERM_NAMES = {"constant": "constant (W, V)", "robot_speed": "robot speed", "hand_speed": "hand speed",
              "input": "input"}
SPEED_GRID = 11            # path speeds 0, 0.1, .., 1 checked first
SPEED_BISECTIONS = 10      # then refined to 0.1 / 2^10 above the best verified grid point
REPRODUCE_RTOL = 1e-6


@dataclass
class ForceTerms:
    """One force bound [N] split into its terms (``Verifier.terms``)."""

    total_N: float
    terms_N: dict[str, float]

    @property
    def shares(self) -> dict[str, float]:
        tot = sum(self.terms_N.values())
        return {k: (v / tot if tot else math.nan) for k, v in self.terms_N.items()}

    @property
    def dominant(self) -> str:
        return max(self.terms_N, key=lambda k: self.terms_N[k])

    def to_dict(self) -> dict:
        return {"total_N": self.total_N, "terms_N": self.terms_N, "shares": self.shares, "dominant": self.dominant}


def force_terms(verifier, v_r: float, u_bar: float) -> tuple[ForceTerms, ForceTerms]:
    """(f_tra, f_qs) of ``Verifier.forces(v_r, u_bar)``, each split into its terms."""
    t = verifier.terms(v_r, u_bar)
    tra, qs = t["f_tra"], t["f_qs"]
    return ForceTerms(sum(tra.values()), tra), ForceTerms(sum(qs.values()), qs)


@dataclass
class Rebuilt:
    path: Any            # PathKinematics
    verifier: Any        # Verifier
    settings: Any        # VerifySettings
    hand: Any            # HandTrack or None


def _need(d: dict, dotted: str, where: str):
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise InputError(f"{where}: no key {dotted!r} (needed to rebuild the verifier; written by an older nmrf?)")
        cur = cur[part]
    return cur


def _file(name: str | None, override: Path | None, key: str, where: str, option: str) -> Path:
    if override is not None:
        if not override.is_file():
            raise InputError(f"{override}: no such file")
        return override
    if not name:
        raise InputError(f"{where}: no key {key!r} (written by an older nmrf); name the file with {{option}}",
                         option=option)
    p = Path(name)
    if not p.is_file():
        raise InputError(f"{where}: {key} {name!r} is not a file here; name it with {{option}}", option=option)
    return p


def rebuild(summary: dict, where: str, traj: Path | None = None, human: Path | None = None) -> Rebuilt:
    """The run's Verifier again, from summary.json's settings and the recorded inputs (``traj`` and
    ``human`` override the recorded paths)."""
    from ...models import modelfile
    from ...models.urdf import resolve_robot
    from ..recordings.mcapscan import scan
    from ..recordings.trajectory import read_hand, read_trajectory
    from ..verification.path import PathKinematics
    from ..verification.settings import VerifySettings
    from ..verification.verifier import Verifier

    lim = _need(summary, "limits", where)
    asm = _need(summary, "assumptions", where)
    inputs = summary.get("inputs") or {}
    mode = _need(summary, "mode", where)
    tracking = bool(_need(summary, "tracking", where))
    e_pos, e_vel = (float(v) for v in _need(lim, "tracking_error_m_mps", where + " limits"))
    v_used = _need(lim, "hand_impact_speed_used_mps", where + " limits")
    settings = VerifySettings(
        cycle_s=float(_need(lim, "cycle_s", where + " limits")),
        v_hand_max=float(_need(lim, "v_hand_max_mps", where + " limits")),
        tracking=tracking, e_pos=e_pos, e_vel=e_vel,
        f_tra_lim=float(_need(lim, "f_tra_lim_N", where + " limits")),
        f_qs_lim=float(_need(lim, "f_qs_lim_N", where + " limits")),
        limit_speed=mode == "limit-speed", v_hand_impact=float(max(abs(v) for v in v_used)),
        hand_latency_s=float(asm.get("hand_latency_s", 0.0)),
        hand_dropout_s=float(asm.get("hand_dropout_s", VerifySettings.hand_dropout_s)),
        hand_range_m=float(asm.get("hand_range_m", VerifySettings.hand_range_m)),
        hand_recover_s=float(asm.get("hand_recover_s", VerifySettings.hand_recover_s)))
    model_name = inputs.get("model") or _need(summary, "model", where)
    if model_name != "paper" and not Path(model_name).is_file():
        raise InputError(f"{where}: model {model_name!r} is not a file here")
    mf = modelfile.load(model_name)
    tool = [float(v) for v in _need(asm, "tool_m", where + " assumptions")]
    arm = resolve_robot(str(inputs.get("robot") or _need(asm, "robot_source", where + " assumptions")),
                        inputs.get("tip_link"), **({"default_qdd_max": float(inputs["acc_limit"])}
                                                   if inputs.get("acc_limit") is not None else {}))
    arm = arm.with_tool(*tool)
    tpath = _file(inputs.get("trajectory"), traj, "inputs.trajectory", where, "traj")
    sc = scan(tpath) if tpath.suffix.lower() != ".csv" else None
    from nmrf.conventions import TOPIC_HAND, TOPIC_JOINTS
    trajectory = read_trajectory(tpath, inputs.get("joint_topic") or TOPIC_JOINTS, arm=arm, sc=sc,
                                 joint_map=inputs.get("joint_map") or None)
    hand = None
    if tracking:
        hand_topic = inputs.get("hand_topic") or TOPIC_HAND
        if human is not None or inputs.get("human"):
            hand = read_hand(_file(inputs.get("human"), human, "inputs.human", where, "human"), hand_topic,
                             frame=inputs.get("hand_frame"))
        elif sc is not None:
            hand = read_hand(tpath, hand_topic, sc=sc, required=False, frame=inputs.get("hand_frame"))
        if hand is None:
            raise InputError(f"{where}: the run was verified with hand tracking but {tpath} has no hand track; "
                             "name it with {option}", option="human")
    path = PathKinematics(trajectory.t, trajectory.q, arm, str(tpath), qd=trajectory.qd)   # as the run built it
    return Rebuilt(path, Verifier(path, mf, settings, hand, model_name=str(model_name)), settings, hand)


@dataclass
class Explanation:
    """One cycle of a run, explained. Times in s since the run's start, speeds in m/s."""

    directory: str
    cycle: int
    t_s: float
    mode: str
    run_mode: str
    verified: bool
    reason: str
    reason_recorded: bool
    path_s_m: float
    speed_mps: float
    path_speed: float | None            # σ' of the cycle (1 = as recorded), when known
    t_c_s: float
    hand_distance_m: float
    hand_fault: bool
    v_r_asked_mps: float
    u_asked_mps2: float
    inputs_from: str                    # "verification.csv" or "the replayed cycle"
    f_tra_N: float
    f_qs_N: float
    f_tra_lim_N: float
    f_qs_lim_N: float
    f_tra_terms: ForceTerms | None
    f_qs_terms: ForceTerms | None
    max_path_speed: float | None        # highest σ' found verified here; None: not even at rest
    max_flange_speed_mps: float | None
    speed_grid: int = SPEED_GRID
    reproduced: bool | None = None      # the replay gave the recorded row (forces, verdict, reason)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("f_tra_terms", "f_qs_terms")}
        d["reason_meaning"] = meaning(self.reason)
        d["f_tra_terms"] = self.f_tra_terms.to_dict() if self.f_tra_terms else None
        d["f_qs_terms"] = self.f_qs_terms.to_dict() if self.f_qs_terms else None
        return d

    def lines(self) -> list[str]:
        """The explanation for people, a few short lines."""
        f = _fmt
        verdict = "verified" if self.verified else "NOT verified"
        out = [f"cycle {self.cycle} at t = {self.t_s:.3f} s ({self.run_mode}, mode {self.mode}): {verdict}, "
               f"reason {self.reason}{'' if self.reason_recorded else ' (derived: no reason column)'}"
               f" — {meaning(self.reason)}",
               f"path {self.path_s_m:.3f} m, flange speed {self.speed_mps:.3f} m/s"
               + (f" (path speed {self.path_speed:.2f} of the recorded)" if self.path_speed is not None else ""),
               ("possible contact: none during the maneuver" if not math.isfinite(self.t_c_s) else
                f"possible contact from t_c = {self.t_c_s:.3f} s ({1e3 * (self.t_c_s - self.t_s):.0f} ms after t_k)")
               + ("; hand distance " + (f"{self.hand_distance_m:.3f} m" if math.isfinite(self.hand_distance_m)
                                        else "unknown (no tracking or a hand-track fault)"))
               + ("; hand-track fault: verified as without tracking" if self.hand_fault else "")]
        if math.isfinite(self.v_r_asked_mps):
            out.append(f"asked: robot speed up to {self.v_r_asked_mps:.3f} m/s, input up to {self.u_asked_mps2:.2f} m/s² "
                       f"({self.inputs_from})")
            for name, ft, lim in (("f_tra", self.f_tra_terms, self.f_tra_lim_N), ("f_qs", self.f_qs_terms, self.f_qs_lim_N)):
                if ft is None:
                    continue
                sh = ft.shares
                out.append(f"{name} = {ft.total_N:.1f} N (limit {lim:g} N): "
                           + ", ".join(f"{TERM_NAMES[k]} {f(ft.terms_N[k])} N ({100 * sh[k]:.0f} %)" for k in TERMS
                                       if name == "f_tra" or k != "hand_speed"))
        else:
            out.append("no force bound was computed for this cycle"
                       + (" (the hand cannot reach the robot)" if not math.isfinite(self.t_c_s) else ""))
        if self.max_path_speed is None:
            out.append("highest path speed verified here: none, not even at rest (the bound at standstill "
                       "is over a limit)")
        elif self.max_path_speed >= 1.0:
            out.append(f"highest path speed verified here: the recorded speed (1.00; flange {self.max_flange_speed_mps:.3f} m/s)")
        else:
            out.append(f"highest path speed verified here: {self.max_path_speed:.3f} of the recorded "
                       f"(flange {f(self.max_flange_speed_mps, 3)} m/s; one cycle at that speed, then the fail-safe)")
        out.extend(self.notes)
        return out


def _fmt(x: float | None, digits: int = 1) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def read_run(directory: Path) -> tuple[pd.DataFrame, dict]:
    """verification.csv and summary.json of a verify-trajectory output directory."""
    csv, js = directory / "verification.csv", directory / "summary.json"
    if not directory.is_dir():
        raise InputError(f"{directory}: " + ("not a directory" if directory.exists() else "no such directory"))
    for p in (csv, js):
        if not p.is_file():
            raise InputError(f"{p}: no such file (not a verify-trajectory output directory?)")
    try:
        summary = json.loads(js.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{js}: not readable JSON ({exc})") from None
    if not isinstance(summary, dict):
        raise InputError(f"{js}: not a verify-trajectory summary (a JSON object)")
    try:
        df = pd.read_csv(csv)
    except (OSError, ValueError) as exc:
        raise InputError(f"{csv}: not readable ({exc})") from None
    for col in ("t", "mode", "verified", "f_tra_pred", "f_qs_pred", "t_c", "speed_mps", "path_s"):
        if col not in df.columns:
            raise InputError(f"{csv}: no column {col!r} (not a verify-trajectory table?)")
    if not len(df):
        raise InputError(f"{csv}: no cycles")
    return df, summary


def pick_cycle(df: pd.DataFrame, cycle_s: float, t: float | None, cycle: int | None) -> int:
    """Row index of the cycle asked for: ``cycle`` (0-based), or the cycle [t_k, t_k + cycle_s) holding ``t``."""
    if (t is None) == (cycle is None):
        raise InputError("give either {option} or a cycle number, not both or neither", option="t")
    if cycle is not None:
        if not 0 <= cycle < len(df):
            raise InputError(f"{{option}}: cycle {cycle} is outside the run (0..{len(df) - 1})", option="cycle")
        return int(cycle)
    ts = df.t.to_numpy(dtype=float)
    assert t is not None
    if not math.isfinite(t) or t < ts[0] - 1e-9 or t >= ts[-1] + cycle_s:
        raise InputError(f"{{option}}: {t:g} s is outside the run ({ts[0]:g}..{ts[-1] + cycle_s:g} s)", option="t")
    return max(int(np.searchsorted(ts, t + 1e-9, side="right")) - 1, 0)


def _same(a: float, b: float) -> bool:
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.isfinite(a) == math.isfinite(b)
    return abs(a - b) <= REPRODUCE_RTOL * max(1.0, abs(b))


@dataclass
class Replayed:
    """The run's online verifier at the start of one cycle, and that cycle's decision."""

    ov: Any              # OnlineVerifier, after step(t_s)
    decision: Any        # Decision of the cycle
    t_s: float           # t_k on the replay's clock (the recording's, shifted to start at 0) [s]
    t_rel: float         # t_k since the run began [s]
    sig: float           # path point σ at t_k [s of the recording]
    sd: float            # path speed σ' at t_k


def replay(rb: Rebuilt, k: int) -> Replayed:
    """Drive the rebuilt verifier as ``loop.run`` drove it (``loop.cycles``, the one driver of both)
    up to and including cycle ``k`` (``tests/test_explain.py`` checks that the replayed rows are the run's)."""
    from ..verification.loop import cycles
    dt = rb.settings.cycle_s
    last = None
    for j, cycle in enumerate(cycles(rb.path, rb.verifier, rb.settings, k * dt)):
        last = cycle
        if j == k:
            break
    assert last is not None
    ov, d, _cpu = last
    # the state the cycle started from (``step`` keeps it until the next cycle)
    return Replayed(ov, d, k * dt, d.t_rel_s, float(ov._sig), float(ov._sd))


def max_verified_path_speed(rp: Replayed, dt: float) -> float | None:
    """Highest constant path speed σ' in [0, 1] found verified for the replayed cycle (its path point
    and hand state; see the module doc), or None when not even σ' = 0 is."""
    from ..verification.maneuver import _candidate
    ov = rp.ov

    def ok(s: float) -> bool:
        man = _candidate(ov.path, rp.t_rel, rp.sig, s, s, dt)
        return bool(ov.verifier.check(man, rp.t_s).verified)

    grid = np.linspace(0.0, 1.0, SPEED_GRID)
    good = [s for s in grid if ok(float(s))]
    if not good:
        return None
    lo = float(max(good))
    if lo >= 1.0:
        return 1.0
    hi = min(1.0, lo + float(grid[1]))
    for _ in range(SPEED_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def explain(directory: Path, t: float | None = None, cycle: int | None = None, traj: Path | None = None,
            human: Path | None = None) -> Explanation:
    """Explain one cycle of the verify-trajectory output in ``directory`` (see the module doc)."""
    df, summary = read_run(directory)
    where = str(directory / "summary.json")
    cycle_s = float(_need(summary, "limits.cycle_s", where))
    k = pick_cycle(df, cycle_s, t, cycle)
    row = df.iloc[k]
    reasons = cycle_reasons(df, summary)
    rb = rebuild(summary, where, traj, human)
    rp = replay(rb, k)
    d = rp.decision
    notes: list[str] = []
    reproduced = (_same(d.f_tra_N, float(row.f_tra_pred)) and _same(d.f_qs_N, float(row.f_qs_pred))
                  and bool(d.verified) == bool(row.verified)
                  and ("reason" not in df.columns or d.reason == str(row["reason"])))
    if not reproduced:
        notes.append(f"caution: the replayed run does not reproduce this cycle (f_tra {_fmt(d.f_tra_N)} N, "
                     f"{'verified' if d.verified else 'not verified'} now; {_fmt(float(row.f_tra_pred))} N, "
                     f"{'verified' if row.verified else 'not verified'} recorded): the recording, model or nmrf "
                     "changed since the run; the figures above are today's")
    if "v_r_asked" in df.columns:
        v_r, u, inputs_from = float(row.v_r_asked), float(row.u_asked), "verification.csv"
    else:
        v_r, u, inputs_from = d.v_r_mps, d.u_bar_mps2, "the replayed cycle"
    f_tra_terms = f_qs_terms = None
    if math.isfinite(v_r) and math.isfinite(u):
        f_tra_terms, f_qs_terms = force_terms(rb.verifier, v_r, u)
    s_max = max_verified_path_speed(rp, cycle_s)
    path = rb.path
    tool_speed = float(path.interp(path.tool_speed, rp.sig))
    hf = row.get("hand_fault", False)
    return Explanation(
        directory=str(directory), cycle=k, t_s=float(row.t), mode=str(row["mode"]), run_mode=str(summary.get("mode")),
        verified=bool(row.verified), reason=str(reasons.iloc[k]), reason_recorded=has_recorded_reasons(df),
        path_s_m=float(row.path_s), speed_mps=float(row.speed_mps), path_speed=rp.sd,
        t_c_s=float(row.t_c), hand_distance_m=float(row.get("hand_distance_m", math.nan)),
        hand_fault=bool(hf) if not isinstance(hf, str) else hf.strip().lower() not in ("", "false", "0", "none"),
        v_r_asked_mps=v_r, u_asked_mps2=u, inputs_from=inputs_from,
        f_tra_N=float(row.f_tra_pred), f_qs_N=float(row.f_qs_pred),
        f_tra_lim_N=rb.settings.f_tra_lim, f_qs_lim_N=rb.settings.f_qs_lim,
        f_tra_terms=f_tra_terms, f_qs_terms=f_qs_terms,
        max_path_speed=s_max, max_flange_speed_mps=None if s_max is None else s_max * tool_speed,
        reproduced=reproduced, notes=notes)
