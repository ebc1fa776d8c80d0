"""Figures: EMA smoothing and seed aggregation of learning curves, the paper's colours, the 3-D
flight path (altitude = -z) and the time series; PNG and SVG files produced and non-empty."""
import json
import math

import numpy as np
import pytest
from matplotlib.colors import to_hex

from equirotor.algos import make_config
from equirotor.evaluation import fly
from equirotor.evaluation.curves import PAPER_PEAKS, curve_peak, curve_summary, steps_to_level
from equirotor.evaluation.plots import (
    EMA_WEIGHT, PEAK_GID, aggregate_curves, draw_paper_peaks, ema, flight_path_figure, group_curve_stats,
    learning_curves_figure, plot_flight_path_3d, plot_learning_curves, plot_time_series, time_series_figure,
)
from equirotor.evaluation.runs import EvalCurve, find_runs, framework_colour, group_runs, load_eval_csv

PAPER_COLOURS = {"Mono-MLP": "tab:green", "Mod-MLP": "tab:orange", "Mono-EMLP": "tab:blue", "Mod-EMLP": "tab:red"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _curve(steps, values, column="return_mean"):
    steps = np.asarray(steps, dtype=np.int64)
    return EvalCurve(steps=steps, columns={column: np.asarray(values, dtype=float)})


def _write_curve_run(path, preset, algo, seed, returns, steps=None):
    """A run directory with only config.json and eval.csv (curves need nothing else)."""
    path.mkdir(parents=True)
    cfg = make_config(preset, algo=algo, seed=seed)
    (path / "config.json").write_text(json.dumps({"config": cfg.to_dict()}))
    steps = steps if steps is not None else [2000 * k for k in range(len(returns))]
    lines = ["step,benchmark,benchmark_std,return_mean,crash_rate,ex_final_m,eb1_final_deg"]
    lines += [f"{s},{r / 1000:.6f},0.01,{r:.4f},0.000,0.01,1.0" for s, r in zip(steps, returns)]
    (path / "eval.csv").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def curve_runs(tmp_path_factory):
    """4 frameworks x 2 algorithms x 3 seeds of synthetic learning curves."""
    root = tmp_path_factory.mktemp("curves")
    rng = np.random.default_rng(0)
    for i, preset in enumerate(("mono-mlp", "mod-mlp", "mono-emlp", "mod-emlp")):
        for algo in ("td3", "sac"):
            for seed in range(3):
                ret = 200 + 600 * (1 - np.exp(-np.arange(12) / (3 + i))) + rng.normal(0, 20, 12)
                _write_curve_run(root / f"{preset}-{algo}-s{seed}", preset, algo, seed, ret)
    return root


def test_ema_recurrence_and_errors():
    y = [1.0, 2.0, 3.0, 3.0]
    np.testing.assert_allclose(ema(y, 0.5), [1.0, 1.5, 2.25, 2.625])
    np.testing.assert_allclose(ema(y, 0.0), y)
    s = ema([np.nan, 4.0, np.nan, 0.0], 0.85)  # nan keeps the previous value
    assert math.isnan(s[0]) and s[1] == 4.0 and s[2] == 4.0 and s[3] == pytest.approx(0.85 * 4.0)
    assert EMA_WEIGHT == 0.85
    with pytest.raises(ValueError, match="EMA weight"):
        ema(y, 1.0)
    with pytest.raises(ValueError, match="1-D"):
        ema(np.zeros((2, 2)))


def test_aggregate_smooths_each_seed_then_averages():
    a = _curve([0, 10, 20], [0.0, 10.0, 20.0])
    b = _curve([0, 10, 20], [10.0, 10.0, 40.0])
    s = aggregate_curves([a, b], weight=0.5)
    sa, sb = ema([0, 10, 20], 0.5), ema([10, 10, 40], 0.5)
    np.testing.assert_allclose(s.mean, (sa + sb) / 2)
    np.testing.assert_allclose(s.std, np.std(np.vstack([sa, sb]), axis=0, ddof=1))
    assert s.n == 2 and not s.interpolated and list(s.steps) == [0, 10, 20]
    # smoothing before averaging differs from smoothing the average only by linearity: equal here,
    # but the band is the spread of the *smoothed* seeds, not of the raw values
    assert not np.allclose(s.std, np.std(np.vstack([[0, 10, 20], [10, 10, 40]]), axis=0, ddof=1))
    one = aggregate_curves([a], weight=0.5)
    assert np.isnan(one.std).all() and one.n == 1
    # a seed with an extra final row: aggregated on the shared steps
    c = _curve([0, 10, 20, 25], [0.0, 10.0, 20.0, 30.0])
    assert list(aggregate_curves([a, c]).steps) == [0, 10, 20]
    # grids sharing fewer than two steps: interpolated inside the common range
    d = _curve([5, 15, 25], [1.0, 2.0, 3.0])
    s2 = aggregate_curves([a, d], weight=0.0)
    assert s2.interpolated and list(s2.steps) == [5, 10, 15, 20]
    np.testing.assert_allclose(s2.smoothed[0], [5, 10, 15, 20])
    with pytest.raises(ValueError, match="disjoint"):
        aggregate_curves([_curve([0, 1], [0, 0]), _curve([5, 6], [0, 0])])
    with pytest.raises(ValueError, match="no column"):
        aggregate_curves([a], column="benchmark")


def test_learning_curves_use_the_paper_colours_and_save_png_svg(curve_runs, tmp_path):
    groups = group_runs(find_runs([curve_runs]))
    assert len(groups) == 8 and all(g.n == 3 for g in groups)
    stats = group_curve_stats(groups)
    fig = learning_curves_figure(stats)
    axes = fig.axes
    assert [ax.get_title() for ax in axes] == ["TD3", "SAC"]
    for ax in axes:
        lines = {ln.get_label().split(" (")[0]: to_hex(ln.get_color()) for ln in ax.get_lines()}
        assert lines == {k: to_hex(v) for k, v in PAPER_COLOURS.items()}
        assert len(ax.collections) == 4  # one +-2 sigma band per framework
        assert "(m)" not in ax.get_xlabel() and "steps" in ax.get_xlabel()
    assert "EMA" in fig.texts[0].get_text() and "0.85" in fig.texts[0].get_text() and "2σ" in fig.texts[0].get_text()
    # the plotted line is the mean of the per-seed EMAs of eval.csv
    g, s = stats[0]
    smoothed = np.vstack([ema(load_eval_csv(r.path)["return_mean"]) for r in g.runs])
    np.testing.assert_allclose(s.mean, smoothed.mean(axis=0))
    band = axes[0].collections[0].get_paths()[0].vertices[:, 1]
    assert band.max() == pytest.approx((s.mean + 2 * s.std).max())
    paths = plot_learning_curves(groups, tmp_path / "lc")
    assert [p.suffix for p in paths] == [".png", ".svg"]
    assert paths[0].read_bytes()[:8] == PNG_MAGIC and paths[0].stat().st_size > 5000
    assert b"<svg" in paths[1].read_bytes()[:2000]
    assert framework_colour("Mod-EMLP-DTDE") == "tab:red" and framework_colour("X") == "tab:gray"


def _peak_marks(ax):
    return {ln.get_gid()[len(PEAK_GID):]: (float(ln.get_xdata()[0]), float(ln.get_ydata()[0]), to_hex(ln.get_color()),
                                           ln.get_marker())
            for ln in ax.get_lines() if (ln.get_gid() or "").startswith(PEAK_GID)}


def test_paper_peaks_are_marked_in_each_frameworks_colour(curve_runs, tmp_path):
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    ax.plot([0, 100_000], [0.2, 0.8], label="curve")
    ax.legend()
    out = draw_paper_peaks(ax, PAPER_PEAKS["td3"], x_right=100_000, frameworks={"Mod-EMLP", "Mono-MLP", "Mod-MLP"})
    # Mod-EMLP (80k) and Mod-MLP (90k) on the axis as stars; Mono-MLP (200k) at the right edge, pointing on
    assert out == [("Mono-MLP", 100_000.0, 0.72, True), ("Mod-MLP", 90_000.0, 0.85, False), ("Mod-EMLP", 80_000.0, 0.93, False)]
    assert _peak_marks(ax) == {"Mono-MLP": (100_000.0, 0.72, to_hex("tab:green"), ">"),
                               "Mod-MLP": (90_000.0, 0.85, to_hex("tab:orange"), "*"),
                               "Mod-EMLP": (80_000.0, 0.93, to_hex("tab:red"), "*")}
    hlines = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert sorted(ln.get_ydata()[0] for ln in hlines) == [0.72, 0.85, 0.93]
    assert [t.get_text() for t in ax.get_legend().get_texts()][-1].startswith("paper's peak")
    # the figure of every algorithm: one mark per framework drawn; runs of 22k: all at the right edge
    stats = group_curve_stats(group_runs(find_runs([curve_runs])), column="benchmark")
    fig = learning_curves_figure(stats, column="benchmark", peaks=PAPER_PEAKS)
    for ax, algo in zip(fig.axes, ("td3", "sac")):
        marks = _peak_marks(ax)
        assert marks == {fw: (22_000.0, peak, to_hex(PAPER_COLOURS[fw]), ">") for fw, (peak, _) in PAPER_PEAKS[algo].items()}
    assert not _peak_marks(learning_curves_figure(stats, column="benchmark").axes[0])
    paths = plot_learning_curves(group_runs(find_runs([curve_runs])), tmp_path / "peaks", column="benchmark",
                                 peaks=PAPER_PEAKS, formats=("png",))
    assert paths[0].read_bytes()[:8] == PNG_MAGIC


def test_curve_summary_peak_and_first_crossings():
    steps = [0, 10, 20, 30, 40]
    values = [0.1, 0.95, np.nan, 0.95, 0.5]
    assert curve_peak(steps, values) == (0.95, 10)  # the first occurrence
    assert steps_to_level(steps, values, 0.9) == 10 and steps_to_level(steps, values, 0.99) is None
    assert curve_peak([0, 1], [np.nan, np.nan])[1] is None
    s = curve_summary(steps, values, "td3", "Mod-EMLP")
    assert s["reached"] is True and s["steps_to_paper"] == 10 and s["paper_peak"] == 0.93 and s["last_step"] == 40
    s = curve_summary(steps, values, "td3", "Mod-INV")
    assert s["reached"] is None and s["paper_peak"] is None and s["steps_to_paper"] is None
    with pytest.raises(ValueError, match="1-D"):
        curve_peak([0, 1, 2], [0.1, 0.2])


@pytest.fixture(scope="module")
def flight():
    return fly("geometric", "figure8", duration=1.0)


def test_flight_path_plots_altitude_as_minus_z(flight, tmp_path):
    fig = flight_path_figure(flight)
    ax = fig.axes[0]
    ref = [ln for ln in ax.get_lines() if ln.get_label() == "reference"][0]
    xs, ys, zs = ref.get_data_3d()
    np.testing.assert_allclose(zs, -flight.x_d[:, 0, 2])
    assert np.abs(zs).max() > 0.05  # the figure-eight's altitude swings (the authors' curve first descends)
    assert ref.get_linestyle() == ":" and to_hex(ref.get_color()) == "#000000"
    assert "altitude" in ax.get_zlabel() and "(m)" in ax.get_xlabel()
    colour = ax.collections[0]  # the path, coloured by |e_b1| in degrees
    np.testing.assert_allclose(colour.get_array(), np.degrees(np.abs(flight.eb1[:, 0]))[:-1] / 2
                               + np.degrees(np.abs(flight.eb1[:, 0]))[1:] / 2)
    paths = plot_flight_path_3d(flight, tmp_path / "path")
    assert paths[0].read_bytes()[:8] == PNG_MAGIC and all(p.stat().st_size > 5000 for p in paths)


def test_time_series_has_x_v_omega_r_and_thrusts(flight, tmp_path):
    fig = time_series_figure(flight)
    assert len(fig.axes) == 9 + 9 + 1
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels[0] == "x_1 (m)" and labels[3] == "v_1 (m/s)" and labels[6] == "Ω_1 (rad/s)"
    assert labels[9].startswith("R_11") and labels[17].startswith("R_33")
    assert labels[18] == "applied motor thrust (N)"
    thrusts = [ln for ln in fig.axes[18].get_lines() if ln.get_label().startswith("T")][:4]
    for m, ln in enumerate(thrusts):
        np.testing.assert_allclose(ln.get_ydata(), flight.T[:, 0, m])
    np.testing.assert_allclose(fig.axes[9 + 5].get_lines()[0].get_ydata(), flight.R[:, 0, 1, 2])  # R_23
    assert "no smoothing" in fig.texts[0].get_text()
    paths = plot_time_series(flight, tmp_path / "ts", formats=("png",))
    assert paths[0].read_bytes()[:8] == PNG_MAGIC and paths[0].stat().st_size > 20000
    with pytest.raises(ValueError, match="vehicle"):
        time_series_figure(flight, vehicle=1)
    with pytest.raises(ValueError, match="format"):
        plot_time_series(flight, tmp_path / "ts", formats=("jpg",))
