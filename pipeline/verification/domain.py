"""Did the online verification ask the force models about conditions they were never fitted on?

An identified model is reachset conformant on its training cases, nothing more: a bound for a
robot speed, hand speed or input beyond the ranges it was fitted on is an extrapolation, and a
verdict resting on it must say so. The model file records that domain per collision kind
(``Validity``: the ranges of v_r0, v_h0 and u over the training cases); Table I of the paper
records none, so for the built-in ``paper`` model the answer is "unknown", not "inside".

What a cycle asks: the force bound of Alg. 1 is the reachable set from the box of initial
states z(0) with robot speeds in [-v_r, v_r] and hand speeds in [-v_h, v_h], under inputs in
[-u, u] (``SymmetricForceBound``), so those whole intervals are compared with the domain.
A robot speed of either sign belongs to it: the robot may move towards the hand or away from a
hand that strikes it. Cycles in which no contact is possible (no force bound was needed) ask
nothing.
"""

from __future__ import annotations

import math

import numpy as np

from nmrf.conventions import KINDS

UNKNOWN = "unknown"


def domain_report(model_file, rows: list[dict], v_hand: float) -> dict:
    """Per collision kind: the training domain and how many cycles asked the model outside it.

    ``rows`` are verification rows carrying ``v_r_asked`` [m/s] and ``u_asked`` [m/s²] (NaN when
    the cycle asked no force bound); ``v_hand`` [m/s] the hand speed of the force model."""
    asked = [(r["v_r_asked"], r["u_asked"]) for r in rows
             if math.isfinite(r.get("v_r_asked", math.nan)) and math.isfinite(r.get("u_asked", math.nan))]
    out: dict = {}
    for kind in KINDS:
        val = model_file.validity.get(kind)
        if val is None:
            out[kind] = UNKNOWN
            continue
        by_q: dict[str, int] = {}
        n_out = 0
        for v_r, u in asked:
            names = val.outside((-v_r, v_r), (-u, u), (-v_hand, v_hand) if kind == "unconstrained" else None)
            if names:
                n_out += 1
                for n in names:
                    by_q[n] = by_q.get(n, 0) + 1
        envelope = {"v_r0_mps": [-max((a[0] for a in asked), default=0.0), max((a[0] for a in asked), default=0.0)],
                    "u_mps2": [-max((a[1] for a in asked), default=0.0), max((a[1] for a in asked), default=0.0)]}
        if kind == "unconstrained":
            envelope["v_h0_mps"] = [-v_hand, v_hand]
        out[kind] = {"trained": val.to_dict(), "asked_envelope": envelope if asked else None,
                     "cycles_asked": len(asked), "cycles_outside": n_out, "outside_by_quantity": by_q}
    return out


def domain_line(report: dict) -> str:
    """One line for the console: where the model was extrapolating."""
    parts = []
    for kind in KINDS:
        r = report.get(kind)
        if r == UNKNOWN or r is None:
            parts.append(f"{kind} unknown (no training domain in the model file)")
        elif r["cycles_asked"] == 0:
            parts.append(f"{kind}: no cycle asked the model")
        else:
            names = ", ".join(sorted(r["outside_by_quantity"]))
            env = r["asked_envelope"]
            tr = r["trained"]
            detail = "; ".join(f"{q} asked {env[q][0]:.2f}..{env[q][1]:.2f}, trained {tr[q][0]:.2f}..{tr[q][1]:.2f}"
                               for q in sorted(r["outside_by_quantity"]) if q in env and q in tr)
            parts.append(f"{kind}: {r['cycles_outside']} of {r['cycles_asked']} cycles outside"
                         + (f" ({names}: {detail})" if names else ""))
    return "model domain: " + "; ".join(parts)


def _record_in_force(fit: dict) -> dict | None:
    """The fit record of the sets the file says are in force (``fit[kind][sets_in_force]``)."""
    name = fit.get("sets_in_force")
    rec = fit.get(name) if isinstance(name, str) else None
    return rec if isinstance(rec, dict) else None


def _same(a, b) -> bool:
    try:
        x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        return False
    return x.shape == y.shape and bool(np.all(np.abs(x - y) <= 1e-9 * (1.0 + np.abs(y))))


def _sets_match(m, rec: dict) -> bool:
    """Does the section carry the parameters and sets its fit record describes? A file edited by hand
    (V narrowed, a section pasted from another file) keeps the record, not the guarantee."""
    p, W, V = rec.get("params") or {}, rec.get("W") or {}, rec.get("V") or {}
    g = rec.get("V_speed") or {"lo": 0.0, "hi": 0.0}
    names = m.params          # the section's class: with k_s for the Zener contact
    try:
        return (all(_same(getattr(m, n), p[n]) for n in names) and _same(m.W.lo, W["lo"]) and _same(m.W.hi, W["hi"])
                and _same([m.V.lo, m.V.hi], [V["lo"], V["hi"]])
                and _same([m.V_speed.lo, m.V_speed.hi], [g["lo"], g["hi"]]))
    except (KeyError, TypeError, AttributeError):
        return False


def model_sets_report(model_file) -> dict:
    """Per collision kind: what the verdict assumes of the force model's sets — which fit is in
    force, its stated chance of holding on a new collision, and V with its growth in the closing
    speed (read with the largest closing speed a cycle allows, robot plus hand impact speed).
    A guarantee is only repeated when the section still carries the sets its fit record describes
    and the record states it as a probability. A kind the file has no section for (``identify
    --kind`` writes one) is not in the report: there are no sets to speak of."""
    out = {}
    for kind in KINDS:
        m = getattr(model_file, kind)
        if m is None:
            continue
        fit = model_file.fit.get(kind) if isinstance(model_file.fit.get(kind), dict) else {}
        in_force = fit.get("sets_in_force", "given (not fitted by nmrf identify)")
        gc = fit.get("guaranteed_coverage")
        guarantee = fit.get("guarantee", "none stated by the model file")
        if isinstance(gc, bool) or not isinstance(gc, (int, float)) or not 0.0 <= gc <= 1.0:
            gc = None
        if fit:
            rec = _record_in_force(fit)
            if rec is None or not _sets_match(m, rec):
                in_force = f"edited ({in_force!s:.40} in the fit record, but the section differs from it)"
                gc = None
                guarantee = ("none: the section's parameters or sets differ from those its fit record describes "
                             "(edited or combined by hand), so the record's guarantee does not apply")
        out[kind] = {
            "sets_in_force": in_force,
            "guaranteed_coverage": gc,
            "guarantee": guarantee,
            "V_N": [m.V.lo, m.V.hi],
            "V_speed_Nspm": [m.V_speed.lo, m.V_speed.hi],
            "closing_speed": ("V widens by V_speed x s, s the largest closing speed of the cycle's question "
                              "(robot speed plus hand impact speed; the robot speed for the constrained kind)"),
        }
    return out


def model_sets_line(report: dict, domain: dict | None = None) -> str:
    """One line: the guarantee each kind's sets carry, and where the run asked outside the domain it
    was measured on (there it says nothing)."""
    parts = []
    for kind, r in report.items():
        g = r["guaranteed_coverage"]
        txt = f"{kind} {r['sets_in_force']}" + (f", P(new collision conforms) >= {g:.3f}" if g is not None
                                                 else ", no coverage guarantee")
        d = (domain or {}).get(kind)
        if g is not None and isinstance(d, dict) and d.get("cycles_outside"):
            txt += f" (not for the {d['cycles_outside']} of {d['cycles_asked']} cycles asked outside its training domain)"
        parts.append(txt)
    return "model sets: " + "; ".join(parts)
