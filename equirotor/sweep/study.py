"""The paper's study: its grid trained, flown and compared, written up as ``RESULTS.md``.

    spec = StudySpec(out="runs/study", results="docs/results")
    result = run_study(spec)          # sweeps (resumable), flight tests, figures, RESULTS.md

The grid is the paper's: four frameworks (Mono-MLP, Mod-MLP, Mono-EMLP, Mod-EMLP) x TD3, SAC, PPO x
seeds, trained twice: with the quick recipe (``train --quick``, at its own budget) and with the
paper's hyperparameters (the presets as they are, at ``paper_steps``). Each recipe is an ordinary
sweep directory ``OUT/<recipe>`` (:func:`run_sweep`), so a second invocation trains nothing and an
interrupted one resumes; ``train=False`` only re-evaluates and rewrites the results. A recipe's
budget may differ per algorithm (``paper_steps={"td3": 100_000, "sac": 100_000, "ppo": 270_000}``,
issue 24's :data:`STUDY_BUDGETS`): the algorithms of one budget are then one sweep each into the same
directory, one after the other.

What is computed, per recipe:

* **Learning curves**: eval.csv's ``benchmark`` (definitions §8: the mean normalised per-step
  evaluation reward, in [0, 1]) against env steps, EMA 0.85 per seed, mean +- 2 sigma over seeds
  (:mod:`equirotor.evaluation.plots`), drawn like the paper's Fig. 5 with each framework's peak in
  the paper marked (:data:`PAPER_PEAKS`, read off Fig. 5, one source in
  :mod:`equirotor.evaluation.curves`).
* **Against Fig. 5**, per cell (algorithm x framework): of the mean over seeds of the EMA-smoothed
  curves, the peak and the env steps of its first occurrence, the first env step at
  :data:`TARGET_LEVEL` (0.9) and at the paper's peak - 0.03, the paper's peak beside it and whether it
  is reached (peak >= paper's peak - :data:`PEAK_TOLERANCE`), how many seeds' own smoothed curves
  reach it; the budget against issue 24's; the run wall time (mean over seeds) and the core time
  (the sum of the runs' wall times, each run training on one core), and the grid's cost in
  core-hours (:func:`cell_rows`).
* **Flight tests**: every run's kept policy (``best/``) flies ``TRAJECTORIES`` beside the geometric
  controller (:func:`evaluate_runs`), with crash counts; the figure-eight table (the paper's
  convention) carries the paper's simulation rows and the paper authors' released actors flown here.
* **The claims**, per algorithm: EMLP against MLP (within Mono and within Mod) and Mod against Mono
  (within MLP and within EMLP). For each pair, the difference of the group means (first minus
  second) of two per-seed numbers, each with a 95 % percentile-bootstrap interval (seeds resampled
  with replacement within each group, independently, ``resamples`` times, fixed generator seed):
    - **AUC**: the area under the seed's raw (unsmoothed) benchmark curve over its evaluated steps,
      divided by the step range (trapezoidal rule), so a run that scores b at every evaluation has
      AUC b. Higher is better.
    - **figure-eight e_x**: the position error [cm] of the kept policy on the default figure-eight in
      the paper's convention (``ex_axis_rmse_cm``: the mean of the per-axis RMSEs). A flight that
      crashes counts as ``CRASH_EX_CM`` (100 cm: it left the 1 m envelope), so a crash is never
      better than a flight. Lower is better.
  Each of the two numbers gives its own verdict, because the paper claims both (EMLP "learns faster"
  and "flies better"): it *supports* the claim when its interval excludes zero on the claimed side
  (AUC higher, e_x lower), *contradicts* it when the interval excludes zero on the other side, and
  is *inconclusive* otherwise. RESULTS.md says per algorithm whether each claim holds.

**Continued cells** (``continue_to``, e.g. ``"paper"``: :data:`PAPER_HORIZONS`, or {algo: env
steps}): after the budget sweeps, every cell of an algorithm in ``continue_to`` whose smoothed mean
curve does not reach the paper's peak within its budget has its first ``continue_seeds`` (default 3)
seeds continued to that algorithm's horizon, in a sweep of its own, ``OUT/<recipe>-continued``. A
continued run starts as a copy of its budget run's directory and resumes from its last checkpoint
(bit-exact, and the schedules do not depend on total_steps), so its first part is the budget run
itself and only the rest is trained; the budget run is left as it is. The study reads
``OUT/<recipe>-continued`` whenever it is there (also with ``continue_to`` unset or ``train=False``):
its curves are drawn dashed from where the budget ends, its cells get rows of their own ("continued
to 300k") in the table against Fig. 5, and its extra core time counts in the grid's cost. Continued
runs are not flown and not in the claims: those compare the budget runs.

Files (the results directory; this module writes them and is their only reader): ``RESULTS.md``,
``study.json`` (every number in RESULTS.md), ``figures/curves_<algo>.{png,svg}`` (one figure per
algorithm, a panel per recipe) and ``figures/headline.{png,svg}`` (the quick recipe, a panel per
algorithm in Fig. 5's order). Written atomically.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import shutil
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..algos.config import ALGOS
from ..evaluation import evaluate_runs
from ..evaluation.curves import FIG5_ALGO_ORDER, PAPER_HORIZONS, PAPER_PEAKS, PEAK_TOLERANCE, STUDY_BUDGETS, TARGET_LEVEL, \
    curve_peak, curve_summary, peak_reached
from ..evaluation.metrics import PAPER_SIM_ROWS
from ..evaluation.plots import BAND_SIGMA, EMA_WEIGHT, draw_learning_curves, draw_paper_peaks, group_curve_stats, \
    save_figure, smoothing_caption
from ..evaluation.runs import ALGO_LABELS, FRAMEWORK_ORDER, find_runs, group_runs
from .grid import GridSpec, SweepError
from .runner import run_sweep
from .state import is_sweep_dir, load_sweep

__all__ = ["StudySpec", "StudyResult", "run_study", "curve_auc", "bootstrap_difference", "compare_claims", "summary_table",
           "cell_rows", "cells_table", "claim_verdicts", "study_cost", "RECIPES", "TRAJECTORIES", "CLAIMS", "CRASH_EX_CM",
           "DEFAULT_PAPER_STEPS", "RESULTS_MD", "STUDY_JSON", "CONTINUED", "PAPER_PEAKS", "PAPER_HORIZONS", "STUDY_BUDGETS",
           "PEAK_TOLERANCE", "TARGET_LEVEL"]

RECIPES = ("quick", "paper")
"""quick: ``train --quick`` at its own budget; paper: the presets as the paper sets them."""
TRAJECTORIES = ("figure8", "circle", "hover")
STUDY_PRESETS = ("mono-mlp", "mod-mlp", "mono-emlp", "mod-emlp")
DEFAULT_PAPER_STEPS = 20_000
CRASH_EX_CM = 100.0
RESULTS_MD = "RESULTS.md"
STUDY_JSON = "study.json"
FIGURES = "figures"
CONTINUED = "-continued"
"""``OUT/<recipe>-continued``: the sweep of the cells continued to the paper's horizon (module docstring)."""

