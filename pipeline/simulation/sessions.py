"""Simulator of the paper's two collision-experiment series (Sec. V-A), richer than the models.

Each session is one recording: a contact-free stretch, then collisions separated by
contact-free stretches of 1–1.8 s, logged as a lab would with ``ros2 bag record -s mcap``.
Parameter ranges and their sources are in ``datasets/README.md``; the physics:

* 3-D point dynamics of the impactor (a sphere of radius 20 mm at the end effector) and,
  in the unconstrained series, of the hand (a sphere of radius 35–50 mm).
* Tissue contact by Hunt–Crossley plus viscous damping faded in over the first 0.5 mm,
  ``F = k δ^p (1 + c δ') + b min(1, δ/0.5 mm) δ'``, clipped at zero: force only in
  compression, so the hand can separate and hit again (bounces). Per-case k, p, c, b.
  Constrained: the tissue layer lies on a rigid table and stiffens as it is squeezed
  towards the bone (an extra quadratic term past 30 % of its thickness).
* The end effector is an arm of apparent mass M_a (≠ m_r) under Cartesian impedance
  control with the paper's target m_r = 5 kg, d_r = 50 N·s/m, k_r = 150 N/m, running at
  1 kHz with a mass estimate that is off by up to ±10 % and force feedback delayed by one
  or two controller cycles, plus viscous joint friction. With an exact mass and no delay
  the law reduces to eq. 6 exactly.
* Unconstrained: the hand is driven by the forearm through a soft spring–damper whose
  anchor moves at the hand's own pre-contact velocity and retracts after a human reaction
  time. Constrained: the hand rests on the table; x_d is driven beyond the contact point
  and held, so a quasi-static clamping force builds up and settles.
* Sensors: the F/T sensor sees contact force plus the impactor's weight and inertia, through
  a 2nd-order low-pass, with white noise, a per-session bias, 2^-5 N quantisation and a
  ±290 N range. Vicon: 200 Hz, 0.25 mm noise, dropped frames and occlusion bursts. Log
  times lag the header stamps by a few ms with jitter; header stamps are the truth.

Integration: semi-implicit Euler at 10 kHz (contact frequencies stay below 1 kHz, so
ωh < 0.7). Deterministic: everything comes from one numpy Generator seeded by the user.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.signal
from scipy.spatial.transform import Rotation, Slerp

from nmrf.conventions import (
    GRAVITY_MPS2,
    HORIZON_DEFAULT_S,
    IMPACTOR_RADIUS_M,
    RECORDING_STYLES,
    TOPIC_DESIRED,
    TOPIC_HAND,
    TOPIC_ROBOT,
    TOPIC_WRENCH,
)

from ...models import modelfile

#: the paper's target impedance (Sec. V), read from the built-in paper model (models/data/paper.json)
ROBOT = modelfile.load("paper").robot
H = 1e-4                    # s, integration step
CTRL_DIV = 10               # controller runs every 10 steps: 1 kHz
SIM_PER_MS = 10
EPOCH_NS = 1_765_000_000 * 1_000_000_000   # session clock origin (Dec 2025), header-stamp time
G = np.array(GRAVITY_MPS2)
IMPACTOR_RADIUS = IMPACTOR_RADIUS_M     # m
TOOL_MASS = 0.15            # kg beyond the F/T sensor
FT_RANGE = 290.0            # N per axis (ATI Mini45 SI-290-10)
FT_LSB = 2.0 ** -5          # N (about the resolution of a Mini45-class sensor)
TORQUE_LSB = 2.0 ** -9      # N·m
VICON_PERIOD_MS = 5
VICON_PHASE_MS = 1.3
DESIRED_PERIOD_MS = 2       # 500 Hz (default; the samples use 10 ms)
WRENCH_PERIOD_MS = 1        # 1 kHz (default; the samples use 2 ms)
HORIZON_S = HORIZON_DEFAULT_S


# ---------------------------------------------------------------- small geometry helpers
def _unit(v):
    return v / np.linalg.norm(v)


def _random_unit(rng):
    return _unit(rng.standard_normal(3))


def _tilt(axis, max_angle, rng):
    """A unit vector within max_angle [rad] of axis, uniformly in angle and azimuth."""
    axis = _unit(axis)
    perp = _unit(np.cross(axis, _random_unit(rng)))
    ang = rng.uniform(0.0, max_angle)
    return _unit(math.cos(ang) * axis + math.sin(ang) * perp)


def quat_from_matrix(R) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix, scalar last as ROS messages and scipy order it.

    Of the two quaternions of a rotation, always the one with w >= 0 (scipy's canonical choice),
    so the same frame is logged with the same numbers whatever computed it."""
    return Rotation.from_matrix(R).as_quat(canonical=True)


def tool_rotation(approach, rng, prev=None):
    """Sensor frame whose z axis points along the approach direction. The roll about it stays
    within 20° of the previous frame's, as a robot re-orienting by the shortest way would."""
    z = _unit(approach)
    ref = prev[:, 0] if prev is not None else _random_unit(rng)
    x = ref - (ref @ z) * z
    if np.linalg.norm(x) < 1e-3:
        x = np.cross(z, _random_unit(rng))
    x = _unit(x)
    y = np.cross(z, x)
    roll = math.radians(rng.uniform(-20, 20))
    x, y = math.cos(roll) * x + math.sin(roll) * y, -math.sin(roll) * x + math.cos(roll) * y
    return np.column_stack([x, y, z])


def rotation_angle(q0, q1) -> float:
    """Angle [rad] of the rotation between two orientations given as (x, y, z, w) quaternions."""
    return float((Rotation.from_quat(q0).inv() * Rotation.from_quat(q1)).magnitude())


def slerp(q0, q1, s) -> np.ndarray:
    """Orientations (x, y, z, w) on the shorter great arc from q0 (s = 0) to q1 (s = 1), s an array.

    Starts from q0 as given and moves continuously, so consecutive outputs never flip sign."""
    return Slerp([0.0, 1.0], Rotation.from_quat([q0, q1]))(np.asarray(s, dtype=float)).as_quat()


# ---------------------------------------------------------------- desired trajectory
def _ramp_pos(x):
    """∫_0^x (1 - cos πξ)/2 dξ."""
    return x / 2.0 - np.sin(np.pi * x) / (2.0 * np.pi)


