"""TrainConfig: presets, overrides, validation messages, JSON round trip."""
import dataclasses
import json

import pytest

from equirotor.algos.config import (
    DEMO, PRESETS, ConfigError, TrainConfig, apply_overrides, config_from_dict, make_config,
)
from equirotor.envs import EnvConfig
from equirotor.envs.moving_goal import MovingGoal


def test_defaults_are_the_spec_values():
    c = TrainConfig()
    assert (c.gamma, c.batch_size, c.buffer_size, c.grad_clip) == (0.99, 256, 1_000_000, 100.0)
    assert (c.actor_lr, c.actor_lr_min, c.critic_lr, c.critic_lr_min) == (3e-4, 1e-5, 2e-4, 1e-5)
    assert (c.reg_temporal, c.reg_spatial, c.reg_spatial_std, c.reg_magnitude) == (0.4, 0.3, 0.05, 0.6)
    assert (c.eval_every, c.eval_episodes) == (2000, 10)
    t = c.td3
    assert (t.tau, t.policy_delay, t.expl_noise_start, t.expl_noise_end, t.target_noise, t.target_noise_clip) == (
        0.005, 3, 0.3, 0.05, 0.2, 0.5)
    assert (c.sac.alpha, c.sac.target_update_every) == (0.05, 3)
    p = c.ppo
    assert (p.horizon, p.epochs, p.minibatch_size, p.clip, p.gae_lambda, p.entropy_coef, p.l2) == (
        7000, 20, 128, 0.2, 0.9, 1e-2, 1e-4)
    assert c.ctde and c.framework == "mod" and c.net == "emlp"


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_presets(preset):
    c = make_config(preset)
    fw, net = preset.split("-")
    assert (c.framework, c.net, c.preset) == (fw, net, preset)
    assert c.run_name == f"{preset}-td3-s0"


def test_explicit_fields_and_overrides_take_precedence():
    c = make_config("mono-mlp", net="inv", seed=3, overrides=["td3.policy_delay=2", "batch_size=64",
                                                              "actor_hidden=32,32", "env.saturate=false",
                                                              "lr_restart_period=none", "updates_per_step=0.1"])
    assert (c.framework, c.net, c.seed, c.td3.policy_delay, c.batch_size) == ("mono", "inv", 3, 2, 64)
    assert c.actor_hidden == (32, 32) and c.env == EnvConfig(saturate=False) and c.lr_restart_period is None
    assert c.updates_per_step == 0.1
    assert make_config("mod-emlp", ctde=False).run_name == "mod-emlp-dtde-td3-s0"


def test_json_round_trip():
    c = make_config("mod-emlp", overrides=["sac.autotune=true", "critic_hidden=8,8"])
    d = json.loads(c.to_json())
    assert config_from_dict(d) == c
    assert c.replace(seed=5).seed == 5 and c.seed == 0


def test_env_is_a_typed_env_config_with_every_field_in_json():
    c = make_config("mod-emlp", overrides=["env.saturate=false", 'env.moving_goal={"p": 0.5}',
                                           'env.reward_weights={"k_xl": 2}', "env.moving_goal.radius=1",
                                           "env.realism.motor_tau=0.03", 'env.action_scale={"M12": 2}'])
    assert isinstance(c.env, EnvConfig) and not c.env.saturate
    assert (c.env.moving_goal.p, c.env.moving_goal.radius, c.env.reward_weights.k_xl) == (0.5, 1.0, 2.0)
    assert c.env.realism.motor_tau == 0.03 and c.env.action_scale.M12 == 2.0
    d = json.loads(c.to_json())
    assert set(d["env"]) == {f.name for f in dataclasses.fields(EnvConfig)}
    assert d["env"]["moving_goal"]["period_max"] == EnvConfig().moving_goal.period_max
    assert config_from_dict(d) == c and config_from_dict(d).env == c.env
    # a later override of a nested field keeps the earlier ones
    assert apply_overrides(c, ['env.moving_goal={"z_amp": 0.1}']).env.moving_goal.p == 0.5


def test_older_runs_env_overrides_are_read_as_fields_over_the_defaults():
    old = {**TrainConfig().to_dict(), "env": {"saturate": False, "moving_goal": {"p": 0.25}}}
    c = config_from_dict(old)
    assert c.env == EnvConfig(saturate=False, moving_goal=MovingGoal(p=0.25))
    assert config_from_dict({**old, "env": {}}).env == EnvConfig()
    assert TrainConfig(env={"dt": 0.01}).env.dt == 0.01
    with pytest.raises(ConfigError, match="env.moving_goal.q"):
        config_from_dict({**old, "env": {"moving_goal": {"q": 1}}})


