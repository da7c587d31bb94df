"""Rods in space, what they cost: python benchmarks/bench_spatial.py [--repeats 3] [--no-write]

The question: how long does the direct inverse in space (`rodnet.direct_u0_space`, docs/physics.md §8) take for
a batch of measured strands (goal: 10 000 strands of 100 nodes in <= 0.5 s on the project's 2-core CPU), and how
close does its design, solved again by the independent reference, come to its target? The answer's page:
docs/results/spatial.md, which this script writes (--no-write: print only).

Each row of the page is one function (`row_*`) returning its table's cells, so rows of other questions (the
spatial model's forward cost against the planar one's, its memory) are added as functions beside these.
Timing: the best of `repeats` calls (wall clock, and the process's CPU time, which other jobs on a shared machine
inflate less), after one untimed call that builds the stencils; the load average is printed with the table.
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

import rodnet
from rodnet.reference import bvp_reference_spatial

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table

PAGE = Path(__file__).resolve().parent.parent / "docs" / "results" / "spatial.md"
SCENE = {"eta": 30.0, "b2": 2.0, "twist_ratio": 0.5, "tip": (0.1, 0.2, -0.15),
         "clamp_frame": Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix().T}


def strands(b: int, n: int, seed: int = 0) -> torch.Tensor:
    """B helices at arc length (B, N, 3), each with its own radius, pitch and orientation: hair-like strands."""
    g = torch.Generator().manual_seed(seed)
    a, c = 0.05 + 0.3 * torch.rand(b, 1, generator=g), 0.05 + 0.3 * torch.rand(b, 1, generator=g)
    t = torch.linspace(0.0, 1.0, n, dtype=torch.float64)[None] / torch.hypot(a, c)
    local = torch.stack([a * (torch.cos(t) - 1.0), a * torch.sin(t), c * t], -1)
    turn = torch.from_numpy(Rotation.random(b, random_state=seed).as_matrix())
    return local @ turn.transpose(1, 2)


def best_of(fn, repeats: int) -> tuple[float, float]:
    """(wall, CPU) seconds: the best of `repeats` calls of fn after one untimed call."""
    fn()
    wall = cpu = math.inf
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall, cpu = min(wall, time.perf_counter() - w), min(cpu, time.process_time() - c)
    return wall, cpu


def row_direct(b: int, n: int, repeats: int, threads: int = 1) -> list:
    """The direct inverse of B strands of N nodes (positions, the measured-data version), b2 = 2, eta = 30, on
    `threads` torch threads."""
    pos = strands(b, n)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        wall, cpu = best_of(lambda: rodnet.direct_u0_space(pos, 30.0, b2=2.0, twist_ratio=0.5), repeats)
    finally:
        torch.set_num_threads(before)
    goal = "≤ 0.5 s" if (b, n) == (10_000, 100) else ""
    return [f"{b:,}".replace(",", " "), n, threads, f"{wall:.3f}", f"{cpu:.3f}", f"{wall / b * 1e6:.1f}", goal]


def smooth_target(sol):
    def curve(s):
        d = sol(s.numpy())
        omega = d["u"][0] * d["d1"] + d["u"][1] * d["d2"] + d["u"][2] * d["d3"]
        return [torch.from_numpy(np.ascontiguousarray(v.T))[None]
                for v in (d["r"], d["d3"], np.cross(omega, d["d3"], axis=0))]
    return curve


def row_round_trip(sol, n: int, given: str) -> list:
    """A design's error solved again: the target from the reference's forward solve (SCENE, a spatial rest
    shape), given as a smooth callable or as positions at n nodes; its u0 (cubic spline through the nodes)
    solved again by the reference; the largest distance between the two centrelines."""
    kw = {k: v for k, v in SCENE.items() if k != "eta"}
    if given == "smooth":
        inverse = rodnet.direct_u0_space(smooth_target(sol), SCENE["eta"], n_nodes=n, **kw)
    else:
        s = np.linspace(0.0, 1.0, n)
        inverse = rodnet.direct_u0_space(torch.from_numpy(np.ascontiguousarray(sol(s)["r"].T))[None],
                                         SCENE["eta"], **kw)
    fit = CubicSpline(inverse.s.numpy(), inverse.u0[0].numpy(), axis=0)
    again = bvp_reference_spatial(lambda s: fit(np.asarray(s)).T, SCENE["eta"], n_eta=8, n_mesh=201,
                                  **dict(kw, clamp_frame=inverse.frame[0, 0].numpy()))
    s_eval = np.linspace(0.0, 1.0, 1001)
    return [given, n, f"{np.abs(again(s_eval)['r'] - sol(s_eval)['r']).max():.1e}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-write", action="store_true", help="print the page, do not write it")
    args = ap.parse_args()
    torch.set_num_threads(1)
    load = os.getloadavg()[0]
    timing = [row_direct(b, n, args.repeats, k) for b, n, k in ((1_000, 100, 1), (10_000, 100, 1), (10_000, 100, 2))]
    load_after = os.getloadavg()[0]
    sol = bvp_reference_spatial(lambda s: np.vstack([1.5 + np.sin(2.0 * np.asarray(s)), -0.8 + 1.2 * np.asarray(s),
                                                     0.6 * np.cos(np.asarray(s))]),
                                **SCENE, n_eta=8, n_mesh=201)
    trips = [row_round_trip(sol, n, given) for given in ("smooth", "nodes") for n in (51, 101, 201)]
    page = "\n".join([
        "# Rods in space: the direct inverse's cost and accuracy",
        "",
        "How long does the direct inverse in space take for a batch of strands, and how close does its design come "
        "to its target when the independent reference solves it again? (docs/physics.md §8)",
        "",
        "Regenerate: `python benchmarks/bench_spatial.py` (writes this page).",
        "",
        f"## The direct inverse for a batch of strands (torch {torch.__version__}, float64; best of {args.repeats})",
        "",
        "Strands: helices at arc length with random radius, pitch and orientation, given as positions at N nodes "
        "(the measured-data version: degree-8 local stencils); b2 = 2, twist_ratio 0.5, eta = 30, gravity. Wall "
        "and CPU time are the best of the repeats after one untimed call. The machine is shared: the 1-minute load "
        f"average was {load:.1f} before the rows and {load_after:.1f} after, on {os.cpu_count()} cores, so the "
        "wall time includes waiting for a core and the CPU time is the closer measure of the code's own cost.",
        "",
        markdown_table(["strands", "nodes", "threads", "wall s", "CPU s (all threads)", "wall µs / strand", "goal"],
                       timing),
        "",
        "## A design solved again",
        "",
        "The target: the reference's forward solve (`rodnet.reference.bvp_reference_spatial`, collocation to "
        "1e-10) of a spatial rest shape u0 = (1.5 + sin 2s, -0.8 + 1.2 s, 0.6 cos s) at eta = 30 with gravity, "
        "a tip force (0.1, 0.2, -0.15), b2 = 2, twist_ratio 0.5 and a tilted clamp. The design's u0 on N nodes "
        "(a cubic spline between them) solved again by the reference from the design's clamp frame; the "
        "largest distance between the two centrelines over 1001 points. `smooth`: the target as a callable "
        "(r, r' = d3, r'' = omega x d3 from the forward solve's states); `nodes`: its positions at the N nodes only.",
        "",
        markdown_table(["target given as", "N", "largest distance to the target"], trips),
        "",
    ])
    print(page)
    if not args.no_write:
        PAGE.write_text(page)


if __name__ == "__main__":
    main()
