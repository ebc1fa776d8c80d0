"""RESULTS.md's text: the tables and sentences of the study (:mod:`equirotor.sweep.study` gathers the
numbers and writes the file; this module only renders them)."""
from __future__ import annotations

import datetime as _dt
import math
import os
from pathlib import Path

import numpy as np

from ..evaluation.curves import PAPER_HORIZONS, PEAK_TOLERANCE, STUDY_BUDGETS, TARGET_LEVEL
from ..evaluation.metrics import PAPER_SIM_ROWS
from ..evaluation.plots import BAND_SIGMA, EMA_WEIGHT, smoothing_caption
from ..evaluation.runs import ALGO_LABELS, FRAMEWORK_ORDER
from .study_stats import CLAIMS, CRASH_EX_CM, claim_verdicts, span_s

RECIPE_TITLES = {"quick": "quick recipe (train --quick)", "paper": "paper's hyperparameters"}


def steps_text(n) -> str:
    """Env steps in thousands: 100000 -> "100k", 638016 -> "638k", 1200 -> "1.2k", 800 -> "800", None -> "–"
    (a rollout of 32 vehicles ends 16 steps past a round number: whole thousands from 10k on)."""
    if n is None:
        return "–"
    if n < 1000:
        return f"{int(n)}"
    return f"{n / 1000:.0f}k" if n % 1000 == 0 or n >= 10_000 else f"{n / 1000:.1f}k"


def _hours(s) -> str:
    return "–" if s is None else f"{s / 3600:.2f} h" if s >= 360 else f"{s / 60:.1f} min"


def _minutes(s) -> str:
    return "?" if s is None else f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min"


def _fmt_ci(t, fmt="{:+.3f}") -> str:
    d, lo, hi = t
    if not math.isfinite(lo):
        return fmt.format(d) + " (no interval: one seed)"
    return f"{fmt.format(d)} [{fmt.format(lo)}, {fmt.format(hi)}]"


def cells_table(cells: list, continued=()) -> str:
    """The Markdown table of :func:`cell_rows` (one recipe); ``continued``: the rows of its continued
    cells, each printed below its budget row as "<framework>, continued to <horizon>"."""
    lines = ["| algorithm | framework | seeds | env steps (issue's budget) | peak | at | to "
             f"{TARGET_LEVEL:g} | paper's peak (at) | reached | at paper's − {PEAK_TOLERANCE:g} | seeds reaching | "
             "wall per run | core time |", "|:--|:--|--:|--:|--:|--:|--:|--:|:--|--:|--:|--:|--:|"]
    cont = {(c["algo"], c["framework"]): c for c in continued}

    def line(c, label, continued=False):
        over = "" if c["within_budget"] else ": over"
        budget = steps_text(c["total_steps"]) + (
            "" if c["issue_budget"] is None or continued else f" (≤ {steps_text(c['issue_budget'])}{over})")
        paper = "–" if c["paper_peak"] is None else f"{c['paper_peak']:.2f} (~{steps_text(c['paper_peak_step'])})"
        reached = {True: "yes", False: "**no**", None: "–"}[c["reached"]]
        peak = "–" if c["peak"] is None or not math.isfinite(c["peak"]) else f"{c['peak']:.3f}"
        seeds_r = "–" if c["seeds_reached"] is None else f"{c['seeds_reached']} of {c['seeds']}"
        wall = _minutes(c["wall_s_mean"]) if c["runs_timed"] else "–"
        core = _hours(c["core_s"]) if c["runs_timed"] else "–"
        return (f"| {ALGO_LABELS.get(c['algo'], c['algo'])} | {label} | {c['seeds']} | {budget} | {peak} | "
                f"{steps_text(c['peak_step'])} | {'not reached' if c['steps_to_level'] is None else steps_text(c['steps_to_level'])} | "
                f"{paper} | {reached} | {steps_text(c['steps_to_paper'])} | "
                f"{seeds_r} | {wall} | {core} |")

    done = set()
    for c in cells:
        lines.append(line(c, c["framework"]))
        k = (c["algo"], c["framework"])
        if k in cont:
            lines.append(line(cont[k], f"{c['framework']}, continued to {steps_text(cont[k]['total_steps'])}", True))
            done.add(k)
    for k, c in cont.items():
        if k not in done:
            lines.append(line(c, f"{c['framework']}, continued to {steps_text(c['total_steps'])}", True))
    return "\n".join(lines)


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


def _tally_text(tally: dict) -> str:
    text = f"supported in {tally['supports']} of {tally['n']}"
    return text + (f", reversed in {tally['contradicts']}" if tally["contradicts"] else "")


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


