"""The batched environment core: N quadrotors stepped in one call (env contract, definitions §2-§6).

One step of :class:`QuadVecEnv`, for every vehicle at once:

1. normalised actions -> commanded wrench (f, M) with the nominal :class:`ActionScale`, from the
   measured state the last observation was built from (the tau -> M conversion needs R, Omega);
2-3. the plant (:class:`~equirotor.dynamics.plant.Plant`, shared with flight tests and the stress
   suite): action latency; mixer -> motor thrusts, clipped to [T_min, T_max] when ``saturate``; motor
   lag; the applied wrench; wind / gusts / impulses; one RK4 step of the true vehicle (per-episode
   randomised parameters in training); the measurement;
4. the reference at the vehicles' new episode times, the errors of the true state -> leaky integrals,
   rewards, crash (termination) and time limit (truncation); the (noisy, delayed) measurement -> its
   own leaky integrals -> observations;
5. same-step autoreset of the rows that ended (their new first observation is returned;
   ``info["final_obs"]`` holds the last observation of the ended episode).

Randomness: one :class:`numpy.random.SeedSequence` per ``reset(seed)`` spawns three independent
generators (initial states, domain randomisation, realism), so switching one of them on or off does
not change the draws of the others. No global random state is used.
"""
from __future__ import annotations

import numpy as np

from ..dynamics.params import QuadParams
from ..dynamics.plant import Plant
from ..dynamics.randomize import randomize_params
from ..dynamics.state import QuadState
from ..tasks.base import REF_FIELDS, Reference, Trajectory, get_trajectory
from .moving_goal import apply_moving_goal, draw_goal_params
from ..tasks.trajectories import Stabilise
from . import _kernels as K
from .config import EnvConfig
from .initial import sample_initial, sample_integrals
from .integrals import leaky_coefficients
from .layout import AGENTS, FRAMEWORKS, act_layout, obs_layout
from .rewards import EVAL_REWARD_MIN

__all__ = ["QuadVecEnv", "FRAMEWORKS", "MODES"]

MODES = ("train", "eval")


def _owned(a) -> np.ndarray:
    return np.array(a, dtype=np.float64, order="C", copy=True)


def _moved(ref: Reference, t, params, psi) -> Reference:
    """An owned copy of the fixed goal's reference ``ref`` with the moving goal added (moving_goal.py)."""
    ref = Reference(**{k: _owned(getattr(ref, k)) for k in REF_FIELDS})
    apply_moving_goal(ref, t, params, psi)
    return ref


