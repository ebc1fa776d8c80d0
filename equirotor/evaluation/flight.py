"""Flight tests: fly N vehicles on a named trajectory with any controller and log everything.

The controller is anything with the :class:`equirotor.control.Controller` interface,
``controller(state, ref, dt) -> (f (N,), M (N, 3))`` plus an optional ``reset(n, rng)``: a classical
controller, or a learned policy wrapper that builds its observations (and keeps its integral terms)
from the state and reference it is given. Per step of ``dt``:

    ref_k = trajectory(t_k)                      (evaluated for the whole flight up front)
    f_cmd, M_cmd = controller(state_k, ref_k, dt)
    state_{k+1} = plant.step(f_cmd, M_cmd)       (mixer, clip to [T_min, T_max] unless saturate=False,
                                                  RK4 on SO(3) with a zero-order hold)

through the :class:`~equirotor.dynamics.plant.Plant` the environments fly, with no realism model on
(the controller sees the true state).

with the errors (definitions §3) of state_k against ref_k and the crash test (:mod:`equirotor.evaluation.crash`)
at every sample. From its crash sample on a vehicle is held at its crash state (its commanded wrench
is logged as zero), so a tumbling vehicle can neither diverge nor fill the log with a fall; its crash
time is in ``FlightLog.crash_t``.

:func:`fly_many` flies several trajectories (one vehicle each) as one batch: the flight suite's
tests cost one pass of the loop, as long as the longest of them, instead of one pass each.
"""
from __future__ import annotations

import math

import numpy as np

from ..control import get_controller
from ..dynamics import QuadParams, QuadState
from ..dynamics.plant import Plant
from ..tasks import Reference, get_trajectory, tracking_errors
from ..tasks.base import REF_FIELDS
from .crash import crash_mask
from .flightlog import _TRAILING, FlightLog

# the arrays the closed loop logs, with their trailing shapes: FlightLog's own, less the references
_LOGGED = {k: shape for k, shape in _TRAILING.items() if k not in REF_FIELDS}

__all__ = ["fly", "fly_many", "initial_state"]


def initial_state(ref0: Reference) -> QuadState:
    """At rest at the reference's start point x_d(0), level (b3 = e3), heading along b1d(0).

    b1 is b1d(0) projected on the horizontal plane and normalised, b3 = e3, b2 = b3 x b1.
    """
    b1 = ref0.b1d.copy()
    b1[:, 2] = 0.0
    nb = np.linalg.norm(b1, axis=1)
    if np.any(nb < 1e-9):
        raise ValueError("the reference's initial heading b1d(0) is vertical; no level initial attitude matches it")
    b1 /= nb[:, None]
    n = b1.shape[0]
    b3 = np.tile([0.0, 0.0, 1.0], (n, 1))
    b2 = np.cross(b3, b1)
    R = np.stack([b1, b2, b3], axis=2)
    return QuadState(ref0.x_d.copy(), np.zeros((n, 3)), R, np.zeros((n, 3)))


