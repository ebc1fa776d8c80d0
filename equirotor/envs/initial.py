"""Initial-state distributions of an episode (definitions §6).

Training: with probability 20 % the vehicle starts at rest at the goal (x = goal, v = 0, level,
Omega = 0); otherwise x ~ U(+-0.6 m)^3 about the goal, v ~ U(+-2 m/s)^3, roll and pitch each
~ U(+-50 deg), Omega ~ U(+-pi rad/s)^3. The yaw is always ~ U(+-pi), and the desired heading b1d is the
initial heading rotated about e3 by U(+-25 deg).
Evaluation: x ~ U(+-0.4 m)^3, otherwise at rest (v = 0, level, Omega = 0); yaw and b1d as in training.
Both start the leaky integrals at zero (definitions §6). Beyond the paper, ``eIx`` / ``eIb1`` > 0 draw
them instead from U(+-eIx)^3 [m s] and U(+-eIb1) [rad s] (:func:`sample_integrals`), for every vehicle,
at rest or not: short training episodes otherwise never show a policy the wound-up integrals of a
30 s flight, and it learns no response to them (docs/design.md, quick recipe).

The attitude is R = Rz(yaw) Ry(pitch) Rx(roll) (Z-Y-X Euler angles), so the heading of b1 projected on
the horizontal plane is exactly ``yaw``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..dynamics.state import QuadState

__all__ = ["InitDistribution", "TRAIN_INIT", "EVAL_INIT", "draw_initial", "sample_initial", "sample_integrals", "euler_zyx",
           "coerce_nonnegative_fields"]


def coerce_nonnegative_fields(obj) -> None:
    """Set every field of the frozen dataclass ``obj`` to a float, raising a ValueError naming
    ``Class.field`` unless it is a finite number >= 0 (bools are no numbers)."""
    cls = type(obj).__name__
    for name, raw in asdict(obj).items():
        try:
            val = float(raw)
        except (TypeError, ValueError):
            raise ValueError(f"{cls}.{name} must be a number, got {raw!r}") from None
        if isinstance(raw, bool) or not np.isfinite(val) or val < 0:
            raise ValueError(f"{cls}.{name} must be a finite number >= 0, got {raw!r}")
        object.__setattr__(obj, name, val)


@dataclass(frozen=True)
class InitDistribution:
    """Half-widths of the uniform initial-state draws (all >= 0) and the at-rest probability.

    Attributes:
        p_rest: probability in [0, 1] of starting at rest at the goal (yaw and b1d still drawn).
        x: position offset from the goal per component [m].
        v: velocity per component [m/s].
        tilt: roll and pitch, each [rad].
        Omega: body angular velocity per component [rad/s].
        yaw: initial yaw [rad].
        b1d_offset: rotation of the desired heading from the initial heading about e3 [rad].
        eIx: initial leaky position integral per component [m s] (0: every episode starts at 0).
        eIb1: initial leaky heading integral [rad s] (0: starts at 0).
    """

    p_rest: float = 0.2
    x: float = 0.6
    v: float = 2.0
    tilt: float = np.deg2rad(50.0)
    Omega: float = np.pi
    yaw: float = np.pi
    b1d_offset: float = np.deg2rad(25.0)
    eIx: float = 0.0
    eIb1: float = 0.0

    def __post_init__(self) -> None:
        coerce_nonnegative_fields(self)
        if self.p_rest > 1.0:
            raise ValueError(f"InitDistribution.p_rest must be in [0, 1], got {self.p_rest!r}")
        if self.tilt >= np.pi / 2:
            raise ValueError(f"InitDistribution.tilt must be below pi/2 rad (upright start), got {self.tilt!r}")


TRAIN_INIT = InitDistribution()
EVAL_INIT = InitDistribution(p_rest=0.0, x=0.4, v=0.0, tilt=0.0, Omega=0.0)


def euler_zyx(yaw, pitch, roll) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for angle arrays (N,) [rad] -> (N, 3, 3)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    R = np.empty(np.shape(yaw) + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def draw_initial(n: int, dist: InitDistribution, rng: np.random.Generator) -> dict:
    """The raw draws of n initial states about a goal at the origin, before the attitude is built:
    {"x" (n, 3) [m], "v" (n, 3) [m/s], "tilt" (n, 2) roll, pitch [rad], "W" (n, 3) [rad/s], "yaw" (n,)
    [rad], "off" (n,) heading offset of b1d [rad]}, zero where a vehicle starts at rest.
    Every draw is made for every vehicle in a fixed order, so the stream of random numbers consumed
    does not depend on which vehicles start at rest."""
    u = lambda *shape: rng.uniform(-1.0, 1.0, size=shape)  # noqa: E731
    rest = rng.random(n) < dist.p_rest
    out = {"x": dist.x * u(n, 3), "v": dist.v * u(n, 3), "tilt": dist.tilt * u(n, 2), "W": dist.Omega * u(n, 3)}
    if rest.any():
        for a in out.values():
            a[rest] = 0.0
    out["yaw"], out["off"] = dist.yaw * u(n), dist.b1d_offset * u(n)
    return out


def sample_initial(n: int, dist: InitDistribution, rng: np.random.Generator):
    """Draw n initial states about a goal at the origin (:func:`draw_initial`).

    Returns:
        (state QuadState (n vehicles; x relative to the goal), yaw (n,) [rad], b1d heading
        psi_d = yaw + offset (n,) [rad]).
    """
    d = draw_initial(n, dist, rng)
    R = euler_zyx(d["yaw"], d["tilt"][:, 1], d["tilt"][:, 0])
    return QuadState(d["x"], d["v"], R, d["W"]), d["yaw"], d["yaw"] + d["off"]


def sample_integrals(n: int, dist: InitDistribution, rng: np.random.Generator):
    """Initial leaky integrals (n, 4): e_Ix (3) [m s] ~ U(+-dist.eIx)^3 and e_Ib1 [rad s] ~ U(+-dist.eIb1).
    When both half-widths are 0 they are all zero and nothing is drawn, so the stream stays that of the
    paper's distribution."""
    if dist.eIx == 0.0 and dist.eIb1 == 0.0:
        return np.zeros((n, 4))
    out = rng.uniform(-1.0, 1.0, size=(n, 4))
    out[:, :3] *= dist.eIx
    out[:, 3] *= dist.eIb1
    return out
