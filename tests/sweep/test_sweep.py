"""equirotor sweep: grid validation, local and Ray backends, idempotence, kill -9 and resume, reports."""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from equirotor.cli import main
from equirotor.sweep import GridSpec, SweepError, load_grid_toml, load_sweep, run_sweep

# tiny runs (as tests/test_train_resume.py): a checkpoint and an evaluation every 400 env steps
FAST = ["actor_hidden=8,8", "critic_hidden=16,16", "batch_size=32", "learning_starts=200", "eval_every=400",
        "eval_episodes=3", "eval_steps=60", "checkpoint_every=400", "num_envs=4", "log_every=200",
        "updates_per_step=0.25"]
STEPS = 2000
NAMES = ["mod-mlp-td3-s0", "mod-mlp-td3-s1", "mono-mlp-td3-s0", "mono-mlp-td3-s1"]
EXPECTED_STEPS = list(range(0, STEPS + 1, 400))


def grid_args(out, *extra):
    sets = [a for o in FAST for a in ("--set", o)]
    return ["sweep", "--presets", "mono-mlp,mod-mlp", "--algos", "td3", "--seeds", "0-1", "--steps", str(STEPS),
            *sets, "--out", str(out), "--no-progress", *extra]


def eval_steps(run_dir):
    lines = (run_dir / "eval.csv").read_text().splitlines()[1:]
    return [int(line.split(",", 1)[0]) for line in lines]


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "grid"
    rc = main(grid_args(out, "--processes", "2"))
    return out, rc


def snapshot(root):
    return {p: p.stat().st_mtime_ns for p in root.rglob("*")
            if p.is_file() and p.name not in ("sweep.json", ".sweep.lock")}


@pytest.mark.slow
def test_local_sweep_writes_run_dirs_and_sweep_json_and_a_rerun_trains_nothing(swept, capsys):
    out, rc = swept
    assert rc == 0
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == NAMES
    state = load_sweep(out)
    assert sorted(state.runs) == NAMES
    for r in state.runs.values():
        assert r.status == "done" and r.env_steps == STEPS and r.total_steps == STEPS and r.error is None
        assert 0.0 <= r.best_benchmark <= 1.0 and r.wall_s > 0 and r.overrides == FAST
        assert (r.preset, r.algo) in {("mono-mlp", "td3"), ("mod-mlp", "td3")} and r.seed in (0, 1)
        assert eval_steps(out / r.dir) == EXPECTED_STEPS
        assert json.loads((out / r.dir / "config.json").read_text())["config"]["seed"] == r.seed
    before = snapshot(out)
    capsys.readouterr()
    assert main(grid_args(out)) == 0
    text = capsys.readouterr().out
    assert "4 finished (skipped), 0 to train" in text and ": done" not in text
    assert snapshot(out) == before
    assert all(r.status == "done" for r in load_sweep(out).runs.values())


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads worker states from /proc")
def test_kill9_of_the_sweep_then_rerun_resumes_bit_exact_without_gaps(swept, tmp_path):
    ref, _ = swept
    out = tmp_path / "grid"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # one worker each time: every warm-up (imports, first torch optimiser) costs seconds of CPU
    proc = subprocess.Popen([sys.executable, "-m", "equirotor.cli", *grid_args(out, "--processes", "1")], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while True:  # kill once a run is past its first checkpoint (row at 800 written) and not finished
            counts = [len(eval_steps(out / n)) for n in NAMES if (out / n / "eval.csv").is_file()]
            if any(3 <= c < len(EXPECTED_STEPS) for c in counts):
                break
            assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended before it could be killed"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    state = load_sweep(out)
    workers = [r.pid for r in state.runs.values() if r.status == "running" and r.pid]
    assert workers, "sweep.json shows no running run at the kill"
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in workers):  # orphaned workers stop writing into the run dirs
        assert time.monotonic() < deadline, "worker processes outlived the killed sweep"
        time.sleep(0.05)

    assert main(grid_args(out, "--processes", "1")) == 0
    state = load_sweep(out)
    assert all(r.status == "done" and r.env_steps == STEPS for r in state.runs.values())
    assert any(r.resumed_from for r in state.runs.values()), "no run was resumed from a checkpoint"
    for name in NAMES:
        assert eval_steps(out / name) == EXPECTED_STEPS  # no gaps, no duplicates
        # bit-exact: the same curve as the uninterrupted sweep
        assert (out / name / "eval.csv").read_bytes() == (ref / name / "eval.csv").read_bytes(), name


