"""A photo or scan of one dark stroke on light paper -> an ordered polyline from the clamped end.

Pipeline (`trace_image`), built for what a phone camera gives (blur, lighting that varies across the page,
sensor noise, JPEG), at any size up to a phone's 36 megapixels:

1. Grey levels. A large image is first averaged down by an integer `work_scale` f to about a megapixel, so that
   the stroke is a few pixels wide there (f = 1, the image itself, up to about 1.2 megapixels): steps 2-4 run
   on that working image, which is where the time and memory of a full-size photo went; step 5 goes back to
   full resolution near the stroke only. A light Gaussian (`denoise_px`, 1 px of the image) removes sensor
   noise and JPEG blocks.
2. Threshold, by `method`: "flatten" (default) divides the image by its paper background, a grey closing
   of `background_px` (wider than the stroke, so the stroke is not in it) smoothed, which removes uneven
   lighting, vignetting and colour casts, then takes Otsu's level on the flattened image; "sauvola" is a
   local (adaptive) threshold; "otsu" one global Otsu level, as a flat scan needs. `threshold=` fixes the
   grey level instead (curve = pixels darker than it, on the denoised grey image).
3. Clean-up of the dark mask: a closing by a 3x3 square, holes inside the stroke filled (a hole would make a
   loop in the skeleton), then connected components: those under `min_area_fraction` of the largest's area
   are specks (ignored). Of several larger ones (a ruler, a stand, a coin in view) the stroke is the one
   nearest to `clamp`, else the only one whose longest skeleton path leaves a fixture (step 4's test, on each
   in its own box); the others are named in the report (`objects_ignored`), and without a fixture or a
   clamp they are refused, named.
4. Skeleton (scikit-image) and its 8-connected pixel graph; the longest geodesic path between two free ends
   is kept, which prunes the spurs that bumps and noise leave. A clamp's fixture in view (a dark block at
   one end, much wider than the stroke) is what survives an opening of the mask by a disc of twice the
   stroke's half-width; its end of the stroke is the clamped one.
5. At full resolution: the path is resampled at 1 px and moved onto the centre between the
   stroke's two edges (threshold crossings along the normal, twice), then smoothed along its length by a
   Gaussian of `smooth_px` (it removes the pixel staircase; the ends are padded by point reflection so they do
   not shrink). A free end is rebuilt: its last 1.5 half-widths are dropped (thinning is unreliable there),
   then it is extended along the end tangent to where the image crosses the threshold (the tip of the
   stroke): a rod cut flat ends there; a pen's round cap (told by two rays beside the centre one,
   `_cap_is_round`, or `ends=`) ends the local half-width before it, at the cap's centre. Either way the
   traced length is the drawn centreline's. An end in a fixture is cut where the rod
   leaves it instead: the centreline, extended from outside the fixture, meets the fixture's face, found by
   two rays that run alongside the stroke, just outside its edges, until they reach the dark block.
6. Uniform resampling in chord length, x to the right and y up (image rows grow downwards), times `px_to_m`.

Limitations: a stroke that crosses or touches itself (a loop, the cross pattern, letter_a) has no unique
order at the crossing, and a closed stroke has no free end; both are refused or traced along the longest
path only. Strokes wider than about a third of `background_px` need a larger `background_px`. A fixture must
be at least about four stroke widths across to be told from the stroke.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import chord_length, resample_uniform
from .pixels import _grey, _grey_u8, _pixels_of
from .render import fixture_corners, inside_polygon, render_stroke  # noqa: F401 - their home before render.py

METHODS = ("flatten", "sauvola", "otsu")
ENDS = ("auto", "flat", "round")
MIN_SIDE_PX = 16  # an image smaller than this on a side cannot hold a stroke with two free ends
WORK_PIXELS = 1.2e6  # steps 2-4 run on about this many pixels (the image averaged down by an integer factor)
MIN_WORK_WIDTH_PX = 3.0  # ... unless the stroke is thinner than this there: then on a finer working image
PROGRESS_PIXELS = 4e6  # progress=None shows a bar for images larger than this


def _odd(n: float) -> int:
    n = int(round(n))
    return n + 1 - n % 2


def _smooth_background(closed: np.ndarray, sigma: float) -> np.ndarray:
    """A Gaussian of `sigma` px of a smooth image, computed on a grid decimated by ~sigma / 3 and interpolated
    back: the background varies on the scale of its window, and a full-size Gaussian that wide was most of the
    tracing time."""
    from scipy.ndimage import gaussian_filter, map_coordinates

    d = max(1, int(sigma / 3))
    if d == 1:
        return gaussian_filter(closed, sigma, mode="reflect")
    small = gaussian_filter(closed[::d, ::d], sigma / d, mode="reflect")
    rows, cols = closed.shape
    out = np.empty_like(closed)
    cc = np.arange(cols) / d
    for r0 in range(0, rows, 256):  # in strips: the coordinate arrays stay small
        rr = np.arange(r0, min(r0 + 256, rows)) / d
        q = np.meshgrid(rr, cc, indexing="ij")
        out[r0:r0 + len(rr)] = map_coordinates(small, q, order=1, mode="nearest")
    return out


def _field(g: np.ndarray, method: str, threshold, background_px):
    """(field, level, name, background): the curve is where field < level (level a number or a per-pixel
    array); field = g / background for "flatten" (background None otherwise)."""
    from scipy.ndimage import maximum_filter, minimum_filter
    from skimage.filters import threshold_otsu, threshold_sauvola

    if threshold is not None:
        return g, float(threshold), "fixed", None
    if method == "otsu":
        return g, float(threshold_otsu(g)), "otsu", None
    size = _odd(background_px if background_px is not None else max(31, min(g.shape) / 10))
    if method == "sauvola":
        level = threshold_sauvola(g, window_size=min(size, _odd(min(g.shape) - 2)), k=0.2)
        return g, level, "sauvola", None
    # Paper background: a grey closing (max then min filter) removes every dark mark narrower than `size`.
    background = minimum_filter(maximum_filter(g, size=size, mode="reflect"), size=size, mode="reflect")
    background = np.maximum(_smooth_background(background, size / 4.0), 1e-3)
    flat = g / background
    return flat, float(threshold_otsu(flat)), "flatten", background


class _Field:
    """c(q) < 0 on the curve, at (row, col) positions q (2, k) of the full-resolution image, bilinear; outside
    the image counts as paper (c > 0).

    f = 1: c is the working image's own field - level. f > 1: c = grey / background - level at full
    resolution (grey uint8 or float), the background and a per-pixel level taken from the working image
    (pixel (i, j) there is the mean of rows i f .. i f + f - 1 and columns j f .. j f + f - 1)."""

    def __init__(self, shape, c=None, grey=None, f: int = 1, background=None, level=0.0):
        self.shape, self.c, self.grey, self.f = tuple(shape), c, grey, f
        self.background, self.level = background, level
        self.unit = 1.0 / 255.0 if grey is not None and grey.dtype == np.uint8 else 1.0

    def _coarse(self, a: np.ndarray, q: np.ndarray) -> np.ndarray:
        from scipy.ndimage import map_coordinates

        return map_coordinates(a, (q - 0.5 * (self.f - 1)) / self.f, order=1, mode="nearest")

    def _grey(self, q: np.ndarray) -> np.ndarray:
        from scipy.ndimage import map_coordinates

        v = map_coordinates(self.grey, q, output=np.float64, order=1, mode="constant", cval=np.nan)
        return v * self.unit

    def __call__(self, q: np.ndarray) -> np.ndarray:
        from scipy.ndimage import map_coordinates

        if self.c is not None:
            return map_coordinates(self.c, q, order=1, mode="constant", cval=1.0)
        return self.along(q.T[:, None, :], np.zeros((q.shape[1], 2)), np.zeros(1))[:, 0]

    def along(self, p: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        """c at p[i] + t[j] d[i], (k, nt). The background and level are taken once per ray, at p[i]: they vary
        on the scale of the background window, far wider than a ray across the stroke."""
        from scipy.ndimage import map_coordinates

        q = (p.reshape(-1, 1, 2) + t[None, :, None] * d[:, None, :]).reshape(-1, 2).T
        if self.c is not None:
            return map_coordinates(self.c, q, order=1, mode="constant", cval=1.0).reshape(len(d), len(t))
        v = self._grey(q).reshape(len(d), len(t))
        at = p.reshape(-1, 2).T
        if self.background is not None:
            v /= self._coarse(self.background, at)[:, None]
        v -= self._coarse(self.level, at)[:, None] if isinstance(self.level, np.ndarray) else self.level
        return np.where(np.isnan(v), 1.0, v)


def _exits(c, p: np.ndarray, d: np.ndarray, t_max: float, step: float = 0.25, t_min: float = 0.0) -> np.ndarray:
    """Distance along each ray p[i] + t d[i] (row, col; unit d), t from t_min, at which c (a `_Field`, or a
    function of q (2, k)) first rises through 0, (k,). Linear between samples; t_max where the ray never
    leaves. Outside the image counts as paper, so a ray leaves there at the latest."""
    t = np.arange(t_min, t_max + step, step)
    if isinstance(c, _Field):
        v = c.along(p, d, t)
    else:
        q = p[:, None, :] + t[None, :, None] * d[:, None, :]  # (k, nt, 2)
        v = c(q.reshape(-1, 2).T).reshape(len(p), len(t))
    out = v >= 0
    first = np.where(out.any(axis=1), out.argmax(axis=1), len(t) - 1)
    i0 = np.maximum(first - 1, 0)
    v0, v1 = v[np.arange(len(p)), i0], v[np.arange(len(p)), first]
    frac = np.where((first > 0) & (v1 > v0), -v0 / np.where(v1 > v0, v1 - v0, 1.0), 0.0)
    res = t[i0] + step * np.clip(frac, 0.0, 1.0)
    return np.where(out.any(axis=1), res, t_max)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _normals(path: np.ndarray, idx: np.ndarray, k: int = 2) -> np.ndarray:
    lo, hi = np.clip(idx - k, 0, len(path) - 1), np.clip(idx + k, 0, len(path) - 1)
    tangent = _unit(path[hi] - path[lo])
    return np.stack((-tangent[:, 1], tangent[:, 0]), axis=1)


def _half_widths(c, path: np.ndarray, idx: np.ndarray, t_max: float) -> np.ndarray:
    """Half the width across the stroke at path[idx] (path at 1 px spacing), from the two edge crossings."""
    normal = _normals(path, idx)
    p = path[idx]
    return 0.5 * (_exits(c, p, normal, t_max) + _exits(c, p, -normal, t_max))


def _smooth(path: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along a polyline, the ends padded by point reflection so they stay put."""
    from scipy.ndimage import gaussian_filter1d

    if sigma <= 0 or len(path) < 3:
        return path
    k = min(len(path) - 1, int(4 * sigma) + 1)
    head = 2 * path[0] - path[1:k + 1][::-1]
    tail = 2 * path[-1] - path[-k - 1:-1][::-1]
    out = gaussian_filter1d(np.concatenate((head, path, tail)), sigma, axis=0, mode="nearest")
    return out[k:k + len(path)]


