"""Exact equivariance of every network x framework x family, in float32 and float64.

For random group elements g and random inputs (after randomly perturbing every parameter, so the
symmetry comes from the construction and not from the initial values, e.g. zero biases):
    actors:             max |pi(g.o) - rho_a(g) pi(o)|
    stochastic actors:  the same for the mean action, mu(g.o) = rho_a(g) mu(o), log-std invariant,
                        log pi(rho_a(g) u | g.o) = log pi(u | o) for samples u
    critics:            max |Q(g.o, g.a) - Q(o, a)|, |V(g.o) - V(o)|
must be < 1e-5 in float32 and < 1e-10 in float64; the group action is the canonical
``equirotor.symmetry.act`` (rho matrices). A plain MLP fails the same checks (sanity).
"""
import copy
import functools

import pytest
import torch

from equirotor.nets import build_actor, build_critic, build_stochastic_actor
from equirotor.symmetry import act, actor_group, critic_group, random_elements

EQUIVARIANT_FAMILIES = ["inv", "emlp"]
TOL = {torch.float32: 1e-5, torch.float64: 1e-10}
DTYPES = [torch.float32, torch.float64]
B = 64

ACTORS = [("mono", "mono"), ("mod", "trans"), ("mod", "yaw")]
ACTOR_KINDS = ["det", "sto-state-std", "sto-param-std"]
CRITICS = [("mono", None, True), ("mod", None, True), ("mod", "trans", False), ("mod", "yaw", False)]


def _cid(c):
    fw, agent, cen = c
    return f"{fw}-{'ctde' if cen and fw == 'mod' else (agent or 'mono')}"


@functools.lru_cache(maxsize=None)
def _built(kind, case, family, dtype, ensemble):
    torch.manual_seed(0)
    if kind == "critic-q" or kind == "critic-v":
        fw, agent, cen = case
        return build_critic(fw, family, agent, kind[-1], cen, ensemble=ensemble, dtype=dtype)
    fw, agent = case
    if kind == "det":
        return build_actor(fw, agent, family, ensemble=ensemble, dtype=dtype)
    return build_stochastic_actor(fw, agent, family, ensemble=ensemble, dtype=dtype,
                                  state_dependent_std=(kind == "sto-state-std"))


