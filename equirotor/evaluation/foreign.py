"""Foreign actors: fly TorchScript or ONNX actor files exported elsewhere under a named convention.

A *convention* says how an actor file's inputs are built from (state, reference) and how its outputs
become the commanded wrench (f, M). Two are registered (:data:`CONVENTIONS`):

* ``"gym-rotor"``: the paper authors' reference code (fdcl-gwu/gym-rotor; their released actors), stated
  in full in :data:`GYM_ROTOR`'s docstring below and in ``docs/definitions.md`` §3-§5 where it agrees;
* ``"equirotor"``: this package's own (definitions §3-§5; :func:`equirotor.envs.observe`, the leaky
  integrals of :mod:`equirotor.envs.integrals`, :class:`~equirotor.envs.actions.ActionScale`), so that an
  equirotor policy exported with ``equirotor.export`` flies as a foreign actor exactly as
  :class:`~equirotor.evaluation.policy.PolicyController` flies it (:func:`equirotor_convention` builds
  variants with other scales).

One file is a monolithic actor; two files are a modular pair, translational module first, yaw module
second. Actors map float32 (N, inputs) to (N, outputs) in [-1, 1]; files are checked against the
convention's widths on a probe batch when they are loaded.

    log = fly_foreign(["MODUL_agent0.pt", "MODUL_agent1.pt"], "figure8")           # gym-rotor Mod pair
    ctrl = ForeignController.from_files(["mono_actor.onnx"], "equirotor")
    log = fly(ctrl, "hover", duration=3.0)                                          # equirotor.evaluation.fly
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np
import torch

from ..control.feedforward import feed_forward, feedforward_label
from ..dynamics.params import QuadParams
from ..dynamics.state import QuadState
from ..envs.actions import ActionScale
from ..envs.integrals import leaky_update
from ..envs.layout import AGENTS, act_layout, obs_layout
from ..envs.observe import normalised_errors, observe_from
from ..envs.scales import ObsScale
from ..tasks.base import Reference
from .flight import fly
from .flightlog import FlightLog

__all__ = [
    "Convention", "CONVENTIONS", "GYM_ROTOR", "EQUIROTOR", "convention_names", "get_convention",
    "equirotor_convention", "ForeignActor", "load_foreign_actors", "ForeignController", "fly_foreign",
]

#: number of actor files -> framework; the files of a modular pair come in this agent order
FRAMEWORK_OF_FILES = {1: "mono", 2: "mod"}
TORCHSCRIPT_SUFFIXES = (".pt", ".ts")
ONNX_SUFFIXES = (".onnx",)


@dataclass(frozen=True, eq=False)
class Convention:
    """How a family of foreign actors sees the world and acts on it.

    Attributes:
        name: registry key (also the first word of a :class:`ForeignController`'s name).
        inputs: {agent: input width}, agents "mono", "trans", "yaw" (:data:`equirotor.envs.layout.AGENTS`).
        outputs: {agent: output width}.
        start: ``start(n) -> memory``: the per-vehicle memory (integrals) of n vehicles at the start of a
            flight, a dict of arrays with a leading axis n.
        observe: ``observe(framework, state, ref, dt, memory) -> tuple of float32 (N, inputs[agent])``,
            one per agent of ``framework`` in :data:`~equirotor.envs.layout.AGENTS` order; advances
            ``memory`` in place (it is called exactly once per control step of dt [s]).
        wrench: ``wrench(framework, actions, state) -> (f (N,) [N], M (N, 3) [N m, body])`` of the
            actions (one float64 (N, outputs[agent]) per agent) of vehicles in ``state``.
        description: one line for listings.
    """

    name: str
    inputs: Mapping[str, int]
    outputs: Mapping[str, int]
    start: Callable[[int], dict]
    observe: Callable[..., tuple]
    wrench: Callable[..., tuple]
    description: str = ""

    def __post_init__(self) -> None:
        for attr in ("inputs", "outputs"):
            widths = dict(getattr(self, attr))
            agents = {a for ags in AGENTS.values() for a in ags}
            if set(widths) != agents:
                raise ValueError(f"Convention.{attr} must give a width for each of {sorted(agents)}, got {sorted(widths)}")
            object.__setattr__(self, attr, MappingProxyType({a: int(w) for a, w in widths.items()}))


# -- the gym-rotor convention ----------------------------------------------------------------------------

_NOMINAL = QuadParams()


@dataclass(frozen=True)
class _GymRotorConstants:
    """The reference code's constants (gym_rotor/envs/quad.py and wrappers). The vehicle's are read from
    equirotor's nominal :class:`QuadParams`, which holds the same values (m 2.15 kg, g 9.81, c_tw 2.2,
    T_min 0.5 N, J3 0.035 kg m^2; tests check them against the authors' numbers)."""

    x: float = 1.0                   # e_x divisor [m]
    v: float = 4.0                   # e_v divisor [m/s]
    W: float = 2.0 * math.pi         # e_Omega divisor [rad/s]
    eb1: float = math.pi             # e_b1 divisor [rad]
    eIx: float = 3.0                 # e_Ix divisor [m s]
    eIb1: float = 3.0                # e_Ib1 divisor [rad s]
    alpha: float = 0.01              # leak of e_Ix [1/s]
    beta: float = 0.05               # leak of e_Ib1 [1/s]
    T_min: float = float(_NOMINAL.T_min)   # one motor [N]
    T_max: float = float(_NOMINAL.T_max)   # one motor, c_tw m g / 4 [N]
    J3: float = float(_NOMINAL.J[2])       # [kg m^2]
    moment: float = 1.0              # N m per unit action (M1, M2, M3 and tau)

    @property
    def thrust_mid(self) -> float:
        """c = (T_min + T_max) / 2 [N], one motor."""
        return 0.5 * (self.T_min + self.T_max)

    @property
    def thrust_half_range(self) -> float:
        """s = T_max - c [N], one motor."""
        return self.T_max - self.thrust_mid


GYM = _GymRotorConstants()


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ni,ni->n", a, b)


def _gym_rotor_errors(state: QuadState, ref: Reference) -> dict:
    """Physical errors as the reference code computes them (not equirotor's :func:`tracking_errors`:
    b1c is not normalised, so its Omega_d3 is |b1c|^2 times the rate of the normalised heading, and a
    heading along b3 gives e_b1 = 0 instead of an error). Shapes: ex, ev, eW (N, 3); eb1 (N,)."""
    R, W = state.R, state.Omega
    b1, b2, b3 = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    b3_dot = W[:, 1:2] * b1 - W[:, 0:1] * b2  # R hat(Omega) e3
    b1d, b1d_dot = np.asarray(ref.b1d, dtype=np.float64), np.asarray(ref.b1d_dot, dtype=np.float64)
    p = _dot(b1d, b3)
    b1c = b1d - p[:, None] * b3
    b1c_dot = b1d_dot - (_dot(b1d_dot, b3)[:, None] * b3 + _dot(b1d, b3_dot)[:, None] * b3 + p[:, None] * b3_dot)
    eW = W.copy()
    eW[:, 2] -= _dot(b3, np.cross(b1c, b1c_dot))
    return {"ex": state.x - ref.x_d, "ev": state.v - ref.v_d, "eW": eW,
            "eb1": np.arctan2(-_dot(b1c, b2), _dot(b1c, b1))}


def _gym_rotor_start(n: int) -> dict:
    # the trapezoid rule keeps the previous integrand (cur) as well as the integral
    return {"eIx": np.zeros((n, 3)), "eIb1": np.zeros(n), "cur_x": np.zeros((n, 3)), "cur_b1": np.zeros(n)}


def _gym_rotor_observe(framework: str, state: QuadState, ref: Reference, dt: float, mem: dict) -> tuple:
    """Observations of the reference code's ``get_norm_error_state``: the integrals are advanced at every
    observation, the first of a flight included, then every input is built from this step's errors."""
    e = _gym_rotor_errors(state, ref)
    for key, err, rate in (("x", e["ex"], GYM.alpha), ("b1", e["eb1"], GYM.beta)):
        cur = -rate * mem[f"eI{key}"] + err
        mem[f"eI{key}"] = mem[f"eI{key}"] + (mem[f"cur_{key}"] + cur) * (dt / 2.0)
        mem[f"cur_{key}"] = cur
    R = state.R
    b1, b2, b3 = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    ex, ev, eW = e["ex"] / GYM.x, e["ev"] / GYM.v, e["eW"] / GYM.W
    eb1 = (e["eb1"] / GYM.eb1)[:, None]
    eIx = np.clip(mem["eIx"] / GYM.eIx, -1.0, 1.0)
    eIb1 = np.clip(mem["eIb1"] / GYM.eIb1, -1.0, 1.0)[:, None]
    if framework == "mono":
        blocks = ((ex, eIx, ev, b1, b2, b3, eb1, eIb1, eW),)
    else:
        ew12 = eW[:, 0:1] * b1 + eW[:, 1:2] * b2
        blocks = ((ex, eIx, ev, b3, ew12), (eb1, eIb1, eW[:, 2:3]))
    return tuple(np.concatenate(b, axis=1).astype(np.float32) for b in blocks)


def _gym_rotor_wrench(framework: str, actions: tuple, state: QuadState) -> tuple:
    """f = clip(4 (s a_f + c), 4 T_min, 4 T_max); moments 1 N m per unit, unclipped (the authors clip
    nothing else; the simulator's motor saturation, ``fly(saturate=...)``, still applies)."""
    a = actions[0]
    f = np.clip(4.0 * (GYM.thrust_half_range * a[:, 0] + GYM.thrust_mid), 4.0 * GYM.T_min, 4.0 * GYM.T_max)
    if framework == "mono":
        return f, GYM.moment * a[:, 1:4]
    R, W = state.R, state.Omega
    tau = GYM.moment * a[:, 1:4]
    M = np.empty((a.shape[0], 3))
    M[:, 0] = _dot(R[:, :, 0], tau) + GYM.J3 * W[:, 2] * W[:, 1]
    M[:, 1] = _dot(R[:, :, 1], tau) - GYM.J3 * W[:, 2] * W[:, 0]
    M[:, 2] = GYM.moment * actions[1][:, 0]
    return f, M


GYM_ROTOR = Convention(
    name="gym-rotor",
    inputs={"mono": 23, "trans": 15, "yaw": 3},
    outputs={"mono": 4, "trans": 4, "yaw": 1},
    start=_gym_rotor_start,
    observe=_gym_rotor_observe,
    wrench=_gym_rotor_wrench,
    description="the paper authors' reference code (fdcl-gwu/gym-rotor): trapezoid integrals, only they clipped",
)
"""The reference code's convention (fdcl-gwu/gym-rotor, gym_rotor/envs/quad.py and wrappers).

Errors (physical, e3 down, R body -> inertial with columns b1 b2 b3): e_x = x - x_d [m], e_v = v - v_d
[m/s]; heading b1c = b1d - (b1d . b3) b3 (not normalised), e_b1 = atan2(-b1c . b2, b1c . b1) [rad];
Omega_d = (0, 0, b3 . (b1c x d/dt b1c)) with d/dt b1c = b1d' - ((b1d' . b3) b3 + (b1d . b3') b3 +
(b1d . b3) b3'), b3' = R hat(Omega) e3; e_Omega = Omega - Omega_d [rad/s, body].
Scaling: e_x / 1 m, e_v / 4 m/s, e_Omega / 2 pi rad/s, e_b1 / pi; nothing clipped but the integrals.
Integrals, once per control step of dt (trapezoid rule, from e_I = 0 and cur = 0, advanced at every
observation including the first): cur = -rate e_I + e; e_I += (cur_prev + cur) dt / 2, rate alpha =
0.01 1/s on e_x [m], beta = 0.05 1/s on e_b1 [rad]; observed as e_I / 3, clipped per component to [-1, 1].
Inputs: mono (e_x, e_Ix, e_v, b1, b2, b3, e_b1, e_Ib1, e_Omega) (23); trans (e_x, e_Ix, e_v, b3, e_omega12)
(15), e_omega12 = e_Omega1 b1 + e_Omega2 b2 of the scaled e_Omega; yaw (e_b1, e_Ib1, e_Omega3) (3).
Outputs: f = clip(4 (s a_f + c), 4 T_min, 4 T_max), c = (T_min + T_max) / 2, s = T_max - c (T_min 0.5 N,
T_max = c_tw m g / 4 = 11.6 N); moments 1 N m per unit action: mono (a_f, M1, M2, M3); trans (a_f, tau),
M1 = b1 . tau + J3 Omega3 Omega2, M2 = b2 . tau - J3 Omega3 Omega1 (J3 = 0.035 kg m^2); yaw M3 = a.

One difference from the authors' own loop is left on purpose: their observation of step k is built
with the goal of step k - 1 (``get_desired`` runs after the observation it feeds); here, as for every
controller of :func:`equirotor.evaluation.fly`, step k's observation uses step k's reference.
"""


# -- the equirotor convention ----------------------------------------------------------------------------

def equirotor_convention(action_scale: ActionScale = ActionScale(), obs_scale: ObsScale = ObsScale(),
                         alpha: float = 0.01, beta: float = 0.05, name: str = "equirotor") -> Convention:
    """equirotor's own convention with the given scales and leak rates [1/s] (the defaults: the
    registered ``"equirotor"``; a run trained with, e.g., another yaw scale ``ActionScale(M3=...)``
    needs its own). Per step, exactly as :class:`~equirotor.evaluation.policy.PolicyController`: the leaky
    integrals are advanced with this step's physical errors except on a flight's first observation,
    where they are zero; observations by :func:`~equirotor.envs.observe.observe_from`; wrench by
    :meth:`ActionScale.mono_wrench` / :meth:`ActionScale.modular_wrench` (actions clipped to [-1, 1])."""
    if not isinstance(action_scale, ActionScale):
        raise ValueError(f"action_scale must be an ActionScale, got {type(action_scale).__name__}")
    if not isinstance(obs_scale, ObsScale):
        raise ValueError(f"obs_scale must be an ObsScale, got {type(obs_scale).__name__}")
    alpha, beta = float(alpha), float(beta)

    def start(n: int) -> dict:
        return {"eIx": np.zeros((n, 3)), "eIb1": np.zeros(n), "started": False}

    def observe(framework: str, state: QuadState, ref: Reference, dt: float, mem: dict) -> tuple:
        ne = normalised_errors(state, ref, mem["eIx"], mem["eIb1"], obs_scale)
        if mem["started"]:
            mem["eIx"] = leaky_update(mem["eIx"], ne.raw.ex, alpha, dt)
            mem["eIb1"] = leaky_update(mem["eIb1"], ne.raw.eb1, beta, dt)
            ne = normalised_errors(state, ref, mem["eIx"], mem["eIb1"], obs_scale)
        mem["started"] = True
        obs = observe_from(ne, framework)
        return tuple(obs[a] for a in AGENTS[framework])

    def wrench(framework: str, actions: tuple, state: QuadState) -> tuple:
        if framework == "mono":
            return action_scale.mono_wrench(actions[0])
        return action_scale.modular_wrench(actions[0], actions[1], state.R, state.Omega)

    agents = [a for ags in AGENTS.values() for a in ags]
    return Convention(name=name, inputs={a: obs_layout(a).dim for a in agents},
                      outputs={a: act_layout(a).dim for a in agents}, start=start, observe=observe, wrench=wrench,
                      description=f"equirotor's own (definitions §3-§5), {action_scale.M3:.4g} N m per unit yaw action")


EQUIROTOR = equirotor_convention()

CONVENTIONS: dict[str, Convention] = {c.name: c for c in (GYM_ROTOR, EQUIROTOR)}


def convention_names() -> list[str]:
    """Names of the registered conventions, sorted."""
    return sorted(CONVENTIONS)


def get_convention(convention: str | Convention) -> Convention:
    """A registered convention by name (a :class:`Convention` is returned unchanged). Raises ValueError
    naming the unknown convention and the known ones."""
    if isinstance(convention, Convention):
        return convention
    if not isinstance(convention, str) or convention not in CONVENTIONS:
        raise ValueError(f"unknown actor convention {convention!r}; known conventions: {convention_names()}")
    return CONVENTIONS[convention]


# -- actor files -----------------------------------------------------------------------------------------

_ROLE = {"mono": "monolithic", "trans": "translational", "yaw": "yaw"}
_PROBE_ROWS = 3
_MAX_PROBED_WIDTH = 256


class ForeignActor:
    """One loaded actor file: ``actor(obs)`` maps float32 (N, in_dim) to float64 (N, out_dim).

    Attributes: path (the file), format ("torchscript" or "onnx"), agent ("mono", "trans" or "yaw"),
    in_dim, out_dim.
    """

    def __init__(self, path: Path, fmt: str, agent: str, run: Callable[[np.ndarray], np.ndarray], in_dim: int,
                 out_dim: int):
        self.path, self.format, self.agent = Path(path), fmt, agent
        self.in_dim, self.out_dim = int(in_dim), int(out_dim)
        self._run = run

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        y = self._run(np.ascontiguousarray(obs, dtype=np.float32))
        return y.reshape(y.shape[0], 1) if y.ndim == 1 and self.out_dim == 1 else y

    def __repr__(self) -> str:
        return f"ForeignActor({str(self.path)!r}, {self.format}, {self.agent}: {self.in_dim} -> {self.out_dim})"


def _torchscript_runner(path: Path):
    with warnings.catch_warnings():  # torch >= 2.10 warns that TorchScript is deprecated
        warnings.simplefilter("ignore")
        module = torch.jit.load(str(path), map_location="cpu")
    module.eval()

    def run(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            y = module(torch.from_numpy(obs))
        if not isinstance(y, torch.Tensor):
            raise TypeError(f"the module returns a {type(y).__name__}, not a tensor")
        return y.numpy().astype(np.float64)

    return run, None


def _onnx_runner(path: Path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1  # one row of vehicles per call: threads cost more than they save
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    sess = ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])
    ins, outs = sess.get_inputs(), sess.get_outputs()
    if len(ins) != 1 or len(outs) < 1:
        raise ValueError(f"the graph has inputs {[i.name for i in ins]} and outputs {[o.name for o in outs]}; "
                         "an actor has one input (N, inputs) and its actions as first output")
    name, shape = ins[0].name, ins[0].shape
    width = shape[1] if len(shape) == 2 and isinstance(shape[1], int) else None

    def run(obs: np.ndarray) -> np.ndarray:
        return np.asarray(sess.run(None, {name: obs})[0], dtype=np.float64)

    return run, width


_LOADERS = {"torchscript": _torchscript_runner, "onnx": _onnx_runner}


def _formats_to_try(path: Path) -> tuple:
    suffix = path.suffix.lower()
    if suffix in TORCHSCRIPT_SUFFIXES:
        return ("torchscript",)
    if suffix in ONNX_SUFFIXES:
        return ("onnx",)
    return ("torchscript", "onnx")


def _open(path: Path):
    """(format, run, static input width or None) of an actor file; ValueError naming it if no loader reads it."""
    failures = []
    for fmt in _formats_to_try(path):
        try:
            run, width = _LOADERS[fmt](path)
            return fmt, run, width
        except Exception as exc:  # noqa: BLE001 - each loader's own error is reported below
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            failures.append(f"{fmt}: {first[:200]}{'...' if len(first) > 200 else ''}")
    hint = ""
    if path.suffix.lower() in (".pth", ".pkl", ".ckpt"):
        hint = ("; a checkpoint or state dict is no actor file: export the network with torch.jit.trace "
                "(TorchScript) or torch.onnx.export first")
    kinds = " or ".join("TorchScript" if f == "torchscript" else "ONNX" for f in _formats_to_try(path))
    raise ValueError(f"actor file {path} is not loadable as {kinds} ({'; '.join(failures)}){hint}")


def _runs_on(run, width: int) -> bool:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            run(np.zeros((1, width), dtype=np.float32))
        return True
    except Exception:  # noqa: BLE001 - any failure means "not this width"
        return False


def _accepted_width(run, static: int | None, skip: int) -> int | None:
    """The input width the file takes: its declared one, else the first of 1..256 it runs on."""
    if static is not None:
        return static
    return next((w for w in range(1, _MAX_PROBED_WIDTH + 1) if w != skip and _runs_on(run, w)), None)


def _probe_batch(width: int) -> np.ndarray:
    rows = np.random.default_rng(0).uniform(-1.0, 1.0, size=(_PROBE_ROWS, width))
    rows[0] = 0.0
    return rows.astype(np.float32)


def _load_actor(path: Path, agent: str, conv: Convention) -> ForeignActor:
    fmt, run, static = _open(path)
    want_in, want_out = conv.inputs[agent], conv.outputs[agent]
    role = f"the {_ROLE[agent]} actor of convention {conv.name!r}"
    if static is not None and static != want_in:
        raise ValueError(f"actor file {path}: wrong input width for {role}: expected {want_in}, got {static} "
                         "(the graph's declared input)")
    actor = ForeignActor(path, fmt, agent, run, want_in, want_out)
    x = _probe_batch(want_in)
    try:
        y = actor(x)
    except Exception as exc:  # noqa: BLE001 - re-raised as a ValueError naming the file
        got = _accepted_width(run, static, want_in)
        if got is not None and got != want_in:
            raise ValueError(f"actor file {path}: wrong input width for {role}: expected {want_in}, got {got} "
                             f"(it runs on rows of {got})") from None
        raise ValueError(f"actor file {path} fails on a probe batch ({_PROBE_ROWS}, {want_in}) float32 for {role}: "
                         f"{str(exc).strip()[:300]}") from None
    if y.ndim != 2 or y.shape[0] != _PROBE_ROWS:
        raise ValueError(f"actor file {path}: output shape {y.shape} for a batch of {_PROBE_ROWS} rows; {role} "
                         f"must return ({_PROBE_ROWS}, {want_out})")
    if y.shape[1] != want_out:
        raise ValueError(f"actor file {path}: wrong output width for {role}: expected {want_out}, got {y.shape[1]}")
    try:
        y1 = actor(x[:1])
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"actor file {path} runs at batch {_PROBE_ROWS} but not at batch 1 (exported with a fixed "
                         f"batch size?): {str(exc).strip()[:200]}") from None
    if y1.shape != (1, want_out):
        raise ValueError(f"actor file {path}: output shape {y1.shape} at batch 1, expected (1, {want_out})")
    if not np.isfinite(y).all():
        raise ValueError(f"actor file {path} returns non-finite actions on the probe batch")
    return actor


