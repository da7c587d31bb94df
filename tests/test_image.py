"""Image targets as a phone camera gives them: `trace_image` on rendered photos of known curves.

Every image is made here by `render_stroke`: a known smooth curve drawn as an anti-aliased round-capped pen
stroke, then blurred, lit unevenly (0.55 to 1 across the page and a vignette, warm tint), noised and JPEG
compressed, with ink specks and a spur bump on the stroke. The photos of a clamped rod draw the rod that
scipy's `solve_bvp` (`rodnet.reference`, independent of the solver under test) finds hanging under gravity,
with the clamp's fixture in view: a dark block whose face the rod leaves at its clamped end.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from rodnet.reference import bvp_reference as bvp_oracle
from rodnet.targets import make_target
from rodnet.targets.geometry import chord_length, distance_to_polyline
from rodnet.targets.image import trace_image
from rodnet.targets.render import disc_shape, fixture_corners, inside_polygon, render_stroke, ruler_shapes, stand_shapes

SHAPE = (720, 720)
CURVES = {  # C- and U-shaped, a near-corner, a random smooth curve
    "letter_u": lambda: make_target("letter_u", n_points=2001).points,
    "letter_c": lambda: make_target("letter_c", n_points=2001).points,
    "letter_l": lambda: make_target("letter_l", n_points=2001).points,
    "random-1": lambda: make_target("random", seed=1, n_points=2001).points,
}
_CACHE: dict = {}


def photo(name: str, **kw):
    """(image uint8 (H, W, 3), true centreline (m, 2) in trace_image's pixel frame, its length in px)."""
    key = (name, tuple(sorted(kw.items())))
    if key not in _CACHE:
        args = dict(shape=SHAPE, width_px=7.0, blur_px=1.0, light=(0.55, 1.0), vignette=0.3, noise=0.04,
                    jpeg_quality=65, specks=5, spur_px=4.0, seed=3)
        args.update(kw)
        img, truth = render_stroke(CURVES[name](), **args)
        _CACHE[key] = img, truth, float(chord_length(truth)[-1])
    return _CACHE[key]


def rms_over_length(points, truth, length):
    return float(np.sqrt(np.mean(distance_to_polyline(points, truth) ** 2)) / length)


def save_jpeg(path, img, quality=90):
    from PIL import Image

    Image.fromarray(img).save(path, format="JPEG", quality=quality)
    return path


# -- accuracy on photos ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(CURVES))
def test_photo_of_a_known_curve_traces_within_one_percent(name):
    img, truth, length = photo(name)
    pts, info = trace_image(img, n_points=201, return_info=True)
    rms = rms_over_length(pts, truth, length)
    assert rms <= 0.01, f"{name}: RMS distance / length {rms:.2e}"
    assert info["traced_length_px"] == pytest.approx(length, rel=0.01)
    assert chord_length(pts)[-1] == pytest.approx(length, rel=0.01)
    # Tighter than the requirement, so that a regression shows long before it reaches 1 %.
    assert rms <= 1e-3 and abs(info["traced_length_px"] / length - 1) <= 2e-3
    # The ends are rebuilt to the drawn centreline's ends (the skeleton alone stops short of them).
    assert np.linalg.norm(pts[0] - truth[0]) <= 2.0 and np.linalg.norm(pts[-1] - truth[-1]) <= 2.0
    assert info["threshold"] == "flatten" and info["n_points"] == 201
    assert info["stroke_width_px"] == pytest.approx(7.0, abs=2.0)
    assert info["specks_ignored"] >= 5  # the specks were seen and dropped, not traced


def test_sauvola_threshold_also_traces_a_photo():
    img, truth, length = photo("letter_l")
    pts, info = trace_image(img, n_points=201, method="sauvola", return_info=True)
    assert info["threshold"] == "sauvola"
    assert rms_over_length(pts, truth, length) <= 0.01
    assert info["traced_length_px"] == pytest.approx(length, rel=0.01)


def test_one_global_otsu_level_is_not_enough_for_a_photo():
    """Why "flatten" is the default: Otsu's single level takes the dim side of the page for ink."""
    img, truth, length = photo("letter_u")
    try:
        pts = trace_image(img, n_points=201, method="otsu")
    except ValueError:
        return
    assert rms_over_length(pts, truth, length) > 0.01 or abs(chord_length(pts)[-1] / length - 1) > 0.01


def test_fixed_threshold_still_works_on_an_evenly_lit_drawing():
    img, truth = render_stroke(CURVES["letter_c"](), shape=SHAPE, width_px=7.0, camera=False)
    length = chord_length(truth)[-1]
    pts, info = trace_image(img, n_points=201, threshold=0.5, return_info=True)
    assert info["threshold"] == "fixed" and info["threshold_level"] == 0.5
    assert rms_over_length(pts, truth, length) <= 1e-3
    assert info["traced_length_px"] == pytest.approx(length, rel=0.005)
    with pytest.raises(ValueError, match="threshold must be a grey level"):
        trace_image(img, threshold=2.0)
    with pytest.raises(ValueError, match="method must be one of"):
        trace_image(img, method="kmeans")


def test_a_thick_marker_stroke_is_traced_to_its_centreline():
    img, truth, length = photo("letter_u", width_px=21.0)
    pts, info = trace_image(img, n_points=201, return_info=True)
    assert info["stroke_width_px"] == pytest.approx(21.0, abs=3.0)
    assert rms_over_length(pts, truth, length) <= 1e-3
    assert info["traced_length_px"] == pytest.approx(length, rel=0.005)


# -- scale and the clamp end -------------------------------------------------------------------------------

def test_px_to_m_is_honoured_whatever_units_says(tmp_path):
    img, truth, length = photo("letter_c")
    path = save_jpeg(tmp_path / "c.jpg", img)
    px_to_m = 2.5e-4
    physical = make_target("image", path=str(path), px_to_m=px_to_m, units="physical")
    assert physical.length == pytest.approx(length * px_to_m, rel=0.01)
    trace = physical.meta["trace"]
    assert trace["traced_length"] == pytest.approx(trace["traced_length_px"] * px_to_m)
    assert trace["traced_length_px"] == pytest.approx(length, rel=0.01)
    assert trace["units"] == "physical" and trace["per_px"] == px_to_m and trace["n_points"] == physical.n
    assert trace["threshold"] == "flatten" and trace["stroke_width_px"] > 0
    # units="unit" does not silently drop px_to_m: the target is in metres all the same.
    unit_asked = make_target("image", path=str(path), px_to_m=px_to_m, units="unit")
    assert unit_asked.length == pytest.approx(physical.length) and np.allclose(unit_asked.points, physical.points)
    # Without px_to_m: unit length as before, and physical units are refused, naming px_to_m.
    unit = make_target("image", path=str(path))
    assert unit.length == pytest.approx(1.0) and unit.meta["trace"]["units"] == "unit"
    # the user's frame of an image without px_to_m is its pixels; the design's divides by the rod length
    assert unit.meta["trace"]["traced_length"] == pytest.approx(unit.meta["trace"]["traced_length_px"])
    assert 1.0 / unit.meta["frame"].factor == pytest.approx(length, rel=0.01)
    assert np.allclose(unit.points * length, physical.points / px_to_m, atol=0.02 * length)
    with pytest.raises(ValueError, match="px_to_m"):
        make_target("image", path=str(path), units="physical")
    with pytest.raises(ValueError, match="px_to_m"):
        make_target("image", path=str(path), px_to_m=px_to_m, scale=2.0)
    with pytest.raises(ValueError, match="px_to_m must be a finite number > 0"):
        trace_image(img, px_to_m=-1.0)


def test_trace_in_metres_is_pixels_times_px_to_m():
    img, truth, length = photo("letter_c")
    px, info = trace_image(img, n_points=201, return_info=True)
    m, info_m = trace_image(img, n_points=201, px_to_m=1e-3, return_info=True)
    assert np.allclose(m, 1e-3 * px)
    assert info_m["traced_length"] == pytest.approx(1e-3 * info["traced_length_px"])
    assert chord_length(m)[-1] == pytest.approx(1e-3 * length, rel=0.01)


def test_the_clamp_end_is_the_right_end(tmp_path):
    img, truth, length = photo("letter_l")  # starts at the top of the stem
    top = trace_image(img, n_points=201)
    assert np.linalg.norm(top[0] - truth[0]) <= 2.0
    far_end = (-truth[-1, 1], truth[-1, 0])  # (row, col) of the end of the base
    flipped = trace_image(img, n_points=201, clamp=far_end)
    assert np.linalg.norm(flipped[0] - truth[-1]) <= 2.0 and np.linalg.norm(flipped[-1] - truth[0]) <= 2.0
    assert np.allclose(flipped[::-1], top, atol=0.5)
    t = make_target("image", path=str(save_jpeg(tmp_path / "l.jpg", img)), clamp=list(far_end))
    assert np.linalg.norm(np.asarray(t.meta["frame"].origin) - flipped[0]) <= 1.0  # the clamp, in pixels
    direction = (truth[-2] - truth[-1]) / np.linalg.norm(truth[-2] - truth[-1])  # leaving the base's end
    assert np.dot(t.points[5] / np.linalg.norm(t.points[5]), direction) > 0.95


# -- clear errors ------------------------------------------------------------------------------------------

def test_an_image_too_small_for_a_stroke_says_so():
    img = np.full((5, 5), 255, dtype=np.uint8)
    img[:, 1:4] = 20  # a 3-px stroke
    with pytest.raises(ValueError, match=r"image too small to hold a stroke: 5 x 5 px"):
        trace_image(img)


def test_an_unreadable_file_says_so_without_a_pip_hint(tmp_path):
    fake = tmp_path / "scan.png"
    fake.write_text("x y\n0 0\n1 1\n")
    with pytest.raises(ValueError, match="not an image file skimage can decode") as err:
        trace_image(fake)
    assert str(fake) in str(err.value) and "pip" not in str(err.value)
    with pytest.raises(ValueError, match="cannot read image .*: no such file"):
        trace_image(tmp_path / "missing.png")
    with pytest.raises(ValueError, match="folder"):
        trace_image(tmp_path)
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=r"the file is empty \(0 bytes\)"):
        trace_image(empty)
    cut = tmp_path / "cut.png"
    png = io.BytesIO()
    Image.fromarray(np.full((40, 40), 200, dtype=np.uint8)).save(png, format="PNG")
    cut.write_bytes(png.getvalue()[:60])  # a download that stopped early
    with pytest.raises(ValueError, match=r"starts as a PNG file but its 60 bytes do not decode \(truncated") as err:
        trace_image(cut)
    assert "pip" not in str(err.value)


