"""Observations (definitions §4) as a pure function of (state, reference, integrals).

``observe`` builds every agent's observation in the exact field order of
:mod:`equirotor.envs.layout` (MONO_OBS (23), TRANS_OBS (15), YAW_OBS (3)) from the physical errors of
:func:`equirotor.tasks.tracking_errors`, normalised by :class:`~equirotor.envs.scales.ObsScale`.
Flight tests and exported policies reuse it; the environment's compiled hot path
(:mod:`equirotor.envs._kernels`) computes the same numbers and is tested against this function.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics.state import QuadState
from ..tasks.base import Reference
from ..tasks.errors import TrackingErrors, tracking_errors
from .layout import AGENTS, obs_layout
from .scales import ObsScale, clip_vec

__all__ = ["NormalisedErrors", "normalised_errors", "observe", "observe_from", "is_crash", "equilibrium_observation"]


@dataclass
class NormalisedErrors:
    """Normalised, clipped errors of N vehicles (float64; every component in [-1, 1]).

    Shapes: ex, eIx, ev, ew12 (N, 3) inertial; b1, b2, b3 (N, 3) the columns of R; eW (N, 3) body;
    eb1, eIb1, eb1_dot (N,). ``raw`` holds the physical errors they came from.
    """

    ex: np.ndarray
    eIx: np.ndarray
    ev: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    b3: np.ndarray
    eb1: np.ndarray
    eIb1: np.ndarray
    eW: np.ndarray
    ew12: np.ndarray
    eb1_dot: np.ndarray
    raw: TrackingErrors

    def field(self, name: str) -> np.ndarray:
        """The (N, size) block of a layout field name."""
        a = getattr(self, name)
        return a[:, None] if a.ndim == 1 else a


def normalised_errors(state: QuadState, ref: Reference, eIx, eIb1, scale: ObsScale = ObsScale()) -> NormalisedErrors:
    """Normalised errors of ``state`` against ``ref`` with leaky integrals eIx (N, 3) [m s] and
    eIb1 (N,) [rad s]."""
    n = state.n
    eIx = np.asarray(eIx, dtype=np.float64)
    eIb1 = np.asarray(eIb1, dtype=np.float64)
    if eIx.shape != (n, 3) or eIb1.shape != (n,):
        raise ValueError(f"integrals must have shapes eIx ({n}, 3) and eIb1 ({n},), got {eIx.shape} and {eIb1.shape}")
    te = tracking_errors(state.x, state.v, state.R, state.Omega, ref)
    c1 = lambda a: np.clip(a, -1.0, 1.0)  # noqa: E731
    return NormalisedErrors(
        ex=clip_vec(te.ex / scale.x),
        eIx=clip_vec(eIx / scale.eIx),
        ev=clip_vec(te.ev / scale.v),
        b1=state.R[:, :, 0].copy(), b2=state.R[:, :, 1].copy(), b3=state.R[:, :, 2].copy(),
        eb1=c1(te.eb1 / scale.eb1),
        eIb1=c1(eIb1 / scale.eIb1),
        eW=c1(te.eW / scale.Omega),
        ew12=clip_vec(te.ew12 / scale.Omega),
        eb1_dot=c1(te.eb1_dot / scale.Omega),
        raw=te,
    )


def observe_from(ne: NormalisedErrors, framework: str = "mono") -> dict[str, np.ndarray]:
    """Per-agent float32 observations of normalised errors, in layout order."""
    if framework not in AGENTS:
        raise ValueError(f"unknown framework {framework!r}; choose one of {sorted(AGENTS)}")
    return {
        agent: np.concatenate([ne.field(f.name) for f in obs_layout(agent).fields], axis=1).astype(np.float32)
        for agent in AGENTS[framework]
    }


def observe(state: QuadState, ref: Reference, eIx, eIb1, framework: str = "mono",
            scale: ObsScale = ObsScale()) -> dict[str, np.ndarray]:
    """Observations {agent: (N, obs_dim) float32} of ``framework`` ("mono" -> o_mono (23);
    "mod" -> o_trans (15), o_yaw (3)) of N vehicles in ``state`` tracking ``ref`` with leaky
    integrals eIx (N, 3) [m s], eIb1 (N,) [rad s]. Field order: :mod:`equirotor.envs.layout`."""
    if framework not in AGENTS:
        raise ValueError(f"unknown framework {framework!r}; choose one of {sorted(AGENTS)}")
    return observe_from(normalised_errors(state, ref, eIx, eIb1, scale), framework)


def equilibrium_observation(agent: str) -> np.ndarray:
    """(obs_dim,) float32 observation of ``agent`` ("mono", "trans" or "yaw") at the hover equilibrium:
    at rest on a fixed goal, level with heading e1 (R = I), integrals zero. Every error is zero and the
    attitude columns are the unit vectors, so no normalisation constant enters it."""
    for framework, agents in AGENTS.items():
        if agent in agents:
            z = np.zeros((1, 3))
            o = observe(QuadState.hover(1), Reference.zeros(1), z, np.zeros(1), framework)[agent][0]
            return o + np.float32(0.0)  # + 0 turns the -0.0 entries into 0.0
    raise ValueError(f"unknown agent {agent!r}; choose one of {[a for ags in AGENTS.values() for a in ags]}")


def is_crash(te: TrackingErrors, scale: ObsScale = ObsScale()) -> np.ndarray:
    """(N,) bool: any component of e_x / x, e_v / v or e_Omega / Omega reaches 1 in magnitude (or is
    not finite), from the physical errors ``te``."""
    q = np.concatenate([te.ex / scale.x, te.ev / scale.v, te.eW / scale.Omega], axis=1)
    return ~np.all(np.abs(q) < 1.0, axis=1)
