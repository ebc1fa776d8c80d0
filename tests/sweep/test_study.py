"""equirotor study: the statistics behind RESULTS.md, validation, and a tiny study end to end."""
import json
import math

import numpy as np
import pytest

from equirotor.algos.config import ALGOS
from equirotor.cli import main
from equirotor.evaluation import curves as curves_mod
from equirotor.evaluation.plots import PEAK_GID, aggregate_curves
from equirotor.evaluation.runs import FRAMEWORK_ORDER, EvalCurve, RunGroup
from equirotor.sweep import SweepError
from equirotor.sweep.study_report import steps_text
from equirotor.sweep.study import (CRASH_EX_CM, PAPER_HORIZONS, PAPER_PEAKS, PEAK_TOLERANCE, RESULTS_MD, STUDY_BUDGETS,
                                   STUDY_JSON, StudySpec, _algo_figure, _headline_figure, bootstrap_difference, cell_rows,
                                   cells_table, claim_verdicts, compare_claims, curve_auc, run_study)

# tiny runs: an evaluation every 400 env steps, small nets
FAST = ("actor_hidden=8,8", "critic_hidden=16,16", "batch_size=32", "learning_starts=200", "eval_every=400",
        "eval_episodes=3", "eval_steps=60", "num_envs=4", "updates_per_step=0.25")


def test_auc_is_the_mean_height_of_the_curve():
    steps = np.arange(0, 10_001, 2000)
    assert curve_auc(steps, np.full(len(steps), 0.7)) == pytest.approx(0.7)
    assert curve_auc(steps, steps / steps[-1]) == pytest.approx(0.5)
    # uneven spacing: the trapezoid, not the mean of the samples
    assert curve_auc([0, 1, 10], [0.0, 1.0, 1.0]) == pytest.approx((0.5 + 9.0) / 10.0)
    assert curve_auc([0, 2000, 4000], [0.2, math.nan, 0.4]) == pytest.approx(0.3)
    assert curve_auc([4000], [0.6]) == pytest.approx(0.6)
    assert math.isnan(curve_auc([0, 1], [math.nan, math.nan]))
    with pytest.raises(ValueError):
        curve_auc([0, 1, 2], [0.1, 0.2])


def test_bootstrap_interval_separates_separated_groups_and_covers_zero_for_equal_ones():
    rng = np.random.default_rng(5)
    a = 0.8 + 0.01 * rng.standard_normal(5)
    b = 0.5 + 0.01 * rng.standard_normal(5)
    d, lo, hi = bootstrap_difference(a, b, resamples=2000)
    assert d == pytest.approx(a.mean() - b.mean())
    assert 0.0 < lo < d < hi
    same = rng.standard_normal(5)
    d, lo, hi = bootstrap_difference(same, same.copy(), resamples=2000)
    assert d == 0.0 and lo < 0.0 < hi
    # reproducible: a fixed generator seed
    assert bootstrap_difference(a, b, resamples=500, seed=3) == bootstrap_difference(a, b, resamples=500, seed=3)
    d, lo, hi = bootstrap_difference([1.0], [0.0, 0.5])
    assert d == 0.75 and math.isnan(lo) and math.isnan(hi)
    for bad in (([], [1.0]), ([1.0, math.nan], [1.0, 2.0])):
        with pytest.raises(ValueError):
            bootstrap_difference(*bad)


