"""The flight-test suite a trained policy must pass: the five named tests and a generalisation set.

``FLIGHT_TESTS`` are the named trajectories at their defaults (hover, takeoff, landing, circle,
figure8): what a controller is expected to fly. ``GENERALISATION_TESTS`` change what a policy trained
on ``stabilise`` never saw: radii, periods, yaw rates (both signs) and initial headings.

    rows = fly_suite(PolicyController.from_run("runs/x"))        # both sets
    ok = all(not r.crashed for r in rows)

Each test starts at rest on the trajectory's start point (``flight.fly``); a flight that leaves the
crash envelope (``evaluation.crash``) is a crash, and its RMSEs are NaN (a tumble is no tracking
error). ``FIGURE8_TARGET`` holds the bar of the quick recipe on the paper's figure-eight.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..tasks import get_trajectory
from .flight import fly_many
from .metrics import crash_summary, flight_metrics

__all__ = ["FlightTest", "FlightTestResult", "FLIGHT_TESTS", "GENERALISATION_TESTS", "FIGURE8_TARGET",
           "fly_suite", "meets_figure8_target"]


@dataclass(frozen=True)
class FlightTest:
    """One flight: a trajectory name, its shape parameters (SI units) and the initial heading [rad]."""

    trajectory: str
    params: dict = field(default_factory=dict)
    psi0: float = 0.0

    @property
    def label(self) -> str:
        bits = [f"{k}={v:g}" for k, v in sorted(self.params.items())]
        if self.psi0:
            bits.append(f"psi0={self.psi0:g}")
        return self.trajectory + (f"({', '.join(bits)})" if bits else "")


FLIGHT_TESTS = tuple(FlightTest(n) for n in ("hover", "takeoff", "landing", "circle", "figure8"))
"""The five named flight tests at their default parameters."""

GENERALISATION_TESTS = (
    FlightTest("circle", {"radius": 1.5, "period": 8.0, "yaw_rate": 0.35}),
    FlightTest("circle", {"radius": 0.5, "period": 4.0, "yaw_rate": -0.35}, psi0=2.0),
    FlightTest("figure8", {"period": 12.0, "yaw_rate": -0.35}, psi0=-1.2),
    FlightTest("figure8", {"ax": 0.5, "ay": 0.75, "period": 7.0}),
    FlightTest("hover", {"yaw_rate": -0.7}, psi0=3.0),
    FlightTest("takeoff", {"height": 2.0, "rise_time": 4.0, "yaw_rate": 0.35}, psi0=1.0),
)
"""Trajectories and parameters that a stabilise-trained policy never trained on."""

FIGURE8_TARGET = {"ex_rmse_cm": 7.5, "eW_rmse_degs": 20.0}
"""Issue 9's bar on the default figure-eight, in equirotor's norm convention: 7.5 cm and body rates
that do not chatter. It is not the paper's row, which is in the paper's convention
(:data:`~equirotor.evaluation.metrics.PAPER_SIM_ROWS`, definitions §8); it was set on the earlier
figure-eight, and on the authors' curve the geometric controller needs 12.4 deg/s by this measure."""


@dataclass
class FlightTestResult:
    """Outcome of one :class:`FlightTest`: its metrics (``flight_metrics`` keys, NaN after a crash)
    and the crash summary (``crashed``, ``crash_time_s`` [s] or None)."""

    test: FlightTest
    metrics: dict
    crashed: bool
    crash_time_s: float | None

    def as_dict(self) -> dict:
        return {"test": self.test.label, "trajectory": self.test.trajectory, "params": dict(self.test.params),
                "psi0": self.test.psi0, **self.metrics, "crashed": self.crashed, "crash_time_s": self.crash_time_s}


def fly_suite(controller, tests=FLIGHT_TESTS + GENERALISATION_TESTS) -> list[FlightTestResult]:
    """Fly ``controller`` (a controller object or registered name) through ``tests``, one vehicle each,
    all at once (:func:`~equirotor.evaluation.flight.fly_many`)."""
    tests = tuple(tests)
    logs = fly_many(controller, [get_trajectory(t.trajectory, **t.params) for t in tests], psi0=[t.psi0 for t in tests])
    out = []
    for t, log in zip(tests, logs):
        c = crash_summary(log)
        out.append(FlightTestResult(t, flight_metrics(log), c["crashed"], c["crash_time_s"]))
    return out


def meets_figure8_target(result: FlightTestResult) -> bool:
    """The default figure-eight flown without a crash within :data:`FIGURE8_TARGET`."""
    m = result.metrics
    return (not result.crashed and m["ex_rmse_cm"] <= FIGURE8_TARGET["ex_rmse_cm"]
            and m["eW_rmse_degs"] <= FIGURE8_TARGET["eW_rmse_degs"])
