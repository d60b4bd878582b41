"""Review of issue 19's compiled kernels of the check (branch i19-check): attacks on every claim
that a pruning, an early exit or a reordering gives the numbers of the numpy definitions.

Why a separate file: a pruning rule that is wrong verifies a cycle the exact computation refuses,
an unsafe answer. The references below are written here from the definitions on main (the numpy
expressions the kernels replaced), independent of the package's code, and the inputs are the
adversarial ones the package's own tests do not try: hands placed exactly at the reach, hands on
the rays where the ball bound is tight, σ far past the path's end, special values (NaN, ±inf,
-0.0, zero multipliers), rows at the blocks' boundaries and ties between blocks."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from nmrf.pipeline.verification.maneuver import Maneuver, _candidate

RUNS = Path(__file__).resolve().parents[1] / "datasets" / "sample" / "lwa4p_runs.mcap"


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


# ---------------------------------------------------------------- references (main's definitions)

def ref_gaps(p, path, a: int, b: int) -> np.ndarray:
    """main's ``_capsule_gaps`` at the grid points a .. b-1: distance from p to the nearest
    capsule surface, a degenerate axis (|ab|² <= 1e-18) measured from its first end point."""
    ab = path.cap2[a:b] - path.cap1[a:b]
    ap = p - path.cap1[a:b]
    L2 = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", ap, ab)
    t = np.clip(np.divide(t, L2, out=np.zeros_like(t), where=L2 > 1e-18), 0.0, 1.0)
    diff = ap - t[..., None] * ab
    return (np.sqrt(np.einsum("...i,...i->...", diff, diff)) - path.cap_r).min(axis=1)


def ref_cells(path, sig: np.ndarray) -> np.ndarray | None:
    """Grid cell of each σ sample (σ past the end: the last cell, as ``PathKinematics.cells``), or
    None where the samples are no motion along the path (NaN, inf, below 0, back to an earlier cell)."""
    if not (np.all(np.isfinite(sig)) and np.all(sig >= 0.0)):
        return None
    top = path.n_cells - 1
    x = sig * path.inv_h
    c = np.where(x >= top, top, np.minimum(x, top)).astype(np.intp)    # clip before the cast
    return c if np.all(np.diff(c) >= 0) else None     # backwards within a cell: the same cells


def ref_first_touch(path, sig, dur, p, base, v_max, t_abs0, t_m, lat):
    """(touch possible?, first interval that may touch or -1) by main's definition: no ball
    bound, no early exit: every grid point the maneuver passes, every interval."""
    c = ref_cells(path, sig)
    if c is None:
        return None
    n = sig.size
    tau = np.linspace(0.0, dur, n)
    reach = base + v_max * np.maximum(t_abs0 + tau[1:] - t_m + lat, 0.0)
    c0, c1 = int(c[0]), int(c[-1])
    d = ref_gaps(p, path, c0, c1 + 2)
    cell_gap = np.minimum(d[:-1], d[1:]) - path.inflate[c0:c1 + 1]
    for i in range(n - 1):
        g = cell_gap[c[i] - c0:c[i + 1] - c0 + 1]
        lo = np.nan if np.isnan(g).any() else g.min()
        if not lo > reach[i]:
            return i
    return -1


def _kernel(path, s, sig, dur, p, t_abs0, t_m, lat):
    from nmrf.pipeline.verification.occupancy import first_touch
    base = s.hand_radius + s.hand_meas_error + s.e_pos
    return first_touch(np.asarray(sig, dtype=float), float(dur), float(p[0]), float(p[1]), float(p[2]), base,
                       s.v_hand_max, float(t_abs0), float(t_m), float(lat), path.inv_h, path.n_cells,
                       path.ball_c, path.ball_r, path.inflate, path.cap1, path.cap_ab, path.cap_L2,
                       path.cap_ok, path.cap_inv_L2, path.cap_r)


def _samples(man):
    dur = man.duration
    n = max(2, int(math.ceil(dur / 0.005)) + 1)
    return man.sig_samples(np.linspace(0.0, dur, n)), dur


# ---------------------------------------------------------------- occupancy.first_touch

def test_first_touch_at_the_reach_boundary_is_the_definition(sample_verifier):
    """Hands whose reach equals an interval's exact gap to within a few ulps (the only place a
    pruning or a reordering can decide otherwise): the kernel's first touching interval is the
    definition's, for brakes, coasts, one-cell maneuvers and maneuvers over thousands of cells."""
    from nmrf.pipeline.verification.occupancy import INVALID
    v = sample_verifier
    path, s = v.path, v.s
    base = s.hand_radius + s.hand_meas_error + s.e_pos
    rng = np.random.default_rng(190)
    checked = touched = 0
    for _ in range(400):
        sig0 = float(rng.choice([rng.uniform(0.0, path.T), path.T - rng.uniform(0.0, 0.05), 0.0]))
        sd = float(rng.choice([0.0, rng.uniform(0.0, 1.0), 1.0]))
        if rng.random() < 0.3:
            man = Maneuver(0.0, sig0, sd, sd, 0.01, 1e-3, float(rng.uniform(sig0, path.T + 0.5)))
        else:
            man = _candidate(path, 0.0, sig0, sd, float(rng.uniform(0.0, 1.0)), 0.01)
        sig, dur = _samples(man)
        c = ref_cells(path, sig)
        if c is None:
            continue
        # the hand near the arm somewhere on the maneuver, then t_m such that the reach of one
        # interval equals that interval's exact gap, nudged by a few ulps either way
        g = int(rng.integers(int(c[0]), int(c[-1]) + 1))
        k = int(rng.integers(0, path.cap_r.size))
        p = path.cap1[g, k] + rng.normal(0.0, 0.15, 3)
        d = ref_gaps(p, path, int(c[0]), int(c[-1]) + 2)
        cell_gap = np.minimum(d[:-1], d[1:]) - path.inflate[int(c[0]):int(c[-1]) + 1]
        i = int(rng.integers(0, sig.size - 1))
        G = float(cell_gap[c[i] - c[0]:c[i + 1] - c[0] + 1].min())
        tau = np.linspace(0.0, dur, sig.size)
        t_abs0, lat = 3.0, float(rng.choice([0.0, 0.03]))
        want_reach = G * (1.0 + float(rng.choice([-1, 0, 1])) * float(rng.choice([0.0, 1e-16, 1e-15, 1e-12])))
        if want_reach <= base:
            continue
        t_m = t_abs0 + float(tau[i + 1]) + lat - (want_reach - base) / s.v_hand_max
        want = ref_first_touch(path, sig, dur, p, base, s.v_hand_max, t_abs0, t_m, lat)
        status, hit, _ = _kernel(path, s, sig, dur, p, t_abs0, t_m, lat)
        assert status != INVALID
        assert hit == want, (sig0, sd, man, p, t_m, lat)
        checked += 1
        touched += want >= 0
    assert checked > 200 and 0.2 * checked < touched < checked


