"""QuadVecEnv core: shapes, dtypes, normalisation, rewards, crash / time limit, autoreset, seeding,
initial-state distributions, domain randomisation, action scaling, trajectories, bad input."""
import numpy as np
import pytest

from equirotor.dynamics import QuadParams, QuadState
from equirotor.dynamics.randomize import RandomizationRanges
from equirotor.envs import (
    AGENTS, EVAL_INIT, MONO_OBS, TRANS_OBS, YAW_OBS, ActionScale, CrashBounds, EnvConfig, InitDistribution,
    ObsScale,
    QuadVecEnv, RewardWeights, eval_reward, is_crash, leaky_coefficients, leaky_update, normalised_errors,
    observe, rewards, tau_to_moments,
)
from equirotor.envs.initial import euler_zyx
from equirotor.envs.layout import obs_layout
from equirotor.tasks import Reference, Trajectory

NO_DR = EnvConfig(domain_randomization=False)


def random_actions(env, rng, scale=1.0):
    return {a: scale * rng.uniform(-1, 1, (env.num_envs, env.act_dims[a])) for a in env.agents}


def hover_actions(env):
    sc = env.action_scale
    return {a: np.tile(sc.hover_action(a), (env.num_envs, 1)) for a in env.agents}


def level_state(n, x=None, v=None, W=None, yaw=None):
    yaw = np.zeros(n) if yaw is None else np.asarray(yaw, float)
    R = euler_zyx(yaw, np.zeros(n), np.zeros(n))
    z = np.zeros((n, 3))
    return QuadState(z if x is None else x, z if v is None else v, R, z if W is None else W)


# ---------------------------------------------------------------------------------------------------
# spaces, shapes, dtypes, ranges
@pytest.mark.parametrize("fw", ["mono", "mod"])
def test_shapes_dtypes_and_ranges(fw, rng):
    n = 16
    env = QuadVecEnv(fw, n, seed=1)
    assert env.agents == AGENTS[fw]
    dims = {"mono": 23, "trans": 15, "yaw": 3}
    adims = {"mono": 4, "trans": 4, "yaw": 1}
    assert env.obs_dims == {a: dims[a] for a in env.agents}
    assert env.act_dims == {a: adims[a] for a in env.agents}
    obs, info = env.reset()
    assert isinstance(info, dict)
    for _ in range(60):
        for a in env.agents:
            assert obs[a].shape == (n, dims[a]) and obs[a].dtype == np.float32
            assert np.all(np.abs(obs[a]) <= 1.0)
        obs, rew, term, trunc, info = env.step(random_actions(env, rng))
        assert term.shape == trunc.shape == (n,) and term.dtype == trunc.dtype == np.bool_
        assert not np.any(term & trunc)
        assert info["r_eval"].shape == (n,) and np.all((info["r_eval"] >= 0) & (info["r_eval"] <= 1))
        for a in env.agents:
            r = rew[a]
            assert r.shape == (n,) and r.dtype == np.float32
            assert np.all(r[term] == -1.0)
            assert np.all((r[~term] >= 0) & (r[~term] <= 1))
            assert info["final_obs"][a].shape == (n, dims[a])


@pytest.mark.parametrize("k_xl", [0.0, 2.0])
@pytest.mark.parametrize("fw", ["mono", "mod"])
def test_kernel_matches_numpy_reference(fw, k_xl, rng):
    """The compiled step computes exactly what observe / rewards / is_crash / eval_reward define
    (also with the optional linear position term of the quick recipe)."""
    n = 32
    config = EnvConfig(reward_weights=RewardWeights(k_xl=k_xl))
    env = QuadVecEnv(fw, n, seed=3, autoreset=False, config=config)
    env.reset()
    w = env.config.reward_weights
    for _ in range(25):
        obs, rew, term, trunc, info = env.step(random_actions(env, rng, 0.6))
        ref = observe(env.state, env.reference, env.eIx, env.eIb1, fw)
        for a in env.agents:
            np.testing.assert_allclose(obs[a], ref[a], atol=2e-6)
        ne = normalised_errors(env.state, env.reference, env.eIx, env.eIb1)
        crashed = is_crash(ne.raw)
        np.testing.assert_array_equal(term, crashed)
        expect = rewards(ne, crashed, fw, w)
        for a in env.agents:
            np.testing.assert_allclose(rew[a], expect[a], atol=2e-6)
        np.testing.assert_allclose(info["r_eval"], eval_reward(ne.raw.ex, ne.raw.eb1), atol=1e-12)