CLAIMS = (
    # (claim, better framework, worse framework): the paper's two claims, each within one factor
    ("EMLP beats MLP", "Mono-EMLP", "Mono-MLP"),
    ("EMLP beats MLP", "Mod-EMLP", "Mod-MLP"),
    ("Mod beats Mono", "Mod-MLP", "Mono-MLP"),
    ("Mod beats Mono", "Mod-EMLP", "Mono-EMLP"),
)
_RECIPE_TITLES = {"quick": "quick recipe (train --quick)", "paper": "paper's hyperparameters"}


def _steps_value(value, name: str, algos: tuple, need_all: bool):
    """An env-step budget: None, an int >= 1, or per algorithm ({algo: int}, or "td3=100000,ppo=270000")."""
    if value is None or (isinstance(value, int) and not isinstance(value, bool)):
        if value is not None and value < 1:
            raise SweepError(f"{name} must be an int >= 1 (env steps per run), got {value!r}")
        return value
    if isinstance(value, str):
        text = value.strip()
        if text.isdigit():
            return _steps_value(int(text), name, algos, need_all)
        pairs = [part.split("=", 1) for part in text.split(",") if part.strip()]
        if not pairs or any(len(pr) != 2 for pr in pairs):
            raise SweepError(f"{name} must be env steps (e.g. 100000) or per algorithm (e.g. td3=100000,ppo=270000), "
                             f"got {value!r}")
        try:
            value = {k.strip(): int(v) for k, v in pairs}
        except ValueError:
            raise SweepError(f"{name}: env steps must be ints, got {value!r}") from None
    if not isinstance(value, dict):
        raise SweepError(f"{name} must be env steps, a {{algo: env steps}} mapping or unset, got {value!r}")
    out = {}
    for algo, steps in value.items():
        if algo not in ALGOS:
            raise SweepError(f"{name}: unknown algorithm {algo!r}; choose from {list(ALGOS)}")
        if not (isinstance(steps, int) and not isinstance(steps, bool) and steps >= 1):
            raise SweepError(f"{name}: env steps of {algo} must be an int >= 1, got {steps!r}")
        out[algo] = steps
    missing = [a for a in algos if a not in out]
    if need_all and missing:
        raise SweepError(f"{name} has no budget for {', '.join(missing)}")
    return out