@pytest.mark.parametrize("override, words", [
    ("foo=1", ["unknown config field 'foo'"]),
    ("td3.bar=2", ["unknown field 'td3.bar'", "policy_delay"]),
    ("batch_size=0", ["batch_size", ">= 1"]),
    ("batch_size=2.5", ["batch_size", "int"]),
    ("td3.tau=2", ["td3.tau", "(0.0, 1.0]"]),
    ("td3.policy_delay=0", ["td3.policy_delay", ">= 1"]),
    ("net=resnet", ["net", "mlp", "emlp", "inv"]),
    ("algo=dqn", ["algo", "td3"]),
    ("gamma=abc", ["gamma", "number"]),
    ("gamma=1.0", ["gamma", "[0.0, 1.0)"]),
    ("ctde=maybe", ["ctde", "bool"]),
    ("updates_per_step=0", ["updates_per_step", "(0, 64]"]),
    ("actor_lr_min=1e-3", ["actor_lr_min", "<= actor_lr"]),
    ("ppo.gae_lambda=1.5", ["ppo.gae_lambda"]),
    ("sac.alpha=-1", ["sac.alpha", ">= 0"]),
    ("checkpoint_every=7", ["checkpoint_every", "multiple of num_envs"]),
    ("buffer_size=10", ["buffer_size", ">= batch_size"]),
    ("noequals", ["key=value"]),
    ("actor_hidden=a,b", ["actor_hidden", "ints"]),
    ("env.no_such_field=1", ["env.no_such_field", "EnvConfig"]),
    ("env.moving_goal.nope=1", ["env.moving_goal.nope", "MovingGoal"]),
    ("env.moving_goal=3", ["env.moving_goal", "JSON object"]),
    ("env.dt=-1", ["EnvConfig.dt", "> 0"]),
    ("env.saturate=maybe", ["env.saturate", "bool"]),
])
def test_errors_name_the_field(override, words):
    with pytest.raises(ConfigError) as e:
        make_config("mod-emlp", overrides=[override])
    for w in words:
        assert w in str(e.value)


def test_unknown_preset_and_field():
    with pytest.raises(ConfigError, match="unknown preset 'mod-cnn'.*mod-emlp"):
        make_config("mod-cnn")
    with pytest.raises(ConfigError, match="unknown config field 'stepz'"):
        make_config(stepz=3)
    with pytest.raises(ConfigError, match="unknown config field 'bogus'"):
        config_from_dict({**TrainConfig().to_dict(), "bogus": 1})
    with pytest.raises(ConfigError, match="unknown field td3.nope"):
        config_from_dict({**TrainConfig().to_dict(), "td3": {"nope": 1}})


def test_overrides_return_a_new_config():
    c = TrainConfig()
    c2 = apply_overrides(c, ["seed=4"])
    assert c.seed == 0 and c2.seed == 4


def test_demo_preset_is_valid():
    c = make_config(DEMO["preset"], algo=DEMO["algo"], total_steps=DEMO["total_steps"], seed=DEMO["seed"], quick=True)
    assert c.framework == "mod" and c.net == "emlp" and c.algo == "td3"
    assert c.total_steps == DEMO["total_steps"] and c.seed == DEMO["seed"]


def test_quick_recipe_defaults_its_steps_and_yields_to_overrides():
    from equirotor.algos.config import QUICK_STEPS

    q = make_config("mod-emlp", quick=True)
    assert q.total_steps == QUICK_STEPS and q.td3.tau != TrainConfig().td3.tau
    assert make_config("mod-emlp", quick=True, total_steps=1234).total_steps == 1234
    assert make_config("mod-emlp", quick=True, overrides=["td3.tau=0.01"]).td3.tau == 0.01
    paper = make_config("mod-emlp")
    assert paper.td3 == TrainConfig().td3 and paper.total_steps == TrainConfig().total_steps


@pytest.mark.parametrize("algo", ["td3", "sac", "ppo"])
def test_quick_recipe_per_algorithm(algo):
    """--quick adds its algorithm's part (QUICK_ALGO) and budget (QUICK_ALGO_STEPS), the same for every
    framework, and leaves the other algorithms' sections at the paper's values."""
    from equirotor.algos.config import QUICK_ALGO, QUICK_ALGO_STEPS

    paper = TrainConfig()
    cfgs = [make_config(p, algo=algo, quick=True) for p in ("mono-mlp", "mono-emlp", "mod-mlp", "mod-emlp")]
    for c in cfgs:
        assert c.total_steps == QUICK_ALGO_STEPS[algo]
        for other in {"td3", "sac", "ppo"} - {algo}:
            assert getattr(c, other) == getattr(paper, other)
        # the algorithm's section and schedule are the same in the four frameworks
        assert getattr(c, algo) == getattr(cfgs[0], algo) and c.lr_restart_period == cfgs[0].lr_restart_period
    c = cfgs[-1]
    if algo == "td3":
        assert c.td3.tau == 0.05
    elif algo == "sac":
        assert c.sac.tau == 0.05 and c.sac.alpha == paper.sac.alpha
    else:
        assert c.ppo.entropy_coef == 0.0 and c.lr_restart_period == QUICK_ALGO_STEPS["ppo"]
    assert set(QUICK_ALGO) == {"td3", "sac", "ppo"}
    assert make_config("mod-emlp", algo=algo, quick=True, total_steps=1000).total_steps == 1000


def test_crash_bounds_override():
    c = make_config("mod-emlp", quick=True, overrides=["env.crash_bounds.x=0.5", "env.obs_scale.x=0.3"])
    assert c.env.crash_bounds.x == 0.5 and c.env.obs_scale.x == 0.3 and c.env.crash_bounds.v is None
    with pytest.raises(ValueError, match="crash_bounds"):
        make_config("mod-emlp", overrides=["env.crash_bounds.x=-1"])