@dataclass(frozen=True)
class Profile:
    """Path parameter s(t) [m]: smooth start to speed v over t_acc, cruise, smooth stop at t_dec."""

    v: float          # m/s
    t_acc: float      # s
    t_dec: float      # s, start of deceleration
    t_stop: float     # s, duration of deceleration

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        v, ta, td, ts = self.v, self.t_acc, self.t_dec, self.t_stop
        s_acc_end = v * ta * _ramp_pos(1.0)
        s = np.where(t < ta, v * ta * _ramp_pos(np.clip(t / ta, 0, 1)), s_acc_end + v * (t - ta))
        s_dec0 = s_acc_end + v * (td - ta)
        x = np.clip((t - td) / ts, 0.0, 1.0)
        s_dec = s_dec0 + v * ts * (x - _ramp_pos(x))
        s = np.where(t >= td, s_dec, s)
        vel = np.where(t < ta, v * (1 - np.cos(np.pi * np.clip(t / ta, 0, 1))) / 2, v)
        vel = np.where(t >= td, v * (1 - (1 - np.cos(np.pi * x)) / 2), vel)
        vel = np.where(t < 0, 0.0, vel)
        acc = np.where(t < ta, v * np.pi / ta * np.sin(np.pi * np.clip(t / ta, 0, 1)) / 2, 0.0)
        acc = np.where((t >= td) & (t < td + ts), -v * np.pi / ts * np.sin(np.pi * x) / 2, acc)
        acc = np.where(t < 0, 0.0, acc)
        return np.where(t < 0, 0.0, s), vel, acc


# ---------------------------------------------------------------- one collision
@dataclass
class CaseResult:
    t: np.ndarray              # s since window start, sim grid
    xr: np.ndarray             # (K, 3) impactor centre, world [m]
    vr: np.ndarray
    ar: np.ndarray             # impactor acceleration [m/s²]
    xh: np.ndarray             # hand centre (unconstrained) or contact point on the hand
    fext: np.ndarray           # (K, 3) contact force on the impactor, world [N]
    xd: np.ndarray             # (K, 3) desired position
    R_tool: np.ndarray         # sensor frame in world
    truth: dict = field(default_factory=dict)


#: the arm truth's ranges [lo, hi] (``_arm_params``; the closed loop bounds its tracking error from them)
ARM_RANGES = {"apparent_mass_kg": (3.5, 8.0), "mass_estimate_error": (-0.1, 0.1), "delay_cycles": (1, 2),
              "joint_friction_Ns_per_m": (0.0, 4.0)}


def _arm_params(rng):
    r = ARM_RANGES
    return {"apparent_mass_kg": float(rng.uniform(*r["apparent_mass_kg"])),
            "mass_estimate_error": float(rng.uniform(*r["mass_estimate_error"])),
            "delay_cycles": int(rng.integers(r["delay_cycles"][0], r["delay_cycles"][1] + 1)),
            "joint_friction_Ns_per_m": float(rng.uniform(*r["joint_friction_Ns_per_m"]))}


#: the free hand's tissue [lo, hi]: k_eq N/m at 3 mm (ISO/TS 15066 hand 75 N/mm × 0.5..1.5), Hunt–Crossley
#: exponent p and damping c [s/m], viscous damping b [N·s/m]. One home: the closed-loop person's tissue
#: truth (``person.TISSUE_DEFAULTS``) is this dict plus ``HAND_RANGES``, so a model identified from these
#: experiments belongs to the closed loop's default truth.
K_EQ_ISO_HAND = 75e3
K_EQ_SPREAD = (0.5, 1.5)
TISSUE_RANGES_UNCONSTRAINED = {"k_eq_N_per_m_at_3mm": (K_EQ_SPREAD[0] * K_EQ_ISO_HAND, K_EQ_SPREAD[1] * K_EQ_ISO_HAND),
                               "exponent": (1.2, 1.6), "hc_damping_s_per_m": (0.8, 3.0),
                               "viscous_damping_Ns_per_m": (20.0, 80.0)}
#: the free hand and its forearm [lo, hi]: mass, sphere radius, the forearm's spring and damper, the
#: reaction time after which the forearm pulls back, and how much faster than the robot it retreats
#: (along the contact normal) [kg, m, N/m, N·s/m, s, m/s]; the closed-loop person draws from the same
HAND_RANGES = {
    "hand_mass_kg": (0.3, 0.6),
    "hand_radius_m": (0.035, 0.05),
    "arm_stiffness_N_per_m": (20.0, 200.0),
    "arm_damping_Ns_per_m": (4.0, 12.0),
    "reaction_time_s": (0.1, 0.25),
    "retreat_speed_rel_mps": (0.15, 0.4),
}
HC_FADE_M = 0.0005          # the viscous tissue term fades in over the first 0.5 mm of compression
HC_REF_DEPTH_M = 0.003      # k_eq is the secant stiffness at 3 mm of compression
#: the default closing speeds of a free-hand collision: drawn hand speeds along the normal [m/s] (negative:
#: towards the robot), redrawn until the closing speed exceeds CLOSING_MIN_MPS
HAND_NORMAL_SPEED_MPS = (-0.45, 0.3)
CLOSING_MIN_MPS = 0.12


def _tissue_params(rng, kind):
    r = TISSUE_RANGES_UNCONSTRAINED
    p = float(rng.uniform(*r["exponent"]))
    k_eq = float(K_EQ_ISO_HAND * rng.uniform(*K_EQ_SPREAD))           # N/m at 3 mm
    out = {"k_eq_N_per_m_at_3mm": k_eq, "exponent": p, "hc_damping_s_per_m": float(rng.uniform(*r["hc_damping_s_per_m"]))}
    # viscous tissue damping, faded in over the first 0.5 mm so the force starts at zero
    out["viscous_damping_Ns_per_m"] = float(rng.uniform(100, 400) if kind == "constrained"
                                            else rng.uniform(*r["viscous_damping_Ns_per_m"]))
    if kind == "constrained":
        out["thickness_m"] = float(rng.uniform(0.010, 0.020))
        out["bone_stiffness_N_per_m2"] = float(rng.uniform(2e7, 8e7))
    return out


