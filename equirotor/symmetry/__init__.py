"""Symmetry groups of the quadrotor frameworks and how they act on observations and actions.

groups:     the group actions themselves (rho, generators, random elements) — the one source of truth.
frameworks: which group acts on which actor / critic of which framework, and the critics' layouts.
augment:    fast batched g . x and symmetry data augmentation of transitions.
"""
from .augment import augment, augment_transition, transform
from .frameworks import (
    FRAMEWORKS, MOD_JOINT_ACT, MOD_JOINT_OBS, actor_group, check_framework_agent, critic_group, critic_layouts,
    framework_groups, joint_act_layout, joint_obs_layout,
)
from .groups import (
    GROUPS, act, check_group, discrete_generators, has_so2, has_z2, lie_generators, random_elements, rho, rot_e3,
)

__all__ = [
    "GROUPS", "act", "check_group", "discrete_generators", "has_so2", "has_z2", "lie_generators",
    "random_elements", "rho", "rot_e3",
    "FRAMEWORKS", "MOD_JOINT_ACT", "MOD_JOINT_OBS", "actor_group", "check_framework_agent", "critic_group",
    "critic_layouts", "framework_groups", "joint_act_layout", "joint_obs_layout",
    "augment", "augment_transition", "transform",
]
