import json
import math
import re

import numpy as np
import pytest

from equirotor.evaluation import (
    METRIC_KEYS, PAPER_SIM_ROWS, FlightLog, flight_metrics, fly, format_metrics_table,
)
from equirotor.evaluation.flightlog import _TRAILING


def synthetic_log(n_t=400, n=2, dt=0.01):
    """A log with known errors: |e_x| = 5 cm, e_v = +-10 cm/s, e_W a sine of amplitude 0.2 rad/s,
    e_b1 = 0.01 rad (vehicle 0) / 0.02 rad (vehicle 1), f = 20 or 22 N, M3 with its extreme -0.07 N m."""
    t = np.arange(n_t) * dt
    z = lambda *tail: np.zeros((n_t, n) + tail)  # noqa: E731
    fields = {k: z(*tail) for k, tail in _TRAILING.items()}
    fields["R"][:] = np.eye(3)
    fields["b1d"][..., 0] = 1.0
    fields["ex"][..., 0], fields["ex"][..., 1] = 0.03, 0.04
    fields["ev"][..., 2] = np.where(np.arange(n_t) % 2 == 0, 0.1, -0.1)[:, None]
    period = n_t * dt / 4  # four whole periods
    fields["eW"][..., 1] = 0.2 * np.sin(2 * np.pi * t / period)[:, None]
    fields["eb1"][:, 0], fields["eb1"][:, 1] = 0.01, -0.02
    fields["f"][:, 0], fields["f"][:, 1] = 20.0, 22.0
    fields["M"][..., 2] = 0.01
    fields["M"][n_t // 3, 1, 2] = -0.07
    fields["T"][:] = 5.0
    return FlightLog(t=t, meta={"controller": "synthetic", "dt": dt}, **fields)


def test_metrics_of_a_synthetic_log():
    m = flight_metrics(synthetic_log())
    assert tuple(m) == METRIC_KEYS
    assert all(isinstance(v, float) for v in m.values())
    assert m["ex_rmse_cm"] == pytest.approx(5.0)
    assert m["ev_rmse_cms"] == pytest.approx(10.0)
    assert m["eW_rmse_degs"] == pytest.approx(math.degrees(0.2 / math.sqrt(2)), rel=1e-9)
    assert m["eb1_rmse_deg"] == pytest.approx(math.degrees(math.sqrt((0.01**2 + 0.02**2) / 2)))
    assert m["f_mean_N"] == pytest.approx(21.0)
    assert m["M3_absmax_Nm"] == pytest.approx(0.07)


def test_metrics_per_vehicle_and_from_a_start_time():
    log = synthetic_log()
    m = flight_metrics(log, per_vehicle=True)
    np.testing.assert_allclose(m["eb1_rmse_deg"], np.degrees([0.01, 0.02]))
    np.testing.assert_allclose(m["f_mean_N"], [20.0, 22.0])
    np.testing.assert_allclose(m["M3_absmax_Nm"], [0.01, 0.07])
    late = flight_metrics(log, t_start=log.t[log.n_samples // 2])
    assert late["M3_absmax_Nm"] == pytest.approx(0.01)  # the -0.07 spike is in the first half
    with pytest.raises(ValueError, match="t_start"):
        flight_metrics(log, t_start=1e3)
    with pytest.raises(ValueError, match="FlightLog"):
        flight_metrics({"ex": 1})


def test_paper_convention_is_the_mean_of_per_axis_rmses():
    """The synthetic errors are anisotropic (e_x = (3, 4, 0) cm): the norm convention gives 5 cm, the
    paper's (3 + 4 + 0) / 3 = 2.33 cm."""
    m = flight_metrics(synthetic_log())
    assert m["ex_axis_rmse_cm"] == pytest.approx(7.0 / 3.0)
    assert m["ex_rmse_cm"] == pytest.approx(5.0)
    assert m["ev_axis_rmse_cms"] == pytest.approx(10.0 / 3.0)
    assert m["eW_axis_rmse_degs"] == pytest.approx(math.degrees(0.2 / math.sqrt(2)) / 3.0, rel=1e-9)
    assert m["f_rms_N"] == pytest.approx(math.sqrt((20.0**2 + 22.0**2) / 2.0))
    # per vehicle, the per-axis RMSE runs over each vehicle's own samples
    pv = flight_metrics(synthetic_log(), per_vehicle=True)
    np.testing.assert_allclose(pv["ex_axis_rmse_cm"], [7.0 / 3.0] * 2)
    np.testing.assert_allclose(pv["f_rms_N"], [20.0, 22.0])
    # an isotropic error: the norm is sqrt(3) times the per-axis mean
    log = synthetic_log()
    log.ex[:] = 0.02
    m = flight_metrics(log)
    assert m["ex_rmse_cm"] == pytest.approx(math.sqrt(3.0) * m["ex_axis_rmse_cm"])


def test_table_formatter():
    rows = {"geometric": flight_metrics(synthetic_log()), **PAPER_SIM_ROWS}
    plain = format_metrics_table(rows)  # the paper's convention by default
    lines = plain.splitlines()
    assert len(lines) == 2 + len(rows)
    assert "e_x (cm)" in lines[0] and "max|M3| (N m)" in lines[0] and "f (N)" in lines[0]
    assert lines[2].split() == ["geometric", "2.33", "3.33", "2.70", "0.91", "21.02", "0.070"]
    assert lines[-1].split()[-6:] == ["7.54", "10.16", "7.02", "0.29", "21.41", "0.012"]
    assert len({len(line) for line in lines}) == 1  # aligned columns
    norm = format_metrics_table({"geometric": rows["geometric"]}, metric="norm").splitlines()
    assert "|e_x| (cm)" in norm[0] and "mean f (N)" in norm[0]
    assert norm[2].split() == ["geometric", "5.00", "10.00", "8.10", "0.91", "21.00", "0.070"]
    with pytest.raises(ValueError, match="lacks.*norm convention"):
        format_metrics_table(PAPER_SIM_ROWS, metric="norm")  # the paper's rows exist in its convention only
    with pytest.raises(ValueError, match="metric must be one of.*norm.*paper"):
        format_metrics_table(rows, metric="axis")
    md = format_metrics_table(list(rows.items()), style="markdown", label="policy").splitlines()
    assert md[0].startswith("| policy") and md[1].startswith("|:-")
    assert all(len(re.findall(r"(?<!\\)\|", line)) == 8 for line in md)  # 7 cells; M3's pipes escaped
    assert "max\\|M3\\|" in md[0]
    with pytest.raises(ValueError, match="style"):
        format_metrics_table(rows, style="latex")
    with pytest.raises(ValueError, match="lacks"):
        format_metrics_table({"x": {"ex_axis_rmse_cm": 1.0}})
    with pytest.raises(ValueError, match="at least one"):
        format_metrics_table({})


def test_flightlog_validates_shapes():
    log = synthetic_log(n_t=10)
    fields = {k: getattr(log, k) for k in _TRAILING}
    fields["eb1"] = fields["eb1"][:, :1]
    with pytest.raises(ValueError, match="FlightLog.eb1 must have shape"):
        FlightLog(t=log.t, **fields)
    with pytest.raises(ValueError, match="JSON"):
        FlightLog(t=log.t, meta={"bad": object()}, **{k: getattr(log, k) for k in _TRAILING})


def test_save_load_round_trip_is_exact_and_atomic(tmp_path):
    log = synthetic_log()
    path = log.save(tmp_path / "sub" / "flight.npz")
    assert path.is_file()
    assert [p.name for p in path.parent.iterdir()] == ["flight.npz"]  # no temporary left behind
    back = FlightLog.load(path)
    for k in ("t",) + tuple(_TRAILING):
        np.testing.assert_array_equal(getattr(back, k), getattr(log, k))
    assert back.meta == log.meta
    assert flight_metrics(back) == flight_metrics(log)


def test_failed_save_keeps_the_old_file(tmp_path, monkeypatch):
    path = synthetic_log(n_t=5).save(tmp_path / "flight.npz")
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError, match="disk full"):
        synthetic_log(n_t=7).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["flight.npz"]


def test_load_rejects_other_files(tmp_path):
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a flight log"):
        FlightLog.load(tmp_path / "other.npz")
    with pytest.raises(ValueError, match="does not exist"):
        FlightLog.load(tmp_path / "missing.npz")


def test_csv_export(tmp_path):
    log = synthetic_log(n_t=20, n=2)
    path = log.to_csv(tmp_path / "flight.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header == log.csv_columns()
    assert header[:2] == ["t", "vehicle"] and "R_b3z" in header and header[-4:] == ["T1", "T2", "T3", "T4"]
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (20 * 2, len(header))
    np.testing.assert_array_equal(data[:, 1], np.tile([0, 1], 20))
    np.testing.assert_array_equal(data[:, header.index("ex_y")], 0.04)
    np.testing.assert_array_equal(data[:, header.index("R_b1x")], 1.0)
    np.testing.assert_array_equal(data[:, header.index("R_b1y")], 0.0)


def test_take_selects_vehicles():
    log = synthetic_log(n=2)
    one = log.take(1)
    assert one.n_vehicles == 1
    np.testing.assert_array_equal(one.eb1[:, 0], log.eb1[:, 1])


def test_fly_log_contents():
    """The log of a real flight: consistent errors, applied wrench = mixer of the motor thrusts."""
    log = fly("geometric", "hover", duration=1.0, n=2, x0=np.array([0.0, 0.0, -1.0]))
    assert log.n_samples == 200 and log.n_vehicles == 2
    np.testing.assert_allclose(log.t[1] - log.t[0], 0.005)
    np.testing.assert_allclose(log.ex, log.x - log.x_d)
    np.testing.assert_allclose(log.f, log.T.sum(axis=-1))
    np.testing.assert_allclose(log.x[0], [[0, 0, -1.0]] * 2)
    assert log.meta["controller"] == "geometric" and log.meta["trajectory"] == "hover"
    assert json.loads(json.dumps(log.meta)) == log.meta
    m = flight_metrics(log)
    assert m["f_mean_N"] == pytest.approx(2.15 * 9.81, rel=1e-3)


# -- crashes (issue 9): the crash rule, the log's crash times, metrics over the flights that did not crash --
from equirotor.evaluation import CRASH_KEYS, FLIGHTLOG_VERSION, crash_mask, crash_summary  # noqa: E402
from equirotor.evaluation.crash import first_crash  # noqa: E402


class _Falling:
    """Commands zero thrust (saturated to the motors' minimum): the vehicle falls."""

    name = "falling"

    def __call__(self, state, ref, dt):
        return np.zeros(state.n), np.zeros((state.n, 3))


def _flip(R, angle):
    """R rotated about b1 by ``angle`` [rad] (tilt = angle from level)."""
    c, s = math.cos(angle), math.sin(angle)
    return R @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_crash_rule_is_the_training_envelope_or_a_tilt_past_90_deg():
    z = np.zeros((7, 3))
    ex, ev, eW = z.copy(), z.copy(), z.copy()
    ex[1, 0] = 1.0         # |e_x| component reaches 1 m
    ev[2, 2] = -4.0        # |e_v| component reaches 4 m/s
    eW[3, 1] = 2 * np.pi   # |e_Omega| component reaches 2 pi rad/s
    ex[4] = [0.7, 0.7, 0]  # |e_x| = 0.99 m, every component below 1 m: inside (the rule is per component)
    R = np.broadcast_to(np.eye(3), (7, 3, 3)).copy()
    R[5] = _flip(np.eye(3), math.radians(90.5))
    R[6] = _flip(np.eye(3), math.radians(89.5))
    np.testing.assert_array_equal(crash_mask(ex, ev, eW, R), [False, True, True, True, False, True, False])
    ex[0, 0] = np.nan
    assert crash_mask(ex, ev, eW, R)[0]  # a non-finite state is a crash
    # leading axes (T, N) work the same, and the first crashed sample is found per vehicle
    mask = crash_mask(ex.reshape(7, 1, 3), ev.reshape(7, 1, 3), eW.reshape(7, 1, 3), R.reshape(7, 1, 3, 3))
    assert mask.shape == (7, 1)
    np.testing.assert_array_equal(first_crash(np.array([[0, 0], [0, 1], [1, 1]], bool)), [2, 1])
    np.testing.assert_array_equal(first_crash(np.zeros((3, 2), bool)), [-1, -1])


def test_a_flight_that_must_crash_reports_it_and_one_that_must_not_does_not():
    log = fly(_Falling(), "hover", duration=2.0)
    assert log.crashed.tolist() == [True]
    t_c = log.crash_t[0]
    # the first sample outside the envelope: |e_v| reaches 4 m/s after ~0.4 s of falling
    k = int(round(t_c / 0.005))
    assert np.abs(log.ev[k - 1, 0]).max() < 4.0 <= np.abs(log.ev[k, 0]).max()
    # held at its crash state afterwards: it neither falls on nor pollutes the log
    np.testing.assert_array_equal(log.x[k:, 0], np.broadcast_to(log.x[k, 0], log.x[k:, 0].shape))
    assert all(math.isnan(v) for v in flight_metrics(log).values())
    s = crash_summary(log)
    assert list(s) == list(CRASH_KEYS)
    assert s == {"crashed": True, "crash_time_s": pytest.approx(t_c), "n_crashed": 1, "n_vehicles": 1}
    json.dumps(s)

    good = fly("geometric", "figure8")
    assert not good.crashed.any() and crash_summary(good)["crash_time_s"] is None
    assert flight_metrics(good)["ex_rmse_cm"] < 1.0


def test_a_geometric_controller_with_absurd_gains_crashes():
    from equirotor.control import GeometricController
    from equirotor.control.geometric import GeometricGains

    # an attitude loop ~20x too stiff with almost no rate damping: it oscillates, grows and flips over
    wild = GeometricController(gains=GeometricGains(k_R=200.0, k_W=1e-3))
    log = fly(wild, "figure8", duration=5.0)
    assert log.crashed[0] and 0.0 < log.crash_t[0] < 5.0


def test_metrics_are_over_the_vehicles_that_did_not_crash():
    log = synthetic_log(n=2)
    R = log.R.copy()
    R[100:, 1] = _flip(np.eye(3), math.radians(120.0))  # vehicle 1 is upside down from sample 100 on
    fields = {k: getattr(log, k) for k in _TRAILING}
    fields["R"] = R
    fields["eb1"] = np.where(np.arange(2) == 1, 3.0, fields["eb1"])  # a wild heading error where it crashed
    both = FlightLog(t=log.t, meta=dict(log.meta), **fields)
    np.testing.assert_allclose(both.crash_t, [np.nan, log.t[100]])
    m = flight_metrics(both)
    assert m == pytest.approx(flight_metrics(log.take(0)), rel=1e-12)  # vehicle 0 alone
    pv = flight_metrics(both, per_vehicle=True)
    assert math.isnan(pv["ex_rmse_cm"][1]) and pv["ex_rmse_cm"][0] == pytest.approx(5.0)
    assert crash_summary(both) == {"crashed": True, "crash_time_s": pytest.approx(log.t[100]), "n_crashed": 1,
                                   "n_vehicles": 2}
    assert both.take(1).crashed.tolist() == [True] and both.take(0).crashed.tolist() == [False]
    np.testing.assert_array_equal(both.flying()[:, 1], log.t < log.t[100])


def test_crash_times_are_saved_and_old_logs_still_load(tmp_path):
    log = fly(_Falling(), "hover", duration=1.0, n=2, x0=np.array([[0.0, 0.0, 0.0], [1.0, 0.0, -1.0]]))
    assert log.crashed.all()
    back = FlightLog.load(log.save(tmp_path / "new.npz"))
    np.testing.assert_array_equal(back.crash_t, log.crash_t)
    with np.load(tmp_path / "new.npz") as z:
        assert json.loads(str(z["meta"]))["version"] == FLIGHTLOG_VERSION == 2
        # a version-1 file: no crash_t array; its crash times come from the logged errors
        arrays = {k: z[k] for k in z.files if k not in ("crash_t", "meta")}
        meta = {**json.loads(str(z["meta"])), "version": 1}
    np.savez_compressed(tmp_path / "old.npz", meta=np.array(json.dumps(meta)), **arrays)
    old = FlightLog.load(tmp_path / "old.npz")
    np.testing.assert_array_equal(old.crash_t, log.crash_t)
    meta["version"] = 99
    np.savez_compressed(tmp_path / "future.npz", meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(ValueError, match="version 99"):
        FlightLog.load(tmp_path / "future.npz")
    with pytest.raises(ValueError, match="crash_t must have shape"):
        FlightLog(t=log.t, crash_t=np.zeros(3), **{k: getattr(log, k) for k in _TRAILING})


def test_crash_test_off_flies_to_the_end():
    log = fly(_Falling(), "hover", duration=1.0, crash_test=False)
    assert log.x[-1, 0, 2] > 3.0  # it fell on (e3 down)
    assert log.crashed[0]  # the log still knows it crashed


def test_table_shows_crashes_and_a_dash_for_no_flight():
    ok = {**flight_metrics(synthetic_log()), "n_crashed": 0, "n_vehicles": 2}
    down = {**{k: math.nan for k in METRIC_KEYS}, "n_crashed": 1, "n_vehicles": 1}
    lines = format_metrics_table([("good", ok), ("falling", down), *PAPER_SIM_ROWS.items()]).splitlines()
    assert lines[0].split()[:2] == ["controller", "crashed"]
    assert lines[2].split()[:5] == ["good", "0", "of", "2", "2.33"]
    assert lines[3].split() == ["falling", "1", "of", "1"] + ["–"] * 6
    assert lines[4].split()[:2] == ["paper", "Mono-MLP"] and lines[4].split()[2] == "14.50"
    assert len({len(line) for line in lines}) == 1


# -- fly_many: several flights as one batch ---------------------------------------------------------
from equirotor.control import GeometricController  # noqa: E402
from equirotor.evaluation import fly_many  # noqa: E402
from equirotor.evaluation.suite import FlightTest, fly_suite  # noqa: E402
from equirotor.tasks import get_trajectory  # noqa: E402


class _CutsOut:
    """The geometric controller for ``steps`` calls, then zero thrust: a vehicle that falls late."""

    name = "cuts-out"

    def __init__(self, steps):
        self.inner, self.steps, self.k = GeometricController(), steps, 0

    def __call__(self, state, ref, dt):
        self.k += 1
        f, M = self.inner(state, ref, dt)
        return (np.zeros_like(f), np.zeros_like(M)) if self.k > self.steps else (f, M)


def test_fly_many_equals_the_flights_one_at_a_time():
    trajs = [get_trajectory("hover", duration=2.0), get_trajectory("circle", period=3.0), get_trajectory("takeoff")]
    psi0 = [0.5, 0.0, -1.0]
    logs = fly_many("geometric", trajs, psi0=psi0)
    assert [lg.n_samples for lg in logs] == [400, int(round(trajs[1].duration / 0.005)), 1000]
    assert logs[1].n_samples > 1000  # the longest flight is not the last one
    for tr, p, lg in zip(trajs, psi0, logs):
        one = fly("geometric", tr, psi0=p)
        assert lg.n_vehicles == 1 and lg.meta["trajectory"] == one.meta["trajectory"]
        np.testing.assert_array_equal(lg.t, one.t)
        for k in ("x", "R", "ex", "eW", "f", "x_d"):
            # float64 per-vehicle arithmetic: equal up to rounding, nothing more
            np.testing.assert_allclose(getattr(lg, k), getattr(one, k), rtol=1e-9, atol=1e-9, err_msg=k)
        assert flight_metrics(lg) == pytest.approx(flight_metrics(one), rel=1e-9)
        assert not lg.crashed.any()


def test_fly_many_reports_a_crash_only_within_its_own_flight():
    # the vehicle falls from 3 s on: the 2 s flight is over by then, the 5 s one crashes
    logs = fly_many(_CutsOut(600), [get_trajectory("hover", duration=2.0), get_trajectory("hover", duration=5.0)])
    assert logs[0].crashed.tolist() == [False] and logs[0].n_samples == 400
    assert logs[1].crashed.tolist() == [True] and 3.0 < logs[1].crash_t[0] < 5.0
    assert crash_summary(logs[0])["crash_time_s"] is None
    assert all(math.isnan(v) for v in flight_metrics(logs[1]).values())
    one = fly(_CutsOut(600), get_trajectory("hover", duration=5.0))
    assert logs[1].crash_t[0] == pytest.approx(one.crash_t[0], abs=1e-12)


def test_fly_many_rejects_bad_input():
    with pytest.raises(ValueError, match="at least one"):
        fly_many("geometric", [])
    with pytest.raises(ValueError, match="psi0"):
        fly_many("geometric", ["hover", "circle"], psi0=[0.0, 1.0, 2.0])


def test_the_suite_is_flown_as_one_batch_with_the_same_results():
    tests = (FlightTest("hover", {"duration": 2.0}), FlightTest("takeoff", psi0=1.0), FlightTest("landing"))
    rows = fly_suite("geometric", tests)
    assert [r.test for r in rows] == list(tests)
    for r in rows:
        one = fly("geometric", get_trajectory(r.test.trajectory, **r.test.params), psi0=r.test.psi0)
        assert not r.crashed and r.crash_time_s is None
        assert r.metrics["ex_rmse_cm"] == pytest.approx(flight_metrics(one)["ex_rmse_cm"], rel=1e-9, abs=1e-9)
