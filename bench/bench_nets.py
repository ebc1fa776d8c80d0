"""Speed of every network family against the plain MLP of the same width (single-threaded CPU).

For each network (actors, stochastic actors, Q / V critics of every framework) and family it measures
    cold    wall time to construct the network with empty basis caches (for emlp: includes solving the
            equivariant bases), warm: a second construction (bases cached),
    fb256   forward + backward at batch 256 (critics: twin ensemble E=2, loss = sum of Q;
            stochastic actors: sample + log_prob; actors: sum of actions),
    f1      forward at batch 1 without autograd (acting in one environment),
and prints a table with the ratios to the mlp family (targets on 2 cores: inv <= 3x, emlp <= 10x at
batch 256). Timings are the best of several rounds in which the families take turns, measured in
process CPU time by default (so other jobs on a shared machine inflate them far less than wall time).

    python bench/bench_nets.py [--families mlp inv emlp] [--blocks 5] [--min-time 0.05]
"""
from __future__ import annotations

import argparse
import time

import torch

from equirotor.nets import build_actor, build_critic, build_stochastic_actor, count_parameters

NETWORKS = [
    ("actor mono", lambda fam: build_actor("mono", "mono", fam), "actor"),
    ("actor trans", lambda fam: build_actor("mod", "trans", fam), "actor"),
    ("actor yaw", lambda fam: build_actor("mod", "yaw", fam), "actor"),
    ("sto-actor mono", lambda fam: build_stochastic_actor("mono", "mono", fam), "stochastic"),
    ("sto-actor trans", lambda fam: build_stochastic_actor("mod", "trans", fam), "stochastic"),
    ("sto-actor yaw", lambda fam: build_stochastic_actor("mod", "yaw", fam), "stochastic"),
    ("Q mono (E=2)", lambda fam: build_critic("mono", fam, kind="q"), "q"),
    ("V mono (E=2)", lambda fam: build_critic("mono", fam, kind="v"), "v"),
    ("Q mod CTDE (E=2)", lambda fam: build_critic("mod", fam, kind="q"), "q"),
    ("V mod CTDE (E=2)", lambda fam: build_critic("mod", fam, kind="v"), "v"),
    ("Q trans DTDE (E=2)", lambda fam: build_critic("mod", fam, "trans", "q", centralised=False), "q"),
    ("Q yaw DTDE (E=2)", lambda fam: build_critic("mod", fam, "yaw", "q", centralised=False), "q"),
]


def _clear_basis_caches() -> None:
    """Forget every solved equivariant basis (so a build's time includes solving it)."""
    try:
        from equirotor.nets import basis
    except ImportError:
        return
    for obj in vars(basis).values():
        if callable(getattr(obj, "cache_clear", None)):
            obj.cache_clear()


def _calibrate(fn, min_time: float, clock) -> int:
    fn()
    t0 = clock()
    fn()
    return max(1, int(min_time / max(clock() - t0, 1e-7)))


def _best_times(fns: list, blocks: int, min_time: float, clock) -> list[float]:
    """Best per-call time [s] of each function over ``blocks`` rounds; the functions take turns
    within a round, so load from other processes hits all of them alike (fair ratios)."""
    ns = [_calibrate(fn, min_time, clock) for fn in fns]
    best = [float("inf")] * len(fns)
    for _ in range(blocks):
        for i, (fn, n) in enumerate(zip(fns, ns)):
            t0 = clock()
            for _ in range(n):
                fn()
            best[i] = min(best[i], (clock() - t0) / n)
    return best


def _inputs(net, kind, B):
    o = torch.rand(B, net.obs_layout.dim) * 2 - 1
    a = torch.rand(B, net.act_layout.dim) * 2 - 1 if kind == "q" else None
    return o, a


def _fb(net, kind, o, a):
    def run():
        net.zero_grad(set_to_none=True)
        if kind == "actor":
            loss = net(o).sum()
        elif kind == "stochastic":
            _, logp, u = net.sample(o)
            loss = logp.sum() + net.log_prob(o, u.detach()).sum()
        else:
            loss = net(o, a).sum() if kind == "q" else net(o).sum()
        loss.backward()
    return run


def _f(net, kind, o, a):
    def run():
        with torch.no_grad():
            if kind in ("actor", "stochastic"):
                net(o)
            else:
                net(o, a) if kind == "q" else net(o)
    return run


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--families", nargs="+", default=["mlp", "inv", "emlp"])
    p.add_argument("--blocks", type=int, default=5)
    p.add_argument("--min-time", type=float, default=0.05, help="seconds per timing block")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                   help="cpu: process CPU time (robust when other jobs share the cores; default), wall: wall clock")
    args = p.parse_args(argv)
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    fams = list(dict.fromkeys(["mlp"] + args.families))
    print(f"torch {torch.__version__}, threads={torch.get_num_threads()}, {args.clock} time per call, "
          f"best of {args.blocks} rounds")
    hdr = (f"{'network':20s} {'family':6s} {'params':>7s} {'cold ms':>9s} {'warm ms':>9s} {'fb256 us':>9s} "
           f"{'x mlp':>6s} {'f1 us':>8s} {'x mlp':>6s}")
    print(hdr)
    print("-" * len(hdr))
    worst = {f: 0.0 for f in fams}
    for name, make, kind in NETWORKS:
        nets, builds = {}, {}
        for fam in fams:
            _clear_basis_caches()
            t0 = time.perf_counter()
            try:
                nets[fam] = make(fam)
            except ImportError as exc:  # a family whose module is missing is reported, not fatal
                print(f"{name:20s} {fam:6s} unavailable: {exc}")
                continue
            cold = time.perf_counter() - t0
            t0 = time.perf_counter()
            make(fam)
            builds[fam] = (cold, time.perf_counter() - t0)
        order = list(nets)
        fb = _best_times([_fb(nets[f], kind, *_inputs(nets[f], kind, 256)) for f in order], args.blocks,
                         args.min_time, clock)
        f1 = _best_times([_f(nets[f], kind, *_inputs(nets[f], kind, 1)) for f in order], args.blocks,
                         args.min_time, clock)
        base = order.index("mlp")
        for i, fam in enumerate(order):
            r_fb, r_f1 = fb[i] / fb[base], f1[i] / f1[base]
            worst[fam] = max(worst[fam], r_fb)
            print(f"{name:20s} {fam:6s} {count_parameters(nets[fam]):7d} {builds[fam][0] * 1e3:9.1f} "
                  f"{builds[fam][1] * 1e3:9.1f} "
                  f"{fb[i] * 1e6:9.1f} {r_fb:6.2f} {f1[i] * 1e6:8.1f} {r_f1:6.2f}")
    print("-" * len(hdr))
    targets = {"inv": 3.0, "emlp": 10.0}
    for fam in fams:
        if fam in targets:
            ok = "meets" if worst[fam] <= targets[fam] else "MISSES"
            print(f"worst fb256 ratio {fam}: {worst[fam]:.2f}x ({ok} target <= {targets[fam]:.0f}x)")


if __name__ == "__main__":
    main()
