"""Build the actors and critics of every framework and network family (definitions §7).

    build_actor(framework, agent, family, hidden=None, ensemble=None, dtype=torch.float32) -> Actor
    build_stochastic_actor(framework, agent, family, ...) -> StochasticActor
    build_critic(framework, family, agent=None, kind="q", centralised=True, ensemble=2, hidden=None, ...)
        -> Critic

framework in {"mono", "mod"}; agent in {"mono"} / {"trans", "yaw"}; family in:
    "mlp":  plain MLP trunk (no symmetry; the baseline),
    "inv":  invariant-feature trunk (:mod:`equirotor.nets.invariant`), exactly equivariant,
    "emlp": the EMLP trunk of :mod:`equirotor.nets.emlp` (``EMLP(in_layout, out_layout, group,
            hidden_channels, ensemble, dtype)``), exactly equivariant.
The group of each network comes from :data:`equirotor.symmetry.framework_groups` ("trivial" for mlp).

Default sizes (paper): critics 2 x 62, mono actor 2 x 24, translational actor 2 x 16, yaw actor 2 x 4
(hidden widths for mlp / inv, channels for emlp). mlp / inv: tanh hidden activation and orthogonal
init by default (see :mod:`equirotor.nets.mlp`); emlp has its own gated nonlinearity and init.
Every family gets the same heads (squash, distributions), so families differ only in the trunk.

Inputs: the mono critic sees (mono_obs 23, mono_act 4); the centralised ("CTDE") modular critic sees
concat(trans_obs, yaw_obs) (18) and concat(trans_act, yaw_act) (5), invariant under SO(2) x Z2;
a decentralised ("DTDE") one only its agent's own obs / act (trans: SO(2), yaw: Z2).

Every returned module carries ``build_spec`` (the keyword arguments that rebuild it), used by
:mod:`equirotor.nets.io` for checkpoints.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from ..envs.layout import Layout, act_layout, obs_layout
from ..symmetry.frameworks import FRAMEWORKS, actor_group, check_framework_agent, critic_group, critic_layouts
from .heads import VALUE_LAYOUT, Actor, Critic, StochasticActor, std_layout
from .invariant import make_invariant_trunk
from .linear import ACTIVATIONS, DTYPES, check_dtype, check_ensemble, check_norm
from .mlp import MLP, check_hidden

__all__ = ["FAMILIES", "NORM_FAMILIES", "DEFAULT_HIDDEN", "CRITIC_KINDS", "build_trunk", "build_actor", "build_stochastic_actor",
           "build_critic", "build_from_spec"]

FAMILIES = ("mlp", "emlp", "inv")
NORM_FAMILIES = ("mlp", "inv")  # the families whose hidden layers can be layer-normalised (``norm``)
CRITIC_KINDS = ("q", "v")
DEFAULT_HIDDEN = {"critic": (62, 62), "mono": (24, 24), "trans": (16, 16), "yaw": (4, 4)}


def _check_family(family: str) -> None:
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; choose one of {FAMILIES}")


def _dtype_name(dtype: torch.dtype) -> str:
    return {v: k for k, v in DTYPES.items()}[dtype]


def build_trunk(family: str, in_layout: Layout, out_layout: Layout, group: str, hidden: Sequence[int],
                ensemble: int | None = None, dtype: torch.dtype = torch.float32, activation: str = "tanh",
                out_gain: float = 1.0, norm: str | None = None) -> nn.Module:
    """Raw trunk (B, in) -> (B, out) of ``family``, equivariant for ``group`` (mlp ignores the group).

    ``activation``, ``out_gain`` and ``norm`` (None | "layer") apply to mlp and inv; emlp uses its own
    nonlinearity and init and has no normalisation (a ValueError if ``norm`` is set).
    """
    _check_family(family)
    hidden = check_hidden(hidden)
    norm = check_norm(norm)
    if family == "mlp":
        return MLP(in_layout.dim, out_layout.dim, hidden, activation, ensemble, out_gain=out_gain, dtype=dtype,
                   norm=norm)
    if family == "inv":
        return make_invariant_trunk(in_layout, out_layout, group, hidden, activation, ensemble,
                                    out_gain=out_gain, dtype=dtype, norm=norm)
    if norm is not None:
        raise ValueError(f"norm {norm!r} is offered for the families {NORM_FAMILIES}, not {family}")
    from .emlp import EMLP  # imported lazily: the basis machinery is only needed by this family

    return EMLP(in_layout, out_layout, group, list(hidden), ensemble=ensemble, dtype=dtype)


def _net_group(family: str, group: str) -> str:
    return "trivial" if family == "mlp" else group


def _common(family, hidden, default, ensemble, dtype, activation):
    _check_family(family)
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; choose one of {ACTIVATIONS}")
    hidden = check_hidden(default if hidden is None else hidden)
    return hidden, check_ensemble(ensemble), check_dtype(dtype)


def build_actor(framework: str, agent: str, family: str, hidden: Sequence[int] | None = None,
                ensemble: int | None = None, dtype: torch.dtype = torch.float32, activation: str = "tanh",
                out_gain: float = 1.0, anchor=None) -> Actor:
    """Deterministic actor (B, obs_dim) -> (B, act_dim) in [-1, 1] of ``agent`` (TD3).

    anchor: None, or (obs* (obs_dim,), a* (act_dim,)): the actor then returns exactly a* at obs*
    (:mod:`equirotor.nets.heads`, "anchored actors"; e.g. the hover action at the equilibrium)."""
    check_framework_agent(framework, agent)
    hidden, ensemble, dtype = _common(family, hidden, DEFAULT_HIDDEN[agent], ensemble, dtype, activation)
    group = _net_group(family, actor_group(framework, agent))
    o, a = obs_layout(agent), act_layout(agent)
    trunk = build_trunk(family, o, a, group, hidden, ensemble, dtype, activation, out_gain)
    net = Actor(trunk, o, a, group, ensemble, anchor=anchor, dtype=dtype)
    net.family = family
    net.build_spec = dict(builder="actor", framework=framework, agent=agent, family=family, hidden=list(hidden),
                          ensemble=ensemble, dtype=_dtype_name(dtype), activation=activation, out_gain=out_gain)
    if net.anchored:  # absent, not None, when unanchored: older sidecars read the same
        net.build_spec["anchor"] = net.anchor
    return net


def build_stochastic_actor(framework: str, agent: str, family: str, hidden: Sequence[int] | None = None,
                           ensemble: int | None = None, dtype: torch.dtype = torch.float32,
                           activation: str = "tanh", state_dependent_std: bool = True, log_std_init: float = -0.5,
                           log_std_min: float = -5.0, log_std_max: float = 2.0,
                           out_gain: float = 1.0, anchor=None) -> StochasticActor:
    """Squashed-Gaussian actor of ``agent`` (SAC: state_dependent_std=True; PPO: False).

    anchor: as in :func:`build_actor`; it shifts the mean only.

    state_dependent_std=True: the trunk also outputs invariant log-std slots (initially near
    (log_std_min + log_std_max) / 2); False: one learnt parameter per slot, starting at log_std_init.
    """
    check_framework_agent(framework, agent)
    hidden, ensemble, dtype = _common(family, hidden, DEFAULT_HIDDEN[agent], ensemble, dtype, activation)
    group = _net_group(family, actor_group(framework, agent))
    o, a = obs_layout(agent), act_layout(agent)
    out = a.concat(std_layout(a)[0], name=f"{a.name}+logstd") if state_dependent_std else a
    trunk = build_trunk(family, o, out, group, hidden, ensemble, dtype, activation, out_gain)
    net = StochasticActor(trunk, o, a, group, ensemble, state_dependent_std, log_std_init, log_std_min,
                          log_std_max, dtype=dtype, anchor=anchor)
    net.family = family
    net.build_spec = dict(builder="stochastic_actor", framework=framework, agent=agent, family=family,
                          hidden=list(hidden), ensemble=ensemble, dtype=_dtype_name(dtype), activation=activation,
                          state_dependent_std=bool(state_dependent_std), log_std_init=float(log_std_init),
                          log_std_min=float(log_std_min), log_std_max=float(log_std_max), out_gain=out_gain)
    if net.anchored:
        net.build_spec["anchor"] = net.anchor
    return net


def build_critic(framework: str, family: str, agent: str | None = None, kind: str = "q", centralised: bool = True,
                 ensemble: int | None = 2, hidden: Sequence[int] | None = None, dtype: torch.dtype = torch.float32,
                 activation: str = "tanh", out_gain: float = 1.0, norm: str | None = None) -> Critic:
    """Q (kind="q", takes (obs, act)) or V (kind="v", takes obs) critic -> (B,) / (E, B).

    framework "mono": sees (mono_obs, mono_act), SO(2)-invariant (agent None or "mono"; centralised is moot).
    framework "mod", centralised=True: joint obs / act of both agents, SO(2) x Z2-invariant (agent optional:
    it names whose reward the critic learns and does not change the network). centralised=False: agent's
    own obs / act only (agent required).
    ensemble defaults to 2 (twin critics); pass None for a single network.
    norm: None, or "layer" (layer-normalised hidden layers; mlp and inv families).
    """
    if framework not in FRAMEWORKS:
        raise ValueError(f"unknown framework {framework!r}; choose one of {FRAMEWORKS}")
    if kind not in CRITIC_KINDS:
        raise ValueError(f"unknown critic kind {kind!r}; choose one of {CRITIC_KINDS}")
    hidden, ensemble, dtype = _common(family, hidden, DEFAULT_HIDDEN["critic"], ensemble, dtype, activation)
    group = _net_group(family, critic_group(framework, agent, centralised))
    o, a = critic_layouts(framework, agent, centralised)
    a = a if kind == "q" else None
    in_layout = o if a is None else o.concat(a)
    trunk = build_trunk(family, in_layout, VALUE_LAYOUT, group, hidden, ensemble, dtype, activation, out_gain,
                        norm)
    net = Critic(trunk, o, a, group, ensemble)
    net.family = family
    net.build_spec = dict(builder="critic", framework=framework, family=family, agent=agent, kind=kind,
                          centralised=bool(centralised), ensemble=ensemble, hidden=list(hidden),
                          dtype=_dtype_name(dtype), activation=activation, out_gain=out_gain)
    if norm is not None:  # absent, not None, without it: older sidecars read the same
        net.build_spec["norm"] = norm
    return net


_BUILDERS = {"actor": build_actor, "stochastic_actor": build_stochastic_actor, "critic": build_critic}


def build_from_spec(spec: dict) -> nn.Module:
    """Rebuild a network from its ``build_spec`` (fresh parameters)."""
    spec = dict(spec)
    builder = spec.pop("builder", None)
    if builder not in _BUILDERS:
        raise ValueError(f"build_spec['builder'] must be one of {tuple(_BUILDERS)}, got {builder!r}")
    return _BUILDERS[builder](**spec)
