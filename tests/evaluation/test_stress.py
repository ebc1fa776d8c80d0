"""Robustness suite (issue 5 item 4): every condition on a small budget for the geometric controller
and policies (built with the nets builders, and a run directory written by the trainer), the
simulation path against the training environment, realism reaching the baseline, parameter errors,
rotation equivariance (equivariant policies identical across angles, an MLP not), the CLI, and clear
errors for bad input."""
from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from equirotor.dynamics import QuadParams
from equirotor.envs import EnvConfig, QuadVecEnv, RealismConfig
from equirotor.envs.layout import AGENTS
from equirotor.evaluation import stress as S
from equirotor.evaluation.policy import PolicyController
from equirotor.evaluation.stress import (
    CONDITIONS, Condition, StressConfig, build_episodes, get_conditions, rotation_conditions, run_stress, simulate,
    stress_runs,
)
from equirotor.nets import build_actor
from equirotor.tasks import tracking_errors

SMALL = StressConfig(episodes=2, duration=0.1)


def policy(framework: str, family: str, seed: int = 0, out_gain: float = 1.0, name=None) -> PolicyController:
    """A random-weight deterministic policy (nets builders), as a controller."""
    torch.manual_seed(seed)
    actors = {a: build_actor(framework, a, family, out_gain=out_gain).eval() for a in AGENTS[framework]}
    return PolicyController(actors, framework, name=name or f"{framework}-{family}")


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A tiny mono-MLP TD3 run (a few hundred env steps) written by the trainer."""
    from equirotor.algos.config import make_config
    from equirotor.algos.trainer import train

    out = tmp_path_factory.mktemp("stress") / "mono-mlp-td3"
    cfg = make_config("mono-mlp", algo="td3", seed=0, total_steps=192, num_envs=4, learning_starts=64,
                      eval_every=10**6, eval_episodes=1, batch_size=32, buffer_size=256, checkpoint_every=192)
    train(cfg, out=out, progress=False)
    return out


# ---- conditions ----------------------------------------------------------------------------------------

def test_standard_conditions_are_documented_with_their_magnitudes():
    names = S.condition_names()
    assert names[0] == "nominal" and len(names) == len(set(names))
    doc = S.__doc__
    for name, c in CONDITIONS.items():
        assert c.description and (name in doc or c.kind == "rotation")
        mags = c.magnitudes()
        assert (mags == {}) == (name == "nominal")
        json.dumps(c.as_dict())
    off = RealismConfig()
    realism = {n: c for n, c in CONDITIONS.items() if c.kind == "realism"}
    assert set(realism) == {"motor_lag", "action_latency", "obs_latency", "sensor_noise", "wind_gusts", "drag",
                            "impulses"}
    for c in realism.values():
        assert c.realism.enabled and c.realism != off and not c.param_fields and c.rotation_deg == 0
    assert realism["motor_lag"].realism.motor_tau == 0.03
    assert realism["action_latency"].realism.action_delay == 4 and realism["obs_latency"].realism.obs_delay == 4
    assert realism["wind_gusts"].realism.gust_std > 0 and realism["wind_gusts"].realism.has_disturbance
    assert realism["impulses"].realism.impulse_rate > 0
    for c in (CONDITIONS[n] for n in ("mass_error", "inertia_error", "arm_error", "ctf_error", "param_error")):
        assert c.kind == "params" and c.param_error == S.PARAM_ERROR == 0.2 and not c.realism.enabled
    assert CONDITIONS["param_error"].param_fields == ("m", "J", "d", "c_tf")
    rots = [c for c in CONDITIONS.values() if c.kind == "rotation"]
    assert [c.rotation_deg for c in rots] == list(S.ROTATION_ANGLES_DEG) == [0, 45, 90, 135, 180]
    assert [c.heading_offset_deg for c in CONDITIONS.values() if c.kind == "heading"] == [90.0, 150.0]


def test_episodes_of_each_condition():
    cfg = StressConfig(episodes=6, seed=3)
    names = ["nominal", "heading150", "rot90", "mass_error", "param_error", "motor_lag"]
    batches = build_episodes(names, cfg)
    assert len(batches) == 2  # nominal-realism conditions share one batch, motor_lag has its own
    b = batches[0]
    assert list(b.slices) == ["nominal", "heading150", "rot90", "mass_error", "param_error"]
    nom, head, rot = (b.slices[k] for k in ("nominal", "heading150", "rot90"))
    x0, R0 = b.state0.x[nom], b.state0.R[nom]
    assert np.all(np.abs(x0) <= 0.4) and np.allclose(b.state0.v, 0) and np.allclose(b.state0.Omega, 0)
    # rotated: the same episodes rotated about e3 (start and command)
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert np.allclose(b.state0.x[rot], x0 @ Rz.T) and np.allclose(b.state0.R[rot], Rz @ R0)
    assert np.allclose(b.rotation[rot], np.pi / 2) and np.all(b.rotation[nom] == 0)
    assert np.allclose(b.psi0[rot], b.psi0[nom])  # the rotation is applied to the whole reference
    # heading150: desired heading 150 deg from the initial heading, same starts
    yaw = np.arctan2(R0[:, 1, 0], R0[:, 0, 0])
    off = np.rad2deg(np.angle(np.exp(1j * (b.psi0[head] - yaw))))
    assert np.allclose(np.abs(off), 150.0) and np.array_equal(b.state0.x[head], x0)
    assert np.all(np.abs(np.rad2deg(np.angle(np.exp(1j * (b.psi0[nom] - yaw))))) <= 25.0)
    # parameter errors at the extremes, motors unchanged when the mass changes
    p = b.params.broadcast(b.state0.n)
    nomp = QuadParams()
    m = p["m"][b.slices["mass_error"]] / nomp.m
    assert np.allclose(m, [1.2, 0.8, 1.2, 0.8, 1.2, 0.8])
    assert np.allclose(p["T_max"][b.slices["mass_error"]], nomp.T_max)
    assert np.array_equal(p["m"][nom], np.full(6, nomp.m)) and np.array_equal(p["J"][nom], np.tile(nomp.J, (6, 1)))
    pe = b.slices["param_error"]
    for key, ref in (("m", nomp.m), ("d", nomp.d), ("c_tf", nomp.c_tf)):
        assert np.allclose(np.abs(p[key][pe] / ref - 1.0), 0.2)
    assert np.allclose(np.abs(p["J"][pe] / nomp.J - 1.0), 0.2)
    # same seed, same episodes; another seed, others
    again = build_episodes(names, cfg)[0]
    assert np.array_equal(again.state0.x, b.state0.x) and np.array_equal(again.params.m, b.params.m)
    other = build_episodes(names, StressConfig(episodes=6, seed=4))[0]
    assert not np.array_equal(other.state0.x, b.state0.x)


# ---- the simulation path ---------------------------------------------------------------------------------

@pytest.mark.parametrize("framework", ["mono", "mod"])
def test_simulate_is_the_training_environments_step(framework):
    """With deterministic realism (motor lag, both latencies, drag) the stress loop flies exactly what
    QuadVecEnv does with the same policy from the same starts."""
    ctrl = policy(framework, "mlp", out_gain=0.1)
    rc = RealismConfig(motor_tau=0.03, action_delay=2, obs_delay=3, drag_lin=0.3, drag_quad=0.05)
    b = build_episodes(["nominal"], StressConfig(episodes=4))[0]
    steps = 40
    stats = simulate(ctrl, "stabilise", b.state0, b.psi0, realism=rc, steps=steps)
    env = QuadVecEnv(framework, 4, mode="eval", config=EnvConfig(realism=rc), seed=0)
    env.reset(seed=0)
    obs = env.set_state(b.state0, psi0=b.psi0)
    sq_ex, sq_eb1 = np.zeros(4), np.zeros(4)
    for _ in range(steps):
        obs, _, term, _, _ = env.step(ctrl.actions(obs))
        assert not term.any()
        te = tracking_errors(env.state.x, env.state.v, env.state.R, env.state.Omega, env.reference)
        sq_ex += (te.ex ** 2).sum(axis=1)
        sq_eb1 += te.eb1 ** 2
    assert np.all(stats.crash_step == -1) and np.all(stats.counted == steps)
    np.testing.assert_allclose(stats.sq_ex, sq_ex, rtol=1e-9)
    np.testing.assert_allclose(stats.sq_eb1, sq_eb1, rtol=1e-9)


class Recorder:
    """Wraps a controller and keeps the measured states it is given."""

    name = "recorder"

    def __init__(self, inner):
        self.inner, self.seen = inner, []

    def reset(self, n, rng=None):
        self.inner.reset(n, rng)
        self.seen = []

    def __call__(self, state, ref, dt):
        self.seen.append(state.copy())
        return self.inner(state, ref, dt)


def test_realism_reaches_the_baseline():
    from equirotor.control import get_controller

    cfg = StressConfig(episodes=3, duration=0.15)
    impulses = Condition("impulses_often", "realism", "impulses at 40 /s",
                         RealismConfig(impulse_rate=40.0, impulse_force=5.0, impulse_torque=0.1))
    conds = ["nominal"] + [n for n, c in CONDITIONS.items() if c.kind == "realism" and n != "impulses"] + [impulses]
    rep = run_stress({"geometric": "geometric"}, conds, cfg)
    nom = rep.result("geometric", "nominal")
    for c in conds[1:]:
        name = c if isinstance(c, str) else c.name
        r = rep.result("geometric", name)
        assert (r.ex_rmse, r.eb1_rmse) != (nom.ex_rmse, nom.eb1_rmse), name
    # the baseline sees the delayed measurement: the first obs_delay + 1 calls see the initial state
    b = build_episodes(["nominal"], cfg)[0]
    rec = Recorder(get_controller("geometric"))
    simulate(rec, "stabilise", b.state0, b.psi0, realism=RealismConfig(obs_delay=4), steps=8)
    for k in range(5):
        assert np.array_equal(rec.seen[k].x, b.state0.x)
    assert not np.array_equal(rec.seen[5].x, b.state0.x)
    # and a noisy one that is not the truth
    simulate(rec, "stabilise", b.state0, b.psi0, realism=RealismConfig(noise_x=0.01), steps=2, seed=1)
    d = rec.seen[0].x - b.state0.x
    assert 0 < np.abs(d).max() < 0.1


def test_crashes_are_counted_and_frozen():
    cfg = StressConfig(episodes=4, duration=1.0)
    wild = policy("mono", "mlp", seed=1, out_gain=3.0, name="wild")
    b = build_episodes(["nominal"], cfg)[0]
    st = simulate(wild, "stabilise", b.state0, b.psi0, steps=cfg.steps)
    assert st.crashed.any()
    crashed = st.crashed
    assert np.all(st.counted[crashed] == st.crash_step[crashed]) and np.all(st.counted[~crashed] == cfg.steps)
    r = S.ConditionResult.from_stats("wild", "nominal", st)
    assert r.success_rate == pytest.approx(1.0 - crashed.mean())
    assert r.crashed == crashed.sum() and r.crashed_text() == f"{crashed.sum()} of 4"
    if crashed.all():  # no episode left to average over
        assert np.isnan(r.ex_rmse) and r.as_dict()["ex_rmse_cm"] is None


# ---- the whole suite ----------------------------------------------------------------------------------

def test_every_condition_runs_for_the_baseline_and_a_policy():
    ctrls = {"geometric": "geometric", "mod-inv": policy("mod", "inv", out_gain=0.3)}
    rep = run_stress(ctrls, None, SMALL)
    assert rep.controllers == ("geometric", "mod-inv")
    assert [c.name for c in rep.conditions] == S.condition_names()
    for c in rep.conditions:
        for a in rep.controllers:
            r = rep.result(a, c.name)
            assert r.episodes == 2 and 0.0 <= r.success_rate <= 1.0
            assert np.isfinite(r.ex_rmse) and r.ex_rmse > 0 and np.isfinite(r.eb1_rmse) and r.eb1_rmse > 0
    # rot0 is the nominal condition itself
    for a in rep.controllers:
        assert rep.result(a, "rot0") == dataclasses.replace(rep.result(a, "nominal"), condition="rot0")
    text = rep.format_table()
    for name in S.condition_names() + ["geometric", "mod-inv", "spread", "success"]:
        assert name in text
    d = json.loads(rep.to_json())
    assert len(d["results"]) == 2 * len(S.condition_names())
    assert {r["controller"] for r in d["rotation"]} == {"geometric", "mod-inv"}
    assert d["config"]["episodes"] == 2 and d["config"]["steps"] == 20
    assert d["conditions"][1]["magnitudes"] == {"motor_tau": 0.03}


def test_rotated_episodes_separate_equivariant_policies_from_mlps():
    # short enough that no random policy crashes: RMSEs are over the episodes that did not crash
    cfg = StressConfig(episodes=3, duration=0.2)
    ctrls = {
        "geometric": "geometric",
        "mono-emlp": policy("mono", "emlp", seed=2),
        "mod-inv": policy("mod", "inv", seed=3),
        "mono-mlp": policy("mono", "mlp", seed=4),
        "mod-mlp": policy("mod", "mlp", seed=5),
        "mod-emlp": policy("mod", "emlp", seed=6),
    }
    rep = run_stress(ctrls, rotation_conditions(), cfg)
    summary = {s["controller"]: s for s in rep.rotation_summary()}
    assert summary["geometric"]["angles_deg"] == [0, 45, 90, 135, 180]
    for name in ("geometric", "mono-emlp", "mod-inv", "mod-emlp"):
        assert summary[name]["rel_spread"] < 1e-6, (name, summary[name])
        ex = np.array(summary[name]["ex_rmse_cm"])
        np.testing.assert_allclose(ex, ex[0], rtol=1e-6)
        assert len(set(summary[name]["success_rate"])) == 1 and len(set(summary[name]["n_crashed"])) == 1
    for name in ("mono-mlp", "mod-mlp"):
        assert summary[name]["rel_spread"] > 1e-3, (name, summary[name])
    assert "rel. spread" in rep.format_table()


# ---- run directories and the CLI --------------------------------------------------------------------------

def test_trained_run_and_cli(trained_run, tmp_path, capsys):
    from equirotor.cli import main

    rep = stress_runs([trained_run], SMALL, conditions="nominal,sensor_noise,param_error,rot0,rot135")
    assert rep.controllers[0] == "geometric" and len(rep.controllers) == 2
    label = rep.controllers[1]
    assert "mono-mlp" in label
    assert 0 <= rep.result(label, "sensor_noise").success_rate <= 1
    # two runs with the same label get their directory names appended; one directory twice is refused
    copy = tmp_path / "copy-of-run"
    shutil.copytree(trained_run, copy)
    labels = list(S.load_policies([trained_run, copy]))
    assert len(set(labels)) == 2 and labels[1].endswith("[copy-of-run]")
    with pytest.raises(ValueError, match="given twice"):
        S.load_policies([trained_run, trained_run])
    capsys.readouterr()
    argv = ["stress", str(trained_run), "--episodes", "2", "--duration", "0.1", "--conditions", "nominal,rot90"]
    assert main(argv + ["--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["controllers"][0] == "geometric" and {r["condition"] for r in d["results"]} == {"nominal", "rot90"}
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "e_x RMSE [cm]" in out and "rot90" in out and "spread" in out
    assert main(["stress", "--list-conditions"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in S.condition_names()) and "0.03 s" in out


def test_bad_input_gives_clear_errors(tmp_path, capsys):
    from equirotor.cli import main

    with pytest.raises(ValueError, match="unknown condition 'gale'.*nominal"):
        get_conditions("nominal,gale")
    with pytest.raises(ValueError, match="unknown condition"):
        run_stress(["geometric"], ["windy"], SMALL)
    with pytest.raises(ValueError, match="more than once"):
        get_conditions(["rot0", "rot0"])
    for bad in (0, -3, 1.5, True, "4"):
        with pytest.raises(ValueError, match="episodes"):
            StressConfig(episodes=bad)
    with pytest.raises(ValueError, match="unknown trajectory"):
        StressConfig(trajectory="loop")
    with pytest.raises(ValueError, match="duration"):
        StressConfig(duration=-1.0)
    with pytest.raises(ValueError, match="seed"):
        StressConfig(seed=-1)
    with pytest.raises(ValueError, match="kind"):
        Condition("x", "weather", "?")
    with pytest.raises(ValueError, match="param_fields"):
        Condition("x", "params", "?", param_fields=("mass",), param_error=0.2)
    with pytest.raises(ValueError, match="param_error"):
        Condition("x", "params", "?", param_fields=("m",), param_error=1.5)
    with pytest.raises(ValueError, match="heading_offset_deg"):
        Condition("x", "heading", "?", heading_offset_deg=200)
    with pytest.raises(ValueError, match="unknown controller"):
        run_stress(["lqr"], ["nominal"], SMALL)
    with pytest.raises(ValueError, match="does not exist"):
        stress_runs([tmp_path / "nope"], SMALL)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="actor_"):
        stress_runs([tmp_path / "empty"], SMALL)
    with pytest.raises(ValueError, match="nothing to evaluate"):
        stress_runs([], SMALL, baseline=None)
    b = build_episodes(["nominal"], SMALL)[0]
    with pytest.raises(ValueError, match="steps"):
        simulate("geometric", "stabilise", b.state0, b.psi0, steps=0)
    with pytest.raises(ValueError, match="drag"):
        simulate("geometric", "stabilise", b.state0, b.psi0, params=QuadParams(drag_lin=0.1),
                 realism=RealismConfig(drag_lin=0.2), steps=1)
    capsys.readouterr()
    for argv, needle in ((["stress", "--episodes", "0"], "--episodes must be an integer >= 1"),
                         (["stress", "--conditions", "gale"], "unknown condition 'gale'"),
                         (["stress", str(tmp_path / "nope")], "does not exist"),
                         (["stress", "--trajectory", "loop"], "unknown trajectory"),
                         (["stress", "--baseline", "none"], "nothing to evaluate")):
        assert main(argv) == 2, argv
        assert needle in capsys.readouterr().err, argv
    assert main(["stress", "--episodes", "many"]) == 2


# ---- crashes and trajectory parameters (issue 9) -------------------------------------------------------

class HalfSpinning:
    """The geometric controller, except that odd vehicles get a full roll moment (they must crash)."""

    name = "half-spinning"

    def __init__(self):
        from equirotor.control import get_controller

        self.geo = get_controller("geometric", QuadParams())

    def reset(self, n, rng=None):
        if hasattr(self.geo, "reset"):
            self.geo.reset(n, rng=rng)

    def __call__(self, state, ref, dt):
        f, M = self.geo(state, ref, dt)
        M = np.array(M, dtype=float)
        M[1::2, 0] = 1.0
        return f, M


def test_rmse_is_over_the_episodes_that_did_not_crash():
    cfg = StressConfig(episodes=4, duration=1.0)
    b = build_episodes(["nominal"], cfg)[0]
    st = simulate(HalfSpinning(), "stabilise", b.state0, b.psi0, steps=cfg.steps)
    np.testing.assert_array_equal(st.crashed, [False, True, False, True])
    r = S.ConditionResult.from_stats("half", "nominal", st)
    assert r.crashed == 2 and r.crashed_text() == "2 of 4" and r.success_rate == 0.5
    ok = ~st.crashed
    assert r.ex_rmse == pytest.approx(np.sqrt(st.sq_ex[ok].sum() / st.counted[ok].sum()), rel=1e-12)
    alone = simulate("geometric", "stabilise", b.state0.take([0, 2]), b.psi0[[0, 2]], steps=cfg.steps)
    assert r.ex_rmse == pytest.approx(np.sqrt(alone.sq_ex.sum() / alone.counted.sum()), rel=1e-9)
    d = r.as_dict()
    assert d["n_crashed"] == 2 and d["crashed"] == "2 of 4"
    rep = run_stress({"geometric": "geometric", "half": HalfSpinning()}, ["nominal"], cfg)
    text = rep.format_table(legend=False)
    assert "crashed" in text and "2 of 4" in text and "0 of 4" in text
    assert json.loads(rep.to_json())["results"][1]["crashed"] == "2 of 4"


def test_tilt_past_90_deg_is_a_crash_in_the_suite_too():
    from equirotor.dynamics import QuadState

    n = 2
    state = QuadState.hover(n)
    c, s = np.cos(np.radians(120.0)), np.sin(np.radians(120.0))
    state.R[1] = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])  # upside down, at rest, on target
    st = simulate("geometric", "stabilise", state, np.zeros(n), steps=5)
    np.testing.assert_array_equal(st.crashed, [False, True])


def test_stress_cli_with_trajectory_params(capsys):
    from equirotor.cli import main

    argv = ["stress", "--trajectory", "circle", "--param", "radius=1.5", "--param", "yaw_rate=0.35",
            "--episodes", "2", "--duration", "0.1", "--conditions", "nominal"]
    assert main(argv + ["--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["config"]["trajectory"] == "circle"
    assert d["config"]["trajectory_params"]["radius"] == 1.5 and d["config"]["trajectory_params"]["yaw_rate"] == 0.35
    assert {r["crashed"] for r in d["results"]} == {"0 of 2"}
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "radius = 1.5" in out and "crashed" in out and "0 of 2" in out
    cfg = StressConfig(trajectory="circle", trajectory_params={"radius": 1.5})
    assert cfg.trajectory_params == (("radius", 1.5),) and cfg.make_trajectory().radius == 1.5
    assert cfg.episode_duration == pytest.approx(3.0 + 3 * 6.0)
    for bad, needles in ((["--param", "radius=0"], ["radius", "(0, 50] m"]),
                         (["--param", "size=2"], ["size", "allowed", "radius"]),
                         (["--param", "radius=big"], ["radius", "must be a number"])):
        assert main(["stress", "--trajectory", "circle", *bad]) == 2
        err = capsys.readouterr().err
        assert all(n in err for n in needles) and "Traceback" not in err, err
    with pytest.raises(ValueError, match="radius"):
        StressConfig(trajectory="circle", trajectory_params={"radius": -1.0})


# ---- foreign actors (equirotor stress --actors) --------------------------------------------------------

def _released_mod_pair():
    from equirotor.evaluation.released import released_dir

    folder = released_dir()
    if folder is None:
        pytest.skip("the paper authors' released actors are not available (set $EQUIROTOR_RELEASED)")
    files = [folder / "MODUL_agent0.pt", folder / "MODUL_agent1.pt"]
    if not all(f.is_file() for f in files):
        pytest.skip(f"the released Mod pair is not in {folder}")
    return files


def test_foreign_actors_are_stressed_beside_the_baseline(tmp_path, capsys):
    from equirotor.cli import main
    from equirotor.evaluation.foreign import ForeignController

    a, b = _released_mod_pair()
    conds = "nominal,sensor_noise,mass_error,rot90"
    argv = ["stress", "--actors", str(a), str(b), "--convention", "gym-rotor", "--conditions", conds,
            "--episodes", "2", "--duration", "0.5"]
    assert main(argv + ["--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    label = "gym-rotor Mod pair (MODUL_agent0+MODUL_agent1)"
    assert d["controllers"] == ["geometric", label]
    rows = {r["condition"]: r for r in d["results"] if r["controller"] == label}
    assert set(rows) == set(conds.split(",")) and all(r["episodes"] == 2 for r in rows.values())
    assert "gym-rotor convention" in d["notes"][label] and "every condition applies" in d["notes"][label]
    assert [s["controller"] for s in d["rotation"]] == ["geometric", label]
    # the library call flies the same episodes: the same numbers
    ctrl = ForeignController.from_files([a, b], "gym-rotor")
    rep = stress_runs([], StressConfig(episodes=2, duration=0.5), conditions=conds, foreign=[ctrl])
    for c in conds.split(","):
        assert rep.result(label, c).as_dict() == rows[c]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert label in out and "notes:" in out and "unchecked" in out
    # the same files from two folders: two rows, told apart by their folders; one group twice is refused
    other = tmp_path / "copy"
    other.mkdir()
    for f in (a, b):
        shutil.copy(f, other / f.name)
    again = ForeignController.from_files([other / a.name, other / b.name], "gym-rotor")
    rep = stress_runs([], SMALL, conditions="nominal", baseline=None, foreign=[ctrl, again])
    assert rep.controllers == (label, f"{label} [copy]")
    with pytest.raises(ValueError, match="given twice"):
        stress_runs([], SMALL, conditions="nominal", foreign=[ctrl, again, again])
    with pytest.raises(ValueError, match="callable"):
        stress_runs([], SMALL, conditions="nominal", foreign=["not a controller object"])


def test_bad_actor_files_give_clear_errors(tmp_path, capsys):
    from equirotor.cli import main

    missing = tmp_path / "nope.pt"
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00 not an actor \xff" * 16)
    for files in ([missing], [garbage], [garbage, missing]):
        capsys.readouterr()
        argv = ["stress", "--actors", *map(str, files), "--conditions", "nominal", "--episodes", "1", "--duration", "0.1"]
        assert main(argv) == 2, files
        err = capsys.readouterr().err
        assert err.startswith("equirotor stress: error: --actors") and "Traceback" not in err, err
        assert str(missing if missing in files else garbage) in err, err  # existence is checked first
