"""Round trip: export a rodnet design for PyElastica, let it hang there, and measure how far it is from rodnet's.

    python scripts/roundtrip_pyelastica.py                       # random target (seed 0), eta = 10, 40 and 80 elements
    python scripts/roundtrip_pyelastica.py --loads tip_force     # plus configs/loads/tip_force.yaml as EndpointForces
    python scripts/roundtrip_pyelastica.py --elements 60 120 --damping 7 --time 4 --safety 0.5

The design is `rodnet.design` on the default train target (configs/target/random.yaml, noise sigma 0.001, seed 0).
It is exported with `rodnet.export_design(..., formats=["pyelastica"])`, and the rod is built by the build_rod.py
written next to the .npz, clamped, loaded (gravity, the tip load) and damped (`AnalyticalLinearDamper`, uniform) from
its natural shape to rest with PositionVerlet. Printed per element count: the largest and mean distance between
PyElastica's nodes and rodnet's deformed shape at the same arc length (relative to the clamp, in units of L), the
largest speed left at the end, the steps and the wall time; then the observed order between the counts.

Needs the `sim` extra (pip install -e '.[sim]'). The choices and what they cost are in docs/pyelastica.md §4.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

import rodnet
from rodnet.curve import hermite_curve
from rodnet.scene import STANDARD_GRAVITY, make_effect
from rodnet.targets import make_target, measure

ROOT = Path(__file__).resolve().parents[1]
LOADS = ("gravity", "tip_force", "tip_follower")


def effects_of(loads: str) -> tuple:
    """The effects of configs/loads/<loads>.yaml, as train.py builds them."""
    if loads not in LOADS:
        raise ValueError(f"loads must be one of {LOADS}, got {loads!r}")
    cfg = OmegaConf.load(ROOT / "configs" / "loads" / f"{loads}.yaml")
    return tuple(make_effect(**OmegaConf.to_container(e)) for e in cfg.effects)


def default_design(eta: float = 10.0, loads: str = "gravity", seed: int = 0):
    """rodnet.design on train.py's default target: the random one (degree 5, coefficients in [-10, 10]), sigma 0.001."""
    target = measure(make_target("random", degree=5, coef_range=10.0, n_points=101, seed=seed), sigma=0.001,
                     seed=seed)
    return rodnet.design(target, eta, effects=effects_of(loads), baselines=False)


