"""Speed of the EMLP trunks against a plain MLP of the same width, and a per-op profile (single thread).

For the paper's networks (CTDE critic 2x62 with ensemble 2 and 4 [so2xz2], mono critic 2x62 E=2 [so2],
mono actor 2x24 [so2], translational actor 2x16 [so2], yaw actor 2x4 [z2]) it times, in process CPU
time (robust on a shared machine), best of ``--blocks`` interleaved rounds:

    fb256   forward + backward at batch 256 (critic: loss = sum of Q over the ensemble; actor: sum of actions)
    f1/f4/f16  forward under torch.no_grad at batch 1, 4, 16 (acting, target networks)

for the variants
    mlp          the plain MLP family (the baseline of every ratio)
    emlp         the EMLP family as built by equirotor.nets.builders
    emlp-cached  emlp inside ``trunk.cached_weights()`` (no-grad columns only: weights built once)
    ref          (with ``--compare FILE``) the trunk replaced by the EMLP class of another emlp.py,
                 e.g. a copy of the previous implementation, for before/after tables on the same machine

and prints the times and the ratios to mlp. ``--profile NAME`` prints torch.profiler's op table of one
network's fb256 step instead (NAME: a network label below, e.g. "critic CTDE E=2"). ``--algo-steps``
times whole gradient steps of the learning algorithms (TD3 / SAC from equirotor.algos, unchanged, on
a buffer filled by a short random-action rollout) and the batched act() of 8 vehicles, per family.

    python bench/bench_emlp_profile.py [--blocks 7] [--min-time 0.05] [--compare /tmp/emlp_orig.py]
    python bench/bench_emlp_profile.py --profile "critic CTDE E=2" [--variant emlp]
    python bench/bench_emlp_profile.py --algo-steps [--compare /tmp/emlp_orig.py]
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
import time

import torch

from equirotor.nets import build_actor, build_critic

NETWORKS = {
    "critic CTDE E=2": (lambda fam: build_critic("mod", fam, kind="q", ensemble=2), "q"),
    "critic CTDE E=4": (lambda fam: build_critic("mod", fam, kind="q", ensemble=4), "q"),
    "critic mono E=2": (lambda fam: build_critic("mono", fam, kind="q", ensemble=2), "q"),
    "actor mono 2x24": (lambda fam: build_actor("mono", "mono", fam), "actor"),
    "actor trans 2x16": (lambda fam: build_actor("mod", "trans", fam), "actor"),
    "actor yaw 2x4": (lambda fam: build_actor("mod", "yaw", fam), "actor"),
}
COLUMNS = ("fb256", "f1", "f4", "f16")


def _load_emlp_class(path: str):
    """EMLP class of another emlp.py, imported as a sibling of equirotor.nets.emlp (so its relative
    imports resolve against this checkout's package)."""
    spec = importlib.util.spec_from_file_location("equirotor.nets._emlp_compare", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod     # dataclasses look their module up while the class is built
    spec.loader.exec_module(mod)
    return mod.EMLP


def _swap_trunk(net, cls):
    t = net.trunk
    net.trunk = cls(t.in_rep, t.out_rep, t.group, t.hidden_channels, ensemble=t.ensemble)
    return net


def _make(variant: str, make, ref_cls):
    if variant == "mlp":
        return make("mlp")
    net = make("emlp")
    return _swap_trunk(net, ref_cls) if variant == "ref" else net


def _inputs(net, kind, B):
    g = torch.Generator().manual_seed(B)
    o = torch.rand(B, net.obs_layout.dim, generator=g) * 2 - 1
    a = torch.rand(B, net.act_layout.dim, generator=g) * 2 - 1 if kind == "q" else None
    return o, a


def _call(net, kind, o, a):
    return net(o, a) if kind == "q" else net(o)


def _fb(net, kind, B=256):
    o, a = _inputs(net, kind, B)

    def run():
        net.zero_grad(set_to_none=True)
        _call(net, kind, o, a).sum().backward()
    return run


def _f(net, kind, B, cached: bool):
    """No-grad forward at batch B; cached: 10 calls inside one ``trunk.cached_weights()`` (the weights
    are built once per 10 calls; timed per call)."""
    o, a = _inputs(net, kind, B)

    def run():
        with torch.no_grad():
            _call(net, kind, o, a)

    def run_cached():
        with net.trunk.cached_weights(), torch.no_grad():
            for _ in range(10):
                _call(net, kind, o, a)

    run_cached.calls = 10
    return run_cached if cached else run


def _best_times(fns, blocks, min_time, clock):
    """Best per-call time [s] of each function over ``blocks`` rounds in which they take turns."""
    ns = []
    for fn in fns:
        fn()
        t0 = clock()
        fn()
        ns.append(max(1, int(min_time / max(clock() - t0, 1e-7))))
    best = [float("inf")] * len(fns)
    for _ in range(blocks):
        for i, (fn, n) in enumerate(zip(fns, ns)):
            t0 = clock()
            for _ in range(n):
                fn()
            best[i] = min(best[i], (clock() - t0) / n / getattr(fn, "calls", 1))
    return best


def profile(name: str, variant: str, ref_cls, rows: int) -> None:
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as tprofile
    make, kind = NETWORKS[name]
    net = _make(variant, make, ref_cls)
    run = _fb(net, kind)
    for _ in range(20):
        run()
    with tprofile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(50):
            run()
    print(f"{name} [{variant}] fb256, 50 steps")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows))


