"""End-to-end seconds of the command line and of a phone-sized photo: python benchmarks/bench_cli.py [--runs 5]

Two measurements, side by side in one run (issue 20, "Seconds end to end"):

1. `python scripts/train.py` with its defaults, into a fresh run directory, against `python -c "import torch"`:
   the commands alternate, --runs times each (after one uncounted round that warms the file cache), and the
   medians of their wall and CPU (user + system, the figure worker's included) times and the ratios are
   printed. The wall-time ratio on an idle machine is the figure of merit; on a machine shared with other work
   the CPU ratio is the steadier one. Three more commands in the same rounds show what the time is made of
   (PARTS): the libraries a default run needs, imported and nothing else; train.py's start (imports and
   Hydra's config, --cfg job); the run without figures and TensorBoard; `import torch` without the
   interpreter's teardown (os._exit) and train.py with it (RODNET_FAST_EXIT=0: a run otherwise leaves without
   it, docs/architecture.md "Leaving"). --compare DIR times another
   checkout's train.py (e.g. an older commit) in the same rounds.
2. A 36-megapixel photo (6000 x 6000 px, one dark stroke 25 px wide, camera effects, JPEG at quality 90) is
   rendered to a file, then traced (`trace_image` on the file) in a fresh interpreter --photo-runs times: the
   trace's wall time (reading and decoding the JPEG included), the process's peak resident memory (its
   interpreter and imports included; their share is printed too) and the traced centreline's accuracy
   against the drawn one.

Writes nothing outside a temporary directory; prints a Markdown table (and --json PATH writes the figures).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

TRACE_CHILD = """
import json, sys, time
import numpy as np
from rodnet.targets.image import trace_image
def hwm():  # the process's peak resident memory (MB); ru_maxrss would include the parent's, from before exec
    line = next(x for x in open("/proc/self/status") if x.startswith("VmHWM:"))
    return int(line.split()[1]) / 1024
before = hwm()
t0 = time.perf_counter()
pts, info = trace_image(sys.argv[1], n_points=401, return_info=True, progress=False)
wall = time.perf_counter() - t0
peak = hwm()
np.save(sys.argv[2], pts)
print(json.dumps(dict(wall_s=wall, peak_mb=peak, imports_mb=before, work_scale=info["work_scale"],
                      stroke_width_px=info["stroke_width_px"], traced_length_px=info["traced_length_px"])))
