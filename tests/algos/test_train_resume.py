"""Trainer: run directory contents, collection (final_obs, truncation at segment cuts), bit-exact resume."""
import csv
import json

import pytest
import torch

from equirotor.algos.config import make_config
from equirotor.algos.trainer import CHECKPOINT, Trainer, load_checkpoint, parse_seeds, resume, train

FAST = ["actor_hidden=8,8", "critic_hidden=16,16", "batch_size=32", "learning_starts=200", "eval_every=400",
        "eval_episodes=3", "eval_steps=60", "checkpoint_every=400", "num_envs=4", "log_every=200", "updates_per_step=0.25"]


def cfg(total, fw="mod", extra=()):
    return make_config(framework=fw, net="mlp", total_steps=total, overrides=FAST + list(extra))


def read(path):
    return path.read_text()


def all_tensors(state, prefix=""):
    out = {}
    if isinstance(state, dict):
        for k, v in state.items():
            out.update(all_tensors(v, f"{prefix}/{k}"))
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            out.update(all_tensors(v, f"{prefix}/{i}"))
    elif isinstance(state, torch.Tensor):
        out[prefix] = state
    else:
        out[prefix] = state
    return out


def assert_same_state(a, b):
    ta, tb = all_tensors(a), all_tensors(b)
    assert ta.keys() == tb.keys()
    for k in ta:
        if isinstance(ta[k], torch.Tensor):
            assert torch.equal(ta[k], tb[k]), k
        else:
            assert ta[k] == tb[k], k


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "run"
    res = train(cfg(2000), out=out, progress=False)
    return out, res


def test_run_directory_contents(uninterrupted):
    out, res = uninterrupted
    assert res.env_steps == 2000
    for name in ("config.json", "eval.csv", "timing.csv", CHECKPOINT, "actor_trans.pt", "actor_yaw.pt",
                 "actor_trans.json", "actor_yaw.json"):
        assert (out / name).is_file(), name
    assert any((out / "tb").iterdir())
    meta = json.loads(read(out / "config.json"))
    assert meta["config"]["total_steps"] == 2000 and meta["problem"]["agents"] == ["trans", "yaw"]
    rows = list(csv.DictReader((out / "eval.csv").open()))
    assert [int(r["step"]) for r in rows] == [0, 400, 800, 1200, 1600, 2000]
    for r in rows:
        assert 0.0 <= float(r["benchmark"]) <= 1.0
    ck = torch.load(out / CHECKPOINT, weights_only=True)
    assert ck["env_steps"] == 2000 and ck["algo"]["algo"] == "td3"
    actor = torch.load(out / "actor_trans.pt", weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in actor.values())
    side = json.loads(read(out / "actor_yaw.json"))
    assert side["build_spec"]["agent"] == "yaw" and side["build_spec"]["family"] == "mlp"
    assert side["obs_dim"] == 3 and side["act_dim"] == 1 and "action_scale" in side
    # best/: the actors of the highest evaluation
    best = json.loads(read(out / "best" / "actor_trans.json"))
    top = max(rows, key=lambda r: float(r["benchmark"]))
    assert best["benchmark"] == pytest.approx(float(top["benchmark"]), abs=1e-6)
    assert best["env_steps"] == int(top["step"]) and (out / "best" / "actor_yaw.pt").is_file()


@pytest.mark.parametrize("k", [800, 1000])  # on a segment boundary, and between two (resumes from 800)
def test_resume_reproduces_the_uninterrupted_run_bit_for_bit(tmp_path, uninterrupted, k):
    full, _ = uninterrupted
    out = tmp_path / "run"
    train(cfg(k), out=out, progress=False)
    res = resume(out, total_steps=2000, progress=False)
    assert res.env_steps == 2000
    assert read(out / "eval.csv") == read(full / "eval.csv")
    assert_same_state(load_checkpoint(out)["algo"], load_checkpoint(full)["algo"])
    for a in ("trans", "yaw"):
        for f in (f"actor_{a}.pt", f"best/actor_{a}.pt"):
            sa = torch.load(out / f, weights_only=True)
            sb = torch.load(full / f, weights_only=True)
            assert all(torch.equal(sa[n], sb[n]) for n in sa)


def test_interrupted_run_resumes_from_its_last_checkpoint(tmp_path, uninterrupted):
    full, _ = uninterrupted
    out = tmp_path / "run"
    t = Trainer(cfg(2000), out, progress=False)
    t.run(stop_at=1300)  # dies between checkpoints 1200 and 1600, eval rows beyond 1200 written
    assert load_checkpoint(out)["env_steps"] == 1200
    resume(out, progress=False)
    assert read(out / "eval.csv") == read(full / "eval.csv")
    assert_same_state(load_checkpoint(out)["algo"], load_checkpoint(full)["algo"])