@dataclass(frozen=True)
class StudySpec:
    """The study to run.

    out: directory of the two sweeps (``OUT/quick``, ``OUT/paper``); results: where RESULTS.md,
    study.json and figures/ go; seeds: e.g. "0-4" or a list; paper_steps: env steps of every run
    with the paper's hyperparameters, one number or per algorithm ({"td3": 100_000, ...} or
    "td3=100000,sac=100000,ppo=270000"; :data:`STUDY_BUDGETS` are issue 24's); presets, algos: the
    grid (default: all four frameworks, all three algorithms); recipes: a subset of RECIPES;
    resamples: bootstrap resamples (>= 100); quick_steps: the quick recipe's budget, as paper_steps
    (None, or an algorithm left out: the recipe's own); overrides: ``KEY=VALUE`` applied to every run
    of both recipes (as ``sweep --set``); flight_duration: length of every flight test [s] (None: each
    trajectory's own, e.g. 27 s for the figure-eight); continue_to: the horizons to continue the cells
    that miss the paper's peak to ("paper": :data:`PAPER_HORIZONS`; {algo: env steps} or
    "td3=300000"; None: continue nothing; module docstring), continue_seeds: how many seeds of such a
    cell (the first of ``seeds``);
    backend/address/processes: as ``equirotor sweep``.
    """

    out: Path
    results: Path = Path("docs/results")
    seeds: object = "0-4"
    paper_steps: object = DEFAULT_PAPER_STEPS
    presets: tuple = STUDY_PRESETS
    algos: tuple = ALGOS
    recipes: tuple = RECIPES
    resamples: int = 10_000
    backend: str = "local"
    address: str | None = None
    processes: int | None = None
    quick_steps: object = None
    overrides: tuple = ()
    flight_duration: float | None = None
    continue_to: object = None
    continue_seeds: int = 3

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
        algos = tuple(a.strip() for a in self.algos.split(",") if a.strip()) if isinstance(self.algos, str) else \
            tuple(self.algos) if isinstance(self.algos, (list, tuple)) else self.algos
        put("algos", algos)
        if self.paper_steps is None:
            raise SweepError("paper_steps must be an int >= 1 (env steps per run) or per algorithm, got None")
        put("paper_steps", _steps_value(self.paper_steps, "paper_steps", algos, need_all=True))
        put("quick_steps", _steps_value(self.quick_steps, "quick_steps", algos, need_all=False))
        cont = self.continue_to
        mine = [a for a in ALGOS if isinstance(algos, tuple) and a in algos]
        if isinstance(cont, str) and cont.strip() == "paper":
            cont = {a: PAPER_HORIZONS[a] for a in mine}
        elif isinstance(cont, int) and not isinstance(cont, bool) and cont >= 1:
            cont = {a: cont for a in mine}
        put("continue_to", _steps_value(cont, "continue_to", algos, need_all=False))
        if not (isinstance(self.continue_seeds, int) and not isinstance(self.continue_seeds, bool)
                and self.continue_seeds >= 1):
            raise SweepError(f"continue_seeds must be an int >= 1, got {self.continue_seeds!r}")
        d = self.flight_duration
        if d is not None and not (isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d) and d > 0):
            raise SweepError(f"flight_duration must be a number of seconds > 0 or unset, got {d!r}")
        if not (isinstance(self.resamples, int) and not isinstance(self.resamples, bool) and self.resamples >= 100):
            raise SweepError(f"resamples must be an int >= 100, got {self.resamples!r}")
        for r in recipes:  # validates presets, seeds, algos and the rest exactly as a sweep would
            self.grids(r)

    def steps(self, recipe: str, algo: str) -> int | None:
        """Env steps of one algorithm's runs of ``recipe`` (None: the quick recipe's own budget)."""
        v = self.quick_steps if recipe == "quick" else self.paper_steps
        return v.get(algo) if isinstance(v, dict) else v

    def grids(self, recipe: str) -> list[GridSpec]:
        """The sweeps of one recipe: one per distinct budget (all in ``OUT/<recipe>``)."""
        if recipe not in RECIPES:
            raise SweepError(f"recipe must be one of {list(RECIPES)}, got {recipe!r}")
        algos = self.algos
        if isinstance(algos, (list, tuple)) and all(isinstance(a, str) for a in algos):
            by_steps: dict = {}
            for a in algos:
                by_steps.setdefault(self.steps(recipe, a), []).append(a)
            parts = [(tuple(a), s) for s, a in by_steps.items()]
        else:  # not a list of names: the grid says what is wrong with it
            parts = [(algos, None)]
        quick = recipe == "quick"
        return [GridSpec(presets=self.presets, algos=a, seeds=self.seeds, out=self.out / recipe, steps=s, quick=quick,
                         backend=self.backend, address=self.address, processes=self.processes,
                         overrides=tuple(self.overrides)) for a, s in parts]

    def grid(self, recipe: str) -> GridSpec:
        """The sweep of one recipe whose algorithms share one budget (otherwise see :meth:`grids`)."""
        grids = self.grids(recipe)
        if len(grids) != 1:
            raise SweepError(f"the {recipe} recipe has a budget per algorithm: {len(grids)} sweeps (use grids())")
        return grids[0]

    def continued_dir(self, recipe: str) -> Path:
        """``OUT/<recipe>-continued``: the cells of ``recipe`` continued to the paper's horizon."""
        return self.out / f"{recipe}{CONTINUED}"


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


# -- against the paper's Fig. 5 -----------------------------------------------------------------------
def cell_rows(stats, per_run=()) -> list[dict]:
    """The cells (algorithm x framework) against the paper's Fig. 5, in the paper's order.

    stats: [(RunGroup, CurveStats)] of the benchmark column (:func:`group_curve_stats`): each cell's
    mean over seeds of the EMA-smoothed curves is summarised by :func:`curve_summary` (peak, its
    step, the first step at :data:`TARGET_LEVEL` and at the paper's peak - :data:`PEAK_TOLERANCE`,
    the paper's peak and whether it is reached); per_run: the study's per-run dicts (framework,
    algo, total_steps, wall_s), for the budget and the timings. Adds: seeds, seeds_reached (seeds
    whose own smoothed curve reaches the paper's peak), total_steps, issue_budget
    (:data:`STUDY_BUDGETS`) and within_budget, wall_s_mean (mean run wall time over the timed
    seeds), core_s (their sum: each run trains on one core) and runs_timed."""
    order = {a: i for i, a in enumerate(ALGO_LABELS)}
    fw_order = {f: i for i, f in enumerate(FRAMEWORK_ORDER)}
    rows = []
    for g, s in sorted(stats, key=lambda gs: (order.get(gs[0].algo, 99), fw_order.get(gs[0].framework_label, 99),
                                              gs[0].framework_label)):
        fw, algo = g.framework_label, g.algo
        row = {"algo": algo, "framework": fw, "seeds": int(s.n), "interpolated": bool(s.interpolated)}
        row.update(curve_summary(s.steps, s.mean, algo, fw))
        per_seed = [peak_reached(float(np.nanmax(x)) if np.isfinite(x).any() else math.nan, algo, fw) for x in s.smoothed]
        row["seeds_reached"] = None if row["paper_peak"] is None else int(sum(bool(x) for x in per_seed))
        rs = [r for r in per_run if r["framework"] == fw and r["algo"] == algo]
        budgets = [int(r["total_steps"]) for r in rs if r.get("total_steps") is not None]
        row["total_steps"] = max(budgets) if budgets else row["last_step"]
        issue = STUDY_BUDGETS.get(algo)
        row["issue_budget"] = issue
        row["within_budget"] = None if issue is None or row["total_steps"] is None else bool(row["total_steps"] <= issue)
        walls = [float(r["wall_s"]) for r in rs if r.get("wall_s") is not None]
        row["wall_s_mean"] = float(np.mean(walls)) if walls else None
        row["core_s"] = float(sum(walls))
        row["runs_timed"] = len(walls)
        rows.append(row)
    return rows


