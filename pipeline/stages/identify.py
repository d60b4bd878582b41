"""Reachset-conformant identification (paper Sec. III-B, eq. 12): a nested optimisation.

Inner problem — W and V for given human parameters — is a linear program. With the initial
state a point and the input known, case i's time-point reachable set at t_k is

    [mid_ik - rad_ik + Gamma_k c - Lambda_k r + v_lo,  mid_ik + rad_ik + Gamma_k c + Lambda_k r + v_hi]

(W = [c - r, c + r], V = [v_lo, v_hi], Gamma_k = ∫_0^{t_k} C e^{As} ds, Lambda_k ≥ ∫_0^{t_k} |C e^{As}| ds,
rad_ik from the linear interpolation of the input). Gamma and Lambda are the same for every case,
so the containment constraints of all cases at one instant collapse into two:

    Gamma_k c + Lambda_k r + v_hi >= E+_k = max_i (f_ik - mid_ik - rad_ik)
    Gamma_k c - Lambda_k r + v_lo <= E-_k = min_i (f_ik - mid_ik + rad_ik)

and the summed width of eq. 12a is m * sum_k w_k (2 Lambda_k r + v_hi - v_lo) plus a constant
(trapezoidal weights w_k, N·s). The LP has 3n + 2 variables (W's centre split into two
non-negative parts for a tie-break, see InnerLP) and at most 2(N+1) rows, whatever the
number of cases. HiGHS (through scipy.optimize.linprog) solves it by cutting planes: a small
working set of rows that carries over from one outer evaluation to the next.

Speed term (``speed_term=True``, nmrf's extension, models/collision.py): V may also grow with
each case's closing speed s_i = |v_r0 − v_h0|, V_i = [v_lo − g_lo s_i, v_hi + g_hi s_i], g ≥ 0 in
N·s/m. Why: at the onset the linear model's force jumps by d_h·s while the measured force rises
from zero, so a constant V has to cover the largest jump of the training speeds, over the whole
horizon and for every case, and a faster new collision still leaves it. The term keeps the inner
problem an LP (two more variables, each case's rows carry its own s_i so the rows of one instant
no longer collapse: cutting planes pick the binding cases) and adds T·Σ s_i·(g_lo + g_hi) to the
width; g = 0 is feasible, so it never fits wider. Measured on unseen simulated sessions (README):
narrower sets with fewer and smaller misses, for both kinds. ``nmrf identify`` fits it by default;
this estimator keeps the paper's class unless asked.

Contact class (``contact``, models/collision.py): "kelvin" is the paper's (spring ‖ damper);
"zener" adds the series spring k_s of a Maxwell branch, one state (the branch force f_M, 0 at the
onset) and one entry of W. k_s joins the outer search; for fixed human parameters the model is
still linear with a box W, so the inner problem stays the LP above with n one larger.

Outer problem — the human parameters — is searched in log space within physical bounds:
differential evolution (global, seeded, deterministic), then Nelder–Mead from its best
point. A failed inner solve costs +inf (1e30), so the search simply avoids it.

Generalisation: k-fold cross-validation (refit on k-1 folds, warm-started from the full
fit with Nelder–Mead; check the held-out fold) and a scenario bound (Campi & Garatti 2008):
if the cases are independent draws from the collisions the model will meet, and the human
parameters are taken as fixed, then with confidence 1 - beta the probability that a new
collision leaves its reachable set is at most epsilon, where
sum_{i<d} C(N, i) eps^i (1-eps)^(N-i) = beta, N cases, d = 2n + 2 inner decision variables.
The outer search also looks at the data, so for the whole procedure the figure is optimistic.

Calibrated sets (``coverage``): eq. 12 makes the *training* cases conform and nothing more; a
new collision often leaves the set, mostly at the onset, where the model's force jumps by
d_h·(v_r0 − v_h0) and only V (and the speed term) can absorb the jump (W acts through the
dynamics and has no effect at t = 0), so V covers the training speeds only. ``SplitConformal``
targets a coverage 1 − α on new cases instead, by split conformal prediction (Vovk, Gammerman &
Shafer 2005; Lei et al. 2018), chosen because it is the one conformal method whose result is a
single model of the paper's class, which the model file and the verification need:

1. The cases are shuffled (seeded) and split into a fit part F and a calibration part C of
   n_c cases (half, and at least ⌈1/α⌉ − 1 when the cases allow it).
2. Eq. 12 is solved on F alone: m_h, d_h, k_h, W, V. F is then split into folds, each refitted
   on the rest (a short Nelder–Mead from F's optimum) and checked on its fold: how far held-out cases
   leave the set above (s⁺) and below (s⁻) gives the shape of the inflation, a⁺ and a⁻ with
   a⁺ + a⁻ = 2, neither below about 0.1 (1/1 is symmetric). Only F is used so far.
3. Score of a case: s = max over its samples of max((f − hi)/a⁺, (lo − f)/a⁻, 0), in N; the case
   conforms to the model with V widened to [V.lo − a⁻·δ, V.hi + a⁺·δ] exactly when s ≤ δ.
   δ is the k-th smallest score of the n_c calibration cases, k = ⌈(n_c + 1)(1 − α)⌉ (if k > n_c,
   k = n_c, and the guarantee below is n_c/(n_c + 1), less than asked: identify says so).

Guarantee (marginal, finite-sample): if the calibration cases and the new case are exchangeable
(e.g. independent draws from the same experiment distribution: same robot, controller, subjects,
speeds and sensor chain), then P(the new case conforms) ≥ k/(n_c + 1) ≥ 1 − α, the probability
taken over the calibration draw and the new case together, for the F that was drawn; "conforms"
means every sample of the case, as ingested, lies in its time-point reachable force set
(``conformance.check``). It says nothing about a single calibration draw (it is not conditional:
with k = n_c = 20 and α = 0.05, P(Beta(20, 1) < 0.95) = 0.95^20 = 0.36, so about a third of
calibrated models cover less than 95 %; see ``confidence``), nothing about collisions outside the
experiment distribution (other speeds, subjects, robots), and it needs no assumption on the model
being right. The calibration cases need not conform: with k = n_c all do. W is not inflated: its
effect is zero at the onset, where new cases leave the set. The speed term, if fitted, is the fit
part's and stays as it is; the widening δ is added to V's constant part, for every speed. The
parameters in force are F's, fitted on about half of the cases; the plain fit on all cases is
kept in the model file for comparison.

Training-conditional guarantee (``confidence`` c): the marginal statement averages over
calibration draws; per draw the coverage of the k-th smallest of n_c exchangeable continuous
scores is Beta(k, n_c + 1 − k) distributed (Vovk 2012, "Conditional validity of inductive conformal
predictors"). With c, k is the smallest rank with P(Beta(k, n_c + 1 − k) ≥ 1 − α) ≥ c, so that with
probability ≥ c over the calibration draw the calibrated model's own coverage is ≥ 1 − α; with
ties the scores' coverage is only larger. It needs (1 − α)^n_c ≤ 1 − c, e.g. 45 calibration cases
for 95 % at c = 0.9; with fewer, k = n_c and the confidence reached is reported.

Locally adaptive score (``scale="speed"``, ``SpeedScale``; with the speed term the default of split
for the constrained kind, ``DEFAULT_SCALE``, measured): the
held-out misses cluster at fast strikes, so one additive δ is set by them and widens every slow
approach as much. The score is instead divided by σ(s) = 1 + s/s_ref, s the case's closing speed
and s_ref the mean closing speed of the cases the model was fitted on, and the sets are widened by
δ·σ(s): δ on V, δ/s_ref on V_speed, still one model of the class. σ(0) = 1 is the floor that keeps
a margin at slow approach (the constrained fits put almost all of V into the slope). σ depends on
the case's own closing speed and the fit's cases only, never on the calibration scores, so the
guarantees above and below hold as stated; ``scale="constant"`` (σ = 1) is the additive δ.
``scale="fitted"`` (``SpeedScale.fitted``; cross-fit's default for the unconstrained kind) takes s_ref
from a fixed grid of octaves around the mean speed, the one whose widening covers the fit part's own
held-out refit scores (step 2) at the least mean width: how steeply the misses grow with the speed
depends on the fit (a Zener fit has no onset jump). It is a function of the fit part alone, as the
locally weighted score of Lei et al. (2018, Sec. 5.2), so the calibration cases stay exchangeable
with a new case and the guarantees hold as stated; the model file records the choice
(``score_scale.fitted``) and the guarantee text says so.

Cross-fit calibration (``calibration="cross-fit"``, ``--calibration cross-fit``, the CLI's default
``CALIBRATION_DEFAULT``; ``SplitConformal`` with ``split_by="source"``, ``cross_fit=True``): two changes
to the split above, both measured on development draws (docs/identification.md). (a) The calibration cases are taken recording by
recording (``CaseSet.sources``, in a seeded order; one recording may be cut to reach n_c): a lab's
cases come in sessions, each with its own sensor bias, noise and bandwidth, and a new collision
usually comes from a session the fit has not seen; calibration cases from the fit part's own
sessions understate that shift (with a random case split, unseen sessions were covered 92 % on
average against the 95.2 % bound). With a single recording the order is the random case split.
(b) Every training case calibrates: δ is at least the largest held-out score of the fit part's
fold refits of step 2 (each refit's m_h, d_h, k_h, W and V fitted without the scored case, so it
did not see it), scored with the same shape and scale. Guarantee: the widened set contains split
conformal's set, so P(a new case conforms) ≥ k/(n_c + 1) as stated above, and no more is claimed;
what (b) adds is a second look at held-out misses, which lowers the chance that one calibration
draw covers less (per-draw figures in docs/identification.md), at some width.

Why not CV+ or jackknife+ (Barber, Candès, Ramdas & Tibshirani 2021, Ann. Statist. 49(1)) on the
cross-validation fold fits: their sets are the union of K models with different m_h, d_h, k_h and W,
not one model of the class, which the model file and the verification need; and with n = 40, K = 5
the bound CV+ carries, 1 − 2α − min{2(1 − 1/K)/(n/K + 1), (1 − K/n)/(K + 1)}, stays below 0.81 for
any α. Jackknife+ (K = n) needs n full identifications and its union is not one model either. The
previous ``cv-plus`` option refitted only V and V_speed leaving each case out, for the all-case
fit's parameters and W; its held-out scores did not see how far those were fitted to each case, and
it covered 86–90 % of unseen collisions on average against its nominal 95 %; it is removed.

``nmrf identify`` calibrates to 95 % by default (measured against the plain fit on
unseen simulated sessions in ``tests/benchmarks/test_bench_identify_unseen.py`` and over training
draws in ``tests/benchmarks/test_bench_identify_draws.py``, see README); this estimator keeps
eq. 12 as its own default (``coverage=None``), as the paper states it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import scipy.optimize
import scipy.stats
from threadpoolctl import threadpool_limits

from nmrf.conventions import CONTACTS, FOLDS_DEFAULT, SCENARIO_BETA_DEFAULT, STATE_DIM
from nmrf.errors import InputError, VerificationError
from nmrf.reach import PointKernel
from nmrf.sets import Box, Interval

from ...models.collision import ConstrainedCollision, SpeedTerm, UnconstrainedCollision, collision_model
from ...models.modelfile import Validity
from . import conformance
from .cases import CaseSet, training_record

BIG = 1e30
PARAMS = {"unconstrained": ("m_h", "d_h", "k_h"), "constrained": ("d_h", "k_h")}
#: kg, N·s/m, N/m; k_s [N/m] (Zener only): from a branch as soft as the tissue spring's lower end to one
#: that relaxes in d_h/k_s, well under a step of the 1 ms grid for the dampings found (the Kelvin limit)
BOUNDS = {"m_h": (0.05, 5.0), "d_h": (0.5, 2e4), "k_h": (50.0, 1e6), "k_s": (1e2, 1e6)}
#: the parameter that the Zener contact class adds to the outer search
ZENER_PARAMS = ("k_s",)
#: the fastest relaxation d_h/k_s [s] of the Zener branch that the search considers: a quarter of the
#: 1 ms case grid, where the branch has relaxed to 98 % by the first sample after the onset, so faster
#: ones differ from it only between samples; they would cost reach tables with ever more sub-steps
#: (the branch's rate k_s/d_h sets their count) for nothing the cases can tell apart
MIN_RELAXATION_S = 2.5e-4


def param_names(kind: str, contact: str = "kelvin") -> tuple[str, ...]:
    """The outer search's parameters of one kind and contact class."""
    return PARAMS[kind] + (ZENER_PARAMS if contact == "zener" else ())


