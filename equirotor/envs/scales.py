"""Normalisation constants of the observations, rewards and crash test (definitions §4).

Every normalised quantity is the physical one divided by its constant here and clipped so that each
component lies in [-1, 1] (the attitude entries b1, b2, b3 are unit vectors and need neither):

* scalars and body-frame vectors (e_b1, e_Ib1, e_Omega, d/dt e_b1): each component clipped to [-1, 1];
* inertial 3-vectors (e_x, e_Ix, e_v, e_omega12; layout kind "vec"): the horizontal part (e1, e2) is
  scaled radially to norm <= 1 and the e3 component is clipped to [-1, 1] (:func:`clip_vec`).
  Per-component clipping of the horizontal part would not commute with rotations about e3 and so
  would break the exact SO(2) equivariance of the observations (definitions §7) whenever it is active
  (e.g. for the leaky integral e_Ix, which saturates in normal flight); the radial clip commutes with
  them and coincides with per-component clipping on each axis.

The crash test uses the same constants before clipping: a vehicle crashes when any component of
e_x / x, e_v / v or e_Omega / Omega reaches 1 in magnitude (definitions §6, per component as specified;
note that this box is not itself rotation invariant near its corners). :class:`CrashBounds` can move
the training env's crash box away from the observation scales (each bound left None follows its scale),
so that a small position scale, which saturates the actors' input early, need not also end episodes early.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["CrashBounds", "ObsScale", "clip_vec"]


def _set_positive(obj, allow_none: bool) -> None:
    """Check every field of the frozen dataclass ``obj`` is a finite number > 0 (or None where allowed)
    and store it as a float; the error names the field."""
    what = "None or a" if allow_none else "a"
    for name, raw in asdict(obj).items():
        if raw is None and allow_none:
            continue
        try:
            val = float(raw)
        except (TypeError, ValueError):
            raise ValueError(f"{type(obj).__name__}.{name} must be {what} positive number, got {raw!r}") from None
        if isinstance(raw, bool) or not (np.isfinite(val) and val > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be {what} finite number > 0, got {raw!r}")
        object.__setattr__(obj, name, val)


@dataclass(frozen=True)
class ObsScale:
    """Divisors that map physical errors onto [-1, 1] (reference-code values; definitions §4).

    Attributes:
        x: position error e_x [m] (1 m).
        v: velocity error e_v [m/s] (4 m/s).
        Omega: angular-velocity errors e_Omega, e_omega12 and d/dt e_b1 [rad/s] (2 pi rad/s).
        eb1: heading error e_b1 [rad] (pi rad).
        eIx: leaky position integral e_Ix [m s] (3 m s).
        eIb1: leaky heading integral e_Ib1 [rad s] (3 rad s).
    """

    x: float = 1.0
    v: float = 4.0
    Omega: float = 2.0 * np.pi
    eb1: float = np.pi
    eIx: float = 3.0
    eIb1: float = 3.0

    def __post_init__(self) -> None:
        _set_positive(self, allow_none=False)

    def as_array(self) -> np.ndarray:
        """(x, v, Omega, eb1, eIx, eIb1) as float64 (6,), the order the compiled kernels expect."""
        return np.array([self.x, self.v, self.Omega, self.eb1, self.eIx, self.eIb1], dtype=np.float64)


@dataclass(frozen=True)
class CrashBounds:
    """The env's crash box, where it differs from the observation scales (definitions §6).

    Attributes:
        x: bound on each component of e_x [m]; None (default) = ``ObsScale.x``.
        v: bound on each component of e_v [m/s]; None (default) = ``ObsScale.v``.
        Omega: bound on each component of e_Omega [rad/s]; None (default) = ``ObsScale.Omega``.
    """

    x: float | None = None
    v: float | None = None
    Omega: float | None = None

    def __post_init__(self) -> None:
        _set_positive(self, allow_none=True)

    def resolve(self, scale: ObsScale) -> np.ndarray:
        """(x, v, Omega) bounds as float64 (3,), each None taken from ``scale``."""
        return np.array([scale.x if self.x is None else self.x, scale.v if self.v is None else self.v,
                         scale.Omega if self.Omega is None else self.Omega], dtype=np.float64)


def clip_vec(q: np.ndarray) -> np.ndarray:
    """SO(2)-equivariant clip of normalised inertial vectors q (..., 3): horizontal part radially to
    norm <= 1, e3 component to [-1, 1]. Returns a new array."""
    q = np.array(q, dtype=np.float64)
    h = np.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2)
    s = 1.0 / np.maximum(h, 1.0)
    q[..., 0] *= s
    q[..., 1] *= s
    q[..., 2] = np.clip(q[..., 2], -1.0, 1.0)
    return q
