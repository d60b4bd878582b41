"""The fast paths of a control cycle give what the plain computations they replace give.

``Maneuver``'s scalar paths (``at``, ``sig_samples``) describe the same motion as ``state``, the one
the verifier's bounds are proven for: a mismatch would command a motion other than the verified one
(a coast's final stop was once missing from the fast paths). The others (``JointPath.at_lists``,
``occupancy.touch_search``, the sample times, ``PathKinematics._coast_bound``) are equal to, or in
the case of the coarse joint bound never below, their reference computations."""

from pathlib import Path

import numpy as np
import pytest

from nmrf.pipeline.verification.maneuver import Maneuver
from nmrf.pipeline.verification.occupancy import touch_search

RUNS = Path(__file__).resolve().parents[1] / "datasets" / "sample" / "lwa4p_runs.mcap"


def test_fast_paths_follow_state_for_brakes_and_coasts():
    rng = np.random.default_rng(7)
    coasts = 0
    for _ in range(3000):
        sd0, sd1 = rng.uniform(0.0, 1.0, 2)
        beta = rng.uniform(0.05, 50.0)
        sig0 = rng.uniform(0.0, 5.0)
        man = Maneuver(0.0, sig0, sd0, sd1, rng.choice([0.001, 0.01, 0.1]), beta, sig0 + rng.uniform(0.0, 0.3))
        coasts += man._coast
        tau = np.sort(np.concatenate([[0.0, man.cycle, man.duration], rng.uniform(0.0, 1.2 * man.duration, 60)]))
        sig, sd, _ = man.state(tau)
        fast = np.array([man.at(float(x)) for x in tau])
        np.testing.assert_allclose(fast[:, 0], sig, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fast[:, 1], sd, rtol=0, atol=1e-12)
        np.testing.assert_allclose(man.sig_samples(tau), sig, rtol=0, atol=1e-12)
    assert coasts > 300            # both shapes were exercised


def test_fast_paths_give_the_same_numbers_as_state():
    """Not only close: ``stop_phase`` and ``joint_ratio`` read σ through ``at``, so the fast path must
    give the very numbers of ``state`` (else a cell boundary could fall the other way)."""
    rng = np.random.default_rng(11)
    for _ in range(3000):
        sd0, sd1 = rng.uniform(0.0, 1.0, 2)
        man = Maneuver(0.0, rng.uniform(0.0, 5.0), sd0, sd1, rng.choice([0.001, 0.01, 0.1]),
                       rng.uniform(0.05, 50.0), rng.uniform(0.0, 5.3))
        tau = np.sort(np.concatenate([[0.0, man.cycle, man.cycle + man._t_coast, man.duration],
                                      rng.uniform(0.0, 1.2 * man.duration, 40)]))
        sig, sd, _ = man.state(tau)
        fast = np.array([man.at(float(x)) for x in tau])
        np.testing.assert_array_equal(fast[:, 0], sig)
        np.testing.assert_array_equal(fast[:, 1], sd)
        np.testing.assert_array_equal(man.sig_samples(tau), sig)
        if man._coast:
            a, b, _k = man.stop_phase()
            assert (a, b) == (float(man.state(man.cycle + man._t_coast)[0]), float(man.state(man.duration)[0]))


def test_sample_times_are_linspace():
    from nmrf.pipeline.verification.verifier import _sample_times
    rng = np.random.default_rng(3)
    for n in [2, 3, 17, 300, 5000, 9000]:
        dur = float(rng.uniform(0.001, 40.0))
        np.testing.assert_array_equal(_sample_times(dur, n), np.linspace(0.0, dur, n))


@pytest.fixture(scope="module")
def sample_verifier():
    from nmrf.models import modelfile
    from nmrf.models.lwa4p import DEFAULT_TOOL_M, LWA4P
    from nmrf.pipeline.recordings.trajectory import read_trajectory
    from nmrf.pipeline.verification.path import PathKinematics
    from nmrf.pipeline.verification.settings import VerifySettings
    from nmrf.pipeline.verification.verifier import Verifier
    tr = read_trajectory(RUNS)
    path = PathKinematics(tr.t, tr.q, LWA4P().with_tool(*DEFAULT_TOOL_M))
    return Verifier(path, modelfile.load("paper"), VerifySettings(limit_speed=True))


