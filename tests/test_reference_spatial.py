"""The spatial reference (`rodnet.reference.bvp_reference_spatial`, the 13-state Kirchhoff rod by collocation)
against answers that share no code with it: the planar reference (`bvp_reference`, the paper's 6 states) in
three vertical planes, the rotation of a whole scene, closed forms (a helix, a straight rod under axial tension),
and the statics of the dead loads (docs/physics.md, "Rods in space")."""

import numpy as np
import pytest
from scipy.integrate import cumulative_simpson
from scipy.spatial.transform import Rotation

from rodnet.reference import bvp_reference, bvp_reference_spatial

S_EVAL = np.linspace(0.0, 1.0, 401)
FAST = {"n_eta": 6, "n_mesh": 101}  # a few continuation steps suffice for these loads; the last is to 1e-10


def planar_frame(theta0: float) -> np.ndarray:
    """The issue's default clamp frame (rows d1, d2, d3): d1 = ez, d2 the paper's normal, d3 the tangent."""
    return np.array([[0.0, 0.0, 1.0], [np.sin(theta0), -np.cos(theta0), 0.0], [np.cos(theta0), np.sin(theta0), 0.0]])


def kappa0(s):
    return 1.0 + 2.0 * np.cos(3.0 * np.asarray(s))


def planar_u0(s):
    s = np.asarray(s)
    return np.vstack([kappa0(s), 0 * s, 0 * s])


def spatial_u0(s):
    s = np.asarray(s)
    return np.vstack([1.5 + np.sin(2.0 * s), -0.8 + 1.2 * s, 0.6 * np.cos(s)])


@pytest.fixture(scope="module")
def planar():
    theta0, eta, tip = -0.4, 10.0, (0.2, -0.3)
    ref = bvp_reference(kappa0, eta, theta0=theta0, tip=tip, tol=1e-10, n_eta=8, n_mesh=201)
    th, *_, x, y = ref(S_EVAL)
    return theta0, eta, tip, np.vstack([x, y, 0 * x]), th


# rotations that keep the plane vertical: about the y axis (gravity stays -y), and into the x-z plane
# (a quarter turn about x, gravity along -z)
PLANES = {"x-y": np.eye(3), "about y by 0.7": Rotation.from_rotvec([0.0, 0.7, 0.0]).as_matrix(),
          "x-z": Rotation.from_rotvec([np.pi / 2, 0.0, 0.0]).as_matrix()}


@pytest.mark.parametrize("plane", list(PLANES))
def test_reproduces_the_planar_reference(planar, plane):
    theta0, eta, tip, r_planar, theta = planar
    q = PLANES[plane]
    sol = bvp_reference_spatial(planar_u0, eta, clamp_frame=planar_frame(theta0) @ q.T, gravity=q @ [0, -1, 0],
                                tip=q @ [tip[0], tip[1], 0.0], **FAST)(S_EVAL)
    assert np.abs(sol["r"] - q @ r_planar).max() <= 1e-10
    d3 = q @ np.vstack([np.cos(theta), np.sin(theta), 0 * theta])
    assert np.abs(sol["d3"] - d3).max() <= 1e-10
    assert np.abs(sol["d1"] - (q @ [0.0, 0.0, 1.0])[:, None]).max() <= 1e-10  # the plane's normal stays d1


def test_rotating_the_scene_rotates_the_answer():
    scene = {"eta": 12.0, "b2": 2.0, "twist_ratio": 0.5, "gravity": np.array([0.0, -1.0, 0.0]),
             "origin": np.array([0.3, -0.2, 0.5]), "tip": np.array([0.3, -0.4, 0.5]),
             "clamp_frame": Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix().T}
    q = Rotation.random(random_state=np.random.default_rng(7)).as_matrix()
    turned = dict(scene, gravity=q @ scene["gravity"], origin=q @ scene["origin"], tip=q @ scene["tip"],
                  clamp_frame=scene["clamp_frame"] @ q.T)
    a = bvp_reference_spatial(spatial_u0, follower=0.4, **scene, **FAST)(S_EVAL)
    b = bvp_reference_spatial(spatial_u0, follower=0.4, **turned, **FAST)(S_EVAL)
    assert np.abs(a["r"] - scene["origin"][:, None]).max() > 0.5  # a rod that bends in space
    assert np.abs(a["r"][2] - scene["origin"][2]).max() > 0.1
    for key in ("r", "d1", "d2", "d3", "n", "m"):
        assert np.abs(b[key] - q @ a[key]).max() <= 1e-10, key
    assert np.abs(b["u"] - a["u"]).max() <= 1e-9  # the material components do not turn


