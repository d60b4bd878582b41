"""The compiled kernels of the control cycle (``pipeline/verification/path.py``, ``maneuver.py``)
give the numbers of the numpy computations they replaced.

Why exact equality and not closeness: the kernels choose the path speed of every cycle and decide
whether a brake is proven; a different last digit can fall the other way at a threshold, and the
issue's contract is that the rows of verification.csv do not change. The references below are the
array expressions the package used before the kernels (one code path in the package, the
independent one here). They are run on the sample path over random states, including brakes that
run past the path's end, coasts, and speeds above the brake tables' buckets."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nmrf.pipeline.verification.maneuver import Maneuver, _candidate
from nmrf.pipeline.verification.settings import BETA_MAX, JOINT_TOL

RUNS = Path(__file__).resolve().parents[1] / "datasets" / "sample" / "lwa4p_runs.mcap"


@pytest.fixture(scope="module")
def path():
    from nmrf.models.lwa4p import DEFAULT_TOOL_M, LWA4P
    from nmrf.pipeline.recordings.trajectory import read_trajectory
    from nmrf.pipeline.verification.path import PathKinematics
    tr = read_trajectory(RUNS)
    return PathKinematics(tr.t, tr.q, LWA4P().with_tool(*DEFAULT_TOOL_M))


def ref_accel_range(p, sig, sdot, span):
    i = min(int(sig / p.h), p.sg.size - 1)
    j = min(p.sg.size, i + int(math.ceil(span / p.h)) + 2)
    moving_rows, moving, d1, c34lo, c34hi = p._accel_tables()
    if moving_rows[j] == moving_rows[i]:
        return -BETA_MAX, BETA_MAX
    a = p.qdd_max
    mv, d1 = moving[i:j], d1[i:j]
    d2 = p.ddq[i:j] * sdot * sdot
    c1, c2 = (-a - d2) / d1, (a - d2) / d1
    lows = np.where(mv, np.maximum(np.minimum(c1, c2), c34lo[i:j]), -np.inf)
    highs = np.where(mv, np.minimum(np.maximum(c1, c2), c34hi[i:j]), np.inf)
    lo, hi = float(lows.max()), float(highs.min())
    return max(lo, -BETA_MAX), min(hi, BETA_MAX)


def ref_brake_iteration(p, sig, sdot, beta):
    """``brake_plan`` after its table lookup, from the first guess β."""
    a = p.qdd_max
    neg, pos = p.q1_lo < -1e-12, p.q1_hi > 1e-12
    neg_div, pos_div = np.where(neg, -p.q1_lo, 1.0), np.where(pos, p.q1_hi, 1.0)
    for _ in range(6):
        if beta <= 1e-3:
            return 1e-3, False
        end = min(sig + sdot * sdot / (2 * beta), p.T)
        i0, i1 = p.cell(sig), p.cell(end)
        e1 = np.maximum(sdot * sdot - 2 * beta * (np.maximum(p.sg[i0:i1 + 1], sig) - sig), 0.0)[:, None]
        e2 = np.maximum(sdot * sdot - 2 * beta * (np.minimum(p.sg[i0 + 1:i1 + 2], end) - sig), 0.0)[:, None]
        d1lo, d1hi = p.q1_lo[i0:i1 + 1], p.q1_hi[i0:i1 + 1]
        d2lo, d2hi = p.q2_lo[i0:i1 + 1], p.q2_hi[i0:i1 + 1]
        up = np.maximum(d2hi * e1, d2hi * e2)
        dn = np.minimum(d2lo * e1, d2lo * e2)
        n1 = np.where(neg[i0:i1 + 1], (a - up) / neg_div[i0:i1 + 1], np.inf)
        n2 = np.where(pos[i0:i1 + 1], (a + dn) / pos_div[i0:i1 + 1], np.inf)
        b_new = max(float(min(n1.min(), n2.min())), 0.0)
        if b_new >= beta * (1 - 1e-9):
            lo = np.minimum(-beta * d1lo, -beta * d1hi) + dn
            hi = np.maximum(-beta * d1lo, -beta * d1hi) + up
            need = max(float((np.maximum(np.abs(lo), np.abs(hi)) / a).max()),
                       float((np.maximum(np.abs(d1lo), np.abs(d1hi)) * np.sqrt(np.maximum(e1, e2)) / p.qd_max).max()))
            return float(beta), (need <= JOINT_TOL and beta <= BETA_MAX and sig + sdot * sdot / (2 * beta) <= p.T)
        beta = b_new
    return float(min(max(beta, 1e-3), BETA_MAX)), False


def ref_phase_need(p, a, b, s2a, s2b, x):
    """``_joint_ratio``'s interval bound on one phase; on a phase whose σ span is 0 in floating
    point (b <= a), σ'' = x at the cells from b to a with σ'² anywhere in [s2a, s2b]."""
    if b > a:
        k = (s2b - s2a) / (b - a)
        b = min(b, p.T)
        i0, i1 = int(p.cells(a)), int(p.cells(b))
        lo_s = np.maximum(p.sg[i0:i1 + 1], a)
        hi_s = np.minimum(p.sg[i0 + 1:i1 + 2], b)
        e1 = np.maximum(s2a + k * (lo_s - a), 0.0)
        e2 = np.maximum(s2a + k * (hi_s - a), 0.0)
        s2lo, s2hi = np.minimum(e1, e2)[:, None], np.maximum(e1, e2)[:, None]
    else:
        i0, i1 = int(p.cells(min(a, b))), int(p.cells(min(a, p.T)))
        s2lo, s2hi = max(min(s2a, s2b), 0.0), max(s2a, s2b, 0.0)
    d1lo, d1hi = p.q1_lo[i0:i1 + 1], p.q1_hi[i0:i1 + 1]
    d2lo, d2hi = p.q2_lo[i0:i1 + 1], p.q2_hi[i0:i1 + 1]
    lo = np.minimum(d1lo * x, d1hi * x) + np.minimum(d2lo * s2lo, d2lo * s2hi)
    hi = np.maximum(d1lo * x, d1hi * x) + np.maximum(d2hi * s2lo, d2hi * s2hi)
    acc = np.maximum(np.abs(lo), np.abs(hi)) / p.qdd_max
    vel = np.maximum(np.abs(d1lo), np.abs(d1hi)) * np.sqrt(s2hi) / p.qd_max
    return max(float(acc.max()), float(vel.max()))


