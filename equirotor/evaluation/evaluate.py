"""Flight-test evaluation of trained runs beside the geometric controller (SPEC section 8).

    ev = evaluate_runs(["runs/mod-emlp-td3-seeds-.../"], trajectory="figure8")
    print(ev.table())                 # the paper's Table "Comparison of flight performance"
    ev.save("runs/eval")              # eval_figure8.csv / .md / .json

Every run is flown on the same flight test (nominal vehicle, motor saturation on, start at rest at
the trajectory's first point) by its deterministic policy (:class:`PolicyController`); the
geometric controller flies it too and is always the first row. Runs of one configuration
(framework, network family, CTDE/DTDE, algorithm; see :func:`equirotor.evaluation.runs.group_runs`)
are aggregated: each metric's mean over the seeds and its *sample* standard deviation (ddof = 1;
undefined, shown blank, for a single seed). A flight that diverges (non-finite state) is counted in
``n_failed`` and left out of the mean, and the table says so.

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

from ..dynamics import QuadParams
from ..tasks import get_trajectory
from .flight import fly
from .flightlog import FlightLog
from .metrics import METRIC_COLUMNS, METRIC_KEYS, PAPER_SIM_ROWS, flight_metrics
from .policy import PolicyController
from .runs import RunGroup, RunInfo, find_runs, group_runs

__all__ = [
    "FlownRun", "TableRow", "Evaluation", "evaluate_runs", "aggregate_metrics", "format_evaluation_table",
    "default_out_dir", "BASELINE_LABEL", "DEFAULT_EVAL_DIR",
]

BASELINE_LABEL = "Geometric"
DEFAULT_EVAL_DIR = Path("runs") / "eval"

METRIC_UNITS = {"ex_rmse_cm": "cm", "ev_rmse_cms": "cm/s", "eW_rmse_degs": "deg/s", "eb1_rmse_deg": "deg",
                "f_mean_N": "N", "M3_absmax_Nm": "N m"}


@dataclass
class FlownRun:
    """One flight: a run's policy (``run``) or the baseline (``run`` None).

    log: the flight log (None if the flight diverged); metrics: its SPEC-8 metrics (None if it
    diverged); error: why it failed (None if it did not).
    """

    label: str
    run: RunInfo | None
    log: FlightLog | None
    metrics: dict | None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.metrics is not None


@dataclass
class TableRow:
    """One table row: the baseline, one configuration (several seeds) or a paper reference row.

    kind: "baseline" | "policy" | "paper". mean / std: {metric key: float} (std nan for n < 2 and for
    the baseline / paper rows; mean nan when every flight failed). n: flights in the mean;
    n_failed: diverged flights (not in the mean). flights: the flights behind the row.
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

    @property
    def seeds(self) -> list:
        return [f.run.seed for f in self.flights if f.run is not None]

    def representative(self) -> FlownRun | None:
        """The flight with the median e_x RMSE (lower median for an even count); None if none flew."""
        ok = [f for f in self.flights if f.ok and f.log is not None]
        if not ok:
            return None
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
                         name=base.name)
        self.members = list(members)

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
    return (c.framework, c.action_scale, c.obs_scale, c.alpha, c.beta)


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


def _fly_group(group: RunGroup, trajectory, fly_kw, batch: bool) -> list[FlownRun]:
    controllers = [r.controller() for r in group.runs]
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
                        one.meta.update(controller=group.label, run=str(group.runs[i].path), n=1)
                        out[i] = FlownRun(group.label, group.runs[i], one, flight_metrics(one))
                    continue
            for i in members:
                out[i] = _fly_one(group.label, group.runs[i], _PolicyBatch([controllers[i]]), trajectory, kw)
                if out[i].log is not None:
                    out[i].log.meta["run"] = str(group.runs[i].path)
    return out


