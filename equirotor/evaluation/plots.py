"""Figures (matplotlib, Agg; PNG and SVG): learning curves across seeds, the 3-D flight path coloured
by the heading error (the paper's figure-eight figure) and time series of a flight.

Learning curves (definitions §8). For each configuration and each seed, the eval.csv column (default
``return_mean``: the sum over the 1000-step evaluation episode of the normalised per-step
r_eval = (-|e_x| - |e_b1|) mapped from [-2, 0] onto [0, 1]) is smoothed with an exponential moving
average of weight w = 0.85 *on that seed's own evaluation rows*,

    s_0 = y_0,     s_k = w s_{k-1} + (1 - w) y_k      (a missing value y_k = nan keeps s_{k-1}),

and only then aggregated over the seeds at each evaluation step: the curve is the mean of the
smoothed seeds, the band mean +- 2 sigma with sigma the sample standard deviation (ddof = 1) of the
smoothed seeds (no band for a single seed). Seeds are aggregated on the steps all of them evaluated
at; if they share fewer than two, each smoothed seed is linearly interpolated onto the union of
their steps inside the range every seed covers. Every learning-curve figure says so in its title.
The paper's peaks (:data:`equirotor.evaluation.curves.PAPER_PEAKS`) can be marked on a panel
(:func:`draw_paper_peaks`): a dashed line at each framework's peak and a star where the paper
reaches it, in the framework's colour.

Flight figures show the logged samples as they are (200 Hz, no smoothing, no decimation). The
inertial frame has e3 pointing down, so altitude is plotted as -z.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot, no global state); saving
uses the Agg (PNG) and SVG renderers.
"""
from __future__ import annotations

import base64
import io
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .flightlog import FlightLog
from .runs import ALGO_LABELS, ALGO_ORDER, EvalCurve, RunGroup, framework_colour

__all__ = [
    "EMA_WEIGHT", "BAND_SIGMA", "CURVE_COLUMNS", "CurveStats", "ema", "aggregate_curves", "group_curve_stats",
    "learning_curves_figure", "draw_learning_curves", "draw_paper_peaks", "PEAK_GID",
    "plot_learning_curves", "flight_path_figure", "plot_flight_path_3d",
    "time_series_figure", "plot_time_series", "save_figure", "figure_png_base64", "smoothing_caption",
]

EMA_WEIGHT = 0.85
BAND_SIGMA = 2.0

CURVE_COLUMNS = {
    "return_mean": "evaluation return\n(sum of normalised r_eval over the episode)",
    "benchmark": "evaluation score\n(mean normalised r_eval per step, in [0, 1])",
    "crash_rate": "crash rate of the evaluation episodes",
}


def ema(values, weight: float = EMA_WEIGHT) -> np.ndarray:
    """Exponential moving average s_k = w s_{k-1} + (1 - w) y_k, s_0 = y_0 (first finite value);
    nan entries keep the previous average (nan before the first finite value)."""
    w = float(weight)
    if not 0.0 <= w < 1.0:
        raise ValueError(f"EMA weight must be in [0, 1), got {weight!r}")
    y = np.asarray(values, dtype=np.float64)
    if y.ndim != 1:
        raise ValueError(f"ema needs a 1-D series, got shape {y.shape}")
    out = np.full_like(y, np.nan)
    s = math.nan
    for k, v in enumerate(y):  # a short serial recurrence (one value per evaluation)
        if math.isfinite(v):
            s = v if not math.isfinite(s) else w * s + (1.0 - w) * v
        out[k] = s
    return out


def smoothing_caption(weight: float = EMA_WEIGHT, sigma: float = BAND_SIGMA) -> str:
    return (f"EMA-smoothed per seed (weight {weight:g}) before averaging; line: mean over seeds, "
            f"band: ±{sigma:g}σ (sample std over seeds)")