def test_claim_verdicts_follow_the_sign_of_each_interval():
    good = {"auc": [0.80, 0.82, 0.81, 0.79, 0.83], "ex_cm": [20.0, 21.0, 19.0, 22.0, 20.5]}
    bad = {"auc": [0.40, 0.42, 0.41, 0.39, 0.43], "ex_cm": [CRASH_EX_CM] * 3 + [60.0, 70.0]}
    noisy = {"auc": [0.2, 0.9, 0.5, 0.7, 0.3], "ex_cm": [10.0, 90.0, 50.0, 30.0, 70.0]}
    rows = compare_claims({("Mod-EMLP", "td3"): good, ("Mod-MLP", "td3"): bad,
                           ("Mono-EMLP", "td3"): bad, ("Mono-MLP", "td3"): good,
                           ("Mod-EMLP", "sac"): noisy, ("Mod-MLP", "sac"): dict(noisy)}, ["td3", "sac"], resamples=2000)
    got = {(r["algo"], r["better"], r["worse"]): (r["auc_verdict"], r["ex_verdict"]) for r in rows}
    assert got[("td3", "Mod-EMLP", "Mod-MLP")] == ("supports", "supports")
    assert got[("td3", "Mono-EMLP", "Mono-MLP")] == ("contradicts", "contradicts")
    assert got[("sac", "Mod-EMLP", "Mod-MLP")] == ("inconclusive", "inconclusive")
    # a pair with a missing group is not compared
    assert ("sac", "Mono-EMLP", "Mono-MLP") not in got and len(rows) == 5


# -- the paper's Fig. 5 ---------------------------------------------------------------------------------
def test_paper_peaks_have_every_cell_and_the_issue_budgets_are_a_third_of_the_horizons():
    assert PAPER_PEAKS is curves_mod.PAPER_PEAKS  # one source
    assert set(PAPER_PEAKS) == set(ALGOS) == set(PAPER_HORIZONS) == set(STUDY_BUDGETS)
    for algo, row in PAPER_PEAKS.items():
        assert tuple(row) == FRAMEWORK_ORDER
        for fw, (peak, at) in row.items():
            assert 0.5 < peak < 1.0 and 0 < at <= PAPER_HORIZONS[algo], (algo, fw)
        # the paper's ordering: Mod-EMLP highest, Mono-MLP lowest
        assert max(row.values())[0] == row["Mod-EMLP"][0] and min(row.values())[0] == row["Mono-MLP"][0]
    assert PAPER_PEAKS["td3"]["Mod-EMLP"] == (0.93, 80_000) and PAPER_PEAKS["sac"]["Mono-MLP"] == (0.62, 250_000)
    assert PAPER_PEAKS["ppo"]["Mono-MLP"] == (0.71, 580_000)
    assert PAPER_HORIZONS == {"td3": 300_000, "sac": 300_000, "ppo": 800_000}
    assert STUDY_BUDGETS == {"td3": 100_000, "sac": 100_000, "ppo": 270_000}
    for algo in ALGOS:
        assert STUDY_BUDGETS[algo] == pytest.approx(PAPER_HORIZONS[algo] / 3, rel=0.02)
    assert PEAK_TOLERANCE == 0.03
    # the rule, at its edge: 0.93 - 0.03 is 0.9000000000000001 in floating point
    assert curves_mod.peak_reached(0.90, "td3", "Mod-EMLP") is True
    assert curves_mod.peak_reached(0.899, "td3", "Mod-EMLP") is False
    assert curves_mod.peak_reached(0.9, "td3", "Mono-INV") is None and curves_mod.peak_reached(math.nan, "td3", "Mod-EMLP") is None


def _group(fw, algo):
    return RunGroup(key=(fw, algo), label=f"{fw} ({algo.upper()})", framework_label=fw, algo=algo, runs=[])


def _stats(fw, algo, seeds, steps):
    curves = [EvalCurve(steps=np.asarray(steps, dtype=np.int64), columns={"benchmark": np.asarray(v, dtype=float)})
              for v in seeds]
    return _group(fw, algo), aggregate_curves(curves, column="benchmark", label=fw)


# two seeds: 0 and 0.2 for two evaluations, then 1.0 to k = 16, then 0.5; their mean is 0.1, 1.0, 0.5 and, the
# EMA being linear, its smoothed mean is s_k = 1 - 0.9 * 0.85 ** (k - 1) for 2 <= k <= 16, falling after
STEPS = [2000 * k for k in range(20)]
RISE = [[0.0, 0.0] + [1.0] * 15 + [0.5] * 3, [0.2, 0.2] + [1.0] * 15 + [0.5] * 3]


