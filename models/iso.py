"""ISO/TS 15066 Annex A body model and force limits, shipped as data (models/data/iso_ts_15066.json)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

from nmrf.errors import InputError

DEFAULT_REGION = "hands_fingers"
# LWA 4P: about 12 kg of moving arm (manufacturer's data); ISO/TS 15066 A.3: m_R = M/2 + m_L
LWA4P_MOVING_MASS_KG = 12.0


@lru_cache(maxsize=1)
def _data() -> dict:
    return json.loads(resources.files("nmrf.models").joinpath("data", "iso_ts_15066.json").read_text())


def regions() -> dict:
    return _data()["regions"]


def transient_factor() -> float:
    """Transient limits (force and pressure) are this multiple of the quasi-static ones."""
    return float(_data()["transient_factor"])


def source() -> str:
    return str(_data()["source"])


@dataclass(frozen=True)
class BodyRegion:
    key: str
    name: str
    f_qs_lim: float          # N
    f_tra_lim: float         # N (0 where no transient contact is permitted)
    k: float                 # N/m, effective spring constant
    m_h: float               # kg, effective mass

    def pfl_speed(self, robot_moving_mass: float = LWA4P_MOVING_MASS_KG, payload: float = 0.0) -> dict:
        """Power-and-force-limiting speed of the Annex A energy model: v = F / sqrt(mu k)."""
        m_r = robot_moving_mass / 2.0 + payload
        mu = 1.0 / (1.0 / self.m_h + 1.0 / m_r)
        f = self.f_tra_lim if self.f_tra_lim > 0 else self.f_qs_lim
        return {"body_region": self.key, "F_N": f, "k_N_per_m": self.k, "m_H_kg": self.m_h,
                "robot_effective_mass_kg": m_r, "reduced_mass_kg": mu, "v_max_mps": f / math.sqrt(mu * self.k),
                "formula": "v = F / sqrt(mu k), mu = (1/m_H + 1/m_R)^-1, m_R = M/2 + m_L"}


def body_region(key: str) -> BodyRegion:
    reg = regions()
    if key not in reg:
        raise InputError(f"{{option}}: unknown region {key!r} (known: {', '.join(reg)})", option="body_region")
    r = reg[key]
    factor = _data()["transient_factor"]
    f_tra = factor * r["force_qs_N"] if r["transient_contact_allowed"] else 0.0
    return BodyRegion(key, r["name"], float(r["force_qs_N"]), float(f_tra), 1000.0 * r["K_N_per_mm"], float(r["m_H_kg"]))