def make(kind, case, family, dtype, ensemble=None, scale=0.5):
    """A fresh copy of the network with every parameter p perturbed by N(0, (scale * rms(p))^2)
    (rms 0, e.g. zero-initialised biases: 0.1 instead), so no symmetry comes from the initial values."""
    net = copy.deepcopy(_built(kind, case, family, dtype, ensemble))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in net.parameters():
            rms = p.pow(2).mean().sqrt().item()
            p.add_(scale * (rms if rms > 0 else 0.1) * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return net


def _rand(rng, n, d, dtype):
    return torch.tensor(rng.uniform(-1.0, 1.0, (n, d)), dtype=dtype)


def _g(layout, group, x, theta, sign):
    return act(layout, group, x, theta, sign)


def actor_error(net, group, rng, dtype, ensemble=None):
    o = _rand(rng, B, net.obs_layout.dim, dtype)
    theta, sign = random_elements(group, B, rng)
    with torch.no_grad():
        a, ga = net(o), net(_g(net.obs_layout, group, o, theta, sign))
    if ensemble is not None:
        assert a.shape == (ensemble, B, net.act_layout.dim)
        return max((ga[e] - _g(net.act_layout, group, a[e], theta, sign)).abs().max().item() for e in range(ensemble))
    assert a.shape == (B, net.act_layout.dim)
    assert a.abs().max() <= 1.0
    return (ga - _g(net.act_layout, group, a, theta, sign)).abs().max().item()


def critic_error(net, group, rng, dtype):
    o = _rand(rng, B, net.obs_layout.dim, dtype)
    theta, sign = random_elements(group, B, rng)
    go = _g(net.obs_layout, group, o, theta, sign)
    with torch.no_grad():
        if net.kind == "q":
            a = _rand(rng, B, net.act_layout.dim, dtype)
            q, gq = net(o, a), net(go, _g(net.act_layout, group, a, theta, sign))
        else:
            q, gq = net(o), net(go)
    assert q.shape[-1] == B and torch.isfinite(q).all()
    return (gq - q).abs().max().item()


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
@pytest.mark.parametrize("family", EQUIVARIANT_FAMILIES)
@pytest.mark.parametrize("kind", ACTOR_KINDS)
@pytest.mark.parametrize("case", ACTORS, ids=lambda c: c[1])
def test_actor_equivariance(case, kind, family, dtype, rng):
    net = make(kind, case, family, dtype)
    err = actor_error(net, actor_group(*case), rng, dtype)
    assert err < TOL[dtype], f"{family} {kind} actor {case}: {err:.2e}"


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
@pytest.mark.parametrize("family", EQUIVARIANT_FAMILIES)
@pytest.mark.parametrize("kind", ["q", "v"])
@pytest.mark.parametrize("case", CRITICS, ids=_cid)
def test_critic_invariance(case, kind, family, dtype, rng):
    net = make(f"critic-{kind}", case, family, dtype, ensemble=2)
    err = critic_error(net, critic_group(*case), rng, dtype)
    assert err < TOL[dtype], f"{family} {kind} critic {case}: {err:.2e}"


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
@pytest.mark.parametrize("family", EQUIVARIANT_FAMILIES)
@pytest.mark.parametrize("kind", ["sto-state-std", "sto-param-std"])
@pytest.mark.parametrize("case", ACTORS, ids=lambda c: c[1])
def test_stochastic_actor_is_equivariant_as_a_distribution(case, kind, family, dtype, rng):
    net = make(kind, case, family, dtype)
    group = actor_group(*case)
    o = _rand(rng, B, net.obs_layout.dim, dtype)
    theta, sign = random_elements(group, B, rng)
    go = _g(net.obs_layout, group, o, theta, sign)
    with torch.no_grad():
        mu, log_std = net.distribution(o)
        gmu, glog_std = net.distribution(go)
        a, logp, u = net.sample(o)
        gu = _g(net.act_layout, group, u, theta, sign)
        glogp = net.log_prob(go, gu)
        ga = net.squash(gu)
    tol = TOL[dtype]
    assert (gmu - _g(net.act_layout, group, mu, theta, sign)).abs().max() < tol
    assert (glog_std - log_std).abs().max() < tol
    # the transformed sample is the squash of the transformed pre-squash sample, with the same density
    assert (ga - _g(net.act_layout, group, a, theta, sign)).abs().max() < tol
    assert ((glogp - logp).abs() / logp.abs().clamp(min=1.0)).max() < 10 * tol
    # tau noise isotropic in the horizontal plane: one std for both planar components
    for f in net.act_layout.fields:
        if f.kind == "vec":
            s = net.act_layout.slice(f.name).start
            torch.testing.assert_close(log_std[:, s], log_std[:, s + 1], rtol=0, atol=0)


@pytest.mark.parametrize("family", EQUIVARIANT_FAMILIES)
def test_ensemble_networks_are_equivariant_per_member(family, rng):
    dt = torch.float64
    for case in ACTORS:
        net = make("det", case, family, dt, ensemble=3)
        assert actor_error(net, actor_group(*case), rng, dt, ensemble=3) < TOL[dt]
    for case in CRITICS:
        net = make("critic-q", case, family, dt, ensemble=3)
        assert critic_error(net, critic_group(*case), rng, dt) < TOL[dt]
    # (E, B, in) inputs: each member sees its own rows
    net = make("det", ("mod", "trans"), family, dt, ensemble=3)
    o = _rand(rng, 3 * B, 15, dt).view(3, B, 15)
    theta, sign = random_elements("so2", B, rng)
    go = torch.stack([_g(net.obs_layout, "so2", o[e], theta, sign) for e in range(3)])
    with torch.no_grad():
        a, ga = net(o), net(go)
    for e in range(3):
        assert (ga[e] - _g(net.act_layout, "so2", a[e], theta, sign)).abs().max() < TOL[dt]


@pytest.mark.parametrize("kind", ACTOR_KINDS)
@pytest.mark.parametrize("case", [c for c in ACTORS], ids=lambda c: c[1])
def test_plain_mlp_actor_is_not_equivariant(case, kind, rng):
    """Sanity: the same check catches a network without the symmetry."""
    net = make(kind, case, "mlp", torch.float64)
    assert net.group == "trivial"
    assert actor_error(net, actor_group(*case), rng, torch.float64) > 1e-3


@pytest.mark.parametrize("kind", ["q", "v"])
@pytest.mark.parametrize("case", CRITICS, ids=_cid)
def test_plain_mlp_critic_is_not_invariant(case, kind, rng):
    net = make(f"critic-{kind}", case, "mlp", torch.float64, ensemble=2)
    assert critic_error(net, critic_group(*case), rng, torch.float64) > 1e-3


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
@pytest.mark.parametrize("kind", ["q", "v"])
@pytest.mark.parametrize("case", CRITICS, ids=_cid)
def test_layer_normalised_inv_critic_is_invariant(case, kind, dtype, rng):
    """critic_norm="layer" acts on invariant features, so the critic stays exactly invariant (its
    affine parameters are perturbed by make() like every other parameter)."""
    fw, agent, cen = case
    torch.manual_seed(0)
    net = build_critic(fw, "inv", agent, kind, cen, ensemble=2, dtype=dtype, norm="layer")
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    assert any("EnsembleLayerNorm" in type(m).__name__ for m in net.modules())
    err = critic_error(net, critic_group(*case), rng, dtype)
    assert err < TOL[dtype], f"layer-normalised inv {kind} critic {case}: {err:.2e}"
    plain = build_critic(fw, "mlp", agent, kind, cen, ensemble=2, dtype=torch.float64, norm="layer")
    assert critic_error(plain, critic_group(*case), rng, torch.float64) > 1e-3
