import inspect
import math

import numpy as np
import pytest

from equirotor.tasks import Reference, get_trajectory, trajectory_names
from equirotor.tasks import trajectories as TR
from equirotor.tasks.trajectories import DEFAULT_YAW_RATE, smoothstep_jet

FLIGHT_TESTS = ("hover", "takeoff", "landing", "circle", "figure8")
ALL = ("stabilise",) + FLIGHT_TESTS
# (value field, its analytic derivative field)
CHAIN = (("x_d", "v_d"), ("v_d", "a_d"), ("a_d", "j_d"), ("j_d", "s_d"), ("b1d", "b1d_dot"), ("b1d_dot", "b1d_ddot"))


def _fd_check(traj, t, origin, psi0, h=1e-4):
    ref = traj(t, origin, psi0)
    plus, minus = traj(t + h, origin, psi0), traj(t - h, origin, psi0)
    for val, der in CHAIN:
        fd = (getattr(plus, val) - getattr(minus, val)) / (2 * h)
        an = getattr(ref, der)
        scale = 1.0 + np.abs(an).max()
        np.testing.assert_allclose(an, fd, rtol=0, atol=2e-6 * scale, err_msg=f"{traj.name}: {der} vs d/dt {val}")


def test_all_registered():
    assert set(ALL) <= set(trajectory_names())


@pytest.mark.parametrize("name", ALL)
def test_analytic_derivatives_match_finite_differences(name, rng):
    traj = get_trajectory(name)
    n = 64
    # random times over the whole flight, before its start and after its end
    t = rng.uniform(-1.0, traj.duration + 1.0, n)
    origin = rng.normal(size=(n, 3))
    psi0 = rng.uniform(-np.pi, np.pi, n)
    _fd_check(traj, t, origin, psi0)


# equirotor's figure-eight before the authors' curve, still reachable by its parameters
SMOOTH_FIGURE8 = {"ramp": "smoothstep", "ramp_time": 3.0, "altitude_profile": "climb", "altitude": 0.6}


@pytest.mark.parametrize("name", ["takeoff", "landing", "circle", "figure8"])
def test_derivatives_continuous_across_the_ramp_ends(name):
    traj = get_trajectory(name, **(SMOOTH_FIGURE8 if name == "figure8" else {}))
    t_end = traj.rise_time if name in ("takeoff", "landing") else traj.ramp_time
    for tb in (0.0, t_end):
        before, after = traj(np.array([tb - 1e-9])), traj(np.array([tb + 1e-9]))
        for f in ("x_d", "v_d", "a_d", "j_d", "s_d"):
            np.testing.assert_allclose(getattr(before, f), getattr(after, f), atol=1e-6, err_msg=f"{name} {f} at {tb}")
        # and the finite-difference check holds on either side of the junction
        _fd_check(traj, np.array([tb - 3e-3, tb + 3e-3]), np.zeros((2, 3)), np.zeros(2))


@pytest.mark.parametrize("name", ALL)
def test_shapes_origin_and_heading_for_n_vehicles(name, rng):
    traj = get_trajectory(name)
    n = 5
    t = rng.uniform(0.0, traj.duration, n)
    origin = rng.normal(size=(n, 3))
    psi0 = rng.uniform(-np.pi, np.pi, n)
    ref = traj(t, origin, psi0)
    assert isinstance(ref, Reference)
    for f in ref.__dataclass_fields__:
        assert getattr(ref, f).shape == (n, 3), f
        assert np.isfinite(getattr(ref, f)).all()
    np.testing.assert_allclose(np.linalg.norm(ref.b1d, axis=1), 1.0)
    np.testing.assert_allclose(ref.b1d[:, 2], 0.0)
    # positions are relative to each vehicle's origin: shifting the origin shifts x_d only
    shifted = traj(t, origin + 1.0, psi0)
    np.testing.assert_allclose(shifted.x_d, ref.x_d + 1.0)
    np.testing.assert_allclose(shifted.v_d, ref.v_d)
    # the heading is psi0 + rate t (the authors' figure-eight ramps the rate in: psi0 + rate t E(t))
    rate = getattr(traj, "yaw_rate", 0.0)
    psi = psi0 + rate * t * (1.0 - np.exp(-t * math.log(100.0) / 9.0) if name == "figure8" else 1.0)
    np.testing.assert_allclose(ref.b1d[:, :2], np.stack([np.cos(psi), np.sin(psi)], axis=1), atol=1e-12)


