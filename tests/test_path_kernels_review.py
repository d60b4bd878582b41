"""Review of issue 19's compiled path kernels (branch i19-path): attacks on the exact early exits
and prunings of ``brake_plan`` and ``joint_ratio``, and on what the kernels do with special inputs.

Why: ``brake_plan``'s "proven" lets ``joint_ratio`` skip the brake phase, and ``joint_ratio`` below
the tolerance lets the verifier accept a maneuver; if a shortcut is wrong, a maneuver the joints
cannot follow is verified. Three kinds of check, independent of the package's code:
- the numbers of main's array computations (written out below) on a path the sample's robot can
  barely follow (its acceleration limits scaled down, so most brakes hit the floor of 1e-3 and
  most coasts are refused) as well as the sample path, at guesses right at the floor;
- the physics: a brake ``brake_plan`` calls proven, and a maneuver ``joint_ratio`` puts within the
  tolerance, sampled densely on the path's interpolant, need at most the tolerance;
- special inputs (NaN, ±inf, negative, huge σ): never proven, never within the tolerance."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nmrf.pipeline.verification.maneuver import Maneuver, _candidate
from nmrf.pipeline.verification.settings import BETA_MAX, COAST_STOP_S, JOINT_TOL
from tests.test_path_kernels import ref_brake_iteration, ref_joint_ratio

RUNS = Path(__file__).resolve().parents[1] / "datasets" / "sample" / "lwa4p_runs.mcap"


def _path(acc_scale: float):
    from nmrf.models.lwa4p import DEFAULT_TOOL_M, LWA4P
    from nmrf.pipeline.recordings.trajectory import read_trajectory
    from nmrf.pipeline.verification.path import PathKinematics
    tr = read_trajectory(RUNS)
    arm = LWA4P().with_tool(*DEFAULT_TOOL_M)
    arm.qdd_max = np.asarray(arm.qdd_max, dtype=float) * acc_scale
    return PathKinematics(tr.t, tr.q, arm)


@pytest.fixture(scope="module")
def paths():
    """The sample path with the robot's limits, and with its accelerations limited to 45 %: the
    recorded motion then needs more than the limits in places (brakes at the floor, coasts)."""
    return {"sample": _path(1.0), "tight": _path(0.45)}


# ---------------------------------------------------------------- main's definitions

def ref_accel_lo(p, sig, sdot):
    """main's ``accel_range(sig, sdot)[0]`` (span 0)."""
    i = min(int(sig / p.h), p.sg.size - 1)
    j = min(p.sg.size, i + 2)
    moving = np.abs(p.dq) > 1e-9
    rows = np.concatenate([[0], np.cumsum(moving.any(axis=1))])
    if rows[j] == rows[i]:
        return -BETA_MAX
    a = p.qdd_max
    d1 = np.where(moving, p.dq, 1.0)[i:j]
    mv = moving[i:j]
    c3, c4 = -a / d1, a / d1
    d2 = p.ddq[i:j] * sdot * sdot
    c1, c2 = (-a - d2) / d1, (a - d2) / d1
    lows = np.where(mv, np.maximum(np.minimum(c1, c2), np.minimum(c3, c4)), -np.inf)
    return max(float(lows.max()), -BETA_MAX)


def dense_need(p, sig, sd, sdd) -> float:
    """The exact need at sampled states (σ, σ', σ'') on the path's interpolant (held at its end
    past T): max over joints of |q'| σ' / qd_max and |q' σ'' + q'' σ'²| / qdd_max."""
    x = np.minimum(sig, p.T)
    past = sig >= p.T
    d1 = np.where(past[:, None], 0.0, p.spline(x, 1))
    d2 = np.where(past[:, None], 0.0, p.spline(x, 2))
    acc = np.abs(d1 * sdd[:, None] + d2 * (sd * sd)[:, None]) / p.qdd_max
    vel = np.abs(d1) * sd[:, None] / p.qd_max
    return float(max(acc.max(), vel.max()))