def _k(n) -> str:
    """Env steps in thousands: 100000 -> "100k", 1200 -> "1.2k", 800 -> "800", None -> "–"."""
    if n is None:
        return "–"
    if n < 1000:
        return f"{int(n)}"
    return f"{n / 1000:.0f}k" if n % 1000 == 0 else f"{n / 1000:.1f}k"


def _hours(s) -> str:
    return "–" if s is None else f"{s / 3600:.2f} h" if s >= 360 else f"{s / 60:.1f} min"


def cells_table(cells: list, continued=()) -> str:
    """The Markdown table of :func:`cell_rows` (one recipe); ``continued``: the rows of its continued
    cells, each printed below its budget row as "<framework>, continued to <horizon>"."""
    lines = ["| algorithm | framework | seeds | env steps (issue's budget) | peak | at | to "
             f"{TARGET_LEVEL:g} | paper's peak (at) | reached | at paper's − {PEAK_TOLERANCE:g} | seeds reaching | "
             "wall per run | core time |", "|:--|:--|--:|--:|--:|--:|--:|--:|:--|--:|--:|--:|--:|"]
    cont = {(c["algo"], c["framework"]): c for c in continued}

    def line(c, label, continued=False):
        budget = _k(c["total_steps"]) + ("" if c["issue_budget"] is None or continued else f" (≤ {_k(c['issue_budget'])}"
                                          + ("" if c["within_budget"] else ": over") + ")")
        paper = "–" if c["paper_peak"] is None else f"{c['paper_peak']:.2f} (~{_k(c['paper_peak_step'])})"
        reached = {True: "yes", False: "**no**", None: "–"}[c["reached"]]
        peak = "–" if c["peak"] is None or not math.isfinite(c["peak"]) else f"{c['peak']:.3f}"
        seeds_r = "–" if c["seeds_reached"] is None else f"{c['seeds_reached']} of {c['seeds']}"
        wall = _minutes(c["wall_s_mean"]) if c["runs_timed"] else "–"
        core = _hours(c["core_s"]) if c["runs_timed"] else "–"
        return (f"| {ALGO_LABELS.get(c['algo'], c['algo'])} | {label} | {c['seeds']} | {budget} | {peak} | "
                f"{_k(c['peak_step'])} | {_k(c['steps_to_level']) if c['steps_to_level'] is not None else 'not reached'} | "
                f"{paper} | {reached} | {_k(c['steps_to_paper']) if c['steps_to_paper'] is not None else '–'} | "
                f"{seeds_r} | {wall} | {core} |")

    done = set()
    for c in cells:
        lines.append(line(c, c["framework"]))
        k = (c["algo"], c["framework"])
        if k in cont:
            lines.append(line(cont[k], f"{c['framework']}, continued to {_k(cont[k]['total_steps'])}", True))
            done.add(k)
    for k, c in cont.items():
        if k not in done:
            lines.append(line(c, f"{c['framework']}, continued to {_k(c['total_steps'])}", True))
    return "\n".join(lines)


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


def _run_walls(state) -> dict:
    """{run directory name: wall s} of a sweep's finished runs (None where not recorded)."""
    return {Path(r.dir).name: r.wall_s for r in state.runs.values() if r.status == "done"}


def _grid_names(spec: StudySpec, recipe: str) -> list:
    return [rs.name for g in spec.grids(recipe) for rs in g.runs()]


def _done_dirs(root: Path, state, names) -> list:
    return [root / r.dir for r in state.runs.values() if r.status == "done" and r.name in names and (root / r.dir).is_dir()]


def _recipe_data(spec: StudySpec, recipe: str, say) -> tuple:
    """Evaluate one recipe's finished runs: (data dict, curve stats, curve stats of the continued cells)."""
    root = spec.out / recipe
    if not is_sweep_dir(root):
        raise SweepError(f"{root} is not a sweep directory (no sweep.json): train the study first")
    state = load_sweep(root)
    grids = spec.grids(recipe)
    names = _grid_names(spec, recipe)
    dirs = _done_dirs(root, state, names)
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
    walls = _run_walls(state)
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
                            "preset": r.config.get("preset"), "total_steps": r.config.get("total_steps"),
                            "auc": auc, "best_benchmark": float(np.nanmax(c["benchmark"])),
                            "final_benchmark": float(c["benchmark"][-1]), "last_step": int(c.steps[-1]),
                            "wall_s": walls.get(r.path.name),
                            "figure8_ex_cm": None if crashed else ex, "figure8_crashed": crashed})
    claims = compare_claims(per_seed, [a for a in ALGO_LABELS if a in spec.algos], spec.resamples)
    tables = {}
    for traj, ev in evaluations.items():
        paper = traj == "figure8"
        notes = ev.notes(paper=paper, legend=False)  # what ± and "crashed" mean is said once in RESULTS.md
        md = "\n".join([f"**{ev.title()}**", "", ev.table("markdown", paper=paper), ""] + [f"- {n}" for n in notes])
        tables[traj] = {"markdown": md, "data": ev.to_dict(paper=paper)}
    continued, cont_stats = _continued_data(spec, recipe, names, per_run)
    data = {"recipe": recipe, "sweep_dir": str(root), "grids": [g.to_dict() for g in grids],
            "steps": {a: spec.steps(recipe, a) for a in spec.algos}, "timing": _sweep_timing(state, names),
            "config": runs[0].config if runs else {}, "per_run": per_run, "cells": cell_rows(stats, per_run),
            "continued": continued, "claims": claims, "tables": tables,
            "groups": {f"{fw}|{algo}": {"seeds": v["seeds"], "auc": v["auc"], "ex_cm": v["ex_cm"],
                                        "crashed": v["crashed"]} for (fw, algo), v in per_seed.items()}}
    return data, stats, cont_stats


