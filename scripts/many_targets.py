"""Many targets from one command: which files target.path names, a shard's slice of them, the results table.

`target.path` (target=file or target=image) names one file, or several: a glob ("scans/*.txt", "**" recursive),
a directory (every regular file in it that is not hidden), or a list of any of these. Several files are
designed in one batched `rodnet.design` call by scripts/train.py (`train_many`); each gets its own folder
`targets/<stem>/` of the usual outputs, and the run directory one results.csv and results.md, a row a target.
`target.shard=i/N` (0 <= i < N) takes the i-th of N contiguous slices of the sorted list, so N jobs (a Hydra
multirun: joblib, submitit/SLURM) share a glob and `common.SweepSummary` gathers their tables into one.
"""

from __future__ import annotations

import csv
import glob
import math
import re
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from rodnet import Callback

GLOB_CHARS = re.compile(r"[*?\[]")
# one row per target; e, truth (e_clean), sigma, length and the clamp in the user's units (metrics.json's)
RESULT_COLUMNS = ("path", "folder", "status", "e", "truth", "sigma", "sigma_source", "length", "clamp_x", "clamp_y",
                  "converged", "stable", "reached_by_loading", "iterations", "time_s")
RESULTS_CSV, RESULTS_MD = "results.csv", "results.md"


def target_files(kind: str, path, shard=None) -> list[str] | None:
    """The sorted files that target.path names when it names several, or None for one plain file path.

    A glob, a directory or a list always gives a list (even of one file), so the layout depends on what was
    asked, not on how many files matched. Raises ValueError for a glob or directory with no file in it, or a
    shard on anything but a list of files."""
    if kind not in ("file", "image"):
        if shard is not None:
            raise ValueError(f"target.shard needs target=file or target=image with several files, got target "
                             f"kind {kind!r}")
        return None
    if path is None or path == "???":  # no path: make_target says so
        return None
    entries = list(path) if isinstance(path, (list, tuple)) else [path]
    if not entries or any(not isinstance(p, str) for p in entries):
        raise ValueError(f"target.path must be a file, a glob, a directory or a list of them, got {path!r}")
    several = isinstance(path, (list, tuple)) or any(GLOB_CHARS.search(p) or Path(p).is_dir() for p in entries)
    if not several:
        if shard is not None:
            raise ValueError(f"target.shard={shard!r} needs target.path to name several files (a glob, a directory "
                             f"or a list), got the one file {path!r}")
        return None
    files = []
    for entry in entries:
        if GLOB_CHARS.search(entry):
            found = sorted(p for p in glob.glob(entry, recursive=True) if Path(p).is_file())
            if not found:
                raise ValueError(f"target.path={entry!r} matches no file")
        elif Path(entry).is_dir():
            found = sorted(str(p) for p in Path(entry).iterdir() if p.is_file() and not p.name.startswith("."))
            if not found:
                raise ValueError(f"target.path={entry!r} is a directory with no file in it")
        else:
            found = [entry]  # a missing file is reported as that target's error
        files += found
    return sorted(dict.fromkeys(files))


def parse_shard(shard) -> tuple[int, int] | None:
    """target.shard "i/N" as (i, N), 0 <= i < N; None for none."""
    if shard is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(shard))
    if not m or not int(m.group(1)) < int(m.group(2)):
        raise ValueError(f"target.shard must be i/N with 0 <= i < N (job i of N), got {shard!r}")
    return int(m.group(1)), int(m.group(2))


