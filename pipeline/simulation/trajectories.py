"""The paper's Sec. V-B scenario as a recording: the LWA 4P moving q1 → q2 → q1 three times.

Why a simulator: the verification must be checked against measured collisions (Fig. 4, third
run: "The collision force never exceeds the estimated maximum transient"), so the recording
needs contact forces that come from physics, not from the model being verified.

/joint_states (sensor_msgs/msg/JointState, 100 Hz): each move a joint-space trapezoid at the
LWA 4P's velocity and acceleration limits (only axis 1 moves, by 135°), plus the deflection of
the impedance-controlled arm where the hand strikes it (mapped to the joints through the
pseudo-inverse of the impactor's translational Jacobian), and its return to the path under the
target impedance after each strike.
/vicon/hand/hand (TransformStamped, 200 Hz, robot base frame, 0.25 mm noise): run 1 the hand
rests about 1 m from the path; run 2 it is held just beside the path without touching; run 3
it strikes the tool from there a few times (``strikes``, default 3) while the arm moves, then rests beside
the path. The track goes on for 40 s after the last move, so that slower (verified)
executions still see the hand.
/ft_sensor/wrench (WrenchStamped, 1 kHz, sensor frame = flange frame, while the arm's log
runs): the impactor's weight and inertia, and in run 3 the contact forces.

The strikes reuse the collision simulator's truth physics (``pipeline.simulate``): the same
Hunt–Crossley tissue with its parameter ranges, the same hand on a forearm spring that
retreats after a reaction time, the same impedance-controlled arm of apparent mass M_a around
the recorded path, the same F/T sensor (low-pass, noise, bias, quantisation, range). Only
what differs is new: the impactor moves along the arm's path (a sphere of 20 mm radius at the
end of the default tool of ``nmrf verify-trajectory``, inside its capsule: the centre
``TOOL_OFFSET_M`` beyond the flange's mounting face along its axis), and the hand strikes its face
(the contact normal within 25° of the flange axis), or its outer side where the face trails the
motion at a hand speed of 0.3–1.2 m/s: the range of
deliberate human reaching and tapping movements, below the 2 m/s of ISO 13855. The hand's
velocity is chosen so that, relative to the moving tool, it closes along the face normal;
strikes that could not close at 0.15 m/s or more (the tool running away from a slow hand)
are drawn again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

from nmrf.conventions import TOPIC_HAND, TOPIC_JOINTS, V_HAND_MAX_MPS_DEFAULT
from nmrf.errors import InputError

from ...models.lwa4p import DEFAULT_TOOL_M, JOINT_NAMES, LWA4P
from ..recordings.ros2msg import encode_joint_state
from .sessions import (
    EPOCH_NS,
    FT_LSB,
    FT_RANGE,
    HAND_RANGES,
    IMPACTOR_RADIUS,
    ROBOT,
    TOOL_MASS,
    TORQUE_LSB,
    G,
    H,
    Stream,
    _arm_params,
    _integrate,
    _stream,
    _tilt,
    _tissue_params,
)

Q1 = np.array([np.pi / 2, np.pi / 6, -np.pi / 2, -np.pi / 2, np.pi / 2, 0.0])
Q2 = np.array([-np.pi / 4, np.pi / 6, -np.pi / 2, -np.pi / 2, np.pi / 2, 0.0])
PAUSE_S = 0.6
JOINT_RATE_HZ = 100
HAND_RATE_HZ = 200
WRENCH_RATE_HZ = 1000
TOOL_OFFSET_M = DEFAULT_TOOL_M[0] - IMPACTOR_RADIUS   # LWA 4P: impactor centre beyond the mounting face [m]
STRIKE_PRE_S = 0.15             # simulated window before the planned contact
STRIKE_POST_S = 0.6             # and after it (the arm's impedance settles, the hand retreats)
STRIKE_SPACING_S = 1.3          # between planned contacts: the hand must get back at < 2 m/s
HAND_STRIKE_SPEED_MPS = (0.3, 1.2)
MAX_STRIKES = 3
V_HAND_LIMIT_MPS = V_HAND_MAX_MPS_DEFAULT   # ISO 13855, the occupancy's assumption
HAND_RADIUS_MAX_M = 0.05        # largest hand sphere of the collision simulator
PLAN_ATTEMPTS = 40
SETTLE_S = 3.0                  # after a strike window, the arm's return to the path is followed this long


def trapezoid(q_a, q_b, arm: LWA4P, speed_scale: float = 1.0):
    """Synchronised time-optimal trapezoid: (duration [s], function tau -> (q, qd)), at the joint
    acceleration limits and ``speed_scale`` × the joint velocity limits."""
    dq = q_b - q_a
    vmax, amax = speed_scale * np.asarray(arm.qd_max), np.asarray(arm.qdd_max)
    # per joint duration, then slow every joint to the slowest one
    T = 0.0
    for d, v, a in zip(np.abs(dq), vmax, amax):
        if d < 1e-12:
            continue
        T = max(T, (d / v + v / a) if d > v * v / a else 2.0 * np.sqrt(d / a))
    if T == 0.0:
        return 0.0, lambda tau: (np.tile(q_a, (np.size(tau), 1)), np.zeros((np.size(tau), q_a.size)))
    j = int(np.argmax(np.abs(dq) / np.maximum(vmax, 1e-12)))
    d, v, a = abs(dq[j]), vmax[j], amax[j]
    ta = v / a if d > v * v / a else T / 2.0
    vpk = d / (T - ta)

    def s_of(tau):
        tau = np.clip(np.asarray(tau, dtype=float), 0.0, T)
        acc = vpk / ta
        s = np.where(tau < ta, 0.5 * acc * tau ** 2,
                     np.where(tau < T - ta, 0.5 * acc * ta ** 2 + vpk * (tau - ta),
                              d - 0.5 * acc * (T - tau) ** 2))
        sd = np.where(tau < ta, acc * tau, np.where(tau < T - ta, vpk, acc * (T - tau)))
        return s / d, sd / d

    def f(tau):
        s, sd = s_of(tau)
        return q_a + np.outer(s, dq), np.outer(sd, dq)
    return T, f


@dataclass
class TrajectorySession:
    streams: list
    metadata: dict
    truth: dict
    strikes: list            # per strike: dict of 10 kHz arrays (t, fext, xr, xd, xh) for plots
    impactor: object = None  # the arm whose tool point is the impactor's centre (for plots)


def _hermite(t, t0, t1, p0, v0, p1, v1):
    """Cubic Hermite from (p0, v0) at t0 to (p1, v1) at t1, for times t (K,) -> (K, 3)."""
    T = t1 - t0
    s = np.clip((t - t0) / T, 0.0, 1.0)[:, None]
    return ((2 * s ** 3 - 3 * s ** 2 + 1) * p0 + (s ** 3 - 2 * s ** 2 + s) * T * v0
            + (-2 * s ** 3 + 3 * s ** 2) * p1 + (s ** 3 - s ** 2) * T * v1)


def _hermite_cyl(t, t0, t1, p0, v0, p1, v1):
    """The same in cylinder coordinates about the base axis (angle, radius, height): a hand that
    starts and ends outside the arm's swept circle goes round it, not through it."""
    def cyl(p, v):
        r = math.hypot(p[0], p[1])
        phi = math.atan2(p[1], p[0])
        e_r, e_t = np.array([math.cos(phi), math.sin(phi), 0.0]), np.array([-math.sin(phi), math.cos(phi), 0.0])
        return np.array([phi, r, p[2]]), np.array([float(v @ e_t) / r, float(v @ e_r), v[2]])
    c0, w0 = cyl(p0, v0)
    c1, w1 = cyl(p1, v1)
    c1[0] = c0[0] + (c1[0] - c0[0] + math.pi) % (2 * math.pi) - math.pi
    c = _hermite(t, t0, t1, c0, w0, c1, w1)
    return np.column_stack([c[:, 1] * np.cos(c[:, 0]), c[:, 1] * np.sin(c[:, 0]), c[:, 2]])


