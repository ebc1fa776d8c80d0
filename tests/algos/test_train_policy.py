"""Trained actors as controllers: the PolicyController reproduces the env's observations and
commanded wrench; `equirotor train` / `equirotor fly --policy` on the command line."""
import json

import numpy as np
import pytest
import torch

from equirotor.algos.config import make_config
from equirotor.algos.trainer import train
from equirotor.cli import main
from equirotor.evaluation.curves import make_eval_env
from equirotor.evaluation.policy import PolicyController, compare_with_geometric, load_actors

FAST = ["actor_hidden=8,8", "critic_hidden=16,16", "batch_size=32", "learning_starts=100", "eval_every=200",
        "eval_episodes=2", "eval_steps=50", "num_envs=4", "updates_per_step=0.25"]


@pytest.fixture(scope="module", params=["mono", "mod"])
def run_dir(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param) / "run"
    train(make_config(framework=request.param, net="mlp", total_steps=400, overrides=FAST), out=out, progress=False)
    return out, request.param


def test_controller_matches_the_env_step_by_step(run_dir):
    out, fw = run_dir
    ctrl = PolicyController.from_run(out)
    env = make_eval_env(fw, 3)
    obs, _ = env.reset(seed=11)
    ctrl.reset(3)
    dt = env.config.dt
    for k in range(40):
        mine = ctrl.observe(env.state, env.reference, dt)
        for a in env.agents:
            np.testing.assert_allclose(mine[a], obs[a], atol=2e-6, err_msg=f"obs {a} at step {k}")
        act = ctrl.actions(obs)
        f, M = ctrl.action_scale.mono_wrench(act["mono"]) if fw == "mono" else ctrl.action_scale.modular_wrench(
            act["trans"], act["yaw"], env.state.R, env.state.Omega)
        f_env, M_env = env.physical_action({a: v.astype(np.float32) for a, v in act.items()})
        np.testing.assert_allclose(f, f_env, atol=1e-4)
        np.testing.assert_allclose(M, M_env, atol=1e-5)
        obs, _, term, trunc, _ = env.step({a: v.astype(np.float32) for a, v in act.items()})
        if (term | trunc).any():
            break
    # the actors are the trainer's: same outputs as the algorithm's deterministic policy
    actors, meta = load_actors(out)
    assert set(actors) == set(env.agents) and all(m["build_spec"]["framework"] == fw for m in meta.values())


def test_compare_with_geometric_rows(run_dir):
    out, _ = run_dir
    rows = compare_with_geometric(out, "hover", duration=0.3)
    assert list(rows)[0] == "geometric" and len(rows) == 2
    assert rows["geometric"]["crashed"] is False
    for m in rows.values():
        # a barely trained policy may tumble: then it is reported as crashed, with no metrics
        assert m["crashed"] or np.isfinite(m["f_mean_N"])
        assert m["crashed"] == (not np.isfinite(m["f_mean_N"]))


def test_cli_train_then_fly_policy(tmp_path, capsys):
    out = tmp_path / "cli_run"
    rc = main(["train", "--preset", "mod-mlp", "--steps", "200", "--out", str(out), "--no-progress", "--seed", "2"]
              + [x for o in FAST for x in ("--set", o)])
    assert rc == 0
    text = capsys.readouterr().out
    assert str(out) in text and "benchmark" in text
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert (cfg["framework"], cfg["net"], cfg["seed"], cfg["total_steps"], cfg["batch_size"]) == ("mod", "mlp", 2, 200, 32)
    rc = main(["fly", "--policy", str(out), "--trajectory", "hover", "--duration", "0.25", "--json",
               "--out", str(tmp_path / "f.npz")])
    assert rc == 0
    metrics = json.loads(capsys.readouterr().out)
    assert "ex_rmse_cm" in metrics
    rc = main(["fly", "--policy", str(out), "--trajectory", "hover", "--duration", "0.25",
               "--out", str(tmp_path / "g.npz")])
    table = capsys.readouterr().out
    assert rc == 0 and "geometric" in table and "mod-mlp" in table
    # with the reference feed-forward (definitions §9): labelled +ff; on a fixed goal it changes nothing
    rc = main(["fly", "--policy", str(out), "--trajectory", "hover", "--duration", "0.25", "--feedforward",
               "--out", str(tmp_path / "h.npz")])
    table_ff = capsys.readouterr().out
    assert rc == 0 and "+ff" in table_ff
    rc = main(["fly", "--policy", str(out), "--trajectory", "hover", "--duration", "0.25", "--feedforward",
               "--json", "--out", str(tmp_path / "h.npz")])
    assert rc == 0 and json.loads(capsys.readouterr().out)["ex_rmse_cm"] == pytest.approx(metrics["ex_rmse_cm"], rel=1e-9)
    # resume to a longer total continues the same run directory
    rc = main(["train", "--resume", str(out), "--steps", "400", "--no-progress"])
    assert rc == 0 and "400 env steps" in capsys.readouterr().out
    assert (out / "eval.csv").read_text().splitlines()[-1].startswith("400,")
    # no segment boundary yet (default segment = num_envs x 4000 steps): the checkpoint is the initial one
    assert torch.load(out / "checkpoint.pt", weights_only=True)["env_steps"] == 0


