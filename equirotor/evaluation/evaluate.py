"""Flight-test evaluation of trained runs beside the geometric controller (definitions §8).

    ev = evaluate_runs(["runs/mod-emlp-td3-seeds-.../"], trajectory="figure8")
    print(ev.table())                 # the paper's Table "Comparison of flight performance"
    ev.save("runs/eval")              # eval_figure8.csv / .md / .json

Every run is flown on the same flight test (nominal vehicle, motor saturation on, start at rest at
the trajectory's first point) by its deterministic policy (:class:`PolicyController`); the
geometric controller flies it too and is always the first row. Runs of one configuration
(framework, network family, CTDE/DTDE, algorithm; see :func:`equirotor.evaluation.runs.group_runs`)
are aggregated: each metric's mean over the seeds and its *sample* standard deviation (ddof = 1;
undefined, shown blank, for a single seed). A flight that crashes (the crash rule of
:mod:`equirotor.evaluation.crash`: it leaves the training envelope or tilts past 90 deg) is counted in
``n_crashed``, one that diverges (non-finite wrench) in ``n_failed``; neither is in the mean (all
crashed: NaN, "–" in the tables), and every table gives "k of n crashed" per row.

The seeds of one configuration fly together as one batch of vehicles (vehicle i flies run i's
actors), which gives exactly the per-run flights (each vehicle's dynamics, observations and
integrals are independent) at a fraction of the per-step overhead.
"""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..control.feedforward import feedforward_label
from ..dynamics import QuadParams
from ..tasks import get_trajectory
from ..tasks.trajectories import PARAMETERS
from .flight import fly
from .flightlog import FlightLog, _atomic_write
from .metrics import METRIC_COLUMNS, METRIC_CONVENTIONS, METRIC_KEYS, PAPER_SIM_ROWS, crashed_text, flight_metrics, metric_keys
from .policy import PolicyController
from .released import RELEASED_ENV, released_controllers
from .runs import RunGroup, RunInfo, find_runs, group_runs

__all__ = [
    "FlownRun", "TableRow", "Evaluation", "evaluate_runs", "aggregate_metrics", "format_evaluation_table",
    "default_out_dir", "BASELINE_LABEL", "DEFAULT_EVAL_DIR",
]

BASELINE_LABEL = "Geometric"
DEFAULT_EVAL_DIR = Path("runs") / "eval"

METRIC_UNITS = {"ex_rmse_cm": "cm", "ev_rmse_cms": "cm/s", "eW_rmse_degs": "deg/s", "eb1_rmse_deg": "deg",
                "f_mean_N": "N", "M3_absmax_Nm": "N m", "ex_axis_rmse_cm": "cm", "ev_axis_rmse_cms": "cm/s",
                "eW_axis_rmse_degs": "deg/s", "f_rms_N": "N"}


@dataclass
class FlownRun:
    """One flight: a run's policy (``run``) or the baseline (``run`` None).

    log: the flight log (None if the flight diverged); metrics: its flight metrics (definitions §8) (None if it
    diverged; NaN if it crashed); error: why it failed (None if it did not).
    """

    label: str
    run: RunInfo | None
    log: FlightLog | None
    metrics: dict | None
    error: str | None = None

    @property
    def ok(self) -> bool:
        """It flew to the end without diverging (it may still have crashed, see :attr:`crashed`)."""
        return self.metrics is not None

    @property
    def crashed(self) -> bool:
        return self.log is not None and bool(self.log.crashed.any())

    @property
    def crash_time_s(self) -> float | None:
        """Crash time [s], None without a crash."""
        return float(np.nanmin(self.log.crash_t)) if self.crashed else None

    @property
    def counted(self) -> bool:
        """In the row's mean: flew without diverging or crashing."""
        return self.ok and not self.crashed