def n_states(kind: str, contact: str = "kelvin") -> int:
    """State size of the model: the kind's positions and velocities, plus f_M for the Zener contact."""
    return STATE_DIM[kind] + (1 if contact == "zener" else 0)


def make_model(kind: str, robot, params: dict, W: Box, V: Interval, horizon: float,
               V_speed: SpeedTerm | None = None):
    """The model of ``params``: the Zener contact class when they hold k_s, else the paper's."""
    contact = "zener" if "k_s" in params else "kelvin"
    return collision_model(kind, contact, robot, params, W, V, horizon, V_speed)


@dataclass
class InnerResult:
    cost: float            # N·s, eq. 12a
    W: Box
    V: Interval
    ok: bool
    message: str = ""
    V_speed: SpeedTerm = field(default_factory=SpeedTerm)


class InnerLP:
    """W and V (and the speed term, if asked) of least summed width for given human parameters.

    Variables x = [c+ (n), c- (n), r (n), v_lo, v_hi, g_lo, g_hi], c = c+ - c-; g_lo = g_hi = 0
    (bounds) without the speed term. The width of eq. 12a does not depend on W's centre c, and
    combinations of centre components whose effects on the force cancel would otherwise let it
    take any value; a tie-break cost of ``CENTRE_TIE`` times the largest force that each
    component can cause over the horizon picks the smallest centre that is (nearly) optimal.

    Rows: one per case i, instant k and side. Without the speed term the rows of all cases at
    one instant differ only in their right-hand side, so the binding one is the case with the
    largest E_ik (the module doc's collapse); with it, a case's row also carries its closing
    speed s_i, and any case may bind. Both are handled alike by cutting planes: the LP is solved
    on a working set of (case, instant) rows, every row is checked, at each violated instant the
    most violated case joins, until none is violated; the result is the optimum of the full LP,
    found with small LPs. The working set carries over to the next outer evaluation, whose
    solution is usually close.
    """

    CENTRE_TIE = 1e-3
    MAX_ROUNDS = 60
    ADD_PER_ROUND = 24

    def __init__(self, cases: CaseSet, speed_term: bool = False, contact: str = "kelvin"):
        self.cases = cases
        N = cases.n_steps
        self.n = n_states(cases.kind, contact)
        w = np.full(N + 1, cases.dt)
        w[0] = w[-1] = 0.5 * cases.dt
        self.w = w
        self.Z = cases.initial_states(self.n)
        self.speed_term = bool(speed_term)
        closing = UnconstrainedCollision.closing_speed if cases.kind == "unconstrained" else (lambda v_r0, _: np.abs(v_r0))
        self.s = closing(cases.v_r0, cases.v_h0) if self.speed_term else np.zeros(cases.m)
        n = self.n
        g_bound: tuple[float | None, float | None] = (0.0, None) if self.speed_term else (0.0, 0.0)
        self.bounds: list[tuple[float | None, float | None]] = [(0.0, None)] * (3 * n) + [(None, None)] * 2 + [g_bound] * 2
        self.solves = 0
        self._active_k = np.unique(np.linspace(0, N, min(N + 1, 24)).round().astype(int))
        self._carry_hi: set[int] = set()
        self._carry_lo: set[int] = set()

    def _rows(self, G, L, E_hi, E_lo, hi_idx, lo_idx):
        """A_ub, b_ub of the working set; indices are flat (case, instant) pairs i*(N+1)+k."""
        n, N1 = self.n, self.cases.n_steps + 1
        hi_i, hi_k = np.divmod(np.asarray(hi_idx, dtype=int), N1)
        lo_i, lo_k = np.divmod(np.asarray(lo_idx, dtype=int), N1)
        nh, nl = hi_i.size, lo_i.size
        A = np.zeros((nh + nl + 1, 3 * n + 4))
        b = np.empty(A.shape[0])
        A[:nh, :n], A[:nh, n:2 * n], A[:nh, 2 * n:3 * n] = -G[hi_k], G[hi_k], -L[hi_k]
        A[:nh, 3 * n + 1], A[:nh, 3 * n + 3] = -1.0, -self.s[hi_i]
        b[:nh] = -E_hi[hi_i, hi_k]
        A[nh:nh + nl, :n], A[nh:nh + nl, n:2 * n], A[nh:nh + nl, 2 * n:3 * n] = G[lo_k], -G[lo_k], -L[lo_k]
        A[nh:nh + nl, 3 * n], A[nh:nh + nl, 3 * n + 2] = 1.0, -self.s[lo_i]
        b[nh:nh + nl] = E_lo[lo_i, lo_k]
        A[-1, 3 * n], A[-1, 3 * n + 1], b[-1] = 1.0, -1.0, 0.0          # v_lo <= v_hi
        return A, b

    def solve(self, model) -> InnerResult:
        cases, n, N = self.cases, self.n, self.cases.n_steps
        N1 = N + 1
        fail = lambda msg: InnerResult(BIG, Box.zeros(n), Interval(0, 0), False, msg)  # noqa: E731
        try:
            kern = PointKernel.build(model.system(), cases.dt, N)
        except (VerificationError, np.linalg.LinAlgError, ValueError) as exc:
            return fail(str(exc))
        mid, rad = kern.many(self.Z, cases.u)
        E_hi = cases.f - mid - rad                       # (m, N+1): rows need G c + L r + v_hi + s g_hi >= E_hi
        E_lo = cases.f - mid + rad                       #            and  G c - L r + v_lo - s g_lo <= E_lo
        G, L = kern.Gamma, kern.Lambda
        if not (np.all(np.isfinite(G)) and np.all(np.isfinite(L)) and np.all(np.isfinite(E_hi))
                and np.all(np.isfinite(E_lo))):
            return fail("non-finite LP data")
        m, T, s = cases.m, self.w.sum(), self.s
        tie = self.CENTRE_TIE * m * T * np.abs(G).max(axis=0)
        c = np.concatenate([tie, tie, 2.0 * m * (self.w @ L), [-m * T, m * T], [T * s.sum()] * 2])
        scale = 1.0 + float(np.max(np.abs(E_hi)) + np.max(np.abs(E_lo)))
        ks = np.unique(np.concatenate([self._active_k, [0, N, int(np.argmax(E_hi.max(axis=0))),
                                                         int(np.argmin(E_lo.min(axis=0)))]]))
        hi_set = set(self._carry_hi) | {int(i) * N1 + int(k) for k, i in zip(ks, E_hi[:, ks].argmax(axis=0))}
        lo_set = set(self._carry_lo) | {int(i) * N1 + int(k) for k, i in zip(ks, E_lo[:, ks].argmin(axis=0))}
        if self.speed_term:      # the fastest and slowest cases bind at the extremes of s
            for i in (int(np.argmax(s)), int(np.argmin(s))):
                hi_set.update(int(i) * N1 + int(k) for k in ks)
                lo_set.update(int(i) * N1 + int(k) for k in ks)
        tol = 1e-9 * scale
        for _ in range(self.MAX_ROUNDS):
            hi_idx, lo_idx = sorted(hi_set), sorted(lo_set)
            A, b = self._rows(G, L, E_hi, E_lo, hi_idx, lo_idx)
            self.solves += 1
            self.rows_ = A.shape[0]
            res = scipy.optimize.linprog(c, A_ub=A, b_ub=b, bounds=self.bounds, method="highs")
            if res.status != 0 or res.x is None or not np.all(np.isfinite(res.x)):
                return fail(str(res.message))
            x = res.x
            cw = x[:n] - x[n:2 * n]
            rw = np.maximum(x[2 * n:3 * n], 0.0)
            v_lo, v_hi = float(x[3 * n]), float(x[3 * n + 1])
            g_lo, g_hi = max(float(x[3 * n + 2]), 0.0), max(float(x[3 * n + 3]), 0.0)
            up = E_hi - (G @ cw + L @ rw + v_hi)[None, :] - s[:, None] * g_hi      # > 0: violated
            dn = (G @ cw - L @ rw + v_lo)[None, :] - s[:, None] * g_lo - E_lo
            new = []
            for viol, pool in ((up, hi_set), (dn, lo_set)):
                i_worst = viol.argmax(axis=0)                       # most violated case per instant
                v_worst = viol[i_worst, np.arange(N1)]
                ks_bad = [int(k) for k in np.argsort(v_worst)[::-1][:self.ADD_PER_ROUND] if v_worst[k] > tol]
                add = {int(i_worst[k]) * N1 + k for k in ks_bad} - pool
                pool.update(add)
                new.append(add)
            if not new[0] and not new[1]:
                break
        else:
            return fail("cutting planes did not converge")
        # keep the rows that bind, and their instants, for the next evaluation
        bind_hi = [j for j in hi_idx if abs(up.flat[j]) <= 1e-6 * scale]
        bind_lo = [j for j in lo_idx if abs(dn.flat[j]) <= 1e-6 * scale]
        self._carry_hi, self._carry_lo = set(bind_hi), set(bind_lo)
        self._active_k = np.unique(np.concatenate([np.mod(bind_hi + bind_lo, N1).astype(int), [0, N]]))
        W = Box(cw - rw, cw + rw)
        V = Interval(min(v_lo, v_hi), max(v_lo, v_hi))
        width = m * float(self.w @ (2.0 * (L @ rw) + (v_hi - v_lo))) + T * float(s.sum()) * (g_lo + g_hi)
        cost = width + 2.0 * float((rad @ self.w).sum())
        return InnerResult(cost, W, V, True, V_speed=SpeedTerm(g_lo, g_hi))


