import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from equirotor.cli import build_parser, main
from equirotor.evaluation import METRIC_KEYS, FlightLog

REPO = Path(__file__).resolve().parents[1]


def test_json_output_is_one_object_with_the_metric_keys(tmp_path, capsys):
    out = tmp_path / "f.npz"
    rc = main(["fly", "--controller", "geometric", "--trajectory", "hover", "--duration", "1", "--out", str(out),
               "--json", "--seed", "3"])
    assert rc == 0
    stdout = capsys.readouterr().out
    assert stdout.count("\n") == 1
    metrics = json.loads(stdout)
    assert list(metrics) == list(METRIC_KEYS)
    assert all(isinstance(v, float) for v in metrics.values())
    log = FlightLog.load(out)
    assert log.n_samples == 200
    assert log.meta["controller"] == "geometric" and log.meta["seed"] == 3


def test_plain_table_and_default_output_path(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rc = main(["fly", "--controller", "geometric-decoupled", "--trajectory", "takeoff", "--duration", "0.5",
               "--paper", "--csv", "f.csv"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "e_x (cm)" in text and "geometric-decoupled" in text and "paper Mod-EMLP" in text
    saved = tmp_path / "runs" / "flights" / "geometric-decoupled_takeoff.npz"
    assert saved.is_file() and str(Path("runs") / "flights" / saved.name) in text
    assert (tmp_path / "f.csv").is_file()
    assert FlightLog.load(saved).meta["trajectory"] == "takeoff"


@pytest.mark.parametrize(
    "args, message",
    [
        (["fly", "--controller", "pid"], "unknown controller 'pid'"),
        (["fly", "--trajectory", "spiral"], "unknown trajectory 'spiral'"),
        (["fly", "--duration", "-2"], "duration"),
        (["fly", "--n", "0"], "n must be"),
        (["fly", "--duration", "abc"], "invalid float"),
        (["launch"], "invalid choice"),
        ([], "usage"),
    ],
)
def test_errors_exit_with_code_2_and_a_message(args, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr()
    assert message in err.err
    assert "Traceback" not in err.err and err.out == ""


def test_help_exits_zero(capsys):
    assert main(["fly", "--help"]) == 0
    assert "--trajectory" in capsys.readouterr().out


def test_parser_has_one_entry_per_subcommand():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "fly" in sub.choices


def _run(args, cwd):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "equirotor.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


def test_subprocess_json_and_error_exit_code(tmp_path):
    ok = _run(["fly", "--controller", "geometric", "--trajectory", "figure8", "--duration", "2", "--json",
               "--out", "log.npz"], tmp_path)
    assert ok.returncode == 0, ok.stderr
    metrics = json.loads(ok.stdout)
    assert set(metrics) == set(METRIC_KEYS)
    assert metrics["ex_rmse_cm"] < 5.0
    assert (tmp_path / "log.npz").is_file()
    bad = _run(["fly", "--controller", "nonexistent"], tmp_path)
    assert bad.returncode == 2
    assert "unknown controller 'nonexistent'" in bad.stderr and "Traceback" not in bad.stderr
    assert bad.stdout == ""
