"""Read a natural curvature kappa0(s), or a rest Darboux vector (kappa1, kappa2, tau)(s), from a file."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_natural_curvature(path: str | Path, s: np.ndarray) -> np.ndarray:
    """kappa0 from a CSV with a header naming columns s,kappa0, resampled onto positions s (N,) -> (N,).

    Cubic spline through the file's rows (linear with fewer than 4 rows). The file must cover [s[0], s[-1]].
    """
    path = Path(path)
    try:
        table = np.genfromtxt(path, delimiter=",", names=True)
    except OSError as err:
        raise ValueError(f"cannot read natural-curvature file {str(path)!r}: {err}") from None
    if table.dtype.names is None or not {"s", "kappa0"} <= set(table.dtype.names):
        raise ValueError(f"{str(path)!r} must have a header with columns s,kappa0; got {table.dtype.names}")
    return _resample(path, np.atleast_1d(table["s"]), np.atleast_1d(table["kappa0"]), "kappa0", s)


def read_natural_theta0(path: str | Path) -> float | None:
    """The clamp angle theta0 (rad) of a natural-shape CSV with a `theta0` column (train.py's
    natural_shape.csv: the same value on every row), or None when the file has no such column."""
    try:
        table = np.genfromtxt(Path(path), delimiter=",", names=True)
    except OSError as err:
        raise ValueError(f"cannot read natural-curvature file {str(path)!r}: {err}") from None
    if table.dtype.names is None or "theta0" not in table.dtype.names:
        return None
    values = np.atleast_1d(table["theta0"])
    if not (np.isfinite(values).all() and np.ptp(values) <= 1e-12 * max(1.0, float(np.abs(values).max()))):
        raise ValueError(f"{str(path)!r}: theta0 must be one finite clamp angle on every row, got "
                         f"{values.min():g} to {values.max():g}")
    return float(values[0])


SPATIAL_COLUMNS = ("kappa1", "kappa2", "tau")


def read_rest_shape(path: str | Path, s: np.ndarray) -> np.ndarray:
    """The rest shape from a CSV, resampled onto s (N,): kappa0 (N,) from columns s,kappa0 (a planar rod), or
    u0 (N, 3) from columns s,kappa1,kappa2,tau (a rod in space; docs/physics.md "Rods in space"). A file with some
    but not all of kappa1, kappa2, tau is refused by name: the missing component is not taken to be zero."""
    path = Path(path)
    try:
        names = np.genfromtxt(path, delimiter=",", names=True, max_rows=1).dtype.names or ()
    except OSError as err:
        raise ValueError(f"cannot read natural-curvature file {str(path)!r}: {err}") from None
    present = [c for c in SPATIAL_COLUMNS if c in names]
    if not present:
        return read_natural_curvature(path, s)
    if len(present) < 3:
        missing = [c for c in SPATIAL_COLUMNS if c not in names]
        raise ValueError(f"{str(path)!r} has the rest-shape column(s) {', '.join(present)} but not "
                         f"{', '.join(missing)}: a rod in space needs all of s,kappa1,kappa2,tau (or a planar "
                         "s,kappa0)")
    if "kappa0" in names:
        raise ValueError(f"{str(path)!r} has both kappa0 and kappa1,kappa2,tau: give one rest shape")
    table = np.genfromtxt(path, delimiter=",", names=True)
    out = []
    for c in SPATIAL_COLUMNS:  # each component by the planar reader's checks and resampling
        out.append(_resample(path, np.atleast_1d(table["s"]), np.atleast_1d(table[c]), c, s))
    return np.stack(out, axis=-1)


def _resample(path: Path, ss: np.ndarray, kk: np.ndarray, name: str, s: np.ndarray) -> np.ndarray:
    from scipy.interpolate import CubicSpline

    if len(ss) < 2 or not (np.isfinite(ss).all() and np.isfinite(kk).all()):
        raise ValueError(f"{str(path)!r} needs at least 2 finite rows of s,{name}")
    if np.any(np.diff(ss) <= 0):
        raise ValueError(f"{str(path)!r}: s must increase strictly")
    if ss[0] > s[0] + 1e-9 or ss[-1] < s[-1] - 1e-9:
        raise ValueError(f"{str(path)!r} covers s in [{ss[0]}, {ss[-1]}] but the rod needs [{s[0]}, {s[-1]}]")
    return CubicSpline(ss, kk)(s) if len(ss) >= 4 else np.interp(s, ss, kk)


__all__ = ["read_natural_curvature", "read_natural_theta0", "read_rest_shape"]