def inner_problem_cvxpy(cases: CaseSet, model, speed_term: bool = False):
    """The inner problem of eq. 12 written out in cvxpy, case by case and sample by sample: the
    readable statement that ``InnerLP`` solves fast. Returns (problem, variables, constant) with
    ``problem.value + constant`` equal to ``InnerLP.solve(model).cost`` plus the centre tie-break.
    ``speed_term``: also the slopes g_lo, g_hi of V in the closing speed (models/collision.py).

    Needs cvxpy (the ``test`` extra): the test suite solves it with cvxpy's own solvers to check
    ``InnerLP``; identification never calls it (HiGHS through scipy is 4-15x faster, see README).
    """
    import cvxpy as cp

    n, N, m = model.system().nstates, cases.n_steps, cases.m
    kern = PointKernel.build(model.system(), cases.dt, N)
    mid, rad = kern.many(cases.initial_states(n), cases.u)     # response to z(0) and u alone, (m, N+1)
    G, L = kern.Gamma, kern.Lambda                             # effect of W's centre and radius, (N+1, n)
    w = np.full(N + 1, cases.dt)
    w[0] = w[-1] = 0.5 * cases.dt                              # trapezoidal weights of ∫ dt [s]
    speed = model.closing_speed(cases.v_r0, cases.v_h0)        # |v_r0 - v_h0| per case [m/s]
    c, r = cp.Variable(n), cp.Variable(n, nonneg=True)         # W = [c - r, c + r]
    v_lo, v_hi = cp.Variable(), cp.Variable()                  # V = [v_lo, v_hi] at closing speed 0
    g_lo, g_hi = cp.Variable(nonneg=True), cp.Variable(nonneg=True)   # N·s/m: V(s) = [v_lo - g_lo s, v_hi + g_hi s]
    hi = [mid[i] + rad[i] + G @ c + L @ r + v_hi + speed[i] * g_hi for i in range(m)]   # F^(i)(t_k) = [lo_ik, hi_ik]
    lo = [mid[i] - rad[i] + G @ c - L @ r + v_lo - speed[i] * g_lo for i in range(m)]
    contain = [cons for i in range(m) for cons in (lo[i] <= cases.f[i], cases.f[i] <= hi[i])]   # (12b)
    contain.append(v_lo <= v_hi)
    if not speed_term:
        contain += [g_lo == 0, g_hi == 0]
    width = sum(w @ (hi[i] - lo[i]) for i in range(m))                                          # (12a)
    tie = InnerLP.CENTRE_TIE * m * w.sum() * np.abs(G).max(axis=0)
    problem = cp.Problem(cp.Minimize(width + tie @ cp.abs(c)), contain)
    return problem, {"c": c, "r": r, "v_lo": v_lo, "v_hi": v_hi, "g_lo": g_lo, "g_hi": g_hi}, 0.0