def test_natural_shape_of_a_constant_darboux_vector_is_a_helix():
    """eta = 0: u0 constant, so omega = R u0 is constant in the lab and d3 turns about it at |u0|."""
    u = np.array([2.0, -1.0, 1.5])
    frame = Rotation.from_rotvec([0.4, 0.1, -0.3]).as_matrix().T
    sol = bvp_reference_spatial(lambda s: np.repeat(u[:, None], np.size(s), 1), 0.0, clamp_frame=frame,
                                origin=(0.1, 0.2, 0.3), n_mesh=201)(S_EVAL)
    w = np.linalg.norm(u)
    axis = frame.T @ u / w
    t0 = frame[2]
    along, perp = (axis @ t0) * axis, t0 - (axis @ t0) * axis
    r = (np.array([0.1, 0.2, 0.3])[:, None] + np.outer(along, S_EVAL) + np.outer(perp, np.sin(w * S_EVAL) / w)
         + np.outer(np.cross(axis, t0), (1.0 - np.cos(w * S_EVAL)) / w))
    assert np.abs(sol["r"] - r).max() <= 1e-10
    # the helix: its axis runs along omega through r(0) + (axis x d3(0)) / |u0|, at the radius kappa / |u0|^2
    centre = r[:, :1] + np.cross(axis, t0)[:, None] / w
    off = sol["r"] - centre
    dist = np.linalg.norm(off - np.outer(axis, axis @ off), axis=0)
    assert np.abs(dist - np.hypot(u[0], u[1]) / w**2).max() <= 1e-10
    assert abs(axis @ (sol["r"][:, -1] - sol["r"][:, 0]) - u[2] / w) <= 1e-10  # pitch: tau/|u| a unit length


def test_straight_rod_under_axial_tension_stays_straight_and_twists_at_its_rest_rate():
    tau, eta = 2.5, 20.0
    frame = Rotation.from_rotvec([0.2, 0.9, -0.4]).as_matrix().T
    sol = bvp_reference_spatial(lambda s: np.vstack([0 * s, 0 * s, tau + 0 * s]), eta, clamp_frame=frame,
                                gravity=(0.0, 0.0, 0.0), tip=0.7 * frame[2], **FAST)(S_EVAL)
    assert np.abs(sol["r"] - np.outer(frame[2], S_EVAL)).max() <= 1e-10
    assert np.abs(sol["m"]).max() <= 1e-10 and np.abs(sol["n"] - 0.7 * frame[2][:, None]).max() <= 1e-10
    d1 = np.outer(frame[0], np.cos(tau * S_EVAL)) + np.outer(frame[1], np.sin(tau * S_EVAL))
    assert np.abs(sol["d1"] - d1).max() <= 1e-10


def test_the_internal_force_and_moment_are_the_statics_of_the_dead_loads():
    """n(s) = F + (S - s) w g, and m(s) = (r(S) - r(s)) x F + w int_s^S (r(t) - r(s)) x g dt by Simpson."""
    gravity, tip = np.array([0.2, -0.9, 0.1]), np.array([0.1, 0.3, -0.2])
    s = np.linspace(0.0, 1.0, 4001)
    sol = bvp_reference_spatial(spatial_u0, 15.0, b2=2.0, twist_ratio=0.5, gravity=gravity, tip=tip,
                                clamp_frame=Rotation.from_rotvec([0.0, 0.3, 1.0]).as_matrix().T, **FAST)(s)
    assert np.abs(sol["n"] - tip[:, None] - np.outer(gravity, 1.0 - s)).max() <= 1e-10
    r = sol["r"]
    first = cumulative_simpson(r, x=s, axis=1, initial=0.0)
    tail = first[:, -1:] - first - (1.0 - s) * r  # int_s^S (r(t) - r(s)) dt
    m = np.cross(r[:, -1:] - r, tip[:, None], axis=0) + np.cross(tail, gravity[:, None], axis=0)
    assert np.abs(sol["m"] - m).max() <= 1e-9
    assert np.abs(sol["qnorm"] - 1.0).max() <= 1e-10


@pytest.mark.parametrize("kwargs, match", [
    ({"clamp_frame": np.diag([1.0, 1.0, -1.0])}, "right-handed"),
    ({"clamp_frame": np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])}, "orthonormal"),
    ({"b2": 0.0}, "b2"),
    ({"twist_ratio": -1.0}, "twist_ratio"),
    ({"tip": (1.0, np.nan, 0.0)}, "tip"),
    ({"gravity": (0.0, -1.0)}, "gravity"),
])
def test_bad_input_is_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        bvp_reference_spatial(None, 1.0, **kwargs)
