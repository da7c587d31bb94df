"""Target generators, loaders and measurement effects against answers they do not compute themselves."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from rodnet.targets import (
    KINDS,
    Target,
    check_points,
    circle,
    fit_theta_auto,
    letter_a,
    letter_u,
    load_points,
    make_target,
    measure,
    random_target,
    save_points,
    spiral,
    trace_image,
    user_points,
)
from rodnet.targets.patterns import PATTERNS


def _arc_length(points):
    return np.linalg.norm(np.diff(points, axis=0), axis=1).sum()


# -- generators -----------------------------------------------------------------------------------------

def test_random_target_follows_the_paper_protocol():
    t = random_target(seed=4)
    c = t.meta["coefficients"]
    assert c.shape == (6,) and np.all(np.abs(c) <= 10.0)
    assert t.n == 101 and t.length == 1.0 and np.allclose(t.s, np.linspace(0, 1, 101))
    assert t.theta0 == c[0] and np.array_equal(t.points[0], [0.0, 0.0])
    theta = lambda s: sum(ck * s**k for k, ck in enumerate(c))  # noqa: E731
    for i in (17, 50, 100):  # scipy adaptive quadrature, an independent route to Gamma(s_i)
        x = quad(lambda s: math.cos(theta(s)), 0, t.s[i], epsabs=1e-13, limit=200)[0]
        y = quad(lambda s: math.sin(theta(s)), 0, t.s[i], epsabs=1e-13, limit=200)[0]
        assert np.allclose(t.points[i], [x, y], atol=1e-11)
    assert np.array_equal(random_target(seed=4).points, t.points)
    assert not np.allclose(random_target(seed=5).points, t.points)


@pytest.mark.parametrize("name", sorted(PATTERNS))
def test_patterns_are_unit_single_strokes_from_the_clamp(name):
    t = PATTERNS[name](n_points=4001)
    assert np.array_equal(t.points[0], [0.0, 0.0])
    assert _arc_length(t.points) == pytest.approx(1.0, abs=1e-5)  # the fine polyline converges to S = 1
    assert t.length == 1.0 and t.eta in (5.0, 10.0, 15.0)
    heading = np.arctan2(*np.diff(t.points[:2], axis=0)[0][::-1])
    assert math.remainder(heading - t.theta0, 2 * math.pi) == pytest.approx(0.0, abs=1e-3)


def test_pattern_etas_are_the_papers():
    assert circle().eta == 15.0 and spiral().eta == 15.0 and make_target("cross").eta == 5.0
    assert letter_a().eta == 10.0 and letter_a(eta=5.0).eta == 5.0
    assert letter_a(eta=7.0).eta == 7.0  # any eta: the letters' shapes do not depend on it
    with pytest.raises(ValueError, match="eta"):
        letter_a(eta=-1.0)


def test_circle_is_a_circle():
    t = circle(theta0=0.3)
    r = 1 / (2 * math.pi)
    centre = r * np.array([math.sin(0.3), -math.cos(0.3)])  # clockwise: the centre is to the right
    assert np.allclose(np.linalg.norm(t.points - centre, axis=1), r, atol=1e-12)


def test_spiral_turns_and_tightens():
    t = spiral(n_points=2001)
    d = np.diff(t.points, axis=0)
    turn = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    assert abs(turn[-1] - turn[0]) >= 1.5 * 2 * math.pi - 0.01
    curvature = -np.diff(turn) / np.linalg.norm(d[1:], axis=1)
    assert np.all(np.diff(curvature[::100]) > 0)


# -- measurement ------------------------------------------------------------------------------------------

def test_noise_is_seeded_gaussian_with_sigma_per_axis():
    base = random_target(0, n_points=4001)
    m = measure(base, sigma=0.002, seed=7)
    err = m.points - base.points
    assert np.allclose(err.std(axis=0), 0.002, rtol=0.05) and np.allclose(err.mean(axis=0), 0, atol=2e-4)
    assert np.array_equal(m.clean, base.points) and m.sigma == 0.002
    assert np.array_equal(measure(base, sigma=0.002, seed=7).points, m.points)
    assert measure(base, sigma=0.002, known_sigma=False, seed=7).sigma is None


def test_rotation_quantisation_and_units():
    base = random_target(1)
    r = measure(base, rotate=0.7)
    c, s = math.cos(0.7), math.sin(0.7)
    assert np.allclose(r.points[:, 0], c * base.points[:, 0] - s * base.points[:, 1], atol=1e-15)
    assert r.theta0 == pytest.approx(base.theta0 + 0.7)
    q = measure(base, quantize=0.01)
    assert np.allclose(q.points / 0.01, np.round(q.points / 0.01))
    assert q.sigma == pytest.approx(0.01 / 12**0.5)
    big = Target(points=3.0 * base.points, s=3.0 * base.s, length=3.0, theta0=base.theta0)
    u = measure(big, units="unit")
    assert u.length == 1.0 and np.allclose(u.points, base.points)


def test_chord_arc_length_inflates_the_rod_as_documented():
    # measure's docstring: E[S_chord] ~ S (1 + (n - 1)^2 sigma^2 / S^2); over 20 draws within 10 %.
    base = random_target(2)
    lengths = [measure(base, sigma=0.003, seed=k, arc_length="chord").length for k in range(20)]
    assert np.mean(lengths) - 1.0 == pytest.approx(100**2 * 0.003**2, rel=0.1)
    kept = measure(base, sigma=0.003, seed=0, arc_length="chord-known-length")
    assert kept.length == 1.0 and kept.s_is_chord


# -- files ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".txt", ".xyz", ".csv"])
def test_loaders_round_trip_their_own_files(tmp_path, suffix):
    t = measure(random_target(3), sigma=0.001, seed=0)
    path = tmp_path / f"pts{suffix}"
    s = t.s if suffix == ".csv" else None
    save_points(path, t.points, s=s)
    points, s_back = load_points(path)
    assert np.array_equal(points, t.points)
    assert (s_back is None) if s is None else np.array_equal(s_back, t.s)


def test_csv_header_may_order_and_name_columns_freely(tmp_path):
    path = tmp_path / "pts.csv"
    rows = "".join(f"{i},{2 * i},{i * i},1\n" for i in range(6))
    path.write_text("# from a tracker\nS, Y, X, quality\n" + rows)
    points, s = load_points(path)
    assert np.array_equal(points[:, 0], np.arange(6) ** 2) and np.array_equal(points[:, 1], 2 * np.arange(6))
    assert np.array_equal(s, np.arange(6))


def test_file_target_frame_is_the_files_clamp_and_rod_length(tmp_path):
    """Exact points of a circle of length 1, scaled by 5 and moved to (2, 3): the design's frame has the clamp
    at the origin and unit rod length (the fitted length, not the polyline's), the Frame maps back exactly."""
    clean = circle(n_points=101, theta0=0.4)
    file_points = 5.0 * clean.points + [2.0, 3.0]
    path = save_points(tmp_path / "c.txt", file_points)
    t = make_target("file", path=str(path))
    frame = t.meta["frame"]
    assert np.allclose(frame.origin, [2.0, 3.0], atol=1e-9) and frame.clamp_source == "estimated"
    assert 1.0 / frame.factor == pytest.approx(5.0 * clean.length, rel=1e-8)  # the arc length, not the chords'
    assert _arc_length(file_points) < 5.0 * clean.length * (1 - 1e-5)
    assert t.length == pytest.approx(1.0, rel=1e-12) and not t.length_known
    assert np.allclose(t.points, clean.points / clean.length, atol=1e-9)
    assert np.array_equal(user_points(t), file_points)
    assert t.theta0 == pytest.approx(0.4, abs=1e-6)
    phys = make_target("file", path=str(path), units="physical", scale=0.01)
    assert phys.length == pytest.approx(0.05 * clean.length, rel=1e-8)
    assert np.allclose(phys.meta["frame"].origin, [0.02, 0.03], atol=1e-11)
    given = make_target("file", path=str(path), clamp=[2.0, 3.0], length=5.0 * clean.length)
    assert given.meta["frame"].clamp_source == "given" and given.length_known
    assert np.array_equal(given.meta["frame"].origin, [2.0, 3.0])


def test_bad_clamp_and_length_are_refused(tmp_path):
    path = save_points(tmp_path / "c.txt", circle(n_points=31).points)
    with pytest.raises(ValueError, match="clamp must be"):
        make_target("file", path=str(path), clamp=[0.0])
    with pytest.raises(ValueError, match="length must be"):
        make_target("file", path=str(path), length=-1.0)


def test_too_few_points_is_refused(tmp_path):
    with pytest.raises(ValueError, match="at least 5"):
        check_points(np.arange(8.0).reshape(4, 2))
    path = save_points(tmp_path / "few.txt", np.arange(8.0).reshape(4, 2))
    with pytest.raises(ValueError, match="at least 5"):
        load_points(path)


def test_nan_rows_are_named(tmp_path):
    path = tmp_path / "nan.txt"
    path.write_text("0 0\n1 0\n2 nan\n3 0\n4 0\n5 0\n")
    with pytest.raises(ValueError, match=r"NaN or inf on line 3 of"):  # the file's line, 1-based
        load_points(path)


def test_duplicate_consecutive_points_are_dropped_with_a_warning(tmp_path):
    pts = np.array([[0, 0], [1, 0], [1, 0], [2, 0], [3, 0], [3, 0], [4, 0]], dtype=float)
    path = save_points(tmp_path / "dup.csv", pts, s=np.arange(7.0))
    with pytest.warns(UserWarning, match="dropped 2 duplicate"):
        points, s = load_points(path)
    assert np.array_equal(points[:, 0], [0, 1, 2, 3, 4]) and np.array_equal(s, [0, 1, 3, 4, 6])


def test_unreadable_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        load_points(tmp_path / "missing.txt")
    garbage = tmp_path / "garbage.txt"
    garbage.write_text("0 0\n1 1\nhello world\n")
    with pytest.raises(ValueError, match="not numeric"):
        load_points(garbage)
    binary = tmp_path / "binary.txt"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(ValueError, match="cannot read"):
        load_points(binary)
    cloud = tmp_path / "cloud.xyz"
    cloud.write_text("".join(f"{i} {i} {0.1 * i} 1\n" for i in range(6)))
    with pytest.raises(ValueError, match="columns of unknown meaning"):
        load_points(cloud)


def test_a_csv_with_a_z_column_is_planar_only_when_z_is_zero(tmp_path):
    """A header naming x, y, z once let z be dropped without a word (issue 30 §1): a non-zero z is a rod in space."""
    s = np.linspace(0.0, 1.0, 8)
    rows = "".join(f"{a},{b},{c}\n" for a, b, c in zip(s, -s**2, 0.2 * s))
    spatial = tmp_path / "scan.csv"
    spatial.write_text("x,y,z\n" + rows)
    points, arc = load_points(spatial)
    assert np.allclose(points, np.c_[s, -s**2, 0.2 * s]) and arc is None
    flat = tmp_path / "flat.csv"
    flat.write_text("x,y,z\n" + "".join(f"{a},{b},0\n" for a, b in zip(s, -s**2)))
    points, arc = load_points(flat)
    assert np.allclose(points, np.c_[s, -s**2]) and arc is None


# -- images ------------------------------------------------------------------------------------------------

def _draw(path, curves, shape=(240, 320), radius=3):
    """Dark discs of `radius` px along each (m, 2) (row, col) curve on white paper, saved as PNG."""
    from skimage.draw import disk
    from skimage.io import imsave

    img = np.full(shape, 255, dtype=np.uint8)
    for curve in curves:
        for r, c in curve:
            rr, cc = disk((r, c), radius, shape=shape)
            img[rr, cc] = 20
    imsave(path, img, check_contrast=False)
    return path


def _sine_curve():
    t = np.linspace(0.0, 1.0, 3000)
    return np.stack((60.0 + 120.0 * t + 30.0 * np.sin(2 * math.pi * t), 40.0 + 240.0 * t), axis=1)


def test_image_trace_recovers_a_drawn_curve(tmp_path):
    truth = _sine_curve()  # (row, col); the end at t = 0 is the top-most
    path = _draw(tmp_path / "curve.png", [truth])
    pts = trace_image(path, n_points=201)
    truth_xy = np.stack((truth[:, 1], -truth[:, 0]), axis=1)
    from rodnet.targets.geometry import distance_to_polyline

    rms = np.sqrt(np.mean(distance_to_polyline(pts, truth_xy) ** 2))
    assert rms <= 1.0, f"RMS distance {rms:.2f} px"
    assert np.linalg.norm(pts[0] - truth_xy[0]) <= 5 and np.linalg.norm(pts[-1] - truth_xy[-1]) <= 5
    flipped = trace_image(path, n_points=201, clamp=truth[-1])  # clamp nearest the other end
    assert np.linalg.norm(flipped[0] - truth_xy[-1]) <= 5
    scaled = trace_image(path, n_points=201, px_to_m=1e-3)
    assert np.allclose(scaled, 1e-3 * pts)
    t = make_target("image", path=str(path))
    assert t.n == 101 and t.length == pytest.approx(1.0)  # unit rod length in the design's frame
    traced = trace_image(path, n_points=101)
    assert np.linalg.norm(np.asarray(t.meta["frame"].origin) - traced[0]) <= 1.0  # the clamp, in pixels
    assert np.array_equal(user_points(t), traced)


def test_image_without_a_curve_is_refused(tmp_path):
    from skimage.io import imsave

    blank = tmp_path / "blank.png"
    imsave(blank, np.full((50, 60), 250, dtype=np.uint8), check_contrast=False)
    with pytest.raises(ValueError, match="no curve"):
        trace_image(blank)
    with pytest.raises(ValueError, match="cannot read"):
        trace_image(tmp_path / "missing.png")


def test_image_with_two_strokes_is_refused(tmp_path):
    a = np.stack((np.full(200, 50.0), np.linspace(20, 300, 200)), axis=1)
    b = np.stack((np.full(200, 180.0), np.linspace(20, 300, 200)), axis=1)
    path = _draw(tmp_path / "two.png", [a, b])
    with pytest.raises(ValueError, match="2 disconnected strokes"):
        trace_image(path)


# -- make_target and Target ---------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", sorted(set(KINDS) - {"file", "image"}))
def test_make_target_builds_every_generated_kind(kind):
    t = make_target(kind)
    assert isinstance(t, Target) and t.clean is not None and t.sigma == 0.0 and np.isfinite(t.points).all()


def test_make_target_refuses_unknown_kinds_and_missing_paths():
    with pytest.raises(ValueError, match="unknown target kind 'ellipse'"):
        make_target("ellipse")
    with pytest.raises(ValueError, match="needs path"):
        make_target("file", path="???")


def test_target_checks_its_fields():
    pts = random_target(0).points
    with pytest.raises(ValueError, match="points must have shape"):
        Target(points=pts[:, :1])
    with pytest.raises(ValueError, match="sigma"):
        Target(points=pts, sigma=-1.0)
    with pytest.raises(ValueError, match="clean"):
        Target(points=pts, clean=pts[:10])
    t = Target(points=pts)
    assert t.s_is_chord and t.length == pytest.approx(_arc_length(pts))


def test_auto_fit_smoothing_follows_the_noise():
    # More noise, fewer resolvable details: the smoothing choice (robust UBRE with the known sigma) leaves fewer
    # effective parameters, the fit's rss sits at the noise level it was told about (between the expected rss
    # of an unbiased fit with edf parameters, sigma^2 (m - 2 edf), and that of the noise alone plus 3 of its
    # chi-square spreads), and the sigma it estimates is the one the points were measured with.
    base = letter_u(n_points=201)
    edfs = []
    for sigma in (1e-4, 1e-3, 1e-2):
        m = measure(base, sigma=sigma, seed=0)
        fit = fit_theta_auto(m.points, m.s, m.length, m.theta0, m.sigma)
        edfs.append(fit.edf)
        n = fit.n_obs
        assert n == 2 * m.n
        assert 0.8 * sigma**2 * (n - 2 * fit.edf) <= fit.rss <= sigma**2 * (n + 3 * math.sqrt(2 * n))
        assert 0.85 <= fit.sigma / sigma <= 1.15
    assert edfs[0] > edfs[1] > edfs[2], edfs