def _kbrake(p, sig, sd, beta):
    from nmrf.pipeline.verification.path import _k_brake
    neg, neg_div, pos, pos_div = p._brake_masks()
    b, ok = _k_brake(p.sg, p.q1_lo, p.q1_hi, p.q2_lo, p.q2_hi, neg, neg_div, pos, pos_div, p.qdd_max, p.qd_max,
                     p.T, p.inv_h, float(sig), float(sd), float(beta), JOINT_TOL, BETA_MAX, p._finite_q, p._brake_lb)
    return float(b), bool(ok)


# ---------------------------------------------------------------- brake_plan

@pytest.mark.parametrize("which", ["sample", "tight"])
def test_brake_iteration_with_its_shortcuts_is_mains(paths, which):
    """The floor exit and the cell skip against main's iteration, from guesses just above and
    below the floor (1e-3 (1 ± 1e-9 ..)), from main's first guess and random ones, at speeds below
    1 (where cells may be skipped), just above 1 and far above (where none may)."""
    p = paths[which]
    rng = np.random.default_rng(19 if which == "sample" else 20)
    outcomes: dict = {}
    for _ in range(1500):
        sig = float(rng.choice([rng.uniform(0.0, p.T), rng.uniform(p.T - 0.2, p.T), 0.0]))
        sd = float(rng.choice([rng.uniform(0.0, 1.0), 1.0, float(np.nextafter(1.0, 2.0)), rng.uniform(1.0, 1.5),
                               rng.uniform(1e-6, 1e-3), rng.uniform(2.0, 30.0)]))
        for beta in (-min(ref_accel_lo(p, sig, sd), 0.0), float(rng.uniform(1e-3, 60.0)),
                     1e-3 * (1.0 + float(rng.choice([1e-15, 1e-12, 1e-9, 2e-9, 1e-6]))), float(10 ** rng.uniform(-4, 2.5))):
            try:
                want = ref_brake_iteration(p, sig, sd, beta)
            except (ValueError, IndexError):
                with pytest.raises(ValueError):
                    _kbrake(p, sig, sd, beta)
                continue
            got = _kbrake(p, sig, sd, beta)
            assert got == want, (which, sig, sd, beta, got, want)
            key = ("proven" if want[1] else "refused", want[0] == 1e-3)
            outcomes[key] = outcomes.get(key, 0) + 1
    assert outcomes.get(("refused", True), 0) > 100 and outcomes.get(("proven", False), 0) > 50


@pytest.mark.parametrize("which", ["sample", "tight"])
def test_a_proven_brake_is_within_the_limits_when_sampled_densely(paths, which):
    """What "proven" promises (``joint_ratio`` then skips the brake): the brake from σ at σ'
    with β, sampled at 4000 instants on the interpolant, needs at most JOINT_TOL of the limits.
    Table answers (σ' <= 1) and the iteration's (above) alike."""
    p = paths[which]
    rng = np.random.default_rng(21 if which == "sample" else 22)
    proven = 0
    for _ in range(500):
        sig = float(rng.uniform(0.0, p.T))
        sd = float(rng.choice([rng.uniform(0.0, 1.0), rng.uniform(1.0, 1.5)]))
        if sd <= 0.0:
            continue
        beta, ok = p.brake_plan(sig, sd)
        if not ok:
            continue
        proven += 1
        t = np.linspace(0.0, sd / beta, 4000)
        s = sig + sd * t - 0.5 * beta * t * t
        assert s[-1] <= p.T * (1 + 1e-12)
        need = dense_need(p, s, np.maximum(sd - beta * t, 0.0), np.full(t.size, -beta))
        assert need <= JOINT_TOL * (1 + 1e-9), (which, sig, sd, beta, need)
    assert proven > 100


