"""The figure worker (rodnet.figures): it draws what this process would draw, and a worker that fails or dies
never costs a figure."""

from __future__ import annotations

import numpy as np
import pytest

from rodnet import figures

KAPPA = dict(s=np.linspace(0.0, 1.0, 21), kappa=np.sin(np.linspace(0.0, 3.0, 21)))


@pytest.fixture
def worker(monkeypatch):
    monkeypatch.delenv("RODNET_FIGURE_WORKER", raising=False)
    figures.stop_worker()
    w = figures.start_worker()
    assert w is not None and w.alive
    yield w
    figures.stop_worker()


def test_the_worker_draws_the_pixels_this_process_draws(worker, tmp_path):
    here = figures.draw("kappa", KAPPA)
    there = figures.submit("kappa", **KAPPA)
    saved = figures.submit("shape", tmp_path / "shape.png", deformed=np.c_[KAPPA["s"], KAPPA["kappa"]],
                           measured=np.c_[KAPPA["s"], KAPPA["kappa"] + 0.01], clean=None, title="a\nb")
    assert not there.done  # asked of the other process, not drawn here
    assert np.array_equal(there.result(), here) and here.shape[2] == 3 and here.std() > 0
    assert saved.result() is None
    figures.draw("shape", dict(deformed=np.c_[KAPPA["s"], KAPPA["kappa"]],
                               measured=np.c_[KAPPA["s"], KAPPA["kappa"] + 0.01], clean=None, title="a\nb"),
                 tmp_path / "here.png")
    png = (tmp_path / "shape.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png == (tmp_path / "here.png").read_bytes()  # the same file


def test_a_figure_that_fails_in_the_worker_raises_here_with_its_traceback(worker):
    bad = figures.submit("kappa", s=[0.0, 1.0], kappa=[0.0, 1.0, 2.0])  # lengths differ: matplotlib refuses
    good = figures.submit("kappa", **KAPPA)
    with pytest.raises(RuntimeError, match="kappa figure failed in the figure worker"):
        bad.result()
    assert np.array_equal(good.result(), figures.draw("kappa", KAPPA))  # the worker lives on


def test_a_dead_worker_is_replaced_by_drawing_here(worker, caplog):
    pending = figures.submit("kappa", **KAPPA)
    worker._proc.kill()
    worker._proc.wait()
    assert np.array_equal(pending.result(), figures.draw("kappa", KAPPA))  # drawn here once the answer never came
    assert "figure worker stopped" in caplog.text and figures._WORKER is None
    late = figures.submit("kappa", **KAPPA)
    assert late.done and np.array_equal(late.result(), pending.result())


def test_without_a_worker_submit_draws_at_once(monkeypatch):
    figures.stop_worker()
    monkeypatch.setenv("RODNET_FIGURE_WORKER", "0")
    assert figures.start_worker() is None
    d = figures.submit("kappa", **KAPPA)
    assert d.done and np.array_equal(d.result(), figures.draw("kappa", KAPPA))
