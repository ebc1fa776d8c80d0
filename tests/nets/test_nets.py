"""Networks: ensemble contract, squash and log-det, stochastic heads, builders, gradients, checkpoints."""

import numpy as np
import pytest
import torch

from equirotor.envs.layout import Field, Layout, TRANS_ACT, TRANS_OBS, YAW_OBS
from equirotor.nets import (
    DEFAULT_HIDDEN, FAMILIES, MLP, EnsembleLinear, SO2Features, Squash, build_actor, build_critic,
    build_stochastic_actor, count_parameters, extract_member, load_network, make_invariant_trunk, save_network,
    stack_members,
)
from equirotor.symmetry import MOD_JOINT_ACT, MOD_JOINT_OBS

ALL_FAMILIES = list(FAMILIES)  # mlp, emlp, inv
ACTORS = [("mono", "mono"), ("mod", "trans"), ("mod", "yaw")]
CRITICS = [("mono", None, True), ("mod", None, True), ("mod", "trans", False), ("mod", "yaw", False)]


def _rand(n, d, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, d, generator=g, dtype=dtype) * 2 - 1


def _all_networks(family, ensemble_critic=2):
    """(name, net, kind) for every actor / stochastic actor / critic of ``family`` (float64)."""
    out = []
    for fw, agent in ACTORS:
        out.append((f"actor {agent}", build_actor(fw, agent, family, dtype=torch.float64), "actor"))
        for sd in (True, False):
            out.append((f"sto-actor {agent} sd={sd}", build_stochastic_actor(
                fw, agent, family, dtype=torch.float64, state_dependent_std=sd), "stochastic"))
    for fw, agent, cen in CRITICS:
        for kind in "qv":
            net = build_critic(fw, family, agent, kind, cen, ensemble=ensemble_critic, dtype=torch.float64)
            out.append((f"{kind} {fw} {agent} cen={cen}", net, kind))
    return out


def _forward(net, kind, o, a=None):
    if kind == "actor":
        return net(o)
    if kind == "stochastic":
        act_, logp, u = net.sample(o)
        return torch.cat([act_, logp.unsqueeze(-1), net.log_prob(o, u.detach()).unsqueeze(-1)], -1)
    return net(o, a) if kind == "q" else net(o)


# ---------------------------------------------------------------------------------------------- layers
def test_ensemble_linear_matches_members():
    torch.manual_seed(0)
    lin = EnsembleLinear(5, 7, ensemble=3, dtype=torch.float64)
    assert lin.weight.shape == (3, 5, 7) and lin.bias.shape == (3, 7)
    with torch.no_grad():
        lin.bias.normal_()
    x = _rand(11, 5)
    y = lin(x)
    assert y.shape == (3, 11, 7)
    xe = _rand(33, 5, seed=1).view(3, 11, 5)
    ye = lin(xe)
    for e in range(3):
        torch.testing.assert_close(y[e], x @ lin.weight[e] + lin.bias[e])
        torch.testing.assert_close(ye[e], xe[e] @ lin.weight[e] + lin.bias[e])
    assert not torch.allclose(lin.weight[0], lin.weight[1])  # members drawn independently
    single = EnsembleLinear(5, 7, dtype=torch.float64)
    assert single.weight.shape == (5, 7) and single(x).shape == (11, 7)
    assert EnsembleLinear(5, 7, bias=False)(x.float()).shape == (11, 7)


def test_orthogonal_and_default_init():
    lin = EnsembleLinear(6, 4, ensemble=2, gain=2.0, dtype=torch.float64)
    for w in lin.weight:  # (in, out) with orthonormal columns times the gain
        torch.testing.assert_close(w.T @ w, 4.0 * torch.eye(4, dtype=torch.float64))
    assert torch.all(lin.bias == 0)
    lin = EnsembleLinear(9, 4, init="default")
    assert lin.weight.abs().max() <= 1 / 3 and lin.bias.abs().max() <= 1 / 3 and lin.bias.abs().max() > 0
    with pytest.raises(ValueError, match="orthogonal"):
        EnsembleLinear(3, 3, init="xavier")


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu", "silu", "gelu"])
def test_mlp_shapes_dtypes_activations(activation):
    m = MLP(4, 3, (8, 8), activation, dtype=torch.float64)
    assert m(_rand(5, 4)).shape == (5, 3) and m(_rand(5, 4)).dtype == torch.float64
    me = MLP(4, 3, (8,), activation, ensemble=2)
    assert me(_rand(5, 4).float()).shape == (2, 5, 3)
    assert me.double()(_rand(5, 4)).dtype == torch.float64


