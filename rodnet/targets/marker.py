"""The scale and the perspective of a photo from a printed marker of known size in the rod's plane (OpenCV).

`px_to_m="auto"` (`trace_image`, `target.px_to_m=auto`) finds the marker (`find_marker`): a checkerboard's
inner corners (`cv2.findChessboardCornersSB`, [columns, rows] of them, squares `size_mm` on a side) or one
ArUco marker's four corners (`cv2.aruco`, dictionary DICT_4X4_50, `size_mm` on a side). Their known positions
on the marker give the homography from the photo to the rod's plane (`cv2.findHomography`), which undoes
the camera's tilt as long as the marker lies in that plane (docs/calibration.md §6). `rectify` warps the
photo onto that plane at about the marker's own resolution, turned so that the photo's vertical at its
centre stays vertical (gravity is where the camera saw it: a camera tilted but not rolled) and never
mirrored; the marker itself is painted over with the paper around it, so that it is not taken for a dark
object. The rectified image is traced as any other, with px_to_m = the plane's millimetres per pixel / 1000.
The accuracy of the scale far from the marker depends on the marker's size: four ArUco corners 0.1 px off
moved the scale 1.9 % a thousand pixels away from a 120 px marker, 0.2 % from a 200 px one.

OpenCV is an optional extra: ``pip install 'rodnet[photo]'`` (opencv-python-headless, whose cv2.aruco the
ArUco kind needs); without it `px_to_m="auto"` raises `MarkerError` naming the extra.
"""

from __future__ import annotations

import math

import numpy as np

MARKER_KINDS = ("checkerboard", "aruco")
ARUCO_DICTIONARY = "DICT_4X4_50"
MAX_GROWTH = 4.0  # a rectified image may hold at most this many times the photo's pixels (a steep tilt)


class MarkerError(ValueError):
    """The marker cannot be read: OpenCV missing (the `photo` extra), a bad `marker` setting, or no marker found."""


def _cv2():
    try:
        import cv2
    except ImportError:
        raise MarkerError("px_to_m='auto' reads the scale from a marker through OpenCV, which is not installed: "
                          "pip install 'rodnet[photo]' (the photo extra: opencv-python-headless)") from None
    return cv2


def check_marker(marker) -> dict:
    """The marker setting as {kind, size_mm, pattern}, or MarkerError naming the key that is wrong."""
    if not isinstance(marker, dict) and not hasattr(marker, "keys"):
        raise MarkerError(f"px_to_m='auto' needs marker={{kind, size_mm[, pattern]}} (target.marker), got "
                          f"{marker!r}")
    marker = dict(marker)
    kind, size, pattern = marker.get("kind"), marker.get("size_mm"), marker.get("pattern")
    if kind not in MARKER_KINDS:
        raise MarkerError(f"marker.kind must be one of {MARKER_KINDS}, got {kind!r}")
    if isinstance(size, bool) or not isinstance(size, (int, float)) or not (math.isfinite(size) and size > 0):
        raise MarkerError(f"marker.size_mm must be a number > 0 (a square's side, or the ArUco marker's), got "
                          f"{size!r}")
    if kind == "checkerboard":
        if (pattern is None or len(pattern) != 2 or any(isinstance(p, bool) or not isinstance(p, (int, np.integer))
                                                        or p < 2 for p in pattern)):
            raise MarkerError(f"marker.pattern must be the checkerboard's inner corners [columns, rows], each an "
                              f"integer >= 2, got {pattern!r}")
        pattern = [int(pattern[0]), int(pattern[1])]
    return {"kind": kind, "size_mm": float(size), "pattern": pattern}


