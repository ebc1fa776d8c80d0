"""The study's statistics: learning-curve areas, bootstrap intervals of the paper's two claims, the
cells against the paper's Fig. 5, the verdicts and the grid's cost (:mod:`equirotor.sweep.study`
says what each number means; :mod:`equirotor.sweep.study_report` writes them up)."""
from __future__ import annotations

import datetime as _dt
import math

import numpy as np

from ..evaluation.curves import STUDY_BUDGETS, curve_summary, peak_reached
from ..evaluation.runs import ALGO_LABELS, FRAMEWORK_ORDER

CRASH_EX_CM = 100.0
"""Figure-eight e_x [cm] a crashed flight counts as in the claims (it left the 1 m envelope)."""

CLAIMS = (
    # (claim, better framework, worse framework): the paper's two claims, each within one factor
    ("EMLP beats MLP", "Mono-EMLP", "Mono-MLP"),
    ("EMLP beats MLP", "Mod-EMLP", "Mod-MLP"),
    ("Mod beats Mono", "Mod-MLP", "Mono-MLP"),
    ("Mod beats Mono", "Mod-EMLP", "Mono-EMLP"),
)


def span_s(first, last):
    """Seconds from ``first`` to ``last`` (ISO timestamps; None when either is missing)."""
    if first is None or last is None:
        return None
    return (_dt.datetime.fromisoformat(last) - _dt.datetime.fromisoformat(first)).total_seconds()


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


def _word(tally: dict) -> str:
    return "holds" if tally["supports"] == tally["n"] else "does not hold" if tally["supports"] == 0 else "holds in part"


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


def study_cost(recipes: dict) -> dict:
    """The grid's cost: per recipe the core time of its runs (the sum of their wall times) and of its
    continuations beyond the budget runs, and the total in core-hours."""
    out = {}
    for recipe, d in recipes.items():
        cont = d.get("continued") or {}
        out[recipe] = {"core_s": float(d["timing"]["run_wall_sum_s"]), "continued_core_s": float(cont.get("extra_core_s", 0.0))}
    total = sum(v["core_s"] + v["continued_core_s"] for v in out.values())
    return {"recipes": out, "core_s": total, "core_hours": total / 3600.0}
