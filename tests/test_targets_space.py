"""Targets in space (issue 30 §1): points files with x, y, z, the helix and random3d generators, and the
measurement effects on every coordinate. Checked against closed forms, finite differences and the planar code."""

import logging
import math

import numpy as np
import pytest
from numpy.polynomial import polynomial as P
from scipy.integrate import quad

from rodnet.targets import (
    Target,
    check_order,
    helix,
    load_points,
    make_target,
    measure,
    positions_from_tangent,
    random3d,
    random_target,
    save_points,
    warn_if_tip_first,
)
from rodnet.targets.random import tangent_3d


def curl(n: int = 12) -> np.ndarray:
    """(n, 3) distinct points of a curve that leaves the x-y plane, hanging from the first."""
    s = np.linspace(0.0, 1.0, n)
    return np.column_stack((0.5 * s, -s**2, 0.3 * np.sin(2.0 * s)))


def table(path, rows, fmt="{} {} {}"):
    """Write rows with `fmt`; numbers as Python writes floats (shortest round trip), text as it is."""
    text = lambda v: v if isinstance(v, str) else repr(float(v))  # noqa: E731
    path.write_text("".join(fmt.format(*map(text, r)) + "\n" for r in rows))
    return path


# -- files ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("sep", [" ", ",", "\t"])
def test_a_plain_table_of_three_columns_is_a_rod_in_space(tmp_path, sep):
    pts = curl()
    path = table(tmp_path / "scan.txt", pts, fmt=sep.join(["{}"] * 3))
    points, s = load_points(path)
    assert points.shape == (12, 3) and s is None and np.array_equal(points, pts)


def test_a_csv_header_names_x_y_z_and_s_in_any_order(tmp_path, caplog):
    pts, s = curl(), np.linspace(0.0, 2.0, 12)
    path = tmp_path / "scan.csv"
    path.write_text("# a stereo rig\nS, Z, quality, X, Y\n"
                    + "".join(f"{a!r},{c!r},7,{x!r},{y!r}\n" for a, (x, y, c) in zip(s.tolist(), pts.tolist())))
    with caplog.at_level(logging.WARNING, logger="rodnet.targets"):
        points, arc = load_points(path)
    assert np.array_equal(points, pts) and np.array_equal(arc, s)
    assert "quality" in caplog.text and "not read" in caplog.text  # an ignored column is said, not silent
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="rodnet.targets"):
        load_points(save_points(tmp_path / "plain.csv", pts, s=s))
    assert not caplog.records


def test_a_third_column_of_zeros_stays_planar(tmp_path):
    flat = random_target(3).points
    two = load_points(save_points(tmp_path / "flat.txt", flat))[0]
    for path in (table(tmp_path / "zeros.txt", [(x, y, 0) for x, y in flat]),
                 table(tmp_path / "zeros.csv", [("x", "y", "z")] + [(x, y, "-0.0") for x, y in flat],
                       fmt="{},{},{}")):
        points, _ = load_points(path)
        assert points.shape == (101, 2) and np.array_equal(points, two) and np.array_equal(points, flat)
    assert make_target("file", path=str(tmp_path / "zeros.csv")).dim == 2


def test_four_columns_are_refused_by_name(tmp_path):
    path = table(tmp_path / "four.txt", [(*p, 1.0) for p in curl()], fmt="{} {} {} {}")
    with pytest.raises(ValueError, match=r"4 columns has columns of unknown meaning; the layouts read are x y .*z"):
        load_points(path)
    one = table(tmp_path / "one.txt", [(k,) for k in range(10)], fmt="{}")
    with pytest.raises(ValueError, match="columns of unknown meaning"):
        load_points(one)


def test_nan_in_space_is_named_by_the_files_line(tmp_path):
    rows = [tuple(repr(float(v)) for v in p) for p in curl()]
    rows[4] = ("0.2", "-0.1", "nan")  # z: line 6 of the file, after the comment
    path = tmp_path / "nan.txt"
    path.write_text("# x y z\n" + "".join(" ".join(r) + "\n" for r in rows))
    with pytest.raises(ValueError, match=r"NaN or inf on line 6 of"):
        load_points(path)
    csv = tmp_path / "nan.csv"
    csv.write_text("x,y,z\n" + "".join(",".join(r) + "\n" for r in rows))
    with pytest.raises(ValueError, match=r"NaN or inf on line 6 of"):
        load_points(csv)


def test_space_needs_eight_distinct_points(tmp_path):
    with pytest.raises(ValueError, match="at least 8 distinct points in space, got 7"):
        load_points(save_points(tmp_path / "few.xyz", curl(7)))
    pts = curl()
    pts[5] = pts[4]
    with pytest.raises(ValueError, match=r"repeats points: rows \[5\]"):
        load_points(save_points(tmp_path / "rep.csv", pts))


