"""Policy export (issue 5 item 5): ONNX / TorchScript / C parity with PyTorch for every framework x
family, the wrench conversion against the environment, the sidecar, loading the trainer's run
directories, the CLI, and clear errors for bad input."""
from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess

import numpy as np
import onnx
import pytest
import torch

from equirotor.envs import ActionScale, EnvConfig, QuadVecEnv, act_layout, equilibrium_observation, obs_layout
from equirotor.envs.layout import AGENTS
from equirotor.export import (
    SIDECAR_KEYS, SIDECAR_NAME, ExportParityError, export_actors, export_run, load_actors, load_run, onnx_to_c,
    random_wrench_inputs, read_sidecar, reference_wrench,
)
from equirotor.export.c_header import run_c_program
from equirotor.export.onnx_io import run_onnx
from equirotor.export.torchscript_io import load_torchscript
from equirotor.nets import build_actor, build_stochastic_actor

FRAMEWORKS = ("mono", "mod")
FAMILIES = ("mlp", "inv", "emlp")
TOL = 1e-5
CC = shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no system C compiler (cc/gcc) on PATH")


def _perturbed(net: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Random non-zero biases and perturbed weights (relative to each tensor's own scale, so the
    network stays as well conditioned in float32 as a trained one), so parity is checked on a
    non-trivial function."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            scale = float(p.std()) if p.numel() > 1 and float(p.std()) > 0 else 0.1
            p.add_(0.3 * scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return net.eval()


def make_actors(framework: str, family: str, kind: str = "det", seed: int = 0, anchored: bool = False) -> dict:
    out = {}
    for i, agent in enumerate(AGENTS[framework]):
        anchor = (equilibrium_observation(agent), ActionScale().hover_action(agent)) if anchored else None
        if kind == "det":
            net = build_actor(framework, agent, family, anchor=anchor)
        else:
            net = build_stochastic_actor(framework, agent, family, state_dependent_std=(kind == "sac"), anchor=anchor)
        out[agent] = _perturbed(net, 100 * seed + i)
    return out


def fresh_obs(agent: str, n: int = 64, seed: int = 99) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, obs_layout(agent).dim)).astype(np.float32)


def torch_act(actor, obs: np.ndarray) -> np.ndarray:
    dtype = next(actor.parameters()).dtype
    with torch.no_grad():
        return actor(torch.as_tensor(obs, dtype=dtype)).double().numpy()


def assert_nontrivial(y: np.ndarray) -> None:
    assert np.all(np.abs(y) <= 1.0)
    assert np.std(y, axis=0).min() > 1e-4, "actions barely vary: parity would be vacuous"