@dataclass
class TableRow:
    """One table row: the baseline, one configuration (several seeds) or a paper reference row.

    kind: "baseline" | "policy" | "released" (the paper authors' actors, flown here) | "foreign" (other
    exported actors) | "paper". mean / std: {metric key: float} (std nan for n < 2 and for
    the baseline / paper rows; mean nan when every flight crashed or failed). n: flights in the mean;
    n_failed: diverged flights, n_crashed: crashed ones (neither in the mean). flights: the flights
    behind the row.
    """

    label: str
    kind: str
    mean: dict
    std: dict
    n: int
    n_failed: int = 0
    group: RunGroup | None = None
    flights: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    n_crashed: int = 0

    @property
    def n_flights(self) -> int:
        return self.n + self.n_failed + self.n_crashed

    def crashed_text(self) -> str:
        """"k of n" crashed; empty for the paper's rows (quoted, not flown)."""
        return "" if self.kind == "paper" else crashed_text(self.n_crashed, self.n_flights)

    @property
    def seeds(self) -> list:
        return [f.run.seed for f in self.flights if f.run is not None]

    def representative(self) -> FlownRun | None:
        """The flight with the median e_x RMSE (lower median for an even count) among those that did not
        crash; the first crashed one if all crashed; None if none flew."""
        ok = [f for f in self.flights if f.counted and f.log is not None]
        if not ok:
            return next((f for f in self.flights if f.log is not None), None)
        ok.sort(key=lambda f: f.metrics["ex_rmse_cm"])
        return ok[(len(ok) - 1) // 2]


def aggregate_metrics(metrics: list) -> tuple[dict, dict]:
    """({key: mean}, {key: sample std, ddof=1}) over a list of metric dicts; std nan for one entry,
    both nan for none."""
    if not metrics:
        nan = {k: math.nan for k in METRIC_KEYS}
        return nan, dict(nan)
    a = np.array([[float(m[k]) for k in METRIC_KEYS] for m in metrics])
    mean = a.mean(axis=0)
    std = a.std(axis=0, ddof=1) if a.shape[0] > 1 else np.full(len(METRIC_KEYS), math.nan)
    return dict(zip(METRIC_KEYS, mean.tolist())), dict(zip(METRIC_KEYS, std.tolist()))


class _PolicyBatch(PolicyController):
    """Several runs' policies flying one batch of vehicles: vehicle i uses member i's actors.

    The members must share framework, observation and action scaling and integral rates (then the
    observation / integral / wrench code is shared and exact per vehicle); only the actors differ.
    Non-finite actions (a diverged state, or NaN weights) raise FloatingPointError: a failed flight.
    """

    def __init__(self, members: list):
        base = members[0]
        for m in members[1:]:
            if _scales(m) != _scales(base):
                raise ValueError("batched policies must share framework, scales and integral rates")
        super().__init__(base.actors, base.framework, base.action_scale, base.obs_scale, base.alpha, base.beta,
                         feedforward=base.feedforward)
        self.name, self.members = base.name, list(members)

    def actions(self, obs: dict) -> dict:
        n = next(iter(obs.values())).shape[0]
        if n != len(self.members):
            raise ValueError(f"a batch of {len(self.members)} policies got {n} vehicles")
        parts = [m.actions({a: obs[a][i:i + 1] for a in self.agents}) for i, m in enumerate(self.members)]
        out = {a: np.concatenate([p[a] for p in parts], axis=0) for a in self.agents}
        for a, act in out.items():
            if not np.isfinite(act).all():
                raise FloatingPointError(f"policy returned non-finite actions for agent {a!r} "
                                         "(diverged state or non-finite weights)")
        return out


def _scales(c: PolicyController) -> tuple:
    return (c.framework, c.action_scale, c.obs_scale, c.alpha, c.beta, c.feedforward)


def _compatible_batches(controllers: list) -> list[list[int]]:
    """Indices of controllers that can share one batched flight."""
    batches: list = []
    for i, c in enumerate(controllers):
        for b in batches:
            if _scales(c) == _scales(controllers[b[0]]):
                b.append(i)
                break
        else:
            batches.append([i])
    return batches


def _fly_one(label, run, controller, trajectory, fly_kw) -> FlownRun:
    try:
        log = fly(controller, trajectory, **fly_kw)
    except FloatingPointError as e:
        return FlownRun(label, run, None, None, error=str(e))
    log.meta["controller"] = label
    return FlownRun(label, run, log, flight_metrics(log))


def _fly_group(group: RunGroup, trajectory, fly_kw, batch: bool, feedforward: bool = False) -> list[FlownRun]:
    controllers = [r.controller(feedforward=feedforward) for r in group.runs]
    label = feedforward_label(group.label, feedforward)
    out: list = [None] * len(controllers)
    dts = [r.dt() for r in group.runs]
    by_dt: dict = {}
    for i, dt in enumerate(dts):
        by_dt.setdefault(dt, []).append(i)
    for dt, idx in by_dt.items():
        kw = {**fly_kw, "dt": dt}
        sub = [controllers[i] for i in idx]
        for b in (_compatible_batches(sub) if batch else [[j] for j in range(len(sub))]):
            members = [idx[j] for j in b]
            if len(members) > 1:
                try:
                    log = fly(_PolicyBatch([controllers[i] for i in members]), trajectory, n=len(members), **kw)
                except FloatingPointError:
                    log = None  # one vehicle diverged: fly them one by one to see which
                if log is not None:
                    for v, i in enumerate(members):
                        one = log.take(v)
                        one.meta.update(controller=label, run=str(group.runs[i].path), n=1)
                        out[i] = FlownRun(label, group.runs[i], one, flight_metrics(one))
                    continue
            for i in members:
                out[i] = _fly_one(label, group.runs[i], _PolicyBatch([controllers[i]]), trajectory, kw)
                if out[i].log is not None:
                    out[i].log.meta["run"] = str(group.runs[i].path)
    return out


@dataclass
class Evaluation:
    """The outcome of :func:`evaluate_runs`: rows (baseline first) and what was flown
    (trajectory_params: the trajectory's shape parameters, SI units)."""

    trajectory: str
    duration: float
    saturate: bool
    rows: list
    trajectory_params: dict = field(default_factory=dict)
    feedforward: bool = False
    metric: str = "paper"

    def __post_init__(self) -> None:
        metric_keys(self.metric)  # a clear error for an unknown convention

    @property
    def baseline(self) -> TableRow:
        return next(r for r in self.rows if r.kind == "baseline")

    def policy_rows(self) -> list:
        return [r for r in self.rows if r.kind == "policy"]

    def with_paper_rows(self) -> list:
        """The rows followed by the paper's simulation rows (definitions §8; figure-eight numbers)."""
        nan = {k: math.nan for k in METRIC_KEYS}
        paper = [TableRow(label=k, kind="paper", mean={**nan, **v}, std=dict(nan), n=1) for k, v in PAPER_SIM_ROWS.items()]
        return list(self.rows) + paper

    def title(self) -> str:
        params = "".join(f", {k} = {v}" if isinstance(v, str) else f", {k} = {v:g}"
                         for k, v in _non_default(self.trajectory, self.trajectory_params).items())
        return (f"Flight test '{self.trajectory}'{params}: {self.duration:.2f} s at 200 Hz, nominal vehicle, "
                f"motor saturation {'on' if self.saturate else 'off'}"
                + (", policies with the reference feed-forward (+ff)" if self.feedforward else ""))

    def table(self, style: str = "plain", paper: bool = False) -> str:
        """The rows (and the paper's, with ``paper``) in this evaluation's convention (``metric``); the
        paper's rows exist only in the paper's convention, so ``paper`` needs ``metric="paper"``."""
        if paper and self.metric != "paper":
            raise ValueError("the paper's rows are in the paper's convention: use metric='paper' to print them")
        return format_evaluation_table(self.with_paper_rows() if paper else self.rows, style=style, metric=self.metric)

    def notes(self, paper: bool = False, legend: bool = True) -> list[str]:
        """What the table's reader needs: (with ``legend``) what the cells and "crashed" mean, then the
        crashes and divergences of each row, the groups' notes and (``paper``) where the paper rows come from."""
        legend_notes = [
            "mean ± sample standard deviation (ddof = 1) over the seeds of a configuration "
            "(one seed: no ±); " + METRIC_CONVENTIONS[self.metric] + " (docs/definitions.md §8); e_b1: RMSE over the flight",
            "crashed: flights that left the training envelope (|e_x| 1 m, |e_v| 4 m/s or |e_W| 2 pi rad/s in "
            "any component) or tilted past 90 deg (docs/design.md); every mean is over the flights that "
            "did not crash (– when all crashed)"]
        out = legend_notes if legend else []
        for r in self.rows:
            crashes = [f for f in r.flights if f.crashed]
            if crashes:
                when = ", ".join(("the flight" if f.run is None else f"seed {f.run.seed}") + f" at {f.crash_time_s:.2f} s"
                                 for f in crashes)
                out.append(f"{r.label}: {r.n_crashed} of {r.n_flights} flights crashed ({when}) and are not in the mean")
            if r.n_failed:
                errs = "; ".join(f.error for f in r.flights if f.error)
                out.append(f"{r.label}: {r.n_failed} of {r.n_flights} flights diverged and are not in the mean "
                           f"({errs})")
            for n in r.notes:
                out.append(f"{r.label}: {n}")
        if paper:
            out.append("paper rows: the paper's simulation results on its figure-eight test (docs/definitions.md §8), quoted"
                       + ("" if self.trajectory == "figure8" else f"; not comparable with '{self.trajectory}'"))
        return out

    def to_dict(self, paper: bool = False) -> dict:
        """JSON-ready: {"rows": {label: {metric: mean}}, "std": {label: {metric: std | None}},
        "crashed": {label: {"n_crashed", "n_flights", "text"}}, "details": ...}; nan is written as null
        (a row whose flights all crashed has null means)."""
        rows = self.with_paper_rows() if paper else self.rows

        def clean(d):
            return {k: (None if not math.isfinite(float(d[k])) else float(d[k])) for k in METRIC_KEYS}

        details = {}
        for r in rows:
            details[r.label] = {
                "kind": r.kind, "n": r.n, "n_failed": r.n_failed, "n_crashed": r.n_crashed,
                "n_flights": r.n_flights, "crashed": r.crashed_text(), "seeds": r.seeds,
                "runs": [str(f.run.path) for f in r.flights if f.run is not None],
                "per_run": [{"run": None if f.run is None else str(f.run.path),
                             "seed": None if f.run is None else f.run.seed,
                             "metrics": None if f.metrics is None else clean(f.metrics), "error": f.error,
                             "crashed": f.crashed, "crash_time_s": f.crash_time_s}
                            for f in r.flights],
                "notes": list(r.notes),
            }
        return {
            "trajectory": self.trajectory, "trajectory_params": dict(self.trajectory_params),
            "duration_s": self.duration, "saturate": self.saturate, "feedforward": self.feedforward,
            "metric_keys": list(METRIC_KEYS), "units": dict(METRIC_UNITS), "metric": self.metric,
            "table_keys": list(metric_keys(self.metric)),
            "rows": {r.label: clean(r.mean) for r in rows},
            "std": {r.label: clean(r.std) for r in rows},
            "crashed": {r.label: {"n_crashed": r.n_crashed, "n_flights": r.n_flights, "text": r.crashed_text()}
                        for r in rows if r.kind != "paper"},
            "details": details,
        }

    def csv_text(self, paper: bool = False) -> str:
        rows = self.with_paper_rows() if paper else self.rows
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["label", "kind", "n", "n_failed", "seeds"] + [c for k in METRIC_KEYS for c in (k, f"{k}_std")]
                   + ["n_crashed", "n_flights", "crashed"])

        def num(v):
            return "" if not math.isfinite(float(v)) else f"{float(v):.6g}"

        for r in rows:
            w.writerow([r.label, r.kind, r.n, r.n_failed, " ".join(str(s) for s in r.seeds)]
                       + [c for k in METRIC_KEYS for c in (num(r.mean[k]), num(r.std[k]))]
                       + ([r.n_crashed, r.n_flights, r.crashed_text()] if r.kind != "paper" else ["", "", ""]))
        return buf.getvalue()

    def markdown(self, paper: bool = False) -> str:
        lines = [f"**{self.title()}**", "", self.table("markdown", paper=paper), ""]
        lines += [f"- {n}" for n in self.notes(paper=paper)]
        return "\n".join(lines) + "\n"

    def save(self, out_dir, stem: str | None = None, paper: bool = False) -> dict:
        """Write <stem>.csv, <stem>.md and <stem>.json (stem default eval_<trajectory>) into ``out_dir``;
        returns {"csv": path, "md": path, "json": path}."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        stem = stem or f"eval_{self.trajectory}"
        paths = {"csv": out_dir / f"{stem}.csv", "md": out_dir / f"{stem}.md", "json": out_dir / f"{stem}.json"}
        for key, text in (("csv", self.csv_text(paper=paper)), ("md", self.markdown(paper=paper)),
                          ("json", json.dumps(self.to_dict(paper=paper), indent=2))):
            _atomic_write(paths[key], lambda fh, text=text: fh.write(text.encode("utf-8")))
        return paths


def _non_default(trajectory: str, params: dict) -> dict:
    """The parameters that differ from the trajectory's defaults (what a title needs to say)."""
    defaults = {p.name: p.default for p in PARAMETERS.get(trajectory, ())}

    def same(k, v):
        d = defaults[k]
        return v == d if isinstance(v, str) or isinstance(d, str) else abs(v - d) <= 1e-12 * max(1.0, abs(v))

    return {k: v for k, v in params.items() if k not in defaults or not same(k, v)}


