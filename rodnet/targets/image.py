"""A photo or scan of one dark stroke on light paper -> an ordered polyline from the clamped end.

Pipeline: grey levels, Otsu threshold (dark = curve), connected components (one stroke expected; specks
under `min_area_fraction` of the largest are ignored), skeletonise (scikit-image), the skeleton's pixel graph
(skan), and its longest geodesic path between two free ends (spurs that skeletonisation leaves at thick ends
or bumps are dropped that way). The path is smoothed along its length by a Gaussian of `smooth_px` pixels
(it removes the one-pixel staircase), resampled uniformly in chord length and scaled by `px_to_m`, with
x to the right and y up (image rows grow downwards).

Limitations: a stroke that crosses itself (a loop, the cross pattern) has no unique order at the crossing,
and a closed stroke has no free end; both are refused or traced along the longest path only. The skeleton
stops about half a line width short of each end of the stroke.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.sparse.csgraph import dijkstra

from .geometry import chord_length, resample_uniform


def _grey(image) -> np.ndarray:
    from skimage import io
    from skimage.color import rgb2gray
    from skimage.util import img_as_float

    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__"):
        try:
            image = io.imread(image)
        except Exception as exc:  # skimage raises many kinds for missing or damaged files
            raise ValueError(f"cannot read image {str(image)!r}: {exc}") from None
    img = img_as_float(np.asarray(image))
    if img.ndim == 3:
        img = rgb2gray(img[..., :3]) if img.shape[-1] >= 3 else img[..., 0]
    if img.ndim != 2:
        raise ValueError(f"image must be 2-D grey or RGB(A), got shape {np.asarray(image).shape}")
    return img


def trace_image(image, px_to_m: float = 1.0, clamp=None, n_points: int = 101, threshold: float | None = None,
                smooth_px: float = 1.5, min_area_fraction: float = 0.05) -> np.ndarray:
    """Trace the single dark stroke in `image`; returns (n_points, 2) float64 points from the clamped end.

    Args:
        image: a file path, or an array (H, W) grey or (H, W, 3|4) colour.
        px_to_m: metres per pixel.
        clamp: which end of the stroke is clamped: None for the top-most end (ties: the left-most), or a
            pixel (row, col): the end nearest to it.
        n_points: points in the returned polyline, uniform in chord length.
        threshold: grey level below which a pixel is curve; None for Otsu's.
        smooth_px: Gaussian smoothing along the traced path, in pixels (0: none).
        min_area_fraction: dark components smaller than this fraction of the largest are specks, ignored.

    Raises ValueError for an unreadable file, an image with no curve (uniform, or no dark minority), several
    disconnected strokes, or a closed stroke without free ends.
    """
    from skan.csr import skeleton_to_csgraph
    from skimage.filters import threshold_otsu
    from skimage.measure import label
    from skimage.morphology import skeletonize

    if not px_to_m > 0:
        raise ValueError(f"px_to_m must be > 0, got {px_to_m!r}")
    if n_points < 5:
        raise ValueError(f"n_points must be >= 5, got {n_points!r}")
    img = _grey(image)
    if float(img.max() - img.min()) < 0.05:
        raise ValueError("image has no curve: its grey levels are uniform")
    level = threshold_otsu(img) if threshold is None else float(threshold)
    mask = img < level
    dark = float(mask.mean())
    if mask.sum() < 5 or dark > 0.5:
        raise ValueError(f"image has no dark curve on light paper (dark fraction {dark:.2f})")
    labels = label(mask, connectivity=2)
    areas = np.bincount(labels.ravel())[1:]
    strokes = np.flatnonzero(areas >= min_area_fraction * areas.max()) + 1
    if strokes.size > 1:
        raise ValueError(f"image has {strokes.size} disconnected strokes; expected one (areas "
                         f"{sorted(areas[strokes - 1].tolist(), reverse=True)[:5]} px)")
    skel = skeletonize(labels == strokes[0])
    graph, coords = skeleton_to_csgraph(skel)
    rc = np.stack(coords, axis=1).astype(np.float64)  # (nodes, 2) row, col
    degree = np.diff(graph.indptr)
    ends = np.flatnonzero(degree == 1)
    if ends.size < 2:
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
        c = np.asarray(clamp, dtype=np.float64)
        start_first = np.linalg.norm(path[0] - c) <= np.linalg.norm(path[-1] - c)
    if not start_first:
        path = path[::-1]
    if smooth_px > 0:
        path = gaussian_filter1d(path, smooth_px, axis=0, mode="nearest")
    xy = np.column_stack((path[:, 1], -path[:, 0])) * px_to_m
    return resample_uniform(xy, n_points)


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