# ---- ONNX ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("framework", FRAMEWORKS)
def test_onnx_parity_and_file_contract(tmp_path, framework, family):
    actors = make_actors(framework, family)
    res = export_actors(actors, "onnx", tmp_path, framework=framework, family=family)
    top = sorted(p.name for p in tmp_path.glob("*.onnx"))
    assert top == sorted(f"{a}_actor.onnx" for a in AGENTS[framework])
    for agent in AGENTS[framework]:
        path = tmp_path / f"{agent}_actor.onnx"
        m = onnx.load(str(path))
        onnx.checker.check_model(m)
        init = {t.name for t in m.graph.initializer}
        ins = [i for i in m.graph.input if i.name not in init]
        assert [i.name for i in ins] == ["obs"] and [o.name for o in m.graph.output] == ["act"]
        in_dims = ins[0].type.tensor_type.shape.dim
        out_dims = m.graph.output[0].type.tensor_type.shape.dim
        assert in_dims[0].dim_param and not in_dims[0].HasField("dim_value"), "batch axis must be dynamic"
        assert in_dims[1].dim_value == obs_layout(agent).dim and out_dims[1].dim_value == act_layout(agent).dim
        assert ins[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
        for n in (64, 1, 5):
            obs = fresh_obs(agent, n)
            y = run_onnx(path, {"obs": obs})[0]
            ref = torch_act(actors[agent], obs)
            assert y.shape == ref.shape
            assert np.max(np.abs(y - ref)) <= TOL
        assert_nontrivial(torch_act(actors[agent], fresh_obs(agent)))
    assert all(v <= TOL for v in res.parity.values())


# ---- TorchScript -------------------------------------------------------------------------------------

@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("framework", FRAMEWORKS)
def test_torchscript_parity(tmp_path, framework, family):
    actors = make_actors(framework, family, seed=1)
    export_actors(actors, "torchscript", tmp_path, framework=framework, family=family)
    for agent in AGENTS[framework]:
        ts = load_torchscript(tmp_path / f"{agent}_actor.torchscript.pt")
        assert isinstance(ts, torch.jit.ScriptModule)
        for n in (64, 1, 3):
            obs = fresh_obs(agent, n, seed=n)
            with torch.no_grad():
                y = ts(torch.as_tensor(obs)).double().numpy()
            assert np.max(np.abs(y - torch_act(actors[agent], obs))) <= TOL
        assert_nontrivial(torch_act(actors[agent], fresh_obs(agent)))


# ---- C ----------------------------------------------------------------------------------------------

def _compile(tmp_path, out_dir):
    exe = tmp_path / "policy"
    cmd = [CC, "-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o", str(exe),
           str(out_dir / "main.c"), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return exe


def _check_header_is_dependency_free(text: str) -> None:
    includes = re.findall(r"^\s*#\s*include\s*[<\"]([^>\"]+)[>\"]", text, flags=re.M)
    assert includes == ["math.h"]
    code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", code)


@needs_cc
@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("framework", FRAMEWORKS)
def test_c_header_parity(tmp_path, framework, family):
    actors = make_actors(framework, family, seed=2)
    out = tmp_path / "c"
    res = export_actors(actors, "c", out, framework=framework, family=family, check=False)
    header = out / f"{framework}_policy.h"
    text = header.read_text()
    _check_header_is_dependency_free(text)
    for agent in AGENTS[framework]:
        A = agent.upper()
        assert re.search(rf"void {agent}_actor\(const float obs\[{A}_OBS_DIM\], float act\[{A}_ACT_DIM\]\)", text)
        assert f"#define {A}_OBS_DIM {obs_layout(agent).dim}" in text
    exe = _compile(tmp_path, out)  # one program per (framework, family): all agents + the wrench
    for agent in AGENTS[framework]:
        obs = fresh_obs(agent, 48, seed=7)
        ref = torch_act(actors[agent], obs)
        assert_nontrivial(ref)
        assert np.max(np.abs(run_c_program(exe, agent, obs) - ref)) <= TOL
    w_in = random_wrench_inputs(framework, 40, seed=3)
    w_ref = reference_wrench(framework, EnvConfig().actions, w_in)
    w_c = run_c_program(exe, "wrench", w_in)
    assert np.max(np.abs(w_c - w_ref) / np.maximum(1.0, np.abs(w_ref))) <= TOL
    assert res.parity == {}  # check=False: the export measured nothing; this test did
    assert res.sidecar["numerics"]["c_real"] == "float"


@needs_cc
def test_c_export_in_double_and_internal_check(tmp_path):
    actors = make_actors("mod", "inv", seed=3)
    res = export_actors(actors, "c", tmp_path / "c", framework="mod", family="inv", real="double")
    assert set(res.parity) == {"trans_actor", "yaw_actor", "mod_wrench"}
    assert all(v is not None and v <= TOL for v in res.parity.values())
    assert "double" in (tmp_path / "c" / "mod_policy.h").read_text().split("*/")[0]
    exe = _compile(tmp_path, tmp_path / "c")
    obs = fresh_obs("trans", 16)
    assert np.max(np.abs(run_c_program(exe, "trans", obs) - torch_act(actors["trans"], obs))) <= TOL


@needs_cc
@pytest.mark.parametrize("kind", ["sac", "ppo"])
def test_stochastic_actors_export_their_mean(tmp_path, kind):
    """SAC / PPO actors: every format reproduces forward() (the squashed mean, what is flown)."""
    family = "emlp" if kind == "sac" else "inv"
    actors = make_actors("mod", family, kind=kind, seed=4)
    for fmt in ("onnx", "torchscript", "c"):
        res = export_actors(actors, fmt, tmp_path / fmt, framework="mod", family=family, n_check=64)
        assert all(v <= TOL for v in res.parity.values()), res.parity
    obs = fresh_obs("trans", 8)
    mean = torch_act(actors["trans"], obs)
    with torch.no_grad():
        a, _, _ = actors["trans"].sample(torch.as_tensor(obs), deterministic=True)
    assert np.allclose(mean, a.double().numpy(), atol=1e-7)
    y = run_onnx(tmp_path / "onnx" / "trans_actor.onnx", {"obs": obs})[0]
    assert np.max(np.abs(y - mean)) <= TOL


@needs_cc
@pytest.mark.parametrize("kind", ["det", "sac"])
@pytest.mark.parametrize("framework,family", [("mod", "emlp"), ("mono", "mlp")])
def test_anchored_actors_export_with_their_anchor(tmp_path, framework, family, kind):
    """An anchored actor (TrainConfig.actor_anchor) is a plain function of its input: every format
    reproduces it, and the exported policy still commands hover at the hover equilibrium."""
    actors = make_actors(framework, family, kind=kind, seed=6, anchored=True)
    for fmt in ("onnx", "torchscript", "c"):
        res = export_actors(actors, fmt, tmp_path / fmt, framework=framework, family=family, n_check=64)
        assert all(v <= TOL for v in res.parity.values()), (fmt, res.parity)
    exe = _compile(tmp_path, tmp_path / "c")
    for agent in AGENTS[framework]:
        hover = ActionScale().hover_action(agent)
        star = np.stack([equilibrium_observation(agent)] * 3)
        obs = np.concatenate([star, fresh_obs(agent, 5)])
        ref = torch_act(actors[agent], obs)
        assert np.max(np.abs(ref[:3] - hover)) <= TOL
        assert_nontrivial(ref[3:])
        y = run_onnx(tmp_path / "onnx" / f"{agent}_actor.onnx", {"obs": obs})[0]
        assert np.max(np.abs(y - ref)) <= TOL
        assert np.max(np.abs(run_c_program(exe, agent, obs) - ref)) <= TOL


def test_float64_actor_exports_as_float32(tmp_path):
    actors = {"yaw": _perturbed(build_actor("mod", "yaw", "inv", dtype=torch.float64), 5),
              "trans": _perturbed(build_actor("mod", "trans", "mlp", dtype=torch.float64), 6)}
    res = export_actors(actors, "onnx", tmp_path, framework="mod", family="mixed", n_check=32)
    assert all(v <= TOL for v in res.parity.values())
    obs = fresh_obs("trans", 8)
    y = run_onnx(tmp_path / "trans_actor.onnx", {"obs": obs})[0]
    assert y.dtype == np.float32 and np.max(np.abs(y - torch_act(actors["trans"], obs))) <= TOL
    assert next(actors["trans"].parameters()).dtype == torch.float64  # the caller's module is untouched


# ---- onnx2c on ops beyond the actors' ------------------------------------------------------------------

class _ManyOps(torch.nn.Module):
    def __init__(self):
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.l1 = torch.nn.Linear(12, 16)
        self.l2 = torch.nn.Linear(20, 4)
        self.W = torch.nn.Parameter(torch.randn(3, 5, generator=g))

    def forward(self, x):
        v = x[:, :9].reshape(-1, 3, 3)
        n = torch.linalg.norm(v, dim=-1)
        d = (v[:, 0] * v[:, 1]).sum(-1, keepdim=True)
        h = torch.tanh(self.l1(x))
        y = self.l2(torch.cat([h, n, d], -1))
        t = y[:, 1:]
        r = t.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        t = t * torch.tanh(r) / r
        z = torch.einsum("bi,ij->bj", n, self.W).sum(-1, keepdim=True)
        f = (torch.sigmoid(y[:, :1] + z) * 2 - 1 + torch.relu(x[:, 9:10]) ** 2
             - torch.where(x[:, 10:11] > 0, x[:, 10:11], -x[:, 11:12] * 0.5)
             + torch.softmax(v.sum(-1), dim=-1)[:, :1] + torch.nn.functional.elu(x[:, 11:12]).abs()
             + 0.1 * (v.transpose(1, 2).reshape(-1, 9) * x[:, :1].expand(-1, 9)).sum(-1, keepdim=True))
        return torch.cat([torch.clamp(f, -1, 1), t.transpose(0, 1).transpose(0, 1)], -1)


@needs_cc
def test_onnx_to_c_matches_onnxruntime_on_many_ops(tmp_path):
    from equirotor.export.onnx_io import export_module_onnx

    net = _ManyOps().eval()
    path = export_module_onnx(net, (torch.randn(2, 12),), tmp_path / "many.onnx", ["obs"], ["act"])
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    assert {"Einsum", "Where", "Pow", "Softmax", "Clip", "Gemm", "ReduceL2"} <= ops
    cf = onnx_to_c(onnx.load(str(path)), "many")
    assert re.search(r"\[i\] = \w+\[many_m\d+\[i\]\];", cf.body), "expected an indexed copy loop (transpose)"
    src = tmp_path / "many.c"
    src.write_text("#include <stdio.h>\n#include <math.h>\n" + cf.code + f"""
int main(void) {{ float in[{cf.in_dim}], out[{cf.out_dim}];
  for (;;) {{ for (int i = 0; i < {cf.in_dim}; ++i) if (scanf("%f", &in[i]) != 1) return 0;
    many(in, out); for (int i = 0; i < {cf.out_dim}; ++i) printf("%.9g ", (double)out[i]); printf("\\n"); }} }}
""")
    exe = tmp_path / "many"
    r = subprocess.run([CC, "-std=c99", "-Wall", "-Werror", "-o", str(exe), str(src), "-lm"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    x = np.random.default_rng(0).normal(size=(32, 12)).astype(np.float32)
    y_ort = run_onnx(path, {"obs": x})[0]
    with torch.no_grad():
        y_t = net(torch.as_tensor(x)).numpy()
    assert np.max(np.abs(run_c_program(exe, "", x) - y_t)) <= TOL
    assert np.max(np.abs(y_ort - y_t)) <= TOL


def test_onnx_to_c_rejects_unsupported_graphs():
    h = onnx.helper
    x = h.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1, 4])
    y = h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 4])
    k = h.make_tensor("k", onnx.TensorProto.INT64, [1], [4])
    g = h.make_graph([h.make_node("TopK", ["x", "k"], ["y", "i"], axis=1)], "g", [x], [y], [k])
    with pytest.raises(ValueError, match="TopK.*not supported"):
        onnx_to_c(h.make_model(g), "f")
    g2 = h.make_graph([h.make_node("Relu", ["x"], ["y"]), h.make_node("Relu", ["x"], ["z"])], "g", [x],
                      [y, h.make_tensor_value_info("z", onnx.TensorProto.FLOAT, [1, 4])])
    with pytest.raises(ValueError, match="one input and one output"):
        onnx_to_c(h.make_model(g2), "f")
    with pytest.raises(ValueError, match="real must be one of"):
        onnx_to_c(h.make_model(g), "f", real="half")


