"""The natural (stress-free) shape of a design as a file to make the rod from, and its tolerance report.

docs/fabrication.md §3 has the file layouts and what the tests check.

The shape is kappa0 integrated from the clamp: theta(s) = theta0 + int_0^s kappa0, Gamma' = (cos theta, sin theta)
(docs/physics.md §1.1, with no load). It is written as a chain of circular arcs, one per sub-interval of the
design grid, each with the exact turn int kappa0 over it (kappa0 read off the solver's own interpolant,
`rodnet.curvature.GridCurvature`). Why arcs: a wire bender and a CAM program both think in arcs, an arc's length
is exact (the file's rod is exactly L long, where a polyline of chords would be short by ~kappa^2 h^2 / 24), and
the bend radius of every piece is in the file.

Units. Files are in millimetres at real scale: a target unit is `mm_per_unit` millimetres, 1000 by default, i.e.
the target (and `rod.length`) is in metres. For a target scaled to unit length give mm_per_unit = the real
length in mm over the design's length.

- DXF (R2010, through ezdxf): $INSUNITS = millimetres; layer ROD holds one LWPOLYLINE whose bulges are the arcs
  (bulge = tan(turn / 4)); layer CLAMP marks the clamped end (a bar across the rod and a circle at s = 0, and the
  word CLAMP); layer INFO has the rod's length, eta and the smallest bend radius as text; the same values are in
  the header's custom properties (rodnet_length_mm, rodnet_eta, ...); $EXTMIN/$EXTMAX are the drawing's extents.
- SVG: width and height in mm, the viewBox in mm (1 user unit = 1 mm), y up turned to SVG's y down; the path
  id="rod" uses A (arc) commands; the clamp is marked; title, desc and metadata carry the length and eta.
- tolerance.md / tolerance.json: `rodnet.sensitivity.tolerance` in mm.
- rod_pyelastica.npz / build_rod.py: the rod for PyElastica in SI units (rodnet.elastica_export,
  docs/pyelastica.md).

Frames. A design lives in an internal frame with the clamp at the origin; `frame` = {"origin": (x, y),
"factor": k} says internal = (user - origin) k, and every file is written in the user's coordinates (lengths / k,
tip loads / k, as they are lengths of rod in rho*A*g units, kappa0 k, eta k^3, the clamp at origin).
"""

from __future__ import annotations

import json
import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .curvature import GridCurvature
from .elastica_export import DEFAULT_ELEMENTS, pyelastica_rod, write_pyelastica
from .scene import Gravity, TipFollowerForce, TipForce
from .sensitivity import DEFAULT_ETA_UNCERTAINTY, tolerance

FORMATS = ("dxf", "svg", "pyelastica")
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(3)


