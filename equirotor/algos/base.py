"""The interface every learning algorithm implements, and the registry the trainer builds them from.

The trainer (:mod:`equirotor.algos.trainer`) talks to an algorithm only through :class:`Algorithm`:

    algo = build_algorithm("td3", problem, config, seed)
    obs, _ = env.reset(seed=...)
    while env_steps < total:
        actions = algo.act(obs, explore=True)                 # dict agent -> (N, act_dim) in [-1, 1]
        next_obs, rewards, terminated, truncated, info = env.step(actions)
        algo.record(obs, actions, rewards, final_obs, terminated, truncated)   # once per vector-env step
        env_steps += N
        logs = algo.update(env_steps)                         # 0, 1 or several gradient steps
        obs = next_obs

Generic over K agents: ``problem.agents`` is ``("mono",)`` for the monolithic framework (K = 1) and
``("trans", "yaw")`` for the modular one (K = 2). Every per-agent quantity is a ``dict`` keyed by agent
name, in the order of ``problem.agents``.

Conventions shared by all algorithms:
- Observations are the env's normalised float32 vectors (N, obs_dim[agent]); actions are in [-1, 1]
  (N, act_dim[agent]). ``act`` never returns values outside [-1, 1].
- ``record(obs, actions, rewards, next_obs, terminated, truncated)``: ``obs``/``actions`` are exactly
  what was passed to / returned by the preceding ``act`` call (so an on-policy algorithm may cache
  log-probabilities or values computed in ``act`` and consume them here); ``next_obs`` is the true
  successor observation, i.e. ``info["final_obs"]`` (which equals the returned obs on rows that did
  not end). ``terminated`` (crash) and ``truncated`` (time limit, or the trainer's segment boundary)
  are (N,) bool arrays shared by all agents. Bootstrapping masks only on termination.
- ``update(env_steps)``: ``env_steps`` is the trainer's total number of vehicle-steps collected so far
  (monotone). The algorithm decides how many gradient steps to take; off-policy algorithms use
  :class:`UpdateCredit` so that fractional rates (0.1 = one gradient step every 10 vehicle-steps)
  are exact. Returns scalar logs (floats) of the last gradient step, empty if none happened.
- Randomness: an algorithm draws only from its own generators ``self.torch_gen`` (exploration noise,
  target smoothing, regulariser noise, minibatch indices) and ``self.np_rng``; both are part of
  ``state_dict`` so that a resumed run reproduces the uninterrupted one bit for bit on CPU.
- ``state_dict()`` holds everything needed to resume (networks, targets, optimisers, counters,
  RNG states, replay buffer) using only tensors, ints, floats, bools, str, None, lists, tuples and
  dicts, so ``torch.load(path, weights_only=True)`` reads it.
- ``actor_state()``: ``{agent: actor.state_dict()}`` only, for actor files (evaluation / export);
  ``actor_spec()`` says how to rebuild each actor (builder kind, family, hidden sizes).
"""
from __future__ import annotations

import abc
import contextlib
import copy
from dataclasses import dataclass
from fractions import Fraction
from typing import ClassVar, Mapping

import numpy as np
import torch

from ..envs.layout import AGENTS, act_layout
from ..envs.observe import equilibrium_observation
from ..nets import build_actor, build_critic, build_stochastic_actor, keep_cached_weights
from .buffer import ReplayBuffer
from .optim import clip_grad_norm, clip_member_groups, make_adamw, set_grads
from .regularizers import RegWeights, hover_action_from_env
from .schedules import lr_schedules, set_lr

__all__ = [
    "ProblemSpec", "Algorithm", "UpdateCredit", "register_algorithm", "get_algorithm",
    "build_algorithm", "algorithm_names", "numpy_rng_state", "set_numpy_rng_state", "random_actions",
    "build_twin_q_critics", "OffPolicyAlgorithm", "make_adamw", "frozen_copy", "seeded_init",
    "centralised_critics", "module_states", "load_module_states",
]