def ref_joint_ratio(p, man):
    """``joint_ratio(man, coarse=False)``: the interval bound over the maneuver's phases."""
    parts = [(man.sig0, man._sig_c, man.sd0 ** 2, man.sd1 ** 2, man._acc)]
    proven = man.brake_proven and not man._coast
    if man._coast:
        a, b, k = man.stop_phase()
        parts.append((man._sig_c, a, man.sd1 ** 2, man.sd1 ** 2, 0.0))
        parts.append((a, b, man.sd1 ** 2, 0.0, -k))
    elif man._t_stop > 0 and not proven:
        parts.append((man._sig_c, float(man.state(man.duration)[0]), man.sd1 ** 2, 0.0, -man.beta))
    worst = 0.0
    for a, b, s2a, s2b, x in parts:
        if a >= p.T:
            continue
        worst = max(worst, ref_phase_need(p, a, b, s2a, s2b, x))
    return worst


def _states(p, rng, n):
    """Random (σ, σ') on the path: anywhere, near its end and past it, at rest and above speed 1."""
    for _ in range(n):
        u = rng.random()
        sig = float(rng.uniform(0.0, p.T)) if u < 0.8 else float(rng.uniform(p.T - 0.3, p.T + 0.02))
        sd = float(rng.choice([rng.uniform(0.0, 1.0), rng.uniform(1.0, 1.3), 1e-3, 1.0]))
        yield sig, sd


