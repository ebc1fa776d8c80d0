"""Evaluation: flight tests on named trajectories, flight logs and metrics (definitions §8), the
flight-test suite, evaluation tables over runs, the HTML report and the robustness suite.

    from equirotor.evaluation import PolicyController, fly, fly_suite, evaluate_runs, build_report
    log = fly(PolicyController.from_run("runs/x"), "figure8")      # the run's kept policy (runs/x/best)
    log = fly_foreign(["MODUL_agent0.pt", "MODUL_agent1.pt"], "figure8", convention="gym-rotor")  # foreign actors
"""
from .crash import MAX_TILT_DEG, crash_mask
from .evaluate import Evaluation, evaluate_runs, format_evaluation_table
from .flight import fly, fly_many, initial_state
from .flightlog import FLIGHTLOG_VERSION, FlightLog
from .foreign import (
    CONVENTIONS, Convention, ForeignActor, ForeignController, convention_names, equirotor_convention, fly_foreign,
    get_convention, load_foreign_actors,
)
from .metrics import (
    CRASH_KEYS, METRIC_COLUMNS, METRIC_KEYS, PAPER_SIM_ROWS, crash_summary, flight_metrics, format_metrics_table,
)
from .policy import PolicyController, compare_with_geometric
from .report import build_report
from .runs import find_runs, group_runs
from .stress import StressConfig, run_stress, stress_runs
from .suite import FIGURE8_TARGET, FLIGHT_TESTS, GENERALISATION_TESTS, FlightTest, fly_suite

__all__ = [
    "FlightLog", "FLIGHTLOG_VERSION", "flight_metrics", "format_metrics_table", "METRIC_KEYS", "METRIC_COLUMNS",
    "PAPER_SIM_ROWS", "fly", "fly_many", "initial_state", "CRASH_KEYS", "crash_summary", "MAX_TILT_DEG", "crash_mask",
    "PolicyController", "compare_with_geometric", "Evaluation", "evaluate_runs", "format_evaluation_table",
    "build_report", "find_runs", "group_runs", "StressConfig", "run_stress", "stress_runs", "FlightTest",
    "FLIGHT_TESTS", "GENERALISATION_TESTS", "FIGURE8_TARGET", "fly_suite", "Convention", "CONVENTIONS",
    "convention_names", "get_convention", "equirotor_convention", "ForeignActor", "load_foreign_actors",
    "ForeignController", "fly_foreign",
]
