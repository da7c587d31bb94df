"""The figures of a rod in space (rodnet.figures): drawn here and by the figure worker alike, to PNGs of the size
asked, with something on them; bad shapes are refused with their names."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from rodnet import figures

T = np.linspace(0.0, 3 * np.pi, 120)
DEFORMED = np.c_[0.3 * np.cos(T) - 0.3, -T / 10, 0.3 * np.sin(T)]
CLEAN = DEFORMED[::4]
MEASURED = CLEAN + 0.01 * np.random.default_rng(0).standard_normal(CLEAN.shape)
S = np.linspace(0.0, 1.0, 50)
U0 = np.c_[np.sin(3 * S), np.cos(3 * S), np.full(50, 0.3)]
JOBS = {"shape3d": dict(deformed=DEFORMED, measured=MEASURED, clean=CLEAN, title="helix\ne = 0.01", unit="m"),
        "natural3d": dict(natural=1.2 * DEFORMED, deformed=DEFORMED, unit="mm"),
        "darboux": dict(s=S, u0=U0, unit="m")}
SIZES = {"shape3d": (13.0, 4.4 + figures.LEGEND_IN), "natural3d": (9.0, 4.3 + figures.LEGEND_IN),
         "darboux": (5.5, 3.5 + figures.LEGEND_IN)}


@pytest.mark.parametrize("kind", sorted(JOBS))
def test_each_figure_in_space_draws_a_png_of_its_size(tmp_path, kind):
    path = tmp_path / f"{kind}.png"
    figures.draw(kind, JOBS[kind], path, dpi=50)
    w, h = SIZES[kind]
    with Image.open(path) as im:
        assert im.size == (round(w * 50), round(h * 50))
        rgb = np.asarray(im.convert("RGB"))
    assert rgb.std() > 10 and (rgb < 128).mean() > 0.005  # not blank: dark ink (axes, points, text) on white


def test_the_two_views_show_the_shape_seen_along_z_and_along_x():
    """The front view is x-y and the side view z-y: a rod along z alone draws nothing across the front view."""
    fig = figures.shape3d_figure(DEFORMED, MEASURED, None, "", "m")
    front, side, view3d = fig.axes[:3]
    assert front.get_xlabel() == "x (m)" and front.get_ylabel() == "y (m)"
    assert side.get_xlabel() == "z (m)" and side.get_ylabel() == "y (m)"
    assert view3d.name == "3d"
    line = front.get_lines()[1]  # clean is None: measured, designed
    assert np.array_equal(line.get_xdata(), DEFORMED[:, 0]) and np.array_equal(side.get_lines()[1].get_xdata(),
                                                                               DEFORMED[:, 2])


def test_submit_draws_figures_in_space_in_the_worker(tmp_path, monkeypatch):
    monkeypatch.delenv("RODNET_FIGURE_WORKER", raising=False)
    figures.stop_worker()
    assert figures.start_worker() is not None
    try:
        there = figures.submit("shape3d", dpi=40, **JOBS["shape3d"])
        saved = figures.submit("darboux", tmp_path / "d.png", **JOBS["darboux"])
        assert np.array_equal(there.result(), figures.draw("shape3d", JOBS["shape3d"], dpi=40))
        assert saved.result() is None and (tmp_path / "d.png").stat().st_size > 0
    finally:
        figures.stop_worker()


def test_bad_shapes_are_refused_by_name():
    with pytest.raises(ValueError, match="measured must have shape"):
        figures.shape3d_figure(DEFORMED, MEASURED[:, :2])
    with pytest.raises(ValueError, match="u0 must have shape \\(50, 3\\)"):
        figures.darboux_figure(S, U0[:-1])
    bad = DEFORMED.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="natural must be finite"):
        figures.natural3d_figure(bad, DEFORMED)
