"""Named trajectories: "stabilise" (the training command, definitions §6) and the flight tests
"hover", "takeoff", "landing", "circle" and "figure8" (definitions §8).

Every trajectory is a batched, analytic function of time: positions relative to the per-vehicle
origin (inertial frame, e3 down, so "up" is -z), with exact derivatives up to snap for x_d and up to
the second derivative for the heading b1d = (cos psi, sin psi, 0), psi = psi0 + yaw_rate t.

``figure8`` is the curve the paper's authors fly (their generator's exponential ramp, altitude swing
and ramped heading rate; :class:`Figure8`); the other tests start smoothly. Smooth starts use the C^4 smoothstep of degree nine,
    s(u) = 126 u^5 - 420 u^6 + 540 u^7 - 315 u^8 + 70 u^9,   u = clip(t / T_ramp, 0, 1),
whose first four derivatives vanish at u = 0 and u = 1. A shape multiplied by s (amplitude ramp) or
an offset scaled by s (altitude change) therefore starts from rest with zero acceleration, jerk and
snap, and joins the steady motion with continuous derivatives up to snap, so the reference derivatives
a geometric controller feeds forward stay consistent everywhere.

Parameters: :data:`PARAMETERS` is the one table of every trajectory's shape parameters (name, default,
unit, allowed range); the constructors, :func:`equirotor.tasks.get_trajectory` and the command line's
``--param KEY=VALUE`` (:func:`parse_trajectory_params`) all check against it. SI units throughout:

=========  ===============  =======================================  ==========================
trajectory parameter         range                                    default
=========  ===============  =======================================  ==========================
stabilise  (none)
hover      yaw_rate         [-2 pi, 2 pi] rad/s                      20 deg/s = 0.349 rad/s
           duration         (0, 3600] s                              10 s
takeoff,   height           (0, 50] m                                1 m
landing    rise_time        (0, 600] s                               3 s
           hold_time        [0, 600] s                               2 s
           yaw_rate         [-2 pi, 2 pi] rad/s                      0
circle     radius           (0, 50] m                                1 m
           period           (0, 600] s                               6 s
           altitude         [0, 50] m                                0.6 m
           ramp_time        (0, 600] s                               3 s
           laps             (0, 100]                                 3
           yaw_rate         [-2 pi, 2 pi] rad/s                      0
figure8    ax, ay           (0, 50] m                                1 m, 1.5 m
           period           (0, 600] s                               9 s
           laps             (0, 100]                                 3
           ramp             {exp, smoothstep}                        exp
           ramp_time        (0, 600] s                               9 s
           altitude_profile {swing, climb}                           swing
           altitude         [-50, 50] m                              -0.6 m (below the start)
           yaw_rate         [-2 pi, 2 pi] rad/s                      20 deg/s = 0.349 rad/s
           clock_lead       [0, 1] s                                 0
=========  ===============  =======================================  ==========================

The ranges bound what is a well-defined command, not what a vehicle can fly: a 0.5 s lap of a 3 m
circle is accepted (and crashes any controller), which is what a flight test should be able to show.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import Reference, Trajectory, get_trajectory, register_trajectory

__all__ = [
    "Stabilise", "Hover", "Takeoff", "Landing", "Circle", "Figure8", "smoothstep_jet", "exp_ramp_jet", "DEFAULT_YAW_RATE",
    "TrajectoryParam", "PARAMETERS", "parameter_table", "describe_parameters", "parse_trajectory_params",
]

DEFAULT_YAW_RATE = math.radians(20.0)
"""Heading rate of the paper's flight tests, 20 deg/s, in rad/s."""

# s(u) coefficients, highest power first (np.polyval order).
_SMOOTH9 = np.array([70.0, -315.0, 540.0, -420.0, 126.0, 0.0, 0.0, 0.0, 0.0, 0.0])
_SMOOTH9_DERIVS = [_SMOOTH9] + [np.polyder(_SMOOTH9, k) for k in range(1, 5)]
_ORDER = 5  # value plus derivatives 1..4 (velocity .. snap)


