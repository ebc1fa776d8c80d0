"""equirotor evaluate: run directories, flight-test tables across seeds, CSV / Markdown / JSON, CLI.

The policy rows come from a real (tiny) training run through the trainer, plus further seeds of the
same configuration and a Mono-MLP run written in the trainer's run-directory format with freshly
built actors (equirotor.nets).
"""
import csv
import io
import json
import math
import re
import shutil
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import asdict

import numpy as np
import pytest
import torch

from equirotor.algos import make_config
from equirotor.algos.trainer import train
from equirotor.cli import main
from equirotor.evaluation.released import released_dir
from equirotor.envs.actions import ActionScale
from equirotor.envs.scales import ObsScale
from equirotor.evaluation import METRIC_KEYS, FlightLog, flight_metrics, fly
from equirotor.evaluation.evaluate import (
    BASELINE_LABEL, Evaluation, FlownRun, TableRow, aggregate_metrics, default_out_dir, evaluate_runs,
    format_evaluation_table,
)
from equirotor.evaluation.policy import PolicyController
from equirotor.evaluation.runs import find_runs, group_runs, load_eval_csv, load_run
from equirotor.nets import build_actor

TINY = dict(total_steps=160, num_envs=4, learning_starts=80, eval_every=80, eval_episodes=2, actor_hidden=(8, 8),
            critic_hidden=(16, 16), batch_size=32, buffer_size=1000, log_every=80,
            env={"max_steps_eval": 100})  # short evaluation episodes keep the training fixture fast


def _write_seed(src, dst, seed, nan_weights=False):
    """A further seed of the run in ``src``: same config (seed changed), fresh actors of the same spec."""
    dst.mkdir(parents=True)
    meta = json.loads((src / "config.json").read_text())
    meta["config"]["seed"] = seed
    (dst / "config.json").write_text(json.dumps(meta))
    shutil.copy(src / "eval.csv", dst / "eval.csv")
    from equirotor.nets import build_from_spec

    for side_path in src.glob("actor_*.json"):
        side = json.loads(side_path.read_text())
        torch.manual_seed(100 + seed)
        net = build_from_spec(side["build_spec"])
        state = net.state_dict()
        if nan_weights:
            state = {k: torch.full_like(v, float("nan")) for k, v in state.items()}
        agent = side["build_spec"]["agent"]
        torch.save(state, dst / f"actor_{agent}.pt")
        (dst / f"actor_{agent}.json").write_text(json.dumps(side))


def _write_mono_run(dst, seed=0):
    """A Mono-MLP TD3 run directory in the trainer's format (config.json, actor_mono.pt/.json)."""
    dst.mkdir(parents=True)
    cfg = make_config("mono-mlp", algo="td3", seed=seed, **TINY)
    (dst / "config.json").write_text(json.dumps({"config": cfg.to_dict()}))
    torch.manual_seed(seed)
    net = build_actor("mono", "mono", "mlp", hidden=(8, 8))
    torch.save(net.state_dict(), dst / "actor_mono.pt")
    side = {"build_spec": dict(net.build_spec, builder="actor"), "actor_kind": "deterministic", "algo": "td3",
            "action_scale": ActionScale().as_dict(), "obs_scale": asdict(ObsScale()), "alpha": 0.01, "beta": 0.05,
            "dt": 0.005}
    (dst / "actor_mono.json").write_text(json.dumps(side))
    (dst / "eval.csv").write_text("step,benchmark,return_mean,crash_rate\n0,0.1,100,1\n80,0.2,200,0.5\n")


@pytest.fixture(scope="module")
def runs_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    cfg = make_config("mod-emlp", algo="td3", seed=0, **TINY)
    train(cfg, out=root / "mod-emlp-td3-s0", progress=False)
    for s in (1, 2):
        _write_seed(root / "mod-emlp-td3-s0", root / f"mod-emlp-td3-s{s}", s)
    _write_mono_run(root / "mono-mlp-td3-s0")
    return root


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