def algo_steps(ref_path: str | None, blocks: int) -> None:
    """CPU ms per gradient step and us per act() call (8 vehicles) of TD3 / SAC, mod (CTDE) and mono."""
    import equirotor.nets.emlp as emlp_mod
    from equirotor.algos.base import ProblemSpec, build_algorithm
    from equirotor.algos.config import make_config
    from equirotor.envs.vec_env import QuadVecEnv

    new_cls = emlp_mod.EMLP
    ref_cls = _load_emlp_class(ref_path) if ref_path else None

    def make(framework, algo, family, cls):
        emlp_mod.EMLP = cls          # builders import EMLP from this module when they build a trunk
        try:
            cfg = make_config(framework=framework, net=family, algo=algo, ctde=True, num_envs=8,
                              learning_starts=512, total_steps=10 ** 7)
            env = QuadVecEnv(framework, 8, mode="train", seed=0)
            agent = build_algorithm(algo, ProblemSpec.from_env(env), cfg, seed=0)
        finally:
            emlp_mod.EMLP = new_cls
        obs, _ = env.reset(seed=1)
        for _ in range(80):          # 640 transitions: past batch size and learning_starts
            act = agent.act(obs, explore=True)
            nxt, rew, term, trunc, info = env.step(act)
            agent.record(obs, act, rew, info["final_obs"], term, trunc)
            obs = nxt
        return agent, obs

    clock = time.process_time
    print("CPU time per TD3/SAC gradient step (batch 256) and per act() of 8 vehicles; (x) = ratio to mlp")
    for framework in ("mod", "mono"):
        for algo in ("td3", "sac"):
            runs = {"mlp": make(framework, algo, "mlp", new_cls), "emlp": make(framework, algo, "emlp", new_cls)}
            if ref_cls is not None:
                runs["ref"] = make(framework, algo, "emlp", ref_cls)
            step, act = {k: float("inf") for k in runs}, {k: float("inf") for k in runs}
            for _ in range(blocks):
                for k, (agent, obs) in runs.items():
                    t0 = clock()
                    for _ in range(10):
                        agent.gradient_step(10 ** 6)
                    step[k] = min(step[k], (clock() - t0) / 10)
                    t0 = clock()
                    for _ in range(50):
                        agent.act(obs, explore=False)
                    act[k] = min(act[k], (clock() - t0) / 50)
            cells = "  ".join(f"{k} {step[k] * 1e3:6.2f} ms ({step[k] / step['mlp']:.2f}x) act {act[k] * 1e6:6.1f} us "
                              f"({act[k] / act['mlp']:.2f}x)" for k in runs)
            print(f"{framework:4s} {algo}: {cells}", flush=True)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--networks", nargs="+", default=list(NETWORKS), choices=list(NETWORKS), metavar="NAME")
    p.add_argument("--blocks", type=int, default=7)
    p.add_argument("--min-time", type=float, default=0.05, help="seconds per timing block")
    p.add_argument("--compare", default=None, help="path of another emlp.py, timed as variant 'ref'")
    p.add_argument("--no-cached", action="store_true", help="skip the emlp-cached variant")
    p.add_argument("--profile", default=None, choices=list(NETWORKS), metavar="NAME")
    p.add_argument("--variant", default="emlp", choices=("mlp", "emlp", "ref"))
    p.add_argument("--rows", type=int, default=30)
    p.add_argument("--algo-steps", action="store_true", help="time TD3 / SAC gradient steps instead")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    if args.algo_steps:
        algo_steps(args.compare, args.blocks)
        return
    ref_cls = _load_emlp_class(args.compare) if args.compare else None
    if args.profile:
        profile(args.profile, args.variant, ref_cls, args.rows)
        return
    clock = time.process_time
    variants = ["mlp", "emlp"] + (["ref"] if ref_cls else [])
    print(f"torch {torch.__version__}, 1 thread, process CPU time per call [us], best of {args.blocks} "
          "interleaved rounds; (x) = ratio to mlp")
    hdr = f"{'network':18s} {'variant':12s}" + "".join(f" {c:>8s} {'(x)':>6s}" for c in COLUMNS)
    print(hdr)
    print("-" * len(hdr))
    for name in args.networks:
        make, kind = NETWORKS[name]
        nets = {v: _make(v, make, ref_cls) for v in variants}
        rows = {v: {} for v in variants}
        cached = not args.no_cached and hasattr(nets["emlp"].trunk, "cached_weights")
        if cached:
            rows["emlp-cached"] = {}
        fns, keys = [], []
        for v in variants:
            fns.append(_fb(nets[v], kind))
            keys.append((v, "fb256"))
        for B in (1, 4, 16):
            for v in variants:
                fns.append(_f(nets[v], kind, B, cached=False))
                keys.append((v, f"f{B}"))
            if cached:
                fns.append(_f(nets["emlp"], kind, B, cached=True))
                keys.append(("emlp-cached", f"f{B}"))
        for (v, c), t in zip(keys, _best_times(fns, args.blocks, args.min_time, clock)):
            rows[v][c] = t
        for v, r in rows.items():
            cells = ""
            for c in COLUMNS:
                if c in r:
                    cells += f" {r[c] * 1e6:8.1f} {r[c] / rows['mlp'][c]:6.2f}"
                else:
                    cells += f" {'':8s} {'':6s}"
            print(f"{name:18s} {v:12s}{cells}")
    print("-" * len(hdr))


if __name__ == "__main__":
    main()
