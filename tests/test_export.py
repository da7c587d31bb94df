"""Fabrication export (`rodnet.export_design`), the tolerance report and the sensitivity over the eta interval.

The natural shape is checked against its own independent integral (scipy quadrature of a cubic spline through
kappa0, at 50x the file's resolution), the files are read back with ezdxf and xml.etree, and every tolerance and
sensitivity figure is checked against a direct re-solve of the perturbed rod.
"""

from __future__ import annotations

import json
import math
import re
import types
import xml.etree.ElementTree as ET

import ezdxf
import numpy as np
import pytest
import torch
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import CubicSpline

import rodnet
from rodnet.export import natural_arcs
from rodnet.gradients import hermite_curve
from rodnet.sensitivity import eta_interval, eta_quadrature, tolerance

LENGTH, ETA, THETA0 = 0.4, 60.0, 0.2  # a 400 mm rod, eta L^3 = 3.84
S = np.linspace(0.0, LENGTH, 161)
KAPPA0 = 4.0 + 10.0 * S * np.sin(9.0 * S)  # 1/m


def design_like(kappa0=KAPPA0, eta=ETA, theta0=THETA0):
    """What export_design reads off a DesignResult."""
    return types.SimpleNamespace(kappa0=torch.as_tensor(kappa0), s=torch.as_tensor(S), eta=eta, theta0=theta0)


def natural_reference(n_fine: int = 20001) -> tuple[np.ndarray, np.ndarray]:
    """s (m,) and the natural shape (m, 2) in mm, by trapezoids on a fine grid through a spline of kappa0."""
    s = np.linspace(0.0, LENGTH, n_fine)
    theta = THETA0 + cumulative_trapezoid(CubicSpline(S, KAPPA0)(s), s, initial=0.0)
    xy = np.stack((cumulative_trapezoid(np.cos(theta), s, initial=0.0),
                   cumulative_trapezoid(np.sin(theta), s, initial=0.0)), 1)
    return s, 1000.0 * xy


def arc_length_of_bulges(points: np.ndarray) -> float:
    """Length of a polyline with bulges (rows x, y, bulge): each segment an arc of turn 4 atan(bulge)."""
    chord = np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1)
    turn = 4.0 * np.arctan(points[:-1, 2])
    return float(np.sum(np.where(np.abs(turn) > 1e-15, chord * (turn / 2) / np.sin(turn / 2 + 1e-300), chord)))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    return out, rodnet.export_design(design_like(), out, formats=("dxf", "svg"), eta_uncertainty=0.1)