def test_observation_field_order_follows_layout():
    env = QuadVecEnv("mono", 1, mode="eval", config=NO_DR)
    env.reset(seed=0)
    st = level_state(1, x=np.array([[0.1, -0.2, 0.3]]), v=np.array([[0.4, 0.8, -1.2]]),
                     W=np.array([[0.5, -0.25, 1.0]]), yaw=[0.3])
    o = env.set_state(st, psi0=[0.3 + 0.5], eIx=[[0.3, 0.6, -0.9]], eIb1=[1.5])["mono"][0]
    s = MONO_OBS.slices()
    np.testing.assert_allclose(o[s["ex"]], [0.1, -0.2, 0.3], atol=1e-7)
    np.testing.assert_allclose(o[s["eIx"]], [0.1, 0.2, -0.3], atol=1e-7)
    np.testing.assert_allclose(o[s["ev"]], [0.1, 0.2, -0.3], atol=1e-7)
    np.testing.assert_allclose(o[s["b3"]], [0, 0, 1], atol=1e-7)
    np.testing.assert_allclose(o[s["b1"]], [np.cos(0.3), np.sin(0.3), 0], atol=1e-7)
    np.testing.assert_allclose(o[s["eb1"]], [-0.5 / np.pi], atol=1e-7)   # b1d leads b1 by 0.5 rad
    np.testing.assert_allclose(o[s["eIb1"]], [0.5], atol=1e-7)
    np.testing.assert_allclose(o[s["eW"]], np.array([0.5, -0.25, 1.0]) / (2 * np.pi), atol=1e-7)
    env2 = QuadVecEnv("mod", 1, mode="eval", config=NO_DR)
    env2.reset(seed=0)
    ob = env2.set_state(st, psi0=[0.8], eIx=[[0.3, 0.6, -0.9]], eIb1=[1.5])
    t, y = TRANS_OBS.slices(), YAW_OBS.slices()
    np.testing.assert_allclose(ob["trans"][0][t["b3"]], [0, 0, 1], atol=1e-7)
    c, sn = np.cos(0.3), np.sin(0.3)
    ew12 = (0.5 * np.array([c, sn, 0]) - 0.25 * np.array([-sn, c, 0])) / (2 * np.pi)
    np.testing.assert_allclose(ob["trans"][0][t["ew12"]], ew12, atol=1e-7)
    np.testing.assert_allclose(ob["yaw"][0][y["eb1_dot"]], [1.0 / (2 * np.pi)], atol=1e-7)


def test_normalisation_clips_vectors_radially_and_scalars_per_component():
    env = QuadVecEnv("mono", 1, mode="eval", config=NO_DR)
    env.reset(seed=0)
    o = env.set_state(level_state(1), eIx=[[30.0, 40.0, -9.0]], eIb1=[-7.0])["mono"][0]
    s = MONO_OBS.slices()
    np.testing.assert_allclose(o[s["eIx"]], [0.6, 0.8, -1.0], atol=1e-7)
    assert o[s["eIb1"]][0] == -1.0


# ---------------------------------------------------------------------------------------------------
# integrals
def test_leaky_integrals_exact_discretisation():
    decay, gain = leaky_coefficients(0.05, 0.005)
    assert decay == pytest.approx(np.exp(-0.05 * 0.005))
    # constant error: exact solution e/rate (1 - exp(-rate t)) after k steps
    eI = np.zeros(1)
    for _ in range(1000):
        eI = leaky_update(eI, np.ones(1), 0.05, 0.005)
    assert eI[0] == pytest.approx((1 - np.exp(-0.05 * 5.0)) / 0.05, rel=1e-12)
    assert leaky_coefficients(0.0, 0.01) == (1.0, 0.01)
    with pytest.raises(ValueError, match="rate"):
        leaky_coefficients(-1.0, 0.01)


@pytest.mark.parametrize("fw", ["mono", "mod"])
def test_integrals_advance_once_per_step_with_the_new_error(fw, rng):
    cfg = EnvConfig(alpha=0.3, beta=0.7)
    env = QuadVecEnv(fw, 8, seed=5, config=cfg, autoreset=False)
    env.reset()
    eIx, eIb1 = np.zeros((8, 3)), np.zeros(8)
    np.testing.assert_array_equal(env.eIx, eIx)
    for _ in range(20):
        env.step(random_actions(env, rng, 0.5))
        te = normalised_errors(env.state, env.reference, eIx, eIb1).raw
        eIx = leaky_update(eIx, te.ex, 0.3, cfg.dt)
        eIb1 = leaky_update(eIb1, te.eb1, 0.7, cfg.dt)
        np.testing.assert_allclose(env.eIx, eIx, atol=1e-12)
        np.testing.assert_allclose(env.eIb1, eIb1, atol=1e-12)


