"""A rod in space made (rodnet.export_space, docs/fabrication.md §4): the STL tube is closed, outward, of the volume
pi r^2 L plus its clamp stub's, inside the box the centreline and the radius allow, read back as written; a tube
that would cross itself is refused; the 3D polyline DXF reads back with ezdxf at the nodes given."""

from __future__ import annotations

import math

import ezdxf
import numpy as np
import pytest
from scipy.spatial import cKDTree

trimesh = pytest.importorskip("trimesh")

from rodnet.export_space import (  # noqa: E402
    STUB_LENGTH_FACTOR,
    STUB_RADIUS_FACTOR,
    ring_radius,
    rotation_minimising_frames,
    tube_mesh,
    write_dxf_polyline3d,
    write_stl,
)

R_HELIX, PITCH, TURNS = 20.0, 5.0, 2.0  # mm: x = R cos t, y = R sin t, z = c t, t in [0, 2 pi TURNS]


def helix(n: int = 801, c: float = PITCH) -> tuple[np.ndarray, float]:
    """Nodes (n, 3) of the helix and its exact length."""
    t = np.linspace(0.0, 2 * math.pi * TURNS, n)
    return np.c_[R_HELIX * np.cos(t), R_HELIX * np.sin(t), c * t], math.hypot(R_HELIX, c) * t[-1]


def helix_frames(n: int = 801, c: float = PITCH, twist: float = 0.0) -> np.ndarray:
    """The helix's exact Frenet-like frames (rows d1, d2, d3), d3 the exact tangent, turned about d3 by twist t."""
    t = np.linspace(0.0, 2 * math.pi * TURNS, n)
    w = math.hypot(R_HELIX, c)
    d3 = np.c_[-R_HELIX * np.sin(t), R_HELIX * np.cos(t), np.full(n, c)] / w
    n1 = -np.c_[np.cos(t), np.sin(t), np.zeros(n)]
    n2 = np.cross(d3, n1)
    psi = twist * t
    d1 = np.cos(psi)[:, None] * n1 + np.sin(psi)[:, None] * n2
    return np.stack((d1, np.cross(d3, d1), d3), 1)


def stub_volume(r: float) -> float:
    return math.pi * (STUB_RADIUS_FACTOR * r) ** 2 * STUB_LENGTH_FACTOR * r


def test_a_straight_tube_has_the_volume_and_the_box_of_a_cylinder_and_its_stub(tmp_path):
    length, r = 120.0, 1.5
    p = np.c_[np.zeros(41), np.linspace(0.0, length, 41), np.zeros(41)]
    path = write_stl(tmp_path / "rod.stl", p, None, r)
    assert path.read_bytes()[80:84] == np.uint32(len(trimesh.load(path).faces)).tobytes()  # binary STL
    mesh = trimesh.load(path)  # read back: float32 vertices
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0 and mesh.is_volume
    assert mesh.volume == pytest.approx(math.pi * r**2 * length + stub_volume(r), rel=1e-6)
    assert tube_mesh(p, None, r).volume == pytest.approx(math.pi * r**2 * length + stub_volume(r), rel=1e-12)
    lo, hi = mesh.bounds
    assert lo[1] == pytest.approx(-STUB_LENGTH_FACTOR * r) and hi[1] == pytest.approx(length)
    stub = ring_radius(STUB_RADIUS_FACTOR * r, 24)  # the stub's ring has a vertex on each axis (24 sides)
    assert np.allclose([lo[0], hi[0], lo[2], hi[2]], [-stub, stub, -stub, stub], atol=1e-5)
    bare = tube_mesh(p, None, r, stub_length=0.0)
    assert bare.is_watertight and bare.volume == pytest.approx(math.pi * r**2 * length, rel=1e-9)
    assert np.allclose(bare.bounds[:, 1], [0.0, length])