@dataclass
class CurveStats:
    """One configuration's aggregated learning curve.

    steps (K,): env steps; mean, std (K,): over the smoothed seeds (std nan for n = 1);
    smoothed (n, K): each seed's EMA on the common steps; n: seeds; column; weight: EMA weight.
    """

    label: str
    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    smoothed: np.ndarray
    n: int
    column: str
    weight: float
    interpolated: bool = False


def aggregate_curves(curves, column: str = "return_mean", weight: float = EMA_WEIGHT, label: str = "") -> CurveStats:
    """Smooth each seed's curve (:func:`ema`) and aggregate over seeds (module docstring)."""
    curves = list(curves)
    if not curves:
        raise ValueError("aggregate_curves needs at least one curve")
    for c in curves:
        if not isinstance(c, EvalCurve):
            raise ValueError(f"aggregate_curves needs EvalCurve objects (load_eval_csv), got {type(c).__name__}")
    smoothed = [ema(c[column], weight) for c in curves]
    common = curves[0].steps
    for c in curves[1:]:
        common = np.intersect1d(common, c.steps)
    interpolated = False
    if len(common) >= min(2, min(len(c) for c in curves)):
        grid = common
        rows = [s[np.searchsorted(c.steps, grid)] for c, s in zip(curves, smoothed)]
    else:
        lo = max(int(c.steps[0]) for c in curves)
        hi = min(int(c.steps[-1]) for c in curves)
        if lo > hi:
            raise ValueError(f"curves of {label or 'one configuration'} cover disjoint step ranges; cannot aggregate")
        grid = np.unique(np.concatenate([c.steps for c in curves]))
        grid = grid[(grid >= lo) & (grid <= hi)]
        rows = [np.interp(grid, c.steps, s) for c, s in zip(curves, smoothed)]
        interpolated = True
    a = np.vstack(rows)
    mean = a.mean(axis=0)
    std = a.std(axis=0, ddof=1) if a.shape[0] > 1 else np.full(a.shape[1], np.nan)
    return CurveStats(label=label, steps=np.asarray(grid), mean=mean, std=std, smoothed=a, n=a.shape[0],
                      column=column, weight=float(weight), interpolated=interpolated)


def group_curve_stats(groups, column: str = "return_mean", weight: float = EMA_WEIGHT) -> list:
    """[(RunGroup, CurveStats)] for the groups whose runs have eval.csv (runs without one are left out
    of that group's aggregate; a group without any is left out)."""
    out = []
    for g in groups:
        if not isinstance(g, RunGroup):
            raise ValueError(f"group_curve_stats needs RunGroup objects (group_runs), got {type(g).__name__}")
        curves = [r.curve() for r in g.runs if r.has_curve]
        if curves:
            out.append((g, aggregate_curves(curves, column, weight, label=g.framework_label)))
    return out


def draw_learning_curves(ax, stats, sigma: float = BAND_SIGMA, title: str | None = None, ls: str | None = None,
                         start: dict | None = None, suffix: str = "", legend: bool = True) -> None:
    """Draw ``stats`` ([(RunGroup, CurveStats)]) on one matplotlib Axes: a line (+ band) per
    framework in the paper's colours, dashed for DTDE; the legend gives each line's seed count.

    ls: one line style for every line (e.g. "--" for runs continued past their budget); start:
    {framework label: env step} from which on that framework's curve is drawn (its earlier part left
    out); suffix: appended to each legend label; legend: draw the legend."""
    for g, s in stats:
        colour = g.colour
        style = ls if ls is not None else "--" if g.framework_label.endswith("-DTDE") else "-"
        keep = np.ones(len(s.steps), dtype=bool)
        if start and g.framework_label in start:
            keep = s.steps >= start[g.framework_label]
            if not keep.any():
                continue
        steps, mean, std = s.steps[keep], s.mean[keep], s.std[keep]
        band = "" if s.n > 1 else ", no band"
        ax.plot(steps, mean, color=colour, ls=style, lw=1.6, label=f"{g.framework_label} (n={s.n}{band}){suffix}")
        if s.n > 1:
            ax.fill_between(steps, mean - sigma * std, mean + sigma * std, color=colour, alpha=0.2 if ls is None else 0.1,
                            lw=0)
    if title is not None:
        ax.set_title(title)
    ax.set_xlabel("environment steps (vehicle-steps)")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(loc="lower right", fontsize=8)


