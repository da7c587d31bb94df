"""Rendered photos of a known curve, for tests and demos: a pen stroke on paper as a phone camera sees it,
optionally with the clamp's fixture in view (`render_stroke`), and the fixture's geometry."""

from __future__ import annotations

import numpy as np

from .geometry import chord_length, resample_uniform

FLOAT32_PIXELS = 1.2e6  # a larger page is drawn in float32 grey (a 36 MP page: 144 MB, not 288 MB)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def render_stroke(points, shape=(800, 800), width_px: float = 7.0, margin_px: float = 60.0, camera: bool = True,
                  blur_px: float = 1.0, light=(0.55, 1.0), vignette: float = 0.3, noise: float = 0.04,
                  jpeg_quality: int | None = 70, specks: int = 0, spur_px: float = 0.0, fixture=None, seed: int = 0,
                  caps: str = "round", shapes=()):
    """Draw a curve as a dark pen stroke on paper, optionally as a phone camera would see it (tests, demos).

    Args:
        points: (m, 2) x, y (y up) of the curve's centreline, ordered from the clamped end, in any units; it
            is scaled to fit `shape` less `margin_px` on each side (aspect kept). Give it densely sampled: the
            stroke follows the polyline through these points.
        shape: (rows, cols) of the page.
        width_px: stroke width. Edges are anti-aliased.
        caps: "round" (a pen's ends: half-discs around the first and last points) or "flat" (a rod cut square:
            the ends are the straight faces through the first and last points, perpendicular to the curve).
        camera: add the camera effects below; False gives the clean grey drawing (uint8 (H, W)).
        blur_px: Gaussian blur (focus, motion), in pixels.
        light: brightness (min, max) of a linear illumination gradient across the page, in a random direction.
        vignette: relative darkening of the corners.
        noise: standard deviation of Gaussian sensor noise, in [0, 1] grey.
        jpeg_quality: JPEG compression quality (1-95), or None for none.
        specks: small ink specks (1-2 px discs) scattered away from the stroke.
        spur_px: length of a small bump sticking out of the stroke at mid-length (0: none).
        fixture: None, or (depth_px, height_px) of the clamp's fixture drawn in ink at the clamped end: a
            rectangle whose face, height_px across, passes through the curve's first point perpendicular to its
            first tangent, and which reaches depth_px behind it (`fixture_corners`); margin_px must leave room.
        seed: seed of the random direction, noise and specks.
        shapes: further dark objects in view, each a convex polygon (k, 2) in the returned curve's frame
            (x = column, y = -row), drawn in ink: a ruler (`ruler_shapes`), a stand (`stand_shapes`), clutter
            (`disc_shape`).

    A page of many megapixels is drawn in strips of rows, so its memory stays near that of the uint8 image.

    Returns (image, curve): the image, uint8 (H, W, 3) colour with `camera` or (H, W) grey without, and the
    drawn centreline as (m', 2) points in pixels in `trace_image`'s frame (x = column, y = -row), so that
    ``trace_image(image)`` should match ``curve`` with px_to_m = 1.
    """
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import cKDTree

    if caps not in ("round", "flat"):
        raise ValueError(f"caps must be 'round' or 'flat', got {caps!r}")
    rng = np.random.default_rng(seed)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.isfinite(pts).all():
        raise ValueError(f"points must be a finite (m >= 2, 2) array, got shape {pts.shape}")
    rows, cols = int(shape[0]), int(shape[1])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.maximum(hi - lo, 1e-12)
    scale = min((cols - 2 * margin_px) / span[0], (rows - 2 * margin_px) / span[1])
    if not scale > 0:
        raise ValueError(f"margin_px {margin_px} leaves no room on a {rows} x {cols} page")
    centre = 0.5 * (lo + hi)
    col = (pts[:, 0] - centre[0]) * scale + 0.5 * (cols - 1)
    row = 0.5 * (rows - 1) - (pts[:, 1] - centre[1]) * scale
    curve_rc = np.stack((row, col), axis=1)
    n_dense = max(int(np.ceil(chord_length(curve_rc)[-1] / 0.2)), 2)
    dense = resample_uniform(curve_rc, n_dense)
    ink = [dense]
    if spur_px > 0:  # a bump at mid-length, perpendicular to the stroke
        i = n_dense // 2
        tangent = dense[min(i + 5, n_dense - 1)] - dense[max(i - 5, 0)]
        normal = np.array((-tangent[1], tangent[0])) / np.linalg.norm(tangent)
        t = np.linspace(0.0, 0.5 * width_px + spur_px, max(int(4 * (0.5 * width_px + spur_px)), 2))
        ink.append(dense[i] + t[:, None] * normal)
    for _ in range(int(specks)):
        while True:
            p = rng.uniform((margin_px / 2, margin_px / 2), (rows - margin_px / 2, cols - margin_px / 2))
            if np.min(np.linalg.norm(dense - p, axis=1)) > 3 * width_px:
                break
        r = rng.uniform(1.0, 2.0)
        ink.append(p + r * np.stack((np.cos(a := np.linspace(0, 2 * np.pi, 12)), np.sin(a)), axis=1) * 0.5)
    samples = np.concatenate(ink)
    half = 0.5 * width_px
    grey = np.empty((rows, cols), dtype=np.float64 if rows * cols <= FLOAT32_PIXELS else np.float32)
    paper, pen = 0.92, 0.12
    reach = int(np.ceil(half + 2.5)) + 1
    block = None if fixture is None else fixture_corners(np.stack((col, -row), axis=1), *fixture)
    for r0 in range(0, rows, 1024):  # the exact distance to the samples only near the stroke, a strip at a time
        r1 = min(r0 + 1024, rows)
        lo_r, hi_r = max(r0 - reach, 0), min(r1 + reach, rows)
        grid = np.ones((hi_r - lo_r, cols), dtype=bool)
        idx = np.round(samples).astype(int)
        ok = (idx[:, 0] >= lo_r) & (idx[:, 0] < hi_r) & (idx[:, 1] >= 0) & (idx[:, 1] < cols)
        grid[idx[ok, 0] - lo_r, idx[ok, 1]] = False
        coverage = np.zeros((r1 - r0, cols))
        if ok.any():
            band = np.argwhere(distance_transform_edt(grid)[r0 - lo_r:r1 - lo_r] < half + 2.5)
            if len(band):
                near = samples[(samples[:, 0] > r0 - reach - 1) & (samples[:, 0] < r1 + reach + 1)]
                dist, _ = cKDTree(near).query(band.astype(np.float64) + (r0, 0))
                cover = np.clip(half + 0.5 - dist, 0.0, 1.0)
                if caps == "flat":  # cut square: nothing beyond the planes through the ends, normal to the curve
                    q = band.astype(np.float64) + (r0, 0)
                    for end, inner in ((dense[0], dense[min(10, n_dense - 1)]), (dense[-1], dense[max(-11, -n_dense)])):
                        beyond = np.clip(0.5 - (q - end) @ _unit(end - inner), 0.0, 1.0)
                        cap = np.linalg.norm(q - end, axis=1) <= half + 2.5  # the cap's pixels, not the curve's
                        cover = np.where(cap, np.minimum(cover, beyond), cover)
                coverage[band[:, 0], band[:, 1]] = cover
        for polygon in ([] if block is None else [block]) + [np.asarray(p, dtype=np.float64) for p in shapes]:
            coverage = np.maximum(coverage, _polygon_coverage(polygon, r0, r1, cols))
        grey[r0:r1] = paper - (paper - pen) * coverage
    truth = np.stack((dense[:, 1], -dense[:, 0]), axis=1)
    if not camera:
        return np.round(255 * grey).astype(np.uint8), truth
    return _camera(grey, rng, blur_px, light, vignette, noise, jpeg_quality), truth


