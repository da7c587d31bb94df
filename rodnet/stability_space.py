"""Is an equilibrium in space the shape a real rod hangs in? The spatial second variation, for B rods at once.

The rod of docs/physics.md "Rods in space: stability": a Kirchhoff rod, clamped at s = 0 and free at S, with the
material frame (d1, d2, d3) (d3 the tangent), bending stiffnesses (1, b2) about d1, d2 and twisting stiffness
c = twist_ratio about d3 (all in units of B1), under dead loads: a distributed load q (gravity: w g) and a tip
force F, in rho*A*g units. With r integrated by parts the scaled energy is a local functional of the frame,

    E[R] = int_0^S 0.5 (u - u0)^T K (u - u0) / eta - f(t) . d3(t) dt,   f(t) = F + (S - t) q,  K = diag(1, b2, c),

f(t) the dead load carried beyond t (the internal force n(t)). Perturbed by small rotations psi(s) of the frame
(space components, psi(0) = 0 at the clamp, free at S), d_i -> exp([psi]x) d_i, the first variation of the strain
is R^T psi' and the second variation (d^2/de^2 at e = 0, valid at an equilibrium) is

    d2E[psi] = int_0^S psi'^T K_s psi' / eta - psi' . (m x psi) + psi^T P psi ds,
    K_s = sum_j k_j d_j d_j^T,   P = (f . d3) I - (f d3^T + d3 f^T) / 2,

m(s) the internal moment (space components). The load term is pointwise and the moment term couples only
neighbouring nodes, so on the grid (linear elements in psi, the element's stiffness and moment at its midpoint,
the load lumped on the nodes by the trapezoid rule, as the planar code does) the form is block-tridiagonal with
3 x 3 blocks. We report the lowest eigenvalue of eta d2E in the stiffness-weighted metric int psi^T K_s psi ds,
times S^2 (`min_eigenvalue`): pi^2/4 for every mode of an unloaded rod, < 0 exactly where a mode is unstable.
On a straight column the out-of-plane bending mode's eigenvalue at eta is then the in-plane one at eta / b2.

A planar equilibrium (x-y plane, d1 = ez) splits exactly: the body d1 component of psi (in-plane bending, the
planar code's operator) and the (d2, d3) components (out-of-plane bending and twisting, coupled through the
in-plane moment: lateral-torsional buckling) do not couple. `out_of_plane` solves the second, 2 x 2 blocks.

The moment is taken from statics, m(s) = (r(S) - r(s)) x F + int_s^S (r(t) - r(s)) x q dt, so the check needs the
frame and the loads alone; `equilibrium_residual` says how far the frame is from an equilibrium of u0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from . import blockband
from .scene import Scene
from .stability import conservative_loads

FAMILIES = ("bend-d1", "bend-d2", "twist")


@dataclass(frozen=True)
class SpaceLoads:
    """What the spatial check needs of a scene, for B rods (numpy float64): eta (B,), length S, q (3,) the
    distributed dead load, tip (3,) the dead tip force, stiffness (B, 3) = (1, b2, twist_ratio)."""

    eta: np.ndarray
    length: float
    q: np.ndarray
    tip: np.ndarray
    stiffness: np.ndarray


@dataclass
class SpaceStabilityReport:
    """Spatial second-variation verdict for B rods.

    stable (B,) bool; min_eigenvalue (B,) float64, S^2 times the lowest eigenvalue of eta d2E in the
    stiffness-weighted metric (module docstring); morse_index (B,) negative discrete eigenvalues; mode (B, N, k) the
    lowest eigenfunction's body components (k = 3: d1, d2, d3; k = 2 for `out_of_plane`: d2, d3), max |.| = 1;
    family list of B names of the lowest mode's largest stiffness-weighted component ("bend-d1", "bend-d2",
    "twist"); equilibrium_residual (B,) max |u - u0 - eta K^-1 R^T m| over the elements (NaN when no u0 given).
    """

    stable: torch.Tensor
    min_eigenvalue: torch.Tensor
    morse_index: torch.Tensor
    mode: torch.Tensor
    family: list
    equilibrium_residual: torch.Tensor


def _numbers(value, name: str, batch: int) -> np.ndarray:
    arr = np.asarray(value.detach().cpu().double().numpy() if isinstance(value, torch.Tensor) else value,
                     dtype=np.float64)
    if arr.ndim > 1 or arr.size not in (1, batch) or not np.isfinite(arr).all():
        raise ValueError(f"{name} must be a finite float or shape ({batch},), got {value!r}")
    return np.broadcast_to(arr.reshape(-1), (batch,)).copy()


def space_loads(scene: Scene, batch: int, b2=None, twist_ratio=None) -> SpaceLoads:
    """The scene's dead loads (gravity along `Scene.gravity`, the tip force's three components) and stiffnesses for
    B rods; b2 and twist_ratio, when given, replace the scene's `b2` and `effective_twist_ratio`."""
    t = conservative_loads(scene, batch)
    b2 = scene.b2 if b2 is None else b2
    twist_ratio = scene.effective_twist_ratio if twist_ratio is None else twist_ratio
    b2, twist = _numbers(b2, "b2", batch), _numbers(twist_ratio, "twist_ratio", batch)
    for name, v in (("b2", b2), ("twist_ratio", twist)):
        if (v <= 0).any():
            raise ValueError(f"{name} must be > 0, got {v.tolist()}")
    stiffness = np.stack((np.ones(batch), b2, twist), axis=1)
    return SpaceLoads(eta=t["eta"].numpy(), length=float(scene.length), q=t["q3"].numpy(), tip=t["tip3"].numpy(),
                      stiffness=stiffness)