class _Nominal:
    """The planned joint motion q(t), q'(t) [rad, rad/s] for any times t [s]."""

    def __init__(self, pieces, q_start, arm):
        self.pieces, self.q_start, self.arm = pieces, q_start, arm

    def __call__(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        q = np.tile(self.q_start, (t.size, 1))
        qd = np.zeros_like(q)
        for t0, T, f, _qa, _qb in self.pieces:
            sel = t >= t0
            if np.any(sel):
                qq, vv = f(t[sel] - t0)
                q[sel], qd[sel] = qq, np.where((t[sel] - t0 <= T)[:, None], vv, 0.0)
        return q, qd


def _plan_strikes(rng, n, moves, impactor, nominal, after_s):
    """(t_contact, face normal, hand velocity, closing speed) for n strikes during the given moves,
    in time order, each at least STRIKE_SPACING_S after the one before, while the tool moves."""
    spans = [(t0 + 0.15 * T, t0 + 0.85 * T) for t0, T in moves]
    plans, t_min = [], max(after_s + STRIKE_PRE_S, spans[0][0])
    for _ in range(n):
        t_s = t_min + float(rng.uniform(0.0, 0.2))
        for attempt in range(200):
            span = next((sp for sp in spans if t_s <= sp[1]), None)
            if span is None:
                raise InputError(f"trajectory simulation: could not place {n} strikes "
                                 f"{STRIKE_SPACING_S:g} s apart while the arm moves in run 3")
            t_s = max(t_s, span[0])
            v_tool = _impactor_velocity(impactor, nominal, t_s)
            n_face = _strike_normal(impactor, nominal, t_s, v_tool, rng)
            v_h = float(rng.uniform(*HAND_STRIKE_SPEED_MPS))
            vn = float(v_tool @ n_face)
            disc = vn * vn - float(v_tool @ v_tool) + v_h * v_h
            closing = vn + math.sqrt(disc) if disc >= 0 else -1.0
            if closing >= 0.15:
                break
            if attempt % 10 == 9:
                t_s += 0.02                # the tool keeps running away from the hand: a little later
        plans.append((t_s, n_face, v_tool - closing * n_face, closing))
        t_min = t_s + STRIKE_SPACING_S
    return plans


def _strike_normal(impactor, nominal, t, v_tool, rng):
    """Where the hand hits the impactor (unit normal, robot -> hand): its face when the face leads
    the motion; its outer side (away from the base, where no other link is) when the face trails,
    so that the hand never has to reach through the arm. Tilted randomly by up to 25°."""
    axis = _flange_axis(nominal, t)
    if float(axis @ v_tool) < 0.0:
        q, _ = nominal(t)
        p = impactor.tool_point(q[0])
        axis = np.array([p[0], p[1], 0.0]) / math.hypot(p[0], p[1])
    return _tilt(axis, math.radians(25.0), rng)


def _flange_axis(nominal, t):
    q, _ = nominal(t)
    arm = nominal.arm
    return arm.frames(q[0])[arm.flange_frame, :3, 2]


def _impactor_velocity(impactor, nominal, t, h=1e-4):
    qa, _ = nominal(t - h)
    qb, _ = nominal(t + h)
    return (impactor.tool_point(qb[0]) - impactor.tool_point(qa[0])) / (2 * h)


def _simulate_strike(rng, plan, nominal, impactor: LWA4P):
    """One strike with the collision simulator's physics, on the window around its planned contact."""
    t_s, n_face, vel_h, closing = plan
    arm = _arm_params(rng)
    tissue = _tissue_params(rng, "unconstrained")
    v_tool = _impactor_velocity(impactor, nominal, t_s)
    hr = HAND_RANGES
    hand = {"mass_kg": float(rng.uniform(*hr["hand_mass_kg"])), "radius_m": float(rng.uniform(*hr["hand_radius_m"])),
            "arm_stiffness_N_per_m": float(rng.uniform(*hr["arm_stiffness_N_per_m"])),
            "arm_damping_Ns_per_m": float(rng.uniform(*hr["arm_damping_Ns_per_m"])),
            "reaction_time_s": float(rng.uniform(*hr["reaction_time_s"])),
            "retreat_speed_rel_mps": float(rng.uniform(*hr["retreat_speed_rel_mps"]))}
    # after the reaction time the forearm pulls the hand back off the tool: away along the normal,
    # relative to the moving tool (the collision simulator's retreat, in the tool's frame)
    v_ret = v_tool + hand["retreat_speed_rel_mps"] * n_face
    hand["retreat_speed_mps"] = float(np.linalg.norm(v_ret))
    retreat_dir = v_ret / np.linalg.norm(v_ret)
    K = int(round((STRIKE_PRE_S + STRIKE_POST_S) / H)) + 1
    w0 = t_s - STRIKE_PRE_S
    tt = w0 + np.arange(K) * H
    q, _ = nominal(tt)
    xd = impactor.tool_point(q)
    vd = np.gradient(xd, H, axis=0)
    ad = np.gradient(vd, H, axis=0)
    R = IMPACTOR_RADIUS + hand["radius_m"]
    xh_contact = xd[int(round(STRIKE_PRE_S / H))] + R * n_face
    xh0 = xh_contact - vel_h * STRIKE_PRE_S
    xr, vr, ar, xh, vh, fext, onset, contacts = _integrate(
        "unconstrained", K, xd[0].copy(), xd, vd, ad, arm, tissue, hand, xh0, vel_h, retreat_dir, vr0=vd[0])
    fmag = np.linalg.norm(fext, axis=1)
    truth = {"t_planned_s": t_s, "hand_speed_mps": float(np.linalg.norm(vel_h)), "closing_speed_mps": closing,
             "face_normal": n_face.tolist(), "contact": onset is not None, "n_contacts": len(contacts),
             "max_deflection_m": float(np.linalg.norm(xr - xd, axis=1).max()),
             "gap_at_window_end_m": float(np.linalg.norm(xh[-1] - xr[-1]) - R),
             "arm": arm, "tissue": tissue, "hand": hand}
    if onset is not None:
        n_on = (xh[onset] - xr[onset]) / np.linalg.norm(xh[onset] - xr[onset])
        truth.update({"onset_s": float(tt[onset]), "peak_force_N": float(fmag.max()),
                      "v_r0": float(vr[onset] @ n_on), "v_h0": float(vh[onset] @ n_on), "normal": n_on.tolist(),
                      "contact_end_s": float(tt[contacts[-1][1]])})
    return {"t": tt, "xr": xr, "vr": vr, "ar": ar, "xd": xd, "vd": vd, "xh": xh, "vh": vh, "fext": fext,
            "q": q, "truth": truth}


def _deflection(t, sims):
    """The impactor's deviation from the planned path [m] and its rate [m/s] at times t (K,): the
    collision simulation inside each strike window; after it, the target impedance (eq. 6 with no
    contact force, m_r e'' + d_r e' + k_r e = 0) brings the arm back onto the path."""
    e = np.zeros((t.size, 3))
    de = np.zeros((t.size, 3))
    for s in sims:
        w0, w1 = s["t"][0], s["t"][-1]
        inside = (t >= w0) & (t <= w1)
        idx = np.clip(np.round((t[inside] - w0) / H).astype(int), 0, s["t"].size - 1)
        e[inside] += (s["xr"] - s["xd"])[idx]
        de[inside] += (s["vr"] - s["vd"])[idx]
        after = (t > w1) & (t <= w1 + SETTLE_S)
        if np.any(after):
            A = np.array([[0.0, 1.0], [-ROBOT.k_r / ROBOT.m_r, -ROBOT.d_r / ROBOT.m_r]])
            lam, V = np.linalg.eig(A)
            z0 = np.stack([s["xr"][-1] - s["xd"][-1], s["vr"][-1] - s["vd"][-1]])      # (2, 3)
            c = np.linalg.solve(V, z0.astype(complex))                                # (2, 3)
            ex = np.exp(np.outer(t[after] - w1, lam))                                 # (k, 2)
            z = np.einsum("ij,kj,jd->kid", V, ex, c).real                             # (k, 2, 3)
            e[after] += z[:, 0]
            de[after] += z[:, 1]
    return e, de


#: the LWA 4P's waypoint of the hand's way from far to beside the path (base frame) [m]
LWA4P_HAND_WAYPOINT = np.array([0.55, -0.75, 0.33])
HAND_LEG_S = 1.2                # shortest leg of the hand's way to the path [s]
HAND_TRAVEL_MPS = 1.5           # peak hand speed on its ways between places (below ISO 13855's 2 m/s)


def _hand_track(th, sims, far, beside, run2, wp=LWA4P_HAND_WAYPOINT, legs=(HAND_LEG_S, HAND_LEG_S), cyl=False):
    """Hand centre [m] at times th: far, then beside the path for run 2, then each strike."""
    p = np.tile(far, (th.size, 1))
    # far -> beside for run 2, round the arm's reach, in two legs of at most ~1.5 m/s
    way = _hermite_cyl if cyl else _hermite
    for a, b, t0, t1 in ((far, wp, run2 - legs[0] - legs[1], run2 - legs[1]), (wp, beside, run2 - legs[1], run2)):
        sel = th >= t0
        p[sel] = way(th[sel], t0, t1, a, np.zeros(3), b, np.zeros(3))
    prev_p, prev_v, prev_t = beside, np.zeros(3), run2
    for s in sims:
        w0, w1 = s["t"][0], s["t"][-1]
        sel = (th >= prev_t) & (th < w0)
        p[sel] = _hermite_cyl(th[sel], prev_t, w0, prev_p, prev_v, s["xh"][0], s["vh"][0])
        sel = (th >= w0) & (th <= w1)
        p[sel] = s["xh"][np.clip(np.round((th[sel] - w0) / H).astype(int), 0, s["t"].size - 1)]
        prev_p, prev_v, prev_t = s["xh"][-1], s["vh"][-1], w1
    if sims:                          # back to rest beside the path
        sel = th > prev_t
        p[sel] = _hermite_cyl(th[sel], prev_t, prev_t + 1.2, prev_p, prev_v, beside, np.zeros(3))
    return p


#: any arm but the LWA 4P: its tool's peak speed in the scenario [m/s], about the LWA 4P's own
#: (0.59 m/s at its joint limits): strikes as in the paper's runs, and time for the hand between them
TOOL_SPEED_MPS = 0.6


def _speed_scale(q_a, q_b, impactor) -> float:
    """The fraction of its joint velocity limits at which an arm moves so that its tool's peak
    speed is TOOL_SPEED_MPS (1 if it is slower at the limits): a collaborative pick-and-place,
    and time for the hand between strikes."""
    T, f = trapezoid(q_a, q_b, impactor)
    q, _ = f(np.linspace(0.0, T, 400))
    v = float(np.max(np.linalg.norm(np.diff(impactor.tool_point(q), axis=0), axis=1)) / (T / 399))
    return min(1.0, TOOL_SPEED_MPS / v) if v > 0 else 1.0


def _hand_places(arm, q_a, move, r_path, z):
    """(far, waypoint, beside, leg durations [s]) of the hand for any arm, from the tool's sweep
    in the first move: beside the path 0.2 m outside it at the middle of the sweep; far 0.55 m
    outside it and 78° past the sweep's end, the waypoint 0.48 m outside just past that end (the
    LWA 4P's layout, turned to the arm's sweep); each leg slow enough for HAND_TRAVEL_MPS."""
    _t0, T, f, _qa, _qb = move
    q, _ = f(np.linspace(0.0, T, 64))
    P = arm.tool_point(q)
    phi = np.unwrap(np.arctan2(P[:, 1], P[:, 0]))
    e = 1.0 if phi[-1] >= phi[0] else -1.0
    mid, end = float(phi[len(phi) // 2]), float(phi[-1])

    def at(angle, radius, height):
        return np.array([math.cos(angle) * radius, math.sin(angle) * radius, height])
    beside = at(mid, r_path + 0.20, z)
    far = at(end + e * math.radians(78.0), r_path + 0.55, z)
    wp = at(end + e * math.radians(9.0), r_path + 0.48, z)

    def leg(a, b):               # arc length round the base axis; Hermite peak = 1.5 × mean speed
        ra, rb = math.hypot(a[0], a[1]), math.hypot(b[0], b[1])
        dphi = abs((math.atan2(b[1], b[0]) - math.atan2(a[1], a[0]) + math.pi) % (2 * math.pi) - math.pi)
        dist = math.hypot(max(ra, rb) * dphi, math.hypot(ra - rb, b[2] - a[2]))
        return max(HAND_LEG_S, 1.5 * dist / HAND_TRAVEL_MPS)
    return far, wp, beside, (leg(far, wp), leg(wp, beside))


def _hand_checks(th, p, sims, nominal, impactor, t_end):
    """(largest hand speed [m/s], smallest hand-centre distance to the impactor's surface [m]
    outside the strike windows, while the arm's log runs)."""
    speed = float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) * HAND_RATE_HZ)
    free = th <= t_end
    for s in sims:
        free &= ~((th >= s["t"][0]) & (th <= s["t"][-1]))
    qh, _ = nominal(th[free])
    tool = impactor.tool_point(qh) + _deflection(th[free], sims)[0]
    clearance = float(np.min(np.linalg.norm(p[free] - tool, axis=1))) - IMPACTOR_RADIUS
    return speed, clearance


POSE_SAMPLES = 3000             # random configurations searched for a pick pose
SWING_DEG = (60.0, 135.0)       # joint 1's swing from pick to place: at least, at most


def _base_axis_joint(arm) -> bool:
    """Whether joint 1 turns about the base z axis through the base origin (what the hand's
    placement round the arm assumes)."""
    F = arm.frames(np.zeros(arm.n_joints))
    p, ax = arm.joint_axes(F)
    return abs(abs(float(ax[0][2])) - 1.0) < 1e-6 and float(np.hypot(p[0][0], p[0][1])) < 1e-6


def _clear_of_floor(arm, q) -> np.ndarray:
    """(m,) whether every capsule behind joint 2 stays above the base's xy plane less 5 cm."""
    p1, p2, r = arm.capsules(q)
    moved = np.asarray(arm._arrays()["frame"]) >= (arm.first_moved[1] if arm.n_joints > 1 else 0)
    low = np.minimum(p1[..., 2], p2[..., 2]) - r
    return np.all(low[..., moved] >= -0.05, axis=-1)


def plan_poses(arm, rng) -> tuple[np.ndarray, np.ndarray]:
    """A pick and a place pose of ``arm`` for the scenario, both within its joint limits.

    Pick: among random configurations (drawn in the joint limits, continuous joints in ±π), one
    whose tool point lies in front of the arm at 35–75 % of its reach, 5–60 % of the reach above
    the base, with the tool pointing down (within 45°) and no link below the base plane; the one
    with the most room to the joint limits wins. Place: the same pose with joint 1 swung by up to
    135° (at least 60°) within its limits: a pick-and-place round the base, as on the LWA 4P."""
    if not _base_axis_joint(arm):
        raise InputError(f"trajectory simulation: joint 1 of the {arm.name} does not turn about the base z axis; "
                         "give the pick and place poses with {option}", option="poses")
    n = arm.n_joints
    lo = np.where(np.isfinite(arm.q_min), arm.q_min, -np.pi)
    hi = np.where(np.isfinite(arm.q_max), arm.q_max, np.pi)
    lo, hi = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
    reach = float(arm.lever_arms()[0])
    Q = lo + (hi - lo) * rng.random((POSE_SAMPLES, n))
    P = arm.tool_point(Q)
    F = arm.frames(Q)
    down = -F[:, arm.flange_frame, 2, 2]                              # flange z axis · (-z)
    rho, z = np.hypot(P[:, 0], P[:, 1]), P[:, 2]
    ok = ((rho >= 0.35 * reach) & (rho <= 0.75 * reach) & (z >= 0.05 * reach) & (z <= 0.6 * reach)
          & (down >= math.cos(math.radians(45.0))) & _clear_of_floor(arm, Q))
    swing_room = np.maximum(Q[:, 0] - lo[0], hi[0] - Q[:, 0])
    ok &= swing_room >= math.radians(SWING_DEG[0])
    if not np.any(ok):
        raise InputError(f"trajectory simulation: no pick pose of the {arm.name} found in {POSE_SAMPLES} random "
                         "configurations (tool down, in front at mid reach); give the poses with {option}", option="poses")
    span = hi - lo
    room = np.min(np.minimum(Q - lo, hi - Q)[:, 1:] / span[1:], axis=1) if n > 1 else np.ones(len(Q))
    k = int(np.argmax(np.where(ok, room, -np.inf)))
    q_a = Q[k].copy()
    q_b = q_a.copy()
    up, dn = hi[0] - q_a[0], q_a[0] - lo[0]
    swing = min(math.radians(SWING_DEG[1]), max(up, dn))
    q_b[0] = q_a[0] + swing if up >= dn else q_a[0] - swing
    return q_a, q_b


def read_poses(path, arm) -> tuple[np.ndarray, np.ndarray]:
    """Pick and place poses from a JSON file ``{"pick": [rad...], "place": [rad...]}`` (one value
    per joint of ``arm``, in its joint order; m for prismatic joints), checked against its limits."""
    import json
    from pathlib import Path
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable JSON poses file ({exc})") from None
    out = []
    for key in ("pick", "place"):
        v = doc.get(key) if isinstance(doc, dict) else None
        if not isinstance(v, list) or len(v) != arm.n_joints or not all(isinstance(x, (int, float)) for x in v):
            raise InputError(f"{path}: {key!r} must be a list of {arm.n_joints} joint values "
                             f"({', '.join(arm.joint_names)}) [rad]")
        q = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(q)) or not arm.within_limits(q):
            raise InputError(f"{path}: the {key} pose is outside the joint limits of the {arm.name}")
        out.append(q)
    if np.allclose(out[0], out[1]):
        raise InputError(f"{path}: the pick and place poses are the same")
    return out[0], out[1]


