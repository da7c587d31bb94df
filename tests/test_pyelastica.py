"""The PyElastica export (`export_design(..., formats=["pyelastica"])`), the user's frame, and the round trip.

The default suite reads the .npz back with numpy alone: its kappa0 integrates (scipy spline, 20 001 trapezoids) to
rodnet's natural shape, its rest_kappa is that kappa0 on the Voronoi points, the discrete stress-free pose that
build_rod.py makes converges to the natural shape, the material and loads are in SI, and a shifted and scaled
frame moves every file's geometry (train.py's export=[pyelastica] is in tests/test_export.py). The slow tests run
PyElastica (the `sim` extra): the natural pose has no stress, and a design hangs in PyElastica at rodnet's shape
within first-order discretisation error.
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import ezdxf
import numpy as np
import pytest
import torch
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import CubicSpline

import rodnet
from rodnet.export import natural_arcs

ROOT = Path(__file__).resolve().parents[1]
LENGTH, ETA, THETA0 = 0.4, 60.0, 0.2  # a 400 mm rod, eta L^3 = 3.84
S = np.linspace(0.0, LENGTH, 161)
KAPPA0 = 4.0 + 10.0 * S * np.sin(9.0 * S)  # 1/m
G = 9.80665


def design_like(kappa0=KAPPA0, eta=ETA, theta0=THETA0):
    return types.SimpleNamespace(kappa0=torch.as_tensor(kappa0), s=torch.as_tensor(S), eta=eta, theta0=theta0)


def natural_shape(s_nodes, kappa_nodes, theta0, s_query, n_fine: int = 20001) -> np.ndarray:
    """(m, 2) natural shape at s_query, clamp at 0: a cubic spline through kappa0, then fine trapezoids."""
    s = np.linspace(s_nodes[0], s_nodes[-1], n_fine)
    theta = theta0 + cumulative_trapezoid(CubicSpline(s_nodes, kappa_nodes)(s), s, initial=0.0)
    xy = np.stack((cumulative_trapezoid(np.cos(theta), s, initial=0.0),
                   cumulative_trapezoid(np.sin(theta), s, initial=0.0)), 1)
    return np.stack([np.interp(s_query, s, xy[:, k]) for k in (0, 1)], 1)


def load_module(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def no_elastica(monkeypatch):
    """As if PyElastica were not installed: `import elastica` raises ImportError."""
    monkeypatch.setitem(sys.modules, "elastica", None)


def test_the_export_reads_back_as_the_natural_shape_with_numpy_alone(tmp_path, no_elastica):
    written = rodnet.export_design(design_like(), tmp_path, formats=["pyelastica"], tolerances=False, elements=50)
    assert set(written) == {"pyelastica", "build_rod"}
    with np.load(written["pyelastica"], allow_pickle=False) as z:
        f = {k: z[k] for k in z.files}
    n, length = int(f["n_elements"]), float(f["length"])
    assert n == 50 and length == pytest.approx(LENGTH, rel=1e-12)  # metres: mm_per_unit = 1000
    chain = natural_arcs(KAPPA0, S, THETA0)  # rodnet's natural shape, in mm
    s_vertex = np.concatenate(([0.0], np.cumsum(chain.lengths))) / 1000.0
    ours = natural_shape(f["s_design"], f["kappa0_design"], float(f["theta0"]), s_vertex)
    assert np.abs(ours - chain.vertices / 1000.0).max() < 1e-6
    assert f["s_voronoi"] == pytest.approx(np.arange(1, n) * length / n, abs=1e-15)
    assert f["rest_kappa"].shape == (3, n - 1) and not f["rest_kappa"][[0, 2]].any()
    spline = CubicSpline(S, KAPPA0)(f["s_voronoi"])
    assert np.abs(f["rest_kappa"][1] - spline).max() < 1e-6 * np.abs(KAPPA0).max()
    d = f["clamp_directors"]  # rows d1, d2, d3
    assert d @ d.T == pytest.approx(np.eye(3), abs=1e-15) and np.linalg.det(d) == pytest.approx(1.0)
    assert d[2] == pytest.approx([math.cos(THETA0), math.sin(THETA0), 0.0]) and d[1] == pytest.approx([0, 0, 1])
    # the nominal rod reproduces eta
    area, second = math.pi * f["radius"] ** 2, math.pi * f["radius"] ** 4 / 4
    assert f["density"] * area * G / (f["youngs_modulus"] * second) == pytest.approx(ETA, rel=1e-12)
    assert f["radius"] == pytest.approx(LENGTH / 50) and f["gravity"] == pytest.approx([0.0, -G, 0.0])
    assert not f["tip_force"].any() and f["tip_follower_tension"] == 0.0
    # build_rod.py's stress-free pose (numpy): element 0 along theta0, the nodes converge to the natural shape
    build = load_module(written["build_rod"], "build_rod_readback")
    data = build.load(written["pyelastica"])
    errors = []
    for count in (50, 100, 200):
        pos, dirs = build.natural_pose(data, count)
        assert pos.shape == (3, count + 1) and dirs.shape == (3, 3, count)
        assert np.einsum("ijk,ljk->ilk", dirs, dirs) == pytest.approx(np.eye(3)[..., None].repeat(count, 2))
        ref = natural_shape(S, KAPPA0, THETA0, np.linspace(0.0, LENGTH, count + 1))
        errors.append(np.linalg.norm(pos[:2].T - ref, axis=1).max())
    orders = np.log2(np.array(errors[:-1]) / errors[1:])
    assert np.all((orders > 0.9) & (orders < 1.1)), (errors, orders)  # first order: the clamped element 0
    with pytest.raises(ImportError):
        build.build_rod(data)


def test_material_and_tip_loads_are_carried_in_si(tmp_path, no_elastica):
    r, rho = 0.004, 1200.0
    youngs = 4 * rho * G / (ETA * r**2)
    effects = (rodnet.Gravity(), rodnet.TipForce(0.05, -0.3), rodnet.TipFollowerForce(-0.2))
    written = rodnet.export_design(design_like(), tmp_path, formats="pyelastica", tolerances=False, effects=effects,
                                   material=dict(youngs_modulus=youngs, density=rho, radius=r, g=G))
    f = np.load(written["pyelastica"])
    assert (f["radius"], f["density"], f["youngs_modulus"]) == (r, rho, pytest.approx(youngs, rel=1e-15))
    assert f["shear_modulus"] == pytest.approx(youngs / 3)
    weight = rho * math.pi * r**2 * G  # N/m: the unit rodnet's loads are scaled by
    assert f["tip_force"] == pytest.approx([0.05 * weight, -0.3 * weight, 0.0], rel=1e-14)
    assert f["tip_follower_tension"] == pytest.approx(-0.2 * weight, rel=1e-14)
    assert str(f["material"]) == "rod.si"
    # a rectangular section b x h becomes the circle of the same rho A and E I
    b, h = 0.006, 0.003
    area, second = b * h, b * h**3 / 12
    youngs = rho * area * G / (ETA * second)
    written = rodnet.export_design(design_like(), tmp_path / "rect", formats="pyelastica", tolerances=False,
                                   material=dict(youngs_modulus=youngs, density=rho, area=area, second_moment=second))
    f = np.load(written["pyelastica"])
    circle = math.pi * f["radius"] ** 2
    assert f["density"] * circle == pytest.approx(rho * area) and f["radius"] == pytest.approx(math.sqrt(4 * second
                                                                                                          / area))
    assert f["youngs_modulus"] * circle * f["radius"] ** 2 / 4 == pytest.approx(youngs * second)
    with pytest.raises(ValueError, match="material gives eta"):
        rodnet.export_design(design_like(eta=2 * ETA), tmp_path / "bad", formats="pyelastica", tolerances=False,
                             material=dict(youngs_modulus=youngs, density=rho, area=area, second_moment=second))
    with pytest.raises(ValueError, match="material has unknown keys"):
        rodnet.export_design(design_like(), tmp_path / "bad", formats="pyelastica", material=dict(poisson=0.3))
    assert not (tmp_path / "bad").exists()  # refused before anything is written


def test_a_shifted_and_scaled_frame_moves_every_file(tmp_path):
    origin, k = np.array([0.3, -0.2]), 2.5  # internal = (user - origin) k
    written = rodnet.export_design(design_like(), tmp_path, formats=("dxf", "svg", "pyelastica"),
                                   frame={"origin": tuple(origin), "factor": k}, eta_uncertainty=0.1)
    internal = natural_arcs(KAPPA0, S, THETA0)  # mm, clamp at 0
    user = internal.vertices / k + 1000.0 * origin  # user = internal / k + origin
    doc = ezdxf.readfile(written["dxf"])
    pts = np.array([tuple(p) for p in doc.modelspace().query('LWPOLYLINE[layer=="ROD"]')[0].get_points("xy")])
    assert np.abs(pts - user).max() < 1e-6
    assert float(doc.header.custom_vars.get("rodnet_length_mm")) == pytest.approx(1000 * LENGTH / k, rel=1e-9)
    assert float(doc.header.custom_vars.get("rodnet_eta")) == pytest.approx(ETA * k**3)
    assert float(doc.header.custom_vars.get("rodnet_eta_L3")) == pytest.approx(ETA * LENGTH**3)
    root = ET.parse(written["svg"]).getroot()
    ns = {"svg": "http://www.w3.org/2000/svg"}
    d = root.find("svg:path[@id='rod']", ns).get("d").split()
    assert [float(d[1]), -float(d[2])] == pytest.approx(user[0], abs=1e-6)  # SVG's y is down
    assert [float(d[-2]), -float(d[-1])] == pytest.approx(user[-1], abs=1e-6)
    assert json.loads(root.find("svg:metadata", ns).text)["clamp"] == pytest.approx(1000.0 * origin)
    f = np.load(written["pyelastica"])
    assert f["clamp_position"] == pytest.approx([*origin, 0.0]) and f["length"] == pytest.approx(LENGTH / k)
    assert f["eta"] == pytest.approx(ETA * k**3) and f["kappa0_design"] == pytest.approx(KAPPA0 * k)
    build = load_module(written["build_rod"], "build_rod_frame")
    pos, _ = build.natural_pose(build.load(written["pyelastica"]), 400)
    ref = natural_shape(S, KAPPA0, THETA0, np.linspace(0.0, LENGTH, 401)) / k + origin
    assert np.linalg.norm(pos[:2].T - ref, axis=1).max() < 2e-3 * LENGTH / k  # first order at 400 elements
    report = json.loads(written["tolerance_json"].read_text())
    assert report["length_mm"] == pytest.approx(1000 * LENGTH / k) and report["eta"] == pytest.approx(ETA * k**3)
    # a tip force is a length of rod (rho*A*g units): / k, and the hanging shape's moves scale by 1 / k
    tip = (rodnet.Gravity(), rodnet.TipForce(0.0, -0.3))
    scaled = rodnet.export_design(design_like(), tmp_path / "tip", formats="pyelastica", effects=tip,
                                  eta_uncertainty=0.1, frame={"origin": tuple(origin), "factor": k}, mm_per_unit=1.0)
    plain = rodnet.export_design(design_like(), tmp_path / "plain", formats="pyelastica", effects=tip,
                                 eta_uncertainty=0.1, mm_per_unit=1.0)
    rod = np.load(scaled["pyelastica"])  # in metres: a user unit is a millimetre here
    weight = float(rod["density"]) * math.pi * float(rod["radius"]) ** 2 * G
    assert rod["tip_force"][1] == pytest.approx(-0.3 / k * 1e-3 * weight)
    moves = [[c["max_move"] for c in json.loads(w["tolerance_json"].read_text())["cases"]] for w in (scaled, plain)]
    assert moves[0] == pytest.approx(np.array(moves[1]) / k, rel=1e-5)  # the solver's tolerance
    as_object = rodnet.export_design(design_like(), tmp_path / "object", formats="pyelastica", tolerances=False,
                                     frame=types.SimpleNamespace(origin=tuple(origin), factor=k))  # a Frame's fields
    assert np.load(as_object["pyelastica"])["clamp_position"] == pytest.approx(f["clamp_position"])
    for bad in ({"origin": (0.0,), "factor": 1.0}, {"origin": (0, 0), "factor": -1.0}, {"shift": (0, 0)}):
        with pytest.raises(ValueError, match="frame"):
            rodnet.export_design(design_like(), tmp_path / "bad", formats="dxf", frame=bad)


# -- PyElastica itself (pip install -e '.[sim]') ------------------------------------------------------------------

def _elastica():
    return pytest.importorskip("elastica", reason="PyElastica is not installed: pip install -e '.[sim]'")


@pytest.mark.slow
def test_the_natural_pose_is_stress_free_in_pyelastica(tmp_path):
    _elastica()
    written = rodnet.export_design(design_like(), tmp_path, formats="pyelastica", tolerances=False)
    build = load_module(written["build_rod"], "build_rod_stress_free")
    data = build.load(written["pyelastica"])
    rod = build.build_rod(data, 60)
    kappa, _ = build.rest_kappa(data, 60)
    assert np.abs(rod.kappa - kappa).max() < 1e-9 * np.abs(KAPPA0).max()
    assert np.abs(rod.sigma).max() < 1e-12
    assert rod.rest_lengths.sum() == pytest.approx(LENGTH)


@pytest.mark.slow
@pytest.mark.parametrize("loads", ["gravity", "tip_force"])
def test_a_design_hangs_in_pyelastica_as_rodnet_says(loads):
    """The default random target at eta = 10; tip_force: the dead load as PyElastica's EndpointForces."""
    _elastica()
    sys.path.insert(0, str(ROOT / "scripts"))
    from roundtrip_pyelastica import default_design, effects_of, roundtrip

    result = default_design(10.0, loads)
    out = roundtrip(result, effects_of(loads), elements=(40, 80))
    assert all(row["at_rest"] and row["speed"] < 1e-4 for row in out["rows"]), out
    assert out["order_max"] >= 0.8 and out["order_mean"] >= 0.8, out
    assert out["rows"][-1]["max"] <= 0.02, out  # in units of L