@dataclass(frozen=True)
class ProblemSpec:
    """What an algorithm needs to know about the environment it learns on.

    Attributes:
        framework: "mono" or "mod".
        agents: agent names, ("mono",) or ("trans", "yaw").
        obs_dims: {agent: observation size} (mono 23; trans 15, yaw 3).
        act_dims: {agent: action size} (mono 4; trans 4, yaw 1).
        hover_action: {agent: (act_dim,) float32 array}: the normalised action that commands hover
            (total thrust f = m g mapped onto [-1, 1] by the env's ActionScale, moments / tau zero);
            the target of the magnitude regulariser (definitions §7).
        num_envs: vehicles stepped per ``env.step`` call (N), i.e. rows per ``record`` call.
    """

    framework: str
    agents: tuple
    obs_dims: Mapping[str, int]
    act_dims: Mapping[str, int]
    hover_action: Mapping[str, np.ndarray]
    num_envs: int = 1

    def __post_init__(self):
        if self.framework not in AGENTS:
            raise ValueError(f"ProblemSpec.framework must be one of {sorted(AGENTS)}, got {self.framework!r}")
        agents = tuple(self.agents)
        if agents != AGENTS[self.framework]:
            raise ValueError(
                f"ProblemSpec.agents for framework {self.framework!r} must be "
                f"{AGENTS[self.framework]}, got {agents}"
            )
        object.__setattr__(self, "agents", agents)
        for name in ("obs_dims", "act_dims", "hover_action"):
            d = getattr(self, name)
            if set(d) != set(agents):
                raise ValueError(f"ProblemSpec.{name} must have one entry per agent {agents}, got keys {sorted(d)}")
        hov = {}
        for a in agents:
            h = np.asarray(self.hover_action[a], dtype=np.float32).reshape(-1)
            if h.shape != (int(self.act_dims[a]),) or not np.all(np.abs(h) <= 1.0):
                raise ValueError(
                    f"ProblemSpec.hover_action[{a!r}] must have shape ({self.act_dims[a]},) "
                    f"with entries in [-1, 1], got {h}"
                )
            hov[a] = h
        object.__setattr__(self, "hover_action", hov)
        object.__setattr__(self, "obs_dims", {a: int(self.obs_dims[a]) for a in agents})
        object.__setattr__(self, "act_dims", {a: int(self.act_dims[a]) for a in agents})
        if int(self.num_envs) < 1:
            raise ValueError(f"ProblemSpec.num_envs must be >= 1, got {self.num_envs}")

    @property
    def joint_obs_dim(self) -> int:
        return sum(self.obs_dims.values())

    @property
    def joint_act_dim(self) -> int:
        return sum(self.act_dims.values())

    @classmethod
    def from_env(cls, env) -> "ProblemSpec":
        """Build from a :class:`equirotor.envs.QuadVecEnv` (hover action from its ActionScale)."""

        return cls(
            framework=env.framework if hasattr(env, "framework") else _framework_of(env.agents),
            agents=tuple(env.agents),
            obs_dims=dict(env.obs_dims),
            act_dims=dict(env.act_dims),
            hover_action=hover_action_from_env(env),
            num_envs=int(env.num_envs),
        )

    def to_json(self) -> dict:
        return {
            "framework": self.framework, "agents": list(self.agents), "obs_dims": dict(self.obs_dims),
            "act_dims": dict(self.act_dims), "hover_action": {a: v.tolist() for a, v in self.hover_action.items()},
            "num_envs": self.num_envs,
        }


def _framework_of(agents) -> str:
    for fw, ag in AGENTS.items():
        if tuple(agents) == ag:
            return fw
    raise ValueError(f"agents {tuple(agents)} match no framework; expected one of {AGENTS}")


