"""The ``equirotor`` command line: thin subcommands over the library.

Each subcommand is one ``add_<name>_parser(subparsers)`` function that registers its parser and sets
``func`` to a handler ``(args) -> exit code``; add new ones to :data:`SUBCOMMANDS`. Handlers raise
ValueError for bad input, which :func:`main` reports as ``equirotor <command>: error: ...`` with
exit code 2 (argparse's own usage errors exit with 2 as well).
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

__all__ = ["main", "build_parser", "SUBCOMMANDS", "add_fly_parser"]

DEFAULT_FLIGHT_DIR = Path("runs") / "flights"


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "flight"


# -- fly ------------------------------------------------------------------------------------------
def add_fly_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "fly",
        help="fly a controller on a named trajectory, save the flight log, print the SPEC-8 metrics",
        description="Fly one or more vehicles on a named trajectory in the nominal simulator (200 Hz, motor "
        "saturation on), save the flight log (.npz) and print the SPEC-8 flight metrics.",
    )
    p.add_argument("--controller", default="geometric",
                   help="registered controller name (default: geometric; see equirotor.control.controller_names)")
    p.add_argument("--trajectory", default="figure8",
                   help="registered trajectory name (default: figure8; see equirotor.tasks.trajectory_names)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="flight length in seconds (default: the trajectory's own, 30 s for figure8)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.npz",
                   help=f"flight log path (default: {DEFAULT_FLIGHT_DIR}/<controller>_<trajectory>.npz)")
    p.add_argument("--csv", type=Path, default=None, metavar="FILE.csv", help="also export the log as CSV")
    p.add_argument("--json", action="store_true",
                   help="print only one JSON object with the metrics (ex_rmse_cm ... M3_absmax_Nm)")
    p.add_argument("--seed", type=int, default=None, help="seed for stochastic controllers (default: none)")
    p.add_argument("--n", type=int, default=1, help="number of vehicles flown at once (default: 1)")
    p.add_argument("--no-saturate", action="store_true",
                   help="apply the commanded wrench without motor saturation (reference-code behaviour)")
    p.add_argument("--paper", action="store_true", help="add the paper's simulation rows to the table")
    p.set_defaults(func=_run_fly)
    return p


def _run_fly(args) -> int:
    from .control import get_controller
    from .dynamics import QuadParams
    from .evaluation import PAPER_SIM_ROWS, flight_metrics, fly, format_metrics_table
    from .tasks import get_trajectory

    params = QuadParams()
    controller = get_controller(args.controller, params)  # ValueError names the registered ones
    trajectory = get_trajectory(args.trajectory)
    log = fly(controller, trajectory, params=params, duration=args.duration, n=args.n, seed=args.seed,
              saturate=not args.no_saturate)
    log.meta["controller"] = args.controller
    out = args.out or DEFAULT_FLIGHT_DIR / f"{_safe_name(args.controller)}_{_safe_name(args.trajectory)}.npz"
    path = log.save(out)
    if args.csv is not None:
        log.to_csv(args.csv)
    metrics = flight_metrics(log)
    if args.json:
        print(json.dumps(metrics))
        return 0
    rows = [(args.controller, metrics)]
    if args.paper:
        rows += list(PAPER_SIM_ROWS.items())
    print(f"{args.trajectory}: {log.meta['duration']:.2f} s, {log.n_vehicles} vehicle(s), "
          f"saturation {'off' if args.no_saturate else 'on'}")
    print(format_metrics_table(rows, style="plain"))
    print(f"flight log: {path}")
    return 0


SUBCOMMANDS = (add_fly_parser,)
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
    try:
        return int(args.func(args) or 0)
    except ValueError as e:
        print(f"equirotor {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