def test_export_writes_every_file(exported):
    out, written = exported
    assert set(written) == {"dxf", "svg", "tolerance_md", "tolerance_json"}
    for name in ("natural_shape.dxf", "natural_shape.svg", "tolerance.md", "tolerance.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0


def test_dxf_reads_back_as_the_natural_shape_in_mm(exported):
    out, _ = exported
    doc = ezdxf.readfile(out / "natural_shape.dxf")
    assert doc.units == ezdxf.units.MM
    rods = doc.modelspace().query('LWPOLYLINE[layer=="ROD"]')
    assert len(rods) == 1
    pts = np.array([tuple(p) for p in rods[0].get_points("xyb")], dtype=float)
    assert arc_length_of_bulges(pts) == pytest.approx(1000.0 * LENGTH, rel=1e-6)
    assert np.allclose(pts[0, :2], 0.0)  # the clamp end is the first vertex
    s_ref, ref = natural_reference()
    chain = natural_arcs(KAPPA0, S, THETA0)
    s_vertex = np.concatenate(([0.0], np.cumsum(chain.lengths))) / 1000.0
    at_vertex = np.stack([np.interp(s_vertex, s_ref, ref[:, k]) for k in (0, 1)], 1)
    assert np.abs(pts[:, :2] - at_vertex).max() < 1e-3  # mm: a micrometre over a 400 mm rod
    clamp = doc.modelspace().query('*[layer=="CLAMP"]')
    assert {e.dxftype() for e in clamp} >= {"LINE", "CIRCLE", "TEXT"}
    texts = " ".join(e.dxf.text for e in doc.modelspace().query('TEXT[layer=="INFO"]'))
    assert "400 mm" in texts and f"eta = rho*A*g/(E*I) = {ETA:g}" in texts
    assert float(doc.header.custom_vars.get("rodnet_length_mm")) == pytest.approx(400.0, rel=1e-9)
    assert float(doc.header.custom_vars.get("rodnet_eta")) == pytest.approx(ETA)


def _svg_path_length(d: str) -> tuple[float, np.ndarray]:
    tokens = re.findall(r"[MLA]|-?[\d.]+(?:e[-+]?\d+)?", d)
    i, pos, total, points = 0, None, 0.0, []
    while i < len(tokens):
        cmd = tokens[i]
        if cmd == "M":
            pos = np.array([float(tokens[i + 1]), float(tokens[i + 2])])
            i += 3
        elif cmd == "L":
            new = np.array([float(tokens[i + 1]), float(tokens[i + 2])])
            total += float(np.linalg.norm(new - pos))
            pos, i = new, i + 3
        else:  # A rx ry rotation large sweep x y
            r = float(tokens[i + 1])
            new = np.array([float(tokens[i + 6]), float(tokens[i + 7])])
            chord = float(np.linalg.norm(new - pos))
            total += 2.0 * r * math.asin(min(1.0, chord / (2.0 * r)))
            pos, i = new, i + 8
        points.append(pos)
    return total, np.array(points)


def test_svg_parses_with_the_right_size_and_path_length(exported):
    out, _ = exported
    root = ET.parse(out / "natural_shape.svg").getroot()
    ns = {"svg": "http://www.w3.org/2000/svg"}
    _, ref = natural_reference()
    margin = 10.0
    width = float(np.ptp(ref[:, 0])) + 2 * margin
    height = float(np.ptp(ref[:, 1])) + 2 * margin
    assert root.get("width").endswith("mm") and root.get("height").endswith("mm")
    assert float(root.get("width")[:-2]) == pytest.approx(width, abs=1e-3)
    assert float(root.get("height")[:-2]) == pytest.approx(height, abs=1e-3)
    vb = [float(v) for v in root.get("viewBox").split()]
    assert vb[2:] == pytest.approx([width, height], abs=1e-3)  # one user unit is one millimetre
    path = root.find("svg:path[@id='rod']", ns)
    length, pts = _svg_path_length(path.get("d"))
    assert length == pytest.approx(1000.0 * LENGTH, rel=1e-6)
    assert np.abs(pts[-1] - ref[-1] * (1, -1)).max() < 1e-3  # the free end, with SVG's y down
    assert root.find("svg:g[@id='clamp']", ns) is not None
    meta = json.loads(root.find("svg:metadata", ns).text)
    assert meta["length_mm"] == pytest.approx(400.0) and meta["eta"] == ETA


def test_tolerance_numbers_match_a_direct_re_solve(exported):
    out, _ = exported
    report = json.loads((out / "tolerance.json").read_text())
    assert report["length_mm"] == pytest.approx(400.0)
    kmax = float(np.abs(KAPPA0).max())
    assert report["kappa0_max_abs"] == pytest.approx(kmax)
    assert report["min_bend_radius_mm"] == pytest.approx(1000.0 / kmax)
    cases = {c["name"]: c for c in report["cases"]}
    assert set(cases) == {"kappa0 -1%", "kappa0 +1%", "kappa0 -5%", "kappa0 +5%", "eta -10%", "eta +10%"}
    nominal = rodnet.solve(torch.as_tensor(KAPPA0)[None], rodnet.Scene(eta=ETA, length=LENGTH, theta0=THETA0))
    for name, factor, eta in (("kappa0 +5%", 1.05, ETA), ("kappa0 -1%", 0.99, ETA), ("eta +10%", 1.0, 1.1 * ETA)):
        sol = rodnet.solve(torch.as_tensor(factor * KAPPA0)[None],
                           rodnet.Scene(eta=eta, length=LENGTH, theta0=THETA0))
        move = torch.hypot(sol.x - nominal.x, sol.y - nominal.y)[0].numpy() * 1000.0
        assert cases[name]["max_move_mm"] == pytest.approx(move.max(), rel=1e-6, abs=1e-9)
        assert cases[name]["tip_move_mm"] == pytest.approx(move[-1], rel=1e-6, abs=1e-9)
    text = (out / "tolerance.md").read_text()
    assert "smallest bend radius" in text and "| kappa0 +5% |" in text


def test_unknown_export_format_and_bad_units_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"unknown export format\(s\) \['step'\]"):
        rodnet.export_design(design_like(), tmp_path, formats=("dxf", "step"))
    with pytest.raises(ValueError, match="mm_per_unit must be a finite number > 0"):
        rodnet.export_design(design_like(), tmp_path, mm_per_unit=-1.0)
    with pytest.raises(ValueError, match="eta_uncertainty"):
        rodnet.export_design(design_like(), tmp_path, formats=(), eta_uncertainty=1.5)
    with pytest.raises(ValueError, match="kappa0 and s_nodes"):
        natural_arcs(KAPPA0[:-1], S)