def _continued_data(spec: StudySpec, recipe: str, names, budget_runs: list) -> tuple:
    """The continued cells of ``recipe`` where ``OUT/<recipe>-continued`` holds finished runs:
    (data dict or None, curve stats)."""
    root = spec.continued_dir(recipe)
    if not is_sweep_dir(root):
        return None, []
    state = load_sweep(root)
    dirs = _done_dirs(root, state, names)
    if not dirs:
        return None, []
    walls = _run_walls(state)
    budget_wall = {r["run"]: r["wall_s"] for r in budget_runs}
    groups = group_runs(find_runs(dirs))
    stats = group_curve_stats(groups, column="benchmark")
    per_run = []
    for g in groups:
        for r in g.runs:
            if not r.has_curve:
                continue
            c = r.curve()
            wall, before = walls.get(r.path.name), budget_wall.get(r.path.name)
            per_run.append({"run": r.path.name, "framework": g.framework_label, "algo": g.algo, "seed": r.seed,
                            "preset": r.config.get("preset"), "total_steps": r.config.get("total_steps"),
                            "best_benchmark": float(np.nanmax(c["benchmark"])), "last_step": int(c.steps[-1]),
                            "wall_s": wall, "budget_wall_s": before,
                            # the copied budget part was paid for by the budget run
                            "extra_wall_s": None if wall is None else max(0.0, wall - (before or 0.0))})
    cont_names = [r.name for r in state.runs.values() if r.name in names]
    data = {"sweep_dir": str(root), "timing": _sweep_timing(state, cont_names), "per_run": per_run,
            "cells": cell_rows(stats, per_run),
            "extra_core_s": float(sum(r["extra_wall_s"] for r in per_run if r["extra_wall_s"] is not None))}
    return data, stats


def _continue_cells(spec: StudySpec, recipe: str, progress: bool, stream, say) -> list:
    """Continue the cells of ``recipe`` that miss the paper's peak within their budget (module
    docstring); returns the continued sweeps' grids."""
    horizons = spec.continue_to or {}
    root = spec.out / recipe
    if not horizons or not is_sweep_dir(root):
        return []
    state = load_sweep(root)
    names = _grid_names(spec, recipe)
    dirs = _done_dirs(root, state, names)
    if not dirs:
        return []
    todo: dict = {}
    for g, s in group_curve_stats(group_runs(find_runs(dirs)), column="benchmark"):
        horizon = horizons.get(g.algo)
        budget = max(int(r.config.get("total_steps") or 0) for r in g.runs)
        if horizon is None or horizon <= budget:
            continue
        if peak_reached(curve_peak(s.steps, s.mean)[0], g.algo, g.framework_label) is False:
            todo.setdefault(g.algo, set()).add(g.runs[0].config.get("preset"))
    grids = []
    seeds = spec.grids(recipe)[0].seeds[:spec.continue_seeds]
    for algo, presets in todo.items():
        grid = GridSpec(presets=tuple(p for p in spec.presets if p in presets), algos=(algo,), seeds=seeds,
                        out=spec.continued_dir(recipe), steps=horizons[algo], quick=recipe == "quick",
                        backend=spec.backend, address=spec.address, processes=spec.processes,
                        overrides=tuple(spec.overrides))
        done = {r.name for r in state.runs.values() if r.status == "done"}
        for rs in grid.runs():
            src, dst = root / rs.name, grid.out / rs.name
            if not dst.exists() and rs.name in done and src.is_dir():
                # the budget run's directory: the continuation resumes from its last checkpoint
                shutil.copytree(src, dst)
        say(f"study {recipe}: continuing {', '.join(grid.presets)} ({ALGO_LABELS[algo]}) to {_k(horizons[algo])} "
            f"env steps on seeds {', '.join(map(str, seeds))} (they miss the paper's peak within the budget)")
        run_sweep(grid, progress=progress, stream=stream)
        grids.append(grid)
    return grids


def _draw_panel(ax, algo: str, stats: list, continued: list, title: str) -> list:
    """One panel like Fig. 5: the budget curves, the continued ones dashed from where the budget ends,
    the paper's peaks. Returns :func:`draw_paper_peaks`' markers."""
    mine = [(g, s) for g, s in stats if g.algo == algo]
    cont = [(g, s) for g, s in continued if g.algo == algo]
    draw_learning_curves(ax, mine, BAND_SIGMA, title=title, legend=not cont)
    if cont:
        ends = {g.framework_label: float(s.steps[-1]) for g, s in mine}
        draw_learning_curves(ax, cont, BAND_SIGMA, ls="--", start=ends, suffix=", continued")
        for leg in [ax.get_legend()] if ax.get_legend() is not None else []:
            for text in leg.get_texts():
                text.set_fontsize(7)
    ax.set_ylim(0.0, 1.0)
    right = max([float(s.steps[-1]) for _, s in mine + cont], default=None)
    shown = {g.framework_label for g, _ in mine + cont}
    return draw_paper_peaks(ax, PAPER_PEAKS.get(algo, {}), x_right=right, frameworks=shown)


