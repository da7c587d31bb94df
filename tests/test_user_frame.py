"""The user's frame is the contract (docs/physics.md §5.5): designs from points files, scored from what
train.py *wrote*, in the file's coordinates, by `rodnet.score`, which shares no code with the design.

The data are made as a user's arrive: the clean curve where it is, noise on every point (the first one too),
no clamp, length, sigma or clamp angle given. The truth is the clean curve itself, never moved or scaled with
the measured points. Floors (docs/physics.md §6.2): with every point at its nearest point of the curve the
clean curve scores about 0.80 sigma.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from rodnet.score import distances, read_points, score_run
from rodnet.targets import from_points, random_target

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from train import design_points  # noqa: E402


def design_file(tmp_path: Path, points: np.ndarray, eta: float, *overrides: str, name: str = "run") -> tuple:
    """Design the points with train.py's defaults (target=file): (metrics, run dir, points file)."""
    return design_points(points, eta, tmp_path, *overrides, name=name)


def noisy(points: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    return points + sigma * np.random.default_rng(seed).standard_normal(points.shape)


def rotated(points: np.ndarray, angle: float, at=(0.0, 0.0)) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return points @ np.array([[c, s], [-s, c]]) + np.asarray(at)


# -- the scorer ------------------------------------------------------------------------------------------------

def test_scorer_distances_against_a_circle():
    """Points at known distances from a unit circle, against its 20 000-gon: the exact distances."""
    t = np.linspace(0.0, 2 * math.pi, 20001)
    circle = np.stack((np.cos(t), np.sin(t)), 1)
    rng = np.random.default_rng(0)
    angle, radius = rng.uniform(0, 2 * math.pi, 500), rng.uniform(0.5, 1.5, 500)
    pts = np.stack((radius * np.cos(angle), radius * np.sin(angle)), 1)
    assert np.allclose(distances(pts, circle, chunk=64), np.abs(radius - 1.0), atol=2e-8)


def test_scorer_refuses_what_it_cannot_read(tmp_path):
    with pytest.raises(ValueError, match="deformed_curve.csv"):
        score_run(tmp_path, np.zeros((5, 2)))
    bad = tmp_path / "pts.txt"
    bad.write_text("1 2\n3 x\n")
    with pytest.raises(ValueError):
        read_points(bad)


# -- the paper's protocol, scored in the file's coordinates ------------------------------------------------------

def test_paper_protocol_scored_from_what_train_wrote(tmp_path):
    """eta in {5, 10, 15} x sigma in {0.001, 0.002, 0.003}, noise on every point, one target per cell."""
    truths, es = [], []
    for k, (eta, sigma) in enumerate((e, s) for e in (5.0, 10.0, 15.0) for s in (0.001, 0.002, 0.003)):
        clean = random_target(seed=k, n_points=101).points
        m, run, path = design_file(tmp_path, noisy(clean, sigma, seed=50 + k), eta, name=f"cell{k}")
        score = score_run(run, path, clean=clean)
        assert m["converged"], (eta, sigma, m["stop_reason"], m["message"])
        assert m["e"] == pytest.approx(score["e"], rel=0.03)  # the run's own e is in the file's units too
        truths.append(score["truth"] / sigma)
        es.append(score["e"] / sigma)
    assert np.median(truths) <= 0.4, truths
    assert np.median(es) <= 0.85, es


def test_clamp_angles_all_round_and_a_clamp_away_from_the_origin(tmp_path):
    """The same rod clamped at 0, +-90 and 180 degrees (a turned camera), its clamp at (0.3, -0.2)."""
    sigma, truths, es = 0.002, [], []
    base = random_target(seed=4, n_points=121).points
    for k, angle in enumerate((0.0, math.pi / 2, -math.pi / 2, math.pi)):
        clean = rotated(base, angle, at=(0.3, -0.2))
        m, run, path = design_file(tmp_path, noisy(clean, sigma, seed=k), 10.0, name=f"angle{k}")
        score = score_run(run, path, clean=clean)
        assert m["converged"] and m["clamp_source"] == "estimated"
        assert np.hypot(*(np.asarray(m["clamp"]) - [0.3, -0.2])) <= 4 * sigma  # ~ the first point's noise
        truths.append(score["truth"] / sigma)
        es.append(score["e"] / sigma)
    assert np.median(truths) <= 0.4 and np.median(es) <= 0.85, (truths, es)


# -- the frame's contract -----------------------------------------------------------------------------------------

def test_outputs_are_in_the_files_coordinates(tmp_path):
    """A rod 2 units long at sigma = 0.003 per unit length (100 points) in a file in mm with scale 0.001."""
    clean = 2.0 * random_target(seed=3, n_points=100).points + [5.0, 1.0]
    points = noisy(clean, 0.006, seed=1)
    m, run, path = design_file(tmp_path, points, 10.0, name="unit")
    table = np.genfromtxt(run / "deformed_shape.csv", delimiter=",", names=True)
    assert np.abs(np.column_stack((table["x_measured"], table["y_measured"])) - points).max() <= 1e-12
    assert m["length"] == pytest.approx(2.0, rel=0.01)  # units=unit: the real rod's length, estimated
    assert m["frame"]["factor"] == pytest.approx(1.0 / m["length"])
    assert m["sigma_estimated"] == pytest.approx(0.006, rel=0.25)
    natural = np.genfromtxt(run / "natural_shape.csv", delimiter=",", names=True)
    assert natural["s"][-1] == pytest.approx(m["length"], rel=1e-9)
    assert np.allclose([natural["x"][0], natural["y"][0]], m["clamp"], atol=1e-12)
    mm, run_mm, _ = design_file(tmp_path, 1000.0 * points, 10.0 / 8.0, "target.units=physical", "target.scale=0.001",
                                name="mm")
    table = np.genfromtxt(run_mm / "deformed_shape.csv", delimiter=",", names=True)
    assert np.abs(np.column_stack((table["x_measured"], table["y_measured"])) - points).max() <= 1e-12
    assert mm["length"] == pytest.approx(m["length"], rel=1e-6)  # eta L^3 = 10 in both
    assert score_run(run_mm, 1000.0 * points, scale=0.001)["e"] == pytest.approx(m["e"], rel=1e-3)


def test_rod_length_at_sigma_0_003_with_100_points():
    """The rod length a file target reports (units=unit divides by it): within 0.5 % in the median over five
    targets of the paper's generator, 1.5 % at worst. Each end's position along the rod rests on one point's
    tangential noise, so a single target's length is uncertain by about sqrt(2) sigma / L = 0.42 %."""
    errors = []
    for seed in range(5):
        clean = 2.0 * random_target(seed=seed, n_points=100).points
        target = from_points(noisy(clean, 0.006, seed=seed + 7))
        errors.append(abs(1.0 / target.meta["frame"].factor / 2.0 - 1.0))
    assert np.median(errors) <= 0.005 and max(errors) <= 0.015, errors


def test_a_known_clamp_is_used_and_reported(tmp_path):
    clean = random_target(seed=2, n_points=101).points + [1.0, 2.0]
    points = noisy(clean, 0.002, seed=5)
    m, run, path = design_file(tmp_path, points, 10.0, "target.clamp=[1.0,2.0]", name="given")
    assert m["clamp"] == [1.0, 2.0] and m["clamp_source"] == "given" and m["converged"]
    assert score_run(run, path, clean=clean)["truth"] <= 0.4 * 0.002
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["frame"]["origin"] == [1.0, 2.0]


def test_score_cli_prints_the_scores(tmp_path, capsys):
    import score as score_cli  # scripts/score.py

    clean = random_target(seed=1, n_points=61).points
    m, run, path = design_file(tmp_path, noisy(clean, 0.002, seed=2), 10.0, name="cli")
    clean_path = tmp_path / "clean.txt"
    np.savetxt(clean_path, clean)
    assert score_cli.main([str(run), str(path), "--clean", str(clean_path)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == score_run(run, path, clean=clean_path) and printed["n_points"] == 61
    assert score_cli.main([str(tmp_path / "nowhere"), str(path)]) == 1


def test_an_exact_first_point_at_sigma_0_003_converges(tmp_path):
    """Issue 18: with the first point exactly at the clamp and the rest noisy, the design converges."""
    sigma = 0.003
    clean = random_target(seed=0, n_points=101).points
    points = noisy(clean, sigma, seed=11)
    points[0] = clean[0]
    m, run, path = design_file(tmp_path, points, 15.0, name="first")
    assert m["converged"] and score_run(run, path)["e"] <= 1.0 * sigma


def _e_from_written_files(run: Path) -> tuple[float, float]:
    """The paper's e recomputed from what the run wrote, by plain numpy: deformed_shape.csv holds the designed
    positions (x, y) at each measured point's placed arc length beside the measured point itself (x_measured,
    y_measured). Returns (the mean of those distances, that mean / S), S the last s of natural_shape.csv, all in
    the frame the files are written in."""
    table = np.genfromtxt(run / "deformed_shape.csv", delimiter=",", names=True)
    length = np.genfromtxt(run / "natural_shape.csv", delimiter=",", names=True)["s"][-1]
    mean = float(np.hypot(table["x"] - table["x_measured"], table["y"] - table["y_measured"]).mean())
    return mean, mean / length


def test_the_reported_e_is_the_mean_distance_in_what_the_run_wrote(tmp_path):
    """metrics.json's e (a mean distance in the user's units), its e_relative (that / S) and the summary line's e
    are the mean, not an RMS, of the distances the run wrote (docs/physics.md §5.5): for a design of a file in mm
    with a scale (the engine's e) and for the direct baseline scored as is on a generated target (`assess`, i.e.
    `curve_errors`). An RMS of Rayleigh-distributed residuals is 1.13x their mean, far outside the tolerances."""
    from hydra import compose, initialize_config_dir
    from train import summary_line, train

    clean = 2.0 * random_target(seed=3, n_points=100).points + [5.0, 1.0]
    points = 1000.0 * noisy(clean, 0.006, seed=1)
    runs = [design_file(tmp_path, points, 10.0 / 8.0, "target.units=physical", "target.scale=0.001", "max_iter=2",
                        "figures=false", name="mm")[:2]]
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["method=direct", "tensorboard.enabled=false", "figures=false"])
    runs.append((train(cfg, tmp_path / "generated", progress=False), tmp_path / "generated"))
    for _, run in runs:
        written = json.loads((run / "metrics.json").read_text())
        mean, relative = _e_from_written_files(run)
        assert written["e"] == pytest.approx(mean, rel=1e-9), run.name
        assert written["e_relative"] == pytest.approx(relative, rel=1e-9), run.name
        assert np.genfromtxt(run / "natural_shape.csv", delimiter=",", names=True)["s"][-1] == pytest.approx(
            written["length"], rel=1e-9)
        shown = float(summary_line(written).split(": e = ")[1].split(",")[0].split(";")[0])
        assert shown == pytest.approx(mean, rel=1e-3), run.name  # printed to 4 significant figures
