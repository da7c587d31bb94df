"""Build the PyElastica rod that rodnet designed, from the rod_pyelastica.npz beside this file.

    python build_rod.py [rod_pyelastica.npz]          # prints what the file holds (numpy only)

    import elastica as ea
    from build_rod import load, build_rod, add_to
    data = load("rod_pyelastica.npz")
    rod = build_rod(data)                              # an ea.CosseratRod in its natural (stress-free) shape
    class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping): ...
    sim = Sim(); sim.append(rod)
    add_to(sim, rod, data)                             # the clamp, gravity and the design's tip load

rodnet wrote this file (rodnet/elastica_build_rod.py, docs/pyelastica.md). It needs numpy, and PyElastica
(`pip install pyelastica`) only to build the rod. Everything in the .npz is in SI units (m, kg/m^3, Pa, N, m/s^2)
and in the user's coordinates; the rod lies in the x-y plane with gravity along -y.

Frames: d3 (PyElastica's `direction`, the element tangent) = (cos theta, sin theta, 0); d1 (the `normal`) =
(-sin theta, cos theta, 0), the in-plane normal; d2 = d3 x d1 = (0, 0, 1). A left (counter-clockwise) bend is a
rotation about d2, so the planar natural curvature kappa0 = dtheta/ds is rest_kappa[1]. The clamp fixes node 0 and
element 0's directors (OneEndFixedBC) at theta0, as the design's clamp angle.
"""

from __future__ import annotations

import sys

import numpy as np

FORMAT_VERSION = 1


def load(path) -> dict:
    """The file as a dict of numpy arrays and Python scalars (no pickle)."""
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    for key, value in data.items():
        if value.ndim == 0:
            data[key] = value.item()
    if data.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {data.get('format_version')!r}, expected {FORMAT_VERSION}")
    return data


def kappa0_at(data: dict, s) -> np.ndarray:
    """The design's kappa0 (1/m) at arc lengths s (m), read off the same local cubic rodnet solves with.

    Between the design's nodes it is the Lagrange cubic through the four nearest nodes (one-sided at the ends).
    """
    nodes, values = np.asarray(data["s_design"], float), np.asarray(data["kappa0_design"], float)
    n, h = len(nodes), (nodes[-1] - nodes[0]) / (len(nodes) - 1)
    p = min(4, n)
    x = np.clip((np.asarray(s, float) - nodes[0]) / h, 0.0, n - 1.0)
    base = np.clip(np.clip(np.floor(x).astype(int), 0, n - 2) - 1, 0, n - p)
    u = x - base
    out = np.zeros_like(x)
    for j in range(p):
        w = np.ones_like(x)
        for m in range(p):
            if m != j:
                w = w * (u - m) / (j - m)
        out += w * values[base + j]
    return out