def _as_paths(paths) -> list[Path]:
    if isinstance(paths, (str, Path)) or hasattr(paths, "__fspath__"):
        return [Path(paths)]
    try:
        return [Path(p) for p in paths]
    except TypeError:
        raise ValueError(f"actor paths must be a path or a sequence of 1 or 2 paths, got {paths!r}") from None


def load_foreign_actors(paths, convention: str | Convention) -> dict[str, ForeignActor]:
    """Load 1 actor file (monolithic) or 2 (modular pair: translational, then yaw) as TorchScript
    (``.pt``, ``.ts``: ``torch.jit.load``) or ONNX (``.onnx``: onnxruntime; other suffixes: whichever
    reads it), and check each one's input and output widths against ``convention`` on a probe batch.

    Returns {agent: :class:`ForeignActor`} with agents ("mono",) or ("trans", "yaw").
    Raises ValueError (naming the file or the convention): unknown convention, not 1 or 2 files, a
    missing file, a file neither loader reads, a wrong input or output width (expected vs got), an
    actor that fails on the probe batch or returns non-finite actions.
    """
    conv = get_convention(convention)
    files = _as_paths(paths)
    framework = FRAMEWORK_OF_FILES.get(len(files))
    if framework is None:
        raise ValueError(f"foreign actors come as 1 file (monolithic) or 2 (modular pair: translational, then yaw); "
                         f"got {len(files)}: {[str(p) for p in files]}")
    for p in files:
        if not p.exists():
            raise ValueError(f"actor file not found: {p}")
        if not p.is_file():
            raise ValueError(f"actor file {p} is not a file")
    return {agent: _load_actor(p, agent, conv) for agent, p in zip(AGENTS[framework], files)}