def _seconds(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number of seconds, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a finite positive number of seconds, got {value!r}")
    return v


def _controller_name(controller) -> str:
    return controller if isinstance(controller, str) else str(getattr(controller, "name", type(controller).__name__))


def _checked_params(params, n: int) -> QuadParams:
    if not isinstance(params, QuadParams):
        raise ValueError(f"params must be a QuadParams, got {type(params).__name__}")
    params.broadcast(n)  # per-vehicle params must match n
    return params


def _headings(psi0, n: int) -> np.ndarray:
    """psi0 [rad], a scalar or one per vehicle, as (n,)."""
    psi = np.asarray(psi0, dtype=np.float64)
    if psi.shape not in ((), (n,)) or not np.isfinite(psi).all():
        raise ValueError(f"psi0 must be a finite scalar or have shape ({n},), got shape {psi.shape}")
    return np.broadcast_to(psi, (n,))


def _meta(controller, traj, duration, dt, saturate, n, seed, params) -> dict:
    return {
        "controller": _controller_name(controller),
        "trajectory": traj.name,
        "trajectory_params": traj.params(),
        "duration": float(duration),
        "dt": float(dt),
        "saturate": bool(saturate),
        "n": n,
        "seed": None if seed is None else int(seed),
        "params": {k: np.asarray(getattr(params, k)).tolist()
                   for k in ("m", "d", "J", "c_tf", "c_tw", "g", "T_min", "drag_lin", "drag_quad")},
    }


def _simulate(ctrl, refs: dict, t: np.ndarray, params: QuadParams, dt: float, saturate: bool, seed, crash_test: bool,
              ends: np.ndarray) -> tuple[dict, np.ndarray]:
    """The closed loop of :func:`fly` over precomputed references ``refs`` ({field: (T, N, 3)}).

    ``ends`` (N,): samples each vehicle flies; from its end on a vehicle is held like a crashed one
    (what it would do after its own flight is not logged, see :func:`fly_many`). Returns the logged
    arrays ({FlightLog field: (T, N, ...)}) and the crash times (N,) [s], NaN without a crash.
    """
    steps, n = t.shape[0], refs["x_d"].shape[1]
    plant = Plant(params, n, dt, saturate=saturate)
    state = plant.reset(initial_state(Reference(**{k: refs[k][0] for k in REF_FIELDS})))
    if hasattr(ctrl, "reset"):
        ctrl.reset(n, rng=np.random.default_rng(seed))

    out = {name: np.empty((steps, n) + trailing) for name, trailing in _LOGGED.items()}
    crash_t = np.full(n, np.nan)
    frozen = np.zeros(n, dtype=bool)  # crashed, or past the end of its own flight
    held = None  # (indices, states) of the frozen vehicles, None while none is
    for k in range(steps):
        out["x"][k], out["v"][k], out["R"][k], out["Omega"][k] = state.x, state.v, state.R, state.Omega
        ref_k = Reference(**{key: refs[key][k] for key in REF_FIELDS})
        err = tracking_errors(state.x, state.v, state.R, state.Omega, ref_k)
        out["ex"][k], out["ev"][k], out["eW"][k], out["eb1"][k] = err.ex, err.ev, err.eW, err.eb1
        new = ~frozen & (ends <= k)  # these flights are over: nothing from here on is theirs
        if crash_test:
            crashing = ~frozen & ~new & crash_mask(err.ex, err.ev, err.eW, state.R)
            crash_t[crashing] = t[k]
            new |= crashing
        if new.any():
            frozen |= new
            down = np.flatnonzero(frozen)
            held = (down, state.take(down))
        f, M = ctrl(state, ref_k, dt)
        f = np.array(f, dtype=np.float64)
        M = np.array(M, dtype=np.float64)
        if f.shape != (n,) or M.shape != (n, 3):
            raise ValueError(f"controller returned f {f.shape}, M {M.shape}; expected ({n},) and ({n}, 3)")
        bad = ~(np.isfinite(f) & np.isfinite(M).all(axis=1))
        if held is not None:
            bad[held[0]] = False  # what a controller makes of a held vehicle does not matter
            f[held[0]], M[held[0]] = 0.0, 0.0
        if bad.any():
            raise FloatingPointError(f"controller returned a non-finite wrench at t = {t[k]:.3f} s (diverged)")
        out["f_cmd"][k], out["M_cmd"][k] = f, M
        state = plant.step(f, M)
        out["f"][k], out["M"][k], out["T"][k] = plant.last_f, plant.last_M, plant.last_T
        if held is not None:
            state.assign(held[0], held[1])
    return out, crash_t


def fly(
    controller,
    trajectory,
    params: QuadParams = QuadParams(),
    duration: float | None = None,
    dt: float = 0.005,
    x0=None,
    saturate: bool = True,
    n: int = 1,
    seed: int | None = None,
    psi0=0.0,
    crash_test: bool = True,
) -> FlightLog:
    """Fly ``n`` vehicles on ``trajectory`` with ``controller`` and return the :class:`FlightLog`.

    Args:
        controller: a registered controller name (:func:`equirotor.control.controller_names`), built
            for ``params``, or a controller object (reset with ``reset(n, rng)`` if it has one).
        trajectory: a registered trajectory name or a :class:`equirotor.tasks.Trajectory`.
        params: vehicle parameters of the simulator (scalar or per-vehicle for n vehicles).
        duration: flight length [s] (> 0); None: the trajectory's natural duration.
        dt: integration and control step [s] (> 0; definitions §2: 0.005, 200 Hz).
        x0: per-vehicle origin of the trajectory [m], (3,) or (n, 3); default the inertial origin.
        saturate: fly what the motors can produce (the default of definitions §2); False applies the commanded wrench.
        n: number of vehicles (>= 1).
        seed: seeds the numpy Generator handed to ``controller.reset(n, rng)`` (stochastic policies);
            the simulator itself is deterministic.
        psi0: initial heading about e3 [rad], scalar or (n,).
        crash_test: apply the crash rule and hold crashed vehicles (default); False flies every
            vehicle to the end whatever happens (``crash_t`` is then still filled from the log).

    The vehicles start at rest, level, at the trajectory's start point x_d(0) with the heading b1d(0)
    (:func:`initial_state`). The log holds int(round(duration / dt)) samples at t = k dt.
    """
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"number of vehicles n must be a positive integer, got {n!r}")
    n = int(n)
    dt = _seconds("dt", dt)
    params = _checked_params(params, n)
    traj = get_trajectory(trajectory)
    ctrl = get_controller(controller, params)
    if duration is None:
        duration = traj.duration
        if duration is None:
            raise ValueError(f"trajectory {traj.name!r} has no natural duration; pass duration")
    duration = _seconds("duration", duration)
    steps = int(round(duration / dt))
    if steps < 1:
        raise ValueError(f"duration {duration} s is shorter than one step of dt = {dt} s")
    origin = np.zeros((n, 3)) if x0 is None else np.asarray(x0, dtype=np.float64)
    if origin.shape == (3,):
        origin = np.tile(origin, (n, 1))
    if origin.shape != (n, 3) or not np.isfinite(origin).all():
        raise ValueError(f"x0 must be finite with shape (3,) or ({n}, 3), got shape {origin.shape}")
    psi = _headings(psi0, n)

    t = np.arange(steps) * dt
    ref_flat = traj(np.repeat(t, n), np.tile(origin, (steps, 1)), np.tile(psi, steps))
    refs = {k: getattr(ref_flat, k).reshape(steps, n, 3) for k in REF_FIELDS}
    arrays, crash_t = _simulate(ctrl, refs, t, params, dt, saturate, seed, crash_test, np.full(n, steps))

    meta = _meta(controller, traj, duration, dt, saturate, n, seed, params)
    return FlightLog(t=t, x_d=refs["x_d"], v_d=refs["v_d"], b1d=refs["b1d"], meta=meta,
                     crash_t=crash_t if crash_test else None, **arrays)


