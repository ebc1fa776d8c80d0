"""Anchored actors (nets.heads, "anchored actors"; TrainConfig.actor_anchor): the policy commands the hover
action exactly at the hover equilibrium, stays as equivariant as its trunk, keeps the constraint through
gradient steps, and survives its build spec and state dict."""
import copy

import numpy as np
import pytest
import torch

from equirotor.algos.base import Algorithm, ProblemSpec, get_algorithm
from equirotor.algos.config import ConfigError, make_config
from equirotor.envs import ActionScale, equilibrium_observation, obs_layout
from equirotor.envs.layout import AGENTS, MONO_ACT, TRANS_ACT, YAW_ACT
from equirotor.nets import build_actor, build_from_spec, build_stochastic_actor
from equirotor.nets.heads import fixed_mask
from equirotor.nets.squash import Squash, unsquash
from equirotor.symmetry import act, actor_group, random_elements

ACTORS = [("mono", "mono"), ("mod", "trans"), ("mod", "yaw")]
KINDS = ["det", "sac", "ppo"]
FAMILIES = ["mlp", "inv", "emlp"]
TOL = {torch.float32: 1e-5, torch.float64: 1e-10}


def _anchor(agent):
    return equilibrium_observation(agent), ActionScale().hover_action(agent)


def _build(kind, framework, agent, family, dtype=torch.float32, anchor=None, ensemble=None):
    """A freshly built actor, initialised from a fixed seed (not from whatever the global RNG holds
    after the tests that ran before)."""
    with torch.random.fork_rng():
        torch.manual_seed(0)
        if kind == "det":
            return build_actor(framework, agent, family, dtype=dtype, anchor=anchor, ensemble=ensemble)
        return build_stochastic_actor(framework, agent, family, dtype=dtype, anchor=anchor, ensemble=ensemble,
                                      state_dependent_std=(kind == "sac"))