def test_cell_rows_on_synthetic_curves_have_the_known_peaks_and_steps():
    stats = [_stats("Mono-MLP", "td3", [[0.6] * 20, [0.7] * 20], STEPS), _stats("Mod-EMLP", "td3", RISE, STEPS),
             _stats("Mod-EMLP", "ppo", RISE, STEPS)]
    per_run = [{"framework": "Mod-EMLP", "algo": "td3", "total_steps": 38_000, "wall_s": w} for w in (100.0, 140.0)]
    per_run += [{"framework": "Mod-EMLP", "algo": "ppo", "total_steps": 300_000, "wall_s": None}]
    rows = cell_rows(stats, per_run)
    assert [(r["algo"], r["framework"]) for r in rows] == [("td3", "Mono-MLP"), ("td3", "Mod-EMLP"), ("ppo", "Mod-EMLP")]
    mono, mod, ppo = rows
    # the peak of the smoothed mean, not of the raw values (1.0 at 4000)
    assert mod["peak"] == pytest.approx(1 - 0.9 * 0.85 ** 15) and mod["peak_step"] == 32_000
    assert mod["steps_to_level"] == 30_000 and mod["level"] == 0.9  # 1 - 0.9 * 0.85 ** 13 = 0.891 < 0.9 at 28000
    assert mod["paper_peak"] == 0.93 and mod["paper_peak_step"] == 80_000
    assert mod["reached"] is True and mod["steps_to_paper"] == 30_000 and mod["seeds_reached"] == 2
    assert mod["seeds"] == 2 and mod["total_steps"] == 38_000 and mod["within_budget"] is True
    assert mod["wall_s_mean"] == pytest.approx(120.0) and mod["core_s"] == pytest.approx(240.0) and mod["runs_timed"] == 2
    # 0.65 against 0.72 - 0.03: not reached; the 0.7 seed alone does
    assert mono["peak"] == pytest.approx(0.65) and mono["peak_step"] == 0 and mono["reached"] is False
    assert mono["steps_to_level"] is None and mono["steps_to_paper"] is None and mono["seeds_reached"] == 1
    assert mono["total_steps"] == 38_000 and mono["runs_timed"] == 0 and mono["wall_s_mean"] is None
    # PPO's paper peak is 0.93 as well; 300k is over the issue's 270k
    assert ppo["reached"] is True and ppo["within_budget"] is False and ppo["issue_budget"] == 270_000
    md = cells_table(rows, continued=[dict(mono, total_steps=300_000, reached=True, peak=0.71, steps_to_paper=250_000)])
    lines = md.splitlines()
    assert len(lines) == 2 + 3 + 1
    assert "| TD3 | Mod-EMLP | 2 | 38k (≤ 100k) | 0.921 | 32k | 30k | 0.93 (~80k) | yes | 30k | 2 of 2 | 2 min | 4.0 min |" in md
    assert "| TD3 | Mono-MLP | 2 | 38k (≤ 100k) | 0.650 | 0 | not reached | 0.72 (~200k) | **no** |" in md
    assert lines[3].startswith("| TD3 | Mono-MLP, continued to 300k | 2 | 300k | 0.710 |")
    assert "| PPO | Mod-EMLP | 2 | 300k (≤ 270k: over) |" in md


@pytest.mark.parametrize("n, text", [(None, "–"), (800, "800"), (1200, "1.2k"), (2000, "2k"), (100_000, "100k"),
                                     (270_016, "270k"), (638_016, "638k")])
def test_env_steps_print_in_thousands(n, text):
    # PPO's rollouts of 32 vehicles end 16 steps past round numbers: no "270.0k" in the tables
    assert steps_text(n) == text