PEAK_GID = "paper-peak:"
"""gid prefix of the markers :func:`draw_paper_peaks` draws ("paper-peak:Mod-EMLP")."""


def draw_paper_peaks(ax, peaks: dict, x_right: float | None = None, frameworks=None) -> list:
    """Mark the paper's peak of each framework on ``ax``: a thin dashed horizontal line at the peak
    and a star at (env steps, peak), both in the framework's colour; ``peaks``: {framework label:
    (peak, env steps)} (a row of :data:`equirotor.evaluation.curves.PAPER_PEAKS`).

    x_right: the right end of the data on the axis; a peak the paper reaches later is marked by a
    triangle pointing right at (x_right, peak) instead, so that a short run's axis is not stretched
    to the paper's horizon. frameworks: the labels to mark (default all of ``peaks``). Returns one
    (framework, x, peak, clipped) per marker; each marker's gid is :data:`PEAK_GID` + framework."""
    out = []
    for fw, (peak, at) in peaks.items():
        if frameworks is not None and fw not in frameworks:
            continue
        colour = framework_colour(fw)
        clipped = x_right is not None and at > x_right
        x = float(x_right) if clipped else float(at)
        ax.axhline(peak, color=colour, ls="--", lw=0.8, alpha=0.6, zorder=1)
        ax.plot([x], [peak], ls="none", marker=">" if clipped else "*", ms=9 if clipped else 11, color=colour,
                markeredgecolor="black", markeredgewidth=0.6, zorder=5, label="_nolegend_", gid=PEAK_GID + fw,
                clip_on=False)
        out.append((fw, x, float(peak), bool(clipped)))
    if out and ax.get_legend() is not None:  # one legend entry says what the marks are
        handles, labels = ax.get_legend_handles_labels()
        handles.append(Line2D([], [], color="gray", ls="--", lw=0.8, marker="*", ms=9, markeredgecolor="black",
                              markeredgewidth=0.6))
        labels.append("paper's peak (Fig. 5; ▶: reached later)")
        ax.legend(handles, labels, loc="lower right", fontsize=8)
    return out


def learning_curves_figure(stats, column: str = "return_mean", weight: float = EMA_WEIGHT,
                           sigma: float = BAND_SIGMA, peaks: dict | None = None) -> Figure:
    """One panel per algorithm, one line (+ band) per framework in the paper's colours.

    ``stats``: [(RunGroup, CurveStats)] as :func:`group_curve_stats` returns. ``peaks``: {algo:
    {framework: (peak, env steps)}} (:data:`equirotor.evaluation.curves.PAPER_PEAKS`) to mark on each
    panel the frameworks it shows (:func:`draw_paper_peaks`); only meaningful for the benchmark column.
    """
    stats = list(stats)
    if not stats:
        raise ValueError("no learning curves to plot (no run has an eval.csv)")
    algos = sorted({g.algo for g, _ in stats}, key=lambda a: (ALGO_ORDER.index(a) if a in ALGO_ORDER else 99, a))
    fig = Figure(figsize=(5.2 * len(algos), 4.2), layout="constrained")
    axes = fig.subplots(1, len(algos), sharey=True, squeeze=False)[0]
    for ax, algo in zip(axes, algos):
        mine = [(g, s) for g, s in stats if g.algo == algo]
        draw_learning_curves(ax, mine, sigma, title=ALGO_LABELS.get(algo, algo.upper()))
        if peaks and peaks.get(algo):
            draw_paper_peaks(ax, peaks[algo], x_right=max(float(s.steps[-1]) for _, s in mine),
                             frameworks={g.framework_label for g, _ in mine})
    axes[0].set_ylabel(CURVE_COLUMNS.get(column, column))
    caption = "Learning curves: " + smoothing_caption(weight, sigma)
    fig.suptitle(textwrap.fill(caption, width=int(60 * len(algos))), fontsize=10)
    return fig