def test_joint_path_lists_are_at(sample_verifier):
    sp = sample_verifier.path.spline
    rng = np.random.default_rng(5)
    xs = np.concatenate([sp.x[:50], rng.uniform(sp.x[0] - 1.0, sp.x[-1] + 1.0, 3000), [sp.x[0], sp.x[-1]]])
    for x in xs:
        q, dq = sp.at(float(x))
        ql, dql = sp.at_lists(float(x))
        assert ql == q.tolist() and dql == dq.tolist()


def test_lazy_first_touch_is_the_reference(sample_verifier):
    """``occupancy.touch_search`` (capsule distances only where the ball bound does not clear the
    reach, in batches, stopping at the first touch) answers what the plain computation over every
    grid point answers: the same interval, the same hand distance, for hands near and far and for
    long coasts (thousands of cells) as well as short brakes."""
    from nmrf.pipeline.verification.maneuver import _candidate
    v = sample_verifier
    path, s = v.path, v.s
    rng = np.random.default_rng(17)
    lazy_used = hits = misses = 0
    for _ in range(400):
        sig = float(rng.uniform(0.0, path.T - 0.2))
        sd = float(rng.uniform(0.05, 1.0))
        man = _candidate(path, 0.0, sig, sd, sd, 0.01)
        if rng.random() < 0.3:        # a long coast to the path's next rest, or to its end
            man = Maneuver(0.0, sig, sd, sd, 0.01, 1e-3, float(rng.uniform(sig, path.T)))
        dur = man.duration
        n = max(2, int(np.ceil(dur / 0.005)) + 1)
        tau = np.linspace(0.0, dur, n)
        c = np.minimum((man.sig_samples(tau) * path.inv_h).astype(np.intp), path.n_cells - 1)
        c0, c1 = int(c[0]), int(c[-1])
        k = int(rng.integers(c0, c1 + 1))
        centre = 0.5 * (path.cap1[k] + path.cap2[k]).mean(axis=0)
        p = centre + rng.normal(0.0, rng.choice([0.05, 0.3, 1.0]), 3)
        age = float(rng.uniform(0.0, 0.2))
        reach = s.hand_radius + s.hand_meas_error + s.e_pos + s.v_hand_max * (tau[1:] + age)
        dc = path.ball_c[c0:c1 + 1] - p
        lb = np.sqrt(np.einsum("ij,ij->i", dc, dc)) - path.ball_r[c0:c1 + 1]
        want = v._touch_reference(p, c, reach)
        got = touch_search(*map(float, p), c, lb, reach, path.inflate, path.cap1, path.cap_ab, path.cap_L2,
                           path.cap_ok, path.cap_r)
        assert got == want
        lazy_used += c1 - c0 > 64
        hits += want[0] >= 0
        misses += want[0] < 0
    assert lazy_used > 50 and hits > 50 and misses > 20


def test_coast_bound_is_at_least_the_interval_bound(sample_verifier):
    """The coarse bound ``joint_ratio`` returns for a coast when it is within the tolerance is never
    below the interval bound it replaces."""
    path = sample_verifier.path
    rng = np.random.default_rng(23)
    coasts = 0
    for _ in range(600):
        sig = float(rng.uniform(0.0, path.T - 0.1))
        sd0, sd1 = rng.uniform(0.0, 1.0, 2)
        man = Maneuver(0.0, sig, float(sd0), float(sd1), 0.01, 1e-3, float(rng.uniform(sig, min(sig + 3.0, path.T + 0.5))))
        if not man._coast:
            continue
        coasts += 1
        a, b, k = man.stop_phase()
        assert path._coast_bound(man, a, b, k) >= path.joint_ratio(man, coarse=False)
    assert coasts > 300