@pytest.mark.parametrize("name", FLIGHT_TESTS)
def test_starts_at_rest_at_the_origin(name):
    traj = get_trajectory(name)
    origin = np.array([[0.3, -0.2, -1.0]])
    ref = traj(np.zeros(1), origin, np.array([0.7]))
    np.testing.assert_allclose(ref.x_d, origin, atol=1e-15)
    # the authors' figure-eight starts at rest but not with zero acceleration (its ramp's slope jumps at 0)
    for f in ("v_d",) if name == "figure8" else ("v_d", "a_d", "j_d", "s_d"):
        np.testing.assert_allclose(getattr(ref, f), 0.0, atol=1e-15, err_msg=f)
    np.testing.assert_allclose(ref.b1d, [[math.cos(0.7), math.sin(0.7), 0.0]])


def test_figure8_is_the_authors_curve():
    """The closed form of definitions §8 at sample times: 3 laps of 9 s, the exponential ramp
    E(t) = 1 - exp(-t ln(100) / 9 s), the altitude swing 0.6 m below the start at mid-lap (e3 down), the
    heading psi0 + 20 deg/s t E(t)."""
    traj = get_trajectory("figure8")
    assert traj.duration == pytest.approx(27.0)
    assert traj.yaw_rate == pytest.approx(math.radians(20.0)) == DEFAULT_YAW_RATE
    w = 2 * math.pi / 9.0
    t = np.linspace(0.0, 27.0, 541)
    E = 1.0 - np.exp(-t * math.log(100.0) / 9.0)
    ref = traj(t, np.zeros((t.size, 3)), np.full(t.size, 0.4))
    expect = np.stack([np.sin(2 * w * t) * E, 1.5 * (np.cos(w * t) - 1.0) * E, 0.3 * (1.0 - np.cos(w * t))], axis=1)
    np.testing.assert_allclose(ref.x_d, expect, atol=1e-12)
    psi = 0.4 + math.radians(20.0) * t * E
    np.testing.assert_allclose(ref.b1d, np.stack([np.cos(psi), np.sin(psi), 0 * t], axis=1), atol=1e-12)
    # v_d is the analytic derivative: x1' = 2 w cos(2wt) E + sin(2wt) E'
    dE = math.log(100.0) / 9.0 * np.exp(-t * math.log(100.0) / 9.0)
    np.testing.assert_allclose(ref.v_d[:, 0], 2 * w * np.cos(2 * w * t) * E + np.sin(2 * w * t) * dE, atol=1e-12)
    # 0.6 m below the start at every mid-lap, back over the start point at the end of every lap
    mid = traj(np.array([4.5, 13.5, 22.5])).x_d
    np.testing.assert_allclose(mid[:, 2], 0.6, atol=1e-12)
    np.testing.assert_allclose(traj(np.array([9.0, 18.0, 27.0])).x_d, 0.0, atol=1e-12)
    # gentler than the curve before: peak |a_d| 2.02 m/s^2 (the smoothstep curve: 3.06)
    fine = np.linspace(0.0, 27.0, 5401)
    assert np.linalg.norm(traj(fine).a_d, axis=1).max() == pytest.approx(2.0208, abs=1e-3)
    old = get_trajectory("figure8", **SMOOTH_FIGURE8)
    assert np.linalg.norm(old(np.linspace(0, 30, 6001)).a_d, axis=1).max() == pytest.approx(3.0606, abs=1e-3)


def test_figure8_parameters_give_the_curve_before_and_the_climb():
    old = get_trajectory("figure8", **SMOOTH_FIGURE8)
    assert old.duration == pytest.approx(30.0)  # 3 s ramp + 3 laps of 9 s
    w = 2 * math.pi / 9.0
    t = np.linspace(3.0, 30.0, 301)
    ref = old(t)
    expect = np.stack([np.sin(2 * w * t), 1.5 * (np.cos(w * t) - 1.0), np.full_like(t, -0.6)], axis=1)
    np.testing.assert_allclose(ref.x_d, expect, atol=1e-12)
    np.testing.assert_allclose(ref.s_d[:, 1], 1.5 * w**4 * np.cos(w * t), atol=1e-12)
    # the climb the authors' comment intends: up is -z
    up = get_trajectory("figure8", altitude=0.6)
    assert up(np.array([4.5])).x_d[0, 2] == pytest.approx(-0.6)
    # the clock lead shifts the whole curve: x_d(t) = curve(t + lead)
    lead = get_trajectory("figure8", clock_lead=0.005)
    t = np.array([0.0, 1.0, 13.0])
    np.testing.assert_allclose(lead(t).x_d, get_trajectory("figure8")(t + 0.005).x_d, atol=1e-15)
    np.testing.assert_allclose(lead(t).b1d_dot, get_trajectory("figure8")(t + 0.005).b1d_dot, atol=1e-15)


