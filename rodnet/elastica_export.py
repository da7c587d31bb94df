"""A design as a PyElastica rod: rod_pyelastica.npz (numpy only) and build_rod.py beside it.

docs/pyelastica.md has the frames, units, sign convention and the measured round trip. The .npz holds the rod in
SI units and in the user's coordinates: the design's kappa0 on its own nodes (so any element count can be built),
PyElastica's rest_kappa (3, n - 1) on the Voronoi points of `n_elements` elements, the length, radius, density, E
and G, gravity, the clamp's position and directors, theta0, and the tip loads in newtons. build_rod.py is a copy of
rodnet/elastica_build_rod.py, which needs only numpy until it builds the rod.

The material. With `material` (rod.si: youngs_modulus, density, radius | (area, second_moment), g) the rod is that
one; a section given by area and second moment becomes the circular one with the same weight per length and
bending stiffness (radius sqrt(4 I / A), density rho A / (pi r^2), E = E I / (pi r^4 / 4)). Without it, the rod is
a nominal one that reproduces eta: density 1000 kg/m^3, radius L / 50, E = 4 rho g / (eta r^2); its statics are
the design's, its dynamics nominal. G is E / 3 (Poisson's ratio 0.5, PyElastica's own default) unless
material has shear_modulus.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np

from .elastica_build_rod import FORMAT_VERSION, kappa0_at
from .scene import STANDARD_GRAVITY, Gravity, eta_from_si

NOMINAL_DENSITY = 1000.0  # kg/m^3
NOMINAL_SLENDERNESS = 50.0  # L / r of the nominal rod
DEFAULT_ELEMENTS = 80
BUILD_ROD = Path(__file__).with_name("elastica_build_rod.py")
FILE_NAME = "rod_pyelastica.npz"


def _section(material: dict, length_m: float, eta_si: float) -> dict:
    """radius, density, E, G, g and a note from `material` (or the nominal rod), checked against eta."""
    if material is None:
        r = length_m / NOMINAL_SLENDERNESS
        if not eta_si > 0:
            raise ValueError(f"eta must be > 0 for a PyElastica rod without material, got {eta_si!r} 1/m^3")
        e = 4.0 * NOMINAL_DENSITY * STANDARD_GRAVITY / (eta_si * r**2)
        return dict(radius=r, density=NOMINAL_DENSITY, youngs_modulus=e, shear_modulus=e / 3.0,
                    g=STANDARD_GRAVITY, material=f"nominal: density {NOMINAL_DENSITY:g} kg/m^3, radius L/"
                    f"{NOMINAL_SLENDERNESS:g}, E from eta; the statics are the design's, the dynamics nominal")
    if not isinstance(material, dict):
        raise ValueError(f"material must be a dict like rod.si (youngs_modulus, density, radius | area and "
                         f"second_moment, g), got {material!r}")
    known = {"youngs_modulus", "density", "radius", "area", "second_moment", "g", "shear_modulus"}
    if set(material) - known:
        raise ValueError(f"material has unknown keys {sorted(set(material) - known)}; expected {sorted(known)}")
    si = {k: float(v) for k, v in material.items() if v is not None and k != "shear_modulus"}
    eta_material = eta_from_si(**si)  # ValueError naming a bad value
    if not math.isclose(eta_material, eta_si, rel_tol=1e-6):
        raise ValueError(f"material gives eta = {eta_material:.6g} 1/m^3 but the design's eta is {eta_si:.6g} "
                         f"1/m^3 (with mm_per_unit and frame taken into account)")
    rho, e, g = si["density"], si["youngs_modulus"], si.get("g", STANDARD_GRAVITY)
    if "radius" in si:
        r, area, second = si["radius"], math.pi * si["radius"] ** 2, math.pi * si["radius"] ** 4 / 4.0
    else:
        area, second = si["area"], si["second_moment"]
        r = math.sqrt(4.0 * second / area)
    density = rho * area / (math.pi * r**2)
    youngs = e * second / (math.pi * r**4 / 4.0)
    shear = material.get("shear_modulus")
    shear = youngs / 3.0 if shear is None else float(shear) * youngs / e
    if not (math.isfinite(shear) and shear > 0):
        raise ValueError(f"material's shear_modulus must be a finite number > 0, got {material.get('shear_modulus')!r}")
    note = "rod.si" if "radius" in si else "rod.si, as the circular section of the same rho*A and E*I"
    return dict(radius=r, density=density, youngs_modulus=youngs, shear_modulus=shear, g=g, material=note)


def _loads(effects) -> tuple[np.ndarray, np.ndarray, float]:
    """Distributed dead load q, dead tip force and follower tension, all in units of rho*A*g."""
    q, tip, follower = np.zeros(2), np.zeros(2), 0.0
    for e in effects:
        if hasattr(e, "distributed"):
            q += e.distributed()[:2]  # the exporter's rods are planar (x-y)
        if hasattr(e, "tip_dead"):
            tip += e.tip_dead()[:2]
        if hasattr(e, "tip_follower"):
            follower += e.tip_follower()
    return q, tip, follower


def pyelastica_rod(kappa0, s, eta: float, theta0: float = 0.0, *, m_per_unit: float = 1.0, origin=(0.0, 0.0),
                   material: dict | None = None, effects=(Gravity(),), n_elements: int = DEFAULT_ELEMENTS) -> dict:
    """The .npz's arrays for kappa0 (N,) on uniform nodes s (N,) in the user's units.

    m_per_unit: metres per user unit; origin: the clamp (user units); eta in 1/unit^3; effects with their tip
    loads in user units (rho*A*g times a length). Returns SI arrays.
    """
    if isinstance(n_elements, bool) or not isinstance(n_elements, int) or n_elements < 2:
        raise ValueError(f"n_elements must be an integer >= 2, got {n_elements!r}")
    kap, s = np.asarray(kappa0, dtype=np.float64), np.asarray(s, dtype=np.float64)
    s_si = (s - s[0]) * m_per_unit
    length = float(s_si[-1])
    eta_si = float(eta) / m_per_unit**3
    sec = _section(material, length, eta_si)
    weight = sec["density"] * math.pi * sec["radius"] ** 2 * sec["g"]  # rho A g in N/m
    q, tip, follower = _loads(effects)
    t0 = float(theta0)
    data = dict(format_version=FORMAT_VERSION, n_elements=n_elements, length=length, radius=sec["radius"],
                density=sec["density"], youngs_modulus=sec["youngs_modulus"], shear_modulus=sec["shear_modulus"],
                gravity=np.array([q[0], q[1], 0.0]) * sec["g"], theta0=t0, eta=eta_si, eta_L3=eta_si * length**3,
                clamp_position=np.array([*(np.asarray(origin, dtype=np.float64) * m_per_unit), 0.0]),
                clamp_directors=np.array([[-math.sin(t0), math.cos(t0), 0.0], [0.0, 0.0, 1.0],
                                          [math.cos(t0), math.sin(t0), 0.0]]),
                tip_force=np.array([tip[0], tip[1], 0.0]) * m_per_unit * weight,
                tip_follower_tension=follower * m_per_unit * weight,
                s_design=s_si, kappa0_design=kap / m_per_unit, m_per_unit=float(m_per_unit),
                material=sec["material"],
                units="SI: m, kg/m^3, Pa, N, m/s^2; rest_kappa and kappa0_design in 1/m, eta in 1/m^3")
    s_voronoi = np.arange(1, n_elements) * length / n_elements
    rest = np.zeros((3, n_elements - 1))
    rest[1] = kappa0_at(data, s_voronoi)  # the resampler build_rod.py ships
    data.update(rest_kappa=rest, s_voronoi=s_voronoi)
    return data


def write_pyelastica(directory, data: dict) -> dict[str, Path]:
    """rod_pyelastica.npz with `data` and build_rod.py beside it, in `directory`."""
    out = Path(directory)
    npz = out / FILE_NAME
    np.savez(npz, **{k: np.asarray(v) for k, v in data.items()})
    script = out / "build_rod.py"
    shutil.copyfile(BUILD_ROD, script)
    return {"pyelastica": npz, "build_rod": script}


__all__ = ["DEFAULT_ELEMENTS", "FILE_NAME", "pyelastica_rod", "write_pyelastica"]
