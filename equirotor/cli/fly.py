"""equirotor fly: one controller (or a trained policy) on a named trajectory."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from .common import (
    DEFAULT_FLIGHT_DIR, _add_actors_arguments, _add_fly_policy_argument, _add_metric_argument, _add_param_argument,
    _add_released_argument, _foreign_controller, _policy_controller, _safe_name, _trajectory, _trajectory_params,
)


def add_fly_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "fly",
        help="fly a controller on a named trajectory, save the flight log, print the flight metrics (docs/definitions.md §8)",
        description="Fly one or more vehicles on a named trajectory in the nominal simulator (200 Hz, motor "
        "saturation on), save the flight log (.npz) and print the flight metrics of docs/definitions.md §8.",
    )
    p.add_argument("--controller", default="geometric",
                   help="registered controller name (default: geometric; see equirotor.control.controller_names)")
    p.add_argument("--trajectory", default="figure8",
                   help="registered trajectory name (default: figure8; see equirotor.tasks.trajectory_names)")
    _add_param_argument(p)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="flight length in seconds (default: the trajectory's own, 27 s for figure8)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.npz",
                   help=f"flight log path (default: {DEFAULT_FLIGHT_DIR}/<controller>_<trajectory>.npz)")
    p.add_argument("--csv", type=Path, default=None, metavar="FILE.csv", help="also export the log as CSV")
    p.add_argument("--json", action="store_true",
                   help="print only one JSON object with the metrics of both conventions (the paper's "
                   "ex_axis_rmse_cm, ev_axis_rmse_cms, eW_axis_rmse_degs, f_rms_N; the norm ex_rmse_cm, ev_rmse_cms, "
                   "eW_rmse_degs, f_mean_N; eb1_rmse_deg, M3_absmax_Nm; null for a flight that crashed), crashed "
                   "(true/false), crash_time_s (null without a crash), n_crashed and n_vehicles")
    p.add_argument("--seed", type=int, default=None, help="seed for stochastic controllers (default: none)")
    p.add_argument("--n", type=int, default=1, help="number of vehicles flown at once (default: 1)")
    p.add_argument("--no-saturate", action="store_true",
                   help="apply the commanded wrench without motor saturation (reference-code behaviour)")
    p.add_argument("--paper", action="store_true",
                   help="add the paper's simulation rows, and the paper authors' released actors flown here, to the table")
    _add_metric_argument(p)
    _add_released_argument(p)
    _add_fly_policy_argument(p)
    _add_actors_arguments(p)
    p.set_defaults(func=_run_fly)
    return p


def _run_fly(args) -> int:
    from ..control import get_controller
    from ..dynamics import QuadParams
    from ..evaluation import PAPER_SIM_ROWS, crash_summary, flight_metrics, fly, format_metrics_table
    from ..evaluation.metrics import METRIC_CONVENTIONS
    from ..evaluation.released import RELEASED_ENV, released_controllers

    if args.paper and args.metric != "paper":
        raise ValueError("--paper prints the paper's rows, which are in the paper's convention: drop --metric norm")
    params = QuadParams()
    trajectory = _trajectory(args)  # bad --trajectory / --param fail before a policy loads
    if args.actors is not None and args.policy is not None:
        raise ValueError("give either --policy (a run directory) or --actors (exported files), not both")
    if args.actors is not None:
        controller = _foreign_controller(args.actors, args)
        args.controller = controller.name
    elif args.policy is not None:
        controller = _policy_controller(args)  # a trained run's actors (see the train section below)
        args.controller = controller.name
    else:
        controller = get_controller(args.controller, params)  # ValueError names the registered ones
    log = fly(controller, trajectory, params=params, duration=args.duration, n=args.n, seed=args.seed,
              saturate=not args.no_saturate)
    log.meta["controller"] = args.controller
    out = args.out or DEFAULT_FLIGHT_DIR / f"{_safe_name(args.controller)}_{_safe_name(args.trajectory)}.npz"
    path = log.save(out)
    if args.csv is not None:
        log.to_csv(args.csv)
    metrics = {**flight_metrics(log), **crash_summary(log)}
    if args.json:
        # NaN is not JSON: the metrics of a flight that crashed are null
        print(json.dumps({k: (None if isinstance(v, float) and v != v else v) for k, v in metrics.items()}))
        return 0
    rows = [(args.controller, metrics)]
    if args.policy is not None or args.actors is not None:  # the learned policy beside the geometric baseline
        base = fly("geometric", trajectory, params=params, duration=args.duration, n=args.n,
                   saturate=not args.no_saturate)
        rows.insert(0, ("geometric", {**flight_metrics(base), **crash_summary(base)}))
    released = {}
    if args.paper:
        released = released_controllers(args.released)
        for name, ctrl in released.items():
            flown = fly(ctrl, trajectory, params=params, duration=args.duration, saturate=not args.no_saturate)
            rows.append((f"{name} (flown here)", {**flight_metrics(flown), **crash_summary(flown)}))
        rows += list(PAPER_SIM_ROWS.items())
    shape = "".join(f", {k} = {v}" if isinstance(v, str) else f", {k} = {v:g}" for k, v in _trajectory_params(args).items())
    print(f"{args.trajectory}{shape}: {log.meta['duration']:.2f} s, {log.n_vehicles} vehicle(s), "
          f"saturation {'off' if args.no_saturate else 'on'}; {METRIC_CONVENTIONS[args.metric]}")
    print(format_metrics_table(rows, style="plain", metric=args.metric))
    if args.paper and not released:
        print(f"(the paper authors' released actors were not found: set ${RELEASED_ENV} or --released)")
    for name, m in rows:
        if m.get("crashed"):
            print(f"{name}: {m['n_crashed']} of {m['n_vehicles']} vehicle(s) crashed, first at "
                  f"{m['crash_time_s']:.2f} s (left the training envelope or tilted past 90 deg); its metrics "
                  "are over the vehicles that did not crash")
    print(f"flight log: {path}")
    return 0