def load_build_rod(path: Path):
    """The build_rod.py an export wrote, as a module."""
    spec = importlib.util.spec_from_file_location(f"build_rod_{abs(hash(str(path)))}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def slowest_rate(data: dict) -> float:
    """omega_1 = 1.875^2 sqrt(EI / (rho A L^4)) = 3.516 sqrt(g / eta) / L^2 (1/s), the straight cantilever's
    first bending mode: it sets the damping and the time to rest."""
    g = float(np.linalg.norm(data["gravity"])) or STANDARD_GRAVITY
    return 1.875**2 * math.sqrt(g / float(data["eta"])) / float(data["length"]) ** 2


def time_step(data: dict, n_elements: int, radius: float, safety: float) -> float:
    """safety * min(r, dx^2 / r) / c, c = sqrt(E / rho): the shear-rotation mode (r / c) and the shortest bending
    wave (dx^2 / (r c)) bound PositionVerlet's step (docs/pyelastica.md §4)."""
    dx = float(data["length"]) / n_elements
    scale = (float(data["radius"]) / radius) ** 2  # build_rod keeps E r^4 and rho r^2: c scales as r0 / r
    c = math.sqrt(float(data["youngs_modulus"]) * scale / float(data["density"]))
    return safety * min(radius, dx * dx / radius) / c


def relax(build, data: dict, n_elements: int, damping: float, final_time: float, safety: float,
          radius: float | None = None) -> dict:
    """Hang the exported rod in PyElastica. Returns s (n + 1,), positions (n + 1, 2), steps, wall_s, speed."""
    import elastica as ea

    class Simulator(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    radius = float(data["radius"]) if radius is None else float(radius)
    rod = build.build_rod(data, n_elements, radius=radius)
    sim = Simulator()
    sim.append(rod)
    build.add_to(sim, rod, data)
    dt = time_step(data, n_elements, radius, safety)
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=damping, time_step=dt)
    sim.finalize()
    steps = int(math.ceil(final_time / dt))
    t0 = time.perf_counter()
    ea.integrate(ea.PositionVerlet(), sim, steps * dt, steps, progress_bar=False)
    return dict(s=np.linspace(0.0, float(data["length"]), n_elements + 1), steps=steps, dt=dt,
                positions=rod.position_collection[:2].T.copy(), wall_s=time.perf_counter() - t0,
                speed=float(np.abs(rod.velocity_collection).max()))


def distances(result, s, positions, clamp) -> np.ndarray:
    """|PyElastica node - rodnet's deformed rod at the same s| (n + 1,), both relative to their clamp."""
    sol = result.solution
    h = float(result.s[1] - result.s[0])
    ref = hermite_curve(h, sol.x[:1], sol.y[:1], sol.theta[:1], torch.as_tensor(s, dtype=sol.x.dtype)[None])[0]
    ref = ref.numpy() - np.array([float(sol.x[0, 0]), float(sol.y[0, 0])])
    return np.linalg.norm(positions - np.asarray(clamp)[:2] - ref, axis=1)


def roundtrip(result, effects, elements=(40, 80), damping: float | None = None, final_time: float | None = None,
              safety: float = 0.5, radius: float | None = None, out_dir=None) -> dict:
    """Export `result` for PyElastica and relax it at each element count (the design is in metres, L = result's).

    damping (1/s) defaults to 2 omega_1 (critical for the first mode), final_time (s) to 14 / omega_1.
    Returns {"rows": [{n, max, mean, steps, dt, wall_s, speed, at_rest}], "order_max", "order_mean", "damping",
    "time", "radius"}; distances are in units of L. at_rest: the largest speed left is below 1e-3 L omega_1 (the
    first mode's at an amplitude of 1e-3 L), and finite; a blown-up (too large dt) run is not at rest.
    """
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(out_dir or tmp)
        written = rodnet.export_design(result, out, formats=["pyelastica"], tolerances=False, effects=effects)
        build = load_build_rod(written["build_rod"])
        data = build.load(written["pyelastica"])
    rate = slowest_rate(data)
    damping = 2.0 * rate if damping is None else float(damping)
    final_time = 14.0 / rate if final_time is None else float(final_time)
    length = float(data["length"])
    rows = []
    for n in elements:
        run = relax(build, data, int(n), damping, final_time, safety, radius)
        d = distances(result, run["s"], run["positions"], data["clamp_position"]) / length
        rows.append(dict(n=int(n), max=float(d.max()), mean=float(d.mean()), steps=run["steps"], dt=run["dt"],
                         wall_s=run["wall_s"], speed=run["speed"],
                         at_rest=bool(math.isfinite(run["speed"]) and run["speed"] < 1e-3 * length * rate)))
    out = dict(rows=rows, damping=damping, time=final_time, radius=float(data["radius"]) if radius is None else radius)
    if len(rows) >= 2:
        ratio = math.log(rows[-1]["n"] / rows[-2]["n"])
        out["order_max"] = math.log(rows[-2]["max"] / rows[-1]["max"]) / ratio
        out["order_mean"] = math.log(rows[-2]["mean"] / rows[-1]["mean"]) / ratio
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--loads", choices=LOADS, default="gravity")
    p.add_argument("--eta", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=0, help="the random target's seed (and its noise's)")
    p.add_argument("--elements", type=int, nargs="+", default=[40, 80])
    p.add_argument("--damping", type=float, default=None, help="1/s; default 2 omega_1")
    p.add_argument("--time", type=float, default=None, help="simulated seconds; default 14 / omega_1")
    p.add_argument("--safety", type=float, default=0.5, help="dt = safety min(r, dx^2/r) / sqrt(E/rho)")
    p.add_argument("--radius", type=float, default=None, help="m, same eta; default the export's (L/50)")
    p.add_argument("--out", type=Path, default=None, help="keep the export here")
    a = p.parse_args(argv)
    try:
        import elastica  # noqa: F401
    except ImportError:
        print("error: the round trip needs PyElastica: pip install -e '.[sim]'", file=sys.stderr)
        return 1
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    result = default_design(a.eta, a.loads, a.seed)
    print(f"design: random target seed {a.seed}, eta = {a.eta:g}, loads = {a.loads}, e = {result.e:.3g} "
          f"({time.perf_counter() - t0:.1f} s)")
    out = roundtrip(result, effects_of(a.loads), a.elements, a.damping, a.time, a.safety, a.radius, a.out)
    print(f"PyElastica: radius {out['radius']:.4g} m, damping {out['damping']:.3g} 1/s, {out['time']:.3g} s "
          f"simulated, dt safety {a.safety:g}")
    print("| elements | largest distance / L | mean distance / L | steps | dt (s) | wall (s) | speed left (m/s) |")
    print("|---|---|---|---|---|---|---|")
    for r in out["rows"]:
        print(f"| {r['n']} | {r['max']:.4g} | {r['mean']:.4g} | {r['steps']} | {r['dt']:.3g} | {r['wall_s']:.1f} | "
              f"{r['speed']:.2g}{'' if r['at_rest'] else ' NOT AT REST'} |")
    rest = all(r["at_rest"] for r in out["rows"])
    if "order_max" in out and rest:
        print(f"observed order: {out['order_max']:.2f} (largest), {out['order_mean']:.2f} (mean)")
    print(f"total {time.perf_counter() - t0:.1f} s")
    if not rest:
        print("error: a run is not at rest (a blown-up step or too little damping or time); no order", file=sys.stderr)
    return 0 if rest else 1


if __name__ == "__main__":
    sys.exit(main())