def _at_1px(path: np.ndarray) -> np.ndarray:
    return resample_uniform(path, max(int(np.ceil(chord_length(path)[-1])) + 1, 5))


def _centre(c, path: np.ndarray, hw: float, f: int, passes: int = 2) -> np.ndarray:
    """Move a path (1 px spacing) found on a working image f times coarser onto the midpoint between the
    stroke's two edges along the normal, at full resolution; each move is bounded by f + 1 px, the skeleton's
    own uncertainty, so that a ray that runs along the stroke (a bend, a fixture) cannot drag it off."""
    from scipy.ndimage import gaussian_filter1d

    t_max = 2.0 * hw + 2.0 * f + 4.0
    t_min = max(0.0, hw - 1.5 * f - 3.0)  # a solid stroke: no edge this close to its centre
    path = _smooth(path, 2.0 * f)  # the working image's pixel staircase first: its steps are f px
    stride = 2 if hw > 4 else 1  # rays at every other point: the shifts are smoothed over 4 px below
    for _ in range(passes):
        idx = np.arange(0, len(path), stride)
        if idx[-1] != len(path) - 1:
            idx = np.append(idx, len(path) - 1)
        normal = _normals(path, idx, k=max(2, f))
        right = _exits(c, path[idx], normal, t_max, step=0.5, t_min=t_min)
        shift = np.clip(0.5 * (right - _exits(c, path[idx], -normal, t_max, step=0.5, t_min=t_min)), -f - 1.0,
                        f + 1.0)
        # The edges' noise varies from pixel to pixel along the path, the centre on the stroke's own scale:
        # a 4 px Gaussian on the shifts drops the first (measured on the existing photos at work_scale 2-4).
        shift = np.interp(np.arange(len(path)), idx, gaussian_filter1d(shift, 4.0 / stride, mode="nearest"))
        path = _at_1px(path + shift[:, None] * _normals(path, np.arange(len(path)), k=max(2, f)))
    return path


