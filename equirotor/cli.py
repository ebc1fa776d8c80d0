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

__all__ = ["main", "build_parser", "SUBCOMMANDS", "add_fly_parser", "add_export_parser", "add_train_parser", "add_stress_parser",
           "add_evaluate_parser", "add_report_parser", "add_sweep_parser", "add_study_parser"]

DEFAULT_FLIGHT_DIR = Path("runs") / "flights"


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "flight"


# -- trajectory parameters (--trajectory NAME --param KEY=VALUE; shared by fly, evaluate, report, stress) --
def _key_value(text: str) -> tuple:
    key, sep, value = text.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. radius=1.5), got {text!r}")
    return key.strip(), value.strip()


def _add_param_argument(p) -> None:
    p.add_argument("--param", dest="params", action="append", type=_key_value, default=[], metavar="KEY=VALUE",
                   help="a shape parameter of --trajectory in SI units (m, s, rad, rad/s), repeatable, e.g. "
                   "--trajectory circle --param radius=1.5 --param yaw_rate=0.35; the keys and ranges of each "
                   "trajectory are in equirotor.tasks.trajectories.PARAMETERS")


def _trajectory_params(args) -> dict:
    """The validated --param values of --trajectory (ValueError naming the key and its range)."""
    from .tasks.trajectories import parse_trajectory_params

    pairs = list(getattr(args, "params", None) or [])
    if not pairs:
        return {}
    try:
        return parse_trajectory_params(args.trajectory, pairs)
    except ValueError as e:
        raise ValueError(f"--param: {e}") from None


def _trajectory(args):
    from .tasks import get_trajectory

    get_trajectory(args.trajectory)  # an unknown name is reported before its parameters
    return get_trajectory(args.trajectory, **_trajectory_params(args))


# -- fly ------------------------------------------------------------------------------------------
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
                   help="flight length in seconds (default: the trajectory's own, 30 s for figure8)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.npz",
                   help=f"flight log path (default: {DEFAULT_FLIGHT_DIR}/<controller>_<trajectory>.npz)")
    p.add_argument("--csv", type=Path, default=None, metavar="FILE.csv", help="also export the log as CSV")
    p.add_argument("--json", action="store_true",
                   help="print only one JSON object with the metrics (ex_rmse_cm ... M3_absmax_Nm; null for a "
                   "flight that crashed), crashed (true/false), crash_time_s (null without a crash), "
                   "n_crashed and n_vehicles")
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
    from .evaluation import PAPER_SIM_ROWS, crash_summary, flight_metrics, fly, format_metrics_table

    params = QuadParams()
    trajectory = _trajectory(args)  # bad --trajectory / --param fail before a policy loads
    if getattr(args, "policy", None) is not None:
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
    if getattr(args, "policy", None) is not None:  # the learned policy beside the geometric baseline
        base = fly("geometric", trajectory, params=params, duration=args.duration, n=args.n,
                   saturate=not args.no_saturate)
        rows.insert(0, ("geometric", {**flight_metrics(base), **crash_summary(base)}))
    if args.paper:
        rows += list(PAPER_SIM_ROWS.items())
    shape = "".join(f", {k} = {v:g}" for k, v in _trajectory_params(args).items())
    print(f"{args.trajectory}{shape}: {log.meta['duration']:.2f} s, {log.n_vehicles} vehicle(s), "
          f"saturation {'off' if args.no_saturate else 'on'}")
    print(format_metrics_table(rows, style="plain"))
    for name, m in rows:
        if m.get("crashed"):
            print(f"{name}: {m['n_crashed']} of {m['n_vehicles']} vehicle(s) crashed, first at "
                  f"{m['crash_time_s']:.2f} s (left the training envelope or tilted past 90 deg); its metrics "
                  "are over the vehicles that did not crash")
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
    _add_feedforward_argument(p)


