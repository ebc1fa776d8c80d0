"""Trained policies as controllers: fly a run's actors through the same flight tests as the
geometric controller.

    ctrl = PolicyController.from_run(run_dir)          # actor_<agent>.pt + actor_<agent>.json
    log = fly(ctrl, "figure8")                         # equirotor.evaluation.fly
    rows = compare_with_geometric(run_dir, "figure8")  # {name: flight metrics}

Per control step ``ctrl(state, ref, dt)`` reproduces exactly what the training env does:
    1. leaky integrals (definitions §3) advanced once with the physical errors of (state, ref) -- except on
       the first call after ``reset``, where they are zero, as in the env's first observation;
    2. observations by the env's pure ``observe`` function (same normalisation constants);
    3. the deterministic actors (TD3 actor / mean of a stochastic actor);
    4. normalised actions -> commanded (f, M) by the env's :class:`ActionScale` (the modular tau ->
       (M1, M2) conversion included).
With ``feedforward=True`` all of this runs in the reference's tilted frame
(:mod:`equirotor.control.feedforward`, definitions §9): the same policy, handed the reference's
acceleration by a change of frame, tracks moving references without the lag of a fixed-goal policy.
"""
from __future__ import annotations

import numpy as np
import torch

from ..control.feedforward import feed_forward, feedforward_label
from ..dynamics.state import QuadState
from ..envs.actions import ActionScale
from ..envs.integrals import leaky_update
from ..envs.layout import AGENTS
from ..envs.observe import normalised_errors, observe_from
from ..envs.scales import ObsScale
from ..nets import keep_cached_weights
from ..rundir import load_policy
from ..tasks.base import Reference
from .flight import fly
from .metrics import crash_summary, flight_metrics

__all__ = ["PolicyController", "load_actors", "compare_with_geometric"]


def load_actors(run_dir) -> tuple[dict, dict]:
    """({agent: actor module in eval mode}, {agent: sidecar dict}) from a run directory (or any folder
    holding actor_<agent>.pt / actor_<agent>.json; :func:`equirotor.rundir.load_policy`). Raises
    ValueError naming what is missing."""
    run = load_policy(run_dir)
    return run.actors, run.sides


class PolicyController:
    """A trained policy with the controller interface ``(state, ref, dt) -> (f (N,), M (N, 3))``.

    Args:
        actors: {agent: module}; deterministic actors return actions, stochastic ones are run with
            their mean (``sample(obs, deterministic=True)``).
        framework: "mono" or "mod".
        action_scale: the env's :class:`ActionScale` used in training.
        obs_scale: the env's :class:`ObsScale` used in training.
        alpha, beta: leak rates of the integrals [1/s] used in training.
        name: label in flight logs / tables (" +ff" is appended with ``feedforward``).
        feedforward: fly in the reference frame of :mod:`equirotor.control.feedforward` (off: the
            paper's controller, the network alone; identical on a fixed goal).
    """

    def __init__(self, actors: dict, framework: str, action_scale: ActionScale = ActionScale(),
                 obs_scale: ObsScale = ObsScale(), alpha: float = 0.01, beta: float = 0.05, name: str = "policy",
                 feedforward: bool = False):
        if framework not in AGENTS:
            raise ValueError(f"framework must be one of {sorted(AGENTS)}, got {framework!r}")
        missing = [a for a in AGENTS[framework] if a not in actors]
        if missing:
            raise ValueError(f"actors lacks agents {missing} of framework {framework!r}")
        self.feedforward = bool(feedforward)
        self.actors, self.framework = dict(actors), framework
        self.name = feedforward_label(name, self.feedforward)
        # EMLP actors build their fused weights once for the whole flight (version checked, so a
        # later in-place change of the weights is still seen); a no-op for the other families
        self._weight_cache = keep_cached_weights(*self.actors.values())
        self.agents = AGENTS[framework]
        self.action_scale, self.obs_scale = action_scale, obs_scale
        self.alpha, self.beta = float(alpha), float(beta)
        self._eIx = self._eIb1 = None
        self._started = False

    @classmethod
    def from_run(cls, run_dir, name: str | None = None, feedforward: bool = False) -> "PolicyController":
        actors, meta = load_actors(run_dir)
        m = next(iter(meta.values()))
        fw = m["build_spec"]["framework"]
        scale = ActionScale(**{k: v for k, v in m["action_scale"].items() if k != "units"})
        obs_scale = ObsScale(**m["obs_scale"])
        label = name or f"{fw}-{m['build_spec']['family']} {m.get('algo', '')}".strip()
        if name is None and m.get("env_steps") is not None:
            label += f" @{int(m['env_steps'])}"
        return cls(actors, fw, scale, obs_scale, m["alpha"], m["beta"], name=label, feedforward=feedforward)

    def reset(self, n: int, rng: np.random.Generator | None = None) -> None:
        self._eIx = np.zeros((int(n), 3))
        self._eIb1 = np.zeros(int(n))
        self._started = False

    @torch.no_grad()
    def actions(self, obs: dict) -> dict:
        out = {}
        for a in self.agents:
            o = torch.as_tensor(obs[a])
            net = self.actors[a]
            act = net.sample(o, deterministic=True)[0] if hasattr(net, "sample") else net(o)
            out[a] = act.numpy().astype(np.float64)
        return out

    def observe(self, state: QuadState, ref: Reference, dt: float) -> dict:
        """Advance the integrals (not on the first call after reset) and return the observations."""
        n = state.n
        if self._eIx is None or self._eIx.shape[0] != n:
            self.reset(n)
        ne = normalised_errors(state, ref, self._eIx, self._eIb1, self.obs_scale)
        if self._started:
            self._eIx = leaky_update(self._eIx, ne.raw.ex, self.alpha, dt)
            self._eIb1 = leaky_update(self._eIb1, ne.raw.eb1, self.beta, dt)
            ne = normalised_errors(state, ref, self._eIx, self._eIb1, self.obs_scale)
        self._started = True
        return observe_from(ne, self.framework)

    def __call__(self, state: QuadState, ref: Reference, dt: float):
        if self.feedforward:
            return feed_forward(self._wrench, state, ref, dt)
        return self._wrench(state, ref, dt)

    def _wrench(self, state: QuadState, ref: Reference, dt: float):
        act = self.actions(self.observe(state, ref, dt))
        if self.framework == "mono":
            return self.action_scale.mono_wrench(act["mono"])
        return self.action_scale.modular_wrench(act["trans"], act["yaw"], state.R, state.Omega)


def compare_with_geometric(run_dir, trajectory="figure8", feedforward=(False,), **fly_kwargs) -> dict:
    """{name: flight metrics (definitions §8) and :func:`~equirotor.evaluation.metrics.crash_summary`} of the run's
    policy and the geometric controller on the same flight test (rows for
    :func:`equirotor.evaluation.format_metrics_table`, which then shows a "crashed" column).
    ``feedforward``: the policy's rows, one per value (False: the network alone, True: with the
    reference feed-forward)."""
    def flown(controller):
        log = fly(controller, trajectory, **fly_kwargs)
        return {**flight_metrics(log), **crash_summary(log)}

    rows = {"geometric": flown("geometric")}
    for ff in feedforward:
        ctrl = PolicyController.from_run(run_dir, feedforward=ff)
        rows[ctrl.name] = flown(ctrl)
    return rows
