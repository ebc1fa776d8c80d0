"""Networks: plain MLPs and exactly equivariant families, with actor / critic heads and builders.

Modules:
    linear     EnsembleLinear (batched members) and the ensemble / input-shape contract
    mlp        MLP baseline trunk
    features   SO(2)-invariant features of "vec" inputs
    invariant  invariant-feature ("inv") trunks (SO(2) features + Z2 averaging)
    emlp       EMLP trunks (equivariant linear layers from a solved basis)
    squash     tanh / radial squashing onto [-1, 1] with log-determinants
    heads      Actor, StochasticActor, Critic around any raw equivariant trunk
    builders   build_actor / build_stochastic_actor / build_critic for every framework and family
    io         parameter counts, checkpoints, ensemble-member extraction / stacking
"""
from .builders import (
    CRITIC_KINDS, DEFAULT_HIDDEN, FAMILIES, NORM_FAMILIES, build_actor, build_critic, build_from_spec, build_stochastic_actor,
    build_trunk,
)
from .emlp import EMLP, cached_weights, keep_cached_weights
from .heads import VALUE_LAYOUT, Actor, Critic, StochasticActor, std_layout
from .invariant import InvariantTrunk, make_invariant_trunk
from .features import SO2Features
from .io import (
    count_parameters, extract_member, from_checkpoint, load_network, member_state_dict, save_network,
    stack_members, to_checkpoint,
)
from .linear import ACTIVATIONS, NORMS, EnsembleLayerNorm, EnsembleLinear
from .mlp import MLP
from .squash import Squash

__all__ = [
    "CRITIC_KINDS", "DEFAULT_HIDDEN", "FAMILIES", "NORM_FAMILIES", "build_actor", "build_critic", "build_from_spec",
    "build_stochastic_actor", "build_trunk",
    "VALUE_LAYOUT", "Actor", "Critic", "StochasticActor", "std_layout",
    "InvariantTrunk", "make_invariant_trunk", "SO2Features",
    "count_parameters", "extract_member", "from_checkpoint", "load_network", "member_state_dict", "save_network",
    "stack_members", "to_checkpoint",
    "ACTIVATIONS", "NORMS", "EnsembleLayerNorm", "EnsembleLinear", "MLP", "Squash", "EMLP", "cached_weights", "keep_cached_weights",
]
