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

from .geometry import resample_uniform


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
