"""The natural shape of a rod in space as files to make it from: a printable tube (STL) and a 3D polyline (DXF).

docs/fabrication.md §4 ("Rods in space") has the layouts and what the tests check. Both take plain arrays: the
natural centreline positions (N, 3) from the clamp (node 0) to the tip, and, for the tube, the rod's frames
(N, 3, 3), rows d1, d2, d3, d3 the tangent; lengths in the unit the file is to have (millimetres for a printer or
CAD; STL itself carries no unit).

The tube (`tube_mesh`, `write_stl`). One closed sweep, so that it is watertight by construction (no boolean
union): a ring of `sides` vertices in the normal plane of every node (the plane through the node normal to d3,
its first vertex along d1, or along a rotation-minimising frame's d1 when no frames are given), quads between
consecutive rings, and, at the clamp, a stub for a fixture: a wider cylinder (STUB_RADIUS_FACTOR r) that extends
backwards along -d3 from the clamp by `stub_length` (default STUB_LENGTH_FACTOR r), whose front face is the
annulus between it and the tube. The stub's back face and the tip are closed by triangle fans. Every face is
wound counter-clockwise seen from outside (outward normals; a positive signed volume).

Why the ring's vertices sit at rho = r sqrt((2 pi / n) / sin(2 pi / n)) and not at r: a regular n-gon of that
circumradius has the area of the circle of radius r, so the tube's volume is pi r^2 L (a straight one's exactly),
as a printed rod of radius r has; at 24 sides rho = 1.0057 r.

Why the rings are turned by whole steps of 2 pi / n: a frame twists about d3 along a rod, and vertex k of one
ring joined to vertex k of the next would twist each quad with it; each ring's vertex numbering is shifted to the
whole step nearest its neighbour's, so that a ring keeps its own frame's vertex positions and the quads stay
short.

A tube that would cross itself is refused: where the centreline bends tighter than rho (consecutive rings would
cut each other), or where two parts of the rod more than pi rho apart along it come closer than 2 rho (checked
between nodes), or where the rod runs back into the stub.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

STUB_RADIUS_FACTOR = 2.0  # the clamp stub's radius, in tube radii
STUB_LENGTH_FACTOR = 10.0  # the clamp stub's default length, in tube radii
_ORTHONORMAL_TOL = 1e-6


# -- input ------------------------------------------------------------------------------------------------------
def _positions(positions, name: str = "positions") -> np.ndarray:
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError(f"{name} must have shape (N, 3) with N >= 2 nodes, got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} must be finite (NaN or inf at node {int(np.argwhere(~np.isfinite(p))[0, 0])})")
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if not (step > 0).all():
        raise ValueError(f"{name} has repeated consecutive nodes (node {int(np.argmin(step))} and the next)")
    return p


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not (
            math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _frames(frames, p: np.ndarray) -> np.ndarray:
    """The given frames (N, 3, 3), checked: orthonormal, right-handed, d3 along the centreline."""
    f = np.asarray(frames, dtype=np.float64)
    if f.shape != (len(p), 3, 3):
        raise ValueError(f"frames must have shape (N, 3, 3) = {(len(p), 3, 3)} (rows d1, d2, d3), got {f.shape}")
    if not np.isfinite(f).all():
        raise ValueError("frames must be finite")
    gram = np.einsum("nij,nkj->nik", f, f)
    bad = np.abs(gram - np.eye(3)).max((1, 2))
    if bad.max() > _ORTHONORMAL_TOL:
        raise ValueError(f"frames must be orthonormal (rows d1, d2, d3); node {int(np.argmax(bad))} is off by "
                         f"{bad.max():.3g}")
    det = np.linalg.det(f)
    if (det < 0).any():
        raise ValueError(f"frames must be right-handed (d1 x d2 = d3); node {int(np.argmin(det))} is not")
    follow = np.einsum("ni,ni->n", f[:, 2], _node_tangents(p))
    if follow.min() < 0.5:
        raise ValueError(f"frames' d3 must follow the centreline from the clamp; at node {int(np.argmin(follow))} "
                         f"it is {math.degrees(math.acos(max(-1.0, follow.min()))):.0f} degrees off it")
    return f


def _node_tangents(p: np.ndarray) -> np.ndarray:
    """(N, 3) unit tangents at the nodes: the mean of the adjacent chords' directions, the chord at the ends."""
    e = np.diff(p, axis=0)
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    t = np.concatenate((e[:1], e[:-1] + e[1:], e[-1:]), 0)
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    if (norm < 1e-9).any():
        raise ValueError(f"the centreline turns back on itself at node {int(np.argmin(norm))}")
    return t / norm


