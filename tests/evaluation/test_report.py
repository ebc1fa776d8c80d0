"""equirotor report: one self-contained HTML page, rendered in headless Chromium.

Synthetic run directories in the trainer's format (config.json, eval.csv, actor_<agent>.pt/.json with
actors built by equirotor.nets) keep this fast; the browser test is skipped only where no Chromium
is installed (Debian: ``apt-get install chromium``; .ci/run installs it).
"""
import io
import json
import re
import shutil
import subprocess
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from equirotor.algos import make_config
from equirotor.cli import main
from equirotor.evaluation.released import released_dir
from equirotor.envs.actions import ActionScale
from equirotor.envs.scales import ObsScale
from equirotor.evaluation.evaluate import evaluate_runs
from equirotor.evaluation.report import _ERROR_HOOK, build_report, render_report
from equirotor.nets import build_actor

AGENTS = {"mono": ("mono",), "mod": ("trans", "yaw")}
HIDDEN = {"mono": (8, 8), "trans": (4, 4), "yaw": (2, 2)}


def _write_run(path, preset, seed, algo="td3"):
    cfg = make_config(preset, algo=algo, seed=seed)
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps({"config": cfg.to_dict()}))
    torch.manual_seed(seed)
    for agent in AGENTS[cfg.framework]:
        net = build_actor(cfg.framework, agent, cfg.net, hidden=HIDDEN[agent])
        torch.save(net.state_dict(), path / f"actor_{agent}.pt")
        side = {"build_spec": dict(net.build_spec, builder="actor"), "actor_kind": "deterministic", "algo": algo,
                "action_scale": ActionScale().as_dict(), "obs_scale": asdict(ObsScale()), "alpha": 0.01,
                "beta": 0.05, "dt": 0.005}
        (path / f"actor_{agent}.json").write_text(json.dumps(side))
    rng = np.random.default_rng(seed)
    ret = 300 + 400 * (1 - np.exp(-np.arange(8) / 3)) + rng.normal(0, 15, 8)
    rows = [f"{2000 * k},{r / 1000:.6f},0.01,{r:.4f},0.000,0.02,1.5" for k, r in enumerate(ret)]
    (path / "eval.csv").write_text("step,benchmark,benchmark_std,return_mean,crash_rate,ex_final_m,eb1_final_deg\n"
                                   + "\n".join(rows) + "\n")


@pytest.fixture(scope="module")
def runs_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("report_runs")
    for seed in (0, 1):
        _write_run(root / f"mod-emlp-td3-s{seed}", "mod-emlp", seed)
    _write_run(root / "mono-mlp-td3-s0", "mono-mlp", 0)
    return root


@pytest.fixture(scope="module")
def report(runs_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report.html"
    return build_report([runs_root], out, trajectory="figure8", duration=0.5)


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _dump_dom(page: Path, tmp_path: Path, budget_ms: int = 20000) -> str:
    browser = _chromium()
    if browser is None:
        pytest.skip("no Chromium installed (Debian: apt-get install chromium); the report's browser test needs it")
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--enable-unsafe-swiftshader",  # software WebGL for the 3-D plot on a GPU-less machine
           f"--user-data-dir={tmp_path / 'chromium-profile'}", f"--virtual-time-budget={budget_ms}",
           "--dump-dom", page.resolve().as_uri()]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "</html>" in res.stdout, res.stderr[-2000:]
    return res.stdout


def _attr(dom: str, element_id: str, name: str) -> str:
    tag = re.search(r"<[^>]*\bid=\"" + re.escape(element_id) + r"\"[^>]*>", dom)
    assert tag, f"no element #{element_id} in the rendered page"
    m = re.search(r"\b" + re.escape(name) + r"=\"([^\"]*)\"", tag.group(0))
    return None if m is None else m.group(1)


def test_report_is_self_contained(report):
    text = report.read_text(encoding="utf-8")
    assert report.stat().st_size > 1_000_000  # plotly.js (~4.8 MB) is inside
    assert not re.search(r"<(script|link|img|iframe)\b[^>]*\b(src|href)\s*=\s*[\"']?(https?:)?//", text, re.I)
    assert "cdn.plot.ly/plotly" not in text.split("<script", 2)[1][:200]
    body = text[text.index("<body>"):]
    # curves + (3-D path, time series) x rows: baseline, two configurations, the two released actors
    # where they are found (the shared folder beside the checkout; CI has it)
    released = released_dir() is not None
    assert body.count("data:image/png;base64,") == 1 + 2 * (5 if released else 3)
    assert ("released Mod-EMLP pair" in body and "released Mono-EMLP" in body) == released
    # the tables: baseline first, the configurations in the paper's order, the paper's rows for reference
    body = text[text.index("<h2>Flight test</h2>"):]
    pos = [body.index(lab) for lab in ("Geometric", "Mono-MLP (TD3)", "Mod-EMLP (TD3), n=2", "paper Mod-EMLP")]
    assert pos == sorted(pos)
    assert "EMA-smoothed per seed (weight 0.85)" in text and "±2σ" in text
    assert 'id="trajectories-3d"' in text and "scatter3d" in text
    # plotly's JSON encoder escapes non-ASCII unless orjson is installed: accept both spellings
    assert "altitude −z (m)" in text or "altitude \\u2212z (m)" in text


