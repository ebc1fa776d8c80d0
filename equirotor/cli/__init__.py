"""The ``equirotor`` command line: thin subcommands over the library, one module each.

Each subcommand is one ``add_<name>_parser(subparsers)`` function that registers its parser and sets
``func`` to a handler ``(args) -> exit code``; add new ones to :data:`SUBCOMMANDS`. Handlers raise
ValueError for bad input, which :func:`main` reports as ``equirotor <command>: error: ...`` with
exit code 2 (argparse's own usage errors exit with 2 as well).
"""
from __future__ import annotations

import argparse
import sys

from .evaluate import add_evaluate_parser, add_report_parser
from .export import add_export_parser
from .fly import add_fly_parser
from .stress import add_stress_parser
from .sweep import add_study_parser, add_sweep_parser
from .train import add_train_parser

__all__ = ["main", "build_parser", "SUBCOMMANDS", "add_fly_parser", "add_export_parser", "add_train_parser", "add_stress_parser",
           "add_evaluate_parser", "add_report_parser", "add_sweep_parser", "add_study_parser"]


SUBCOMMANDS = (add_fly_parser, add_export_parser, add_train_parser, add_sweep_parser, add_study_parser, add_stress_parser,
               add_evaluate_parser, add_report_parser)
"""Functions ``(subparsers) -> parser`` that register one subcommand each."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="equirotor", description="Equivariant RL for quadrotor low-level control: simulation, training, evaluation."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv=None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    import torch

    # The networks are a few hundred units wide: a second thread only adds synchronisation, and on a
    # loaded machine (another run on the other core) a batched flight with torch's default threads ran
    # 20x slower than with one. Training sets its own (TrainConfig.torch_threads).
    torch.set_num_threads(1)
    try:
        return int(args.func(args) or 0)
    except ValueError as e:
        print(f"equirotor {args.command}: error: {e}", file=sys.stderr)
        return 2
