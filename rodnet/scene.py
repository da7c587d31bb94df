"""Rod parameters and the effects (loads) a scene calls for.

All loads are scaled by the weight per unit length rho*A*g, as in the paper (`eq:new_variables`): a force
becomes a length (the length of rod that weighs as much) and a moment becomes a length squared. The one
material group left is eta = rho*A*g / (E*I) in 1/m^3; with a physical length L the dimensionless group is
eta*L^3.

An effect is a small frozen dataclass. Dead loads (fixed in space) contribute a distributed load q and a
tip force P; the internal force is then known in closed form (docs/physics.md §2) and the solver shoots on one
unknown. A load that turns with the rod (a follower force) makes the internal force depend on the unknown
shape, and the solver switches to the paper's full 3-unknown shooting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

STANDARD_GRAVITY = 9.80665


@dataclass(frozen=True)
class Gravity:
    """Self-weight: a distributed dead load of `weight` (1 = the rod's own weight) along -y."""

    weight: float = 1.0
    name = "gravity"

    def distributed(self) -> tuple[float, float]:
        return (0.0, -self.weight)


@dataclass(frozen=True)
class TipForce:
    """A dead point force (fx, fy) at the free end, in units of rho*A*g (metres of rod weight)."""

    fx: float = 0.0
    fy: float = 0.0
    name = "tip_force"

    def tip_dead(self) -> tuple[float, float]:
        return (self.fx, self.fy)


@dataclass(frozen=True)
class TipFollowerForce:
    """A point force at the free end along the rod's tangent there (a tendon or thrust), in rho*A*g units.

    Positive `tension` pulls the tip outward along the tangent. Its direction depends on the unknown tip
    angle, so a scene with it needs the general shooting with three unknowns.
    """

    tension: float = 0.0
    name = "tip_follower_force"

    def tip_follower(self) -> float:
        return self.tension


EFFECTS = {cls.name: cls for cls in (Gravity, TipForce, TipFollowerForce)}


def make_effect(name: str, **params) -> Gravity | TipForce | TipFollowerForce:
    """Build an effect from its registry name, e.g. ``make_effect("tip_force", fy=-0.1)``."""
    if name not in EFFECTS:
        raise ValueError(f"unknown effect name {name!r}; expected one of {sorted(EFFECTS)}")
    return EFFECTS[name](**params)


def eta_from_si(
    youngs_modulus: float,
    density: float,
    radius: float | None = None,
    area: float | None = None,
    second_moment: float | None = None,
    g: float = STANDARD_GRAVITY,
) -> float:
    """eta = rho*A*g / (E*I) in 1/m^3 from SI values.

    Give either `radius` (solid circular section: A = pi r^2, I = pi r^4 / 4) or both `area` and
    `second_moment`. Example: a rubber rod, E = 1 MPa, rho = 1100 kg/m^3, r = 2 mm, has eta ~ 1.06e4 1/m^3,
    so a 1 m rod has eta*L^3 ~ 1e4.
    """
    if radius is not None:
        _positive("radius", radius)
        area = math.pi * radius**2
        second_moment = math.pi * radius**4 / 4.0
    if area is None or second_moment is None:
        raise ValueError("give either radius, or both area and second_moment")
    for name, value in (("youngs_modulus", youngs_modulus), ("density", density), ("area", area),
                        ("second_moment", second_moment), ("g", g)):
        _positive(name, value)
    return density * area * g / (youngs_modulus * second_moment)


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class Scene:
    """A clamped-free planar rod and the effects acting on it.

    Args:
        eta: rho*A*g/(E*I) in 1/m^3, a float or a sequence/tensor of shape (B,) for a batch of rods.
        length: arc length S of the rod (m).
        theta0: clamp angle (rad) from the +x axis; float or shape (B,).
        origin: clamp position (x0, y0).
        effects: the loads; default gravity alone. Names are accepted too ("gravity", "tip_force", ...).
        tip_force: shortcut that adds a dead ``TipForce(*tip_force)``.
        tip_follower_force: shortcut that adds a ``TipFollowerForce(tension)``.
    """

    eta: float | tuple | torch.Tensor = 1.0
    length: float = 1.0
    theta0: float | tuple | torch.Tensor = 0.0
    origin: tuple[float, float] = (0.0, 0.0)
    effects: tuple = field(default=(Gravity(),))
    tip_force: tuple[float, float] | None = None
    tip_follower_force: float | None = None

    def __post_init__(self):
        effects = tuple(make_effect(e) if isinstance(e, str) else e for e in self.effects)
        for e in effects:
            if type(e) not in EFFECTS.values():
                raise ValueError(f"unknown effect {e!r}; expected one of {sorted(EFFECTS)}")
        if self.tip_force is not None:
            effects += (TipForce(*self.tip_force),)
        if self.tip_follower_force is not None:
            effects += (TipFollowerForce(self.tip_follower_force),)
        object.__setattr__(self, "effects", effects)
        object.__setattr__(self, "tip_force", None)
        object.__setattr__(self, "tip_follower_force", None)
        _positive("length", self.length)
        eta = torch.as_tensor(self.eta, dtype=torch.float64)
        if eta.ndim > 1 or not torch.isfinite(eta).all() or (eta < 0).any():
            raise ValueError(f"eta must be finite and >= 0 (a float or shape (B,)), got {self.eta!r}")
        theta0 = torch.as_tensor(self.theta0, dtype=torch.float64)
        if theta0.ndim > 1 or not torch.isfinite(theta0).all():
            raise ValueError(f"theta0 must be finite (a float or shape (B,)), got {self.theta0!r}")
        if len(self.origin) != 2 or not all(math.isfinite(float(v)) for v in self.origin):
            raise ValueError(f"origin must be two finite numbers, got {self.origin!r}")

    @classmethod
    def from_si(cls, youngs_modulus: float, density: float, length: float, radius: float | None = None,
                area: float | None = None, second_moment: float | None = None,
                g: float = STANDARD_GRAVITY, **kwargs) -> Scene:
        """A scene in physical units: eta from `eta_from_si`, S = `length` in metres."""
        eta = eta_from_si(youngs_modulus, density, radius, area, second_moment, g)
        return cls(eta=eta, length=length, **kwargs)

    @property
    def batch_size(self) -> int:
        """Number of rods the scene's own parameters imply (1 unless eta or theta0 is batched)."""
        sizes = {torch.as_tensor(v).numel() for v in (self.eta, self.theta0) if torch.as_tensor(v).ndim == 1}
        if len(sizes) > 1:
            raise ValueError(f"eta and theta0 have different batch sizes {sorted(sizes)}")
        return sizes.pop() if sizes else 1

    @property
    def needs_general_shooting(self) -> bool:
        """True when a load depends on the deformed shape, so the internal force is not closed form."""
        return any(hasattr(e, "tip_follower") for e in self.effects)

    def load_tensors(self, batch: int, dtype: torch.dtype, device) -> dict[str, torch.Tensor]:
        """The scene's parameters as tensors of leading size `batch`.

        Returns eta (B,), theta0 (B,), origin (2,), q (2,) distributed dead load, tip (2,) dead tip force,
        follower (,) follower tension.
        """
        kw = dict(dtype=dtype, device=device)
        q = [0.0, 0.0]
        tip = [0.0, 0.0]
        follower = 0.0
        for e in self.effects:
            if hasattr(e, "distributed"):
                q = [a + b for a, b in zip(q, e.distributed())]
            if hasattr(e, "tip_dead"):
                tip = [a + b for a, b in zip(tip, e.tip_dead())]
            if hasattr(e, "tip_follower"):
                follower += e.tip_follower()
        return dict(
            eta=torch.as_tensor(self.eta, **kw).expand(batch).clone(),
            theta0=torch.as_tensor(self.theta0, **kw).expand(batch).clone(),
            origin=torch.tensor([float(v) for v in self.origin], **kw),
            q=torch.tensor(q, **kw),
            tip=torch.tensor(tip, **kw),
            follower=torch.tensor(follower, **kw),
        )