@pytest.mark.parametrize("frames", ["rmf", "exact", "twisted"])
def test_a_helix_tube_is_closed_outward_and_pi_r2_l_plus_its_stub(tmp_path, frames):
    p, length = helix()
    r = 1.5
    given = {"rmf": None, "exact": helix_frames(), "twisted": helix_frames(twist=3.0)}[frames]
    path = write_stl(tmp_path / "helix.stl", p, given, r, sides=24)
    mesh = trimesh.load(path)  # read back: float32 vertices, merged by trimesh
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(math.pi * r**2 * length + stub_volume(r), rel=5e-3)
    assert mesh.volume == pytest.approx(tube_mesh(p, given, r).volume, rel=1e-5)
    bare = tube_mesh(p, given, r, stub_length=0.0)
    assert bare.volume == pytest.approx(math.pi * r**2 * length, rel=5e-3)
    rho = ring_radius(r, 24)
    lo, hi = bare.bounds
    assert R_HELIX + rho * math.cos(math.pi / 24) - 1e-6 <= hi[0] <= R_HELIX + rho + 1e-9
    assert lo[0] >= -R_HELIX - rho - 1e-9 and lo[1] >= -R_HELIX - rho - 1e-9 and hi[1] <= R_HELIX + rho + 1e-9
    assert lo[2] >= -rho and hi[2] <= p[-1, 2] + rho
    # outward: the side faces' normals point away from the nearest node of the centreline
    centres = bare.triangles_center
    nearest = p[cKDTree(p).query(centres)[1]]
    radial = centres - nearest
    along = np.linalg.norm(radial, axis=1) > 0.85 * r  # not the caps (their centres are 2 rho / 3 from the axis)
    assert along.mean() > 0.9
    assert (np.einsum("ij,ij->i", bare.face_normals[along], radial[along]) > 0).all()


def test_the_stub_follows_the_clamp_frame_and_its_length():
    p, _ = helix()
    f = helix_frames()
    r = 1.0
    mesh = tube_mesh(p, f, r, stub_length=7.0, stub_radius=3.0)
    q = mesh.vertices - p[0]
    behind = q @ f[0, 2]
    radial = np.linalg.norm(q - behind[:, None] * f[0, 2], axis=1)
    stub = (behind < 1e-9) & (radial < 3.5)  # the helix passes behind the clamp's plane too, but far from the stub
    assert behind[stub].min() == pytest.approx(-7.0)
    back = np.isclose(behind, -7.0) & stub
    assert back.sum() == 25 and np.allclose(np.sort(radial[back])[1:], ring_radius(3.0, 24))  # a fan's centre
    front = np.isclose(behind, 0.0, atol=1e-9) & stub  # and its ring; the front: the stub's ring and the tube's
    assert np.allclose(np.unique(radial[front].round(9)), [ring_radius(1.0, 24), ring_radius(3.0, 24)])
    assert mesh.volume == pytest.approx(math.pi * r**2 * math.hypot(R_HELIX, PITCH) * 4 * math.pi
                                        + math.pi * 9.0 * 7.0, rel=5e-3)


def test_rotation_minimising_frames_do_not_turn_about_the_tangent():
    p, _ = helix(2001)
    f = rotation_minimising_frames(p)
    assert np.allclose(np.einsum("nij,nkj->nik", f, f), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(f), 1.0)
    # along an RMF, d1' has no d2 component: d1(i+1) . d2(i) is O(h^2), not the helix's torsion times h
    h = np.linalg.norm(p[1] - p[0])
    spin = np.einsum("ni,ni->n", f[1:, 0], f[:-1, 1])
    torsion = PITCH / (R_HELIX**2 + PITCH**2)
    assert np.abs(spin).max() < 0.01 * torsion * h


@pytest.mark.parametrize("kwargs, match", [
    (dict(radius=0.0), "radius must be a finite number > 0"),
    (dict(radius=-1.0), "radius must be a finite number > 0"),
    (dict(radius=float("nan")), "radius must be a finite number > 0"),
    (dict(radius=25.0), "min_bend_radius"),  # the helix bends with radius (R^2 + c^2) / R = 21.25
    (dict(radius=1.0, sides=4), "sides must be an integer >= 8"),
    (dict(radius=1.0, stub_length=-1.0), "stub_length must be"),
    (dict(radius=1.0, stub_radius=0.5), "stub_radius must be larger"),
])
def test_bad_tubes_are_refused_with_their_reason(kwargs, match):
    p, _ = helix()
    with pytest.raises(ValueError, match=match):
        tube_mesh(p, None, **kwargs)


