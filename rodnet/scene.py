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
    """Self-weight: a distributed dead load of `weight` (1 = the rod's own weight) along the scene's `gravity`
    direction (-y by default)."""

    weight: float = 1.0
    name = "gravity"

    def distributed(self, direction: tuple[float, float, float] = (0.0, -1.0, 0.0)) -> tuple[float, float, float]:
        return tuple(self.weight * g for g in direction)


@dataclass(frozen=True)
class TipForce:
    """A dead point force (fx, fy, fz) at the free end, in units of rho*A*g (metres of rod weight)."""

    fx: float = 0.0
    fy: float = 0.0
    fz: float = 0.0
    name = "tip_force"

    def tip_dead(self) -> tuple[float, float, float]:
        return (self.fx, self.fy, self.fz)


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


MODELS = ("planar", "spatial")
_FRAME_TOL = 1e-9  # how far a clamp frame's rows may be from orthonormal (round-off of a user's rotation)


def default_frame(theta0: torch.Tensor) -> torch.Tensor:
    """The clamp frame that continues the plane (docs/physics.md "Rods in space"), rows d1, d2, d3: (B, 3, 3).

    d1 = ez, d2 = (sin theta0, -cos theta0, 0) (the paper's normal), d3 = (cos theta0, sin theta0, 0).
    """
    s, c = torch.sin(theta0), torch.cos(theta0)
    o, one = torch.zeros_like(s), torch.ones_like(s)
    return torch.stack((torch.stack((o, o, one), -1), torch.stack((s, -c, o), -1), torch.stack((c, s, o), -1)), -2)


def frame_from_tangent(d3) -> torch.Tensor:
    """The clamp frame (rows d1, d2, d3) of a clamp whose tangent is d3 (..., 3) (any length > 0): d1 the unit
    vector normal to d3 nearest ez (ex when d3 is along ez), d2 = d3 x d1 (docs/physics.md §9). It continues the
    plane: for d3 = (cos theta0, sin theta0, 0) it is `default_frame(theta0)`. A spatial design starts its frame
    here, so a design's rest Darboux vector is the one for this clamp frame (for a round rod, b2 = 1, another d1
    about the same d3 only turns (kappa1, kappa2) by a constant angle)."""
    t = torch.as_tensor(d3, dtype=torch.float64) if not isinstance(d3, torch.Tensor) else d3
    norm = t.norm(dim=-1, keepdim=True)
    if not bool(torch.isfinite(t).all()) or bool((norm == 0).any()):
        raise ValueError(f"a clamp tangent must be finite and of length > 0, got {d3!r}")
    t = t / norm
    ez = torch.zeros_like(t)
    ez[..., 2] = 1.0
    ex = torch.zeros_like(t)
    ex[..., 0] = 1.0
    d1 = ez - (ez * t).sum(-1, keepdim=True) * t
    small = d1.norm(dim=-1, keepdim=True) < 1e-8
    d1 = torch.where(small, ex - (ex * t).sum(-1, keepdim=True) * t, d1)
    d1 = d1 / d1.norm(dim=-1, keepdim=True)
    d2 = torch.linalg.cross(t, d1)
    return torch.stack((d1, d2, t), -2)


def rect_torsion_constant(a: float, b: float) -> float:
    """Saint-Venant torsion constant J of an a x b rectangle (Timoshenko & Goodier's series, to round-off)."""
    long, short = max(a, b), min(a, b)
    series = sum(math.tanh(n * math.pi * long / (2 * short)) / n**5 for n in range(1, 60, 2))
    return long * short**3 / 3 * (1 - 192 / math.pi**5 * short / long * series)