# ---------------------------------------------------------------------------------------------------
# termination, truncation, autoreset
@pytest.mark.parametrize("field,value", [("x", 1.02), ("v", 4.1), ("W", 2 * np.pi + 0.1), ("x", -1.02), ("v", -4.1)])
def test_crash_bounds(field, value):
    env = QuadVecEnv("mono", 3, mode="eval", config=NO_DR, autoreset=False)
    env.reset(seed=0)
    vals = {"x": None, "v": None, "W": None}
    arr = np.zeros((3, 3))
    arr[0, 2] = value          # beyond the bound
    arr[1, 0] = 0.9 * value    # inside
    vals[field] = arr
    env.set_state(level_state(3, **vals))
    _, rew, term, trunc, _ = env.step(hover_actions(env))
    np.testing.assert_array_equal(term, [True, False, False])
    assert rew["mono"][0] == -1.0 and np.all(rew["mono"][1:] >= 0)
    assert not trunc.any()


@pytest.mark.parametrize("field,scale,bound,value", [
    ("x", {"x": 0.3}, {"x": 0.5}, 0.45), ("v", {"v": 1.0}, {"v": 1.5}, 1.4), ("W", {"Omega": 2.0}, {"Omega": 3.0}, 2.9),
])
def test_crash_bounds_apart_from_the_observation_scale(field, scale, bound, value):
    """CrashBounds moves the crash box and leaves the observation scale (and its clip) alone."""
    def flown(crash_bounds):
        cfg = NO_DR.replace(obs_scale=ObsScale(**scale), crash_bounds=crash_bounds)
        env = QuadVecEnv("mono", 2, mode="eval", config=cfg, autoreset=False)
        env.reset(seed=0)
        arr = np.zeros((2, 3))
        arr[0, 0] = value          # beyond the scale, inside the separate bound
        arr[1, 0] = 1.1 * bound[{"W": "Omega"}.get(field, field)]   # beyond both
        env.set_state(level_state(2, **{field: arr}))
        return env.step(hover_actions(env))

    _, rew, term, _, _ = flown(CrashBounds())          # default: the scale is the bound
    assert term.tolist() == [True, True]
    obs, rew, term, _, _ = flown(CrashBounds(**bound))
    assert term.tolist() == [False, True]
    assert rew["mono"][0] >= 0 and rew["mono"][1] == -1.0
    col = {"x": 0, "v": 6, "W": 20}[field]
    assert obs["mono"][0, col] == 1.0  # the observation is still clipped at the scale


def test_crash_bounds_default_and_bad_values():
    np.testing.assert_array_equal(CrashBounds().resolve(ObsScale()), [1.0, 4.0, 2 * np.pi])
    np.testing.assert_array_equal(CrashBounds(v=2.0).resolve(ObsScale(x=0.5)), [0.5, 2.0, 2 * np.pi])
    for bad in (0.0, -1.0, float("nan"), "a", True):
        with pytest.raises(ValueError, match="CrashBounds.x"):
            CrashBounds(x=bad)
    cfg = EnvConfig.from_dict({"crash_bounds": {"x": 0.5}})
    assert cfg.crash_bounds == CrashBounds(x=0.5) and EnvConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="env.crash_bounds.y"):
        EnvConfig.from_dict({"crash_bounds": {"y": 0.5}})


def test_crash_gives_minus_one_to_both_modular_agents():
    env = QuadVecEnv("mod", 2, mode="eval", config=NO_DR)
    env.reset(seed=0)
    env.set_state(level_state(2, x=np.array([[1.5, 0, 0], [0, 0, 0]])))
    _, rew, term, _, _ = env.step(hover_actions(env))
    assert term.tolist() == [True, False]
    assert rew["trans"][0] == rew["yaw"][0] == -1.0


def test_truncation_at_time_limit_is_not_termination():
    init = InitDistribution(p_rest=1.0)
    cfg = EnvConfig(max_steps_train=5, init_train=init, domain_randomization=False)
    env = QuadVecEnv("mono", 4, config=cfg, seed=2)
    env.reset()
    for k in range(1, 5):
        _, _, term, trunc, _ = env.step(hover_actions(env))
        assert not term.any() and not trunc.any()
        np.testing.assert_array_equal(env.steps, k)
    obs, _, term, trunc, info = env.step(hover_actions(env))
    assert trunc.all() and not term.any()
    np.testing.assert_array_equal(env.steps, 0)        # autoreset
    assert not np.array_equal(info["final_obs"]["mono"], obs["mono"])
    # a fresh episode continues for another 5 steps
    _, _, term, trunc, _ = env.step(hover_actions(env))
    assert not trunc.any()
    assert EnvConfig().max_steps_train == 4000 and EnvConfig().max_steps_eval == 1000
    assert QuadVecEnv("mono", 1, mode="eval").max_steps == 1000