@pytest.mark.slow
def test_ray_backend_runs_the_grid_on_a_local_instance(swept, tmp_path):
    pytest.importorskip("ray")
    ref, _ = swept
    out = tmp_path / "grid"
    spec = GridSpec(presets="mono-mlp,mod-mlp", algos="td3", seeds="0-1", steps=STEPS, overrides=FAST, out=out,
                    backend="ray")
    state = run_sweep(spec, progress=False)
    assert sorted(state.runs) == NAMES
    assert all(r.status == "done" and r.env_steps == STEPS for r in load_sweep(out).runs.values())
    for name in NAMES:
        assert (out / name / "eval.csv").read_bytes() == (ref / name / "eval.csv").read_bytes(), name


@pytest.mark.slow
def test_a_failed_run_is_reported_and_the_others_go_on(tmp_path, capsys):
    out = tmp_path / "grid"
    bad = out / "mono-mlp-td3-s1"
    bad.mkdir(parents=True)
    (bad / "checkpoint.pt").write_bytes(b"not a checkpoint")
    sets = [a for o in FAST for a in ("--set", o)]
    rc = main(["sweep", "--presets", "mono-mlp", "--algos", "td3", "--seeds", "0,1", "--steps", "800", *sets,
               "--out", str(out), "--processes", "1", "--no-progress"])
    assert rc == 1
    text = capsys.readouterr().out
    assert "mono-mlp-td3-s1: FAILED:" in text and "mono-mlp-td3-s0: done" in text
    runs = load_sweep(out).runs
    assert runs["mono-mlp-td3-s0"].status == "done" and runs["mono-mlp-td3-s0"].env_steps == 800
    assert runs["mono-mlp-td3-s1"].status == "failed" and runs["mono-mlp-td3-s1"].error
    assert runs["mono-mlp-td3-s1"].traceback


def test_a_run_dir_with_another_config_is_left_alone(swept, tmp_path, capsys):
    ref, _ = swept
    out = tmp_path / "grid"
    shutil.copytree(ref, out)
    before = snapshot(out)
    assert main(grid_args(out, "--set", "batch_size=16")) == 1
    assert "batch_size = 32 there, 16 in this grid" in capsys.readouterr().out
    assert snapshot(out) == before
    assert all(r.status == "failed" for r in load_sweep(out).runs.values())


@pytest.mark.parametrize("args, field", [
    (["--presets", "mono-xyz"], "presets: unknown name 'mono-xyz'"),
    (["--algos", "td3,dqn"], "algos: unknown name 'dqn'"),
    (["--seeds", ""], "seeds is empty"),
    (["--seeds", "3-1"], "seeds:"),
    (["--set", "batchsize=3"], "overrides: unknown config field 'batchsize'"),
    (["--set", "td3.tau=7"], "overrides: td3.tau must be"),
    (["--set", "nokey"], "overrides: 'nokey' must look like KEY=VALUE"),
    (["--set", "seed=4"], "overrides: seed is set by the grid's seeds field"),
    (["--steps", "0"], "steps must be an int >= 1"),
    (["--processes", "0"], "processes must be an int >= 1"),
    (["--address", "auto"], "address is only used with backend = 'ray'"),
])
def test_bad_grid_flags_name_the_field(tmp_path, capsys, args, field):
    base = {"--presets": "mono-mlp", "--algos": "td3", "--seeds": "0-1", "--out": str(tmp_path / "g")}
    opts = dict(base)
    extra = []
    for k, v in zip(args[::2], args[1::2]):
        if k in opts:
            opts[k] = v
        else:
            extra += [k, v]
    argv = ["sweep", *[a for kv in opts.items() for a in kv], *extra]
    assert main(argv) == 2
    assert field in capsys.readouterr().err
    assert not (tmp_path / "g").exists()