@pytest.mark.parametrize("call, match", [
    (lambda: MLP(4, 3, (8,), "sigmoid"), "tanh"),
    (lambda: MLP(4, 3, (8, 0)), "positive ints"),
    (lambda: MLP(4, 3, 8), "sequence"),
    (lambda: MLP(4, 3, (8,), ensemble=0), "ensemble"),
    (lambda: MLP(4, 3, (8,))(torch.zeros(5, 3)), "last dimension 4"),
    (lambda: MLP(4, 3, (8,))(torch.zeros(2, 5, 4)), r"\(B, 4\)"),
    (lambda: MLP(4, 3, (8,), ensemble=2)(torch.zeros(3, 5, 4)), r"\(2, B, 4\)"),
    (lambda: MLP(4, 3, (8,))(np.zeros((5, 4))), "torch.Tensor"),
])
def test_mlp_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# ---------------------------------------------------------------------------------------------- features
def test_invariant_features_are_the_documented_ones():
    f = SO2Features(TRANS_OBS, "so2", dtype=torch.float64)
    k = 5
    assert f.num_features == k + k * (k + 1) // 2 + k * (k - 1) // 2
    x = _rand(7, 15)
    feats, L = f(x)
    V = x.view(7, 5, 3)
    P = V[..., :2]
    dots = P @ P.transpose(1, 2)
    cross = P[:, :, None, 0] * P[:, None, :, 1] - P[:, :, None, 1] * P[:, None, :, 0]
    iu, ic = np.triu_indices(k), np.triu_indices(k, 1)
    expect = torch.cat([V[..., 2], dots[:, iu[0], iu[1]], cross[:, ic[0], ic[1]]], -1)
    torch.testing.assert_close(feats, expect)
    assert f.feature_names[:2] == ["ex.z", "eIx.z"] and "ex x b3" in f.feature_names
    Lx, Ly = L
    torch.testing.assert_close(torch.stack([Lx[:, :5], Ly[:, :5]], -1), P)
    torch.testing.assert_close(torch.stack([Lx[:, 5:], Ly[:, 5:]], -1), torch.stack([-P[..., 1], P[..., 0]], -1))
    # without SO(2) nothing moves
    f0 = SO2Features(TRANS_OBS, "z2")
    assert f0.num_features == 15 and f0(x.float())[1] is None


def test_invariant_trunk_rejects_impossible_layouts():
    vec_out = Layout("v", (Field("v", 3, "vec"),))
    with pytest.raises(ValueError, match="vec fields"):
        make_invariant_trunk(YAW_OBS, vec_out, "so2xz2", (4,))
    odd_out = Layout("o", (Field("o", 1, "odd"),))
    with pytest.raises(ValueError, match="odd fields"):
        make_invariant_trunk(TRANS_OBS, odd_out, "so2xz2", (4,))


# ---------------------------------------------------------------------------------------------- squash
def _jacobian_logdet(sq, u):
    J = torch.autograd.functional.jacobian(lambda v: sq(v.unsqueeze(0))[0], u)
    return torch.linalg.slogdet(J)[1]