@dataclass(frozen=True)
class ArcChain:
    """The natural shape as M circular arcs, in mm.

    vertices (M + 1, 2): the arcs' ends, from the clamp; turns (M,): each arc's turn in rad (> 0 to the left);
    lengths (M,): arc lengths; theta (M + 1,): the tangent angle at each vertex.
    """

    vertices: np.ndarray
    turns: np.ndarray
    lengths: np.ndarray
    theta: np.ndarray

    @property
    def length(self) -> float:
        return float(self.lengths.sum())

    @property
    def bulges(self) -> np.ndarray:
        """DXF bulge of each arc, tan(turn / 4)."""
        return np.tan(self.turns / 4.0)

    def sample(self, per_arc: int = 4) -> np.ndarray:
        """Points (M per_arc + 1, 2) on the arcs (for bounding boxes and plots)."""
        t = np.arange(per_arc) / per_arc
        turn = self.turns[:, None] * t
        th0 = self.theta[:-1, None]
        # a point at arc length t*l along an arc that starts at angle th0 and turns by turn
        chord = self.lengths[:, None] * t * _sinc(turn / 2)
        pts = self.vertices[:-1, None, :] + chord[..., None] * np.stack((np.cos(th0 + turn / 2),
                                                                          np.sin(th0 + turn / 2)), -1)
        return np.concatenate((pts.reshape(-1, 2), self.vertices[-1:]), 0)


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x) / x, 1 at 0."""
    return np.sinc(np.asarray(x) / np.pi)


def natural_arcs(kappa0, s_nodes, theta0: float = 0.0, mm_per_unit: float = 1000.0, refine: int = 8,
                 origin=(0.0, 0.0)) -> ArcChain:
    """The natural shape of kappa0 (N,) on uniform nodes s_nodes (N,) over [0, S] as arcs in mm, the clamp at
    `origin` (in target units, default 0).

    Each of the N - 1 grid intervals is cut into `refine` arcs; an arc's turn is the 3-point Gauss integral of the
    solver's piecewise-cubic kappa0 over it (exact for that cubic), so theta is exact at every vertex and the
    chain's length is S * mm_per_unit to rounding.
    """
    kap = torch.as_tensor(np.asarray(kappa0.detach().cpu() if isinstance(kappa0, torch.Tensor) else kappa0,
                                     dtype=np.float64))
    s = np.asarray(s_nodes.detach().cpu() if isinstance(s_nodes, torch.Tensor) else s_nodes, dtype=np.float64)
    if kap.ndim != 1 or s.shape != tuple(kap.shape) or len(s) < 2:
        raise ValueError(f"kappa0 and s_nodes must both have shape (N,), N >= 2; got {tuple(kap.shape)} and "
                         f"{s.shape}")
    if not (np.isfinite(s).all() and bool(torch.isfinite(kap).all())):
        raise ValueError("kappa0 and s_nodes must be finite")
    length = float(s[-1] - s[0])
    if not length > 0 or not np.allclose(np.diff(s), length / (len(s) - 1), rtol=1e-4, atol=0.0):  # float32 s too
        raise ValueError("s_nodes must be uniform nodes over [0, S], increasing")
    if not (isinstance(mm_per_unit, (int, float)) and math.isfinite(mm_per_unit) and mm_per_unit > 0):
        raise ValueError(f"mm_per_unit must be a finite number > 0, got {mm_per_unit!r}")
    if isinstance(refine, bool) or not isinstance(refine, int) or refine < 1:
        raise ValueError(f"refine must be an integer >= 1, got {refine!r}")
    m = refine * (len(s) - 1)
    edges = np.linspace(0.0, length, m + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    # keep every Gauss point strictly inside its grid interval, where the solver's cubic is one polynomial
    q = (mid[:, None] + half[:, None] * _GAUSS_X[None, :]).ravel()
    values = GridCurvature(kap[None], length)(torch.as_tensor(q))[0].numpy().reshape(m, 3)
    turns = (values * _GAUSS_W).sum(1) * half
    theta = float(theta0) + np.concatenate(([0.0], np.cumsum(turns)))
    lengths = 2.0 * half
    chord = lengths * _sinc(turns / 2)
    steps = chord[:, None] * np.stack((np.cos(theta[:-1] + turns / 2), np.sin(theta[:-1] + turns / 2)), -1)
    clamp = _point("origin", origin)
    vertices = clamp + np.concatenate((np.zeros((1, 2)), np.cumsum(steps, 0)), 0)
    return ArcChain(vertices * mm_per_unit, turns, lengths * mm_per_unit, theta)


def _point(name: str, value) -> np.ndarray:
    """Two finite numbers as an array (2,), else ValueError naming the parameter."""
    try:
        point = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        point = np.full(3, np.nan)
    if point.shape != (2,) or not np.isfinite(point).all():
        raise ValueError(f"{name} must be two finite numbers (x, y), got {value!r}")
    return point


def _info(length_mm: float, eta: float | None, eta_l3: float | None, radius_mm: float | None) -> list[str]:
    lines = ["rodnet natural shape (stress-free), clamped end marked CLAMP", f"rod length L = {length_mm:.6g} mm"]
    if eta is not None:
        lines.append(f"eta = rho*A*g/(E*I) = {eta:.6g} per unit^3 (eta*L^3 = {eta_l3:.6g})")
    lines.append("smallest bend radius = " + ("none (straight)" if radius_mm is None else f"{radius_mm:.6g} mm"))
    return lines


def write_dxf(path, chain: ArcChain, eta: float | None = None, eta_l3: float | None = None,
              min_bend_radius_mm: float | None = None) -> Path:
    """The arc chain as a DXF in mm (see the module docstring for layers and metadata)."""
    quiet = logging.getLogger("ezdxf")
    level = quiet.level
    quiet.setLevel(max(level, logging.WARNING))  # ezdxf logs at INFO every dictionary it creates, every header
    try:                                         # variable it skips: a dozen lines per export
        return _write_dxf(Path(path), chain, eta, eta_l3, min_bend_radius_mm)
    finally:
        quiet.setLevel(level)


def _write_dxf(path: Path, chain: ArcChain, eta, eta_l3, min_bend_radius_mm) -> Path:
    import ezdxf
    from ezdxf import appsettings, units

    doc = ezdxf.new("R2010", setup=True)
    doc.units = units.MM
    doc.header["$MEASUREMENT"] = 1
    for name, color in (("ROD", 7), ("CLAMP", 1), ("INFO", 3)):
        doc.layers.add(name, color=color)
    msp = doc.modelspace()
    bulge = np.append(chain.bulges, 0.0)
    msp.add_lwpolyline([(float(x), float(y), 0.0, 0.0, float(b)) for (x, y), b in zip(chain.vertices, bulge)],
                       format="xyseb", dxfattribs={"layer": "ROD"})
    size = _marker_size(chain)
    t0 = chain.theta[0]
    normal = np.array([-math.sin(t0), math.cos(t0)])
    c = chain.vertices[0]
    msp.add_line(tuple(c - size * normal), tuple(c + size * normal), dxfattribs={"layer": "CLAMP"})
    msp.add_circle(tuple(c), 0.3 * size, dxfattribs={"layer": "CLAMP"})
    back = c - 1.5 * size * np.array([math.cos(t0), math.sin(t0)])
    msp.add_text("CLAMP", height=0.5 * size, dxfattribs={"layer": "CLAMP"}).set_placement(tuple(back))
    lo = chain.sample().min(0)
    for i, line in enumerate(_info(chain.length, eta, eta_l3, min_bend_radius_mm)):
        msp.add_text(line, height=0.4 * size, dxfattribs={"layer": "INFO"}).set_placement(
            (float(lo[0]), float(lo[1] - (2 + 0.8 * i) * size)))
    for key, value in (("rodnet_length_mm", chain.length), ("rodnet_eta", eta), ("rodnet_eta_L3", eta_l3),
                       ("rodnet_min_bend_radius_mm", min_bend_radius_mm), ("rodnet_units", "mm")):
        if value is not None:
            doc.header.custom_vars.append(key, value if isinstance(value, str) else f"{value:.12g}")
    # $EXTMIN/$EXTMAX: the drawing's extents, which a CAD viewer's zoom-to-fit reads (unset, they stay +-1e20;
    # set in the model space too, where saving copies them from into the header)
    appsettings.update_extents(doc)
    doc.saveas(path)
    return path


def _marker_size(chain: ArcChain) -> float:
    """Clamp-marker half-length in mm: 3 % of the shape's extent, at least 2 mm."""
    extent = float(np.ptp(chain.sample(), axis=0).max())
    return max(2.0, 0.03 * extent)