def test_order_and_tip_first_in_space():
    pts = random3d(2, n_points=60).points
    check_order(pts)  # in order: passes
    shuffled = pts[np.random.default_rng(0).permutation(len(pts))]
    with pytest.raises(ValueError, match="not in order along a curve"):
        check_order(shuffled)
    hanging = curl(40)
    assert warn_if_tip_first(hanging) is None
    assert "clamped at its bottom end" in warn_if_tip_first(hanging[::-1])  # read along y, the gravity axis
    lying = hanging[:, [0, 2, 1]]  # the same curve falling along z: y no longer says which end is low
    assert warn_if_tip_first(lying[::-1]) is None


@pytest.mark.parametrize("suffix, with_s", [(".xyz", False), (".txt", False), (".csv", False), (".csv", True)])
def test_save_and_load_round_trip_in_space_bit_for_bit(tmp_path, suffix, with_s):
    t = measure(random3d(4), sigma=0.001, seed=3, arc_length="chord")
    path = save_points(tmp_path / f"pts{suffix}", t.points, s=t.s if with_s else None)
    points, s = load_points(path)
    assert np.array_equal(points, t.points) and ((s is None) if not with_s else np.array_equal(s, t.s))
    with pytest.raises(ValueError, match="xy format holds planar points"):
        save_points(tmp_path / "bad.txt", t.points, fmt="xy")


# -- generators -------------------------------------------------------------------------------------------

def fd4(points: np.ndarray, h: float) -> np.ndarray:
    """Fourth-order central differences d/ds of (n, 3) samples h apart, at the interior points 2..n-3."""
    return (points[:-4] - 8 * points[1:-3] + 8 * points[3:-1] - points[4:]) / (12 * h)


def start_tangent(points: np.ndarray, h: float) -> np.ndarray:
    """d/ds at the first of (n, 3) samples h apart: the one-sided fourth-order difference."""
    return (-25 * points[0] + 48 * points[1] - 36 * points[2] + 16 * points[3] - 3 * points[4]) / (12 * h)


@pytest.mark.parametrize("seed", [0, 7])
def test_random3d_is_a_unit_speed_curve_that_leaves_the_plane(seed):
    n = 4001
    t = random3d(seed, n_points=n)
    assert isinstance(t, Target) and t.dim == 3 and t.sigma == 0.0 and np.array_equal(t.clean, t.points)
    assert np.array_equal(t.points[0], [0.0, 0.0, 0.0]) and t.clamp_tangent_known and t.length == 1.0
    assert np.array_equal(t.s, np.linspace(0.0, 1.0, n))
    speed = np.linalg.norm(fd4(t.points, 1.0 / (n - 1)), axis=1)
    assert np.abs(speed - 1.0).max() < 1e-6
    z, inplane = np.ptp(t.points[:, 2]), np.ptp(t.points[:, :2], axis=0).min()
    assert z > 0.02 and z > 0.1 * inplane, (z, inplane)  # really out of the plane
    h = 1.0 / (n - 1)
    assert np.abs(start_tangent(t.points, h) - t.clamp_tangent).max() < 1e-7  # the clamp tangent is d3(0)
    # its x-y angle is the planar random target's theta: the same seed draws theta's coefficients first
    planar = random_target(seed)
    assert np.array_equal(t.meta["coefficients"], planar.meta["coefficients"]) and t.theta0 == planar.theta0
    d = fd4(t.points, h)
    angle = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    theta = P.polyval(t.s[2:-2], planar.meta["coefficients"])
    assert np.abs(np.angle(np.exp(1j * (angle - theta)))).max() < 1e-6


def test_random3d_positions_agree_with_adaptive_quadrature():
    t = random3d(5, n_points=11)
    a, b = t.meta["coefficients"], t.meta["coefficients_z"]
    for k in (3, 7, 10):
        for axis in range(3):
            exact, _ = quad(lambda u: tangent_3d(P.polyval(np.array([u]), a), P.polyval(np.array([u]), b))[axis, 0],
                            0.0, t.s[k], epsabs=1e-15, epsrel=1e-13, limit=400)
            assert abs(t.points[k, axis] - exact) < 1e-13


def test_positions_from_tangent_is_the_planar_quadrature_in_the_plane():
    s = np.linspace(0.0, 1.0, 41)
    coef = random_target(1).meta["coefficients"]
    plane = random_target(1, n_points=41).points
    space = positions_from_tangent(lambda u: tangent_3d(P.polyval(u, coef), 0.0 * u), s, 1.0)
    assert np.array_equal(space[:, :2], plane) and np.array_equal(space[:, 2], np.zeros(41))
    with pytest.raises(ValueError, match="tangent must return shape"):
        positions_from_tangent(lambda u: np.ones((4, u.size)), s, 1.0)


