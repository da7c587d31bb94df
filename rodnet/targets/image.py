"""A photo or scan of one dark stroke on light paper -> an ordered polyline from the clamped end.

Pipeline (`trace_image`), built for what a phone camera gives (blur, lighting that varies across the page,
sensor noise, JPEG):

1. Grey levels, lightly denoised (a Gaussian of `denoise_px`, 1 px: sensor noise and JPEG blocks).
2. Threshold, by `method`: "flatten" (default) divides the image by its paper background, a grey closing
   of `background_px` (wider than the stroke, so the stroke is not in it) smoothed, which removes uneven
   lighting, vignetting and colour casts, then takes Otsu's level on the flattened image; "sauvola" is a
   local (adaptive) threshold; "otsu" one global Otsu level, as a flat scan needs. `threshold=` fixes the
   grey level instead (curve = pixels darker than it, on the denoised grey image).
3. Clean-up of the dark mask: a closing by a 3x3 square, holes inside the stroke filled (a hole would make a
   loop in the skeleton), then connected components: the largest is the stroke, others under
   `min_area_fraction` of its area are specks (ignored), larger ones are a second stroke (refused).
4. Skeleton (scikit-image) and its pixel graph (skan); the longest geodesic path between two free ends is
   kept, which prunes the spurs that bumps and noise leave.
5. The path is resampled at 1 px, smoothed along its length by a Gaussian of `smooth_px` (it removes the
   pixel staircase; the ends are padded by point reflection so they do not shrink), and each end is
   rebuilt: its last half-width is dropped (thinning is unreliable in the cap), then it is extended along the
   end tangent to where the image crosses the threshold (the tip of the stroke) less the local half-width
   (measured across the stroke near that end), i.e. to the centre of a round pen cap: the traced length is
   the drawn centreline's.
6. Uniform resampling in chord length, x to the right and y up (image rows grow downwards), times `px_to_m`.

Limitations: a stroke that crosses or touches itself (a loop, the cross pattern, letter_a) has no unique
order at the crossing, and a closed stroke has no free end; both are refused or traced along the longest
path only. Strokes wider than about a third of `background_px` need a larger `background_px`.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
from scipy.ndimage import gaussian_filter1d, map_coordinates
from scipy.sparse.csgraph import dijkstra

from .geometry import chord_length, resample_uniform

METHODS = ("flatten", "sauvola", "otsu")
MIN_SIDE_PX = 16  # an image smaller than this on a side cannot hold a stroke with two free ends


SIGNATURES = {b"\x89PNG\r\n\x1a\n": "PNG", b"\xff\xd8\xff": "JPEG", b"II*\x00": "TIFF", b"MM\x00*": "TIFF",
              b"BM": "BMP", b"GIF8": "GIF"}


def _read(path) -> np.ndarray:
    """The pixels of an image file, or a ValueError that says what is wrong with the file itself."""
    from skimage import io

    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    if not os.path.exists(name):
        raise ValueError(f"cannot read image {name!r}: no such file")
    if os.path.isdir(name):
        raise ValueError(f"cannot read image {name!r}: it is a folder, not an image file")
    size = os.path.getsize(name)
    if size == 0:
        raise ValueError(f"cannot read image {name!r}: the file is empty (0 bytes)")
    with open(name, "rb") as fh:
        head = fh.read(16)
    kind = next((k for sig, k in SIGNATURES.items() if head.startswith(sig)), None)
    try:
        with warnings.catch_warnings():  # imageio's legacy plugins warn about themselves while it probes
            warnings.simplefilter("ignore", DeprecationWarning)
            return io.imread(name)
    except Exception as exc:  # imageio's own messages suggest plugins to pip-install: say what is wrong instead
        if kind is None:
            raise ValueError(f"cannot read image {name!r}: not an image file skimage can decode: its {size} bytes "
                             f"start with {head[:12]!r}, which is no PNG, JPEG, TIFF, BMP or GIF signature "
                             f"(a text or data file given as the image?)") from None
        reason = str(exc).splitlines()[0].strip() if str(exc).strip() else type(exc).__name__
        raise ValueError(f"cannot read image {name!r}: it starts as a {kind} file but its {size} bytes do not "
                         f"decode (truncated or damaged?): {type(exc).__name__}: {reason}") from None


def _grey(image) -> np.ndarray:
    from skimage.color import rgb2gray
    from skimage.util import img_as_float

    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__"):
        image = _read(image)
    arr = np.asarray(image)
    if arr.dtype == object or arr.size == 0:
        raise ValueError(f"image must be a non-empty numeric array, got dtype {arr.dtype} shape {arr.shape}")
    img = img_as_float(arr.astype(np.float64) if arr.dtype == bool else arr)
    if img.ndim == 3:
        img = rgb2gray(img[..., :3]) if img.shape[-1] >= 3 else img[..., 0]
    if img.ndim != 2:
        raise ValueError(f"image must be 2-D grey or RGB(A), got shape {arr.shape}")
    if not np.isfinite(img).all():
        raise ValueError("image has NaN or inf grey levels")
    return np.asarray(img, dtype=np.float64)


def _odd(n: float) -> int:
    n = int(round(n))
    return n + 1 - n % 2


def _field(g: np.ndarray, method: str, threshold, background_px) -> tuple[np.ndarray, np.ndarray | float, str]:
    """(field, level, name): the curve is where field < level (level a number or a per-pixel array)."""
    from scipy.ndimage import gaussian_filter, maximum_filter, minimum_filter
    from skimage.filters import threshold_otsu, threshold_sauvola

    if threshold is not None:
        return g, float(threshold), "fixed"
    if method == "otsu":
        return g, float(threshold_otsu(g)), "otsu"
    size = _odd(background_px if background_px is not None else max(31, min(g.shape) / 10))
    if method == "sauvola":
        return g, threshold_sauvola(g, window_size=min(size, _odd(min(g.shape) - 2)), k=0.2), "sauvola"
    # Paper background: a grey closing (max then min filter) removes every dark mark narrower than `size`.
    background = minimum_filter(maximum_filter(g, size=size, mode="reflect"), size=size, mode="reflect")
    background = gaussian_filter(background, size / 4.0, mode="reflect")
    flat = g / np.maximum(background, 1e-3)
    return flat, float(threshold_otsu(flat)), "flatten"


def _exits(c: np.ndarray, p: np.ndarray, d: np.ndarray, t_max: float, step: float = 0.25) -> np.ndarray:
    """Distance along each ray p[i] + t d[i] (row, col; unit d) at which c first rises through 0, (k,).

    Linear between samples; t_max where the ray never leaves (c is bilinear between pixel centres). Outside
    the image counts as paper, so a ray leaves there at the latest.
    """
    t = np.arange(0.0, t_max + step, step)
    q = p[:, None, :] + t[None, :, None] * d[:, None, :]  # (k, nt, 2)
    v = map_coordinates(c, q.reshape(-1, 2).T, order=1, mode="constant", cval=1.0).reshape(len(p), len(t))
    out = v >= 0
    first = np.where(out.any(axis=1), out.argmax(axis=1), len(t) - 1)
    i0 = np.maximum(first - 1, 0)
    v0, v1 = v[np.arange(len(p)), i0], v[np.arange(len(p)), first]
    frac = np.where((first > 0) & (v1 > v0), -v0 / np.where(v1 > v0, v1 - v0, 1.0), 0.0)
    res = t[i0] + step * np.clip(frac, 0.0, 1.0)
    return np.where(out.any(axis=1), res, t_max)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _half_widths(c: np.ndarray, path: np.ndarray, idx: np.ndarray, t_max: float) -> np.ndarray:
    """Half the width across the stroke at path[idx] (path at 1 px spacing), from the two edge crossings."""
    lo, hi = np.clip(idx - 2, 0, len(path) - 1), np.clip(idx + 2, 0, len(path) - 1)
    tangent = _unit(path[hi] - path[lo])
    normal = np.stack((-tangent[:, 1], tangent[:, 0]), axis=1)
    p = path[idx]
    return 0.5 * (_exits(c, p, normal, t_max) + _exits(c, p, -normal, t_max))


def _smooth(path: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along a polyline, the ends padded by point reflection so they stay put."""
    if sigma <= 0 or len(path) < 3:
        return path
    k = min(len(path) - 1, int(4 * sigma) + 1)
    head = 2 * path[0] - path[1:k + 1][::-1]
    tail = 2 * path[-1] - path[-k - 1:-1][::-1]
    out = gaussian_filter1d(np.concatenate((head, path, tail)), sigma, axis=0, mode="nearest")
    return out[k:k + len(path)]


