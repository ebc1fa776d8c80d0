"""equirotor stress: the robustness suite (implementation in equirotor.evaluation.stress)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import (
    _add_actors_arguments, _add_feedforward_argument, _add_param_argument, _foreign_rows, _trajectory, _trajectory_params,
)


def add_stress_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "stress",
        help="robustness suite: policies and the geometric baseline under realism options, parameter "
        "errors and rotated episodes",
        description="Fly each run's policy and the geometric baseline through the same episodes under each "
        "condition (nominal; motor lag, action / observation latency, sensor noise, wind gusts, drag, "
        "impulses; +-20 %% parameter errors; large heading errors; the episodes rotated about e3) and "
        "print per condition how many episodes crashed (left the bounds of docs/definitions.md §6 or tilted past 90 deg), the "
        "success rate and the e_x / e_b1 RMSE over the episodes that did not crash, "
        "with the spread over rotations (~0 for exactly equivariant controllers). --actors adds actors exported "
        "elsewhere (e.g. the paper authors' released ones) as rows flown through the same episodes. Use "
        "--list-conditions for the magnitudes.",
    )
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="training run directories (actor_<agent>.pt/.json); none: the baseline (and --actors) only")
    p.add_argument("--episodes", type=int, default=10, metavar="N",
                   help="episodes per condition, flown as one batch of N vehicles (default: 10)")
    p.add_argument("--trajectory", default="stabilise",
                   help="registered trajectory name (default: stabilise; see equirotor.tasks.trajectory_names)")
    _add_param_argument(p)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="episode length in seconds (default: the trajectory's own, 5 s for stabilise)")
    p.add_argument("--conditions", default=None, metavar="LIST",
                   help="comma-separated subset of the conditions (default: all; see --list-conditions)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes and the realism noise (default: 0)")
    p.add_argument("--baseline", default="geometric",
                   help="registered baseline controller, or 'none' (default: geometric)")
    p.add_argument("--no-saturate", action="store_true", help="no motor saturation (reference-code behaviour)")
    p.add_argument("--json", action="store_true", help="print only one JSON object with every result")
    _add_feedforward_argument(p)
    _add_actors_arguments(p, repeat=True)
    p.add_argument("--list-conditions", action="store_true", help="list the conditions and their magnitudes, then exit")
    p.set_defaults(func=_run_stress)
    return p


def _run_stress(args) -> int:
    from ..evaluation.stress import StressConfig, get_conditions, stress_runs

    if args.list_conditions:
        for c in get_conditions(args.conditions):
            print(f"{c.name:<15} {c.kind:<9} {c.description}")
        return 0
    if args.episodes < 1:
        raise ValueError(f"--episodes must be an integer >= 1, got {args.episodes}")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be a positive number of seconds, got {args.duration}")
    if args.seed < 0:
        raise ValueError(f"--seed must be an integer >= 0, got {args.seed}")
    baseline = None if args.baseline.lower() == "none" else args.baseline
    _trajectory(args)  # the name and its --param values, with the CLI's wording
    config = StressConfig(episodes=args.episodes, trajectory=args.trajectory, duration=args.duration,
                          saturate=not args.no_saturate, seed=args.seed,
                          trajectory_params=tuple(_trajectory_params(args).items()))
    foreign = _foreign_rows(args)  # a bad --actors file fails before anything is flown
    progress = (lambda line: print(line, file=sys.stderr, flush=True)) if sys.stderr.isatty() else None
    report = stress_runs(args.run_dirs, config, conditions=args.conditions, baseline=baseline, progress=progress,
                         feedforward=args.feedforward, foreign=foreign)
    print(report.to_json() if args.json else report.format_table())
    return 0