def rest_kappa(data: dict, n_elements: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """PyElastica's rest_kappa (3, n_elements - 1) and its Voronoi points s (n_elements - 1,), in 1/m and m.

    The file's own when n_elements is its count; otherwise kappa0 resampled at the new Voronoi points.
    """
    n = int(data["n_elements"] if n_elements is None else n_elements)
    if n < 2:
        raise ValueError(f"n_elements must be >= 2, got {n_elements!r}")
    if n == int(data["n_elements"]):
        return np.asarray(data["rest_kappa"], float), np.asarray(data["s_voronoi"], float)
    s = np.arange(1, n) * float(data["length"]) / n
    kappa = np.zeros((3, n - 1))
    kappa[1] = kappa0_at(data, s)
    return kappa, s


def natural_pose(data: dict, n_elements: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The discrete stress-free pose: node positions (3, n + 1) and element directors (3, 3, n).

    Element 0 points along theta0 (it is the clamped one); each next element turns by rest_kappa[1] times the
    Voronoi length, and each node follows the previous along its element, so PyElastica's kappa equals rest_kappa.
    """
    kappa, _ = rest_kappa(data, n_elements)
    n = kappa.shape[1] + 1
    dx = float(data["length"]) / n
    theta = float(data["theta0"]) + np.concatenate(([0.0], np.cumsum(kappa[1] * dx)))
    tangent = np.stack((np.cos(theta), np.sin(theta), np.zeros(n)))
    position = np.asarray(data["clamp_position"], float)[:, None] + np.concatenate(
        (np.zeros((3, 1)), np.cumsum(tangent * dx, axis=1)), axis=1)
    directors = np.zeros((3, 3, n))
    directors[0] = np.stack((-np.sin(theta), np.cos(theta), np.zeros(n)))  # d1, the in-plane normal
    directors[1, 2] = 1.0  # d2 = (0, 0, 1)
    directors[2] = tangent  # d3, the tangent
    return position, directors


def build_rod(data, n_elements: int | None = None, radius: float | None = None):
    """An `elastica.CosseratRod` of the design in its natural pose (a path or the dict from `load`).

    radius: another radius (m) with the same eta, i.e. the same weight per length over bending stiffness (E is
    scaled by (radius_file / radius)^4 and the density by (radius_file / radius)^2): the statics stay the design's,
    the dynamics and the stretch and shear strains change (docs/pyelastica.md §4).
    """
    import elastica as ea

    data = load(data) if not isinstance(data, dict) else data
    kappa, _ = rest_kappa(data, n_elements)
    n = kappa.shape[1] + 1
    r0 = float(data["radius"])
    r = r0 if radius is None else float(radius)
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"radius must be a finite number > 0, got {radius!r}")
    density = float(data["density"]) * (r0 / r) ** 2
    scale = (r0 / r) ** 4
    position, directors = natural_pose(data, n)
    return ea.CosseratRod.straight_rod(
        n, position[:, 0], directors[2, :, 0], directors[0, :, 0], float(data["length"]), r, density,
        youngs_modulus=float(data["youngs_modulus"]) * scale, shear_modulus=float(data["shear_modulus"]) * scale,
        position=position, directors=directors, rest_kappa=kappa)


def add_to(simulator, rod, data, gravity: bool = True, ramp_up_time: float = 1e-3) -> None:
    """The design's boundary condition and loads on `rod` in `simulator`.

    The clamp (OneEndFixedBC on node 0 and element 0), GravityForces with the file's gravity, a dead tip force
    as EndpointForces and a tip follower force (along the last element's tangent) when the file has them. The tip
    loads ramp up over ramp_up_time seconds.
    """
    import elastica as ea

    data = load(data) if not isinstance(data, dict) else data
    simulator.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    if gravity:
        simulator.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.asarray(data["gravity"], float))
    tip = np.asarray(data["tip_force"], float)
    if np.any(tip != 0.0):
        simulator.add_forcing_to(rod).using(ea.EndpointForces, start_force=np.zeros(3), end_force=tip,
                                            ramp_up_time=ramp_up_time)
    tension = float(data["tip_follower_tension"])
    if tension != 0.0:
        simulator.add_forcing_to(rod).using(follower_force_class(), tension=tension, ramp_up_time=ramp_up_time)


def follower_force_class():
    """A PyElastica forcing: a force of `tension` newtons at the last node along the last element's tangent."""
    import elastica as ea

    class TipFollowerForce(ea.NoForces):
        def __init__(self, tension: float, ramp_up_time: float):
            super().__init__()
            self.tension, self.ramp_up_time = float(tension), float(ramp_up_time)

        def apply_forces(self, system, time=0.0):
            factor = min(1.0, float(time) / self.ramp_up_time)
            system.external_forces[:, -1] += factor * self.tension * system.tangents[:, -1]

    return TipFollowerForce


def main(argv: list[str]) -> int:
    path = argv[1] if len(argv) > 1 else "rod_pyelastica.npz"
    data = load(path)
    for key in ("n_elements", "length", "radius", "density", "youngs_modulus", "shear_modulus", "theta0", "eta",
                "eta_L3", "material"):
        print(f"{key} = {data[key]}")
    for key in ("clamp_position", "gravity", "tip_force", "tip_follower_tension"):
        print(f"{key} = {np.asarray(data[key]).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