def test_a_mark_too_short_for_a_stroke_says_how_big_it_is():
    img = np.full((40, 40), 255, dtype=np.uint8)
    img[20, 10:13] = 20  # 3 px: a dot, not a stroke
    with pytest.raises(ValueError, match=r"too short to trace: it covers \d+ px in a \d+ x \d+ px box"):
        trace_image(img)


def test_a_photo_of_a_blank_page_has_no_curve():
    rng = np.random.default_rng(0)
    rows, cols = np.mgrid[0:300, 0:400]
    page = 0.85 * (0.55 + 0.45 * cols / 399) + rng.normal(0.0, 0.04, (300, 400))  # uneven light, noise
    with pytest.raises(ValueError, match="no dark curve"):
        trace_image(np.clip(page, 0, 1))
    with pytest.raises(ValueError, match="no curve"):
        trace_image(np.full((50, 60), 0.9))
    img, _, _ = photo("letter_u")
    with pytest.raises(ValueError, match="light ink on dark paper"):
        trace_image(255 - img)


def test_two_comparable_strokes_are_refused_but_specks_are_not():
    img, _, _ = photo("letter_u")
    two = np.concatenate((img, img[:, ::-1]), axis=1)
    with pytest.raises(ValueError, match="2 disconnected strokes and none of them leaves a fixture"):
        trace_image(two)
    _, info = trace_image(img, return_info=True)  # the five specks are far smaller: ignored
    assert info["specks_ignored"] >= 5


