"""Commands as batched functions of time (definitions §3, §6, §8).

A :class:`Trajectory` maps time t (N,) [s] plus per-vehicle anchors (origin (N, 3) [m], initial
heading psi0 (N,) [rad], measured about e3 from e1) to a :class:`Reference` with the analytic
derivatives a geometric controller needs. Trajectories are looked up by name with
:func:`get_trajectory`; new ones register with :func:`register_trajectory`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Reference", "REF_FIELDS", "Trajectory", "register_trajectory", "get_trajectory", "trajectory_names"]


@dataclass
class Reference:
    """Desired motion of N vehicles at one instant, inertial frame (e3 down), SI units.

    Attributes:
        x_d, v_d, a_d, j_d, s_d: desired position [m] and its first four time derivatives
            (velocity [m/s], acceleration [m/s^2], jerk [m/s^3], snap [m/s^4]), each (N, 3).
        b1d, b1d_dot, b1d_ddot: desired heading direction (unit, (N, 3)) and its first two time
            derivatives [1/s], [1/s^2].
    """

    x_d: np.ndarray
    v_d: np.ndarray
    a_d: np.ndarray
    j_d: np.ndarray
    s_d: np.ndarray
    b1d: np.ndarray
    b1d_dot: np.ndarray
    b1d_ddot: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> "Reference":
        z = np.zeros((n, 3))
        b1 = np.zeros((n, 3))
        b1[:, 0] = 1.0
        return cls(z, z.copy(), z.copy(), z.copy(), z.copy(), b1, z.copy(), z.copy())

    def take(self, idx) -> "Reference":
        return Reference(**{k: getattr(self, k)[idx] for k in REF_FIELDS})


REF_FIELDS = tuple(Reference.__dataclass_fields__)
"""Field names of :class:`Reference`, in order: x_d, v_d, a_d, j_d, s_d, b1d, b1d_dot, b1d_ddot."""


class Trajectory:
    """Base class. Subclasses implement :meth:`reference`; ``duration`` is the natural length [s]
    of one flight test (None: unbounded). Instances are immutable and hold only their shape
    parameters (amplitudes, rates); per-vehicle anchors are arguments."""

    name: str = "trajectory"
    duration: float | None = None
    #: True when the reference does not depend on t (lets environments skip re-evaluating it).
    time_invariant: bool = False
    #: shape parameters (name, default, unit, range; :data:`equirotor.tasks.trajectories.PARAMETERS`).
    PARAMS: tuple = ()

    def params(self) -> dict:
        """{name: value} of the shape parameters, SI units (JSON-ready; empty for none): floats, and
        words for the parameters that choose among ``choices`` (a ramp shape)."""
        return {p.name: getattr(self, p.name) if getattr(p, "choices", ()) else float(getattr(self, p.name))
                for p in self.PARAMS}

    def reference(self, t, origin, psi0) -> Reference:  # pragma: no cover - interface
        raise NotImplementedError

    def __call__(self, t, origin=None, psi0=None) -> Reference:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if t.ndim != 1:
            raise ValueError(f"time t must have shape (N,), got {t.shape}")
        n = t.shape[0]
        origin = np.zeros((n, 3)) if origin is None else np.asarray(origin, dtype=np.float64)
        psi0 = np.zeros(n) if psi0 is None else np.broadcast_to(np.asarray(psi0, dtype=np.float64), (n,))
        if origin.shape != (n, 3):
            raise ValueError(f"origin must have shape ({n}, 3), got {origin.shape}")
        if not (np.isfinite(t).all() and np.isfinite(origin).all() and np.isfinite(psi0).all()):
            raise ValueError("trajectory inputs t, origin, psi0 must be finite")
        return self.reference(t, origin, psi0)


_REGISTRY: dict[str, Callable[..., Trajectory]] = {}


def register_trajectory(name: str, factory: Callable[..., Trajectory]) -> None:
    _REGISTRY[name] = factory


def trajectory_names() -> list[str]:
    return sorted(_REGISTRY)


def get_trajectory(name: str | Trajectory, **kwargs) -> Trajectory:
    """Trajectory by name (see :func:`trajectory_names`); keyword arguments set its shape parameters."""
    if isinstance(name, Trajectory):
        return name
    if name not in _REGISTRY:
        raise ValueError(f"unknown trajectory {name!r}; choose one of {trajectory_names()}")
    return _REGISTRY[name](**kwargs)