def test_brake_plan_special_inputs_are_never_proven(paths):
    """NaN, ±inf, negative and huge σ or σ' (a broken state upstream): an error or not proven."""
    for p in paths.values():
        for sig in (0.5 * p.T, math.nan, math.inf, -math.inf, -1.0, 1e17, 1e300, p.T):
            for sd in (0.5, 1.0, 1.2, math.nan, math.inf, -0.5, 1e200, 0.0):
                try:
                    beta, ok = p.brake_plan(sig, sd)
                except (ValueError, OverflowError, ZeroDivisionError):
                    continue
                if sd < 0.0 or sig < 0.0:
                    # no brake along the path (σ' < 0 or σ < 0 never reach brake_plan: the
                    # controller plans σ, σ' >= 0, and the check refuses σ < 0); main's table
                    # lookup answers the same (cell 0, proven): not an attack on i19-path
                    continue
                finite_state = math.isfinite(sig) and 0.0 <= sig <= p.T and math.isfinite(sd) and 0.0 <= sd < 1e3
                assert not ok or finite_state, (sig, sd, beta, ok)
                assert not (beta != beta), (sig, sd)


# ---------------------------------------------------------------- joint_ratio and the coast floor

def _maneuvers(p, rng, n):
    for _ in range(n):
        sig = float(rng.choice([rng.uniform(0.0, p.T), rng.uniform(p.T - 0.3, p.T), 0.0]))
        sd0, sd1 = (float(rng.choice([rng.uniform(0.0, 1.0), rng.uniform(1.0, 1.4), 1e-7, 0.0])) for _ in range(2))
        u = rng.random()
        if u < 0.4:
            yield Maneuver(0.0, sig, sd0, sd1, 0.01, 1e-3, float(rng.uniform(sig, p.T + 0.5)))      # a coast
        elif u < 0.7:
            yield Maneuver(0.0, sig, sd0, sd1, 0.01, float(10 ** rng.uniform(-2.5, 2)),
                           float(rng.choice([math.inf, rng.uniform(sig, p.T + 0.5)])))      # a brake, not proven
        else:
            try:
                yield _candidate(p, 0.0, sig, sd0, sd1, 0.01)
            except ValueError:
                continue


@pytest.mark.parametrize("which", ["sample", "tight"])
def test_coarse_joint_ratio_decides_as_mains_interval_bound(paths, which):
    """``joint_ratio`` (the ramp's coarse bound, the coast floor's refusal, the proven brake's skip)
    falls on the same side of JOINT_TOL as main's interval bound and is never below it, and the
    interval bound itself (coarse=False) is main's number."""
    p = paths[which]
    rng = np.random.default_rng(23 if which == "sample" else 24)
    sides = {True: 0, False: 0}
    floors = 0
    for man in _maneuvers(p, rng, 1200):
        exact = ref_joint_ratio(p, man)
        assert p.joint_ratio(man, coarse=False) == exact, man
        got = p.joint_ratio(man)
        assert (got <= JOINT_TOL) == (exact <= JOINT_TOL), (man, got, exact)
        # never below it (a coast's coarse bound, unchanged from main, may sit one ulp below)
        assert got >= exact * (1 - 1e-12) or got > JOINT_TOL, (man, got, exact)
        sides[exact <= JOINT_TOL] += 1
        if man._coast:
            a, _, _ = man.stop_phase()
            f = p._coast_floor(man, a)
            assert f <= exact, (man, f, exact)
            floors += f > JOINT_TOL
    assert min(sides.values()) > 100 and floors > 20


def test_coast_floor_at_extreme_speeds_stays_below_the_interval_bound(paths):
    """The floor's 1e-9 covers the reordering of three products at ordinary speeds; at tiny σ'
    (σ'² subnormal, where sqrt(σ'²) is not σ') and large σ' it must still not exceed the bound."""
    p = paths["sample"]
    rng = np.random.default_rng(25)
    for _ in range(300):
        sig = float(rng.uniform(0.0, p.T - 1.0))
        sd1 = float(rng.choice([1e-160, 1e-155, 3e-162, 1e-300, 10 ** rng.uniform(-9, 1.5)]))
        man = Maneuver(0.0, sig, sd1, sd1, 0.01, 1e-3, float(rng.uniform(sig, p.T)))
        if not man._coast:
            continue
        a, _, _ = man.stop_phase()
        assert p._coast_floor(man, a) <= ref_joint_ratio(p, man), man