def _cell(mean: float, std: float, fmt: str) -> str:
    if not math.isfinite(mean):
        return "–"  # no flight in the mean (all crashed or diverged)
    s = fmt.format(mean)
    if math.isfinite(std):
        s += " ± " + fmt.format(std)
    return s


def format_evaluation_table(rows: list, style: str = "plain", metric: str = "paper") -> str:
    """Rows (:class:`TableRow`) as an aligned text ("plain") or Markdown table, cells "mean ± std", in
    convention ``metric`` ("paper" or "norm"; :data:`~equirotor.evaluation.metrics.METRIC_SETS`)."""
    keys = metric_keys(metric)
    if style not in ("plain", "markdown"):
        raise ValueError(f"table style must be 'plain' or 'markdown', got {style!r}")
    if not rows:
        raise ValueError("format_evaluation_table needs at least one row")
    header = ["controller", "crashed"] + [METRIC_COLUMNS[k][0] for k in keys]
    body = []
    for r in rows:
        label = r.label + (f" [{r.n_failed} diverged]" if r.n_failed else "")
        body.append([label, r.crashed_text()]
                    + [_cell(float(r.mean[k]), float(r.std[k]), METRIC_COLUMNS[k][1]) for k in keys])
    if style == "markdown":
        header = [h.replace("|", "\\|") for h in header]
        body = [[c.replace("|", "\\|") for c in row] for row in body]
    widths = [max(len(row[i]) for row in [header] + body) for i in range(len(header))]

    def line(cells, sep):
        return sep.join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    if style == "markdown":
        rule = "|" + "|".join([":" + "-" * (widths[0] + 1)] + ["-" * (w + 1) + ":" for w in widths[1:]]) + "|"
        return "\n".join(["| " + line(header, " | ") + " |", rule] + ["| " + line(b, " | ") + " |" for b in body])
    return "\n".join([line(header, "  "), "  ".join("-" * w for w in widths)] + [line(b, "  ") for b in body])