def svg_box(chain: ArcChain, margin_mm: float) -> tuple[float, float, float, float]:
    """(min x, max x, min y, max y) of the drawing in mm, y up: the rod's arcs and the margin."""
    pts = chain.sample(8)
    lo, hi = pts.min(0) - margin_mm, pts.max(0) + margin_mm
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def write_svg(path, chain: ArcChain, eta: float | None = None, eta_l3: float | None = None,
              min_bend_radius_mm: float | None = None, margin_mm: float = 10.0, stroke_mm: float = 0.2) -> Path:
    """The arc chain as an SVG at real scale: width/height in mm, 1 user unit = 1 mm (module docstring)."""
    if not (math.isfinite(margin_mm) and margin_mm >= 0):
        raise ValueError(f"margin_mm must be a finite number >= 0, got {margin_mm!r}")
    path = Path(path)
    x0, x1, y0, y1 = svg_box(chain, margin_mm)
    width, height = x1 - x0, y1 - y0
    ns = "http://www.w3.org/2000/svg"
    ET.register_namespace("", ns)
    root = ET.Element(f"{{{ns}}}svg", width=f"{width:.6f}mm", height=f"{height:.6f}mm",
                      viewBox=f"{x0:.6f} {-y1:.6f} {width:.6f} {height:.6f}", version="1.1")
    info = _info(chain.length, eta, eta_l3, min_bend_radius_mm)
    ET.SubElement(root, f"{{{ns}}}title").text = "rodnet natural shape"
    ET.SubElement(root, f"{{{ns}}}desc").text = "; ".join(info)
    meta = ET.SubElement(root, f"{{{ns}}}metadata")
    meta.text = json.dumps(dict(length_mm=chain.length, eta=eta, eta_L3=eta_l3, min_bend_radius_mm=min_bend_radius_mm,
                                units="mm", clamp=[float(v) for v in chain.vertices[0]]))
    v = chain.vertices
    d = [f"M {v[0, 0]:.9f} {-v[0, 1]:.9f}"]
    for k, turn in enumerate(chain.turns):
        x, y = v[k + 1, 0], -v[k + 1, 1]
        if abs(turn) < 1e-12:
            d.append(f"L {x:.9f} {y:.9f}")
        else:
            # y is flipped, so a left (counter-clockwise) turn is SVG's positive-angle sweep
            radius = chain.lengths[k] / abs(turn)
            d.append(f"A {radius:.12g} {radius:.12g} 0 {int(abs(turn) > math.pi)} {int(turn > 0)} {x:.9f} {y:.9f}")
    ET.SubElement(root, f"{{{ns}}}path", id="rod", d=" ".join(d), fill="none", stroke="black",
                  **{"stroke-width": f"{stroke_mm:g}"})
    size = _marker_size(chain)
    t0 = chain.theta[0]
    nx, ny = -math.sin(t0) * size, math.cos(t0) * size
    clamp = ET.SubElement(root, f"{{{ns}}}g", id="clamp", stroke="red", fill="none",
                          **{"stroke-width": f"{stroke_mm:g}"})
    cx, cy = chain.vertices[0, 0], -chain.vertices[0, 1]  # SVG's y down
    ET.SubElement(clamp, f"{{{ns}}}line", x1=f"{cx - nx:.6f}", y1=f"{cy + ny:.6f}", x2=f"{cx + nx:.6f}",
                  y2=f"{cy - ny:.6f}")
    ET.SubElement(clamp, f"{{{ns}}}circle", cx=f"{cx:.6f}", cy=f"{cy:.6f}", r=f"{0.3 * size:.6f}")
    label = ET.SubElement(root, f"{{{ns}}}text", x=f"{cx + 0.5 * size:.6f}", y=f"{cy - 0.5 * size:.6f}", fill="red",
                          **{"font-size": f"{0.5 * size:.3f}", "font-family": "sans-serif"})
    label.text = "CLAMP"
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def tolerance_report(report: dict, mm_per_unit: float = 1000.0) -> tuple[dict, str]:
    """`rodnet.sensitivity.tolerance`'s dict with every length also in mm, and the same as Markdown."""
    mm = float(mm_per_unit)
    out = dict(report, units=dict(mm_per_unit=mm, note="lengths in the target's units and, *_mm, in millimetres"))
    out["length_mm"] = report["length"] * mm
    out["kappa0_max_abs_per_mm"] = report["kappa0_max_abs"] / mm
    out["min_bend_radius_mm"] = None if report["min_bend_radius"] is None else report["min_bend_radius"] * mm
    out["cases"] = [dict(c, max_move_mm=c["max_move"] * mm, mean_move_mm=c["mean_move"] * mm,
                         tip_move_mm=c["tip_move"] * mm) for c in report["cases"]]
    lo, hi = report["eta_interval"]
    radius = "none (straight rod)" if out["min_bend_radius_mm"] is None else f"{out['min_bend_radius_mm']:.4g} mm"
    lines = [
        "# Tolerance report",
        "",
        f"- rod length L = {out['length_mm']:.6g} mm; eta = {report['eta']:.6g} per unit^3 "
        f"(eta L^3 = {report['eta_L3']:.6g}); eta interval [{lo:.6g}, {hi:.6g}] "
        f"(+-{100 * report['eta_uncertainty']:g} %)",
        f"- largest |kappa0| = {report['kappa0_max_abs']:.6g} per unit ({out['kappa0_max_abs_per_mm']:.4g} per mm) "
        f"at s = {report['s_at_max'] * mm:.6g} mm: smallest bend radius {radius}",
        "",
        "How far the hanging shape moves from the design's when kappa0 is off by a relative error, or eta is at "
        "an end of its interval (distances at the same s, over the whole rod):",
        "",
        "| change | largest move (mm) | mean move (mm) | tip move (mm) |",
        "|---|---|---|---|",
    ]
    for c in out["cases"]:
        lines.append(f"| {c['name']} | {c['max_move_mm']:.4g} | {c['mean_move_mm']:.4g} | {c['tip_move_mm']:.4g} |")
    lines.append("")
    return out, "\n".join(lines)


