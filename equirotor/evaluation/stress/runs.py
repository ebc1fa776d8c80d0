"""Stress-testing training runs: :func:`load_policies` reads the policies of run directories (through
:mod:`equirotor.rundir`), and :func:`stress_runs` flies them beside a baseline controller at the step
they were trained with, and beside foreign controllers (actors exported elsewhere)."""
from __future__ import annotations

import json
from pathlib import Path

from ...rundir import RunDir, actor_sidecar_file
from ..policy import PolicyController
from .conditions import StressConfig, get_conditions
from .report import StressReport
from .runner import run_stress


def load_policies(run_dirs, feedforward: bool = False) -> dict:
    """{label: PolicyController} of training run directories (labels from the runs' sidecars; the run
    directory's name is appended where two labels coincide; ``feedforward``: with the reference
    feed-forward, labels ending " +ff"). Raises ValueError for a missing directory or one without actors."""
    if isinstance(run_dirs, (str, Path)):
        run_dirs = [run_dirs]
    loaded = []
    for d in run_dirs:
        p = Path(d)
        if not p.is_dir():
            raise ValueError(f"run directory {str(p)!r} does not exist")
        try:
            ctrl = PolicyController.from_run(p, feedforward=feedforward)
        except FileNotFoundError as e:
            raise ValueError(str(e)) from None
        except (RuntimeError, KeyError, json.JSONDecodeError) as e:
            # a sidecar / state_dict that does not match the current networks, or a damaged file
            raise ValueError(f"cannot load the actors of run directory {str(p)!r}: {e}") from None
        loaded.append((p, ctrl))
    labels = [c.name for _, c in loaded]
    out = {}
    for p, c in loaded:
        label = c.name if labels.count(c.name) == 1 else f"{c.name} [{p.name}]"
        if label in out:
            raise ValueError(f"run directory {str(p)!r} is given twice")
        c.name = label
        out[label] = c
    return out


def _check_run_dt(run_dir: Path, dt: float) -> None:
    """A policy acts at the step it was trained with; refuse to fly it at another one."""
    run = RunDir.open(run_dir)
    for agent, side in run.actor_sides().items():
        trained = side.get("dt")
        if trained is not None and abs(float(trained) - dt) > 1e-12:
            raise ValueError(f"{run.policy / actor_sidecar_file(agent)} was trained with dt = {trained} s but the "
                             f"stress test uses dt = {dt} s; set StressConfig.dt to {trained}")


def _foreign_label(ctrl, taken) -> str:
    """A foreign controller's row label: its ``name``, with its files' folder appended where that name is
    taken (two exports of one stem in different folders). Raises ValueError when it stays taken."""
    if not callable(ctrl):
        raise ValueError(f"foreign controllers must be callable controllers (state, ref, dt) -> (f, M), "
                         f"got {type(ctrl).__name__}")
    name = getattr(ctrl, "name", None)
    label = name if isinstance(name, str) and name else type(ctrl).__name__
    if label not in taken:
        return label
    paths = [Path(a.path) for a in getattr(ctrl, "actors", {}).values() if getattr(a, "path", None) is not None]
    if paths:
        label = f"{label} [{paths[0].parent.name or paths[0].parent}]"
    if label in taken:
        raise ValueError(f"foreign controller {label!r} is given twice or clashes with another row's label")
    return label


def _foreign_note(ctrl, dt: float) -> str:
    conv = getattr(getattr(ctrl, "convention", None), "name", None)
    what = (f"actors exported elsewhere, read under the {conv} convention" if conv
            else "a controller object given by the caller")
    return (f"{what}: flown through the same plant, realism models, parameter errors and (rotated) episodes as "
            "every row; sensor noise and observation latency act on the measured state every controller is "
            "handed, from which it builds its own observations and integrals as the policies do, so every "
            f"condition applies; the step it was trained with is not recorded, so it is flown at dt = {dt:g} s "
            "unchecked")


def stress_runs(run_dirs=(), config: StressConfig = StressConfig(), conditions=None,
                baseline: str | None = "geometric", progress=None, feedforward: bool = False,
                foreign=()) -> StressReport:
    """Stress-test the policies of ``run_dirs`` beside the ``baseline`` controller (a registered
    name, built for the nominal vehicle; None for no baseline). ``progress`` as in :func:`run_stress`;
    ``feedforward``: fly the policies of ``run_dirs`` with the reference feed-forward (definitions §9).

    ``foreign``: further controller objects, one row each after the runs' (e.g.
    :class:`~equirotor.evaluation.foreign.ForeignController` of actors exported elsewhere; labelled by their
    ``name``, with their files' folder appended where two coincide; their own ``feedforward`` applies). They
    fly exactly the episodes, plant and measurements of every other row: every condition acts on the plant or
    on the measured state handed to the controller, none inside a policy. Unlike a run's, their training step
    is unknown and not checked against ``config.dt``; the report's ``notes`` say so per row."""
    if isinstance(run_dirs, (str, Path)):
        run_dirs = [run_dirs]
    run_dirs = list(run_dirs)
    foreign = list(foreign or ())
    if baseline is None and not run_dirs and not foreign:
        raise ValueError("nothing to evaluate: give at least one run directory, a foreign controller or a baseline "
                         "controller")
    conds = get_conditions(conditions)  # bad names fail before any policy loads
    ctrls = {}
    if baseline is not None:
        ctrls[baseline] = baseline
    policies = load_policies(run_dirs, feedforward)
    for d in run_dirs:
        _check_run_dt(Path(d), config.dt)
    for label, c in policies.items():
        if label in ctrls:
            raise ValueError(f"policy label {label!r} clashes with the baseline's name")
        ctrls[label] = c
    notes = {}
    for c in foreign:
        label = _foreign_label(c, ctrls)
        ctrls[label] = c
        notes[label] = _foreign_note(c, config.dt)
    report = run_stress(ctrls, conds, config, progress=progress)
    report.notes = notes
    return report
