"""Training benchmarks (run by hand; prints tables, asserts nothing).

1. Throughput: env steps (vehicle-steps) per second of the collection + learning loop at a fixed
   number of gradient steps per env step (default 1, batch 256, the paper's network sizes), for
   every registered algorithm x network family, on the modular framework (CTDE) and mono:
       python bench/bench_train.py throughput [--steps 3000] [--algos td3 sac ppo] [--families mlp emlp inv]
           [--threads 1] [--set key=value ...]
   Reported: wall-clock and process-CPU rates (the CPU-time rate is what the process would get on an
   idle core; on a shared machine the wall rate is lower) and the ratio to TD3 mod-mlp.
2. Time-to-policy: the recipe over many seeds, ``--processes`` (default 2) trained at once, one per
   core. Each seed trains its full budget (``--quick``: the quick recipe of equirotor.algos.config and
   the algorithm's QUICK_ALGO_STEPS; without it the paper's configuration, definitions §7, for ``--max-steps``), then its
   kept policy (best/) flies the five named flight tests and the generalisation set
   (equirotor.evaluation.suite):
       python bench/bench_train.py time-to-policy --quick [--presets mod-emlp] [--algos td3]
           [--seeds 0 1 2 ...] [--max-steps N] [--set key=value ...]
       python bench/bench_train.py time-to-policy --runs runs/study/quick   # trained runs (a sweep): fly only
   Per seed: env steps and wall seconds to the first benchmark >= 0.9, the run's wall time, e_x, e_W
   and crashes of the five tests, crashes of the generalisation set; then per configuration how many
   seeds met every target and the median wall time. The flights are made twice, by the network alone
   and with the reference feed-forward of definitions §9 ("+ff"), one table each (``--no-feedforward``:
   the first only). ``--out DIR`` keeps the trained run directories (DIR/<preset>-<algo>-s<seed>).
   A last table gives the default figure-eight (the authors' curve) per seed in the paper's convention
   (mean over axes of the per-axis RMSE: e_x, e_v, e_Omega, and the RMSE of e_b1), by the network alone
   (with the norm e_x beside it) and +ff, under the paper's Mod-EMLP row and the authors' released pair
   flown here, with issue 23's counts (median alone <= the paper's row; every seed e_x < the released
   pair's 10.1 cm and e_b1 < 0.29 deg; +ff e_x <= 2 cm; no crash anywhere).

3. Stiffness: why a kept policy lags the figure-eight. A policy trained on the fixed goal sees only
   errors (no reference acceleration), so on a smooth curve its horizontal error is close to
   e = -a_d / k for an effective position stiffness k [1/s^2]; the least-squares k over the steady laps
   (t > 4 s), the RMS horizontal error and what is left after removing -a_d / k:
       python bench/bench_train.py stiffness --runs runs/a runs/b ...
   ~7.5 cm on this curve (RMS horizontal |a_d| 1.47 m/s^2) needs k of about 20 1/s^2.

Evaluation is excluded from the throughput figures (it runs every 2000 steps in training and costs
~1000 batched env steps of 10 vehicles).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from equirotor.algos.base import ProblemSpec, algorithm_names, build_algorithm  # noqa: E402
from equirotor.algos.config import make_config  # noqa: E402
from equirotor.algos.trainer import Trainer, segment_seed  # noqa: E402
from equirotor.envs.vec_env import QuadVecEnv  # noqa: E402
from equirotor.evaluation import flight_metrics, fly  # noqa: E402
from equirotor.evaluation.metrics import PAPER_SIM_ROWS  # noqa: E402
from equirotor.evaluation.released import released_controllers  # noqa: E402


def throughput(algo: str, framework: str, family: str, steps: int, num_envs: int, ups: float, ctde: bool = True,
               overrides=()):
    cfg = make_config(framework=framework, net=family, algo=algo, ctde=ctde, num_envs=num_envs,
                      updates_per_step=ups, learning_starts=512, total_steps=10 ** 7, overrides=tuple(overrides))
    env = QuadVecEnv(framework, num_envs, mode="train", seed=segment_seed(0, 0))
    a = build_algorithm(algo, ProblemSpec.from_env(env), cfg, seed=0)
    obs, _ = env.reset(seed=1)
    n_steps = 0

    def run(k):
        nonlocal obs, n_steps
        for _ in range(k):
            act = a.act(obs, explore=True)
            nxt, rew, term, trunc, info = env.step(act)
            a.record(obs, act, rew, info["final_obs"], term, trunc)
            n_steps += num_envs
            a.update(n_steps)
            obs = nxt

    run(max(1, 1024 // num_envs))  # past learning_starts, JIT / first-call costs paid
    g0, w0, c0 = a.grad_steps, time.perf_counter(), time.process_time()
    if not a.off_policy:  # on-policy: measure whole rollouts (collection + the epochs over them)
        steps = max(steps, 2 * cfg.ppo.horizon)
    k = max(1, steps // num_envs)
    run(k)
    w, c = time.perf_counter() - w0, time.process_time() - c0
    return k * num_envs / w, k * num_envs / c, (a.grad_steps - g0) / max(k * num_envs, 1)


def cmd_throughput(args):
    torch.set_num_threads(args.threads)
    algos = [x for x in args.algos if x in algorithm_names()]
    print(f"env steps/s, {args.ups} gradient steps per env step, batch 256, paper sizes, num_envs {args.num_envs}, "
          f"{args.threads} torch thread(s), overrides {args.set}")
    print(f"{'algo':5s} {'framework':9s} {'family':6s} {'wall/s':>8s} {'cpu/s':>8s} {'upd/step':>8s} {'cpu ratio':>9s}")
    ref = None
    for fw in args.frameworks:
        for algo in algos:
            for fam in args.families:
                wall, cpu, ups = throughput(algo, fw, fam, args.steps, args.num_envs, args.ups, overrides=args.set)
                if ref is None:
                    ref = cpu
                print(f"{algo:5s} {fw:9s} {fam:6s} {wall:8.0f} {cpu:8.0f} {ups:8.2f} {cpu / ref:9.2f}", flush=True)
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


# The figure-eight row in the paper's convention (equirotor.evaluation.metrics: mean over the three axes of
# the per-axis RMSE of e_x [cm], e_v [cm/s], e_Omega [deg/s]; RMSE of e_b1 [deg]), on the default `figure8`
# (the authors' curve, 27 s).
PAPER_FIG8_KEYS = ("ex_axis_rmse_cm", "ev_axis_rmse_cms", "eW_axis_rmse_degs", "eb1_rmse_deg")
# The paper's Mod-EMLP simulation row (equirotor.evaluation.metrics.PAPER_SIM_ROWS; issue 23's median targets).
PAPER_ROW = tuple(PAPER_SIM_ROWS["paper Mod-EMLP"][k] for k in PAPER_FIG8_KEYS)
# Issue 23's per-seed bar: under the authors' released Mod pair flown here (10.13 cm, rounded by the issue).
RELEASED_EX_BAR = 10.1


def _released_row() -> tuple:
    """(e_x, e_v, e_Omega, e_b1, source): the authors' released Mod pair (equirotor.evaluation.released)
    flown on the figure-eight under its own convention; NaN when its files are not found."""
    ctrl = released_controllers().get("released Mod-EMLP pair")
    if ctrl is None:
        return (float("nan"),) * 4 + ("not found: set $EQUIROTOR_RELEASED",)
    m = flight_metrics(fly(ctrl, "figure8"))
    return tuple(float(m[k]) for k in PAPER_FIG8_KEYS) + ("flown live",)


def _summarise(run: Path, job: dict) -> dict:
    """Fly the kept policy of the run directory ``run`` through the flight-test suite (alone, and with
    the feed-forward if ``job["feedforward"]``); the figures of one table row per mode (``job``: preset,
    algo, seed, target)."""
    from equirotor.evaluation.policy import PolicyController
    from equirotor.evaluation.suite import FLIGHT_TESTS, GENERALISATION_TESTS, fly_suite, meets_figure8_target

    rows = list(csv.DictReader((run / "timing.csv").open()))
    kept = json.loads(next((run / "best").glob("actor_*.json")).read_text())
    hit = [r for r in rows if float(r["benchmark"]) >= job["target"]]
    flights = {}
    for ff in (False, True) if job["feedforward"] else (False,):
        results = fly_suite(PolicyController.from_run(run, feedforward=ff), FLIGHT_TESTS + GENERALISATION_TESTS)
        named, general = results[:len(FLIGHT_TESTS)], results[len(FLIGHT_TESTS):]
        fig8 = next(r for r in named if r.test.trajectory == "figure8")
        flights["+ff" if ff else "network alone"] = {
            "named": [(r.test.label, r.metrics["ex_rmse_cm"], r.metrics["eW_rmse_degs"], r.crashed) for r in named],
            "general_crashed": sum(r.crashed for r in general), "general_n": len(general),
            "fig8_ok": meets_figure8_target(fig8),
            # the figure-eight in the paper's convention (per-axis RMSE means) and the norm e_x
            "fig8_paper": {k: float(fig8.metrics[k]) for k in PAPER_FIG8_KEYS},
            "fig8_norm_ex": float(fig8.metrics["ex_rmse_cm"]),
        }
    return {
        **job, "wall_s": float(rows[-1]["wall_s"]), "steps": int(rows[-1]["step"]),
        "hit_step": int(hit[0]["step"]) if hit else None, "hit_wall_s": float(hit[0]["wall_s"]) if hit else None,
        "best": max(float(r["benchmark"]) for r in rows), "kept_step": int(kept["env_steps"]), "flights": flights,
    }


def _policy_run(job: dict) -> dict:
    """Child process of time-to-policy: train one seed with the recipe, then fly its kept policy."""
    torch.set_num_threads(1)
    cfg = make_config(job["preset"], algo=job["algo"], seed=job["seed"], total_steps=job["steps"],
                      overrides=job["overrides"], quick=job["quick"])
    with tempfile.TemporaryDirectory() as d:
        run = Path(job["out"]) / f"{job['preset']}-{job['algo']}-s{job['seed']}" if job["out"] else Path(d) / "run"
        c0 = time.process_time()
        Trainer(cfg, run, progress=False).run()
        return {**_summarise(run, job), "cpu_s": time.process_time() - c0}


def _existing_run(job: dict) -> dict:
    """Child process of time-to-policy --runs: fly the kept policy of a trained run directory."""
    torch.set_num_threads(1)
    return _summarise(Path(job["path"]), job)


def cmd_time_to_policy(args):
    from equirotor.algos.config import QUICK_ALGO_STEPS

    import multiprocessing as mp

    extra = list(args.set)
    if args.runs:
        from equirotor.evaluation.runs import find_runs

        runs = find_runs(args.runs)
        jobs = [{"preset": r.config.get("preset") or f"{r.framework}-{r.net}", "algo": r.algo, "seed": r.seed,
                 "path": str(r.path), "target": args.target, "feedforward": args.feedforward} for r in runs]
        print(f"time-to-policy of {len(jobs)} trained run directories (no training here; wall s as the runs "
              f"logged them), target benchmark {args.target}")
        work = _existing_run
    else:
        def steps_of(algo):
            return args.max_steps or (QUICK_ALGO_STEPS[algo] if args.quick else 300_000)

        budgets = ", ".join(f"{a} {steps_of(a)}" for a in args.algos)
        print(f"time-to-policy: {'quick recipe' if args.quick else 'definitions §7 (paper)'}, "
              f"env steps per seed: {budgets}, {args.processes} seeds at a time, target benchmark {args.target}, "
              f"overrides {extra}")
        jobs = [{"preset": p, "algo": a, "seed": s, "steps": steps_of(a), "overrides": extra, "target": args.target,
                 "quick": bool(args.quick), "feedforward": args.feedforward,
                 "out": None if args.out is None else str(args.out)}
                for p in args.presets for a in args.algos for s in args.seeds]
        work = _policy_run
    print("per seed: env steps / wall s to the target, the run's wall s, then the kept policy (best/) on the "
          "five flight tests (e_x cm, e_W deg/s, X = crashed) and the generalisation set (crashes)")
    with mp.get_context("spawn").Pool(args.processes) as pool:
        out = pool.map(work, jobs, chunksize=1)
    configs = list(dict.fromkeys((j["preset"], j["algo"]) for j in jobs))
    for mode in out[0]["flights"]:
        print(f"\nflights of the kept policies: {mode}")
        _print_table(out, configs, mode, args)
    _print_paper_table(out, configs)
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


def _print_table(out: list, configs: list, mode: str, args) -> None:
    """One time-to-policy table (and its summary lines) for the flights of ``mode``."""
    names = [n for n, *_ in out[0]["flights"][mode]["named"]]
    print(f"{'run':14s} {'seed':>4s} {'to 0.9':>14s} {'wall s':>7s} {'best':>6s} "
          + " ".join(f"{n:>15s}" for n in names) + f" {'general':>8s} {'all':>4s}")
    for preset, algo in configs:
        mine = sorted((r for r in out if r["preset"] == preset and r["algo"] == algo), key=lambda r: r["seed"])
        fl = [r["flights"][mode] for r in mine]
        label = f"{preset} {algo}"
        good, walls = 0, []
        for r, f in zip(mine, fl):
            to = f"{r['hit_step']}/{r['hit_wall_s']:.0f}s" if r["hit_step"] is not None else "-"
            cells = [f"{ex:6.1f} {ew:5.1f} {'X' if c else ' '}" for _, ex, ew, c in f["named"]]
            ok = (r["hit_step"] is not None and not any(c for *_, c in f["named"]) and f["fig8_ok"]
                  and f["general_crashed"] == 0 and r["wall_s"] <= args.wall_target)
            good += ok
            walls.append(r["wall_s"])
            print(f"{label:14s} {r['seed']:4d} {to:>14s} {r['wall_s']:7.0f} {r['best']:6.3f} " + " ".join(
                f"{c:>15s}" for c in cells) + f" {f['general_crashed']:>3d} of {f['general_n']}" + f" {'yes' if ok else 'no':>4s}",
                flush=True)
        n = len(mine)
        counts = {
            f"benchmark >= {args.target}": sum(r["hit_step"] is not None for r in mine),
            "no crash in the five": sum(not any(c for *_, c in f["named"]) for f in fl),
            "no crash in the generalisation set": sum(f["general_crashed"] == 0 for f in fl),
            "figure8 e_x <= 7.5 cm and e_W <= 20 deg/s": sum(f["fig8_ok"] for f in fl),
            f"wall <= {args.wall_target:.0f} s": sum(r["wall_s"] <= args.wall_target for r in mine),
        }
        fig8 = np.array([[ex, ew] for f in fl for name, ex, ew, _ in f["named"] if name == "figure8"])
        flew = fig8[np.isfinite(fig8[:, 0])]
        fig8_text = (f"median figure8 over the {len(flew)} that did not crash: e_x {np.median(flew[:, 0]):.1f} cm, "
                     f"e_W {np.median(flew[:, 1]):.1f} deg/s") if len(flew) else "every figure8 flight crashed"
        print(f"{label:14s} met every target: {good} of {n} seeds; median run wall {np.median(walls):.0f} s; {fig8_text}")
        print("               " + "; ".join(f"{k}: {v} of {n}" for k, v in counts.items()))


def _fmt_row(v) -> str:
    return " ".join("       X" if not np.isfinite(x) else f"{x:8.2f}" for x in v)


def _print_paper_table(out: list, configs: list) -> None:
    """The figure-eight (default `figure8`, the authors' curve) in the paper's convention, per seed:
    network alone (e_x, e_v, e_Omega, e_b1, then the norm e_x) and +ff (e_x, e_v, e_Omega, e_b1), with
    the paper's row and the authors' released pair for reference, and issue 23's counts."""
    modes = list(out[0]["flights"])
    head = "e_x cm  e_v cm/s e_W deg/s e_b1 deg"
    print("\nfigure-eight (default figure8), paper convention: mean over axes of the per-axis RMSE (X = crashed)")
    print(f"{'run':14s} {'seed':>4s} {'best':>6s} {'wall s':>6s} {'cpu s':>6s} | alone:  {head} | norm e_x" +
          (f" | +ff:    {head}" if "+ff" in modes else ""))
    rel = _released_row()
    pad = f"{'':>4s} {'':>6s} {'':>6s} {'':>6s}"
    print(f"{'paper Mod-EMLP':14s} {pad} |         {_fmt_row(PAPER_ROW)} |")
    print(f"{'released pair':14s} {pad} |         {_fmt_row(rel[:4])} |          ({rel[4]})")
    for preset, algo in configs:
        mine = sorted((r for r in out if r["preset"] == preset and r["algo"] == algo), key=lambda r: r["seed"])
        label = f"{preset} {algo}"
        alone = np.array([[r["flights"]["network alone"]["fig8_paper"][k] for k in PAPER_FIG8_KEYS] for r in mine])
        for r, a in zip(mine, alone):
            cpu = f"{r['cpu_s']:6.0f}" if "cpu_s" in r else f"{'-':>6s}"
            line = (f"{label:14s} {r['seed']:4d} {r['best']:6.3f} {r['wall_s']:6.0f} {cpu} |         {_fmt_row(a)} | "
                    f"{_fmt_row([r['flights']['network alone']['fig8_norm_ex']])}")
            if "+ff" in modes:
                line += f" |         {_fmt_row([r['flights']['+ff']['fig8_paper'][k] for k in PAPER_FIG8_KEYS])}"
            print(line, flush=True)
        flew = alone[np.all(np.isfinite(alone), axis=1)]
        n = len(mine)
        if len(flew):
            med = np.median(flew, axis=0)
            print(f"{label:14s} {'med':>4s} {'':>6s} {np.median([r['wall_s'] for r in mine]):6.0f} {'':>6s} |         "
                  f"{_fmt_row(med)} |   (over the {len(flew)} of {n} that flew alone)")
        else:
            med = np.full(4, np.nan)
        ex_ok = sum(bool(np.isfinite(a[0]) and a[0] < RELEASED_EX_BAR) for a in alone)
        b1_ok = sum(bool(np.isfinite(a[3]) and a[3] < PAPER_ROW[3]) for a in alone)
        med_ok = len(flew) == n and bool(np.all(med <= np.array(PAPER_ROW)))
        ff_ok = sum(r["flights"]["+ff"]["fig8_paper"]["ex_axis_rmse_cm"] <= 2.0 for r in mine) if "+ff" in modes else None
        crash_free = sum(all(not any(c for *_, c in r["flights"][m]["named"]) and r["flights"][m]["general_crashed"] == 0
                             for m in modes) for r in mine)
        print(f"{label:14s} issue 23: median alone <= the paper's row: {'yes' if med_ok else 'no'}; "
              f"e_x < {RELEASED_EX_BAR} cm: {ex_ok} of {n}; e_b1 < {PAPER_ROW[3]} deg: {b1_ok} of {n}; "
              + (f"+ff e_x <= 2 cm: {ff_ok} of {n}; " if ff_ok is not None else "")
              + f"no crash anywhere ({' and '.join(modes)}): {crash_free} of {n}")


def cmd_stiffness(args):
    from equirotor.evaluation.flight import fly
    from equirotor.evaluation.policy import PolicyController
    from equirotor.evaluation.runs import find_runs

    print("figure-eight lag of the kept policies: e_h ~ -a_d,h / k over t > 4 s (horizontal components)")
    print(f"{'run':40s} {'k 1/s^2':>8s} {'rms e_h cm':>10s} {'rest cm':>8s} {'crashed':>7s}")
    for r in find_runs(args.runs):
        log = fly(PolicyController.from_run(r.path), "figure8")
        t = np.asarray(log.t)
        ex = np.asarray(log.ex)[:, 0, :2]
        xd = np.asarray(log.x_d)[:, 0, :2]
        a = np.gradient(np.gradient(xd, t, axis=0), t, axis=0)  # 200 Hz samples of a smooth curve
        sel = t > 4.0
        A, E = a[sel].ravel(), ex[sel].ravel()
        crashed = bool(np.asarray(log.crashed)[0])
        k = float("nan") if crashed else -(A @ A) / (A @ E)
        rest = np.sqrt(np.mean((E + A / k) ** 2))  # nan when crashed
        print(f"{str(r.path)[-40:]:40s} {k:8.2f} {100 * np.sqrt(np.mean(E ** 2)):10.1f} {100 * rest:8.1f} "
              f"{'yes' if crashed else 'no':>7s}", flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("throughput")
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--num-envs", type=int, default=8)
    t.add_argument("--ups", type=float, default=1.0)
    t.add_argument("--algos", nargs="+", default=["td3", "sac", "ppo"])
    t.add_argument("--families", nargs="+", default=["mlp", "emlp", "inv"])
    t.add_argument("--frameworks", nargs="+", default=["mod", "mono"])
    t.add_argument("--threads", type=int, default=1, help="torch threads (1 = the training default)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override, e.g. --set actor_anchor=true --set batch_size=128 (repeatable)")
    t.set_defaults(func=cmd_throughput)
    q = sub.add_parser("time-to-policy")
    q.add_argument("--presets", nargs="+", default=["mod-emlp"])
    q.add_argument("--algos", nargs="+", default=["td3"])
    q.add_argument("--target", type=float, default=0.9)
    q.add_argument("--max-steps", type=int, default=None,
                   help="env steps per seed (default: the algorithm's QUICK_ALGO_STEPS with --quick, else 300000)")
    q.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    q.add_argument("--processes", type=int, default=2, help="seeds trained at once (one process each)")
    q.add_argument("--wall-target", type=float, default=300.0, help="wall seconds a seed may take")
    q.add_argument("--quick", action="store_true", help="the quick recipe (equirotor.algos.config.QUICK)")
    q.add_argument("--set", action="append", default=[])
    q.add_argument("--no-feedforward", dest="feedforward", action="store_false",
                   help="fly the kept policies by the network alone only (default: also with the feed-forward)")
    q.add_argument("--out", type=Path, default=None, metavar="DIR", help="keep the trained run directories here")
    q.add_argument("--runs", nargs="+", default=None, metavar="DIR",
                   help="train nothing: fly the kept policies of these run directories (or folders, e.g. a sweep)")
    q.set_defaults(func=cmd_time_to_policy)
    k = sub.add_parser("stiffness")
    k.add_argument("--runs", nargs="+", required=True, metavar="DIR", help="run directories (or folders of them)")
    k.set_defaults(func=cmd_stiffness)
    args = p.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
