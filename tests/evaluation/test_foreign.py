"""Foreign actors (equirotor.evaluation.foreign): the convention registry, the gym-rotor observations and
wrench against hand-computed answers, an equirotor policy exported to TorchScript / ONNX flying as a
foreign actor exactly as PolicyController flies it, the authors' released actors, and clear errors."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from equirotor.dynamics import QuadParams, QuadState
from equirotor.envs import ActionScale, equilibrium_observation
from equirotor.envs.layout import AGENTS
from equirotor.evaluation import (
    CONVENTIONS, Convention, ForeignController, PolicyController, convention_names, equirotor_convention, fly,
    fly_foreign, get_convention, load_foreign_actors,
)
from equirotor.evaluation.crash import crash_mask
from equirotor.evaluation.foreign import GYM
from equirotor.export import export_actors
from equirotor.export.onnx_io import export_actor_onnx
from equirotor.export.torchscript_io import export_actor_torchscript
from equirotor.nets import build_actor
from equirotor.tasks import Reference

REPO = Path(__file__).resolve().parents[2]
RELEASED = REPO.parent / "shared" / "reference-policies" / "gym-rotor"
MOD_PAIR = [RELEASED / "MODUL_agent0.pt", RELEASED / "MODUL_agent1.pt"]
MONO = [RELEASED / "MONO_agent0.pt"]
needs_released = pytest.mark.skipif(
    not all(p.is_file() for p in MOD_PAIR + MONO),
    reason=f"the authors' released actors are not at {RELEASED} (the shared folder beside the repository)")


def _rot_z(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _fixed_ref(n: int = 1, b1d_dot=(0.0, 0.0, 0.0)) -> Reference:
    ref = Reference.zeros(n)
    ref.b1d_dot[:] = b1d_dot
    return ref


# ---- registry -----------------------------------------------------------------------------------------

def test_registry_lists_both_conventions_and_names_unknown_ones():
    assert convention_names() == ["equirotor", "gym-rotor"]
    assert set(CONVENTIONS) == {"equirotor", "gym-rotor"}
    gym = get_convention("gym-rotor")
    assert isinstance(gym, Convention) and get_convention(gym) is gym
    assert dict(gym.inputs) == {"mono": 23, "trans": 15, "yaw": 3}
    assert dict(gym.outputs) == {"mono": 4, "trans": 4, "yaw": 1}
    assert dict(get_convention("equirotor").inputs) == {"mono": 23, "trans": 15, "yaw": 3}
    with pytest.raises(ValueError, match=r"'gym_rotor'.*\['equirotor', 'gym-rotor'\]"):
        get_convention("gym_rotor")


def test_gym_rotor_constants_are_the_authors_and_come_from_the_nominal_vehicle():
    nominal = QuadParams()
    # the authors' numbers (gym_rotor/envs/quad.py): T_max = c_tw m g / 4, c = (T_min + T_max) / 2, s = T_max - c
    assert (nominal.m, nominal.g, nominal.c_tw, nominal.T_min, nominal.J[2]) == (2.15, 9.81, 2.2, 0.5, 0.035)
    assert GYM.T_max == pytest.approx(11.600, abs=5e-4) and GYM.T_max == float(nominal.T_max)
    assert GYM.thrust_mid == pytest.approx(6.050, abs=5e-4)
    assert GYM.thrust_half_range == pytest.approx(5.550, abs=5e-4)
    assert (GYM.T_min, GYM.J3, GYM.alpha, GYM.beta, GYM.eIx, GYM.eIb1) == (0.5, 0.035, 0.01, 0.05, 3.0, 3.0)


# ---- the gym-rotor convention on hand-made states -----------------------------------------------------

def test_gym_rotor_observations_of_a_level_vehicle_30_degrees_off_heading():
    conv = get_convention("gym-rotor")
    psi, dt, r = math.radians(30.0), 0.1, 0.2  # a large dt makes the integrals visible after two steps
    x, v, W = np.array([0.5, -0.2, 40.0]), np.array([1.0, 0.0, -6.0]), np.array([0.3, -0.6, 1.2])
    state = QuadState(x[None], v[None], _rot_z(psi)[None], W[None])
    ref = _fixed_ref(b1d_dot=(0.0, r, 0.0))  # b1d = e1 turning at r rad/s about e3
    R = _rot_z(psi)
    b1, b2, b3 = R[:, 0], R[:, 1], R[:, 2]
    # level: b1c = b1d = e1, e_b1 = atan2(sin psi, cos psi) = psi; b3' is horizontal, so
    # d/dt b1c = b1d' - (b1d . b3') e3 and Omega_d3 = e3 . (e1 x (0, r, 0)) = r
    eb1, eW = psi, W - np.array([0.0, 0.0, r])
    mem, mono_mem = conv.start(1), conv.start(1)
    for _ in range(2):
        trans, yaw = conv.observe("mod", state, ref, dt, mem)
        (mono,) = conv.observe("mono", state, ref, dt, mono_mem)
    # two trapezoid steps of a constant error e from e_I = 0, cur = 0:
    #   e_I1 = e dt / 2;  cur2 = -a e_I1 + e;  e_I2 = e_I1 + (e + cur2) dt / 2 = e (3 dt / 2 - a dt^2 / 4)
    eIx = x * (1.5 * dt - GYM.alpha * dt**2 / 4)
    eIb1 = eb1 * (1.5 * dt - GYM.beta * dt**2 / 4)
    np.testing.assert_allclose(mem["eIx"][0], eIx, rtol=1e-12)
    np.testing.assert_allclose(mem["eIb1"][0], eIb1, rtol=1e-12)
    eIx_obs = np.clip(eIx / 3.0, -1.0, 1.0)
    assert eIx_obs[2] == 1.0  # the integral is clipped ...
    ew12 = (eW[0] * b1 + eW[1] * b2) / (2 * math.pi)
    want_trans = np.concatenate([x, eIx_obs, v / 4.0, b3, ew12])  # ... e_x (40) and e_v (-1.5) are not
    want_yaw = np.array([eb1 / math.pi, eIb1 / 3.0, eW[2] / (2 * math.pi)])
    want_mono = np.concatenate([x, eIx_obs, v / 4.0, b1, b2, b3, [eb1 / math.pi, eIb1 / 3.0], eW / (2 * math.pi)])
    assert trans.dtype == yaw.dtype == mono.dtype == np.float32
    np.testing.assert_allclose(trans[0], want_trans, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(yaw[0], want_yaw, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(mono[0], want_mono, rtol=1e-6, atol=1e-7)
    assert want_yaw[0] == pytest.approx(1 / 6)


def test_gym_rotor_integral_is_advanced_at_the_first_observation():
    conv, dt = get_convention("gym-rotor"), 0.005
    state = QuadState(np.array([[0.2, 0.0, 0.0]]), np.zeros((1, 3)), _rot_z(0.0)[None], np.zeros((1, 3)))
    mem = conv.start(1)
    trans, _ = conv.observe("mod", state, _fixed_ref(), dt, mem)
    assert mem["eIx"][0, 0] == pytest.approx(0.2 * dt / 2)
    assert trans[0, 3] == pytest.approx(0.2 * dt / 2 / 3.0)


def test_gym_rotor_unnormalised_heading_command_of_a_tilted_vehicle():
    # tilted 40 deg about b1 (b3 no longer e3): b1c = b1d - (b1d . b3) b3 is not a unit vector, and
    # Omega_d3 = b3 . (b1c x d/dt b1c) carries its length squared
    c, s = math.cos(0.7), math.sin(0.7)
    R = _rot_z(0.3) @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) @ np.array(
        [[math.cos(0.5), 0.0, math.sin(0.5)], [0.0, 1.0, 0.0], [-math.sin(0.5), 0.0, math.cos(0.5)]])
    W = np.array([0.4, -0.3, 0.2])
    b1d, b1d_dot = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.5, 0.0])
    state = QuadState(np.zeros((1, 3)), np.zeros((1, 3)), R[None], W[None])
    ref = _fixed_ref(b1d_dot=b1d_dot)
    b1, b2, b3 = R[:, 0], R[:, 1], R[:, 2]
    b3_dot = R @ np.cross(W, [0.0, 0.0, 1.0])
    b1c = b1d - (b1d @ b3) * b3
    b1c_dot = b1d_dot - ((b1d_dot @ b3) * b3 + (b1d @ b3_dot) * b3 + (b1d @ b3) * b3_dot)
    wd3 = b3 @ np.cross(b1c, b1c_dot)
    assert abs(np.linalg.norm(b1c) - 1.0) > 0.05
    _, yaw = get_convention("gym-rotor").observe("mod", state, ref, 0.005, get_convention("gym-rotor").start(1))
    assert yaw[0, 0] == pytest.approx(math.atan2(-b1c @ b2, b1c @ b1) / math.pi, rel=1e-6)
    assert yaw[0, 2] == pytest.approx((W[2] - wd3) / (2 * math.pi), rel=1e-6)


def test_gym_rotor_wrench():
    conv = get_convention("gym-rotor")
    R = _rot_z(0.4)[None].repeat(3, axis=0)
    W = np.array([[0.5, -1.0, 2.0]] * 3)
    state = QuadState(np.zeros((3, 3)), np.zeros((3, 3)), R, W)
    a_trans = np.array([[0.2, 0.3, -0.4, 0.5], [1.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0]])
    a_yaw = np.array([[-0.7], [0.0], [1.0]])
    f, M = conv.wrench("mod", (a_trans, a_yaw), state)
    np.testing.assert_allclose(f, 4 * (5.55 * a_trans[:, 0] + 6.05), atol=2e-3)  # inside [2, 46.4] N: not clipped
    np.testing.assert_allclose(f[1:], [46.4, 2.0], atol=2e-3)
    tau = a_trans[0, 1:]
    J3 = 0.035
    assert M[0, 0] == pytest.approx(R[0, :, 0] @ tau + J3 * 2.0 * -1.0)
    assert M[0, 1] == pytest.approx(R[0, :, 1] @ tau - J3 * 2.0 * 0.5)
    np.testing.assert_allclose(M[:, 2], a_yaw[:, 0])  # 1 N m per unit
    f2, M2 = conv.wrench("mono", (np.array([[2.0, 1.5, -0.2, 0.9]]),), state.take([0]))
    assert f2[0] == pytest.approx(46.4, abs=2e-3)  # only f is clipped
    np.testing.assert_allclose(M2[0], [1.5, -0.2, 0.9])


# ---- round trip: an equirotor policy exported and flown as a foreign actor -----------------------------

class PDActor(torch.nn.Module):
    """A tiny equirotor-convention policy that flies (random networks crash within a second or two, and
    a diverging flight would amplify rounding past any tolerance): a geometric PD law on the normalised
    observations of ``agent``, mapped to normalised actions with ``scale`` (gains in 1/s^2, 1/s)."""

    def __init__(self, agent: str, scale: ActionScale = ActionScale(), kx=4.0, ki=0.5, kv=3.0, kR=100.0, kW=15.0,
                 kb=4.0, kd=4.0):
        super().__init__()
        p = QuadParams()
        self.agent, self.scale = agent, scale
        self.m, self.g, self.J1, self.J3 = float(p.m), float(p.g), float(p.J[0]), float(p.J[2])
        self.k = dict(kx=kx, ki=ki, kv=kv, kR=kR, kW=kW, kb=kb, kd=kd)

    def _thrust_tau(self, ex, eIx, ev, b3, w12):
        k, s = self.k, self.scale
        F = self.m * (k["kx"] * ex + k["ki"] * eIx + k["kv"] * ev) + torch.tensor([0.0, 0.0, self.m * self.g])
        f = (F * b3).sum(-1, keepdim=True)
        tau = self.J1 * (k["kR"] * torch.cross(b3, F / F.norm(dim=-1, keepdim=True), dim=-1) - k["kW"] * w12)
        return 2.0 * (f - s.f_min) / (s.f_max - s.f_min) - 1.0, tau

    def _yaw(self, eb1, eW3):
        return -self.J3 * (self.k["kb"] * eb1 + self.k["kd"] * eW3) / self.scale.M3

    def forward(self, o):
        if self.agent == "yaw":
            return torch.clamp(self._yaw(o[:, 0:1] * math.pi, o[:, 2:3] * 2 * math.pi), -1.0, 1.0)
        ex, eIx, ev = o[:, 0:3], o[:, 3:6] * 3.0, o[:, 6:9] * 4.0
        if self.agent == "trans":
            a_f, tau = self._thrust_tau(ex, eIx, ev, o[:, 9:12], o[:, 12:15] * 2 * math.pi)
            return torch.clamp(torch.cat([a_f, tau / self.scale.tau], -1), -1.0, 1.0)
        b1, b2, b3, eW = o[:, 9:12], o[:, 12:15], o[:, 15:18], o[:, 20:23] * 2 * math.pi
        a_f, tau = self._thrust_tau(ex, eIx, ev, b3, eW[:, 0:1] * b1 + eW[:, 1:2] * b2)
        M12 = torch.cat([(b1 * tau).sum(-1, keepdim=True), (b2 * tau).sum(-1, keepdim=True)], -1) / self.scale.M12
        return torch.clamp(torch.cat([a_f, M12, self._yaw(o[:, 18:19] * math.pi, eW[:, 2:3])], -1), -1.0, 1.0)


def _network_actors(framework: str, family: str, seed: int) -> dict:
    """equirotor networks anchored at hover, perturbed so that their actions are not trivial."""
    torch.manual_seed(seed)
    out = {}
    for agent in AGENTS[framework]:
        net = build_actor(framework, agent, family,
                          anchor=(equilibrium_observation(agent), ActionScale().hover_action(agent)))
        with torch.no_grad():
            for p in net.parameters():
                p.add_(0.02 * torch.randn(p.shape, dtype=p.dtype))
        out[agent] = net.eval()
    return out


def _exported(tmp_path, actors: dict, framework: str, fmt: str, family: str = "mlp") -> list:
    export_actors(actors, fmt, tmp_path, framework=framework, family=family)
    suffix = "onnx" if fmt == "onnx" else "torchscript.pt"
    return [tmp_path / f"{a}_actor.{suffix}" for a in AGENTS[framework]]


def _same_flight(a, b):
    """The same flight up to float32 rounding of the actors (an exported graph need not round as eager does)."""
    for key in ("x", "v", "R", "Omega", "f_cmd", "M_cmd", "ex", "eW", "eb1"):
        ya, yb = getattr(a, key), getattr(b, key)
        np.testing.assert_allclose(ya, yb, rtol=1e-5, atol=1e-5 * max(1.0, float(np.abs(yb).max())), err_msg=key)
    np.testing.assert_array_equal(a.crashed, b.crashed)


FLIGHT = dict(duration=2.0, n=2, psi0=[0.0, 2.0])


@pytest.mark.parametrize("framework, fmt, scale", [
    ("mod", "torchscript", ActionScale()),
    ("mono", "onnx", ActionScale()),
    ("mod", "torchscript", ActionScale(M3=1.0)),  # a non-default yaw scale
    ("mono", "torchscript", ActionScale(M3=1.0)),
])
def test_an_exported_equirotor_policy_flies_as_a_foreign_actor(tmp_path, framework, fmt, scale):
    actors = {a: PDActor(a, scale).eval() for a in AGENTS[framework]}
    files = _exported(tmp_path, actors, framework, fmt)
    custom = scale != ActionScale()
    conv = equirotor_convention(action_scale=scale) if custom else "equirotor"
    got = fly(ForeignController.from_files(files, conv), "circle", **FLIGHT)
    want = fly(PolicyController(actors, framework, action_scale=scale), "circle", **FLIGHT)
    assert not want.crashed.any() and np.abs(want.ex).max() > 0.05 and np.abs(want.M_cmd).max() > 1e-2
    _same_flight(got, want)
    if custom:  # the scale matters: the registered convention (0.2997 N m per unit) flies these actors differently
        other = fly(ForeignController.from_files(files, "equirotor"), "circle", **FLIGHT)
        assert np.abs(other.M_cmd[..., 2] - want.M_cmd[..., 2]).max() > 1e-3


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_exported_emlp_networks_fly_as_foreign_actors(tmp_path, fmt):
    actors = _network_actors("mod", "emlp", seed=3)
    files = _exported(tmp_path, actors, "mod", fmt, family="emlp")
    kw = dict(FLIGHT, duration=1.5)  # an untrained network holds the hover (it turns the heading) ...
    got = fly(ForeignController.from_files(files, "equirotor"), "hover", **kw)
    want = fly(PolicyController(actors, "mod"), "hover", **kw)
    assert not want.crashed.any() and np.abs(want.M_cmd[..., 2]).max() > 1e-3
    _same_flight(got, want)


def test_feedforward_round_trip(tmp_path):
    actors = {a: PDActor(a).eval() for a in AGENTS["mod"]}
    files = _exported(tmp_path, actors, "mod", "torchscript")
    foreign = ForeignController.from_files(files, "equirotor", feedforward=True)
    assert foreign.name == "equirotor Mod pair (trans_actor.torchscript+yaw_actor.torchscript) +ff"
    got = fly(foreign, "figure8", duration=2.0)
    want = fly(PolicyController(actors, "mod", feedforward=True), "figure8", duration=2.0)
    assert not want.crashed.any()
    _same_flight(got, want)


# ---- the authors' released actors ---------------------------------------------------------------------

@needs_released
@pytest.mark.parametrize("files, kind", [(MOD_PAIR, "Mod pair"), (MONO, "Mono")])
def test_released_actors_hover_under_gym_rotor(files, kind):
    actors = load_foreign_actors(files, "gym-rotor")
    assert list(actors) == (["trans", "yaw"] if len(files) == 2 else ["mono"])
    assert all(a.format == "torchscript" for a in actors.values())
    log = fly_foreign(files, "hover", duration=2.5, n=2, psi0=[0.0, 1.5])
    assert log.meta["controller"] == f"gym-rotor {kind} ({'+'.join(p.stem for p in files)})"
    assert not log.crashed.any()
    assert np.isfinite(log.x).all() and np.abs(log.ex).max() < 0.5
    assert not crash_mask(log.ex[-1], log.ev[-1], log.eW[-1], log.R[-1]).any()


# ---- errors -------------------------------------------------------------------------------------------

def _linear_file(tmp_path, n_in: int, n_out: int, fmt: str = "torchscript") -> Path:
    net = torch.nn.Sequential(torch.nn.Linear(n_in, n_out), torch.nn.Tanh()).eval()
    if fmt == "onnx":
        return export_actor_onnx(net, n_in, tmp_path / f"lin_{n_in}x{n_out}.onnx")
    return export_actor_torchscript(net, n_in, tmp_path / f"lin_{n_in}x{n_out}.pt")


def test_missing_file_is_named(tmp_path):
    p = tmp_path / "nowhere.pt"
    with pytest.raises(ValueError, match=r"not found: .*nowhere\.pt"):
        load_foreign_actors([p], "gym-rotor")


@pytest.mark.parametrize("name, kinds", [("junk.pt", "TorchScript"), ("junk.onnx", "ONNX"),
                                         ("junk.dat", "TorchScript or ONNX")])
def test_a_file_that_is_no_model_is_named(tmp_path, name, kinds):
    p = tmp_path / name
    p.write_text("not a model\n")
    with pytest.raises(ValueError, match=rf"{name.replace('.', '[.]')} is not loadable as {kinds}"):
        load_foreign_actors(p, "gym-rotor")


def test_a_state_dict_gets_a_hint(tmp_path):
    p = tmp_path / "ckpt.pth"
    torch.save(torch.nn.Linear(23, 4).state_dict(), p)
    with pytest.raises(ValueError, match=r"ckpt\.pth is not loadable.*torch\.jit\.trace"):
        load_foreign_actors(p, "gym-rotor")


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_wrong_input_width_says_expected_and_got(tmp_path, fmt):
    yaw = _linear_file(tmp_path, 3, 1, fmt)
    with pytest.raises(ValueError, match=rf"{yaw.name}: wrong input width for the monolithic actor of convention "
                                         r"'gym-rotor': expected 23, got 3"):
        load_foreign_actors([yaw], "gym-rotor")
    trans = _linear_file(tmp_path, 15, 4, fmt)
    with pytest.raises(ValueError, match=rf"{yaw.name}: wrong input width for the translational actor.*expected 15, got 3"):
        load_foreign_actors([yaw, trans], "equirotor")  # the pair in the wrong order


@needs_released
def test_the_released_yaw_actor_is_no_mono_actor():
    with pytest.raises(ValueError, match=r"MODUL_agent1\.pt: wrong input width .*expected 23, got 3"):
        load_foreign_actors([MOD_PAIR[1]], "gym-rotor")


def test_wrong_output_width(tmp_path):
    p = _linear_file(tmp_path, 23, 2)
    with pytest.raises(ValueError, match=rf"{p.name}: wrong output width for the monolithic actor.*expected 4, got 2"):
        load_foreign_actors([p], "gym-rotor")


def test_wrong_number_of_files_and_unknown_convention(tmp_path):
    p = _linear_file(tmp_path, 23, 4)
    with pytest.raises(ValueError, match=r"1 file \(monolithic\) or 2 .*got 3: .*lin_23x4\.pt"):
        load_foreign_actors([p, p, p], "gym-rotor")
    with pytest.raises(ValueError, match=r"got 0"):
        load_foreign_actors([], "gym-rotor")
    with pytest.raises(ValueError, match=r"unknown actor convention 'paper'; known conventions: \['equirotor', 'gym-rotor'\]"):
        load_foreign_actors([p], "paper")
    with pytest.raises(ValueError, match=r"unknown actor convention 'paper'"):
        fly_foreign([p], "hover", convention="paper")


def test_a_plain_linear_mono_actor_flies_batched(tmp_path):
    # any (N, 23) -> (N, 4) file flies, one batch for all vehicles; the controller resets per flight
    p = _linear_file(tmp_path, 23, 4)
    ctrl = ForeignController.from_files(p, "gym-rotor", name="lin")
    assert ctrl.name == "lin"
    log = fly(ctrl, "hover", duration=0.1, n=3, crash_test=False)
    assert log.f_cmd.shape == (20, 3) and np.isfinite(log.f_cmd).all()
    assert np.all((log.f_cmd >= 2.0 - 1e-9) & (log.f_cmd <= 46.4 + 1e-3))
    again = fly(ctrl, "hover", duration=0.1, n=3, crash_test=False)
    np.testing.assert_array_equal(again.f_cmd, log.f_cmd)