# ---- wrench against the environment --------------------------------------------------------------------

@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
@pytest.mark.parametrize("framework", FRAMEWORKS)
def test_wrench_matches_env_physical_action(tmp_path, framework, fmt):
    env = QuadVecEnv(framework, num_envs=32, seed=5)
    env.reset(seed=5)
    rng = np.random.default_rng(1)
    actions = {a: rng.uniform(-1.2, 1.2, size=(32, env.act_dims[a])).astype(np.float32) for a in env.agents}
    f_env, M_env = env.physical_action(actions)
    ref = np.concatenate([np.asarray(f_env).reshape(32, 1), M_env], axis=1)
    if framework == "mono":
        x = actions["mono"]
    else:
        st = env.state
        assert np.abs(st.Omega).max() > 0.1  # training init: the J3 Omega3 Omega terms matter
        x = np.concatenate([actions["trans"], actions["yaw"], st.R.transpose(0, 2, 1).reshape(32, 9), st.Omega], 1)
    export_actors(make_actors(framework, "mlp"), fmt, tmp_path, framework=framework, family="mlp", n_check=16)
    side = read_sidecar(tmp_path)
    path = tmp_path / side["wrench"]["files"][framework]
    x32 = x.astype(np.float32)
    if fmt == "onnx":
        y = run_onnx(path, {"wrench_in": x32})[0]
    else:
        with torch.no_grad():
            y = load_torchscript(path)(torch.as_tensor(x32)).double().numpy()
    assert y.shape == (32, 4)
    assert np.max(np.abs(y - ref) / np.maximum(1.0, np.abs(ref))) <= TOL
    assert side["wrench"]["input_dim"] == x.shape[1]


