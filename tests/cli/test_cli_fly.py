import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from equirotor.cli import build_parser, main
from equirotor.evaluation import CRASH_KEYS, METRIC_KEYS, FlightLog

REPO = Path(__file__).resolve().parents[2]


def test_json_output_is_one_object_with_the_metric_keys(tmp_path, capsys):
    out = tmp_path / "f.npz"
    rc = main(["fly", "--controller", "geometric", "--trajectory", "hover", "--duration", "1", "--out", str(out),
               "--json", "--seed", "3"])
    assert rc == 0
    stdout = capsys.readouterr().out
    assert stdout.count("\n") == 1
    metrics = json.loads(stdout)
    assert list(metrics) == list(METRIC_KEYS) + list(CRASH_KEYS)
    assert all(isinstance(metrics[k], float) for k in METRIC_KEYS)
    assert metrics["crashed"] is False and metrics["crash_time_s"] is None
    assert metrics["n_crashed"] == 0 and metrics["n_vehicles"] == 1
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
    assert set(metrics) == set(METRIC_KEYS) | set(CRASH_KEYS)
    assert metrics["ex_rmse_cm"] < 5.0 and metrics["crashed"] is False
    assert (tmp_path / "log.npz").is_file()
    bad = _run(["fly", "--controller", "nonexistent"], tmp_path)
    assert bad.returncode == 2
    assert "unknown controller 'nonexistent'" in bad.stderr and "Traceback" not in bad.stderr
    assert bad.stdout == ""


# -- crashes and trajectory parameters (issue 9) ---------------------------------------------------
def test_fly_json_reports_a_crash_and_no_rmse(tmp_path, capsys):
    """A circle of 3 m at one lap per second needs ~120 m/s^2 of centripetal acceleration: the geometric
    controller cannot follow it, leaves the envelope during the ramp and must be reported as crashed."""
    out = tmp_path / "crash.npz"
    rc = main(["fly", "--trajectory", "circle", "--param", "radius=3", "--param", "period=1", "--duration", "3",
               "--json", "--out", str(out)])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["crashed"] is True and d["n_crashed"] == 1
    assert 0.0 < d["crash_time_s"] < 3.0
    assert all(d[k] is None for k in METRIC_KEYS)  # nothing averaged over the tumble
    log = FlightLog.load(out)
    assert log.crash_t[0] == pytest.approx(d["crash_time_s"])
    assert log.meta["trajectory_params"]["radius"] == 3.0 and log.meta["trajectory_params"]["period"] == 1.0


def test_fly_table_shows_the_crash(tmp_path, capsys):
    rc = main(["fly", "--trajectory", "circle", "--param", "radius=3", "--param", "period=1", "--duration", "3",
               "--n", "2", "--out", str(tmp_path / "c.npz")])
    assert rc == 0
    text = capsys.readouterr().out
    header, _, row = text.splitlines()[1:4]
    assert "crashed" in header.split()
    assert row.split()[:3] == ["geometric", "2", "of"] and "–" in row
    assert "2 of 2 vehicle(s) crashed" in text


def test_param_applies_a_circle_of_radius_1p5(tmp_path, capsys):
    out = tmp_path / "circle.npz"
    rc = main(["fly", "--trajectory", "circle", "--param", "radius=1.5", "--param", "yaw_rate=0.35",
               "--json", "--out", str(out)])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["crashed"] is False and d["ex_rmse_cm"] < 5.0
    log = FlightLog.load(out)
    laps = log.t >= 3.0  # after the 3 s radius ramp the reference and the vehicle fly the full radius
    np.testing.assert_allclose(np.linalg.norm(log.x_d[laps, 0, :2], axis=-1), 1.5, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(log.x[laps, 0, :2], axis=-1), 1.5, atol=0.01)
    heading = np.unwrap(np.arctan2(log.b1d[:, 0, 1], log.b1d[:, 0, 0]))
    np.testing.assert_allclose(np.diff(heading) / np.diff(log.t), 0.35, rtol=1e-9)
    assert log.meta["duration"] == pytest.approx(3.0 + 3 * 6.0)


@pytest.mark.parametrize(
    "args, needles",
    [
        (["--trajectory", "circle", "--param", "radiu=1.5"], ["radiu", "allowed", "radius", "yaw_rate"]),
        (["--trajectory", "circle", "--param", "radius=abc"], ["radius", "must be a number", "(0, 50] m"]),
        (["--trajectory", "circle", "--param", "radius=-1"], ["radius", "(0, 50] m", "-1"]),
        (["--trajectory", "circle", "--param", "radius=nan"], ["radius", "(0, 50] m"]),
        (["--trajectory", "figure8", "--param", "yaw_rate=10"], ["yaw_rate", "rad/s"]),
        (["--trajectory", "circle", "--param", "radius=1", "--param", "radius=2"], ["radius", "more than once"]),
        (["--trajectory", "stabilise", "--param", "radius=1"], ["radius", "allowed: none"]),
        (["--trajectory", "circle", "--param", "radius"], ["--param", "KEY=VALUE"]),
    ],
)
def test_bad_params_exit_2_naming_the_key(args, needles, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["fly", *args]) == 2
    err = capsys.readouterr()
    assert all(n in err.err for n in needles), err.err
    assert "Traceback" not in err.err and err.out == ""
    assert not (tmp_path / "runs").exists()  # nothing flown