def _flown_text(runs: list) -> str:
    """", its kept policies on the figure-eight: 2 of 3 crash, e_x 15.96 cm (seed 2)" for the per-run
    dicts of one continued cell ("" when none was flown)."""
    runs = [r for r in runs if "figure8_crashed" in r]
    if not runs:
        return ""
    crashed = sum(bool(r["figure8_crashed"]) for r in runs)
    ok = sorted((r["seed"], r["figure8_ex_cm"]) for r in runs if not r["figure8_crashed"])
    flew = ", ".join(f"{ex:.2f} cm (seed {s})" for s, ex in ok)
    return (f"; its kept policies on the figure-eight: {crashed} of {len(runs)} crash"
            + (f", e_x {flew}" if flew else ""))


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
             f"≤ {steps_text(STUDY_BUDGETS['td3'])}, PPO ≤ {steps_text(STUDY_BUDGETS['ppo'])} env steps; the paper's horizons are "
             + ", ".join(f"{ALGO_LABELS[a]} {steps_text(PAPER_HORIZONS[a])}" for a in ALGO_LABELS) + "). *Wall per run*: the "
             "mean wall time of a seed's run; *core time*: the sum over the seeds (each run trains on one core); a "
             "continued row's are those of the whole continued run, its budget part included.", ""]
    for recipe, d in recipes.items():
        cont = (d.get("continued") or {}).get("cells", [])
        lines += [f"**{RECIPE_TITLES[recipe]}**", "", cells_table(d["cells"], cont), ""]
        miss = [c for c in d["cells"] if c["reached"] is False]
        over = [c for c in d["cells"] if c["within_budget"] is False]
        if miss:
            text = "; ".join(f"{ALGO_LABELS.get(c['algo'], c['algo'])} {c['framework']} ({c['peak']:.3f} against "
                             f"{c['paper_peak']:.2f})" for c in miss)
            lines += [f"Not reaching the paper's peak within the budget ({len(miss)} of {len(d['cells'])} cells): "
                      f"{text}."]
            ck = {(c["algo"], c["framework"]): c for c in cont}
            flown = (d.get("continued") or {}).get("per_run", [])
            later = [(f"{ALGO_LABELS.get(a, a)} {f} reaches it when continued to {steps_text(c['total_steps'])} "
                      f"(at {steps_text(c['steps_to_paper'])}, peak {c['peak']:.3f})" if c["reached"] else
                      f"{ALGO_LABELS.get(a, a)} {f} does not even when continued to {steps_text(c['total_steps'])} (peak "
                      f"{c['peak']:.3f})") + _flown_text([r for r in flown if r["algo"] == a and r["framework"] == f])
                     for (a, f), c in ck.items() if c["reached"] is not None]
            if later:
                lines += ["", "Continued: " + "; ".join(later) + "."]
        elif d["cells"]:
            lines += [f"Every cell reaches the paper's peak within its budget ({len(d['cells'])} cells)."]
        if over:
            lines += ["", "Over issue 24's budget: " + ", ".join(
                f"{ALGO_LABELS.get(c['algo'], c['algo'])} {c['framework']} ({steps_text(c['total_steps'])})" for c in over) + "."]
        lines += [""]
    return lines


def results_markdown(spec, recipes: dict, figures: list, timings: dict, command: str, cost: dict) -> str:
    """RESULTS.md: ``spec`` the :class:`~equirotor.sweep.study.StudySpec`, ``recipes`` study.json's per-recipe
    data, ``figures`` the figure paths, ``timings`` / ``cost`` the invocation's and the grid's."""
    rel = lambda p: Path(p).relative_to(spec.results).as_posix()  # noqa: E731
    lines = ["# The paper's study, reproduced in this simulator", "",
             "Generated by `equirotor study` (equirotor.sweep.study); do not edit by hand. Every number below is "
             "in `study.json` beside this file.", ""]
    lines += ["## What was run", ""]
    for recipe, d in recipes.items():
        g, t = d["grids"][0], d["timing"]
        algos = [a for gr in d["grids"] for a in gr["algos"]]
        steps = ", ".join(f"{ALGO_LABELS.get(a, a)} {steps_text(_recipe_steps(d, a))}" for a in algos)
        lines.append(f"- **{RECIPE_TITLES[recipe]}** (`{d['sweep_dir']}`): {', '.join(g['presets'])} x "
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
                              f"{steps_text(c['total_steps'])})" for c in k["cells"])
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
                     f"{_minutes(span_s(first, last))} of wall time from the first start to the last finish "
                     f"({machine_text()}, one run per core).")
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
        lines += [f"**{RECIPE_TITLES[recipe]}**", "", summary_table({"recipes": recipes}, recipe), ""]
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
        for traj, table in d["tables"].items():
            md = table["markdown"]
            lines += [f"### {traj}, {RECIPE_TITLES[recipe]}", "", md.strip(), ""]
        k = (d.get("continued") or {}).get("figure8")
        if k:
            lines += [f"### figure8, {RECIPE_TITLES[recipe]}, the cells continued past their budget", "",
                      "Each continued run's kept policy (its benchmark peak over the whole continued run), flown "
                      "as above; not in the claims.", "", k["markdown"].strip(), ""]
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


def machine_text() -> str:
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