def _add_feedforward_argument(p) -> None:
    p.add_argument("--feedforward", action="store_true",
                   help="fly the policies with the reference feed-forward (docs/definitions.md §9): the same network in the "
                   "frame that moves and tilts with the reference, so that it is handed the reference's acceleration; "
                   "rows labelled +ff. Default: the network alone, as in the paper")


def _policy_controller(args):
    from .evaluation.policy import PolicyController

    run = Path(args.policy)
    if not run.is_dir():
        raise ValueError(f"--policy {run}: not a directory (expected a training run directory)")
    try:
        return PolicyController.from_run(run, feedforward=args.feedforward)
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
    p.add_argument("--seed", type=int, default=None, help="seed (default: 0; with --demo the demo's, see --demo)")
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
                   help="the quick recipe (equirotor.algos.config.QUICK, docs/design.md): TD3 target rate 0.05, "
                   "32 vehicles with 2.5 s training episodes starting with random leaky integrals, batch 128, "
                   "invariant critics behind emlp actors, layer-normalised critics, twice the paper's actor rate and "
                   "four times its critic rate on one 36k cosine cycle, actors anchored to command hover at the hover "
                   "equilibrium; "
                   "the recipe's budget (equirotor.algos.config.QUICK_STEPS) unless --steps is given")
    p.add_argument("--demo", action="store_true",
                   help="the README's first command: a 16k-step mod-emlp TD3 run with --quick (seed 3), then --fly "
                   "figure8 and the five named flight tests (network alone and +ff)")
    p.add_argument("--fly", nargs="?", const="figure8", default=None, metavar="TRAJECTORY",
                   help="after training, fly the policy and the geometric controller (default figure8)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_train)
    return p


def _run_train(args) -> int:
    from .algos.config import DEMO, make_config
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
        quick = bool(args.quick or args.demo)
        if args.demo:
            preset = preset or DEMO["preset"]
            fields["algo"] = fields["algo"] or DEMO["algo"]
            fields["total_steps"] = fields["total_steps"] or DEMO["total_steps"]
            fields["seed"] = DEMO["seed"] if fields["seed"] is None else fields["seed"]
            args.fly = args.fly or "figure8"
        config = make_config(preset or "mod-emlp", overrides=list(args.overrides), quick=quick, **fields)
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
            rows = compare_with_geometric(best, args.fly, feedforward=(False, True))
            print(f"flight test {args.fly} (best policy, {best}; +ff: with the reference feed-forward, "
                  "docs/definitions.md §9):")
            print(format_metrics_table(rows, style="plain"))
            if args.demo:
                _print_flight_suite(best)
    return 0


def _print_flight_suite(policy_dir) -> None:
    """One line per named flight test of the kept policy, flown by the network alone and with the
    reference feed-forward: e_x, e_Omega and the crash of each (the demo's summary)."""
    from .evaluation.policy import PolicyController
    from .evaluation.suite import FLIGHT_TESTS, fly_suite

    modes = {label: fly_suite(PolicyController.from_run(policy_dir, feedforward=ff), FLIGHT_TESTS)
             for label, ff in (("network alone", False), ("+ff", True))}
    print("named flight tests (best policy): e_x RMSE [cm] / e_Omega RMSE [deg/s]")
    print(f"  {'test':10s}" + "".join(f"  {label:>28s}" for label in modes))
    for i, test in enumerate(FLIGHT_TESTS):
        cells = []
        for results in modes.values():
            r = results[i]
            m = r.metrics
            cells.append(f"CRASHED at {r.crash_time_s:.2f} s" if r.crashed
                         else f"{m['ex_rmse_cm']:7.2f} / {m['eW_rmse_degs']:6.2f}  no crash")
        print(f"  {test.label:10s}" + "".join(f"  {c:>28s}" for c in cells))
    print("  crashed: " + ", ".join(f"{sum(r.crashed for r in results)} of {len(results)} {label}"
                                    for label, results in modes.items()))


# -- sweep (grids of training runs; implementation in equirotor.sweep) -----------------------------
def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sweep",
        help="train a grid of runs (presets x algorithms x seeds) on local processes or a Ray cluster; "
        "idempotent and resumable",
        description="Train every preset x algorithm x seed as an ordinary run directory DIR/<preset>-<algo>"
        "[-quick]-s<seed>, one process per core (or one Ray task per run). Running the same command again "
        "skips finished runs and resumes interrupted ones from their checkpoints (bit-exact, as train "
        "--resume); a run that fails is reported and the others go on. DIR/sweep.json lists every run's "
        "status. The grid comes from the flags or from a TOML file with the same fields (README).",
    )
    p.add_argument("grid", nargs="?", type=Path, default=None, metavar="GRID.toml",
                   help="grid file (keys presets, algos, seeds, steps, quick, overrides, out, backend, address, "
                   "processes); --out, --backend, --address and --processes override it")
    p.add_argument("--presets", default=None, metavar="LIST", help="e.g. mono-mlp,mod-emlp (all four: "
                   "mono-mlp,mod-mlp,mono-emlp,mod-emlp)")
    p.add_argument("--algos", default=None, metavar="LIST", help="e.g. td3,ppo (td3, sac, ppo)")
    p.add_argument("--seeds", default=None, metavar="LIST", help="e.g. 0-9 or 0,3,5")
    p.add_argument("--steps", type=int, default=None, metavar="N", help="total env steps of every run")
    p.add_argument("--quick", action="store_true", help="the quick-training recipe of train --quick")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override applied to every run, as train --set")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="the sweep directory")
    p.add_argument("--backend", choices=("local", "ray"), default=None,
                   help="local: spawned processes on this machine (default); ray: one Ray task per run "
                   "(DIR must be storage every node reaches at the same path)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster address (e.g. auto or ray://head:10001); default: start a local instance")
    p.add_argument("--processes", type=int, default=None, metavar="P",
                   help="runs at once (default: one per CPU core, or the Ray cluster's CPUs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_sweep)
    return p


def _run_sweep(args) -> int:
    from .sweep import GridSpec, load_grid_toml, run_sweep

    if args.grid is not None:
        given = [f"--{n}" for n in ("presets", "algos", "seeds", "steps") if getattr(args, n) is not None]
        given += (["--quick"] if args.quick else []) + (["--set"] if args.overrides else [])
        if given:
            raise ValueError(f"give the grid either in {args.grid} or as flags, not both (drop {given}); only "
                             "--out, --backend, --address and --processes override the file")
        spec = load_grid_toml(args.grid, out=args.out, backend=args.backend, address=args.address,
                              processes=args.processes)
    else:
        missing = [n for n in ("presets", "algos", "seeds", "out") if getattr(args, n) is None]
        if missing:
            raise ValueError(f"{missing[0]} is required: --{missing[0]} (or give a GRID.toml)")
        spec = GridSpec(presets=args.presets, algos=args.algos, seeds=args.seeds, steps=args.steps, quick=args.quick,
                        overrides=tuple(args.overrides), out=args.out, backend=args.backend or "local",
                        address=args.address, processes=args.processes)
    try:
        state = run_sweep(spec, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"equirotor sweep: interrupted; the same command resumes {spec.out}", file=sys.stderr)
        return 130
    c = state.counts({r.name for r in spec.runs()})
    print(f"sweep {spec.out}: {c['done']} done, {c['failed']} failed of {sum(c.values())} runs ({state.path})")
    return 1 if c["failed"] else 0


# -- study (the paper's grid, flown and compared; implementation in equirotor.sweep.study) ----------
def add_study_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "study",
        help="the paper's study: train its grid with the quick recipe and the paper's hyperparameters, fly "
        "every kept policy, test the paper's claims and write RESULTS.md",
        description="Sweep the four frameworks x TD3, SAC, PPO x seeds twice (OUT/quick: train --quick; "
        "OUT/paper: the paper's hyperparameters at --paper-steps), fly every run's kept policy on the "
        "figure-eight, circle and hover, compare EMLP with MLP and Mod with Mono (95%% bootstrap intervals "
        "over seeds) and write RESULTS.md, study.json and figures/ into --results. Running it again trains "
        "only what is missing and resumes interrupted runs.",
    )
    p.add_argument("--out", type=Path, default=Path("runs") / "study", metavar="DIR",
                   help="where the two sweeps live (default runs/study)")
    p.add_argument("--results", type=Path, default=Path("docs") / "results", metavar="DIR",
                   help="where RESULTS.md, study.json and figures/ go (default docs/results)")
    p.add_argument("--seeds", default="0-4", metavar="LIST", help="e.g. 0-4 (default) or 0-9")
    p.add_argument("--paper-steps", type=int, default=None, metavar="N",
                   help="env steps of every paper-hyperparameter run (default 20000; the paper trains 300000)")
    p.add_argument("--quick-steps", type=int, default=None, metavar="N",
                   help="env steps of every quick-recipe run (default: the recipe's own)")
    p.add_argument("--presets", default=None, metavar="LIST", help="default: all four frameworks")
    p.add_argument("--algos", default=None, metavar="LIST", help="default: td3,sac,ppo")
    p.add_argument("--recipes", default=None, metavar="LIST", help="quick,paper (default both)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override applied to every run of both recipes, as train --set")
    p.add_argument("--no-train", action="store_true",
                   help="train nothing: fly and compare the finished runs and rewrite the results")
    p.add_argument("--backend", choices=("local", "ray"), default="local", help="as equirotor sweep")
    p.add_argument("--address", default=None, metavar="ADDR", help="as equirotor sweep")
    p.add_argument("--processes", type=int, default=None, metavar="P", help="as equirotor sweep")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_study)
    return p