def test_capsule_gaps_from_the_path_tables_are_the_plain_distances(sample_verifier):
    from nmrf.pipeline.verification.verifier import _capsule_gaps, _segment_distance
    path = sample_verifier.path
    rng = np.random.default_rng(29)
    for _ in range(300):
        a = int(rng.integers(0, path.sg.size - 2))
        b = min(path.sg.size, a + int(rng.integers(1, 700)))
        p = rng.uniform(-1.2, 1.2, 3)
        plain = (_segment_distance(p, path.cap1[a:b], path.cap2[a:b]) - path.cap_r).min(axis=1)
        np.testing.assert_array_equal(_capsule_gaps(p, path, slice(a, b)), plain)


def test_compiled_occupancy_is_the_numpy_definition(sample_verifier):
    """``occupancy.first_touch``, the whole per-cycle test (cells of the samples, the ball bound and
    its early exit, the reaches, the search), answers what the numpy expressions it replaced answer
    number for number: the status, the interval, and the hand distance (``PathKinematics.hand_gap``
    after the early exit, ``_capsule_gaps`` after a search)."""
    from nmrf.pipeline.verification.maneuver import _candidate
    from nmrf.pipeline.verification.occupancy import CLEAR, SEARCHED, first_touch
    from nmrf.pipeline.verification.verifier import _sample_times
    v = sample_verifier
    path, s = v.path, v.s
    rng = np.random.default_rng(31)
    seen = {CLEAR: 0, SEARCHED: 0}
    for _ in range(600):
        sig0 = float(rng.uniform(0.0, path.T - 0.2))
        sd = float(rng.uniform(0.0, 1.0))
        man = _candidate(path, 0.0, sig0, sd, float(rng.uniform(0.0, 1.0)), 0.01)
        if rng.random() < 0.2:
            man = Maneuver(0.0, sig0, sd, sd, 0.01, 1e-3, float(rng.uniform(sig0, path.T)))
        dur = man.duration
        n = max(2, int(np.ceil(dur / 0.005)) + 1)
        tau = _sample_times(dur, n)
        sig = man.sig_samples(tau)
        k = int(rng.integers(0, path.n_cells))
        p = 0.5 * (path.cap1[k] + path.cap2[k]).mean(axis=0) + rng.normal(0.0, rng.choice([0.05, 0.3, 1.0, 3.0]), 3)
        t_abs0, t_m, lat = 5.0, 5.0 - float(rng.uniform(0.0, 0.2)), float(rng.choice([0.0, 0.03]))
        base = s.hand_radius + s.hand_meas_error + s.e_pos
        # the numpy computation of the cycle before the kernel
        c = np.minimum((sig * path.inv_h).astype(np.intp), path.n_cells - 1)
        c0, c1 = int(c[0]), int(c[-1])
        dc = path.ball_c[c0:c1 + 1] - p
        lb = np.sqrt(np.einsum("ij,ij->i", dc, dc)) - path.ball_r[c0:c1 + 1]
        if float(lb.min()) > base + s.v_hand_max * max(t_abs0 + dur - t_m + lat, 0.0):
            want = (CLEAR, -1, path.hand_gap(p, c0))
        else:
            reach = base + s.v_hand_max * np.maximum(t_abs0 + tau[1:] - t_m + lat, 0.0)
            want = (SEARCHED, *v._touch_reference(p, c, reach))
        got = first_touch(sig, dur, *map(float, p), base, s.v_hand_max, t_abs0, t_m, lat, path.inv_h, path.n_cells,
                          path.ball_c, path.ball_r, path.inflate, path.cap1, path.cap_ab, path.cap_L2,
                          path.cap_ok, path.cap_inv_L2, path.cap_r)
        assert got == want
        seen[want[0]] += 1
    assert seen[CLEAR] > 50 and seen[SEARCHED] > 50