def find_marker(grey_u8: np.ndarray, marker: dict):
    """(image points (k, 2) x = column, y = row, plane points (k, 2) in mm, outline (4, 2) in mm: the marker's
    outer corners) of the marker in a uint8 grey photo (H, W); MarkerError when it is not found."""
    cv2 = _cv2()
    size = marker["size_mm"]
    if marker["kind"] == "checkerboard":
        cols, rows = marker["pattern"]
        ok, corners = False, None
        # CALIB_CB_NORMALIZE_IMAGE missed rendered boards; CALIB_CB_ACCURACY took 2.5 s for 0.12 -> 0.10 px
        for flags in (0, cv2.CALIB_CB_EXHAUSTIVE):
            ok, corners = cv2.findChessboardCornersSB(grey_u8, (cols, rows), flags=flags)
            if ok:
                break
        if not ok:
            raise MarkerError(f"no checkerboard of {cols} x {rows} inner corners found in the photo (marker.pattern "
                              f"counts the inner corners, [columns, rows]; the whole board must be in view)")
        jj, ii = np.mgrid[0:rows, 0:cols]
        plane = np.stack((ii.ravel(), jj.ravel()), axis=1) * size
        outline = np.array(((-1, -1), (cols, -1), (cols, rows), (-1, rows)), dtype=np.float64) * size
        return corners.reshape(-1, 2).astype(np.float64), plane.astype(np.float64), outline
    if not hasattr(cv2, "aruco"):
        raise MarkerError("marker.kind=aruco needs cv2.aruco, which this OpenCV lacks: pip install "
                          "'rodnet[photo]' (opencv-python-headless >= 4.7)")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICTIONARY)),
                                       params)
    corners, ids, _ = detector.detectMarkers(grey_u8)
    if ids is None or len(ids) == 0:
        raise MarkerError(f"no ArUco marker ({ARUCO_DICTIONARY}) found in the photo")
    if len(ids) > 1:
        raise MarkerError(f"{len(ids)} ArUco markers found in the photo (ids {sorted(ids.ravel().tolist())}); "
                          f"expected one")
    quad = _refined_outline(grey_u8, corners[0].reshape(-1, 2).astype(np.float64))
    plane = np.array(((0, 0), (1, 0), (1, 1), (0, 1)), dtype=np.float64) * size
    border = size / 6.0  # DICT_4X4's black border is one of its 6 cells: the white quiet zone begins outside
    outline = plane + np.array(((-1, -1), (1, -1), (1, 1), (-1, 1))) * border
    return quad, plane, outline