def smoothstep_jet(t, ramp_time: float) -> np.ndarray:
    """The C^4 smoothstep s(t / ramp_time) and its time derivatives 1..4.

    Args:
        t: times [s], shape (N,).
        ramp_time: length of the transition [s], > 0.

    Returns:
        (5, N) array: s, ds/dt [1/s], ..., d^4 s/dt^4 [1/s^4]; s = 0 for t <= 0 and 1 for t >= ramp_time.
    """
    u = np.clip(t / ramp_time, 0.0, 1.0)
    inside = (t > 0.0) & (t < ramp_time)
    out = np.empty((_ORDER,) + np.shape(t))
    out[0] = np.polyval(_SMOOTH9, u)
    for k in range(1, _ORDER):
        # outside the transition the derivatives are exactly zero (the polynomial's are only to round-off)
        out[k] = np.where(inside, np.polyval(_SMOOTH9_DERIVS[k], u) / ramp_time**k, 0.0)
    return out


def _leibniz(a: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Derivatives 0..4 of the product of a scalar jet a (5, N) and a vector jet p (5, N, 3)."""
    out = np.zeros_like(p)
    for k in range(_ORDER):
        for i in range(k + 1):
            out[k] += math.comb(k, i) * a[i][:, None] * p[k - i]
    return out


def _sinusoid_jet(amplitude: float, omega: float, t: np.ndarray, cosine: bool) -> np.ndarray:
    """Derivatives 0..4 of amplitude * sin(omega t) (or cos), shape (5, N).

    d^k/dt^k sin(w t) = w^k sin(w t + k pi/2), likewise for cos.
    """
    f = np.cos if cosine else np.sin
    return np.stack([amplitude * omega**k * f(omega * t + k * math.pi / 2.0) for k in range(_ORDER)])


def _altitude_jet(altitude: float, climb_time: float, t: np.ndarray) -> np.ndarray:
    """Jet (5, N, 3) of the offset (0, 0, -altitude s(t / climb_time)): a smooth climb (up is -z)."""
    jet = np.zeros((_ORDER, t.shape[0], 3))
    if altitude != 0.0:
        jet[:, :, 2] = -altitude * smoothstep_jet(t, climb_time)
    return jet


def _heading(psi, rate, acc=0.0):
    """b1d = (cos psi, sin psi, 0) with psi' = rate, psi'' = acc, and its derivatives."""
    c, s = np.cos(psi), np.sin(psi)
    z = np.zeros_like(psi)
    b1d = np.stack([c, s, z], axis=1)
    b1d_dot = np.stack([-s * rate, c * rate, z], axis=1)
    b1d_ddot = np.stack([-c * rate**2 - s * acc, -s * rate**2 + c * acc, z], axis=1)
    return b1d, b1d_dot, b1d_ddot


def _reference(origin, jet, psi, yaw_rate) -> Reference:
    b1d, b1d_dot, b1d_ddot = _heading(psi, yaw_rate)
    return Reference(origin + jet[0], jet[1], jet[2], jet[3], jet[4], b1d, b1d_dot, b1d_ddot)


@dataclass(frozen=True)
class TrajectoryParam:
    """One shape parameter of a trajectory: its allowed range [low, high] (low excluded when
    ``low_open``), default and SI unit ("" for a pure number such as laps). A parameter with
    ``choices`` is a word instead (e.g. a ramp shape): its value is one of them and the range is unused."""

    name: str
    default: float | str
    unit: str
    low: float = 0.0
    high: float = 0.0
    low_open: bool = False
    choices: tuple = ()

    def range_text(self) -> str:
        if self.choices:
            return "{" + ", ".join(self.choices) + "}"
        unit = f" {self.unit}" if self.unit else ""
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]{unit}"

    def check(self, value, trajectory: str = ""):
        """``value`` as a float inside the range (a word among ``choices``); ValueError naming the
        parameter and its range."""
        where = f"trajectory {trajectory!r} parameter {self.name}" if trajectory else f"trajectory parameter {self.name}"
        if self.choices:
            word = value.strip() if isinstance(value, str) else value
            if word not in self.choices:
                raise ValueError(f"{where} must be one of {self.range_text()}, got {value!r}")
            return word
        try:
            if isinstance(value, bool):
                raise TypeError
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{where} must be a number in {self.range_text()}, got {value!r}") from None
        inside = (v > self.low if self.low_open else v >= self.low) and v <= self.high
        if not (math.isfinite(v) and inside):
            raise ValueError(f"{where} must be in {self.range_text()}, got {v:g}")
        return v