def test_compiled_occupancy_refuses_samples_that_are_no_motion(sample_verifier):
    from nmrf.pipeline.verification.occupancy import INVALID, first_touch
    path = sample_verifier.path
    for sig in ([0.5, np.nan, 0.6], [0.5, 0.4, 0.6], [-0.1, 0.0, 0.1], [0.5, np.inf, 0.6]):
        got = first_touch(np.array(sig), 0.01, 0.3, 0.0, 0.5, 0.07, 2.0, 0.0, 0.0, 0.0, path.inv_h, path.n_cells,
                          path.ball_c, path.ball_r, path.inflate, path.cap1, path.cap_ab, path.cap_L2,
                          path.cap_ok, path.cap_inv_L2, path.cap_r)
        assert got[0] == INVALID


def test_compiled_force_rows_are_the_largest_row(sample_verifier):
    """``Verifier.forces`` takes f_tra from a compiled loop over the rows (``bounds.largest_row``):
    the largest row value, each row summed in the kernel's order (the same numbers as numpy
    elementwise in that order), and within rounding of the matrix-vector product it replaced (equal
    to it where numpy's BLAS sums in that order, as OpenBLAS does); NaN rows give NaN."""
    from nmrf.pipeline.verification.bounds import largest_row
    v = sample_verifier
    m_tra, m_qs = v._stack()
    v_h = v.v_hand_impact
    rng = np.random.default_rng(37)
    for _ in range(3000):
        v_r = float(rng.choice([0.0, rng.uniform(0.0, 0.1), rng.uniform(0.0, 3.0), rng.uniform(0.0, 50.0)]))
        u = float(rng.choice([0.0, rng.uniform(0.0, 5.0), rng.uniform(0.0, 500.0), rng.uniform(0.0, 1e5)]))
        rows = (m_tra[:, 0] + m_tra[:, 2] * v_h) + (m_tra[:, 1] * v_r + m_tra[:, 3] * u)
        f_tra, f_qs = v.forces(v_r, u)
        assert f_tra == float(rows.max())
        x = np.array((1.0, v_r, v_h, u))
        assert f_tra == pytest.approx(float((m_tra @ x).max()), rel=1e-14, abs=0.0)
        assert f_qs == float((m_qs @ x).max())
    from nmrf.pipeline.verification.bounds import row_blocks
    for row in (0, len(m_tra) // 2, len(m_tra) - 1):
        bad = m_tra.copy()
        bad[row, 1] = np.nan
        assert np.isnan(largest_row(bad, *row_blocks(bad), 0.5, v_h, 3.0))
    one = m_tra[:1]
    assert largest_row(one, *row_blocks(one), 0.5, v_h, 3.0) == float(one[0, 0] + one[0, 2] * v_h + (one[0, 1] * 0.5 + one[0, 3] * 3.0))


def test_a_maneuver_with_nan_samples_is_not_verified(sample_verifier):
    """NaN or negative σ samples (a broken plan) are never verified, neither as 'no interaction'
    with a hand far away nor as forces from cells that are not on the path (without tracking)."""
    import copy

    from nmrf.pipeline.verification.hand import HandMonitor
    v = copy.copy(sample_verifier)
    man = Maneuver(0.0, float("nan"), 0.5, 0.5, 0.01, 5.0)
    for monitor in (None, HandMonitor(v.s)):
        v.monitor = monitor
        if monitor is not None:
            monitor.push(1.0, (2.0, 2.0, 2.0))
        r = v.check(man, 1.0)
        assert not r.verified and np.isnan(r.f_tra)
    # σ below the path's start: refused with and without tracking (a cell index below 0 would read
    # the tables from their end)
    for monitor in (None, HandMonitor(v.s)):
        v.monitor = monitor
        if monitor is not None:
            monitor.push(1.0, (2.0, 2.0, 2.0))
        r = v.check(Maneuver(0.0, -1.0, 0.5, 0.5, 0.01, 5.0), 1.0)
        assert not r.verified and np.isnan(r.f_tra)
