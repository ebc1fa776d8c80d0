"""The paper authors' released actors (fdcl-gwu/gym-rotor, as TorchScript in the shared folder): where
they are, what their authors measured, their rows flown here, and any controller's score on the
learning-curve benchmark.

    d = released_dir()                                  # None when the files are not found
    rows = released_controllers(d)                      # {label: ForeignController} under "gym-rotor"
    controller_benchmark(rows["released Mod-EMLP pair"]).benchmark     # definitions §8, comparable with 0.9

The files are looked for in ``$EQUIROTOR_RELEASED``, then in ``shared/reference-policies/gym-rotor``
beside the working directory or beside the repository this package was installed from (the layout
of this project's machines: ``../shared`` next to the checkout). They are flown under the
``gym-rotor`` convention (:mod:`equirotor.evaluation.foreign`), in equirotor's simulator.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..algos.benchmark import BenchmarkResult, evaluate_benchmark, make_eval_env
from ..envs.actions import ActionScale
from .foreign import ForeignController

__all__ = ["RELEASED_ENV", "RELEASED_ACTORS", "AUTHORS_NUMBERS", "released_dir", "released_controllers",
           "controller_benchmark"]

RELEASED_ENV = "EQUIROTOR_RELEASED"
"""Environment variable naming the folder of the released actors."""

RELEASED_ACTORS = {
    # table label: files, in the order a foreign controller takes them (translational, then yaw)
    "released Mod-EMLP pair": ("MODUL_agent0.pt", "MODUL_agent1.pt"),
    "released Mono-EMLP": ("MONO_agent0.pt",),
}

AUTHORS_NUMBERS = {
    # the released Mod pair flown by its authors in their own simulator on their figure-eight, in the
    # paper's convention (shared/reference-policies/gym-rotor/README.md): what the fidelity test of
    # tests/evaluation/test_released.py reproduces here
    "released Mod-EMLP pair": {"ex_axis_rmse_cm": 10.22, "ev_axis_rmse_cms": 13.07, "eW_axis_rmse_degs": 7.29,
                               "eb1_rmse_deg": 0.15, "f_rms_N": 21.45},
}

_SUBDIR = Path("shared") / "reference-policies" / "gym-rotor"


def _candidates() -> list[Path]:
    env = os.environ.get(RELEASED_ENV)
    if env:
        return [Path(env)]
    repo = Path(__file__).resolve().parents[2]  # the checkout an editable install runs from
    out = []
    for base in (Path.cwd(), repo):
        out += [base.parent / _SUBDIR, base / _SUBDIR]
    return out


def released_dir(path=None) -> Path | None:
    """The folder holding every file of :data:`RELEASED_ACTORS`: ``path`` if given (ValueError naming
    the missing files otherwise), else the first candidate of the module docstring; None if none has them."""
    if path is not None:
        p = Path(path)
        missing = [f for files in RELEASED_ACTORS.values() for f in files if not (p / f).is_file()]
        if missing:
            raise ValueError(f"released actors folder {p} lacks {missing}")
        return p
    for p in _candidates():
        if all((p / f).is_file() for files in RELEASED_ACTORS.values() for f in files):
            return p
    return None


def released_controllers(path=None, feedforward: bool = False) -> dict:
    """{label: :class:`ForeignController`} of the released actors under the gym-rotor convention; empty
    when they are not found (and ``path`` is None)."""
    d = released_dir(path)
    if d is None:
        return {}
    return {label: ForeignController.from_files([d / f for f in files], "gym-rotor", name=label, feedforward=feedforward)
            for label, files in RELEASED_ACTORS.items()}


def controller_benchmark(controller, episodes: int = 10, seed: int = 1_000_003, steps: int | None = None) -> BenchmarkResult:
    """Score any controller ``(state, ref, dt) -> (f, M)`` on the learning-curve benchmark of
    definitions §8: the trainer's evaluation episodes (its eval env and default ``eval_seed``; nominal
    vehicle, 5 s on ``stabilise``), scored by the env exactly as a policy's evaluation is.

    The controller flies the env's true state against the env's reference; its wrench is handed to the
    monolithic env as normalised actions (the inverse of the env's :class:`ActionScale`; the env clips
    them to [-1, 1], i.e. f to [4 T_min, 4 T_max], M1 and M2 to 1 N m and M3 to the motors' yaw
    authority, which the motors impose anyway).
    """
    env = make_eval_env("mono", episodes, seed=seed)
    scale: ActionScale = env.config.actions
    if hasattr(controller, "reset"):
        controller.reset(env.num_envs)
    dt = float(env.config.dt)

    def policy(obs):
        f, M = controller(env.state, env.reference, dt)
        a = np.empty((env.num_envs, 4), np.float32)
        a[:, 0] = 2.0 * (np.asarray(f) - scale.f_min) / (scale.f_max - scale.f_min) - 1.0
        a[:, 1:3] = np.asarray(M)[:, :2] / scale.M12
        a[:, 3] = np.asarray(M)[:, 2] / scale.M3
        return {"mono": a}

    return evaluate_benchmark(policy, env, steps=steps, seed=seed)
