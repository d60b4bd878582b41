"""Coupled human–robot collision models (paper Sec. III-A), derived from first principles.

Robot (eq. 6, one Cartesian direction of the impedance-controlled end effector)::

    m_r (x_r'' - x_d'') + d_r (x_r' - x_d') + k_r (x_r - x_d) = f_ext,   f_ext = -f_coll

Collecting the desired-trajectory terms into the input of eq. 9,
``u = x_d'' + (d_r/m_r) x_d' + (k_r/m_r) x_d`` [m/s^2], gives

    x_r'' = u - (k_r/m_r) x_r - (d_r/m_r) x_r' - f_coll / m_r.

Unconstrained collision (eq. 2, skin glued to the end effector, x_sk = x_r): the hand is
a free mass pushed by the tissue spring–damper,

    f_coll = k_h (x_r - x_h) + d_h (x_r' - x_h'),   m_h x_h'' = f_coll,

so with z = [x_r, x_r', x_h, x_h']::

    A = [[0,                 1,                 0,        0       ],
         [-(k_r+k_h)/m_r,   -(d_r+d_h)/m_r,     k_h/m_r,  d_h/m_r ],
         [0,                 0,                 0,        1       ],
         [k_h/m_h,           d_h/m_h,          -k_h/m_h, -d_h/m_h ]]
    B = [0, 1, 0, 0],   C = [k_h, d_h, -k_h, -d_h].

The printed eq. 7 has the signs of row 2 wrong (+(k_r+k_h)/m_r, k_r/m_r) and divides row 4
by m_r instead of m_h; those matrices are not used anywhere here.

Constrained collision (eq. 3, the hand backed by a rigid table, x_h = 0)::

    f_coll = k_h x_r + d_h x_r',   z = [x_r, x_r']
    A = [[0, 1], [-(k_r+k_h)/m_r, -(d_r+d_h)/m_r]],   B = [0, 1],   C = [k_h, d_h].

Positive f is compression of the tissue: the robot moving in +x pushes into the hand.
The models add w in W (box on dz/dt) and v in V (interval on f) as in eqs. 7–11.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nmrf.models.statespace import StateSpace
from nmrf.conventions import STEP_S
from nmrf.errors import InputError
from nmrf.limits import check_horizon, check_parameter
from nmrf.sets import Box, Interval

KINDS = ("unconstrained", "constrained")


def _param(name: str, value: float) -> float:
    """A physical parameter within the plausible range of ``nmrf.limits`` (positive masses and
    stiffnesses, non-negative dampings), else an InputError naming it."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name!r} must be a number, got {value!r}") from None
    return check_parameter(name, value)


@dataclass(frozen=True)
class RobotImpedance:
    """Target impedance of the Cartesian controller: m_r [kg], d_r [N·s/m], k_r [N/m]."""

    m_r: float
    d_r: float
    k_r: float

    def __post_init__(self):
        object.__setattr__(self, "m_r", _param("m_r", self.m_r))
        object.__setattr__(self, "d_r", _param("d_r", self.d_r))
        object.__setattr__(self, "k_r", _param("k_r", self.k_r))

    def input(self, x_d, xd_dot, xd_ddot):
        """Eq. 9 along one direction: u [m/s^2] from x_d [m], its velocity and acceleration."""
        return (np.asarray(xd_ddot, dtype=float)
                + self.d_r / self.m_r * np.asarray(xd_dot, dtype=float)
                + self.k_r / self.m_r * np.asarray(x_d, dtype=float))


@dataclass(frozen=True)
class UnconstrainedCollision:
    """Free hand hit by the end effector. State [x_r, x_r', x_h, x_h'] in m and m/s."""

    robot: RobotImpedance
    m_h: float          # kg
    d_h: float          # N·s/m
    k_h: float          # N/m
    W: Box = field(default_factory=lambda: Box.zeros(4))          # on dz/dt: m/s, m/s², m/s, m/s²
    V: Interval = field(default_factory=lambda: Interval(0.0, 0.0))  # N
    horizon_s: float = 0.06
    kind: str = field(default="unconstrained", init=False)

    def __post_init__(self):
        object.__setattr__(self, "m_h", _param("m_h", self.m_h))
        object.__setattr__(self, "d_h", _param("d_h", self.d_h))
        object.__setattr__(self, "k_h", _param("k_h", self.k_h))
        object.__setattr__(self, "horizon_s", check_horizon(self.horizon_s, min_s=STEP_S))
        if self.W.dim != 4:
            raise InputError(f"unconstrained W must have 4 entries, got {self.W.dim}")

    def system(self) -> StateSpace:
        r = self.robot
        mr, dr, kr, mh, dh, kh = r.m_r, r.d_r, r.k_r, self.m_h, self.d_h, self.k_h
        A = [[0.0, 1.0, 0.0, 0.0],
             [-(kr + kh) / mr, -(dr + dh) / mr, kh / mr, dh / mr],
             [0.0, 0.0, 0.0, 1.0],
             [kh / mh, dh / mh, -kh / mh, -dh / mh]]
        return StateSpace(np.array(A), np.array([0.0, 1.0, 0.0, 0.0]), np.array([kh, dh, -kh, -dh]),
                          state_names=("x_r", "v_r", "x_h", "v_h"))

    def initial_set(self, robot_speed: Interval, hand_speed: Interval | None = None) -> Box:
        """Relaxed contact at the origin, uncertain robot and hand velocities [m/s]."""
        hs = hand_speed if hand_speed is not None else Interval(0.0, 0.0)
        return Box([0.0, robot_speed.lo, 0.0, hs.lo], [0.0, robot_speed.hi, 0.0, hs.hi])


@dataclass(frozen=True)
class ConstrainedCollision:
    """Hand clamped against a rigid table. State [x_r, x_r'] in m and m/s."""

    robot: RobotImpedance
    d_h: float          # N·s/m
    k_h: float          # N/m
    W: Box = field(default_factory=lambda: Box.zeros(2))          # on dz/dt: m/s, m/s²
    V: Interval = field(default_factory=lambda: Interval(0.0, 0.0))  # N
    horizon_s: float = 0.5
    kind: str = field(default="constrained", init=False)

    def __post_init__(self):
        object.__setattr__(self, "d_h", _param("d_h", self.d_h))
        object.__setattr__(self, "k_h", _param("k_h", self.k_h))
        object.__setattr__(self, "horizon_s", check_horizon(self.horizon_s, min_s=STEP_S))
        if self.W.dim != 2:
            raise InputError(f"constrained W must have 2 entries, got {self.W.dim}")

    def system(self) -> StateSpace:
        r = self.robot
        A = [[0.0, 1.0],
             [-(r.k_r + self.k_h) / r.m_r, -(r.d_r + self.d_h) / r.m_r]]
        return StateSpace(np.array(A), np.array([0.0, 1.0]), np.array([self.k_h, self.d_h]), state_names=("x_r", "v_r"))

    def initial_set(self, robot_speed: Interval, hand_speed: Interval | None = None) -> Box:
        if hand_speed is not None and (hand_speed.lo != 0.0 or hand_speed.hi != 0.0):
            raise InputError("the constrained model has no hand velocity (the hand rests on a table)")
        return Box([0.0, robot_speed.lo], [0.0, robot_speed.hi])


CollisionModel = UnconstrainedCollision | ConstrainedCollision
