"""The one frame boundary: a design mapped to the user's coordinates, once, for the plane and for space.

A design is computed in its own frame (the clamp at the origin, lengths over the rod length with units="unit";
docs/physics.md §5.5). `to_user(result, target)` maps everything a run hands out to the user's frame in one
place: the clamp, the units (lengths times 1 / factor, curvatures times factor) and the gravity direction the
user's data has (the design frame shares the user's axes, so gravity is the same vector in both). The tables,
the figures, TensorBoard's images, the exporters and metrics.json take the `UserDesign` as it is
(docs/architecture.md, "The frame boundary").
"""

from __future__ import annotations

import math
import warnings
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from .curve import hermite_curve
from .curve_space import hermite_space
from .scene import Scene
from .shooting import SolverOptions, solve
from .targets.frame import Frame, frame_of, user_points

# the mean distance of noise to the curve, over sigma (docs/physics.md §6.2): in the plane the run's metric is
# read against the index-matched floor 1.2533 sigma (as it always was); in space the nearest-distance floor of
# isotropic 3D noise (two normal coordinates, a Rayleigh mean) is 1.2533 sigma too, and the index-matched one
# (three coordinates, a Maxwell mean 2 sqrt(2 / pi)) 1.596 sigma
FLOOR_PLANE = math.sqrt(math.pi / 2.0)
FLOOR_SPACE_NEAREST = math.sqrt(math.pi / 2.0)
FLOOR_SPACE_INDEX = 2.0 * math.sqrt(2.0 / math.pi)


def floor_factor(dim: int, placement: str) -> float:
    """e / sigma of a design at the noise floor: FLOOR_PLANE in the plane; in space FLOOR_SPACE_NEAREST with
    placement "project" (each point at its foot) and FLOOR_SPACE_INDEX with "fixed" (at its given s)."""
    if dim == 2:
        return FLOOR_PLANE
    return FLOOR_SPACE_NEAREST if placement == "project" else FLOOR_SPACE_INDEX


@dataclass
class UserDesign:
    """A design in the user's frame. Lengths in the user's units (`unit`), curvatures in 1 / unit.

    s (N,) the nodes; kappa0 (N,) in the plane, the rest Darboux vector u0 = (kappa1, kappa2, tau) (N, 3) in
    space; deformed (N, d) the hanging rod at the nodes; natural (N, d) the natural shape hung from the clamp
    with gravity off, natural_frames (N, 3, 3) its frames (rows d1, d2, d3; space only); curve (n, d) the rod
    at the points' placed arc lengths s_points (n,); measured (n, d) the points exactly as given, clean (n, d)
    or None; dense (M, 1 + d) s and the deformed curve between the nodes (8 per interval), dense_theta (M,) its
    tangent angle (the plane only); clamp (d,), theta0 (the plane) or clamp_frame (3, 3) (space), gravity (3,)
    the unit direction of gravity; length the rod length.
    """

    dim: int
    frame: Frame
    s: np.ndarray
    kappa0: np.ndarray
    deformed: np.ndarray
    natural: np.ndarray
    natural_frames: np.ndarray | None
    curve: np.ndarray
    s_points: np.ndarray
    measured: np.ndarray
    clean: np.ndarray | None
    dense: np.ndarray
    dense_theta: np.ndarray | None
    clamp: np.ndarray
    theta0: float | None
    clamp_frame: np.ndarray | None
    gravity: tuple
    length: float

    @property
    def unit(self) -> str:
        return self.frame.unit

    def length_of(self, value):
        """A design-frame length (a distance, sigma) in the user's units; None stays None."""
        return self.frame.length(value)


def natural_shape(s: np.ndarray, kappa0: np.ndarray, theta0: float, origin=(0.0, 0.0)) -> np.ndarray:
    """(N, 2) unloaded centre line from kappa0 (N,) on s (N,) by trapezoid quadrature (the plane)."""
    from scipy.integrate import cumulative_trapezoid

    theta = theta0 + cumulative_trapezoid(kappa0, s, initial=0.0)
    return np.column_stack((origin[0] + cumulative_trapezoid(np.cos(theta), s, initial=0.0),
                            origin[1] + cumulative_trapezoid(np.sin(theta), s, initial=0.0)))


@contextmanager
def _quiet_grid():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="the grid is too coarse")
        yield