def test_study_figures_mark_each_frameworks_paper_peak_in_its_colour():
    long = [2000 * k for k in range(151)]  # to 300k: every paper peak of TD3 is on the axis
    stats = [_stats(fw, "td3", [np.linspace(0.2, 0.8, 151)] * 2, long) for fw in FRAMEWORK_ORDER]
    fig = _algo_figure("td3", {"quick": stats})
    ax = fig.axes[0]
    marks = {ln.get_gid()[len(PEAK_GID):]: (tuple(ln.get_xdata()), tuple(ln.get_ydata()), ln.get_color(), ln.get_marker())
             for ln in ax.get_lines() if (ln.get_gid() or "").startswith(PEAK_GID)}
    colours = {"Mono-MLP": "tab:green", "Mod-MLP": "tab:orange", "Mono-EMLP": "tab:blue", "Mod-EMLP": "tab:red"}
    assert marks == {fw: ((float(at),), (peak,), colours[fw], "*") for fw, (peak, at) in PAPER_PEAKS["td3"].items()}
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--" and not ln.get_label().startswith("Mo")]
    assert sorted(ln.get_ydata()[0] for ln in dashed) == sorted(p for p, _ in PAPER_PEAKS["td3"].values())
    assert "paper's peak" in " ".join(t.get_text() for t in ax.get_legend().get_texts())
    # a 38k budget: the peaks the paper reaches later sit at the right edge, pointing on; continued cells dashed
    short = [_stats(fw, "td3", RISE, STEPS) for fw in FRAMEWORK_ORDER]
    cont = [_stats("Mono-MLP", "td3", [np.linspace(0.2, 0.8, 151)] * 3, long)]
    fig = _headline_figure(short + [_stats("Mod-EMLP", "sac", RISE, STEPS)], ["td3", "sac"], cont)
    assert [a.get_title() for a in fig.axes] == ["TD3", "SAC"]
    ax = fig.axes[0]
    marks = [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith(PEAK_GID)]
    # the continued curve reaches 300k: every peak is on the axis again
    assert sorted((ln.get_xdata()[0], ln.get_marker()) for ln in marks) == sorted(
        (float(at), "*") for _, at in PAPER_PEAKS["td3"].values())
    cont_line = [ln for ln in ax.get_lines() if ln.get_label().endswith(", continued")]
    assert len(cont_line) == 1 and cont_line[0].get_linestyle() == "--" and cont_line[0].get_xdata()[0] >= 38_000
    sac = [ln for ln in fig.axes[1].get_lines() if (ln.get_gid() or "").startswith(PEAK_GID)]
    assert [(ln.get_gid(), ln.get_xdata()[0], ln.get_marker()) for ln in sac] == [(PEAK_GID + "Mod-EMLP", 38_000, ">")]


def test_claim_verdicts_say_plainly_where_a_claim_does_not_hold():
    def row(claim, algo, auc, ex):
        return {"claim": claim, "algo": algo, "auc_verdict": auc, "ex_verdict": ex}
    recipes = {"quick": {"claims": [
        row("EMLP beats MLP", "td3", "supports", "supports"), row("EMLP beats MLP", "td3", "supports", "supports"),
        row("Mod beats Mono", "td3", "supports", "contradicts"), row("Mod beats Mono", "td3", "supports", "inconclusive"),
        row("EMLP beats MLP", "sac", "inconclusive", "contradicts"), row("EMLP beats MLP", "sac", "inconclusive", "inconclusive"),
        row("Mod beats Mono", "sac", "supports", "inconclusive"), row("Mod beats Mono", "sac", "inconclusive", "supports")]}}
    v = {(x["claim"], x["algo"]): x for x in claim_verdicts(recipes)}
    assert v[("EMLP beats MLP", "td3")]["verdict"] == "holds"
    assert v[("Mod beats Mono", "td3")]["verdict"] == "holds in part"
    assert v[("Mod beats Mono", "td3")]["text"] == \
        "holds in learning; **does not hold** in flight (1 of 2 reversed, 1 of 2 inconclusive)"
    assert v[("Mod beats Mono", "td3")]["ex_cm"] == {"n": 2, "supports": 0, "contradicts": 1}
    assert v[("EMLP beats MLP", "sac")]["verdict"] == "does not hold"
    assert v[("EMLP beats MLP", "sac")]["text"] == ("**does not hold** in learning (2 of 2 inconclusive); **does not hold** "
                                                  "in flight (1 of 2 reversed, 1 of 2 inconclusive)")
    assert v[("Mod beats Mono", "sac")]["verdict"] == "holds in part"
    assert v[("Mod beats Mono", "sac")]["text"] == ("holds in part in learning (1 of 2 inconclusive); holds in part in "
                                                  "flight (1 of 2 inconclusive)")
    assert v[("EMLP beats MLP", "td3")]["text"] == "holds in learning and in flight"


