"""The paper's Sec. V-B scenario as a recording: the LWA 4P moving q1 → q2 → q1 three times.

/joint_states (sensor_msgs/msg/JointState, 100 Hz) at nominal speed: each move a joint-space
trapezoid at the LWA 4P's velocity and acceleration limits (only axis 1 moves, by 135°).
/vicon/hand/hand (TransformStamped, 200 Hz, robot base frame, 0.25 mm noise): run 1 the hand
rests about 1 m from the path; run 2 it is held just beside the path without touching;
run 3 it is placed on the path, so the arm hits it. The track goes on for 40 s after the
last move, so that slower (verified) executions still see the hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmrf.conventions import TOPIC_HAND, TOPIC_JOINTS
from nmrf.models.lwa4p import JOINT_NAMES, LWA4P
from nmrf.pipeline.ros2msg import encode_joint_state
from nmrf.pipeline.simulate import EPOCH_NS, Stream

Q1 = np.array([np.pi / 2, np.pi / 6, -np.pi / 2, -np.pi / 2, np.pi / 2, 0.0])
Q2 = np.array([-np.pi / 4, np.pi / 6, -np.pi / 2, -np.pi / 2, np.pi / 2, 0.0])
PAUSE_S = 0.6
JOINT_RATE_HZ = 100
HAND_RATE_HZ = 200


def trapezoid(q_a, q_b, arm: LWA4P):
    """Synchronised time-optimal trapezoid: (duration [s], function tau -> (q, qd))."""
    dq = q_b - q_a
    vmax, amax = np.asarray(arm.qd_max), np.asarray(arm.qdd_max)
    # per joint duration, then slow every joint to the slowest one
    T = 0.0
    for d, v, a in zip(np.abs(dq), vmax, amax):
        if d < 1e-12:
            continue
        T = max(T, (d / v + v / a) if d > v * v / a else 2.0 * np.sqrt(d / a))
    if T == 0.0:
        return 0.0, lambda tau: (np.tile(q_a, (np.size(tau), 1)), np.zeros((np.size(tau), 6)))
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


def poses_for(arm) -> tuple[np.ndarray, np.ndarray]:
    """The two poses of the scenario for any arm: the LWA 4P's (axis 1 swings from 90° to -45°,
    the others bent), cut to the robot's joint count and clipped into its limits. The hand
    placement below assumes, as for the LWA 4P, that joint 1 turns about the base z axis."""
    n = arm.n_joints
    qa = np.zeros(n)
    qa[:min(n, 6)] = Q1[:min(n, 6)]
    qb = qa.copy()
    qb[0] = Q2[0]
    lo, hi = np.asarray(arm.q_min, dtype=float), np.asarray(arm.q_max, dtype=float)
    return np.clip(qa, lo, hi), np.clip(qb, lo, hi)


def simulate_trajectory(seed: int = 0, arm=None) -> TrajectorySession:
    """The scenario on the LWA 4P, or on ``arm`` (any ``SerialRobot``, e.g. from a URDF)."""
    rng = np.random.default_rng(seed)
    if arm is None:
        arm, (q_a, q_b), names = LWA4P(), (Q1, Q2), JOINT_NAMES
    else:
        (q_a, q_b), names = poses_for(arm), arm.joint_names
    moves = [(q_a, q_b), (q_b, q_a)] * 3
    t, pieces, starts = 0.5, [], []
    for qa, qb in moves:
        T, f = trapezoid(qa, qb, arm)
        pieces.append((t, T, f, qa, qb))
        starts.append(t)
        t += T + PAUSE_S
    t_end = t
    tj = np.arange(int(round(t_end * JOINT_RATE_HZ)) + 1) / JOINT_RATE_HZ
    q = np.tile(q_a, (tj.size, 1))
    qd = np.zeros_like(q)
    for t0, T, f, _qa, _qb in pieces:
        sel = tj >= t0
        qq, vv = f(tj[sel] - t0)
        q[sel], qd[sel] = qq, np.where((tj[sel] - t0 <= T)[:, None], vv, 0.0)
    stamps = EPOCH_NS + np.round(tj * 1e9).astype(np.int64)
    payloads = [encode_joint_state(int(s), "", list(names), qq, vv, []) for s, qq, vv in zip(stamps, q, qd)]
    joints = Stream(TOPIC_JOINTS, "sensor_msgs/msg/JointState", "", None, stamps, q, stamps + 300_000)
    joints.payloads = payloads

    # the hand: far (run 1), beside the path (run 2), on the path (run 3); base frame, metres
    z = float(arm.tool_point(q_a)[2])
    r_path = float(np.linalg.norm(arm.tool_point(q_a)[:2]))
    phi = np.radians(30.0)
    far = np.array([-0.55, -0.85, 0.30])           # about 1 m from the swept path
    beside = np.array([np.cos(phi), np.sin(phi), 0.0]) * (r_path + 0.20) + np.array([0, 0, z])
    on_path = np.array([np.cos(phi), np.sin(phi), 0.0]) * r_path + np.array([0, 0, z])
    th = np.arange(int(round((t_end + 40.0) * HAND_RATE_HZ)) + 1) / HAND_RATE_HZ
    run2, run3 = starts[2] - 0.3, starts[4] - 0.3
    p = np.tile(far, (th.size, 1))
    for t_go, target in ((run2, beside), (run3, on_path)):
        x = np.clip((th - t_go) / 0.6, 0.0, 1.0)[:, None]
        s = (1 - np.cos(np.pi * x)) / 2
        p = np.where((th >= t_go)[:, None], p * (1 - s) + target * s, p)
    # between runs 2 and 3 the hand goes back to rest far away
    back = (th >= starts[4] - 1.4) & (th < run3)
    x = np.clip((th[back] - (starts[4] - 1.4)) / 0.5, 0.0, 1.0)[:, None]
    p[back] = beside * (1 - (1 - np.cos(np.pi * x)) / 2) + far * ((1 - np.cos(np.pi * x)) / 2)
    p = p + rng.normal(0.0, 0.00025, p.shape)
    vals = np.column_stack([p, np.tile([0.0, 0.0, 0.0, 1.0], (th.size, 1))])
    hs = EPOCH_NS + np.round(th * 1e9).astype(np.int64)
    hand = Stream(TOPIC_HAND, "geometry_msgs/msg/TransformStamped", "world", "hand", hs, vals,
                  hs + (2e6 + rng.exponential(1.5e6, hs.size)).astype(np.int64))
    truth = {"format": "nmrf-trajectory-truth/1", "moves_start_s": starts, "duration_s": t_end,
             "q1": q_a.tolist(), "q2": q_b.tolist(), "joint_names": list(names), "hand_far": far.tolist(), "hand_beside_path": beside.tolist(),
             "hand_on_path": on_path.tolist(), "run_2_hand_from_s": run2, "run_3_hand_from_s": run3}
    meta = {"kind": "trajectory", "robot": "Schunk LWA 4P" if isinstance(arm, LWA4P) else arm.name, "generator": "nmrf simulate", "seed": str(seed)}
    return TrajectorySession([joints, hand], meta, truth)