def poses_for(arm, rng=None) -> tuple[np.ndarray, np.ndarray]:
    """The two poses of the scenario for any arm: ``plan_poses`` (seeded by ``rng``)."""
    return plan_poses(arm, rng if rng is not None else np.random.default_rng(0))


def simulate_trajectory(seed: int = 0, arm=None, strikes: int = MAX_STRIKES,
                        poses: tuple[np.ndarray, np.ndarray] | None = None) -> TrajectorySession:
    """The scenario on the LWA 4P, or on ``arm`` (any ``SerialRobot``, e.g. from a URDF) between
    ``poses`` (pick, place) or poses planned for it (``plan_poses``); the impactor sits at the end
    of the arm's tool (the default tool if it has none)."""
    if not 0 <= strikes <= MAX_STRIKES:
        raise InputError(f"trajectory simulation: {strikes} strikes requested, run 3 holds 0 to {MAX_STRIKES}")
    rng = np.random.default_rng(seed)
    if arm is None:
        arm, (q_a, q_b), names = LWA4P(), (Q1, Q2), JOINT_NAMES
    else:
        (q_a, q_b), names = (poses if poses is not None else plan_poses(arm, rng)), arm.joint_names
    if poses is not None:
        q_a, q_b = (np.asarray(x, dtype=float) for x in poses)
    tool_len = arm.tool.length if arm.tool.length > IMPACTOR_RADIUS else DEFAULT_TOOL_M[0]
    impactor_offset = tool_len - IMPACTOR_RADIUS
    impactor = arm.with_tool(impactor_offset, 0.0)       # its tool point: the impactor's centre
    moves = [(q_a, q_b), (q_b, q_a)] * 3
    scale = 1.0 if isinstance(arm, LWA4P) else _speed_scale(q_a, q_b, impactor)
    t, pieces, starts = 0.5, [], []
    for qa, qb in moves:
        T, f = trapezoid(qa, qb, arm, scale)
        pieces.append((t, T, f, qa, qb))
        starts.append(t)
        t += T + PAUSE_S
    t_end = t
    nominal = _Nominal(pieces, q_a, arm)

    far, beside, run2, strike = _hand_and_strikes(rng, seed, strikes, arm, q_a, pieces, starts, nominal,
                                                  impactor, t_end)
    th, p_true, sims, speed, clearance, draws = strike
    # the log runs on until the arm has returned to the path after the last strike: a recording that
    # ends with the arm still moving is refused by verify-trajectory (it cannot be stopped soundly)
    if sims:
        t_end = max(t_end, max(float(x["t"][-1]) for x in sims) + SETTLE_S)
    joints = _joint_stream(t_end, nominal, sims, impactor, names)
    hand = _hand_stream(rng, th, p_true)
    wrench, sensor = _wrench_stream(rng, t_end, nominal, arm, impactor, impactor_offset, sims)

    truth = {"format": "nmrf-trajectory-truth/2", "moves_start_s": starts, "duration_s": t_end,
             "q1": q_a.tolist(), "q2": q_b.tolist(), "joint_names": list(names), "hand_far": far.tolist(), "hand_beside_path": beside.tolist(),
             "run_2_hand_from_s": run2, "strike_windows_s": [[float(x["t"][0]), float(x["t"][-1])] for x in sims], "tool_offset_m": impactor_offset, "impactor_radius_m": IMPACTOR_RADIUS,
             "max_hand_speed_mps": speed, "sensor": sensor, "plan_draws": draws,
             "min_hand_clearance_between_strikes_m": clearance,
             "strikes": [s["truth"] for s in sims]}
    meta = {"kind": "trajectory", "robot": "Schunk LWA 4P" if isinstance(arm, LWA4P) else arm.name,
            "generator": "nmrf simulate", "seed": str(seed)}
    return TrajectorySession([joints, hand, wrench], meta, truth, sims, impactor)