def default_out_dir(runs) -> Path:
    """Where evaluate writes its tables by default: a folder ``eval`` next to the first run
    directory, or runs/eval without runs."""
    runs = list(runs)
    if not runs:
        return DEFAULT_EVAL_DIR
    first = runs[0].path if isinstance(runs[0], RunInfo) else Path(runs[0])
    return first.parent / "eval"


def _controller_row(ctrl, kind: str, traj, fly_kw, note: str) -> TableRow:
    """One flown row of a controller object that is no run of this package (``kind``: "released" or "foreign")."""
    f = _fly_one(ctrl.name, None, ctrl, traj, fly_kw)
    nan = {k: math.nan for k in METRIC_KEYS}
    return TableRow(label=ctrl.name, kind=kind, mean=dict(f.metrics) if f.counted else nan, std=dict(nan),
                    n=int(f.counted), n_failed=int(not f.ok), flights=[f], n_crashed=int(f.crashed), notes=[note])


def evaluate_runs(runs=(), trajectory="figure8", duration: float | None = None, params: QuadParams | None = None,
                  saturate: bool = True, baseline: str = "geometric", batch: bool = True, progress=None,
                  feedforward: bool = False, metric: str = "paper", released=False, foreign=()) -> Evaluation:
    """Fly the baseline and every run on ``trajectory`` and build the table rows.

    Args:
        runs: run directories (or folders of them, see :func:`find_runs`) or :class:`RunInfo` objects.
        trajectory: registered trajectory name (or a Trajectory object).
        duration: flight length [s]; None: the trajectory's own (figure8: 27 s, three laps).
        params: vehicle of the simulator (default nominal, as definitions §8 evaluates).
        saturate: motor saturation (default on, definitions §2).
        baseline: registered controller flown as the baseline row (default "geometric", definitions §8).
        batch: fly the seeds of a configuration as one batch of vehicles (identical results, faster).
        progress: optional callable(str) told what is being flown.
        feedforward: fly the policies with the reference feed-forward (definitions §9; rows
            labelled "+ff"); the baseline is flown as it is.
        metric: the tables' convention, "paper" (default: the paper's authors' per-axis RMSEs, in
            which the paper's rows are) or "norm" (:mod:`equirotor.evaluation.metrics`); every metric of
            both is computed and saved either way.
        released: also fly the paper authors' released actors (:mod:`equirotor.evaluation.released`,
            gym-rotor convention) as rows of their own: True finds them (a note says so when they are
            not found), a path names their folder, False (default) leaves them out.
        foreign: controller objects flown as rows of their own (e.g.
            :class:`~equirotor.evaluation.foreign.ForeignController`; labelled by their ``name``).
    """
    metric_keys(metric)
    traj = get_trajectory(trajectory)
    params = QuadParams() if params is None else params
    if not isinstance(params, QuadParams) or params.batch_size is not None:
        raise ValueError("params must be a scalar (one-vehicle) QuadParams: every run flies the same vehicle")
    runs = [runs] if isinstance(runs, (str, Path, RunInfo)) else list(runs)
    groups = group_runs(find_runs(runs) if runs else [])
    fly_kw = {"params": params, "duration": duration, "saturate": bool(saturate)}
    say = progress or (lambda msg: None)

    say(f"flying {baseline} on {traj.name}")
    base = _fly_one(BASELINE_LABEL, None, baseline, traj, fly_kw)
    if not base.ok:
        raise FloatingPointError(f"the {baseline} baseline diverged on {traj.name}: {base.error}")
    rows = [TableRow(label=BASELINE_LABEL, kind="baseline", mean=dict(base.metrics),
                     std={k: math.nan for k in METRIC_KEYS}, n=int(base.counted), flights=[base],
                     n_crashed=int(base.crashed))]
    for g in groups:
        say(f"flying {g.label}: {g.n} run(s)")
        flights = _fly_group(g, traj, fly_kw, batch, feedforward)
        counted = [f.metrics for f in flights if f.counted]
        mean, std = aggregate_metrics(counted)
        rows.append(TableRow(label=feedforward_label(g.row_label, feedforward), kind="policy", mean=mean, std=std,
                             n=len(counted), n_failed=sum(not f.ok for f in flights), group=g, flights=flights, notes=list(g.notes),
                             n_crashed=sum(f.crashed for f in flights)))
    extra = [(c, "foreign", "an actor exported elsewhere, flown under its own convention") for c in foreign]
    if released is not False:
        found = released_controllers(None if released is True else released, feedforward=feedforward)
        if not found:
            rows[0].notes.append(f"the paper authors' released actors were not found (set ${RELEASED_ENV} to their folder)")
        extra += [(c, "released", "the paper authors' released actors (gym-rotor convention), flown here")
                  for c in found.values()]
    for ctrl, kind, note in extra:
        say(f"flying {ctrl.name}")
        rows.append(_controller_row(ctrl, kind, traj, fly_kw, note))
    used = base.log.meta["duration"]
    return Evaluation(trajectory=traj.name, duration=float(used), saturate=bool(saturate), rows=rows,
                      trajectory_params=traj.params(), feedforward=bool(feedforward), metric=metric)