_TWO_PI = 2.0 * math.pi


def _yaw_rate(default: float) -> TrajectoryParam:
    # one turn per second either way; faster is beyond any quadrotor's yaw authority
    return TrajectoryParam("yaw_rate", default, "rad/s", -_TWO_PI, _TWO_PI)


_LENGTH, _TIME = 50.0, 600.0  # [m], [s]: generous limits that still catch unit slips (cm, ms)
_ALTITUDE = TrajectoryParam("altitude", 0.6, "m", 0.0, _LENGTH)
_RAMP = TrajectoryParam("ramp_time", 3.0, "s", 0.0, _TIME, low_open=True)
_LAPS = TrajectoryParam("laps", 3.0, "", 0.0, 100.0, low_open=True)
_CLIMB = (
    TrajectoryParam("height", 1.0, "m", 0.0, _LENGTH, low_open=True),
    TrajectoryParam("rise_time", 3.0, "s", 0.0, _TIME, low_open=True),
    TrajectoryParam("hold_time", 2.0, "s", 0.0, _TIME),
    _yaw_rate(0.0),
)

PARAMETERS: dict = {
    "stabilise": (),
    "hover": (_yaw_rate(DEFAULT_YAW_RATE), TrajectoryParam("duration", 10.0, "s", 0.0, 3600.0, low_open=True)),
    "takeoff": _CLIMB,
    "landing": _CLIMB,
    "circle": (
        TrajectoryParam("radius", 1.0, "m", 0.0, _LENGTH, low_open=True),
        TrajectoryParam("period", 6.0, "s", 0.0, _TIME, low_open=True),
        _ALTITUDE, _RAMP, _LAPS, _yaw_rate(0.0),
    ),
    "figure8": (
        TrajectoryParam("ax", 1.0, "m", 0.0, _LENGTH, low_open=True),
        TrajectoryParam("ay", 1.5, "m", 0.0, _LENGTH, low_open=True),
        TrajectoryParam("period", 9.0, "s", 0.0, _TIME, low_open=True),
        TrajectoryParam("laps", 3.0, "", 0.0, 100.0, low_open=True),
        TrajectoryParam("ramp", "exp", "", choices=("exp", "smoothstep")),
        TrajectoryParam("ramp_time", 9.0, "s", 0.0, _TIME, low_open=True),
        TrajectoryParam("altitude_profile", "swing", "", choices=("swing", "climb")),
        TrajectoryParam("altitude", -0.6, "m", -_LENGTH, _LENGTH),
        _yaw_rate(DEFAULT_YAW_RATE),
        TrajectoryParam("clock_lead", 0.0, "s", 0.0, 1.0),
    ),
}
"""{trajectory name: its shape parameters (:class:`TrajectoryParam`), in signature order}."""


def parameter_table(name: str) -> tuple:
    """The :class:`TrajectoryParam` s of the named trajectory (ValueError naming the registered ones)."""
    if name in PARAMETERS:
        return PARAMETERS[name]
    return tuple(get_trajectory(name).PARAMS)  # registered elsewhere: its class declares its own


def describe_parameters(name: str) -> str:
    """One line listing the trajectory's parameters with unit, range and default, for error messages."""
    table = parameter_table(name)
    if not table:
        return "none"
    return ", ".join(f"{p.name} in {p.range_text()} (default {p.default:g})" if not p.choices
                     else f"{p.name} in {p.range_text()} (default {p.default})" for p in table)


def _unknown(name: str, keys) -> ValueError:
    return ValueError(f"trajectory {name!r} has no parameter(s) {sorted(keys)}; allowed: {describe_parameters(name)}")


def parse_trajectory_params(name: str, pairs) -> dict:
    """Validated parameters {key: float} of trajectory ``name`` from ``pairs`` ({key: value} or
    [(key, value)], values numbers or strings such as "1.5"), e.g. from ``--param radius=1.5``.

    Raises ValueError naming an unknown key (with the allowed ones), a key given twice, or a value that
    is not a number inside the key's range.
    """
    items = list(pairs.items()) if hasattr(pairs, "items") else list(pairs)
    table = {p.name: p for p in parameter_table(name)}
    unknown = [k for k, _ in items if k not in table]
    if unknown:
        raise _unknown(name, unknown)
    keys = [k for k, _ in items]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ValueError(f"trajectory {name!r} parameter(s) {twice} given more than once")
    out = {}
    for k, v in items:
        if isinstance(v, str):
            v = v.strip()
        out[k] = table[k].check(v, name)
    return out


