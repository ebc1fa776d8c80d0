"""Training benchmarks (run by hand; prints tables, asserts nothing).

1. Throughput: env steps (vehicle-steps) per second of the collection + learning loop at a fixed
   number of gradient steps per env step (default 1, batch 256, the paper's network sizes), for
   every registered algorithm x network family, on the modular framework (CTDE) and mono:
       python bench/bench_train.py throughput [--steps 3000] [--algos td3 sac ppo] [--families mlp emlp inv]
           [--threads 1]
   Reported: wall-clock and process-CPU rates (the CPU-time rate is what the process would get on an
   idle core; on a shared machine the wall rate is lower) and the ratio to TD3 mod-mlp.
2. Time-to-policy: wall time and env steps until an evaluation (SPEC 8, 10 episodes) reaches a
   benchmark of 0.9 on stabilise (TD3, the TrainConfig defaults = SPEC 7; ``--quick`` adds the QUICK
   deviations of ``equirotor.algos.config``: tau = 0.05, mean-square regularisers):
       python bench/bench_train.py time-to-policy [--presets mod-emlp mono-mlp] [--max-steps 300000]
       [--quick] [--target 0.9] [--seeds 0 1 2] [--set key=value ...]
   Also printed: the best benchmark reached and when, if the target was not.

Evaluation is excluded from the throughput figures (it runs every 2000 steps in training and costs
~1000 batched env steps of 10 vehicles).
"""
from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from equirotor.algos.base import ProblemSpec, algorithm_names, build_algorithm  # noqa: E402
from equirotor.algos.config import QUICK, make_config  # noqa: E402
from equirotor.algos.trainer import Trainer, segment_seed  # noqa: E402
from equirotor.envs.vec_env import QuadVecEnv  # noqa: E402


def throughput(algo: str, framework: str, family: str, steps: int, num_envs: int, ups: float, ctde: bool = True):
    cfg = make_config(framework=framework, net=family, algo=algo, ctde=ctde, num_envs=num_envs,
                      updates_per_step=ups, learning_starts=512, total_steps=10 ** 7)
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
          f"{args.threads} torch thread(s)")
    print(f"{'algo':5s} {'framework':9s} {'family':6s} {'wall/s':>8s} {'cpu/s':>8s} {'upd/step':>8s} {'cpu ratio':>9s}")
    ref = None
    for fw in args.frameworks:
        for algo in algos:
            for fam in args.families:
                wall, cpu, ups = throughput(algo, fw, fam, args.steps, args.num_envs, args.ups)
                if ref is None:
                    ref = cpu
                print(f"{algo:5s} {fw:9s} {fam:6s} {wall:8.0f} {cpu:8.0f} {ups:8.2f} {cpu / ref:9.2f}", flush=True)
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


def cmd_time_to_policy(args):
    extra = list(QUICK) if args.quick else []
    print(f"time to benchmark >= {args.target} (TD3, stabilise, 10 eval episodes every 2000 steps), "
          f"overrides {extra + list(args.set)}")
    print(f"{'preset':10s} {'seed':>4s} {'reached':>7s} {'env steps':>10s} {'wall s':>8s} {'cpu s':>8s} {'benchmark':>9s}"
          f" {'best':>6s} {'at step':>8s}")
    for preset in args.presets:
        walls = []
        for seed in args.seeds:
            cfg = make_config(preset, algo="td3", seed=seed, total_steps=args.max_steps, overrides=extra + list(args.set))
            with tempfile.TemporaryDirectory() as d:
                c0 = time.process_time()
                t = Trainer(cfg, Path(d) / "run", progress=False)
                t.run(target_benchmark=args.target)
                cpu = time.process_time() - c0
                rows = list(csv.DictReader((Path(d) / "run" / "timing.csv").open()))
            hit = [r for r in rows if float(r["benchmark"]) >= args.target]
            r = hit[0] if hit else rows[-1]
            top = max(rows, key=lambda q: float(q["benchmark"]))
            walls.append(float(r["wall_s"]) if hit else float("inf"))
            print(f"{preset:10s} {seed:4d} {'yes' if hit else 'no':>7s} {int(r['step']):10d} {float(r['wall_s']):8.1f} "
                  f"{cpu:8.1f} {float(r['benchmark']):9.3f} {float(top['benchmark']):6.3f} {int(top['step']):8d}",
                  flush=True)
        if len(walls) > 1:
            print(f"{preset:10s} reached by {sum(np.isfinite(walls))}/{len(walls)} seeds; median wall to target "
                  f"{np.median(walls):.1f} s")
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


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
    t.set_defaults(func=cmd_throughput)
    q = sub.add_parser("time-to-policy")
    q.add_argument("--presets", nargs="+", default=["mod-emlp", "mono-mlp"])
    q.add_argument("--target", type=float, default=0.9)
    q.add_argument("--max-steps", type=int, default=300_000)
    q.add_argument("--seeds", type=int, nargs="+", default=[0])
    q.add_argument("--quick", action="store_true", help="add the QUICK overrides (equirotor.algos.config.QUICK)")
    q.add_argument("--set", action="append", default=[])
    q.set_defaults(func=cmd_time_to_policy)
    args = p.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
