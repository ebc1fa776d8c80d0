"""Learning curves: the paper's Fig. 5 as numbers, and what a curve is compared with it by.

The evaluation behind the curves (definitions §8) lives with the trainer, in
:mod:`equirotor.algos.benchmark`, and is re-exported here for older imports; the eval.csv columns are
the run directory's (:data:`equirotor.rundir.EVAL_CSV_COLUMNS`).

The paper's numbers, the one source every reader uses (the study's tables and figures):

* :data:`PAPER_PEAKS`: {algo: {framework: (peak, env steps at the peak)}}, read off the paper's Fig. 5
  (the mean over 10 seeds of the EMA-smoothed, weight 0.85, evaluation return divided by the 1000
  steps of its episode, i.e. the benchmark in [0, 1]). The peaks are read to about +-0.03 (the
  figure's resolution), the steps only roughly (where each curve levels off at its peak).
* :data:`PAPER_HORIZONS`: the env steps of the paper's runs (the x axes of Fig. 5).
* :data:`STUDY_BUDGETS`: the budgets issue 24 gives a reproduction, a third of the paper's horizons
  (PPO: 270k, rounded up from 267k).
* :data:`PEAK_TOLERANCE`: a curve *reaches* the paper's peak when its peak is at least the paper's
  peak minus 0.03 (:func:`peak_reached`); :data:`TARGET_LEVEL` the benchmark whose first crossing
  :func:`curve_summary` also reports.
"""
from __future__ import annotations

import math

import numpy as np

from ..algos.benchmark import BenchmarkResult, evaluate_benchmark, make_eval_env, random_policy
from ..rundir.files import EVAL_CSV_COLUMNS

__all__ = ["BenchmarkResult", "evaluate_benchmark", "make_eval_env", "random_policy", "EVAL_CSV_COLUMNS",
           "PAPER_PEAKS", "PAPER_HORIZONS", "STUDY_BUDGETS", "PEAK_TOLERANCE", "TARGET_LEVEL", "FIG5_ALGO_ORDER",
           "curve_peak", "steps_to_level", "paper_peak", "peak_reached", "curve_summary"]

PAPER_HORIZONS = {"td3": 300_000, "sac": 300_000, "ppo": 800_000}
"""Env steps of the paper's runs per algorithm (Fig. 5's x axes)."""

PAPER_PEAKS = {
    "td3": {"Mono-MLP": (0.72, 200_000), "Mod-MLP": (0.85, 90_000), "Mono-EMLP": (0.87, 140_000),
            "Mod-EMLP": (0.93, 80_000)},
    "sac": {"Mono-MLP": (0.62, 250_000), "Mod-MLP": (0.80, 100_000), "Mono-EMLP": (0.82, 200_000),
            "Mod-EMLP": (0.95, 200_000)},
    "ppo": {"Mono-MLP": (0.71, 580_000), "Mod-MLP": (0.88, 350_000), "Mono-EMLP": (0.89, 400_000),
            "Mod-EMLP": (0.93, 220_000)},
}
"""{algo: {framework: (peak benchmark, env steps where it is reached)}}, read off the paper's Fig. 5."""

STUDY_BUDGETS = {"td3": 100_000, "sac": 100_000, "ppo": 270_000}
"""Issue 24's budgets per run [env steps]: at most a third of :data:`PAPER_HORIZONS`."""

PEAK_TOLERANCE = 0.03
"""How far below the paper's peak a peak still counts as reaching it (Fig. 5 read to +-0.03)."""

TARGET_LEVEL = 0.9
"""The benchmark whose first crossing :func:`curve_summary` reports (the quick recipe's target)."""

FIG5_ALGO_ORDER = ("ppo", "td3", "sac")
"""The panels of Fig. 5, left to right."""


def _finite(steps, values) -> tuple:
    s = np.asarray(steps, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if s.shape != v.shape or s.ndim != 1:
        raise ValueError(f"steps and values must be 1-D of one length, got {s.shape} and {v.shape}")
    keep = np.isfinite(v)
    return s[keep], v[keep]


def curve_peak(steps, values) -> tuple:
    """(highest value, env step of its first occurrence) of a curve; (nan, None) without a finite value."""
    s, v = _finite(steps, values)
    if not len(v):
        return math.nan, None
    k = int(np.argmax(v))
    return float(v[k]), int(s[k])


def steps_to_level(steps, values, level: float) -> int | None:
    """The first env step at which the curve is at or above ``level``; None where it never is."""
    s, v = _finite(steps, values)
    hit = np.nonzero(v >= level)[0]
    return int(s[hit[0]]) if len(hit) else None


def paper_peak(algo: str, framework: str) -> tuple | None:
    """(peak, env steps) of :data:`PAPER_PEAKS`, None for a cell the paper does not have."""
    return PAPER_PEAKS.get(algo, {}).get(framework)


def _threshold(peak: float, tolerance: float) -> float:
    return round(peak - tolerance, 9)  # 0.93 - 0.03 is 0.9000000000000001 in floating point


def peak_reached(peak: float, algo: str, framework: str, tolerance: float = PEAK_TOLERANCE) -> bool | None:
    """Whether ``peak`` reaches the paper's: peak >= paper's peak - ``tolerance``; None where the paper
    has no such cell or ``peak`` is not a number."""
    p = paper_peak(algo, framework)
    if p is None or peak is None or not math.isfinite(peak):
        return None
    return bool(peak >= _threshold(p[0], tolerance))


def curve_summary(steps, values, algo: str, framework: str, level: float = TARGET_LEVEL,
                  tolerance: float = PEAK_TOLERANCE) -> dict:
    """One learning curve (the study passes the mean over seeds of the EMA-smoothed curves) against
    the paper's Fig. 5: peak and the env step of its first occurrence, the first step at ``level`` and
    at the paper's peak - ``tolerance`` (None where never), the paper's peak and its step, whether it
    is reached (:func:`peak_reached`) and the curve's last step."""
    peak, at = curve_peak(steps, values)
    p = paper_peak(algo, framework)
    s, _ = _finite(steps, values)
    return {"peak": peak, "peak_step": at, "level": float(level), "steps_to_level": steps_to_level(steps, values, level),
            "paper_peak": None if p is None else p[0], "paper_peak_step": None if p is None else p[1],
            "tolerance": float(tolerance), "reached": peak_reached(peak, algo, framework, tolerance),
            "steps_to_paper": None if p is None else steps_to_level(steps, values, _threshold(p[0], tolerance)),
            "last_step": int(s[-1]) if len(s) else None}