def test_same_step_autoreset_semantics(rng):
    n = 6
    env = QuadVecEnv("mono", n, mode="eval", config=NO_DR, seed=4)
    env.reset()
    x = np.zeros((n, 3))
    x[[1, 4], 0] = 1.3  # these two crash on the first step
    env.set_state(level_state(n, x=x))
    before = env.state.copy()
    obs, rew, term, trunc, info = env.step(hover_actions(env))
    assert term.tolist() == [False, True, False, False, True, False]
    fin = info["final_obs"]["mono"]
    # rows that did not end: final_obs == obs; ended rows: final_obs is the crashed state's observation
    np.testing.assert_array_equal(fin[~term], obs["mono"][~term])
    assert np.all(fin[term][:, 0] == 1.0)  # clipped e_x of the crash
    # the returned obs of ended rows is the new episode's first observation (integrals zero, step 0)
    np.testing.assert_array_equal(env.steps[term], 0)
    fresh = observe(env.state, env.reference, np.zeros((n, 3)), np.zeros(n))["mono"]
    np.testing.assert_allclose(obs["mono"][term], fresh[term], atol=1e-7)
    assert np.all(np.abs(env.state.x[term]) <= EVAL_INIT.x)
    assert not np.allclose(env.state.x[term], before.x[term])


def test_autoreset_off_keeps_rows_running():
    env = QuadVecEnv("mono", 2, mode="eval", config=NO_DR, autoreset=False)
    env.reset(seed=0)
    env.set_state(level_state(2, x=np.array([[1.3, 0, 0], [0, 0, 0]])))
    env.step(hover_actions(env))
    np.testing.assert_array_equal(env.steps, [1, 1])


# ---------------------------------------------------------------------------------------------------
# seeding
@pytest.mark.parametrize("fw", ["mono", "mod"])
def test_seeding_determinism(fw):
    def rollout(env, seed):
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = [obs[a].copy() for a in env.agents]
        for _ in range(40):
            obs, rew, term, trunc, _ = env.step(random_actions(env, rng))
            out += [obs[a].copy() for a in env.agents] + [rew[a].copy() for a in env.agents] + [term.copy()]
        return out + [env.params.m.copy()]

    a = rollout(QuadVecEnv(fw, 8), 11)
    b = rollout(QuadVecEnv(fw, 8, seed=99), 11)
    env = QuadVecEnv(fw, 8, seed=11)
    c = rollout(env, 11)
    d = rollout(env, 11)   # re-seeding the same object replays
    for x, y, z, u in zip(a, b, c, d):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
        np.testing.assert_array_equal(x, u)
    e = rollout(QuadVecEnv(fw, 8), 12)
    assert not np.array_equal(a[0], e[0])
    # constructor seed == reset(seed) of the first reset; reset() continues the stream
    env1, env2 = QuadVecEnv(fw, 4, seed=7), QuadVecEnv(fw, 4)
    o1 = env1.reset()[0]
    o2 = env2.reset(seed=7)[0]
    np.testing.assert_array_equal(o1[env1.agents[0]], o2[env2.agents[0]])
    assert not np.array_equal(env1.reset()[0][env1.agents[0]], o1[env1.agents[0]])


def test_no_global_rng_used():
    np.random.seed(0)
    a = QuadVecEnv("mono", 4, seed=3).reset()[0]["mono"]
    np.random.seed(1)
    b = QuadVecEnv("mono", 4, seed=3).reset()[0]["mono"]
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------------------------------
# initial-state distributions
def _angles(R):
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1, 1))
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    return yaw, pitch, roll


def test_train_initial_distribution():
    n = 4000
    env = QuadVecEnv("mono", n, seed=0)
    env.reset()
    s = env.state
    rest = np.all(s.x == 0, axis=1) & np.all(s.v == 0, axis=1) & np.all(s.Omega == 0, axis=1)
    assert 0.17 < rest.mean() < 0.23
    assert np.allclose(s.R[rest][:, :, 2], [0, 0, 1])
    assert np.abs(s.x).max() <= 0.6 and np.abs(s.x[~rest]).max() > 0.59
    assert np.abs(s.v).max() <= 2.0 and np.abs(s.v[~rest]).max() > 1.98
    assert np.abs(s.Omega).max() <= np.pi and np.abs(s.Omega[~rest]).max() > 3.1
    yaw, pitch, roll = _angles(s.R)
    lim = np.deg2rad(50)
    assert np.abs(pitch).max() <= lim + 1e-12 and np.abs(roll).max() <= lim + 1e-12
    assert np.abs(roll[~rest]).max() > lim - 0.01
    assert yaw.min() < -3.1 and yaw.max() > 3.1
    off = np.angle(np.exp(1j * (env.psi0 - yaw)))
    assert np.abs(off).max() <= np.deg2rad(25) + 1e-9 and np.abs(off).max() > np.deg2rad(24.5)
    np.testing.assert_allclose(env.reference.b1d, np.stack([np.cos(env.psi0), np.sin(env.psi0), 0 * yaw], 1), atol=1e-12)
    np.testing.assert_array_equal(env.origin, 0.0)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", s.R, s.R), np.tile(np.eye(3), (n, 1, 1)), atol=1e-12)


