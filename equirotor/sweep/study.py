"""The paper's study: its grid trained, flown and compared, written up as ``RESULTS.md``.

    spec = StudySpec(out="runs/study", results="docs/results")
    result = run_study(spec)          # sweeps (resumable), flight tests, figures, RESULTS.md

The grid is the paper's: four frameworks (Mono-MLP, Mod-MLP, Mono-EMLP, Mod-EMLP) x TD3, SAC, PPO x
seeds, trained twice: with the quick recipe (``train --quick``, at its own budget) and with the
paper's hyperparameters (the presets as they are, at ``paper_steps``). Each recipe is an ordinary
sweep directory ``OUT/<recipe>`` (:func:`run_sweep`), so a second invocation trains nothing and an
interrupted one resumes; ``train=False`` only re-evaluates and rewrites the results.

What is computed, per recipe:

* **Learning curves**: eval.csv's ``benchmark`` (definitions §8: the mean normalised per-step
  evaluation reward, in [0, 1]) against env steps, EMA 0.85 per seed, mean +- 2 sigma over seeds
  (:mod:`equirotor.evaluation.plots`).
* **Flight tests**: every run's kept policy (``best/``) flies ``TRAJECTORIES`` beside the geometric
  controller (:func:`evaluate_runs`), with crash counts; the figure-eight table carries the paper's
  simulation rows.
* **The claims**, per algorithm: EMLP against MLP (within Mono and within Mod) and Mod against Mono
  (within MLP and within EMLP). For each pair, the difference of the group means (first minus
  second) of two per-seed numbers, each with a 95 % percentile-bootstrap interval (seeds resampled
  with replacement within each group, independently, ``resamples`` times, fixed generator seed):
    - **AUC**: the area under the seed's raw (unsmoothed) benchmark curve over its evaluated steps,
      divided by the step range (trapezoidal rule), so a run that scores b at every evaluation has
      AUC b. Higher is better.
    - **figure-eight e_x**: the RMSE position error [cm] of the kept policy on the default
      figure-eight. A flight that crashes counts as ``CRASH_EX_CM`` (100 cm: it left the 1 m envelope),
      so a crash is never better than a flight. Lower is better.
  Each of the two numbers gives its own verdict, because the paper claims both (EMLP "learns faster"
  and "flies better"): it *supports* the claim when its interval excludes zero on the claimed side
  (AUC higher, e_x lower), *contradicts* it when the interval excludes zero on the other side, and
  is *inconclusive* otherwise.

Files (the results directory; this module writes them and is their only reader): ``RESULTS.md``,
``study.json`` (every number in RESULTS.md), ``figures/curves_<algo>.{png,svg}`` (one figure per
algorithm, a panel per recipe) and ``figures/headline.{png,svg}`` (the quick recipe, a panel per
algorithm). Written atomically.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..algos.config import ALGOS
from ..evaluation import evaluate_runs
from ..evaluation.metrics import PAPER_SIM_ROWS
from ..evaluation.plots import BAND_SIGMA, EMA_WEIGHT, draw_learning_curves, group_curve_stats, save_figure, \
    smoothing_caption
from ..evaluation.runs import ALGO_LABELS, FRAMEWORK_ORDER, find_runs, group_runs
from .grid import GridSpec, SweepError
from .runner import run_sweep
from .state import is_sweep_dir, load_sweep

__all__ = ["StudySpec", "StudyResult", "run_study", "curve_auc", "bootstrap_difference", "compare_claims", "summary_table",
           "RECIPES", "TRAJECTORIES", "CLAIMS", "CRASH_EX_CM", "DEFAULT_PAPER_STEPS", "RESULTS_MD", "STUDY_JSON"]

RECIPES = ("quick", "paper")
"""quick: ``train --quick`` at its own budget; paper: the presets as the paper sets them."""
TRAJECTORIES = ("figure8", "circle", "hover")
STUDY_PRESETS = ("mono-mlp", "mod-mlp", "mono-emlp", "mod-emlp")
DEFAULT_PAPER_STEPS = 20_000
CRASH_EX_CM = 100.0
RESULTS_MD = "RESULTS.md"
STUDY_JSON = "study.json"
FIGURES = "figures"

CLAIMS = (
    # (claim, better framework, worse framework): the paper's two claims, each within one factor
    ("EMLP beats MLP", "Mono-EMLP", "Mono-MLP"),
    ("EMLP beats MLP", "Mod-EMLP", "Mod-MLP"),
    ("Mod beats Mono", "Mod-MLP", "Mono-MLP"),
    ("Mod beats Mono", "Mod-EMLP", "Mono-EMLP"),
)
_RECIPE_TITLES = {"quick": "quick recipe (train --quick)", "paper": "paper's hyperparameters"}


@dataclass(frozen=True)
class StudySpec:
    """The study to run.

    out: directory of the two sweeps (``OUT/quick``, ``OUT/paper``); results: where RESULTS.md,
    study.json and figures/ go; seeds: e.g. "0-4" or a list; paper_steps: env steps of every run
    with the paper's hyperparameters (the quick recipe uses its own budget); presets, algos: the
    grid (default: all four frameworks, all three algorithms); recipes: a subset of RECIPES;
    resamples: bootstrap resamples (>= 100); quick_steps: the quick recipe's budget (None: its own);
    overrides: ``KEY=VALUE`` applied to every run of both recipes (as ``sweep --set``);
    flight_duration: length of every flight test [s] (None: each trajectory's own, e.g. 30 s for
    the figure-eight);
    backend/address/processes: as ``equirotor sweep``.
    """

    out: Path
    results: Path = Path("docs/results")
    seeds: object = "0-4"
    paper_steps: int = DEFAULT_PAPER_STEPS
    presets: tuple = STUDY_PRESETS
    algos: tuple = ALGOS
    recipes: tuple = RECIPES
    resamples: int = 10_000
    backend: str = "local"
    address: str | None = None
    processes: int | None = None
    quick_steps: int | None = None
    overrides: tuple = ()
    flight_duration: float | None = None

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen: normalise once here)
        for name in ("out", "results"):
            v = getattr(self, name)
            if v is None or not isinstance(v, (str, Path)) or not str(v).strip():
                raise SweepError(f"{name} must be a directory path, got {v!r}")
            put(name, Path(v))
        recipes = tuple(self.recipes) if not isinstance(self.recipes, str) else tuple(
            r.strip() for r in self.recipes.split(",") if r.strip())
        if not recipes or any(r not in RECIPES for r in recipes) or len(set(recipes)) != len(recipes):
            raise SweepError(f"recipes must be distinct names from {list(RECIPES)}, got {list(recipes)!r}")
        put("recipes", recipes)
        for name in ("paper_steps", "quick_steps"):
            v = getattr(self, name)
            if v is None and name == "quick_steps":
                continue
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise SweepError(f"{name} must be an int >= 1 (env steps per run), got {v!r}")
        d = self.flight_duration
        if d is not None and not (isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d) and d > 0):
            raise SweepError(f"flight_duration must be a number of seconds > 0 or unset, got {d!r}")
        if not (isinstance(self.resamples, int) and not isinstance(self.resamples, bool) and self.resamples >= 100):
            raise SweepError(f"resamples must be an int >= 100, got {self.resamples!r}")
        for r in recipes:  # validates presets, seeds, algos and the rest exactly as a sweep would
            self.grid(r)

    def grid(self, recipe: str) -> GridSpec:
        """The sweep of one recipe."""
        if recipe not in RECIPES:
            raise SweepError(f"recipe must be one of {list(RECIPES)}, got {recipe!r}")
        quick = recipe == "quick"
        return GridSpec(presets=self.presets, algos=self.algos, seeds=self.seeds, out=self.out / recipe,
                        steps=self.quick_steps if quick else self.paper_steps, quick=quick, backend=self.backend,
                        address=self.address, processes=self.processes, overrides=tuple(self.overrides))


# -- statistics ---------------------------------------------------------------------------------------
def curve_auc(steps, values) -> float:
    """Normalised area under one learning curve: trapezoidal integral of ``values`` over ``steps``
    divided by the step range (nan entries dropped; one point: that value; none: nan)."""
    s = np.asarray(steps, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if s.shape != v.shape or s.ndim != 1:
        raise ValueError(f"steps and values must be 1-D of one length, got {s.shape} and {v.shape}")
    keep = np.isfinite(v)
    s, v = s[keep], v[keep]
    if len(s) == 0:
        return math.nan
    if len(s) == 1 or s[-1] == s[0]:
        return float(v.mean())
    return float(np.sum((v[1:] + v[:-1]) * np.diff(s)) / 2.0 / (s[-1] - s[0]))


def bootstrap_difference(a, b, resamples: int = 10_000, seed: int = 0, level: float = 0.95) -> tuple:
    """mean(a) - mean(b) and its percentile-bootstrap interval: (diff, lo, hi).

    a, b: per-seed values of two independent groups (each resampled with replacement within itself);
    an interval needs at least two values in each group (otherwise lo = hi = nan)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 1 or b.ndim != 1 or not len(a) or not len(b):
        raise ValueError(f"bootstrap_difference needs two non-empty 1-D samples, got shapes {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("bootstrap_difference needs finite values")
    diff = float(a.mean() - b.mean())
    if len(a) < 2 or len(b) < 2:
        return diff, math.nan, math.nan
    rng = np.random.default_rng(seed)
    ra = a[rng.integers(0, len(a), size=(resamples, len(a)))].mean(axis=1)
    rb = b[rng.integers(0, len(b), size=(resamples, len(b)))].mean(axis=1)
    tail = (1.0 - level) / 2.0 * 100.0
    lo, hi = np.percentile(ra - rb, [tail, 100.0 - tail])
    return diff, float(lo), float(hi)


def _verdict(t: tuple, better_is_higher: bool) -> str:
    """"supports" when the interval excludes zero on the claimed side, "contradicts" when it does on
    the other side, else "inconclusive" (also without an interval)."""
    _, lo, hi = t
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "inconclusive"
    if (lo > 0) if better_is_higher else (hi < 0):
        return "supports"
    if (hi < 0) if better_is_higher else (lo > 0):
        return "contradicts"
    return "inconclusive"


def compare_claims(per_seed: dict, algos, resamples: int = 10_000) -> list[dict]:
    """The claims of :data:`CLAIMS` for each algorithm.

    per_seed: {(framework label, algo): {"auc": [...], "ex_cm": [...]}} (one entry per seed, crashes
    already counted as :data:`CRASH_EX_CM`). Returns one dict per (algo, claim pair) that has both
    groups: claim, algo, better, worse, n_better, n_worse, auc/ex_cm as (diff, lo, hi), and
    auc_verdict / ex_verdict ("supports", "contradicts" or "inconclusive")."""
    rows = []
    for algo in algos:
        for k, (claim, better, worse) in enumerate(CLAIMS):
            a, b = per_seed.get((better, algo)), per_seed.get((worse, algo))
            if not a or not b or not a["auc"] or not b["auc"]:
                continue
            auc = bootstrap_difference(a["auc"], b["auc"], resamples, seed=2 * k)
            ex = bootstrap_difference(a["ex_cm"], b["ex_cm"], resamples, seed=2 * k + 1)
            rows.append({"claim": claim, "algo": algo, "better": better, "worse": worse, "n_better": len(a["auc"]),
                         "n_worse": len(b["auc"]), "auc": auc, "ex_cm": ex, "auc_verdict": _verdict(auc, True),
                         "ex_verdict": _verdict(ex, False)})
    return rows


# -- the study ----------------------------------------------------------------------------------------
@dataclass
class StudyResult:
    """What :func:`run_study` wrote: results (RESULTS.md), data (study.json), figures (paths)."""

    results: Path
    data: dict
    figures: list = field(default_factory=list)


def _say(stream):
    def say(msg: str) -> None:
        print(msg, file=stream, flush=True)
    return say


def _sweep_timing(state, names) -> dict:
    """Run wall times of the runs ``names`` of a sweep: the sum over the finished ones, the first start
    and last finish that sweep.json recorded (ISO strings; None without records), and which of
    ``names`` have not finished."""
    runs = [r for r in state.runs.values() if r.status == "done" and r.name in names]
    walls = [r.wall_s for r in runs if r.wall_s is not None]
    starts = [r.started for r in runs if r.started and r.finished]
    ends = [r.finished for r in runs if r.started and r.finished]
    first = min(starts, key=_dt.datetime.fromisoformat) if starts else None
    last = max(ends, key=_dt.datetime.fromisoformat) if ends else None
    done = {r.name for r in runs}
    return {"runs_done": len(runs), "runs": len(names), "missing": [n for n in names if n not in done],
            "run_wall_sum_s": float(sum(walls)),
            "first_start": first, "last_finish": last, "span_s": _span(first, last)}


def _span(first, last):
    if first is None or last is None:
        return None
    return (_dt.datetime.fromisoformat(last) - _dt.datetime.fromisoformat(first)).total_seconds()


def _recipe_data(spec: StudySpec, recipe: str, say) -> tuple:
    """Evaluate one recipe's finished runs: (data dict, curve stats)."""
    root = spec.out / recipe
    if not is_sweep_dir(root):
        raise SweepError(f"{root} is not a sweep directory (no sweep.json): train the study first")
    state = load_sweep(root)
    grid = spec.grid(recipe)
    names = [rs.name for rs in grid.runs()]
    dirs = [root / r.dir for r in state.runs.values() if r.status == "done" and r.name in names
            and (root / r.dir).is_dir()]
    if not dirs:
        raise SweepError(f"sweep {root} has no finished runs yet (see {state.path})")
    runs = find_runs(dirs)
    groups = group_runs(runs)
    stats = group_curve_stats(groups, column="benchmark")
    evaluations = {}
    for traj in TRAJECTORIES:
        say(f"study {recipe}: flying {len(runs)} kept policies on {traj}")
        # the paper's convention throughout; the figure-eight also flies the paper authors' released actors
        evaluations[traj] = evaluate_runs(runs, trajectory=traj, duration=spec.flight_duration,
                                          released=traj == "figure8")
        evaluations[traj].save(root / "eval", paper=traj == "figure8")
    per_seed, per_run = {}, []
    fig8 = {f.run.path.resolve(): f for row in evaluations["figure8"].policy_rows() for f in row.flights}
    for g in groups:
        entry = per_seed.setdefault((g.framework_label, g.algo), {"auc": [], "ex_cm": [], "seeds": [], "crashed": 0})
        for r in g.runs:
            if not r.has_curve:
                continue
            c = r.curve()
            flight = fig8.get(r.path.resolve())
            crashed = flight is None or not flight.counted
            ex = CRASH_EX_CM if crashed else float(flight.metrics["ex_axis_rmse_cm"])
            auc = curve_auc(c.steps, c["benchmark"])
            entry["auc"].append(auc)
            entry["ex_cm"].append(ex)
            entry["seeds"].append(r.seed)
            entry["crashed"] += int(crashed)
            per_run.append({"run": r.path.name, "framework": g.framework_label, "algo": g.algo, "seed": r.seed,
                            "auc": auc, "best_benchmark": float(np.nanmax(c["benchmark"])),
                            "final_benchmark": float(c["benchmark"][-1]), "last_step": int(c.steps[-1]),
                            "figure8_ex_cm": None if crashed else ex, "figure8_crashed": crashed})
    claims = compare_claims(per_seed, [a for a in ALGO_LABELS if a in spec.algos], spec.resamples)
    tables = {}
    for traj, ev in evaluations.items():
        paper = traj == "figure8"
        notes = ev.notes(paper=paper, legend=False)  # what ± and "crashed" mean is said once in RESULTS.md
        md = "\n".join([f"**{ev.title()}**", "", ev.table("markdown", paper=paper), ""] + [f"- {n}" for n in notes])
        tables[traj] = {"markdown": md, "data": ev.to_dict(paper=paper)}
    data = {"recipe": recipe, "sweep_dir": str(root), "grid": grid.to_dict(), "timing": _sweep_timing(state, names),
            "config": runs[0].config if runs else {}, "per_run": per_run, "claims": claims, "tables": tables,
            "groups": {f"{fw}|{algo}": {"seeds": v["seeds"], "auc": v["auc"], "ex_cm": v["ex_cm"],
                                        "crashed": v["crashed"]} for (fw, algo), v in per_seed.items()}}
    return data, stats


def _algo_figure(algo: str, by_recipe: dict) -> Figure:
    recipes = [r for r in RECIPES if r in by_recipe]
    fig = Figure(figsize=(5.4 * len(recipes), 4.3), layout="constrained")
    axes = fig.subplots(1, len(recipes), sharey=True, squeeze=False)[0]
    for ax, recipe in zip(axes, recipes):
        stats = [(g, s) for g, s in by_recipe[recipe] if g.algo == algo]
        draw_learning_curves(ax, stats, BAND_SIGMA, title=f"{ALGO_LABELS[algo]}, {_RECIPE_TITLES[recipe]}")
        ax.set_ylim(0.0, 1.0)
    axes[0].set_ylabel("benchmark (definitions §8), in [0, 1]")
    fig.suptitle(textwrap.fill(f"{ALGO_LABELS[algo]}: " + smoothing_caption(EMA_WEIGHT, BAND_SIGMA), 110), fontsize=10)
    return fig


def _headline_figure(stats: list, algos) -> Figure:
    fig = Figure(figsize=(5.0 * len(algos), 4.0), layout="constrained")
    axes = fig.subplots(1, len(algos), sharey=True, squeeze=False)[0]
    for ax, algo in zip(axes, algos):
        draw_learning_curves(ax, [(g, s) for g, s in stats if g.algo == algo], BAND_SIGMA, title=ALGO_LABELS[algo])
        ax.set_ylim(0.0, 1.0)
    axes[0].set_ylabel("benchmark, in [0, 1]")
    fig.suptitle("Quick recipe: the four frameworks, " + smoothing_caption(EMA_WEIGHT, BAND_SIGMA), fontsize=10)
    return fig


def _fmt_ci(t, fmt="{:+.3f}") -> str:
    d, lo, hi = t
    if not math.isfinite(lo):
        return fmt.format(d) + " (no interval: one seed)"
    return f"{fmt.format(d)} [{fmt.format(lo)}, {fmt.format(hi)}]"


def _minutes(s) -> str:
    return "?" if s is None else f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min"


def _verdict_sentence(claim: str, rows: list) -> str:
    if not rows:
        return f"**{claim}**: not tested (no pair of groups finished)."

    def where(rs):
        return "; ".join(f"{r['better']} vs {r['worse']} ({ALGO_LABELS[r['algo']]}, {r['recipe']})" for r in rs)

    parts = []
    for key, what in (("auc_verdict", "learning (AUC)"), ("ex_verdict", "flying (figure-eight e_x)")):
        sup = [r for r in rows if r[key] == "supports"]
        con = [r for r in rows if r[key] == "contradicts"]
        text = f"in {what} it holds in {len(sup)} of {len(rows)} comparisons"
        if sup:
            text += f" ({where(sup)})"
        if con:
            text += f", and the reverse holds in {len(con)} ({where(con)})"
        parts.append(text)
    held = sum(r["auc_verdict"] == "supports" and r["ex_verdict"] == "supports" for r in rows)
    head = ("holds" if held == len(rows) else "does not hold" if held == 0 and not any(
        r["auc_verdict"] == "supports" or r["ex_verdict"] == "supports" for r in rows) else "holds only in part")
    return f"**{claim}** {head} in this simulator: " + "; ".join(parts) + "; the rest are inconclusive at this many seeds."


def summary_table(data: dict, recipe: str = "quick") -> str:
    """The headline table of one recipe (Markdown): a row per framework, a column per algorithm, each
    cell the best benchmark (mean over seeds) and the figure-eight e_x of the kept policies (mean over
    the flights that did not crash) with the crash count. ``data``: the study.json document."""
    d = data["recipes"][recipe]
    algos = [a for a in ALGO_LABELS if any(r["algo"] == a for r in d["per_run"])]
    lines = ["| framework | " + " | ".join(ALGO_LABELS[a] for a in algos) + " |",
             "|:--|" + "--:|" * len(algos)]
    for fw in FRAMEWORK_ORDER:
        cells = []
        for a in algos:
            rs = [r for r in d["per_run"] if r["framework"] == fw and r["algo"] == a]
            if not rs:
                cells.append("")
                continue
            best = np.mean([r["best_benchmark"] for r in rs])
            ex = [r["figure8_ex_cm"] for r in rs if r["figure8_ex_cm"] is not None]
            crashed = sum(r["figure8_crashed"] for r in rs)
            ex_txt = f"{np.mean(ex):.1f} cm" if ex else "–"
            cells.append(f"{best:.2f} · {ex_txt} · {crashed} of {len(rs)} crashed")
        if any(cells):
            lines.append(f"| {fw} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _results_markdown(spec: StudySpec, recipes: dict, figures: list, timings: dict, command: str) -> str:
    rel = lambda p: Path(p).relative_to(spec.results).as_posix()  # noqa: E731
    lines = ["# The paper's study, reproduced in this simulator", "",
             "Generated by `equirotor study` (equirotor.sweep.study); do not edit by hand. Every number below is "
             "in `study.json` beside this file.", ""]
    lines += ["## What was run", ""]
    for recipe, d in recipes.items():
        g, t, c = d["grid"], d["timing"], d["config"]
        steps = g["steps"] if g["steps"] is not None else c.get("total_steps")
        lines.append(f"- **{_RECIPE_TITLES[recipe]}** (`{d['sweep_dir']}`): {', '.join(g['presets'])} x "
                     f"{', '.join(g['algos'])} x seeds {', '.join(map(str, g['seeds']))}, {steps} env steps each; "
                     f"{t['runs_done']} of {t['runs']} runs finished"
                     + (f" (not finished: {', '.join(t['missing'])})" if t["missing"] else "")
                     + ". Training wall time: the runs took "
                     f"{_minutes(t['run_wall_sum_s'])} in sum, {_minutes(t['span_s'])} from the first start to the "
                     f"last finish.")
    c = next(iter(recipes.values()))["config"]
    stamps = [d["timing"] for d in recipes.values() if d["timing"]["first_start"]]
    if len(stamps) > 1:
        first = min((t["first_start"] for t in stamps), key=_dt.datetime.fromisoformat)
        last = max((t["last_finish"] for t in stamps), key=_dt.datetime.fromisoformat)
        total = sum(d["timing"]["run_wall_sum_s"] for d in recipes.values())
        lines.append(f"- All training, both recipes: {_minutes(total)} of run time in sum, "
                     f"{_minutes(_span(first, last))} of wall time from the first start to the last finish "
                     f"({_machine()}, one run per core).")
    lines += ["", f"Per run: the benchmark (definitions §8) every {c.get('eval_every')} env steps on "
              f"{c.get('eval_episodes')} evaluation episodes; the run's kept policy (`best/`, the benchmark peak) flies "
              "the flight tests.", ""]
    fig8 = next(iter(recipes.values()))["tables"]["figure8"]["data"]["rows"]
    geo = fig8.get("Geometric", {}).get("ex_axis_rmse_cm")
    rel_pair = fig8.get("released Mod-EMLP pair", {}).get("ex_axis_rmse_cm")
    lines += ["## At a glance", "",
              "Each cell: best benchmark (mean over seeds) · figure-eight e_x of the kept policies (the paper's "
              "convention: mean of the per-axis RMSEs, on the paper authors' curve; mean over the flights that did "
              "not crash) · how many of them crashed on the figure-eight. The geometric controller flies it at "
              + ("–" if geo is None else f"{geo:.2f} cm") + "; the paper authors' released Mod-EMLP pair, flown here, at "
              + ("– (not found)" if rel_pair is None else f"{rel_pair:.2f} cm")
              + f"; the paper's Mod-EMLP row is {PAPER_SIM_ROWS['paper Mod-EMLP']['ex_axis_rmse_cm']:.2f} cm.", ""]
    for recipe in recipes:
        lines += [f"**{_RECIPE_TITLES[recipe]}**", "", summary_table({"recipes": recipes}, recipe), ""]
    lines += ["## Learning curves", ""]
    for p in figures:
        if p.suffix == ".png" and p.stem != "headline":
            lines += [f"![{p.stem}]({rel(p)})", ""]
    lines += [f"Benchmark against env steps (vehicle-steps). {smoothing_caption(EMA_WEIGHT, BAND_SIGMA)}. "
              "SVG versions beside the PNGs.", ""]
    lines += ["## Per configuration", "",
              "| recipe | algorithm | framework | seeds | AUC | best benchmark | figure-eight e_x (cm) | "
              "figure-eight crashed |", "|:--|:--|:--|--:|--:|--:|--:|--:|"]
    for recipe, d in recipes.items():
        for algo in ALGO_LABELS:
            for fw in FRAMEWORK_ORDER:
                rs = [r for r in d["per_run"] if r["algo"] == algo and r["framework"] == fw]
                if not rs:
                    continue
                auc = np.array([r["auc"] for r in rs])
                best = np.array([r["best_benchmark"] for r in rs])
                ex = np.array([r["figure8_ex_cm"] for r in rs if r["figure8_ex_cm"] is not None])
                sd = lambda a: f" ± {a.std(ddof=1):.3f}" if len(a) > 1 else ""  # noqa: E731
                ex_txt = "–" if not len(ex) else f"{ex.mean():.1f}" + (f" ± {ex.std(ddof=1):.1f}" if len(ex) > 1 else "")
                lines.append(f"| {recipe} | {ALGO_LABELS[algo]} | {fw} | {len(rs)} | {auc.mean():.3f}{sd(auc)} | "
                             f"{best.mean():.3f}{sd(best)} | {ex_txt} | "
                             f"{sum(r['figure8_crashed'] for r in rs)} of {len(rs)} |")
    lines += ["", "mean ± sample standard deviation over seeds; e_x over the flights that did not crash.", ""]
    lines += ["## Flight tests", "",
              "Each run's kept policy, nominal vehicle, motor saturation on, starting at rest on the "
              "trajectory; the geometric controller flies the same test. The figure-eight table also flies the paper "
              "authors' released actors (gym-rotor convention) and quotes the paper's simulation rows. Cells: mean ± "
              "sample standard deviation over the seeds of a configuration, in the paper's convention (e_x, e_v, e_W: "
              "mean of the three per-axis RMSEs over the flight; e_b1 its RMSE; f the RMS thrust). "
              "A flight *crashed* when it left the training envelope "
              "(|e_x| 1 m, |e_v| 4 m/s or |e_W| 2π rad/s in any component) or tilted past 90°; every mean is over "
              "the flights that did not crash (– when all crashed).", ""]
    for recipe, d in recipes.items():
        for traj in TRAJECTORIES:
            md = d["tables"][traj]["markdown"]
            lines += [f"### {traj}, {_RECIPE_TITLES[recipe]}", "", md.strip(), ""]
    lines += ["## The claims", "",
              "Per algorithm and recipe: the difference of group means (first framework minus second) in AUC "
              "(area under the raw benchmark curve divided by the step range; higher is better) and in the "
              f"figure-eight e_x of the kept policy (cm; a crash counts as {CRASH_EX_CM:g} cm; lower is better), "
              f"each with a 95 % percentile-bootstrap interval ({spec.resamples} resamples, seeds resampled "
              "within each group). Each gives a verdict: *supports* when its interval excludes zero on the claimed "
              "side, *contradicts* when it excludes zero on the other side, otherwise *inconclusive*.", "",
              "| recipe | algorithm | comparison | n | ΔAUC [95 % CI] | learning | Δ figure-eight e_x, cm [95 % CI] | flying |",
              "|:--|:--|:--|:--|--:|:--|--:|:--|"]
    by_claim = {}
    for recipe, d in recipes.items():
        for r in d["claims"]:
            r = dict(r, recipe=recipe)
            by_claim.setdefault(r["claim"], []).append(r)
            lines.append(f"| {recipe} | {ALGO_LABELS[r['algo']]} | {r['better']} − {r['worse']} | "
                         f"{r['n_better']} vs {r['n_worse']} | {_fmt_ci(r['auc'])} | {r['auc_verdict']} | "
                         f"{_fmt_ci(r['ex_cm'], '{:+.1f}')} | {r['ex_verdict']} |")
    lines += ["", "## Verdict", ""]
    for claim in dict.fromkeys(c for c, _, _ in CLAIMS):
        lines += [_verdict_sentence(claim, by_claim.get(claim, [])), ""]
    paper = PAPER_SIM_ROWS["paper Mod-EMLP"]["ex_axis_rmse_cm"]
    lines += [f"For scale: the paper's Mod-EMLP figure-eight row is {paper:.2f} cm; its grid trained far longer "
              "(see the per-recipe budgets above).", ""]
    lines += ["## Regenerate", "", "```", command, "```", "",
              "It trains only what is missing (a finished run is skipped, an interrupted one resumes), then flies "
              "every kept policy and rewrites this file, `study.json` and `figures/`. "
              f"This invocation: {timings['text']}.", ""]
    return "\n".join(lines)


def _machine() -> str:
    """"2 CPUs, AMD EPYC 7B13" (the CPU model where /proc/cpuinfo tells it)."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} CPUs" + (f", {model}" if model else "")


def _atomic_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_study(spec: StudySpec, train: bool = True, progress: bool = True, stream=None,
              command: str = "equirotor study --out runs/study") -> StudyResult:
    """Train what is missing (unless ``train`` is False), fly, compare and write the results."""
    stream = stream if stream is not None else sys.stdout
    say = _say(stream)
    t0 = time.perf_counter()
    if train:
        for recipe in spec.recipes:
            run_sweep(spec.grid(recipe), progress=progress, stream=stream)
    t_train = time.perf_counter() - t0
    recipes, stats = {}, {}
    for recipe in spec.recipes:
        recipes[recipe], stats[recipe] = _recipe_data(spec, recipe, say)
    fig_dir = spec.results / FIGURES
    figures = []
    algos = [a for a in ALGO_LABELS if a in spec.algos]
    for algo in algos:
        if any(g.algo == algo for s in stats.values() for g, _ in s):
            figures += save_figure(_algo_figure(algo, stats), fig_dir / f"curves_{algo}")
    head = stats.get("quick") or next(iter(stats.values()))
    figures += save_figure(_headline_figure(head, [a for a in algos if any(g.algo == a for g, _ in head)]),
                           fig_dir / "headline")
    t_total = time.perf_counter() - t0
    timings = {"train_s": t_train, "evaluate_and_write_s": t_total - t_train, "total_s": t_total}
    timings["text"] = (f"{t_train / 60:.1f} min training, {(t_total - t_train) / 60:.1f} min flying the policies "
                       f"and writing the results ({_machine()})")
    data = {"format": "equirotor-study", "version": 1, "command": command,
            "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "spec": {"out": str(spec.out), "results": str(spec.results), "seeds": list(spec.grid(spec.recipes[0]).seeds),
                     "paper_steps": spec.paper_steps, "quick_steps": spec.quick_steps, "presets": list(spec.presets),
                     "algos": list(spec.algos), "recipes": list(spec.recipes), "resamples": spec.resamples,
                     "overrides": list(spec.overrides)},
            "crash_ex_cm": CRASH_EX_CM, "timings": timings, "recipes": recipes}
    _atomic_text(spec.results / STUDY_JSON, json.dumps(_clean(data), indent=1, allow_nan=False) + "\n")
    _atomic_text(spec.results / RESULTS_MD, _results_markdown(spec, recipes, figures, timings, command))
    say(f"study: wrote {spec.results / RESULTS_MD}, {spec.results / STUDY_JSON} and {len(figures)} figure files")
    return StudyResult(results=spec.results / RESULTS_MD, data=data, figures=figures)


def _clean(o):
    """JSON-ready: numpy scalars as Python numbers, tuples as lists, nan/inf as null."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, np.integer)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, Path):
        return str(o)
    return o