# -- the controller --------------------------------------------------------------------------------------

class ForeignController:
    """Foreign actors with the controller interface ``(state, ref, dt) -> (f (N,) [N], M (N, 3) [N m, body])``
    plus ``reset(n, rng)``, batched over N vehicles.

    Per control step: the convention's observations of (state, ref) (advancing its integrals once), the
    actors on them, and the convention's wrench of their actions.

    Args:
        actors: {agent: callable float32 (N, inputs) -> (N, outputs)} with agents ("mono",) or ("trans",
            "yaw"), e.g. from :func:`load_foreign_actors` (whose widths were checked there).
        convention: a registered name (:func:`convention_names`) or a :class:`Convention`.
        name: label in flight logs / tables; default "<convention> Mono (<stem>)" or "<convention> Mod pair
            (<stem>+<stem>)" (" +ff" is appended with ``feedforward``).
        feedforward: fly in the reference frame of :mod:`equirotor.control.feedforward` (definitions §9).
    """

    def __init__(self, actors: Mapping[str, Callable], convention: str | Convention, name: str | None = None,
                 feedforward: bool = False):
        self.convention = get_convention(convention)
        framework = next((fw for fw, ags in AGENTS.items() if set(ags) == set(actors)), None)
        if framework is None:
            raise ValueError(f"actors must be keyed by one framework's agents {dict(AGENTS)}, got {sorted(actors)}")
        self.framework, self.agents = framework, AGENTS[framework]
        self.actors = {a: actors[a] for a in self.agents}
        self.feedforward = bool(feedforward)
        if name is None:
            stems = [Path(a.path).stem for a in self.actors.values() if getattr(a, "path", None) is not None]
            kind = "Mono" if framework == "mono" else "Mod pair"
            name = f"{self.convention.name} {kind}" + (f" ({'+'.join(stems)})" if stems else "")
        self.name = feedforward_label(name, self.feedforward)
        self._memory: dict | None = None
        self._n = 0

    @classmethod
    def from_files(cls, paths, convention: str | Convention, name: str | None = None,
                   feedforward: bool = False) -> "ForeignController":
        """The controller of 1 (monolithic) or 2 (translational, yaw) actor files (:func:`load_foreign_actors`)."""
        return cls(load_foreign_actors(paths, convention), convention, name=name, feedforward=feedforward)

    def reset(self, n: int, rng: np.random.Generator | None = None) -> None:
        """Start a flight of n vehicles: the convention's integrals from zero (``rng`` is unused: the
        actors are deterministic)."""
        self._n = int(n)
        self._memory = self.convention.start(self._n)

    def observe(self, state: QuadState, ref: Reference, dt: float) -> dict:
        """{agent: float32 (N, inputs)} of this step; advances the integrals (call once per step)."""
        if self._memory is None or self._n != state.n:
            self.reset(state.n)
        obs = self.convention.observe(self.framework, state, ref, float(dt), self._memory)
        return dict(zip(self.agents, obs))

    def actions(self, obs: dict) -> dict:
        """{agent: float64 (N, outputs)} of the actors on observations ``obs``."""
        return {a: np.asarray(self.actors[a](obs[a]), dtype=np.float64) for a in self.agents}

    def __call__(self, state: QuadState, ref: Reference, dt: float):
        if self.feedforward:
            return feed_forward(self._wrench, state, ref, dt)
        return self._wrench(state, ref, dt)

    def _wrench(self, state: QuadState, ref: Reference, dt: float):
        act = self.actions(self.observe(state, ref, dt))
        return self.convention.wrench(self.framework, tuple(act[a] for a in self.agents), state)


def fly_foreign(paths, trajectory, convention: str | Convention = "gym-rotor", name: str | None = None,
                feedforward: bool = False, **fly_kwargs) -> FlightLog:
    """Fly foreign actor files (1: monolithic; 2: translational, then yaw) on ``trajectory`` under
    ``convention`` and return the :class:`FlightLog`; keyword arguments go to
    :func:`equirotor.evaluation.fly` (duration, n, dt, saturate, params, x0, psi0, ...)."""
    ctrl = ForeignController.from_files(paths, convention, name=name, feedforward=feedforward)
    return fly(ctrl, trajectory, **fly_kwargs)
