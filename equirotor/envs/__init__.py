"""Environments of the monolithic and modular frameworks (definitions §3-§6).

* :class:`QuadVecEnv`: the batched core (N vehicles per call, dict-of-agents API, same-step autoreset).
* :class:`MonoEnv` / :class:`MonoVectorEnv`: Gymnasium front ends, registered as "equirotor/Mono-v0"
  (``gymnasium.make("equirotor/Mono-v0")``, ``gymnasium.make_vec("equirotor/Mono-v0", num_envs=N)``).
* :class:`ModularEnv`: PettingZoo ParallelEnv with agents "trans" and "yaw" (imported on first use).
* Pure pieces reused by flight tests and export: :func:`observe`, :class:`ObsScale`,
  :class:`ActionScale`, :func:`tau_to_moments`, :class:`RewardWeights` and the reward functions,
  :func:`leaky_update`, the initial-state distributions, and the layouts.

Importing this package registers the Gymnasium id and has no other side effect.
"""
from .layout import (
    AGENTS, FRAMEWORKS, LAYOUTS, MONO_ACT, MONO_OBS, TRANS_ACT, TRANS_OBS, YAW_ACT, YAW_OBS, Field, Layout, act_layout,
    obs_layout,
)
from .scales import CrashBounds, ObsScale, clip_vec
from .actions import ActionScale, tau_to_moments
from .rewards import EVAL_REWARD_MIN, RewardWeights, eval_reward, reward_mod1, reward_mod2, reward_mono, rewards
from .integrals import leaky_coefficients, leaky_update
from .observe import NormalisedErrors, equilibrium_observation, is_crash, normalised_errors, observe, observe_from
from .initial import EVAL_INIT, TRAIN_INIT, InitDistribution, euler_zyx, sample_initial
from .config import EnvConfig
from .vec_env import MODES, QuadVecEnv
from ..dynamics.realism import Realism, RealismConfig

__all__ = [
    "QuadVecEnv", "EnvConfig", "ActionScale", "CrashBounds", "ObsScale", "RewardWeights", "RealismConfig", "Realism",
    "InitDistribution", "TRAIN_INIT", "EVAL_INIT", "observe", "observe_from", "normalised_errors", "equilibrium_observation",
    "NormalisedErrors", "is_crash", "clip_vec", "tau_to_moments", "reward_mono", "reward_mod1", "reward_mod2",
    "rewards", "eval_reward", "EVAL_REWARD_MIN", "leaky_coefficients", "leaky_update", "sample_initial",
    "euler_zyx", "FRAMEWORKS", "MODES", "MonoEnv", "MonoVectorEnv", "ModularEnv", "MONO_ENV_ID",
    "Field", "Layout", "MONO_OBS", "MONO_ACT", "TRANS_OBS", "TRANS_ACT", "YAW_OBS", "YAW_ACT", "LAYOUTS",
    "AGENTS", "obs_layout", "act_layout",
]

# registered with Gymnasium by the package itself (equirotor/__init__.py), which is always imported first
from .. import MONO_ENV_ID  # noqa: E402


def __getattr__(name):
    # front ends load gymnasium spaces / pettingzoo only when first used
    if name in ("MonoEnv", "MonoVectorEnv"):
        from . import gym_env

        return getattr(gym_env, name)
    if name == "ModularEnv":
        from .pz_env import ModularEnv

        return ModularEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