def test_report_renders_in_chromium_without_errors(report, tmp_path):
    dom = _dump_dom(report, tmp_path)
    assert _attr(dom, "render-status", "data-errors") == "0", re.search(r"id=\"page-errors\"[^<]*<?", dom)
    assert _attr(dom, "render-status", "data-figures") == "1"
    assert _attr(dom, "render-status", "data-rendered") == "1"
    assert _attr(dom, "page-errors", "hidden") is not None  # the error banner stayed hidden
    # plotly drew the figure: its SVG layers and the WebGL scene of the 3-D plot
    fig = dom[dom.index('id="trajectories-3d"'):]
    assert "js-plotly-plot" in dom and "main-svg" in fig and "gl-container" in fig and "<canvas" in fig
    # curves + 2 x the flights (the released rows too where they are found)
    assert dom[dom.index("<body"):].count("data:image/png;base64,") == 1 + 2 * (5 if released_dir() is not None else 3)


def test_error_hook_reports_page_errors(tmp_path):
    """The check above can fail: a page with a script error is flagged by the same hook."""
    page = tmp_path / "broken.html"
    page.write_text("<!DOCTYPE html><html><head><meta charset='utf-8'>" + _ERROR_HOOK + "</head><body>"
                    "<div id='page-errors' hidden></div><p id='render-status' data-errors='0'></p>"
                    "<script>console.error('figure failed');</script><script>undefinedPlotCall();</script>"
                    "</body></html>")
    dom = _dump_dom(page, tmp_path, budget_ms=2000)
    assert _attr(dom, "render-status", "data-errors") == "2"
    assert _attr(dom, "page-errors", "hidden") is None
    assert "undefinedPlotCall" in dom and "figure failed" in dom


def test_render_report_validates_input(runs_root):
    with pytest.raises(ValueError, match="Evaluation"):
        render_report({"rows": []})
    ev = evaluate_runs([], trajectory="hover", duration=0.2)
    page = render_report(ev, [], timeseries=False, max_points=50)
    assert "No training runs given" in page and "paper Mod-EMLP" not in page  # paper rows: figure-eight only
    assert "all of its 40 samples" in page
    assert "every 4th of its 40 samples" in render_report(ev, [], timeseries=False, max_points=10)
    with pytest.raises(ValueError, match="max_points"):
        render_report(ev, [], max_points=1)


def test_cli_report(runs_root, tmp_path):
    out = tmp_path / "r" / "page.html"
    buf, err = io.StringIO(), io.StringIO()
    with redirect_stdout(buf), redirect_stderr(err):
        code = main(["report", str(runs_root / "mono-mlp-td3-s0"), "-o", str(out), "--trajectory", "hover",
                     "--duration", "0.2", "--no-timeseries", "--title", "tiny report"])
    assert code == 0, err.getvalue()
    text = out.read_text(encoding="utf-8")
    assert "<title>tiny report</title>" in text and "Mono-MLP (TD3)" in text
    body = text[text.index("<body>"):]
    assert body.count("data:image/png;base64,") == 1 + 2  # curves + two 3-D paths, no time series
    assert str(out) in buf.getvalue()
    with redirect_stdout(io.StringIO()), redirect_stderr(err):
        assert main(["report", str(tmp_path / "none"), "-o", str(out)]) == 2


# -- crashes and trajectory parameters (issue 9) ---------------------------------------------------
def _write_spinning_run(path, seed):
    """A Mono-MLP run whose actor always commands a full roll moment: every flight crashes (~0.15 s)."""
    _write_run(path, "mono-mlp", seed)
    state = {k: torch.zeros_like(v) for k, v in torch.load(path / "actor_mono.pt", weights_only=True).items()}
    state["trunk.layers.4.bias"] = torch.tensor([0.0, 5.0, 0.0, 0.0])
    torch.save(state, path / "actor_mono.pt")


def _row(body: str, label: str) -> list:
    """The cells of the metrics-table row that starts with ``label``."""
    tr = re.search(r"<tr class='[^']*'><td>" + re.escape(label) + r"</td>(.*?)</tr>", body)
    assert tr, label
    return re.findall(r"<td>(.*?)</td>", tr.group(1))


def test_report_shows_crashes(tmp_path):
    root = tmp_path / "runs"
    _write_spinning_run(root / "spin-s0", 0)
    page = build_report([root], tmp_path / "crash.html", trajectory="hover", duration=0.4, timeseries=False)
    text = page.read_text(encoding="utf-8")
    table = text[text.index("<h2>Flight test</h2>"):]
    assert "<th>crashed</th>" in table
    base, spin = _row(table, "Geometric"), _row(table, "Mono-MLP (TD3)")
    assert base[:2] == ["1", "0 of 1"] and "–" not in base
    assert spin[:2] == ["0", "1 of 1"] and spin[2:] == ["–"] * 6  # no RMSE over a tumble
    assert "<tr class='policy crashed'>" in table
    runs = text[text.index("<h2>Runs</h2>"):text.index("<h2>Flight test</h2>")]
    assert re.search(r"crashed at 0\.\d\d s", runs)
    assert "1 of 1 flights crashed (seed 0 at" in text  # the notes under the table
    assert re.search(r"Mono-MLP \(TD3\) — seed 0 — crashed at 0\.\d\d s", text)  # its flight is still shown


def test_cli_report_with_trajectory_params(runs_root, tmp_path):
    out = tmp_path / "p.html"
    buf, err = io.StringIO(), io.StringIO()
    with redirect_stdout(buf), redirect_stderr(err):
        code = main(["report", "-o", str(out), "--trajectory", "circle", "--param", "radius=1.5", "--duration",
                     "0.2", "--no-timeseries"])
    assert code == 0, err.getvalue()
    assert "Flight test &#x27;circle&#x27;, radius = 1.5" in out.read_text(encoding="utf-8")
    err = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(err):
        assert main(["report", "--trajectory", "circle", "--param", "radius=0"]) == 2
    assert "radius" in err.getvalue() and "(0, 50] m" in err.getvalue()
