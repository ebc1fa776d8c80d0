"""Screen a training lever on one seed of the quick recipe, without changing the package.

    python bench/screen_levers.py SEED [--steps N] [--set KEY=VALUE ...] [--ema H[,H...]]
                                  [--curriculum C0:T] [--anneal THR:A] [--out DIR]

Trains mod-emlp TD3 with the quick recipe (``make_config(..., quick=True)`` plus ``--set``), saves the
actors of every evaluation as ``DIR/evals/<kind>/<step>/`` (flyable run folders), and then flies the
evaluations whose benchmark is at least ``--min-benchmark`` through the five named flight tests and the
generalisation set, by the network alone and +ff. It prints one line per evaluation and one per flown
policy: benchmark, circle and figure-eight e_x [cm] / e_Omega [deg/s] (X = crashed; norm RMSEs), the
figure-eight alone in the paper's convention (mean over axes of the per-axis RMSE of e_x [cm], RMSE of
e_b1 [deg]: issue 23's targets), and the generalisation crashes.

Training is deterministic on one machine, so a screened run repeats the recipe's curve of that seed up
to the point where a lever acts; the differences are the lever's. The levers (docs/design.md,
"Screening the three misses"):

* ``--ema H``: exponential moving averages of the actor weights over H env steps, evaluated beside the
  online actors at every evaluation (kind ``emaH``).
* ``--curriculum C0:T``: the training draws' error ranges (x, v, tilt, Omega, heading offset,
  integrals) scaled by c = C0 + (1 - C0) min(1, t / T) at env step t; evaluation is untouched.
* ``--anneal THR:A``: at the first evaluation with benchmark >= THR, both learning rates leave their
  schedule and follow a cosine from their current value to their minimum over A env steps.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import time
from pathlib import Path

import torch

from equirotor.algos.config import make_config
from equirotor.algos.trainer import Trainer
from equirotor.envs.initial import draw_initial, euler_zyx, sample_integrals
from equirotor.evaluation.policy import PolicyController
from equirotor.evaluation.suite import FLIGHT_TESTS, GENERALISATION_TESTS, fly_suite


def _draw_raw(env, b: int) -> dict:
    """The env's initial-state draws in the order of its own ``_draw_init``, kept as angles so that a
    scale can act on the tilt before the attitude is built (c = 1 gives the package's states exactly)."""
    d, rng = env._init_dist, env._rng_init
    return {**draw_initial(b, d, rng), "eI": sample_integrals(b, d, rng)}


class _ScaledPool:
    """Hands out the raw draws of ``pool`` as the rows the env's own reset expects, their error ranges
    scaled by ``scale()`` at the time of the reset."""

    def __init__(self, pool, scale):
        self.pool, self.scale = pool, scale

    def take(self, k: int) -> dict:
        st, c = self.pool.take(k), self.scale()
        tilt = c * st["tilt"]
        return {"x": c * st["x"], "v": c * st["v"], "R": euler_zyx(st["yaw"], tilt[:, 1], tilt[:, 0]),
                "W": c * st["W"], "yaw": st["yaw"], "psi_d": st["yaw"] + c * st["off"], "eI": c * st["eI"]}


def _curriculum(env, scale) -> None:
    """Make the training env ``env`` start its episodes with error ranges scaled by ``scale()``; its
    reset is the package's own, only the pool it takes the initial states from is wrapped."""
    # instance attributes: the pools that reset(seed) builds anew draw raw and get wrapped too
    env._draw_init = lambda b: _draw_raw(env, b)
    reseed = env._seed

    def seed_and_wrap(seed):
        reseed(seed)
        env._init_pool = _ScaledPool(env._init_pool, scale)

    env._seed = seed_and_wrap
    env._init_pool._draw, env._init_pool._buf = env._draw_init, None
    env._init_pool = _ScaledPool(env._init_pool, scale)


class ScreenTrainer(Trainer):
    def __init__(self, config, run_dir, ema=(), curriculum=None, anneal=None):
        super().__init__(config, run_dir, progress=False)
        self.params = [p for m in self.algo.actors().values() for p in m.parameters()]
        self.emas = {h: [p.detach().clone() for p in self.params] for h in ema}
        self.anneal, self.anneal_at = anneal, None
        self._t = 0
        if curriculum is not None:
            c0, T = curriculum
            _curriculum(self.env, lambda: c0 + (1.0 - c0) * min(1.0, self._t / T))
        update, n = self.algo.update, config.num_envs

        def hooked(env_steps):
            self._t = env_steps  # the episodes that start after this step draw at its scale
            out = update(env_steps)
            with torch.no_grad():
                for h, avg in self.emas.items():
                    for q, p in zip(avg, self.params):
                        q.lerp_(p, min(1.0, n / h))
            return out

        self.algo.update = hooked

    def _save(self, kind: str, benchmark: float) -> None:
        rec = {"actors": self.algo.actor_state(), "env_steps": int(self.env_steps), "benchmark": float(benchmark)}
        self._write_actors(self.run_dir / "evals" / kind / f"{self.env_steps:06d}", rec)

    def _start_anneal(self) -> None:
        self.anneal_at = s0 = self.env_steps
        length = self.anneal[1]
        for name in ("actor_lr", "critic_lr"):
            base = getattr(self.algo, name)
            lr0, lr_min = base(s0), base.lr_min

            def annealed(t, base=base, lr0=lr0, lr_min=lr_min, s0=s0):
                if t < s0:
                    return base(t)
                x = min(1.0, (t - s0) / length)
                return lr_min + (lr0 - lr_min) * 0.5 * (1.0 + math.cos(math.pi * x))

            setattr(self.algo, name, annealed)

    def evaluate(self):
        res = super().evaluate()
        row = {"step": self.env_steps, "online": round(res.benchmark, 4)}
        self._save("online", res.benchmark)
        if self.anneal is not None and self.anneal_at is None and res.benchmark >= self.anneal[0]:
            self._start_anneal()
        if self.emas:
            online = [p.detach().clone() for p in self.params]
            for h, avg in self.emas.items():
                with torch.no_grad():
                    for p, q in zip(self.params, avg):
                        p.copy_(q)
                r = super().evaluate()
                row[f"ema{h}"] = round(r.benchmark, 4)
                self._save(f"ema{h}", r.benchmark)
            with torch.no_grad():
                for p, q in zip(self.params, online):
                    p.copy_(q)
        print(json.dumps(row), flush=True)
        return res


def _cell(r) -> str:
    if r.crashed:
        return "X"
    return f"{r.metrics['ex_rmse_cm']:.1f}/{r.metrics['eW_rmse_degs']:.1f}"


def _paper_cell(r) -> str:
    """The figure-eight in the paper's convention (mean over axes of the per-axis RMSE of e_x [cm];
    RMSE of e_b1 [deg]), as issue 23's targets state it."""
    if r.crashed:
        return "X"
    return f"{r.metrics['ex_axis_rmse_cm']:.2f}cm/{r.metrics['eb1_rmse_deg']:.2f}deg"


def fly_evaluations(run: Path, min_benchmark: float) -> None:
    for kind in sorted((run / "evals").iterdir()):
        for d in sorted(kind.iterdir()):
            bench = json.loads(next(d.glob("actor_*.json")).read_text())["benchmark"]
            if bench < min_benchmark:
                continue
            cells = []
            for ff in (False, True):
                res = fly_suite(PolicyController.from_run(d, feedforward=ff), FLIGHT_TESTS + GENERALISATION_TESTS)
                named = {r.test.label: r for r in res[:len(FLIGHT_TESTS)]}
                general = sum(r.crashed for r in res[len(FLIGHT_TESTS):])
                paper = "" if ff else f" (paper e_x/e_b1 {_paper_cell(named['figure8'])})"
                cells.append(f"{'+ff' if ff else 'alone'}: circle {_cell(named['circle'])} "
                             f"figure8 {_cell(named['figure8'])}{paper} named crashes "
                             f"{sum(r.crashed for r in named.values())}/5 general {general}/{len(res) - len(named)}")
            print(f"{kind.name:8s} {d.name} {bench:.4f}  " + "  ".join(cells), flush=True)


def _pair(text: str, name: str, form: str) -> tuple:
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise SystemExit(f"{name} takes {form} (two numbers), got {text!r}") from None
    return a, b


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("seed", type=int)
    p.add_argument("--steps", type=int, default=None, help="env steps (default: the quick recipe's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override, repeatable")
    p.add_argument("--ema", default="", metavar="H[,H...]", help="weight-average horizons in env steps")
    p.add_argument("--curriculum", default=None, metavar="C0:T", help="initial-state scale C0 growing to 1 by T")
    p.add_argument("--anneal", default=None, metavar="THR:A", help="anneal the rates over A env steps from THR")
    p.add_argument("--min-benchmark", type=float, default=0.85, help="fly evaluations at least this good")
    p.add_argument("--out", type=Path, default=Path("runs/screen"),
                   help="parent folder of the run (s<seed>[-<lever>...]; default runs/screen)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    ema = tuple(int(h) for h in args.ema.split(",") if h)
    if any(h <= 0 for h in ema):
        raise SystemExit(f"--ema horizons must be > 0 env steps, got {args.ema!r}")
    curriculum = _pair(args.curriculum, "--curriculum", "C0:T") if args.curriculum else None
    if curriculum is not None and not (0.0 < curriculum[0] <= 1.0 and curriculum[1] > 0):
        raise SystemExit(f"--curriculum C0:T needs 0 < C0 <= 1 and T > 0, got {args.curriculum!r}")
    anneal = _pair(args.anneal, "--anneal", "THR:A") if args.anneal else None
    if anneal is not None and not anneal[1] > 0:
        raise SystemExit(f"--anneal THR:A needs A > 0 env steps, got {args.anneal!r}")
    overrides = list(args.set) + ([f"total_steps={args.steps}"] if args.steps else [])
    cfg = make_config("mod-emlp", algo="td3", seed=args.seed, overrides=overrides, quick=True)
    # one folder per seed and lever set, so that screening several levers of a seed keeps each run
    tags = [f"ema{args.ema}" if ema else "", f"cur{args.curriculum}" if curriculum else "",
            f"ann{args.anneal}" if anneal else "", f"steps{args.steps}" if args.steps else ""] + list(args.set)
    run = args.out / "-".join([f"s{args.seed}"] + [t.replace(":", "_").replace("=", "_") for t in tags if t])
    shutil.rmtree(run / "evals", ignore_errors=True)  # a rerun starts afresh (the trainer rewrites the rest)
    t0 = time.perf_counter()
    ScreenTrainer(cfg, run, ema=ema, curriculum=curriculum, anneal=anneal).run()
    print(f"trained in {time.perf_counter() - t0:.0f} s; flights of the evaluations >= {args.min_benchmark}:")
    fly_evaluations(run, args.min_benchmark)


if __name__ == "__main__":
    main()
