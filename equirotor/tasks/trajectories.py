"""Named trajectories. (stabilise is the training command; the others are flight tests.)"""
from __future__ import annotations

import numpy as np

from .base import Reference, Trajectory, register_trajectory


def _heading(psi, rate, acc=0.0):
    """b1d = (cos psi, sin psi, 0) with psi' = rate, psi'' = acc, and its derivatives."""
    c, s = np.cos(psi), np.sin(psi)
    z = np.zeros_like(psi)
    b1d = np.stack([c, s, z], axis=1)
    b1d_dot = np.stack([-s * rate, c * rate, z], axis=1)
    b1d_ddot = np.stack([-c * rate**2 - s * acc, -s * rate**2 + c * acc, z], axis=1)
    return b1d, b1d_dot, b1d_ddot


class Stabilise(Trajectory):
    """Hold position at the origin anchor with a fixed heading psi0 (SPEC section 6: x_d = v_d = 0)."""

    name = "stabilise"
    duration = 5.0

    def reference(self, t, origin, psi0):
        n = t.shape[0]
        z = np.zeros((n, 3))
        b1d, b1d_dot, b1d_ddot = _heading(np.asarray(psi0, float).copy(), 0.0)
        return Reference(origin.copy(), z, z.copy(), z.copy(), z.copy(), b1d, b1d_dot, b1d_ddot)


register_trajectory("stabilise", Stabilise)
