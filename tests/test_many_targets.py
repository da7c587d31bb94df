"""Many targets from one command (scripts/train.py, target.path a glob, a directory or a list): one batched design
whose per-target outputs equal each file designed alone, scored from what was written in the file's coordinates;
an unreadable file reported by name; shards over joblib gathered into the unsharded table.

Each test runs the CLI itself (a few processes: torch's import dominates); the targets are small (41 points,
gentle shapes) and the sensitivity solves are off (rod.eta_uncertainty=null), so 160 designs stay cheap.
"""

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rodnet.score import score_run
from rodnet.targets import random_target, save_points

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from many_targets import folder_names, parse_shard, shard_range, target_files  # noqa: E402

CHEAP = ["target=file", "figures=false", "tensorboard.enabled=false", "rod.eta_uncertainty=null", "threads=1"]
NUMERIC = ("e", "sigma", "length", "clamp_x", "clamp_y")


def run_cli(*args):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "train.py"), *args], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=600)


def write_targets(folder: Path, seeds, sigma: float = 0.002, n_points: int = 41) -> tuple[list[Path], dict]:
    """Noisy files of the paper's random generator (gentle: coefficients in [-3, 3]); returns the paths and
    each one's clean curve, in the file's coordinates (shifted and scaled: a frame of its own)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths, clean = [], {}
    for seed in seeds:
        curve = 2.0 * random_target(seed=seed, n_points=n_points, coef_range=3.0).points + [1.0, -0.5]
        rng = np.random.default_rng(100 + seed)
        path = save_points(folder / f"t{seed:03d}.txt", curve + 2.0 * sigma * rng.standard_normal(curve.shape))
        paths.append(path)
        clean[str(path)] = curve
    return paths, clean


def read_rows(path: Path) -> list[dict]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def natural_kappa(folder: Path) -> np.ndarray:
    return np.genfromtxt(folder / "natural_shape.csv", delimiter=",", names=True)["kappa0"]


# -- which files ------------------------------------------------------------------------------------------------

def test_paths_globs_directories_lists_and_shards(tmp_path):
    for name in ("b.txt", "a.txt", "c.csv", ".hidden"):
        (tmp_path / name).write_text("0 0\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a.txt").write_text("0 0\n")
    one = str(tmp_path / "a.txt")
    assert target_files("file", one) is None  # one file: today's run, unchanged
    assert target_files("random", None) is None
    assert target_files("file", str(tmp_path / "*.txt")) == [one, str(tmp_path / "b.txt")]
    assert target_files("file", str(tmp_path)) == [one, str(tmp_path / "b.txt"), str(tmp_path / "c.csv")]
    assert target_files("file", [str(tmp_path / "c.csv"), one, one]) == [one, str(tmp_path / "c.csv")]
    assert target_files("image", [one]) == [one]  # a list is many targets, even of one
    assert target_files("file", str(tmp_path / "**" / "a.txt")) == [one, str(tmp_path / "sub" / "a.txt")]
    with pytest.raises(ValueError, match=r"target.path=.*\*\.png' matches no file"):
        target_files("file", str(tmp_path / "*.png"))
    with pytest.raises(ValueError, match="target.shard='0/2' needs target.path to name several files"):
        target_files("file", one, shard="0/2")
    assert folder_names(["x/a.txt", "x/b.txt", "y/a.txt"]) == ["a-0", "b", "a-2"]
    for bad in ("2/2", "1", "-1/3", "a/b"):
        with pytest.raises(ValueError, match="target.shard must be i/N with 0 <= i < N"):
            parse_shard(bad)
    slices = [list(shard_range(10, f"{i}/4")) for i in range(4)]
    assert sum(slices, []) == list(range(10)) and [len(s) for s in slices] == [2, 3, 2, 3]
    assert list(shard_range(2, "0/4")) == []  # more shards than files: some are empty


# -- one batched design ---------------------------------------------------------------------------------------------

def test_a_glob_designs_each_file_as_alone_and_writes_one_table(tmp_path):
    paths, clean = write_targets(tmp_path / "scans", range(6))
    run = tmp_path / "many"
    many = run_cli(*CHEAP, f"target.path={tmp_path / 'scans' / '*.txt'}", "max_iter=4", f"hydra.run.dir={run}")
    assert many.returncode == 0, many.stderr
    assert "6 targets: 6 converged" in many.stdout
    rows = read_rows(run / "results.csv")
    assert [r["path"] for r in rows] == [str(p) for p in paths] and len(rows) == 6
    assert len((run / "results.md").read_text().splitlines()) == 2 + 6
    alone = tmp_path / "alone"  # the same files one by one, each a plain one-file run (today's layout)
    single = run_cli("-m", *CHEAP, f"target.path={','.join(str(p) for p in paths)}", "max_iter=4",
                     f"hydra.sweep.dir={alone}")
    assert single.returncode == 0, single.stderr
    for job, (path, row) in enumerate(zip(paths, rows)):
        folder = run / row["folder"]
        assert folder == run / "targets" / path.stem and (alone / str(job) / "metrics.json").is_file()
        np.testing.assert_allclose(natural_kappa(folder), natural_kappa(alone / str(job)), rtol=0, atol=1e-8)
        # scored from what was written, in the file's coordinates, by the independent scorer
        score = score_run(folder, path, clean=clean[str(path)])
        assert score["e"] == pytest.approx(float(row["e"]), rel=0.05)
        assert score["truth"] < 0.8 * float(row["sigma"]) and row["converged"] == "True"
        assert float(row["length"]) == pytest.approx(2.0, rel=0.02)  # the rod in the file's units


def test_a_directory_with_an_unreadable_file_designs_the_others_and_exits_2(tmp_path):
    paths, _ = write_targets(tmp_path / "scans", range(3))
    bad = tmp_path / "scans" / "t001b.txt"
    bad.write_text("0 0\n1 one\n")
    run = tmp_path / "run"
    out = run_cli(*CHEAP, f"target.path={tmp_path / 'scans'}", "max_iter=4", f"hydra.run.dir={run}")
    assert out.returncode == 2, out.stderr
    assert f"{bad}: error: unreadable points file '{bad}': line 2 is not numeric: '1 one'" in out.stderr
    assert "Traceback" not in out.stderr
    rows = {r["path"]: r for r in read_rows(run / "results.csv")}
    assert len(rows) == 4 and rows[str(bad)]["status"].startswith("error: unreadable points file")
    assert rows[str(bad)]["folder"] == "" and not (run / "targets" / bad.stem).exists()
    for p in paths:
        assert rows[str(p)]["status"] == "converged"
        assert score_run(run / "targets" / p.stem, p)["e"] == pytest.approx(float(rows[str(p)]["e"]), rel=0.05)


# -- past one machine --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [40, pytest.param(160, marks=pytest.mark.slow)])
def test_four_joblib_shards_gather_to_the_unsharded_table(tmp_path, n):
    """4 shards of n targets in all (the slow run: 40 a shard). A batch's size picks its shooting segments, so
    the solves of a shard and of the whole agree to the Newton tolerance (1e-10), not bit for bit."""
    write_targets(tmp_path / "scans", range(n))
    glob = f"target.path={tmp_path / 'scans' / '*.txt'}"
    whole = tmp_path / "whole"
    one = run_cli(*CHEAP, glob, "max_iter=2", f"hydra.run.dir={whole}")
    assert one.returncode in (0, 2), one.stderr
    sweep = tmp_path / "sweep"
    shards = run_cli("-m", "hydra/launcher=joblib", *CHEAP, glob, "max_iter=2", "target.shard=0/4,1/4,2/4,3/4",
                     f"hydra.sweep.dir={sweep}")
    assert shards.returncode == one.returncode, shards.stderr
    expected, gathered = read_rows(whole / "results.csv"), read_rows(sweep / "results.csv")
    assert len(expected) == n and [r["job"] for r in gathered] == [str(j) for j in range(4) for _ in range(n // 4)]
    assert [len(read_rows(sweep / str(j) / "results.csv")) for j in range(4)] == [n // 4] * 4
    for want, got in zip(expected, gathered):
        assert {k: got[k] for k in want if k not in NUMERIC + ("time_s",)} == \
               {k: want[k] for k in want if k not in NUMERIC + ("time_s",)}
        for k in NUMERIC:
            assert float(got[k]) == pytest.approx(float(want[k]), rel=1e-7, abs=1e-9), (want["path"], k)
    summary = read_rows(sweep / "summary.csv")
    assert [r["overrides"].split()[-1] for r in summary] == [f"target.shard={j}/4" for j in range(4)]
