"""The JSON sidecar written next to every export (``policy.json``): everything a deployment needs to
build the observations the actors expect and to turn their actions into a wrench.

Top-level keys (all present for every format; :data:`SIDECAR_KEYS`):
    format, framework, family, agents, files, actors, wrench, observation, normalisation, frames,
    units, action_scaling, integrals, errors, numerics, parity, source, versions, control_rate_hz,
    pipeline, feedforward (the optional reference feed-forward of definitions §9, as equations).
"""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from ..envs.config import EnvConfig
from ..envs.integrals import leaky_coefficients
from ..envs.layout import act_layout, obs_layout
from .wrench import WRENCH_IN, WRENCH_OUT

__all__ = ["SIDECAR_NAME", "SIDECAR_KEYS", "SIDECAR_VERSION", "build_sidecar", "write_sidecar", "read_sidecar"]

SIDECAR_NAME = "policy.json"
SIDECAR_VERSION = 1
SIDECAR_KEYS = (
    "sidecar_version", "format", "framework", "family", "agents", "files", "actors", "wrench", "observation",
    "normalisation", "frames", "units", "action_scaling", "integrals", "errors", "numerics", "parity",
    "source", "versions", "control_rate_hz", "pipeline", "feedforward",
)

_FRAMES = {
    "inertial": "{e1, e2, e3} with e3 pointing DOWN (gravity +g e3; altitude up is -z)",
    "body": "{b1, b2, b3}: b1 forward, b3 opposite to the thrust (thrust acts along -b3)",
    "R": "rotation body -> inertial; its columns are b1, b2, b3 (flattened layouts list b1, then b2, then b3)",
    "Omega": "angular velocity of the body, resolved in the BODY frame [rad/s]",
    "tau": "the translational module's fictitious moment, an INERTIAL vector kept perpendicular to b3",
    "M": "body moments (M1, M2, M3) [N m], body frame; f is the total thrust [N] along -b3",
}
_FEEDFORWARD = {
    "optional": "the actors need none of this; with it they track moving references without lag (equirotor "
                "--feedforward, docs/definitions.md §9); on a fixed goal it changes nothing",
    "frame": "u = g e3 - a_d (g = 9.81 m/s^2, e3 down), g' = |u|, n = u / g'; R_f = I + K + K^2 / (1 + n_3) with "
             "K the skew matrix of k = e3 x n (the smallest rotation taking e3 to n); w = vee(dR_f/dt R_f^T), "
             "with dn/dt = -(I - n n^T) j_d / g'",
    "state": "before computing the errors, replace x by R_f^T (x - x_d), v by R_f^T (v - v_d - w x (x - x_d)), "
             "R by R_f^T R, Omega by Omega - R^T w (R as measured), the reference by a fixed goal at the origin with "
             "b1d -> R_f^T b1d and its rate -> R_f^T (d/dt b1d - w x b1d); then build the observations as usual",
    "wrench": "multiply the thrust f by g' / g; use the moments M as they are",
    "valid": "a_d[2] < g (the thrust axis above the horizontal)",
}
_UNITS = {"length": "m", "time": "s", "mass": "kg", "force": "N", "moment": "N m", "angle": "rad",
          "angular_velocity": "rad/s", "inertia": "kg m^2",
          "observations": "dimensionless: physical error / normalisation constant, clipped to [-1, 1]",
          "actions": "dimensionless in [-1, 1]; see action_scaling for the physical wrench"}

_ERRORS = {
    "reference": "goal x_d [m], v_d [m/s] (inertial), desired heading b1d (unit, inertial) and its rate; "
                 "training used x_d = v_d = 0 ('stabilise')",
    "b1c": "b1c = normalise((I - b3 b3^T) b1d), the heading command projected perpendicular to b3",
    "e_x": "e_x = x - x_d [m] (inertial)",
    "e_v": "e_v = v - v_d [m/s] (inertial)",
    "Omega_d": "Omega_d = (0, 0, omega_c3), omega_c3 = b3 . (b1c x d/dt b1c) [rad/s]",
    "e_Omega": "e_Omega = Omega - Omega_d [rad/s] (body)",
    "e_omega12": "e_omega12 = e_Omega1 b1 + e_Omega2 b2 [rad/s] (inertial)",
    "e_b1": "e_b1 = atan2(-b1c . b2, b1c . b1) in (-pi, pi] [rad]",
    "e_b1_dot": "d/dt e_b1 = e_Omega3 [rad/s]",
    "e_Ix": "leaky integral of e_x [m s], see integrals",
    "e_Ib1": "leaky integral of e_b1 [rad s], see integrals",
    "reference_implementation": "equirotor.tasks.errors.tracking_errors and equirotor.envs.observe.observe",
}


