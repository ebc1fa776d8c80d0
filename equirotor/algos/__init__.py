"""Learning algorithms (TD3, SAC, PPO) generic over K agents, their configuration and the trainer.

    from equirotor.algos import make_config, train
    result = train(make_config("mod-emlp", algo="td3", seed=0, quick=True), out="runs/q0")
"""
from .base import (
    Algorithm, OffPolicyAlgorithm, ProblemSpec, UpdateCredit, algorithm_names, build_algorithm, get_algorithm,
    register_algorithm,
)
from .config import (
    DEMO, PRESETS, QUICK, QUICK_ALGO, QUICK_ALGO_STEPS, QUICK_EMLP, QUICK_STEPS, ConfigError, PPOConfig, SACConfig, TD3Config, TrainConfig,
    apply_overrides, make_config,
)
from .ppo import PPO
from .sac import SAC
from .td3 import TD3
from .trainer import Trainer, TrainResult, resume, train, train_seeds

__all__ = [
    "Algorithm", "OffPolicyAlgorithm", "ProblemSpec", "UpdateCredit", "algorithm_names", "build_algorithm",
    "get_algorithm", "register_algorithm", "DEMO", "PRESETS", "QUICK", "QUICK_ALGO", "QUICK_ALGO_STEPS", "QUICK_EMLP",
    "QUICK_STEPS", "ConfigError",
    "PPOConfig", "SACConfig", "TD3Config", "TrainConfig", "apply_overrides", "make_config", "TD3", "SAC", "PPO",
    "Trainer", "TrainResult", "train", "resume", "train_seeds",
]