def test_squash_values_and_log_det():
    sq = Squash(TRANS_ACT)
    g = torch.Generator().manual_seed(0)
    u = torch.randn(40, 4, generator=g, dtype=torch.float64) * torch.logspace(-8, 0.7, 40, dtype=torch.float64)[:, None]
    u[0] = 0.0
    a = sq(u)
    assert a.abs().max() < 1
    torch.testing.assert_close(a[:, 0], torch.tanh(u[:, 0]))
    r = u[:, 1:].norm(dim=1)
    torch.testing.assert_close(a[:, 1:].norm(dim=1), torch.tanh(r))        # radial: |tau| = tanh |u|
    cos = (a[1:, 1:] * u[1:, 1:]).sum(1) / (a[1:, 1:].norm(dim=1) * r[1:])
    torch.testing.assert_close(cos, torch.ones_like(cos))                  # direction kept
    for i in range(40):
        torch.testing.assert_close(sq.log_det(u[i:i + 1])[0], _jacobian_logdet(sq, u[i]), atol=1e-9, rtol=1e-9)
    assert abs(sq.log_det(u[:1]).item()) < 1e-10  # identity Jacobian at 0 (up to the 1e-12 clamp)
    # large inputs stay finite
    big = torch.tensor([[30.0, 40.0, -50.0, 20.0]], dtype=torch.float64)
    assert torch.isfinite(sq.log_det(big)).all() and sq(big).abs().max() <= 1


def test_squash_gradient_at_zero_is_identity():
    sq = Squash(TRANS_ACT)
    J = torch.autograd.functional.jacobian(lambda v: sq(v.unsqueeze(0))[0], torch.zeros(4, dtype=torch.float64))
    torch.testing.assert_close(J, torch.eye(4, dtype=torch.float64))
    u = torch.zeros(3, 4, requires_grad=True)
    sq.log_det(u).sum().backward()
    assert torch.isfinite(u.grad).all()


# ---------------------------------------------------------------------------------------------- stochastic heads
@pytest.mark.parametrize("family", ALL_FAMILIES)
@pytest.mark.parametrize("sd", [True, False])
@pytest.mark.parametrize("case", ACTORS, ids=lambda c: c[1])
def test_stochastic_actor_density(case, sd, family):
    torch.manual_seed(0)
    net = build_stochastic_actor(*case, family, dtype=torch.float64, state_dependent_std=sd)
    o = _rand(16, net.obs_layout.dim)
    a, logp, u = net.sample(o, generator=torch.Generator().manual_seed(3))
    assert a.shape == u.shape == (16, net.act_layout.dim) and logp.shape == (16,)
    torch.testing.assert_close(a, net.squash(u))
    torch.testing.assert_close(net.log_prob(o, u), logp)  # PPO re-evaluation of stored samples
    mu, log_std = net.distribution(o)
    torch.testing.assert_close(net.log_prob_from(u, mu, log_std), logp)
    normal = torch.distributions.Normal(mu, log_std.exp())
    for i in range(4):  # change of variables against torch.distributions and an autograd Jacobian
        expect = normal.log_prob(u)[i].sum() - _jacobian_logdet(net.squash, u[i])
        torch.testing.assert_close(logp[i], expect, rtol=1e-9, atol=1e-9)
    ad, logpd, ud = net.sample(o, deterministic=True)
    torch.testing.assert_close(ud, mu)
    torch.testing.assert_close(ad, net(o))
    ent = net.gaussian_entropy(o)
    torch.testing.assert_close(ent, normal.entropy().sum(-1))
    if not sd:
        assert net.log_std.shape == (net.std_slots.dim,)
        torch.testing.assert_close(log_std, torch.full_like(log_std, -0.5))
    else:
        assert log_std.min() >= net.log_std_min and log_std.max() <= net.log_std_max


def test_stochastic_samples_follow_their_std():
    torch.manual_seed(0)
    net = build_stochastic_actor("mod", "trans", "inv", dtype=torch.float64, state_dependent_std=False)
    with torch.no_grad():
        net.log_std.copy_(torch.tensor([-1.0, -0.5, -2.0], dtype=torch.float64))  # f, tau planar, tau z
    o = _rand(1, 15).expand(20000, 15)
    _, _, u = net.sample(o, generator=torch.Generator().manual_seed(0))
    std = u.std(0)
    torch.testing.assert_close(std, torch.exp(torch.tensor([-1.0, -0.5, -0.5, -2.0], dtype=torch.float64)),
                               rtol=0.03, atol=0)


