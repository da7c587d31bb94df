"""Files a run writes: CSV tables and PNG figures. Plotting uses matplotlib's Agg backend (no screen)."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.interpolate import CubicSpline  # noqa: E402


def write_csv(path: str | Path, columns: dict[str, np.ndarray]) -> Path:
    """One column per key, all of the same length."""
    path = Path(path)
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float).ravel() for k in names])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        w.writerows([[f"{v:.17g}" for v in row] for row in data])
    return path


def read_natural_curvature(path: str | Path, s: np.ndarray) -> np.ndarray:
    """kappa0 from a CSV with columns s,kappa0, resampled (cubic) onto positions s."""
    path = Path(path)
    try:
        table = np.genfromtxt(path, delimiter=",", names=True)
    except OSError as err:
        raise ValueError(f"cannot read natural-curvature file {str(path)!r}: {err}") from None
    if table.dtype.names is None or not {"s", "kappa0"} <= set(table.dtype.names):
        raise ValueError(f"{str(path)!r} must have a header with columns s,kappa0; got {table.dtype.names}")
    ss, kk = np.atleast_1d(table["s"]), np.atleast_1d(table["kappa0"])
    if len(ss) < 2 or not (np.isfinite(ss).all() and np.isfinite(kk).all()):
        raise ValueError(f"{str(path)!r} needs at least 2 finite rows of s,kappa0")
    if np.any(np.diff(ss) <= 0):
        raise ValueError(f"{str(path)!r}: s must increase strictly")
    if ss[0] > s[0] + 1e-9 or ss[-1] < s[-1] - 1e-9:
        raise ValueError(f"{str(path)!r} covers s in [{ss[0]}, {ss[-1]}] but the rod needs [{s[0]}, {s[-1]}]")
    return CubicSpline(ss, kk)(s) if len(ss) >= 4 else np.interp(s, ss, kk)


def natural_shape(s: np.ndarray, kappa0: np.ndarray, theta0: float, origin=(0.0, 0.0)) -> np.ndarray:
    """(N, 2) unloaded centre line from kappa0 by trapezoid quadrature."""
    from scipy.integrate import cumulative_trapezoid

    theta = theta0 + cumulative_trapezoid(kappa0, s, initial=0.0)
    return np.column_stack((origin[0] + cumulative_trapezoid(np.cos(theta), s, initial=0.0),
                            origin[1] + cumulative_trapezoid(np.sin(theta), s, initial=0.0)))


def plot_rod(path: str | Path, s, kappa0, x, y, theta0: float, title: str = "", measured=None) -> Path:
    """Natural (dashed) and deformed (solid) shape, and kappa0(s), side by side."""
    nat = natural_shape(s, kappa0, theta0, (x[0], y[0]))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2))
    ax.plot(nat[:, 0], nat[:, 1], "--", color="tab:blue", label="natural shape")
    ax.plot(x, y, "-", color="tab:green", lw=2, label="deformed under gravity")
    if measured is not None:
        ax.plot(measured[:, 0], measured[:, 1], ".", color="k", ms=3, label="measured")
    ax.plot([x[0]], [y[0]], "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    bx.plot(s, kappa0, color="tab:red")
    bx.set_xlabel("s (m)")
    bx.set_ylabel("natural curvature kappa0 (1/m)")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
