"""equirotor evaluate and equirotor report: flight-test tables, figures and the HTML report."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .common import _add_flight_test_arguments, _expand_sweep_dirs, _foreign_rows, _safe_name, _trajectory


def add_evaluate_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "evaluate",
        help="fly trained runs and the geometric baseline on a trajectory; print and save the flight-test table (docs/definitions.md §8)",
        description="Fly every run's deterministic policy and the geometric controller (always the first "
        "row) on the same flight test (nominal vehicle, 200 Hz, motor saturation on) and print the paper's "
        "table: e_x, e_v, e_Omega, e_b1, thrust, max |M3| in the paper's convention (--metric), with 'k of n "
        "crashed' per row and the means over the flights that did not crash (crash rule: docs/design.md). "
        "--paper adds the paper's rows and the paper authors' released actors flown here; --actors adds actors "
        "exported elsewhere. The table is saved as CSV, Markdown and JSON (eval_<trajectory>.*) in --out.",
    )
    _add_flight_test_arguments(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the tables (default: 'eval' next to the first run, or runs/eval)")
    p.add_argument("--json", action="store_true",
                   help="print only one JSON object: rows keyed by label with the metric keys of both conventions "
                   "(plus std, details)")
    p.add_argument("--paper", action="store_true",
                   help="add the paper's simulation rows (figure-eight) and the released actors' rows to the table")
    p.add_argument("--no-saturate", action="store_true",
                   help="apply the commanded wrench without motor saturation (reference-code behaviour)")
    p.add_argument("--plots", action="store_true",
                   help="also save figures (PNG, SVG) in --out: learning curves, and the 3-D path and time "
                   "series of every row's flight (median-e_x seed)")
    p.set_defaults(func=_run_evaluate)
    return p


def _run_evaluate(args) -> int:
    from ..evaluation.evaluate import default_out_dir, evaluate_runs
    from ..evaluation.runs import find_runs, group_runs

    if args.paper and args.metric != "paper":
        raise ValueError("--paper prints the paper's rows, which are in the paper's convention: drop --metric norm")
    trajectory = _trajectory(args)
    foreign = _foreign_rows(args)
    runs = find_runs(_expand_sweep_dirs(args.run_dirs)[0]) if args.run_dirs else []
    ev = evaluate_runs(runs, trajectory=trajectory, duration=args.duration, saturate=not args.no_saturate,
                       progress=lambda msg: print(msg, file=sys.stderr), feedforward=args.feedforward,
                       metric=args.metric, released=(args.released or True) if args.paper else False, foreign=foreign)
    out = args.out if args.out is not None else default_out_dir(runs)
    paths = ev.save(out, paper=args.paper)
    figures = []
    if args.plots:
        from ..evaluation.plots import plot_flight_path_3d, plot_learning_curves, plot_time_series

        groups = group_runs(runs)
        if any(r.has_curve for r in runs):
            figures += plot_learning_curves(groups, out / "learning_curves")
        for row in ev.rows:
            f = row.representative()
            if f is not None:
                stem = _safe_name(f"{row.label}_{ev.trajectory}")
                figures += plot_flight_path_3d(f.log, out / f"path_{stem}", title=row.label)
                figures += plot_time_series(f.log, out / f"timeseries_{stem}", title=row.label)
    if args.json:
        print(json.dumps(ev.to_dict(paper=args.paper)))
        return 0
    print(ev.title())
    print(ev.table("plain", paper=args.paper))
    for note in ev.notes(paper=args.paper):
        print(f"  * {note}")
    print("tables: " + ", ".join(str(p) for p in paths.values()))
    if figures:
        print(f"figures: {len(figures)} files in {out}")
    return 0


def add_report_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "report",
        help="one self-contained HTML page: flight-test table, learning curves, interactive 3-D trajectories",
        description="Fly the runs and the geometric baseline (as 'evaluate' does) and write one self-contained "
        "HTML page (works offline: plotly.js and every figure are embedded) with the table, the learning "
        "curves across seeds, interactive 3-D trajectories and each flight's time series.",
    )
    _add_flight_test_arguments(p)
    p.add_argument("-o", "--out", type=Path, default=None, metavar="FILE.html",
                   help="the page written (default: report_<trajectory>.html in 'eval' next to the first run, "
                   "or runs/eval)")
    p.add_argument("--title", default=None, help="page title")
    p.add_argument("--column", default="return_mean", choices=("return_mean", "benchmark", "crash_rate"),
                   help="eval.csv column of the learning curves (default: return_mean, the return of docs/definitions.md §8)")
    p.add_argument("--no-timeseries", action="store_true", help="leave out the per-flight time-series figures")
    p.add_argument("--extra-trajectories", default=None, metavar="LIST",
                   help="also fly these trajectories (comma-separated, e.g. circle,hover; --duration applies "
                   "to them too) and add one flight-test table each")
    p.set_defaults(func=_run_report)
    return p


def _run_report(args) -> int:
    from ..evaluation.evaluate import default_out_dir
    from ..evaluation.report import build_report
    from ..evaluation.runs import find_runs

    # by name unless --param shapes it, so that --extra-trajectories can still tell it apart
    trajectory = _trajectory(args) if args.params else args.trajectory
    paths, sweeps = _expand_sweep_dirs(args.run_dirs) if args.run_dirs else ([], [])
    runs = find_runs(paths) if paths else []
    out = args.out if args.out is not None else default_out_dir(runs) / f"report_{_safe_name(args.trajectory)}.html"
    extra = [t.strip() for t in (args.extra_trajectories or "").split(",") if t.strip()]
    path = build_report(runs, out, trajectory=trajectory, duration=args.duration, title=args.title,
                        column=args.column, timeseries=not args.no_timeseries,
                        progress=lambda msg: print(msg, file=sys.stderr),
                        tables=[t for s in sweeps for t in s.grid_table()], extra_trajectories=extra,
                        feedforward=args.feedforward, metric=args.metric, foreign=_foreign_rows(args),
                        released=args.released if args.released is not None else None)
    print(f"report: {path} ({path.stat().st_size / 1e6:.1f} MB, self-contained)")
    return 0
