"""The condition grid of the stress suite and its settings: :class:`Condition` (how the base
episodes are changed -- realism, parameter errors, heading offset, rotation), the standard suite
:data:`CONDITIONS` with the magnitudes the package docstring tabulates, selection by name
(:func:`get_conditions`), and :class:`StressConfig` (episodes, command, step, seed, bounds)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ...dynamics.realism import RealismConfig
from ...envs.initial import EVAL_INIT, InitDistribution
from ...envs.scales import ObsScale
from ...tasks import get_trajectory
from ...tasks.trajectories import parse_trajectory_params


KINDS = ("nominal", "realism", "params", "heading", "rotation")
PARAM_FIELDS = ("m", "J", "d", "c_tf")
PARAM_DRAWS = ("alternate", "independent")
PARAM_ERROR = 0.2
"""Relative parameter error of the parameter-error conditions (+-20 %)."""
ROTATION_ANGLES_DEG = (0.0, 45.0, 90.0, 135.0, 180.0)


@dataclass(frozen=True)
class Condition:
    """One test condition: how the base episodes are changed.

    Attributes:
        name: identifier (table row, ``--conditions``).
        kind: one of :data:`KINDS` (groups the table; "rotation" rows feed the rotation summary).
        description: one line with the magnitudes, for the table legend and the JSON output.
        realism: realism options of the simulation (:class:`RealismConfig`; default all off).
        param_fields: plant parameters given a relative error, a subset of ("m", "J", "d", "c_tf");
            m changes with the motors kept (T_max nominal, so c_tw scales by 1 / factor); J scales all
            three moments.
        param_error: relative error, in [0, 1): each listed parameter is x(1 - e) or x(1 + e).
        param_draw: "alternate" (episode i at +e for even i, -e for odd i, the same for every listed
            field) or "independent" (each field's sign drawn per episode, seeded).
        heading_offset_deg: None keeps the base set's desired heading; a value in [0, 180] puts the
            desired heading that far from the initial heading (sign from the base draw).
        rotation_deg: the whole episode (initial x, v, R and the reference) rotated about e3 [deg].
    """

    name: str
    kind: str
    description: str
    realism: RealismConfig = field(default_factory=RealismConfig)
    param_fields: tuple = ()
    param_error: float = 0.0
    param_draw: str = "alternate"
    heading_offset_deg: float | None = None
    rotation_deg: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or any(c.isspace() or c == "," for c in self.name):
            raise ValueError(f"Condition.name must be a non-empty string without spaces or commas, got {self.name!r}")
        if self.kind not in KINDS:
            raise ValueError(f"Condition.kind must be one of {KINDS}, got {self.kind!r}")
        if not isinstance(self.realism, RealismConfig):
            raise ValueError(f"Condition.realism must be a RealismConfig, got {type(self.realism).__name__}")
        fields_ = tuple(self.param_fields)
        bad = [f for f in fields_ if f not in PARAM_FIELDS]
        if bad or len(set(fields_)) != len(fields_):
            raise ValueError(f"Condition.param_fields must be distinct names from {PARAM_FIELDS}, "
                             f"got {self.param_fields!r}")
        object.__setattr__(self, "param_fields", fields_)
        e = finite_number("Condition.param_error", self.param_error)
        if not 0.0 <= e < 1.0:
            raise ValueError(f"Condition.param_error must be in [0, 1), got {self.param_error!r}")
        object.__setattr__(self, "param_error", e)
        if self.param_draw not in PARAM_DRAWS:
            raise ValueError(f"Condition.param_draw must be one of {PARAM_DRAWS}, got {self.param_draw!r}")
        if self.heading_offset_deg is not None:
            h = finite_number("Condition.heading_offset_deg", self.heading_offset_deg)
            if not 0.0 <= h <= 180.0:
                raise ValueError(f"Condition.heading_offset_deg must be in [0, 180] deg or None, got {h!r}")
            object.__setattr__(self, "heading_offset_deg", h)
        object.__setattr__(self, "rotation_deg", finite_number("Condition.rotation_deg", self.rotation_deg))

    def magnitudes(self) -> dict:
        """What this condition changes, in SI units (realism fields that differ from "off", parameter
        errors, heading offset [deg], rotation [deg]); JSON-ready."""
        out = {}
        off = RealismConfig()
        for f in dataclasses.fields(RealismConfig):
            v = getattr(self.realism, f.name)
            if v != getattr(off, f.name):
                out[f.name] = list(v) if isinstance(v, tuple) else v
        if self.param_fields and self.param_error > 0:
            out["param_fields"] = list(self.param_fields)
            out["param_error"] = self.param_error
            out["param_draw"] = self.param_draw
        if self.heading_offset_deg is not None:
            out["heading_offset_deg"] = self.heading_offset_deg
        if self.rotation_deg != 0.0 or self.kind == "rotation":
            out["rotation_deg"] = self.rotation_deg
        return out

    def as_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "description": self.description,
                "magnitudes": self.magnitudes()}


def finite_number(name: str, value) -> float:
    """``value`` as a finite float; a ValueError naming ``name`` otherwise (bools are no numbers)."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


_DRAG = dict(drag_lin=0.3, drag_quad=0.05)


def rotation_conditions(angles_deg: Sequence[float] = ROTATION_ANGLES_DEG) -> tuple:
    """Rotation conditions "rot<angle>" for the given angles [deg] (the nominal episodes rotated about e3)."""
    out = []
    for a in angles_deg:
        a = finite_number("rotation angle", a)
        label = f"{a:g}".replace("-", "m").replace(".", "p")
        out.append(Condition(f"rot{label}", "rotation",
                             f"nominal episodes (initial states and commands) rotated about e3 by {a:g} deg",
                             rotation_deg=a))
    return tuple(out)


def _standard_conditions() -> tuple:
    R = RealismConfig
    pe = PARAM_ERROR
    pct = f"{100 * pe:g} %"
    conds = [
        Condition("nominal", "nominal",
                  "nominal vehicle, ideal motors and sensors (evaluation episodes of docs/definitions.md §6)"),
        Condition("motor_lag", "realism", "first-order motor lag, time constant 0.03 s", R(motor_tau=0.03)),
        Condition("action_latency", "realism", "action latency 4 steps (20 ms)", R(action_delay=4)),
        Condition("obs_latency", "realism", "observation latency 4 steps (20 ms)", R(obs_delay=4)),
        Condition("sensor_noise", "realism",
                  "sensor noise: x 0.01 m, v 0.05 m/s, attitude 1 deg RMS, Omega 0.05 rad/s (std)",
                  R(noise_x=0.01, noise_v=0.05, noise_R=float(np.deg2rad(1.0)), noise_Omega=0.05)),
        Condition("wind_gusts", "realism",
                  "wind 2 m/s along e1 + gusts (OU, std 1 m/s, 1 s) through drag 0.3 N s/m + 0.05 N s^2/m^2",
                  R(wind=(2.0, 0.0, 0.0), gust_std=1.0, gust_tau=1.0, **_DRAG)),
        Condition("drag", "realism", "aerodynamic drag 0.3 N s/m + 0.05 N s^2/m^2, still air", R(**_DRAG)),
        Condition("impulses", "realism",
                  "impulses: rate 0.5 /s, 0.1 s of 5 N (random inertial dir.) and 0.1 N m (random body dir.)",
                  R(impulse_rate=0.5, impulse_force=5.0, impulse_torque=0.1, impulse_duration=0.1)),
        Condition("mass_error", "params", f"plant mass -/+{pct} (alternating), motors unchanged",
                  param_fields=("m",), param_error=pe),
        Condition("inertia_error", "params", f"plant inertia J -/+{pct} (alternating)",
                  param_fields=("J",), param_error=pe),
        Condition("arm_error", "params", f"plant arm length d -/+{pct} (alternating)",
                  param_fields=("d",), param_error=pe),
        Condition("ctf_error", "params", f"plant torque coefficient c_tf -/+{pct} (alternating)",
                  param_fields=("c_tf",), param_error=pe),
        Condition("param_error", "params", f"m, J, d, c_tf each -/+{pct}, drawn independently per episode",
                  param_fields=PARAM_FIELDS, param_error=pe, param_draw="independent"),
        Condition("heading90", "heading", "desired heading 90 deg from the initial heading (training: <= 25 deg)",
                  heading_offset_deg=90.0),
        Condition("heading150", "heading", "desired heading 150 deg from the initial heading (training: <= 25 deg)",
                  heading_offset_deg=150.0),
    ]
    return tuple(conds) + rotation_conditions(ROTATION_ANGLES_DEG)


CONDITIONS: dict = {c.name: c for c in _standard_conditions()}
"""The standard suite {name: Condition}, in table order."""


def condition_names() -> list:
    return list(CONDITIONS)


def get_conditions(names=None) -> tuple:
    """Conditions by name (None: the whole standard suite; a comma-separated string or a sequence of
    names and/or :class:`Condition` objects). Raises ValueError naming unknown ones."""
    if names is None:
        return tuple(CONDITIONS.values())
    if isinstance(names, str):
        names = [s.strip() for s in names.split(",") if s.strip()]
    if isinstance(names, Condition):
        names = [names]
    out = []
    for c in names:
        if isinstance(c, Condition):
            out.append(c)
        elif isinstance(c, str) and c in CONDITIONS:
            out.append(CONDITIONS[c])
        else:
            raise ValueError(f"unknown condition {c!r}; choose from {condition_names()}")
    if not out:
        raise ValueError(f"no conditions selected; choose from {condition_names()}")
    seen = [c.name for c in out]
    dup = sorted({n for n in seen if seen.count(n) > 1})
    if dup:
        raise ValueError(f"conditions {dup} are selected more than once")
    return tuple(out)


@dataclass(frozen=True)
class StressConfig:
    """Settings of a stress evaluation (SI units).

    Attributes:
        episodes: episodes (vehicles) per condition, integer >= 1 (default 10).
        trajectory: command, a registered trajectory name (default "stabilise", definitions §6).
        trajectory_params: its shape parameters {name: value} (SI units; default none: the trajectory's
            defaults), checked against :data:`equirotor.tasks.trajectories.PARAMETERS`; stored as
            sorted (name, value) pairs.
        duration: episode length [s] > 0; None: the trajectory's natural duration (5 s, the evaluation episode of
            definitions §6, for "stabilise"; 27 s for "figure8"), else 5 s.
        dt: control and integration step [s] > 0 (definitions §2: 0.005, the policies' training step).
        saturate: motor saturation (definitions §2: default True).
        seed: integer >= 0; seeds the base episodes, parameter draws, realism noise and stochastic
            controllers (all episodes are a deterministic function of it).
        init: distribution of the base episodes (default the evaluation one of definitions §6).
        bounds: crash / out-of-bounds thresholds (definitions §6: the observation normalisation constants).
    """

    episodes: int = 10
    trajectory: str = "stabilise"
    duration: float | None = None
    dt: float = 0.005
    saturate: bool = True
    seed: int = 0
    init: InitDistribution = EVAL_INIT
    bounds: ObsScale = field(default_factory=ObsScale)
    trajectory_params: tuple = ()

    def __post_init__(self) -> None:
        e = self.episodes
        if isinstance(e, bool) or not isinstance(e, (int, np.integer)) or e < 1:
            raise ValueError(f"StressConfig.episodes (episodes per condition) must be an integer >= 1, got {e!r}")
        object.__setattr__(self, "episodes", int(e))
        get_trajectory(self.trajectory)  # ValueError names the registered ones
        params = parse_trajectory_params(self.trajectory, self.trajectory_params or ())
        object.__setattr__(self, "trajectory_params", tuple(sorted(params.items())))
        self.make_trajectory()
        for name in ("duration", "dt"):
            v = getattr(self, name)
            if v is None and name == "duration":
                continue
            f = finite_number(f"StressConfig.{name}", v)
            if f <= 0:
                raise ValueError(f"StressConfig.{name} must be a positive number of seconds, got {v!r}")
            object.__setattr__(self, name, f)
        if not isinstance(self.saturate, (bool, np.bool_)):
            raise ValueError(f"StressConfig.saturate must be True or False, got {self.saturate!r}")
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise ValueError(f"StressConfig.seed must be an integer >= 0, got {s!r}")
        object.__setattr__(self, "seed", int(s))
        if not isinstance(self.init, InitDistribution):
            raise ValueError(f"StressConfig.init must be an InitDistribution, got {type(self.init).__name__}")
        if not isinstance(self.bounds, ObsScale):
            raise ValueError(f"StressConfig.bounds must be an ObsScale, got {type(self.bounds).__name__}")
        if self.steps < 1:
            raise ValueError(f"StressConfig.duration {self.episode_duration} s is shorter than one step of {self.dt} s")

    def make_trajectory(self):
        """The command: the named trajectory with ``trajectory_params``."""
        return get_trajectory(self.trajectory, **dict(self.trajectory_params))

    @property
    def episode_duration(self) -> float:
        """Episode length [s] actually flown."""
        if self.duration is not None:
            return self.duration
        d = self.make_trajectory().duration
        return 5.0 if d is None else float(d)

    @property
    def steps(self) -> int:
        return int(round(self.episode_duration / self.dt))

    def as_dict(self) -> dict:
        return {"episodes": self.episodes, "trajectory": self.trajectory,
                "trajectory_params": self.make_trajectory().params(), "duration_s": self.episode_duration,
                "steps": self.steps, "dt": self.dt, "saturate": bool(self.saturate), "seed": self.seed,
                "init": dataclasses.asdict(self.init), "bounds": dataclasses.asdict(self.bounds)}