def test_render_stroke_checks_its_points():
    with pytest.raises(ValueError, match="points must be"):
        render_stroke(np.zeros((1, 2)))
    img, truth = render_stroke(CURVES["letter_u"](), shape=(200, 300), width_px=5.0, camera=False, margin_px=20)
    assert img.shape == (200, 300) and img.dtype == np.uint8 and img.min() < 60 and img.max() > 200
    assert (-truth[:, 1]).min() >= 19 and truth[:, 0].max() <= 300 - 19


def test_a_jpeg_file_reads_as_well_as_the_array(tmp_path):
    img, truth, length = photo("random-1")
    buf = io.BytesIO()
    from PIL import Image

    Image.fromarray(img).save(buf, format="JPEG", quality=90)
    (tmp_path / "r.jpg").write_bytes(buf.getvalue())
    pts = trace_image(tmp_path / "r.jpg", n_points=201)
    assert rms_over_length(pts, truth, length) <= 1e-3


# -- large photos: a coarser working image, the centreline at full resolution -----------------------------

@pytest.mark.parametrize("name", sorted(CURVES))
def test_a_photo_traced_on_a_coarser_working_image_is_as_accurate(name):
    """The bounds of the full-resolution trace above, with the threshold and skeleton at a third of the size."""
    img, truth, length = photo(name)
    pts, info = trace_image(img, n_points=201, work_scale=3, return_info=True)
    assert info["work_scale"] == 3
    rms = rms_over_length(pts, truth, length)
    assert rms <= 1e-3 and abs(info["traced_length_px"] / length - 1) <= 2e-3, (rms, info["traced_length_px"] / length)
    assert np.linalg.norm(pts[0] - truth[0]) <= 2.0 and np.linalg.norm(pts[-1] - truth[-1]) <= 2.0
    assert info["stroke_width_px"] == pytest.approx(7.0, abs=2.0)