def test_a_straight_rod_exports_straight_lines(tmp_path):
    written = rodnet.export_design(design_like(kappa0=np.zeros_like(S), theta0=0.0), tmp_path)
    root = ET.parse(written["svg"]).getroot()
    path = root.find("{http://www.w3.org/2000/svg}path")
    length, _ = _svg_path_length(path.get("d"))
    assert " A " not in path.get("d") and length == pytest.approx(400.0, rel=1e-12)
    report = json.loads(written["tolerance_json"].read_text())
    assert report["min_bend_radius_mm"] is None
    assert all(c["max_move"] == 0.0 for c in report["cases"] if c["kind"] == "kappa0")


# -- sensitivity over the eta interval ---------------------------------------------------------------------------

def test_eta_quadrature_nodes_and_weights():
    nodes, weights = eta_quadrature(10.0, 0.1, 5)
    assert nodes[0] == pytest.approx(9.0) and nodes[-1] == pytest.approx(11.0) and nodes[2] == pytest.approx(10.0)
    for degree in range(8):  # Gauss-Lobatto with 5 nodes is exact to degree 7: the mean of eta^k over [9, 11]
        exact = (11.0 ** (degree + 1) - 9.0 ** (degree + 1)) / ((degree + 1) * 2.0)
        assert np.dot(weights, nodes**degree) == pytest.approx(exact, rel=1e-12)
    nodes, weights = eta_quadrature(10.0, 0.1, 3, rule="legendre")
    assert np.dot(weights, nodes**5) == pytest.approx((11.0**6 - 9.0**6) / 12.0, rel=1e-12)
    assert eta_interval(10.0, 0.0) == (10.0, 10.0)
    with pytest.raises(ValueError, match="eta must be a finite number > 0"):
        eta_interval(-1.0, 0.1)
    with pytest.raises(ValueError, match=r"must be in \[0, 1\)"):
        eta_interval(10.0, -0.1)


def test_sensitivity_against_direct_solves():
    """A target that is the design's own hanging shape: e = 0 at the nominal eta, and e at the interval's ends is
    the mean distance of a directly solved rod to those points."""
    scene = rodnet.Scene(eta=ETA, length=LENGTH, theta0=THETA0)
    nominal = rodnet.solve(torch.as_tensor(KAPPA0)[None], scene)
    s_pts = torch.linspace(0.0, LENGTH, 60)[None]
    points = hermite_curve(LENGTH / (len(S) - 1), nominal.x, nominal.y, nominal.theta, s_pts)[0].numpy()
    out = rodnet.sensitivity(KAPPA0, S, points, ETA, 0.1, s_points=s_pts[0].numpy(), project=False, theta0=THETA0)
    assert out["eta_interval"] == pytest.approx([0.9 * ETA, 1.1 * ETA])
    assert out["e_nodes"][2] == pytest.approx(0.0, abs=1e-12)
    ends = []
    for eta in (0.9 * ETA, 1.1 * ETA):
        sol = rodnet.solve(torch.as_tensor(KAPPA0)[None], rodnet.Scene(eta=eta, length=LENGTH, theta0=THETA0))
        curve = hermite_curve(LENGTH / (len(S) - 1), sol.x, sol.y, sol.theta, s_pts)[0].numpy()
        ends.append(np.linalg.norm(curve - points, axis=1).mean() / LENGTH)
    assert [out["e_nodes"][0], out["e_nodes"][-1]] == pytest.approx(ends, rel=1e-9)
    assert out["e_worst"] == pytest.approx(max(out["e_nodes"])) and out["e_worst"] >= max(ends)
    assert 0 < out["e_mean"] < out["e_worst"]
    eps = 1e-5
    tips = [rodnet.solve(torch.as_tensor(KAPPA0)[None], rodnet.Scene(eta=ETA + d, length=LENGTH, theta0=THETA0))
            for d in (eps, -eps)]
    fd = [float(getattr(tips[0], v)[0, -1] - getattr(tips[1], v)[0, -1]) / (2 * eps) for v in ("x", "y")]
    assert out["tip_deta"] == pytest.approx(fd, rel=1e-6)
    projected = rodnet.sensitivity(KAPPA0, S, points, ETA, 0.1, theta0=THETA0)
    assert projected["e_nodes"][2] < 1e-9  # the distance to the curve, each point at its foot
    assert projected["e_worst"] < out["e_worst"]  # feet are nearer than the points' own s