def rotation_minimising_frames(positions, d1=None) -> np.ndarray:
    """(N, 3, 3) rotation-minimising frames (rows d1, d2, d3) along the polyline positions (N, 3).

    d3 is the node tangent (the mean of the adjacent chords' directions); d1 at the clamp is the given d1 made
    normal to d3 or, by default, the direction nearest +z normal to d3 (+x when d3 is along z); it is carried
    to the next node by the double reflection of Wang, Juettler, Zheng and Liu (ACM TOG 27, 2008), which
    rotates it as little as possible about the tangent.
    """
    p = _positions(positions)
    t = _node_tangents(p)
    if d1 is None:
        up = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    else:
        up = np.asarray(d1, dtype=np.float64)
        if up.shape != (3,) or not np.isfinite(up).all():
            raise ValueError(f"d1 must be three finite numbers, got {d1!r}")
    r = up - (up @ t[0]) * t[0]
    if np.linalg.norm(r) < 1e-9:
        raise ValueError("d1 must not be along the clamp tangent")
    r /= np.linalg.norm(r)
    d1s = np.empty((len(p), 3))
    d1s[0] = r
    for i in range(1, len(p)):
        v1 = p[i] - p[i - 1]
        c1 = v1 @ v1
        rl = r - (2.0 / c1) * (v1 @ r) * v1
        tl = t[i - 1] - (2.0 / c1) * (v1 @ t[i - 1]) * v1
        v2 = t[i] - tl
        c2 = v2 @ v2
        r = rl - (2.0 / c2) * (v2 @ rl) * v2 if c2 > 1e-300 else rl
        r = r - (r @ t[i]) * t[i]
        r /= math.sqrt(r @ r)
        d1s[i] = r
    return np.stack((d1s, np.cross(t, d1s), t), 1)


# -- the tube ---------------------------------------------------------------------------------------------------
def ring_radius(radius: float, sides: int) -> float:
    """The circumradius of the regular `sides`-gon with the area of the circle of `radius` (module docstring)."""
    a = 2.0 * math.pi / sides
    return radius * math.sqrt(a / math.sin(a))


def bend_radii(positions, frames=None) -> np.ndarray:
    """(N - 1,) the centreline's bend radius over each segment: its length over the turn of the tangent across
    it (d3 of the frames, else the node tangents); inf where it is straight."""
    p = _positions(positions)
    t = _node_tangents(p) if frames is None else np.asarray(frames, dtype=np.float64)[:, 2]
    turn = np.arccos(np.clip(np.einsum("ni,ni->n", t[:-1], t[1:]), -1.0, 1.0))
    h = np.linalg.norm(np.diff(p, axis=0), axis=1)
    with np.errstate(divide="ignore"):
        return np.where(turn > 0, h / np.maximum(turn, 1e-300), np.inf)


def _check_clear(p: np.ndarray, f: np.ndarray, rho: float, stub_rho: float, stub_length: float) -> None:
    """Refuse a tube of ring radius rho that crosses itself or the stub (module docstring)."""
    bend = bend_radii(p, f)
    k = int(np.argmin(bend))
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))))
    if bend[k] <= rho:
        raise ValueError(f"the tube would cross itself: the centreline's smallest bend radius (min_bend_radius) "
                         f"is {bend[k]:.6g} at s = {s[k]:.6g}..{s[k + 1]:.6g}, not above the tube's radius "
                         f"({rho:.6g} at the ring's vertices); use a thinner tube or a smoother design")
    for i in range(0, len(p), 512):
        d = np.linalg.norm(p[i:i + 512, None, :] - p[None], axis=-1)
        far = np.abs(s[i:i + 512, None] - s[None]) >= math.pi * rho
        close = far & (d < 2.0 * rho)
        if close.any():
            a, b = np.argwhere(close)[0]
            raise ValueError(f"the tube would cross itself: the rod at s = {s[i + a]:.6g} and at s = {s[b]:.6g} "
                             f"is {d[a, b]:.6g} apart, less than the tube's diameter {2 * rho:.6g}")
    if stub_length > 0:
        q = p[1:] - p[0]
        z = q @ f[0, 2]
        radial = np.linalg.norm(q - z[:, None] * f[0, 2], axis=1)
        hit = (z < 0) & (z > -stub_length - rho) & (radial < stub_rho + rho)
        if hit.any():
            j = int(np.argmax(hit)) + 1
            raise ValueError(f"the tube runs into the clamp stub at s = {s[j]:.6g}: its centreline passes behind "
                             f"the clamp within {stub_rho + rho:.6g} of the stub's axis; give a shorter "
                             f"stub_length (0: none)")