def test_accel_range_is_the_array_computation(path):
    rng = np.random.default_rng(31)
    for sig, sd in _states(path, rng, 3000):
        span = float(rng.choice([0.0, 0.01, 0.05]))
        sig = min(sig, path.T)
        assert path.accel_range(sig, sd, span=span) == ref_accel_range(path, sig, sd, span)


def test_brake_plan_iteration_is_the_array_computation(path):
    """Every outcome is exercised: proven brakes, refused ones, the floor of 1e-3 and the cap."""
    from nmrf.pipeline.verification.path import _k_brake
    rng = np.random.default_rng(37)
    neg, neg_div, pos, pos_div = path._brake_masks()
    outcomes = set()
    for sig, sd in _states(path, rng, 1500):
        if sd <= 0.0:
            continue
        lo, _ = path.accel_range(sig, sd)
        for beta in (-lo if lo < 0 else 0.0, float(rng.uniform(0.0, 60.0))):
            try:
                want = ref_brake_iteration(path, sig, sd, beta)
            except ValueError:                   # the reference fails (a brake ending before it starts)
                with pytest.raises(ValueError):
                    _k_brake(path.sg, path.q1_lo, path.q1_hi, path.q2_lo, path.q2_hi, neg, neg_div, pos, pos_div,
                             path.qdd_max, path.qd_max, path.T, path.inv_h, sig, sd, beta, JOINT_TOL, BETA_MAX, True,
                             path._brake_lb)
                outcomes.add("error")
                continue
            got = _k_brake(path.sg, path.q1_lo, path.q1_hi, path.q2_lo, path.q2_hi, neg, neg_div, pos, pos_div,
                           path.qdd_max, path.qd_max, path.T, path.inv_h, sig, sd, beta, JOINT_TOL, BETA_MAX, True,
                           path._brake_lb)
            assert (float(got[0]), bool(got[1])) == want
            outcomes.add(("proven" if want[1] else "refused", want[0] == 1e-3))
    assert {("proven", False), ("refused", False), ("refused", True)} <= outcomes


def test_brake_plan_matches_the_array_computation_where_the_table_fails(path):
    """``brake_plan`` as a whole: its table where the table proves a brake, else the iteration."""
    rng = np.random.default_rng(41)
    slow = 0
    for sig, sd in _states(path, rng, 3000):
        if sd <= 0.0:
            continue
        got = path.brake_plan(sig, sd)
        lo, _ = ref_accel_range(path, sig, sd, 0.0)
        try:
            want = ref_brake_iteration(path, sig, sd, -lo if lo < 0 else 0.0)
        except ValueError:
            continue
        if got != want:            # only the table may answer otherwise: a β it proves for a speed bucket
            i = min(max(int(sig / path.h), 0), path.sg.size - 2)
            assert got[1] and sd <= 1.0 and any(got[0] == float(t[i]) for t in path.brake_tables)
        else:
            slow += 1
    assert slow > 300


def test_joint_ratio_is_the_array_computation(path):
    """The interval bound (``coarse=False``) of brakes proven or not, coasts and maneuvers that
    run past the path's end."""
    rng = np.random.default_rng(43)
    kinds = set()
    for sig, sd in _states(path, rng, 1500):
        sig = min(sig, path.T)
        sd1 = float(np.clip(sd + rng.uniform(-0.1, 0.1), 0.0, 1.3))
        if rng.random() < 0.3:
            man = Maneuver(0.0, sig, sd, sd1, 0.01, float(rng.uniform(1e-3, 5.0)),
                           float(rng.uniform(sig, path.T + 0.3)), bool(rng.random() < 0.5))
        else:
            try:
                man = _candidate(path, 0.0, sig, sd, sd1, 0.01)
            except ValueError:
                continue
        kinds.add("coast" if man._coast else ("proven" if man.brake_proven else "brake"))
        got = path.joint_ratio(man, coarse=False)
        assert got == ref_joint_ratio(path, man)
    assert kinds == {"coast", "proven", "brake"}


