"""Path-consistent maneuvers: one cycle of the intended motion, then the fail-safe brake or coast."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .path import PathKinematics
from .settings import COAST_STOP_S, JOINT_TOL


@dataclass
class Maneuver:
    """σ(t) from t_k: ramp σ' from sd0 to sd1 over the cycle, then the fail-safe: brake at β to
    σ' = 0, or — when the recorded motion itself decelerates at the joint limits, so that no
    extra path deceleration fits — coast at σ' = sd1 until the path comes to rest at ``sig_rest``
    (whichever ends sooner).

    A coast ends with a stop: σ' falls linearly from sd1 to 0 over ``COAST_STOP_S``. Why not at
    once: the path is at rest at ``sig_rest`` only to within the rest threshold (|q'| < 1e-6), so
    an instant stop is a step of the desired velocity (4.5e-7 m/s on the sample runs), an impulse
    in ẍ_d that no input bound covers; a dense re-check finds it as an input above ū near
    standstill. Over the stop the path barely moves, so its σ'' costs almost nothing (``stop_phase``)."""

    t_k: float
    sig0: float
    sd0: float
    sd1: float
    cycle: float
    beta: float
    sig_rest: float = math.inf
    brake_proven: bool = False     # the brake (β from sig_c at sd1) is proven within the joint limits (``brake_plan``)

    def __post_init__(self):
        c = self.cycle
        acc = (self.sd1 - self.sd0) / c
        self._acc = acc
        self._sig_c = self.sig0 + self.sd0 * c + 0.5 * acc * c * c
        t_brake = self.sd1 / self.beta
        t_coast = (self.sig_rest - self._sig_c) / self.sd1 if self.sd1 > 0 else math.inf
        self._coast = t_coast < t_brake
        self._t_coast = max(0.0, t_coast) if self._coast else 0.0          # at σ' = sd1, before the stop
        self._t_stop = (self._t_coast + COAST_STOP_S) if self._coast else max(0.0, t_brake)

    def state(self, tau):
        tau = np.asarray(tau, dtype=float)
        c, b = self.cycle, self.beta
        sd_c, sig_c, t_stop = self.sd1, self._sig_c, self._t_stop
        tb = np.clip(tau - c, 0.0, t_stop)
        in_ramp = tau < c
        tr = np.clip(tau, 0.0, c)
        if self._coast:
            t1 = self._t_coast
            ts = np.maximum(tb - t1, 0.0)                   # time into the final stop
            k = sd_c / COAST_STOP_S                         # its deceleration
            sig_f = sig_c + sd_c * tb - 0.5 * k * ts * ts
            sd_f = np.where(tau - c < t_stop, sd_c - k * ts, 0.0)
            sdd_f = np.where((tau - c >= t1) & (tau - c < t_stop), -k, 0.0)
        else:
            sig_f = sig_c + sd_c * tb - 0.5 * b * tb * tb
            sd_f = np.maximum(sd_c - b * tb, 0.0)
            sdd_f = np.where(tau - c < t_stop, -b, 0.0)
        sig = np.where(in_ramp, self.sig0 + self.sd0 * tr + 0.5 * self._acc * tr * tr, sig_f)
        sd = np.where(in_ramp, self.sd0 + self._acc * tr, sd_f)
        sdd = np.where(in_ramp, self._acc, sdd_f)
        return sig, sd, sdd

    def at(self, tau: float) -> tuple[float, float]:
        """(σ, σ') at one instant tau [s] from t_k, in plain floats (``state`` for arrays)."""
        c = self.cycle
        if tau < c:
            tr = tau if tau > 0.0 else 0.0
            return self.sig0 + self.sd0 * tr + 0.5 * self._acc * tr * tr, self.sd0 + self._acc * tr
        tb = tau - c
        t_stop = self._t_stop
        if tb > t_stop:
            tb = t_stop
        if self._coast:                          # coast, then the final stop over COAST_STOP_S
            ts = tb - self._t_coast if tb > self._t_coast else 0.0
            k = self.sd1 / COAST_STOP_S
            return (self._sig_c + self.sd1 * tb - 0.5 * k * ts * ts,
                    (self.sd1 - k * ts) if tau - c < t_stop else 0.0)
        return (self._sig_c + self.sd1 * tb - 0.5 * self.beta * tb * tb,
                max(self.sd1 - self.beta * tb, 0.0))

    def sig_samples(self, tau: np.ndarray) -> np.ndarray:
        """σ at the instants tau (sorted, from 0) [s]: ``state(tau)[0]``, the same expressions in a
        compiled loop (the same numbers: tests/test_maneuver.py)."""
        tau = np.asarray(tau, dtype=float)
        out = np.empty(tau.size)          # allocated here: an array made in a kernel costs ~2 µs to hand back
        _k_sig_samples(tau, out, float(self.cycle), float(self.sig0), float(self.sd0), float(0.5 * self._acc),
                       float(self._sig_c), float(self.sd1), float(self._t_stop), bool(self._coast),
                       float(self._t_coast), float(0.5 * (self.sd1 / COAST_STOP_S) if self._coast else 0.5 * self.beta))
        return out

    @property
    def duration(self) -> float:
        return self.cycle + self._t_stop

    def rate_bounds(self, tau_c: float) -> tuple[float, float]:
        """(max σ', max |σ''|) over [tau_c, duration]: σ' is linear on the ramp [0, cycle], then
        constant (coast) or falling linearly (brake), so both maxima are exact. The final stop of a
        coast is left out of the σ'' here: it is bounded on its own cells (``stop_phase``)."""
        c = self.cycle
        if tau_c < c:
            sd_c = self.sd0 + self._acc * max(tau_c, 0.0)
        elif self._coast:
            sd_c = self.sd1 if tau_c - c < self._t_stop else 0.0
        else:
            sd_c = max(self.sd1 - self.beta * min(tau_c - c, self._t_stop), 0.0)
        if tau_c < c:
            return max(sd_c, self.sd1), max(abs(self._acc), 0.0 if self._coast else self.beta)
        return sd_c, (0.0 if self._coast or self._t_stop <= 0.0 else self.beta)

    def stop_phase(self) -> tuple[float, float, float]:
        """(σ at its start, σ at its end, |σ''| on it) of a coast's final stop; (0, 0, 0) without one."""
        if not self._coast:
            return 0.0, 0.0, 0.0
        c = self.cycle
        # ``at`` evaluates the same expressions as ``state`` in plain floats (the same numbers:
        # tests/test_maneuver.py)
        return self.at(c + self._t_coast)[0], self.at(self.duration)[0], self.sd1 / COAST_STOP_S



@njit(cache=True)
def _k_sig_samples(tau, out, c, s0, v0, a_half, sig_c, sd1, t_stop, coast, t_coast, d_half):
    """``Maneuver.sig_samples`` into ``out``: on the ramp (tau < c) s0 + v0 τ + a_half τ², after it
    sig_c + sd1 t_b - d_half t², t_b = min(τ - c, t_stop), t = t_b (brake) or max(t_b - t_coast, 0)
    (a coast's stop)."""
    for j in range(tau.size):
        tr = tau[j]
        if tr < c:
            out[j] = s0 + v0 * tr + a_half * tr * tr
        else:
            tb = tr - c
            if not tb <= t_stop:          # np.minimum(tb, t_stop): NaN stays NaN
                tb = t_stop if tb == tb else tb
            ts = tb
            if coast:
                ts = tb - t_coast
                if not ts >= 0.0:         # np.maximum(ts, 0.0)
                    ts = 0.0 if ts == ts else ts
            out[j] = sig_c + sd1 * tb - d_half * ts * ts


def _candidate(path: PathKinematics, t: float, sig: float, sd: float, sd1: float, dt: float) -> Maneuver:
    sig1 = sig + 0.5 * (sd + sd1) * dt
    beta, proven = path.brake_plan(sig1, sd1)
    man = Maneuver(t, sig, sd, sd1, dt, beta, path.rest_sigma(sig1), proven)
    if not proven and not man._coast and path.joint_ratio(man) > JOINT_TOL:
        # no brake within the limits was found: coast along the path to its next rest instead,
        # if the recorded motion itself is feasible there (the verification checks that)
        coast = Maneuver(t, sig, sd, sd1, dt, 1e-3, path.rest_sigma(sig1))
        if coast._coast:
            return coast
    return man