def _sweep(sections: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]], sides: int):
    """Vertices (V, 3) and faces (F, 3) of the closed sweep through `sections` (centre, a, b, rho): a ring of
    `sides` vertices c + rho (cos phi_k a + sin phi_k b), or the centre alone where rho = 0 (the first and the
    last section). With (a, b, t) right-handed and t the direction of the sweep, faces are wound outwards."""
    phi = 2.0 * np.pi * np.arange(sides) / sides
    cos, sin = np.cos(phi)[:, None], np.sin(phi)[:, None]
    verts, index = [], []
    n = 0
    for c, a, b, rho in sections:
        if rho == 0:
            verts.append(c[None])
            index.append(np.full(sides, n))
            n += 1
        else:
            verts.append(c + rho * (cos * a + sin * b))
            index.append(n + np.arange(sides))
            n += sides
    faces = []
    nxt = np.roll(np.arange(sides), -1)
    for (_, _, _, r0), (_, _, _, r1), i0, i1 in zip(sections[:-1], sections[1:], index[:-1], index[1:]):
        j0, j1 = i0[nxt], i1[nxt]
        if r0 != 0:
            faces.append(np.stack((i0, j0, j1), 1))
        if r1 != 0:
            faces.append(np.stack((i0, j1, i1), 1))
    return np.concatenate(verts, 0), np.concatenate(faces, 0)


def tube_mesh(positions, frames, radius: float, stub_length: float | None = None, sides: int = 24,
              stub_radius: float | None = None):
    """The printable tube around the centreline positions (N, 3) as a `trimesh.Trimesh` (module docstring).

    Args:
        positions: the natural centreline, node 0 the clamp, in the file's unit.
        frames: (N, 3, 3) rows d1, d2, d3 at the nodes (orthonormal, right-handed, d3 along the centreline), or
            None for rotation-minimising frames.
        radius: the tube's radius r (> 0), in the positions' unit.
        stub_length: the clamp stub's length behind the clamp (>= 0; 0: none; default STUB_LENGTH_FACTOR r).
        sides: vertices per ring (>= 8).
        stub_radius: the stub's radius (> r; default STUB_RADIUS_FACTOR r).

    Raises ValueError for bad input and for a tube that would cross itself (naming the smallest bend radius).
    """
    try:
        import trimesh
    except ImportError:
        raise ImportError("the STL tube needs trimesh: pip install -e '.[mesh]'") from None

    p = _positions(positions)
    r = _positive("radius", radius)
    if isinstance(sides, bool) or not isinstance(sides, (int, np.integer)) or sides < 8:
        raise ValueError(f"sides must be an integer >= 8, got {sides!r}")
    sides = int(sides)
    stub_length = STUB_LENGTH_FACTOR * r if stub_length is None else stub_length
    if isinstance(stub_length, bool) or not isinstance(stub_length, (int, float, np.floating, np.integer)) or not (
            math.isfinite(stub_length) and stub_length >= 0):
        raise ValueError(f"stub_length must be a finite number >= 0, got {stub_length!r}")
    stub_r = STUB_RADIUS_FACTOR * r if stub_radius is None else _positive("stub_radius", stub_radius)
    if stub_r <= r:
        raise ValueError(f"stub_radius must be larger than the tube's radius {r:.6g}, got {stub_r!r}")
    f = rotation_minimising_frames(p) if frames is None else _frames(frames, p)
    rho, stub_rho = ring_radius(r, sides), ring_radius(stub_r, sides)
    _check_clear(p, f, rho, stub_rho, float(stub_length))
    a, b = _aligned_axes(f, sides)
    t0 = f[0, 2]
    sections = []
    if stub_length > 0:
        back = p[0] - stub_length * t0
        sections += [(back, a[0], b[0], 0.0), (back, a[0], b[0], stub_rho), (p[0], a[0], b[0], stub_rho)]
    else:
        sections.append((p[0], a[0], b[0], 0.0))
    sections += [(p[i], a[i], b[i], rho) for i in range(len(p))]
    sections.append((p[-1], a[-1], b[-1], 0.0))
    verts, faces = _sweep(sections, sides)
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError("the tube mesh is not closed and outward (a bug in rodnet.export_space)")
    return mesh