def scenario_epsilon(n_cases: int, d: int, beta: float) -> float:
    """Smallest eps with P[binomial(n_cases, eps) <= d-1] <= beta (Campi & Garatti 2008)."""
    if n_cases <= d:
        return 1.0
    f = lambda eps: scipy.stats.binom.cdf(d - 1, n_cases, eps) - beta  # noqa: E731
    if f(1e-12) <= 0:
        return 0.0
    return float(scipy.optimize.brentq(f, 1e-12, 1.0 - 1e-12, xtol=1e-10))


@dataclass
class ConformantIdentification:
    """Estimator in the scikit-learn style: parameters in the constructor, ``fit`` returns self,
    learned values end in ``_``."""

    kind: str
    seed: int = 0
    popsize: int = 8
    maxiter: int = 30
    local_maxfev: int = 150
    folds: int = FOLDS_DEFAULT
    beta: float = SCENARIO_BETA_DEFAULT
    bounds: dict = field(default_factory=lambda: dict(BOUNDS))
    coverage: float | None = None      # None: the plain fit of eq. 12; else SplitConformal(coverage)
    speed_term: bool = False           # also fit V_speed (models/collision.py); False: the paper's class
    confidence: float | None = None    # with coverage: training-conditional calibration (SplitConformal)
    contact: str = "kelvin"            # contact class (models/collision.py): "kelvin" (the paper's) or "zener"
    calibration: str = "split"         # with coverage: "split" or "cross-fit" (both SplitConformal)
    scale: str | None = None           # score scale: "constant" or "speed" (SpeedScale); None: DEFAULT_SCALE

    def __post_init__(self) -> None:
        if self.contact not in CONTACTS:
            raise InputError(f"{{option}} must be one of {', '.join(CONTACTS)}, got {self.contact!r}", option="contact")
        if self.calibration not in CALIBRATIONS:
            raise InputError(f"{{option}} must be one of {', '.join(CALIBRATIONS)}, got {self.calibration!r}",
                             option="calibration")
        if self.scale is None:
            self.scale = DEFAULT_SCALE[self.calibration].get(self.kind, "constant") if self.speed_term else "constant"
        self._scale: str = self.scale
        if self.scale not in SCALES:
            raise InputError(f"{{option}} must be one of {', '.join(SCALES)}, got {self.scale!r}", option="scale")
        if self.scale in ("speed", "fitted") and not self.speed_term:
            raise InputError("{option} 'speed' widens V_speed, which needs the speed term", option="scale")

    @property
    def param_names_(self) -> tuple[str, ...]:
        return param_names(self.kind, self.contact)

    def _x_to_params(self, x) -> dict:
        return {name: float(10.0 ** v) for name, v in zip(self.param_names_, x)}

    def _objective(self, lp: InnerLP, cases: CaseSet):
        def J(x):
            self.n_evaluations_ += 1
            if self._progress is not None:
                self._progress(self.n_evaluations_, self._stage)
            params = self._x_to_params(x)
            if "k_s" in params and params["d_h"] / params["k_s"] < MIN_RELAXATION_S:
                return BIG
            try:
                model = make_model(self.kind, cases.robot, params, Box.zeros(lp.n), Interval(0, 0), cases.t[-1])
            except InputError:
                return BIG
            return lp.solve(model).cost
        return J

    def _search(self, cases: CaseSet, x0=None, maxfev: int | None = None):
        lp = InnerLP(cases, self.speed_term, self.contact)
        J = self._objective(lp, cases)
        lb = [math.log10(self.bounds[p][0]) for p in self.param_names_]
        ub = [math.log10(self.bounds[p][1]) for p in self.param_names_]
        if x0 is None:
            self._stage = "global search"
            de = scipy.optimize.differential_evolution(
                J, list(zip(lb, ub)), seed=self.seed, popsize=self.popsize, maxiter=self.maxiter,
                tol=1e-6, polish=False, init="sobol", updating="immediate")
            x0 = de.x
        self._stage = "local search" if self._stage == "global search" else self._stage
        nm = scipy.optimize.minimize(J, x0, method="Nelder-Mead",
                                     options={"maxfev": maxfev or self.local_maxfev, "xatol": 1e-4, "fatol": 1e-9})
        x = np.clip(nm.x if nm.fun <= J(x0) else x0, lb, ub)
        params = self._x_to_params(x)
        model = make_model(self.kind, cases.robot, params, Box.zeros(lp.n), Interval(0, 0), cases.t[-1])
        inner = lp.solve(model)
        self.n_inner_solves_ += lp.solves
        if not inner.ok:
            raise VerificationError(f"{self.kind}: the inner LP failed at the optimum ({inner.message})")
        final = make_model(self.kind, cases.robot, params, inner.W, inner.V, cases.t[-1], inner.V_speed)
        final = self._make_conformant(final, cases)
        return x, params, inner, final

    @staticmethod
    def _make_conformant(model, cases: CaseSet):
        """Absorb solver tolerances: widen V by any residual violation, then re-check."""
        chk = conformance.check(model, cases)
        if not np.all(chk.conformant):
            scale = 1.0 + float(np.max(np.abs(cases.f)))
            over = float(np.max(np.where(np.isfinite(chk.hi), cases.f - chk.hi, np.inf)))
            under = float(np.max(np.where(np.isfinite(chk.lo), chk.lo - cases.f, np.inf)))
            if max(over, under) > 1e-5 * scale:
                raise VerificationError(f"{cases.kind}: identified model misses the data by "
                                        f"{max(over, under):.3g} N (solver failure)")
            eps = 1e-9 * scale
            V = Interval(model.V.lo - max(under, 0.0) - eps, model.V.hi + max(over, 0.0) + eps)
            model = make_model(cases.kind, cases.robot, _params_of(model), model.W, V, model.horizon_s, model.V_speed)
            if not np.all(conformance.check(model, cases).conformant):
                raise VerificationError(f"{cases.kind}: could not make the model conformant")
        return model

    def fit(self, cases: CaseSet, progress=None) -> ConformantIdentification:
        """``progress(n_evaluations, stage)`` is called at every outer evaluation, if given.

        BLAS runs on one thread meanwhile: every matrix here is small (at most a few hundred rows by
        2n), where a multi-threaded BLAS only spins its threads; on a loaded 2-core machine that took
        two thirds of identify's CPU time (40 unconstrained cases with 5-fold CV: 61 s CPU, 20 s on
        one thread, same result), mostly in the matrix exponential of every outer evaluation."""
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(cases, progress)

    def _fit(self, cases: CaseSet, progress) -> ConformantIdentification:
        if cases.kind != self.kind:
            raise ValueError("cases of another kind")
        minimum = max(3, self.folds)
        if cases.m < minimum:
            raise InputError(f"{self.kind}: {cases.m} case(s) are too few to identify "
                             f"(need at least {minimum}" + (f" for {self.folds}-fold cross-validation" if self.folds > 1 else "") + ")")
        t0 = time.perf_counter()
        self.n_evaluations_ = 0
        self.n_inner_solves_ = 0
        self._progress = progress
        self.calibration_: SplitConformal | None = None
        if self.coverage is not None:
            # the fit part's global search first; the plain fit on all cases then starts from its
            # optimum (Nelder–Mead only), so calibrating costs about one global search more, not two
            cross = self.calibration == "cross-fit"
            self.calibration_ = SplitConformal(self.coverage, self.confidence, scale=self._scale,
                                               split_by="source" if cross else "case", cross_fit=cross).fit(self, cases)
            self._stage = "plain fit on all cases"
            x, _, _, model = self._search(cases, x0=self.calibration_.x_fit_)
        else:
            self._stage = "global search"
            x, _, _, model = self._search(cases)
        self.plain_model_ = model
        self.plain_cost_ = InnerLP(cases, self.speed_term, self.contact).solve(model).cost
        self.n_cases_, self.n_samples_ = cases.m, int(cases.f.size)
        self.validity_ = validity_of(cases)
        if self.calibration_ is not None:
            model = self.calibration_.model_
        self.params_, self.model_ = _params_of(model), model
        self.W_, self.V_ = model.W, model.V
        self.cost_ = self.plain_cost_ if self.calibration_ is None else width_cost(model, cases)
        # cross-validation
        self.cv_conformant_share_, self.cv_worst_violation_N_ = None, None
        if self.folds >= 2:
            order = np.random.default_rng(self.seed).permutation(cases.m)
            self.cv_scores_up_N_, self.cv_scores_down_N_ = np.zeros(cases.m), np.zeros(cases.m)
            for j, fold in enumerate(np.array_split(order, self.folds)):
                self._stage = f"cross-validation fold {j + 1}/{self.folds}"
                train = np.setdiff1d(order, fold)
                _, _, _, m_fold = self._search(cases.subset(train), x0=x)
                self.cv_scores_up_N_[fold], self.cv_scores_down_N_[fold] = side_scores(m_fold, cases.subset(fold))
            worst = np.maximum(self.cv_scores_up_N_, self.cv_scores_down_N_)
            self.cv_conformant_share_ = float(np.mean(worst == 0.0))
            self.cv_worst_violation_N_ = float(worst.max())
        d = 2 * n_states(self.kind, self.contact) + 2 + (2 if self.speed_term else 0)
        self.scenario_d_ = d
        self.scenario_epsilon_ = scenario_epsilon(cases.m, d, self.beta)
        self.seconds_ = time.perf_counter() - t0
        self._progress = None
        return self

    @property
    def guaranteed_coverage_(self) -> float | None:
        """Finite-sample lower bound on the chance that a new exchangeable case conforms (None: plain fit)."""
        return None if self.calibration_ is None else self.calibration_.guaranteed_coverage_

    def generalisation_share_(self) -> float | None:
        """The share that decides whether the model generalises: the guarantee when calibrated,
        else the cross-validated share of held-out cases inside."""
        g = self.guaranteed_coverage_
        return g if g is not None else self.cv_conformant_share_

    def fit_record(self, cases: CaseSet) -> dict:
        T = float(cases.t[-1])
        plain = {"description": "paper eq. 12 on all training cases: every training case conforms",
                 "params": _params_of(self.plain_model_), "W": _box_dict(self.plain_model_.W),
                 "V": {"lo": self.plain_model_.V.lo, "hi": self.plain_model_.V.hi},
                 "V_speed": _speed_dict(self.plain_model_),
                 "cost": self.plain_cost_, "mean_width_N": self.plain_cost_ / (cases.m * T)}
        rec = {"sets_in_force": "in_sample" if self.calibration_ is None else "calibrated",
               "in_sample": plain,
               "calibrated": None if self.calibration_ is None else self.calibration_.record(cases),
               "coverage_target": self.coverage,
               "guaranteed_coverage": self.guaranteed_coverage_,
               "guarantee": (self.calibration_.guarantee_text() if self.calibration_ is not None else
                             "none: the plain fit contains its training cases only; see cv_conformant_share "
                             "and scenario_epsilon for estimates of its behaviour on new cases"),
               "assumptions": (self.calibration_.ASSUMPTIONS if self.calibration_ is not None else []),
               "calibration": None if self.calibration_ is None else self.calibration,
               "mean_width_N": self.cost_ / (cases.m * T),
               "speed_term": self.speed_term, "contact": self.contact}
        return {**rec, "cost": self.cost_, "cost_units": "N*s", "n_cases": self.n_cases_, "n_samples": self.n_samples_,
                "dt": cases.dt, "solver": "HiGHS LP (scipy.optimize.linprog) inside differential evolution + Nelder-Mead",
                "seconds": round(self.seconds_, 3), "outer_evaluations": self.n_evaluations_,
                "inner_solves": self.n_inner_solves_, "folds": self.folds,
                "cv_conformant_share": self.cv_conformant_share_, "cv_worst_violation_N": self.cv_worst_violation_N_,
                "scenario_epsilon": self.scenario_epsilon_, "scenario_beta": self.beta,
                "scenario_decision_variables": self.scenario_d_, "seed": self.seed,
                # which cases trained it, so conform-check can tell a new case from a training case
                "training": training_record(cases)}