def _hand_and_strikes(rng, seed: int, strikes: int, arm, q_a, pieces, starts, nominal, impactor, t_end):
    """Where the hand is in the three runs — far (run 1), beside the path (run 2), striking the tool
    (run 3); base frame, metres — and run 3's strikes: (far, beside, run 2's start [s],
    (hand times [s], true hand track, simulated strikes, largest hand speed, clearance, plan draws))."""
    z = float(arm.tool_point(q_a)[2])
    r_path = float(np.linalg.norm(arm.tool_point(q_a)[:2]))
    generic = not isinstance(arm, LWA4P)             # the LWA 4P keeps the paper's placement (the sample's)
    if generic:
        far, wp, beside, legs = _hand_places(arm, q_a, pieces[0], r_path, z)
    else:
        phi = np.radians(30.0)
        far = np.array([-0.55, -0.85, 0.30])           # about 1 m from the swept path
        beside = np.array([np.cos(phi), np.sin(phi), 0.0]) * (r_path + 0.20) + np.array([0, 0, z])
        wp, legs = LWA4P_HAND_WAYPOINT, (HAND_LEG_S, HAND_LEG_S)
    run2 = starts[2] - 0.3                           # the hand is beside the path from here
    # whole strike plans are drawn until the hand keeps to the occupancy's assumptions (never faster
    # than the 2 m/s of ISO 13855) and to the simulated windows: each contact is over 0.1 s before its
    # window ends, and the hand never passes through the impactor between strikes (no contact there)
    th = np.arange(int(round((t_end + 40.0) * HAND_RATE_HZ)) + 1) / HAND_RATE_HZ
    for attempt in range(PLAN_ATTEMPTS):  # noqa: B007 - the number of draws is reported after the loop
        plans = _plan_strikes(rng, strikes, [(pieces[4][0], pieces[4][1]), (pieces[5][0], pieces[5][1])],
                              impactor, nominal, after_s=starts[4])
        sims = [_simulate_strike(rng, p, nominal, impactor) for p in plans]
        p_true = _hand_track(th, sims, far, beside, run2, wp, legs, cyl=generic)
        speed, clearance = _hand_checks(th, p_true, sims, nominal, impactor, t_end)
        parted = all(x["truth"]["contact"] and x["truth"]["contact_end_s"] < x["t"][-1] - 0.1 for x in sims)
        if speed <= V_HAND_LIMIT_MPS and clearance >= HAND_RADIUS_MAX_M + 0.005 and parted:
            break
    else:
        raise InputError(f"trajectory simulation: seed {seed}: no strike plan in {PLAN_ATTEMPTS} draws keeps the hand "
                         f"below {V_HAND_LIMIT_MPS:g} m/s, off the tool by the end of each strike window and clear of it between strikes")
    return far, beside, run2, (th, p_true, sims, speed, clearance, attempt + 1)