@dataclass
class Evaluation:
    """The outcome of :func:`evaluate_runs`: rows (baseline first) and what was flown."""

    trajectory: str
    duration: float
    saturate: bool
    rows: list

    @property
    def baseline(self) -> TableRow:
        return next(r for r in self.rows if r.kind == "baseline")

    def policy_rows(self) -> list:
        return [r for r in self.rows if r.kind == "policy"]

    def with_paper_rows(self) -> list:
        """The rows followed by the paper's simulation rows (SPEC 8; figure-eight numbers)."""
        nan = {k: math.nan for k in METRIC_KEYS}
        paper = [TableRow(label=k, kind="paper", mean=dict(v), std=dict(nan), n=1) for k, v in PAPER_SIM_ROWS.items()]
        return list(self.rows) + paper

    def title(self) -> str:
        return (f"Flight test '{self.trajectory}': {self.duration:.2f} s at 200 Hz, nominal vehicle, "
                f"motor saturation {'on' if self.saturate else 'off'}")

    def table(self, style: str = "plain", paper: bool = False) -> str:
        return format_evaluation_table(self.with_paper_rows() if paper else self.rows, style=style)

    def notes(self, paper: bool = False) -> list[str]:
        out = ["mean ± sample standard deviation (ddof = 1) over the seeds of a configuration "
               "(one seed: no ±); e_x, e_v, e_W, e_b1: RMSE over the flight"]
        for r in self.rows:
            if r.n_failed:
                errs = "; ".join(f.error for f in r.flights if f.error)
                out.append(f"{r.label}: {r.n_failed} of {r.n + r.n_failed} flights diverged and are not in the mean "
                           f"({errs})")
            for n in r.notes:
                out.append(f"{r.label}: {n}")
        if paper:
            out.append("paper rows: the paper's simulation results on its figure-eight test (SPEC 8), quoted"
                       + ("" if self.trajectory == "figure8" else f"; not comparable with '{self.trajectory}'"))
        return out

    def to_dict(self, paper: bool = False) -> dict:
        """JSON-ready: {"rows": {label: {metric: mean}}, "std": {label: {metric: std | None}}, ...};
        nan is written as null."""
        rows = self.with_paper_rows() if paper else self.rows

        def clean(d):
            return {k: (None if not math.isfinite(float(d[k])) else float(d[k])) for k in METRIC_KEYS}

        details = {}
        for r in rows:
            details[r.label] = {
                "kind": r.kind, "n": r.n, "n_failed": r.n_failed, "seeds": r.seeds,
                "runs": [str(f.run.path) for f in r.flights if f.run is not None],
                "per_run": [{"run": None if f.run is None else str(f.run.path),
                             "seed": None if f.run is None else f.run.seed,
                             "metrics": None if f.metrics is None else clean(f.metrics), "error": f.error}
                            for f in r.flights],
                "notes": list(r.notes),
            }
        return {
            "trajectory": self.trajectory, "duration_s": self.duration, "saturate": self.saturate,
            "metric_keys": list(METRIC_KEYS), "units": dict(METRIC_UNITS),
            "rows": {r.label: clean(r.mean) for r in rows},
            "std": {r.label: clean(r.std) for r in rows},
            "details": details,
        }

    def csv_text(self, paper: bool = False) -> str:
        rows = self.with_paper_rows() if paper else self.rows
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["label", "kind", "n", "n_failed", "seeds"] + [c for k in METRIC_KEYS for c in (k, f"{k}_std")])

        def num(v):
            return "" if not math.isfinite(float(v)) else f"{float(v):.6g}"

        for r in rows:
            w.writerow([r.label, r.kind, r.n, r.n_failed, " ".join(str(s) for s in r.seeds)]
                       + [c for k in METRIC_KEYS for c in (num(r.mean[k]), num(r.std[k]))])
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
        paths["csv"].write_text(self.csv_text(paper=paper), encoding="utf-8")
        paths["md"].write_text(self.markdown(paper=paper), encoding="utf-8")
        paths["json"].write_text(json.dumps(self.to_dict(paper=paper), indent=2), encoding="utf-8")
        return paths


def _cell(mean: float, std: float, fmt: str) -> str:
    if not math.isfinite(mean):
        return "n/a"
    s = fmt.format(mean)
    if math.isfinite(std):
        s += " ± " + fmt.format(std)
    return s


def format_evaluation_table(rows: list, style: str = "plain") -> str:
    """Rows (:class:`TableRow`) as an aligned text ("plain") or Markdown table, cells "mean ± std"."""
    if style not in ("plain", "markdown"):
        raise ValueError(f"table style must be 'plain' or 'markdown', got {style!r}")
    if not rows:
        raise ValueError("format_evaluation_table needs at least one row")
    header = ["controller"] + [METRIC_COLUMNS[k][0] for k in METRIC_KEYS]
    body = []
    for r in rows:
        label = r.label + (f" [{r.n_failed} diverged]" if r.n_failed else "")
        body.append([label] + [_cell(float(r.mean[k]), float(r.std[k]), METRIC_COLUMNS[k][1]) for k in METRIC_KEYS])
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


def evaluate_runs(runs=(), trajectory="figure8", duration: float | None = None, params: QuadParams | None = None,
                  saturate: bool = True, baseline: str = "geometric", batch: bool = True, progress=None) -> Evaluation:
    """Fly the baseline and every run on ``trajectory`` and build the table rows.

    Args:
        runs: run directories (or folders of them, see :func:`find_runs`) or :class:`RunInfo` objects.
        trajectory: registered trajectory name (or a Trajectory object).
        duration: flight length [s]; None: the trajectory's own (figure8: 30 s, three laps).
        params: vehicle of the simulator (default nominal, as SPEC 8 evaluates).
        saturate: motor saturation (SPEC default on).
        baseline: registered controller flown as the baseline row (default "geometric", SPEC 8).
        batch: fly the seeds of a configuration as one batch of vehicles (identical results, faster).
        progress: optional callable(str) told what is being flown.
    """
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
                     std={k: math.nan for k in METRIC_KEYS}, n=1, flights=[base])]
    for g in groups:
        say(f"flying {g.label}: {g.n} run(s)")
        flights = _fly_group(g, traj, fly_kw, batch)
        ok = [f.metrics for f in flights if f.ok]
        mean, std = aggregate_metrics(ok)
        rows.append(TableRow(label=g.row_label, kind="policy", mean=mean, std=std, n=len(ok),
                             n_failed=len(flights) - len(ok), group=g, flights=flights, notes=list(g.notes)))
    used = base.log.meta["duration"]
    return Evaluation(trajectory=traj.name, duration=float(used), saturate=bool(saturate), rows=rows)