def test_ball_bound_never_above_the_exact_cell_gap_where_it_is_tightest(sample_verifier):
    """The ball bound skips an interval only where it clears the reach by ``BALL_MARGIN_M``; it is
    a promise only if lb - margin <= the exact cell gap on every cell. Tightest where the hand lies
    on the ray from the ball's centre through the capsule surface point farthest from it, at
    distances from inside the arm to metres away: every cell of the sample path."""
    from nmrf.pipeline.verification.occupancy import BALL_MARGIN_M
    path = sample_verifier.path
    n = path.n_cells
    centre = 0.5 * (path.cap1 + path.cap2).mean(axis=1)
    worst = -math.inf
    for ends in (path.cap1, path.cap2):
        for k in range(path.cap_r.size):
            for which in (0, 1):           # the ray through the cell's first or its second grid point
                cen = centre[which:n + which]
                e = ends[which:n + which, k]
                u = e - cen
                nu = np.linalg.norm(u, axis=1)
                u = np.where(nu[:, None] > 0, u / np.where(nu > 0, nu, 1.0)[:, None], np.array([1.0, 0.0, 0.0]))
                for extra in (-0.05, 0.0, 1e-6, 0.01, 0.3, 2.0):
                    p = e + u * (path.cap_r[k] + extra)                 # (n, 3), one hand per cell
                    dc = path.ball_c - p
                    lb = np.sqrt(np.einsum("ij,ij->i", dc, dc)) - path.ball_r
                    gaps0 = np.array([ref_gaps(p[j], path, j, j + 2) for j in range(0, n, 7)])
                    cell = np.minimum(gaps0[:, 0], gaps0[:, 1]) - path.inflate[0:n:7]
                    worst = max(worst, float((lb[0:n:7] - cell).max()))
    assert worst <= BALL_MARGIN_M, worst


