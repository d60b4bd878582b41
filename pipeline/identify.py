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
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import scipy.stats

from nmrf.conventions import FOLDS_DEFAULT, SCENARIO_BETA_DEFAULT, STATE_DIM
from nmrf.errors import InputError, VerificationError
from nmrf.models.collision import ConstrainedCollision, UnconstrainedCollision
from nmrf.pipeline import conformance
from nmrf.pipeline.cases import CaseSet
from nmrf.reach import PointKernel
from nmrf.sets import Box, Interval

BIG = 1e30
PARAMS = {"unconstrained": ("m_h", "d_h", "k_h"), "constrained": ("d_h", "k_h")}
BOUNDS = {"m_h": (0.05, 5.0), "d_h": (0.5, 2e4), "k_h": (50.0, 1e6)}    # kg, N·s/m, N/m


def make_model(kind: str, robot, params: dict, W: Box, V: Interval, horizon: float):
    if kind == "unconstrained":
        return UnconstrainedCollision(robot, params["m_h"], params["d_h"], params["k_h"], W, V, horizon)
    return ConstrainedCollision(robot, params["d_h"], params["k_h"], W, V, horizon)


@dataclass
class InnerResult:
    cost: float            # N·s, eq. 12a
    W: Box
    V: Interval
    ok: bool
    message: str = ""