def _run_study(args) -> int:
    from .sweep.study import DEFAULT_PAPER_STEPS, StudySpec, run_study

    kw = {k: getattr(args, k) for k in ("presets", "algos", "recipes") if getattr(args, k) is not None}
    kw = {k: tuple(x.strip() for x in v.split(",") if x.strip()) for k, v in kw.items()}
    spec = StudySpec(out=args.out, results=args.results, seeds=args.seeds,
                     paper_steps=DEFAULT_PAPER_STEPS if args.paper_steps is None else args.paper_steps, quick_steps=args.quick_steps,
                     backend=args.backend, address=args.address, processes=args.processes,
                     overrides=tuple(args.overrides), **kw)
    # the command that regenerates everything: this one, training included
    argv = sys.argv[2:] if sys.argv[1:2] == ["study"] else []
    command = " ".join(["equirotor", "study"] + [a for a in argv if a not in ("--no-train", "--no-progress")])
    try:
        result = run_study(spec, train=not args.no_train, progress=not args.no_progress, command=command)
    except KeyboardInterrupt:
        print(f"equirotor study: interrupted; the same command resumes {spec.out}", file=sys.stderr)
        return 130
    print(f"study: {result.results}")
    return 0


def _expand_sweep_dirs(paths) -> tuple[list, list]:
    """``paths`` with every sweep directory (one holding sweep.json) replaced by its finished runs;
    and the sweeps' states (for the report's grid table)."""
    from .sweep import is_sweep_dir, load_sweep

    out, sweeps = [], []
    for p in paths:
        if not is_sweep_dir(p):
            out.append(p)
            continue
        state = load_sweep(p)
        done = state.run_dirs(("done",))
        c = state.counts()
        if len(done) < len(state.runs):
            print(f"sweep {p}: {len(state.runs) - len(done)} of {len(state.runs)} runs not finished "
                  f"({c['running']} running, {c['pending']} pending, {c['failed']} failed): left out", file=sys.stderr)
        if not done:
            raise ValueError(f"sweep {p} has no finished runs yet (see {state.path})")
        out += done
        sweeps.append(state)
    return out, sweeps