@pytest.mark.parametrize("which", ["sample", "tight"])
def test_a_maneuver_within_the_tolerance_is_within_it_when_sampled_densely(paths, which):
    """What ``joint_ratio <= JOINT_TOL`` promises: the whole maneuver (ramp, brake or coast and
    its stop), sampled densely on the interpolant, needs at most JOINT_TOL of the limits."""
    p = paths[which]
    rng = np.random.default_rng(26 if which == "sample" else 27)
    ok = 0
    for man in _maneuvers(p, rng, 400):
        if not p.joint_ratio(man) <= JOINT_TOL:
            continue
        if _sub_ulp_brake(man):
            continue               # test_a_brake_shorter_than_an_ulp_of_sigma_is_not_looked_at
        ok += 1
        tau = np.linspace(0.0, man.duration, 3000)
        sig, sd, sdd = man.state(tau)
        assert dense_need(p, sig, sd, sdd) <= JOINT_TOL * (1 + 1e-9), man
    assert ok > 50


def _sub_ulp_brake(man) -> bool:
    """A brake (not proven) or a coast's stop whose σ span is 0 in floating point."""
    if man._coast:
        a, b, _ = man.stop_phase()
        return man._t_stop > man._t_coast and not b > a
    return man._t_stop > 0 and not man.brake_proven and not float(man.state(man.duration)[0]) > man._sig_c


def test_a_brake_shorter_than_an_ulp_of_sigma_is_bounded_too(paths):
    """Found by this review (on main before the kernels as well): a brake from σ' = 1e-7 at β = 29
    travels 1.7e-16 of σ, below the ulp of σ = 9, so ``joint_ratio`` skipped its phase (``b <= a``)
    and never bounded its σ'' = -β: |q'| β / qdd_max is 5.4 there for 3.4 ns. Such a phase is now
    bounded at its point of σ: the maneuver's bound is at least the need sampled densely over its
    stop, and above the tolerance."""
    p = paths["sample"]
    man = Maneuver(0.0, 8.9739599767405, 0.0, 1e-7, 0.01, 29.287688994247954)
    assert _sub_ulp_brake(man)
    tau = man.cycle + np.linspace(0.0, man._t_stop, 50)[1:-1]
    sig, sd, sdd = man.state(tau)
    need = dense_need(p, sig, sd, sdd)
    assert need > JOINT_TOL
    assert p.joint_ratio(man) >= need and p.joint_ratio(man, coarse=False) >= need
    rng = np.random.default_rng(246)
    seen = 0
    for _ in range(400):           # sub-ulp brakes and coast stops anywhere on both paths
        q = paths[str(rng.choice(["sample", "tight"]))]
        sd1 = float(10 ** rng.uniform(-9, -6))
        m = Maneuver(0.0, float(rng.uniform(1.0, q.T - 0.5)), 0.0, sd1, 0.01, float(rng.uniform(5.0, 50.0)),
                     float(rng.choice([math.inf, q.T])))
        if not _sub_ulp_brake(m):
            continue
        seen += 1
        t = m.cycle + np.linspace(0.0, m._t_stop, 20)[1:-1]
        s_, v_, a_ = m.state(t)
        assert q.joint_ratio(m, coarse=False) >= dense_need(q, s_, v_, a_) * (1 - 1e-9)
    assert seen > 20