def test_eval_initial_distribution():
    n = 2000
    env = QuadVecEnv("mod", n, mode="eval", seed=0)
    env.reset()
    s = env.state
    assert np.abs(s.x).max() <= 0.4 and np.abs(s.x).max() > 0.39
    assert np.all(s.v == 0) and np.all(s.Omega == 0)
    np.testing.assert_allclose(s.R[:, :, 2], np.tile([0, 0, 1], (n, 1)), atol=1e-15)
    yaw, _, _ = _angles(s.R)
    off = np.angle(np.exp(1j * (env.psi0 - yaw)))
    assert np.abs(off).max() <= np.deg2rad(25) + 1e-9


# ---------------------------------------------------------------------------------------------------
# domain randomisation
def test_domain_randomisation_ranges_and_reproducibility():
    n = 3000
    nom = QuadParams()
    env = QuadVecEnv("mono", n, seed=8)
    env.reset()
    p = env.params
    for name, w in (("m", 0.1), ("d", 0.1), ("c_tf", 0.1), ("c_tw", 0.05)):
        rel = np.asarray(getattr(p, name)) / float(getattr(nom, name)) - 1
        assert np.abs(rel).max() <= w + 1e-12 and np.abs(rel).max() > 0.97 * w, name
    np.testing.assert_array_equal(p.J[:, 0], p.J[:, 1])
    for k in (0, 2):
        rel = p.J[:, k] / nom.J[k] - 1
        assert np.abs(rel).max() <= 0.1 + 1e-12 and np.abs(rel).max() > 0.097
    np.testing.assert_allclose(p.T_max, p.c_tw * p.m * p.g / 4)
    assert np.all(p.T_min == nom.T_min)
    env2 = QuadVecEnv("mono", n, seed=8)
    env2.reset()
    np.testing.assert_array_equal(env2.params.m, p.m)
    # each new episode redraws
    env.reset()
    assert not np.array_equal(env.params.m, p.m)
    # evaluation and switched-off randomisation fly the nominal vehicle
    for e in (QuadVecEnv("mono", 5, mode="eval", seed=1), QuadVecEnv("mono", 5, config=NO_DR, seed=1)):
        e.reset()
        np.testing.assert_array_equal(e.params.m, nom.m)
        np.testing.assert_array_equal(e.params.J, np.tile(nom.J, (5, 1)))
    # custom ranges are honoured
    cfg = EnvConfig(dr_ranges=RandomizationRanges(m=0.5, d=0, J12=0, J3=0, c_tf=0, c_tw=0))
    e = QuadVecEnv("mono", 500, config=cfg, seed=0)
    e.reset()
    assert np.abs(e.params.m / nom.m - 1).max() > 0.45
    np.testing.assert_array_equal(e.params.d, nom.d)


def test_autoreset_redraws_parameters_of_ended_rows_only():
    env = QuadVecEnv("mono", 3, seed=0)
    env.reset()
    m0 = env.params.m.copy()
    x = np.zeros((3, 3))
    x[1, 0] = 2.0
    env.set_state(level_state(3, x=x))
    env.step(hover_actions(env))
    m1 = env.params.m
    assert m1[0] == m0[0] and m1[2] == m0[2] and m1[1] != m0[1]


# ---------------------------------------------------------------------------------------------------
# actions, saturation
def test_action_scale_defaults_and_hover():
    sc = ActionScale()
    nom = QuadParams()
    assert sc.f_min == pytest.approx(4 * 0.5) and sc.f_max == pytest.approx(4 * nom.T_max)
    assert sc.M12 == 1.0 and sc.tau == 1.0 and sc.J3 == pytest.approx(0.035)
    assert sc.M3 == pytest.approx(2 * nom.c_tf * (nom.T_max - nom.T_min))
    assert ActionScale.from_params(nom) == sc
    assert sc.thrust(sc.hover_action("mono")[0]) == pytest.approx(nom.m * nom.g)
    np.testing.assert_allclose(sc.thrust([-1, 1, 5]), [sc.f_min, sc.f_max, sc.f_max])
    f, M = sc.mono_wrench(np.array([[0.0, 0.5, -2.0, 1.0]]))
    assert f[0] == pytest.approx((sc.f_min + sc.f_max) / 2)
    np.testing.assert_allclose(M[0], [0.5, -1.0, sc.M3])
    assert "units" in sc.as_dict()