def test_study_spec_takes_a_budget_per_algorithm():
    spec = StudySpec(out="runs/s", paper_steps="td3=100000,sac=100000,ppo=270000", quick_steps={"ppo": 50_000},
                     continue_to="paper")
    assert spec.paper_steps == STUDY_BUDGETS and spec.continue_to == PAPER_HORIZONS and spec.continue_seeds == 3
    grids = spec.grids("paper")
    assert [(g.algos, g.steps) for g in grids] == [(("td3", "sac"), 100_000), (("ppo",), 270_000)]
    assert {g.out for g in grids} == {spec.out / "paper"}
    assert [(g.algos, g.steps) for g in spec.grids("quick")] == [(("td3", "sac"), None), (("ppo",), 50_000)]
    assert spec.steps("quick", "td3") is None and spec.steps("paper", "ppo") == 270_000
    assert spec.continued_dir("quick") == spec.out / "quick-continued"
    with pytest.raises(SweepError, match="grids"):
        spec.grid("paper")
    one = StudySpec(out="runs/s", algos=("td3",), paper_steps={"td3": 1000}, continue_to=2000)
    assert one.grid("paper").steps == 1000 and one.continue_to == {"td3": 2000}


@pytest.mark.parametrize("kw, field", [
    ({"recipes": ("quick", "fast")}, "recipes"), ({"recipes": ()}, "recipes"), ({"paper_steps": 0}, "paper_steps"),
    ({"quick_steps": -5}, "quick_steps"), ({"resamples": 10}, "resamples"), ({"presets": ("mod-cnn",)}, "presets"),
    ({"algos": ("dqn",)}, "algos"), ({"seeds": ""}, "seeds"), ({"flight_duration": 0.0}, "flight_duration"),
    ({"overrides": ("batch_size",)}, "overrides"), ({"out": ""}, "out"),
    ({"paper_steps": {"td3": 100_000}}, "paper_steps"), ({"paper_steps": "td3=x"}, "paper_steps"),
    ({"quick_steps": {"dqn": 5}}, "quick_steps"), ({"continue_to": {"td3": 0}}, "continue_to"),
    ({"continue_to": "far"}, "continue_to"), ({"continue_seeds": 0}, "continue_seeds"),
])
def test_bad_study_specs_name_the_field(kw, field, tmp_path):
    with pytest.raises(SweepError, match=field):
        StudySpec(**{"out": tmp_path / "s", **kw})


def test_study_cli_rejects_bad_values(tmp_path, capsys):
    assert main(["study", "--out", str(tmp_path / "s"), "--paper-steps", "0"]) != 0
    assert "paper_steps" in capsys.readouterr().err


def _files(root):
    return {p: p.stat().st_mtime_ns for p in root.rglob("*")
            if p.is_file() and p.name not in ("sweep.json", ".sweep.lock")}