def planar_frame(theta: np.ndarray) -> np.ndarray:
    """The frame (B, N, 3, 3), rows d1, d2, d3, of planar rods with angles theta (B, N): the issue's default,
    d1 = ez, d2 = (sin theta, -cos theta, 0) (the paper's normal), d3 = (cos theta, sin theta, 0)."""
    c, s = np.cos(theta), np.sin(theta)
    z, o = np.zeros_like(theta), np.ones_like(theta)
    return np.stack((np.stack((z, z, o), -1), np.stack((s, -c, z), -1), np.stack((c, s, z), -1)), axis=-2)


def _frame_rows(frame) -> np.ndarray:
    arr = np.asarray(frame.detach().cpu().double().numpy() if isinstance(frame, torch.Tensor) else frame,
                     dtype=np.float64)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[2:] != (3, 3) or arr.shape[1] < 3:
        raise ValueError(f"frame must have shape (B, N, 3, 3) or (N, 3, 3) with N >= 3, got {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ValueError("frame contains non-finite values (NaN or inf)")
    gram = np.einsum("bnij,bnkj->bnik", arr, arr) - np.eye(3)
    if np.abs(gram).max() > 1e-6 or (np.linalg.det(arr) < 0).any():
        raise ValueError(f"frame rows must be orthonormal and right-handed (max |D D^T - I| = "
                         f"{np.abs(gram).max():.3g})")
    return arr


def _cumulative(v: np.ndarray, h: float) -> np.ndarray:
    """int_0^s v by the trapezoid rule along axis 1 of v (B, N, ...)."""
    c = np.cumsum(0.5 * h * (v[:, 1:] + v[:, :-1]), axis=1)
    return np.concatenate((np.zeros_like(v[:, :1]), c), axis=1)


def statics(frame: np.ndarray, loads: SpaceLoads) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions r (B, N, 3) from the clamp, the carried load f (N, 3) and the moment m (B, N, 3) of the dead
    loads beyond each node (trapezoid rule, O(h^2)) for frames (B, N, 3, 3)."""
    n = frame.shape[1]
    h = loads.length / (n - 1)
    rest = loads.length - h * np.arange(n)
    r = _cumulative(frame[:, :, 2], h)
    f = loads.tip + rest[:, None] * loads.q
    a = _cumulative(r, h)
    tail = a[:, -1:] - a - rest[None, :, None] * r  # int_s^S (r(t) - r(s)) dt
    m = np.cross(r[:, -1:] - r, loads.tip) + np.cross(tail, loads.q)
    return r, f, m


def _skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros_like(v[..., 0])
    return np.stack((np.stack((z, -v[..., 2], v[..., 1]), -1), np.stack((v[..., 2], z, -v[..., 0]), -1),
                     np.stack((-v[..., 1], v[..., 0], z), -1)), axis=-2)


def operator(frame: np.ndarray, loads: SpaceLoads) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """eta d2E on the nodes 1..N-1 in body components, in the symmetric form M^-1/2 H M^-1/2 with the lumped
    stiffness-weighted mass M: diagonal blocks (B, N-1, 3, 3), coupling blocks (B, N-2, 3, 3), and the mass
    weights (B, N-1, 3) (module docstring)."""
    b, n = frame.shape[:2]
    h = loads.length / (n - 1)
    _, f, m = statics(frame, loads)
    eta = loads.eta[:, None, None, None]
    ks = np.einsum("bj,bnja,bnjc->bnac", loads.stiffness, frame, frame)  # K_s at the nodes
    ke = 0.5 * (ks[:, 1:] + ks[:, :-1]) / h
    me = _skew(0.5 * (m[:, 1:] + m[:, :-1]))
    w = np.full(n, h)
    w[0] = w[-1] = h / 2
    d3 = frame[:, :, 2]
    p = np.einsum("nj,bnj->bn", f, d3)[..., None, None] * np.eye(3)
    p -= 0.5 * (np.einsum("na,bnc->bnac", f, d3) + np.einsum("bna,nc->bnac", d3, f))
    diag = eta * w[:, None, None] * p
    diag[:, :-1] += ke
    diag[:, 1:] += ke
    up = -ke + 0.5 * eta * me
    # to body components at the nodes, phi_i = D_i psi_i: H_ij -> D_i H_ij D_j^T
    diag = np.einsum("bnia,bnac,bnjc->bnij", frame, diag, frame)[:, 1:]
    up = np.einsum("bnia,bnac,bnjc->bnij", frame[:, :-1], up, frame[:, 1:])[:, 1:]
    mass = w[None, 1:, None] * loads.stiffness[:, None, :]
    scale = 1.0 / np.sqrt(mass)
    diag = diag * scale[..., :, None] * scale[..., None, :]
    up = up * scale[:, :-1, :, None] * scale[:, 1:, None, :]
    return diag, up, mass


def _log_strain(frame: np.ndarray, h: float) -> np.ndarray:
    """u (B, N-1, 3) on the elements from neighbouring frames: R_e = D_i D_{i+1}^T = exp(h [u_e]x)."""
    rel = np.einsum("bnij,bnkj->bnik", frame[:, :-1], frame[:, 1:])
    v = 0.5 * np.stack((rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0],
                        rel[..., 1, 0] - rel[..., 0, 1]), -1)
    sin = np.linalg.norm(v, axis=-1)
    cos = 0.5 * (np.einsum("bnii->bn", rel) - 1.0)
    angle = np.arctan2(sin, cos)
    ratio = np.where(sin > 1e-8, angle / np.where(sin > 1e-8, sin, 1.0), 1.0 + sin**2 / 6)
    return v * ratio[..., None] / h


def _equilibrium_residual(frame: np.ndarray, loads: SpaceLoads, u0: np.ndarray) -> np.ndarray:
    """max |u - u0 - eta K^-1 D m| (B,) on the elements, u from the frames, u0 and m at the element midpoints."""
    n = frame.shape[1]
    h = loads.length / (n - 1)
    _, _, m = statics(frame, loads)
    body = np.einsum("bnij,bnj->bni", frame, m)
    mid = lambda v: 0.5 * (v[:, 1:] + v[:, :-1])  # noqa: E731
    rhs = mid(u0) + loads.eta[:, None, None] * mid(body) / loads.stiffness[:, None, :]
    return np.abs(_log_strain(frame, h) - rhs).max(axis=(1, 2))


def _solve_modes(diag, up, mass, length: float, margin: float):
    lam, vec = blockband.lowest(diag, up)
    b = diag.shape[0]
    index = np.zeros(b, dtype=np.int64)
    near = lam - 1e-6 * (1.0 + np.abs(lam)) <= 0.0  # elsewhere all eigenvalues are > 0
    if near.any():
        index[near] = blockband.count_below(diag[near], up[near], np.zeros(int(near.sum())))
    phi = vec / np.sqrt(mass)
    energy = (mass * phi**2).sum(axis=1)  # (B, k): each component's share of the metric
    modes = np.concatenate((np.zeros_like(phi[:, :1]), phi), axis=1)
    flat = modes.reshape(b, -1)
    modes = modes / np.take_along_axis(flat, np.abs(flat).argmax(axis=1)[:, None], axis=1)[:, :, None]
    return lam * length**2, index, modes, energy


def _report(frame, loads, components, u0, margin) -> SpaceStabilityReport:
    """The verdict from the operator restricted to the body components `components` (a slice of (d1, d2, d3))."""
    n = frame.shape[1]
    diag, up, mass = operator(frame, loads)
    sel = (Ellipsis, components, components)
    lam, index, modes, energy = _solve_modes(diag[sel], up[sel], mass[..., components], loads.length, margin)
    if n >= 21 and (n - 1) % 2 == 0:  # one Richardson step with the every-other-node grid
        cd, cu, cm = operator(frame[:, ::2], loads)
        coarse, _ = blockband.lowest(cd[sel], cu[sel])
        lam = (4 * lam - coarse * loads.length**2) / 3
    names = FAMILIES[components]
    family = [names[j] for j in energy.argmax(axis=1)]
    resid = np.full(frame.shape[0], np.nan) if u0 is None else _equilibrium_residual(frame, loads, u0)
    lam_t = torch.from_numpy(lam)
    return SpaceStabilityReport(stable=lam_t > margin, min_eigenvalue=lam_t, morse_index=torch.from_numpy(index),
                                mode=torch.from_numpy(modes), family=family,
                                equilibrium_residual=torch.from_numpy(resid))


def stability_space(frame, scene: Scene, u0=None, margin: float = 0.0, b2=None,
                    twist_ratio=None) -> SpaceStabilityReport:
    """Second-variation stability of the spatial equilibria `frame` of B rods, all modes (module docstring).

    Args:
        frame: (B, N, 3, 3) or (N, 3, 3) the material frame on N >= 3 uniform nodes over [0, S], rows d1, d2, d3.
        scene: the rods' `Scene` (dead loads only).
        u0: (B, N, 3) or (N, 3) the rest Darboux vector (kappa1, kappa2, tau) on the nodes, for the equilibrium
            residual only (the second variation needs the frame and the loads alone); None: not checked.
        margin: a rod is `stable` when min_eigenvalue > margin.
        b2, twist_ratio: float or (B,), in place of the scene's.

    Returns:
        `SpaceStabilityReport`, k = 3.
    """
    fr = _frame_rows(frame)
    loads = space_loads(scene, fr.shape[0], b2, twist_ratio)
    if u0 is not None:
        u0 = np.asarray(u0.detach().cpu().double().numpy() if isinstance(u0, torch.Tensor) else u0, np.float64)
        u0 = np.broadcast_to(u0[None] if u0.ndim == 2 else u0, fr.shape[:3])
    return _report(fr, loads, slice(0, 3), u0, margin)


def out_of_plane(theta, scene: Scene, margin: float = 0.0, b2=None, twist_ratio=None) -> SpaceStabilityReport:
    """The out-of-plane modes (bending about d2, twisting about d3) of B planar equilibria theta (B, N) or (N,),
    which the planar check (`rodnet.stability.stability`, the in-plane modes) does not see; k = 2 (module
    docstring). b2 and twist_ratio as in `stability_space`."""
    th = np.asarray(theta.detach().cpu().double().numpy() if isinstance(theta, torch.Tensor) else theta, np.float64)
    th = th[None] if th.ndim == 1 else th
    if th.ndim != 2 or th.shape[1] < 3 or not np.isfinite(th).all():
        raise ValueError(f"theta must be finite with shape (B, N) or (N,), N >= 3, got {tuple(th.shape)}")
    loads = space_loads(scene, th.shape[0], b2, twist_ratio)
    return _report(planar_frame(th), loads, slice(1, 3), None, margin)


__all__ = ["SpaceLoads", "SpaceStabilityReport", "out_of_plane", "planar_frame", "space_loads", "stability_space",
           "statics"]