def test_stochastic_actor_bad_arguments():
    with pytest.raises(ValueError, match="log_std_min < log_std_max"):
        build_stochastic_actor("mod", "yaw", "inv", log_std_min=1.0, log_std_max=0.0)
    with pytest.raises(ValueError, match="log_std_init"):
        build_stochastic_actor("mod", "yaw", "inv", state_dependent_std=False, log_std_init=5.0)
    net = build_stochastic_actor("mod", "yaw", "inv")
    with pytest.raises(ValueError, match="pre_squash must have last dimension 1"):
        net.log_prob(torch.zeros(3, 3), torch.zeros(3, 2))


# ---------------------------------------------------------------------------------------------- builders
@pytest.mark.parametrize("family", ALL_FAMILIES)
def test_builder_shapes_and_defaults(family):
    B = 9
    for fw, agent in ACTORS:
        net = build_actor(fw, agent, family)
        o = torch.zeros(B, net.obs_layout.dim)
        assert net(o).shape == (B, net.act_layout.dim) and net(o).dtype == torch.float32
        assert net.build_spec["hidden"] == list(DEFAULT_HIDDEN[agent])
        assert net.group == ("trivial" if family == "mlp" else {"mono": "so2", "trans": "so2", "yaw": "z2"}[agent])
        assert build_actor(fw, agent, family, ensemble=3)(o).shape == (3, B, net.act_layout.dim)
        assert build_actor(fw, agent, family, dtype=torch.float64)(o.double()).dtype == torch.float64
    dims = {("mono", None, True): (23, 4), ("mod", None, True): (18, 5), ("mod", "trans", False): (15, 4),
            ("mod", "yaw", False): (3, 1)}
    for case, (do, da) in dims.items():
        q = build_critic(case[0], family, case[1], "q", case[2])
        assert q.ensemble == 2 and (q.obs_layout.dim, q.act_layout.dim) == (do, da)
        assert q(torch.zeros(B, do), torch.zeros(B, da)).shape == (2, B)
        v = build_critic(case[0], family, case[1], "v", case[2], ensemble=None)
        assert v.act_layout is None and v(torch.zeros(B, do)).shape == (B,)
        assert q.build_spec["hidden"] == [62, 62]
        # built in float32, converted afterwards: buffers follow the parameters
        q64 = build_critic(case[0], family, case[1], "q", case[2]).double()
        assert q64(torch.zeros(B, do, dtype=torch.float64), torch.zeros(B, da, dtype=torch.float64)).dtype \
            == torch.float64


def test_mlp_hidden_sizes_follow_the_paper():
    def widths(net):
        return [m.out_features for m in net.modules() if isinstance(m, EnsembleLinear)][:-1]
    assert widths(build_actor("mono", "mono", "mlp")) == [24, 24]
    assert widths(build_actor("mod", "trans", "mlp")) == [16, 16]
    assert widths(build_actor("mod", "yaw", "mlp")) == [4, 4]
    assert widths(build_critic("mod", "mlp")) == [62, 62]
    assert widths(build_critic("mono", "inv", hidden=(32, 16, 8))) == [32, 16, 8]


@pytest.mark.parametrize("call, match", [
    (lambda: build_actor("hybrid", "mono", "mlp"), r"\('mono', 'mod'\)"),
    (lambda: build_actor("mod", "mono", "mlp"), r"\('trans', 'yaw'\)"),
    (lambda: build_actor("mono", "mono", "cnn"), r"\('mlp', 'emlp', 'inv'\)"),
    (lambda: build_stochastic_actor("mono", "mono", "inv", activation="sigmoid"), "tanh"),
    (lambda: build_critic("mod", "inv", kind="a"), r"\('q', 'v'\)"),
    (lambda: build_critic("mod", "inv", centralised=False), "needs agent"),
    (lambda: build_critic("mod", "inv", agent="mono"), r"\('trans', 'yaw'\)"),
    (lambda: build_critic("duo", "inv"), r"\('mono', 'mod'\)"),
    (lambda: build_critic("mono", "inv", ensemble=-1), "ensemble"),
    (lambda: build_actor("mono", "mono", "inv", dtype=torch.float16), "float32 or torch.float64"),
    (lambda: build_actor("mono", "mono", "inv", hidden=(8, -1)), "positive ints"),
])
def test_builder_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_head_input_errors():
    q = build_critic("mod", "inv")
    with pytest.raises(ValueError, match="needs act"):
        q(torch.zeros(3, 18))
    with pytest.raises(ValueError, match="act must have last dimension 5"):
        q(torch.zeros(3, 18), torch.zeros(3, 4))
    with pytest.raises(ValueError, match="obs must have last dimension 18"):
        q(torch.zeros(3, 15), torch.zeros(3, 5))
    with pytest.raises(ValueError, match="takes obs only"):
        build_critic("mod", "inv", kind="v")(torch.zeros(3, 18), torch.zeros(3, 5))
    with pytest.raises(ValueError, match=r"\(2, B, 18\)"):
        q(torch.zeros(3, 4, 18), torch.zeros(3, 4, 5))
    with pytest.raises(ValueError, match="dtype torch.float64 but the network's parameters are torch.float32"):
        q(torch.zeros(3, 18, dtype=torch.float64), torch.zeros(3, 5))
    with pytest.raises(ValueError, match="obs has dtype"):
        build_actor("mod", "yaw", "inv")(torch.zeros(3, 3, dtype=torch.float64))
    # (B, .) obs and (E, B, .) actions broadcast (e.g. actions of an ensemble actor)
    assert q(torch.zeros(4, 18), torch.zeros(2, 4, 5)).shape == (2, 4)