# -- aggregation and tables on known numbers ------------------------------------------------------
def test_aggregate_metrics_mean_and_sample_std():
    ms = [{k: v + i for i, k in enumerate(METRIC_KEYS)} for v in (1.0, 2.0, 6.0)]
    mean, std = aggregate_metrics(ms)
    assert mean["ex_rmse_cm"] == pytest.approx(3.0)
    assert mean["M3_absmax_Nm"] == pytest.approx(8.0)
    assert std["ex_rmse_cm"] == pytest.approx(math.sqrt(((1 - 3) ** 2 + (2 - 3) ** 2 + (6 - 3) ** 2) / 2))
    one_mean, one_std = aggregate_metrics(ms[:1])
    assert one_mean == ms[0] and all(math.isnan(v) for v in one_std.values())
    none_mean, _ = aggregate_metrics([])
    assert all(math.isnan(v) for v in none_mean.values())


def _synthetic_log(T=400, dt=0.005, ex=(0.03, 0.04, 0.0), ev=(0.0, 0.0, 0.12), eW=(0.0, 0.0, 0.05), eb1=0.02,
                   f=21.0, M3=0.1):
    """A one-vehicle log with constant known errors: |e_x| = 5 cm, |e_v| = 12 cm/s, ..."""
    z3 = np.zeros((T, 1, 3))
    R = np.broadcast_to(np.eye(3), (T, 1, 3, 3)).copy()
    M = np.zeros((T, 1, 3))
    M[:, 0, 2] = M3 * np.where(np.arange(T) % 2, 1.0, -1.0)  # |M3| constant, sign alternating
    c = lambda v: np.broadcast_to(np.asarray(v, float), (T, 1, 3)).copy()  # noqa: E731
    return FlightLog(t=np.arange(T) * dt, x=c(ex), v=c(ev), R=R, Omega=c(eW), x_d=z3, v_d=z3,
                     b1d=c((1.0, 0.0, 0.0)), ex=c(ex), ev=c(ev), eW=c(eW), eb1=np.full((T, 1), eb1),
                     f_cmd=np.full((T, 1), f), M_cmd=M, f=np.full((T, 1), f), M=M, T=np.full((T, 1, 4), f / 4),
                     meta={"controller": "synthetic", "trajectory": "synthetic"})


def test_tables_of_a_synthetic_flight_hold_the_known_metrics():
    log = _synthetic_log()
    m = flight_metrics(log)
    known = {"ex_rmse_cm": 5.0, "ev_rmse_cms": 12.0, "eW_rmse_degs": math.degrees(0.05),
             "eb1_rmse_deg": math.degrees(0.02), "f_mean_N": 21.0, "M3_absmax_Nm": 0.1}
    for k, v in known.items():
        assert m[k] == pytest.approx(v, rel=1e-12), k
    nan = {k: math.nan for k in METRIC_KEYS}
    base = FlownRun(BASELINE_LABEL, None, log, m)
    mean, std = aggregate_metrics([m, {k: 3 * v for k, v in m.items()}])
    rows = [TableRow(BASELINE_LABEL, "baseline", dict(m), dict(nan), 1, flights=[base]),
            TableRow("Mod-EMLP (TD3), n=2", "policy", mean, std, 2)]
    ev = Evaluation(trajectory="synthetic", duration=2.0, saturate=True, rows=rows, metric="norm")
    table = list(csv.DictReader(io.StringIO(ev.csv_text())))
    assert [r["label"] for r in table] == [BASELINE_LABEL, "Mod-EMLP (TD3), n=2"]
    for k, v in known.items():
        assert float(table[0][k]) == pytest.approx(v, rel=1e-5)
        assert table[0][f"{k}_std"] == ""
        assert float(table[1][k]) == pytest.approx(2 * v, rel=1e-5)
        assert float(table[1][f"{k}_std"]) == pytest.approx(math.sqrt(2) * v, rel=1e-5)
    md = ev.markdown()
    assert "| Geometric " in md and "5.00 |" in md and "10.00 ± 7.07" in md
    assert md.count("\n|") == 4  # header, rule, two rows
    js = ev.to_dict()
    assert set(js["rows"]) == {BASELINE_LABEL, "Mod-EMLP (TD3), n=2"}
    assert set(js["rows"][BASELINE_LABEL]) == set(METRIC_KEYS)
    assert js["std"][BASELINE_LABEL]["ex_rmse_cm"] is None
    paper = ev.to_dict(paper=True)
    assert paper["rows"]["paper Mod-EMLP"]["ex_axis_rmse_cm"] == 7.54  # the paper's own convention
    assert paper["rows"]["paper Mod-EMLP"]["ex_rmse_cm"] is None  # never in the norm one
    with pytest.raises(ValueError, match="paper's convention"):
        ev.table(paper=True)  # a norm table does not print the paper's rows
    with pytest.raises(ValueError, match="style"):
        format_evaluation_table(rows, style="latex")


