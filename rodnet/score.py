"""Score what a run wrote, in the user's coordinates: the one scorer (docs/physics.md §5.5).

A run's own metrics are computed in the frame the design chose; a slip of that frame (a clamp put on a noisy
point, a scale taken from a noisy polyline) cancels out of any score computed there. This module scores a
written run directory against the user's own points, in the user's coordinates, and shares no code with the
design: it reads the designed curve from `deformed_curve.csv` (s, x, y, theta, dense) and measures plain
point-to-polyline distances with numpy.

- e: the mean distance from each measured point to the designed deformed curve (its nearest point);
- truth: the mean distance from each clean point to it, when a clean curve is known;
- e_max, truth_max: the largest such distances.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

CURVE_FILE = "deformed_curve.csv"


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    try:
        with Path(path).open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as err:
        raise ValueError(f"cannot read {path}: {err.strerror or err}") from None
    if len(rows) < 3:
        raise ValueError(f"{path} holds no table (a header and at least 2 rows)")
    header, body = rows[0], rows[1:]
    try:
        data = np.array([[float(v) for v in row] for row in body if row], dtype=np.float64)
    except ValueError as err:
        raise ValueError(f"{path}: a value is not a number ({err})") from None
    return {name: data[:, k] for k, name in enumerate(header)}


def read_curve(run_dir) -> np.ndarray:
    """(M, 2) the designed deformed curve a run wrote (`deformed_curve.csv`), in the user's coordinates."""
    cols = _read_columns(Path(run_dir) / CURVE_FILE)
    if "x" not in cols or "y" not in cols:
        raise ValueError(f"{Path(run_dir) / CURVE_FILE} has no x, y columns")
    curve = np.column_stack((cols["x"], cols["y"]))
    if not np.isfinite(curve).all():
        raise ValueError(f"{Path(run_dir) / CURVE_FILE} has NaN or inf")
    return curve


def read_points(path) -> np.ndarray:
    """(n, 2) points from a CSV with x, y columns (a header naming them) or a plain whitespace table x y ..."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"cannot read points file {str(path)!r}: {err.strerror or err}") from None
    first = text.lstrip().splitlines()[0] if text.strip() else ""
    try:
        [float(v) for v in first.replace(",", " ").split()]
        header = False
    except ValueError:
        header = True
    if header:
        cols = _read_columns(path)
        if "x" not in cols or "y" not in cols:
            raise ValueError(f"{path}: the header names no x and y columns")
        return np.column_stack((cols["x"], cols["y"]))
    data = np.loadtxt(path, delimiter="," if "," in first else None, ndmin=2)
    if data.shape[1] < 2:
        raise ValueError(f"{path}: expected at least 2 columns (x y), got {data.shape[1]}")
    return data[:, :2]


def distances(points, curve, chunk: int = 2048) -> np.ndarray:
    """(n,) distance from each point (n, 2) to the polyline `curve` (M, 2), each at its nearest segment."""
    p = np.asarray(points, dtype=np.float64)
    c = np.asarray(curve, dtype=np.float64)
    a, d = c[:-1], np.diff(c, axis=0)  # segments a + t d, t in [0, 1]
    dd = np.maximum((d * d).sum(1), 1e-300)
    out = np.empty(len(p))
    for i in range(0, len(p), chunk):
        q = p[i:i + chunk, None, :] - a[None]  # (k, M - 1, 2)
        t = np.clip((q * d[None]).sum(-1) / dd, 0.0, 1.0)
        out[i:i + chunk] = np.sqrt(((q - t[..., None] * d[None]) ** 2).sum(-1).min(1))
    return out


def score_run(run_dir, points, clean=None, scale: float = 1.0) -> dict:
    """e and truth of a written run in the user's coordinates.

    points, clean: (n, 2) arrays or paths of points files, in the file's units (multiplied by `scale`, the
    run's target.scale, as the run read them). Returns e, e_max, n_points and, with clean, truth, truth_max.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    curve = read_curve(run_dir)

    def load(v, name):
        arr = read_points(v) if isinstance(v, (str, Path)) else np.asarray(v, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2 or not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite (n, 2) points, got shape {arr.shape}")
        return arr * scale

    d = distances(load(points, "points"), curve)
    out = dict(e=float(d.mean()), e_max=float(d.max()), n_points=int(len(d)))
    if clean is not None:
        dc = distances(load(clean, "clean"), curve)
        out.update(truth=float(dc.mean()), truth_max=float(dc.max()))
    return out


__all__ = ["distances", "read_curve", "read_points", "score_run"]