def test_a_fresh_run_refuses_an_existing_run_dir(uninterrupted):
    out, _ = uninterrupted
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg(2000), out=out, progress=False)
    with pytest.raises(FileNotFoundError, match="checkpoint.pt"):
        resume(out / "nowhere", progress=False)


def test_collection_stores_true_successors_and_truncates_at_segment_cuts(tmp_path):
    c = cfg(2400, fw="mono", extra=["env.max_steps_train=60", "learning_starts=100000", "eval_every=100000"])
    t = Trainer(c, tmp_path / "run", progress=False)
    t.run()
    buf = t.algo.buffer
    b = buf.rows_to_batch(buf.data[: len(buf)])
    N = 4
    obs, nxt = b.obs["mono"].reshape(-1, N, 23), b.next_obs["mono"].reshape(-1, N, 23)
    term, trunc = b.terminated.reshape(-1, N), b.truncated.reshape(-1, N)
    ended = (term + trunc) > 0
    cont = ~ended[:-1]
    # rows that go on: the stored successor is the next stored observation of the same vehicle
    assert torch.equal(nxt[:-1][cont], obs[1:][cont])
    # rows that ended: the successor is the ended episode's last observation, not the reset one
    assert not torch.equal(nxt[:-1][~cont], obs[1:][~cont])
    steps_per_vehicle = 400 // N
    assert torch.all(trunc[steps_per_vehicle - 1::steps_per_vehicle] == 1)  # segment cut: every vehicle
    assert trunc.sum() > 6 * N  # and the 60-step time limit in between
    assert term.sum() > 0       # random actions crash


def test_parse_seeds():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("0,3, 5") == [0, 3, 5]
    assert parse_seeds("0-1,7") == [0, 1, 7]
    for bad in ("", "a", "3-1", "1,1", "-2"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)


# ---- a damaged checkpoint (issue 23 item 5) -------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One segment of a tiny run: checkpoint.pt, best/, last/ and eval.csv (rows at 0 and 400)."""
    out = tmp_path_factory.mktemp("tiny") / "run"
    train(cfg(400), out=out, progress=False)
    return out


def _damage(run, tmp_path, how):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    path = copy / CHECKPOINT
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif how == "garbage":
        path.write_bytes(b"\x00not a checkpoint\xff" * 64)
    elif how == "missing-keys":
        torch.save({"version": 1, "env_steps": 400}, path)
    elif how == "not-a-dict":
        torch.save([1, 2, 3], path)
    elif how == "wrong-algo":
        ck = torch.load(path, weights_only=True)
        ck["algo"] = {"algo": "td3"}
        torch.save(ck, path)
    return copy


@pytest.mark.parametrize("how", ["truncated", "garbage", "missing-keys", "not-a-dict", "wrong-algo"])
def test_a_damaged_checkpoint_gives_a_clear_error(tiny_run, tmp_path, capsys, how):
    from equirotor.algos.trainer import CheckpointError
    from equirotor.cli import main

    run = _damage(tiny_run, tmp_path, how)
    before = (run / "eval.csv").read_text()
    with pytest.raises(CheckpointError) as err:
        resume(run, progress=False)
    assert isinstance(err.value, ValueError)
    msg = str(err.value)
    assert str(run / CHECKPOINT) in msg and "Traceback" not in msg
    assert "best/ (the best policy so far) present: actor_trans.pt, actor_yaw.pt" in msg
    assert "last/ (the latest policy) present" in msg and "eval.csv (the learning curve) present, 2 row(s)" in msg
    assert "--steps" in msg and "fresh run" in msg
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    cli = capsys.readouterr().err
    assert cli.startswith("equirotor train: error: ") and "checkpoint.pt" in cli and "Traceback" not in cli
    assert "best/" in cli and "last/" in cli and "eval.csv" in cli
    assert (run / "eval.csv").read_text() == before  # nothing of the run was touched


def test_a_damaged_checkpoint_says_what_is_missing(tiny_run, tmp_path):
    import shutil

    from equirotor.algos.trainer import CheckpointError

    run = _damage(tiny_run, tmp_path, "garbage")
    shutil.rmtree(run / "best")
    (run / "eval.csv").unlink()
    with pytest.raises(CheckpointError, match="torch.load fails") as err:
        load_checkpoint(run)
    msg = str(err.value)
    assert "best/ (the best policy so far) missing" in msg and "eval.csv (the learning curve) missing" in msg
    assert "last/ (the latest policy) present" in msg and f"fly --policy {run / 'last'}" in msg
