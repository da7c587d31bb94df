"""The command line as users run it, with its defaults on: the figure worker and TensorBoard images, as a subprocess
(issue 32 §0). Once a run of 90 iterations hung forever here: the run blocked writing a job to the worker, while
the worker blocked writing TensorBoard pixels back that nobody read. These runs send far more than a pipe holds.

Each run is its own process group (as a shell's job is), so that Ctrl-C can be sent as a terminal sends it, and so
that a process left behind can be seen.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

from rodnet.report import FIGURES, TABLES

ROOT = Path(__file__).resolve().parents[1]
# No stop but max_iter, a small grid: a run of exactly max_iter iterations, each with two TensorBoard images.
FIXED = ["optimizer=adam", "stopping.rel_tol=0", "stopping.discrepancy=null", "solver.n_nodes=41",
         "tensorboard.every=1"]


def start(tmp_path: Path, *args: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k not in ("HYDRA_FULL_ERROR", "RODNET_FIGURE_WORKER")}
    log = open(tmp_path / "stderr.txt", "w")
    return subprocess.Popen([sys.executable, str(ROOT / "scripts" / "train.py"), *args,
                             f"hydra.run.dir={tmp_path / 'run'}"], cwd=tmp_path, env=env, stdout=log, stderr=log,
                            stdin=subprocess.DEVNULL, start_new_session=True)


def finish(proc: subprocess.Popen, tmp_path: Path, timeout: float) -> int:
    """The run's exit status; a run still going after timeout is killed (its whole group) and fails the test."""
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        pytest.fail(f"the run hung (killed after {timeout} s): {stderr(tmp_path)[-800:]}")


def stderr(tmp_path: Path) -> str:
    return (tmp_path / "stderr.txt").read_text(errors="replace")


def wait_for_iteration(proc: subprocess.Popen, tmp_path: Path, k: int, timeout: float = 120.0) -> None:
    """Wait until the progress bar shows iteration k or later."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        done = [int(m) for m in re.findall(r"design:.*?\|\s*(\d+)/\d+ \[", stderr(tmp_path))]
        if done and max(done) >= k:
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended (exit {proc.returncode}) before iteration {k}: {stderr(tmp_path)[-800:]}")
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    pytest.fail(f"no iteration {k} within {timeout} s: {stderr(tmp_path)[-800:]}")


def left_behind(pgid: int) -> list[str]:
    """Live (not zombie) processes of the run's group."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2:].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            out.append(f"pid {stat.parent.name} ({text[text.index('(') + 1:text.rindex(')')]})")
    return out


def images(run: Path) -> dict[str, list[int]]:
    """The steps of every TensorBoard image the run wrote, by tag, read raw from its event files (not through
    EventAccumulator, which purges events it takes for a restart's)."""
    out: dict[str, list[int]] = {}
    for events in sorted((run / "tensorboard").rglob("events.out.tfevents.*")):
        for event in EventFileLoader(str(events)).Load():
            for value in event.summary.value:
                if value.HasField("image") or value.metadata.plugin_data.plugin_name == "images":
                    out.setdefault(value.tag, []).append(event.step)
    return out


def children(pid: int) -> list[int]:
    return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def assert_all_outputs(run: Path) -> dict:
    missing = [f for f in (*FIGURES, *TABLES, "metrics.json") if not (run / f).is_file()]
    assert not missing, f"missing outputs {missing}"
    return json.loads((run / "metrics.json").read_text())


def test_a_run_sending_many_images_finishes_and_leaves_no_process(tmp_path):
    """60 images of about 0.5 MB each go back through the worker's pipe (the old code hung at 18)."""
    proc = start(tmp_path, *FIXED, "max_iter=30")
    rc = finish(proc, tmp_path, timeout=240)
    assert rc == 2, stderr(tmp_path)[-800:]  # max_iter is not convergence: exit 2, said so
    assert "NOT converged (max_iter) after 30 iterations" in stderr(tmp_path)
    m = assert_all_outputs(tmp_path / "run")
    assert m["stop_reason"] == "max_iter" and not m["interrupted"]
    assert images(tmp_path / "run") == {"shape/deformed": list(range(1, 31)), "shape/kappa0": list(range(1, 31))}
    assert "figure worker stopped" not in stderr(tmp_path)
    assert left_behind(proc.pid) == []  # the worker has exited too


def test_ctrl_c_midway_writes_every_output_and_exits_130(tmp_path):
    proc = start(tmp_path, *FIXED, "max_iter=100000")
    wait_for_iteration(proc, tmp_path, 12)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: to the run and its worker alike
    rc = finish(proc, tmp_path, timeout=120)
    assert rc == 130, stderr(tmp_path)[-800:]
    m = assert_all_outputs(tmp_path / "run")
    assert m["interrupted"] and not m["converged"] and m["stop_reason"] == "interrupted"
    shots = images(tmp_path / "run")["shape/deformed"]
    assert len(shots) >= 12 and shots == sorted(shots)
    assert left_behind(proc.pid) == []


def test_a_worker_that_dies_midway_falls_back_to_drawing_in_the_run(tmp_path):
    proc = start(tmp_path, *FIXED, "max_iter=25")
    wait_for_iteration(proc, tmp_path, 5)
    workers = children(proc.pid)
    assert len(workers) == 1, workers  # the figure worker
    os.kill(workers[0], signal.SIGKILL)
    rc = finish(proc, tmp_path, timeout=240)
    assert rc == 2, stderr(tmp_path)[-800:]
    assert "the figure worker stopped" in stderr(tmp_path) and "drawing in this process" in stderr(tmp_path)
    assert_all_outputs(tmp_path / "run")
    png = (tmp_path / "run" / "deformed_shape.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    # every image is there, those after the death drawn in the run itself
    assert images(tmp_path / "run") == {"shape/deformed": list(range(1, 26)), "shape/kappa0": list(range(1, 26))}
    assert left_behind(proc.pid) == []


@pytest.mark.slow
def test_500_iterations_with_images_every_10_finish(tmp_path):
    """The issue's own case: 500 iterations, TensorBoard images every 10."""
    proc = start(tmp_path, *FIXED, "max_iter=500", "tensorboard.every=10")
    assert finish(proc, tmp_path, timeout=900) == 2, stderr(tmp_path)[-800:]
    assert_all_outputs(tmp_path / "run")
    assert images(tmp_path / "run")["shape/deformed"] == list(range(10, 501, 10))
    assert left_behind(proc.pid) == []
