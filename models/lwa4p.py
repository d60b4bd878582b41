"""Kinematics of the Schunk LWA 4P (six revolute axes, spherical wrist), from public data.

Standard Denavit–Hartenberg, base frame at the mounting surface:
T_i = Rz(q_i + θ0_i) · Tz(d_i) · Tx(a_i) · Rx(α_i).

Occupancy is a chain of capsules between consecutive frame origins (and the tool point).
Radii follow the module sizes of the arm (shoulder/elbow modules about 0.18 m across, the
wrist about 0.14 m, per Schunk's LWA 4P data); public descriptions of the arm
(schunk_description's lwa4p URDF) use meshes of that size. They are parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DEG = np.pi / 180.0
JOINT_NAMES = tuple(f"arm_{i}_joint" for i in range(1, 7))


@dataclass(frozen=True)
class LWA4P:
    d: tuple = (0.205, 0.0, 0.0, 0.305, 0.0, 0.075)                  # m
    a: tuple = (0.0, 0.350, 0.0, 0.0, 0.0, 0.0)                      # m
    alpha: tuple = (-np.pi / 2, np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0)
    theta0: tuple = (0.0, -np.pi / 2, -np.pi / 2, 0.0, 0.0, 0.0)
    q_max: tuple = (170 * DEG, 170 * DEG, 155 * DEG, 170 * DEG, 170 * DEG, 170 * DEG)   # rad, ±
    qd_max: tuple = (72 * DEG,) * 6                                   # rad/s
    qdd_max: tuple = (250 * DEG,) * 4 + (500 * DEG,) * 2              # rad/s²
    tool: tuple = (0.0, 0.0, 0.0)                                     # m, offset in the flange frame
    # capsule radius of the segment ending at frame i (base→1, 1→2, ..., 5→6, 6→tool) [m]
    radii: tuple = field(default=(0.09, 0.09, 0.08, 0.08, 0.07, 0.07, 0.07))

    def frames(self, q: np.ndarray) -> np.ndarray:
        """Homogeneous transforms of frames 0..6 for a batch of configurations: (..., 7, 4, 4)."""
        q = np.asarray(q, dtype=float)
        batch = q.shape[:-1]
        T = np.broadcast_to(np.eye(4), (*batch, 4, 4)).copy()
        out = [T]
        for i in range(6):
            th = q[..., i] + self.theta0[i]
            ct, st = np.cos(th), np.sin(th)
            ca, sa = np.cos(self.alpha[i]), np.sin(self.alpha[i])
            A = np.zeros((*batch, 4, 4))
            A[..., 0, 0], A[..., 0, 1], A[..., 0, 2], A[..., 0, 3] = ct, -st * ca, st * sa, self.a[i] * ct
            A[..., 1, 0], A[..., 1, 1], A[..., 1, 2], A[..., 1, 3] = st, ct * ca, -ct * sa, self.a[i] * st
            A[..., 2, 1], A[..., 2, 2], A[..., 2, 3] = sa, ca, self.d[i]
            A[..., 3, 3] = 1.0
            T = T @ A
            out.append(T)
        return np.stack(out, axis=-3)

    def points(self, q: np.ndarray) -> np.ndarray:
        """Origins of frames 0..6 and the tool point: (..., 8, 3) [m]; consecutive pairs are capsules."""
        F = self.frames(q)
        pts = F[..., :, :3, 3]
        tool = F[..., 6, :3, :3] @ np.asarray(self.tool) + F[..., 6, :3, 3]
        return np.concatenate([pts, tool[..., None, :]], axis=-2)

    def tool_point(self, q) -> np.ndarray:
        return self.points(q)[..., 7, :]

    def jacobian(self, q) -> np.ndarray:
        """Translational Jacobian of the tool point (3, 6) [m/rad]."""
        F = self.frames(np.asarray(q, dtype=float))
        p = F[6, :3, :3] @ np.asarray(self.tool) + F[6, :3, 3]
        J = np.zeros((3, 6))
        for i in range(6):
            z = F[i, :3, 2]
            J[:, i] = np.cross(z, p - F[i, :3, 3])
        return J

    def within_limits(self, q) -> bool:
        return bool(np.all(np.abs(np.asarray(q)) <= np.asarray(self.q_max) + 1e-9))