class UpdateCredit:
    """Exact fractional update counting: ``rate`` gradient steps per vehicle-step.

    ``rate`` is turned into a Fraction (0.1 -> 1/10 exactly), so 10 vehicle-steps always give one
    gradient step, never 0.99999 of one. ``take(new_env_steps)`` returns the integer number of
    gradient steps now due and keeps the remainder.
    """

    def __init__(self, rate: float):
        r = Fraction(str(rate)).limit_denominator(10**6)
        if r <= 0:
            raise ValueError(f"updates_per_step must be > 0, got {rate}")
        self.rate = r
        self.credit = Fraction(0)

    def take(self, new_env_steps: int) -> int:
        if new_env_steps < 0:
            raise ValueError(f"env_steps must not decrease (got a step of {new_env_steps})")
        self.credit += self.rate * int(new_env_steps)
        n = int(self.credit)  # floor, credit >= 0
        self.credit -= n
        return n

    def state_dict(self) -> dict:
        return {"num": self.credit.numerator, "den": self.credit.denominator}

    def load_state_dict(self, s: dict) -> None:
        self.credit = Fraction(int(s["num"]), int(s["den"]))


def module_states(x):
    """``state_dict()`` of a module / optimiser (anything with one), or of each one in a dict or list
    of them, in the same nesting."""
    if isinstance(x, dict):
        return {k: module_states(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [module_states(v) for v in x]
    return x.state_dict()


def load_module_states(x, s) -> None:
    """Inverse of :func:`module_states`: ``load_state_dict`` into each object of ``x``."""
    if isinstance(x, dict):
        for k, v in x.items():
            load_module_states(v, s[k])
    elif isinstance(x, (list, tuple)):
        if len(s) != len(x):
            raise ValueError(f"checkpoint holds {len(s)} states where this algorithm has {len(x)}")
        for v, sv in zip(x, s):
            load_module_states(v, sv)
    else:
        x.load_state_dict(s)


def numpy_rng_state(rng: np.random.Generator) -> dict:
    """Generator state as plain ints / str (weights_only-loadable). PCG64 state ints exceed 64 bits,
    so they are stored as decimal strings."""
    st = rng.bit_generator.state
    return {
        "bit_generator": st["bit_generator"],
        "state": str(st["state"]["state"]), "inc": str(st["state"]["inc"]),
        "has_uint32": int(st["has_uint32"]), "uinteger": int(st["uinteger"]),
    }


def set_numpy_rng_state(rng: np.random.Generator, s: dict) -> None:
    if s["bit_generator"] != rng.bit_generator.state["bit_generator"]:
        raise ValueError(f"numpy RNG kind mismatch: checkpoint has {s['bit_generator']}")
    rng.bit_generator.state = {
        "bit_generator": s["bit_generator"],
        "state": {"state": int(s["state"]), "inc": int(s["inc"])},
        "has_uint32": int(s["has_uint32"]), "uinteger": int(s["uinteger"]),
    }


class Algorithm(abc.ABC):
    """Base class of TD3 / SAC / PPO (see the module docstring for the calling contract).

    Subclasses set ``name`` (registry key), ``actor_kind`` ("deterministic": nets.build_actor;
    "stochastic": nets.build_stochastic_actor, evaluated with ``deterministic=True``) and
    ``off_policy``; they implement ``act``, ``record`` and ``update``, and build their networks with
    :meth:`build_networks` (actors from :meth:`make_actor`, critics from :meth:`make_critics`) and
    :meth:`_init_actors`. The base class holds the seeds, counters, RNG state, the hyperparameters
    every algorithm shares (gamma, grad_clip, regulariser weights, lr schedules, hover actions) and
    the actors' state I/O; subclasses extend ``_algo_state`` / ``_load_algo_state`` with what they
    add (calling ``super()``).

    Constructor: ``Algo(problem: ProblemSpec, config: TrainConfig, seed: int, device="cpu")``.
    ``config`` is an :class:`equirotor.algos.config.TrainConfig` (framework, family, ctde, lrs,
    batch size, per-algorithm sub-config ``config.td3`` / ``config.sac`` / ``config.ppo``, ...).
    """

    name: ClassVar[str] = ""
    actor_kind: ClassVar[str] = "deterministic"
    off_policy: ClassVar[bool] = True
    #: stochastic actors: log-std from the trunk (True, SAC) or a state-independent parameter (False, PPO)
    state_dependent_std: ClassVar[bool] = True

    def __init__(self, problem: ProblemSpec, config, seed: int, device: str | torch.device = "cpu"):
        self.problem = problem
        self.config = config
        self.agents: tuple = problem.agents
        self.seed = int(seed)
        self.device = torch.device(device)
        # Own generators: nothing an algorithm draws touches numpy/torch global state.
        self.torch_gen = torch.Generator(device="cpu").manual_seed(self.seed)
        self.np_rng = np.random.default_rng(self.seed)
        self.env_steps = 0      # vehicle-steps seen by record()
        self.grad_steps = 0     # critic (or PPO minibatch) gradient steps taken
        # hyperparameters every algorithm shares
        self.gamma, self.grad_clip = config.gamma, config.grad_clip
        self.reg = RegWeights.from_config(config)
        self.actor_lr, self.critic_lr = lr_schedules(config)
        self.hover = {a: torch.as_tensor(problem.hover_action[a], device=self.device) for a in self.agents}

    # ---- construction --------------------------------------------------------------------------
    @classmethod
    def build_networks(cls, problem: ProblemSpec, config, seed: int):
        """(actors {agent: module}, critics, centralised): every agent's actor (agent order), then the
        critics, under a forked, seeded global torch RNG, so initialisation depends on ``seed`` only and
        the caller's global RNG is untouched."""
        centralised = centralised_critics(problem, config)
        with seeded_init(seed):
            actors = {a: cls.make_actor(problem, config, a) for a in problem.agents}
            critics = cls.make_critics(problem, config, centralised)
        return actors, critics, centralised

    @classmethod
    def make_actor(cls, problem: ProblemSpec, config, agent: str) -> torch.nn.Module:
        """The actor of ``agent`` for ``actor_kind`` (family ``config.net``)."""

        fw, fam, hidden = problem.framework, config.net, config.actor_hidden
        anchor = (equilibrium_observation(agent), problem.hover_action[agent]) if config.actor_anchor else None
        if cls.actor_kind == "deterministic":
            return build_actor(fw, agent, fam, hidden=hidden, anchor=anchor)
        return build_stochastic_actor(fw, agent, fam, hidden=hidden, state_dependent_std=cls.state_dependent_std,
                                      anchor=anchor)

    @classmethod
    def make_critics(cls, problem: ProblemSpec, config, centralised: bool):
        """The critics (any structure the subclass consumes); none by default."""
        return None

    def _init_actors(self, actors: dict, weight_decay: float, joint_opt: bool = False) -> None:
        """The actors on the device, their parameter lists (cached once: module traversal costs more
        than the tiny matmuls here) and AdamW: one over all actors (``joint_opt``; elementwise, same lr,
        so identical to one per actor in one step call) or one per actor ({agent: AdamW})."""
        self.actor = {a: m.to(self.device) for a, m in actors.items()}
        self._actor_params = {a: list(m.parameters()) for a, m in self.actor.items()}
        self._all_actor_params = [p for a in self.agents for p in self._actor_params[a]]
        lr = self.config.actor_lr
        self.actor_opt = (make_adamw(self._all_actor_params, lr, weight_decay) if joint_opt else
                          {a: make_adamw(self._actor_params[a], lr, weight_decay) for a in self.agents})

    # ---- the trainer's calls -------------------------------------------------------------------
    @abc.abstractmethod
    def act(self, obs: dict, explore: bool) -> dict:
        """obs {agent: (N, obs_dim) float32} -> {agent: (N, act_dim) float32 in [-1, 1]}.
        ``explore=False``: the deterministic policy (mean / noiseless actor); it must not draw from
        the algorithm's generators (evaluation runs between training steps must not shift them)."""

    @abc.abstractmethod
    def record(self, obs: dict, actions: dict, rewards: dict, next_obs: dict,
               terminated: np.ndarray, truncated: np.ndarray) -> None:
        """Store one vector-env step of N rows; implementations must add N to ``self.env_steps``."""

    @abc.abstractmethod
    def update(self, env_steps: int) -> dict:
        """Take the gradient steps now due; returns {name: float} logs (may be empty)."""

    def actors(self) -> dict:
        """{agent: torch.nn.Module} the current actors (deterministic or stochastic per actor_kind)."""
        return dict(self.actor)

    def actor_spec(self) -> dict:
        """{agent: dict} how to rebuild each actor, written next to actor_<agent>.pt as JSON: the nets'
        ``build_spec`` (builder, framework, agent, family, hidden, ...) plus obs/act sizes."""
        out = {}
        for a, m in self.actors().items():
            spec = dict(getattr(m, "build_spec", {}))
            spec.setdefault("builder", "actor" if self.actor_kind == "deterministic" else "stochastic_actor")
            spec.setdefault("framework", self.problem.framework)
            spec.setdefault("agent", a)
            spec.setdefault("family", self.config.net)
            out[a] = {"build_spec": spec, "actor_kind": self.actor_kind, "algo": self.name,
                      "obs_dim": self.problem.obs_dims[a], "act_dim": self.problem.act_dims[a]}
        return out

    def actor_state(self) -> dict:
        """{agent: actor state_dict} (tensors only) for actor-only files."""
        return {a: {k: v.detach().clone() for k, v in m.state_dict().items()} for a, m in self.actors().items()}

    # ---- checkpointing -------------------------------------------------------------------------
    def _algo_state(self) -> dict:
        """Networks, targets, optimisers, buffers, algorithm counters (weights_only-loadable): here the
        actors and their optimiser(s); subclasses add what they build."""
        return {"actor": module_states(self.actor), "actor_opt": module_states(self.actor_opt)}

    def _load_algo_state(self, state: dict) -> None:
        """Inverse of _algo_state (subclasses check compatibility before calling ``super()``)."""
        load_module_states(self.actor, state["actor"])
        load_module_states(self.actor_opt, state["actor_opt"])

    def state_dict(self) -> dict:
        return {
            "algo": self.name,
            "seed": self.seed,
            "env_steps": int(self.env_steps),
            "grad_steps": int(self.grad_steps),
            "torch_gen": self.torch_gen.get_state(),
            "np_rng": numpy_rng_state(self.np_rng),
            "impl": self._algo_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("algo") != self.name:
            raise ValueError(f"checkpoint is for algorithm {state.get('algo')!r}, not {self.name!r}")
        self.seed = int(state["seed"])
        self.env_steps = int(state["env_steps"])
        self.grad_steps = int(state["grad_steps"])
        self.torch_gen.set_state(state["torch_gen"])
        set_numpy_rng_state(self.np_rng, state["np_rng"])
        self._load_algo_state(state["impl"])

    # ---- helpers shared by implementations ----------------------------------------------------
    def _obs_tensors(self, obs: dict) -> dict:
        return {a: torch.as_tensor(np.asarray(obs[a], dtype=np.float32), device=self.device) for a in self.agents}

    def _check_obs(self, obs: dict) -> None:
        for a in self.agents:
            if a not in obs:
                raise ValueError(f"obs is missing agent {a!r}; expected agents {self.agents}")
            o = obs[a]
            if o.ndim != 2 or o.shape[1] != self.problem.obs_dims[a]:
                raise ValueError(f"obs[{a!r}] must have shape (N, {self.problem.obs_dims[a]}), got {tuple(o.shape)}")


_REGISTRY: dict[str, type] = {}


def register_algorithm(name: str):
    """Class decorator: ``@register_algorithm("td3") class TD3(Algorithm): ...``."""

    def deco(cls):
        if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
            raise TypeError(f"register_algorithm({name!r}) must decorate an Algorithm subclass")
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"algorithm {name!r} is already registered ({_REGISTRY[name].__qualname__})")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


# The registry is filled by importing the algorithm modules, which equirotor.algos (always imported
# before this module) does.
def algorithm_names() -> tuple:
    return tuple(sorted(_REGISTRY))


def get_algorithm(name: str) -> type:
    if name not in _REGISTRY:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {sorted(_REGISTRY)}")
    return _REGISTRY[name]


def build_algorithm(name: str, problem: ProblemSpec, config, seed: int, device="cpu") -> Algorithm:
    return get_algorithm(name)(problem, config, seed, device=device)


def random_actions(agent: str, n: int, gen: torch.Generator) -> torch.Tensor:
    """(n, act_dim) uniform random actions of ``agent`` (warm-up exploration): scalar components
    U(-1, 1), "vec" fields uniform in the unit ball (the range of the radial squash)."""

    lay = act_layout(agent)
    a = torch.rand((n, lay.dim), generator=gen) * 2 - 1
    for s in lay.vec_starts():
        d = torch.randn((n, 3), generator=gen)
        d = d / d.norm(dim=1, keepdim=True).clamp_min(1e-12)
        a[:, s:s + 3] = d * torch.rand((n, 1), generator=gen).pow(1.0 / 3.0)
    return a


@contextlib.contextmanager
def seeded_init(seed: int):
    """Build networks inside this: the global torch RNG is forked and seeded, so initialisation depends
    on ``seed`` only and the caller's global RNG is left untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def centralised_critics(problem: "ProblemSpec", config) -> bool:
    """Whether critics see the joint observation (and action): always for mono, CTDE for mod."""
    return problem.framework == "mono" or bool(config.ctde)


def build_twin_q_critics(problem: "ProblemSpec", config, centralised: bool, stack: bool = True):
    """Twin Q critics of every agent as ``[(module, [(agent, (member_1, member_2))])]``.

    Centralised critics of all K agents see the same joint (obs, act), so with ``stack`` they are one
    ensemble of 2K members (agent i owns members 2i, 2i+1): one batched matmul instead of K.
    Otherwise each agent gets its own twin ensemble (centralised or local inputs). Draws from the
    global torch RNG: call it inside :func:`seeded_init`.
    """

    fw, fam = problem.framework, config.critic_family
    if centralised and (len(problem.agents) == 1 or stack):
        K = len(problem.agents)
        net = build_critic(fw, fam, agent=None if fw == "mod" else "mono", kind="q", centralised=True,
                           ensemble=2 * K, hidden=config.critic_hidden, norm=config.critic_norm)
        return [(net, [(a, (2 * i, 2 * i + 1)) for i, a in enumerate(problem.agents)])]
    return [
        (build_critic(fw, fam, agent=a, kind="q", centralised=centralised, ensemble=2, hidden=config.critic_hidden,
                      norm=config.critic_norm),
         [(a, (0, 1))])
        for a in problem.agents
    ]


class OffPolicyAlgorithm(Algorithm):
    """What the replay-buffer algorithms (TD3, SAC) build and share, state I/O included.

    Built here: the actors (``make_actor``) and their AdamW (one over all actors with
    ``joint_actor_opt``, else one per actor), target actors (``target_actors``), twin-Q critic modules
    (``make_critics``: ``[(module, [(agent, (m1, m2))])]``), their frozen targets and one AdamW per
    module, the replay buffer and the exact fractional update credit from ``learning_starts`` on.
    Shared mechanics: acting (uniform random warm-up, then :meth:`policy_action`), the critic and actor
    optimiser steps, Polyak averaging of all targets at ``tau``.

    Subclasses set ``tau`` and their own hyperparameters, and implement ``policy_action``,
    ``target_values``, ``actor_loss`` and ``gradient_step(env_steps, log)`` (``log``: whether the
    caller keeps the returned logs); ``critic_loss`` is the twin-Q regression of both.
    """

    off_policy = True
    target_actors: ClassVar[bool] = False      # Polyak-averaged copies of the actors (TD3's targets)
    joint_actor_opt: ClassVar[bool] = False    # one AdamW over all actors (checkpoint: one state)

    def __init__(self, problem: ProblemSpec, config, seed: int, device="cpu"):

        super().__init__(problem, config, seed, device)
        c = config
        self.batch_size, self.learning_starts = c.batch_size, c.learning_starts
        actors, critics, self.centralised = self.build_networks(problem, c, seed)
        self._init_actors(actors, c.weight_decay, joint_opt=self.joint_actor_opt)
        self.actor_target = {a: frozen_copy(m) for a, m in self.actor.items()} if self.target_actors else {}
        self.critics = [(m.to(self.device), members) for m, members in critics]
        self.critic_targets = [frozen_copy(m) for m, _ in self.critics]
        self._critic_params = [list(m.parameters()) for m, _ in self.critics]
        self.critic_opt = [make_adamw(ps, c.critic_lr, c.weight_decay) for ps in self._critic_params]
        # targets keep their EMLP fused weights cached for the algorithm's lifetime: rebuilt only after
        # Polyak averaging or a load changed them (version checked); a no-op for the other families
        self._weight_cache = keep_cached_weights(*self.actor_target.values(), *self.critic_targets)
        pairs = [(self.actor[a], t) for a, t in self.actor_target.items()]
        pairs += [(m, t) for (m, _), t in zip(self.critics, self.critic_targets)]
        self._polyak_src = [p for m, _ in pairs for p in m.parameters()]
        self._polyak_dst = [p for _, t in pairs for p in t.parameters()]

        self.buffer = ReplayBuffer(self.agents, problem.obs_dims, problem.act_dims, c.buffer_size, self.device)
        self.credit = UpdateCredit(c.updates_per_step)
        self._counted = 0          # env steps already converted into update credit

    @classmethod
    def make_critics(cls, problem: ProblemSpec, config, centralised: bool):
        return build_twin_q_critics(problem, config, centralised)

    # ---- acting and collecting -----------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: dict, explore: bool) -> dict:
        self._check_obs(obs)
        o = self._obs_tensors(obs)
        n = next(iter(o.values())).shape[0]
        if explore and self.env_steps < self.learning_starts:
            return {a: random_actions(a, n, self.torch_gen).numpy() for a in self.agents}
        return {a: self.policy_action(a, o[a], explore).cpu().numpy().astype(np.float32, copy=False)
                for a in self.agents}

    @abc.abstractmethod
    def policy_action(self, agent: str, obs: torch.Tensor, explore: bool) -> torch.Tensor:
        """(N, act_dim) action of ``agent``'s actor; ``explore`` adds the algorithm's exploration."""

    def record(self, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        self.buffer.add(obs, actions, rewards, next_obs, terminated, truncated)
        self.env_steps += int(np.asarray(terminated).reshape(-1).shape[0])

    # ---- learning ------------------------------------------------------------------------------
    def update(self, env_steps: int) -> dict:
        env_steps = int(env_steps)
        start = max(self._counted, self.learning_starts)
        if env_steps <= start or len(self.buffer) < self.batch_size:
            self._counted = max(self._counted, min(env_steps, start))
            return {}
        n = self.credit.take(env_steps - start)
        self._counted = env_steps
        logs = {}
        for i in range(n):
            logs = self.gradient_step(env_steps, log=(i == n - 1))
        return logs

    @abc.abstractmethod
    def gradient_step(self, env_steps: int, log: bool = True) -> dict:
        """One critic update (and the actor / target updates it triggers); scalar logs."""

    def critic_loss(self, q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """(E,) per-member MSE of Q (E, B) against its targets y (E, B); their sum is minimised, so each
        member's gradient is that of its own loss."""
        return (q - y).pow(2).mean(dim=1)

    def update_critics(self, batch, ys: list, lr: float, log: bool = True) -> dict:
        """One AdamW step (at ``lr``) of every critic module on the sum of its members' ``critic_loss``
        against ``ys`` (one (E, B) tensor per module); grad-norm clip per agent's members. Logs the
        critic loss (mean of the twins) and Q (first twin) per agent."""
        logs = {}
        for (net, members), opt, params, y in zip(self.critics, self.critic_opt, self._critic_params, ys):
            q = net(*self._critic_inputs(members, batch.obs, batch.act))
            per_member = self.critic_loss(q, y)
            set_grads(per_member.sum(), params)
            clip_member_groups(params, [m for _, m in members], self.grad_clip)
            set_lr(opt, lr)
            opt.step()
            if log:
                pm = per_member.detach().view(-1, 2).mean(1).tolist()
                qm = q.detach().view(len(members), 2, -1)[:, 0].mean(1).tolist()
                for i, (agent, _) in enumerate(members):
                    logs[f"critic_loss/{agent}"] = pm[i]
                    logs[f"q/{agent}"] = qm[i]
        return logs

    def update_actors(self, losses: dict, lr: float) -> None:
        """One AdamW step (at ``lr``) of the actors on sum_i L_i (``losses`` {agent: scalar}; agent i's
        loss involves only actor i's parameters): gradients w.r.t. the actors only (the critics are
        inputs here, their .grad untouched), grad-norm clip per agent."""
        set_grads(sum(losses.values()), self._all_actor_params)
        for a in self.agents:
            clip_grad_norm(self._actor_params[a], self.grad_clip)
        for opt in (self.actor_opt.values() if isinstance(self.actor_opt, dict) else (self.actor_opt,)):
            set_lr(opt, lr)
            opt.step()

    @torch.no_grad()
    def polyak(self) -> None:
        """theta' <- theta' + tau (theta - theta') for every target (actors first, then critics)."""
        torch._foreach_lerp_(self._polyak_dst, self._polyak_src, self.tau)

    # ---- critic inputs -------------------------------------------------------------------------
    def _joint(self, parts: dict) -> torch.Tensor:
        return torch.cat([parts[a] for a in self.agents], dim=-1)

    def _critic_inputs(self, members, obs: dict, act: dict):
        """(obs, act) fed to a critic module: joint when centralised, the member's agent's own otherwise."""
        if self.centralised:
            return self._joint(obs), self._joint(act)
        a = members[0][0]
        return obs[a], act[a]

    def target_q(self, next_obs: dict, next_act: dict) -> list:
        """[(Q' (E, B), members)] of every target critic module at (s', a')."""
        return [(t(*self._critic_inputs(members, next_obs, next_act)), members)
                for (_, members), t in zip(self.critics, self.critic_targets)]

    def q_of_own_actions(self, batch, new_act: dict) -> list:
        """[(Q (E, B), members)] of every critic module where agent i's members see a_i := new_act[i]:
        in the joint action (the other agents' actions from ``batch``) when centralised, with its own
        observation otherwise. The rows of a stacked module follow the agents' order, so its input is
        one (E, B, act) stack."""
        out = []
        for net, members in self.critics:
            if self.centralised:
                acts = []
                for agent, _ in members:
                    joint_i = self._joint({b: (new_act[b] if b == agent else batch.act[b]) for b in self.agents})
                    acts += [joint_i, joint_i]
                q = net(self._joint(batch.obs), torch.stack(acts, 0))
            else:
                agent = members[0][0]
                q = net(batch.obs[agent], new_act[agent])
            out.append((q, members))
        return out

    # ---- checkpointing -------------------------------------------------------------------------
    def _algo_state(self) -> dict:
        s = super()._algo_state()
        if self.target_actors:
            s["actor_target"] = module_states(self.actor_target)
        s.update({
            "critic": module_states([m for m, _ in self.critics]),
            "critic_target": module_states(self.critic_targets),
            "critic_opt": module_states(self.critic_opt),
            "buffer": self.buffer.state_dict(),
            "credit": self.credit.state_dict(),
            "counted": int(self._counted),
        })
        return s

    def _load_algo_state(self, s: dict) -> None:
        if len(s["critic"]) != len(self.critics):
            raise ValueError(f"checkpoint has {len(s['critic'])} critic modules, this {self.name.upper()} has "
                             f"{len(self.critics)} (ctde / td3.stack_critics differ?)")
        super()._load_algo_state(s)
        if self.target_actors:
            load_module_states(self.actor_target, s["actor_target"])
        load_module_states([m for m, _ in self.critics], s["critic"])
        load_module_states(self.critic_targets, s["critic_target"])
        load_module_states(self.critic_opt, s["critic_opt"])
        self.buffer.load_state_dict(s["buffer"])
        self.credit.load_state_dict(s["credit"])
        self._counted = int(s["counted"])


def frozen_copy(m: torch.nn.Module) -> torch.nn.Module:
    """A deep copy of ``m`` with gradients off (target networks)."""
    t = copy.deepcopy(m)
    t.requires_grad_(False)
    return t