def _aligned_axes(f: np.ndarray, sides: int) -> tuple[np.ndarray, np.ndarray]:
    """Each ring's first-vertex direction a (N, 3) and b = d3 x a: its frame's d1, d2 turned about d3 by the
    whole step of 2 pi / sides that brings it nearest the previous ring's (module docstring)."""
    step = 2.0 * math.pi / sides
    a, b = np.empty((len(f), 3)), np.empty((len(f), 3))
    a[0], b[0] = f[0, 0], f[0, 1]
    for i in range(1, len(f)):
        d1, d2 = f[i, 0], f[i, 1]
        psi = math.atan2(a[i - 1] @ d2, a[i - 1] @ d1)  # the previous start, seen in this ring's plane
        turn = step * round(psi / step)
        a[i] = math.cos(turn) * d1 + math.sin(turn) * d2
        b[i] = -math.sin(turn) * d1 + math.cos(turn) * d2
    return a, b


def write_stl(path, positions, frames, radius: float, stub_length: float | None = None, sides: int = 24,
              stub_radius: float | None = None) -> Path:
    """The tube of `tube_mesh` (same arguments) as a binary STL at path; returns the path."""
    mesh = tube_mesh(positions, frames, radius, stub_length, sides, stub_radius)
    path = Path(path)
    path.write_bytes(mesh.export(file_type="stl"))
    return path


# -- the 3D polyline ----------------------------------------------------------------------------------------------
def write_dxf_polyline3d(path, positions_mm, info: Sequence[str] = (), properties: dict | None = None) -> Path:
    """The centreline positions_mm (N, 3), in mm, as a DXF (R2010) 3D polyline; returns the path.

    Layer ROD: one POLYLINE (3D) from the clamp through every node. Layer CLAMP: a POINT at the clamp, a line
    backwards from it along the first chord, and the word CLAMP. Layer INFO: the info lines as text below the
    drawing (in the x-y plane). The header's custom properties hold `properties` (name: number or text) and
    rodnet_polyline_length_mm, rodnet_units = mm; $INSUNITS is millimetres and $EXTMIN/$EXTMAX the extents.
    """
    p = _positions(positions_mm, "positions_mm")
    lines = [info] if isinstance(info, str) else list(info)
    if not all(isinstance(line, str) for line in lines):
        raise ValueError(f"info must be lines of text, got {info!r}")
    props = dict(properties or {})
    for key, value in props.items():
        if not isinstance(key, str) or not key or " " in key:
            raise ValueError(f"a property's name must be a word, got {key!r}")
        if not isinstance(value, (str, int, float)) or isinstance(value, bool) or (
                isinstance(value, float) and not math.isfinite(value)):
            raise ValueError(f"property {key} must be text or a finite number, got {value!r}")
    quiet = logging.getLogger("ezdxf")
    level = quiet.level
    quiet.setLevel(max(level, logging.WARNING))  # ezdxf logs at INFO what it sets up (rodnet.export's reason)
    try:
        return _write_dxf3d(Path(path), p, lines, props)
    finally:
        quiet.setLevel(level)