def test_a_thick_marker_on_a_coarser_working_image_is_traced_to_its_centreline():
    img, truth, length = photo("letter_u", width_px=21.0)
    pts, info = trace_image(img, n_points=201, work_scale=4, return_info=True)
    assert info["stroke_width_px"] == pytest.approx(21.0, abs=3.0)
    assert rms_over_length(pts, truth, length) <= 1e-3
    assert info["traced_length_px"] == pytest.approx(length, rel=0.005)


def test_a_large_photo_chooses_its_working_scale_and_shows_progress(tmp_path, capsys):
    img, truth = render_stroke(CURVES["random-1"](), shape=(2200, 2200), width_px=25.0, margin_px=150, specks=5,
                               jpeg_quality=None, seed=3)
    path = save_jpeg(tmp_path / "big.jpg", img)
    length = chord_length(truth)[-1]
    pts, info = trace_image(path, n_points=201, progress=True, return_info=True)
    assert info["work_scale"] == 2 and info["image_shape"] == [2200, 2200]  # 4.8 MP: about 1.2 MP to work on
    assert rms_over_length(pts, truth, length) <= 1e-3
    assert info["traced_length_px"] == pytest.approx(length, rel=2e-3)
    assert "trace" in capsys.readouterr().err  # the bar, on stderr
    with pytest.raises(ValueError, match="work_scale must be None or an integer >= 1"):
        trace_image(img, work_scale=0)


# -- the clamp's fixture in view ------------------------------------------------------------------------------

FIXTURE = (70.0, 110.0)  # depth and height of the block, px
RODS = {"straight": (lambda s: 0.0 * s, 0.0), "curved": (lambda s: 1.5 + 2.0 * s, 0.3)}  # kappa0, theta0


def clamped_rod_photo(shape: str, fixture=FIXTURE):
    """(image, drawn centreline from the clamp, block corners) of a rod of eta = 10 hanging from its clamp."""
    key = ("rod", shape, fixture)
    if key not in _CACHE:
        kappa0, theta0 = RODS[shape]
        q = bvp_oracle(kappa0, 10.0, theta0=theta0, n_eta=12, tol=1e-8)(np.linspace(0.0, 1.0, 2001))
        img, truth = render_stroke(np.stack((q[4], q[5]), axis=1), shape=(720, 960), width_px=9.0, margin_px=90,
                                   fixture=fixture, specks=4, seed=4, jpeg_quality=80)
        _CACHE[key] = img, truth, None if fixture is None else fixture_corners(truth, *fixture)
    return _CACHE[key]


@pytest.mark.parametrize("work_scale", [None, 2])
@pytest.mark.parametrize("shape", sorted(RODS))
def test_the_clamp_is_where_the_rod_leaves_its_fixture(shape, work_scale):
    img, truth, block = clamped_rod_photo(shape)
    pts, info = trace_image(img, n_points=201, work_scale=work_scale, return_info=True)
    assert info["clamp_source"] == "fixture"
    assert np.linalg.norm(pts[0] - truth[0]) <= 2.0, (pts[0], truth[0])  # the true clamp: the block's face
    assert inside_polygon(pts, block).max() <= 0.5  # no traced point inside the fixture
    assert np.allclose(info["clamp"], pts[0]) and np.allclose(info["clamp_px"], (-pts[0, 1], pts[0, 0]))
    length = chord_length(truth)[-1]
    assert rms_over_length(pts, truth, length) <= 1e-3
    assert np.linalg.norm(pts[-1] - truth[-1]) <= 2.0
    assert info["traced_length_px"] == pytest.approx(length, rel=3e-3)


def test_the_fixture_end_is_the_clamp_even_when_the_free_end_is_higher(tmp_path):
    img, truth, _ = clamped_rod_photo("curved")
    assert -truth[-1, 1] < -truth[0, 1]  # the free end is the top-most: without the fixture it would be the clamp
    bare, bare_truth, _ = clamped_rod_photo("curved", fixture=None)
    _, info = trace_image(bare, return_info=True)
    assert info["clamp_source"] == "stroke end" and np.linalg.norm(info["clamp_px"] - bare_truth[-1][::-1] *
                                                                   (-1, 1)) <= 2.0
    px_to_m = 2.5e-4
    target = make_target("image", path=str(save_jpeg(tmp_path / "rod.jpg", img, quality=85)), px_to_m=px_to_m,
                         units="physical")
    trace = target.meta["trace"]
    assert trace["clamp_source"] == "fixture"
    assert np.linalg.norm(np.array(trace["clamp"]) / px_to_m - truth[0]) <= 2.0  # in metres, the points' frame
    assert np.linalg.norm(np.array(trace["clamp_px"]) - (-truth[0, 1], truth[0, 0])) <= 2.0  # (row, col)