_PEAKS_CAPTION = "stars: the paper's peaks (Fig. 5) where it reaches them (▶ at the right edge: later than this axis)"


def _algo_figure(algo: str, by_recipe: dict, continued: dict | None = None) -> Figure:
    recipes = [r for r in RECIPES if r in by_recipe]
    continued = continued or {}
    fig = Figure(figsize=(5.4 * len(recipes), 4.3), layout="constrained")
    axes = fig.subplots(1, len(recipes), sharey=True, squeeze=False)[0]
    for ax, recipe in zip(axes, recipes):
        _draw_panel(ax, algo, by_recipe[recipe], continued.get(recipe, []), f"{ALGO_LABELS[algo]}, {_RECIPE_TITLES[recipe]}")
    axes[0].set_ylabel("benchmark (definitions §8), in [0, 1]")
    fig.suptitle(textwrap.fill(f"{ALGO_LABELS[algo]}: " + smoothing_caption(EMA_WEIGHT, BAND_SIGMA) + "; "
                               + _PEAKS_CAPTION, int(12.5 * 5.4 * len(recipes))), fontsize=10)
    return fig


def _headline_figure(stats: list, algos, continued: list = (), title: str = "Quick recipe") -> Figure:
    algos = [a for a in FIG5_ALGO_ORDER if a in algos] + [a for a in algos if a not in FIG5_ALGO_ORDER]
    fig = Figure(figsize=(5.0 * len(algos), 4.0), layout="constrained")
    axes = fig.subplots(1, len(algos), sharey=True, squeeze=False)[0]
    for ax, algo in zip(axes, algos):
        _draw_panel(ax, algo, stats, list(continued), ALGO_LABELS[algo])
    axes[0].set_ylabel("benchmark, in [0, 1]")
    fig.suptitle(textwrap.fill(f"{title}: the four frameworks, " + smoothing_caption(EMA_WEIGHT, BAND_SIGMA) + "; "
                               + _PEAKS_CAPTION, int(12.5 * 5.0 * len(algos))), fontsize=10)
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


def _word(tally: dict) -> str:
    return "holds" if tally["supports"] == tally["n"] else "does not hold" if tally["supports"] == 0 else "holds in part"


def _tally_text(tally: dict) -> str:
    text = f"supported in {tally['supports']} of {tally['n']}"
    return text + (f", reversed in {tally['contradicts']}" if tally["contradicts"] else "")


def _why(tally: dict) -> str:
    """Why a claim is not (fully) supported: "(1 of 2 reversed, 1 inconclusive)"."""
    rest = tally["n"] - tally["supports"]
    if not rest:
        return ""
    parts = ([f"{tally['contradicts']} of {tally['n']} reversed"] if tally["contradicts"] else []) + \
        ([f"{rest - tally['contradicts']} of {tally['n']} inconclusive"] if rest - tally["contradicts"] else [])
    return " (" + ", ".join(parts) + ")"


def claim_verdicts(recipes: dict) -> list[dict]:
    """Each claim per recipe and algorithm, in words: {claim, recipe, algo, auc, ex_cm, verdict, text};
    auc and ex_cm tally the comparisons ({n, supports, contradicts}); verdict: "holds" (every
    comparison supports the claim in learning and in flight), "does not hold" (none supports it in
    either) or "holds in part"; text: the same, saying in which of the two it does not hold."""
    out = []
    for recipe, d in recipes.items():
        for claim in dict.fromkeys(c for c, _, _ in CLAIMS):
            for algo in ALGO_LABELS:
                rows = [r for r in d["claims"] if r["claim"] == claim and r["algo"] == algo]
                if not rows:
                    continue
                tally = {key: {"n": len(rows), "supports": sum(r[f"{key}_verdict"] == "supports" for r in rows),
                               "contradicts": sum(r[f"{key}_verdict"] == "contradicts" for r in rows)}
                         for key in ("auc", "ex")}
                learn, fly = _word(tally["auc"]), _word(tally["ex"])
                verdict = learn if learn == fly else "holds in part"
                bold = {"holds": "holds", "holds in part": "holds in part", "does not hold": "**does not hold**"}
                if learn == fly == "holds":
                    text = "holds in learning and in flight"
                else:
                    text = "; ".join(f"{bold[w]} in {where}{_why(tally[key])}"
                                     for w, where, key in ((learn, "learning", "auc"), (fly, "flight", "ex")))
                out.append({"claim": claim, "recipe": recipe, "algo": algo, "auc": tally["auc"], "ex_cm": tally["ex"],
                            "verdict": verdict, "text": text})
    return out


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


def _recipe_steps(d: dict, algo: str):
    """Env steps of one algorithm's runs of a recipe (its budget, or what the runs were trained to)."""
    if d["steps"].get(algo) is not None:
        return d["steps"][algo]
    got = [r["total_steps"] for r in d["per_run"] if r["algo"] == algo and r.get("total_steps") is not None]
    return max(got) if got else d["config"].get("total_steps")


def study_cost(recipes: dict) -> dict:
    """The grid's cost: per recipe the core time of its runs (the sum of their wall times) and of its
    continuations beyond the budget runs, and the total in core-hours."""
    out = {}
    for recipe, d in recipes.items():
        cont = d.get("continued") or {}
        out[recipe] = {"core_s": float(d["timing"]["run_wall_sum_s"]), "continued_core_s": float(cont.get("extra_core_s", 0.0))}
    total = sum(v["core_s"] + v["continued_core_s"] for v in out.values())
    return {"recipes": out, "core_s": total, "core_hours": total / 3600.0}