def _write_dxf3d(path: Path, p: np.ndarray, lines: list[str], props: dict) -> Path:
    import ezdxf
    from ezdxf import appsettings, units

    doc = ezdxf.new("R2010", setup=True)
    doc.units = units.MM
    doc.header["$MEASUREMENT"] = 1
    for name, color in (("ROD", 7), ("CLAMP", 1), ("INFO", 3)):
        doc.layers.add(name, color=color)
    msp = doc.modelspace()
    msp.add_polyline3d([tuple(map(float, q)) for q in p], dxfattribs={"layer": "ROD"})
    size = max(2.0, 0.03 * float(np.ptp(p, axis=0).max()))
    t0 = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    msp.add_point(tuple(map(float, p[0])), dxfattribs={"layer": "CLAMP"})
    msp.add_line(tuple(map(float, p[0])), tuple(map(float, p[0] - size * t0)), dxfattribs={"layer": "CLAMP"})
    msp.add_text("CLAMP", height=0.5 * size, dxfattribs={"layer": "CLAMP"}).set_placement(
        tuple(map(float, p[0] - 1.5 * size * t0)))
    lo = p.min(0)
    for i, line in enumerate(lines):
        msp.add_text(line, height=0.4 * size, dxfattribs={"layer": "INFO"}).set_placement(
            (float(lo[0]), float(lo[1] - (2 + 0.8 * i) * size), float(lo[2])))
    length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    for key, value in {**props, "rodnet_polyline_length_mm": length, "rodnet_units": "mm"}.items():
        doc.header.custom_vars.append(key, value if isinstance(value, str) else f"{value:.12g}")
    appsettings.update_extents(doc)
    doc.saveas(path)
    return path



# -- a design --------------------------------------------------------------------------------------------------
SPACE_FORMATS = ("stl", "dxf")


def export_space_design(user, directory, formats=("stl",), *, eta: float, eta_uncertainty: float,
                        radius: float | None, b2: float = 1.0, twist_ratio: float = 2.0 / 3.0, effects=(),
                        mm_per_unit: float = 1000.0, options=None, name: str = "natural_shape") -> dict:
    """A design in space for making it, in `directory` (docs/fabrication.md §4): natural_shape.stl (the tube of
    `radius`, user units, around the natural shape, with its clamp stub), natural_shape.dxf (the 3D polyline)
    and tolerance.md / tolerance.json (`rodnet.sensitivity_space.tolerance_space`, formatted as in the plane).

    user: the design in the user's frame (`rodnet.user_design.to_user`); lengths go out in mm (mm_per_unit);
    eta in the user's units. Returns {"stl": path, "dxf": path, "tolerance_json": ..., "tolerance_md": ...}."""
    from .export import tolerance_report
    from .sensitivity_space import tolerance_space

    formats = (formats,) if isinstance(formats, str) else tuple(formats)
    unknown = [f for f in formats if f not in SPACE_FORMATS]
    if unknown:
        raise ValueError(f"a design in space exports as {list(SPACE_FORMATS)}; {unknown} are planar (svg) or not "
                         "yet spatial (pyelastica)")
    if "stl" in formats and (radius is None or not (math.isfinite(radius) and radius > 0)):
        raise ValueError("export=[stl] needs the tube's radius: rod.si.radius (metres) or export_radius (the user's "
                         f"units), got {radius!r}")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    mm = float(mm_per_unit)
    pos_mm = user.natural * mm
    written: dict[str, Path] = {}
    report = tolerance_space(user.kappa0, user.s, eta, eta_uncertainty, clamp_frame=user.natural_frames[0],
                             b2=b2, twist_ratio=twist_ratio, gravity=user.gravity, effects=effects, options=options)
    if "stl" in formats:
        written["stl"] = write_stl(out / f"{name}.stl", pos_mm, user.natural_frames, radius * mm)
    if "dxf" in formats:
        info = [f"rodnet natural shape in space: L = {user.length * mm:.6g} mm, eta = {eta:.6g}",
                f"smallest bend radius {report['min_bend_radius'] * mm:.4g} mm" if report["min_bend_radius"]
                else "straight rod"]
        written["dxf"] = write_dxf_polyline3d(out / f"{name}.dxf", pos_mm, info,
                                              {"rodnet_eta": float(eta), "rodnet_length_mm": user.length * mm})
    data, text = tolerance_report(report, mm)
    written["tolerance_json"] = out / "tolerance.json"
    written["tolerance_json"].write_text(json.dumps(data, indent=2))
    written["tolerance_md"] = out / "tolerance.md"
    written["tolerance_md"].write_text(text)
    return written


__all__ = ["SPACE_FORMATS", "STUB_LENGTH_FACTOR", "STUB_RADIUS_FACTOR", "bend_radii", "export_space_design",
           "ring_radius", "rotation_minimising_frames", "tube_mesh", "write_dxf_polyline3d", "write_stl"]