def test_exp_ramp_jet():
    t = np.array([-1.0, 0.0, 0.3, 9.0])
    e = TR.exp_ramp_jet(t, 9.0)
    lam = math.log(100.0) / 9.0
    np.testing.assert_allclose(e[0], [0.0, 0.0, 1 - math.exp(-0.3 * lam), 0.99], atol=1e-15)
    np.testing.assert_allclose(e[1:, :2], 0.0)
    np.testing.assert_allclose(e[1:, 2], [-((-lam) ** k) * math.exp(-0.3 * lam) for k in range(1, 5)])


def test_takeoff_and_landing_profiles():
    up = get_trajectory("takeoff", height=1.5, rise_time=2.0, hold_time=1.0)
    down = get_trajectory("landing", height=1.5, rise_time=2.0, hold_time=1.0)
    assert up.duration == down.duration == pytest.approx(3.0)
    t = np.linspace(0.0, 3.0, 301)
    z_up, z_down = up(t).x_d[:, 2], down(t).x_d[:, 2]
    np.testing.assert_allclose(z_up, -z_down)  # mirror images
    assert np.all(np.diff(z_up) <= 1e-15)  # monotone climb (up is -z)
    np.testing.assert_allclose(z_up[t >= 2.0], -1.5, atol=1e-12)  # held at the top
    np.testing.assert_allclose(up(t).x_d[:, :2], 0.0)
    # the default is a 1 m climb
    assert get_trajectory("takeoff")(np.array([100.0])).x_d[0, 2] == pytest.approx(-1.0)


def test_hover_turns_at_20_degrees_per_second():
    traj = get_trajectory("hover")
    ref = traj(np.array([0.0, 4.5]), np.zeros((2, 3)), np.zeros(2))
    np.testing.assert_allclose(ref.x_d, 0.0)
    assert math.degrees(math.atan2(ref.b1d[1, 1], ref.b1d[1, 0])) == pytest.approx(90.0)
    np.testing.assert_allclose(np.linalg.norm(ref.b1d_dot, axis=1), math.radians(20.0))


def test_circle_radius_and_altitude():
    traj = get_trajectory("circle", radius=0.8, period=4.0, altitude=0.5, ramp_time=2.0, laps=2, yaw_rate=0.3)
    assert traj.duration == pytest.approx(10.0)
    t = np.linspace(2.0, 10.0, 101)
    ref = traj(t)
    np.testing.assert_allclose(np.linalg.norm(ref.x_d[:, :2], axis=1), 0.8, atol=1e-12)
    np.testing.assert_allclose(ref.x_d[:, 2], -0.5, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ref.v_d, axis=1), 0.8 * 2 * np.pi / 4.0, atol=1e-12)