def test_tau_to_moment_conversion(rng):
    n = 50
    sc = ActionScale()
    R = euler_zyx(rng.uniform(-3, 3, n), rng.uniform(-0.8, 0.8, n), rng.uniform(-0.8, 0.8, n))
    W = rng.uniform(-3, 3, (n, 3))
    a = rng.uniform(-1, 1, (n, 4))
    y = rng.uniform(-1, 1, (n, 1))
    f, M = sc.modular_wrench(a, y, R, W)
    np.testing.assert_allclose(f, sc.thrust(a[:, 0]))
    np.testing.assert_allclose(M[:, :2], tau_to_moments(a[:, 1:] * sc.tau, R, W, sc.J3, limit=sc.tau), atol=1e-12)
    np.testing.assert_allclose(M[:, 2], y[:, 0] * sc.M3)
    # inside the unit ball: M1 = b1.tau + J3 W3 W2, M2 = b2.tau - J3 W3 W1; a tau along b3 does nothing
    tau = 0.3 * R[:, :, 0] - 0.2 * R[:, :, 1] + 5.0 * R[:, :, 2]
    M12 = tau_to_moments(tau, R, W, 0.035)
    np.testing.assert_allclose(M12[:, 0], 0.3 + 0.035 * W[:, 2] * W[:, 1], atol=1e-12)
    np.testing.assert_allclose(M12[:, 1], -0.2 - 0.035 * W[:, 2] * W[:, 0], atol=1e-12)
    # the radial limit
    big = np.concatenate([np.zeros((n, 1)), 0.99 * R[:, :, 0] + 0.99 * R[:, :, 1]], axis=1)
    _, M = sc.modular_wrench(big, y, R, np.zeros((n, 3)))
    np.testing.assert_allclose(np.linalg.norm(M[:, :2], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("saturate", [True, False])
def test_saturation_switch_and_logged_wrenches(saturate, rng):
    env = QuadVecEnv("mono", 64, config=EnvConfig(saturate=saturate), seed=0)
    env.reset()
    a = random_actions(env, rng)
    f_cmd, M_cmd = env.physical_action(a)
    env.step(a)
    np.testing.assert_array_equal(env.last_f_cmd, f_cmd)
    np.testing.assert_array_equal(env.last_M_cmd, M_cmd)
    p = env.params
    T = env.last_T
    assert T.shape == (64, 4)
    np.testing.assert_allclose(env.last_f, T.sum(axis=1), rtol=1e-12)
    if saturate:
        assert np.all(T >= p.T_min[:, None] - 1e-12) and np.all(T <= p.T_max[:, None] + 1e-12)
        assert np.any(np.abs(env.last_M[:, 2] - M_cmd[:, 2]) > 1e-3)  # yaw demands exceed the motors
    else:
        np.testing.assert_array_equal(env.last_f, f_cmd)
        np.testing.assert_array_equal(env.last_M, M_cmd)
        assert np.any(T < p.T_min[:, None])


def test_out_of_range_actions_are_clipped():
    env = QuadVecEnv("mono", 2, seed=0)
    env.reset()
    f, M = env.physical_action({"mono": np.array([[3.0, -7.0, 2.0, 1.5], [1.0, -1.0, 1.0, 1.0]])})
    np.testing.assert_array_equal(f[0], f[1])
    np.testing.assert_array_equal(M[0], M[1])


# ---------------------------------------------------------------------------------------------------
# trajectories
class Line(Trajectory):
    """Constant-velocity line from the origin anchor, fixed heading psi0 (test fixture)."""

    name = "test-line"

    def reference(self, t, origin, psi0):
        n = t.shape[0]
        vel = np.array([0.2, -0.1, 0.0])
        z = np.zeros((n, 3))
        b1d = np.stack([np.cos(psi0), np.sin(psi0), 0 * psi0], axis=1)
        return Reference(origin + t[:, None] * vel, np.tile(vel, (n, 1)), z, z.copy(), z.copy(), b1d, z.copy(), z.copy())


def test_flight_trajectory_anchors_and_episode_time():
    env = QuadVecEnv("mono", 5, trajectory=Line(), mode="eval", seed=0)
    env.reset()
    yaw, _, _ = _angles(env.state.R)
    np.testing.assert_allclose(env.origin, env.state.x)
    np.testing.assert_allclose(env.psi0, yaw, atol=1e-12)
    x0 = env.state.x.copy()
    for _ in range(10):
        env.step(hover_actions(env))
    np.testing.assert_allclose(env.time, 0.05)
    np.testing.assert_allclose(env.reference.x_d, x0 + 0.05 * np.array([0.2, -0.1, 0.0]), atol=1e-12)
    obs = env.step(hover_actions(env))[0]
    ref = observe(env.state, env.reference, env.eIx, env.eIb1)
    np.testing.assert_allclose(obs["mono"], ref["mono"], atol=2e-6)


def test_stabilise_by_name_and_object():
    from equirotor.tasks import get_trajectory

    a = QuadVecEnv("mono", 3, trajectory="stabilise", seed=2).reset()[0]["mono"]
    b = QuadVecEnv("mono", 3, trajectory=get_trajectory("stabilise"), seed=2).reset()[0]["mono"]
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------------------------------
# bad input
def test_bad_actions_raise_clear_errors():
    env = QuadVecEnv("mono", 2, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"mono": np.zeros((2, 4))})
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        env.step({"mono": np.zeros((2, 3))})
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        env.step({"mono": np.zeros(4)})
    a = np.zeros((2, 4))
    a[1, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step({"mono": a})
    with pytest.raises(ValueError, match="agents"):
        env.step({"trans": np.zeros((2, 4))})
    with pytest.raises(ValueError, match="dict"):
        env.step(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="numeric"):
        env.step({"mono": [["a"] * 4] * 2})
    mod = QuadVecEnv("mod", 2, seed=0)
    mod.reset()
    y = np.zeros((2, 1))
    y[0] = np.inf
    with pytest.raises(ValueError, match="'yaw'.*NaN"):
        mod.step({"trans": np.zeros((2, 4)), "yaw": y})
    with pytest.raises(ValueError, match="agents"):
        mod.step({"trans": np.zeros((2, 4))})


def test_bad_constructor_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="framework"):
        QuadVecEnv("duo", 1)
    with pytest.raises(ValueError, match="mode"):
        QuadVecEnv("mono", 1, mode="test")
    with pytest.raises(ValueError, match="unknown trajectory"):
        QuadVecEnv("mono", 1, trajectory="loop-the-loop")
    with pytest.raises(ValueError, match="trajectory"):
        QuadVecEnv("mono", 1, trajectory=3)
    with pytest.raises(ValueError, match="num_envs"):
        QuadVecEnv("mono", 0)
    with pytest.raises(ValueError, match="config"):
        QuadVecEnv("mono", 1, config={"dt": 0.01})
    with pytest.raises(ValueError, match="seed"):
        QuadVecEnv("mono", 1, seed=-3)
    env = QuadVecEnv("mono", 2)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=1.5)
    with pytest.raises(ValueError, match="QuadState of 2"):
        env.set_state(QuadState.hover(3))
    with pytest.raises(ValueError, match="psi0"):
        env.set_state(QuadState.hover(2), psi0=[1.0, 2.0, 3.0])