def test_coarse_joint_ratio_decides_as_the_interval_bound_and_bounds_it(path):
    """``joint_ratio`` may answer with a coarser bound (the ramp's, a coast's), never on the other
    side of the tolerance than the interval bound, and never below it; the coast's floor (the
    refusal without the interval bound) is never above it."""
    rng = np.random.default_rng(47)
    refused = 0
    for _ in range(800):
        sig = float(rng.uniform(0.0, path.T - 0.05))
        sd0, sd1 = (float(x) for x in rng.uniform(0.0, 1.0, 2))
        man = Maneuver(0.0, sig, sd0, sd1, 0.01, float(rng.choice([1e-3, rng.uniform(0.01, 5.0)])),
                       float(rng.uniform(sig, min(sig + 4.0, path.T + 0.3))))
        exact = ref_joint_ratio(path, man)
        assert path.joint_ratio(man, coarse=False) == exact
        got = path._joint_ratio(man, coarse=True)
        assert got >= exact and (got <= JOINT_TOL) == (exact <= JOINT_TOL)
        if man._coast:
            a, _, _ = man.stop_phase()
            floor = path._coast_floor(man, a)
            assert floor <= exact
            refused += floor > JOINT_TOL
    assert refused > 20


def test_a_nan_in_the_tables_is_never_read_as_within_the_limits():
    """A NaN in the per-cell intervals (a numerical fault; a valid path has none) makes every
    maneuver over that cell infeasible and every brake over it unproven, never the opposite: the
    kernels' reductions keep NaN where Python's max would drop it."""
    from nmrf.models.lwa4p import DEFAULT_TOOL_M, LWA4P
    from nmrf.pipeline.recordings.trajectory import read_trajectory
    from nmrf.pipeline.verification.path import PathKinematics
    tr = read_trajectory(RUNS)
    p = PathKinematics(tr.t, tr.q, LWA4P().with_tool(*DEFAULT_TOOL_M))
    sig = 0.5 * p.T
    c = p.cell(sig)                         # every maneuver and brake from sig passes the cells c, c + 1
    for table in (p.q1_lo, p.q1_hi, p.q2_lo, p.q2_hi):
        table[c:c + 2, 2] = np.nan
    p.need_acc1[c:c + 2] = p.need_acc2[c:c + 2] = p.need_vel[c:c + 2] = np.nan
    p._finite_q = False
    p.ddq[c + 1, :] = np.nan
    for sd in (0.3, 0.7, 1.0):
        brake = Maneuver(0.0, sig, sd, sd, 0.01, 0.5, math.inf)
        coast = Maneuver(0.0, sig, sd, sd, 0.01, 1e-3, sig + 0.2)
        for man in (brake, coast):
            assert not p.joint_ratio(man) <= JOINT_TOL
            assert not p.joint_ratio(man, coarse=False) <= JOINT_TOL
        try:
            beta, proven = p.brake_plan(sig, 1.0 + sd)        # above the tables: the iteration
        except ValueError:
            proven = False
        assert not proven
        lo, hi = p.accel_range(p.sg[c], sd, span=0.01)
        assert math.isnan(lo) and math.isnan(hi)


def test_kernels_never_read_the_tables_from_their_end(path):
    """A σ before the path (a caller's fault) is an error, never a bound read from the tables'
    other end (numba, like numpy, wraps negative indices)."""
    with pytest.raises(ValueError):
        path.accel_range(-5.0 * path.h, 0.5, span=0.01)
    with pytest.raises(ValueError):
        path.range_max(path.need_vel, -3, 2)
    man = Maneuver(0.0, -5.0 * path.h, 0.5, 0.5, 0.01, 1.0, math.inf, True)
    with pytest.raises(ValueError):
        path.joint_ratio(man)