def test_sigma_far_past_the_path_end_is_not_read_as_no_contact(sample_verifier):
    """σ samples past the path's end stand for its last pose (``PathKinematics.cells`` clips, and
    so does the check's cell of its last sample). Far past it (σ · inv_h >= 2^63, about 1.8e16 s
    here) the kernel's ``int(x * inv_h)`` overflows to a negative index (numba does not raise as
    Python does), the ball table is read outside the array, and a hand INSIDE the arm's last pose
    was reported as "no contact possible" (f_tra 0, t_c NaN, verified) where main before the kernels
    (2e3d48b) refused the maneuver and the definition (the last cell) finds contact at t_k: with
    f_tra_lim 150 N, verified on i19-check, refused on 2e3d48b. FOUND BY THIS REVIEW (branch
    i19-check, occupancy.first_touch, merged into main at e12ed3c and into i19-path); fixed on
    review19 by clipping before the cast."""
    from nmrf.pipeline.verification.hand import HandMonitor
    v = copy.copy(sample_verifier)
    v.s = copy.copy(v.s)
    path = v.path
    top = path.n_cells - 1
    p = tuple(map(float, path.cap1[top, 3]))                   # inside the last pose's capsule
    v.monitor = HandMonitor(v.s)
    v.monitor.push(1.0, p)
    results = {}
    for x in (path.T, path.T + 1.0, 1e15, 1e17, 1e300):
        results[x] = v.check(Maneuver(0.0, x, 0.0, 0.0, 0.01, 5.0), 1.0)
    for x, r in results.items():
        # the hand touches the last pose: contact is possible from t_k wherever σ is past the end
        assert r.t_c == 0.0 and r.f_tra > 0.0, (x, r)
    # and with a limit between 0 and the contact's bound, none is verified
    v.s.f_tra_lim = 0.5 * results[path.T].f_tra
    for x in results:
        assert not v.check(Maneuver(0.0, x, 0.0, 0.0, 0.01, 5.0), 1.0).verified, x


def test_first_touch_invalid_and_special_samples(sample_verifier):
    """NaN, inf, negative or backwards σ anywhere in the samples: INVALID (never CLEAR); a NaN
    hand or NaN time of the last frame: a touch in the first interval, as the definition."""
    from nmrf.pipeline.verification.occupancy import INVALID, SEARCHED
    v = sample_verifier
    path, s = v.path, v.s
    rng = np.random.default_rng(191)
    for _ in range(200):
        man = _candidate(path, 0.0, float(rng.uniform(0.0, path.T - 1.0)), 0.8, 0.8, 0.01)
        sig, dur = _samples(man)
        bad = sig.copy()
        j = int(rng.integers(0, bad.size))
        bad[j] = float(rng.choice([np.nan, np.inf, -np.inf, -1e-300, -1.0, bad[j - 1] - 1e-9 if j else -1e-9]))
        if ref_cells(path, bad) is not None:      # a nudge that stays a motion along the path
            continue
        assert _kernel(path, s, bad, dur, (2.0, 2.0, 2.0), 3.0, 3.0, 0.0)[0] == INVALID
        for p, t_m in (((np.nan, 0.0, 0.0), 3.0), ((0.0, 0.0, 3.0), np.nan)):
            status, hit, _ = _kernel(path, s, sig, dur, p, 3.0, t_m, 0.0)
            assert (status, hit) == (SEARCHED, 0) == (SEARCHED, ref_first_touch(path, sig, dur, np.array(p), s.hand_radius + s.hand_meas_error + s.e_pos, s.v_hand_max, 3.0, t_m, 0.0))