def _fig5_section(recipes: dict) -> list:
    """RESULTS.md's comparison with the paper's Fig. 5: a table per recipe and, in words, the cells
    that miss the paper's peak."""
    lines = ["## Against the paper's Fig. 5", "",
             "Per cell, of the mean over seeds of the EMA-smoothed (weight 0.85) benchmark curves: its *peak* and the "
             f"env steps of its first occurrence (*at*), the first env steps at which it is at or above {TARGET_LEVEL:g} "
             f"(*to {TARGET_LEVEL:g}*) and at or above the paper's peak − {PEAK_TOLERANCE:g}; the paper's peak read off "
             "its Fig. 5 (±0.03) and roughly where the paper reaches it. **Rule: a cell reaches the paper's peak when "
             f"its peak is at least the paper's peak − {PEAK_TOLERANCE:g}.** *Seeds reaching*: the seeds whose own "
             "smoothed curve does. The budget is checked against issue 24's (TD3 and SAC "
             f"≤ {_k(STUDY_BUDGETS['td3'])}, PPO ≤ {_k(STUDY_BUDGETS['ppo'])} env steps; the paper's horizons are "
             + ", ".join(f"{ALGO_LABELS[a]} {_k(PAPER_HORIZONS[a])}" for a in ALGO_LABELS) + "). *Wall per run*: the "
             "mean wall time of a seed's run; *core time*: the sum over the seeds (each run trains on one core); a "
             "continued row's are those of the whole continued run, its budget part included.", ""]
    for recipe, d in recipes.items():
        cont = (d.get("continued") or {}).get("cells", [])
        lines += [f"**{_RECIPE_TITLES[recipe]}**", "", cells_table(d["cells"], cont), ""]
        miss = [c for c in d["cells"] if c["reached"] is False]
        over = [c for c in d["cells"] if c["within_budget"] is False]
        if miss:
            text = "; ".join(f"{ALGO_LABELS.get(c['algo'], c['algo'])} {c['framework']} ({c['peak']:.3f} against "
                             f"{c['paper_peak']:.2f})" for c in miss)
            lines += [f"Not reaching the paper's peak within the budget ({len(miss)} of {len(d['cells'])} cells): "
                      f"{text}."]
            ck = {(c["algo"], c["framework"]): c for c in cont}
            later = [f"{ALGO_LABELS.get(a, a)} {f} reaches it when continued to {_k(c['total_steps'])} "
                     f"(at {_k(c['steps_to_paper'])}, peak {c['peak']:.3f})" if c["reached"] else
                     f"{ALGO_LABELS.get(a, a)} {f} does not even when continued to {_k(c['total_steps'])} (peak "
                     f"{c['peak']:.3f})" for (a, f), c in ck.items() if c["reached"] is not None]
            if later:
                lines += ["", "Continued: " + "; ".join(later) + "."]
        elif d["cells"]:
            lines += [f"Every cell reaches the paper's peak within its budget ({len(d['cells'])} cells)."]
        if over:
            lines += ["", "Over issue 24's budget: " + ", ".join(
                f"{ALGO_LABELS.get(c['algo'], c['algo'])} {c['framework']} ({_k(c['total_steps'])})" for c in over) + "."]
        lines += [""]
    return lines