class QuadVecEnv:
    """N vehicles stepped in one call. Agents: framework "mono" -> ("mono",); "mod" -> ("trans", "yaw").

    Args:
        framework: "mono" or "mod".
        num_envs: number of vehicles N >= 1.
        trajectory: command, a registered name (:func:`equirotor.tasks.trajectory_names`) or a
            :class:`~equirotor.tasks.Trajectory`. It is evaluated at each vehicle's episode time with a
            per-episode origin and heading psi0: for "stabilise" origin = 0 and psi0 = the b1d heading
            drawn at reset; for any other trajectory the origin is the vehicle's initial position and
            psi0 its initial yaw.
        mode: "train" (training initial states, domain randomisation, 4000-step limit) or "eval"
            (evaluation initial states, nominal vehicle, 1000-step limit).
        config: :class:`EnvConfig` (defaults: paper preset).
        seed: seed of the first :meth:`reset` (None: fresh entropy); reset(seed) re-seeds.
        autoreset: reset ended rows inside :meth:`step` (True, the contract). False leaves them running
            (the single-vehicle Gymnasium / PettingZoo front ends, whose callers reset).

    Attributes:
        agents, num_envs, obs_dims, act_dims: as in the contract.
        state: true current state (live object; ``.copy()`` it to keep a snapshot).
        reference: current command (Reference, N rows).
        steps: (N,) steps taken in the current episode; ``time`` = steps dt [s].
        origin (N, 3), psi0 (N,): per-episode trajectory anchors.
        eIx (N, 3) [m s], eIb1 (N,) [rad s]: leaky integrals of the true errors (rewards).
        last_f_cmd (N,), last_M_cmd (N, 3): wrench the policy commanded in the last step [N, N m];
        last_f, last_M: wrench applied to the rigid body; last_T (N, 4): motor thrusts applied [N].
        realism: the :class:`~equirotor.dynamics.realism.Realism` state.
    """

    metadata = {"autoreset_mode": "same_step"}

    def __init__(self, framework: str = "mono", num_envs: int = 1, trajectory="stabilise", mode: str = "train",
                 config: EnvConfig | None = None, seed: int | None = None, autoreset: bool = True):
        if framework not in AGENTS:
            raise ValueError(f"unknown framework {framework!r}; choose one of {FRAMEWORKS}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; choose one of {MODES}")
        if config is None:
            config = EnvConfig()
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be an EnvConfig or None, got {type(config).__name__}")
        if isinstance(trajectory, str):
            trajectory = get_trajectory(trajectory)
        elif not isinstance(trajectory, Trajectory):
            raise ValueError(f"trajectory must be a registered name or a Trajectory, got {type(trajectory).__name__}")
        _check_seed(seed)

        n = self.num_envs = int(num_envs)
        self.framework, self.mode, self.config, self.trajectory = framework, mode, config, trajectory
        self.autoreset = bool(autoreset)
        self.agents = AGENTS[framework]
        self.obs_dims = {a: obs_layout(a).dim for a in self.agents}
        self.act_dims = {a: act_layout(a).dim for a in self.agents}
        self.max_steps = config.max_steps(mode)
        self._init_dist = config.init(mode)
        self._dr = bool(config.domain_randomization) and mode == "train"
        self._fw = K.FW_MONO if framework == "mono" else K.FW_MOD
        self._anchor_goal = isinstance(trajectory, Stabilise)
        self._static_ref = bool(getattr(trajectory, "time_invariant", isinstance(trajectory, Stabilise)))
        goal = config.moving_goal
        self._goal = goal if goal.enabled and mode == "train" else None
        if self._goal is not None:
            if not self._anchor_goal:
                raise ValueError("EnvConfig.moving_goal needs the stabilise task (it moves the fixed goal), "
                                 f"got trajectory {getattr(trajectory, 'name', trajectory)!r}")
            self._static_ref = False
        self._goal_params = np.zeros((n, 5))

        # constants handed to the kernels
        self.action_scale = a = config.actions
        self._ascale = (a.f_min, a.f_max, a.M12, a.tau, a.M3, a.J3)
        # the 6 observation scales, then the crash box (x, v, Omega) the kernel tests against
        self._sc = np.concatenate([config.obs_scale.as_array(), config.crash_bounds.resolve(config.obs_scale)])
        w = config.reward_weights
        self._kw, self._ksum, self._r_crash = w.kernel_weights(), np.array(w.sums()), float(w.crash)
        self._dec_x, self._gain_x = leaky_coefficients(config.alpha, config.dt)
        self._dec_b, self._gain_b = leaky_coefficients(config.beta, config.dt)
        self._dt = float(config.dt)

        # episode bookkeeping
        rc = config.realism
        self.steps = np.zeros(n, dtype=np.int64)
        self.origin = np.zeros((n, 3))
        self.psi0 = np.zeros(n)
        self._eI = np.zeros((n, 4))            # true e_Ix (3), e_Ib1 -> rewards
        self._real_obs = rc.acts_on_observations
        self._eI_obs = np.zeros((n, 4)) if self._real_obs else self._eI   # measured -> observations
        self.reference = self._eval_reference(np.zeros(n), own=True)
        self._rows = np.arange(n, dtype=np.int64)
        self._no_obs = (np.empty((0, self.obs_dims[self.agents[0]]), np.float32), np.empty((0, 3), np.float32))
        self._no_rew = (np.empty((2, 0), np.float32), np.empty(0, bool), np.empty(0, bool), np.empty(0))
        self._empty_b = np.empty((0, 3), np.float32)
        self._empty_yaw = np.zeros((n, 1))
        self.last_f_cmd, self.last_M_cmd = np.zeros(n), np.zeros((n, 3))

        self._seed(seed)
        # true state, per-vehicle parameters (rows rewritten by domain randomisation), realism
        self._plant = Plant(config.params, n, self._dt, rc, self._rng_realism, saturate=bool(config.saturate))
        self.state, self.realism = self._plant.state, self._plant.realism
        self._ready = False

    # ------------------------------------------------------------------------------------------------
    # seeding and resets
    def _seed(self, seed) -> None:
        # a 4th child leaves the first three streams as they were without moving goals
        children = np.random.SeedSequence(seed).spawn(4)
        self._rng_init, self._rng_dr, self._rng_realism, self._rng_goal = (np.random.default_rng(c) for c in children)
        # episodes draw their initial state and vehicle from blocks sampled ahead (one numpy pass per
        # block instead of per reset); the blocks are a deterministic function of the seed
        block = max(256, self.num_envs)
        self._init_pool = _Pool(self._draw_init, block)
        self._dr_pool = _Pool(self._draw_params, block)
        if hasattr(self, "_plant"):
            self._plant.realism.rng = self._rng_realism

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a new episode on every vehicle. reset(seed) re-seeds every generator; reset() continues
        the current streams (``options`` is accepted for Gymnasium compatibility and ignored).
        Returns (obs {agent: (N, obs_dim) float32}, info {})."""
        _check_seed(seed)
        if seed is not None:
            self._seed(seed)
        self._reset_rows(self._rows)
        obs = self._new_obs()
        self._observe_rows(self._rows, obs)
        self._ready = True
        return self._obs_dict(obs), {}

    def _reset_rows(self, idx: np.ndarray) -> None:
        k = idx.shape[0]
        st = self._init_pool.take(k)
        init = QuadState(st["x"], st["v"], st["R"], st["W"])
        if self._anchor_goal:
            self.origin[idx] = 0.0
            self.psi0[idx] = st["psi_d"]
            if self._goal is not None:
                self._goal_params[idx] = draw_goal_params(self._goal, k, self._rng_goal)
        else:
            self.origin[idx] = st["x"]
            self.psi0[idx] = st["yaw"]
        self._plant.reset(init, idx, self._dr_pool.take(k) if self._dr else None)
        self._start_rows(idx, init, st["eI"])

    def _draw_init(self, b: int) -> dict:
        st, yaw, psi_d = sample_initial(b, self._init_dist, self._rng_init)
        return {"x": st.x, "v": st.v, "R": st.R, "W": st.Omega, "yaw": yaw, "psi_d": psi_d,
                "eI": sample_integrals(b, self._init_dist, self._rng_init)}

    def _draw_params(self, b: int) -> dict:
        p = randomize_params(self.config.params, b, self._rng_dr, self.config.dr_ranges).broadcast(b)
        return {k: p[k] for k in ("m", "d", "J", "c_tf", "T_max")}

    def _start_rows(self, idx, st: QuadState, eI=None) -> None:
        """Bookkeeping of rows whose episode starts now in state ``st`` (the plant is reset first)."""
        self.steps[idx] = 0
        self._eI[idx] = 0.0 if eI is None else eI
        if self._eI_obs is not self._eI:
            self._eI_obs[idx] = self._eI[idx]
        t0 = np.zeros(idx.shape[0])
        ref = self.trajectory(t0, self.origin[idx], self.psi0[idx])
        if self._goal is not None:
            ref = _moved(ref, t0, self._goal_params[idx], self.psi0[idx])
        for name in REF_FIELDS:
            arr = getattr(self.reference, name)
            if not arr.flags.writeable:
                arr = _owned(arr)
                setattr(self.reference, name, arr)
            arr[idx] = getattr(ref, name)

    def set_state(self, state: QuadState, psi0=None, origin=None, eIx=None, eIb1=None):
        """Start a new episode on every vehicle from a given true ``state`` (N vehicles), keeping the
        current vehicle parameters. psi0 (N,) [rad] defaults to the heading of b1; origin (N, 3) [m] to
        0 for "stabilise" and to state.x otherwise; integrals (eIx (N, 3) [m s], eIb1 (N,) [rad s])
        default to 0. Returns the observations {agent: (N, obs_dim) float32}."""
        n = self.num_envs
        if not isinstance(state, QuadState) or state.n != n:
            raise ValueError(f"state must be a QuadState of {n} vehicles, got {type(state).__name__}"
                             + (f" of {state.n}" if isinstance(state, QuadState) else ""))
        for name in ("x", "v", "R", "Omega"):
            if not np.isfinite(getattr(state, name)).all():
                raise ValueError(f"state.{name} contains NaN or infinite values")
        st = state.copy()
        heading = np.arctan2(st.R[:, 1, 0], st.R[:, 0, 0])
        self.psi0[:] = heading if psi0 is None else _vec(psi0, (n,), "psi0")
        self.origin[:] = (0.0 if self._anchor_goal else st.x) if origin is None else _vec(origin, (n, 3), "origin")
        eI = np.zeros((n, 4))
        if eIx is not None:
            eI[:, :3] = _vec(eIx, (n, 3), "eIx")
        if eIb1 is not None:
            eI[:, 3] = _vec(eIb1, (n,), "eIb1")
        self._plant.reset(st)
        self._start_rows(self._rows, st, eI)
        obs = self._new_obs()
        self._observe_rows(self._rows, obs)
        self._ready = True
        return self._obs_dict(obs)

    # ------------------------------------------------------------------------------------------------
    # stepping
    def _check_actions(self, actions):
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict {{agent: (N, act_dim) array}} with agents {self.agents}, "
                             f"got {type(actions).__name__}")
        if len(actions) != len(self.agents) or any(a not in actions for a in self.agents):
            raise ValueError(f"actions must have exactly the agents {self.agents}, got {tuple(actions)}")
        out = []
        for agent in self.agents:
            try:
                a = np.ascontiguousarray(actions[agent], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"action for agent {agent!r} must be a numeric array") from None
            d = self.act_dims[agent]
            if a.shape != (self.num_envs, d):
                raise ValueError(f"action for agent {agent!r} must have shape ({self.num_envs}, {d}), got {a.shape}")
            out.append(a)
        return out[0], (out[1] if len(out) > 1 else self._empty_yaw)

    def _command(self, a_main, a_yaw, f_cmd, M_cmd) -> None:
        meas = self._plant.measured
        bad = K.command_wrench(self._fw, a_main, a_yaw, meas.R, meas.Omega, *self._ascale, f_cmd, M_cmd)
        if bad:
            for agent, a in zip(self.agents, (a_main, a_yaw)):
                if not np.isfinite(a).all():
                    raise ValueError(f"action for agent {agent!r} contains NaN or infinite values")

    def physical_action(self, actions) -> tuple[np.ndarray, np.ndarray]:
        """(f (N,) [N], M (N, 3) [N m]) that ``actions`` command now, before latency and saturation."""
        a_main, a_yaw = self._check_actions(actions)
        f_cmd, M_cmd = np.empty(self.num_envs), np.empty((self.num_envs, 3))
        self._command(a_main, a_yaw, f_cmd, M_cmd)
        return f_cmd, M_cmd

    def step(self, actions):
        """Advance every vehicle one step (see the module docstring and the contract).

        Args:
            actions: {agent: (N, act_dim)} normalised actions; every agent of the framework, finite;
                components outside [-1, 1] are clipped.

        Returns (obs, rewards, terminated, truncated, info): obs {agent: (N, obs_dim) float32};
        rewards {agent: (N,) float32} in [0, 1], or the crash reward (-1) on a crash step;
        terminated (N,) bool: crash / out of bounds (definitions §6) of the true state; truncated (N,) bool:
        the episode reached ``max_steps`` without crashing (never both); info {"final_obs":
        {agent: (N, obs_dim)}, "r_eval": (N,) float64}. Every returned array is new (never reused).
        """
        if not self._ready:
            raise RuntimeError("QuadVecEnv.step() called before reset()")
        a_main, a_yaw = self._check_actions(actions)
        n, s, plant = self.num_envs, self.state, self._plant
        f_cmd, M_cmd = np.empty(n), np.empty((n, 3))
        self._command(a_main, a_yaw, f_cmd, M_cmd)
        plant.step(f_cmd, M_cmd, check=False)
        self.last_f_cmd, self.last_M_cmd = f_cmd, M_cmd
        self.steps += 1
        if not self._static_ref:
            self.reference = self._eval_reference(self.steps * self._dt)

        obs = self._new_obs()
        rew, crash, trunc, r_eval = np.empty((2, n), np.float32), np.empty(n, bool), np.empty(n, bool), np.empty(n)
        ref = self.reference
        if not self._real_obs:
            n_done = K.evaluate(
                self._rows, s.x, s.v, s.R, s.Omega, ref.x_d, ref.v_d, ref.b1d, ref.b1d_dot, self._eI, True,
                self._dec_x, self._gain_x, self._dec_b, self._gain_b, self._sc, self._fw, self._kw, self._ksum,
                self._r_crash, EVAL_REWARD_MIN, True, obs[0], obs[1], True, self.steps, self.max_steps,
                rew, crash, trunc, r_eval)
        else:
            n_done = K.evaluate(
                self._rows, s.x, s.v, s.R, s.Omega, ref.x_d, ref.v_d, ref.b1d, ref.b1d_dot, self._eI, True,
                self._dec_x, self._gain_x, self._dec_b, self._gain_b, self._sc, self._fw, self._kw, self._ksum,
                self._r_crash, EVAL_REWARD_MIN, False, self._no_obs[0], self._no_obs[1], True, self.steps,
                self.max_steps, rew, crash, trunc, r_eval)
            self._evaluate_obs(self._rows, plant.measured, True, obs)
        obs_d = self._obs_dict(obs)
        final = {k: v.copy() for k, v in obs_d.items()}
        if n_done and self.autoreset:
            idx = np.flatnonzero(crash | trunc)
            self._reset_rows(idx)
            self._observe_rows(idx, obs)
        if self._fw == K.FW_MONO:
            rewards = {"mono": rew[0]}
        else:
            rewards = {"trans": rew[0], "yaw": rew[1]}
        return obs_d, rewards, crash, trunc, {"final_obs": final, "r_eval": r_eval}

    # ------------------------------------------------------------------------------------------------
    # helpers
    def _new_obs(self):
        n = self.num_envs
        a = np.empty((n, self.obs_dims[self.agents[0]]), np.float32)
        b = np.empty((n, 3), np.float32) if self._fw == K.FW_MOD else self._empty_b
        return a, b

    def _obs_dict(self, obs):
        if self._fw == K.FW_MONO:
            return {"mono": obs[0]}
        return {"trans": obs[0], "yaw": obs[1]}

    def _evaluate_obs(self, rows, meas: QuadState, integrate: bool, obs) -> None:
        ref = self.reference
        K.evaluate(
            rows, meas.x, meas.v, meas.R, meas.Omega, ref.x_d, ref.v_d, ref.b1d, ref.b1d_dot, self._eI_obs,
            integrate, self._dec_x, self._gain_x, self._dec_b, self._gain_b, self._sc, self._fw, self._kw,
            self._ksum, self._r_crash, EVAL_REWARD_MIN, True, obs[0], obs[1], False, self.steps, self.max_steps,
            *self._no_rew)

    def _observe_rows(self, rows, obs) -> None:
        self._evaluate_obs(rows, self._plant.measured, False, obs)

    def _eval_reference(self, t, own: bool = False) -> Reference:
        ref = self.trajectory(t, self.origin, self.psi0)
        if self._goal is not None:
            return _moved(ref, t, self._goal_params, self.psi0)  # every field already owned
        for name in ("x_d", "v_d", "b1d", "b1d_dot") if not own else REF_FIELDS:
            a = getattr(ref, name)
            if own or a.dtype != np.float64 or not a.flags.c_contiguous:
                setattr(ref, name, _owned(a))
        return ref

    # ------------------------------------------------------------------------------------------------
    # read-only views for logs, evaluation and tests
    @property
    def time(self) -> np.ndarray:
        """(N,) episode time [s] of each vehicle."""
        return self.steps * self._dt

    @property
    def last_f(self) -> np.ndarray:
        """(N,) total thrust [N] applied to the rigid body in the last step."""
        return self._plant.last_f

    @property
    def last_M(self) -> np.ndarray:
        """(N, 3) body moments [N m] applied to the rigid body in the last step."""
        return self._plant.last_M

    @property
    def last_T(self) -> np.ndarray:
        """(N, 4) motor thrusts [N] that produced the last step's wrench."""
        return self._plant.last_T

    @property
    def eIx(self) -> np.ndarray:
        return self._eI[:, :3].copy()

    @property
    def eIb1(self) -> np.ndarray:
        return self._eI[:, 3].copy()

    @property
    def measured_state(self) -> QuadState:
        """The (noisy, delayed) measurement the current observation was built from (a copy)."""
        return self._plant.measured.copy()

    @property
    def params(self) -> QuadParams:
        """The current per-vehicle plant parameters (a new QuadParams with (N,) / (N, 3) arrays)."""
        return self._plant.params

    def close(self) -> None:
        """Nothing to release (kept for API symmetry with Gymnasium)."""

    def __repr__(self) -> str:
        return (f"QuadVecEnv(framework={self.framework!r}, num_envs={self.num_envs}, "
                f"trajectory={getattr(self.trajectory, 'name', type(self.trajectory).__name__)!r}, mode={self.mode!r})")


class _Pool:
    """Per-episode samples drawn ``block`` at a time by ``draw(block) -> {name: (block, ...) array}``
    and handed out in order, k rows per :meth:`take`."""

    def __init__(self, draw, block: int):
        self._draw, self._block = draw, int(block)
        self._buf: dict | None = None
        self._pos = self._len = 0

    def take(self, k: int) -> dict:
        parts = []
        while k > 0:
            if self._buf is None or self._pos >= self._len:
                self._buf = self._draw(self._block)
                self._pos, self._len = 0, self._block
            m = min(k, self._len - self._pos)
            parts.append({key: a[self._pos:self._pos + m] for key, a in self._buf.items()})
            self._pos += m
            k -= m
        if len(parts) == 1:
            return parts[0]
        return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def _check_seed(seed) -> None:
    if seed is None:
        return
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be None or an integer >= 0, got {seed!r}")


def _vec(a, shape, name) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    try:
        a = np.broadcast_to(a, shape)
    except ValueError:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}") from None
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return a
