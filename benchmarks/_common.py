"""What the studies share: best-of timing and Markdown tables.

A study imports it after putting its own folder on the path (`python -I` leaves the script's folder off it):

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import best_time, fmt, markdown_table

The independent reference solver the studies use lives in the package (`rodnet.reference`), because the tests
use it too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable


def best_time(fn: Callable[[], object], repeats: int, warmup: bool = False) -> tuple[float, object]:
    """The shortest wall time of `repeats` calls of fn (seconds) and the last call's result.

    Why the minimum: on a shared machine every other job only ever adds time, so the fastest run is the one
    closest to what the code itself costs. warmup: one untimed call first (imports, caches, allocator).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if warmup:
        fn()
    best, out = math.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def fmt(value, spec: str = ".3f") -> str:
    """value formatted by spec, or "-" where there is none (None or NaN)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def markdown_table(header: Iterable[str], rows: Iterable[Iterable[object]]) -> str:
    """A Markdown table: the header's cells, a separator, then one line per row (cells as str())."""
    header = list(header)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