def test_random3d_refuses_a_range_that_reaches_a_pole():
    with pytest.raises(ValueError, match="reaches .* past a pole"):
        random3d(0, coef_range_z=2.0)
    assert make_target("random3d", seed=3).name == "random3d-3"


def test_helix_radius_and_pitch_are_recovered():
    t = make_target("helix", radius=0.04, pitch=0.15, length=1.0, n_points=2001)
    x, y, z = t.points.T
    # a circle through the x-z projection, fitted by least squares (Kasa): x^2 + z^2 = 2 a x + 2 c z + k
    a, c, k = np.linalg.lstsq(np.column_stack((2 * x, 2 * z, np.ones_like(x))), x**2 + z**2, rcond=None)[0]
    radius = math.sqrt(k + a**2 + c**2)
    assert radius == pytest.approx(0.04, rel=1e-12) and a == pytest.approx(-0.04, abs=1e-12)
    turn = np.unwrap(np.arctan2(z - c, x - a))
    slope = np.polyfit(turn, y, 1)[0]
    assert -2 * np.pi * slope == pytest.approx(0.15, rel=1e-12)  # it drops one pitch a turn along -y
    assert np.all(np.diff(y) < 0) and np.array_equal(t.points[0], [0.0, 0.0, 0.0])
    h = 1.0 / (t.n - 1)
    assert np.abs(np.linalg.norm(fd4(t.points, h), axis=1) - 1.0).max() < 1e-7  # s is the arc length
    assert t.clamp_tangent_known and np.abs(start_tangent(t.points, h) - t.clamp_tangent).max() < 1e-7
    turns = make_target("helix", radius=0.05, turns=2.0)
    assert turns.meta["turns"] == pytest.approx(2.0, rel=1e-14) and turns.points[-1, 0] == pytest.approx(0, abs=1e-15)
    with pytest.raises(ValueError, match="cannot make 5 turns"):
        helix(radius=0.05, turns=5)
    with pytest.raises(ValueError, match="pitch or turns, not both"):
        helix(pitch=0.2, turns=2.0)


# -- measuring in space -----------------------------------------------------------------------------------

def test_noise_on_every_coordinate_and_chord_positions_in_space():
    clean = random3d(1, n_points=2001)
    m = measure(clean, sigma=0.002, seed=5, arc_length="chord", known_sigma=False)
    err = m.points - clean.points
    assert m.dim == 3 and np.array_equal(m.clean, clean.points) and m.sigma is None
    for axis in range(3):
        assert err[:, axis].std() == pytest.approx(0.002, rel=0.05)  # 2001 draws: 1.6 % standard error
        assert abs(err[:, axis].mean()) < 4 * 0.002 / math.sqrt(2001)
    steps = np.linalg.norm(np.diff(m.points, axis=0), axis=1)
    assert np.array_equal(m.s, np.concatenate(([0.0], np.cumsum(steps)))) and m.s_is_chord
    assert m.length == m.s[-1] and not m.length_known and m.length > clean.length
    assert m.clamp_tangent_known and np.array_equal(m.clamp_tangent, clean.clamp_tangent)
    told = measure(clean, sigma=0.002, seed=5)
    assert told.sigma == 0.002 and np.array_equal(told.points, m.points) and np.array_equal(told.s, clean.s)


def test_rotation_in_space_turns_about_z_and_a_guessed_tangent_is_guessed_again():
    clean = random3d(2)
    r = measure(clean, rotate=0.6)
    c, s = math.cos(0.6), math.sin(0.6)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    assert np.allclose(r.points, clean.points @ turn.T, atol=1e-15) and np.array_equal(r.clean, r.points)
    assert np.allclose(r.clamp_tangent, turn @ clean.clamp_tangent, atol=1e-15) and r.theta0 == clean.theta0 + 0.6
    guess = Target(points=clean.points)
    assert not guess.clamp_tangent_known
    noisy = measure(guess, sigma=0.01, seed=0)
    chord = noisy.points[1] - noisy.points[0]
    assert np.allclose(noisy.clamp_tangent, chord / np.linalg.norm(chord)) and not noisy.clamp_tangent_known
    q = measure(clean, quantize=0.01, units="unit")
    assert np.allclose(q.points / 0.01, np.round(q.points / 0.01)) and q.sigma == pytest.approx(0.01 / 12**0.5)