def save_figure(fig: Figure, out_stem, formats=("png", "svg"), dpi: int = 120) -> list[Path]:
    """Save ``fig`` as <out_stem>.<fmt> for each format ("png", "svg"); returns the paths."""
    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        if fmt not in ("png", "svg"):
            raise ValueError(f"figure format must be 'png' or 'svg', got {fmt!r}")
        p = out_stem.with_name(out_stem.name + f".{fmt}")
        fig.savefig(p, format=fmt, dpi=dpi)
        paths.append(p)
    return paths


def figure_png_base64(fig: Figure, dpi: int = 100) -> str:
    """The figure as a base64-encoded PNG (for data: URIs)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def plot_learning_curves(groups, out_stem, column: str = "return_mean", weight: float = EMA_WEIGHT,
                         sigma: float = BAND_SIGMA, formats=("png", "svg"), peaks: dict | None = None) -> list[Path]:
    """Learning-curve figure of ``groups`` (:func:`equirotor.evaluation.runs.group_runs`) saved as PNG/SVG."""
    fig = learning_curves_figure(group_curve_stats(groups, column, weight), column, weight, sigma, peaks)
    return save_figure(fig, out_stem, formats)


# -- flights --------------------------------------------------------------------------------------
def _vehicle(log: FlightLog, vehicle: int) -> int:
    if not isinstance(log, FlightLog):
        raise ValueError(f"need a FlightLog, got {type(log).__name__}")
    if not (isinstance(vehicle, (int, np.integer)) and 0 <= vehicle < log.n_vehicles):
        raise ValueError(f"vehicle must be an index in [0, {log.n_vehicles - 1}], got {vehicle!r}")
    return int(vehicle)


def _flight_title(log: FlightLog, title: str | None) -> str:
    return title or f"{log.meta.get('controller', 'controller')} on {log.meta.get('trajectory', 'trajectory')}"


def flight_path_figure(log: FlightLog, vehicle: int = 0, title: str | None = None) -> Figure:
    """3-D path of one vehicle coloured by |e_b1| [deg], the reference as a dotted black line."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection  # registers the 3d projection too

    i = _vehicle(log, vehicle)
    p = log.x[:, i] * np.array([1.0, 1.0, -1.0])  # altitude = -z (e3 down)
    r = log.x_d[:, i] * np.array([1.0, 1.0, -1.0])
    eb1 = np.degrees(np.abs(log.eb1[:, i]))
    fig = Figure(figsize=(7.5, 6.0), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    ax.plot(r[:, 0], r[:, 1], r[:, 2], color="black", ls=":", lw=1.5, label="reference")
    if len(p) > 1:
        seg = np.stack([p[:-1], p[1:]], axis=1)
        lc = Line3DCollection(seg, cmap="viridis", lw=2.0)
        lc.set_array(0.5 * (eb1[:-1] + eb1[1:]))
        ax.add_collection(lc)
        cb = fig.colorbar(lc, ax=ax, shrink=0.7, pad=0.1)
        cb.set_label("heading error |e_b1| (deg)")
    ax.scatter(*p[0], color="black", marker="o", s=20, label="start")
    both = np.vstack([p, r])
    lo, hi = both.min(axis=0), both.max(axis=0)
    span = np.maximum(hi - lo, 0.05 * max(float((hi - lo).max()), 1e-3))
    mid = 0.5 * (lo + hi)
    for setter, m, s in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid, span):
        setter(m - 0.55 * s, m + 0.55 * s)
    ax.set_box_aspect(tuple(span / span.max()))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("altitude −z (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(_flight_title(log, title) + "\n(logged samples, no smoothing)", fontsize=10)
    return fig


def plot_flight_path_3d(log: FlightLog, out_stem, vehicle: int = 0, title: str | None = None,
                        formats=("png", "svg")) -> list[Path]:
    """:func:`flight_path_figure` saved as PNG/SVG."""
    return save_figure(flight_path_figure(log, vehicle, title), out_stem, formats)


def _param(params: dict, key: str, vehicle: int) -> float:
    """Vehicle ``vehicle``'s value of a logged parameter (scalar or per-vehicle list)."""
    a = np.asarray(params[key], dtype=np.float64).ravel()
    return float(a[vehicle] if a.size > 1 else a[0])


def time_series_figure(log: FlightLog, vehicle: int = 0, title: str | None = None) -> Figure:
    """Time series of one vehicle: x, v (with their references), Omega (with Omega_d = Omega - e_Omega),
    the nine entries R_ij = e_i . b_j and the four applied motor thrusts (with T_min, T_max)."""
    i = _vehicle(log, vehicle)
    t = log.t
    # fixed margins: a layout engine would re-solve 19 axes at every save (seconds per figure)
    fig = Figure(figsize=(12.0, 17.0))
    gs = fig.add_gridspec(7, 3, left=0.07, right=0.985, bottom=0.035, top=0.945, hspace=0.5, wspace=0.28)
    omega_d = log.Omega[:, i] - log.eW[:, i]
    series = [
        ("x", log.x[:, i], log.x_d[:, i], "m"),
        ("v", log.v[:, i], log.v_d[:, i], "m/s"),
        ("Ω", log.Omega[:, i], omega_d, "rad/s"),
    ]
    for row, (name, val, ref, unit) in enumerate(series):
        for c in range(3):
            ax = fig.add_subplot(gs[row, c])
            ax.plot(t, val[:, c], lw=1.2, label=name)
            ax.plot(t, ref[:, c], color="black", ls=":", lw=1.0, label="reference" if name != "Ω" else "Ω_d")
            ax.set_ylabel(f"{name}_{c + 1} ({unit})")
            ax.grid(alpha=0.3)
            if c == 0:
                ax.legend(fontsize=7, loc="best")
    for r_ in range(3):
        for c in range(3):
            ax = fig.add_subplot(gs[3 + r_, c])
            ax.plot(t, log.R[:, i, r_, c], lw=1.2, color="tab:purple")
            ax.set_ylim(-1.05, 1.05)
            ax.set_ylabel(f"R_{r_ + 1}{c + 1} = e{r_ + 1}·b{c + 1} (-)")
            ax.grid(alpha=0.3)
    ax = fig.add_subplot(gs[6, :])
    for m in range(4):
        ax.plot(t, log.T[:, i, m], lw=1.0, label=f"T{m + 1}")
    params = log.meta.get("params", {})
    if all(k in params for k in ("T_min", "m", "c_tw", "g")):
        t_max = _param(params, "c_tw", i) * _param(params, "m", i) * _param(params, "g", i) / 4.0  # definitions §2
        ax.axhline(_param(params, "T_min", i), color="black", ls="--", lw=0.8, label="T_min / T_max")
        ax.axhline(t_max, color="black", ls="--", lw=0.8)
    ax.set_ylabel("applied motor thrust (N)")
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=7, ncol=5, loc="best")
    ax.grid(alpha=0.3)
    for a in fig.axes[:-1]:
        a.set_xlabel("time (s)", fontsize=8)
    fig.suptitle(_flight_title(log, title) + " — logged samples, no smoothing\n"
                 "x, v: inertial frame (e3 down); Ω: body frame; R columns b1, b2, b3", fontsize=11)
    return fig


def plot_time_series(log: FlightLog, out_stem, vehicle: int = 0, title: str | None = None,
                     formats=("png", "svg")) -> list[Path]:
    """:func:`time_series_figure` saved as PNG/SVG."""
    return save_figure(time_series_figure(log, vehicle, title), out_stem, formats)