def _normalisation(cfg: EnvConfig) -> dict:
    s = cfg.obs_scale
    return {
        "constants": asdict(s),
        "units": {"x": "m", "v": "m/s", "Omega": "rad/s", "eb1": "rad", "eIx": "m s", "eIb1": "rad s"},
        "rule": "observation = clip(physical / constant, -1, 1); vec fields (e_x, e_Ix, e_v, e_omega12) are "
                "clipped per component; b1, b2, b3 (columns of R) are used as they are",
        "fields": {"ex": "e_x / x", "eIx": "e_Ix / eIx", "ev": "e_v / v", "b1": "R[:, 0]", "b2": "R[:, 1]",
                   "b3": "R[:, 2]", "eb1": "e_b1 / eb1", "eIb1": "e_Ib1 / eIb1", "eW": "e_Omega / Omega",
                   "ew12": "e_omega12 / Omega", "eb1_dot": "e_Omega3 / Omega"},
    }


def _integrals(cfg: EnvConfig) -> dict:
    out = {
        "equations": "d/dt e_Ix = -alpha e_Ix + e_x;  d/dt e_Ib1 = -beta e_Ib1 + e_b1",
        "alpha": cfg.alpha, "beta": cfg.beta, "dt": cfg.dt, "units": {"alpha": "1/s", "beta": "1/s", "dt": "s"},
        "discretisation": "exact solution with the error held over the step, once per control step, using "
                          "the error of the state the step ends in (so the observation of step k already "
                          "contains its own error): e_I <- decay e_I + gain e, decay = exp(-rate dt), "
                          "gain = (1 - exp(-rate dt)) / rate (rate = 0: gain = dt); e_I = 0 at episode start; "
                          "the stored integral is not clipped, only its normalised observation",
    }
    for name, rate in (("e_Ix", cfg.alpha), ("e_Ib1", cfg.beta)):
        d, g = leaky_coefficients(rate, cfg.dt)
        out[name] = {"rate": rate, "decay": d, "gain": g}
    return out


def _action_scaling(cfg: EnvConfig) -> dict:
    s = cfg.actions
    return {
        **s.as_dict(),
        "clip": "every normalised action component is clipped to [-1, 1] before scaling",
        "f": "f = f_min + (a_f + 1) / 2 (f_max - f_min)   [N]   (f_min = 4 T_min, f_max = 4 T_max)",
        "mono": "M1 = M12 a_M1, M2 = M12 a_M2, M3 = M3 a_M3   [N m]",
        "trans": "tau = tau a_tau (inertial); p1 = b1 . tau, p2 = b2 . tau (tau projected perpendicular to b3); "
                 "(p1, p2) limited radially to norm <= tau; M1 = p1 + J3 Omega3 Omega2, M2 = p2 - J3 Omega3 Omega1",
        "yaw": "M3 = M3 a_yaw   [N m]",
        "vehicle_params": {k: (v.tolist() if hasattr(v, "tolist") else v)
                           for k, v in asdict(cfg.params).items()},
        "motor_saturation": "the simulator maps (f, M) through the mixer and clips each motor thrust to "
                            f"[T_min, T_max] ({'on' if cfg.saturate else 'off'} in training)",
    }


def _pipeline(framework: str) -> list:
    acts = ("run the mono actor on its observation" if framework == "mono" else
            "run the trans actor on its observation and the yaw actor on its observation")
    return [
        "every control step (control_rate_hz, zero-order hold): measure x, v, R, Omega and take the reference",
        "compute the errors (see errors) and advance the leaky integrals once (see integrals)",
        "normalise and clip into each agent's observation in the order of observation[agent]",
        acts + " (normalised actions in [-1, 1])",
        "convert to the wrench (f, M) with the wrench function (see wrench, action_scaling) and send it to the mixer",
    ]


