"""Flight-test metrics of definitions §8 (the paper's Table "Comparison of flight performance") in two
conventions, and a small table formatter for several controllers / policies side by side.

The paper's convention (``metric="paper"``, the default wherever the paper's rows are quoted): what
the paper's authors compute (their ``draw_plot.py``): for a vector error, the RMSE over time of each
axis separately, then the mean of the three.

    ex_axis_rmse_cm    mean over axes of the RMSE of e_x,i  (inertial axes)        [cm]
    ev_axis_rmse_cms   mean over axes of the RMSE of e_v,i  (inertial axes)        [cm/s]
    eW_axis_rmse_degs  mean over axes of the RMSE of e_Omega,i (body axes, §3)     [deg/s]
    eb1_rmse_deg       RMSE of e_b1                                             [deg]
    f_rms_N            RMS of the applied total thrust                          [N]
    M3_absmax_Nm       max |applied M3|                                         [N m]

equirotor's own convention (``metric="norm"``): the RMSE of the error vector's length,
sqrt(mean_t |e(t)|^2), which is sqrt(3) times the per-axis mean for an isotropic error and larger
than it whenever the axes differ (a 3-4-0 error of 5 cm: 5.00 against 2.33 cm).

    ex_rmse_cm    RMSE over time of |e_x|                       [cm]
    ev_rmse_cms   RMSE over time of |e_v|                       [cm/s]
    eW_rmse_degs  RMSE over time of |e_Omega| (definitions §3)  [deg/s]
    eb1_rmse_deg  RMSE over time of |e_b1|                      [deg]
    f_mean_N      mean applied total thrust                     [N]
    M3_absmax_Nm  max |applied M3|                              [N m]

:func:`flight_metrics` returns both (:data:`METRIC_KEYS`); :data:`METRIC_SETS` names the six columns of
each. With several vehicles the mean runs over all samples of all vehicles (or per vehicle with
``per_vehicle=True``).

Crashes (:mod:`equirotor.evaluation.crash`): every metric is taken over the vehicles that did not
crash only, and is NaN when all of them crashed (per vehicle: NaN for a crashed one), so a tumble
cannot pass for a large tracking error. :func:`crash_summary` says how many crashed and when.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from .flightlog import FlightLog

__all__ = ["METRIC_KEYS", "METRIC_COLUMNS", "METRIC_SETS", "METRIC_CONVENTIONS", "NORM_KEYS", "PAPER_KEYS",
           "PAPER_SIM_ROWS", "CRASH_KEYS", "metric_keys", "flight_metrics", "crash_summary", "crashed_text",
           "format_metrics_table"]

NORM_KEYS = ("ex_rmse_cm", "ev_rmse_cms", "eW_rmse_degs", "eb1_rmse_deg", "f_mean_N", "M3_absmax_Nm")
"""equirotor's columns: RMSE of the error vector's length."""

PAPER_KEYS = ("ex_axis_rmse_cm", "ev_axis_rmse_cms", "eW_axis_rmse_degs", "eb1_rmse_deg", "f_rms_N", "M3_absmax_Nm")
"""The paper's columns, as its authors compute them: mean of the per-axis RMSEs; RMS thrust."""

METRIC_SETS = {"paper": PAPER_KEYS, "norm": NORM_KEYS}
"""{convention: its six table columns}."""

METRIC_CONVENTIONS = {
    "paper": "paper's convention: e_x, e_v, e_W are the mean of the three per-axis RMSEs; f is the RMS thrust",
    "norm": "norm convention: e_x, e_v, e_W are the RMSE of the error vector's length; f is the mean thrust",
}
"""{convention: the sentence a table prints to say which it is}."""

METRIC_KEYS = NORM_KEYS + tuple(k for k in PAPER_KEYS if k not in NORM_KEYS)
"""Every key of :func:`flight_metrics`: the norm columns, then the paper's that differ."""