def _assign(traj, **values) -> None:
    """Set ``traj``'s shape parameters, each checked against its row of :data:`PARAMETERS`."""
    table = {p.name: p for p in PARAMETERS[traj.name]}
    for k, v in values.items():
        setattr(traj, k, table[k].check(v, traj.name))


class Stabilise(Trajectory):
    """Hold position at the origin anchor with a fixed heading psi0 (definitions §6: x_d = v_d = 0)."""

    name = "stabilise"
    duration = 5.0
    time_invariant = True

    def reference(self, t, origin, psi0):
        n = t.shape[0]
        z = np.zeros((n, 3))
        b1d, b1d_dot, b1d_ddot = _heading(np.asarray(psi0, float).copy(), 0.0)
        return Reference(origin.copy(), z, z.copy(), z.copy(), z.copy(), b1d, b1d_dot, b1d_ddot)


class Hover(Trajectory):
    """Hold the origin while turning the heading at a constant rate.

    Args:
        yaw_rate: heading rate [rad/s], in [-2 pi, 2 pi] (default 20 deg/s); psi = psi0 + yaw_rate t.
        duration: flight-test length [s], in (0, 3600] (default 10).
    """

    name = "hover"

    def __init__(self, yaw_rate: float = DEFAULT_YAW_RATE, duration: float = 10.0):
        _assign(self, yaw_rate=yaw_rate, duration=duration)

    def reference(self, t, origin, psi0):
        jet = np.zeros((_ORDER, t.shape[0], 3))
        return _reference(origin, jet, psi0 + self.yaw_rate * t, self.yaw_rate)


class Takeoff(Trajectory):
    """Rise smoothly from the origin to ``height`` above it, then hold.

    x_d = origin + (0, 0, -height s(t / rise_time)) with the C^4 smoothstep s (module docstring).

    Args:
        height: climb [m], in (0, 50] (default 1.0); up is -z.
        rise_time: duration of the climb [s], in (0, 600] (default 3.0); peak climb rate is
            2.46 height / rise_time.
        hold_time: time held at the top [s], in [0, 600] (default 2.0); duration = rise_time + hold_time.
        yaw_rate: heading rate [rad/s], in [-2 pi, 2 pi] (default 0).
    """

    name = "takeoff"
    _sign = -1.0  # up is -z

    def __init__(self, height: float = 1.0, rise_time: float = 3.0, hold_time: float = 2.0, yaw_rate: float = 0.0):
        _assign(self, height=height, rise_time=rise_time, hold_time=hold_time, yaw_rate=yaw_rate)
        self.duration = self.rise_time + self.hold_time

    def reference(self, t, origin, psi0):
        jet = np.zeros((_ORDER, t.shape[0], 3))
        jet[:, :, 2] = self._sign * self.height * smoothstep_jet(t, self.rise_time)
        return _reference(origin, jet, psi0 + self.yaw_rate * t, self.yaw_rate)


class Landing(Takeoff):
    """The reverse of :class:`Takeoff`: from the origin descend ``height`` (to the ground level, +z) and hold.

    x_d = origin + (0, 0, +height s(t / rise_time)); same parameters as :class:`Takeoff`, with
    ``rise_time`` the duration of the descent.
    """

    name = "landing"
    _sign = +1.0