def _layout_entry(agent: str) -> dict:
    o, a = obs_layout(agent), act_layout(agent)
    return {"obs_dim": o.dim, "act_dim": a.dim, "obs_layout": o.describe(), "act_layout": a.describe()}


def _plain(desc: list) -> list:
    return [{k: v for k, v in d.items() if k != "kind"} for d in desc]


def build_sidecar(*, fmt: str, framework: str, family: str, agents: tuple, files: dict, cfg: EnvConfig,
                  wrench_files: dict, numerics: dict, parity: dict, source: dict, versions: dict) -> dict:
    """The sidecar dict (see module docstring). ``files`` {agent: relative path}; ``wrench_files``
    {kind: relative path}; ``parity`` {name: max |export - PyTorch|} measured at export time."""
    actors = {}
    for agent in agents:
        entry = _layout_entry(agent)
        entry["file"] = files.get(agent)
        if fmt in ("onnx", "torchscript"):
            entry["input"] = {"name": "obs", "shape": ["B", entry["obs_dim"]], "dtype": "float32"}
            entry["output"] = {"name": "act", "shape": ["B", entry["act_dim"]], "dtype": "float32",
                               "range": [-1.0, 1.0]}
        if fmt == "c":
            A = agent.upper()
            entry["c_function"] = f"void {agent}_actor(const float obs[{A}_OBS_DIM], float act[{A}_ACT_DIM])"
        actors[agent] = entry
    win = WRENCH_IN[framework]
    wrench = {
        "description": "normalised actions -> commanded wrench (f [N], M [N m] body); for mod this includes "
                       "the tau -> (M1, M2) conversion, which needs R and Omega (not in the trans observation)",
        # group-action kinds are meaningless for these plain buffers: left out
        "input_layout": _plain(win.describe()), "input_dim": win.dim,
        "output_layout": _plain(WRENCH_OUT.describe()), "output_dim": WRENCH_OUT.dim,
        "files": wrench_files,
    }
    if fmt in ("onnx", "torchscript"):
        wrench["input"] = {"name": "wrench_in", "shape": ["B", win.dim], "dtype": "float32"}
        wrench["output"] = {"name": "wrench", "shape": ["B", 4], "dtype": "float32"}
    if fmt == "c":
        wrench["c_function"] = (
            "void mono_wrench(const float act[4], float *f, float M[3])" if framework == "mono" else
            "void mod_wrench(const float trans_act[4], const float yaw_act[1], const float R[9], "
            "const float Omega[3], float *f, float M[3])  (R column by column: b1, b2, b3)")
        wrench["c_constants"] = "macros EQR_F_MIN, EQR_F_MAX, EQR_M12, EQR_TAU, EQR_M3, EQR_J3 (override with -D)"
    return {
        "sidecar_version": SIDECAR_VERSION,
        "format": fmt,
        "framework": framework,
        "family": family,
        "agents": list(agents),
        "files": {"actors": files, "wrench": wrench_files, **({"header": numerics.get("header"),
                                                               "example": numerics.get("example")}
                                                              if fmt == "c" else {})},
        "actors": actors,
        "wrench": wrench,
        "observation": {agent: obs_layout(agent).describe() for agent in agents},
        "normalisation": _normalisation(cfg),
        "frames": _FRAMES,
        "units": _UNITS,
        "action_scaling": _action_scaling(cfg),
        "integrals": _integrals(cfg),
        "errors": _ERRORS,
        "numerics": {k: v for k, v in numerics.items() if k not in ("header", "example")},
        "parity": parity,
        "source": source,
        "versions": versions,
        "control_rate_hz": 1.0 / cfg.dt,
        "pipeline": _pipeline(framework),
        "feedforward": _FEEDFORWARD,
    }


def _json_default(o):
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_sidecar(out_dir: str | Path, sidecar: dict) -> Path:
    path = Path(out_dir) / SIDECAR_NAME
    text = json.dumps(sidecar, indent=2, default=_json_default, allow_nan=False)
    path.write_text(text + "\n")
    return path


def read_sidecar(out_dir: str | Path) -> dict:
    path = Path(out_dir) / SIDECAR_NAME
    if not path.is_file():
        raise ValueError(f"no sidecar {SIDECAR_NAME} in {out_dir}")
    return json.loads(path.read_text())

