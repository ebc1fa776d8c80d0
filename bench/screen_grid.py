"""Screen quick-recipe levers for SAC / PPO, one training process at a time (issue 24).

    python bench/screen_grid.py run NAME --algo sac --preset mod-emlp --steps 40000 --set sac.tau=0.05 ...
    python bench/screen_grid.py table runs/grid/*/ > docs/results/grid_screen/NAME.txt

``run`` trains ``equirotor train --preset P --algo A --quick --seed S --steps N --set ... --out
runs/grid/NAME --no-progress`` (torch at 1 thread), records its wall time in runs/grid/NAME/wall_s,
then, when the best benchmark exceeds --fly-above (0.8), flies RUN/best on the figure-eight by the
network alone (runs/grid/NAME/fly_figure8.json). ``table`` prints one line per run: overrides,
steps, best benchmark @ step, final benchmark, wall s, figure-eight e_x / crash where flown.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# the paper's Fig. 5 peaks (issue 24): the benchmark every cell should reach
PAPER_PEAK = {"sac": {"mono-mlp": 0.62, "mod-mlp": 0.80, "mono-emlp": 0.82, "mod-emlp": 0.95},
              "ppo": {"mono-mlp": 0.71, "mod-mlp": 0.88, "mono-emlp": 0.89, "mod-emlp": 0.93},
              "td3": {}}


def read_eval(run: Path):
    rows = list(csv.DictReader(open(run / "eval.csv")))
    pts = [(int(r["step"]), float(r["benchmark"]), float(r["crash_rate"])) for r in rows]
    return pts


def summarise(run: Path) -> dict:
    cfg = json.load(open(run / "config.json"))
    meta = json.load(open(run / "screen.json")) if (run / "screen.json").exists() else {}
    pts = read_eval(run)
    best = max(pts, key=lambda p: (p[1], -p[0])) if pts else (0, float("nan"), float("nan"))
    algo, preset = cfg["config"]["algo"], cfg["config"].get("preset")
    peak = PAPER_PEAK.get(algo, {}).get(preset)
    first = {thr: next((s for s, b, _ in pts if b >= thr), None) for thr in (0.5, 0.8)}
    first["peak"] = next((s for s, b, _ in pts if b >= peak), None) if peak else None
    fly = {}
    if (run / "fly_figure8.json").exists():
        fly = json.load(open(run / "fly_figure8.json"))
    wall = float((run / "wall_s").read_text()) if (run / "wall_s").exists() else float("nan")
    return dict(name=run.name, algo=cfg["config"]["algo"], preset=cfg["config"].get("preset"),
                overrides=meta.get("overrides", []), steps=pts[-1][0] if pts else 0,
                best=best[1], best_at=best[0], final=pts[-1][1] if pts else float("nan"),
                final_crash=pts[-1][2] if pts else float("nan"), first=first, wall=wall, fly=fly)


def fly_metrics(run: Path) -> dict:
    out = subprocess.run(["equirotor", "fly", "--policy", str(run / "best"), "--trajectory", "figure8", "--json",
                          "--out", str(run / "fly_figure8.npz")],
                         capture_output=True, text=True, cwd=ROOT)
    try:
        d = json.loads(out.stdout)
    except json.JSONDecodeError:
        return {"error": out.stderr[-500:]}
    return d


def _policy_metrics(d: dict) -> dict:
    """The policy's own metrics from the fly --json object (keys ex_axis_rmse_cm, crashed)."""
    if "ex_axis_rmse_cm" in d:
        return d
    for k, v in d.items():
        if isinstance(v, dict) and "ex_axis_rmse_cm" in v and "geometric" not in k:
            return v
    return d


def cmd_run(a) -> None:
    run = ROOT / "runs" / "grid" / a.name
    cmd = ["equirotor", "train", "--preset", a.preset, "--algo", a.algo, "--quick", "--seed", str(a.seed),
           "--steps", str(a.steps), "--out", str(run), "--no-progress"]
    for o in a.overrides:
        cmd += ["--set", o]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    t0 = time.time()
    with open(ROOT / "runs" / "grid" / f"{a.name}.log", "w") as log:
        rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env).returncode
    wall = time.time() - t0
    if rc != 0:
        sys.exit(f"{a.name}: train exited {rc}")
    (run / "wall_s").write_text(f"{wall:.0f}\n")
    (run / "screen.json").write_text(json.dumps({"overrides": a.overrides, "cmd": cmd}, indent=1))
    s = summarise(run)
    if s["best"] > a.fly_above:
        (run / "fly_figure8.json").write_text(json.dumps(fly_metrics(run), indent=1))
        s = summarise(run)
    print(line(s), flush=True)


def line(s: dict) -> str:
    fly = _policy_metrics(s["fly"]) if s["fly"] else {}
    fl = (f"{fly.get('ex_axis_rmse_cm', float('nan')):6.1f} {fly.get('ex_rmse_cm', float('nan')):6.1f} "
          f"{'X' if fly.get('crashed') else '-'}" if fly else "     .      .  ")
    f5 = s["first"]["peak"]
    return (f"{s['name']:<22} {s['algo']:<4} {s['preset']:<10} {s['steps']:>6} {s['best']:6.3f} @{s['best_at']:>6} "
            f"{s['final']:6.3f} {s['final_crash']:5.2f} {str(f5 or '-'):>6} {s['wall']:6.0f}  {fl}  "
            f"{' '.join(s['overrides']) or '(quick only)'}")


HEADER = (f"{'screen':<22} {'algo':<4} {'preset':<10} {'steps':>6} {'best':>6} {'@step':>7} "
          f"{'final':>6} {'crash':>5} {'topeak':>6} {'wall':>6}  {'f8 e_x':>6} {'(norm)':>6} X  overrides (beyond --quick)")


def cmd_table(a) -> None:
    print(HEADER)
    for r in a.runs:
        p = Path(r)
        if (p / "eval.csv").exists() and (p / "config.json").exists():
            print(line(summarise(p)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("name")
    r.add_argument("--algo", default="sac")
    r.add_argument("--preset", default="mod-emlp")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--steps", type=int, default=40_000)
    r.add_argument("--fly-above", type=float, default=0.8)
    r.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    t = sub.add_parser("table")
    t.add_argument("runs", nargs="+")
    a = ap.parse_args(argv)
    cmd_run(a) if a.cmd == "run" else cmd_table(a)


if __name__ == "__main__":
    main()
