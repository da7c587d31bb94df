"""What a run records and draws (issue 32 §5, §6): the loads' values, theta0 in natural_shape.csv and its round
trip through simulate.py, the user's units in the log and the figures, legends outside the axes, titles that
keep sigma, and the continuation levels on loss.png."""

import json
import logging
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from matplotlib.backends.backend_agg import FigureCanvasAgg

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
sys.path.insert(0, str(ROOT / "scripts"))

from simulate import simulate  # noqa: E402
from train import summary_line, train  # noqa: E402

from rodnet.figures import kappa_figure, loss_figure, natural_figure, shape_figure  # noqa: E402
from rodnet.report import _loss_title, loads_text, rod_figure, shape_title  # noqa: E402
from rodnet.targets import from_points, make_target  # noqa: E402

FAST = ["gradient=autograd", "max_iter=3", "solver.n_nodes=101", "threads=1", "tensorboard.enabled=false"]


def compose_cfg(name: str, *overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def u_shape(n: int = 60) -> np.ndarray:
    """A U hanging from its right top end: both ends at the top, where loc='best' put the legend."""
    t = np.linspace(0.0, np.pi, n)
    return np.column_stack((0.3 * np.cos(t) - 0.3, -0.5 * np.sin(t)))


def drawn(fig):
    FigureCanvasAgg(fig).draw()
    return fig.canvas.get_renderer()


# -- records ----------------------------------------------------------------------------------------------------
def test_metrics_and_the_figure_title_record_the_loads_values(tmp_path):
    cfg = compose_cfg("train", *FAST, "loads=tip_force", "effects.1.fy=-0.5", "figures=false")
    m = train(cfg, tmp_path, progress=False)
    assert m["loads"] == [dict(name="gravity", weight=1.0), dict(name="tip_force", fx=0.0, fy=-0.5, fz=0.0)]
    assert json.loads((tmp_path / "metrics.json").read_text())["loads"] == m["loads"]
    from rodnet import Gravity, TipFollowerForce, TipForce

    result = SimpleNamespace(eta=8.0, sigma=0.001, sigma_estimated=None, e=0.001, length=1.0, interrupted=False)
    title = shape_title(result, "letter_a", effects=(Gravity(), TipForce(0.0, -0.5)))
    assert title.splitlines()[-1] == "loads: gravity, tip_force (fx = 0, fy = -0.5, fz = 0)"
    assert loads_text((Gravity(), TipFollowerForce(0.3))) == "gravity, tip_follower_force (tension = 0.3)"
    assert "loads" not in shape_title(result, "letter_a", effects=(Gravity(),))  # gravity alone goes unsaid


def test_natural_shape_csv_carries_theta0_and_simulate_reproduces_the_design_from_it(tmp_path):
    """natural_shape.csv alone (its theta0 column) is the design: simulate.py natural.kind=csv solves it to the
    deformed curve train.py wrote, and records the loads' values and where theta0 came from."""
    run = tmp_path / "train"
    args = ("loads=tip_force", "effects.1.fy=-0.2")
    m = train(compose_cfg("train", *FAST, *args, "figures=false"), run, progress=False)
    assert abs(m["theta0"]) > 0.1  # the random target's clamp angle: a round trip without it would miss
    nat = np.genfromtxt(run / "natural_shape.csv", delimiter=",", names=True)
    assert np.all(nat["theta0"] == m["theta0"])
    sim = tmp_path / "sim"
    sim.mkdir()
    summary = simulate(compose_cfg("simulate", "natural.kind=csv", f"natural.path={run / 'natural_shape.csv'}",
                                   f"rod.eta={m['eta']}", "solver.n_nodes=101", *args), sim)
    assert summary["theta0"] == pytest.approx(m["theta0"], abs=1e-15) and summary["theta0_source"] == "natural.path"
    assert summary["loads"] == [dict(name="gravity", weight=1.0), dict(name="tip_force", fx=0.0, fy=-0.2, fz=0.0)]
    assert json.loads((sim / "simulate.json").read_text())["loads"] == summary["loads"]
    rod = np.genfromtxt(sim / "rod.csv", delimiter=",", names=True)
    curve = np.genfromtxt(run / "deformed_curve.csv", delimiter=",", names=True)
    ours = np.column_stack((np.interp(curve["s"], rod["s"], rod["x"]), np.interp(curve["s"], rod["s"], rod["y"])))
    at_nodes = np.isin(np.round(curve["s"], 12), np.round(rod["s"], 12))
    assert at_nodes.sum() == 101
    assert np.abs(ours[at_nodes] - np.column_stack((curve["x"], curve["y"]))[at_nodes]).max() < 1e-6


# -- units ------------------------------------------------------------------------------------------------------
def test_a_points_file_is_in_file_units_in_the_log_and_the_figures(tmp_path, caplog):
    """A points file in unknown units (the random target times 300): the log's estimated length and sigma are
    in the file's units, as the summary line's are, and say so; the figures label them (file units)."""
    clean = make_target("random", seed=0)
    rng = np.random.default_rng(0)
    pts = 300.0 * (clean.points + rng.normal(0.0, 0.001, clean.points.shape))
    path = tmp_path / "scan.txt"
    np.savetxt(path, pts)
    cfg = compose_cfg("train", *FAST, "target=file", f"target.path={path}", "figures=false")
    with caplog.at_level(logging.INFO, logger="rodnet.inverse"):
        m = train(cfg, tmp_path / "run", progress=False)
    assert m["length"] > 250 and m["frame"]["unit"] == "file units"
    text = caplog.text
    assert f"rod length estimated from the points: {m['length']:.6g} file units" in text
    assert f"sigma estimated from the fit residuals: {m['sigma_estimated']:.3g} file units" in text
    assert 0.1 < m["sigma_estimated"] < 1.0  # 300 x 0.001: the file's units, not the design's (~1e-3)
    line = summary_line(m)
    assert f"length {m['length']:.4g} file units (estimated)" in line and "file units (estimated)" in line
    target = from_points(pts)
    assert target.meta["frame"].unit == "file units"
    assert from_points(pts, units="physical", scale=0.001).meta["frame"].unit == "m"
    labels = lambda fig: (fig.axes[0].get_xlabel(), fig.axes[0].get_ylabel())  # noqa: E731
    assert labels(shape_figure(pts, pts, unit="file units")) == ("x (file units)", "y (file units)")
    assert labels(kappa_figure(pts[:, 0], pts[:, 1], unit="px")) == ("s (px)", "natural curvature kappa0 (1/px)")
    assert labels(natural_figure(pts, pts)) == ("x (m)", "y (m)")


def test_an_image_without_px_to_m_is_in_pixels(tmp_path):
    from PIL import Image

    from rodnet.targets import from_image
    from rodnet.targets.render import render_stroke

    s = np.linspace(0.0, 1.0, 400)
    img, _ = render_stroke(np.column_stack((0.5 * np.sin(2 * s), -s)), shape=(300, 300), camera=False)
    path = tmp_path / "rod.png"
    Image.fromarray(img).save(path)
    assert from_image(path).meta["frame"].unit == "px"
    assert from_image(path, px_to_m=0.001).meta["frame"].unit == "m"


# -- figures ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["shape", "natural", "rod"])
def test_the_legend_covers_neither_the_clamp_nor_the_ends(kind):
    u = u_shape()
    if kind == "shape":
        fig = shape_figure(u, u + 0.004, u)
    elif kind == "natural":
        fig = natural_figure(u * 0.8, u)
    else:
        s = np.linspace(0.0, 1.0, len(u))
        fig = rod_figure(s, np.full_like(s, 3.0), u[:, 0], u[:, 1], -1.0, title="rod")
    renderer = drawn(fig)
    ax = fig.axes[0]
    legend = ax.get_legend().get_window_extent(renderer)
    frame = ax.get_window_extent(renderer)
    assert legend.y1 <= frame.y0, (legend, frame)  # below the axes: nothing drawn in them is under it
    for x, y in (u[0], u[-1], u[len(u) // 2]):
        px, py = ax.transData.transform((x, y))
        assert not legend.contains(px, py)
    assert legend.x0 >= 0 and legend.y0 >= 0 and legend.x1 <= fig.bbox.width  # and it is in the figure


def test_a_long_file_name_leaves_sigma_in_the_title():
    result = SimpleNamespace(eta=10.0, sigma=None, sigma_estimated=0.00148, e=0.0012, length=1.0, interrupted=False)
    name = "file:/data/lab/2026-12-01/session_3/hanging_rods/calibrated_scans/rod_017_second_try.txt"
    title = shape_title(result, name)
    first = title.splitlines()[0]
    assert first.startswith("rod_017_second_try.txt: eta = 10, sigma = 0.00148 (estimated)")
    fig = shape_figure(u_shape(), u_shape(), title=title)
    renderer = drawn(fig)
    box = fig.axes[0].title.get_window_extent(renderer)
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width and box.y1 <= fig.bbox.height  # nothing cut off
    assert shape_title(result, "circle").startswith("circle: eta = 10")


def test_loss_png_marks_the_continuation_levels_and_says_when_a_baseline_was_returned():
    level = [0.1] * 4 + [0.2] * 3 + [0.3] * 3 + [1.0] * 5
    it = np.arange(len(level))
    history = dict(iteration=it, loss=np.geomspace(1, 1e-4, len(it)), e=np.geomspace(1, 1e-2, len(it)),
                   level=level)
    ax = loss_figure(history, sigma=0.001).axes[0]
    starts = sorted(ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_linestyle() == "-"
                    and len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1])
    assert starts == [4, 7, 10]
    assert [t.get_text().strip() for t in ax.texts] == ["t=0.1", "t=0.2", "t=0.3", "t=1"]
    walk = dict(history, level=[1.0] + level[1:])  # iteration 0: the initial design, scored before the walk
    assert [t.get_text().strip() for t in loss_figure(walk).axes[0].texts] == ["t=0.1", "t=0.2", "t=0.3", "t=1"]
    plain = loss_figure({k: v for k, v in history.items() if k != "level"}).axes[0]
    assert not plain.texts
    base = SimpleNamespace(iterations=3, optimizer="gauss_newton", converged=True, stop_reason="max_iter",
                           chosen="direct", e=0.0012, length=1.0)
    assert "returned the direct design instead (e = 0.0012)" in _loss_title(base)
    assert "returned" not in _loss_title(SimpleNamespace(**{**vars(base), "chosen": "iterate"}))