def test_first_touch_nan_in_the_path_tables_touches(sample_verifier):
    """A NaN in the capsule or inflation tables on a cell the maneuver passes is a possible touch
    (the definition's NaN comparison), never skipped by the ball bound; a NaN ball is only
    a missing shortcut (the exact gaps decide)."""
    v = sample_verifier
    s = v.s
    rng = np.random.default_rng(192)
    base = s.hand_radius + s.hand_meas_error + s.e_pos
    for trial in range(60):
        path = copy.copy(v.path)
        man = _candidate(path, 0.0, float(rng.uniform(0.0, path.T - 2.0)), 0.8, 0.8, 0.01)
        sig, dur = _samples(man)
        c = ref_cells(path, sig)
        g = int(rng.integers(int(c[0]), int(c[-1]) + 1))
        which = ["cap1", "cap_ab", "inflate", "ball_c", "ball_r", "cap_r"][trial % 6]
        arr = getattr(path, which).copy()
        if which == "cap_r":
            arr[int(rng.integers(0, arr.size))] = np.nan
        elif which == "cap1":
            arr[g, int(rng.integers(0, arr.shape[1])), 0] = np.nan
            path.cap2 = path.cap2.copy()
            path.cap2[g] = np.where(np.isnan(arr[g]), np.nan, path.cap2[g])
        elif which == "cap_ab":
            arr[g, int(rng.integers(0, arr.shape[1]))] = np.nan
            path.cap2 = path.cap1 + arr
        else:
            arr[g] = np.nan
        setattr(path, which, arr)
        if which in ("cap1", "cap_ab", "cap_r", "inflate"):
            # as a build from such tables would: the balls around them are NaN too (``ball_r`` is
            # derived from the capsules and the inflation), so the shortcut cannot clear them
            path.ball_r = path.ball_r.copy()
            path.ball_r[max(g - 1, 0):g + 1] = np.nan
            if which == "cap_r":
                path.ball_r[:] = np.nan
        p = (1.5, -1.5, 1.5)                   # far from the arm: without the NaN, no touch
        got = _kernel(path, s, sig, dur, p, 3.0, 3.0, 0.0)
        if which in ("ball_c", "ball_r"):
            assert got[1] == ref_first_touch(path, sig, dur, np.array(p), base, s.v_hand_max, 3.0, 3.0, 0.0)
        else:
            assert got[1] >= 0, (which, got)


def test_first_touch_last_cell_and_grid_points(sample_verifier):
    """σ exactly on grid points, exactly T, one ulp either side of them, and maneuvers of a single
    cell: the cells and the touch are the definition's."""
    v = sample_verifier
    path, s = v.path, v.s
    base = s.hand_radius + s.hand_meas_error + s.e_pos
    rng = np.random.default_rng(193)
    top = path.n_cells - 1
    for _ in range(300):
        j = int(rng.choice([0, 1, top - 1, top, top + 1, int(rng.integers(0, top))]))
        x0 = float(path.sg[min(j, path.n_cells)])
        x0 = float(np.nextafter(x0, rng.choice([-np.inf, np.inf]))) if rng.random() < 0.5 else x0
        x0 = max(x0, 0.0)
        x1 = float(rng.choice([x0, np.nextafter(x0, np.inf), x0 + path.h, path.T, path.T + 1.0]))
        sig = np.array([x0, x1]) if x1 >= x0 else np.array([x0, x0])
        q = rng.integers(0, path.n_cells + 1)
        p = path.cap1[q, int(rng.integers(0, path.cap_r.size))] + rng.normal(0.0, 0.2, 3)
        t_m = 3.0 - float(rng.uniform(0.0, 0.3))
        got = _kernel(path, s, sig, 0.01, p, 3.0, t_m, 0.0)
        assert got[1] == ref_first_touch(path, sig, 0.01, p, base, s.v_hand_max, 3.0, t_m, 0.0), (sig, p, t_m)


# ---------------------------------------------------------------- bounds.largest_row

def _rows(m, v_r, v_h, u):
    with np.errstate(all="ignore"):
        return (m[:, 0] + m[:, 2] * v_h) + (m[:, 1] * v_r + m[:, 3] * u)


def _ref_largest(m, v_r, v_h, u):
    """numpy's max over the rows summed in the kernel's order (NaN if any row is NaN)."""
    r = _rows(m, v_r, v_h, u)
    return float(r.max()) if r.size else -math.inf


def test_largest_row_is_the_blas_product_on_the_model_rows(sample_verifier):
    """The claim "summed in the order of the BLAS product it replaces": the kernel's value is
    ``(m @ x).max()`` bit for bit (the verification.csv contract), for the paper model's rows at
    speeds and inputs far outside the sample runs' too."""
    from nmrf.pipeline.verification.bounds import largest_row, row_blocks
    v = sample_verifier
    m, _ = v._stack()
    blocks = row_blocks(m)
    rng = np.random.default_rng(194)
    diff = 0
    for _ in range(3000):
        x = np.array([1.0, *(float(rng.choice([0.0, rng.uniform(0, 1), rng.uniform(0, 1e3), 10 ** rng.uniform(-300, 300)]))
                             for _ in range(3))])
        got = largest_row(m, *blocks, x[1], x[2], x[3])
        with np.errstate(all="ignore"):
            blas = float((m @ x).max())
        assert got == _ref_largest(m, x[1], x[2], x[3]) or (math.isnan(got) and math.isnan(_ref_largest(m, *x[1:])))
        diff += not (got == blas or (math.isnan(got) and math.isnan(blas)))
    assert diff == 0, f"{diff} of 3000 differ from the BLAS product"