# ---------------------------------------------------------------------------------------------- gradients
@pytest.mark.parametrize("family", ALL_FAMILIES)
@pytest.mark.parametrize("case", CRITICS, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}")
def test_critic_sees_every_input_coordinate(case, family):
    """Nonzero dQ/dx for every coordinate of obs and act on random data (the reference-code bug)."""
    torch.manual_seed(0)
    for kind in "qv":
        net = build_critic(case[0], family, case[1], kind, case[2], dtype=torch.float64)
        o = _rand(64, net.obs_layout.dim).requires_grad_(True)
        a = _rand(64, net.act_layout.dim, seed=1).requires_grad_(True) if kind == "q" else None
        net(o, a).sum().backward() if kind == "q" else net(o).sum().backward()
        for x, lay in ((o, net.obs_layout),) + (((a, net.act_layout),) if kind == "q" else ()):
            g = x.grad.abs().mean(0)
            assert torch.all(g > 1e-6), f"{family} {kind}: zero gradient for {np.array(lay.names)} {g}"


@pytest.mark.parametrize("family", ["inv", "emlp"])
def test_ctde_critic_uses_relative_signs_and_handedness(family):
    """Invariance comes from the group only: flipping ONE odd input, or mirroring the horizontal
    plane (not a rotation), changes Q; flipping all odd inputs together does not."""
    torch.manual_seed(0)
    net = build_critic("mod", family, dtype=torch.float64)
    o, a = _rand(64, 18), _rand(64, 5, seed=1)
    q = net(o, a)
    one = o.clone()
    one[:, 15] = -one[:, 15]                                   # e_b1 alone
    assert (net(one, a) - q).abs().max() > 1e-3
    allo, alla = o.clone(), a.clone()
    allo[:, 15:] *= -1
    alla[:, 4] *= -1
    assert (net(allo, alla) - q).abs().max() < 1e-10
    mirror_o, mirror_a = o.clone(), a.clone()
    for s in MOD_JOINT_OBS.vec_starts():
        mirror_o[:, s + 1] *= -1
    for s in MOD_JOINT_ACT.vec_starts():
        mirror_a[:, s + 1] *= -1
    assert (net(mirror_o, mirror_a) - q).abs().max() > 1e-3


@pytest.mark.parametrize("family", ALL_FAMILIES)
def test_gradients_reach_every_parameter(family):
    torch.manual_seed(0)
    for name, net, kind in _all_networks(family):
        o = _rand(32, net.obs_layout.dim)
        a = _rand(32, net.act_layout.dim, seed=1) if kind == "q" else None
        y = _forward(net, kind, o, a)
        (y * torch.randn_like(y)).sum().backward()
        for pname, p in net.named_parameters():
            assert p.grad is not None and p.grad.abs().max() > 0, f"{family} {name}: no gradient for {pname}"