def _joint_stream(t_end: float, nominal, sims, impactor, names) -> Stream:
    """/joint_states: the plan plus the arm's deflection by the strikes (J⁺ of the impactor point)."""
    tj = np.arange(int(round(t_end * JOINT_RATE_HZ)) + 1) / JOINT_RATE_HZ
    q, qd = nominal(tj)
    e, de = _deflection(tj, sims)
    dt_j = 1e-4                      # the pseudo-inverse turns with the arm: its rate, by central differences
    for i in np.flatnonzero(np.any(e != 0.0, axis=1)):
        Jp = np.linalg.pinv(impactor.jacobian(q[i]))
        qa, _ = nominal(tj[i] - dt_j)
        qb, _ = nominal(tj[i] + dt_j)
        dJp = (np.linalg.pinv(impactor.jacobian(qb[0])) - np.linalg.pinv(impactor.jacobian(qa[0]))) / (2 * dt_j)
        q[i] = q[i] + Jp @ e[i]
        qd[i] = qd[i] + Jp @ de[i] + dJp @ e[i]      # d/dt (J⁺ e): the logged velocity is that of the logged position
    stamps = EPOCH_NS + np.round(tj * 1e9).astype(np.int64)
    payloads = [encode_joint_state(int(s), "", list(names), qq, vv, []) for s, qq, vv in zip(stamps, q, qd)]
    joints = Stream(TOPIC_JOINTS, "sensor_msgs/msg/JointState", "", None, stamps, q, stamps + 300_000)
    joints.payloads = payloads
    return joints