METRIC_COLUMNS = {
    # key: (column header, number format)
    "ex_rmse_cm": ("|e_x| (cm)", "{:.2f}"),
    "ev_rmse_cms": ("|e_v| (cm/s)", "{:.2f}"),
    "eW_rmse_degs": ("|e_W| (deg/s)", "{:.2f}"),
    "eb1_rmse_deg": ("e_b1 (deg)", "{:.2f}"),
    "f_mean_N": ("mean f (N)", "{:.2f}"),
    "M3_absmax_Nm": ("max|M3| (N m)", "{:.3f}"),
    "ex_axis_rmse_cm": ("e_x (cm)", "{:.2f}"),
    "ev_axis_rmse_cms": ("e_v (cm/s)", "{:.2f}"),
    "eW_axis_rmse_degs": ("e_W (deg/s)", "{:.2f}"),
    "f_rms_N": ("f (N)", "{:.2f}"),
}

CRASH_KEYS = ("crashed", "crash_time_s", "n_crashed", "n_vehicles")
"""Keys of :func:`crash_summary`."""

PAPER_SIM_ROWS = {
    # definitions §8: the paper's simulation rows, in its own convention (PAPER_KEYS order)
    "paper Mono-MLP": dict(zip(PAPER_KEYS, (14.50, 20.04, 9.69, 4.47, 21.49, 0.126))),
    "paper Mod-MLP": dict(zip(PAPER_KEYS, (11.08, 14.19, 7.48, 0.35, 21.46, 0.012))),
    "paper Mono-EMLP": dict(zip(PAPER_KEYS, (9.44, 12.50, 7.67, 1.30, 21.43, 0.016))),
    "paper Mod-EMLP": dict(zip(PAPER_KEYS, (7.54, 10.16, 7.02, 0.29, 21.41, 0.012))),
}


def metric_keys(metric: str) -> tuple:
    """The six columns of convention ``metric`` ("paper" or "norm"; ValueError naming them otherwise)."""
    if metric not in METRIC_SETS:
        raise ValueError(f"metric must be one of {sorted(METRIC_SETS)}, got {metric!r}")
    return METRIC_SETS[metric]


def _rms(sq: np.ndarray, per_vehicle: bool):
    """sqrt of the mean of squared norms sq (T, N) over time (and vehicles unless per_vehicle)."""
    return np.sqrt(sq.mean(axis=0)) if per_vehicle else float(np.sqrt(sq.mean()))


def _axis_rms(e: np.ndarray, per_vehicle: bool):
    """Mean over the three axes of each axis's RMS of e (T, N, 3), over time (and vehicles unless
    per_vehicle): the paper authors' convention."""
    axes = np.sqrt((e**2).mean(axis=0)) if per_vehicle else np.sqrt((e**2).reshape(-1, 3).mean(axis=0))
    return axes.mean(axis=-1) if per_vehicle else float(axes.mean())


def flight_metrics(log: FlightLog, per_vehicle: bool = False, t_start: float = 0.0) -> dict:
    """Flight metrics (definitions §8) of a flight log in both conventions (keys :data:`METRIC_KEYS`,
    units in the key names; module docstring).

    Args:
        log: the flight.
        per_vehicle: False: one float per key over all vehicles; True: an (N,) array per key.
        t_start: ignore samples before this time [s] (0: the whole flight).
    """
    if not isinstance(log, FlightLog):
        raise ValueError(f"flight_metrics needs a FlightLog, got {type(log).__name__}")
    if not math.isfinite(t_start):
        raise ValueError(f"t_start must be finite, got {t_start!r}")
    keep = log.t >= t_start
    if not keep.any():
        raise ValueError(f"t_start = {t_start} s leaves no samples (log ends at t = {log.t[-1]:.3f} s)")
    flew = ~log.crashed
    if not per_vehicle:
        if not flew.any():
            return {k: math.nan for k in METRIC_KEYS}
        if not flew.all():
            log = log.take(np.flatnonzero(flew))
    ex, ev, eW = log.ex[keep], log.ev[keep], log.eW[keep]
    eb1, f, M3 = log.eb1[keep], log.f[keep], log.M[keep][..., 2]
    out = {
        "ex_rmse_cm": 100.0 * _rms((ex**2).sum(-1), per_vehicle),
        "ev_rmse_cms": 100.0 * _rms((ev**2).sum(-1), per_vehicle),
        "eW_rmse_degs": np.degrees(_rms((eW**2).sum(-1), per_vehicle)),
        "eb1_rmse_deg": np.degrees(_rms(eb1**2, per_vehicle)),
        "f_mean_N": f.mean(axis=0) if per_vehicle else float(f.mean()),
        "M3_absmax_Nm": np.abs(M3).max(axis=0) if per_vehicle else float(np.abs(M3).max()),
        "ex_axis_rmse_cm": 100.0 * _axis_rms(ex, per_vehicle),
        "ev_axis_rmse_cms": 100.0 * _axis_rms(ev, per_vehicle),
        "eW_axis_rmse_degs": np.degrees(_axis_rms(eW, per_vehicle)),
        "f_rms_N": _rms(f**2, per_vehicle),
    }
    if not per_vehicle:
        return {k: float(v) for k, v in out.items()}
    return {k: np.where(flew, v, np.nan) for k, v in out.items()}


