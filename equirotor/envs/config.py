"""Configuration of the environments: one typed dataclass with every constant in one place.

Defaults are the paper-replication preset (definitions §3-§6): 200 Hz, leaky integral rates of the
reference code, motor saturation on, domain randomisation on in training, realism models off.
"""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field

import numpy as np

from ..dynamics.params import QuadParams
from ..dynamics.randomize import RandomizationRanges
from ..dynamics.realism import RealismConfig
from .actions import ActionScale
from .initial import EVAL_INIT, TRAIN_INIT, InitDistribution
from .moving_goal import MovingGoal
from .rewards import RewardWeights
from .scales import CrashBounds, ObsScale

__all__ = ["EnvConfig", "dataclass_of"]


@dataclass(frozen=True)
class EnvConfig:
    """Every setting of :class:`~equirotor.envs.QuadVecEnv` (SI units).

    Attributes:
        dt: environment and integration step [s] (0.005, 200 Hz; zero-order hold on the action).
        alpha: leak rate of the position integral e_Ix [1/s] (0.01, reference code; the paper text says 0.1).
        beta: leak rate of the heading integral e_Ib1 [1/s] (0.05).
        max_steps_train: time limit in training [steps] (4000 = 20 s), reported as truncation.
        max_steps_eval: time limit in evaluation [steps] (1000 = 5 s).
        saturate: clip motor thrusts to [T_min, T_max] (True); False reproduces the reference code,
            which flies the commanded wrench unclipped.
        domain_randomization: draw per-episode vehicle parameters in mode "train" (True); evaluation
            always flies the nominal vehicle.
        realism: realism models (:class:`~equirotor.dynamics.realism.RealismConfig`), all off.
        params: nominal vehicle parameters (paper table), scalar fields only.
        dr_ranges: relative half-widths of the domain randomisation (definitions §6: +-10 %, c_tw +-5 %).
        obs_scale: normalisation constants of observations, rewards and the crash test.
        crash_bounds: the crash test's bounds where they differ from ``obs_scale`` (default: none do).
        reward_weights: reward weights and the crash reward.
        action_scale: action scaling; None derives it from ``params`` (ActionScale.from_params).
        init_train, init_eval: initial-state distributions of the two modes.
        moving_goal: moving goals in training (:class:`~equirotor.envs.moving_goal.MovingGoal`; off by
            default, as in the paper); only with the ``stabilise`` task, never in evaluation.
    """

    dt: float = 0.005
    alpha: float = 0.01
    beta: float = 0.05
    max_steps_train: int = 4000
    max_steps_eval: int = 1000
    saturate: bool = True
    domain_randomization: bool = True
    realism: RealismConfig = field(default_factory=RealismConfig)
    params: QuadParams = field(default_factory=QuadParams)
    dr_ranges: RandomizationRanges = field(default_factory=RandomizationRanges)
    obs_scale: ObsScale = field(default_factory=ObsScale)
    crash_bounds: CrashBounds = field(default_factory=CrashBounds)
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    action_scale: ActionScale | None = None
    init_train: InitDistribution = TRAIN_INIT
    init_eval: InitDistribution = EVAL_INIT
    moving_goal: MovingGoal = field(default_factory=MovingGoal)

    def __post_init__(self) -> None:
        for name in ("dt", "alpha", "beta"):
            raw = getattr(self, name)
            try:
                val = float(raw)
            except (TypeError, ValueError):
                raise ValueError(f"EnvConfig.{name} must be a number, got {raw!r}") from None
            if isinstance(raw, bool) or not np.isfinite(val) or (val <= 0 if name == "dt" else val < 0):
                raise ValueError(f"EnvConfig.{name} must be a finite number {'> 0 [s]' if name == 'dt' else '>= 0 [1/s]'}, got {raw!r}")
            object.__setattr__(self, name, val)
        for name in ("max_steps_train", "max_steps_eval"):
            raw = getattr(self, name)
            if isinstance(raw, bool) or not isinstance(raw, (int, np.integer)) or raw < 1:
                raise ValueError(f"EnvConfig.{name} must be an integer >= 1 [steps], got {raw!r}")
            object.__setattr__(self, name, int(raw))
        for name in ("saturate", "domain_randomization"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"EnvConfig.{name} must be True or False, got {getattr(self, name)!r}")
        types = {
            "realism": RealismConfig, "params": QuadParams, "dr_ranges": RandomizationRanges,
            "obs_scale": ObsScale, "crash_bounds": CrashBounds, "reward_weights": RewardWeights, "init_train": InitDistribution,
            "init_eval": InitDistribution, "moving_goal": MovingGoal,
        }
        for name, cls in types.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"EnvConfig.{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if self.action_scale is not None and not isinstance(self.action_scale, ActionScale):
            raise ValueError(f"EnvConfig.action_scale must be an ActionScale or None, got {type(self.action_scale).__name__}")
        if self.params.batch_size is not None:
            raise ValueError("EnvConfig.params must hold scalar (nominal) parameters; per-vehicle values come from domain randomisation")
        if self.params.drag_lin != 0 or self.params.drag_quad != 0:
            raise ValueError("EnvConfig.params.drag_lin / drag_quad must be 0: set drag through EnvConfig.realism")

    @property
    def actions(self) -> ActionScale:
        """The action scaling in use (``action_scale`` or the one of the nominal ``params``)."""
        return self.action_scale if self.action_scale is not None else ActionScale.from_params(self.params)

    def max_steps(self, mode: str) -> int:
        if mode == "train":
            return self.max_steps_train
        if mode == "eval":
            return self.max_steps_eval
        raise ValueError(f"unknown mode {mode!r}; choose 'train' or 'eval'")

    def init(self, mode: str) -> InitDistribution:
        if mode == "train":
            return self.init_train
        if mode == "eval":
            return self.init_eval
        raise ValueError(f"unknown mode {mode!r}; choose 'train' or 'eval'")

    def replace(self, **changes) -> "EnvConfig":
        return dataclasses.replace(self, **changes)

    @classmethod
    def reference_code(cls, **changes) -> "EnvConfig":
        """The reference code's settings: no motor saturation (everything else as default)."""
        return cls(saturate=False, **changes)

    # ---- JSON form (config.json, checkpoints, ``--set env.x=...``) ----------------------------------
    def to_dict(self) -> dict:
        """Every field as JSON values: nested dataclasses as objects of their fields, arrays and
        tuples as lists. ``EnvConfig.from_dict(cfg.to_dict()) == cfg``."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict | None, base: "EnvConfig | None" = None) -> "EnvConfig":
        """The config with the fields of ``d`` over ``base`` (default: the defaults). ``d`` may name any
        subset of the fields, so this reads both the full form of :meth:`to_dict` and a dict of
        overrides (the form older runs' config.json holds); a nested dataclass field takes an object of
        some of its own fields, merged into ``base``'s value. Raises ValueError naming an unknown field
        (``env.<name>``) or a bad value."""
        base = cls() if base is None else base
        if not d:
            return base
        if not isinstance(d, dict):
            raise ValueError(f"env must be an object of EnvConfig fields, got {type(d).__name__}")
        return _merge(cls, base, d, "env")

    def __eq__(self, other) -> bool:
        # field by field through the JSON form: params holds numpy arrays, which == cannot compare
        if not isinstance(other, EnvConfig):
            return NotImplemented
        return self.to_dict() == other.to_dict()


def _jsonable(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    return v


def dataclass_of(typ):
    """The dataclass of a field annotation ``C`` or ``C | None``; None for other types."""
    if dataclasses.is_dataclass(typ):
        return typ
    inner = [a for a in typing.get_args(typ) if a is not type(None)]
    return inner[0] if len(inner) == 1 and dataclasses.is_dataclass(inner[0]) else None


def _merge(cls, cur, changes: dict, prefix: str):
    """``cur`` (an instance of dataclass ``cls``, or None) with the fields of ``changes`` replaced;
    dict values for dataclass fields merge recursively."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(changes) - set(names))
    if unknown:
        raise ValueError(f"unknown field {prefix}.{unknown[0]}; {cls.__name__} fields are {sorted(names)}")
    values = {n: getattr(cur, n) for n in names} if cur is not None else {}
    for k, v in changes.items():
        sub = dataclass_of(hints.get(k))
        if isinstance(v, dict) and sub is not None:
            old = values.get(k)
            v = _merge(type(old) if old is not None else sub, old, v, f"{prefix}.{k}")
        values[k] = v
    try:
        return cls(**values)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{prefix}: {e}") from None