@pytest.mark.parametrize("k", [0, 1, 2, 31, 32, 33, 63, 64, 65, 97, 1000])
def test_largest_row_blocks_random_and_adversarial(k):
    """Random rows, rows equal across blocks (ties), a block whose bound equals the best row exactly,
    huge and tiny magnitudes, and special values (NaN, ±inf) at a random row: the kernel's value
    is numpy's max of the rows (NaN where any row is NaN), for multipliers >= 0 incl. 0 and -0.0."""
    from nmrf.pipeline.verification.bounds import largest_row, row_blocks
    rng = np.random.default_rng(195 + k)
    for trial in range(300):
        scale = float(rng.choice([1.0, 1e-300, 1e300, 1e150]))
        m = rng.normal(0.0, 1.0, (k, 4)) * scale
        if k and trial % 3 == 0:
            m[:] = m[int(rng.integers(0, k))]              # every row the same
        if k and trial % 5 == 0:
            m[:, int(rng.integers(0, 4))] = 0.0
        if k and trial % 4 == 1:
            m[int(rng.integers(0, k)), int(rng.integers(0, 4))] = float(rng.choice([np.nan, np.inf, -np.inf]))
        mult = [float(rng.choice([0.0, -0.0, rng.uniform(0, 2), 10 ** rng.uniform(-5, 5)])) for _ in range(3)]
        m = np.ascontiguousarray(m)
        if any(x == 0.0 and np.isneginf(m[:, j + 1]).any() for j, x in enumerate(mult)):
            continue                   # -inf × 0: test_largest_row_minus_inf_times_zero_is_nan
        got = largest_row(m, *row_blocks(m), *mult)
        want = _ref_largest(m, *mult)
        assert got == want or (math.isnan(got) and math.isnan(want)), (k, trial, mult, got, want)


def test_largest_row_minus_inf_times_zero_is_nan():
    """A row -inf × 0 is NaN (numpy's max is then NaN: ``forces`` refuses); the row's block top is
    finite (another row is finite there), so a block bound below the best row may pass the NaN row
    over. The kernel documents "NaN if a row is NaN, as numpy's max"."""
    from nmrf.pipeline.verification.bounds import ROW_BLOCK, largest_row, row_blocks
    m = np.zeros((2 * ROW_BLOCK, 4))
    m[:ROW_BLOCK, 0] = 100.0                 # the best block
    m[ROW_BLOCK:, 0] = 1.0                   # a block below it ...
    m[ROW_BLOCK + 3, 2] = -np.inf            # ... with a row -inf × v_h
    got = largest_row(m, *row_blocks(m), 0.5, 0.0, 1.0)
    assert math.isnan(_ref_largest(m, 0.5, 0.0, 1.0))
    assert math.isnan(got), got


def test_forces_with_a_minus_inf_row_and_zero_hand_speed_are_refused(sample_verifier):
    """The same through ``Verifier.forces``: a force-bound row with -inf for the hand-speed term
    (finite model parameters whose bound overflows) and a hand impact speed of 0 (allowed): main's
    ``(m @ x).max()`` is NaN and the bound is refused (2e3d48b: VerificationError); on i19-check it
    came back as 285.5 N, a verifiable force. FOUND BY THIS REVIEW (bounds.largest_row)."""
    from nmrf.errors import VerificationError
    from nmrf.pipeline.verification.bounds import row_blocks
    v = copy.copy(sample_verifier)
    v.s = copy.copy(v.s)
    v.s.v_hand_impact = 0.0
    m, qs = v._stack()
    m = m.copy()
    r = int(np.argmin(m[:, 0]))                # a row far below the largest: its block is passed over
    m[r, 2] = -np.inf
    v._m_tra, v._tra_blocks = m, row_blocks(m)
    with np.errstate(invalid="ignore"):
        assert math.isnan(float((m @ np.array((1.0, 0.3, 0.0, 2.0))).max()))
    with pytest.raises(VerificationError):
        v.forces(0.3, 2.0)