def crash_summary(log: FlightLog) -> dict:
    """How the vehicles of a flight ended (keys :data:`CRASH_KEYS`; JSON-ready):
    crashed: any vehicle crashed; crash_time_s: the earliest crash time [s], None without a crash;
    n_crashed, n_vehicles: how many of how many crashed."""
    if not isinstance(log, FlightLog):
        raise ValueError(f"crash_summary needs a FlightLog, got {type(log).__name__}")
    c = log.crashed
    return {"crashed": bool(c.any()), "crash_time_s": float(np.nanmin(log.crash_t)) if c.any() else None,
            "n_crashed": int(c.sum()), "n_vehicles": int(c.size)}


def crashed_text(n_crashed: int, n_flights: int) -> str:
    """The "k of n" of the tables' crashed column."""
    return f"{int(n_crashed)} of {int(n_flights)}"


def _number(fmt: str, v) -> str:
    v = float(v)
    return fmt.format(v) if math.isfinite(v) else "–"  # e.g. every flight of the row crashed


def format_metrics_table(rows: Mapping[str, Mapping] | Sequence[tuple[str, Mapping]], style: str = "plain",
                         label: str = "controller", metric: str = "paper") -> str:
    """A table with one row per controller / policy and one column per metric of convention ``metric``.

    Args:
        rows: {name: metrics} or [(name, metrics)], metrics as returned by :func:`flight_metrics`
            (scalar values; every key of the convention present; NaN shows as "–"). Rows that
            also hold "n_crashed" and "n_vehicles" (:func:`crash_summary`) add a "crashed" column
            ("k of n"; blank for rows without them, such as the paper's).
        style: "plain" (aligned text) or "markdown".
        label: header of the name column.
        metric: "paper" (default; the paper's rows are in it) or "norm" (module docstring). The caller
            says which in its caption (:data:`METRIC_CONVENTIONS`).
    """
    keys = metric_keys(metric)
    if style not in ("plain", "markdown"):
        raise ValueError(f"table style must be 'plain' or 'markdown', got {style!r}")
    items = list(rows.items()) if isinstance(rows, Mapping) else list(rows)
    if not items:
        raise ValueError("format_metrics_table needs at least one row")
    crash_col = any("n_crashed" in m and "n_vehicles" in m for _, m in items)
    header = [label] + (["crashed"] if crash_col else []) + [METRIC_COLUMNS[k][0] for k in keys]
    if style == "markdown":
        header = [h.replace("|", "\\|") for h in header]  # a bare pipe would split the cell
    body = []
    for name, m in items:
        missing = [k for k in keys if k not in m]
        if missing:
            raise ValueError(f"row {name!r} lacks metrics {missing} of the {metric} convention")
        cell = str(name).replace("|", "\\|") if style == "markdown" else str(name)
        crashed = []
        if crash_col:
            crashed = [crashed_text(m["n_crashed"], m["n_vehicles"]) if "n_crashed" in m and "n_vehicles" in m else ""]
        body.append([cell] + crashed + [_number(METRIC_COLUMNS[k][1], m[k]) for k in keys])
    widths = [max(len(r[i]) for r in [header] + body) for i in range(len(header))]

    def line(cells, sep):
        return sep.join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    if style == "markdown":
        rule = "|" + "|".join([":" + "-" * (widths[0] + 1)] + ["-" * (w + 1) + ":" for w in widths[1:]]) + "|"
        lines = ["| " + line(header, " | ") + " |", rule] + ["| " + line(r, " | ") + " |" for r in body]
    else:
        lines = [line(header, "  "), "  ".join("-" * w for w in widths)] + [line(r, "  ") for r in body]
    return "\n".join(lines)