def export_design(result, directory, formats=("dxf", "svg"), *, eta: float | None = None,
                  eta_uncertainty: float = DEFAULT_ETA_UNCERTAINTY, mm_per_unit: float = 1000.0,
                  theta0: float | None = None, name: str = "natural_shape", tolerances: bool = True,
                  effects: tuple = (Gravity(),), options=None, refine: int = 8, frame: dict | None = None,
                  material: dict | None = None, elements: int = DEFAULT_ELEMENTS) -> dict[str, Path]:
    """Write a design's natural shape for fabrication (and simulation), and its tolerance report, into `directory`.

    Args:
        result: a `rodnet.DesignResult` (or anything with kappa0 (N,), s (N,) uniform nodes over [0, S], eta and
            theta0), in the design's internal frame: the clamp at the origin.
        formats: a subset of FORMATS ("dxf", "svg", "pyelastica"), or one of them as a string; () writes only the
            report. "pyelastica": rod_pyelastica.npz and build_rod.py (docs/pyelastica.md).
        eta: the design's eta (default result.eta); eta_uncertainty: the relative half-width of the eta interval
            the report covers (default 0.05).
        mm_per_unit: millimetres per user unit (1000: the user's coordinates are metres).
        theta0: the clamp angle the shape is drawn with (default result.theta0, else 0).
        name: the files' stem: natural_shape.dxf, natural_shape.svg.
        tolerances: also write tolerance.md and tolerance.json (`rodnet.sensitivity.tolerance`).
        effects, options: the loads and `SolverOptions` of the tolerance solves; the loads also go to PyElastica.
        frame: {"origin": (x, y), "factor": k} (or a `rodnet.targets.Frame`), the user's frame: internal =
            (user - origin) k. Every file is written in the user's coordinates: lengths / k (tip loads too: in
            rho*A*g units they are lengths), the clamp at origin, kappa0 k, eta k^3. None: the identity.
        material: rod.si's dict (youngs_modulus, density, radius | area and second_moment, g, optional
            shear_modulus) in SI units for the PyElastica rod; None: a nominal rod with the design's eta.
        elements: the PyElastica rod's element count in the .npz (build_rod.py resamples for others).

    Returns {"dxf": path, "svg": path, "pyelastica": path, "build_rod": path, "tolerance_md": path,
    "tolerance_json": path} for what was written.
    """
    formats = (formats,) if isinstance(formats, str) else tuple(formats)
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ValueError(f"unknown export format(s) {unknown}; expected a subset of {FORMATS}")
    kappa0, s = getattr(result, "kappa0", None), getattr(result, "s", None)
    if kappa0 is None or s is None:
        raise ValueError("result must carry kappa0 (N,) and s (N,), as a DesignResult does")
    origin, factor = user_frame(frame)
    effects = effects_in_user_units(effects, factor)
    kap = np.asarray(kappa0.detach().cpu() if isinstance(kappa0, torch.Tensor) else kappa0, dtype=np.float64) * factor
    s = np.asarray(s.detach().cpu() if isinstance(s, torch.Tensor) else s, dtype=np.float64) / factor
    eta = float(getattr(result, "eta", None) if eta is None else eta) * factor**3
    theta0 = float(getattr(result, "theta0", 0.0) if theta0 is None else theta0)
    out_dir = Path(directory)
    chain = natural_arcs(kap, s, theta0, mm_per_unit, refine, origin=origin)
    rod = None
    if "pyelastica" in formats:  # validated before anything is written
        rod = pyelastica_rod(kap, s, eta, theta0, m_per_unit=mm_per_unit / 1000.0, origin=origin,
                             material=material, effects=effects, n_elements=elements)
    out_dir.mkdir(parents=True, exist_ok=True)
    kmax = float(np.abs(kap).max())
    radius_mm = mm_per_unit / kmax if kmax > 0 else None
    length = float(s[-1] - s[0])
    written: dict[str, Path] = {}
    for fmt in formats:
        if fmt == "pyelastica":
            written.update(write_pyelastica(out_dir, rod))
        else:
            writer = write_dxf if fmt == "dxf" else write_svg
            written[fmt] = writer(out_dir / f"{name}.{fmt}", chain, eta, eta * length**3, radius_mm)
    if tolerances:
        report, text = tolerance_report(tolerance(kap, s, eta, eta_uncertainty, theta0=theta0, effects=effects,
                                                  options=options), mm_per_unit)
        written["tolerance_json"] = out_dir / "tolerance.json"
        written["tolerance_json"].write_text(json.dumps(report, indent=2))
        written["tolerance_md"] = out_dir / "tolerance.md"
        written["tolerance_md"].write_text(text)
    return written


