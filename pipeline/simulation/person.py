"""A person working beside the arm, and the tissue truth of their hand, for the closed-loop simulation.

Why a person model of its own: the closed loop must show what the verified controller does with a
person present, so the hand has to come from somewhere the controller cannot see into. The person
does what a co-worker at a pick-and-place cell does -- works at a bench beside the workspace,
reaches into it, rests a hand on the robot's path, and now and then strikes the tool (the paper's
run 3 of Fig. 4) -- at random times, with hand speeds that keep to the occupancy's assumption
(never faster than ``V_HAND_LIMIT_MPS``, ISO 13855, or the lower ``v_hand_max`` an experiment
assumes) while the hand moves freely.

The hand is a kinematic point while it moves freely (its intended motion). In contact it becomes
the collision simulator's hand (``sessions._integrate``): a mass on a forearm spring-damper whose
anchor keeps the pre-contact velocity and, after a human reaction time, pulls the hand back
(``Reflex``). The tissue between hand and tool is the simulator's Hunt–Crossley law; its
parameters are drawn per episode from ``TISSUE_DEFAULTS`` -- the ranges the collision simulator
draws from, so that a model identified from ``nmrf simulate --kind unconstrained/constrained``
recordings belongs to this truth -- or from a ``--tissue`` JSON file that overrides them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from nmrf.conventions import V_HAND_MAX_MPS_DEFAULT
from nmrf.errors import InputError

from .sessions import HAND_RANGES, HC_FADE_M, HC_REF_DEPTH_M, TISSUE_RANGES_UNCONSTRAINED

#: ISO 13855: the occupancy's hand speed, the person's default bound (``Person``'s ``v_hand_max``)
V_HAND_LIMIT_MPS = V_HAND_MAX_MPS_DEFAULT
#: closing speed the person aims at, relative to the tool [m/s]; the upper end is the person's
#: ``v_hand_max`` when that is lower
STRIKE_CLOSING_MPS = (0.2, 2.0)
FREE_PEAK_FACTOR = 1.5           # a free-motion leg's peak speed is this × its mean (the cubic)
FREE_MEAN_SPEED_MPS = (0.4, 1.0)  # mean speeds of free-motion legs at the default bound (peak 1.5 m/s)
#: defaults of the tissue truth: the collision simulator's unconstrained tissue plus its hand (one home: sessions)
TISSUE_DEFAULTS: dict[str, tuple[float, float]] = {**TISSUE_RANGES_UNCONSTRAINED, **HAND_RANGES}
#: what a hand can physically be; a --tissue value outside is refused as absurd (not clipped)
TISSUE_PLAUSIBLE: dict[str, tuple[float, float]] = {
    "k_eq_N_per_m_at_3mm": (1e3, 1e7),
    "exponent": (1.0, 2.5),
    "hc_damping_s_per_m": (0.0, 10.0),
    "viscous_damping_Ns_per_m": (0.0, 2000.0),
    "hand_mass_kg": (0.05, 5.0),
    "hand_radius_m": (0.01, 0.15),
    "arm_stiffness_N_per_m": (0.0, 5000.0),
    "arm_damping_Ns_per_m": (0.0, 500.0),
    "reaction_time_s": (0.02, 1.0),
    "retreat_speed_rel_mps": (0.01, 2.0),
}


@dataclass(frozen=True)
class TissueTruth:
    """Ranges [lo, hi] of every tissue and hand parameter; a fixed value has lo == hi."""

    ranges: tuple[tuple[str, float, float], ...]
    source: str = "defaults"

    def draw(self, rng: np.random.Generator) -> dict[str, float]:
        return {k: (lo if lo == hi else float(rng.uniform(lo, hi))) for k, lo, hi in self.ranges}

    def as_dict(self) -> dict:
        return {k: ([lo, hi] if lo != hi else lo) for k, lo, hi in self.ranges}


def default_tissue() -> TissueTruth:
    return TissueTruth(tuple((k, float(lo), float(hi)) for k, (lo, hi) in TISSUE_DEFAULTS.items()))


def tissue_from_dict(doc, source: str) -> TissueTruth:
    """The defaults with the entries of ``doc`` overriding them (a number, or [lo, hi])."""
    if not isinstance(doc, dict):
        raise InputError(f"{source}: expected a JSON object of tissue parameters, got {type(doc).__name__}")
    unknown = sorted(set(doc) - set(TISSUE_DEFAULTS))
    if unknown:
        raise InputError(f"{source}: unknown tissue parameter {unknown[0]!r} (known: {', '.join(TISSUE_DEFAULTS)})")
    out = []
    for key, (lo, hi) in TISSUE_DEFAULTS.items():
        if key in doc:
            v = doc[key]
            vals = v if isinstance(v, list) else [v]
            if (len(vals) not in (1, 2) or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in vals)):
                raise InputError(f"{source}: {key} must be a number or [lo, hi], got {json.dumps(v)}")
            lo, hi = float(vals[0]), float(vals[-1])
            plo, phi = TISSUE_PLAUSIBLE[key]
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise InputError(f"{source}: {key} must be finite with lo <= hi, got {json.dumps(v)}")
            if lo < plo or hi > phi:
                raise InputError(f"{source}: {key} = {json.dumps(v)} is outside what a human hand can be "
                                 f"({plo:g}..{phi:g})")
        out.append((key, float(lo), float(hi)))
    return TissueTruth(tuple(out), source)


def load_tissue(path: Path | None) -> TissueTruth:
    if path is None:
        return default_tissue()
    if not path.is_file():
        raise InputError(f"{path}: " + ("not a regular file" if path.exists() else "no such file"))
    try:
        doc = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a JSON file ({exc})") from None
    return tissue_from_dict(doc, str(path))


def hunt_crossley(delta: float, ddot: float, t: dict) -> float:
    """Contact force [N] at compression delta [m] and its rate [m/s] (the collision simulator's law,
    F = k δ^p (1 + c δ') + b min(1, δ / 0.5 mm) δ', force only in compression)."""
    if delta <= 0.0:
        return 0.0
    p = t["exponent"]
    k = t["k_eq_N_per_m_at_3mm"] * HC_REF_DEPTH_M ** (1.0 - p)
    f = k * delta ** p * (1.0 + t["hc_damping_s_per_m"] * ddot) + t["viscous_damping_Ns_per_m"] * min(1.0, delta / HC_FADE_M) * ddot
    return f if f > 0.0 else 0.0


# ---------------------------------------------------------------- the person's intended motion
@dataclass
class Workspace:
    """Cylinder coordinates of the tool's swept path about the base z axis: radius [m], height [m],
    angle range [rad]; the person stands outside it at ``person_phi`` [rad]."""

    r_path: float
    z_path: float
    phi_lo: float
    phi_hi: float


def _cyl(r, phi, z):
    return np.array([r * math.cos(phi), r * math.sin(phi), z])


class Person:
    """The intended hand motion, planned one activity at a time from the tool's current state.

    Activities: ``bench`` (work beside the workspace), ``reach`` (into the workspace and back),
    ``rest`` (the hand held on the tool's path), ``strike`` (homing on the tool at a chosen closing
    speed). Free motion between points is a cubic with zero end speeds whose peak speed (1.5 × the
    mean) stays below ``v_hand_max``; the hand never moves faster than ``v_hand_max`` [m/s] of its own
    accord (default ``V_HAND_LIMIT_MPS``, ISO 13855). A lower bound is an assumption about the person
    (a slower co-worker, or one told to move slowly near the robot) that the controller is then
    given as its own ``v_hand_max``; with the default the draws are those of the ISO person."""

    WEIGHTS: ClassVar[dict[str, float]] = {"bench": 0.3, "reach": 0.25, "rest": 0.15, "strike": 0.3}

    def __init__(self, rng: np.random.Generator, ws: Workspace, v_hand_max: float = V_HAND_LIMIT_MPS):
        self.rng, self.ws = rng, ws
        self.v_hand_max = float(v_hand_max)
        # free legs: mean speeds scaled down so that the peak stays within the bound (1 at the default)
        self._leg_scale = min(1.0, self.v_hand_max / (FREE_PEAK_FACTOR * FREE_MEAN_SPEED_MPS[1]))
        self._strike = (STRIKE_CLOSING_MPS[0], min(STRIKE_CLOSING_MPS[1], self.v_hand_max))
        self.phi = float(rng.uniform(ws.phi_lo + 0.25 * (ws.phi_hi - ws.phi_lo), ws.phi_lo + 0.75 * (ws.phi_hi - ws.phi_lo)))
        self.bench = _cyl(ws.r_path + float(rng.uniform(0.35, 0.5)), self.phi, ws.z_path + float(rng.uniform(-0.05, 0.05)))
        self.p = self.bench.copy()
        self.v = np.zeros(3)
        self.activity = "bench"
        self.t_until = float(rng.uniform(0.5, 2.0))
        self.moves: list[tuple[float, float, np.ndarray, np.ndarray]] = []   # (t0, t1, p0, p1) legs
        self.strike_speed = 0.0
        self.strike_deadline = 0.0
        self.log: list[dict] = [{"t_s": 0.0, "activity": "bench"}]

    # free-motion legs
    def _leg(self, t0: float, p0: np.ndarray, p1: np.ndarray) -> float:
        d = float(np.linalg.norm(p1 - p0))
        v_mean = float(self.rng.uniform(*FREE_MEAN_SPEED_MPS)) * self._leg_scale   # peak 1.5 × mean
        T = max(0.25, d / v_mean)
        self.moves.append((t0, t0 + T, p0.copy(), p1.copy()))
        return t0 + T

    def _free(self, t: float):
        while self.moves and t >= self.moves[0][1]:
            self.p = self.moves[0][3].copy()
            self.moves.pop(0)
        if not self.moves:
            return self.p.copy(), np.zeros(3)
        t0, t1, p0, p1 = self.moves[0]
        if t < t0:
            return p0.copy(), np.zeros(3)
        s = (t - t0) / (t1 - t0)
        h = 3 * s * s - 2 * s ** 3
        dh = (6 * s - 6 * s * s) / (t1 - t0)
        return p0 + h * (p1 - p0), dh * (p1 - p0)

    def _next(self, t: float, x_tool: np.ndarray, v_tool: np.ndarray) -> None:
        names = list(self.WEIGHTS)
        w = np.array([self.WEIGHTS[n] for n in names])
        act = names[int(self.rng.choice(len(names), p=w / w.sum()))]
        ws, rng = self.ws, self.rng
        self.moves.clear()
        if act == "bench":
            t1 = self._leg(t, self.p, self.bench)
            self.t_until = t1 + float(rng.uniform(0.5, 2.0))
        elif act == "reach":
            # a point in the workspace near the path, beside the person: in and out again
            target = _cyl(ws.r_path + float(rng.uniform(-0.15, 0.15)), self.phi + float(rng.uniform(-0.35, 0.35)),
                          ws.z_path + float(rng.uniform(-0.1, 0.15)))
            t1 = self._leg(t, self.p, target)
            t2 = t1 + float(rng.uniform(0.3, 1.0))
            self.moves.append((t1, t2, target.copy(), target.copy()))
            self.t_until = self._leg(t2, target, self.bench)
        elif act == "rest":
            # the hand held on the tool's path (its centre on the path's circle, at the tool's height)
            phi = float(np.clip(self.phi + rng.uniform(-0.3, 0.3), ws.phi_lo, ws.phi_hi))
            target = _cyl(ws.r_path, phi, ws.z_path)
            t1 = self._leg(t, self.p, target)
            t2 = t1 + float(rng.uniform(1.0, 3.0))
            self.moves.append((t1, t2, target.copy(), target.copy()))
            self.t_until = self._leg(t2, target, self.bench)
        else:
            self.strike_speed = float(rng.uniform(*self._strike))
            self.strike_deadline = t + 1.5
            self.t_until = math.inf
        self.activity = act
        self.log.append({"t_s": round(t, 6), "activity": act}
                        | ({"closing_speed_aim_mps": self.strike_speed} if act == "strike" else {}))

    def intended(self, t: float, dt: float, x_tool: np.ndarray, v_tool: np.ndarray):
        """(position, velocity) of the hand centre [m, m/s] at t, the tool's centre and velocity given."""
        if self.activity == "strike":
            if t >= self.strike_deadline:          # missed (the tool ran away): back to the bench
                self.activity = "bench"
                self.t_until = self._leg(t, self.p, self.bench) + float(self.rng.uniform(0.5, 2.0))
                self.log.append({"t_s": round(t, 6), "activity": "bench", "after": "missed strike"})
            else:
                u = x_tool - self.p
                u /= max(float(np.linalg.norm(u)), 1e-9)
                v = v_tool + self.strike_speed * u
                n = float(np.linalg.norm(v))
                if n > self.v_hand_max:
                    v *= self.v_hand_max / n
                # a hand accelerates within ~50 ms, not instantly
                a = min(1.0, dt / 0.05)
                self.v = (1 - a) * self.v + a * v
                self.p = self.p + self.v * dt
                return self.p.copy(), self.v.copy()
        if t >= self.t_until:
            self._next(t, x_tool, v_tool)
            return self.intended(t, dt, x_tool, v_tool)
        p, v = self._free(t)
        self.p, self.v = p, v
        return p, v

    def after_contact(self, t: float, p: np.ndarray, v: np.ndarray) -> None:
        """The hand is free again after a contact (at p, moving at v): back to the bench."""
        self.p = p.copy()
        self.moves.clear()
        self.activity = "bench"
        # from where the reflex left the hand; its speed is bled off over the first leg
        self.t_until = self._leg(t, self.p, self.bench) + float(self.rng.uniform(0.5, 2.0))
        self.log.append({"t_s": round(t, 6), "activity": "bench", "after": "contact"})