def test_a_sag_photo_with_its_fixture_calibrates_eta(tmp_path):
    """Issue 18's photo: a 0.5 m straight rod, eta = 40 1/m^3, 2600 x 1400 px at 4 px/mm, the clamp's block in
    view. Traced into the block, the first point was 2.6 mm off and eta 42.07 [41.81, 42.32] with theta0 fitted."""
    import rodnet

    length, eta = 0.5, 40.0
    q = bvp_oracle(lambda s: 0.0 * s, eta * length**3, n_eta=12, tol=1e-8)(np.linspace(0.0, 1.0, 2001))
    img, truth = render_stroke(np.stack((q[4], q[5]), axis=1) * length, shape=(1400, 2600), width_px=12.0,
                               margin_px=200, fixture=(120.0, 200.0), specks=6, seed=2, jpeg_quality=85)
    px_to_m = length / chord_length(truth)[-1]  # 4 px per mm
    target = make_target("image", path=str(save_jpeg(tmp_path / "sag.jpg", img)), px_to_m=px_to_m)
    trace = target.meta["trace"]
    assert trace["clamp_source"] == "fixture"
    assert np.linalg.norm(np.array(trace["clamp"]) / px_to_m - truth[0]) <= 2.0
    res = rodnet.calibrate(target, theta0=None)  # theta0 estimated
    assert res.converged, res.message
    assert abs(res.eta / eta - 1) <= 0.01 or res.eta_ci95[0] <= eta <= res.eta_ci95[1], (res.eta, res.eta_ci95)


# -- flat-cut ends (issue 32 §5) ---------------------------------------------------------------------------

LINE = np.stack((np.linspace(0.0, 1.0, 400), -0.25 * np.linspace(0.0, 1.0, 400) ** 2), axis=1)


@pytest.mark.parametrize("width", [8.0, 12.0, 16.0])
def test_a_flat_cut_rod_is_traced_to_its_end_faces(width):
    """A rod cut square ends at its faces: before, the tracer took every end for a pen's round cap and pulled
    each in by half the width (542 px against 550 px drawn, 1.4 % short at 12 px)."""
    img, truth = render_stroke(LINE, shape=(600, 700), width_px=width, margin_px=75, caps="flat", seed=1,
                               jpeg_quality=70)
    length = chord_length(truth)[-1]
    pts, info = trace_image(img, n_points=401, return_info=True)
    assert info["end_caps"] == ["flat", "flat"]
    # within a pixel and a half at each end (the threshold sits a little outside the drawn edge, and at a flat
    # face nothing cancels that, as the half-width does at a round cap)
    assert abs(info["traced_length_px"] / length - 1) <= 2.5e-3, info["traced_length_px"] / length
    assert np.linalg.norm(pts[0] - truth[0]) <= 1.5 and np.linalg.norm(pts[-1] - truth[-1]) <= 1.5
    # the same photo drawn with round caps still ends at the caps' centres
    img, truth = render_stroke(LINE, shape=(600, 700), width_px=width, margin_px=75, seed=1, jpeg_quality=70)
    pts, info = trace_image(img, n_points=401, return_info=True)
    assert info["end_caps"] == ["round", "round"]
    assert abs(info["traced_length_px"] / length - 1) <= 2.5e-3
    assert np.linalg.norm(pts[0] - truth[0]) <= 1.5 and np.linalg.norm(pts[-1] - truth[-1]) <= 1.5


def test_a_thin_flat_rod_is_traced_to_its_faces_when_told_so():
    img, truth = render_stroke(LINE, shape=(600, 700), width_px=6.0, margin_px=75, caps="flat", seed=1,
                               jpeg_quality=70)
    length = chord_length(truth)[-1]
    _, told = trace_image(img, ends="flat", return_info=True)
    assert told["end_caps"] == ["flat", "flat"]
    assert abs(told["traced_length_px"] / length - 1) <= 2.5e-3
    _, pen = trace_image(img, ends="round", return_info=True)
    assert pen["traced_length_px"] < told["traced_length_px"] - 4.0  # each end a half-width (3 px) shorter
    with pytest.raises(ValueError, match="ends must be one of"):
        trace_image(img, ends="square")
    with pytest.raises(ValueError, match="caps must be"):
        render_stroke(LINE, caps="square")


# -- the clamp angle at a fixture (issue 32 §2) ----------------------------------------------------------------

THETA0 = -0.4