def width_cost(model, cases: CaseSet, chk: conformance.Conformance | None = None) -> float:
    """Eq. 12a for a given model: summed integral of the reachable force sets' widths over the
    horizon of every case [N·s] (trapezoidal, as the inner LP)."""
    chk = chk or conformance.check(model, cases)
    w = np.full(cases.t.size, cases.dt)
    w[0] = w[-1] = 0.5 * cases.dt
    return float(((chk.hi - chk.lo) @ w).sum())


def side_scores(model, cases: CaseSet, kernel: PointKernel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per case: how far the measurement rises above (s⁺) and falls below (s⁻) its set [N], 0 inside."""
    chk = conformance.check(model, cases, kernel)
    up = np.where(np.isfinite(chk.hi), cases.f - chk.hi, np.inf).max(axis=1)
    dn = np.where(np.isfinite(chk.lo), chk.lo - cases.f, np.inf).max(axis=1)
    return np.maximum(up, 0.0), np.maximum(dn, 0.0)


def validity_of(cases: CaseSet) -> Validity:
    """The training domain: v_r0 and v_h0 at the onset, u over the horizon (SI units)."""
    rng = lambda a: (float(np.min(a)), float(np.max(a)))  # noqa: E731
    return Validity(cases.m, rng(cases.v_r0), rng(cases.u),
                    rng(cases.v_h0) if cases.kind == "unconstrained" else None)


def _box_dict(b: Box) -> dict:
    return {"lo": b.lo.tolist(), "hi": b.hi.tolist()}


CALIBRATIONS = ("cross-fit", "split")
SCALES = ("constant", "speed", "fitted")
#: s_ref/s_mean factors the fitted score scale chooses from (SpeedScale.fitted), first the speed scale's
#: own 1; inf is the constant scale. A fixed grid of octaves around the mean speed, not adjusted to any
#: development or benchmark draw (which pick among the scales, docs/identification.md)
FITTED_SCALE_FACTORS = (1.0, 0.5, 2.0, 0.25, 4.0, math.inf)
#: score scale with the speed term, per calibration and kind. split: chosen by the benchmark draws of
#: tests/benchmarks/test_bench_identify_draws.py two rounds before (paper's contact class; constrained 5 of
#: 6 draws at >= 95 % against 3 of 6 with the additive δ; unconstrained no gain). cross-fit: chosen on the
#: development draws (NMRF_BENCH_DEVELOPMENT=1, 8 per kind, other seeds than the benchmark's) with the
#: Zener class that identify fits by default, by a rule fixed before they ran (most draws at >= 95 %, then
#: the least mean width): unconstrained the fitted scale (6 of 8 draws, 76.9 N; the speed score 6 of 8 at
#: 78.0 N, the additive δ 4 of 8), constrained the additive δ (8 of 8, 85.4 N; speed score 7 of 8 at
#: 81.0 N); docs/identification.md, "Coverage per training draw"
DEFAULT_SCALE = {"split": {"unconstrained": "constant", "constrained": "speed"},
                 "cross-fit": {"unconstrained": "fitted", "constrained": "constant"}}


def closing_speeds(cases: CaseSet) -> np.ndarray:
    """s_i [m/s] per case, as the speed term reads it (models/collision.py)."""
    model_cls = UnconstrainedCollision if cases.kind == "unconstrained" else ConstrainedCollision
    return model_cls.closing_speed(cases.v_r0, cases.v_h0)


@dataclass(frozen=True)
class SpeedScale:
    """The scale σ(s) = 1 + s/s_ref (dimensionless) that normalises a case's calibration score, s its
    closing speed [m/s] and s_ref [m/s] the mean closing speed of the cases the model was fitted on.

    Why: held-out misses are largest at fast strikes (the model's onset jump d_h·s grows with s, the
    measured rise does not follow it), so one additive δ sized by the fastest misses widens the slow
    approaches for nothing, and one sized by the many slow cases misses the fast ones. Dividing the
    score by σ(s) and widening by δ·σ(s) puts the margin where the misses are. The floor σ(0) = 1
    (half the scale at the mean speed) keeps a margin at slow approach, where the constrained fits
    carry almost no V. σ is affine in s, so the widened sets stay in the model class: δ·σ(s) is δ
    on V and δ/s_ref on V_speed. s_ref = inf is the constant scale σ = 1 (today's additive δ).
    The form is fixed in advance (not fitted to scores), so exchangeability is untouched.

    ``fitted`` (``scale="fitted"``) picks s_ref instead from ``FITTED_SCALE_FACTORS`` times the fit part's
    mean closing speed, by the fit part's own held-out refit scores: how steeply the misses grow with the
    speed differs between fits (a Zener fit has no onset jump, a Kelvin fit does), and a fixed 1 + s/s_mean
    is too steep for some and too flat for others. The calibration cases take no part in the choice, so
    they stay exchangeable with a new case and every guarantee below holds as stated (the score is a
    function of the fit part, as in locally weighted split conformal, Lei et al. 2018, Sec. 5.2).
    """

    s_ref_mps: float = math.inf
    #: the fit part's mean closing speed [m/s] that ``fitted`` scaled by a factor; None: not fitted
    fitted_from_mps: float | None = None

    @classmethod
    def of(cls, kind: str, cases: CaseSet) -> SpeedScale:
        """``kind`` "speed": s_ref from ``cases`` (those the model is fitted on); "constant": σ = 1."""
        return cls.from_speeds(kind, closing_speeds(cases))

    @classmethod
    def from_speeds(cls, kind: str, speeds_mps) -> SpeedScale:
        if kind == "constant":
            return cls()
        s_mean = float(np.mean(np.abs(np.asarray(speeds_mps, dtype=float))))
        return cls(s_mean) if np.isfinite(s_mean) and s_mean > 0.0 else cls()

    @classmethod
    def fitted(cls, speeds_mps, heldout, shape) -> SpeedScale:
        """The scale ``1 + s/(f·s_mean)``, f from ``FITTED_SCALE_FACTORS`` (inf: constant), s_mean the mean
        of ``speeds_mps`` (the fit part's cases), whose widening covers every held-out score
        ``heldout`` = (s⁺, s⁻, s) of the fit part's refits at the least mean width over those speeds:
        δ_F(f)·mean σ_f(s), δ_F(f) the largest held-out score over σ_f. Ties (e.g. no held-out miss)
        keep the earlier factor, so f = 1 (the speed scale) unless another is strictly narrower."""
        ref = cls.from_speeds("speed", speeds_mps).s_ref_mps
        if not math.isfinite(ref):
            return cls()
        speeds = np.abs(np.asarray(speeds_mps, dtype=float))
        best: tuple[float, SpeedScale] | None = None
        for f in FITTED_SCALE_FACTORS:
            sc = cls(ref * f, ref)
            s_up, s_dn, s_held = heldout
            need = float(np.max(normalised_scores(s_up, s_dn, s_held, shape, sc), initial=0.0)) * float(np.mean(sc(speeds)))
            if best is None or need < best[0] * (1.0 - 1e-9):
                best = (need, sc)
        assert best is not None
        return best[1]

    @property
    def slope_per_mps(self) -> float:
        return 0.0 if not math.isfinite(self.s_ref_mps) else 1.0 / self.s_ref_mps

    def __call__(self, s_mps) -> np.ndarray:
        return 1.0 + np.abs(np.asarray(s_mps, dtype=float)) * self.slope_per_mps

    def to_dict(self) -> dict:
        d: dict[str, object] = {"form": "sigma(s) = 1 + s/s_ref" if math.isfinite(self.s_ref_mps) else "sigma = 1 (constant)",
             "s_ref_mps": self.s_ref_mps if math.isfinite(self.s_ref_mps) else None}
        if self.fitted_from_mps is not None:
            d["fitted"] = {"fit_part_mean_closing_speed_mps": self.fitted_from_mps,
                           "factors": [f if math.isfinite(f) else None for f in FITTED_SCALE_FACTORS],
                           "rule": "s_ref = factor x the fit part's mean closing speed (null: constant), the factor "
                                   "whose widening covers every held-out score of the fit part's refits at the least "
                                   "mean width; the calibration cases take no part"}
        return d


def normalised_scores(s_up: np.ndarray, s_dn: np.ndarray, speeds: np.ndarray, shape, scale: SpeedScale) -> np.ndarray:
    """max(s⁺/(a⁺σ(s)), s⁻/(a⁻σ(s))) per case [N at σ = 1]: the case conforms to the model widened by
    ``widen(model, δ, shape, scale)`` exactly when its score is at most δ."""
    sig = scale(speeds)
    return np.maximum(s_up / (shape[0] * sig), s_dn / (shape[1] * sig))


def widen(model, delta: float, shape, scale: SpeedScale, V: Interval | None = None, V_speed: SpeedTerm | None = None):
    """``model`` (or its parameters and W with the given V and V_speed) with the set at closing speed s
    widened by a⁻·δ·σ(s) below and a⁺·δ·σ(s) above: δ on V, δ/s_ref on V_speed."""
    a_up, a_dn = shape
    V = V if V is not None else model.V
    g = V_speed if V_speed is not None else model.V_speed
    k = scale.slope_per_mps
    return make_model(model.kind, model.robot, _params_of(model), model.W,
                      Interval(V.lo - a_dn * delta, V.hi + a_up * delta), model.horizon_s,
                      SpeedTerm(g.lo + a_dn * delta * k, g.hi + a_up * delta * k))


def _shape_of(up_max: float, dn_max: float, min_shape: float) -> tuple[float, float]:
    """a⁺, a⁻ with a⁺ + a⁻ = 2 in proportion to the largest held-out misses above and below, each at
    least about ``min_shape``; 1/1 without misses."""
    if not (np.isfinite(up_max) and np.isfinite(dn_max)) or up_max + dn_max <= 0.0:
        return 1.0, 1.0
    a_up = max(min_shape, 2.0 * up_max / (up_max + dn_max))
    a_dn = max(min_shape, 2.0 * dn_max / (up_max + dn_max))
    return 2.0 * a_up / (a_up + a_dn), 2.0 * a_dn / (a_up + a_dn)


@dataclass
class SplitConformal:
    """Split conformal calibration of V to a target coverage (see the module doc).

    ``fit(identification, cases)`` uses the identification's search settings (seed, popsize, ...)
    for the fit on the fit part, and returns self with ``model_`` (the calibrated sets in force),
    ``delta_N_``, ``shape_``, ``rank_``, ``guaranteed_coverage_`` and the split.
    """

    coverage: float
    confidence: float | None = None      # None: marginal guarantee; else training-conditional (below)
    calibration_share: float = 0.5
    shape_folds: int = 4
    min_shape: float = 0.1
    scale: str = "constant"              # "speed"/"fitted": scores normalised by SpeedScale of the fit part
    split_by: str = "case"               # "source": calibrate on recordings the fit part has not seen
    cross_fit: bool = False              # δ also covers every held-out score of the fit part's refits
    refit_maxfev: int | None = None      # outer evaluations per fold refit; None: a quarter of local_maxfev

    ASSUMPTIONS: ClassVar[list[str]] = [
        "the calibration cases and the new case are exchangeable (e.g. independent draws from one experiment "
        "distribution: same robot and controller, subjects, speeds, inputs, sensor chain and ingest settings)",
        "the guarantee is marginal: over the draw of the calibration cases and the new case together, not for "
        "every calibration draw",
        "a case conforms when every ingested force sample lies in the time-point reachable force set at its "
        "instant, from its measured onset velocities and recorded input (nmrf conform-check)",
        "it does not extend to conditions outside the training domain (section 'validity')",
    ]

    def __post_init__(self):
        if not (0.0 < self.coverage < 1.0):
            raise InputError(f"{{option}} must lie in (0, 1), got {self.coverage:g}", option="coverage")
        if self.confidence is not None and not (0.0 < self.confidence < 1.0):
            raise InputError(f"{{option}} must lie in (0, 1), got {self.confidence:g}", option="confidence")

    @property
    def alpha(self) -> float:
        return 1.0 - self.coverage

    def n_calibration(self, n: int) -> int:
        """Calibration cases out of n: half, and at least ⌈1/α⌉ − 1 (the fewest with which k ≤ n_c;
        with a confidence c, the fewest with (1 − α)^n_c ≤ 1 − c), leaving at least max(3, n/3)
        cases to fit on."""
        need = math.ceil(1.0 / self.alpha - 1e-9) - 1
        if self.confidence is not None:
            need = max(need, math.ceil(math.log1p(-self.confidence) / math.log1p(-self.alpha) - 1e-9))
        keep = max(3, math.ceil(n / 3))
        return max(1, min(max(need, int(round(self.calibration_share * n))), n - keep))

    def rank(self, n_cal: int) -> int:
        """k: the order statistic of the calibration scores that sets δ. Marginal: ⌈(n_c + 1)(1 − α)⌉.
        With a confidence c: the smallest k, not below the marginal one, whose coverage, Beta(k, n_c + 1 − k)
        distributed over the calibration draw, is at least 1 − α with probability c (at most n_c)."""
        marginal = min(n_cal, math.ceil((n_cal + 1) * self.coverage - 1e-9))
        if self.confidence is None:
            return marginal
        # never below the marginal rank: a confidence under about 1/2 would otherwise pick a smaller k
        # and silently trade the marginal guarantee k/(n_c + 1) >= 1 - α away (C = 0.01, n_c = 20: k = 17, 0.81)
        for k in range(marginal, n_cal + 1):
            if self.confidence_of(k, n_cal) >= self.confidence:
                return k
        return n_cal

    def confidence_of(self, k: int, n_cal: int) -> float:
        """P(coverage >= 1 − α) over the calibration draw when δ is the k-th of n_c scores:
        1 − Beta(k, n_c + 1 − k).cdf(1 − α) (Vovk 2012; exact for continuous scores, conservative with ties)."""
        return float(scipy.stats.beta.sf(self.coverage, k, n_cal + 1 - k))

    def split_order(self, cases: CaseSet, seed: int) -> np.ndarray:
        """The cases in the order the split takes them (the first n_c calibrate). ``split_by`` "case": a
        seeded permutation. "source": whole recordings first, in a seeded order of the recordings (cases
        of one recording in a seeded order), so the calibration cases come from recordings the fit part
        has not seen, up to the one recording the split cuts."""
        rng = np.random.default_rng(seed)
        case_order = rng.permutation(cases.m)
        if self.split_by == "case":
            return case_order
        names = sorted(set(cases.sources))
        rank = dict(zip(names, rng.permutation(len(names))))
        pos = np.empty(cases.m, int)
        pos[case_order] = np.arange(cases.m)
        return np.array(sorted(range(cases.m), key=lambda i: (rank[cases.sources[i]], pos[i])))

    def fit(self, ident: ConformantIdentification, cases: CaseSet) -> SplitConformal:
        n = cases.m
        n_cal = self.n_calibration(n)
        if n - n_cal < 3 or n_cal < 1:
            raise InputError(f"{cases.kind}: {n} case(s) are too few to calibrate (need at least 4; the plain fit needs 3)")
        order = self.split_order(cases, ident.seed + 1)
        cal, fit = np.sort(order[:n_cal]), np.sort(order[n_cal:])
        F, C = cases.subset(fit), cases.subset(cal)
        # the fit part alone: eq. 12, then its own folds for the shape of the inflation
        x_f, _, _, model_f = ident._search(F)
        up, dn, held = [], [], []
        folds = min(self.shape_folds, F.m)
        for j, fold in enumerate(np.array_split(np.random.default_rng(ident.seed + 2).permutation(F.m), folds)):
            ident._stage = f"calibration: shape refit {j + 1}/{folds}"
            # a short local refit: the shape needs the size of held-out misses, not a polished optimum
            _, _, _, m_k = ident._search(F.subset(np.setdiff1d(np.arange(F.m), fold)), x0=x_f,
                                         maxfev=self.refit_maxfev or max(20, ident.local_maxfev // 4))
            a, b = side_scores(m_k, F.subset(fold))
            up.append(a)
            dn.append(b)
            held.append(fold)
        up_max, dn_max = float(np.max(np.concatenate(up))), float(np.max(np.concatenate(dn)))
        a_up, a_dn = _shape_of(up_max, dn_max, self.min_shape)
        # held-out scores of the fit part's cases, each from a refit (parameters, W and V) without its fold
        self.fit_part_heldout_ = (np.concatenate(up), np.concatenate(dn), closing_speeds(F)[np.concatenate(held)])
        self.scale_ = (SpeedScale.fitted(closing_speeds(F), self.fit_part_heldout_, (a_up, a_dn))
                       if self.scale == "fitted" else SpeedScale.of(self.scale, F))
        self.fit_part_scores_N_ = normalised_scores(*self.fit_part_heldout_, (a_up, a_dn), self.scale_)
        self.fit_part_floor_N_ = float(np.max(self.fit_part_scores_N_)) if self.cross_fit else 0.0
        self.model_, delta, k, scores = self.calibrate(model_f, C, (a_up, a_dn), scale=self.scale_,
                                                       floor=self.fit_part_floor_N_)
        self.fit_model_, self.x_fit_ = model_f, x_f
        self.fit_ids_ = [cases.case_ids[i] for i in fit]
        self.calibration_ids_ = [cases.case_ids[i] for i in cal]
        # recordings the calibration cases come from that the fit part has not seen (0: one recording only)
        fit_sources = {cases.sources[i] for i in fit}
        self.unseen_recordings_ = (len({cases.sources[i] for i in cal} - fit_sources)
                                   if self.split_by == "source" else 0)
        self.scores_N_ = scores
        self.shape_ = (a_up, a_dn)
        self.delta_N_ = delta
        self.n_fit_, self.n_calibration_, self.rank_ = F.m, n_cal, k
        self.guaranteed_coverage_ = k / (n_cal + 1)
        self.achieved_confidence_ = self.confidence_of(k, n_cal) if self.confidence is not None else None
        self.calibration_conformant_share_ = float(np.mean(scores <= delta))
        return self

    def calibrate(self, model, C: CaseSet, shape=(1.0, 1.0), kernel: PointKernel | None = None,
                  scale: SpeedScale | None = None, floor: float = 0.0):
        """(calibrated model, δ [N], k, scores [N]): the set of ``model`` widened by the k-th smallest score
        of the calibration cases C, or by ``floor`` if larger (times σ(s) with a ``scale``; default constant);
        ``model`` must not have seen C. ``kernel``: the model's, if at hand. A floor only widens the split
        conformal set, so its guarantee holds as it is."""
        scale = scale or SpeedScale()
        s_up, s_dn = side_scores(model, C, kernel)
        scores = normalised_scores(s_up, s_dn, closing_speeds(C), shape, scale)
        if not np.all(np.isfinite(scores)):
            raise VerificationError(f"{C.kind}: non-finite reachable sets on calibration cases")
        k = self.rank(C.m)
        delta = max(float(np.sort(scores)[k - 1]), float(floor))
        delta += 1e-9 * (1.0 + float(np.max(np.abs(C.f))))      # a score equal to δ still conforms after rounding
        return widen(model, delta, shape, scale), delta, k, scores

    def guarantee_text(self) -> str:
        text = (f"P(a new case conforms) >= {self.guaranteed_coverage_:.4f} = {self.rank_}/({self.n_calibration_}+1) "
                f"(target {self.coverage:g}) for a case exchangeable with the {self.n_calibration_} calibration cases; "
                "split conformal calibration of V (Vovk, Gammerman & Shafer 2005; Lei et al. 2018), marginal over "
                "the calibration draw")
        if self.cross_fit:
            text += ((f"; the calibration cases come from {self.unseen_recordings_} recording(s) the fit part has "
                      "not seen (and at most one recording the split cuts)" if self.unseen_recordings_ else
                      "; the cases come from one recording, so the calibration cases are a random part of it")
                     + f", and delta is at least every held-out score of the fit part's "
                     f"{self.shape_folds}-fold refits, so every training case is covered by a model that did not see it "
                     "(this only widens the split conformal set: the bound stays k/(n_c+1), it does not grow)")
        if self.scale_.fitted_from_mps is not None:
            text += ("; the score scale " + (f"1 + s/{self.scale_.s_ref_mps:.3g} m/s" if self.scale_.slope_per_mps > 0.0
                                               else "1 (constant)")
                     + " was chosen on the fit part's held-out refit scores alone, so the calibration cases stay "
                     "exchangeable with a new case and the bound holds as stated")
        if self.achieved_confidence_ is not None:
            text += (f"; and, over the calibration draw, P(this model's coverage >= {self.coverage:g}) >= "
                     f"{self.achieved_confidence_:.4f} (asked {self.confidence:g}; training-conditional, "
                     f"k = {self.rank_} of {self.n_calibration_})")
        return text

    def summary_text(self) -> str:
        """The summary line's account of the calibration (cli/identify.py)."""
        if self.cross_fit:
            where = (f" ({self.unseen_recordings_} recording(s) the fit part has not seen)" if self.unseen_recordings_
                     else " (one recording: a random part)")
            return (f"cross-fit split conformal, {self.n_calibration_} calibration cases{where} and "
                    f"{self.n_fit_} held-out fit-part cases, " + _widening_text(self.delta_N_, self.shape_, self.scale_))
        return (f"split conformal, {self.n_calibration_} calibration cases, "
                + _widening_text(self.delta_N_, self.shape_, self.scale_))

    @property
    def short_of_confidence(self) -> bool:
        if self.achieved_confidence_ is None or self.confidence is None:
            return False
        return self.achieved_confidence_ < self.confidence - 1e-12

    def record(self, cases: CaseSet) -> dict:
        T = float(cases.t[-1])
        cost = width_cost(self.model_, cases)
        fit_cost = width_cost(self.fit_model_, cases)
        method = "split conformal: eq. 12 on the fit part, V widened by the k-th smallest calibration score"
        if self.cross_fit:
            method += (" or by the largest held-out score of the fit part's fold refits, if larger; calibration cases "
                       "from recordings the fit part has not seen")
        return {"method": method,
                "calibration": "cross-fit" if self.cross_fit else "split",
                "split_by": self.split_by, "calibration_recordings_unseen_by_fit": self.unseen_recordings_,
                "fit_part_heldout_scores_N": sorted(float(v) for v in self.fit_part_scores_N_),
                "delta_floor_from_fit_part_N": self.fit_part_floor_N_,
                "coverage_target": self.coverage, "guaranteed_coverage": self.guaranteed_coverage_,
                "confidence_target": self.confidence, "achieved_confidence": self.achieved_confidence_,
                "n_fit": self.n_fit_, "n_calibration": self.n_calibration_, "rank_k": self.rank_,
                "delta_N": self.delta_N_, "shape_up": self.shape_[0], "shape_down": self.shape_[1],
                "score_scale": self.scale_.to_dict(),
                **_widening_dict(self.delta_N_, self.shape_, self.scale_),
                "calibration_scores_N": sorted(float(v) for v in self.scores_N_),
                "fit_part": {"params": _params_of(self.fit_model_), "W": _box_dict(self.fit_model_.W),
                             "V": {"lo": self.fit_model_.V.lo, "hi": self.fit_model_.V.hi},
                             "V_speed": _speed_dict(self.fit_model_),
                             "cost_on_all_cases": fit_cost, "mean_width_N": fit_cost / (cases.m * T)},
                "params": _params_of(self.model_), "W": _box_dict(self.model_.W),
                "V": {"lo": self.model_.V.lo, "hi": self.model_.V.hi},
                "V_speed": _speed_dict(self.model_),
                "cost": cost, "mean_width_N": cost / (cases.m * T),
                "fit_case_ids": self.fit_ids_, "calibration_case_ids": self.calibration_ids_}


def _widening_dict(delta: float, shape, scale: SpeedScale) -> dict:
    a_up, a_dn = shape
    k = scale.slope_per_mps
    return {"V_widening_N": {"lo": -a_dn * delta, "hi": a_up * delta},
            "V_speed_widening_Nspm": {"lo": a_dn * delta * k, "hi": a_up * delta * k}}


def _widening_text(delta: float, shape, scale: SpeedScale) -> str:
    a_up, a_dn = shape
    text = f"V widened by -{a_dn * delta:.2f}/+{a_up * delta:.2f} N"
    if scale.slope_per_mps > 0.0:
        k = scale.slope_per_mps
        text += (f" and V_speed by {a_dn * delta * k:.1f}/{a_up * delta * k:.1f} N·s/m (score scale 1 + s/{scale.s_ref_mps:.2f} m/s"
                 + (", fitted on the fit part)" if scale.fitted_from_mps is not None else ")"))
    elif scale.fitted_from_mps is not None:
        text += " (score scale fitted on the fit part: constant)"
    return text


def _speed_dict(model) -> dict:
    return {"lo": model.V_speed.lo, "hi": model.V_speed.hi, "units": "N*s/m"}


def _params_of(model) -> dict:
    return {name: float(getattr(model, name)) for name in model.params}


# ---------------------------------------------------------------- the kinds side by side
def fit_kinds(jobs: dict[str, tuple[ConformantIdentification, CaseSet]], progress=None,
              parallel: bool | None = None) -> dict[str, ConformantIdentification]:
    """Fit every kind's estimator on its cases; returns the fitted estimators by kind.

    The kinds are independent problems (their own parameters, sets and seeds), and each fit is
    single-threaded, so with more than one kind and more than one core they run in separate processes
    at once: on two cores identify takes the longer fit's time, not the sum. The result is the same
    either way (each fit is deterministic from its seed; tests/test_identify.py compares them).

    ``progress(kind, n_evaluations, stage)`` is called as each fit advances. ``parallel``: None
    decides by the kinds and the cores (or the environment's ``NMRF_PROCESSES``, for a caller that
    already keeps the cores busy, as the test suite's workers do). A fit's error is raised here as in a sequential run. The
    processes are started by "spawn", which imports the caller's main module again: a script that
    calls this needs its ``if __name__ == "__main__":`` guard (the ``nmrf`` command has it), which is
    why the library's ``nmrf.identify`` asks for it with ``parallel=True``.
    """
    import os
    if parallel is None:                   # NMRF_PROCESSES: how many processes nmrf may keep busy
        limit = os.environ.get("NMRF_PROCESSES", "")
        parallel = len(jobs) > 1 and (int(limit) if limit.isdigit() else (os.cpu_count() or 1)) > 1
    if not parallel or len(jobs) < 2:
        return {k: est.fit(cs, progress=None if progress is None else
                           (lambda n, stage, k=k: progress(k, n, stage))) for k, (est, cs) in jobs.items()}
    import multiprocessing as mp
    import queue as queue_mod
    ctx = mp.get_context("spawn")          # no fork of a process that may hold threads (BLAS, Dask)
    q = ctx.Queue()
    procs = {k: ctx.Process(target=_fit_in_child, args=(k, est, cs, q), daemon=True)
             for k, (est, cs) in jobs.items()}
    for p in procs.values():
        p.start()
    done: dict[str, ConformantIdentification] = {}
    try:
        while len(done) < len(procs):
            try:
                msg = q.get(timeout=0.5)
            except queue_mod.Empty:
                dead = [k for k, p in procs.items() if k not in done and not p.is_alive()]
                if not dead:
                    continue
                try:                       # what it sent just before it ended may still be in the pipe
                    msg = q.get(timeout=2.0)
                except queue_mod.Empty:
                    raise VerificationError(f"the {dead[0]} fit's process ended without a result "
                                            f"(exit code {procs[dead[0]].exitcode})") from None
            what, k, payload = msg
            if what == "progress":
                if progress is not None:
                    progress(k, *payload)
            elif what == "done":
                done[k] = payload
            else:                          # "error": the child's exception, raised as the caller's
                raise payload
    finally:
        for p in procs.values():
            if p.is_alive():
                p.terminate()
            p.join(timeout=5)
    return {k: done[k] for k in jobs}


def _fit_in_child(kind: str, est: ConformantIdentification, cases: CaseSet, q) -> None:
    last = [0.0]

    def report(n, stage):                  # at most ten messages a second
        now = time.monotonic()
        if now - last[0] >= 0.1:
            last[0] = now
            q.put(("progress", kind, (n, stage)))
    try:
        est.fit(cases, progress=report)
    except BaseException as exc:           # the parent raises it; a child must not die silently
        import pickle
        try:
            pickle.dumps(exc)
        except Exception:                  # an exception that cannot travel goes as text
            exc = VerificationError(f"{exc.__class__.__name__}: {exc}")
        q.put(("error", kind, exc))
        return
    q.put(("done", kind, est))