def _camera(grey: np.ndarray, rng, blur_px: float, light, vignette: float, noise: float, jpeg_quality) -> np.ndarray:
    """A grey page (H, W) in [0, 1] as a phone camera sees it: blur, a linear light gradient in a random
    direction, a vignette, a warm tint, sensor noise and JPEG; uint8 (H, W, 3)."""
    from scipy.ndimage import gaussian_filter

    rows, cols = grey.shape
    if blur_px > 0:
        grey = gaussian_filter(grey, blur_px)
    angle = rng.uniform(0.0, 2 * np.pi)
    cu = (np.array((0.0, rows - 1.0)) - 0.5 * rows) / rows
    cv = (np.array((0.0, cols - 1.0)) - 0.5 * cols) / cols
    ends = np.cos(angle) * cu[:, None] + np.sin(angle) * cv[None, :]  # a linear ramp's extremes: the corners
    tint = np.array((1.0, 0.96, 0.88))  # warm indoor light
    img = np.empty((rows, cols, 3), dtype=np.uint8)
    for r0 in range(0, rows, 1024):
        r1 = min(r0 + 1024, rows)
        rr, cc = np.mgrid[r0:r1, 0:cols].astype(np.float64)
        u, v = (rr - 0.5 * rows) / rows, (cc - 0.5 * cols) / cols
        ramp = np.cos(angle) * u + np.sin(angle) * v
        ramp = (ramp - ends.min()) / max(np.ptp(ends), 1e-12)
        illum = (light[0] + (light[1] - light[0]) * ramp) * (1.0 - vignette * 2.0 * (u**2 + v**2))
        rgb = grey[r0:r1, :, None] * illum[..., None] * tint + rng.normal(0.0, noise, (r1 - r0, cols, 3))
        img[r0:r1] = np.round(255 * np.clip(rgb, 0.0, 1.0))
    if jpeg_quality is not None:
        import io as _io

        from PIL import Image

        buf = _io.BytesIO()
        Image.fromarray(img).save(buf, format="JPEG", quality=int(jpeg_quality))
        img = np.asarray(Image.open(_io.BytesIO(buf.getvalue())).convert("RGB"))
    return img