def _rebuild_end(c: np.ndarray, path: np.ndarray, hw: float, t_max: float) -> tuple[np.ndarray, float, float]:
    """Rebuild the end at path[-1] (1 px spacing): drop the last half-width, go along the end tangent to the
    stroke's tip, back off by the local half-width. Returns (path, extension beyond the skeleton end, local
    half-width)."""
    n = len(path)
    cut = int(min(round(hw), max(n // 4, 0)))
    body = path[:n - cut] if cut > 0 else path
    near = np.arange(max(len(body) - 1 - int(round(4 * hw)), 0), max(len(body) - 1 - int(round(hw)), 1))
    local = float(np.median(_half_widths(c, body, near, t_max))) if near.size else hw
    span = int(min(max(round(2 * local), 3), len(body) - 1))
    u = _unit(body[-1] - body[-1 - span])
    tip = float(_exits(c, body[-1:], u[None], t_max)[0])
    at = body[-1] + tip * u
    if min(at[0], at[1], c.shape[0] - 1 - at[0], c.shape[1] - 1 - at[1]) < 1.0:
        reach = tip  # the stroke runs off the image: end at the border
    else:
        reach = min(tip - local, 3.0 * local + 2.0)  # to the cap centre along u (a blob at the end: bounded)
    if reach >= 0:
        steps = np.arange(1.0, reach, 1.0)
        new = np.concatenate((body, body[-1] + steps[:, None] * u, (body[-1] + reach * u)[None]))
    else:  # the cap centre lies before the kept skeleton's end: cut back along the path
        s = chord_length(body)
        keep = s <= s[-1] + reach
        if keep.sum() < 2:
            keep[:2] = True
        new = body[keep]
    old_end = chord_length(path)[-1]
    return new, float(chord_length(new)[-1] - old_end), local


def trace_image(image, px_to_m: float = 1.0, clamp=None, n_points: int = 101, threshold: float | None = None,
                smooth_px: float = 2.5, min_area_fraction: float = 0.05, method: str = "flatten",
                denoise_px: float = 1.0, background_px: float | None = None, return_info: bool = False):
    """Trace the single dark stroke in `image`; returns (n_points, 2) float64 points from the clamped end.

    Args:
        image: a file path, or an array (H, W) grey or (H, W, 3|4) colour.
        px_to_m: metres (or any unit) per pixel; the points are pixels times px_to_m.
        clamp: which end of the stroke is clamped: None for the top-most end (ties: the left-most), or a
            pixel (row, col): the end nearest to it.
        n_points: points in the returned polyline, uniform in chord length.
        threshold: grey level in [0, 1] below which a pixel is curve (on the denoised grey image); None for
            `method`'s.
        smooth_px: Gaussian smoothing along the traced path, in pixels (0: none).
        min_area_fraction: dark components smaller than this fraction of the largest are specks, ignored;
            larger ones count as further strokes, which are refused.
        method: the threshold without `threshold`: "flatten" (divide by the paper background, then Otsu),
            "sauvola" (local) or "otsu" (global); see the module's doc.
        denoise_px: Gaussian denoising before the threshold, in pixels (0: none).
        background_px: window of the paper background ("flatten") or of the local threshold ("sauvola"), in
            pixels; it must exceed about three stroke widths. None: a tenth of the shorter side, >= 31.
        return_info: also return a dict: traced_length_px (the traced centreline's length in pixels),
            traced_length (times px_to_m), n_points, stroke_width_px (median width across the stroke),
            threshold (the method used: flatten, sauvola, otsu or fixed), threshold_level (the level; for
            flatten relative to the paper, for sauvola its median), specks_ignored, end_extension_px
            (how far each end was moved beyond the skeleton's, clamp end first), px_to_m and image_shape.

    Raises ValueError for an unreadable file, an image too small to hold a stroke, an image with no curve
    (uniform, or no dark minority), several disconnected strokes, a closed stroke without free ends, or a
    stroke too short to trace.
    """
    from scipy.ndimage import binary_closing, gaussian_filter
    from scipy.ndimage import label as label_holes
    from skan.csr import skeleton_to_csgraph
    from skimage.measure import label
    from skimage.morphology import skeletonize

    if not (np.isfinite(px_to_m) and px_to_m > 0):
        raise ValueError(f"px_to_m must be a finite number > 0, got {px_to_m!r}")
    if n_points < 5:
        raise ValueError(f"n_points must be >= 5, got {n_points!r}")
    if threshold is None and method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if threshold is not None and not (np.isfinite(threshold) and 0 < threshold < 1):
        raise ValueError(f"threshold must be a grey level in (0, 1), got {threshold!r}")
    img = _grey(image)
    rows, cols = img.shape
    if min(rows, cols) < MIN_SIDE_PX:
        raise ValueError(f"image too small to hold a stroke: {rows} x {cols} px (each side needs at least "
                         f"{MIN_SIDE_PX} px, and the stroke a light margin around it)")
    if float(img.max() - img.min()) < 0.05:
        raise ValueError("image has no curve: its grey levels are uniform")
    g = gaussian_filter(img, denoise_px, mode="reflect") if denoise_px > 0 else img
    field, level, used = _field(g, method, threshold, background_px)
    c = field - level  # < 0 on the curve
    mask = c < 0
    dark = float(mask.mean())
    if dark > 0.5:
        raise ValueError(f"image has no dark curve on light paper: {dark:.0%} of it is below the threshold "
                         f"({used}); is it light ink on dark paper, or is `threshold` too high?")
    mask = binary_closing(mask, structure=np.ones((3, 3), bool), border_value=0)
    labels = label(mask, connectivity=2)
    areas = np.bincount(labels.ravel())[1:]
    if areas.size == 0 or areas.max() < 5:
        raise ValueError(f"image has no dark curve on light paper (no dark mark larger than a few pixels at "
                         f"the {used} threshold)")
    strokes = np.flatnonzero(areas >= min_area_fraction * areas.max()) + 1
    if strokes.size > 1:
        raise ValueError(f"image has {strokes.size} disconnected strokes; expected one (areas "
                         f"{sorted(areas[strokes - 1].tolist(), reverse=True)[:5]} px): crop the image to one "
                         f"stroke, join a broken stroke, or raise min_area_fraction ({min_area_fraction})")
    stroke = labels == strokes[0]
    paper, ink = float(np.median(field[~mask])), float(np.median(field[stroke]))
    if not ink < 0.85 * paper:
        raise ValueError(f"image has no dark curve on light paper: its darkest mark is only "
                         f"{1 - ink / paper:.0%} darker than the paper")
    hole = max(32, rows * cols // 1000)
    holes, _ = label_holes(~stroke)  # 4-connected background pieces; noise holes would make skeleton loops
    hole_areas = np.bincount(holes.ravel())
    edge = np.unique(np.concatenate((holes[0], holes[-1], holes[:, 0], holes[:, -1])))
    small = hole_areas <= hole
    small[0], small[edge] = False, False
    stroke = stroke | small[holes]
    skel = skeletonize(stroke)
    graph, coords = skeleton_to_csgraph(skel)
    rc = np.stack(coords, axis=1).astype(np.float64)  # (nodes, 2) row, col
    degree = np.diff(graph.indptr)
    ends = np.flatnonzero(degree == 1)
    if ends.size < 2:
        if rc.shape[0] <= 2:
            raise ValueError(f"the dark mark is a dot ({int(stroke.sum())} px), not a stroke")
        raise ValueError("the stroke has no free ends (a closed loop); cannot tell where the clamp is")
    far = dijkstra(graph, indices=ends[0])
    a = ends[np.argmax(np.where(np.isfinite(far[ends]), far[ends], -1))]
    dist, pred = dijkstra(graph, indices=a, return_predecessors=True)
    b = ends[np.argmax(np.where(np.isfinite(dist[ends]), dist[ends], -1))]
    path = [b]
    while path[-1] != a:
        path.append(pred[path[-1]])
    path = rc[np.array(path[::-1])]
    if clamp is None:
        start_first = (path[0, 0], path[0, 1]) <= (path[-1, 0], path[-1, 1])
    else:
        cl = np.asarray(clamp, dtype=np.float64)
        if cl.shape != (2,) or not np.isfinite(cl).all():
            raise ValueError(f"clamp must be None or a pixel (row, col), got {clamp!r}")
        start_first = np.linalg.norm(path[0] - cl) <= np.linalg.norm(path[-1] - cl)
    if not start_first:
        path = path[::-1]
    skeleton_px = float(chord_length(path)[-1])
    t_max = 0.5 * min(rows, cols)
    path = resample_uniform(path, max(int(np.ceil(skeleton_px)) + 1, 5))
    path = _smooth(path, smooth_px)
    stations = np.unique(np.linspace(0, len(path) - 1, min(len(path), 41)).round().astype(int))
    hw = float(np.median(_half_widths(c, path, stations, t_max)))
    if skeleton_px < max(4.0, 2.0 * hw):
        r, cc = np.nonzero(stroke)
        raise ValueError(f"the dark mark is too short to trace: it covers {int(stroke.sum())} px in a "
                         f"{np.ptp(r) + 1} x {np.ptp(cc) + 1} px box, so its centreline ({skeleton_px:.1f} px) is "
                         f"no longer than the stroke is wide ({2 * hw:.1f} px); a stroke must be several widths "
                         f"long")
    path, ext_end, _ = _rebuild_end(c, path, hw, t_max)
    path, ext_start, _ = _rebuild_end(c, path[::-1], hw, t_max)
    path = path[::-1]
    length_px = float(chord_length(path)[-1])
    xy = np.column_stack((path[:, 1], -path[:, 0])) * px_to_m
    points = resample_uniform(xy, n_points)
    if not return_info:
        return points
    info = {
        "traced_length_px": length_px,
        "traced_length": length_px * float(px_to_m),
        "n_points": int(n_points),
        "stroke_width_px": 2.0 * hw,
        "threshold": used,
        "threshold_level": float(np.median(level)),
        "specks_ignored": int(areas.size - 1),
        "end_extension_px": [ext_start, ext_end],
        "px_to_m": float(px_to_m),
        "image_shape": [int(rows), int(cols)],
    }
    return points, info


def render_stroke(points, shape=(800, 800), width_px: float = 7.0, margin_px: float = 60.0, camera: bool = True,
                  blur_px: float = 1.0, light=(0.55, 1.0), vignette: float = 0.3, noise: float = 0.04,
                  jpeg_quality: int | None = 70, specks: int = 0, spur_px: float = 0.0, seed: int = 0):
    """Draw a curve as a dark pen stroke on paper, optionally as a phone camera would see it (tests, demos).

    Args:
        points: (m, 2) x, y (y up) of the curve's centreline, ordered from the clamped end, in any units; it
            is scaled to fit `shape` less `margin_px` on each side (aspect kept). Give it densely sampled: the
            stroke follows the polyline through these points.
        shape: (rows, cols) of the page.
        width_px: stroke width; the ends are round, as a pen leaves them. Edges are anti-aliased.
        camera: add the camera effects below; False gives the clean grey drawing (uint8 (H, W)).
        blur_px: Gaussian blur (focus, motion), in pixels.
        light: brightness (min, max) of a linear illumination gradient across the page, in a random direction.
        vignette: relative darkening of the corners.
        noise: standard deviation of Gaussian sensor noise, in [0, 1] grey.
        jpeg_quality: JPEG compression quality (1-95), or None for none.
        specks: small ink specks (1-2 px discs) scattered away from the stroke.
        spur_px: length of a small bump sticking out of the stroke at mid-length (0: none).
        seed: seed of the random direction, noise and specks.

    Returns (image, curve): the image, uint8 (H, W, 3) colour with `camera` or (H, W) grey without, and the
    drawn centreline as (m', 2) points in pixels in `trace_image`'s frame (x = column, y = -row), so that
    ``trace_image(image)`` should match ``curve`` with px_to_m = 1.
    """
    from scipy.ndimage import distance_transform_edt, gaussian_filter
    from scipy.spatial import cKDTree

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
    # The exact distance to the samples only near the stroke: a coarse distance transform picks the band.
    grid = np.ones((rows, cols), dtype=bool)
    idx = np.round(samples).astype(int)
    ok = (idx[:, 0] >= 0) & (idx[:, 0] < rows) & (idx[:, 1] >= 0) & (idx[:, 1] < cols)
    grid[idx[ok, 0], idx[ok, 1]] = False
    band = np.argwhere(distance_transform_edt(grid) < half + 2.5)
    dist, _ = cKDTree(samples).query(band.astype(np.float64))
    coverage = np.zeros((rows, cols))
    coverage[band[:, 0], band[:, 1]] = np.clip(half + 0.5 - dist, 0.0, 1.0)
    paper, pen = 0.92, 0.12
    grey = paper - (paper - pen) * coverage
    truth = np.stack((dense[:, 1], -dense[:, 0]), axis=1)
    if not camera:
        return np.round(255 * grey).astype(np.uint8), truth
    if blur_px > 0:
        grey = gaussian_filter(grey, blur_px)
    rr, cc = np.mgrid[0:rows, 0:cols].astype(np.float64)
    u, v = (rr - 0.5 * rows) / rows, (cc - 0.5 * cols) / cols
    angle = rng.uniform(0.0, 2 * np.pi)
    ramp = np.cos(angle) * u + np.sin(angle) * v
    ramp = (ramp - ramp.min()) / max(np.ptp(ramp), 1e-12)
    illum = (light[0] + (light[1] - light[0]) * ramp) * (1.0 - vignette * 2.0 * (u**2 + v**2))
    tint = np.array((1.0, 0.96, 0.88))  # warm indoor light
    rgb = grey[..., None] * illum[..., None] * tint + rng.normal(0.0, noise, (rows, cols, 3))
    img = np.round(255 * np.clip(rgb, 0.0, 1.0)).astype(np.uint8)
    if jpeg_quality is not None:
        import io as _io

        from PIL import Image

        buf = _io.BytesIO()
        Image.fromarray(img).save(buf, format="JPEG", quality=int(jpeg_quality))
        img = np.asarray(Image.open(_io.BytesIO(buf.getvalue())).convert("RGB"))
    return img, truth

