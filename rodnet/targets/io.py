"""Measured point lists on disk: read and write them, ordered from the clamped end.

Formats:
- "xy": two whitespace-separated columns ``x y``.
- "xyz": three columns ``x y 0`` (a planar point cloud; the third column must be zero).
- "csv": comma-separated with a header naming ``x`` and ``y`` and optionally ``s`` and ``z`` (which must be zero);
  other columns are ignored.
Lines starting with ``#`` are comments. `save_points` writes with 17 significant digits, so a file it wrote
loads back bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import check_points

FORMATS = ("xy", "xyz", "csv")


def _format_for(path: Path, fmt: str | None) -> str:
    if fmt is None:
        fmt = {".csv": "csv", ".xyz": "xyz"}.get(path.suffix.lower(), "xy")
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    return fmt


def save_points(path, points, s=None, fmt: str | None = None) -> Path:
    """Write points (n, 2), and s (n,) in the csv format, to `path`; the format defaults from the suffix
    (.csv -> csv, .xyz -> xyz, else xy). Returns the path."""
    path = Path(path)
    fmt = _format_for(path, fmt)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (n, 2), got {pts.shape}")
    if s is not None and fmt != "csv":
        raise ValueError(f"only the csv format stores s; got fmt={fmt!r}")
    if fmt == "xy":
        np.savetxt(path, pts, fmt="%.17g")
    elif fmt == "xyz":
        np.savetxt(path, np.column_stack((pts, np.zeros(len(pts)))), fmt="%.17g")
    else:
        cols, header = (pts, "x,y") if s is None else (np.column_stack((pts, s)), "x,y,s")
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


def load_points(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a points file; returns points (n, 2) and s (n,) or None (csv with an ``s`` column only).

    Raises ValueError for a missing or unreadable file, rows that are not numeric, a third column that is not
    zero, NaN rows and fewer than 5 points; consecutive duplicate points are dropped with a warning.
    """
    path = Path(path)
    lines = _read_lines(path)
    if not lines:
        raise ValueError(f"points file {str(path)!r} holds no data")
    s = None
    head = lines[0][1]
    if not _is_numeric(head):
        delimiter = "," if "," in head else None
        names = [n.strip().lower() for n in (head.split(delimiter) if delimiter else head.split())]
        if "x" not in names or "y" not in names:
            raise ValueError(f"csv header of {str(path)!r} must name columns x and y, got {names}")
        lines = lines[1:]
        data = _parse(lines, delimiter, path)
        if data.shape[1] != len(names):
            raise ValueError(f"{str(path)!r}: header has {len(names)} columns but rows have {data.shape[1]}")
        columns = [names.index("x"), names.index("y")] + ([names.index("s")] if "s" in names else [])
        _finite_rows(data[:, columns], [k for k, _ in lines], path)
        points = data[:, columns[:2]]
        if "z" in names:
            _check_planar(data[:, names.index("z")], path, "its z column")
        if "s" in names:
            s = data[:, names.index("s")]
    else:
        delimiter = "," if "," in head else None
        data = _parse(lines, delimiter, path)
        _finite_rows(data[:, :2], [k for k, _ in lines], path)
        if data.shape[1] not in (2, 3):
            raise ValueError(f"{str(path)!r}: expected 2 columns (x y) or 3 (x y 0), got {data.shape[1]}")
        if data.shape[1] == 3:
            _check_planar(data[:, 2], path, "its third column")
        points = data[:, :2]
    return check_points(points, s=s, name=f"points in {path.name}")


def _check_planar(z: np.ndarray, path: Path, what: str) -> None:
    """Refuse out-of-plane points rather than design their x-y projection: a z that is not all zero is a rod in
    space, which a planar design would silently misrepresent."""
    if np.any(np.isfinite(z) & (np.abs(z) > 0)):
        raise ValueError(f"{str(path)!r}: {what} must be 0 (a planar point cloud), max |z| = "
                         f"{np.nanmax(np.abs(z)):.3g}; points that leave the x-y plane are a rod in space, which "
                         f"this version designs only in the plane")
