"""Independent re-check of what the controller executed on the sample runs (issue 10's review).

For every verified maneuver that the impact-force-limiting controller executed, the note's public
geometry of the LWA 4P (rebuilt from ../shared/notes/lwa4p-geometry.md's numbers in
tests/test_geometry.py, not the verifier's capsules) is swept densely (0.1 ms) along the
maneuver, and the verdict must hold with the position and velocity tracking errors:

- "no interaction": no note-geometry point ever comes within the hand ball + e_pos;
- otherwise: no contact before t_c; the speed of every point on [t_c, t_b] (+ e_vel) and the
  input (|ẍ| + d_r/m_r |ẋ| + k_r/m_r (distance travelled since t_c + e_pos)) stay within what the
  verifier used, and the forces for those dense values stay within the limits.

``recheck(step)`` checks every ``step``-th executed maneuver; the test uses a subsample (slow
marker for the full set: ``python -m tests.test_verify_recheck``).

Issue 20 found ū below the dense input by up to 0.35 % near standstill (ū ≈ 0.30 m/s², where
only (k_r/m_r) e_pos is left). The missing term: a coasting fail-safe stopped at once where the
path is at rest only to within the rest threshold, a step of the desired velocity (4.5e-7 m/s
on the sample runs), an impulse in ẍ_d at t_b. The input acts over the whole collision, also
after t_b, so a dense re-check must look past t_b; the old one ended at t_b and compared with an
absolute slack of 1e-3 m/s² (0.33 % of 0.30), which hid it. ``test_input_bound_holds_densely_near_standstill``
checks ū against the dense input past t_b with a slack of 1e-6 m/s²; coasts now end with a
short stop (``Maneuver``) whose σ'' the verifier bounds on the stop's own cells.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from nmrf.models import modelfile
from nmrf.models.lwa4p import DEFAULT_TOOL_M, LWA4P
from nmrf.pipeline.recordings.trajectory import read_hand, read_trajectory
from nmrf.pipeline.verification.loop import run
from nmrf.pipeline.verification.maneuver import _candidate
from nmrf.pipeline.verification.path import PathKinematics
from nmrf.pipeline.verification.settings import VerifySettings
from nmrf.pipeline.verification.verifier import Verifier

from tests.conftest import SAMPLE
from tests.test_geometry import note_parts

RUNS = SAMPLE / "lwa4p_runs.mcap"
PART_FRAME = {"base": 0, "ball 1": 1, "tube": 2, "ball 2": 2, "forearm": 4, "ball 3": 4, "flange": 6, "tool": 6}


def note_points_in_link_frames(arm, tool, per_part: int = 80):
    """The note's parts sampled at q = 0, expressed in the link frame each part is fixed in."""
    q0 = np.zeros(6)
    F = arm.frames(q0)
    frames, local = [], []
    for name, pts in note_parts(arm, q0, tool).items():
        f = next(v for k, v in PART_FRAME.items() if name.startswith(k))
        R, o = F[f, :3, :3], F[f, :3, 3]
        pts = pts[:: max(1, len(pts) // per_part)]
        local.append((pts - o) @ R)
        frames += [f] * len(pts)
    return np.array(frames), np.concatenate(local)


def recheck(step: int = 1, tracking: bool = True, dt: float = 1e-4, per_part: int = 80) -> dict:
    arm = LWA4P().with_tool(*DEFAULT_TOOL_M)
    tr, hand = read_trajectory(RUNS), read_hand(RUNS)
    path = PathKinematics(tr.t, tr.q, arm)
    s = VerifySettings(f_tra_lim=220.0, f_qs_lim=140.0, tracking=tracking, limit_speed=True)
    v = Verifier(path, modelfile.load("paper"), s, hand)
    out = run(path, v, s)
    fr, loc = note_points_in_link_frames(arm, DEFAULT_TOOL_M, per_part)
    rob = v.robot
    stats = {"executed": len(out.executed), "checked": 0, "no_interaction": 0, "unsound": 0, "max_f_tra_dense": 0.0}
    for t_k, man, res in out.executed[::step]:
        if not res.verified:
            continue
        stats["checked"] += 1
        tau = np.minimum(np.arange(0.0, man.duration + 0.5 * dt, dt), man.duration)   # not past t_b
        sig, _, _ = man.state(tau)
        F = arm.frames(path.spline(np.clip(sig, 0.0, path.T)))
        p = np.einsum("nmij,mj->nmi", F[:, fr, :3, :3], loc) + F[:, :, :3, 3][:, fr]
        bad = False
        if tracking and res.hand_fault is None:
            i = int(np.searchsorted(hand.t, path.t0 + t_k, side="right")) - 1
            t_m, p_m = hand.t[i], hand.p[i]
            d = np.linalg.norm(p - p_m, axis=2).min(axis=1) - s.e_pos
            reach = s.hand_radius + s.hand_meas_error + s.v_hand_max * np.maximum(path.t0 + t_k + tau - t_m, 0.0)
            hit = np.flatnonzero(d <= reach)
            if math.isnan(res.t_c):
                stats["no_interaction"] += 1
                bad = hit.size > 0
                stats["unsound"] += int(bad)
                continue
            if hit.size and t_k + tau[hit[0]] < res.t_c - 1e-9:
                bad = True
        sel = tau >= res.t_c - t_k - 1e-12
        vel = np.gradient(p, tau, axis=0)
        acc = np.gradient(vel, tau, axis=0)
        speed = np.linalg.norm(vel[sel], axis=2)
        seg = np.linalg.norm(np.diff(p[sel], axis=0), axis=2)
        travelled = np.concatenate([np.zeros((1, seg.shape[1])), np.cumsum(seg, axis=0)])
        v_true = float(speed.max()) + s.e_vel
        u_true = float((np.linalg.norm(acc[sel], axis=2) + rob.d_r / rob.m_r * speed
                        + rob.k_r / rob.m_r * (travelled + s.e_pos)).max())
        f_tra, f_qs = v.forces(v_true, u_true)
        stats["max_f_tra_dense"] = max(stats["max_f_tra_dense"], f_tra)
        bad |= f_tra > s.f_tra_lim or f_qs > s.f_qs_lim or v_true > res.v_r + 1e-6 or u_true > res.u_bar + 1e-6
        stats["unsound"] += int(bad)
    return stats


def _dense_terms(arm, path, man, tau_c: float, dt: float = 1e-4, after: float = 0.003):
    """Dense |ẍ_d|, |ẋ_d| and the distance travelled since tau_c of the capsule axis end points,
    from tau_c to t_b + ``after`` (the desired motion is at rest after t_b, but the input acts over
    the whole collision), by finite differences of positions at ``dt``."""
    tau = np.arange(tau_c, man.duration + after, dt)
    sig = np.clip(man.state(np.minimum(tau, man.duration))[0], 0.0, path.T)
    p1, p2, _ = arm.capsules(path.spline(sig))
    p = np.concatenate([p1, p2], axis=1)                                  # (n, 2k, 3)
    vel = np.gradient(p, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=2)
    travelled = np.concatenate([np.zeros((1, seg.shape[1])), np.cumsum(seg, axis=0)])
    return np.linalg.norm(acc, axis=2), np.linalg.norm(vel, axis=2), travelled


def near_standstill_maneuvers(path, cycle: float = 0.01, limit: int = 40):
    """Fail-safes that coast to a rest of the recorded path, and ramps from rest: where only the
    (k_r/m_r) e_pos part of ū is left and a missing small term shows."""
    out = []
    for sig in np.arange(0.0, path.T - 0.05, 0.01):
        man = _candidate(path, 0.0, float(sig), 1.0, 1.0, cycle)
        if man._coast and len(out) < limit:
            out.append(man)
    for sig in np.arange(0.0, path.T - 0.05, 0.5):
        lo, hi = path.accel_range(float(sig), 1e-3, span=cycle)
        if hi > 0:
            out.append(_candidate(path, 0.0, float(sig), 0.0, min(1.0, hi * cycle), cycle))
    return out


def test_input_bound_holds_densely_near_standstill():
    arm = LWA4P().with_tool(*DEFAULT_TOOL_M)
    tr = read_trajectory(RUNS)
    path = PathKinematics(tr.t, tr.q, arm)
    s = VerifySettings(f_tra_lim=1e4, f_qs_lim=1e4, tracking=False, limit_speed=True)
    v = Verifier(path, modelfile.load("paper"), s)
    rob = v.robot
    mans = near_standstill_maneuvers(path)
    assert sum(m._coast for m in mans) >= 10 and len(mans) > 20
    near, worst = 0, -math.inf
    for man in mans:
        res = v.check(man)
        assert math.isfinite(res.u_bar), res
        acc, speed, travelled = _dense_terms(arm, path, man, 0.0)      # no tracking: t_c = t_k
        u = float((acc + rob.d_r / rob.m_r * speed + rob.k_r / rob.m_r * (travelled + s.e_pos)).max())
        near += res.u_bar < 1.01 * rob.k_r / rob.m_r * s.e_pos
        worst = max(worst, u - res.u_bar)
        assert u <= res.u_bar + 1e-6, (man, u, res.u_bar)
    assert near >= 5, near                   # the maneuvers are near standstill: ū ≈ (k_r/m_r) e_pos


@pytest.mark.slow
@pytest.mark.parametrize("tracking", [True, False])
def test_executed_maneuvers_are_sound_against_the_note_geometry(tracking):
    st = recheck(step=150, tracking=tracking, per_part=25)
    assert st["checked"] > 15 and st["unsound"] == 0, st


if __name__ == "__main__":      # the full re-check for the report: [STEP [POINTS_PER_PART [tracking|no-tracking]]]
    step = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    per_part = int(sys.argv[2]) if len(sys.argv) > 2 else 80
    modes = {"tracking": (True,), "no-tracking": (False,)}.get(sys.argv[3] if len(sys.argv) > 3 else "", (True, False))
    for tracking in modes:
        print("tracking" if tracking else "no tracking", recheck(step, tracking, per_part=per_part), flush=True)
