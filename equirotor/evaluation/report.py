"""One self-contained HTML page of an evaluation: the flight-test table (baseline included), the
learning curves across seeds, interactive 3-D trajectories and per-flight figures.

    build_report(["runs/mod-emlp-td3-seeds-.../"], "report.html", trajectory="figure8")

Self-contained and offline: plotly.js is embedded inline once (no CDN, no network access at view
time); matplotlib figures are embedded as base64 PNG data URIs. The page records any JavaScript
error or console error/warning into a visible banner (``#page-errors``) and, once loaded, states how
many plotly figures rendered in ``#render-status`` (``data-figures``, ``data-errors``), so a viewer,
and the browser test, can tell a broken page from a good one.
"""
from __future__ import annotations

import datetime as _dt
import html
import json
import math
from pathlib import Path

import numpy as np

from .. import __version__
from .evaluate import METRIC_UNITS, Evaluation, TableRow, evaluate_runs
from .flightlog import _atomic_write
from .metrics import METRIC_COLUMNS, METRIC_CONVENTIONS, metric_keys
from .plots import (
    BAND_SIGMA, CURVE_COLUMNS, EMA_WEIGHT, figure_png_base64, flight_path_figure, group_curve_stats,
    learning_curves_figure, smoothing_caption, time_series_figure,
)
from .runs import find_runs, framework_colour, group_runs

__all__ = ["build_report", "render_report", "MAX_3D_POINTS"]

MAX_3D_POINTS = 3000
"""Samples per trace in the interactive 3-D view (every k-th sample; the tables use all samples)."""

_BASELINE_COLOUR = "tab:gray"
_REFERENCE_COLOUR = "tab:olive"  # actors that are no run of this package (the released ones, --actors)

# Records errors before anything else runs, so that a failure while loading plotly.js shows too.
_ERROR_HOOK = """<script>
(function () {
  var errors = [];
  function show() {
    var box = document.getElementById('page-errors');
    if (box && errors.length) { box.hidden = false; box.textContent = 'Errors on this page:\\n' + errors.join('\\n'); }
    var st = document.getElementById('render-status');
    if (st) { st.setAttribute('data-errors', String(errors.length)); }
  }
  function record(kind, args) {
    var parts = [];
    for (var i = 0; i < args.length; i++) { parts.push(String(args[i])); }
    errors.push(kind + ': ' + parts.join(' '));
    show();
  }
  window.__reportErrors = errors;
  window.addEventListener('error', function (e) { record('error', [e.message, (e.filename || '') + ':' + (e.lineno ||
  '')]); });
  window.addEventListener('unhandledrejection', function (e) { record('unhandled rejection', [e.reason]); });
  ['error', 'warn'].forEach(function (level) {
    var original = console[level];
    console[level] = function () { record('console.' + level, arguments); if (original) { original.apply(console,
    arguments); } };
  });
  document.addEventListener('DOMContentLoaded', show);
})();
</script>"""

_STATUS_SCRIPT = """<script>
window.addEventListener('load', function () {
  setTimeout(function () {
    var figs = document.querySelectorAll('.plotly-graph-div');
    var rendered = 0;
    figs.forEach(function (d) { if (d.classList.contains('js-plotly-plot') && d.querySelector('.main-svg')) {
    rendered++; } });
    var st = document.getElementById('render-status');
    st.setAttribute('data-figures', String(figs.length));
    st.setAttribute('data-rendered', String(rendered));
    st.setAttribute('data-errors', String(window.__reportErrors.length));
    st.textContent = rendered + ' of ' + figs.length + ' interactive figure(s) rendered; ' +
      window.__reportErrors.length + ' error(s).';
  }, 0);
});
</script>"""

_CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 2em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
tr.baseline td { font-weight: bold; background: #f3f3f3; }
tr.paper td { color: #555; font-style: italic; }
tr.released td, tr.foreign td { color: #234; }
tr.crashed td:nth-child(3) { color: #b00; font-weight: bold; }
.caption { color: #555; font-size: 0.9em; max-width: 60em; }
.errors { background: #fdd; border: 1px solid #c00; padding: 0.6em; white-space: pre-wrap; }
.status { color: #555; font-size: 0.85em; }
img { max-width: 100%; height: auto; }
details { margin: 0.6em 0; } summary { cursor: pointer; font-weight: bold; }
code { background: #f5f5f5; padding: 0 0.2em; }
"""


def _hex(colour: str) -> str:
    from matplotlib.colors import to_hex

    return to_hex(colour)


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _cell(mean, std, fmt) -> str:
    mean, std = float(mean), float(std)
    if not math.isfinite(mean):
        return "–"  # no flight in the mean (all crashed or diverged)
    return fmt.format(mean) + (f" ± {fmt.format(std)}" if math.isfinite(std) else "")


def _metrics_table(rows: list, metric: str = "paper") -> str:
    keys = metric_keys(metric)
    head = "".join(f"<th>{_e(METRIC_COLUMNS[k][0])}</th>" for k in keys)
    out = [f"<table class='metrics'><thead><tr><th>controller</th><th>n</th><th>crashed</th>{head}</tr></thead>"
           "<tbody>"]
    for r in rows:
        label = r.label + (f" [{r.n_failed} diverged]" if getattr(r, "n_failed", 0) else "")
        n = "" if r.kind == "paper" else str(r.n)
        crashed = r.crashed_text()
        cls = r.kind + (" crashed" if getattr(r, "n_crashed", 0) else "")
        cells = "".join(f"<td>{_e(_cell(r.mean[k], r.std[k], METRIC_COLUMNS[k][1]))}</td>" for k in keys)
        out.append(f"<tr class='{_e(cls)}'><td>{_e(label)}</td><td>{n}</td><td>{_e(crashed)}</td>{cells}</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _img(fig, alt: str, dpi: int) -> str:
    return f"<img alt='{_e(alt)}' src='data:image/png;base64,{figure_png_base64(fig, dpi=dpi)}'>"


def _flown(evaluation: Evaluation) -> list:
    """[(row, representative flight)] for the rows with a flight to show."""
    out = []
    for r in evaluation.rows:
        f = r.representative()
        if f is not None:
            out.append((r, f))
    return out


def _flight_status(flight) -> str:
    if not flight.ok:
        return f"diverged: {flight.error}"
    return f"crashed at {flight.crash_time_s:.2f} s" if flight.crashed else "ok"


def _flight_caption(row: TableRow, flight) -> str:
    if flight.crashed:
        return _flight_caption_base(row, flight) + f" — crashed at {flight.crash_time_s:.2f} s"
    return _flight_caption_base(row, flight)


def _flight_caption_base(row: TableRow, flight) -> str:
    if row.kind == "baseline" or flight.run is None:
        return row.label
    name = row.group.label if row.group is not None else row.label
    if row.n > 1:
        return f"{name} — seed {flight.run.seed} (median e_x RMSE of {row.n} seeds)"
    return f"{name} — seed {flight.run.seed}"


def _trajectory_figure(evaluation: Evaluation, max_points: int) -> tuple[str, int]:
    """The interactive 3-D view (HTML div) and the decimation stride used."""
    import plotly.graph_objects as go

    flown = _flown(evaluation)
    ref_log = evaluation.baseline.flights[0].log
    n_t = ref_log.n_samples
    stride = max(1, int(math.ceil(n_t / max_points)))
    sl = slice(None, None, stride)
    up = np.array([1.0, 1.0, -1.0])  # altitude = -z (e3 down)
    r = ref_log.x_d[sl, 0] * up
    eb1_max = max(float(np.degrees(np.abs(f.log.eb1)).max()) for _, f in flown)
    traces = [go.Scatter3d(x=r[:, 0], y=r[:, 1], z=r[:, 2], mode="lines", name="reference",
                           line=dict(color="black", dash="dot", width=3), hoverinfo="skip")]
    for row, f in flown:
        p = f.log.x[sl, 0] * up
        t = f.log.t[sl]
        eb1 = np.degrees(np.abs(f.log.eb1[sl, 0]))
        colour = _hex(framework_colour(row.group.framework_label) if row.group is not None else
                      _BASELINE_COLOUR if row.kind == "baseline" else _REFERENCE_COLOUR)
        text = [f"t = {a:.2f} s, |e_b1| = {b:.2f} deg" for a, b in zip(t, eb1)]
        name = _flight_caption(row, f)
        traces.append(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines", name=name,
                                   line=dict(color=colour, width=4), text=text, hoverinfo="text+name"))
        traces.append(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines", name=name + " (|e_b1|)",
                                   visible=False, text=text, hoverinfo="text+name", showlegend=False,
                                   line=dict(color=eb1, colorscale="Viridis", cmin=0.0, cmax=max(eb1_max, 1e-6),
                                             width=5, colorbar=dict(title=dict(text="|e_b1| (deg)")))))
    k = len(flown)
    buttons = [dict(label="all controllers", method="update",
                    args=[{"visible": [True] + [True, False] * k}, {"showlegend": True}])]
    for i, (row, _) in enumerate(flown):
        vis = [True] + [False] * (2 * k)
        vis[2 + 2 * i] = True
        buttons.append(dict(label=f"{row.label}: colour by |e_b1|", method="update", args=[{"visible": vis}]))
    fig = go.Figure(traces)
    fig.update_layout(
        height=650, margin=dict(l=0, r=0, t=40, b=0),
        title=dict(text=f"{evaluation.trajectory}: flight paths against the reference (dotted)"),
        scene=dict(xaxis_title="x (m)", yaxis_title="y (m)", zaxis_title="altitude −z (m)", aspectmode="data"),
        updatemenus=[dict(buttons=buttons, direction="down", x=0.0, xanchor="left", y=1.0, yanchor="top")],
        legend=dict(x=0.8, y=0.95),
    )
    div = fig.to_html(full_html=False, include_plotlyjs=False, div_id="trajectories-3d",
                      config={"displaylogo": False, "responsive": True})
    return div, stride


def _curves_section(groups, column: str, weight: float, dpi: int) -> str:
    if not groups:
        return "<p>No training runs given: no learning curves.</p>"
    stats = group_curve_stats(groups, column, weight)
    if not stats:
        return "<p>None of the runs has an eval.csv: no learning curves.</p>"
    fig = learning_curves_figure(stats, column, weight)
    parts = [_img(fig, "learning curves", max(dpi, 100)),
             f"<p class='caption'>{_e(smoothing_caption(weight, BAND_SIGMA))}. y: "
             f"{_e(CURVE_COLUMNS.get(column, column).replace(chr(10), ' '))} (eval.csv column <code>{_e(column)}</code>; "
             "10 evaluation episodes without exploration noise per point, docs/definitions.md §8). x: environment steps "
             "(vehicle-steps).</p>"]
    interp = [g.label for g, s in stats if s.interpolated]
    if interp:
        parts.append(f"<p class='caption'>Seeds of {_e(', '.join(interp))} share fewer than two evaluation steps; "
                     "their smoothed curves were linearly interpolated onto a common grid.</p>")
    # the last evaluation of every seed, raw (unsmoothed): what the curve ends at
    rows = ["<table><thead><tr><th>configuration</th><th>seeds</th><th>last step</th>"
            f"<th>last {_e(column)} (raw, mean ± std over seeds)</th><th>last crash rate</th></tr></thead><tbody>"]
    for g, _ in stats:
        curves = [r.curve() for r in g.runs if r.has_curve]
        last = np.array([c[column][-1] for c in curves])
        crash = [c.columns["crash_rate"][-1] for c in curves if "crash_rate" in c.columns]
        std = float(last.std(ddof=1)) if len(last) > 1 else math.nan
        steps = sorted({int(c.steps[-1]) for c in curves})
        rows.append(f"<tr><td>{_e(g.label)}</td><td>{len(curves)}</td><td>{_e(', '.join(map(str, steps)))}</td>"
                    f"<td>{_e(_cell(last.mean(), std, '{:.4g}'))}</td>"
                    f"<td>{_e(f'{np.mean(crash):.2f}' if crash else 'n/a')}</td></tr>")
    rows.append("</tbody></table>")
    parts.append("".join(rows))
    return "".join(parts)


def _plain_table(heading: str, header, rows, caption: str = "") -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in r) + "</tr>" for r in rows)
    cap = f"<p class='caption'>{_e(caption)}</p>" if caption else ""
    return f"<h2>{_e(heading)}</h2><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{cap}"


def render_report(evaluation: Evaluation, groups=(), title: str | None = None, column: str = "return_mean",
                  weight: float = EMA_WEIGHT, timeseries: bool = True, max_points: int = MAX_3D_POINTS,
                  dpi: int = 80, tables=(), extra=()) -> str:
    """The report page (HTML text) for an :class:`Evaluation` and the run groups behind it.

    tables: [(heading, header cells, rows of cells, caption)] shown first (e.g. a sweep's grid).
    extra: further :class:`Evaluation` of the same runs on other trajectories; each adds its table."""
    import plotly.offline

    if not isinstance(evaluation, Evaluation):
        raise ValueError(f"render_report needs an Evaluation (evaluate_runs), got {type(evaluation).__name__}")
    if int(max_points) < 2:
        raise ValueError(f"max_points must be >= 2, got {max_points!r}")
    groups = list(groups)
    title = title or f"equirotor evaluation: {evaluation.trajectory}"
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = [f"<h1>{_e(title)}</h1>",
            "<div id='page-errors' class='errors' hidden></div>",
            "<p class='status' id='render-status' data-figures='0' data-rendered='0' data-errors='0'>"
            "interactive figures not rendered (JavaScript disabled?)</p>",
            f"<p class='caption'>Generated {_e(now)} by equirotor {_e(__version__)}. "
            f"{_e(evaluation.title())}.</p>"]

    for heading, header, rows, caption in tables:
        body.append(_plain_table(heading, header, rows, caption))

    # runs
    runs = [f for r in evaluation.rows if r.kind == "policy" for f in r.flights]
    if runs:
        items = "".join(f"<tr><td>{_e(f.label)}</td><td>{f.run.seed}</td><td><code>{_e(f.run.path)}</code></td>"
                        f"<td>{_e(_flight_status(f))}</td></tr>" for f in runs)
        body.append("<h2>Runs</h2><table><thead><tr><th>configuration</th><th>seed</th><th>run directory</th>"
                    f"<th>flight</th></tr></thead><tbody>{items}</tbody></table>")

    # table
    body.append("<h2>Flight test</h2>")
    body.append(f"<p class='caption'>{_e(METRIC_CONVENTIONS[evaluation.metric])} (docs/definitions.md §8).</p>")
    body.append(_metrics_table(evaluation.rows, evaluation.metric))
    body.append("<ul class='caption'>" + "".join(f"<li>{_e(n)}</li>" for n in evaluation.notes()) +
                "<li>units: " + _e(", ".join(f"{k} [{u}]" for k, u in METRIC_UNITS.items())) + "</li></ul>")
    if evaluation.trajectory == "figure8" and evaluation.metric == "paper":
        paper = [r for r in evaluation.with_paper_rows() if r.kind == "paper"]
        body.append("<p class='caption'>For reference, the paper's simulation rows (docs/definitions.md §8; quoted, not "
                    "re-computed here; the paper's convention, as the table above):</p>" + _metrics_table(paper))
    for ev in extra:
        if not isinstance(ev, Evaluation):
            raise ValueError(f"render_report extra needs Evaluation objects, got {type(ev).__name__}")
        body.append(f"<h2>Flight test: {_e(ev.trajectory)}</h2><p class='caption'>{_e(ev.title())}.</p>")
        body.append(_metrics_table(ev.rows, ev.metric))
        body.append("<ul class='caption'>" + "".join(f"<li>{_e(n)}</li>" for n in ev.notes()) + "</ul>")

    # learning curves
    body.append("<h2>Learning curves</h2>")
    body.append(_curves_section(groups, column, weight, dpi))

    # trajectories
    body.append("<h2>Trajectories</h2>")
    div, stride = _trajectory_figure(evaluation, int(max_points))
    body.append(div)
    n_t = evaluation.baseline.flights[0].log.n_samples
    shown = f"all of its {n_t} samples" if stride == 1 else f"every {stride}th of its {n_t} samples"
    body.append(f"<p class='caption'>Interactive (drag to rotate). Altitude is −z (e3 points down). Each "
                f"path shows {shown} (no smoothing); "
                "the menu at the top left colours one path by its heading error |e_b1|. For configurations "
                "with several seeds the seed with the median e_x RMSE is shown.</p>")

    # per-flight figures
    body.append("<h2>Flights</h2>")
    for row, f in _flown(evaluation):
        cap = _flight_caption(row, f)
        parts = [f"<details{' open' if row.kind == 'baseline' else ''}><summary>{_e(cap)}</summary>",
                 _img(flight_path_figure(f.log, title=cap), f"3-D path of {cap}", dpi)]
        if timeseries:
            parts.append(_img(time_series_figure(f.log, title=cap), f"time series of {cap}", dpi))
        parts.append("</details>")
        body.append("".join(parts))

    plotly_js = plotly.offline.get_plotlyjs()
    meta = json.dumps({"trajectory": evaluation.trajectory, "duration_s": evaluation.duration})
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'><title>{_e(title)}</title>"
            f"<style>{_CSS}</style>{_ERROR_HOOK}<script>{plotly_js}</script>"
            f"<script type='application/json' id='report-meta'>{_e(meta)}</script></head><body>"
            + "\n".join(body) + _STATUS_SCRIPT + "</body></html>\n")


def build_report(runs=(), out_path="report.html", trajectory="figure8", duration: float | None = None,
                 evaluation: Evaluation | None = None, title: str | None = None, column: str = "return_mean",
                 weight: float = EMA_WEIGHT, timeseries: bool = True, max_points: int = MAX_3D_POINTS,
                 progress=None, tables=(), extra_trajectories=(), feedforward: bool = False, metric: str = "paper",
                 released=None, foreign=()) -> Path:
    """Evaluate ``runs`` (unless ``evaluation`` is given) and write the report page to ``out_path``.

    Args:
        runs: run directories / folders of them (:func:`equirotor.evaluation.runs.find_runs`).
        out_path: the .html file written.
        trajectory, duration: the flight test (see :func:`evaluate_runs`).
        evaluation: an existing evaluation of the same runs (then nothing is flown again).
        column: eval.csv column of the learning curves (default return_mean, the return of definitions §8).
        weight: EMA weight of the learning curves (definitions §8: 0.85).
        timeseries: include each flight's time-series figure.
        max_points: samples per path in the interactive 3-D view.
        tables: summary tables shown first, [(heading, header, rows, caption)] (the CLI passes a
            sweep's grid here).
        extra_trajectories: further flight tests (e.g. ("circle", "hover")), one table each, of
            ``duration`` too (None: each trajectory's own).
        feedforward: fly the policies with the reference feed-forward (:func:`evaluate_runs`).
        metric: the tables' convention ("paper", default, or "norm"; :func:`evaluate_runs`).
        released: the paper authors' released actors as rows (:func:`evaluate_runs`); None (default):
            on the figure-eight, where the paper's rows are shown.
        foreign: further controller objects flown as rows of the main table (:func:`evaluate_runs`).
    """
    if released is None:
        released = getattr(trajectory, "name", trajectory) == "figure8"
    infos = find_runs(list(runs)) if runs else []
    groups = group_runs(infos)
    if evaluation is None:
        evaluation = evaluate_runs(infos, trajectory=trajectory, duration=duration, progress=progress,
                                   feedforward=feedforward, metric=metric, released=released, foreign=foreign)
    extra = [evaluate_runs(infos, trajectory=t, duration=duration, progress=progress, feedforward=feedforward,
                           metric=metric)
             for t in extra_trajectories if t != trajectory]
    page = render_report(evaluation, groups, title=title, column=column, weight=weight, timeseries=timeseries,
                         max_points=max_points, tables=tables, extra=extra)
    return _atomic_write(Path(out_path), lambda fh: fh.write(page.encode("utf-8")))
