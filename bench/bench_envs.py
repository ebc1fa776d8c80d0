"""Environment throughput: vehicle-steps per second with uniformly random actions.

    python bench/bench_envs.py [--seconds 1.0] [--sizes 1 16 256 4096]

Rows: number of vehicles N. Columns: MonoEnv (the single-vehicle Gymnasium env, N = 1 only, resets
by hand on episode end), MonoVectorEnv (gymnasium VectorEnv over QuadVecEnv), QuadVecEnv "mono" and
"mod" (same-step autoreset). Actions are drawn beforehand and cycled so that the figures measure the
environment, not the random-number generator. Default configuration (training mode, domain
randomisation, motor saturation, realism off); one extra row with every realism model on.
Timings are wall-clock on whatever machine runs this (the numba kernels are compiled first).
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from equirotor.dynamics.realism import RealismConfig  # noqa: E402
from equirotor.envs import EnvConfig, MonoEnv, MonoVectorEnv, QuadVecEnv  # noqa: E402

REALISM = RealismConfig(
    motor_tau=0.03, action_delay=1, obs_delay=1, noise_x=0.01, noise_v=0.02, noise_R=0.01, noise_Omega=0.05,
    drag_lin=0.1, drag_quad=0.05, wind=(1.0, 0.0, 0.0), gust_std=0.5, impulse_rate=0.5, impulse_force=2.0,
)


def _timed(step, seconds: float) -> float:
    """Calls of ``step`` per second over about ``seconds`` (after a short warm-up)."""
    for _ in range(20):
        step()
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(20):
            step()
        n += 20
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def bench_single(seconds: float) -> float:
    env = MonoEnv()
    env.reset(seed=0)
    acts = np.random.default_rng(0).uniform(-1, 1, (256, 4)).astype(np.float32)
    i = [0]

    def step():
        k = i[0] = (i[0] + 1) & 255
        _, _, term, trunc, _ = env.step(acts[k])
        if term or trunc:
            env.reset()

    return _timed(step, seconds)


def bench_vec(framework: str, n: int, seconds: float, config=None) -> float:
    env = QuadVecEnv(framework, n, config=config, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    pool = [{a: rng.uniform(-1, 1, (n, env.act_dims[a])) for a in env.agents} for _ in range(16)]
    i = [0]

    def step():
        i[0] = (i[0] + 1) & 15
        env.step(pool[i[0]])

    return _timed(step, seconds) * n


def bench_gym_vec(n: int, seconds: float) -> float:
    env = MonoVectorEnv(num_envs=n, seed=0)
    env.reset()
    pool = [np.random.default_rng(k).uniform(-1, 1, (n, 4)).astype(np.float32) for k in range(16)]
    i = [0]

    def step():
        i[0] = (i[0] + 1) & 15
        env.step(pool[i[0]])

    return _timed(step, seconds) * n


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="measuring time per cell [s]")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 256, 4096])
    args = ap.parse_args(argv)

    # compile every kernel specialisation before timing
    bench_single(0.01)
    for fw in ("mono", "mod"):
        bench_vec(fw, 2, 0.01)
        bench_vec(fw, 2, 0.01, EnvConfig(realism=REALISM))

    print(f"vehicle-steps per second (random actions, {args.seconds:.1f} s per cell)")
    head = f"{'N':>6} | {'MonoEnv':>12} | {'MonoVectorEnv':>13} | {'QuadVecEnv mono':>15} | {'QuadVecEnv mod':>14}"
    print(head)
    print("-" * len(head))
    for n in args.sizes:
        single = f"{bench_single(args.seconds):12,.0f}" if n == 1 else f"{'-':>12}"
        gv = bench_gym_vec(n, args.seconds)
        mono = bench_vec("mono", n, args.seconds)
        mod = bench_vec("mod", n, args.seconds)
        print(f"{n:>6} | {single} | {gv:13,.0f} | {mono:15,.0f} | {mod:14,.0f}")
    print("\nwith every realism model on (QuadVecEnv):")
    for n in args.sizes:
        mono = bench_vec("mono", n, args.seconds, EnvConfig(realism=REALISM))
        mod = bench_vec("mod", n, args.seconds, EnvConfig(realism=REALISM))
        print(f"{n:>6} | {'':>12} | {'':>13} | {mono:15,.0f} | {mod:14,.0f}")


if __name__ == "__main__":
    main()
