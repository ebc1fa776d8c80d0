"""Learning algorithms (TD3, SAC, PPO) generic over K agents, their shared pieces and the trainer.

Import-light: the algorithm modules (which need :mod:`equirotor.nets`) load on first use of the
registry (``get_algorithm`` / ``build_algorithm``) or on explicit import.
"""
from .base import (
    Algorithm, ProblemSpec, UpdateCredit, algorithm_names, build_algorithm, get_algorithm, register_algorithm,
)
from .config import PRESETS, ConfigError, PPOConfig, SACConfig, TD3Config, TrainConfig, apply_overrides, make_config

__all__ = [
    "Algorithm", "ProblemSpec", "UpdateCredit", "algorithm_names", "build_algorithm", "get_algorithm",
    "register_algorithm", "PRESETS", "ConfigError", "PPOConfig", "SACConfig", "TD3Config", "TrainConfig",
    "apply_overrides", "make_config",
]