def _box(start, direction, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of a rectangle from `start` along unit `direction` for `length`, `width` across."""
    d = _unit(np.asarray(direction, dtype=np.float64))
    n = 0.5 * width * np.array((-d[1], d[0]))
    a, b = np.asarray(start, dtype=np.float64), np.asarray(start, dtype=np.float64) + length * d
    return np.array((a + n, b + n, b - n, a - n))


def ruler_shapes(start, angle: float, length_px: float, tick_px: float = 10.0, edge_px: float = 3.0):
    """A ruler as a camera sees its dark marks (for `render_stroke`'s shapes): an edge line from `start` (x, y)
    at `angle` (rad from +x) of length_px, with ticks every tick_px on one side, 8 px long (every fifth 16
    px), 2 px wide."""
    d = np.array((np.cos(angle), np.sin(angle)))
    n = np.array((-d[1], d[0]))
    start = np.asarray(start, dtype=np.float64)
    shapes = [_box(start, d, length_px, edge_px)]
    for k in range(int(length_px // tick_px) + 1):
        foot = start + k * tick_px * d + 0.5 * edge_px * n
        shapes.append(_box(foot - 0.1 * n, n, (16.0 if k % 5 == 0 else 8.0) + 0.1, 2.0))
    return shapes


def stand_shapes(foot, height_px: float, post_px: float = 14.0, base_px: float = 140.0):
    """A lab stand (for `render_stroke`'s shapes): an upright post of width post_px standing height_px tall on a
    flat base plate base_px long and as thick as the post, its foot (x, y) the plate's middle bottom."""
    foot = np.asarray(foot, dtype=np.float64)
    plate = _box(foot + (-0.5 * base_px, 0.5 * post_px), (1.0, 0.0), base_px, post_px)
    post = _box(foot + (0.0, post_px - 0.5), (0.0, 1.0), height_px, post_px)
    return [plate, post]


def disc_shape(centre, radius_px: float) -> np.ndarray:
    """A dark disc (a coin, a lens cap) as a 48-gon, for `render_stroke`'s shapes."""
    a = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
    return np.asarray(centre, dtype=np.float64) + radius_px * np.stack((np.cos(a), np.sin(a)), axis=1)


def fixture_corners(curve, depth_px: float, height_px: float) -> np.ndarray:
    """(4, 2) corners, x = column, y = -row, of the fixture `render_stroke` draws for `curve` (m, 2) in that
    frame: the face (its first two corners) through curve[0], perpendicular to the first tangent, and the
    block depth_px behind it."""
    curve = np.asarray(curve, dtype=np.float64)
    k = int(np.searchsorted(chord_length(curve), 2.0))
    t = _unit(curve[min(max(k, 1), len(curve) - 1)] - curve[0])
    n = np.array((-t[1], t[0]))
    face = (curve[0] + 0.5 * height_px * n, curve[0] - 0.5 * height_px * n)
    return np.array((face[0], face[1], face[1] - depth_px * t, face[0] - depth_px * t))


def inside_polygon(points, corners) -> np.ndarray:
    """Signed distance (k,) of points (k, 2) inside a convex polygon (corners (m, 2) in order), < 0 outside."""
    p, c = np.asarray(points, dtype=np.float64), np.asarray(corners, dtype=np.float64)
    edges = np.roll(c, -1, axis=0) - c
    normals = np.stack((-edges[:, 1], edges[:, 0]), axis=1) / np.linalg.norm(edges, axis=1)[:, None]
    if np.sum(normals * (c.mean(axis=0) - c), axis=1).min() < 0:
        normals = -normals  # clockwise corners: inward normals the other way
    return np.einsum("kmd,md->km", p[:, None, :] - c[None], normals).min(axis=1)


def _polygon_coverage(corners, r0: int, r1: int, cols: int) -> np.ndarray:
    """Anti-aliased ink coverage (r1 - r0, cols) of the convex polygon `corners` (x = column, y = -row)."""
    out = np.zeros((r1 - r0, cols))
    rows_of = -corners[:, 1]
    lo, hi = max(int(np.floor(rows_of.min())) - 1, r0), min(int(np.ceil(rows_of.max())) + 2, r1)
    c_lo, c_hi = max(int(np.floor(corners[:, 0].min())) - 1, 0), min(int(np.ceil(corners[:, 0].max())) + 2, cols)
    if lo >= hi or c_lo >= c_hi:
        return out
    rr, cc = np.mgrid[lo:hi, c_lo:c_hi]
    d = inside_polygon(np.stack((cc.ravel(), -rr.ravel()), axis=1).astype(np.float64), corners)
    out[lo - r0:hi - r0, c_lo:c_hi] = np.clip(d + 0.5, 0.0, 1.0).reshape(rr.shape)
    return out


def marker_bitmap(kind: str, square_px: int, pattern=(7, 5), aruco_id: int = 7) -> np.ndarray:
    """A printed marker, uint8 (0 ink, 255 paper) with a white quiet zone of one square around it: a
    checkerboard of (columns + 1) x (rows + 1) squares of square_px, `pattern` its inner corners (as
    `rodnet.targets.marker` counts them), or ArUco `aruco_id` of DICT_4X4_50, square_px on a side (needs
    OpenCV, the `photo` extra)."""
    q = int(square_px)
    if kind == "checkerboard":
        cols, rows = int(pattern[0]) + 1, int(pattern[1]) + 1
        jj, ii = np.mgrid[0:rows * q, 0:cols * q] // q
        board = np.where((ii + jj) % 2 == 0, 0, 255).astype(np.uint8)
    elif kind == "aruco":
        from .marker import ARUCO_DICTIONARY, _cv2

        cv2 = _cv2()
        board = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICTIONARY)),
                                              int(aruco_id), q)
    else:
        raise ValueError(f"kind must be 'checkerboard' or 'aruco', got {kind!r}")
    pad = q if kind == "checkerboard" else max(q // 4, 4)
    return np.pad(board, pad, constant_values=255)


def tilt_homography(shape, tilt_deg: float, distance: float | None = None) -> np.ndarray:
    """(3, 3) homography from a page's pixels (x = column, y = row, 1) to a pinhole camera's that looks at the
    page's centre from `distance` px (default twice its longer side), tilted by tilt_deg about the page's
    horizontal axis (focal length = distance, so that the centre keeps its scale)."""
    rows, cols = shape
    d = float(distance if distance is not None else 2.0 * max(rows, cols))
    t = np.radians(tilt_deg)
    cx, cy = 0.5 * (cols - 1), 0.5 * (rows - 1)
    k = np.array(((d, 0.0, cx), (0.0, d, cy), (0.0, 0.0, 1.0)))
    pose = np.array(((1.0, 0.0, 0.0), (0.0, np.cos(t), 0.0), (0.0, np.sin(t), d)))  # [r1 r2 t] of the camera
    centre = np.array(((1.0, 0.0, -cx), (0.0, 1.0, -cy), (0.0, 0.0, 1.0)))
    return k @ pose @ centre


def render_tilted(points, tilt_deg: float = 20.0, marker: str = "checkerboard", square_px: int = 24,
                  pattern=(7, 5), marker_at=(40, 40), shape=(900, 1200), width_px: float = 9.0,
                  margin_px: float = 150.0, fixture=None, caps: str = "round", seed: int = 0, **camera):
    """A photo of the rod's plane taken by a camera tilted by tilt_deg (`tilt_homography`), with a printed
    marker in that plane: the curve drawn as `render_stroke` does (camera=False), the marker (`marker_bitmap`)
    pasted with its top-left corner at plane pixel marker_at (row, col), the plane warped into the camera,
    then the camera's effects (`render_stroke`'s blur_px, light, vignette, noise, jpeg_quality in **camera).

    Returns (image uint8 (H, W, 3), the drawn centreline (m, 2) in the plane's pixels (x = column, y = -row),
    the homography (3, 3) plane pixel -> photo pixel). A square of the marker is square_px plane pixels:
    a marker of size_mm makes the plane size_mm / square_px mm per pixel."""
    from scipy.ndimage import map_coordinates

    rng = np.random.default_rng(seed)
    page, truth = render_stroke(points, shape=shape, width_px=width_px, margin_px=margin_px, camera=False,
                                fixture=fixture, caps=caps)
    bitmap = marker_bitmap(marker, square_px, pattern)
    r0, c0 = int(marker_at[0]), int(marker_at[1])
    if r0 < 0 or c0 < 0 or r0 + bitmap.shape[0] > shape[0] or c0 + bitmap.shape[1] > shape[1]:
        raise ValueError(f"marker_at {marker_at!r} puts the {bitmap.shape} px marker off the {shape} page")
    plane = page.astype(np.float64) / 255.0
    region = plane[r0:r0 + bitmap.shape[0], c0:c0 + bitmap.shape[1]]
    plane[r0:r0 + bitmap.shape[0], c0:c0 + bitmap.shape[1]] = np.minimum(region, 0.12 + 0.8 * bitmap / 255.0)
    h = tilt_homography(shape, tilt_deg)
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    q = np.linalg.solve(h, np.stack((cc.ravel(), rr.ravel(), np.ones(rr.size))))
    photo = map_coordinates(plane, (q[1] / q[2], q[0] / q[2]), order=1, mode="nearest").reshape(shape)
    args = dict(blur_px=1.0, light=(0.55, 1.0), vignette=0.3, noise=0.04, jpeg_quality=70)
    args.update(camera)
    return _camera(photo, rng, args["blur_px"], args["light"], args["vignette"], args["noise"],
                   args["jpeg_quality"]), truth, h