class InnerLP:
    """W and V of least summed width for given human parameters (see module doc).

    Variables x = [c+ (n), c- (n), r (n), v_lo, v_hi], c = c+ - c-. The width of eq. 12a does
    not depend on W's centre c, and combinations of centre components whose effects on the force
    cancel would otherwise let it take any value; a tie-break cost of ``CENTRE_TIE`` times the
    largest force that each component can cause over the horizon picks the smallest centre that
    is (nearly) optimal. The rows are handled by cutting planes: the LP is solved on a working
    set, every row is checked, the most violated ones join, until none is violated; the result
    is the optimum of the full LP, found with small LPs. The working set carries over to the
    next outer evaluation, whose solution is usually close.
    """

    CENTRE_TIE = 1e-3

    def __init__(self, cases: CaseSet):
        self.cases = cases
        N = cases.n_steps
        self.n = STATE_DIM[cases.kind]
        w = np.full(N + 1, cases.dt)
        w[0] = w[-1] = 0.5 * cases.dt
        self.w = w
        self.Z = cases.initial_states()
        n = self.n
        self.bounds = [(0.0, None)] * (3 * n) + [(None, None)] * 2
        self.solves = 0
        self._active_hi = set(np.linspace(0, N, min(N + 1, 24)).round().astype(int).tolist())
        self._active_lo = set(self._active_hi)

    def _rows(self, G, L, e_hi, e_lo, hi_idx, lo_idx):
        n = self.n
        A = np.zeros((len(hi_idx) + len(lo_idx), 3 * n + 2))
        b = np.empty(A.shape[0])
        k = len(hi_idx)
        A[:k, :n], A[:k, n:2 * n], A[:k, 2 * n:3 * n], A[:k, 3 * n + 1] = -G[hi_idx], G[hi_idx], -L[hi_idx], -1.0
        b[:k] = -e_hi[hi_idx]
        A[k:, :n], A[k:, n:2 * n], A[k:, 2 * n:3 * n], A[k:, 3 * n] = G[lo_idx], -G[lo_idx], -L[lo_idx], 1.0
        b[k:] = e_lo[lo_idx]
        return A, b

    def solve(self, model) -> InnerResult:
        cases, n, N = self.cases, self.n, self.cases.n_steps
        fail = lambda msg: InnerResult(BIG, Box.zeros(n), Interval(0, 0), False, msg)  # noqa: E731
        try:
            kern = PointKernel.build(model.system(), cases.dt, N)
        except (VerificationError, np.linalg.LinAlgError, ValueError) as exc:
            return fail(str(exc))
        mid, rad = kern.many(self.Z, cases.u)
        e_hi = (cases.f - mid - rad).max(axis=0)
        e_lo = (cases.f - mid + rad).min(axis=0)
        G, L = kern.Gamma, kern.Lambda
        if not (np.all(np.isfinite(G)) and np.all(np.isfinite(L)) and np.all(np.isfinite(e_hi))
                and np.all(np.isfinite(e_lo))):
            return fail("non-finite LP data")
        m, T = cases.m, self.w.sum()
        tie = self.CENTRE_TIE * m * T * np.abs(G).max(axis=0)
        c = np.concatenate([tie, tie, 2.0 * m * (self.w @ L), [-m * T, m * T]])
        scale = 1.0 + float(np.max(np.abs(e_hi)) + np.max(np.abs(e_lo)))
        hi_set, lo_set = set(self._active_hi), set(self._active_lo)
        hi_set.update((int(np.argmax(e_hi)), 0, N))
        lo_set.update((int(np.argmin(e_lo)), 0, N))
        for _ in range(30):
            hi_idx, lo_idx = sorted(hi_set), sorted(lo_set)
            A, b = self._rows(G, L, e_hi, e_lo, hi_idx, lo_idx)
            self.solves += 1
            res = scipy.optimize.linprog(c, A_ub=A, b_ub=b, bounds=self.bounds, method="highs")
            if res.status != 0 or res.x is None or not np.all(np.isfinite(res.x)):
                return fail(str(res.message))
            x = res.x
            cw = x[:n] - x[n:2 * n]
            rw = np.maximum(x[2 * n:3 * n], 0.0)
            v_lo, v_hi = float(x[3 * n]), float(x[3 * n + 1])
            up = e_hi - (G @ cw + L @ rw + v_hi)          # > 0: violated
            dn = (G @ cw - L @ rw + v_lo) - e_lo
            tol = 1e-9 * scale
            new_hi = [int(i) for i in np.argsort(up)[::-1][:16] if up[i] > tol and int(i) not in hi_set]
            new_lo = [int(i) for i in np.argsort(dn)[::-1][:16] if dn[i] > tol and int(i) not in lo_set]
            if not new_hi and not new_lo:
                break
            hi_set.update(new_hi)
            lo_set.update(new_lo)
        else:
            return fail("cutting planes did not converge")
        # keep the rows that bind for the next evaluation
        self._active_hi = {int(i) for i in hi_idx if abs(up[i]) <= 1e-6 * scale} | {0, N}
        self._active_lo = {int(i) for i in lo_idx if abs(dn[i]) <= 1e-6 * scale} | {0, N}
        W = Box(cw - rw, cw + rw)
        V = Interval(min(v_lo, v_hi), max(v_lo, v_hi))
        width = m * float(self.w @ (2.0 * (L @ rw) + (v_hi - v_lo)))
        cost = width + 2.0 * float((rad @ self.w).sum())
        return InnerResult(cost, W, V, True)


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

    def _x_to_params(self, x) -> dict:
        return {name: float(10.0 ** v) for name, v in zip(PARAMS[self.kind], x)}

    def _objective(self, lp: InnerLP, cases: CaseSet):
        def J(x):
            self.n_evaluations_ += 1
            if self._progress is not None:
                self._progress(self.n_evaluations_, self._stage)
            try:
                model = make_model(self.kind, cases.robot, self._x_to_params(x), Box.zeros(lp.n),
                                   Interval(0, 0), cases.t[-1])
            except InputError:
                return BIG
            return lp.solve(model).cost
        return J

    def _search(self, cases: CaseSet, x0=None):
        lp = InnerLP(cases)
        J = self._objective(lp, cases)
        lb = [math.log10(self.bounds[p][0]) for p in PARAMS[self.kind]]
        ub = [math.log10(self.bounds[p][1]) for p in PARAMS[self.kind]]
        if x0 is None:
            self._stage = "global search"
            de = scipy.optimize.differential_evolution(
                J, list(zip(lb, ub)), seed=self.seed, popsize=self.popsize, maxiter=self.maxiter,
                tol=1e-6, polish=False, init="sobol", updating="immediate")
            x0 = de.x
        self._stage = "local search" if self._stage == "global search" else self._stage
        nm = scipy.optimize.minimize(J, x0, method="Nelder-Mead",
                                     options={"maxfev": self.local_maxfev, "xatol": 1e-4, "fatol": 1e-9})
        x = np.clip(nm.x if nm.fun <= J(x0) else x0, lb, ub)
        params = self._x_to_params(x)
        model = make_model(self.kind, cases.robot, params, Box.zeros(lp.n), Interval(0, 0), cases.t[-1])
        inner = lp.solve(model)
        self.n_inner_solves_ += lp.solves
        if not inner.ok:
            raise VerificationError(f"{self.kind}: the inner LP failed at the optimum ({inner.message})")
        final = make_model(self.kind, cases.robot, params, inner.W, inner.V, cases.t[-1])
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
            model = make_model(cases.kind, cases.robot, _params_of(model), model.W, V, model.horizon_s)
            if not np.all(conformance.check(model, cases).conformant):
                raise VerificationError(f"{cases.kind}: could not make the model conformant")
        return model

    def fit(self, cases: CaseSet, progress=None) -> ConformantIdentification:
        """``progress(n_evaluations, stage)`` is called at every outer evaluation, if given."""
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
        self._stage = "global search"
        x, params, _, model = self._search(cases)
        self.params_, self.model_ = params, model
        self.W_, self.V_ = model.W, model.V
        self.cost_ = InnerLP(cases).solve(model).cost
        self.n_cases_, self.n_samples_ = cases.m, int(cases.f.size)
        # cross-validation
        self.cv_conformant_share_, self.cv_worst_violation_N_ = None, None
        if self.folds >= 2:
            order = np.random.default_rng(self.seed).permutation(cases.m)
            held, worst = 0, 0.0
            for j, fold in enumerate(np.array_split(order, self.folds)):
                self._stage = f"cross-validation fold {j + 1}/{self.folds}"
                train = np.setdiff1d(order, fold)
                _, _, _, m_fold = self._search(cases.subset(train), x0=x)
                chk = conformance.check(m_fold, cases.subset(fold))
                held += int(chk.conformant.sum())
                worst = max(worst, float(chk.max_violation_N.max()))
            self.cv_conformant_share_ = held / cases.m
            self.cv_worst_violation_N_ = worst
        d = 2 * STATE_DIM[self.kind] + 2
        self.scenario_d_ = d
        self.scenario_epsilon_ = scenario_epsilon(cases.m, d, self.beta)
        self.seconds_ = time.perf_counter() - t0
        self._progress = None
        return self

    def fit_record(self, cases: CaseSet) -> dict:
        return {"cost": self.cost_, "cost_units": "N*s", "n_cases": self.n_cases_, "n_samples": self.n_samples_,
                "dt": cases.dt, "solver": "HiGHS LP (scipy.optimize.linprog) inside differential evolution + Nelder-Mead",
                "seconds": round(self.seconds_, 3), "outer_evaluations": self.n_evaluations_,
                "inner_solves": self.n_inner_solves_, "folds": self.folds,
                "cv_conformant_share": self.cv_conformant_share_, "cv_worst_violation_N": self.cv_worst_violation_N_,
                "scenario_epsilon": self.scenario_epsilon_, "scenario_beta": self.beta,
                "scenario_decision_variables": self.scenario_d_, "seed": self.seed}


def _params_of(model) -> dict:
    out = {"d_h": model.d_h, "k_h": model.k_h}
    if isinstance(model, UnconstrainedCollision):
        out["m_h"] = model.m_h
    return out
