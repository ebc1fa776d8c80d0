"""equirotor study: the statistics behind RESULTS.md, validation, and a tiny study end to end."""
import json
import math

import numpy as np
import pytest

from equirotor.cli import main
from equirotor.sweep import SweepError
from equirotor.sweep.study import (CRASH_EX_CM, RESULTS_MD, STUDY_JSON, StudySpec, bootstrap_difference, compare_claims,
                                   curve_auc, run_study)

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


@pytest.mark.parametrize("kw, field", [
    ({"recipes": ("quick", "fast")}, "recipes"), ({"recipes": ()}, "recipes"), ({"paper_steps": 0}, "paper_steps"),
    ({"quick_steps": -5}, "quick_steps"), ({"resamples": 10}, "resamples"), ({"presets": ("mod-cnn",)}, "presets"),
    ({"algos": ("dqn",)}, "algos"), ({"seeds": ""}, "seeds"), ({"flight_duration": 0.0}, "flight_duration"),
    ({"overrides": ("batch_size",)}, "overrides"), ({"out": ""}, "out"),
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
    spec = StudySpec(out=tmp_path / "runs", results=tmp_path / "results", seeds="0-1", presets=("mono-mlp", "mod-mlp"),
                     algos=("td3",), paper_steps=800, quick_steps=800, overrides=tuple(FAST), processes=2,
                     resamples=500, flight_duration=1.0)
    res = run_study(spec, progress=False)
    md = (tmp_path / "results" / RESULTS_MD).read_text()
    for heading in ("## At a glance", "## Learning curves", "## Flight tests", "## The claims", "## Verdict", "## Regenerate"):
        assert heading in md
    assert "Mod-MLP − Mono-MLP" in md and "paper Mod-EMLP" in md and "of 2" in md
    data = json.loads((tmp_path / "results" / STUDY_JSON).read_text())
    assert set(data["recipes"]) == {"quick", "paper"}
    for recipe in ("quick", "paper"):
        d = data["recipes"][recipe]
        assert len(d["per_run"]) == 4 and {r["seed"] for r in d["per_run"]} == {0, 1}
        assert all(0.0 <= r["auc"] <= 1.0 for r in d["per_run"])
        assert [c["claim"] for c in d["claims"]] == ["Mod beats Mono"]
        assert set(d["tables"]) == {"figure8", "circle", "hover"}
        assert (spec.out / recipe / "eval" / "eval_figure8.json").is_file()
    names = sorted(p.name for p in res.figures)
    assert names == ["curves_td3.png", "curves_td3.svg", "headline.png", "headline.svg"]
    assert all(0 < p.stat().st_size < 1_000_000 for p in res.figures)
    runs_before = _files(spec.out / "quick") | _files(spec.out / "paper")
    run_study(spec, progress=False)
    runs_after = _files(spec.out / "quick") | _files(spec.out / "paper")
    trained = [p for p in runs_before if p.parent.name != "eval" and runs_after.get(p) != runs_before[p]]
    assert trained == []


def test_study_without_trained_runs_says_so(tmp_path):
    spec = StudySpec(out=tmp_path / "none", results=tmp_path / "r", seeds="0", presets=("mono-mlp",), algos=("td3",))
    with pytest.raises(SweepError, match="sweep.json"):
        run_study(spec, train=False, progress=False)