def _hand_stream(rng, th, p_true) -> Stream:
    """The Vicon hand track: the true track plus 0.25 mm of noise, with its transport latency."""
    p = p_true + rng.normal(0.0, 0.00025, p_true.shape)
    vals = np.column_stack([p, np.tile([0.0, 0.0, 0.0, 1.0], (th.size, 1))])
    hs = EPOCH_NS + np.round(th * 1e9).astype(np.int64)
    return Stream(TOPIC_HAND, "geometry_msgs/msg/TransformStamped", "world", "hand", hs, vals,
                  hs + (2e6 + rng.exponential(1.5e6, hs.size)).astype(np.int64))


def _wrench_stream(rng, t_end: float, nominal, arm, impactor, impactor_offset: float, sims) -> tuple[Stream, dict]:
    """The F/T sensor in the flange frame: the weight and inertia of the tool beyond it, the contact
    forces of the strikes through the sensor's low-pass, bias, noise and resolution; and its truth."""
    sensor = {"bias_force_N": rng.uniform(-3, 3, 3).tolist(), "bias_torque_Nm": rng.uniform(-0.15, 0.15, 3).tolist(),
              "noise_force_N": float(rng.uniform(0.05, 0.15)), "noise_torque_Nm": 0.003,
              "bandwidth_Hz": float(rng.uniform(300, 600))}
    tw = np.arange(int(round(t_end * WRENCH_RATE_HZ)) + 1) / WRENCH_RATE_HZ
    qw, _ = nominal(tw)
    Fr = arm.frames(qw)[:, arm.flange_frame, :3, :3]                  # (K, 3, 3) flange frame
    pw = impactor.tool_point(qw)
    aw = np.gradient(np.gradient(pw, 1.0 / WRENCH_RATE_HZ, axis=0), 1.0 / WRENCH_RATE_HZ, axis=0)
    aw += np.gradient(_deflection(tw, sims)[1], 1.0 / WRENCH_RATE_HZ, axis=0)      # the return to the path
    f_world = TOOL_MASS * (G[None, :] - aw)
    f_sens = np.einsum("kji,kj->ki", Fr, f_world)                    # R^T f
    r_tool = impactor_offset * Fr[:, :, 2]
    t_sens = np.einsum("kji,kj->ki", Fr, np.cross(r_tool, f_world))
    filt = scipy.signal.butter(2, sensor["bandwidth_Hz"], fs=1.0 / H)
    for s in sims:
        fs, ts = _strike_wrench(s, arm, impactor_offset, filt)
        w0, w1 = s["t"][0], s["t"][-1]
        sel = (tw >= w0) & (tw <= w1)
        idx = np.clip(np.round((tw[sel] - w0) / H).astype(int), 0, s["t"].size - 1)
        f_sens[sel], t_sens[sel] = fs[idx], ts[idx]
    w = np.column_stack([f_sens, t_sens])
    w[:, :3] += np.asarray(sensor["bias_force_N"]) + rng.normal(0, sensor["noise_force_N"], (tw.size, 3))
    w[:, 3:] += np.asarray(sensor["bias_torque_Nm"]) + rng.normal(0, sensor["noise_torque_Nm"], (tw.size, 3))
    w[:, :3] = np.clip(np.round(w[:, :3] / FT_LSB) * FT_LSB, -FT_RANGE, FT_RANGE)
    w[:, 3:] = np.round(w[:, 3:] / TORQUE_LSB) * TORQUE_LSB
    return _stream("wrench", tw, w, rng, latency_ms=(0.3, 0.7)), sensor