def _perturb(net, seed=1):
    """Every parameter moved off its initial value (zero biases included), so the anchor, not the
    initialisation, is what puts hover at the equilibrium."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            rms = p.pow(2).mean().sqrt().item()
            p.add_(0.5 * (rms if rms > 0 else 0.1) * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return net


def test_equilibrium_observation_is_the_hover_state():
    np.testing.assert_array_equal(equilibrium_observation("yaw"), np.zeros(3, np.float32))
    trans = np.zeros(15, np.float32)
    trans[obs_layout("trans").slice("b3")] = (0.0, 0.0, 1.0)
    np.testing.assert_array_equal(equilibrium_observation("trans"), trans)
    mono = equilibrium_observation("mono")
    lay = obs_layout("mono")
    for name, col in (("b1", 0), ("b2", 1), ("b3", 2)):
        np.testing.assert_array_equal(mono[lay.slice(name)], np.eye(3)[col])
    assert np.count_nonzero(mono) == 3
    with pytest.raises(ValueError, match="unknown agent"):
        equilibrium_observation("pilot")


def test_unsquash_inverts_the_squash_and_rejects_the_boundary():
    a = np.array([-0.14, 0.3, -0.2, 0.1])
    u = unsquash(TRANS_ACT, a)
    np.testing.assert_allclose(Squash(TRANS_ACT)(torch.as_tensor(u)).numpy(), a, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(unsquash(YAW_ACT, [0.0]), [0.0])
    with pytest.raises(ValueError, match="norm < 1"):
        unsquash(TRANS_ACT, [0.0, 0.8, 0.8, 0.0])
    with pytest.raises(ValueError, match=r"\(-1, 1\)"):
        unsquash(MONO_ACT, [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="4 finite numbers"):
        unsquash(MONO_ACT, [0.0, 0.0])


def test_fixed_mask_is_the_subspace_the_group_fixes():
    np.testing.assert_array_equal(fixed_mask(TRANS_ACT, "so2"), [1, 0, 0, 1])      # f, tau_e3
    np.testing.assert_array_equal(fixed_mask(TRANS_ACT, "trivial"), [1, 1, 1, 1])
    np.testing.assert_array_equal(fixed_mask(YAW_ACT, "z2"), [0])                  # odd: only 0 is fixed
    np.testing.assert_array_equal(fixed_mask(MONO_ACT, "so2"), [1, 1, 1, 1])       # body-frame: invariant


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("case", ACTORS, ids=lambda c: c[1])
def test_anchored_actor_commands_hover_at_the_equilibrium(case, kind, family, dtype):
    fw, agent = case
    star, hover = _anchor(agent)
    net = _perturb(_build(kind, fw, agent, family, dtype, anchor=(star, hover)))
    plain = _perturb(_build(kind, fw, agent, family, dtype))
    o = torch.as_tensor(star, dtype=dtype)[None]
    with torch.no_grad():
        a, a_plain = net(o)[0].numpy(), plain(o)[0].numpy()
    np.testing.assert_allclose(a, hover, rtol=0, atol=10 * TOL[dtype])
    if agent != "yaw" or family == "mlp":  # an odd (equivariant) yaw actor gives 0 at 0 on its own
        assert np.abs(a_plain - hover).max() > 1e-3, "the check would pass without the anchor"
    if kind != "det":  # the anchor shifts the mean, the log-std is the trunk's
        with torch.no_grad():
            _, ls = net.distribution(o)
        assert torch.isfinite(ls).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
@pytest.mark.parametrize("family", ["inv", "emlp"])
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("case", ACTORS, ids=lambda c: c[1])
def test_anchored_actor_stays_equivariant(case, kind, family, dtype, rng):
    fw, agent = case
    net = _perturb(_build(kind, fw, agent, family, dtype, anchor=_anchor(agent)))
    group = actor_group(fw, agent)
    o = torch.as_tensor(rng.uniform(-1, 1, (64, net.obs_layout.dim)), dtype=dtype)
    theta, sign = random_elements(group, 64, rng)
    with torch.no_grad():
        a, ga = net(o), net(act(net.obs_layout, group, o, theta, sign))
    err = (ga - act(net.act_layout, group, a, theta, sign)).abs().max().item()
    assert err < TOL[dtype], f"{family} {kind} {agent}: {err:.2e}"


def test_anchored_ensemble_actor_holds_the_anchor_per_member():
    star, hover = _anchor("trans")
    net = _perturb(_build("det", "mod", "trans", "emlp", torch.float64, anchor=(star, hover), ensemble=3))
    o = torch.as_tensor(np.stack([star, star * 0.5]), dtype=torch.float64)
    with torch.no_grad():
        a = net(o)                                   # (B, .) input broadcast to every member
        a3 = net(o.expand(3, 2, 15).contiguous())    # (E, B, .) input
    assert a.shape == (3, 2, 4)
    np.testing.assert_allclose(a[:, 0].numpy(), np.tile(hover, (3, 1)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(a3.numpy(), a.numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("family", ["mlp", "emlp"])
def test_anchor_holds_through_gradient_steps(family):
    star, hover = _anchor("trans")
    net = _build("det", "mod", "trans", family, anchor=(star, hover))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(0)
    target = torch.rand(32, 4, generator=g) * 2 - 1
    before = None
    for _ in range(20):
        o = torch.rand(32, 15, generator=g) * 2 - 1
        loss = (net(o) - target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        before = loss.item() if before is None else before
    with torch.no_grad():
        a = net(torch.as_tensor(star)[None])[0].numpy()
    np.testing.assert_allclose(a, hover, rtol=0, atol=1e-5)
    assert loss.item() < before, "the constrained network still learns"


@pytest.mark.parametrize("kind", KINDS)
def test_anchor_survives_build_spec_and_state_dict(kind):
    star, hover = _anchor("trans")
    net = _perturb(_build(kind, "mod", "trans", "emlp", anchor=(star, hover)))
    spec = copy.deepcopy(net.build_spec)
    assert np.allclose(spec["anchor"][0], star) and np.allclose(spec["anchor"][1], hover)
    twin = build_from_spec(spec)
    twin.load_state_dict(net.state_dict())
    o = torch.rand(8, 15) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(twin(o), net(o), rtol=0, atol=0)
    plain = _build(kind, "mod", "trans", "emlp")
    assert "anchor" not in plain.build_spec          # older sidecars read the same as before
    with pytest.raises(RuntimeError):                # an anchored state dict is not a plain one
        plain.load_state_dict(net.state_dict())


def test_bad_anchor_is_rejected():
    star, hover = _anchor("trans")
    with pytest.raises(ValueError, match="15 finite numbers"):
        build_actor("mod", "trans", "mlp", anchor=(star[:3], hover))
    with pytest.raises(ValueError, match="pair"):
        build_actor("mod", "trans", "mlp", anchor=star)
    with pytest.raises(ValueError, match="unsquashed"):
        build_actor("mod", "trans", "mlp", anchor=(star, [1.0, 0.0, 0.0, 0.0]))


def test_config_switches_the_anchor_per_algorithm():
    with pytest.raises(ConfigError, match="actor_anchor must be a bool"):
        make_config(preset="mod-emlp", actor_anchor="yes")
    assert make_config(preset="mod-emlp").actor_anchor is False          # definitions §7: unconstrained
    assert make_config(preset="mod-emlp", quick=True).actor_anchor is True
    problem = ProblemSpec("mod", AGENTS["mod"], {"trans": 15, "yaw": 3}, {"trans": 4, "yaw": 1},
                          {a: ActionScale().hover_action(a) for a in AGENTS["mod"]})
    for algo in ("td3", "sac", "ppo"):
        cls: type[Algorithm] = get_algorithm(algo)
        for on in (False, True):
            cfg = make_config(preset="mod-mlp", algo=algo, actor_anchor=on)
            nets = {a: cls.make_actor(problem, cfg, a) for a in AGENTS["mod"]}
            assert all(n.anchored is on for n in nets.values()), (algo, on)