def test_joint_ratio_special_maneuvers_are_never_within_the_tolerance(paths):
    """A maneuver with a NaN or infinite speed, or a NaN σ, is not within the tolerance (or
    raises): never read as a small need. (σ = inf starts past the path's end, where the path holds
    still: 0, as on main; the check refuses such samples itself.)"""
    p = paths["sample"]
    for sig, sd0, sd1 in ((math.nan, 0.5, 0.5), (0.5 * p.T, math.nan, 0.5), (0.5 * p.T, 0.5, math.nan),
                          (0.5 * p.T, math.inf, 0.5), (0.5 * p.T, 0.5, math.inf), (0.5 * p.T, 1e200, 0.5)):
        for beta, rest, proven in ((5.0, math.inf, False), (5.0, math.inf, True), (1e-3, p.T, False)):
            try:
                man = Maneuver(0.0, sig, sd0, sd1, 0.01, beta, rest, proven)
                r = p.joint_ratio(man)
            except (ValueError, OverflowError, ZeroDivisionError):
                continue
            assert not r <= JOINT_TOL, (sig, sd0, sd1, beta, rest, proven, r)


# ---------------------------------------------------------------- small kernels

def test_range_max_empty_negative_and_nan_ranges(paths):
    """Per-cell maxima: an empty or negative range is an error (a negative start read the tables
    from their end in numpy), a NaN anywhere in the range is NaN, the last cell is reachable."""
    p = paths["sample"]
    arr = p.speed_sup.copy()
    n = arr.size
    assert p.range_max(arr, n - 1, n) == float(arr[-1])
    assert p.range_max(arr, n - 1, n + 5) == float(arr[-1])
    for i, j in ((5, 5), (6, 5), (-1, 3), (n, n + 1)):
        with pytest.raises(ValueError):
            p.range_max(arr, i, j)
    arr[n // 2] = np.nan
    assert math.isnan(p.range_max(arr, 0, n))
    assert math.isnan(p.range_max(arr, n // 2, n // 2 + 1))


def test_sig_samples_are_mains_including_special_instants():
    """``Maneuver.sig_samples`` against main's array expressions: instants exactly at the end of
    the ramp, one ulp either side, past the stop, NaN; brakes, coasts, infinite stop times."""
    rng = np.random.default_rng(28)
    for _ in range(2000):
        sd0, sd1 = (float(x) for x in rng.uniform(0.0, 1.3, 2))
        man = Maneuver(0.0, float(rng.uniform(0.0, 10.0)), sd0, sd1, float(rng.choice([0.001, 0.01])),
                       float(rng.choice([1e-3, rng.uniform(0.05, 50.0)])), float(rng.choice([math.inf, rng.uniform(0.0, 12.0)])))
        c = man.cycle
        tau = np.sort(np.concatenate([[0.0, c, np.nextafter(c, 0.0), np.nextafter(c, 1.0), man.duration],
                                      rng.uniform(0.0, 1.5 * man.duration, 30)]))
        if rng.random() < 0.1:
            tau = np.append(tau, np.nan)
        want = _ref_sig_samples(man, tau)
        np.testing.assert_array_equal(man.sig_samples(tau), want)


def _ref_sig_samples(man, tau):
    """main's ``Maneuver.sig_samples``."""
    c = man.cycle
    k = int(np.searchsorted(tau, c, side="left"))
    out = np.empty(tau.size)
    s0, v0, a = man.sig0, man.sd0, 0.5 * man._acc
    if k <= 8:
        for j, tr in enumerate(tau[:k].tolist()):
            out[j] = s0 + v0 * tr + a * tr * tr
    else:
        tr = tau[:k]
        out[:k] = s0 + v0 * tr + a * tr * tr
    tb = np.minimum(tau[k:] - c, man._t_stop)
    if man._coast:
        ts = np.maximum(tb - man._t_coast, 0.0)
        out[k:] = man._sig_c + man.sd1 * tb - 0.5 * (man.sd1 / COAST_STOP_S) * ts * ts
    else:
        out[k:] = man._sig_c + man.sd1 * tb - 0.5 * man.beta * tb * tb
    return out
