"""What does the spatial model cost a rod against the planar one, and what memory does it take?

Question (issue 29): on the same planar problems, the spatial model (forced, `SolverOptions(model="spatial")`)
against the planar model, per rod, at several batch sizes (goal: <= 3x the planar); and the peak memory of the
spatial solve at 10 000 rods of 201 nodes (goal: <= 4 GB, linear in the nodes).

The problems: B rods hanging under gravity with kappa0 = a + b s (a in [-2, 2], b in [-3, 3]) and eta in [1, 15],
solved from the natural shape (continuation included), RK4 on N nodes. Timings are the best of --repeats calls
(one thread). Memory is the peak resident set (VmHWM, reset just before the call) of a fresh process running one
call, minus its resident set then: one Newton step (a shooting evaluation and
its block solve) at --memory-rods, which a full solve holds a few times over at its peak (it keeps a few
evaluations alive), and a full solve at --memory-solve-rods.

Writes docs/results/spatial_forward.md. Example (a few minutes on 2 shared cores):

    OMP_NUM_THREADS=1 python benchmarks/bench_spatial_forward.py --rods 1 100 1000 --nodes 101 \
        --memory-rods 10000 --memory-nodes 101 201 --memory-solve-rods 1000
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time, fmt, markdown_table  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "spatial_forward.md"


def problems(b: int, n: int, seed: int = 0):
    """kappa0 (B, N) and the Scene of B planar hanging rods."""
    from rodnet import Scene

    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    kappa = (torch.rand(b, 1, generator=g, dtype=torch.float64) * 4 - 2) + (
        torch.rand(b, 1, generator=g, dtype=torch.float64) * 6 - 3) * s
    eta = torch.rand(b, generator=g, dtype=torch.float64) * 14 + 1
    return kappa, Scene(eta=eta)


def run_solve(b: int, n: int, model: str):
    from rodnet import SolverOptions, solve

    kappa, scene = problems(b, n)
    return solve(kappa, scene, options=SolverOptions(model=model))


def run_step(b: int, n: int, model: str):
    """One Newton evaluation and its block solve at the natural shape (eta as given)."""
    from rodnet import SolverOptions
    from rodnet.blocks import solve_newton
    from rodnet.shooting import prepare

    kappa, scene = problems(b, n)
    model_, _, sh = prepare(kappa, scene, SolverOptions(model=model))
    with torch.no_grad():
        z = sh.natural_starts(model_.kappa0, b)
        ev = sh.evaluate(z, sh.eta, torch.arange(b))
        solve_newton(ev.blocks, sh.c, -ev.residual[..., None])


def status_kb(field: str) -> int:
    """A /proc/self/status field in kB (VmRSS: resident now; VmHWM: its peak since the last reset)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def reset_peak() -> int:
    """Reset the peak resident set to the current one (Linux: 5 > /proc/self/clear_refs) and return it (kB).

    Why: the imports' own peak would otherwise hide any call that needs less than it.
    """
    Path("/proc/self/clear_refs").write_text("5")
    return status_kb("VmRSS")


def memory(kind: str, b: int, n: int, model: str) -> float:
    """Peak RSS growth (GB) of a fresh process running one `run_solve` or `run_step`."""
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
            f"import torch; torch.set_num_threads(1); import bench_spatial_forward as b; import rodnet.shooting; "
            f"b.run_{kind}(2, 11, {model!r}); "  # imports and first-call allocations are not the batch's
            f"base = b.reset_peak(); "
            f"b.run_{kind}({b}, {n}, {model!r}); "
            f"print((b.status_kb('VmHWM') - base) / 1e6)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rods", type=int, nargs="+", default=[1, 1000, 10000])
    ap.add_argument("--nodes", type=int, default=201)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--memory-rods", type=int, default=10000)
    ap.add_argument("--memory-nodes", type=int, nargs="+", default=[101, 201])
    ap.add_argument("--memory-solve-rods", type=int, default=0,
                    help="also the peak of a full solve at this many rods (0: none)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)

    rows, raw = [], []
    for b in args.rods:
        reps = args.repeats if b <= 100 else 1
        tp, sp = best_time(lambda: run_solve(b, args.nodes, "planar"), reps, warmup=b <= 100)
        ts, ss = best_time(lambda: run_solve(b, args.nodes, "spatial"), reps, warmup=b <= 100)
        err = float((sp.positions - ss.positions[..., :2]).abs().max())
        rows.append([b, args.nodes, fmt(tp), fmt(ts), fmt(1e3 * tp / b, ".2f"), fmt(1e3 * ts / b, ".2f"),
                     fmt(ts / tp, ".2f"), f"{int(sp.converged.sum())}/{int(ss.converged.sum())}", fmt(err, ".1e")])
        raw.append(dict(rods=b, nodes=args.nodes, planar_s=tp, spatial_s=ts, max_position_difference=err))
        print(rows[-1], flush=True)

    mem_rows = []
    cases = [("step", args.memory_rods)] + ([("solve", args.memory_solve_rods)] if args.memory_solve_rods else [])
    for kind, rods in cases:
        for n in args.memory_nodes:
            mp = memory(kind, rods, n, "planar")
            ms = memory(kind, rods, n, "spatial")
            mem_rows.append([rods, n, "one Newton step" if kind == "step" else "full solve", fmt(mp, ".2f"),
                             fmt(ms, ".2f")])
            raw.append(dict(rods=rods, nodes=n, kind=kind, planar_gb=mp, spatial_gb=ms))
            print(mem_rows[-1], flush=True)

    cmd = "python benchmarks/bench_spatial_forward.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = "\n".join([
        "# The spatial model's forward cost and memory against the planar model's",
        "",
        f"Written by `{cmd.strip()}` (OMP_NUM_THREADS=1, one torch thread, on the shared 2-core CPU machine).",
        "Same planar problems for both models (gravity, kappa0 = a + b s, eta in [1, 15], from the natural shape;",
        "the spatial model forced with `SolverOptions(model=\"spatial\")`). Goal: spatial <= 3x planar a rod.",
        "",
        markdown_table(["rods", "N", "planar (s)", "spatial (s)", "planar ms/rod", "spatial ms/rod", "spatial/planar",
                        "converged (p/s)", "max |dx|"], rows),
        "",
        "Peak resident memory growth (GB) of one Newton step (one shooting evaluation and its block solve) and of a",
        "full solve; goal <= 4 GB at 10 000 rods of 201 nodes, linear in the nodes.",
        "",
        markdown_table(["rods", "N", "measured", "planar (GB)", "spatial (GB)"], mem_rows),
        "",
        "Raw:",
        "",
        "```json",
        json.dumps(raw, indent=1),
        "```",
        "",
    ])
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
