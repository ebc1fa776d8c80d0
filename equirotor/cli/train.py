"""equirotor train: TD3 / SAC / PPO on a preset, then (optionally) the flight tests."""
from __future__ import annotations

import argparse
from pathlib import Path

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
                   help="the quick recipe (equirotor.algos.config.QUICK and QUICK_ALGO, docs/design.md): TD3 and SAC "
                   "target rate 0.05, PPO without the entropy bonus on one 270k cosine, "
                   "32 vehicles with 2.5 s training episodes starting with random leaky integrals, batch 128, "
                   "invariant critics behind emlp actors, layer-normalised critics, twice the paper's actor rate and "
                   "four times its critic rate on one 36k cosine cycle, actors anchored to command hover at the hover "
                   "equilibrium; "
                   "the recipe's budget (equirotor.algos.config.QUICK_ALGO_STEPS: 28k TD3 and SAC, 270k PPO) unless --steps is given")
    p.add_argument("--demo", action="store_true",
                   help="the README's first command: a 16k-step mod-emlp TD3 run with --quick (seed 4), then --fly "
                   "figure8 and the five named flight tests (network alone and +ff)")
    p.add_argument("--fly", nargs="?", const="figure8", default=None, metavar="TRAJECTORY",
                   help="after training, fly the policy and the geometric controller (default figure8)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_train)
    return p


def _run_train(args) -> int:
    from ..algos.config import DEMO, make_config
    from ..algos.trainer import parse_seeds, resume, train, train_seeds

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
            from ..algos.trainer import BEST_DIR
            from ..evaluation import format_metrics_table
            from ..evaluation.metrics import METRIC_CONVENTIONS
            from ..evaluation.policy import compare_with_geometric

            best = Path(res.run_dir) / BEST_DIR
            rows = compare_with_geometric(best, args.fly, feedforward=(False, True))
            print(f"flight test {args.fly} (best policy, {best}; +ff: with the reference feed-forward, "
                  "docs/definitions.md §9):")
            print(format_metrics_table(rows, style="plain"))
            print(f"  ({METRIC_CONVENTIONS['paper']}; docs/definitions.md §8)")
            if args.demo:
                _print_flight_suite(best)
    return 0


def _print_flight_suite(policy_dir) -> None:
    """One line per named flight test of the kept policy, flown by the network alone and with the
    reference feed-forward: e_x, e_Omega and the crash of each (the demo's summary)."""
    from ..evaluation.policy import PolicyController
    from ..evaluation.suite import FLIGHT_TESTS, fly_suite

    modes = {label: fly_suite(PolicyController.from_run(policy_dir, feedforward=ff), FLIGHT_TESTS)
             for label, ff in (("network alone", False), ("+ff", True))}
    print("named flight tests (best policy), the paper's convention (mean of the per-axis RMSEs): "
          "e_x [cm] / e_Omega [deg/s]")
    print(f"  {'test':10s}" + "".join(f"  {label:>28s}" for label in modes))
    for i, test in enumerate(FLIGHT_TESTS):
        cells = []
        for results in modes.values():
            r = results[i]
            m = r.metrics
            cells.append(f"CRASHED at {r.crash_time_s:.2f} s" if r.crashed
                         else f"{m['ex_axis_rmse_cm']:7.2f} / {m['eW_axis_rmse_degs']:6.2f}  no crash")
        print(f"  {test.label:10s}" + "".join(f"  {c:>28s}" for c in cells))
    print("  crashed: " + ", ".join(f"{sum(r.crashed for r in results)} of {len(results)} {label}"
                                    for label, results in modes.items()))
