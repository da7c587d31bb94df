"""Measured point lists on disk: read and write them, ordered from the clamped end, in the plane or in space.

Formats (columns separated by whitespace or by commas):
- "xy": a plain table of two columns ``x y``: a planar target, points (n, 2).
- "xyz": a plain table of three columns ``x y z``: a rod in space, points (n, 3); a third column that is all
  zero is a planar point cloud and loads as (n, 2), exactly as the two-column file would.
- "csv": a header naming ``x``, ``y`` and optionally ``z`` and ``s`` (the arc length from the clamp), in any order
  and case; z as for "xyz". Other columns are not read, and a warning (logged) names them.
A plain table of one column or of four or more is refused: its columns have no known meaning. Lines starting
with ``#`` are comments. `save_points` writes with 17 significant digits, so a file it wrote loads back bit for
bit.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .base import check_points

FORMATS = ("xy", "xyz", "csv")
LAYOUTS = ("x y (a planar target), x y z (a rod in space; z all zero: planar), or a header naming x, y and "
           "optionally z and s (whitespace or commas)")
log = logging.getLogger(__name__)


def _format_for(path: Path, fmt: str | None, dim: int) -> str:
    if fmt is None:
        fmt = {".csv": "csv", ".xyz": "xyz"}.get(path.suffix.lower(), "xy" if dim == 2 else "xyz")
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    if fmt == "xy" and dim == 3:
        raise ValueError("the xy format holds planar points (n, 2); points in space (n, 3) go in fmt='xyz' or 'csv'")
    return fmt


def save_points(path, points, s=None, fmt: str | None = None) -> Path:
    """Write points (n, 2) or (n, 3), and s (n,) in the csv format, to `path`; the format defaults from the suffix
    (.csv -> csv with a header x,y[,z][,s]; .xyz -> xyz, planar points with a zero z column; else xy for planar
    points and xyz for points in space). Returns the path."""
    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (n, 2) or (n, 3), got {pts.shape}")
    fmt = _format_for(path, fmt, pts.shape[1])
    if s is not None and fmt != "csv":
        raise ValueError(f"only the csv format stores s; got fmt={fmt!r}")
    if fmt == "xy":
        np.savetxt(path, pts, fmt="%.17g")
    elif fmt == "xyz":
        np.savetxt(path, pts if pts.shape[1] == 3 else np.column_stack((pts, np.zeros(len(pts)))), fmt="%.17g")
    else:
        names = "x,y" if pts.shape[1] == 2 else "x,y,z"
        cols, header = (pts, names) if s is None else (np.column_stack((pts, s)), names + ",s")
        np.savetxt(path, cols, fmt="%.17g", delimiter=",", header=header, comments="")
    return path


def _read_lines(path: Path) -> list[tuple[int, str]]:
    """The file's data lines as (1-based line number in the file, text), blank and # comment lines left out."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read points file {str(path)!r}: {exc}") from None
    lines = [(k, ln.strip()) for k, ln in enumerate(text.splitlines(), start=1)]
    return [(k, ln) for k, ln in lines if ln and not ln.startswith("#")]


def _parse(rows: list[tuple[int, str]], delimiter: str | None, path: Path) -> np.ndarray:
    """(n, columns) floats of the rows (line number, text); a row that is not numeric is named by its line."""
    values = []
    for line, row in rows:
        fields = row.split(delimiter) if delimiter else row.split()
        try:
            values.append([float(f) for f in fields])
        except ValueError:
            raise ValueError(f"unreadable points file {str(path)!r}: line {line} is not numeric: "
                             f"{row[:60]!r}") from None
    widths = {len(v) for v in values}
    if len(widths) > 1:
        raise ValueError(f"unreadable points file {str(path)!r}: rows have different numbers of columns "
                         f"{sorted(widths)}")
    return np.array(values, dtype=np.float64).reshape(len(values), -1)


def _finite_rows(data: np.ndarray, lines: list[int], path: Path) -> None:
    """Refuse NaN or inf, naming the file's (1-based) lines that hold them."""
    bad = np.flatnonzero(~np.isfinite(data).all(axis=1))
    if bad.size:
        more = " ..." if bad.size > 10 else ""
        where = ", ".join(str(lines[i]) for i in bad[:10])
        raise ValueError(f"points in {path.name} have NaN or inf on line{'s' if bad.size > 1 else ''} "
                         f"{where}{more} of {str(path)!r}")


def _is_numeric(line: str) -> bool:
    try:
        [float(f) for f in line.replace(",", " ").split()]
    except ValueError:
        return False
    return True


def _xyz(xy: np.ndarray, z: np.ndarray | None) -> np.ndarray:
    """Points (n, 2) when there is no z or it is all zero (a planar point cloud), else (n, 3)."""
    if z is None or not np.any(z != 0.0):
        return xy
    return np.column_stack((xy, z))


def load_points(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a points file (formats: the module docstring); returns points (n, 2) in the plane or (n, 3) in space,
    and s (n,) or None (csv with an ``s`` column only).

    Raises ValueError for a missing or unreadable file, rows that are not numeric, a plain table of columns of
    unknown meaning (one, or four or more), NaN or inf (naming the file's lines) and too few points (5 in the
    plane, 8 in space); consecutive duplicate points are dropped with a warning in the plane and refused in space
    (`check_points`).
    """
    path = Path(path)
    lines = _read_lines(path)
    if not lines:
        raise ValueError(f"points file {str(path)!r} holds no data")
    s = z = None
    head = lines[0][1]
    delimiter = "," if "," in head else None
    if not _is_numeric(head):
        names = [n.strip().lower() for n in (head.split(delimiter) if delimiter else head.split())]
        if "x" not in names or "y" not in names:
            raise ValueError(f"csv header of {str(path)!r} must name columns x and y, got {names}")
        lines = lines[1:]
        data = _parse(lines, delimiter, path)
        if data.shape[1] != len(names):
            raise ValueError(f"{str(path)!r}: header has {len(names)} columns but rows have {data.shape[1]}")
        read = [name for name in ("x", "y", "z", "s") if name in names]
        ignored = [name for name in names if name not in read]
        if ignored:
            log.warning("%s: columns %s are not read (only x, y, z and s are)", path, ignored)
        columns = [names.index(name) for name in read]
        _finite_rows(data[:, columns], [k for k, _ in lines], path)
        z = data[:, names.index("z")] if "z" in names else None
        s = data[:, names.index("s")] if "s" in names else None
        points = _xyz(data[:, [names.index("x"), names.index("y")]], z)
    else:
        data = _parse(lines, delimiter, path)
        if data.shape[1] not in (2, 3):
            raise ValueError(f"{str(path)!r}: a plain table of {data.shape[1]} column{'s' if data.shape[1] > 1 else ''}"
                             f" has columns of unknown meaning; the layouts read are {LAYOUTS}")
        _finite_rows(data, [k for k, _ in lines], path)
        points = _xyz(data[:, :2], data[:, 2] if data.shape[1] == 3 else None)
    return check_points(points, s=s, name=f"points in {path.name}")