@pytest.mark.parametrize("argv, words", [
    (["train", "--preset", "mod-cnn"], ["unknown preset"]),
    (["train", "--set", "td3.policy_delay=0"], ["td3.policy_delay"]),
    (["train", "--set", "nonsense"], ["key=value"]),
    (["train", "--resume", "nowhere_dir"], ["checkpoint.pt"]),
    (["train", "--resume", "x", "--seed", "3"], ["--resume", "seed"]),
    (["train", "--seeds", "3-1"], ["--seeds"]),
    (["fly", "--policy", "nowhere_dir"], ["--policy"]),
])
def test_cli_errors_are_clear(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err


def test_cli_trains_several_seeds_in_spawned_processes(tmp_path, capsys):
    root = tmp_path / "seeds"
    rc = main(["train", "--preset", "mono-mlp", "--steps", "120", "--seeds", "0-1", "--processes", "2",
               "--out", str(root)] + [x for o in FAST for x in ("--set", o)])
    assert rc == 0
    dirs = sorted(p.name for p in root.iterdir())
    assert dirs == ["mono-mlp-td3-s0", "mono-mlp-td3-s1"]
    curves = [(root / d / "eval.csv").read_text() for d in dirs]
    assert curves[0] != curves[1]  # different seeds, different runs
    for d in dirs:
        assert json.loads((root / d / "config.json").read_text())["config"]["seed"] == int(d[-1])
    assert capsys.readouterr().out.count("benchmark") == 2


def test_readers_of_a_run_use_its_kept_policy_and_last_holds_the_final_one(run_dir):
    """best/ is the run's result (highest benchmark so far): fly --policy, evaluate and export read it
    through the run directory; last/ holds the latest actors."""
    from equirotor.algos.actor_files import load_run, policy_dir

    out, fw = run_dir
    assert policy_dir(out) == out / "best"
    best = json.loads(next((out / "best").glob("actor_*.json")).read_text())
    last = json.loads(next((out / "last").glob("actor_*.json")).read_text())
    rows = [r for r in (out / "eval.csv").read_text().splitlines()[1:]]
    top = max(rows, key=lambda r: float(r.split(",")[1]))
    assert best["env_steps"] == int(top.split(",")[0])            # the benchmark peak
    assert last["env_steps"] == int(rows[-1].split(",")[0])        # the end of the run
    run = load_run(out)
    assert run.run_dir == out / "best" and run.env_config is not None
    ctrl = PolicyController.from_run(out)
    state = torch.load(out / "best" / f"actor_{run.agents[0]}.pt", weights_only=True)
    got = ctrl.actors[run.agents[0]].state_dict()
    assert all(torch.equal(got[k], state[k]) for k in state)
    assert load_run(out / "last").run_dir == out / "last"


def test_an_interrupted_run_keeps_its_best_policy(tmp_path):
    out = tmp_path / "stopped"
    cfg = make_config(framework="mod", net="mlp", total_steps=2000, overrides=FAST)
    train(cfg, out=out, progress=False, stop_at=600)                # what a kill mid-run leaves behind
    assert (out / "best" / "actor_trans.pt").is_file()
    assert PolicyController.from_run(out) is not None
