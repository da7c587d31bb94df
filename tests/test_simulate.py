"""scripts/simulate.py through the real configs: the planar rod and the rod in space (docs/physics.md "Rods in space").

The in-process runs compose configs/simulate.yaml with overrides and call simulate(cfg, tmp_path); one run goes
through the command line as a subprocess. Independent answers: the internal force of dead loads in closed form,
n(s) = F + (S - s) g (notes, Fact 7), the positions as the integral of d3, an orthonormal right-handed frame, and
the same rod given three ways (a constant, polynomials, a file).
"""

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from scipy.integrate import cumulative_trapezoid

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from simulate import simulate  # noqa: E402

import rodnet  # noqa: E402

SMALL = ["solver.n_nodes=101"]
FRAME_COLUMNS = [f"d{i}_{a}" for i in (1, 2, 3) for a in "xyz"]


def cfg_for(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(config_name="simulate", overrides=[*SMALL, *overrides])


def read_rod(path: Path) -> dict[str, np.ndarray]:
    with (path / "rod.csv").open() as fh:
        rows = list(csv.reader(fh))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def run(tmp_path, name, *overrides):
    out = tmp_path / name
    out.mkdir()
    summary = simulate(cfg_for(*overrides), out)
    assert json.loads((out / "simulate.json").read_text()) == summary
    assert (out / "rod.png").stat().st_size > 0
    return summary, read_rod(out)


def test_a_rod_in_space_writes_its_frame_forces_and_verdict(tmp_path):
    summary, rod = run(tmp_path, "space", "natural.value=[2.0,0.5,0.3]", "rod.b2=0.5", "loads=tip_force",
                       "effects.1.fz=0.2")
    assert list(rod) == ["s", "kappa1", "kappa2", "tau", "x", "y", "z", *FRAME_COLUMNS, "n_x", "n_y", "n_z",
                         "m_x", "m_y", "m_z"]
    assert summary["dim"] == 3 and summary["model"] == "spatial" and summary["converged"] is True
    assert summary["stable"] is True and summary["reached_by_loading"] is True and summary["min_eigenvalue"] > 0
    assert summary["tip"] == [rod["x"][-1], rod["y"][-1], rod["z"][-1]] and abs(rod["z"][-1]) > 0.1
    s = rod["s"]
    # the dead-load force in closed form: n = F + (S - s) g, F = (0, -0.3, 0.2), g = (0, -1, 0); 1e-10
    force = np.stack((rod["n_x"], rod["n_y"], rod["n_z"]), -1)
    np.testing.assert_allclose(force, np.stack((0 * s, -0.3 - (1 - s), 0.2 + 0 * s), -1), atol=1e-10)
    frame = np.stack([np.stack([rod[f"d{i}_{a}"] for a in "xyz"], -1) for i in (1, 2, 3)], -2)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", frame, frame), np.broadcast_to(np.eye(3), frame.shape),
                               atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(frame), 1.0, atol=1e-10)
    # r' = d3: the positions against the trapezoid integral of the written tangent (O(h^2) = 1e-4 at N = 101)
    pos = np.stack((rod["x"], rod["y"], rod["z"]), -1)
    np.testing.assert_allclose(pos, cumulative_trapezoid(frame[:, 2], s, axis=0, initial=0.0), atol=1e-4)
    assert np.abs(np.stack((rod["m_x"], rod["m_y"], rod["m_z"]), -1)[-1]).max() < 1e-9  # m(S) = 0


def test_the_rest_shape_three_ways_gives_one_rod(tmp_path):
    # kappa1 = 1 + 2 s, kappa2 = 0.5, tau = -0.3 s^2: as polynomials and as a file; tip positions to 1e-9
    s = np.linspace(0.0, 1.0, 401)
    path = tmp_path / "u0.csv"
    np.savetxt(path, np.stack((s, 1 + 2 * s, 0.5 + 0 * s, -0.3 * s**2), -1), delimiter=",",
               header="s,kappa1,kappa2,tau", comments="")
    poly, _ = run(tmp_path, "poly", "natural.kind=poly", "natural.coeffs=[[1,2],[0.5],[0,0,-0.3]]", "rod.eta=12")
    file, _ = run(tmp_path, "file", "natural.kind=csv", f"natural.path={path}", "rod.eta=12")
    assert poly["model"] == file["model"] == "spatial"
    np.testing.assert_allclose(poly["tip"], file["tip"], atol=1e-9)