def test_missing_flags_name_the_field(tmp_path, capsys):
    assert main(["sweep", "--algos", "td3", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert "presets is required" in capsys.readouterr().err
    assert main(["sweep", "--presets", "mono-mlp", "--algos", "td3", "--seeds", "0"]) == 2
    assert "out is required" in capsys.readouterr().err


def test_toml_grid_equals_the_flags_and_bad_files_name_the_key(tmp_path, capsys):
    good = tmp_path / "grid.toml"
    good.write_text('presets = ["mono-mlp", "mod-emlp"]\nalgos = ["td3", "ppo"]\nseeds = "0-2"\nsteps = 5000\n'
                    'quick = true\noverrides = ["batch_size=64"]\nout = "runs/x"\nprocesses = 2\n')
    spec = load_grid_toml(good, out=tmp_path / "elsewhere")
    assert spec == GridSpec(presets=("mono-mlp", "mod-emlp"), algos=("td3", "ppo"), seeds=(0, 1, 2), steps=5000,
                            quick=True, overrides=("batch_size=64",), out=tmp_path / "elsewhere", processes=2)
    assert [r.name for r in spec.runs()][:2] == ["mono-mlp-td3-quick-s0", "mono-mlp-td3-quick-s1"]
    assert spec.runs()[0].config["td3"]["tau"] == 0.05 and spec.runs()[0].config["batch_size"] == 64

    cases = {
        'presets = ["mono-mlp"]\nalgos = ["td3"]\nsedes = "0-1"\nout = "x"\n': "unknown key 'sedes'",
        'presets = ["mono-mlp"]\nalgos = ["td3"]\nseeds = []\nout = "x"\n': "seeds is empty",
        'presets = ["mono-mlp"]\nalgos = ["td3"]\nseeds = [0]\nout = "x"\noverrides = ["gamma=2"]\n': "overrides: gamma",
        'presets = ["mono-mlp"]\nalgos = ["td3"]\nseeds = [0]\nout = "x"\nquick = "yes"\n': "quick must be true or false",
        'presets = ["mono-mlp"]\nalgos = ["td3"]\nout = "x"\n': "seeds is required",
        'presets = ["mono-mlp"\n': "not valid TOML",
    }
    for i, (text, msg) in enumerate(cases.items()):
        bad = tmp_path / f"bad{i}.toml"
        bad.write_text(text)
        with pytest.raises(SweepError, match=re.escape(msg)):
            load_grid_toml(bad)
        assert main(["sweep", str(bad)]) == 2
        err = capsys.readouterr().err
        assert msg in err and str(bad) in err
    assert main(["sweep", str(good), "--seeds", "0"]) == 2
    assert "not both" in capsys.readouterr().err


def test_ray_backend_without_ray_says_how_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    assert main(["sweep", "--presets", "mono-mlp", "--algos", "td3", "--seeds", "0", "--out", str(tmp_path / "g"),
                 "--backend", "ray"]) == 2
    assert 'pip install -e ".[ray]"' in capsys.readouterr().err


@pytest.mark.slow
def test_evaluate_and_report_accept_the_sweep_directory(swept, tmp_path, capsys):
    out, _ = swept
    assert main(["evaluate", str(out), "--trajectory", "hover", "--duration", "0.5", "--json",
                 "--out", str(tmp_path / "eval")]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert any("Mono-MLP (TD3)" in k for k in rows) and any("Mod-MLP (TD3)" in k for k in rows)
    page = tmp_path / "report.html"
    assert main(["report", str(out), "-o", str(page), "--trajectory", "hover", "--duration", "0.5",
                 "--extra-trajectories", "circle", "--no-timeseries", "--column", "benchmark"]) == 0
    html = page.read_text()
    assert "Sweep grid" in html and "2/2 done" in html and "Flight test: circle" in html
    assert "Learning curves" in html and html.count("data:image/png") >= 1


def test_nothing_below_the_cli_imports_the_sweep_package():
    pkg = Path(__file__).resolve().parents[2] / "equirotor"
    pattern = re.compile(r"(from\s+(\.+|equirotor\.)sweep\b|import\s+equirotor\.sweep\b|from\s+\.\.?\s+import\s+sweep\b)")
    offenders = [str(p.relative_to(pkg)) for p in pkg.rglob("*.py")
                 if p.parts[-2] not in ("sweep", "cli") and pattern.search(p.read_text())]
    assert offenders == []