def test_largest_row_needs_nonnegative_multipliers_and_forces_guards_them(sample_verifier):
    """The block bound holds for multipliers >= 0 only: with a negative one a block is passed over
    that holds the largest row (shown here, the kernel's precondition). ``forces`` must therefore
    refuse a negative, NaN robot speed or input, and the settings a negative hand impact speed."""
    from nmrf.errors import InputError
    from nmrf.models import modelfile
    from nmrf.pipeline.verification.bounds import ROW_BLOCK, largest_row, row_blocks
    from nmrf.pipeline.verification.settings import VerifySettings
    from nmrf.pipeline.verification.verifier import Verifier
    m = np.zeros((2 * ROW_BLOCK, 4))
    m[0] = (10.0, 5.0, 0.0, 0.0)             # block 0's top: (10, 5, 0, 0), bound 5 at v_r = -1
    m[1] = (10.0, -20.0, 0.0, 0.0)           # row 1: 10 + 20 = 30 at v_r = -1, the largest row
    m[ROW_BLOCK:] = (6.0, 0.0, 0.0, 0.0)     # block 1: 6, the "best block"
    assert _ref_largest(m, -1.0, 0.0, 0.0) == 30.0
    assert largest_row(m, *row_blocks(m), -1.0, 0.0, 0.0) < 30.0       # the precondition matters
    v = sample_verifier
    for vr, u in ((-1e-9, 1.0), (1.0, -1e-9), (np.nan, 1.0), (1.0, np.nan)):
        with pytest.raises(ValueError):
            v.forces(vr, u)
    assert v.check(Maneuver(0.0, 1.0, 0.5, 0.5, 0.01, 5.0), 1.0) is not None
    for bad in (-1e-9, -1.0, np.nan, -np.inf, np.inf):
        with pytest.raises(InputError):
            Verifier(v.path, modelfile.load("paper"), VerifySettings(limit_speed=True, v_hand_impact=bad))
    # the impact speed is read from the settings at every query: -0.0 gives the numbers of +0.0
    w = copy.copy(v)
    w.s = copy.copy(v.s)
    w.s.v_hand_impact = 0.0
    a = w.forces(0.3, 2.0)
    w.s.v_hand_impact = -0.0
    assert w.forces(0.3, 2.0) == a


def test_forces_of_infinite_questions_are_refused(sample_verifier):
    """An infinite robot speed or input (a broken bound upstream) is a refusal, not a number."""
    from nmrf.errors import VerificationError
    v = sample_verifier
    for vr, u in ((np.inf, 1.0), (1.0, np.inf), (np.inf, np.inf), (1e308, 1e308)):
        with pytest.raises((VerificationError, ValueError)):
            v.forces(vr, u)


# ---------------------------------------------------------------- the hand once per cycle

def test_the_monitor_answers_the_same_when_asked_again_in_a_cycle(sample_verifier):
    """``step`` now asks the hand monitor once per cycle and gives the answer to every candidate's
    check; before, each check asked it. Sound only if a second question in the same cycle gets the
    same answer: random tracks with late, early, out-of-order, repeated, NaN and far frames."""
    from nmrf.pipeline.verification.hand import HandMonitor
    s = copy.copy(sample_verifier.s)
    s.hand_latency_s = 0.02
    rng = np.random.default_rng(196)
    for _ in range(40):
        mon = HandMonitor(s)
        t, p = 0.0, np.array([0.5, 0.2, 0.4])
        for k in range(300):
            tc = 0.01 * k
            while t < tc + 0.01:
                t += float(rng.choice([0.008, 0.01, 0.0, -0.004, 0.2, 0.03]))
                p = p + rng.normal(0.0, 0.01, 3)
                frame = p.copy()
                if rng.random() < 0.03:
                    frame = np.array([np.nan, 0.0, 0.0]) if rng.random() < 0.5 else np.array([9.0, 0.0, 0.0])
                stamp = t + float(rng.choice([0.0, 0.0, 0.05, -0.05]))
                mon.push(stamp, frame if rng.random() < 0.5 else tuple(frame))
            first = mon.at(tc)
            again = mon.at(tc)
            assert repr(first) == repr(again), (k, first, again)
