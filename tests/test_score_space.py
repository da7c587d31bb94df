"""rodnet.score in space: a run whose deformed_curve.csv has a z column is scored in 3D, from 3-column points
files (whitespace, commas, a CSV header naming x, y, z), to the nearest point of each segment; planar runs score
as before. The reference distances are computed here, independently: to the exact helix, by a bounded scalar
minimisation over its parameter."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from rodnet.score import distances, read_curve, read_points, score_run

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

R, C, T_END = 0.2, 0.05, 4 * math.pi  # the helix (R cos t, -c t, R sin t): a rod hanging down, coiled about y


def helix(t):
    t = np.asarray(t, dtype=np.float64)
    return np.stack((R * np.cos(t), -C * t, R * np.sin(t)), -1)


def write_run(run: Path, curve: np.ndarray, z: bool = True) -> Path:
    """A run directory with deformed_curve.csv as train.py writes it for a rod in space (s, x, y, z, dense)."""
    run.mkdir(parents=True, exist_ok=True)
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))))
    names = ["s", "x", "y"] + (["z"] if z else ["theta"]) + ["dense"]
    cols = [s, curve[:, 0], curve[:, 1], curve[:, 2] if z else np.zeros(len(s)), np.ones(len(s))]
    np.savetxt(run / "deformed_curve.csv", np.column_stack(cols), delimiter=",", header=",".join(names),
               comments="", fmt="%.17g")
    return run


def exact_distance(q: np.ndarray) -> float:
    """The distance from q (3,) to the helix over t in [0, T_END]: a bounded scalar minimisation within 0.3 rad of
    the best of 20 001 samples (the points lie within 0.02 of the helix, whose turns are 2 pi c = 0.31 apart, so
    the nearest point is in that bracket)."""
    t = np.linspace(0.0, T_END, 20001)
    t0 = t[np.argmin(((helix(t) - q) ** 2).sum(-1))]
    res = minimize_scalar(lambda u: float(((helix(u) - q) ** 2).sum()), method="bounded",
                          bounds=(max(0.0, t0 - 0.3), min(T_END, t0 + 0.3)), options=dict(xatol=1e-12))
    return math.sqrt(min(res.fun, float(((helix(t0) - q) ** 2).sum())))


@pytest.fixture(scope="module")
def noisy():
    """101 points on the helix with noise of sigma = 0.002 on every coordinate, and their clean positions."""
    rng = np.random.default_rng(3)
    clean = helix(np.linspace(0.0, T_END, 101))
    return clean + 0.002 * rng.standard_normal(clean.shape), clean


def test_3d_mean_distance_to_a_written_helix_matches_a_direct_computation(tmp_path, noisy):
    points, clean = noisy
    run = write_run(tmp_path / "run", helix(np.linspace(0.0, T_END, 4001)))
    path = tmp_path / "points.txt"
    np.savetxt(path, points)
    score = score_run(run, path, clean=clean)
    direct = np.array([exact_distance(q) for q in points])
    # the 4001-vertex polyline lies within kappa h^2 / 8 ~ 1e-7 of the helix
    assert score["e"] == pytest.approx(direct.mean(), abs=2e-7)
    assert score["e_max"] == pytest.approx(direct.max(), abs=2e-7)
    assert score["n_points"] == 101 and score["truth"] < 2e-7  # the clean points lie on the curve
    # noise of sigma per coordinate: the nearest distance is its part in the normal plane, of mean 1.2533 sigma;
    # for 101 points between 0.9 sigma and 1.6 sigma
    assert 0.9 * 0.002 < score["e"] < 1.6 * 0.002


def test_distances_reach_the_inside_of_a_segment_not_only_its_ends():
    curve = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    q = np.array([[0.5, 0.0, 0.1], [1.0, 0.6, 0.4], [-1.0, 0.0, 0.0], [0.5, 0.3, 0.4]])
    expected = [0.1, math.hypot(0.1, 0.1), 1.0, 0.5]
    assert np.allclose(distances(q, curve), expected, atol=1e-15)
    nearest_vertex = np.linalg.norm(q[:, None] - curve[None], axis=-1).min(1)
    assert nearest_vertex[0] > 0.5  # the segment's interior is what is close


def test_points_files_in_space_read_alike(tmp_path, noisy):
    points, _ = noisy
    files = {"space.txt": lambda p: np.savetxt(p, points, fmt="%.17g"),
             "commas.txt": lambda p: np.savetxt(p, points, fmt="%.17g", delimiter=","),
             "header.csv": lambda p: np.savetxt(p, np.c_[points[:, 2], np.arange(101), points[:, :2]], fmt="%.17g",
                                                delimiter=",", header="z,s,x,y", comments="")}
    for name, write in files.items():
        write(tmp_path / name)
        assert np.array_equal(read_points(tmp_path / name), points), name
    np.savetxt(tmp_path / "plane.csv", points[:, :2], delimiter=",", header="x,y", comments="", fmt="%.17g")
    assert read_points(tmp_path / "plane.csv").shape == (101, 2)


def test_a_planar_run_scores_bit_for_bit_with_or_without_a_zero_z(tmp_path, noisy):
    points, _ = noisy
    plane = points * np.array([1.0, 1.0, 0.0])
    run = write_run(tmp_path / "plane", helix(np.linspace(0.0, T_END, 501)) * np.array([1.0, 1.0, 0.0]), z=False)
    assert read_curve(run).shape == (501, 2)
    np.savetxt(tmp_path / "xy.txt", plane[:, :2], fmt="%.17g")
    np.savetxt(tmp_path / "xyz.txt", plane, fmt="%.17g")
    assert score_run(run, tmp_path / "xy.txt") == score_run(run, tmp_path / "xyz.txt")
    with pytest.raises(ValueError, match="leave the x-y plane.*planar"):
        score_run(run, points)
    space = write_run(tmp_path / "space", helix(np.linspace(0.0, T_END, 501)) * np.array([1.0, 1.0, 0.0]))
    assert read_curve(space).shape == (501, 3)
    assert score_run(space, tmp_path / "xy.txt") == score_run(run, tmp_path / "xy.txt")  # planar points at z = 0


def test_score_cli_scores_a_run_in_space(tmp_path, capsys, noisy):
    import score as score_cli  # scripts/score.py

    points, clean = noisy
    run = write_run(tmp_path / "run", helix(np.linspace(0.0, T_END, 2001)))
    np.savetxt(tmp_path / "p.txt", points)
    np.savetxt(tmp_path / "c.csv", clean, delimiter=",", header="x,y,z", comments="")
    assert score_cli.main([str(run), str(tmp_path / "p.txt"), "--clean", str(tmp_path / "c.csv")]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == score_run(run, points, clean=clean) and printed["n_points"] == 101
    with pytest.raises(ValueError, match="must agree"):
        distances(points, read_curve(run)[:, :2])
