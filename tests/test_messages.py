"""What a run says (issue 32 §5 Messages, Records): file line numbers in a NaN error, a warning for points given
tip first, calibrate's lack-of-fit hint, a batch's progress bars, and a multirun's summary of many-file jobs."""

import json
import logging
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
sys.path.insert(0, str(ROOT / "scripts"))

import many_targets  # noqa: E402
import train as train_script  # noqa: E402
from common import SweepSummary  # noqa: E402

from rodnet.calibrate import lack_of_fit  # noqa: E402
from rodnet.targets import from_points, load_points, random_target, save_points  # noqa: E402


def hanging(n: int = 41) -> np.ndarray:
    """A rod hanging from its clamp at the top: y falls along it."""
    s = np.linspace(0.0, 1.0, n)
    theta = -0.3 - 1.0 * s
    return np.column_stack((np.cumsum(np.cos(theta)) / n, np.cumsum(np.sin(theta)) / n))


def test_the_nan_error_names_the_files_lines(tmp_path):
    pts = hanging(20)
    lines = ["# x y", ""] + [f"{x:.6f} {y:.6f}" for x, y in pts]
    lines[10] = "nan 0.5"  # line 11 of the file (the comment and the blank line count)
    path = tmp_path / "scan.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"NaN or inf on line 11 of"):
        load_points(path)
    csv_path = tmp_path / "scan.csv"
    csv_path.write_text("x,y\n" + "\n".join(f"{x},{y}" for x, y in pts[:6]) + "\n0.1,inf\n")
    with pytest.raises(ValueError, match=r"on line 8 of"):
        load_points(csv_path)
    bad = tmp_path / "bad.txt"
    bad.write_text("0 0\n\n1 one\n")
    with pytest.raises(ValueError, match=r"line 3 is not numeric"):
        load_points(bad)


def test_points_given_tip_first_are_accepted_with_a_warning_that_says_so(caplog):
    pts = hanging()
    with caplog.at_level(logging.WARNING, logger="rodnet.targets"):
        upright = from_points(pts)
    assert not caplog.records and "warning" not in upright.meta
    with caplog.at_level(logging.WARNING, logger="rodnet.targets"):
        reversed_ = from_points(pts[::-1], name="file:scan.txt")
    text = caplog.text
    assert "file:scan.txt" in text and "clamped at its bottom end" in text and "reverse" in text
    assert reversed_.meta["warning"] in text
    assert np.allclose(reversed_.meta["frame"].points[0], pts[-1])  # accepted as given: clamped at the bottom


def test_a_run_on_points_given_tip_first_records_the_warning(tmp_path):
    path = save_points(tmp_path / "tip_first.txt", hanging()[::-1])
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "target=file", f"target.path={path}", "figures=false", "tensorboard.enabled=false", "threads=1",
            "max_iter=3", "solver.n_nodes=101", "rod.eta_uncertainty=null"])
    m = train_script.train(cfg, tmp_path / "run", progress=False)
    assert "clamped at its bottom end" in m["events"][0] and np.isfinite(m["e"])


def test_the_lack_of_fit_hint_does_not_suggest_estimating_an_estimated_clamp_angle():
    result = SimpleNamespace(sigma_estimated=0.01, length=1.0, theta0_source="estimated")
    estimated = lack_of_fit(result, sigma_data=0.001)
    assert estimated.startswith("lack of fit: the residual sigma 0.01 is 10.0 x") and "rod.theta0=null" not in estimated
    given = lack_of_fit(SimpleNamespace(**{**vars(result), "theta0_source": "given"}), sigma_data=0.001)
    assert "give rod.theta0=null to estimate it" in given


class RecordingBar(many_targets.TargetsBar):
    """TargetsBar that records, per phase, its total and how far it counted."""

    log: list = []

    def __init__(self, total, enabled=True):
        super().__init__(total, enabled=False)
        RecordingBar.log = [["read", total, 0, None]]

    def phase(self, desc, total=None):
        super().phase(desc, total)
        RecordingBar.log.append([desc, total, 0, None])

    def update(self, n=1):
        super().update(n)
        RecordingBar.log[-1][2] += n

    def refused(self, n):
        super().refused(n)
        RecordingBar.log[-1][3] = n


def test_a_batch_counts_the_files_read_and_a_multirun_summarises_it(tmp_path, monkeypatch, capsys):
    """Four files, one unreadable: the bars count 3 read and 3 written (1 refused); the multirun's summary.md
    row for the job fills converged, e (the median of its targets' metrics.json e) and reached_by_loading."""
    scans = tmp_path / "scans"
    scans.mkdir()
    for seed in range(3):
        curve = random_target(seed=seed, n_points=41, coef_range=3.0).points
        rng = np.random.default_rng(seed)
        save_points(scans / f"t{seed}.txt", curve + 0.002 * rng.standard_normal(curve.shape))
    (scans / "t9.txt").write_text("0 0\n1 one\n")
    monkeypatch.setattr(train_script, "TargetsBar", RecordingBar)
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "target=file", f"target.path={scans}", "figures=false", "tensorboard.enabled=false",
            "rod.eta_uncertainty=null", "threads=1", "max_iter=20", "solver.n_nodes=101"])
    sweep = tmp_path / "sweep"
    job = sweep / "0"
    m = train_script.train(cfg, job, progress=False)
    phases = {p[0]: p[1:] for p in RecordingBar.log}
    assert phases["read"] == [4, 3, 1]  # 4 files, 3 read, 1 refused
    assert phases["write"][:2] == [3, 3]  # outputs for the 3 read
    assert len(m["results"]) == 4  # results.csv still has a row for the refused file
    (job / ".hydra").mkdir()
    OmegaConf.save(OmegaConf.create(["target=file"]), job / ".hydra" / "overrides.yaml")
    with pytest.raises(SystemExit):  # the unreadable file: a not-converged job
        SweepSummary().on_multirun_end(OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep)}}}))
    lines = (sweep / "summary.md").read_text().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    row = dict(zip(header, (c.strip() for c in lines[2].strip("|").split("|"))))
    assert "reached_by_loading" in header
    metrics = [json.loads(p.read_text()) for p in sorted((job / "targets").glob("*/metrics.json"))]
    assert len(metrics) == 3
    assert row["converged"] == "False" and row["status"] == "not converged (1 of 4 targets)"
    assert float(row["e"]) == pytest.approx(np.median([x["e"] for x in metrics]), rel=1e-3)
    reached = [x["reached_by_loading"] for x in metrics]
    assert row["reached_by_loading"] == ("True" if all(reached) else "False" if False in reached else "")
