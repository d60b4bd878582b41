"""Independent computations the reachability engine is checked against.

Nothing here shares code with ``nmrf.reach``: the impulse response comes from an
eigendecomposition (not repeated sub-step exponentials), integrals from dense
trapezoidal quadrature, and trajectories from step-by-step exact discretisation of
piecewise-constant signals.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.integrate import cumulative_trapezoid


def impulse_rows(A, C, t):
    """g(t) = C e^{A t} for an array of times, via eigendecomposition (diagonalisable A)."""
    lam, V = np.linalg.eig(A)
    Vinv = np.linalg.inv(V)
    cv = np.asarray(C) @ V                              # (n,)
    e = np.exp(np.outer(np.asarray(t), lam))            # (T, n)
    return np.real((e * cv) @ Vinv)                     # (T, n)


def support_on_fine_grid(system, Z0, U, W, V, t_end, h):
    """Exact time-point bounds f_lo(t), f_hi(t) on t = 0, h, 2h, ... (constant interval input).

    Uses the closed form with quadrature of |g| on the same fine grid; h must be small.
    """
    t = np.arange(int(round(t_end / h)) + 1) * h
    g = impulse_rows(system.A, system.C, t)
    phi = g @ system.B
    cum = lambda y: cumulative_trapezoid(y, t, axis=0, initial=0.0)  # noqa: E731
    c0, r0, cw, rw = Z0.center, Z0.radius, W.center, W.radius
    mid = g @ c0 + cum(phi) * U.center + cum(g) @ cw
    rad = np.abs(g) @ r0 + cum(np.abs(phi)) * U.radius + cum(np.abs(g)) @ rw
    return t, mid - rad + V.lo, mid + rad + V.hi


class Simulator:
    """Exact discretisation of dz/dt = A z + B u + w for signals constant on each step h."""

    def __init__(self, system, h):
        n = system.nstates
        aug = np.zeros((2 * n, 2 * n))
        aug[:n, :n] = system.A
        aug[:n, n:] = np.eye(n)
        ex = scipy.linalg.expm(aug * h)
        self.E, self.F = ex[:n, :n], ex[:n, n:]
        self.sys, self.h = system, h

    def run(self, z0, u, w):
        """u: (K,), w: (K, n) values on each step → outputs C z at t = 0, h, ..., K h."""
        z = np.asarray(z0, dtype=float).copy()
        drive = (np.outer(u, self.sys.B) + w) @ self.F.T
        out = np.empty(len(u) + 1)
        out[0] = self.sys.C @ z
        for k in range(len(u)):
            z = self.E @ z + drive[k]
            out[k + 1] = self.sys.C @ z
        return out


def extreme_signals(system, Z0, U, W, t_star, t_mid, sign=+1.0):
    """The pointwise-optimal (bang-bang) initial state, input and disturbance that push
    C z(t_star) to its maximum (sign=+1) or minimum (sign=-1); signals sampled at t_mid."""
    g_star = impulse_rows(system.A, system.C, [t_star])[0]
    back = np.clip(t_star - t_mid, 0.0, None)
    g_back = impulse_rows(system.A, system.C, back)
    phi_back = g_back @ system.B
    z0 = Z0.center + sign * np.sign(g_star) * Z0.radius
    u = U.center + sign * np.sign(phi_back) * U.radius
    w = W.center + sign * np.sign(g_back) * W.radius
    return z0, u, w
