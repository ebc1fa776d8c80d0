"""Evaluation: flight tests against named trajectories, flight logs, and the SPEC-8 metrics."""
from .flightlog import FLIGHTLOG_VERSION, FlightLog
from .metrics import METRIC_COLUMNS, METRIC_KEYS, PAPER_SIM_ROWS, flight_metrics, format_metrics_table
from .flight import fly, initial_state

__all__ = [
    "FlightLog", "FLIGHTLOG_VERSION", "flight_metrics", "format_metrics_table", "METRIC_KEYS", "METRIC_COLUMNS",
    "PAPER_SIM_ROWS", "fly", "initial_state",
]
