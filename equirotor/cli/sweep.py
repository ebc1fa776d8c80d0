"""equirotor sweep and equirotor study: grids of runs, and the paper's study (equirotor.sweep)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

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
    from ..sweep import GridSpec, load_grid_toml, run_sweep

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
    p.add_argument("--paper-steps", default=None, metavar="N|ALGO=N,...",
                   help="env steps of every paper-hyperparameter run, one number or per algorithm, e.g. "
                   "td3=100000,sac=100000,ppo=270000 (issue 24's budgets, a third of the paper's horizons; default 20000)")
    p.add_argument("--quick-steps", default=None, metavar="N|ALGO=N,...",
                   help="env steps of every quick-recipe run, as --paper-steps (default: the recipe's own)")
    p.add_argument("--continue-to", default=None, metavar="paper|N|ALGO=N,...",
                   help="continue the cells whose smoothed mean curve misses the paper's peak within the budget to these "
                   "env steps ('paper': the paper's horizons, 300k TD3/SAC and 800k PPO) in OUT/<recipe>-continued")
    p.add_argument("--continue-seeds", type=int, default=3, metavar="N",
                   help="seeds of each such cell that are continued (default 3, the first of --seeds)")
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
    from ..sweep.study import DEFAULT_PAPER_STEPS, StudySpec, run_study

    kw = {k: getattr(args, k) for k in ("presets", "algos", "recipes") if getattr(args, k) is not None}
    kw = {k: tuple(x.strip() for x in v.split(",") if x.strip()) for k, v in kw.items()}
    spec = StudySpec(out=args.out, results=args.results, seeds=args.seeds,
                     paper_steps=DEFAULT_PAPER_STEPS if args.paper_steps is None else args.paper_steps, quick_steps=args.quick_steps,
                     backend=args.backend, address=args.address, processes=args.processes,
                     overrides=tuple(args.overrides), continue_to=args.continue_to, continue_seeds=args.continue_seeds, **kw)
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