class Circle(Trajectory):
    """Horizontal circle about the start point at a constant altitude above it.

    x_d = origin + A(t) r (cos(w t), sin(w t), 0) + (0, 0, -altitude s(t / ramp_time)), w = 2 pi / period,
    A(t) = s(t / ramp_time): the radius is ramped in with the C^4 smoothstep (so the vehicle spirals out
    from the start while it climbs), then ``laps`` full-radius laps follow.

    Args:
        radius: r [m], in (0, 50] (default 1.0).
        period: time per lap [s], in (0, 600] (default 6.0).
        altitude: height above the start [m], in [0, 50] (default 0.6).
        ramp_time: length of the radius ramp and the climb [s], in (0, 600] (default 3.0).
        laps: full-radius laps after the ramp, in (0, 100] (default 3); duration = ramp_time + laps period.
        yaw_rate: heading rate [rad/s], in [-2 pi, 2 pi] (default 0).
    """

    name = "circle"

    def __init__(self, radius: float = 1.0, period: float = 6.0, altitude: float = 0.6, ramp_time: float = 3.0,
                 laps: float = 3.0, yaw_rate: float = 0.0):
        _assign(self, radius=radius, period=period, altitude=altitude, ramp_time=ramp_time, laps=laps,
                yaw_rate=yaw_rate)
        self.duration = self.ramp_time + self.laps * self.period

    def reference(self, t, origin, psi0):
        w = 2.0 * math.pi / self.period
        shape = np.zeros((_ORDER, t.shape[0], 3))
        shape[:, :, 0] = _sinusoid_jet(self.radius, w, t, cosine=True)
        shape[:, :, 1] = _sinusoid_jet(self.radius, w, t, cosine=False)
        jet = _leibniz(smoothstep_jet(t, self.ramp_time), shape) + _altitude_jet(self.altitude, self.ramp_time, t)
        return _reference(origin, jet, psi0 + self.yaw_rate * t, self.yaw_rate)


def exp_ramp_jet(t, ramp_time: float) -> np.ndarray:
    """The authors' exponential ramp E(t) = 1 - exp(-t ln(100) / ramp_time) (0 for t <= 0; 0.99 at
    t = ramp_time) and its time derivatives 1..4, shape (5, N). E is continuous at t = 0 but its
    derivative jumps there (to ln(100) / ramp_time [1/s]), as in the authors' generator."""
    lam = math.log(100.0) / ramp_time
    on = t > 0.0
    decay = np.where(on, np.exp(-lam * np.where(on, t, 0.0)), 1.0)
    out = np.empty((_ORDER,) + np.shape(t))
    out[0] = np.where(on, 1.0 - decay, 0.0)
    for k in range(1, _ORDER):
        out[k] = np.where(on, -((-lam) ** k) * decay, 0.0)  # d^k/dt^k (1 - e^{-lam t}) = -(-lam)^k e^{-lam t}
    return out


def _swing_jet(altitude: float, omega: float, t: np.ndarray) -> np.ndarray:
    """Jet (5, N, 3) of (0, 0, -(altitude / 2)(1 - cos(omega t))) for t > 0, zero before: the height
    above the start swings to ``altitude`` at mid-lap and back once a lap (up is -z)."""
    jet = np.zeros((_ORDER, t.shape[0], 3))
    if altitude != 0.0:
        on = t > 0.0
        c = _sinusoid_jet(1.0, omega, np.where(on, t, 0.0), cosine=True)
        c[0] -= 1.0  # cos - 1
        jet[:, :, 2] = np.where(on, 0.5 * altitude * c, 0.0)
    return jet