def shard_range(n: int, shard) -> range:
    """The indices of n sorted files that shard i/N takes: the i-th of N contiguous, near-equal slices."""
    parsed = parse_shard(shard)
    if parsed is None:
        return range(n)
    i, k = parsed
    return range(i * n // k, (i + 1) * n // k)


def folder_names(files: list[str]) -> list[str]:
    """Each file's folder under targets/: its stem, or stem-<index in the sorted list> where two files share a
    stem. Computed on the whole list, so a shard names its files as the unsharded run does."""
    stems = [Path(f).stem or Path(f).name for f in files]
    counts = Counter(stems)
    return [s if counts[s] == 1 else f"{s}-{i}" for i, s in enumerate(stems)]


def result_row(path: str, folder: str, m: dict | None, error: str | None, time_s: float) -> dict:
    """A results row from a target's metrics dict (write_outputs'), or from the error that stopped it."""
    row = dict(path=path, folder=f"targets/{folder}", time_s=time_s)
    if m is None:
        row.update(folder="", status=f"error: {error}", converged=False)
        return row
    given = m.get("sigma")
    clamp = m.get("clamp") or [None, None]
    row.update(status="interrupted" if m.get("interrupted") else "converged" if m["converged"] else "not converged",
               e=m.get("e"), truth=m.get("e_clean"), sigma=given if given is not None else m.get("sigma_estimated"),
               sigma_source=m.get("sigma_source"), length=m.get("length"), clamp_x=clamp[0], clamp_y=clamp[1],
               converged=bool(m["converged"]), stable=m.get("stable"), reached_by_loading=m.get("reached_by_loading"),
               iterations=m.get("iterations"))
    return row


def _csv_cell(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.17g}" if isinstance(v, float) else str(v)


def _md_cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v).replace("|", "\\|")


def write_table(out_dir: Path, rows: list[dict], columns=RESULT_COLUMNS, stem: str = "results") -> None:
    """<stem>.csv (full precision) and <stem>.md (4 significant digits) in out_dir, a row per entry of rows."""
    with (out_dir / f"{stem}.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows([[_csv_cell(r.get(k)) for k in columns] for r in rows])
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_md_cell(r.get(k)) for k in columns) + " |" for r in rows]
    (out_dir / f"{stem}.md").write_text("\n".join(lines) + "\n")


def read_table(path: Path) -> list[dict]:
    with Path(path).open(newline="") as fh:
        return list(csv.DictReader(fh))


class TargetsBar(Callback):
    """One tqdm bar over the targets, through the run's phases: read (each file loaded and fitted), design (the
    targets whose design has stopped, the iteration in the postfix) and write (each target's outputs)."""

    def __init__(self, total: int, enabled: bool = True):
        self.bar = tqdm(total=total, desc="read", unit="target", disable=not enabled, dynamic_ncols=True)
        self.group: list[int] = []  # the targets (rods) of the batch that is running, by its rod index
        self.last: dict[int, int] = {}  # target -> its latest iteration
        self.iterating = False

    def phase(self, desc: str, total: int | None = None) -> None:
        self.bar.reset(total=total)
        self.bar.set_description(desc)
        self.bar.set_postfix()

    def update(self, n: int = 1) -> None:
        self.bar.update(n)

    def refused(self, n: int) -> None:
        """n files refused so far (the read phase counts only the files read; the postfix says the rest)."""
        self.bar.set_postfix(refused=n)

    def on_start(self, info: dict) -> None:
        if self.iterating:  # a new batch (the engine runs one per optimiser or tip-loaded length)
            self.group, self.iterating = [], False
        self.group.append(int(info.get("rod", len(self.group))))

    def rod_of(self, local: int) -> int:
        """The record's rod, numbered in its batch, as the design call's index."""
        return self.group[local] if local < len(self.group) else local

    def on_iteration(self, record) -> None:
        self.iterating = True
        rod = self.rod_of(int(record.rod))
        self.last[rod] = record.iteration
        done = sum(1 for it in self.last.values() if it < record.iteration)  # stopped before this iteration
        if done > self.bar.n:
            self.bar.update(done - self.bar.n)
        self.bar.set_postfix(iteration=record.iteration, refresh=False)

    def on_end(self, result) -> None:
        self.last[int(result.rod)] = -1
        if self.bar.n < self.bar.total:
            self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


class PerTarget(Callback):
    """Hands each target's hooks to its own callback (a TensorBoard writer per target folder)."""

    def __init__(self, callbacks: list, bar: TargetsBar):
        self.callbacks, self.bar = callbacks, bar  # the bar knows which rods the running batch holds

    def on_start(self, info: dict) -> None:
        self.callbacks[int(info["rod"])].on_start(info)

    def on_iteration(self, record) -> None:
        self.callbacks[self.bar.rod_of(int(record.rod))].on_iteration(record)

    def on_end(self, result) -> None:
        self.callbacks[int(result.rod)].on_end(result)