def test_smoothstep_jet_boundaries():
    t = np.array([-1.0, 0.0, 0.5, 1.0, 2.0])
    s = smoothstep_jet(t, 1.0)
    np.testing.assert_allclose(s[0], [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(s[1:, [0, 1, 3, 4]], 0.0, atol=1e-12)
    # s is a polynomial in t / T: derivatives scale by 1/T^k
    s2 = smoothstep_jet(2 * t, 2.0)
    for k in range(5):
        np.testing.assert_allclose(s2[k], s[k] / 2.0**k, atol=1e-12)


def test_unknown_name_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown trajectory 'spiral'.*figure8"):
        get_trajectory("spiral")


def test_unknown_parameter_is_a_clear_error():
    with pytest.raises(ValueError, match="no parameter.*radius.*allowed"):
        get_trajectory("figure8", radius=2.0)
    with pytest.raises(ValueError, match="stabilise"):
        get_trajectory("stabilise", yaw_rate=1.0)


@pytest.mark.parametrize(
    "name, kwargs, field",
    [
        ("circle", {"radius": -1.0}, "radius"),
        ("circle", {"period": 0.0}, "period"),
        ("circle", {"ramp_time": float("nan")}, "ramp_time"),
        ("figure8", {"altitude": -51.0}, "altitude"),
        ("figure8", {"ramp": "linear"}, "ramp"),
        ("figure8", {"altitude_profile": 1.0}, "altitude_profile"),
        ("figure8", {"clock_lead": 2.0}, "clock_lead"),
        ("figure8", {"laps": 0}, "laps"),
        ("figure8", {"ax": "big"}, "ax"),
        ("hover", {"yaw_rate": float("inf")}, "yaw_rate"),
        ("takeoff", {"height": 0.0}, "height"),
        ("landing", {"hold_time": -1.0}, "hold_time"),
        ("hover", {"duration": -5.0}, "duration"),
    ],
)
def test_bad_parameter_values_are_clear_errors(name, kwargs, field):
    with pytest.raises(ValueError, match=field):
        get_trajectory(name, **kwargs)


def test_bad_call_arguments():
    traj = get_trajectory("figure8")
    with pytest.raises(ValueError, match="origin"):
        traj(np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        traj(np.array([np.nan]))


# -- the parameter table (issue 9: --param KEY=VALUE) -----------------------------------------------


def test_parameter_table_matches_the_constructors_and_the_docstring():
    classes = {c.name: c for c in (TR.Stabilise, TR.Hover, TR.Takeoff, TR.Landing, TR.Circle, TR.Figure8)}
    assert set(TR.PARAMETERS) == set(classes) == set(trajectory_names())
    for name, cls in classes.items():
        sig = {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items() if k != "self"}
        if cls.__init__ is object.__init__:
            sig = {}
        table = TR.PARAMETERS[name]
        assert [p.name for p in table] == list(sig), name
        for p in table:
            assert p.default == (sig[p.name] if p.choices else pytest.approx(sig[p.name])), (name, p.name)
            p.check(p.default, name)  # every default is inside its range
            assert p.name in TR.__doc__
        traj = get_trajectory(name)
        assert traj.params() == {p.name: p.default if p.choices else pytest.approx(p.default) for p in table}
        assert cls.PARAMS == table


def test_parse_trajectory_params_converts_strings_and_applies_them():
    params = TR.parse_trajectory_params("circle", [("radius", "1.5"), ("yaw_rate", " 0.35 ")])
    assert params == {"radius": 1.5, "yaw_rate": 0.35}
    traj = get_trajectory("circle", **params)
    assert traj.params()["radius"] == 1.5 and traj.params()["period"] == 6.0
    ref = traj(np.array([10.0]))
    assert np.linalg.norm(ref.x_d[0, :2]) == pytest.approx(1.5)
    assert TR.parse_trajectory_params("figure8", {"ax": 2}) == {"ax": 2.0}
    assert TR.parse_trajectory_params("stabilise", []) == {}


@pytest.mark.parametrize(
    "name, pairs, needles",
    [
        ("circle", [("diameter", "2")], ["no parameter", "diameter", "allowed", "radius in (0, 50] m"]),
        ("circle", [("radius", "two")], ["radius", "must be a number", "(0, 50] m", "'two'"]),
        ("circle", [("radius", "0")], ["radius", "(0, 50] m", "got 0"]),
        ("circle", [("radius", "51")], ["radius", "(0, 50] m", "got 51"]),
        ("circle", [("laps", "inf")], ["laps", "(0, 100]"]),
        ("figure8", [("yaw_rate", "-7")], ["yaw_rate", "rad/s", "got -7"]),
        ("takeoff", [("hold_time", "-0.1")], ["hold_time", "[0, 600] s"]),
        ("hover", [("duration", "1e9")], ["duration", "(0, 3600] s"]),
        ("circle", [("radius", "1"), ("radius", "2")], ["radius", "more than once"]),
        ("stabilise", [("radius", "1")], ["stabilise", "allowed: none"]),
        ("loop", [("radius", "1")], ["unknown trajectory 'loop'"]),
    ],
)
def test_parse_trajectory_params_rejects_bad_input_naming_the_key(name, pairs, needles):
    with pytest.raises(ValueError) as e:
        TR.parse_trajectory_params(name, pairs)
    assert all(n in str(e.value) for n in needles), str(e.value)


def test_constructors_enforce_the_table_ranges():
    with pytest.raises(ValueError, match=r"radius must be in \(0, 50\] m"):
        get_trajectory("circle", radius=100.0)
    with pytest.raises(ValueError, match="yaw_rate"):
        TR.Hover(yaw_rate=20.0)  # deg/s given as rad/s
    with pytest.raises(ValueError, match="laps"):
        TR.Figure8(laps=True)


def test_word_parameters_parse_and_reject():
    params = TR.parse_trajectory_params("figure8", [("ramp", " smoothstep "), ("altitude_profile", "climb"),
                                                    ("ramp_time", "3"), ("altitude", "0.6")])
    assert params == {"ramp": "smoothstep", "altitude_profile": "climb", "ramp_time": 3.0, "altitude": 0.6}
    traj = get_trajectory("figure8", **params)
    assert traj.params()["ramp"] == "smoothstep" and traj.duration == pytest.approx(30.0)
    with pytest.raises(ValueError, match=r"ramp must be one of \{exp, smoothstep\}, got 'linear'"):
        TR.parse_trajectory_params("figure8", [("ramp", "linear")])
    assert "ramp in {exp, smoothstep} (default exp)" in TR.describe_parameters("figure8")