# -- stress (robustness suite; implementation in equirotor.evaluation.stress) ------------------------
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
        "with the spread over rotations (~0 for exactly equivariant controllers). Use --list-conditions "
        "for the magnitudes.",
    )
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="training run directories (actor_<agent>.pt/.json); none: the baseline only")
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
    _trajectory(args)  # the name and its --param values, with the CLI's wording
    config = StressConfig(episodes=args.episodes, trajectory=args.trajectory, duration=args.duration,
                          saturate=not args.no_saturate, seed=args.seed,
                          trajectory_params=tuple(_trajectory_params(args).items()))
    progress = (lambda line: print(line, file=sys.stderr, flush=True)) if sys.stderr.isatty() else None
    report = stress_runs(args.run_dirs, config, conditions=args.conditions, baseline=baseline, progress=progress,
                         feedforward=args.feedforward)
    print(report.to_json() if args.json else report.format_table())
    return 0


# -- evaluate and report (flight-test tables, figures, HTML report; implementation in equirotor.evaluation) --
def _add_flight_test_arguments(p) -> None:
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="training run directories, folders holding them, or sweep directories (sweep.json: "
                   "their finished runs); runs of one configuration "
                   "(framework, network, algorithm) with different seeds are aggregated to mean ± std. "
                   "None: the geometric baseline only")
    p.add_argument("--trajectory", default="figure8",
                   help="registered trajectory name flown by every policy and the baseline (default: figure8)")
    _add_param_argument(p)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="flight length in seconds (default: the trajectory's own, 30 s for figure8)")
    _add_feedforward_argument(p)