def curved_clamp_photo(width: float, seed: int):
    """A rod that curves near its clamp (eta = 10, kappa0 = 3 sin 4s - 1, theta0 = -0.4) leaving a clamp block,
    lit unevenly, noised and JPEG'd: (image, drawn centreline from the clamp)."""
    key = ("curved clamp", width, seed)
    if key not in _CACHE:
        q = bvp_oracle(lambda s: 3.0 * np.sin(4.0 * s) - 1.0, 10.0, theta0=THETA0, n_eta=12, tol=1e-8)(
            np.linspace(0.0, 1.0, 2001))
        _CACHE[key] = render_stroke(np.stack((q[4], q[5]), axis=1), shape=(720, 960), width_px=width, margin_px=90,
                                    fixture=(70.0, 110.0), specks=4, seed=seed, jpeg_quality=75)
    return _CACHE[key]


def check_clamp_angle(tmp_path, width: float, seed: int):
    img, truth = curved_clamp_photo(width, seed)
    target = make_target("image", path=str(save_jpeg(tmp_path / f"clamp_{width}_{seed}.jpg", img, quality=95)))
    trace = target.meta["trace"]
    assert trace["clamp_source"] == "fixture"
    clamp_error = np.linalg.norm(np.array(trace["clamp_px"]) - (-truth[0, 1], truth[0, 0]))
    # Before: at 12 px, theta0 -0.559 (9 degrees off) and the clamp 2.1 px off, from a straight extension
    # along the tangent 2 hw + 2 px out of the block, where the rod had already turned.
    assert abs(np.degrees(target.theta0 - THETA0)) <= 2.0, (width, seed, target.theta0)
    assert clamp_error <= 1.0, (width, seed, clamp_error)