def effects_in_user_units(effects, factor: float) -> tuple:
    """The effects with their lengths (a tip force in rho*A*g units is a length of rod) divided by factor."""
    out = []
    for e in effects:
        if isinstance(e, TipForce):
            e = replace(e, fx=e.fx / factor, fy=e.fy / factor)
        elif isinstance(e, TipFollowerForce):
            e = replace(e, tension=e.tension / factor)
        out.append(e)
    return tuple(out)


def user_frame(frame) -> tuple[np.ndarray, float]:
    """(origin (2,), factor k) of {"origin": (x, y), "factor": k} (or an object with those attributes, like
    `rodnet.targets.Frame`), internal = (user - origin) k; None: (0, 1)."""
    if frame is None:
        return np.zeros(2), 1.0
    if not isinstance(frame, dict) and hasattr(frame, "origin") and hasattr(frame, "factor"):
        frame = dict(origin=frame.origin, factor=frame.factor)
    if not isinstance(frame, dict) or set(frame) - {"origin", "factor"}:
        raise ValueError(f"frame must be a dict with keys origin (x, y) and factor k, got {frame!r}")
    factor = frame.get("factor", 1.0)
    if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not (math.isfinite(factor) and factor > 0):
        raise ValueError(f"frame's factor must be a finite number > 0, got {factor!r}")
    return _point("frame's origin", frame.get("origin", (0.0, 0.0))), float(factor)


__all__ = ["FORMATS", "ArcChain", "export_design", "natural_arcs", "svg_box", "tolerance_report", "user_frame",
           "write_dxf", "write_svg"]