# ---- sidecar ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("framework", FRAMEWORKS)
def test_sidecar_documents_layouts_scales_and_frames(tmp_path, framework):
    cfg = EnvConfig(alpha=0.1)
    export_actors(make_actors(framework, "inv"), "onnx", tmp_path, framework=framework, family="inv",
                  env_config=cfg, n_check=16)
    side = json.loads((tmp_path / SIDECAR_NAME).read_text())
    assert set(side) == set(SIDECAR_KEYS)
    env = QuadVecEnv(framework, num_envs=2, config=cfg, seed=0)
    obs, _ = env.reset(seed=0)
    assert side["agents"] == list(env.agents)
    for agent in env.agents:
        assert side["observation"][agent] == obs_layout(agent).describe()
        entry = side["actors"][agent]
        assert entry["obs_dim"] == env.obs_dims[agent] == obs[agent].shape[1]
        assert entry["act_dim"] == env.act_dims[agent]
        assert entry["act_layout"] == act_layout(agent).describe()
        assert (tmp_path / entry["file"]).is_file() and entry["file"].startswith(agent)
        assert entry["input"]["name"] == "obs" and entry["output"]["range"] == [-1.0, 1.0]
    assert side["normalisation"]["constants"] == dataclasses.asdict(env.config.obs_scale)
    sc = side["action_scaling"]
    for k, v in dataclasses.asdict(env.action_scale).items():
        assert sc[k] == pytest.approx(v)
    assert sc["f_min"] == pytest.approx(4 * env.config.params.T_min)
    assert side["integrals"]["alpha"] == 0.1 and side["integrals"]["beta"] == cfg.beta
    assert side["integrals"]["e_Ix"]["decay"] == pytest.approx(np.exp(-0.1 * cfg.dt))
    assert "down" in side["frames"]["inertial"].lower() and "b1, b2, b3" in side["frames"]["R"]
    assert "body" in side["frames"]["Omega"].lower()
    assert "atan2" in side["errors"]["e_b1"]
    assert side["control_rate_hz"] == pytest.approx(200.0)
    assert all(v <= TOL for v in side["parity"].values())
    if framework == "mod":
        names = [f["name"] for f in side["wrench"]["input_layout"]]
        assert names == ["trans_act", "yaw_act", "R", "Omega"]
        assert "J3 Omega3 Omega2" in sc["trans"]