class Figure8(Trajectory):
    """The paper's figure-eight (Lissajous) flight test, as the paper's authors fly it (definitions §8).

    With w = 2 pi / period and the ramp A(t) (``ramp``):

        x_d = origin + A(t) (ax sin(2 w t), ay (cos(w t) - 1), 0) + (0, 0, z(t))       (e3 down)
        psi = psi0 + yaw_rate t A(t)        (ramp "exp"; with "smoothstep": psi0 + yaw_rate t)

    * ``ramp="exp"`` (default, the authors' generator): A(t) = 1 - exp(-t ln(100) / ramp_time), 99 %
      after ``ramp_time`` (default one lap, 9 s); the heading rate ramps in with it; duration =
      laps period (27 s).
    * ``ramp="smoothstep"``: A(t) the C^4 smoothstep over ``ramp_time`` (module docstring); the heading
      turns at ``yaw_rate`` from t = 0; duration = ramp_time + laps period.
    * ``altitude_profile="swing"`` (default, the authors'): z(t) = -(altitude / 2)(1 - cos(w t)), a
      height ``altitude`` above the start at mid-lap and back at the end of each lap, from t = 0 without
      a ramp. The default altitude = -0.6 m is how the authors' code flies it: 0.6 m *below* the start
      (their comment intends a climb; ``altitude=0.6`` gives it).
    * ``altitude_profile="climb"``: z(t) = -altitude s(t / ramp_time) with the smoothstep s: a climb to
      ``altitude`` above the start during the ramp, then held.

    equirotor's curve before (a 3 s C^4 ramp, a 0.6 m climb, 30 s) is ``ramp=smoothstep ramp_time=3
    altitude_profile=climb altitude=0.6``.

    ``clock_lead`` evaluates the whole curve that much later, x_d(t) = curve(t + clock_lead): the
    authors' generator advances its clock before it computes, so the state at t_k is scored against
    the curve at t_k + 5 ms. The default 0 scores each state against the curve at its own time
    (definitions §8 says what that changes).

    Args:
        ax: amplitude along e1 [m], in (0, 50] (default 1.0).
        ay: amplitude along e2 [m], in (0, 50] (default 1.5).
        period: time per lap, 2 pi / w [s], in (0, 600] (default 9.0).
        laps: laps flown, in (0, 100] (default 3).
        ramp: amplitude ramp, "exp" or "smoothstep" (default "exp").
        ramp_time: 99 % time of the "exp" ramp, or length of the "smoothstep" ramp and climb [s], in
            (0, 600] (default 9.0).
        altitude_profile: "swing" or "climb" (default "swing").
        altitude: height above the start [m] at mid-lap ("swing") or after the ramp ("climb"), in
            [-50, 50]; negative is below (default -0.6).
        yaw_rate: heading rate [rad/s], in [-2 pi, 2 pi] (default 20 deg/s).
        clock_lead: time by which the curve runs ahead [s], in [0, 1] (default 0).
    """

    name = "figure8"

    def __init__(self, ax: float = 1.0, ay: float = 1.5, period: float = 9.0, laps: float = 3.0, ramp: str = "exp",
                 ramp_time: float = 9.0, altitude_profile: str = "swing", altitude: float = -0.6,
                 yaw_rate: float = DEFAULT_YAW_RATE, clock_lead: float = 0.0):
        _assign(self, ax=ax, ay=ay, period=period, laps=laps, ramp=ramp, ramp_time=ramp_time,
                altitude_profile=altitude_profile, altitude=altitude, yaw_rate=yaw_rate, clock_lead=clock_lead)
        self.duration = self.laps * self.period + (self.ramp_time if self.ramp == "smoothstep" else 0.0)

    def reference(self, t, origin, psi0):
        t = t + self.clock_lead
        w = 2.0 * math.pi / self.period
        shape = np.zeros((_ORDER, t.shape[0], 3))
        shape[:, :, 0] = _sinusoid_jet(self.ax, 2.0 * w, t, cosine=False)
        shape[:, :, 1] = _sinusoid_jet(self.ay, w, t, cosine=True)
        shape[0, :, 1] -= self.ay
        exp = self.ramp == "exp"
        amp = exp_ramp_jet(t, self.ramp_time) if exp else smoothstep_jet(t, self.ramp_time)
        if self.altitude_profile == "swing":
            z = _swing_jet(self.altitude, w, t)
        else:
            z = _altitude_jet(self.altitude, self.ramp_time, t)
        jet = _leibniz(amp, shape) + z
        if not exp:
            return _reference(origin, jet, psi0 + self.yaw_rate * t, self.yaw_rate)
        # psi = psi0 + r t A(t): psi' = r (A + t A'), psi'' = r (2 A' + t A'')
        r = self.yaw_rate
        b1d, b1d_dot, b1d_ddot = _heading(psi0 + r * t * amp[0], r * (amp[0] + t * amp[1]), r * (2.0 * amp[1] + t * amp[2]))
        return Reference(origin + jet[0], jet[1], jet[2], jet[3], jet[4], b1d, b1d_dot, b1d_ddot)


def _factory(cls):
    """Factory that rejects unknown parameter names with a ValueError listing the allowed ones."""
    allowed = {p.name for p in PARAMETERS[cls.name]}

    def make(**kwargs) -> Trajectory:
        unknown = set(kwargs) - allowed
        if unknown:
            raise _unknown(cls.name, unknown)
        return cls(**kwargs)

    make.__doc__ = cls.__doc__
    return make


for _cls in (Stabilise, Hover, Takeoff, Landing, Circle, Figure8):
    _cls.PARAMS = PARAMETERS[_cls.name]
    register_trajectory(_cls.name, _factory(_cls))