def test_bad_centrelines_and_frames_are_refused():
    p, _ = helix(101)
    with pytest.raises(ValueError, match="N >= 2"):
        tube_mesh(p[:1], None, radius=1.0)
    with pytest.raises(ValueError, match="shape \\(N, 3\\)"):
        tube_mesh(p[:, :2], None, radius=1.0)
    bad = p.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        tube_mesh(bad, None, radius=1.0)
    with pytest.raises(ValueError, match="repeated"):
        tube_mesh(np.concatenate((p[:3], p[2:])), None, radius=1.0)
    f = helix_frames(101)
    with pytest.raises(ValueError, match="orthonormal"):
        tube_mesh(p, 1.01 * f, radius=1.0)
    with pytest.raises(ValueError, match="follow the centreline"):
        tube_mesh(p[::-1], f, radius=1.0)
    with pytest.raises(ValueError, match="right-handed"):
        tube_mesh(p, f * np.array([1.0, -1.0, 1.0])[None, :, None], radius=1.0)


def test_a_tube_that_would_touch_itself_or_its_stub_is_refused():
    p, _ = helix(c=1.0)  # turns 2 pi apart in z: a tube of radius 4 overlaps the next turn
    with pytest.raises(ValueError, match="cross itself.*apart"):
        tube_mesh(p, None, radius=4.0)
    assert tube_mesh(p, None, radius=2.0).is_watertight
    # a U whose return leg passes behind the clamp, 10 mm from the stub's axis
    t = np.linspace(0.0, math.pi, 101)
    u = np.concatenate((np.c_[np.linspace(0, 20, 41), np.zeros(41)],
                        np.c_[20 + 5 * np.sin(t[1:]), 5 - 5 * np.cos(t[1:])],
                        np.c_[np.linspace(20, -30, 101)[1:], np.full(100, 10.0)]))
    u = np.c_[u, np.zeros(len(u))]
    with pytest.raises(ValueError, match="clamp stub"):
        tube_mesh(u, None, radius=1.0, stub_length=10.0, stub_radius=12.0)
    assert tube_mesh(u, None, radius=1.0, stub_length=0.0, stub_radius=12.0).is_watertight


def test_the_3d_polyline_dxf_reads_back_at_the_nodes(tmp_path):
    p, length = helix(201)
    path = write_dxf_polyline3d(tmp_path / "rod.dxf", p, ["rodnet natural shape", "eta = 10"],
                                {"rodnet_eta": 10.0, "rodnet_length_mm": length})
    doc = ezdxf.readfile(path)
    polylines = [e for e in doc.modelspace() if e.dxftype() == "POLYLINE"]
    assert len(polylines) == 1 and polylines[0].is_3d_polyline and polylines[0].dxf.layer == "ROD"
    nodes = np.array([v.dxf.location for v in polylines[0].vertices])
    assert nodes.shape == p.shape and np.allclose(nodes, p, rtol=0, atol=1e-12)
    assert doc.header["$INSUNITS"] == 4  # millimetres
    texts = [e.dxf.text for e in doc.modelspace().query("TEXT[layer=='INFO']")]
    assert texts == ["rodnet natural shape", "eta = 10"]
    props = dict(doc.header.custom_vars)
    assert float(props["rodnet_eta"]) == 10.0 and props["rodnet_units"] == "mm"
    chords = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
    assert float(props["rodnet_polyline_length_mm"]) == pytest.approx(chords, rel=1e-11)
    assert chords == pytest.approx(length, rel=5e-4)  # chords are short by about kappa^2 h^2 / 24
    lo, hi = np.array(doc.header["$EXTMIN"]), np.array(doc.header["$EXTMAX"])
    assert (lo <= p.min(0) + 1e-9).all() and (hi >= p.max(0) - 1e-9).all()
    clamp = [e for e in doc.modelspace().query("POINT[layer=='CLAMP']")]
    assert len(clamp) == 1 and np.allclose(clamp[0].dxf.location, p[0])


def test_the_3d_polyline_dxf_refuses_bad_input(tmp_path):
    p, _ = helix(21)
    with pytest.raises(ValueError, match="positions_mm"):
        write_dxf_polyline3d(tmp_path / "a.dxf", p[:, :2])
    with pytest.raises(ValueError, match="property"):
        write_dxf_polyline3d(tmp_path / "a.dxf", p, properties={"rodnet_eta": float("nan")})
    with pytest.raises(ValueError, match="info"):
        write_dxf_polyline3d(tmp_path / "a.dxf", p, info=[1.0])
    assert not (tmp_path / "a.dxf").exists()
