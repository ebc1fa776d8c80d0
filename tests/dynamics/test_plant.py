"""The one plant (equirotor.dynamics.plant): bit-identical to the plant loop written out step by step,
inside QuadVecEnv and on its own, for every realism model on and off, mono and mod, moving goals on
and off; QuadVecEnv bit-identical to the last commit before the plant (same machine); flight tests
and the stress suite fly the loops they flew before."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from equirotor.dynamics import (
    Disturbance, QuadParams, QuadState, Realism, RealismConfig, motor_thrusts, step, wrench_from_thrusts,
)
from equirotor.dynamics.mixer import actuate_kernel, mix_kernel, unmix_kernel
from equirotor.dynamics.plant import PLANT_PARAMS, Plant
from equirotor.envs import EnvConfig, QuadVecEnv, _kernels
from equirotor.envs.moving_goal import MovingGoal
from equirotor.tasks import get_trajectory, tracking_errors
from equirotor.tasks.base import REF_FIELDS, Reference

DT = 0.005
DRAG = dict(drag_lin=0.1, drag_quad=0.05)
REALISM = {
    "off": RealismConfig(),
    "motor_lag": RealismConfig(motor_tau=0.03),
    "action_delay": RealismConfig(action_delay=2),
    "obs_delay": RealismConfig(obs_delay=2),
    "noise": RealismConfig(noise_x=0.01, noise_v=0.02, noise_R=0.01, noise_Omega=0.05),
    "drag": RealismConfig(**DRAG),
    "wind_gusts": RealismConfig(wind=(1.0, 0.0, 0.0), gust_std=0.5, **DRAG),
    "impulses": RealismConfig(impulse_rate=5.0, impulse_force=2.0, impulse_torque=0.05),
    "all": RealismConfig(motor_tau=0.03, action_delay=1, obs_delay=1, noise_x=0.01, noise_v=0.02, noise_R=0.01,
                         noise_Omega=0.05, wind=(1.0, 0.0, 0.0), gust_std=0.5, impulse_rate=5.0,
                         impulse_force=2.0, impulse_torque=0.05, **DRAG),
}


class ReferencePlant:
    """The plant loop as the environment wrote it before :class:`Plant`, one stage per line, from the
    public pieces (Realism, the mixer, dynamics.step): latency -> mix/saturate -> motor lag ->
    disturbance -> RK4 -> measure. Same attributes and methods as Plant, so a QuadVecEnv can fly it."""

    def __init__(self, params: QuadParams, n, dt, realism: RealismConfig, rng, saturate=True):
        params = params.replace(drag_lin=realism.drag_lin, drag_quad=realism.drag_quad)
        b = params.broadcast(n)
        for name in PLANT_PARAMS:
            setattr(self, name, np.array(b[name]))
        self.n, self.dt, self.g, self.saturate = n, dt, float(params.g), saturate
        self.realism = Realism(realism, n, dt, rng)
        self.state = QuadState.hover(n)
        self.measured = self.state

    @property
    def params(self) -> QuadParams:
        return QuadParams(m=self.m, d=self.d, J=self.J, c_tf=self.c_tf, c_tw=self.T_max * 4 / (self.m * self.g),
                          g=self.g, T_min=self.T_min, drag_lin=self.drag_lin, drag_quad=self.drag_quad)

    def reset(self, state, idx=None, params=None):
        idx = np.arange(self.n) if idx is None else idx
        self.state.assign(idx, state)
        for name, rows in (params or {}).items():
            getattr(self, name)[idx] = rows
        self.realism.reset(idx, state, self.m[idx] * self.g)
        self.measured = self.realism.current(self.state)
        return self.measured

    def step(self, f_cmd, M_cmd, measure=True, check=True):
        real, p, tau = self.realism, self.params, self.realism.config.motor_tau
        f, M = real.delay_action(f_cmd, M_cmd)
        T = motor_thrusts(f, M, p)
        if self.saturate:
            T = np.clip(T, self.T_min[:, None], self.T_max[:, None])
        T = real.lag_thrusts(T)
        if self.saturate or tau > 0:
            f, M = wrench_from_thrusts(T, p)
        dist = real.disturbance() or Disturbance()
        step(self.state, f, M, p, self.dt, disturbance=dist, out=self.state)
        self.last_f, self.last_M, self.last_T = np.array(f), np.array(M), np.array(T)
        return self.measure() if measure else self.measured

    def measure(self):
        self.measured = self.realism.measure(self.state)
        return self.measured


def _states_equal(a: QuadState, b: QuadState):
    for k in ("x", "v", "R", "Omega"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


def _tree_equal(a, b, path="out"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _tree_equal(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _tree_equal(x, y, f"{path}[{i}]")
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, path
        np.testing.assert_array_equal(a, b, err_msg=path)


def _env_cases():
    for fw in ("mono", "mod"):
        for name in REALISM:
            for goal in (False, True):
                yield fw, name, goal, True
        for name in ("off", "action_delay", "all"):
            yield fw, name, False, False  # saturate=False


ENV_CASES = list(_env_cases())
ENV_IDS = [f"{fw}-{r}-{'goal' if g else 'fixed'}-{'sat' if s else 'nosat'}" for fw, r, g, s in ENV_CASES]


def _make_env(env_cls, fw, realism, goal, sat, n, mode="train", seed=3):
    cfg = EnvConfig(realism=REALISM[realism], saturate=sat, max_steps_train=25,
                    moving_goal=MovingGoal(p=0.7) if goal else MovingGoal())
    return env_cls(fw, n, config=cfg, mode=mode, seed=seed)


def _fly_env(env, steps=60, set_state_at=30):
    """Observations, rewards, flags, infos and every plant output of a rollout with random (partly
    out-of-range) actions, so that vehicles crash, time out and are reset inside step()."""
    rng = np.random.default_rng(7)
    n = env.num_envs
    out = [env.reset(seed=11)]
    for k in range(steps):
        acts = {a: rng.uniform(-1.3, 1.3, (n, env.act_dims[a])) for a in env.agents}
        if k % 3:
            acts = {a: np.tile(env.action_scale.hover_action(a), (n, 1)) + 0.05 * v for a, v in acts.items()}
        out.append(env.step(acts))
        s, m = env.state, env.measured_state
        out.append([np.array(a) for a in (  # copies: some of these are live arrays
            s.x, s.v, s.R, s.Omega, m.x, m.v, m.R, m.Omega, env.last_f, env.last_M, env.last_T, env.last_f_cmd,
            env.last_M_cmd, env.steps, env.eIx, env.eIb1, env.params.m, env.params.J, env.reference.x_d,
            env.reference.b1d_dot)])
        if k == set_state_at:
            st = env.state.copy()
            st.x += 0.1
            out.append(env.set_state(st))
    return out


def _with_reference_plant(env: QuadVecEnv) -> QuadVecEnv:
    """The env flying :class:`ReferencePlant` instead of its Plant (same realism stream)."""
    c = env.config
    env._plant = ReferencePlant(c.params, env.num_envs, c.dt, c.realism, env._rng_realism, c.saturate)
    env.state, env.realism = env._plant.state, env._plant.realism
    return env


# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fw,realism,goal,sat", ENV_CASES, ids=ENV_IDS)
def test_env_is_bit_identical_with_the_reference_plant_loop(fw, realism, goal, sat):
    new = _fly_env(_make_env(QuadVecEnv, fw, realism, goal, sat, n=4))
    ref = _fly_env(_with_reference_plant(_make_env(QuadVecEnv, fw, realism, goal, sat, n=4)))
    _tree_equal(new, ref)


def _pre_plant_env_class():
    """QuadVecEnv as it was in the last commit before the plant (issue 11), loaded from git."""
    root = Path(__file__).resolve().parents[2]
    try:
        src = subprocess.run(["git", "show", "4971422:equirotor/envs/vec_env.py"], cwd=root, check=True,
                             capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip("the pre-plant commit 4971422 is not in this checkout's history")
    name = "equirotor.envs._vec_env_4971422"
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "equirotor.envs"
    sys.modules[name] = mod
    try:
        exec(compile(src, "4971422:equirotor/envs/vec_env.py", "exec"), mod.__dict__)
    except ImportError as e:  # the package moved on under the old file
        pytest.skip(f"the pre-plant QuadVecEnv no longer imports against this tree: {e}")
    finally:
        sys.modules.pop(name, None)
    # the mixer kernels it called moved from envs/_kernels to dynamics/mixer with the plant
    # and the kernel's scale array now ends with the crash box (EnvConfig.crash_bounds), by default the
    # scales' own x, v, Omega: the old env's 6 scales are extended with them
    def evaluate(*args):
        sc = args[15]
        return _kernels.evaluate(*args[:15], np.concatenate([sc, sc[:3]]) if len(sc) == 6 else sc, *args[16:])

    mod.K = types.SimpleNamespace(**{**vars(_kernels), "evaluate": evaluate}, actuate=actuate_kernel, mix=mix_kernel,
                                  unmix=unmix_kernel)
    return mod.QuadVecEnv


@pytest.mark.parametrize("fw,realism,goal,sat", ENV_CASES, ids=ENV_IDS)
def test_env_is_bit_identical_to_the_env_before_the_plant(fw, realism, goal, sat):
    old_cls = _pre_plant_env_class()
    for mode in ("train", "eval"):
        if mode == "eval" and goal:
            continue
        new = _fly_env(_make_env(QuadVecEnv, fw, realism, goal, sat, n=4, mode=mode))
        old = _fly_env(_make_env(old_cls, fw, realism, goal, sat, n=4, mode=mode))
        _tree_equal(new, old)


# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("realism", list(REALISM))
@pytest.mark.parametrize("sat", [True, False])
def test_plant_matches_the_reference_loop_with_per_vehicle_params_and_resets(realism, sat):
    n = 5
    rc = REALISM[realism]
    params = QuadParams(m=np.linspace(1.9, 2.4, n), J=np.outer(np.linspace(0.9, 1.1, n), [0.022, 0.022, 0.035]))
    rng = np.random.default_rng(0)
    x0 = QuadState(rng.normal(0, 0.2, (n, 3)), rng.normal(0, 0.2, (n, 3)), np.tile(np.eye(3), (n, 1, 1)),
                   rng.normal(0, 0.3, (n, 3)))
    plants = [cls(params, n, DT, rc, np.random.default_rng(1), saturate=sat) for cls in (Plant, ReferencePlant)]
    meas = [p.reset(x0) for p in plants]
    hover = np.linspace(1.9, 2.4, n) * 9.81
    for k in range(80):
        f = hover * (1 + 0.4 * np.sin(0.3 * k + np.arange(n)))
        M = 0.05 * np.cos(0.2 * k + np.arange(3 * n).reshape(n, 3))
        if k == 40:  # a new episode on two vehicles, one of them with a new mass
            rows, m = np.array([1, 3]), {"m": np.array([2.0, 2.2])}
            meas = [p.reset(x0.take(rows), rows, m) for p in plants]
        _states_equal(meas[0], meas[1])
        meas = [p.step(f, M) for p in plants]
        _states_equal(plants[0].state, plants[1].state)
        for a in ("last_f", "last_M", "last_T"):
            np.testing.assert_array_equal(getattr(plants[0], a), getattr(plants[1], a), err_msg=a)
    assert plants[0].params.m[3] == 2.2


def test_plant_measured_is_the_true_state_without_observation_realism():
    p = Plant(QuadParams(), 2, DT)
    assert p.reset(QuadState.hover(2)) is p.state and p.step(np.full(2, 21.0), np.zeros((2, 3))) is p.state
    assert p.last_T.shape == (2, 4) and np.allclose(p.last_T, 21.0 / 4)
    noisy = Plant(QuadParams(), 2, DT, RealismConfig(noise_x=0.01), np.random.default_rng(0))
    assert noisy.reset(QuadState.hover(2)) is not noisy.state
    before = noisy.measured.x.copy()
    noisy.step(np.full(2, 21.0), np.zeros((2, 3)), measure=False)
    np.testing.assert_array_equal(noisy.measured.x, before)  # not measured yet
    assert not np.array_equal(noisy.measure().x, before)


def test_plant_errors():
    with pytest.raises(ValueError, match="QuadParams"):
        Plant({"m": 2.0}, 1, DT)
    with pytest.raises(ValueError, match="n"):
        Plant(QuadParams(), 0, DT)
    with pytest.raises(ValueError, match="dt"):
        Plant(QuadParams(), 1, -DT)
    with pytest.raises(ValueError, match="both"):
        Plant(QuadParams(drag_lin=0.1), 1, DT, RealismConfig(drag_lin=0.2))
    with pytest.raises(ValueError, match="rng"):
        Plant(QuadParams(), 1, DT, RealismConfig(noise_v=0.1))
    p = Plant(QuadParams(), 2, DT)
    with pytest.raises(ValueError, match="wrench"):
        p.step(np.ones(3), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="unknown plant parameter"):
        p.reset(QuadState.hover(1), np.array([0]), {"mass": np.ones(1)})
    p.step([21.0, 21.0], [[0, 0, 0], [0, 0, 0]])  # lists are converted
    assert np.isfinite(p.state.x).all()


# ---------------------------------------------------------------------------------------------------
def test_fly_flies_the_loop_it_flew_before():
    """fly() against its pre-plant loop: saturate() / motor_thrusts() then dynamics.step()."""
    from equirotor.control import get_controller
    from equirotor.dynamics import saturate as saturate_wrench
    from equirotor.evaluation.flight import fly, initial_state

    n, steps = 3, 200
    params = QuadParams(m=np.array([2.0, 2.15, 2.3]))
    traj = get_trajectory("figure8")
    t = np.arange(steps) * DT
    for sat in (True, False):
        log = fly("geometric", "figure8", params=params, duration=steps * DT, n=n, saturate=sat)
        ctrl = get_controller("geometric", params)
        ctrl.reset(n)
        state = initial_state(traj(np.zeros(n), np.zeros((n, 3)), np.zeros(n)))
        for k in range(steps):
            np.testing.assert_allclose(log.x[k], state.x, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(log.R[k], state.R, rtol=1e-12, atol=1e-12)
            f, M = ctrl(state, traj(np.full(n, t[k]), np.zeros((n, 3)), np.zeros(n)), DT)
            if sat:
                f, M, T = saturate_wrench(f, M, params)
            else:
                T = motor_thrusts(f, M, params)
            np.testing.assert_allclose(log.T[k], T, rtol=1e-12, atol=1e-12)
            state = step(state, f, M, params, DT)


def test_stress_simulate_flies_the_reference_loop_under_realism():
    """simulate() against the reference plant loop: same error sums (the measurement feeds the
    controller, the true state the errors)."""
    from equirotor.control import get_controller
    from equirotor.evaluation.stress import StressConfig, build_episodes, simulate

    # every model on, mild enough for the baseline to fly every episode
    rc = REALISM["all"].replace(motor_tau=0.01, impulse_force=1.0, impulse_torque=0.01)
    b = build_episodes(["nominal"], StressConfig(episodes=3))[0]
    n, steps, seed = 3, 150, 4
    stats = simulate("geometric", "stabilise", b.state0, b.psi0, realism=rc, steps=steps, seed=seed)
    seeds = np.random.SeedSequence(seed).spawn(2)
    plant = ReferencePlant(QuadParams(), n, DT, rc, np.random.default_rng(seeds[0]))
    meas = plant.reset(b.state0)
    ctrl = get_controller("geometric", QuadParams())
    ctrl.reset(n, rng=np.random.default_rng(seeds[1]))
    traj = get_trajectory("stabilise")
    ref = traj(np.zeros(n), np.zeros((n, 3)), b.psi0)
    sq_ex = np.zeros(n)
    for _ in range(steps):
        f, M = ctrl(meas, ref, DT)
        meas = plant.step(f, M)
        e = tracking_errors(plant.state.x, plant.state.v, plant.state.R, plant.state.Omega, ref)
        sq_ex += np.einsum("ni,ni->n", e.ex, e.ex)
    assert not stats.crashed.any()
    np.testing.assert_allclose(stats.sq_ex, sq_ex, rtol=1e-12)


def test_ref_fields_are_the_reference_fields():
    assert REF_FIELDS == tuple(Reference.__dataclass_fields__) and len(REF_FIELDS) == 8
    for mod in ("equirotor.envs.vec_env", "equirotor.evaluation.flight", "equirotor.evaluation.stress"):
        assert not hasattr(importlib.import_module(mod), "_REF_FIELDS")