@pytest.mark.parametrize("make,match", [
    (lambda: EnvConfig(dt=0.0), "dt"),
    (lambda: EnvConfig(dt=float("nan")), "dt"),
    (lambda: EnvConfig(alpha=-0.1), "alpha"),
    (lambda: EnvConfig(beta="x"), "beta"),
    (lambda: EnvConfig(max_steps_train=0), "max_steps_train"),
    (lambda: EnvConfig(max_steps_eval=2.5), "max_steps_eval"),
    (lambda: EnvConfig(saturate="yes"), "saturate"),
    (lambda: EnvConfig(realism=None), "realism"),
    (lambda: EnvConfig(params=QuadParams(m=np.ones(3) * 2)), "scalar"),
    (lambda: EnvConfig(params=QuadParams(drag_lin=0.1)), "drag"),
    (lambda: ObsScale(x=0.0), "ObsScale.x"),
    (lambda: ObsScale(v=-4), "ObsScale.v"),
    (lambda: RewardWeights(k_x=-1), "k_x"),
    (lambda: RewardWeights(k_b1=0, k_Ib1=0, k_W3=0), "mod2"),
    (lambda: InitDistribution(p_rest=1.5), "p_rest"),
    (lambda: InitDistribution(x=-0.1), "InitDistribution.x"),
    (lambda: InitDistribution(tilt=2.0), "tilt"),
    (lambda: InitDistribution(eIx=-1.0), "InitDistribution.eIx"),
    (lambda: InitDistribution(eIb1=float("nan")), "InitDistribution.eIb1"),
    (lambda: ActionScale(f_min=10.0, f_max=5.0), "f_max"),
    (lambda: ActionScale(M3=0.0), "M3"),
])
def test_bad_config_values(make, match):
    with pytest.raises(ValueError, match=match):
        make()