def test_the_clamp_angle_at_a_fixture_holds_on_a_rod_that_curves_there(tmp_path):
    check_clamp_angle(tmp_path, 12.0, 0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("width", [6.0, 9.0, 12.0, 16.0])
def test_the_clamp_angle_at_a_fixture_over_stroke_widths(tmp_path, width, seed):
    check_clamp_angle(tmp_path, width, seed)


# -- a ruler, a stand and clutter in view (issue 32 §2) -------------------------------------------------------

def rod_among_things(fixture=FIXTURE):
    """(image, drawn centreline, the things' boxes): the curved rod of `clamped_rod_photo` on a 1000 px page
    with a ruler (ticks every 10 px) to its right, a lab stand to its left, a coin and a lens cap."""
    key = ("among things", fixture)
    if key not in _CACHE:
        kappa0, theta0 = RODS["curved"]
        q = bvp_oracle(kappa0, 10.0, theta0=theta0, n_eta=12, tol=1e-8)(np.linspace(0.0, 1.0, 2001))
        kw = dict(shape=(1000, 1000), width_px=9.0, margin_px=200, specks=4, seed=4, jpeg_quality=80)
        shapes = (ruler_shapes((850.0, -900.0), np.pi / 2, 600.0) + stand_shapes((100.0, -960.0), 600.0)
                  + [disc_shape((880.0, -150.0), 22.0), disc_shape((500.0, -850.0), 15.0)])
        img, truth = render_stroke(np.stack((q[4], q[5]), axis=1), fixture=fixture, shapes=shapes, **kw)
        assert truth[:, 0].min() > 180 and truth[:, 0].max() < 820  # the things are clear of the rod
        _CACHE[key] = img, truth
    return _CACHE[key]


def test_a_ruler_a_stand_and_clutter_in_view_are_named_and_ignored():
    """Refused before: "image has 5 disconnected strokes". The rod is the stroke that leaves the fixture."""
    img, truth = rod_among_things()
    pts, info = trace_image(img, n_points=201, return_info=True)
    length = chord_length(truth)[-1]
    assert info["clamp_source"] == "fixture" and np.linalg.norm(pts[0] - truth[0]) <= 2.0
    assert rms_over_length(pts, truth, length) <= 1e-3
    assert info["traced_length_px"] == pytest.approx(length, rel=3e-3)
    others = info["objects_ignored"]
    assert sorted(o["kind"] for o in others) == ["blob", "blob", "stroke", "stroke"]
    ruler = next(o for o in others if o["box_px"][1] > 800 and o["kind"] == "stroke")
    assert ruler["box_px"][0] == pytest.approx(300, abs=4) and ruler["box_px"][2] == pytest.approx(900, abs=4)
    assert 600 <= ruler["length_px"] <= 700  # its edge, and a long tick at one or both ends
    stand = next(o for o in others if o["box_px"][3] < 200)
    assert stand["kind"] == "stroke" and stand["box_px"][2] == pytest.approx(960, abs=4)
    assert info["specks_ignored"] >= 3  # 4 without the things: one of them lands on a thing


def test_without_a_fixture_the_clamp_says_which_stroke_is_the_rod():
    img, truth = rod_among_things(fixture=None)
    with pytest.raises(ValueError, match=r"5 disconnected strokes and none of them leaves a fixture \(blob of") as e:
        trace_image(img)
    assert "target.clamp" in str(e.value)
    clamp = (-truth[0, 1], truth[0, 0])  # (row, col)
    pts, info = trace_image(img, n_points=201, clamp=clamp, return_info=True)
    assert info["clamp_source"] == "stroke end" and len(info["objects_ignored"]) == 4
    assert np.linalg.norm(pts[0] - truth[0]) <= 2.0 and np.linalg.norm(pts[-1] - truth[-1]) <= 2.0
    assert rms_over_length(pts, truth, chord_length(truth)[-1]) <= 1e-3
    ruler_foot = (890.0, 851.0)  # the clamp near the ruler: the ruler is traced, and the rod is named instead
    along, info = trace_image(img, clamp=ruler_foot, return_info=True)
    assert 600 <= info["traced_length_px"] <= 640 and np.abs(along[:, 0] - 851.0).max() <= 20.0
    assert any(o["box_px"][1] < 210 and o["box_px"][3] > 790 for o in info["objects_ignored"])


# -- the scale and the perspective from a printed marker (issue 32 §2) ------------------------------------------

MARKERS = {"checkerboard": (36, 25.0), "aruco": (200, 60.0)}  # square (or marker) side in plane px, and in mm


def tilted_photo(kind: str, seed: int = 1, tilt: float = 20.0):
    """(photo, drawn centreline in the plane's pixels, plane -> photo homography, true length in mm): the
    curved rod with its fixture on a plane seen by a camera tilted by `tilt` degrees, a marker in the plane
    (a checkerboard of 7 x 5 inner corners, 25 mm squares; or an ArUco marker of 60 mm)."""
    pytest.importorskip("cv2")
    from rodnet.targets.render import render_tilted

    key = ("tilted", kind, seed, tilt)
    if key not in _CACHE:
        if "curved rod" not in _CACHE:
            kappa0, theta0 = RODS["curved"]
            _CACHE["curved rod"] = bvp_oracle(kappa0, 10.0, theta0=theta0, n_eta=12, tol=1e-8)(
                np.linspace(0.0, 1.0, 2001))
        q = _CACHE["curved rod"]
        square_px, size_mm = MARKERS[kind]
        img, truth, h = render_tilted(np.stack((q[4], q[5]), axis=1), tilt_deg=tilt, marker=kind,
                                      square_px=square_px, pattern=(7, 5), fixture=FIXTURE, seed=seed)
        _CACHE[key] = img, truth, h, float(chord_length(truth)[-1]) * size_mm / square_px
    return _CACHE[key]


def marker_of(kind: str) -> dict:
    return {"kind": kind, "size_mm": MARKERS[kind][1], "pattern": [7, 5] if kind == "checkerboard" else None}


def check_marker_photo(kind: str, seed: int):
    import cv2

    img, truth, h, length_mm = tilted_photo(kind, seed)
    pts, info = trace_image(img, px_to_m="auto", marker=marker_of(kind), n_points=201, return_info=True)
    assert abs(info["traced_length"] * 1e3 / length_mm - 1) <= 5e-3, (kind, seed, info["traced_length"], length_mm)
    assert chord_length(pts)[-1] * 1e3 == pytest.approx(length_mm, rel=5e-3)
    assert info["clamp_source"] == "fixture" and info["marker"]["kind"] == kind
    clamp = cv2.perspectiveTransform(np.array(((truth[0, 0], -truth[0, 1]),))[None], h)[0, 0]  # photo (x, y)
    assert np.linalg.norm(np.array(info["clamp_px_photo"]) - clamp[::-1]) <= 2.0
    # Gravity stays where it was: the chord from the clamp to the tip keeps its direction in the plane (with
    # the photo's vertical taken at the marker, in a corner, it turned by 3.7 degrees and eta moved by 5 %).
    turn = np.arctan2(*(pts[-1] - pts[0])[::-1]) - np.arctan2(*(truth[-1] - truth[0])[::-1])
    assert abs(np.degrees(turn)) <= 0.3, np.degrees(turn)
    return img, info, length_mm


def test_a_checkerboard_gives_the_scale_and_undoes_a_20_degree_tilt():
    _, info, _ = check_marker_photo("checkerboard", 1)
    assert info["marker"]["corners"] == 35 and info["marker"]["reprojection_rms_px"] < 0.3


@pytest.mark.slow
def test_the_marker_scale_alone_does_not_undo_the_tilt():
    """The marker's scale alone, on the tilted photo, is 4-5 % off: the homography is what undoes the tilt."""
    img, info, length_mm = check_marker_photo("checkerboard", 1)
    _, naive = trace_image(img, px_to_m=info["marker"]["mm_per_px"] / 1e3, return_info=True)
    assert abs(naive["traced_length"] * 1e3 / length_mm - 1) > 0.02


def test_an_aruco_marker_gives_the_scale_and_undoes_a_20_degree_tilt():
    _, info, _ = check_marker_photo("aruco", 1)
    assert info["marker"]["corners"] == 4


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3, 4])
@pytest.mark.parametrize("kind", sorted(MARKERS))
def test_a_marker_undoes_a_20_degree_tilt_over_seeds(kind, seed):
    check_marker_photo(kind, seed)