# ---- run directories, load_actors, CLI ------------------------------------------------------------------

@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A real (tiny) TD3 run of the modular framework, written by the trainer."""
    from equirotor.algos.config import make_config
    from equirotor.algos.trainer import train

    out = tmp_path_factory.mktemp("run") / "mod-inv-td3"
    cfg = make_config("mod-mlp", algo="td3", net="inv", seed=0, total_steps=16, num_envs=4, learning_starts=8,
                      eval_every=10**6, eval_episodes=1, batch_size=8, buffer_size=64, checkpoint_every=16,
                      env={"alpha": 0.1})
    train(cfg, out=out, progress=False)
    return out


def test_load_actors_from_trainer_run(trained_run):
    run = load_run(trained_run)
    assert run.framework == "mod" and run.family == "inv" and run.algo == "td3"
    assert run.env_config.alpha == 0.1
    actors = load_actors(trained_run)
    assert set(actors) == {"trans", "yaw"}
    for agent, net in actors.items():
        state = torch.load(trained_run / f"actor_{agent}.pt", weights_only=True)
        for k, v in net.state_dict().items():
            assert torch.equal(v, state[k])
        y = torch_act(net, fresh_obs(agent, 8))
        assert y.shape == (8, act_layout(agent).dim) and np.all(np.abs(y) <= 1)


@needs_cc
def test_export_run_and_cli(trained_run, tmp_path, capsys):
    from equirotor.cli import main

    res = export_run(trained_run, "onnx", tmp_path / "onnx")
    assert res.sidecar["source"]["algo"] == "td3" and res.sidecar["integrals"]["alpha"] == 0.1
    assert main(["export", str(trained_run), "--format", "c", "-o", str(tmp_path / "c")]) == 0
    side = read_sidecar(tmp_path / "c")
    assert side["format"] == "c" and side["family"] == "inv"
    assert all(v is not None and v <= TOL for v in side["parity"].values())
    assert (tmp_path / "c" / "mod_policy.h").is_file() and (tmp_path / "c" / "main.c").is_file()
    assert main(["export", str(trained_run), "--format", "torchscript", "-o", str(tmp_path / "ts")]) == 0
    assert (tmp_path / "ts" / "trans_actor.torchscript.pt").is_file()
    capsys.readouterr()
    assert main(["export", str(trained_run), "--format", "tflite", "-o", str(tmp_path / "x")]) == 2
    assert "tflite" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nope"), "--format", "onnx", "-o", str(tmp_path / "y")]) == 2
    assert "does not exist" in capsys.readouterr().err


def _fake_run(path, framework="mono", family="mlp", with_json=True):
    path.mkdir(parents=True, exist_ok=True)
    actors = make_actors(framework, family)
    for agent, net in actors.items():
        torch.save(net.state_dict(), path / f"actor_{agent}.pt")
        if with_json:
            (path / f"actor_{agent}.json").write_text(json.dumps({"build_spec": net.build_spec, "algo": "sac",
                                                                  "actor_kind": "deterministic"}))
    return actors


def test_load_actors_roundtrip_of_trainer_format(tmp_path):
    actors = _fake_run(tmp_path / "run", "mono", "emlp")
    loaded = load_actors(tmp_path / "run")
    obs = fresh_obs("mono", 16)
    assert np.array_equal(torch_act(loaded["mono"], obs), torch_act(actors["mono"], obs))
    cfg = load_run(tmp_path / "run").env_config
    assert (cfg.alpha, cfg.beta, cfg.dt, cfg.obs_scale, cfg.actions) == (0.01, 0.05, 0.005, EnvConfig().obs_scale,
                                                                         EnvConfig().actions)


def test_bad_input_gives_clear_errors(tmp_path):
    actors = make_actors("mono", "mlp")
    with pytest.raises(ValueError, match="format must be one of"):
        export_actors(actors, "tflite", tmp_path / "a", framework="mono", family="mlp")
    with pytest.raises(ValueError, match="does not exist"):
        export_run(tmp_path / "missing", "onnx", tmp_path / "b")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no actor files"):
        export_run(tmp_path / "empty", "onnx", tmp_path / "c")
    with pytest.raises(ValueError, match="format must be one of"):
        export_run(tmp_path / "empty", "pickle", tmp_path / "c")
    _fake_run(tmp_path / "nojson", with_json=False)
    with pytest.raises(ValueError, match="no description"):
        load_actors(tmp_path / "nojson")
    _fake_run(tmp_path / "half", "mod")
    (tmp_path / "half" / "actor_yaw.pt").unlink()
    with pytest.raises(ValueError, match="expected exactly"):
        load_actors(tmp_path / "half")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "actor_mono.pt").write_text("not a torch file")
    with pytest.raises(ValueError, match="cannot read actor file"):
        load_actors(tmp_path / "bad")
    with pytest.raises(ValueError, match="exactly the agents"):
        export_actors(actors, "onnx", tmp_path / "d", framework="mod", family="mlp")
    with pytest.raises(ValueError, match=r"does not accept a \(1, 23\) observation"):
        export_actors({"mono": make_actors("mod", "mlp")["trans"]}, "onnx", tmp_path / "e", framework="mono",
                      family="mlp")
    with pytest.raises(ValueError, match=r"must map \(B, 23\) -> \(B, 4\)"):
        export_actors({"mono": torch.nn.Linear(23, 3)}, "onnx", tmp_path / "e2", framework="mono", family="mlp")
    with pytest.raises(ValueError, match="real"):
        export_actors(actors, "c", tmp_path / "f", framework="mono", family="mlp", real="half")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        export_actors(actors, "onnx", tmp_path / "file", framework="mono", family="mlp")


class _Drifting(torch.nn.Module):
    """Depends on Python state the exporter cannot see: each call adds 0.01 more."""

    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(23, 4)
        self.calls = 0

    def forward(self, x):
        self.calls += 1
        return torch.tanh(self.lin(x)) * 0.5 + 0.01 * self.calls


def test_parity_failure_is_reported(tmp_path):
    with pytest.raises(ExportParityError, match="mono_actor"):
        export_actors({"mono": _Drifting()}, "onnx", tmp_path, framework="mono", family="mlp", n_check=8)