# ---------------------------------------------------------------------------------------------- ensembles
@pytest.mark.parametrize("family", ALL_FAMILIES)
def test_ensemble_equals_members_run_separately(family):
    torch.manual_seed(0)
    nets = [(build_actor("mod", "trans", family, ensemble=3, dtype=torch.float64), "actor"),
            (build_actor("mod", "yaw", family, ensemble=3, dtype=torch.float64), "actor"),
            (build_stochastic_actor("mono", "mono", family, ensemble=3, dtype=torch.float64), "stochastic"),
            (build_stochastic_actor("mod", "trans", family, ensemble=2, dtype=torch.float64,
                                    state_dependent_std=False), "stochastic"),
            (build_critic("mod", family, dtype=torch.float64), "q"),
            (build_critic("mono", family, kind="v", ensemble=3, dtype=torch.float64), "v")]
    for net, kind in nets:
        E = net.ensemble
        o = _rand(16, net.obs_layout.dim)
        a = _rand(16, net.act_layout.dim, seed=1) if kind == "q" else None
        gen_seed = 5
        if kind == "stochastic":
            y = net.sample(o, generator=torch.Generator().manual_seed(gen_seed))[2]
            members = [extract_member(net, e) for e in range(E)]
            mus = [m.distribution(o)[0] for m in members]
            assert y.shape == (E, 16, net.act_layout.dim)
            for e in range(E):
                torch.testing.assert_close(net.distribution(o)[0][e], mus[e])
                torch.testing.assert_close(net.log_prob(o, y)[e], members[e].log_prob(o, y[e]))
        else:
            y = _forward(net, kind, o, a)
            for e in range(E):
                torch.testing.assert_close(y[e], _forward(extract_member(net, e), kind, o, a))
        # members differ (independent initialisation)
        out = net(o, a) if kind == "q" else net(o)
        assert (out[0] - out[1]).abs().max() > 1e-4
        # (E, B, .) input with the same rows equals broadcasting (B, .)
        oe = o.expand(E, *o.shape)
        ae = a.expand(E, *a.shape) if a is not None else None
        torch.testing.assert_close(net(oe, ae) if kind == "q" else net(oe), out)


@pytest.mark.parametrize("family", ALL_FAMILIES)
def test_stack_members_round_trip(family):
    torch.manual_seed(0)
    singles = [build_critic("mod", family, ensemble=None, dtype=torch.float64) for _ in range(3)]
    ens = stack_members(singles)
    assert ens.ensemble == 3
    o, a = _rand(8, 18), _rand(8, 5, seed=1)
    out = ens(o, a)
    for e in range(3):
        torch.testing.assert_close(out[e], singles[e](o, a))
    with pytest.raises(ValueError, match="ensemble=None"):
        stack_members([ens])
    with pytest.raises(ValueError, match="share one build_spec"):
        stack_members([singles[0], build_critic("mono", family, ensemble=None, dtype=torch.float64)])
    with pytest.raises(ValueError, match="out of range"):
        extract_member(ens, 3)


# ---------------------------------------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("family", ALL_FAMILIES)
def test_save_load_round_trip(family, tmp_path):
    torch.manual_seed(0)
    for _, net, kind in _all_networks(family):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(0.1 * torch.randn_like(p))
        path = tmp_path / "net.pt"
        save_network(net, path)
        back = load_network(path)
        assert type(back) is type(net) and back.build_spec == net.build_spec
        o = _rand(8, net.obs_layout.dim)
        a = _rand(8, net.act_layout.dim, seed=1) if kind == "q" else None
        if kind == "stochastic":
            u = net.sample(o)[2]
            torch.testing.assert_close(back.log_prob(o, u), net.log_prob(o, u), rtol=0, atol=0)
        torch.testing.assert_close(_forward(back, "actor" if kind == "stochastic" else kind, o, a),
                                   _forward(net, "actor" if kind == "stochastic" else kind, o, a), rtol=0, atol=0)
    # a float32 network converted with .double() is restored as float64
    net = build_actor("mod", "trans", family).double()
    save_network(net, tmp_path / "d.pt")
    assert next(load_network(tmp_path / "d.pt").parameters()).dtype == torch.float64


def test_checkpoint_needs_builder_networks(tmp_path):
    with pytest.raises(ValueError, match="build_spec"):
        save_network(MLP(3, 2, (4,)), tmp_path / "x.pt")