def test_tolerance_without_an_eta_interval_reports_curvature_cases_only():
    report = tolerance(KAPPA0, S, ETA, 0.0, theta0=THETA0, curvature_errors=(0.02,))
    assert [c["name"] for c in report["cases"]] == ["kappa0 -2%", "kappa0 +2%"]
    with pytest.raises(ValueError, match="curvature_errors"):
        tolerance(KAPPA0, S, ETA, 0.1, curvature_errors=(1.5,))


# -- train.py: export=[dxf,svg] and the sensitivity in metrics.json ------------------------------------------------

def test_train_writes_the_sensitivity_and_the_fabrication_files(tmp_path, monkeypatch):
    """export=[dxf,svg,pyelastica] with loads=tip_force and rod.si (eta = 10), PyElastica not importable."""
    import sys
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "scripts"))
    from train import train

    monkeypatch.setitem(sys.modules, "elastica", None)  # as if PyElastica were not installed
    r, rho, g = 0.02, 1000.0, 9.80665
    youngs = 4 * rho * g / (10.0 * r**2)
    with initialize_config_dir(config_dir=str(root / "configs"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "max_iter=3", "solver.n_nodes=101", "tensorboard.enabled=false", "export=[dxf,svg,pyelastica]",
            "rod.eta_uncertainty=0.1", "loads=tip_force",
            f"rod.si={{youngs_modulus: {youngs!r}, density: {rho}, radius: {r}, g: {g}}}"])
    m = train(cfg, tmp_path, progress=False)
    assert m["eta"] == pytest.approx(10.0)
    rod = np.load(tmp_path / "rod_pyelastica.npz")
    assert (tmp_path / "build_rod.py").is_file() and str(rod["material"]) == "rod.si"
    assert rod["youngs_modulus"] == pytest.approx(youngs) and rod["radius"] == r
    assert rod["theta0"] == pytest.approx(m["theta0"])
    assert rod["tip_force"] == pytest.approx([0.0, -0.3 * rho * math.pi * r**2 * g, 0.0])  # loads=tip_force, in N
    sens = json.loads((tmp_path / "metrics.json").read_text())["sensitivity"]
    assert set(sens) >= {"eta_interval", "e_worst", "e_mean", "tip_deta"}
    assert sens["eta_interval"] == pytest.approx([0.9 * m["eta"], 1.1 * m["eta"]])
    assert sens["e_nominal"] == pytest.approx(m["e"], rel=1e-6)  # the design's own e at the nominal eta
    assert sens["e_worst"] >= sens["e_mean"] >= m["e"] * (1 - 1e-9) and len(sens["tip_deta"]) == 2
    for name in ("natural_shape.dxf", "natural_shape.svg", "tolerance.md", "tolerance.json"):
        assert (tmp_path / name).is_file()
    report = json.loads((tmp_path / "tolerance.json").read_text())
    assert report["eta_interval"] == pytest.approx(sens["eta_interval"])
    with initialize_config_dir(config_dir=str(root / "configs"), version_base="1.3"):
        bad = compose(config_name="train", overrides=["export=[dxf,step]"])
    with pytest.raises(ValueError, match="export must be a list from"):
        train(bad, tmp_path / "bad", progress=False)


def test_the_dxf_header_holds_the_drawing_extents(exported):
    """$EXTMIN/$EXTMAX (a CAD viewer's zoom-to-fit) enclose every vertex of the rod and the clamp marker, and
    are the drawing's own extents, not ezdxf's unset +-1e20."""
    out, _ = exported
    doc = ezdxf.readfile(out / "natural_shape.dxf")
    lo, hi = np.array(doc.header["$EXTMIN"])[:2], np.array(doc.header["$EXTMAX"])[:2]
    rod = np.array([p[:2] for p in next(iter(doc.modelspace().query("LWPOLYLINE"))).get_points("xy")])
    _, reference = natural_reference()  # the natural shape in mm, independently integrated
    assert np.all(lo <= rod.min(0) + 1e-9) and np.all(hi >= rod.max(0) - 1e-9)
    assert np.all(lo <= reference.min(0) + 0.01) and np.all(hi >= reference.max(0) - 0.01)
    assert np.all(hi - lo < 3 * np.ptp(reference, axis=0).max())  # the drawing, with its labels: not 2e20


def test_export_prints_no_ezdxf_info_lines(tmp_path, caplog):
    import logging

    with caplog.at_level(logging.INFO):
        rodnet.export_design(design_like(), tmp_path, formats=("dxf", "svg"), eta_uncertainty=0.0)
    assert (tmp_path / "natural_shape.dxf").is_file()
    assert not [r.getMessage() for r in caplog.records if r.name.startswith("ezdxf")]
    assert logging.getLogger("ezdxf").level == logging.NOTSET  # the quieting is undone
