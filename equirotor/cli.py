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

__all__ = ["main", "build_parser", "SUBCOMMANDS", "add_fly_parser", "add_export_parser", "add_train_parser", "add_stress_parser", "add_evaluate_parser", "add_report_parser"]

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
    _add_fly_policy_argument(p)
    p.set_defaults(func=_run_fly)
    return p


def _run_fly(args) -> int:
    from .control import get_controller
    from .dynamics import QuadParams
    from .evaluation import PAPER_SIM_ROWS, flight_metrics, fly, format_metrics_table
    from .tasks import get_trajectory

    params = QuadParams()
    if getattr(args, "policy", None) is not None:
        controller = _policy_controller(args)  # a trained run's actors (see the train section below)
        args.controller = controller.name
    else:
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
    if getattr(args, "policy", None) is not None:  # the learned policy beside the geometric baseline
        rows.insert(0, ("geometric", flight_metrics(fly("geometric", trajectory, params=params,
                                                        duration=args.duration, n=args.n,
                                                        saturate=not args.no_saturate))))
    if args.paper:
        rows += list(PAPER_SIM_ROWS.items())
    print(f"{args.trajectory}: {log.meta['duration']:.2f} s, {log.n_vehicles} vehicle(s), "
          f"saturation {'off' if args.no_saturate else 'on'}")
    print(format_metrics_table(rows, style="plain"))
    print(f"flight log: {path}")
    return 0


# -- export (policy export; parser and handler kept together here, implementation in equirotor.export) --
def add_export_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "export",
        help="export a run's actor(s) as ONNX, TorchScript or a dependency-free C header (parity-checked)",
        description="Export the actor(s) of a training run (both modules for the modular framework) with the "
        "wrench conversion (normalised actions -> f, M; tau -> M1, M2 for mod) and a JSON sidecar "
        "(policy.json: observation layout, normalisation, frames, units, action scaling, integral rates). "
        "Every artefact is checked against the PyTorch actor (within 1e-5) before the command succeeds.",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="training run directory (actor_<agent>.pt files)")
    p.add_argument("--format", required=True, choices=("onnx", "torchscript", "c"), help="export format")
    p.add_argument("-o", "--out", required=True, type=Path, metavar="OUT_DIR", help="output directory")
    p.add_argument("--c-type", choices=("float", "double"), default="float",
                   help="arithmetic type of the generated C (default: float, like the PyTorch actors)")
    p.add_argument("--no-check", action="store_true", help="skip the parity check against PyTorch")
    p.add_argument("--tol", type=float, default=1e-5, help="parity tolerance (default: 1e-5)")
    p.set_defaults(func=_run_export)
    return p


def _run_export(args) -> int:
    from .export import ExportParityError, export_run

    try:
        res = export_run(args.run_dir, args.format, args.out, real=args.c_type, check=not args.no_check,
                         tol=args.tol)
    except ExportParityError as e:
        print(f"equirotor export: parity check failed: {e}", file=sys.stderr)
        return 1
    print(f"{res.framework}-{res.family} -> {res.format} in {res.out_dir}")
    for path in res.files:
        print(f"  {path.relative_to(res.out_dir)}")
    for name, err in res.parity.items():
        print(f"  parity {name}: " + ("not checked" if err is None else f"max error {err:.2e}"))
    return 0


# -- train and fly --policy (learning engineer; implementation in equirotor.algos / equirotor.evaluation.policy) --
def _add_fly_policy_argument(p) -> None:
    p.add_argument("--policy", type=Path, default=None, metavar="RUN_DIR",
                   help="fly the trained actors of a training run directory instead of --controller "
                   "(the table then shows the geometric controller beside it)")


def _policy_controller(args):
    from .evaluation.policy import PolicyController

    run = Path(args.policy)
    if not run.is_dir():
        raise ValueError(f"--policy {run}: not a directory (expected a training run directory)")
    try:
        return PolicyController.from_run(run)
    except FileNotFoundError as e:
        raise ValueError(f"--policy {run}: {e}") from None