CAP_OFFSET = 0.7  # the cap's shape is read by rays along the end tangent at +-0.7 half-widths off the centreline


def _cap_is_round(c, end: np.ndarray, u: np.ndarray, tip: float, local: float, t_max: float) -> bool:
    """Whether the stroke's end beyond `end` (along unit u, its tip `tip` px on) is a pen's round cap rather
    than a rod's flat face. Two rays parallel to u at +-CAP_OFFSET local half-widths from the centreline leave
    a round cap sqrt(1 - CAP_OFFSET^2) local from its centre, (1 - 0.714) local = 0.29 local before the
    centre ray does; at a flat face all three leave together, less the corners that blur rounds off. Round
    when the shortfall is over 0.75 of the round cap's: on rendered photos (blur 1 px, denoise 1 px) round
    caps give 1.0-1.3 of it at every width, flat faces 0.0-0.4 from 9 px across but 0.6-0.9 at 6 px, where
    the blurred corners are most of the cap: there `ends="flat"` says what the cap is."""
    n = np.array((-u[1], u[0]))
    starts = np.stack((end + CAP_OFFSET * local * n, end - CAP_OFFSET * local * n))
    side = _exits(c, starts, np.stack((u, u)), t_max)
    round_sag = (1.0 - math.sqrt(1.0 - CAP_OFFSET**2)) * local
    return bool(tip - float(np.mean(side)) > 0.75 * round_sag)