"""


# What the default run's time is made of: the libraries it needs, imported and nothing else; train.py's start
# (its imports and Hydra's composition of the config, then exit: --cfg job); the run without figures and TensorBoard
PARTS = {"stack": (["-c", "import torch, hydra, scipy.linalg, scipy.interpolate, matplotlib.figure, "
                          "torch.utils.tensorboard"], {}),
         "start": (["scripts/train.py", "--cfg", "job"], {}),
         "lean": (["scripts/train.py", "figures=false", "tensorboard.enabled=false"], {}),
         "torch_exit": (["-c", "import torch, os; os._exit(0)"], {}),
         "teardown": (["scripts/train.py"], {"RODNET_FAST_EXIT": "0"})}
PART_LABELS = {"stack": 'python -c "import torch, hydra, scipy.linalg, scipy.interpolate, matplotlib.figure, '
                        'torch.utils.tensorboard" (the libraries a default run needs)',
               "start": "python scripts/train.py --cfg job (imports and Hydra's config, no run)",
               "lean": "python scripts/train.py figures=false tensorboard.enabled=false",
               "torch_exit": 'python -c "import torch, os; os._exit(0)" (import torch, without the interpreter\'s '
                             'teardown)',
               "teardown": "RODNET_FAST_EXIT=0 python scripts/train.py (defaults, with the interpreter's teardown)"}


def timed(cmd: list[str], cwd: Path, env: dict | None = None) -> tuple[float, float]:
    """(wall, CPU) seconds of one command run in cwd, with cwd's rodnet first on the path. CPU is user + system
    time of the process and its threads: on a machine shared with other work it grows far less than wall."""
    import os
    import resource

    env = {**os.environ, **(env or {}), "PYTHONPATH": f"{cwd}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {out.returncode}: {out.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def cli_times(runs: int, tmp: Path, compare: Path | None = None) -> dict:
    """Medians (wall and CPU) of the two commands, alternating; with compare (another checkout of rodnet), its
    train.py too."""
    cmds = {"import_torch": ([sys.executable, "-c", "import torch"], ROOT, {}),
            "train": ([sys.executable, "scripts/train.py"], ROOT, {})}
    for name, (cmd, env) in PARTS.items():
        cmds[name] = ([sys.executable, *cmd], ROOT, env)
    if compare:
        cmds["compare"] = ([sys.executable, "scripts/train.py"], compare, {})
    times = {k: [] for k in cmds}
    for i in range(runs + 1):  # the first round warms the file cache and is not counted
        for name, (cmd, cwd, env) in cmds.items():
            extra = [f"hydra.run.dir={tmp / f'{name}{i}'}"] if "scripts/train.py" in cmd else []
            t = timed(cmd + extra, cwd, env)
            if i:
                times[name].append(t)
    out = dict(runs=runs, compare=str(compare) if compare else None)
    for name, ts in times.items():
        out[f"{name}_s"] = statistics.median(w for w, _ in ts)
        out[f"{name}_cpu_s"] = statistics.median(c for _, c in ts)
        out[f"{name}_all"] = ts
    for name in [k for k in cmds if k != "import_torch"]:
        out[f"{name}_ratio"] = out[f"{name}_s"] / out["import_torch_s"]
        out[f"{name}_cpu_ratio"] = out[f"{name}_cpu_s"] / out["import_torch_cpu_s"]
    return out


def photo_times(runs: int, tmp: Path, size: int = 6000, width_px: float = 25.0) -> dict:
    import numpy as np
    from PIL import Image

    from rodnet.targets import make_target
    from rodnet.targets.geometry import chord_length, distance_to_polyline
    from rodnet.targets.image import render_stroke

    t0 = time.perf_counter()
    img, truth = render_stroke(make_target("random", seed=1, n_points=4001).points, shape=(size, size),
                               width_px=width_px, margin_px=300, jpeg_quality=None, specks=20, seed=3)
    path = tmp / "photo36mp.jpg"
    Image.fromarray(img).save(path, format="JPEG", quality=90)
    render_s = time.perf_counter() - t0
    del img
    rows = []
    for i in range(runs):
        out = subprocess.run([sys.executable, "-c", TRACE_CHILD, str(path), str(tmp / f"pts{i}.npy")], cwd=ROOT,
                             capture_output=True, text=True)
        if out.returncode != 0:
            raise RuntimeError(f"tracing failed: {out.stderr[-2000:]}")
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    pts = np.load(tmp / "pts0.npy")
    length = float(chord_length(truth)[-1])
    rms = float(np.sqrt(np.mean(distance_to_polyline(pts, truth) ** 2)))
    return dict(size=[size, size], megapixels=size * size / 1e6, stroke_width_px=width_px, file_mb=path.stat().st_size
                / 1e6, render_s=render_s, runs=runs, trace_s=statistics.median(r["wall_s"] for r in rows),
                trace_all=[r["wall_s"] for r in rows], peak_mb=max(r["peak_mb"] for r in rows),
                imports_mb=rows[0]["imports_mb"], work_scale=rows[0]["work_scale"],
                traced_width_px=rows[0]["stroke_width_px"], length_px=length,
                length_rel_error=rows[0]["traced_length_px"] / length - 1, rms_px=rms, rms_over_length=rms / length)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="runs of each command (medians)")
    ap.add_argument("--photo-runs", type=int, default=3, help="traces of the 36 MP photo (median time)")
    ap.add_argument("--skip-cli", action="store_true", help="only the photo")
    ap.add_argument("--skip-photo", action="store_true", help="only the command line")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--compare", type=Path, default=None,
                    help="another checkout of rodnet (e.g. an older commit) whose train.py is timed alongside")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.photo_runs < 1:
        raise SystemExit("error: --runs and --photo-runs must be >= 1")
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_cli:
            result["cli"] = c = cli_times(args.runs, Path(tmp), args.compare)
            print("| command | median wall time (s) | x import torch | median CPU time (s) | x import torch |\n"
                  "|---|---|---|---|---|")
            print(f"| python -c \"import torch\" | {c['import_torch_s']:.2f} | 1 | {c['import_torch_cpu_s']:.2f} | 1 |")
            rows = [("train", "python scripts/train.py (defaults)"), *PART_LABELS.items()]
            if args.compare:
                rows.append(("compare", f"{args.compare}/scripts/train.py (defaults)"))
            for key, label in rows:
                print(f"| {label} | {c[f'{key}_s']:.2f} | {c[f'{key}_ratio']:.2f} | {c[f'{key}_cpu_s']:.2f} | "
                      f"{c[f'{key}_cpu_ratio']:.2f} |")
            print(f"\n(medians of {c['runs']} alternating runs)\n")
        if not args.skip_photo:
            result["photo"] = p = photo_times(args.photo_runs, Path(tmp))
            print("| photo | trace (s) | peak memory (MB) | of which imports (MB) | work scale | length error "
                  "| RMS distance (px) |\n|---|---|---|---|---|---|---|")
            print(f"| {p['size'][0]} x {p['size'][1]} px ({p['megapixels']:.0f} MP), stroke {p['stroke_width_px']:g}"
                  f" px, JPEG {p['file_mb']:.1f} MB | {p['trace_s']:.2f} | {p['peak_mb']:.0f} | {p['imports_mb']:.0f} "
                  f"| {p['work_scale']} | {p['length_rel_error']:+.1e} | {p['rms_px']:.2f} |")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
