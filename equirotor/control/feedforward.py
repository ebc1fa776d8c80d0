"""Reference feed-forward by a change of frame: a stabilising controller becomes a tracking one.

A controller trained on a fixed goal (the paper's ``stabilise`` task) sees only errors, so on a
moving reference it lags: its position error settles near e_x = -a_d / k for its position
stiffness k (docs/design.md measures k = 5-8 1/s^2 for the quick recipe, ~30 cm on the
figure-eight). The reference's acceleration can be handed to such a controller without retraining
it, and without any vehicle parameter, by flying it in the frame that moves with the reference and
is tilted so that the reference's acceleration looks like gravity (definitions §9):

    u = g e3 - a_d,   g' = |u|,   n = u / g'             (e3 down: n is the thrust axis the
                                                            reference needs, g' the specific thrust)
    R_f = the smallest rotation taking e3 to n            (Rodrigues, about e3 x n)
    w   = vee(dR_f/dt R_f^T)                              (the frame's angular velocity, inertial)

In this frame the error e = x - x_d obeys e'' = g' n - (f/m) b3 (the reference's own acceleration
cancels), and with e~ = R_f^T e, b3~ = R_f^T b3 that is the hover problem e~'' = g' e3 - (f/m) b3~
up to the slow rotation of the frame (the terms in w, small against the errors). The wrapped
controller therefore flies the state

    x~ = R_f^T (x - x_d),  v~ = R_f^T (v - v_d - w x (x - x_d)),  R~ = R_f^T R,  Omega~ = Omega - R^T w

against a fixed goal at the origin with heading b1d~ = R_f^T b1d (rate R_f^T (b1d' - w x b1d)),
and its thrust is scaled by g' / g (its hover thrust becomes the reference's specific thrust times
the mass, whatever the mass is). Body moments are the same in both frames. With a_d = j_d = 0
(a fixed goal, hence all of training) R_f = I, w = 0, g' = g and the wrapper is the identity.

The map is equivariant under rotations about e3: rotating the world by Q rotates n to Q n, and the
smallest rotation satisfies R_f(Q n) = Q R_f(n) Q^T, so the wrapped controller's observations
transform exactly as without it; an equivariant policy stays equivariant.

    ff = FeedForward(controller)             # any controller (state, ref, dt) -> (f, M)
    f, M = ff(state, ref, dt)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics import QuadParams, QuadState
from ..tasks import Reference

__all__ = ["ReferenceFrame", "reference_frame", "to_reference_frame", "feed_forward", "FeedForward", "GRAVITY",
           "feedforward_label"]

GRAVITY = QuadParams().g
"""The gravitational acceleration [m/s^2] the frame uses (definitions §2; not a vehicle parameter)."""


def feedforward_label(name: str, feedforward: bool = True) -> str:
    """The label of a controller flown with the feed-forward (``<name> +ff``), or ``name`` unchanged."""
    return f"{name} +ff" if feedforward else name


@dataclass
class ReferenceFrame:
    """The tilted frame of N references. R (N, 3, 3): frame to inertial (third column n);
    gain (N,): g' / g; w (N, 3): the frame's angular velocity [rad/s], inertial."""

    R: np.ndarray
    gain: np.ndarray
    w: np.ndarray


def _hat(k: np.ndarray) -> np.ndarray:
    K = np.zeros(k.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    return K


def reference_frame(ref: Reference, g: float = GRAVITY) -> ReferenceFrame:
    """The frame of module docstring for each of the N references (uses a_d and j_d).

    Raises ValueError if a reference needs the thrust axis at or past horizontal (its vertical
    acceleration, e3 down, reaches g), where the frame is undefined."""
    u = -np.asarray(ref.a_d, dtype=np.float64)
    u[:, 2] += g
    if np.any(~(u[:, 2] > 0.0)):
        raise ValueError(f"reference feed-forward: the reference's vertical acceleration a_d[2] (e3 down) must be "
                         f"below g = {g} m/s^2, got max {float(np.max(ref.a_d[:, 2]))!r}")
    gp = np.linalg.norm(u, axis=1)
    n = u / gp[:, None]
    u_dot = -np.asarray(ref.j_d, dtype=np.float64)
    n_dot = (u_dot - n * np.einsum("ni,ni->n", n, u_dot)[:, None]) / gp[:, None]
    # R = I + K + K^2 / (1 + c), k = e3 x n, c = e3 . n, and its exact time derivative
    k = np.stack([-n[:, 1], n[:, 0], np.zeros_like(gp)], axis=1)
    k_dot = np.stack([-n_dot[:, 1], n_dot[:, 0], np.zeros_like(gp)], axis=1)
    c, c_dot = n[:, 2], n_dot[:, 2]
    K, K_dot = _hat(k), _hat(k_dot)
    d = (1.0 + c)[:, None, None]
    R = np.eye(3)[None] + K + K @ K / d
    R_dot = K_dot + (K_dot @ K + K @ K_dot) / d - (K @ K) * (c_dot[:, None, None] / d ** 2)
    W = R_dot @ np.transpose(R, (0, 2, 1))
    w = np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], axis=1) / 2.0
    return ReferenceFrame(R=R, gain=gp / g, w=w)


def _rot_t(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R^T v, batched: R (N, 3, 3), v (N, 3)."""
    return np.einsum("nji,nj->ni", R, v)


def to_reference_frame(state: QuadState, ref: Reference, frame: ReferenceFrame) -> tuple[QuadState, Reference]:
    """(state, reference) as the wrapped controller sees them (module docstring): the vehicle's
    errors resolved in the tilted frame, against a fixed goal at the origin."""
    Rf = frame.R
    ex = state.x - ref.x_d
    ev = state.v - ref.v_d - np.cross(frame.w, ex)
    st = QuadState(_rot_t(Rf, ex), _rot_t(Rf, ev), np.transpose(Rf, (0, 2, 1)) @ state.R,
                   state.Omega - _rot_t(state.R, frame.w))
    z = np.zeros_like(ex)
    r = Reference(x_d=z, v_d=z.copy(), a_d=z.copy(), j_d=z.copy(), s_d=z.copy(),
                  b1d=_rot_t(Rf, ref.b1d), b1d_dot=_rot_t(Rf, ref.b1d_dot - np.cross(frame.w, ref.b1d)),
                  b1d_ddot=_rot_t(Rf, ref.b1d_ddot))
    return st, r


def feed_forward(controller, state: QuadState, ref: Reference, dt: float, g: float = GRAVITY):
    """(f (N,) [N], M (N, 3) [N m]) of ``controller`` flown in the reference frame."""
    frame = reference_frame(ref, g)
    st, r = to_reference_frame(state, ref, frame)
    f, M = controller(st, r, dt)
    return np.asarray(f) * frame.gain, M


class FeedForward:
    """Wraps any controller (``(state, ref, dt) -> (f, M)``, optional ``reset``) with the reference
    feed-forward; named ``<name> +ff``."""

    def __init__(self, controller, g: float = GRAVITY):
        self.controller, self.g = controller, float(g)
        self.name = feedforward_label(getattr(controller, "name", "controller"))

    def reset(self, n: int, rng: np.random.Generator | None = None) -> None:
        if hasattr(self.controller, "reset"):
            self.controller.reset(n, rng)

    def __call__(self, state: QuadState, ref: Reference, dt: float):
        return feed_forward(self.controller, state, ref, dt, self.g)