@pytest.mark.parametrize("columns", ["s,kappa1,kappa2", "s,kappa1,tau", "s,kappa2,tau"])
def test_a_file_with_two_of_the_three_components_is_refused_by_name(tmp_path, columns):
    path = tmp_path / "u0.csv"
    path.write_text(columns + "\n0,1,2\n1,1,2\n")
    missing = ({"kappa1", "kappa2", "tau"} - set(columns.split(","))).pop()
    with pytest.raises(ValueError, match=rf"not {missing}: a rod in space needs all of s,kappa1,kappa2,tau"):
        simulate(cfg_for("natural.kind=csv", f"natural.path={path}"), tmp_path)


def test_a_planar_rod_keeps_its_columns_and_its_planar_verdict(tmp_path):
    summary, rod = run(tmp_path, "plane", "natural.kind=poly", "natural.coeffs=[0,6]", "rod.eta=15")
    assert summary["dim"] == 2 and summary["model"] == "planar" and summary["stable"] is True
    assert list(rod)[:9] == ["s", "kappa0", "theta", "M", "V", "T", "x", "y", "z"]
    # the default round rod: the in-plane eigenvalue stays the planar one; the out-of-plane modes are judged too,
    # but not the loading path in space (no section given; docs/physics.md "Rods in space: stability")
    assert summary["stable_in_plane"] is True and summary["lowest_mode"] in ("in-plane", "out-of-plane")
    assert summary["min_eigenvalue_space"] <= summary["min_eigenvalue"] and summary["loading_distance_space"] is None
    scene = rodnet.Scene(eta=15.0)
    sol = rodnet.solve(6.0 * torch.linspace(0, 1, 101)[None], scene)
    ref = float(rodnet.stability(sol.kappa0, scene, sol.theta).min_eigenvalue[0])
    assert summary["min_eigenvalue"] == pytest.approx(ref, rel=1e-8)
    # the planar fields written as space vectors: n = V d2 + T d3 has the closed-form dead load (0, -(S - s))
    np.testing.assert_allclose(rod["n_x"], 0.0, atol=1e-9)
    np.testing.assert_allclose(rod["n_y"], -(1 - rod["s"]), atol=1e-9)
    np.testing.assert_allclose(rod["m_z"], rod["M"], atol=0)


def test_a_ribbon_column_says_it_falls_out_of_its_plane(tmp_path):
    # the column standing up at eta S^3 = 6: stable in the plane, not as a b2 = 0.5 ribbon (docs/physics.md)
    summary, _ = run(tmp_path, "column", f"rod.theta0={math.pi / 2}", "rod.eta=6", "rod.b2=0.5")
    assert summary["model"] == "planar" and summary["stable_in_plane"] is True
    assert summary["stable"] is False and summary["reached_by_loading"] is False
    assert summary["lowest_mode"] == "out-of-plane" and "out of its plane" in summary["warning"]


def test_gravity_and_clamp_frame_from_the_rod_config(tmp_path):
    # gravity along -z with the plane's clamp turned to face it: the same rod as the default, rotated
    # (x, y, z) -> (x, -z, y) up to 1e-9
    base, _ = run(tmp_path, "base", "natural.value=[1.0,0.3,0.2]")
    turned, _ = run(tmp_path, "turned", "natural.value=[1.0,0.3,0.2]", "rod.gravity=[0,0,-1]",
                    "rod.clamp_frame=[[0,-1,0],[0,0,-1],[1,0,0]]")
    x, y, z = base["tip"]
    np.testing.assert_allclose(turned["tip"], [x, -z, y], atol=1e-9)


def test_the_command_line_runs_a_rod_in_space(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "simulate.py"), "natural.value=[2,0.5,0.3]",
                          "solver.n_nodes=51", f"hydra.run.dir={tmp_path / 'run'}"], capture_output=True, text=True,
                         cwd=ROOT, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "(spatial model)" in out.stdout and "stable=True" in out.stdout
    summary = json.loads((tmp_path / "run" / "simulate.json").read_text())
    assert summary["dim"] == 3 and summary["converged"] is True
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "simulate.py"), "rod.b2=0",
                          f"hydra.run.dir={tmp_path / 'bad'}"], capture_output=True, text=True, cwd=ROOT, env=env,
                         timeout=300)
    assert bad.returncode == 1 and "b2" in bad.stderr