def add_evaluate_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "evaluate",
        help="fly trained runs and the geometric baseline on a trajectory; print and save the flight-test table (docs/definitions.md §8)",
        description="Fly every run's deterministic policy and the geometric controller (always the first "
        "row) on the same flight test (nominal vehicle, 200 Hz, motor saturation on) and print the paper's "
        "table: RMSE of e_x, e_v, e_Omega, e_b1, mean thrust, max |M3|, with 'k of n crashed' per row and the "
        "means over the flights that did not crash (crash rule: docs/design.md). The table is saved as CSV, Markdown "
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

    trajectory = _trajectory(args)
    runs = find_runs(_expand_sweep_dirs(args.run_dirs)[0]) if args.run_dirs else []
    ev = evaluate_runs(runs, trajectory=trajectory, duration=args.duration, saturate=not args.no_saturate,
                       progress=lambda msg: print(msg, file=sys.stderr), feedforward=args.feedforward)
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
                   help="eval.csv column of the learning curves (default: return_mean, the return of docs/definitions.md §8)")
    p.add_argument("--no-timeseries", action="store_true", help="leave out the per-flight time-series figures")
    p.add_argument("--extra-trajectories", default=None, metavar="LIST",
                   help="also fly these trajectories (comma-separated, e.g. circle,hover; --duration applies "
                   "to them too) and add one flight-test table each")
    p.set_defaults(func=_run_report)
    return p


def _run_report(args) -> int:
    from .evaluation.evaluate import default_out_dir
    from .evaluation.report import build_report
    from .evaluation.runs import find_runs

    # by name unless --param shapes it, so that --extra-trajectories can still tell it apart
    trajectory = _trajectory(args) if args.params else args.trajectory
    paths, sweeps = _expand_sweep_dirs(args.run_dirs) if args.run_dirs else ([], [])
    runs = find_runs(paths) if paths else []
    out = args.out if args.out is not None else default_out_dir(runs) / f"report_{_safe_name(args.trajectory)}.html"
    extra = [t.strip() for t in (args.extra_trajectories or "").split(",") if t.strip()]
    path = build_report(runs, out, trajectory=trajectory, duration=args.duration, title=args.title,
                        column=args.column, timeseries=not args.no_timeseries,
                        progress=lambda msg: print(msg, file=sys.stderr),
                        tables=[t for s in sweeps for t in s.grid_table()], extra_trajectories=extra,
                        feedforward=args.feedforward)
    print(f"report: {path} ({path.stat().st_size / 1e6:.1f} MB, self-contained)")
    return 0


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


if __name__ == "__main__":
    sys.exit(main())