def test_fly_table_of_a_policy_that_crashes(tmp_path, capsys, monkeypatch):
    """--policy flies a run's actors; one that commands zero thrust falls and the table says so."""
    from equirotor.evaluation import policy as P

    class Falling:
        name = "falling"

        def __call__(self, state, ref, dt):
            return np.zeros(state.n), np.zeros((state.n, 3))

    monkeypatch.setattr(P.PolicyController, "from_run", classmethod(lambda cls, run, **kw: Falling()))
    rc = main(["fly", "--policy", str(tmp_path), "--trajectory", "hover", "--duration", "2",
               "--out", str(tmp_path / "f.npz")])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line for line in lines[3:5]}
    assert rows["geometric"].split()[1:3] == ["0", "of"] and "–" not in rows["geometric"]
    assert rows["falling"].split()[1:4] == ["1", "of", "1"] and "–" in rows["falling"]
    assert any(line.startswith("falling: 1 of 1 vehicle(s) crashed") for line in lines)
    assert math.isfinite(FlightLog.load(tmp_path / "f.npz").crash_t[0])


def test_demo_suite_shows_both_modes_and_their_crashes(tmp_path, capsys, monkeypatch):
    """The demo's summary flies the named tests by the network alone and +ff, one column each, and
    counts the crashes of each (a zero-thrust stand-in crashes alone; the geometric controller stands
    in for +ff)."""
    from equirotor.cli import train as cli
    from equirotor.evaluation import policy as P

    class Falling:
        name = "falling"

        def __call__(self, state, ref, dt):
            return np.zeros(state.n), np.zeros((state.n, 3))

    monkeypatch.setattr(P.PolicyController, "from_run",
                        classmethod(lambda cls, run, feedforward=False, **kw: "geometric" if feedforward else Falling()))
    cli._print_flight_suite(tmp_path)
    lines = capsys.readouterr().out.splitlines()
    assert "network alone" in lines[1] and "+ff" in lines[1]
    rows = {line.split()[0]: line for line in lines[2:7]}
    assert set(rows) == {"hover", "takeoff", "landing", "circle", "figure8"}
    for row in rows.values():
        assert row.count("CRASHED at") == 1 and row.rstrip().endswith("no crash")
    assert lines[7].strip() == "crashed: 5 of 5 network alone, 0 of 5 +ff"


# -- the paper's yardstick on the command line (issue 22) ---------------------------------------------
from equirotor.evaluation.released import released_dir  # noqa: E402

RELEASED = released_dir()
needs_released = pytest.mark.skipif(RELEASED is None, reason="the paper authors' released actors are not found")


def test_json_carries_both_conventions(tmp_path, capsys):
    assert main(["fly", "--trajectory", "figure8", "--duration", "2", "--out", str(tmp_path / "f.npz"), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    for key in ("ex_axis_rmse_cm", "ev_axis_rmse_cms", "eW_axis_rmse_degs", "f_rms_N", "eb1_rmse_deg", "M3_absmax_Nm",
                "ex_rmse_cm", "ev_rmse_cms", "eW_rmse_degs", "f_mean_N"):
        assert isinstance(m[key], float), key


def test_metric_chooses_the_table_and_says_which(tmp_path, capsys):
    base = ["fly", "--trajectory", "hover", "--duration", "0.5", "--out", str(tmp_path / "f.npz")]
    assert main(base) == 0
    paper = capsys.readouterr().out
    assert "paper's convention" in paper and "e_x (cm)" in paper and "|e_x|" not in paper
    assert main(base + ["--metric", "norm"]) == 0
    norm = capsys.readouterr().out
    assert "norm convention" in norm and "|e_x| (cm)" in norm
    assert main(base + ["--metric", "norm", "--paper"]) == 2
    assert "paper's convention" in capsys.readouterr().err


@needs_released
def test_fly_actors_under_the_gym_rotor_convention(tmp_path, capsys):
    pair = [str(RELEASED / "MODUL_agent0.pt"), str(RELEASED / "MODUL_agent1.pt")]
    assert main(["fly", "--actors", *pair, "--convention", "gym-rotor", "--trajectory", "hover", "--duration", "1",
                 "--out", str(tmp_path / "f.npz")]) == 0
    text = capsys.readouterr().out
    assert "gym-rotor Mod pair" in text and "geometric" in text  # the baseline beside it
    rc = main(["fly", "--actors", pair[1], "--convention", "gym-rotor", "--trajectory", "hover", "--duration", "1"])
    assert rc == 2 and "MODUL_agent1.pt" in capsys.readouterr().err  # a yaw actor is no monolithic one
    assert main(["fly", "--actors", *pair, "--convention", "px4", "--duration", "1"]) == 2
    assert "px4" in capsys.readouterr().err
    assert main(["fly", "--actors", str(tmp_path / "nope.pt")]) == 2
    assert "nope.pt" in capsys.readouterr().err


@needs_released
def test_evaluate_actors_add_a_row(tmp_path, capsys):
    pair = [str(RELEASED / "MODUL_agent0.pt"), str(RELEASED / "MODUL_agent1.pt")]
    assert main(["evaluate", "--actors", *pair, "--trajectory", "hover", "--duration", "0.5", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "gym-rotor Mod pair" in out and "Geometric" in out