# ---------------------------------------------------------------------------------------------- counts
def test_parameter_counts_are_reported(capsys):
    rows = []
    for family in ALL_FAMILIES:
        for name, net, _ in _all_networks(family, ensemble_critic=None):
            n = count_parameters(net)
            assert n == sum(p.numel() for p in net.parameters()) > 0
            rows.append(f"{family:5s} {name:32s} {n:6d}")
    # MLP counts follow from the widths: mono actor 23-24-24-4, critic 27-62-62-1
    assert count_parameters(build_actor("mono", "mono", "mlp")) == 23 * 24 + 24 + 24 * 24 + 24 + 24 * 4 + 4
    assert count_parameters(build_critic("mono", "mlp", ensemble=None)) == 27 * 62 + 62 + 62 * 62 + 62 + 62 + 1
    assert count_parameters(build_critic("mono", "mlp")) == 2 * count_parameters(build_critic("mono", "mlp",
                                                                                             ensemble=None))
    with capsys.disabled():
        print("\nparameter counts (ensemble=None):\n" + "\n".join(rows))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("family", ALL_FAMILIES)
def test_actors_trace_with_a_dynamic_batch(family):
    """Export goes through torch.jit.trace: traced at batch 2, the graph must serve any batch size."""
    torch.manual_seed(0)
    for fw, agent in ACTORS:
        for net in (build_actor(fw, agent, family), build_stochastic_actor(fw, agent, family)):
            traced = torch.jit.trace(net.eval(), torch.zeros(2, net.obs_layout.dim), check_trace=False)
            o = _rand(7, net.obs_layout.dim, dtype=torch.float32)
            # The traced graph may pick other CPU kernels than eager mode (they differ by ~6e-8 on
            # AMD EPYC): compare to float32 rounding after a few layers, not bit for bit.
            tol = 16 * torch.finfo(torch.float32).eps
            torch.testing.assert_close(traced(o), net(o), rtol=tol, atol=tol)


def test_layer_norm_critic_normalises_hidden_layers_per_member_and_round_trips_its_spec():
    import torch as _t
    from equirotor.nets import EnsembleLayerNorm, build_critic, build_from_spec

    net = build_critic("mod", "inv", ensemble=4, norm="layer")
    norms = [m for m in net.modules() if isinstance(m, EnsembleLayerNorm)]
    assert len(norms) == 2 and all(m.weight.shape == (4, 62) for m in norms)
    assert net.build_spec["norm"] == "layer"
    assert "norm" not in build_critic("mod", "inv", ensemble=4).build_spec
    again = build_from_spec(net.build_spec)
    assert [type(m).__name__ for m in again.modules()] == [type(m).__name__ for m in net.modules()]
    # each member normalises its own rows: zero mean, unit variance before the affine part
    x = _t.randn(4, 16, 62)
    y = norms[0](x)
    _t.testing.assert_close(y.mean(-1), _t.zeros(4, 16), atol=1e-5, rtol=0)
    _t.testing.assert_close(y.var(-1, unbiased=False), _t.ones(4, 16), atol=1e-3, rtol=0)
    with _t.no_grad():
        norms[0].weight[1].fill_(2.0)
    assert _t.allclose(norms[0](x)[1], 2 * y[1], atol=1e-5) and _t.allclose(norms[0](x)[0], y[0])


def test_unknown_or_unsupported_critic_norm_is_rejected():
    from equirotor.algos.config import make_config
    from equirotor.nets import build_critic

    with pytest.raises(ValueError, match="norm"):
        build_critic("mod", "inv", norm="batch")
    with pytest.raises(ValueError, match="emlp"):
        build_critic("mod", "emlp", norm="layer")
    with pytest.raises(ValueError, match="critic_norm"):
        make_config("mod-emlp", ["critic_norm=batch"], quick=True)
    with pytest.raises(ValueError, match="critic_norm"):
        make_config("mod-emlp", ["critic_norm=layer"])  # emlp critics without --quick
    assert make_config("mod-emlp", ["critic_norm=layer"], quick=True).critic_norm == "layer"