@pytest.mark.slow
def test_tiny_study_writes_results_figures_and_a_rerun_trains_nothing(tmp_path):
    # nothing reaches the paper's peaks in 800 steps: every cell is continued, one seed to 1200 steps
    spec = StudySpec(out=tmp_path / "runs", results=tmp_path / "results", seeds="0-1", presets=("mono-mlp", "mod-mlp"),
                     algos=("td3",), paper_steps=800, quick_steps=800, overrides=tuple(FAST), processes=2,
                     resamples=500, flight_duration=1.0, continue_to={"td3": 1200}, continue_seeds=1)
    res = run_study(spec, progress=False)
    md = (tmp_path / "results" / RESULTS_MD).read_text()
    for heading in ("## At a glance", "## Learning curves", "## Against the paper's Fig. 5", "## Flight tests",
                    "## The claims", "## Verdict", "## Regenerate"):
        assert heading in md
    assert "Mod-MLP − Mono-MLP" in md and "paper Mod-EMLP" in md and "of 2" in md
    assert "core-hours" in md and "Rule: a cell reaches the paper's peak" in md and "released" in md
    assert "| TD3 | Mono-MLP, continued to 1.2k | 1 | 1.2k |" in md and "Not reaching the paper's peak" in md
    assert "the cells continued past their budget" in md and "its kept policies on the figure-eight: " in md
    assert "| claim | recipe | algorithm | learning (AUC) | flying (figure-eight e_x) | verdict |" in md
    data = json.loads((tmp_path / "results" / STUDY_JSON).read_text())
    assert set(data["recipes"]) == {"quick", "paper"}
    assert data["paper"]["peaks"]["td3"]["Mod-EMLP"] == [0.93, 80_000] and data["paper"]["budgets"] == STUDY_BUDGETS
    assert data["cost"]["core_hours"] > 0 and {v["claim"] for v in data["verdicts"]} == {"Mod beats Mono"}
    for recipe in ("quick", "paper"):
        d = data["recipes"][recipe]
        assert len(d["per_run"]) == 4 and {r["seed"] for r in d["per_run"]} == {0, 1}
        assert all(0.0 <= r["auc"] <= 1.0 and r["wall_s"] > 0 for r in d["per_run"])
        assert [c["claim"] for c in d["claims"]] == ["Mod beats Mono"]
        assert set(d["tables"]) == {"figure8", "circle", "hover"}
        assert (spec.out / recipe / "eval" / "eval_figure8.json").is_file()
        cells = {c["framework"]: c for c in d["cells"]}
        assert set(cells) == {"Mono-MLP", "Mod-MLP"}
        for c in cells.values():
            assert c["seeds"] == 2 and c["total_steps"] == 800 and c["reached"] is False and c["within_budget"] is True
            assert c["paper_peak"] == PAPER_PEAKS["td3"][c["framework"]][0] and c["core_s"] > 0
            assert 0.0 <= c["peak"] <= 1.0 and f"| {c['peak']:.3f} |" in md
        cont = d["continued"]
        assert {(c["framework"], c["seeds"], c["total_steps"]) for c in cont["cells"]} == {("Mono-MLP", 1, 1200),
                                                                                         ("Mod-MLP", 1, 1200)}
        assert all(r["last_step"] == 1200 and r["seed"] == 0 for r in cont["per_run"])
        # the continued runs' kept policies fly the figure-eight, in a table of their own
        assert all(isinstance(r["figure8_crashed"], bool) and (r["figure8_ex_cm"] is None) == r["figure8_crashed"]
                   for r in cont["per_run"])
        assert (spec.continued_dir(recipe) / "eval" / "eval_figure8.json").is_file()
        assert {"Mono-MLP (TD3)", "Mod-MLP (TD3)", "Geometric", "paper Mod-EMLP"} <= set(cont["figure8"]["data"]["rows"])
        # the continuation is its budget run with more steps: the curves agree up to the budget's last checkpoint
        budget_dir = spec.out / recipe / cont["per_run"][0]["run"]
        cont_dir = spec.continued_dir(recipe) / cont["per_run"][0]["run"]
        assert (cont_dir / "eval.csv").read_text().splitlines()[1] == (budget_dir / "eval.csv").read_text().splitlines()[1]
    names = sorted(p.name for p in res.figures)
    assert names == ["curves_td3.png", "curves_td3.svg", "headline.png", "headline.svg"]
    assert all(0 < p.stat().st_size < 1_000_000 for p in res.figures)
    dirs = [spec.out / r for r in ("quick", "paper", "quick-continued", "paper-continued")]
    runs_before = {k: v for d in dirs for k, v in _files(d).items()}
    run_study(spec, progress=False)
    runs_after = {k: v for d in dirs for k, v in _files(d).items()}
    trained = [p for p in runs_before if p.parent.name != "eval" and runs_after.get(p) != runs_before[p]]
    assert trained == []


def test_study_without_trained_runs_says_so(tmp_path):
    spec = StudySpec(out=tmp_path / "none", results=tmp_path / "r", seeds="0", presets=("mono-mlp",), algos=("td3",))
    with pytest.raises(SweepError, match="sweep.json"):
        run_study(spec, train=False, progress=False)