def _refined_outline(grey_u8: np.ndarray, quad: np.ndarray, cells: int = 6) -> np.ndarray:
    """The ArUco marker's four outer corners (4, 2) x, y, refined: each side is where the grey level crosses
    midway between the black border and the white quiet zone, along 40 normals across it (linear in the
    samples), a straight line fitted through those points, and each corner where two lines meet. The detector's
    own corners were 0.2-0.5 px off on rendered photos (blur and noise), and four points are all a marker's
    homography has: the scale then was 0.5 % off, and 1.9 % at 20 degrees of tilt."""
    from scipy.ndimage import map_coordinates

    lines = []
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        side = float(np.linalg.norm(b - a))
        t = (b - a) / side
        n = np.array((t[1], -t[0]))
        if n @ (quad.mean(axis=0) - a) > 0:
            n = -n  # outwards
        cell = side / cells
        along = a + np.outer(np.linspace(0.15, 0.85, 40) * side, t)
        depth = np.linspace(-0.5 * cell, 0.5 * cell, int(max(8, 4 * cell)) + 1)
        q = along[:, None, :] + depth[None, :, None] * n  # (40, nd, 2) x, y
        v = map_coordinates(grey_u8.astype(np.float64), (q[..., 1], q[..., 0]), order=1, mode="nearest")
        mid = 0.5 * (np.median(v[:, :len(depth) // 4], axis=1) + np.median(v[:, -len(depth) // 4:], axis=1))
        edge = []
        for row, m in zip(v, mid):
            up = np.flatnonzero((row[:-1] < m) & (row[1:] >= m))
            if up.size:
                i = up[0]
                edge.append(depth[i] + (depth[i + 1] - depth[i]) * (m - row[i]) / (row[i + 1] - row[i]))
            else:
                edge.append(np.nan)
        edge = np.asarray(edge)
        ok = np.isfinite(edge)
        if ok.sum() < 10:
            return quad  # the side is not a clean edge: the detector's corners
        pts = along[ok] + edge[ok, None] * n
        centre = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - centre)
        lines.append((centre, vt[0]))
    out = np.empty((4, 2))
    for k in range(4):  # corner k is where side k - 1 meets side k
        (p0, d0), (p1, d1) = lines[k - 1], lines[k]
        s = np.linalg.solve(np.column_stack((d0, -d1)), p1 - p0)
        out[k] = p0 + s[0] * d0
    return out


def _upright(h: np.ndarray, at: np.ndarray) -> np.ndarray:
    """A rotation S (3, 3) such that S h keeps the photo's downward direction at `at` (x, y) downward and is
    not mirrored: the marker's own axes may be turned any way on the wall, gravity is the photo's."""
    def apply(p):
        q = h @ np.array((p[0], p[1], 1.0))
        return q[:2] / q[2]

    o = apply(at)
    down, right = apply(at + (0.0, 1.0)) - o, apply(at + (1.0, 0.0)) - o
    flip = np.diag((1.0, 1.0)) if down[0] * right[1] - down[1] * right[0] < 0 else np.diag((-1.0, 1.0))
    down = flip @ down
    phi = math.atan2(down[0], down[1])  # turn `down` onto +y
    rot = np.array(((math.cos(phi), -math.sin(phi)), (math.sin(phi), math.cos(phi))))
    out = np.eye(3)
    out[:2, :2] = rot @ flip
    return out


def rectify(grey_u8: np.ndarray, marker: dict):
    """(rectified uint8 image, px_to_m, report): the photo warped onto the rod's plane (`find_marker`'s
    homography, `_upright`), at the marker's mean resolution in the photo, the marker painted out. report:
    kind, size_mm, pattern, corners (found), reprojection_rms_px (of the corners through the homography),
    mm_per_px, rectified_shape and homography (3 x 3, photo pixel (x, y, 1) -> rectified pixel)."""
    cv2 = _cv2()
    marker = check_marker(marker)
    found, plane, outline = find_marker(grey_u8, marker)
    h0, _ = cv2.findHomography(found, plane, 0)
    if h0 is None:
        raise MarkerError(f"the {marker['kind']} marker's corners give no homography (degenerate)")
    # Gravity: the photo's vertical at its centre. A camera tilted up or down (and not rolled) keeps plane
    # verticals vertical on its centre column only; at a marker in a corner they lean (3.7 degrees at 450 px off
    # centre and 20 degrees of tilt, which moved a calibrated eta by 5 %).
    upright = _upright(h0, 0.5 * (np.array(grey_u8.shape[::-1], dtype=np.float64) - 1.0))
    h = upright @ h0
    back = np.linalg.inv(h0)
    proj = cv2.perspectiveTransform(plane[None], back)[0]
    rms = float(np.sqrt(np.mean(np.sum((proj - found) ** 2, axis=1))))
    sides = np.linalg.norm(np.roll(proj, -1, axis=0) - proj, axis=1) if marker["kind"] == "aruco" else None
    if sides is None:  # a square's mean side in the photo, along the board's rows and columns
        cols, rows = marker["pattern"]
        grid = found.reshape(rows, cols, 2)
        sides = np.concatenate((np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                                np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()))
    mm_per_px = marker["size_mm"] / float(np.mean(sides))
    scale = np.diag((1.0 / mm_per_px, 1.0 / mm_per_px, 1.0))
    rows_in, cols_in = grey_u8.shape
    frame = np.array(((0, 0), (cols_in - 1, 0), (cols_in - 1, rows_in - 1), (0, rows_in - 1)), dtype=np.float64)
    box = cv2.perspectiveTransform(frame[None], scale @ h)[0]
    lo, hi = box.min(axis=0), box.max(axis=0)
    shape = (int(math.ceil(hi[1] - lo[1])) + 1, int(math.ceil(hi[0] - lo[0])) + 1)
    if not (np.isfinite(box).all() and shape[0] * shape[1] <= MAX_GROWTH * rows_in * cols_in):
        raise MarkerError(f"the marker's homography stretches the photo beyond {MAX_GROWTH:g} times its size: "
                          f"the camera is tilted too far, or the marker is not in the rod's plane")
    shift = np.array(((1.0, 0.0, -lo[0]), (0.0, 1.0, -lo[1]), (0.0, 0.0, 1.0)))
    full = shift @ scale @ h
    out = cv2.warpPerspective(grey_u8, full, (shape[1], shape[0]), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)
    painted = cv2.perspectiveTransform(outline[None], shift @ scale @ upright)[0]
    ring = cv2.perspectiveTransform(((outline - outline.mean(axis=0)) * 1.3 + outline.mean(axis=0))[None],
                                    shift @ scale @ upright)[0]
    inner, outer = np.zeros(shape, np.uint8), np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(inner, np.round(painted).astype(np.int32), 1)
    cv2.fillConvexPoly(outer, np.round(ring).astype(np.int32), 1)
    paper = out[(outer > 0) & (inner == 0)]
    out[inner > 0] = int(np.median(paper)) if paper.size else int(np.median(out))
    report = {"kind": marker["kind"], "size_mm": marker["size_mm"], "pattern": marker["pattern"],
              "corners": int(len(found)), "reprojection_rms_px": rms, "mm_per_px": mm_per_px,
              "rectified_shape": [int(shape[0]), int(shape[1])], "homography": full.tolist()}
    return out, mm_per_px / 1000.0, report