# -- run directories -----------------------------------------------------------------------------
def test_find_and_group_runs(runs_root):
    runs = find_runs([runs_root])
    assert len(runs) == 4
    groups = group_runs(runs)
    assert [g.label for g in groups] == ["Mono-MLP (TD3)", "Mod-EMLP (TD3)"]  # the paper's order
    mod = groups[1]
    assert mod.seeds == [0, 1, 2] and mod.row_label == "Mod-EMLP (TD3), n=3" and mod.notes == []
    assert groups[0].row_label == "Mono-MLP (TD3)"
    both = find_runs([runs_root / "mod-emlp-td3-s0", runs_root])  # duplicates dropped, order kept
    assert len(both) == 4 and both[0].path == runs_root / "mod-emlp-td3-s0"
    curve = load_eval_csv(runs_root / "mod-emlp-td3-s0")
    assert list(curve.steps[:2]) == [0, 80] and np.all((curve["benchmark"] >= 0) & (curve["benchmark"] <= 1))


def test_run_directory_errors_are_clear(tmp_path, runs_root):
    with pytest.raises(ValueError, match="does not exist"):
        find_runs([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no config.json"):
        find_runs([tmp_path / "empty"])
    with pytest.raises(ValueError, match="not a training run directory"):
        load_run(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_run(bad)
    (bad / "eval.csv").write_text("step,benchmark\n0,0.1\n0,0.2\n")
    with pytest.raises(ValueError, match="strictly increasing"):
        load_eval_csv(bad / "eval.csv")
    (bad / "eval.csv").write_text("step,score\n0,0.1\n")
    with pytest.raises(ValueError, match="lacks columns"):
        load_eval_csv(bad / "eval.csv")
    (bad / "eval.csv").write_text("step,benchmark\n0,abc\n")
    with pytest.raises(ValueError, match="not a number"):
        load_eval_csv(bad / "eval.csv")
    # a run whose weights do not fit its sidecar's network
    broken = tmp_path / "broken"
    shutil.copytree(runs_root / "mono-mlp-td3-s0", broken)
    torch.save({"w": torch.zeros(3)}, broken / "actor_mono.pt")
    with pytest.raises(ValueError, match="do not match"):
        load_run(broken).controller()


# -- flying ----------------------------------------------------------------------------------------
def test_evaluate_runs_rows_aggregate_the_per_seed_flights(runs_root):
    ev = evaluate_runs([runs_root], trajectory="figure8", duration=0.5)
    assert [r.label for r in ev.rows] == [BASELINE_LABEL, "Mono-MLP (TD3)", "Mod-EMLP (TD3), n=3"]
    assert ev.rows[0].kind == "baseline" and ev.duration == 0.5
    base = flight_metrics(fly("geometric", "figure8", duration=0.5))
    assert ev.rows[0].mean == pytest.approx(base, rel=1e-12)
    mod = ev.rows[2]
    assert mod.n == 3 and mod.n_failed == 0 and mod.seeds == [0, 1, 2]
    per_run = [f.metrics for f in mod.flights]
    mean, std = aggregate_metrics(per_run)
    assert mod.mean == pytest.approx(mean) and mod.std == pytest.approx(std)
    assert per_run[0] != per_run[1]  # different seeds fly differently
    # the batched flight of the three seeds equals flying each run alone
    for f in mod.flights:
        alone = flight_metrics(fly(PolicyController.from_run(f.run.path), "figure8", duration=0.5))
        for k in METRIC_KEYS:
            assert f.metrics[k] == pytest.approx(alone[k], rel=1e-9, abs=1e-12), (f.run.seed, k)
    rep = mod.representative()
    assert rep.metrics["ex_rmse_cm"] == sorted(m["ex_rmse_cm"] for m in per_run)[1]
    assert math.isnan(ev.rows[1].std["ex_rmse_cm"])  # one seed: no std


def test_evaluate_with_the_feedforward(runs_root):
    """--feedforward flies the same policies in the reference frame (definitions §9): rows labelled
    +ff, batched flights still equal single ones, identical to the plain flights on a fixed goal, not
    on the figure-eight; the baseline is flown as it is."""
    runs = [runs_root / "mod-emlp-td3-s0", runs_root / "mod-emlp-td3-s1"]
    ff = evaluate_runs(runs, trajectory="figure8", duration=0.5, feedforward=True)
    plain = evaluate_runs(runs, trajectory="figure8", duration=0.5)
    assert [r.label for r in ff.rows] == [BASELINE_LABEL, "Mod-EMLP (TD3), n=2 +ff"]
    assert ff.rows[0].mean == pytest.approx(plain.rows[0].mean, rel=1e-12)
    assert ff.rows[1].mean["ex_rmse_cm"] != pytest.approx(plain.rows[1].mean["ex_rmse_cm"], rel=1e-6)
    assert ff.to_dict()["feedforward"] is True and "feed-forward" in ff.title()
    for f in ff.rows[1].flights:
        alone = flight_metrics(fly(PolicyController.from_run(f.run.path, feedforward=True), "figure8", duration=0.5))
        assert f.metrics["ex_rmse_cm"] == pytest.approx(alone["ex_rmse_cm"], rel=1e-9)
    hover_ff = evaluate_runs(runs, trajectory="hover", duration=0.3, feedforward=True)
    hover = evaluate_runs(runs, trajectory="hover", duration=0.3)
    for k in METRIC_KEYS:
        assert hover_ff.rows[1].mean[k] == pytest.approx(hover.rows[1].mean[k], rel=1e-9, abs=1e-12), k


def test_a_diverging_seed_is_counted_and_left_out(runs_root, tmp_path):
    root = tmp_path / "runs"
    shutil.copytree(runs_root / "mod-emlp-td3-s0", root / "s0")
    _write_seed(root / "s0", root / "s7", 7, nan_weights=True)
    ev = evaluate_runs([root], trajectory="hover", duration=0.2)
    row = ev.rows[1]
    assert row.label == "Mod-EMLP (TD3), n=2" and row.n == 1 and row.n_failed == 1
    failed = [f for f in row.flights if not f.ok]
    assert failed[0].run.seed == 7 and "non-finite" in failed[0].error
    assert row.mean == pytest.approx(row.flights[0].metrics)
    assert "[1 diverged]" in ev.table() and any("diverged" in n for n in ev.notes())
    assert ev.to_dict()["details"][row.label]["n_failed"] == 1


# -- command line ----------------------------------------------------------------------------------
def test_cli_evaluate_json_and_saved_tables(runs_root, tmp_path):
    out = tmp_path / "eval"
    code, stdout, err = _run(["evaluate", str(runs_root), "--trajectory", "hover", "--duration", "0.3",
                              "--json", "--out", str(out)])
    assert code == 0, err
    js = json.loads(stdout)  # stdout holds exactly one JSON object
    labels = [BASELINE_LABEL, "Mono-MLP (TD3)", "Mod-EMLP (TD3), n=3"]
    assert list(js["rows"]) == labels and js["trajectory"] == "hover"
    for label in labels:
        assert set(js["rows"][label]) == set(METRIC_KEYS)
        crashed = js["crashed"][label]
        assert crashed["text"] == f"{crashed['n_crashed']} of {crashed['n_flights']}"
        if crashed["n_crashed"] == crashed["n_flights"]:  # the random Mono-MLP tumbles within 0.3 s
            assert all(v is None for v in js["rows"][label].values())
        else:
            assert all(isinstance(v, float) for v in js["rows"][label].values())
    assert js["crashed"][BASELINE_LABEL] == {"n_crashed": 0, "n_flights": 1, "text": "0 of 1"}
    assert js["details"]["Mod-EMLP (TD3), n=3"]["seeds"] == [0, 1, 2]
    rows = list(csv.DictReader((out / "eval_hover.csv").open()))
    assert [r["label"] for r in rows] == labels
    assert float(rows[2]["ex_rmse_cm"]) == pytest.approx(js["rows"][labels[2]]["ex_rmse_cm"], rel=1e-5)
    md = (out / "eval_hover.md").read_text()
    assert all(f"| {lab}" in md for lab in labels)
    assert json.loads((out / "eval_hover.json").read_text())["rows"] == js["rows"]


def test_cli_evaluate_prints_table_default_out_and_plots(runs_root, tmp_path):
    run = tmp_path / "runs" / "mono-mlp-td3-s0"
    shutil.copytree(runs_root / "mono-mlp-td3-s0", run)
    assert default_out_dir(find_runs([run])) == run.parent / "eval"
    code, stdout, err = _run(["evaluate", str(run), "--trajectory", "figure8", "--duration", "0.2", "--paper",
                              "--plots"])
    assert code == 0, err
    lines = stdout.splitlines()
    assert lines[0].startswith("Flight test 'figure8': 0.20 s") and "e_x (cm)" in lines[1]
    assert lines[3].startswith(BASELINE_LABEL) and lines[4].startswith("Mono-MLP (TD3)")
    assert "paper Mod-EMLP" in stdout
    released = released_dir() is not None  # the shared folder beside the checkout (CI has it)
    assert ("released Mod-EMLP pair" in stdout and "released Mono-EMLP" in stdout) == released
    out = run.parent / "eval"
    assert (out / "eval_figure8.csv").is_file() and (out / "eval_figure8.md").is_file()
    figs = sorted(p.name for p in out.iterdir() if p.suffix in (".png", ".svg"))
    assert "learning_curves.png" in figs and "learning_curves.svg" in figs
    # baseline, the run and (with --paper) the two released actors where they are found, PNG and SVG each
    n_rows = 4 if released else 2
    assert sum(n.startswith("path_") for n in figs) == 2 * n_rows and sum(n.startswith("timeseries_") for n in figs) == 2 * n_rows
    assert all((out / n).stat().st_size > 1000 for n in figs)


def test_cli_evaluate_bad_input_exits_2(runs_root, tmp_path):
    code, _, err = _run(["evaluate", str(tmp_path / "missing")])
    assert code == 2 and "does not exist" in err
    code, _, err = _run(["evaluate", str(runs_root / "mono-mlp-td3-s0"), "--trajectory", "spiral"])
    assert code == 2 and "unknown trajectory" in err
    code, _, err = _run(["evaluate", "--duration", "-1"])
    assert code == 2 and "duration" in err


# -- crashes and trajectory parameters (issue 9) ---------------------------------------------------
def _write_mono_constant(dst, seed, action):
    """A Mono-MLP run whose actor outputs the constant pre-squash action ``action`` (f, M1, M2, M3)."""
    _write_mono_run(dst, seed=seed)
    state = torch.load(dst / "actor_mono.pt", weights_only=True)
    state = {k: torch.zeros_like(v) for k, v in state.items()}
    state["trunk.layers.4.bias"] = torch.tensor(action, dtype=torch.float32)
    torch.save(state, dst / "actor_mono.pt")


@pytest.fixture(scope="module")
def crash_root(tmp_path_factory):
    """Two seeds of one configuration: seed 0 holds mid thrust and no moment (flies 0.4 s), seed 1
    commands a full roll moment (spins past 2 pi rad/s within ~0.15 s: must crash)."""
    root = tmp_path_factory.mktemp("crash_runs")
    _write_mono_constant(root / "steady", 0, [0.0, 0.0, 0.0, 0.0])
    _write_mono_constant(root / "spinning", 1, [0.0, 5.0, 0.0, 0.0])
    return root


def test_a_crashing_seed_is_counted_and_left_out_of_the_mean(crash_root, tmp_path):
    ev = evaluate_runs([crash_root], trajectory="hover", duration=0.4)
    base, row = ev.rows
    assert base.n_crashed == 0 and base.crashed_text() == "0 of 1"
    assert row.n == 1 and row.n_crashed == 1 and row.n_failed == 0 and row.n_flights == 2
    steady, spinning = sorted(row.flights, key=lambda f: f.run.seed)
    assert not steady.crashed and steady.crash_time_s is None
    assert spinning.crashed and 0.0 < spinning.crash_time_s < 0.4
    assert all(math.isnan(v) for v in spinning.metrics.values())
    assert row.mean == pytest.approx(steady.metrics, rel=1e-12)  # the mean is the flight that did not crash
    assert row.representative() is steady
    # every output says "k of n crashed"
    plain = ev.table()
    assert "crashed" in plain.splitlines()[0]
    assert any(line.startswith(row.label) and "1 of 2" in line for line in plain.splitlines())
    assert any("1 of 2 flights crashed (seed 1 at" in n for n in ev.notes())
    table = list(csv.DictReader(io.StringIO(ev.csv_text())))
    assert (table[1]["n_crashed"], table[1]["n_flights"], table[1]["crashed"]) == ("1", "2", "1 of 2")
    assert table[0]["crashed"] == "0 of 1"
    assert float(table[1]["ex_rmse_cm"]) == pytest.approx(steady.metrics["ex_rmse_cm"], rel=1e-5)
    assert re.search(r"\|\s+1 of 2 \|", ev.markdown())
    d = ev.to_dict()
    assert d["crashed"][row.label] == {"n_crashed": 1, "n_flights": 2, "text": "1 of 2"}
    per_run = {r["seed"]: r for r in d["details"][row.label]["per_run"]}
    assert per_run[1]["crashed"] is True and per_run[1]["crash_time_s"] == pytest.approx(spinning.crash_time_s)
    assert all(v is None for v in per_run[1]["metrics"].values())
    assert per_run[0]["crashed"] is False and per_run[0]["crash_time_s"] is None
    json.dumps(d, allow_nan=False)
    paths = ev.save(tmp_path / "eval")
    assert json.loads(paths["json"].read_text())["crashed"] == d["crashed"]


def test_every_flight_crashed_gives_dashes_not_numbers(crash_root):
    ev = evaluate_runs([crash_root / "spinning"], trajectory="hover", duration=0.4)
    row = ev.rows[1]
    assert row.n == 0 and row.n_crashed == 1 and all(math.isnan(v) for v in row.mean.values())
    line = next(line for line in ev.table().splitlines() if line.startswith(row.label))
    assert "1 of 1" in line and line.count("–") == 6  # every column of the table's convention
    assert all(v is None for v in ev.to_dict()["rows"][row.label].values())
    assert row.representative() is row.flights[0]  # still shown in the figures, as a crash


def test_a_baseline_that_crashes_is_reported_not_raised():
    from equirotor.tasks import get_trajectory

    ev = evaluate_runs([], trajectory=get_trajectory("circle", radius=3.0, period=1.0), duration=3.0)
    base = ev.baseline
    assert base.n == 0 and base.n_crashed == 1 and base.flights[0].crashed
    assert ev.trajectory_params["radius"] == 3.0 and "radius = 3, period = 1" in ev.title()
    assert "1 of 1" in ev.table() and ev.to_dict()["rows"][BASELINE_LABEL]["ex_rmse_cm"] is None


def test_cli_evaluate_with_trajectory_params(crash_root, tmp_path):
    code, stdout, err = _run(["evaluate", str(crash_root / "steady"), "--trajectory", "circle", "--param",
                              "radius=1.5", "--param", "period=8", "--duration", "0.3", "--json",
                              "--out", str(tmp_path / "eval")])
    assert code == 0, err
    js = json.loads(stdout)
    assert js["trajectory"] == "circle"
    assert js["trajectory_params"]["radius"] == 1.5 and js["trajectory_params"]["period"] == 8.0
    assert js["trajectory_params"]["laps"] == 3.0  # the others at their defaults
    code, _, err = _run(["evaluate", "--trajectory", "circle", "--param", "radius=-2"])
    assert code == 2 and "radius" in err and "(0, 50] m" in err and "Traceback" not in err
    code, _, err = _run(["evaluate", "--trajectory", "figure8", "--param", "radius=2"])
    assert code == 2 and "radius" in err and "allowed" in err and "ay in" in err