def _rebuild_end(c, path: np.ndarray, hw: float, t_max: float, ends: str = "auto") -> tuple[np.ndarray, float, str]:
    """Rebuild the end at path[-1] (1 px spacing): drop the last 1.5 half-widths, go along the end tangent to
    the stroke's tip, and there end a flat-cut rod; a round pen cap's end is its centre, the local half-width
    back (`_cap_is_round`, or `ends` "flat" | "round" when known). Returns (path, extension beyond the
    skeleton end, the cap: "flat" | "round" | "border")."""
    n = len(path)
    cut = int(min(round(1.5 * hw), max(n // 4, 0)))  # a flat end's skeleton turns into a corner from hw before it
    body = path[:n - cut] if cut > 0 else path
    near = np.arange(max(len(body) - 1 - int(round(4 * hw)), 0), max(len(body) - 1 - int(round(hw)), 1))
    local = float(np.median(_half_widths(c, body, near, t_max))) if near.size else hw
    span = int(min(max(round(2 * local), 3), len(body) - 1))
    u = _unit(body[-1] - body[-1 - span])
    tip = float(_exits(c, body[-1:], u[None], t_max)[0])
    at = body[-1] + tip * u
    if min(at[0], at[1], c.shape[0] - 1 - at[0], c.shape[1] - 1 - at[1]) < 1.0:
        reach, cap = tip, "border"  # the stroke runs off the image: end at the border
    elif ends == "round" or (ends == "auto" and _cap_is_round(c, body[-1], u, tip, local, t_max)):
        reach, cap = min(tip - local, 3.0 * local + 2.0), "round"  # to the cap centre (a blob at the end: bounded)
    else:
        reach, cap = min(tip, 4.0 * local + 2.0), "flat"  # to the face, where a rod cut square ends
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
    return new, float(chord_length(new)[-1] - old_end), cap


def _pixel_graph(skel: np.ndarray):
    """(graph, coords): the skeleton's pixels (n, 2) row, col and their 8-neighbour graph (n, n) weighted by
    the distance between pixel centres (1 or sqrt 2)."""
    from scipy.sparse import coo_matrix

    coords = np.argwhere(skel)
    index = np.full((skel.shape[0] + 2, skel.shape[1] + 2), -1, dtype=np.int64)
    index[coords[:, 0] + 1, coords[:, 1] + 1] = np.arange(len(coords))
    i, j, w = [], [], []
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):  # each pair once; the transpose adds the other way
        nb = index[coords[:, 0] + 1 + dr, coords[:, 1] + 1 + dc]
        ok = nb >= 0
        i.append(np.flatnonzero(ok))
        j.append(nb[ok])
        w.append(np.full(int(ok.sum()), math.hypot(dr, dc)))
    i, j, w = np.concatenate(i), np.concatenate(j), np.concatenate(w)
    graph = coo_matrix((w, (i, j)), shape=(len(coords), len(coords))).tocsr()
    return (graph + graph.T).tocsr(), coords.astype(np.float64)


def _block_mean(g: np.ndarray, f: int) -> np.ndarray:
    """The image averaged over f x f blocks (a last partial row or column of blocks is dropped)."""
    rows, cols = (g.shape[0] // f) * f, (g.shape[1] // f) * f
    out = np.empty((rows // f, cols // f))
    for r0 in range(0, rows, 64 * f):  # in strips: no full-size float64 copy
        part = g[r0:min(r0 + 64 * f, rows), :cols].astype(np.float64)
        out[r0 // f:r0 // f + part.shape[0] // f] = part.reshape(part.shape[0] // f, f, cols // f, f).mean(axis=(1, 3))
    return out


def _fixture(stroke: np.ndarray, path_rc: np.ndarray, hw: float):
    """Which end of path_rc (working pixels, ordered) lies in a fixture: (start, end) flags and the number of
    path pixels from each end to where the path leaves it. The fixture is what an opening by a disc of radius
    max(2 hw, hw + 2) leaves of the stroke (the stroke itself is removed), at least 4 hw across both ways."""
    from scipy.ndimage import distance_transform_edt

    radius = max(2.0 * hw, hw + 2.0)
    half = int(max(40.0 * hw, 0.2 * max(stroke.shape)))  # a window around each end holds its fixture
    ii = np.round(path_rc).astype(int)
    counts = []
    for seq in (ii, ii[::-1]):
        r0, c0 = np.maximum(seq[0] - half, 0)
        r1, c1 = np.minimum(seq[0] + half + 1, stroke.shape)
        inside = distance_transform_edt(np.pad(stroke[r0:r1, c0:c1], 1)) > radius
        if not inside.any():
            counts.append(0)
            continue
        opened = (distance_transform_edt(~inside) <= radius)[1:-1, 1:-1]  # the dilation completing the opening
        within = (seq[:, 0] >= r0) & (seq[:, 0] < r1) & (seq[:, 1] >= c0) & (seq[:, 1] < c1)
        on = np.zeros(len(seq), dtype=bool)
        on[within] = opened[seq[within, 0] - r0, seq[within, 1] - c0]
        # The skeleton's branch into a corner of the block ends within ~radius of the corner, which the opening
        # rounds off: the end is in the fixture when the path enters the opened block within 2 radius + 2.
        start = int(np.argmax(on))
        if not on[start] or start > 2 * radius + 2 or on[start:].all():
            counts.append(0)
            continue
        counts.append(start + int(np.argmin(on[start:])))
    return (counts[0] > 0, counts[1] > 0), tuple(counts)


def _quadratic(seg: np.ndarray, deg: int = 2):
    """(row, col) coefficients (deg + 1, 2), highest power first, of a polynomial in arc length from seg[0]
    through the points seg (k, 2) (a line for fewer than 9), and its unit tangent at seg[0] pointing backwards
    (away from seg[1:])."""
    coef = np.polyfit(chord_length(seg), seg, deg if len(seg) >= 9 else 1)
    return coef, -_unit(coef[-2])


def _along(coef: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.stack((np.polyval(coef[:, 0], s), np.polyval(coef[:, 1], s)), axis=1)


def _clamp_at_fixture(c, path: np.ndarray, k_out: int, hw: float, reach: float):
    """The rod from where it leaves a fixture (docs/calibration.md §6): path (1 px, from the fixture end) is
    outside it from index k_out on, beyond the junction where the skeleton bends towards the block's medial
    axis. The face: two rays parallel to the tangent at k_out, at hw + margin either side of the centreline,
    run towards the fixture until they reach ink; the face is the line through those two points. The rod
    near the face: the centred path from hw + 2 px off the face on (the centring holds it there), over 6
    half-widths, fitted by a quadratic in arc length, so that a rod that curves at the clamp keeps its
    curvature, and continued back to the face. (A straight extension along the tangent at k_out, 2 hw + 2 px
    further out, was 8 degrees off at a 12 px stroke's clamp on a curved rod, and its end 2 px off.)
    Returns (head (h, 2): the rod from the clamp to the fit's first point at 1 px, the clamp first; the
    index of that point in path) or None."""
    m = int(min(len(path) - 1 - k_out, max(round(6 * hw), 24)))
    coef, u = _quadratic(path[k_out:k_out + m + 1])
    n = np.array((-u[1], u[0]))
    off = hw + max(2.0, 0.5 * hw)
    origin = _along(coef, np.zeros(1))[0]
    starts = np.stack((origin + off * n, origin - off * n))
    dark = _exits(lambda q: -c(q), starts, np.stack((u, u)), reach)  # first crossing into ink
    if not (dark < reach).all():
        return None
    p1, p2 = starts[0] + dark[0] * u, starts[1] + dark[1] * u
    face = _unit(p2 - p1)
    if abs(float(face @ u)) > 0.5:
        return None  # no face across the rod there

    v = np.array((-face[1], face[0]))
    v = -v if v @ u > 0 else v  # the face's normal on the rod's side (u points into the fixture)

    def beyond(q):  # distance of points q (k, 2) from the face, positive on the rod's side
        return (q - p1) @ v

    d = beyond(path)
    first = int(np.argmax((d >= 1.5 * hw + 2.0) & (np.arange(len(path)) >= np.argmax(d > 0))))
    if first >= len(path) - 4:
        return None
    coef, _ = _quadratic(path[first:first + m + 1])  # a cubic: 5-8 degrees off at 6-9 px, the noise amplified
    along = np.linspace(0.0, -float(d[first]) - 2.0 * hw - 2.0, 4 * int(d[first] + 2.0 * hw + 2.0) + 8)
    side = beyond(_along(coef, along))
    cross = np.flatnonzero((side[1:] <= 0) & (side[:-1] > 0))
    if cross.size == 0:
        return None
    i = int(cross[0])
    s_face = along[i] + (along[i + 1] - along[i]) * side[i] / (side[i] - side[i + 1])
    return _along(coef, np.append(np.arange(s_face, 0.0, 1.0), 0.0)), first


def _check_args(px_to_m, n_points, threshold, method, work_scale, clamp):
    """ValueError for a bad argument of `trace_image`; the clamp pixel as a (2,) array, or None."""
    if isinstance(px_to_m, str) or not (np.isfinite(px_to_m) and px_to_m > 0):
        raise ValueError(f"px_to_m must be a finite number > 0 or 'auto' (with a marker), got {px_to_m!r}")
    if n_points < 5:
        raise ValueError(f"n_points must be >= 5, got {n_points!r}")
    if threshold is None and method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if threshold is not None and not (np.isfinite(threshold) and 0 < threshold < 1):
        raise ValueError(f"threshold must be a grey level in (0, 1), got {threshold!r}")
    if work_scale is not None and (isinstance(work_scale, bool) or not isinstance(work_scale, (int, np.integer))
                                   or work_scale < 1):
        raise ValueError(f"work_scale must be None or an integer >= 1, got {work_scale!r}")
    if clamp is None:
        return None
    cl = np.asarray(clamp, dtype=np.float64)
    if cl.shape != (2,) or not np.isfinite(cl).all():
        raise ValueError(f"clamp must be None or a pixel (row, col), got {clamp!r}")
    return cl


def _rectified(image, marker, clamp):
    """(the photo rectified onto the rod's plane (uint8 grey), px_to_m, the clamp pixel there or None, the
    marker's report) for px_to_m="auto" (rodnet.targets.marker)."""
    from .marker import check_marker, rectify

    marker = check_marker(marker)
    grey = _grey_u8(image)
    if grey is None:
        grey = np.round(255.0 * _grey(image)).astype(np.uint8)
    flat, px_to_m, report = rectify(grey, marker)
    if clamp is not None:
        q = np.asarray(report["homography"]) @ np.array((clamp[1], clamp[0], 1.0))
        clamp = np.array((q[1] / q[2], q[0] / q[2]))
    return flat, px_to_m, clamp, report


def _read_grey(image):
    """(grey (H, W), unit): uint8 (unit 1/255) for a large 8-bit image, else float; checks its size and contrast."""
    pixels = _pixels_of(image)
    img = _grey_u8(image) if pixels > WORK_PIXELS else None
    if img is None:
        img = _grey(image, np.float32 if pixels > WORK_PIXELS else np.float64)
    unit = 1.0 / 255.0 if img.dtype == np.uint8 else 1.0
    rows, cols = img.shape
    if min(rows, cols) < MIN_SIDE_PX:
        raise ValueError(f"image too small to hold a stroke: {rows} x {cols} px (each side needs at least "
                         f"{MIN_SIDE_PX} px, and the stroke a light margin around it)")
    if float(img.max() - img.min()) * unit < 0.05:
        raise ValueError("image has no curve: its grey levels are uniform")
    return img, unit


def _reduced(img: np.ndarray, unit: float, f: int, denoise_px: float) -> np.ndarray:
    """Step 1: the grey image averaged over f x f blocks (float, [0, 1]) and denoised."""
    from scipy.ndimage import gaussian_filter

    rows, cols = img.shape
    if f == 1:
        g = img * unit if unit != 1.0 else img
    elif img.dtype == np.uint8:  # Pillow's box reduction, in C; the same blocks as _block_mean
        from PIL import Image

        g = np.asarray(Image.fromarray(img).reduce(f), dtype=np.float64)[:rows // f, :cols // f] * unit
    else:
        g = _block_mean(img, f)
    blur = denoise_px / f
    return gaussian_filter(g, blur, mode="reflect") if blur >= 0.25 else g


def _dark_mask(g: np.ndarray, method: str, threshold, background_px):
    """Step 2 and the closing of step 3: (field, level, method used, background, mask of the dark pixels)."""
    from scipy.ndimage import binary_closing

    field, level, used, background = _field(g, method, threshold, background_px)
    mask = field < level
    dark = float(mask.mean())
    if dark > 0.5:
        raise ValueError(f"image has no dark curve on light paper: {dark:.0%} of it is below the threshold "
                         f"({used}); is it light ink on dark paper, or is `threshold` too high?")
    mask = binary_closing(mask, structure=np.ones((3, 3), bool), border_value=0)
    return field, level, used, background, mask


def _the_stroke(mask: np.ndarray, field: np.ndarray, used: str, min_area_fraction: float, f: int, clamp=None):
    """Step 3: (the stroke's mask, number of specks ignored, the other dark objects ignored) from the connected
    dark components. Of several comparable ones (a ruler, a stand, clutter in view) the stroke is the one at
    `clamp` (a full-resolution pixel), else the only one that leaves a fixture (`_candidates`)."""
    from skimage.measure import label

    labels = label(mask, connectivity=2)
    areas = np.bincount(labels.ravel())[1:]
    if areas.size == 0 or areas.max() < 5:
        raise ValueError(f"image has no dark curve on light paper (no dark mark larger than a few pixels at "
                         f"the {used} threshold)")
    strokes = np.flatnonzero(areas >= min_area_fraction * areas.max()) + 1
    others = []
    if strokes.size > 1:
        found = _candidates(labels, strokes, f)
        if clamp is not None:
            near = [float(np.min(np.linalg.norm(np.argwhere(labels == k) * f + 0.5 * (f - 1) - clamp, axis=1)))
                    for k in strokes]
            pick = int(np.argmin(near))
        else:
            leaving = [i for i, o in enumerate(found) if o["kind"] == "stroke leaving a fixture"]
            if len(leaving) != 1:
                listed = "; ".join(f"{o['kind']} of {o['area_px']} px in rows {o['box_px'][0]}-{o['box_px'][2]}, "
                                   f"columns {o['box_px'][1]}-{o['box_px'][3]}" for o in found[:6])
                raise ValueError(f"image has {strokes.size} disconnected strokes and {len(leaving) or 'none'} of "
                                 f"them leaves a fixture ({listed}): give the clamp's pixel (target.clamp=[row, "
                                 f"col]) to say which is the rod, crop the image, join a broken stroke, or raise "
                                 f"min_area_fraction ({min_area_fraction})")
            pick = leaving[0]
        others = [o for i, o in enumerate(found) if i != pick]
        strokes = strokes[pick:pick + 1]
    stroke = labels == strokes[0]
    paper, ink = float(np.median(field[~mask])), float(np.median(field[stroke]))
    if not ink < 0.85 * paper:
        raise ValueError(f"image has no dark curve on light paper: its darkest mark is only "
                         f"{1 - ink / paper:.0%} darker than the paper")
    return _filled(stroke), int(areas.size - strokes.size - len(others)), others


def _candidates(labels: np.ndarray, strokes: np.ndarray, f: int) -> list[dict]:
    """What each of several comparable dark components is: kind ("stroke leaving a fixture", "stroke": a
    path several widths long with free ends, "blob": anything else, such as a coin or a closed outline),
    area_px, box_px (row0, col0, row1, col1) and length_px, all in full-resolution pixels. Each is
    skeletonised in its own box, and a fixture is what `_fixture` finds at one end of its longest path."""
    from scipy.ndimage import distance_transform_edt, find_objects

    out = []
    boxes = find_objects(labels)
    for k in strokes:
        box = boxes[k - 1]
        r0, c0 = max(box[0].start - 2, 0), max(box[1].start - 2, 0)
        crop = _filled(labels[r0:box[0].stop + 2, c0:box[1].stop + 2] == k)
        kind, length = "blob", 0.0
        try:
            path = _longest_path(crop, f)
        except ValueError:  # a dot or a closed loop: no stroke
            path = None
        if path is not None:
            length = float(chord_length(path)[-1]) if len(path) > 1 else 0.0
            ii = np.round(path).astype(int)
            hw = float(np.median(distance_transform_edt(crop)[ii[:, 0], ii[:, 1]]))
            if length >= 4.0 * max(hw, 1.0):
                fixture, _ = _fixture(crop, path, hw)
                kind = "stroke leaving a fixture" if fixture[0] != fixture[1] else "stroke"
        out.append({"kind": kind, "area_px": int(crop.sum()) * f * f,
                    "box_px": [int(r0 + 2) * f, int(c0 + 2) * f, int(box[0].stop) * f, int(box[1].stop) * f],
                    "length_px": round(length * f, 1)})
    return out


def _filled(stroke: np.ndarray) -> np.ndarray:
    """The stroke with its small holes filled: a hole that noise leaves would make a loop in the skeleton."""
    from scipy.ndimage import label

    hole = max(32, stroke.size // 1000)
    holes, _ = label(~stroke)  # 4-connected background pieces
    hole_areas = np.bincount(holes.ravel())
    edge = np.unique(np.concatenate((holes[0], holes[-1], holes[:, 0], holes[:, -1])))
    small = hole_areas <= hole
    small[0], small[edge] = False, False
    return stroke | small[holes]


def _longest_path(stroke: np.ndarray, f: int) -> np.ndarray:
    """Step 4: the skeleton's longest geodesic path between two free ends, (n, 2) working pixels (row, col)."""
    from scipy.sparse.csgraph import dijkstra
    from skimage.morphology import skeletonize

    graph, rc = _pixel_graph(skeletonize(stroke))
    ends = np.flatnonzero(np.diff(graph.indptr) == 1)
    if ends.size < 2:
        if rc.shape[0] <= 2:
            raise ValueError(f"the dark mark is a dot ({int(stroke.sum()) * f * f} px), not a stroke")
        raise ValueError("the stroke has no free ends (a closed loop); cannot tell where the clamp is")
    far = dijkstra(graph, indices=ends[0])
    a = ends[np.argmax(np.where(np.isfinite(far[ends]), far[ends], -1))]
    dist, pred = dijkstra(graph, indices=a, return_predecessors=True)
    b = ends[np.argmax(np.where(np.isfinite(dist[ends]), dist[ends], -1))]
    order = [b]
    while order[-1] != a:
        order.append(pred[order[-1]])
    return rc[np.array(order[::-1])]


class _Work:
    """Steps 1-4 on the working image, 1/f of the full one: its field (c < 0 on the curve), threshold, stroke
    mask, skeleton path (working pixels) and the stroke's half-width there."""

    def __init__(self, f, c, level, used, background, stroke, specks, others, path_rc, hw):
        self.f, self.c, self.level, self.used, self.background = f, c, level, used, background
        self.stroke, self.specks, self.others, self.path_rc, self.hw = stroke, specks, others, path_rc, hw


def _working_image(img, unit, f, fixed_scale, method, threshold, background_px, denoise_px, min_area_fraction,
                   clamp, bar) -> _Work:
    """Steps 1-4 at 1/f, on a finer working image where the stroke is under MIN_WORK_WIDTH_PX wide at f."""
    while True:
        bar.set_description(f"trace: threshold at 1/{f}" if f > 1 else "trace: threshold")
        g = _reduced(img, unit, f, denoise_px)
        field, level, used, background, mask = _dark_mask(g, method, threshold,
                                                          None if background_px is None else background_px / f)
        stroke, specks, others = _the_stroke(mask, field, used, min_area_fraction, f, clamp)
        bar.update(1)
        bar.set_description("trace: skeleton")
        path_rc = _longest_path(stroke, f)
        c = field - level
        at_1px = _at_1px(path_rc)
        at = np.unique(np.linspace(0, len(at_1px) - 1, min(len(at_1px), 41)).round().astype(int))
        hw = float(np.median(_half_widths(_Field(c.shape, c=c), at_1px, at, 0.5 * min(c.shape))))
        if f == 1 or fixed_scale or 2 * hw >= MIN_WORK_WIDTH_PX:
            return _Work(f, c, level, used, background, stroke, specks, others, path_rc, hw)
        f = max(1, int(f * 2 * hw / (MIN_WORK_WIDTH_PX + 1)))  # too thin here: a finer working image


def _oriented(work: _Work, clamp):
    """The path from its clamped end (a fixture's, else `clamp`'s or the top-most), with whether it starts in a
    fixture and the working-path index from which it is outside the fixture's junction."""
    path_rc, f = work.path_rc, work.f
    fixture, inside = _fixture(work.stroke, path_rc, work.hw)
    if clamp is None:
        if fixture[0] != fixture[1]:
            start_first = fixture[0]
        else:
            start_first = (path_rc[0, 0], path_rc[0, 1]) <= (path_rc[-1, 0], path_rc[-1, 1])
    else:
        ends_full = path_rc[[0, -1]] * f + 0.5 * (f - 1)
        start_first = np.linalg.norm(ends_full[0] - clamp) <= np.linalg.norm(ends_full[1] - clamp)
    if not start_first:
        path_rc, fixture, inside = path_rc[::-1], fixture[::-1], inside[::-1]
    in_fixture = fixture[0]
    k_work = inside[0] + int(np.ceil(2 * work.hw + 2)) if in_fixture else 0  # outside the junction from here
    if in_fixture and k_work >= len(path_rc) - 4:
        in_fixture, k_work = False, 0
    return path_rc, in_fixture, k_work


def _full_field(work: _Work, img: np.ndarray):
    """(c at full resolution (a `_Field`), the longest ray worth casting across the stroke there)."""
    rows, cols = img.shape
    f = work.f
    if f == 1:
        return _Field(work.c.shape, c=work.c), 0.5 * min(rows, cols)
    level = work.level if isinstance(work.level, np.ndarray) else float(work.level)
    full = _Field((rows, cols), grey=img, f=f, background=work.background, level=level)
    return full, min(0.5 * min(rows, cols), 8.0 * work.hw * f + 4.0 * f + 16.0)


def _clamp_end(full, path: np.ndarray, out_px: np.ndarray, hw: float, f: int, t_max: float, ends: str):
    """Step 5 at the clamped end, path[0]: cut where the rod leaves the fixture (out_px: a full-resolution pixel
    outside it; None: no fixture) or else rebuilt as a free end. Returns (path, extension, clamp source, cap)."""
    if out_px is not None:
        k_out = int(np.argmin(np.linalg.norm(path - out_px, axis=1)))
        found = _clamp_at_fixture(full, path, k_out, hw, reach=float(k_out) + 4.0 * hw + 4.0 * f + 8.0)
        if found is not None:
            head, first = found
            ext = float(chord_length(head)[-1] - chord_length(path[:first + 1])[-1])
            return np.concatenate((head[:-1], path[first:])), ext, "fixture", "fixture"
    rebuilt, ext, cap = _rebuild_end(full, path[::-1], hw, t_max, ends)
    return rebuilt[::-1], ext, "stroke end", cap


def trace_image(image, px_to_m: float = 1.0, clamp=None, n_points: int = 101, threshold: float | None = None,
                smooth_px: float = 2.5, min_area_fraction: float = 0.05, method: str = "flatten",
                denoise_px: float = 1.0, background_px: float | None = None, work_scale: int | None = None,
                progress: bool | None = None, ends: str = "auto", marker=None, return_info: bool = False):
    """Trace the single dark stroke in `image`; returns (n_points, 2) float64 points from the clamped end.

    Args:
        image: a file path, or an array (H, W) grey or (H, W, 3|4) colour.
        px_to_m: metres (or any unit) per pixel; the points are pixels times px_to_m. "auto": metres, read from
            the printed `marker` in view, whose homography also undoes the camera's tilt: the photo is traced
            rectified onto the rod's plane (rodnet.targets.marker; needs the `photo` extra, OpenCV).
        clamp: which end of the stroke is clamped: None for the end in a fixture when one is in view (a dark
            block at one end), else the top-most end (ties: the left-most); or a pixel (row, col): the end
            nearest to it, of the dark object nearest to it when there are several.
        n_points: points in the returned polyline, uniform in chord length.
        threshold: grey level in [0, 1] below which a pixel is curve (on the denoised grey image); None for
            `method`'s.
        smooth_px: Gaussian smoothing along the traced path, in pixels (0: none).
        min_area_fraction: dark components smaller than this fraction of the largest are specks, ignored;
            of larger ones, the one at `clamp` or else the one leaving a fixture is the stroke, and the others
            are ignored and named (objects_ignored); with neither, several are refused.
        method: the threshold without `threshold`: "flatten" (divide by the paper background, then Otsu),
            "sauvola" (local) or "otsu" (global); see the module's doc.
        denoise_px: Gaussian denoising before the threshold, in pixels (0: none).
        background_px: window of the paper background ("flatten") or of the local threshold ("sauvola"), in
            pixels; it must exceed about three stroke widths. None: a tenth of the shorter side, >= 31.
        work_scale: threshold and skeletonise on the image averaged over work_scale x work_scale blocks (an
            integer >= 1), then centre the path at full resolution; None: about WORK_PIXELS pixels, finer
            where the stroke would be under MIN_WORK_WIDTH_PX wide.
        progress: show a progress bar on stderr while tracing; None: for images over PROGRESS_PIXELS.
        ends: the stroke's free ends: "flat" (a rod cut square: the centreline ends at the end face), "round" (a
            pen's cap: it ends at the cap's centre) or "auto" (told apart by the cap's shape, `_cap_is_round`;
            reliable from about 8 px across).
        marker: with px_to_m="auto", {kind: "checkerboard" | "aruco", size_mm: a square's side or the ArUco
            marker's, pattern: the checkerboard's inner corners [columns, rows]}; it must lie in the rod's
            plane. `clamp` is then a pixel of the photo.
        return_info: also return a dict: traced_length_px (the traced centreline's length in pixels),
            traced_length (times px_to_m), n_points, stroke_width_px (median width across the stroke),
            threshold (the method used: flatten, sauvola, otsu or fixed), threshold_level (the level; for
            flatten relative to the paper, for sauvola its median), specks_ignored, objects_ignored (the other
            dark objects: kind "stroke", "stroke leaving a fixture" or "blob", area_px, box_px (row0, col0,
            row1, col1) and length_px of its skeleton's longest path), end_extension_px
            (how far each end was moved beyond the skeleton's, clamp end first), end_caps (each end, clamp
            end first: "flat", "round", "border" where the stroke runs off the image, or "fixture"), clamp_px
            (the clamp, the first traced point, as a pixel (row, col)), clamp (the same as x, y times px_to_m,
            the frame of the points), clamp_source ("fixture": where the rod leaves the fixture in view;
            "stroke end": the end of the stroke, its flat face or its round cap's centre), work_scale,
            px_to_m and image_shape; with a marker, marker (`rodnet.targets.marker.rectify`'s report) and
            clamp_px_photo (the clamp in the photo's pixels; the other *_px figures are the rectified image's).

    Raises ValueError for an unreadable file, an image too small to hold a stroke, an image with no curve
    (uniform, or no dark minority), several disconnected strokes none of which is at `clamp` or alone leaves a
    fixture, a closed stroke without free ends, or a
    stroke too short to trace.
    """
    from tqdm import tqdm

    report = None
    if marker is not None and hasattr(marker, "values") and all(v is None for v in marker.values()):
        marker = None  # the config's empty marker node
    if isinstance(px_to_m, str) and px_to_m == "auto":
        _check_args(1.0, n_points, threshold, method, work_scale, clamp)
        image, px_to_m, clamp, report = _rectified(image, marker, clamp)
    elif marker is not None:
        raise ValueError(f"marker is read with px_to_m='auto' only, got px_to_m={px_to_m!r}")
    cl = _check_args(px_to_m, n_points, threshold, method, work_scale, clamp)
    if ends not in ENDS:
        raise ValueError(f"ends must be one of {ENDS}, got {ends!r}")
    shown = _pixels_of(image) > PROGRESS_PIXELS if progress is None else bool(progress)
    bar = tqdm(total=6, desc="trace: read", unit="step", disable=not shown, leave=False)
    img, unit = _read_grey(image)
    del image
    rows, cols = img.shape
    bar.update(1)
    f = int(work_scale) if work_scale is not None else max(1, int(math.sqrt(rows * cols / WORK_PIXELS)))
    f = max(1, min(f, min(rows, cols) // MIN_SIDE_PX))
    work = _working_image(img, unit, f, work_scale is not None, method, threshold, background_px, denoise_px,
                          min_area_fraction, cl, bar)
    f = work.f
    bar.update(1)
    path_rc, in_fixture, k_work = _oriented(work, cl)
    out_px = path_rc[k_work] * f + 0.5 * (f - 1) if in_fixture else None
    path = path_rc * f + 0.5 * (f - 1)  # working pixel centres in full-resolution pixels
    skeleton_px = float(chord_length(path)[-1])
    full, t_max = _full_field(work, img)
    bar.set_description("trace: centreline")
    path = _at_1px(path)
    # Centred between the stroke's edges at every scale: the skeleton alone is a pixel staircase up to half a
    # pixel off the centre (more where it bends towards a fixture's medial axis), and an end extended along a
    # tangent taken there swings by it (1.5 px at the end of a 12 px stroke at f = 1; 0.3 px centred).
    path = _centre(full, path, work.hw * f, f)
    path = _smooth(path, smooth_px)
    bar.update(1)
    stations = np.unique(np.linspace(0, len(path) - 1, min(len(path), 41)).round().astype(int))
    hw = float(np.median(_half_widths(full, path, stations, t_max)))
    if skeleton_px < max(4.0, 2.0 * hw):
        r, cc = np.nonzero(work.stroke)
        raise ValueError(f"the dark mark is too short to trace: it covers {int(work.stroke.sum()) * f * f} px in a "
                         f"{(np.ptp(r) + 1) * f} x {(np.ptp(cc) + 1) * f} px box, so its centreline "
                         f"({skeleton_px:.1f} px) is no longer than the stroke is wide ({2 * hw:.1f} px); a stroke "
                         f"must be several widths long")
    bar.set_description("trace: ends")
    path, ext_end, cap_end = _rebuild_end(full, path, hw, t_max, ends)
    path, ext_start, source, cap_start = _clamp_end(full, path, out_px, hw, f, t_max, ends)
    bar.update(1)
    bar.close()
    length_px = float(chord_length(path)[-1])
    points = resample_uniform(np.column_stack((path[:, 1], -path[:, 0])) * px_to_m, n_points)
    if not return_info:
        return points
    info = {
        "traced_length_px": length_px,
        "traced_length": length_px * float(px_to_m),
        "n_points": int(n_points),
        "stroke_width_px": 2.0 * hw,
        "threshold": work.used,
        "threshold_level": float(np.median(work.level)),
        "specks_ignored": work.specks,
        "objects_ignored": work.others,
        "end_extension_px": [ext_start, ext_end],
        "end_caps": [cap_start, cap_end],
        "clamp_px": [float(path[0, 0]), float(path[0, 1])],
        "clamp": [float(points[0, 0]), float(points[0, 1])],
        "clamp_source": source,
        "work_scale": int(f),
        "px_to_m": float(px_to_m),
        "image_shape": [int(rows), int(cols)],
    }
    if report is not None:
        q = np.linalg.solve(np.asarray(report["homography"]), np.array((path[0, 1], path[0, 0], 1.0)))
        info.update(marker=report, clamp_px_photo=[float(q[1] / q[2]), float(q[0] / q[2])])
    return points, info