def add_train_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "train",
        help="train TD3 / SAC / PPO on a framework preset (resumable, several seeds)",
        description="Train a policy on the stabilise task: presets mono-mlp, mono-emlp, mod-mlp, mod-emlp "
        "(framework x network family), any config field overridable with --set key=value. Writes a run "
        "directory (config.json, eval.csv, TensorBoard events, checkpoint.pt, actor_<agent>.pt/.json).",
    )
    p.add_argument("--preset", default=None, help="mono-mlp | mono-emlp | mod-mlp | mod-emlp (default: mod-emlp)")
    p.add_argument("--algo", default=None, help="td3 | sac | ppo (default: td3)")
    p.add_argument("--framework", default=None, help="mono | mod (overrides the preset)")
    p.add_argument("--net", default=None, help="network family mlp | emlp | inv (overrides the preset)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--ctde", dest="ctde", action="store_true", default=None,
                   help="modular: centralised critics (default)")
    g.add_argument("--dtde", dest="ctde", action="store_false", help="modular: decentralised critics")
    p.add_argument("--seed", type=int, default=None, help="seed (default: 0)")
    p.add_argument("--seeds", default=None, metavar="LIST", help="train several seeds, e.g. 0-9 or 0,3,5")
    p.add_argument("--processes", type=int, default=None,
                   help="parallel processes for --seeds (default: one per CPU core)")
    p.add_argument("--steps", type=int, default=None, metavar="N", help="total env steps (vehicle-steps)")
    p.add_argument("--num-envs", type=int, default=None, metavar="N", help="vehicles per env step")
    p.add_argument("--out", type=Path, default=None, metavar="RUN_DIR",
                   help="run directory (default: runs/<preset>-<algo>-s<seed>-<time>); with --seeds the parent")
    p.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                   help="continue a run from its last checkpoint (to --steps if given)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set td3.policy_delay=2 --set batch_size=128")
    p.add_argument("--quick", action="store_true",
                   help="quick-training deviations from SPEC 7: TD3 target rate tau 0.05 instead of 0.005 and "
                   "the reference code's mean-square policy regularisers (equirotor.algos.config.QUICK; "
                   "~10x fewer steps to a good policy)")
    p.add_argument("--demo", action="store_true",
                   help="the README's first command: a short mod-emlp TD3 run with --quick, then --fly figure8")
    p.add_argument("--fly", nargs="?", const="figure8", default=None, metavar="TRAJECTORY",
                   help="after training, fly the policy and the geometric controller (default figure8)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_train)
    return p


def _run_train(args) -> int:
    from .algos.config import DEMO, QUICK, make_config
    from .algos.trainer import parse_seeds, resume, train, train_seeds

    if args.resume is not None:
        given = [n for n in ("preset", "algo", "framework", "net", "ctde", "seed", "seeds", "num_envs", "out",
                             "quick", "demo")
                 if getattr(args, n) not in (None, False)] + (["--set"] if args.overrides else [])
        if given:
            raise ValueError(f"--resume continues a run with its own config; drop {given} (only --steps applies)")
        try:
            res = resume(args.resume, total_steps=args.steps, progress=not args.no_progress)
        except FileNotFoundError as e:
            raise ValueError(str(e)) from None
        results = [res]
    else:
        fields = dict(algo=args.algo, framework=args.framework, net=args.net, ctde=args.ctde, seed=args.seed,
                      total_steps=args.steps, num_envs=args.num_envs)
        preset = args.preset
        overrides = (list(QUICK) if args.quick else []) + list(args.overrides)
        if args.demo:
            preset = preset or DEMO["preset"]
            overrides = list(DEMO["overrides"]) + overrides
            fields["algo"] = fields["algo"] or "td3"
            args.fly = args.fly or "figure8"
        config = make_config(preset or "mod-emlp", overrides=overrides, **fields)
        if args.seeds is not None:
            if args.seed is not None:
                raise ValueError("give either --seed or --seeds, not both")
            if args.processes is not None and args.processes < 1:
                raise ValueError(f"--processes must be >= 1, got {args.processes}")
            out = train_seeds(config, parse_seeds(args.seeds), out_root=args.out, processes=args.processes)
            for run_dir, steps, bench, wall in out:
                print(f"{run_dir}: {steps} env steps, benchmark {bench:.3f}, {wall:.0f} s")
            return 0
        try:
            results = [train(config, out=args.out, progress=not args.no_progress)]
        except FileExistsError as e:
            raise ValueError(str(e)) from None
    for res in results:
        print(f"{res.run_dir}: {res.env_steps} env steps in {res.wall_s:.0f} s, "
              f"benchmark {res.last_benchmark:.3f} (best {res.best_benchmark:.3f})")
        if args.fly:
            from .algos.trainer import BEST_DIR
            from .evaluation import format_metrics_table
            from .evaluation.policy import compare_with_geometric

            best = Path(res.run_dir) / BEST_DIR
            rows = compare_with_geometric(best, args.fly)
            print(f"flight test {args.fly} (best policy, {best}):")
            print(format_metrics_table(rows, style="plain"))
    return 0


# -- stress (robustness suite; implementation in equirotor.evaluation.stress) ------------------------
def add_stress_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "stress",
        help="robustness suite: policies and the geometric baseline under realism options, parameter "
        "errors and rotated episodes",
        description="Fly each run's policy and the geometric baseline through the same episodes under each "
        "condition (nominal; motor lag, action / observation latency, sensor noise, wind gusts, drag, "
        "impulses; +-20 %% parameter errors; large heading errors; the episodes rotated about e3) and "
        "print the success rate (no SPEC-6 crash / out of bounds) and the e_x / e_b1 RMSE per condition, "
        "with the spread over rotations (~0 for exactly equivariant controllers). Use --list-conditions "
        "for the magnitudes.",
    )
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="training run directories (actor_<agent>.pt/.json); none: the baseline only")
    p.add_argument("--episodes", type=int, default=10, metavar="N",
                   help="episodes per condition, flown as one batch of N vehicles (default: 10)")
    p.add_argument("--trajectory", default="stabilise",
                   help="registered trajectory name (default: stabilise; see equirotor.tasks.trajectory_names)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="episode length in seconds (default: the trajectory's own, 5 s for stabilise)")
    p.add_argument("--conditions", default=None, metavar="LIST",
                   help="comma-separated subset of the conditions (default: all; see --list-conditions)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes and the realism noise (default: 0)")
    p.add_argument("--baseline", default="geometric",
                   help="registered baseline controller, or 'none' (default: geometric)")
    p.add_argument("--no-saturate", action="store_true", help="no motor saturation (reference-code behaviour)")
    p.add_argument("--json", action="store_true", help="print only one JSON object with every result")
    p.add_argument("--list-conditions", action="store_true", help="list the conditions and their magnitudes, then exit")
    p.set_defaults(func=_run_stress)
    return p


def _run_stress(args) -> int:
    from .evaluation.stress import StressConfig, get_conditions, stress_runs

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
    config = StressConfig(episodes=args.episodes, trajectory=args.trajectory, duration=args.duration,
                          saturate=not args.no_saturate, seed=args.seed)
    progress = (lambda line: print(line, file=sys.stderr, flush=True)) if sys.stderr.isatty() else None
    report = stress_runs(args.run_dirs, config, conditions=args.conditions, baseline=baseline, progress=progress)
    print(report.to_json() if args.json else report.format_table())
    return 0


# -- evaluate and report (flight-test tables, figures, HTML report; implementation in equirotor.evaluation) --
def _add_flight_test_arguments(p) -> None:
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="training run directories, or folders holding them; runs of one configuration "
                   "(framework, network, algorithm) with different seeds are aggregated to mean ± std. "
                   "None: the geometric baseline only")
    p.add_argument("--trajectory", default="figure8",
                   help="registered trajectory name flown by every policy and the baseline (default: figure8)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="flight length in seconds (default: the trajectory's own, 30 s for figure8)")


def add_evaluate_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "evaluate",
        help="fly trained runs and the geometric baseline on a trajectory; print and save the SPEC-8 table",
        description="Fly every run's deterministic policy and the geometric controller (always the first "
        "row) on the same flight test (nominal vehicle, 200 Hz, motor saturation on) and print the paper's "
        "table: RMSE of e_x, e_v, e_Omega, e_b1, mean thrust, max |M3|. The table is saved as CSV, Markdown "
        "and JSON (eval_<trajectory>.*) in --out.",
    )
    _add_flight_test_arguments(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the tables (default: 'eval' next to the first run, or runs/eval)")
    p.add_argument("--json", action="store_true",
                   help="print only one JSON object: rows keyed by label with the six metric keys (plus std, details)")
    p.add_argument("--paper", action="store_true", help="add the paper's simulation rows (figure-eight) to the table")
    p.add_argument("--no-saturate", action="store_true",
                   help="apply the commanded wrench without motor saturation (reference-code behaviour)")
    p.add_argument("--plots", action="store_true",
                   help="also save figures (PNG, SVG) in --out: learning curves, and the 3-D path and time "
                   "series of every row's flight (median-e_x seed)")
    p.set_defaults(func=_run_evaluate)
    return p


def _run_evaluate(args) -> int:
    from .evaluation.evaluate import default_out_dir, evaluate_runs
    from .evaluation.runs import find_runs, group_runs

    runs = find_runs(args.run_dirs) if args.run_dirs else []
    ev = evaluate_runs(runs, trajectory=args.trajectory, duration=args.duration, saturate=not args.no_saturate,
                       progress=lambda msg: print(msg, file=sys.stderr))
    out = args.out if args.out is not None else default_out_dir(runs)
    paths = ev.save(out, paper=args.paper)
    figures = []
    if args.plots:
        from .evaluation.plots import plot_flight_path_3d, plot_learning_curves, plot_time_series

        groups = group_runs(runs)
        if any(r.has_curve for r in runs):
            figures += plot_learning_curves(groups, out / "learning_curves")
        for row in ev.rows:
            f = row.representative()
            if f is not None:
                stem = _safe_name(f"{row.label}_{ev.trajectory}")
                figures += plot_flight_path_3d(f.log, out / f"path_{stem}", title=row.label)
                figures += plot_time_series(f.log, out / f"timeseries_{stem}", title=row.label)
    if args.json:
        print(json.dumps(ev.to_dict(paper=args.paper)))
        return 0
    print(ev.title())
    print(ev.table("plain", paper=args.paper))
    for note in ev.notes(paper=args.paper):
        print(f"  * {note}")
    print("tables: " + ", ".join(str(p) for p in paths.values()))
    if figures:
        print(f"figures: {len(figures)} files in {out}")
    return 0


def add_report_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "report",
        help="one self-contained HTML page: flight-test table, learning curves, interactive 3-D trajectories",
        description="Fly the runs and the geometric baseline (as 'evaluate' does) and write one self-contained "
        "HTML page (works offline: plotly.js and every figure are embedded) with the table, the learning "
        "curves across seeds, interactive 3-D trajectories and each flight's time series.",
    )
    _add_flight_test_arguments(p)
    p.add_argument("-o", "--out", type=Path, default=None, metavar="FILE.html",
                   help="the page written (default: report_<trajectory>.html in 'eval' next to the first run, "
                   "or runs/eval)")
    p.add_argument("--title", default=None, help="page title")
    p.add_argument("--column", default="return_mean", choices=("return_mean", "benchmark", "crash_rate"),
                   help="eval.csv column of the learning curves (default: return_mean, SPEC 8's return)")
    p.add_argument("--no-timeseries", action="store_true", help="leave out the per-flight time-series figures")
    p.set_defaults(func=_run_report)
    return p


def _run_report(args) -> int:
    from .evaluation.evaluate import default_out_dir
    from .evaluation.report import build_report
    from .evaluation.runs import find_runs

    runs = find_runs(args.run_dirs) if args.run_dirs else []
    out = args.out if args.out is not None else default_out_dir(runs) / f"report_{_safe_name(args.trajectory)}.html"
    path = build_report(runs, out, trajectory=args.trajectory, duration=args.duration, title=args.title,
                        column=args.column, timeseries=not args.no_timeseries,
                        progress=lambda msg: print(msg, file=sys.stderr))
    print(f"report: {path} ({path.stat().st_size / 1e6:.1f} MB, self-contained)")
    return 0


SUBCOMMANDS = (add_fly_parser, add_export_parser, add_train_parser, add_stress_parser, add_evaluate_parser, add_report_parser)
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