def _results_markdown(spec: StudySpec, recipes: dict, figures: list, timings: dict, command: str, cost: dict) -> str:
    rel = lambda p: Path(p).relative_to(spec.results).as_posix()  # noqa: E731
    lines = ["# The paper's study, reproduced in this simulator", "",
             "Generated by `equirotor study` (equirotor.sweep.study); do not edit by hand. Every number below is "
             "in `study.json` beside this file.", ""]
    lines += ["## What was run", ""]
    for recipe, d in recipes.items():
        g, t = d["grids"][0], d["timing"]
        algos = [a for gr in d["grids"] for a in gr["algos"]]
        steps = ", ".join(f"{ALGO_LABELS.get(a, a)} {_k(_recipe_steps(d, a))}" for a in algos)
        lines.append(f"- **{_RECIPE_TITLES[recipe]}** (`{d['sweep_dir']}`): {', '.join(g['presets'])} x "
                     f"{', '.join(algos)} x seeds {', '.join(map(str, g['seeds']))}, env steps per run: {steps}; "
                     f"{t['runs_done']} of {t['runs']} runs finished"
                     + (f" (not finished: {', '.join(t['missing'])})" if t["missing"] else "")
                     + ". Training wall time: the runs took "
                     f"{_minutes(t['run_wall_sum_s'])} in sum, {_minutes(t['span_s'])} from the first start to the "
                     f"last finish.")
        k = d.get("continued")
        if k:
            cells = ", ".join(f"{c['framework']} ({ALGO_LABELS.get(c['algo'], c['algo'])}, {c['seeds']} "
                              f"seed{'s' if c['seeds'] != 1 else ''} to "
                              f"{_k(c['total_steps'])})" for c in k["cells"])
            lines.append(f"  - continued past the budget (`{k['sweep_dir']}`), the cells that miss the paper's peak "
                         f"within it: {cells}; {k['timing']['runs_done']} runs finished, "
                         f"{_minutes(k['extra_core_s'])} of run time beyond their budget runs.")
    c = next(iter(recipes.values()))["config"]
    stamps = [d["timing"] for d in recipes.values() if d["timing"]["first_start"]]
    if len(stamps) > 1:
        first = min((t["first_start"] for t in stamps), key=_dt.datetime.fromisoformat)
        last = max((t["last_finish"] for t in stamps), key=_dt.datetime.fromisoformat)
        total = sum(d["timing"]["run_wall_sum_s"] for d in recipes.values())
        lines.append(f"- All training, both recipes: {_minutes(total)} of run time in sum, "
                     f"{_minutes(_span(first, last))} of wall time from the first start to the last finish "
                     f"({_machine()}, one run per core).")
    small = f" = {_minutes(cost['core_s'])}" if cost["core_hours"] < 0.1 else ""
    lines.append(f"- **The grid's cost: {cost['core_hours']:.2f} core-hours{small}** (the sum of every run's wall time, each run "
                 "training on one core: " + ", ".join(f"{r} recipe {cost['recipes'][r]['core_s'] / 3600:.2f}"
                                                     + (f" + {cost['recipes'][r]['continued_core_s'] / 3600:.2f} continued"
                                                        if cost['recipes'][r]['continued_core_s'] else "")
                                                     for r in cost["recipes"]) + ").")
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
        if p.suffix == ".png" and p.stem == "headline":
            lines += [f"![{p.stem}]({rel(p)})", "", "Above: the quick recipe, a panel per algorithm in the order of the "
                      "paper's Fig. 5; below: one figure per algorithm, a panel per recipe.", ""]
    for p in figures:
        if p.suffix == ".png" and p.stem != "headline":
            lines += [f"![{p.stem}]({rel(p)})", ""]
    lines += [f"Benchmark against env steps (vehicle-steps). {smoothing_caption(EMA_WEIGHT, BAND_SIGMA)}. "
              "Each framework's peak in the paper's Fig. 5 is marked in its colour: a dashed line at the peak and a "
              "star where the paper reaches it (a triangle at the right edge when that is beyond the axis). Dashed "
              "curves: cells continued past their budget, from where the budget ends. SVG versions beside the PNGs.", ""]
    lines += _fig5_section(recipes)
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
    verdicts = claim_verdicts(recipes)
    if verdicts:
        lines += ["Per algorithm (a claim *holds* where every comparison of the pair supports it, *does not hold* "
                  "where none does):", "",
                  "| claim | recipe | algorithm | learning (AUC) | flying (figure-eight e_x) | verdict |",
                  "|:--|:--|:--|:--|:--|:--|"]
        for v in verdicts:
            lines.append(f"| {v['claim']} | {v['recipe']} | {ALGO_LABELS.get(v['algo'], v['algo'])} | {_tally_text(v['auc'])} | "
                         f"{_tally_text(v['ex_cm'])} | {v['text']} |")
        lines += [""]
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
            for grid in spec.grids(recipe):
                run_sweep(grid, progress=progress, stream=stream)
        for recipe in spec.recipes:  # after every budget sweep: continuing is the least urgent
            _continue_cells(spec, recipe, progress, stream, say)
    t_train = time.perf_counter() - t0
    recipes, stats, continued = {}, {}, {}
    for recipe in spec.recipes:
        recipes[recipe], stats[recipe], continued[recipe] = _recipe_data(spec, recipe, say)
    fig_dir = spec.results / FIGURES
    figures = []
    algos = [a for a in ALGO_LABELS if a in spec.algos]
    for algo in algos:
        if any(g.algo == algo for s in stats.values() for g, _ in s):
            figures += save_figure(_algo_figure(algo, stats, continued), fig_dir / f"curves_{algo}")
    head_recipe = "quick" if "quick" in stats else next(iter(stats))
    head = stats[head_recipe]
    figures += save_figure(_headline_figure(head, [a for a in algos if any(g.algo == a for g, _ in head)],
                                            continued[head_recipe], title=_RECIPE_TITLES[head_recipe].capitalize()),
                           fig_dir / "headline")
    t_total = time.perf_counter() - t0
    timings = {"train_s": t_train, "evaluate_and_write_s": t_total - t_train, "total_s": t_total}
    timings["text"] = (f"{t_train / 60:.1f} min training, {(t_total - t_train) / 60:.1f} min flying the policies "
                       f"and writing the results ({_machine()})")
    cost = study_cost(recipes)
    data = {"format": "equirotor-study", "version": 2, "command": command,
            "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "spec": {"out": str(spec.out), "results": str(spec.results), "seeds": list(spec.grids(spec.recipes[0])[0].seeds),
                     "paper_steps": spec.paper_steps, "quick_steps": spec.quick_steps, "presets": list(spec.presets),
                     "algos": list(spec.algos), "recipes": list(spec.recipes), "resamples": spec.resamples,
                     "overrides": list(spec.overrides), "continue_to": spec.continue_to,
                     "continue_seeds": spec.continue_seeds},
            "paper": {"peaks": PAPER_PEAKS, "horizons": PAPER_HORIZONS, "budgets": STUDY_BUDGETS,
                      "tolerance": PEAK_TOLERANCE, "level": TARGET_LEVEL,
                      "rule": f"a cell reaches the paper's peak when its peak >= the paper's peak - {PEAK_TOLERANCE:g}"},
            "crash_ex_cm": CRASH_EX_CM, "timings": timings, "cost": cost, "verdicts": claim_verdicts(recipes),
            "recipes": recipes}
    _atomic_text(spec.results / STUDY_JSON, json.dumps(_clean(data), indent=1, allow_nan=False) + "\n")
    _atomic_text(spec.results / RESULTS_MD, _results_markdown(spec, recipes, figures, timings, command, cost))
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
