"""Gymnasium front ends of the monolithic framework.

* :class:`MonoEnv`: one vehicle, a standard :class:`gymnasium.Env` (registered as "equirotor/Mono-v0").
  Observation Box(-1, 1, (23,), float32) in MONO_OBS order; action Box(-1, 1, (4,), float32) =
  (f, M1, M2, M3) normalised. Episodes end by crash (terminated) or time limit (truncated, handled by
  the environment itself, so no TimeLimit wrapper is registered); the caller resets.
* :class:`MonoVectorEnv`: N vehicles as a :class:`gymnasium.vector.VectorEnv` over one
  :class:`QuadVecEnv` (the vector entry point of "equirotor/Mono-v0", so
  ``gymnasium.make_vec("equirotor/Mono-v0", num_envs=N)`` builds it). Same-step autoreset:
  ``info["final_obs"]`` (N, 23) holds the last observation of rows that ended (mask ``info["_final_obs"]``).
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from .config import EnvConfig
from .layout import MONO_ACT, MONO_OBS
from .vec_env import QuadVecEnv

__all__ = ["MonoEnv", "MonoVectorEnv"]


def _boxes():
    obs = gym.spaces.Box(-1.0, 1.0, (MONO_OBS.dim,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (MONO_ACT.dim,), np.float32)
    return obs, act


def _no_render(render_mode):
    if render_mode is not None:
        raise ValueError(f"render_mode must be None (no renderer; use equirotor's flight plots), got {render_mode!r}")


class MonoEnv(gym.Env):
    """Single-vehicle monolithic environment (see module docstring).

    Args: trajectory, mode, config as :class:`QuadVecEnv`; render_mode must be None.
    Attributes: ``core`` the underlying QuadVecEnv (N = 1) for logs (state, last_f, ...).
    """

    metadata = {"render_modes": [], "render_fps": 200}

    def __init__(self, trajectory="stabilise", mode: str = "train", config: EnvConfig | None = None,
                 render_mode: str | None = None):
        _no_render(render_mode)
        self.core = QuadVecEnv("mono", 1, trajectory=trajectory, mode=mode, config=config, autoreset=False)
        self.observation_space, self.action_space = _boxes()
        self.render_mode = None
        self._ended = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, _ = self.core.reset(seed=seed)
        self._ended = False
        return obs["mono"][0], {}

    def step(self, action):
        if self._ended:
            raise RuntimeError("MonoEnv.step() called before reset() or after the episode ended; call reset()")
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("action must be a numeric array of shape (4,)") from None
        if a.shape != (MONO_ACT.dim,):
            raise ValueError(f"action must have shape ({MONO_ACT.dim},), got {a.shape}")
        obs, rew, term, trunc, info = self.core.step({"mono": a.reshape(1, MONO_ACT.dim)})
        t, tr = bool(term[0]), bool(trunc[0])
        self._ended = t or tr
        return obs["mono"][0], float(rew["mono"][0]), t, tr, {"r_eval": float(info["r_eval"][0])}


class MonoVectorEnv(gym.vector.VectorEnv):
    """N monolithic vehicles as a Gymnasium VectorEnv (same-step autoreset).

    Args: num_envs, trajectory, mode, config, seed as :class:`QuadVecEnv`; render_mode must be None.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, trajectory="stabilise", mode: str = "train",
                 config: EnvConfig | None = None, seed: int | None = None, render_mode: str | None = None):
        _no_render(render_mode)
        self.core = QuadVecEnv("mono", num_envs, trajectory=trajectory, mode=mode, config=config, seed=seed)
        self.num_envs = self.core.num_envs
        self.single_observation_space, self.single_action_space = _boxes()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        obs, _ = self.core.reset(seed=seed)
        return obs["mono"], {}

    def step(self, actions):
        obs, rew, term, trunc, info = self.core.step({"mono": actions})
        ended = term | trunc
        infos = {
            "r_eval": info["r_eval"], "_r_eval": np.ones(self.num_envs, dtype=bool),
            "final_obs": info["final_obs"]["mono"], "_final_obs": ended,
        }
        return obs["mono"], rew["mono"], term, trunc, infos