def test_an_image_target_reads_px_to_m_auto_from_its_marker(tmp_path):
    img, truth, h, length_mm = tilted_photo("checkerboard")
    path = save_jpeg(tmp_path / "tilted.jpg", img, quality=92)
    target = make_target("image", path=str(path), px_to_m="auto", marker=marker_of("checkerboard"))
    trace = target.meta["trace"]
    assert trace["units"] == "physical" and trace["per_px"] == pytest.approx(trace["marker"]["mm_per_px"] / 1e3)
    assert trace["traced_length"] * 1e3 == pytest.approx(length_mm, rel=5e-3)
    assert target.length * 1e3 == pytest.approx(length_mm, rel=1e-2)  # the fit's own length, in metres
    # an empty marker node (the config's default) is no marker
    _, info = trace_image(img, px_to_m=1.0, marker={"kind": None, "size_mm": None, "pattern": None},
                          return_info=True)
    assert "marker" not in info


def test_marker_settings_and_a_missing_opencv_are_named(monkeypatch):
    from rodnet.targets.marker import MarkerError

    img, _, _, _ = tilted_photo("checkerboard")
    with pytest.raises(MarkerError, match=r"marker.kind must be one of \('checkerboard', 'aruco'\), got 'qr'"):
        trace_image(img, px_to_m="auto", marker={"kind": "qr", "size_mm": 20.0})
    with pytest.raises(MarkerError, match="marker.size_mm must be a number > 0"):
        trace_image(img, px_to_m="auto", marker={"kind": "aruco", "size_mm": 0})
    with pytest.raises(MarkerError, match=r"marker.pattern must be the checkerboard's inner corners"):
        trace_image(img, px_to_m="auto", marker={"kind": "checkerboard", "size_mm": 25.0})
    with pytest.raises(MarkerError, match="needs marker="):
        trace_image(img, px_to_m="auto")
    with pytest.raises(MarkerError, match="no checkerboard of 9 x 6 inner corners found"):
        trace_image(img, px_to_m="auto", marker={"kind": "checkerboard", "size_mm": 25.0, "pattern": [9, 6]})
    with pytest.raises(MarkerError, match="no ArUco marker"):
        trace_image(img, px_to_m="auto", marker={"kind": "aruco", "size_mm": 60.0})
    with pytest.raises(ValueError, match="marker is read with px_to_m='auto' only"):
        trace_image(img, px_to_m=1e-3, marker=marker_of("checkerboard"))
    with pytest.raises(ValueError, match="px_to_m must be a finite number > 0 or 'auto'"):
        trace_image(img, px_to_m="metres")
    monkeypatch.setitem(__import__("sys").modules, "cv2", None)  # OpenCV not installed
    with pytest.raises(MarkerError, match=r"pip install 'rodnet\[photo\]'"):
        trace_image(img, px_to_m="auto", marker=marker_of("checkerboard"))


@pytest.mark.slow
def test_a_tilted_photo_with_a_marker_calibrates_eta(tmp_path):
    """A straight rod, eta L^3 = 8, seen at 20 degrees with a checkerboard in its plane (not at the photo's
    centre): calibrated from the photo alone (px_to_m=auto), eta L^3 and the length come back within 0.5 %."""
    import rodnet
    from rodnet.targets.render import render_tilted

    q = bvp_oracle(None, 8.0, n_eta=12, tol=1e-8)(np.linspace(0.0, 1.0, 2001))
    img, truth, _ = render_tilted(np.stack((q[4], q[5]), axis=1), marker="checkerboard", square_px=36,
                                  fixture=FIXTURE, seed=1, caps="flat", marker_at=(560, 60))
    length_m = chord_length(truth)[-1] * 25.0 / 36.0 / 1e3
    target = make_target("image", path=str(save_jpeg(tmp_path / "rod.jpg", img, quality=92)), px_to_m="auto",
                         marker=marker_of("checkerboard"))
    res = rodnet.calibrate(target, theta0=None)
    assert res.converged, res.message
    assert res.eta_L3 == pytest.approx(8.0, rel=5e-3) and res.length == pytest.approx(length_m, rel=5e-3)