# ---- initial leaky integrals (an option beyond the paper) ----------------------------------------
def test_initial_integrals_off_keep_the_paper_stream():
    # the paper's distribution draws nothing extra: the same states as before the option existed
    a = QuadVecEnv("mod", 6, seed=3)
    b = QuadVecEnv("mod", 6, seed=3, config=EnvConfig(init_train=InitDistribution(eIx=0.0, eIb1=0.0)))
    oa, _ = a.reset()
    ob, _ = b.reset()
    np.testing.assert_array_equal(oa["trans"], ob["trans"])
    np.testing.assert_array_equal(a.eIx, 0.0)
    np.testing.assert_array_equal(a.eIb1, 0.0)


def test_initial_integrals_are_drawn_within_their_widths_and_observed():
    init = InitDistribution(p_rest=1.0, eIx=2.0, eIb1=0.5)
    cfg = EnvConfig(init_train=init, domain_randomization=False)
    env = QuadVecEnv("mod", 400, config=cfg, seed=1)
    obs, _ = env.reset()
    eIx, eIb1 = env.eIx, env.eIb1
    # every vehicle, the ones at rest included (here all), starts with its own wound-up integral
    assert np.abs(eIx).max() <= 2.0 and np.abs(eIx).max() > 1.8
    assert np.abs(eIb1).max() <= 0.5 and np.abs(eIb1).max() > 0.45
    assert np.abs(eIx).min() < 0.05 and np.abs(eIx.mean(axis=0)).max() < 0.3  # uniform, centred
    # the e3 component is clipped per component only: it is the stored integral / 3 m s
    col = obs_layout("trans").slice("eIx").start + 2
    np.testing.assert_allclose(obs["trans"][:, col], eIx[:, 2] / cfg.obs_scale.eIx, rtol=1e-6)
    # and the integral then evolves from there (rest at the goal: only the leak acts)
    env.step(hover_actions(env))
    decay = np.exp(-cfg.alpha * cfg.dt)
    np.testing.assert_allclose(env.eIx, eIx * decay, atol=1e-9)


# ---- moving goals in training (an option beyond the paper) ---------------------------------------
def _zero_actions(env):
    return {a: np.zeros((env.num_envs, env.act_dims[a])) for a in env.agents}


def test_moving_goal_off_is_the_fixed_goal():
    from equirotor.envs.moving_goal import MovingGoal

    a = QuadVecEnv("mod", 6, seed=11)
    b = QuadVecEnv("mod", 6, seed=11, config=EnvConfig(moving_goal=MovingGoal(p=0.0, radius=2.0)))
    oa, ob = a.reset()[0], b.reset()[0]
    for _ in range(20):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        oa, ob = a.step(_zero_actions(a))[0], b.step(_zero_actions(b))[0]


def test_moving_goal_starts_at_the_goal_and_has_consistent_derivatives():
    from equirotor.envs.moving_goal import MovingGoal

    env = QuadVecEnv("mono", 16, seed=2, config=EnvConfig(moving_goal=MovingGoal(p=1.0)))
    fixed = QuadVecEnv("mono", 16, seed=2)
    env.reset(), fixed.reset()
    np.testing.assert_array_equal(env.reference.x_d, fixed.reference.x_d)   # x_d(0) = the goal
    np.testing.assert_array_equal(env.state.x, fixed.state.x)               # same initial states
    assert np.abs(env.reference.v_d).max() > 0.1
    refs = []
    for _ in range(3):
        env.step(_zero_actions(env))
        r = env.reference
        refs.append((r.x_d.copy(), r.v_d.copy(), r.b1d.copy(), r.b1d_dot.copy()))
    dt = env.config.dt
    np.testing.assert_allclose((refs[2][0] - refs[0][0]) / (2 * dt), refs[1][1], atol=1e-3)
    np.testing.assert_allclose((refs[2][2] - refs[0][2]) / (2 * dt), refs[1][3], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(refs[1][2], axis=1), 1.0, atol=1e-12)
    assert np.abs(refs[1][3]).max() > 0.0          # the heading turns


def test_moving_goal_only_in_training_and_only_for_stabilise():
    from equirotor.envs.moving_goal import MovingGoal

    cfg = EnvConfig(moving_goal=MovingGoal(p=1.0))
    ev = QuadVecEnv("mod", 4, seed=0, mode="eval", config=cfg)
    ev.reset()
    ev.step(_zero_actions(ev))
    np.testing.assert_array_equal(ev.reference.v_d, 0.0)
    with pytest.raises(ValueError, match="stabilise"):
        QuadVecEnv("mod", 4, trajectory="circle", config=cfg)


@pytest.mark.parametrize("kw, field", [({"p": 1.5}, "p"), ({"radius": -1}, "radius"),
                                       ({"period_min": 5.0, "period_max": 4.0}, "period_min")])
def test_moving_goal_bad_values(kw, field):
    from equirotor.envs.moving_goal import MovingGoal

    with pytest.raises(ValueError, match=f"MovingGoal.{field}"):
        MovingGoal(**kw)