def natural_plane(kappa0: torch.Tensor, length: float, theta0: float) -> np.ndarray:
    """The natural shape in the plane of kappa0 (N,) over [0, length], (N, 2) from the clamp at the origin at
    angle theta0, by the solver's own integration (eta = 0; fourth order, as the deformed shape)."""
    with _quiet_grid():  # a design too sharp for its grid is warned about once, in its result
        sol = solve(kappa0[None], Scene(eta=0.0, length=float(length), theta0=float(theta0)))
    return sol.positions[0].cpu().numpy()


def natural_space(u0: torch.Tensor, length: float, clamp_frame, b2: float, twist_ratio: float):
    """The natural shape in space of u0 (N, 3) over [0, length]: positions (N, 3) and frames (N, 3, 3) (rows d1,
    d2, d3) from the clamp at the origin with gravity off, by the solver's own integration (eta = 0), so that it
    is the shape the rod is made in, to the solver's accuracy."""
    scene = Scene(eta=0.0, length=float(length), clamp_frame=torch.as_tensor(clamp_frame, dtype=u0.dtype),
                  b2=float(b2), twist_ratio=float(twist_ratio))
    with _quiet_grid():
        sol = solve(u0[None], scene, options=SolverOptions(model="spatial"))
    return sol.positions[0].cpu().numpy(), sol.frame[0].cpu().numpy()


def dense_curve(result, per_interval: int = 8) -> tuple[np.ndarray, np.ndarray | None]:
    """s and the deformed curve (M, 1 + d) at per_interval points per node interval (design frame), and the
    tangent angle (M,) in the plane: the solver's cubic Hermite interpolant of the node positions and tangents
    (`rodnet.curve.hermite_curve`, in space `rodnet.curve_space.hermite_space`)."""
    sol = result.solution
    n = sol.x.shape[1]
    length = float(result.length)
    s = torch.linspace(0.0, length, per_interval * (n - 1) + 1, dtype=sol.x.dtype, device=sol.x.device)
    h = length / (n - 1)
    if getattr(result, "dim", 2) == 3:
        xyz = hermite_space(sol.positions[:1], sol.frame[:1, :, 2], s[None], h)[0]
        return np.column_stack((s.cpu().numpy(), xyz.cpu().numpy())), None
    xy = hermite_curve(h, sol.x[:1], sol.y[:1], sol.theta[:1], s[None])[0]
    theta = np.interp(s.cpu().numpy(), np.linspace(0.0, length, n), sol.theta[0].cpu().numpy())
    return np.column_stack((s.cpu().numpy(), xy.cpu().numpy())), theta


def to_user(result, target) -> UserDesign:
    """The design `result` of `target` in the user's frame (`frame_of(target)`): the one place where a design
    meets the user's coordinates (module docstring)."""
    frame = frame_of(target)
    dim = getattr(result, "dim", 2)
    sol = result.solution
    s = result.s.numpy()
    kappa = result.kappa0.numpy()
    nodes = sol.positions[0].cpu().numpy()[:, :dim]
    deformed = frame.to_user(nodes)
    dense, theta = dense_curve(result)
    dense = np.column_stack((dense[:, 0] / frame.factor, frame.to_user(dense[:, 1:])))
    clean = None if target.clean is None else frame.to_user(target.clean)
    gravity = tuple(float(v) for v in getattr(result, "gravity", (0.0, -1.0, 0.0)))
    if dim == 3:
        clamp_frame = result.clamp_frame.numpy()
        pos, frames = natural_space(result.kappa0.to(torch.float64), float(result.length), clamp_frame,
                                    result.b2, result.twist_ratio)
        natural = frame.to_user(pos)
        theta0, natural_frames = None, frames
    else:
        theta0 = float(sol.theta[0, 0])
        natural = frame.to_user(natural_plane(result.kappa0.to(torch.float64), float(result.length), theta0))
        clamp_frame, natural_frames = None, None
    return UserDesign(dim=dim, frame=frame, s=s / frame.factor, kappa0=kappa * frame.factor, deformed=deformed,
                      natural=natural, natural_frames=natural_frames, curve=frame.to_user(result.curve.numpy()),
                      s_points=result.s_points.numpy() / frame.factor, measured=user_points(target), clean=clean,
                      dense=dense, dense_theta=theta, clamp=np.asarray(deformed[0], dtype=float), theta0=theta0,
                      clamp_frame=clamp_frame, gravity=gravity, length=float(result.length) / frame.factor)


__all__ = ["FLOOR_PLANE", "FLOOR_SPACE_INDEX", "FLOOR_SPACE_NEAREST", "UserDesign", "dense_curve", "floor_factor",
           "natural_plane", "natural_shape", "natural_space", "to_user"]
