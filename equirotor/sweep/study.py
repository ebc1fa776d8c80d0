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
to 300k") in the table against Fig. 5, its kept policies (the benchmark peak over the whole continued
run) fly the figure-eight in a table of their own, and its extra core time counts in the grid's
cost. Continued runs are not in the claims: those compare the budget runs.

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
    curve_peak, peak_reached
from ..evaluation.plots import BAND_SIGMA, EMA_WEIGHT, draw_learning_curves, draw_paper_peaks, group_curve_stats, \
    save_figure, smoothing_caption
from ..evaluation.runs import ALGO_LABELS, find_runs, group_runs
from .grid import GridSpec, SweepError
from .runner import run_sweep
from .state import is_sweep_dir, load_sweep
from .study_report import RECIPE_TITLES, cells_table, machine_text, results_markdown, steps_text, summary_table
from .study_stats import CLAIMS, CRASH_EX_CM, bootstrap_difference, cell_rows, claim_verdicts, compare_claims, curve_auc, \
    span_s, study_cost

__all__ = ["StudySpec", "StudyResult", "run_study", "curve_auc", "bootstrap_difference", "compare_claims", "summary_table",
           "cell_rows", "cells_table", "claim_verdicts", "study_cost", "RECIPES", "TRAJECTORIES", "CLAIMS", "CRASH_EX_CM",
           "DEFAULT_PAPER_STEPS", "RESULTS_MD", "STUDY_JSON", "CONTINUED", "PAPER_PEAKS", "PAPER_HORIZONS", "STUDY_BUDGETS",
           "PEAK_TOLERANCE", "TARGET_LEVEL"]

RECIPES = ("quick", "paper")
"""quick: ``train --quick`` at its own budget; paper: the presets as the paper sets them."""
TRAJECTORIES = ("figure8", "circle", "hover")
STUDY_PRESETS = ("mono-mlp", "mod-mlp", "mono-emlp", "mod-emlp")
DEFAULT_PAPER_STEPS = 20_000
RESULTS_MD = "RESULTS.md"
STUDY_JSON = "study.json"
FIGURES = "figures"
CONTINUED = "-continued"
"""``OUT/<recipe>-continued``: the sweep of the cells continued to the paper's horizon (module docstring)."""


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
            "first_start": first, "last_finish": last, "span_s": span_s(first, last)}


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
        tables[traj] = _flight_table(ev, paper)
    continued, cont_stats = _continued_data(spec, recipe, names, per_run, say)
    data = {"recipe": recipe, "sweep_dir": str(root), "grids": [g.to_dict() for g in grids],
            "steps": {a: spec.steps(recipe, a) for a in spec.algos}, "timing": _sweep_timing(state, names),
            "config": runs[0].config if runs else {}, "per_run": per_run, "cells": cell_rows(stats, per_run),
            "continued": continued, "claims": claims, "tables": tables,
            "groups": {f"{fw}|{algo}": {"seeds": v["seeds"], "auc": v["auc"], "ex_cm": v["ex_cm"],
                                        "crashed": v["crashed"]} for (fw, algo), v in per_seed.items()}}
    return data, stats, cont_stats


def _flight_table(ev, paper: bool) -> dict:
    """One flight test for RESULTS.md and study.json: {"markdown", "data"} (``paper``: with the paper's rows)."""
    notes = ev.notes(paper=paper, legend=False)  # what ± and "crashed" mean is said once in RESULTS.md
    md = "\n".join([f"**{ev.title()}**", "", ev.table("markdown", paper=paper), ""] + [f"- {n}" for n in notes])
    return {"markdown": md, "data": ev.to_dict(paper=paper)}


def _continued_data(spec: StudySpec, recipe: str, names, budget_runs: list, say) -> tuple:
    """The continued cells of ``recipe`` where ``OUT/<recipe>-continued`` holds finished runs, their
    kept policies flown on the figure-eight: (data dict or None, curve stats)."""
    root = spec.continued_dir(recipe)
    if not is_sweep_dir(root):
        return None, []
    state = load_sweep(root)
    dirs = _done_dirs(root, state, names)
    if not dirs:
        return None, []
    walls = _run_walls(state)
    budget_wall = {r["run"]: r["wall_s"] for r in budget_runs}
    runs = find_runs(dirs)
    groups = group_runs(runs)
    stats = group_curve_stats(groups, column="benchmark")
    say(f"study {recipe}: flying {len(runs)} kept policies of the continued cells on figure8")
    # the kept policy of a continued run is its benchmark peak over the whole run: does the cell,
    # once it reaches the paper's peak, also fly?
    ev = evaluate_runs(runs, trajectory="figure8", duration=spec.flight_duration)
    ev.save(root / "eval", paper=True)
    fig8 = {f.run.path.resolve(): f for row in ev.policy_rows() for f in row.flights}
    per_run = []
    for g in groups:
        for r in g.runs:
            if not r.has_curve:
                continue
            c = r.curve()
            wall, before = walls.get(r.path.name), budget_wall.get(r.path.name)
            flight = fig8.get(r.path.resolve())
            crashed = flight is None or not flight.counted
            per_run.append({"run": r.path.name, "framework": g.framework_label, "algo": g.algo, "seed": r.seed,
                            "preset": r.config.get("preset"), "total_steps": r.config.get("total_steps"),
                            "best_benchmark": float(np.nanmax(c["benchmark"])), "last_step": int(c.steps[-1]),
                            "wall_s": wall, "budget_wall_s": before,
                            "figure8_ex_cm": None if crashed else float(flight.metrics["ex_axis_rmse_cm"]),
                            "figure8_crashed": crashed,
                            # the copied budget part was paid for by the budget run
                            "extra_wall_s": None if wall is None else max(0.0, wall - (before or 0.0))})
    cont_names = [r.name for r in state.runs.values() if r.name in names]
    data = {"sweep_dir": str(root), "timing": _sweep_timing(state, cont_names), "per_run": per_run,
            "cells": cell_rows(stats, per_run), "figure8": _flight_table(ev, True),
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
        say(f"study {recipe}: continuing {', '.join(grid.presets)} ({ALGO_LABELS[algo]}) to {steps_text(horizons[algo])} "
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
        _draw_panel(ax, algo, by_recipe[recipe], continued.get(recipe, []), f"{ALGO_LABELS[algo]}, {RECIPE_TITLES[recipe]}")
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
                                            continued[head_recipe], title=RECIPE_TITLES[head_recipe].capitalize()),
                           fig_dir / "headline")
    t_total = time.perf_counter() - t0
    timings = {"train_s": t_train, "evaluate_and_write_s": t_total - t_train, "total_s": t_total}
    timings["text"] = (f"{t_train / 60:.1f} min training, {(t_total - t_train) / 60:.1f} min flying the policies "
                       f"and writing the results ({machine_text()})")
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
    _atomic_text(spec.results / RESULTS_MD, results_markdown(spec, recipes, figures, timings, command, cost))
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