def fly_many(
    controller,
    trajectories,
    psi0=0.0,
    params: QuadParams = QuadParams(),
    dt: float = 0.005,
    saturate: bool = True,
    seed: int | None = None,
    crash_test: bool = True,
) -> list[FlightLog]:
    """Fly one vehicle on each of several trajectories, all at once, and return one log per flight.

    The same flights as ``[fly(controller, tr, psi0=p, ...) for tr, p in zip(trajectories, psi0)]``
    (each at the trajectory's natural duration, from its own start point), simulated as one batch of
    vehicles so that the per-step cost of the controller and the plant is paid once, not once per
    flight. A flight that ends before the longest one is held from its end on, as a crashed vehicle
    is, and its log stops at its own duration. The results equal the one-at-a-time flights up to the
    rounding of a batched controller (a network's matrix products over N rows instead of one).

    Args:
        controller: a registered controller name or a controller object (see :func:`fly`); one
            instance flies every vehicle (its per-vehicle state, e.g. integrals, is kept per row).
        trajectories: registered names or :class:`equirotor.tasks.Trajectory` objects (at least one),
            each with a natural duration.
        psi0: initial heading about e3 [rad], a scalar or one per trajectory.
        params, dt, saturate, seed, crash_test: as :func:`fly` (``params`` scalar: one nominal vehicle).
    """
    trajs = [get_trajectory(tr) for tr in trajectories]
    if not trajs:
        raise ValueError("fly_many needs at least one trajectory")
    n = len(trajs)
    dt = _seconds("dt", dt)
    params = _checked_params(params, n)
    psi = _headings(psi0, n)
    durations = []
    for tr in trajs:
        if tr.duration is None:
            raise ValueError(f"trajectory {tr.name!r} has no natural duration; fly it with fly(..., duration=)")
        durations.append(_seconds(f"duration of {tr.name!r}", tr.duration))
    ends = np.array([int(round(d / dt)) for d in durations])
    if (ends < 1).any():
        raise ValueError(f"a duration in {durations} s is shorter than one step of dt = {dt} s")
    steps = int(ends.max())
    t = np.arange(steps) * dt
    per = [tr(t, np.zeros((steps, 3)), np.full(steps, p)) for tr, p in zip(trajs, psi)]
    refs = {k: np.stack([getattr(r, k) for r in per], axis=1) for k in REF_FIELDS}
    ctrl = get_controller(controller, params)
    arrays, crash_t = _simulate(ctrl, refs, t, params, dt, saturate, seed, crash_test, ends)
    logged = {**arrays, **{k: refs[k] for k in ("x_d", "v_d", "b1d")}}
    logs = []
    for i, (tr, end) in enumerate(zip(trajs, ends)):
        logs.append(FlightLog(t=t[:end], meta=_meta(controller, tr, durations[i], dt, saturate, 1, seed, params),
                              crash_t=crash_t[i:i + 1] if crash_test else None,
                              **{name: a[:end, i:i + 1] for name, a in logged.items()}))
    return logs