def _free_approach(prof: Profile, arm: dict, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """1-D free motion along the approach (no contact) with the same controller and integrator."""
    n = int(round(t_end / H)) + 1
    s_d, v_d, a_d = prof(np.arange(n) * H)
    Ma = arm["apparent_mass_kg"]
    Mh = Ma * (1 + arm["mass_estimate_error"])
    b = arm["joint_friction_Ns_per_m"]
    mr, dr, kr = ROBOT.m_r, ROBOT.d_r, ROBOT.k_r
    x = v = 0.0
    xs, vs = np.empty(n), np.empty(n)
    fc = 0.0
    for i in range(n):
        xs[i], vs[i] = x, v
        if i % CTRL_DIV == 0:
            fc = Mh * a_d[i] - Mh / mr * (dr * (v - v_d[i]) + kr * (x - s_d[i]))
        a = (fc - b * v) / Ma
        v += a * H
        x += v * H
    return xs, vs


def simulate_case(rng: np.random.Generator, kind: str, home: np.ndarray, prev_R=None,
                  resting: bool = False, closing_speed: tuple[float, float] | None = None) -> CaseResult:
    """One collision. ``resting`` (free hand only): after the reaction time the forearm stops
    instead of retreating, so the hand stays on the impactor, pressed by its arm, until the
    robot stops and beyond (a hand resting on the impactor after the impact). ``closing_speed``
    (free hand only) [lo, hi] m/s: the planned closing speed along the contact normal is drawn
    from it and the hand moves to make it up (towards the robot at up to hi plus the robot's
    approach speed); None: the hand's own speed along the normal is drawn from
    ``HAND_NORMAL_SPEED_MPS`` (the sample recordings)."""
    arm = _arm_params(rng)
    tissue = _tissue_params(rng, kind)
    horizon = HORIZON_S[kind]
    t_contact = float(rng.uniform(0.4, 0.55))            # planned, s after window start
    t_acc = float(rng.uniform(0.12, 0.2))
    if kind == "unconstrained":
        v_d = float(rng.uniform(0.1, 0.5))
        approach = _random_unit(rng)
        approach[2] = -abs(approach[2]) * 0.5             # mostly horizontal or downwards
        approach = _unit(approach)
        normal = _tilt(approach, math.radians(35), rng)
        t_dec = t_contact + horizon + float(rng.uniform(0.1, 0.25))
    else:
        v_d = float(rng.uniform(0.04, 0.32))
        up = _tilt(np.array([0.0, 0.0, 1.0]), math.radians(15), rng)   # hand surface normal
        normal = -up                                                    # robot → hand
        approach = _tilt(normal, math.radians(10), rng)
        t_push = float(rng.uniform(0.3, 0.7))
        t_dec = t_contact + t_push
    t_stop = 0.15
    prof = Profile(v_d, t_acc, t_dec, t_stop)
    hold = 0.5 if kind == "constrained" else 0.1
    t_end = t_dec + t_stop + hold
    t_retract = 0.35                                        # constrained: lift off the hand again
    if kind == "constrained":
        t_end += t_retract + 0.15
    s_free, _ = _free_approach(prof, arm, t_contact)
    xr0 = home.copy()
    p_contact_r = xr0 + approach * s_free[-1]             # impactor centre at planned contact

    hand = {}
    if kind == "unconstrained":
        hr = HAND_RANGES
        m_h = float(rng.uniform(*hr["hand_mass_kg"]))
        r_h = float(rng.uniform(*hr["hand_radius_m"]))
        vr_n = v_d * float(approach @ normal)
        if closing_speed is None:
            while True:
                vh_n = float(rng.uniform(*HAND_NORMAL_SPEED_MPS))   # negative: hand moves towards robot
                if vr_n - vh_n > CLOSING_MIN_MPS:
                    break
        else:                                             # the closing speed asked for, the hand makes it up
            vh_n = vr_n - float(rng.uniform(*closing_speed))
        tang = np.cross(normal, _random_unit(rng))
        vh = vh_n * normal + rng.uniform(0, 0.2) * _unit(tang)
        R = IMPACTOR_RADIUS + r_h
        xh_contact = p_contact_r + normal * R
        xh0 = xh_contact - vh * t_contact
        hand = {"mass_kg": m_h, "radius_m": r_h, "arm_stiffness_N_per_m": float(rng.uniform(*hr["arm_stiffness_N_per_m"])),
                "arm_damping_Ns_per_m": float(rng.uniform(*hr["arm_damping_Ns_per_m"])),
                "reaction_time_s": float(rng.uniform(*hr["reaction_time_s"])),
                "retreat_speed_mps": vr_n + float(rng.uniform(*hr["retreat_speed_rel_mps"]))}   # outruns the robot
        if resting:
            hand["retreat_speed_mps"] = 0.0
            hand["resting"] = True
    else:
        xh0 = p_contact_r + normal * IMPACTOR_RADIUS      # the point of the hand surface hit first
        vh = np.zeros(3)

    K = int(round(t_end / H)) + 1
    tt = np.arange(K) * H
    s_d, v_d_arr, a_d_arr = prof(tt)
    if kind == "constrained":
        t_r0 = t_dec + t_stop + hold
        lift = float(prof(np.array([t_r0]))[0][0] - s_free[-1]) + 0.03   # back to 3 cm above contact
        x = np.clip((tt - t_r0) / t_retract, 0.0, 1.0)
        on = (tt >= t_r0) & (tt <= t_r0 + t_retract)
        s_d = s_d - lift * (1 - np.cos(np.pi * x)) / 2
        v_d_arr = v_d_arr - np.where(on, lift * np.pi / (2 * t_retract) * np.sin(np.pi * x), 0.0)
        a_d_arr = a_d_arr - np.where(on, lift * (np.pi / t_retract) ** 2 / 2 * np.cos(np.pi * x), 0.0)
    xd = xr0 + np.outer(s_d, approach)
    vd = np.outer(v_d_arr, approach)
    ad = np.outer(a_d_arr, approach)

    res = _integrate(kind, K, xr0, xd, vd, ad, arm, tissue, hand, xh0, vh, normal)
    xr, vr, ar, xh, vh_arr, fext, onset_idx, contacts = res
    R_tool = tool_rotation(approach, rng, prev_R)
    fmag = np.linalg.norm(fext, axis=1)
    truth = {"kind": kind, "arm": arm, "tissue": tissue, "approach_speed_mps": v_d,
             "approach_direction": approach.tolist(), "contact_intervals": contacts}
    if hand:
        truth["hand"] = hand
    if onset_idx is not None:
        if kind == "unconstrained":
            n_on = _unit(xh[onset_idx] - xr[onset_idx])
        else:
            n_on = normal
        k_h = onset_idx + int(round(horizon / H))
        truth.update({
            "onset_index": int(onset_idx),
            "normal": n_on.tolist(),
            "v_r0": float(vr[onset_idx] @ n_on),
            "v_h0": float(vh_arr[onset_idx] @ n_on) if kind == "unconstrained" else None,
            "peak_force_N": float(fmag.max()),
            "peak_force_horizon_N": float(fmag[onset_idx:k_h + 1].max()),
            "force_at_horizon_N": float(fmag[min(k_h, K - 1)]),
        })
    return CaseResult(tt, xr, vr, ar, xh, fext, xd, R_tool, truth)


def strike_at_rest_peak(closing_mps: float, tissue: dict, hand: dict, arm: dict, window_s: float = 0.15) -> float:
    """True peak contact force [N] of a free hand striking the impactor of an arm at rest (x_d held
    still) head-on at ``closing_mps``: the physics of ``simulate_case`` (``_integrate``; tissue and arm
    as ``_tissue_params`` / ``_arm_params`` draw them, ``hand`` as ``simulate_case`` builds it). What a
    verifier's bound at standstill must cover for a hand of that speed: ISO/TS 15066's own body model
    (a 2 m/s hand, 75 kN/m, ~5 kg robot) gives ~400 N."""
    K = int(round(window_s / H)) + 1
    n = np.array([1.0, 0.0, 0.0])
    still = np.zeros((K, 3))
    gap = 0.001                                    # the hand starts 1 mm off the impactor
    xh0 = n * (IMPACTOR_RADIUS + hand["radius_m"] + gap)
    res = _integrate("unconstrained", K, np.zeros(3), still, still, still, arm, tissue, hand, xh0,
                     -closing_mps * n, n)
    return float(np.linalg.norm(res[5], axis=1).max())


def _free_hand_contact(tissue: dict, hand: dict):
    """Contact law between the impactor and a free hand sphere: ``force(robot, hand) -> F, f``
    with F [N] the magnitude and f the force on the impactor (world)."""
    p, k, c, bt = _tissue_law(tissue)
    R = IMPACTOR_RADIUS + hand["radius_m"]
    fade = 1.0 / HC_FADE_M

    def force(x, y, z, u, v, w, hx, hy, hz, hu, hv, hw):
        dx, dy, dz = hx - x, hy - y, hz - z
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        delta = R - dist
        if delta > 0.0:
            ex, ey, ez = dx / dist, dy / dist, dz / dist
            ddot = (u - hu) * ex + (v - hv) * ey + (w - hw) * ez
            F = k * delta ** p * (1.0 + c * ddot) + bt * min(1.0, delta * fade) * ddot
            F = F if F > 0.0 else 0.0
        else:
            F = 0.0
            ex = ey = ez = 0.0
        return F, -F * ex, -F * ey, -F * ez
    return force


def _clamped_contact(tissue: dict, normal: np.ndarray, surface: np.ndarray):
    """Contact law between the impactor and a hand lying on a rigid table (the tissue stiffens
    towards the bone): ``force(robot, hand) -> F, f`` as ``_free_hand_contact``."""
    p, k, c, bt = _tissue_law(tissue)
    fade = 1.0 / HC_FADE_M
    thick = tissue["thickness_m"]
    kb = tissue["bone_stiffness_N_per_m2"]
    nx, ny, nz = (-normal).tolist()                  # hand surface normal (up, out of the hand)
    sx, sy, sz = surface.tolist()                     # a point on the hand surface

    def force(x, y, z, u, v, w, hx, hy, hz, hu, hv, hw):
        delta = IMPACTOR_RADIUS - ((x - sx) * nx + (y - sy) * ny + (z - sz) * nz)
        if delta > 0.0:
            ddot = -(u * nx + v * ny + w * nz)
            F = k * delta ** p * (1.0 + c * ddot) + bt * min(1.0, delta * fade) * ddot
            F = F if F > 0.0 else 0.0
            extra = delta - 0.3 * thick
            if extra > 0.0:
                F += kb * extra * extra
        else:
            F = 0.0
        return F, F * nx, F * ny, F * nz
    return force


def _tissue_law(tissue: dict) -> tuple[float, float, float, float]:
    """Hunt–Crossley exponent p, stiffness k [N/m^p], damping c [s/m] and viscous damping [N·s/m]."""
    p = tissue["exponent"]
    k = tissue["k_eq_N_per_m_at_3mm"] * HC_REF_DEPTH_M ** (1.0 - p)
    return p, k, tissue["hc_damping_s_per_m"], tissue["viscous_damping_Ns_per_m"]


def _integrate(kind, K, xr0, xd, vd, ad, arm, tissue, hand, xh0, vh0, normal, vr0=(0.0, 0.0, 0.0)):
    """Semi-implicit Euler over the case window in plain floats (this loop is the hot path).
    ``vr0``: impactor velocity at the window start (a robot already moving along x_d)."""
    mr, dr, kr = ROBOT.m_r, ROBOT.d_r, ROBOT.k_r
    Ma = arm["apparent_mass_kg"]
    Mh = Ma * (1.0 + arm["mass_estimate_error"])
    b = arm["joint_friction_Ns_per_m"]
    delay = arm["delay_cycles"]
    unc = kind == "unconstrained"
    if unc:
        contact = _free_hand_contact(tissue, hand)
        mh = hand["mass_kg"]
        ka, da = hand["arm_stiffness_N_per_m"], hand["arm_damping_Ns_per_m"]
        t_react, v_ret = hand["reaction_time_s"], hand["retreat_speed_mps"]
    else:
        contact = _clamped_contact(tissue, normal, xh0)
    xr = np.empty((K, 3))
    vr = np.empty((K, 3))
    ar = np.empty((K, 3))
    xh = np.empty((K, 3))
    fe = np.empty((K, 3))
    x, y, z = xr0.tolist()
    u, v, w = (float(c) for c in vr0)
    hx, hy, hz = xh0.tolist()
    hu, hv, hw = vh0.tolist()
    anc = [hx, hy, hz]
    avel0 = [hu, hv, hw]
    avel = list(avel0)
    vhs = np.empty((K, 3))
    fhist = [(0.0, 0.0, 0.0)] * (delay + 1)
    fcx = fcy = fcz = 0.0
    onset = None
    contacts = []
    in_contact = False
    xd_l, vd_l, ad_l = xd.tolist(), vd.tolist(), ad.tolist()
    ret = (normal * 1.0).tolist()
    for i in range(K):
        F, fx, fy, fz = contact(x, y, z, u, v, w, hx, hy, hz, hu, hv, hw)   # on the impactor
        if F > 0.0 and not in_contact:
            in_contact = True
            contacts.append([i, i])
            if onset is None:
                onset = i
        elif F > 0.0:
            contacts[-1][1] = i
        elif in_contact:
            in_contact = False
        # controller: 1 kHz, impedance law with delayed force feedback
        if i % CTRL_DIV == 0:
            fhist.append((fx, fy, fz))
            fhist.pop(0)
            mx, my, mz = fhist[0]
            gm = Mh / mr
            q = xd_l[i]
            qd = vd_l[i]
            qa = ad_l[i]
            fcx = Mh * qa[0] - gm * (dr * (u - qd[0]) + kr * (x - q[0])) + (gm - 1.0) * mx
            fcy = Mh * qa[1] - gm * (dr * (v - qd[1]) + kr * (y - q[1])) + (gm - 1.0) * my
            fcz = Mh * qa[2] - gm * (dr * (w - qd[2]) + kr * (z - q[2])) + (gm - 1.0) * mz
        axx = (fcx - b * u + fx) / Ma
        ayy = (fcy - b * v + fy) / Ma
        azz = (fcz - b * w + fz) / Ma
        xr[i] = (x, y, z)
        vr[i] = (u, v, w)
        ar[i] = (axx, ayy, azz)
        xh[i] = (hx, hy, hz)
        vhs[i] = (hu, hv, hw)
        fe[i] = (fx, fy, fz)
        u += axx * H
        v += ayy * H
        w += azz * H
        x += u * H
        y += v * H
        z += w * H
        if unc:
            # the forearm: its anchor moves on at the hand's own velocity, and retreats after
            # the reaction time
            t = i * H
            if onset is not None and t > onset * H + t_react:
                blend = min(1.0, (t - onset * H - t_react) / 0.1)
                for j in range(3):
                    avel[j] = (1 - blend) * avel0[j] + blend * ret[j] * v_ret
            for j in range(3):
                anc[j] += avel[j] * H
            hax = (-fx - ka * (hx - anc[0]) - da * (hu - avel[0])) / mh
            hay = (-fy - ka * (hy - anc[1]) - da * (hv - avel[1])) / mh
            haz = (-fz - ka * (hz - anc[2]) - da * (hw - avel[2])) / mh
            hu += hax * H
            hv += hay * H
            hw += haz * H
            hx += hu * H
            hy += hv * H
            hz += hw * H
    return xr, vr, ar, xh, vhs, fe, onset, contacts


# ---------------------------------------------------------------- a whole recording session
@dataclass
class Stream:
    """One topic: header stamps [ns], values (K, n) and log times [ns]."""

    topic: str
    datatype: str
    frame_id: str
    child_frame_id: str | None
    stamp_ns: np.ndarray
    values: np.ndarray
    log_ns: np.ndarray
    payloads: list[bytes] | None = None   # pre-encoded CDR messages; None: encoded from values


@dataclass
class Session:
    kind: str
    seed: int
    streams: list[Stream]
    truth: dict
    metadata: dict
    cases: list = field(default_factory=list)        # CaseResult per collision (for plots)
    case_start_ns: list = field(default_factory=list)
    recordings: list = field(default_factory=list)   # Recording: what the recorder wrote


TOPICS = {
    "wrench": (TOPIC_WRENCH, "geometry_msgs/msg/WrenchStamped", "ft_sensor", None),
    "hand": (TOPIC_HAND, "geometry_msgs/msg/TransformStamped", "world", "hand"),
    "robot": (TOPIC_ROBOT, "geometry_msgs/msg/TransformStamped", "world", "impactor"),
    "desired": (TOPIC_DESIRED, "geometry_msgs/msg/PoseStamped", "world", None),
}


class _CaseSegment:
    def __init__(self, t0_ms: int, case: CaseResult, filt):
        self.t0 = t0_ms * 1e-3
        self.case = case
        self.dur = case.t[-1]
        self.q = quat_from_matrix(case.R_tool)
        # what the F/T sensor feels, in world: contact + weight - inertia of the tool beyond it
        f_world = case.fext + TOOL_MASS * (G[None, :] - case.ar)
        f_sensor = f_world @ case.R_tool                  # rows: R^T f
        b, a = filt
        zi = scipy.signal.lfilter_zi(b, a)
        self.f_sensor = np.column_stack([
            scipy.signal.lfilter(b, a, f_sensor[:, j], zi=zi * f_sensor[0, j])[0] for j in range(3)])
        # torque about the sensor origin, 40 mm behind the impactor centre along the tool axis
        r_contact = np.zeros_like(case.fext)
        fn = np.linalg.norm(case.fext, axis=1)
        on = fn > 0
        r_contact[on] = -case.fext[on] / fn[on, None] * IMPACTOR_RADIUS
        r = r_contact + 0.04 * case.R_tool[:, 2][None, :]
        self.t_sensor = np.cross(r, f_world) @ case.R_tool

    def _idx(self, t):
        return np.clip(np.round((t - self.t0) / H).astype(np.int64), 0, self.case.t.size - 1)

    def wrench(self, t):
        i = self._idx(t)
        return np.column_stack([self.f_sensor[i], self.t_sensor[i]])

    def robot(self, t):
        i = self._idx(t)
        return np.column_stack([self.case.xr[i], np.tile(self.q, (i.size, 1))])

    def hand(self, t):
        i = self._idx(t)
        return np.column_stack([self.case.xh[i], np.tile([0.0, 0.0, 0.0, 1.0], (i.size, 1))])

    def desired(self, t):
        i = self._idx(t)
        return np.column_stack([self.case.xd[i], np.tile(self.q, (i.size, 1))])


class _RestSegment:
    """Contact-free stretch: both bodies move smoothly from where they were to the next start,
    still for ``settle_s`` after the previous trial and for ``ready_s`` before the next one."""

    def __init__(self, t0_ms, t1_ms, r_from, r_to, q_from, q_to, h_from, h_to, settle_s=0.3, ready_s=0.5):
        self.t0, self.t1 = t0_ms * 1e-3, t1_ms * 1e-3
        self.r = (np.asarray(r_from), np.asarray(r_to))
        self.qs = (np.asarray(q_from), np.asarray(q_to))
        self.h = (np.asarray(h_from), np.asarray(h_to))
        self.still = (settle_s, ready_s)

    def _s(self, t):
        a, b = self.t0 + self.still[0], self.t1 - self.still[1]
        x = np.clip((t - a) / max(b - a, 1e-3), 0.0, 1.0)
        return (1 - np.cos(np.pi * x)) / 2

    def wrench(self, t):
        # the tool's weight in the sensor frame (R^T m g) and its torque about the sensor origin,
        # 40 mm behind the impactor centre on the tool axis
        rot = Rotation.from_quat(slerp(*self.qs, self._s(t)))
        r = 0.04 * rot.as_matrix()[:, :, 2]
        f = rot.apply(TOOL_MASS * G, inverse=True)
        tq = rot.apply(np.cross(r, TOOL_MASS * G), inverse=True)
        return np.column_stack([f, tq])

    def robot(self, t):
        s = self._s(t)[:, None]
        return np.column_stack([self.r[0] + s * (self.r[1] - self.r[0]), slerp(*self.qs, s[:, 0])])

    def hand(self, t):
        s = self._s(t)[:, None]
        return np.column_stack([self.h[0] + s * (self.h[1] - self.h[0]), np.tile([0.0, 0.0, 0.0, 1.0], (s.size, 1))])

    def desired(self, t):
        return self.robot(t)


#: header-stamp clock relative to the recorder's (log-time) clock: (stamp epoch [ns], log offset [ns]),
#: one entry per name in conventions.STAMP_CLOCKS
CLOCKS = {"synced": (EPOCH_NS, 0),                       # both on the PC's clock (PTP or NTP synced)
          "boot": (3_600 * 1_000_000_000, 0),            # sensor stamps count from the sensor's boot
          "skewed": (EPOCH_NS + 2_500_000_000, 0)}       # the stamping PC runs 2.5 s ahead of the recorder


@dataclass
class Recording:
    """What was written during one stretch of recording (all of a continuous log, or one trial)."""

    name: str | None          # bag name of a per-trial recording; None for the session's one log
    streams: list[Stream]
    windows: list[tuple[int, int]]     # recorded [start, end) in header-stamp time [ns]


@dataclass(frozen=True)
class Pace:
    """How much contact-free time a session holds [ms]: the robot's stillness around each trial
    and the time a lab leaves between trials (the recorder runs through all of it in a
    continuous log). A re-orientation always gets the time it needs at 2.5 rad/s or less.

    The default is an unhurried lab; ``BRISK`` keeps only what the bodies need to settle and
    ingest needs before an onset (its baseline window ends 0.30 s before it, and each trial's
    approach already starts 0.4 s or more before its contact), for small sample files."""

    first_ms: int = 1500                         # before the first trial
    rest_ms: tuple[int, int] = (1000, 1800)      # drawn between trials (at least the re-orientation)
    settle_ms: int = 300                         # still after a trial before moving away
    ready_ms: int = 500                          # still before the next approach
    last_ms: int = 800                           # after the last trial


LAB = Pace()
BRISK = Pace(first_ms=500, rest_ms=(150, 300), settle_ms=50, ready_ms=100, last_ms=300)
#: the paces by name, one per name in conventions.SESSION_PACES
PACES = {"lab": LAB, "brisk": BRISK}


def simulate_session(kind: str, n_cases: int, seed: int, progress=None, recording: str = "continuous",
                     retare: bool = False, resting_fraction: float = 0.0, clock: str = "synced",
                     early_end_fraction: float = 0.0, pace: Pace = LAB,
                     wrench_period_ms: int = WRENCH_PERIOD_MS, desired_period_ms: int = DESIRED_PERIOD_MS,
                     closing_speed: tuple[float, float] | None = None, ft_range_N: float = FT_RANGE,
                     ft_lsb_N: float = FT_LSB) -> Session:
    """All collisions of one recording, as sensor streams plus the ground truth.

    recording: ``continuous`` (one log of the whole session), ``paused`` (the recorder runs from a
    lead-in of 0.1–1.2 s before each onset to shortly after the trial and is paused in between,
    for 1–4 s more than the robot needs to get ready) or ``per-trial`` (the same windows, one bag
    each). retare: the F/T sensor is re-tared before each trial, 0.15–0.45 s before its approach
    starts, while the tool is still: the bias jumps to a new value of up to ±3 N per axis.
    resting_fraction: share of free-hand collisions after which the hand stays on the impactor.
    clock: header stamps against log times (``CLOCKS``). early_end_fraction: share of paused or
    per-trial windows that stop 30–200 ms after the horizon, while the force has not vanished.
    pace: the contact-free time (``Pace``); wrench_period_ms, desired_period_ms: periods of the F/T
    readings and of the desired pose [ms] (the sensor and controller still run at 1 kHz inside).
    closing_speed (unconstrained only) [lo, hi] m/s: the closing speeds of the collisions
    (``simulate_case``); ft_range_N: the F/T sensor's range per force axis [N] (a lab striking at
    2 m/s fits a sensor of a larger range than the Mini45 SI-290-10 of the default; ingest rejects
    cases whose force saturates the sensor); ft_lsb_N: its resolution per force axis [N] (a sensor
    that reports integer counts: 1.0). A session in which the range clips any reading says so in
    the truth (``_mark_clipping``).
    With the defaults, the same seed gives the same session as before these options existed.
    """
    if kind not in HORIZON_S:
        raise ValueError(f"unknown kind {kind!r}")
    if recording not in RECORDING_STYLES:
        raise ValueError(f"unknown recording style {recording!r}")
    if closing_speed is not None and kind != "unconstrained":
        raise ValueError("a closing-speed range is for free-hand (unconstrained) collisions only")
    rng = np.random.default_rng(seed)
    srng = np.random.default_rng([seed, 12])            # style draws: the default session is unchanged
    stamp_epoch, log_offset = CLOCKS[clock]
    sensor = _sensor_params(rng)
    filt = scipy.signal.butter(2, sensor["bandwidth_Hz"], fs=1.0 / H)
    resting = srng.random(n_cases) < resting_fraction if kind == "unconstrained" else np.zeros(n_cases, bool)
    cases = _simulate_cases(rng, kind, n_cases, resting, progress, closing_speed)
    tl = _timeline(cases, rng, srng, recording, stamp_epoch, filt, pace)

    def stream(name, t_s, values, latency_ms):
        return _stream(name, t_s, values, rng, latency_ms, stamp_epoch, log_offset)

    t_w, wrench, tares, unlimited = _wrench(tl, sensor, rng, srng, retare, stamp_epoch, wrench_period_ms,
                                            ft_range_N, ft_lsb_N)
    _mark_clipping(tl.truth, t_w, unlimited, ft_range_N, stamp_epoch, HORIZON_S[kind])
    streams = [stream("wrench", t_w, wrench, latency_ms=(0.3, 0.7))]
    streams += _vicon(tl, sensor, rng, stamp_epoch, stream)
    t_d = np.arange(tl.total_ms // desired_period_ms) * desired_period_ms * 1e-3
    streams.append(stream("desired", t_d, _quantize(tl.sample("desired", t_d), 2.0 ** -20, 2.0 ** -20),
                          latency_ms=(0.2, 0.3)))
    _mark_vicon_gaps(tl.truth, streams)
    recordings = _recordings(tl, streams, srng, recording, kind, stamp_epoch, early_end_fraction)

    for c, r in zip(tl.truth, resting):
        if r:
            c["resting_hand"] = True
    truth: dict = {"format": "nmrf-truth/1", "kind": kind, "seed": seed, "n_cases": n_cases,
                   "robot": {"m_r": ROBOT.m_r, "d_r": ROBOT.d_r, "k_r": ROBOT.k_r},
                   "horizon_s": HORIZON_S[kind], "sensor": sensor, "cases": tl.truth}
    if recording != "continuous" or retare or clock != "synced":
        truth["recording"] = {"style": recording, "retare": retare, "clock": clock,
                              "stamp_epoch_ns": int(stamp_epoch), "log_offset_ns": int(log_offset),
                              "windows_ns": [list(w) for r in recordings for w in r.windows]}
        if tares:
            truth["sensor"]["tares"] = tares
    if closing_speed is not None:
        truth["closing_speed_mps"] = [float(closing_speed[0]), float(closing_speed[1])]
    if ft_range_N != FT_RANGE:
        truth["sensor"]["range_force_N"] = float(ft_range_N)
    if ft_lsb_N != FT_LSB:
        truth["sensor"]["resolution_force_N"] = float(ft_lsb_N)
    if pace != LAB or (wrench_period_ms, desired_period_ms) != (WRENCH_PERIOD_MS, DESIRED_PERIOD_MS):
        truth["timing"] = {"pace": next((k for k, v in PACES.items() if v == pace), None),
                           "contact_free_ms": asdict(pace),
                           "rates_Hz": {"wrench": 1000 / wrench_period_ms, "vicon": 1000 / VICON_PERIOD_MS,
                                        "desired": 1000 / desired_period_ms}}
    meta = {"kind": kind, "m_r": f"{ROBOT.m_r:g}", "d_r": f"{ROBOT.d_r:g}", "k_r": f"{ROBOT.k_r:g}",
            "generator": "nmrf simulate", "seed": str(seed)}
    ses = Session(kind, seed, streams, truth, meta, cases, [stamp_epoch + t * 1_000_000 for t in tl.starts_ms])
    ses.recordings = recordings
    return ses


def _sensor_params(rng) -> dict:
    """The session's F/T sensor (bias, noise, bandwidth) and Vicon noise."""
    return {"bias_force_N": rng.uniform(-3, 3, 3).tolist(),
            "bias_torque_Nm": rng.uniform(-0.15, 0.15, 3).tolist(),
            "noise_force_N": float(rng.uniform(0.05, 0.15)),
            "noise_torque_Nm": 0.003,
            "bandwidth_Hz": float(rng.uniform(300, 600)),
            "vicon_noise_m": 0.00025}


def _simulate_cases(rng, kind, n_cases, resting, progress, closing_speed=None) -> list[CaseResult]:
    """Every collision of the session, each from its own home position near the base point."""
    base = np.array([0.55, 0.0, 0.35])
    cases = []
    prev_R = None
    for i in range(n_cases):
        home = base + rng.uniform(-0.08, 0.08, 3)
        case = simulate_case(rng, kind, home, prev_R, resting=bool(resting[i]), closing_speed=closing_speed)
        prev_R = case.R_tool
        cases.append(case)
        if progress is not None:
            progress(i + 1)
    return cases


@dataclass
class _Timeline:
    """The session laid out in time: rest, case, rest, case, ..., rest (times in ms from its start)."""

    segments: list
    truth: list                # per-case ground truth, onsets in header-stamp time
    starts_ms: list            # start of each case window
    ends_ms: list              # end of each case window
    total_ms: int

    def sample(self, name, ticks_s):
        """What each segment gives for stream ``name`` at ``ticks_s`` [s]."""
        out = None
        starts = np.array([s.t0 for s in self.segments])
        seg_of = np.searchsorted(starts, ticks_s + 1e-12, side="right") - 1
        for j, seg in enumerate(self.segments):
            sel = seg_of == j
            if not np.any(sel):
                continue
            vals = getattr(seg, name)(ticks_s[sel])
            if out is None:
                out = np.empty((ticks_s.size, vals.shape[1]))
            out[sel] = vals
        return out


def _timeline(cases, rng, srng, recording, stamp_epoch, filt, pace: Pace) -> _Timeline:
    segments: list[_RestSegment | _CaseSegment] = []
    truth, starts_ms, ends_ms = [], [], []
    t_ms = pace.first_ms
    still = {"settle_s": pace.settle_ms / 1000, "ready_s": pace.ready_ms / 1000}
    r_prev, q_prev, h_prev = cases[0].xr[0], quat_from_matrix(cases[0].R_tool), cases[0].xh[0]
    for i, case in enumerate(cases):
        rest_ms = pace.first_ms if i == 0 else int(rng.integers(*pace.rest_ms))
        if recording != "continuous" and i > 0:
            rest_ms += int(srng.integers(1000, 4000))   # the recorder is paused: nobody hurries
        # re-orienting takes time: at most 2.5 rad/s at the peak of the cosine profile
        turn = rotation_angle(q_prev, quat_from_matrix(case.R_tool))
        rest_ms = max(rest_ms, int(pace.settle_ms + pace.ready_ms + 1000 * (math.pi / 2) * turn / 2.5))
        t0 = t_ms - (pace.first_ms if i == 0 else 0)
        segments.append(_RestSegment(t0, t0 + rest_ms, r_prev, case.xr[0], q_prev,
                                     quat_from_matrix(case.R_tool), h_prev, case.xh[0], **still))
        t_case = t0 + rest_ms
        dur_ms = int(math.floor(case.t[-1] * 1e3))
        segments.append(_CaseSegment(t_case, case, filt))
        starts_ms.append(t_case)
        tr = dict(case.truth)
        tr["case_index"] = i
        if "onset_index" in tr:
            tr["onset_ns"] = int(stamp_epoch + t_case * 1_000_000 + tr.pop("onset_index") * 100_000)
        truth.append(tr)
        end = dur_ms * SIM_PER_MS
        r_prev, q_prev, h_prev = case.xr[end], quat_from_matrix(case.R_tool), case.xh[end]
        t_ms = t_case + dur_ms
        ends_ms.append(t_ms)
    segments.append(_RestSegment(t_ms, t_ms + pace.last_ms, r_prev, r_prev, q_prev, q_prev, h_prev, h_prev,
                                 **still))
    return _Timeline(segments, truth, starts_ms, ends_ms, t_ms + pace.last_ms)


def _wrench(tl: _Timeline, sensor, rng, srng, retare, stamp_epoch, period_ms,
            ft_range_N: float = FT_RANGE, ft_lsb_N: float = FT_LSB) -> tuple[np.ndarray, np.ndarray, list, np.ndarray]:
    """F/T readings every ``period_ms`` (times [s], values): the segments' wrench plus bias (new at
    each tare), noise, quantisation and the sensor's range; the tares; and the force readings a
    sensor of unlimited range would have given (for the truth)."""
    t_w = np.arange(tl.total_ms // period_ms) * period_ms * 1e-3
    w = tl.sample("wrench", t_w)
    tares = []
    if retare:                                   # a new bias from each tare on (before every trial)
        bias_f = np.tile(np.asarray(sensor["bias_force_N"]), (t_w.size, 1))
        bias_t = np.tile(np.asarray(sensor["bias_torque_Nm"]), (t_w.size, 1))
        for t_case in tl.starts_ms:
            t_tare = t_case * 1e-3 - float(srng.uniform(0.15, 0.45))
            b_f, b_t = srng.uniform(-3, 3, 3), srng.uniform(-0.15, 0.15, 3)
            after = t_w >= t_tare
            bias_f[after], bias_t[after] = b_f, b_t
            tares.append({"t_ns": int(stamp_epoch + round(t_tare * 1e9)), "bias_force_N": b_f.tolist(),
                          "bias_torque_Nm": b_t.tolist()})
    else:
        bias_f, bias_t = np.asarray(sensor["bias_force_N"]), np.asarray(sensor["bias_torque_Nm"])
    w[:, :3] += bias_f + rng.normal(0, sensor["noise_force_N"], (t_w.size, 3))
    w[:, 3:] += bias_t + rng.normal(0, sensor["noise_torque_Nm"], (t_w.size, 3))
    unlimited = np.round(w[:, :3] / ft_lsb_N) * ft_lsb_N
    w[:, :3] = np.clip(unlimited, -ft_range_N, ft_range_N)
    w[:, 3:] = np.round(w[:, 3:] / TORQUE_LSB) * TORQUE_LSB
    return t_w, w, tares, unlimited


def _mark_clipping(truth: list, t_w: np.ndarray, unlimited: np.ndarray, ft_range_N: float, stamp_epoch: int,
                   horizon_s: float) -> None:
    """Where the sensor's range clipped any force reading of the session, give every case the largest
    magnitude on any force axis that a sensor of unlimited range would have read from its onset to
    the horizon (``sensor_peak_N``) and how many of those readings the range clipped
    (``clipped_readings``): ingest must reject exactly the cases with clipped readings. A session
    without clipping keeps its truth as before (the committed samples are what their commands make)."""
    over = np.abs(unlimited) > ft_range_N
    if not over.any():
        return
    stamps = stamp_epoch + np.round(t_w * 1e9).astype(np.int64)
    for c in truth:
        if "onset_ns" not in c:
            continue
        sel = (stamps >= c["onset_ns"]) & (stamps <= c["onset_ns"] + horizon_s * 1e9)
        c["sensor_peak_N"] = float(np.abs(unlimited[sel]).max()) if sel.any() else 0.0
        c["clipped_readings"] = int(np.count_nonzero(over[sel].any(axis=1)))


def _vicon(tl: _Timeline, sensor, rng, stamp_epoch, stream) -> list[Stream]:
    """Hand and impactor poses at 200 Hz with a phase offset: noise, dropped frames, occlusion
    bursts in contact-free time and, rarely, at an onset."""
    n_cases = len(tl.truth)
    t_v = (VICON_PHASE_MS + np.arange(int((tl.total_ms - VICON_PHASE_MS) // VICON_PERIOD_MS)) * VICON_PERIOD_MS) * 1e-3
    onsets = np.array([(c["onset_ns"] - stamp_epoch) * 1e-9 for c in tl.truth if "onset_ns" in c])
    out = []
    for name in ("hand", "robot"):
        v = tl.sample(name, t_v)
        v[:, :3] += rng.normal(0, sensor["vicon_noise_m"], (t_v.size, 3))
        v[:, 3:] = _jitter_quat(v[:, 3:], rng, math.radians(0.1))
        v = _quantize(v, 2.0 ** -15, 2.0 ** -14)
        keep = rng.random(t_v.size) > 0.005
        for _ in range(int(rng.poisson(0.1 * n_cases))):          # occlusions in contact-free time
            t_occ = rng.uniform(0, tl.total_ms * 1e-3)
            if onsets.size and np.min(np.abs(onsets - t_occ)) < 0.4:
                continue
            keep &= ~((t_v >= t_occ) & (t_v < t_occ + rng.uniform(0.02, 0.1)))
        for t_on in onsets:                                        # rare occlusion at an onset
            if rng.random() < 0.015:
                t_occ = t_on + rng.uniform(-0.04, 0.0)
                keep &= ~((t_v >= t_occ) & (t_v < t_occ + rng.uniform(0.03, 0.08)))
        out.append(stream(name, t_v[keep], v[keep], latency_ms=(2.0, 1.5)))
    return out


def _mark_vicon_gaps(truth: list, streams: list[Stream]) -> None:
    """Say in the truth which onsets a Vicon gap falls on (ingest must reject those cases)."""
    occluded = {name: _gaps(s.stamp_ns) for name, s in zip(("wrench", "hand", "robot", "desired"), streams)}
    for c in truth:
        if "onset_ns" in c:
            c["vicon_gap_near_onset"] = bool(any(_gap_near(occluded[n], c["onset_ns"]) for n in ("hand", "robot")))


def _recordings(tl: _Timeline, streams, srng, recording, kind, stamp_epoch, early_end_fraction) -> list[Recording]:
    """What the recorder wrote: everything, or one window per trial (paused: one log of the
    windows; per-trial: one bag each, named in the truth)."""
    if recording == "continuous":
        return [Recording(None, streams, [(int(stamp_epoch), int(stamp_epoch + tl.total_ms * 1_000_000))])]
    windows = []
    prev_end = 0
    for c, t_case, t_end in zip(tl.truth, tl.starts_ms, tl.ends_ms):
        on = c.get("onset_ns", stamp_epoch + t_case * 1_000_000)
        lead = 0.1 if srng.random() < 0.3 else float(srng.uniform(0.1, 1.2))
        start = max(int(on - round(lead * 1e9)), prev_end + 50_000_000)
        if "onset_ns" in c and srng.random() < early_end_fraction:
            stop = int(on + round((HORIZON_S[kind] + float(srng.uniform(0.03, 0.2))) * 1e9))
            c["log_ends_after_onset_s"] = (stop - on) * 1e-9
        else:
            stop = int(stamp_epoch + (t_end + float(srng.uniform(50, 500))) * 1_000_000)
        c["lead_in_s"] = (on - start) * 1e-9
        windows.append((start, stop))
        prev_end = stop
    if recording == "paused":
        return [Recording(None, [_window(s, windows) for s in streams], windows)]
    recordings = []
    for i, win in enumerate(windows):
        name = f"trial_{i:03d}"
        tl.truth[i]["recording"] = name
        recordings.append(Recording(name, [_window(s, [win]) for s in streams], [win]))
    return recordings


def _window(s: Stream, windows) -> Stream:
    keep = np.zeros(s.stamp_ns.size, dtype=bool)
    for a, b in windows:
        keep |= (s.stamp_ns >= a) & (s.stamp_ns < b)
    return Stream(s.topic, s.datatype, s.frame_id, s.child_frame_id, s.stamp_ns[keep], s.values[keep], s.log_ns[keep])


def _stream(name, t_s, values, rng, latency_ms, stamp_epoch=EPOCH_NS, log_offset=0):
    topic, datatype, frame, child = TOPICS[name]
    stamp = stamp_epoch + np.round(t_s * 1e9).astype(np.int64)
    base, scale = latency_ms
    lat = (base + rng.exponential(scale, stamp.size)) * 1e6
    spikes = rng.random(stamp.size) < 0.002                      # occasional scheduling hiccup
    lat[spikes] += rng.uniform(3, 8, int(spikes.sum())) * 1e6
    # the recorder's clock ticks in microseconds
    log = EPOCH_NS + log_offset + (stamp - stamp_epoch)
    return Stream(topic, datatype, frame, child, stamp, values, log + np.round(lat, -3).astype(np.int64))


def _quantize(v, pos_lsb, quat_lsb):
    """Vicon reports positions in mm with limited digits; fixed steps also keep the logs small."""
    out = v.copy()
    out[:, :3] = np.round(v[:, :3] / pos_lsb) * pos_lsb
    out[:, 3:] = np.round(v[:, 3:] / quat_lsb) * quat_lsb
    return out


def _jitter_quat(q, rng, sigma_rad):
    """Each orientation q (rows x, y, z, w) turned by a small random rotation in its own frame
    (about sigma_rad per axis): q ⊗ dq with dq = (n/2, 1), n ~ N(0, sigma_rad^2) per axis."""
    dq = np.column_stack([rng.normal(0, sigma_rad / 2, (q.shape[0], 3)), np.ones(q.shape[0])])
    return (Rotation.from_quat(q) * Rotation.from_quat(dq)).as_quat()


def _gaps(stamps):
    d = np.diff(stamps)
    big = np.flatnonzero(d > 12_000_000)                          # > 2 missing Vicon frames
    return np.column_stack([stamps[big], stamps[big + 1]]) if big.size else np.empty((0, 2), dtype=np.int64)


def _gap_near(gaps, onset_ns, window_ns=30_000_000):
    return bool(np.any((gaps[:, 1] > onset_ns - window_ns) & (gaps[:, 0] < onset_ns + window_ns)))