def _strike_wrench(s, arm, impactor_offset: float, filt) -> tuple[np.ndarray, np.ndarray]:
    """One strike's force [N] and torque [N·m] in the flange frame at the simulation's steps: the
    contact force acts at the impactor's surface, the tool's weight and inertia at its centre;
    both through the sensor's low-pass, which starts settled at the first value."""
    qs = s["q"]
    Rs = arm.frames(qs)[:, arm.flange_frame, :3, :3]
    fw = s["fext"] + TOOL_MASS * (G[None, :] - s["ar"])
    fs = np.einsum("kji,kj->ki", Rs, fw)
    fn = np.linalg.norm(s["fext"], axis=1)
    r = impactor_offset * Rs[:, :, 2]
    on = fn > 0
    r[on] -= s["fext"][on] / fn[on, None] * IMPACTOR_RADIUS
    ts = np.einsum("kji,kj->ki", Rs, np.cross(r, fw))
    b, a = filt
    zi = scipy.signal.lfilter_zi(b, a)
    fs = np.column_stack([scipy.signal.lfilter(b, a, fs[:, j], zi=zi * fs[0, j])[0] for j in range(3)])
    ts = np.column_stack([scipy.signal.lfilter(b, a, ts[:, j], zi=zi * ts[0, j])[0] for j in range(3)])
    return fs, ts
