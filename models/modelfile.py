"""The ``nmrf-model/1`` JSON file that every command exchanges.

Layout (SI units; either model section may be absent; unknown keys survive a round trip)::

    {"format": "nmrf-model/1",
     "robot": {"m_r": kg, "d_r": N·s/m, "k_r": N/m},
     "unconstrained": {"m_h": kg, "d_h": N·s/m, "k_h": N/m,
                       "W": {"lo": [4 values], "hi": [4 values]},   # on dz/dt: m/s, m/s², m/s, m/s²
                       "V": {"lo": N, "hi": N}, "horizon_s": s},
     "constrained":   {"d_h": ..., "k_h": ..., "W": {"lo": [2], "hi": [2]}, "V": {...}, "horizon_s": s},
     "fit": {...}}

Each section may carry ``"V_speed": {"lo": N·s/m, "hi": N·s/m}``: the slopes of nmrf's
speed-dependent widening of V (``models/collision.py``: V grows by lo·s below and hi·s above for
a closing speed s at contact). Missing means 0, the paper's model class; ``nmrf identify``
fits it unless told not to. A file with a non-zero V_speed is written as ``nmrf-model/2`` (same
layout): an older reader would take it for /1 and silently drop the term, computing bounds that
are too small; it refuses /2 instead. Both are read.

Each section may carry ``"k_s"`` [N/m]: the series spring of the standard-linear-solid (Zener)
contact class (``models/collision.py``); its W then has one entry more, the branch force f_M
(5 unconstrained, 3 constrained, the last in N/s). Without ``k_s`` a section is the paper's
Kelvin–Voigt class. A file with ``k_s`` in any section is written as ``nmrf-model/3``: a reader
that predates it would refuse W's extra entry at best, and at worst (a hand-trimmed W) compute
the Kelvin–Voigt model's bounds for a Zener model without a word; it refuses /3.

Each section may carry ``"validity"``: the domain of the training cases an identified model
was fitted on, ``{"n_cases": N, "v_r0_mps": [lo, hi], "v_h0_mps": [lo, hi], "u_mps2": [lo, hi]}``
(robot speed and hand speed at the onset, input over the horizon; ``v_h0_mps`` only for the
unconstrained kind). A model asked about conditions outside it is extrapolating, and the
commands that use it say so. The built-in ``paper`` model has none (Table I states none).

``fit.<kind>`` (written by ``nmrf identify``) records how the sets were found; its
``guaranteed_coverage`` is the stated lower bound on P(a new exchangeable collision conforms),
``guarantee`` says in words which bound it is and under what conditions, ``calibration`` names
the method (``split``: split conformal on a random half, ``cross-fit``: split conformal on recordings
the fit part has not seen with δ also covering the fit part's held-out scores; both state
k/(n_c + 1) >= 1 − α; see ``pipeline/stages/identify.py``). Readers repeat
a guarantee only for the sets it was made for (``pipeline/verification/domain.py``).

The built-in model ``paper`` is Table I of Liu & Althoff. Table I lists one number per
state for W; it is read as a constant disturbance (W.lo = W.hi), the shape an optimal
identification produces (a point W and a wide V). The box hull [-|w|, |w|] would be the
other reading; under it the constrained model's quasi-static bound exceeds the paper's
140 N limit even for a robot at standstill, so it cannot be what the authors verified with.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from nmrf import limits
from nmrf.conventions import STEP_S
from nmrf.errors import InputError
from nmrf.reach import check_substep_budget, steps_for
from nmrf.sets import Box, Interval

from .collision import (
    ConstrainedCollision,
    ConstrainedZener,
    RobotImpedance,
    SpeedTerm,
    UnconstrainedCollision,
    UnconstrainedZener,
)

FORMAT = "nmrf-model/1"
#: written instead when a section has a non-zero V_speed: a reader that predates the speed term
#: would keep V_speed as an unknown key of an nmrf-model/1 file and compute narrower bounds than
#: the model's, without a word; it refuses /2. Files without the term stay /1.
FORMAT_SPEED = "nmrf-model/2"
#: written when a section carries ``k_s`` (the Zener contact class, module doc), with or without V_speed
FORMAT_ZENER = "nmrf-model/3"
READABLE = (FORMAT, FORMAT_SPEED, FORMAT_ZENER)
BUILTIN = {"paper": "paper.json"}
MAX_MODEL_CHARS = 10_000_000      # a model file is a few kB; more is not a model


@dataclass(frozen=True)
class Validity:
    """Ranges of the training cases an identified model section was fitted on (SI units)."""

    n_cases: int
    v_r0_mps: tuple[float, float]
    u_mps2: tuple[float, float]
    v_h0_mps: tuple[float, float] | None = None     # unconstrained only

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"n_cases": self.n_cases, "v_r0_mps": list(self.v_r0_mps)}
        if self.v_h0_mps is not None:
            d["v_h0_mps"] = list(self.v_h0_mps)
        d["u_mps2"] = list(self.u_mps2)
        return d

    def outside(self, v_r0_mps: tuple[float, float], u_mps2: tuple[float, float],
                v_h0_mps: tuple[float, float] | None = None) -> list[str]:
        """Which of the asked ranges leave the training domain (names of the quantities)."""
        out = []
        for name, asked, have in (("v_r0_mps", v_r0_mps, self.v_r0_mps), ("u_mps2", u_mps2, self.u_mps2),
                                  ("v_h0_mps", v_h0_mps, self.v_h0_mps)):
            if asked is not None and have is not None and (asked[0] < have[0] or asked[1] > have[1]):
                out.append(name)
        return out


@dataclass
class ModelFile:
    robot: RobotImpedance
    unconstrained: UnconstrainedCollision | UnconstrainedZener | None = None
    constrained: ConstrainedCollision | ConstrainedZener | None = None
    fit: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)   # the raw document, for keys nmrf does not know
    source: str = "<memory>"
    validity: dict[str, Validity] = field(default_factory=dict)   # per kind, where known

    def section(self, kind: str):
        model = {"unconstrained": self.unconstrained, "constrained": self.constrained}.get(kind)
        if kind not in ("unconstrained", "constrained"):
            raise InputError(f"unknown collision kind {kind!r} (expected unconstrained or constrained)")
        if model is None:
            raise InputError(f"{self.source}: the model has no {kind!r} section")
        return model

    def to_dict(self) -> dict:
        doc = copy.deepcopy(self.extra)
        speed = any(m is not None and not m.V_speed.is_zero for m in (self.unconstrained, self.constrained))
        zener = any(m is not None and m.contact == "zener" for m in (self.unconstrained, self.constrained))
        doc["format"] = FORMAT_ZENER if zener else (FORMAT_SPEED if speed else FORMAT)
        robot: dict = doc["robot"] if isinstance(doc.get("robot"), dict) else {}
        robot.update({"m_r": self.robot.m_r, "d_r": self.robot.d_r, "k_r": self.robot.k_r})
        doc["robot"] = robot
        for kind, model in (("unconstrained", self.unconstrained), ("constrained", self.constrained)):
            if model is None:
                doc.pop(kind, None)
                continue
            sec: dict = doc[kind] if isinstance(doc.get(kind), dict) else {}
            if isinstance(model, (UnconstrainedCollision, UnconstrainedZener)):
                sec["m_h"] = model.m_h
            if isinstance(model, (UnconstrainedZener, ConstrainedZener)):
                sec["k_s"] = model.k_s
            else:
                sec.pop("k_s", None)
            sec.update({"d_h": model.d_h, "k_h": model.k_h,
                        "W": {**(sec.get("W") or {}), "lo": model.W.lo.tolist(), "hi": model.W.hi.tolist()},
                        "V": {**(sec.get("V") or {}), "lo": model.V.lo, "hi": model.V.hi},
                        "horizon_s": model.horizon_s})
            if model.V_speed.is_zero:
                sec.pop("V_speed", None)
            else:
                sec["V_speed"] = {**(sec.get("V_speed") or {}), "lo": model.V_speed.lo, "hi": model.V_speed.hi}
            if kind in self.validity:
                sec["validity"] = self.validity[kind].to_dict()
            else:
                sec.pop("validity", None)
            doc[kind] = sec
        doc["fit"] = self.fit
        return doc

    def dumps(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    def save(self, path: str | Path) -> None:
        """Write atomically: a half-written model file must never look complete."""
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        tmp.write_text(self.dumps())
        tmp.replace(path)


def _get(d: dict, key: str, where: str):
    if not isinstance(d, dict) or key not in d:
        raise InputError(f"{where}: missing key {key!r}")
    return d[key]


def _num(d: dict, key: str, where: str) -> float:
    value = _get(d, key, where)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: {key!r} must be a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise InputError(f"{where}: {key!r} must be finite, got {value!r}")
    return float(value)


def _vector(d: dict, key: str, n: int, where: str) -> list[float]:
    value = _get(d, key, where)
    if not isinstance(value, list) or len(value) != n:
        raise InputError(f"{where}: {key!r} must be a list of {n} numbers")
    return [_num({"x": x}, "x", f"{where}.{key}") for x in value]


def _sets(sec: dict, n: int, where: str, force_states: int = 0) -> tuple[Box, Interval]:
    """W (n entries; the last ``force_states`` act on force states, in N/s) and V [N]."""
    W = _get(sec, "W", where)
    V = _get(sec, "V", where)
    w_lo, w_hi = _vector(W, "lo", n, f"{where}.W"), _vector(W, "hi", n, f"{where}.W")
    for end, values in (("lo", w_lo), ("hi", w_hi)):
        for i, x in enumerate(values):
            if i >= n - force_states:
                limits.check_magnitude(f"W.{end}[{i}]", x, limits.MAX_W_FORCE_RATE_NPS, "N/s", where)
            else:
                limits.check_magnitude(f"W.{end}[{i}]", x, limits.MAX_W, "m/s or m/s²", where)
    v_lo, v_hi = _num(V, "lo", f"{where}.V"), _num(V, "hi", f"{where}.V")
    for end, x in (("lo", v_lo), ("hi", v_hi)):
        limits.check_magnitude(f"V.{end}", x, limits.MAX_FORCE_N, "N", where)
    return Box(w_lo, w_hi, what=f"{where}.W"), Interval(v_lo, v_hi, what=f"{where}.V")


def _speed(sec: dict, where: str) -> SpeedTerm:
    g = sec.get("V_speed")
    if g is None:
        return SpeedTerm()
    where = f"{where}.V_speed"
    try:
        return SpeedTerm(_num(g, "lo", where), _num(g, "hi", where))     # checks the range
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def _param(sec: dict, key: str, where: str) -> float:
    """A physical parameter, checked against ``nmrf.limits`` with the file, section and key named."""
    return limits.check_parameter(key, _num(sec, key, where), where)


def _horizon(sec: dict, kind: str, where: str) -> float:
    """Required, plausible, and a whole number of the engine's steps: every command computes the
    bounds on that grid, and a horizon cut to fewer steps would be the unsafe direction."""
    h = limits.check_horizon(_num(sec, "horizon_s", where), where, min_s=STEP_S)
    try:
        steps_for(h, STEP_S)
    except InputError as exc:
        raise InputError(f"{where}: 'horizon_s' {h:g} s: {exc} (the bounds are computed in whole steps "
                         f"of {STEP_S:g} s)") from None
    return h


def _fits(model, where: str) -> None:
    """Refuse a section whose reach tables (at the engine's step, over its own horizon) cannot
    fit in memory, before any command starts computing with it."""
    try:
        check_substep_budget(model.system(), STEP_S, max(1, math.ceil(model.horizon_s / STEP_S - 1e-9)))
    except InputError as exc:
        keys = ", ".join(model.params)
        raise InputError(f"{where}: too stiff for its horizon_s {model.horizon_s:g} s (robot m_r, d_r, k_r; "
                         f"{keys}): {exc}") from None


def _pair(d: dict, key: str, where: str) -> tuple[float, float]:
    lo, hi = _vector(d, key, 2, where)
    if lo > hi:
        raise InputError(f"{where}: {key!r} has lo {lo:g} > hi {hi:g}")
    return lo, hi


def _validity(sec: dict, kind: str, where: str) -> Validity | None:
    v = sec.get("validity")
    if v is None:
        return None
    where = f"{where}.validity"
    n = _get(v, "n_cases", where)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise InputError(f"{where}: 'n_cases' must be a whole number >= 0, got {n!r}")
    return Validity(n, _pair(v, "v_r0_mps", where), _pair(v, "u_mps2", where),
                    _pair(v, "v_h0_mps", where) if kind == "unconstrained" else None)


def _has_k_s(sec: dict) -> bool:
    """Is the section of the Zener contact class (``k_s`` present; absent: the paper's class)?"""
    return isinstance(sec, dict) and "k_s" in sec


def _zener_tag(sec: dict, fmt: str, where: str) -> None:
    """A section with ``k_s`` under an older tag was not written by nmrf: a reader of that tag
    would have ignored k_s, so which model was meant cannot be known."""
    if _has_k_s(sec) and fmt != FORMAT_ZENER:
        raise InputError(f"{where}: 'k_s' (Zener contact) needs 'format' {FORMAT_ZENER!r}, the file says {fmt!r}")


# ---- the one validator of model files, used by every command (through ``from_dict``/``load``)
#
# Table-driven so that a new field is one row: each section lists its keys with the reader that
# checks them (against nmrf.limits) and returns the value; a reader may be optional (absent keys
# give its default). ``_SECTIONS`` builds the model from the values read. Unknown keys are kept
# (round trip), never interpreted.

Reader = Any      # (section dict, key, where, kind) -> value


def _r_param(sec, key, where, kind):
    return _param(sec, key, where)


def _r_sets(n: int):
    def read(sec, key, where, kind):
        k = int(_has_k_s(sec))
        return _sets(sec, n + k, where, force_states=k)    # the Zener contact's branch force: one state more
    return read


def _r_horizon(sec, key, where, kind):
    return _horizon(sec, kind, where)


def _r_speed(sec, key, where, kind):
    return _speed(sec, where)


def _r_validity(sec, key, where, kind):
    return _validity(sec, kind, where)


#: per section: key -> (reader, required). "W" also reads "V" (one reader for the pair of sets).
_FIELDS: dict[str, dict[str, tuple[Reader, bool]]] = {
    "robot": {"m_r": (_r_param, True), "d_r": (_r_param, True), "k_r": (_r_param, True)},
    "unconstrained": {"m_h": (_r_param, True), "d_h": (_r_param, True), "k_h": (_r_param, True),
                      "k_s": (_r_param, False), "W": (_r_sets(4), True), "horizon_s": (_r_horizon, True),
                      "V_speed": (_r_speed, False), "validity": (_r_validity, False)},
    "constrained": {"d_h": (_r_param, True), "k_h": (_r_param, True), "k_s": (_r_param, False),
                    "W": (_r_sets(2), True), "horizon_s": (_r_horizon, True),
                    "V_speed": (_r_speed, False), "validity": (_r_validity, False)},
}


def _read_section(sec: Any, kind: str, where: str) -> dict[str, Any]:
    if not isinstance(sec, dict):
        raise InputError(f"{where}: must be a JSON object")
    out: dict[str, Any] = {}
    for key, (reader, required) in _FIELDS[kind].items():
        if key not in sec or sec[key] is None:
            if required:
                raise InputError(f"{where}: missing key {key!r}")
            if key == "V_speed":
                out[key] = SpeedTerm()
            continue
        out[key] = reader(sec, key, where, kind)
    return out


def _build(kind: str, robot: RobotImpedance, v: dict[str, Any]):
    W, V = v["W"]
    if kind == "unconstrained" and "k_s" in v:
        return UnconstrainedZener(robot, v["m_h"], v["d_h"], v["k_h"], v["k_s"], W, V, v["horizon_s"], v["V_speed"])
    if "k_s" in v:
        return ConstrainedZener(robot, v["d_h"], v["k_h"], v["k_s"], W, V, v["horizon_s"], v["V_speed"])
    if kind == "unconstrained":
        return UnconstrainedCollision(robot, v["m_h"], v["d_h"], v["k_h"], W, V, v["horizon_s"], v["V_speed"])
    return ConstrainedCollision(robot, v["d_h"], v["k_h"], W, V, v["horizon_s"], v["V_speed"])


def from_dict(doc: Any, source: str = "<memory>") -> ModelFile:
    """The model of ``doc``, or one InputError naming ``source``, the section and the key."""
    if not isinstance(doc, dict):
        raise InputError(f"{source}: expected a JSON object")
    fmt = doc.get("format")
    if fmt not in READABLE:
        raise InputError(f"{source}: 'format' must be {FORMAT!r} (or {FORMAT_SPEED!r} with V_speed, {FORMAT_ZENER!r} "
                         f"with k_s), got {fmt!r}")
    try:
        r = _read_section(_get(doc, "robot", source), "robot", f"{source}: robot")
        robot = RobotImpedance(r["m_r"], r["d_r"], r["k_r"])
        models: dict[str, Any] = {}
        validity: dict[str, Validity] = {}
        for kind in ("unconstrained", "constrained"):
            if doc.get(kind) is None:
                continue
            where = f"{source}: {kind}"
            _zener_tag(doc[kind], fmt, where)
            v = _read_section(doc[kind], kind, where)
            if fmt == FORMAT and not v["V_speed"].is_zero:
                raise InputError(f"{where}: a non-zero 'V_speed' needs 'format' {FORMAT_SPEED!r} ({FORMAT!r} "
                                 "means the paper's model class, without the speed term)")
            models[kind] = _build(kind, robot, v)
            _fits(models[kind], where)
            if v.get("validity") is not None:
                validity[kind] = v["validity"]
    except InputError as exc:
        msg = str(exc)
        raise InputError(msg if msg.startswith(source) else f"{source}: {msg}") from None
    if not models:
        raise InputError(f"{source}: neither an 'unconstrained' nor a 'constrained' section")
    fit: dict = doc["fit"] if isinstance(doc.get("fit"), dict) else {}
    return ModelFile(robot, models.get("unconstrained"), models.get("constrained"), fit, copy.deepcopy(doc),
                     source, validity)


def load(name_or_path: str | Path) -> ModelFile:
    """A model by built-in name (``paper``) or from a JSON file."""
    name = str(name_or_path)
    if name in BUILTIN:
        text = resources.files("nmrf.models").joinpath("data", BUILTIN[name]).read_text()
        return from_dict(json.loads(text), source=name)
    path = Path(name)
    try:
        if path.exists() and not path.is_file():
            raise InputError(f"{name}: not a regular file, cannot be a model file")
        if path.exists() and path.stat().st_size > MAX_MODEL_CHARS:
            raise InputError(f"{name}: {path.stat().st_size} bytes is far too large for a model file "
                             f"(at most {MAX_MODEL_CHARS})")
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{name}: no such model file (or built-in model; known: {', '.join(BUILTIN)})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{name}: cannot read model file ({exc.__class__.__name__})") from None
    if len(text) > MAX_MODEL_CHARS:
        raise InputError(f"{name}: {len(text)} characters is far too large for a model file "
                         f"(at most {MAX_MODEL_CHARS})")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{name}: malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise InputError(f"{name}: JSON nested too deeply to be a model file") from None
    except ValueError as exc:         # e.g. an integer of more than 4300 digits
        raise InputError(f"{name}: a number in the model file cannot be read ({' '.join(str(exc).split())[:120]})") from None
    return from_dict(doc, source=name)