@dataclass(frozen=True)
class Scene:
    """A clamped-free rod, in the plane or in space, and the effects acting on it.

    Args:
        eta: rho*A*g/B1 in 1/m^3 (B1 = E*I1, the bending stiffness about d1), a float or shape (B,) for a batch.
        length: arc length S of the rod (m).
        theta0: clamp angle (rad) from the +x axis; float or shape (B,). It sets the default clamp frame.
        origin: clamp position (x0, y0) or (x0, y0, z0).
        effects: the loads; default gravity alone. Names are accepted too ("gravity", "tip_force", ...).
        tip_force: shortcut that adds a dead ``TipForce(*tip_force)``, (fx, fy) or (fx, fy, fz).
        tip_follower_force: shortcut that adds a ``TipFollowerForce(tension)``.
        gravity: the direction of gravity (any length > 0; it is normalised), default (0, -1, 0).
        clamp_frame: the clamp's material frame, rows d1, d2, d3 (3, 3) or (B, 3, 3), orthonormal and
            right-handed; None: the frame that continues the plane from theta0 (`default_frame`).
        b2: B2/B1, the stiffness of bending about d2 (out of the plane for the default frame); 1 for a round rod.
        poisson: Poisson's ratio nu in (-1, 0.5], which sets twist_ratio = 1/(1 + nu) when that is None.
        twist_ratio: C/B1, the twisting stiffness over B1; None: 1/(1 + poisson) (a round section).

    `model` says whether the scene's frame and loads keep the rod in the x-y plane (docs/physics.md "Rods in
    space: the model").
    """

    eta: float | tuple | torch.Tensor = 1.0
    length: float = 1.0
    theta0: float | tuple | torch.Tensor = 0.0
    origin: tuple = (0.0, 0.0)
    effects: tuple = field(default=(Gravity(),))
    tip_force: tuple | None = None
    tip_follower_force: float | None = None
    gravity: tuple = (0.0, -1.0, 0.0)
    clamp_frame: tuple | torch.Tensor | None = None
    b2: float = 1.0
    poisson: float = 0.5
    twist_ratio: float | None = None

    def __post_init__(self):
        effects = tuple(make_effect(e) if isinstance(e, str) else e for e in self.effects)
        for e in effects:
            if type(e) not in EFFECTS.values():
                raise ValueError(f"unknown effect {e!r}; expected one of {sorted(EFFECTS)}")
        if self.tip_force is not None:
            if len(self.tip_force) not in (2, 3):
                raise ValueError(f"tip_force must be (fx, fy) or (fx, fy, fz), got {self.tip_force!r}")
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
        if len(self.origin) not in (2, 3) or not all(math.isfinite(float(v)) for v in self.origin):
            raise ValueError(f"origin must be two or three finite numbers, got {self.origin!r}")
        self._check_space()

    def _check_space(self):
        g = tuple(float(v) for v in self.gravity) if len(self.gravity) == 3 else ()
        if len(g) != 3 or not all(math.isfinite(v) for v in g) or math.hypot(*g) == 0.0:
            raise ValueError(f"gravity must be a direction of three finite numbers and length > 0, got "
                             f"{self.gravity!r}")
        if not (isinstance(self.b2, (int, float)) and math.isfinite(self.b2) and self.b2 > 0):
            raise ValueError(f"b2 (B2/B1) must be a finite number > 0, got {self.b2!r}")
        nu = self.poisson
        if not (isinstance(nu, (int, float)) and math.isfinite(nu) and -1 < nu <= 0.5):
            raise ValueError(f"poisson must be a number in (-1, 0.5], got {nu!r}")
        if self.twist_ratio is not None:
            _positive("twist_ratio", self.twist_ratio)
        if self.clamp_frame is not None:
            frame = torch.as_tensor(self.clamp_frame, dtype=torch.float64)
            if frame.shape[-2:] != (3, 3) or frame.ndim not in (2, 3) or not torch.isfinite(frame).all():
                raise ValueError(f"clamp_frame must be finite rows d1, d2, d3 of shape (3, 3) or (B, 3, 3), got "
                                 f"shape {tuple(frame.shape)}")
            off = (frame @ frame.transpose(-1, -2) - torch.eye(3, dtype=torch.float64)).abs().max()
            if off > _FRAME_TOL or (torch.linalg.det(frame) <= 0).any():
                raise ValueError(f"clamp_frame must be orthonormal and right-handed (d1 x d2 = d3): |F F^T - I| = "
                                 f"{float(off):.3g}, det = {torch.linalg.det(frame).tolist()}")
        if any(hasattr(e, "tip_follower") for e in self.effects) and self.model == "spatial":
            raise ValueError("a follower tip force is supported in the plane only: this scene needs the spatial "
                             "model (its gravity, tip force or clamp_frame leave the x-y plane)")

    @classmethod
    def from_si(cls, youngs_modulus: float, density: float, length: float, radius: float | None = None,
                area: float | None = None, second_moment: float | None = None,
                g: float = STANDARD_GRAVITY, width: float | None = None, height: float | None = None,
                **kwargs) -> Scene:
        """A scene in physical units: eta, b2 and twist_ratio from the section, S = `length` in metres.

        Sections: `radius` (round: b2 = 1, twist_ratio = 1/(1 + nu)); `width` x `height` (a rectangle with
        `width` along d1, out of the plane, and `height` along d2: I1 = width height^3/12, b2 = (width/height)^2,
        C = G J with G = E/(2(1 + nu)) and J Saint-Venant's constant); or `area` and `second_moment` (planar
        use: b2 and twist_ratio as given in kwargs). nu is `poisson` in kwargs (default 0.5).
        """
        if width is not None or height is not None:
            if width is None or height is None or radius is not None or area is not None:
                raise ValueError("a rectangular section needs both width and height (and no radius or area)")
            _positive("width", width)
            _positive("height", height)
            nu = kwargs.get("poisson", 0.5)
            second_moment = width * height**3 / 12
            area = width * height
            kwargs.setdefault("b2", (width / height) ** 2)
            if isinstance(nu, (int, float)) and -1 < nu <= 0.5:
                kwargs.setdefault("twist_ratio", rect_torsion_constant(width, height) / (2 * (1 + nu) * second_moment))
        eta = eta_from_si(youngs_modulus, density, radius, area, second_moment, g)
        return cls(eta=eta, length=length, **kwargs)

    @property
    def batch_size(self) -> int:
        """Number of rods the scene's own parameters imply (1 unless eta, theta0 or clamp_frame is batched)."""
        sizes = {torch.as_tensor(v).numel() for v in (self.eta, self.theta0) if torch.as_tensor(v).ndim == 1}
        if self.clamp_frame is not None and torch.as_tensor(self.clamp_frame).ndim == 3:
            sizes.add(torch.as_tensor(self.clamp_frame).shape[0])
        if len(sizes) > 1:
            raise ValueError(f"eta, theta0 and clamp_frame have different batch sizes {sorted(sizes)}")
        return sizes.pop() if sizes else 1

    @property
    def needs_general_shooting(self) -> bool:
        """True when a load depends on the deformed shape, so the internal force is not closed form."""
        return any(hasattr(e, "tip_follower") for e in self.effects)

    @property
    def effective_twist_ratio(self) -> float:
        """C/B1: `twist_ratio`, or 1/(1 + poisson) when it is None."""
        return float(self.twist_ratio) if self.twist_ratio is not None else 1.0 / (1.0 + float(self.poisson))

    @property
    def gravity_direction(self) -> tuple[float, float, float]:
        """The unit direction of gravity."""
        g = tuple(float(v) for v in self.gravity)
        norm = math.sqrt(sum(v * v for v in g))
        return g if norm == 1.0 else tuple(v / norm for v in g)

    @property
    def model(self) -> str:
        """"planar" when the clamp frame and the loads keep the rod in the x-y plane, else "spatial".

        Planar: d1 of the clamp frame is ez (the default frame from theta0 is), gravity and the tip force have no
        z component. The rest shape must also stay in the plane (kappa2 = tau = 0); the solver checks that
        (`rodnet.shooting.choose_model`), since the natural curvature is not part of the scene.
        """
        if self.gravity_direction[2] != 0.0:
            return "spatial"
        if any(hasattr(e, "tip_dead") and e.tip_dead()[2] != 0.0 for e in self.effects):
            return "spatial"
        if self.clamp_frame is not None:
            d1 = torch.as_tensor(self.clamp_frame, dtype=torch.float64)[..., 0, :]
            if (d1 != torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)).any():
                return "spatial"
        return "planar"

    def frame_tensor(self, batch: int, dtype: torch.dtype, device) -> torch.Tensor:
        """The clamp frame as a tensor of rows d1, d2, d3, shape (B, 3, 3)."""
        if self.clamp_frame is None:
            theta0 = torch.as_tensor(self.theta0, dtype=dtype, device=device).expand(batch)
            return default_frame(theta0)
        return torch.as_tensor(self.clamp_frame, dtype=dtype, device=device).expand(batch, 3, 3).clone()

    def planar_theta0(self, batch: int, dtype: torch.dtype, device) -> torch.Tensor:
        """The clamp angle (B,) of the planar model: theta0, or the angle of d3 when a planar clamp_frame is given."""
        if self.clamp_frame is None:
            return torch.as_tensor(self.theta0, dtype=dtype, device=device).expand(batch).clone()
        d3 = self.frame_tensor(batch, dtype, device)[:, 2]
        return torch.atan2(d3[:, 1], d3[:, 0])

    def load_tensors(self, batch: int, dtype: torch.dtype, device) -> dict[str, torch.Tensor]:
        """The scene's parameters as tensors of leading size `batch`.

        Returns eta (B,), theta0 (B,), origin (2,), q (2,) distributed dead load, tip (2,) dead tip force,
        follower (,) follower tension (the plane), and for space origin3 (3,), q3 (3,), tip3 (3,), frame (B, 3, 3)
        (rows d1, d2, d3), b2 (,), twist_ratio (,).
        """
        kw = dict(dtype=dtype, device=device)
        direction = self.gravity_direction
        q = [0.0, 0.0, 0.0]
        tip = [0.0, 0.0, 0.0]
        follower = 0.0
        for e in self.effects:
            if hasattr(e, "distributed"):
                q = [a + b for a, b in zip(q, e.distributed(direction))]
            if hasattr(e, "tip_dead"):
                tip = [a + b for a, b in zip(tip, e.tip_dead())]
            if hasattr(e, "tip_follower"):
                follower += e.tip_follower()
        origin = [float(v) for v in self.origin] + [0.0] * (3 - len(self.origin))
        return dict(
            eta=torch.as_tensor(self.eta, **kw).expand(batch).clone(),
            theta0=self.planar_theta0(batch, dtype, device),
            origin=torch.tensor(origin[:2], **kw),
            q=torch.tensor(q[:2], **kw),
            tip=torch.tensor(tip[:2], **kw),
            follower=torch.tensor(follower, **kw),
            origin3=torch.tensor(origin, **kw),
            q3=torch.tensor(q, **kw),
            tip3=torch.tensor(tip, **kw),
            frame=self.frame_tensor(batch, dtype, device),
            b2=torch.tensor(float(self.b2), **kw),
            twist_ratio=torch.tensor(self.effective_twist_ratio, **kw),
        )
