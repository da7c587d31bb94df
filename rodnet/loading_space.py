"""Does quasi-static loading from eta = 0 end on a spatial equilibrium? Energy minimisation along the load, in space.

The spatial counterpart of `rodnet.stability.reached_by_loading` (docs/physics.md "Rods in space: stability"),
and like it a method that shares no code with the shooting solver or with the second variation of
`rodnet.stability_space`: the discrete rod energy

    eta E_h = sum_e h/2 (u_e - u0_e)^T K (u_e - u0_e) - eta sum_i w_i f_i . d3_i,
    u_e = vee(D_i D_{i+1}^T) / h   (D_i the rows d1, d2, d3 at node i),

is *minimised* at each of a sequence of loads eta_k from 0 (where the minimiser is the natural shape) up to eta.
vee(D_i D_{i+1}^T) is sin(angle) times the axis of the rotation between neighbouring frames, so u_e is the strain
to second order (sin(h |u|) / h); u0_e is the same measure of the natural shape's frames (built from the element
means of the rest Darboux vector), so that the natural shape is the exact minimiser at eta = 0. w_i are the
trapezoid weights and f_i the carried dead load. Each minimisation is a damped Newton on small rotations psi_i of
the frames (d_j -> exp([psi_i]x) d_j; the clamp frame is fixed). Its gradient and Hessian are exact: with exp to
second order, each element's relative rotation D_i exp([psi_i])^T exp([psi_j]) D_j^T is a known quadratic in
(psi_i, psi_j), and so the Hessian is block-tridiagonal (3 x 3 blocks, `rodnet.blockband`). A Levenberg shift where
it is indefinite, a backtracking line search, and a step along the negative-curvature direction out of a saddle.

A small out-of-plane imperfection (`imperfection`, added to kappa2, the bend about d2) is put into the rest shape,
so that a rod whose equilibrium loses stability out of its plane along the load leaves the plane, as a real rod
does; a symmetric path would stay on the unstable branch.

Why the load steps have no secant predictor: the frames live on SO(3); the previous minimum is the start, and a
step whose minimum turns any frame by more than `max_turn` from it is refined.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.interpolate import CubicSpline

from . import blockband
from .scene import Scene
from .stability_space import SpaceLoads, _frame_rows, planar_frame, space_loads


@dataclass
class SpaceLoadingReport:
    """Outcome of quasi-static loading from eta = 0 for B rods in space.

    reached (B,) bool: the end shape lies within tol * S of the target everywhere; distance (B,) max |r_loaded -
    r_target| over the fine grid (inf where loading failed); out_of_plane (B,) max |z| of the loaded shape for
    a planar target (NaN for a spatial one); positions (B, n, 3) and frame (B, n, 3, 3) of the loaded end shape on
    the fine grid s (n,); steps (B,) accepted load steps; snaps (B,) load steps refused down to the smallest step
    and taken anyway (the minimum the rod sat in disappeared: a fold, buckling).
    """

    reached: torch.Tensor
    distance: torch.Tensor
    out_of_plane: torch.Tensor
    positions: torch.Tensor
    frame: torch.Tensor
    s: torch.Tensor
    steps: torch.Tensor
    snaps: torch.Tensor


# -- the discrete energy -----------------------------------------------------------------------------------------
def _skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros_like(v[..., 0])
    return np.stack((np.stack((z, -v[..., 2], v[..., 1]), -1), np.stack((v[..., 2], z, -v[..., 0]), -1),
                     np.stack((-v[..., 1], v[..., 0], z), -1)), -2)


_GEN = _skew(np.eye(3))  # the generators [e_a]x, (3, 3, 3)
_GEN2 = np.einsum("aij,bjk->abik", _GEN, _GEN)  # [e_a]x [e_b]x


def _vee(x: np.ndarray) -> np.ndarray:
    """The axial vector of the skew part of x (..., 3, 3): sin(angle) axis for a rotation."""
    return 0.5 * np.stack((x[..., 2, 1] - x[..., 1, 2], x[..., 0, 2] - x[..., 2, 0], x[..., 1, 0] - x[..., 0, 1]), -1)


def _rotation(psi: np.ndarray) -> np.ndarray:
    """exp([psi]x) (..., 3, 3), Rodrigues' formula with series for small angles."""
    t2 = (psi * psi).sum(-1)[..., None, None]
    t = np.sqrt(t2)
    small = t2 < 1e-8
    safe = np.where(small, 1.0, t)
    a = np.where(small, 1 - t2 / 6, np.sin(t) / safe)
    b = np.where(small, 0.5 - t2 / 24, (1 - np.cos(t)) / safe**2)
    k = _skew(psi)
    return np.eye(3) + a * k + b * (k @ k)


@dataclass
class _Path:
    """What every rod's energy needs: the rest strains u0e (B, n-1, 3) in the energy's measure, stiffness k (B, 3),
    the trapezoid weights times the carried load wf (n, 3), the spacing h."""

    u0e: np.ndarray
    k: np.ndarray
    wf: np.ndarray
    h: float

    def strain(self, frame: np.ndarray) -> np.ndarray:
        """u_e = vee(D_i D_{i+1}^T) / h (R, n-1, 3): sin(h |u|) / h along the axis, a second-order strain."""
        return _vee(frame[:, :-1] @ frame[:, 1:].transpose(0, 1, 3, 2)) / self.h

    def energy(self, frame: np.ndarray, eta: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """eta E_h (R,) of the rods `rows` at frames (R, n, 3, 3) and loads eta (R,)."""
        z = self.strain(frame) - self.u0e[rows]
        bend = 0.5 * self.h * np.einsum("rei,ri,rei->r", z, self.k[rows], z)
        return bend - eta * np.einsum("ni,rni->r", self.wf, frame[:, :, 2])

    def derivatives(self, frame: np.ndarray, eta: np.ndarray, rows: np.ndarray):
        """Gradient (R, n-1, 3) and the Hessian's blocks (R, n-1, 3, 3), (R, n-2, 3, 3) of eta E_h in the rotations
        psi of the nodes 1..n-1 at psi = 0, exact: with exp([psi]) = I + [psi] + [psi]^2 / 2 + O(3), each element's
        D_i exp([psi_i])^T exp([psi_j]) D_j^T, and so its strain, is a known quadratic in (psi_i, psi_j)."""
        r, n = frame.shape[:2]
        h = self.h
        di, dj = frame[:, :-1], frame[:, 1:]
        one = np.einsum("reik,akl,rejl->reaij", di, _GEN, dj)  # D_i [e_a] D_j^T
        two = np.einsum("reik,abkl,rejl->reabij", di, _GEN2, dj)  # D_i [e_a][e_b] D_j^T
        jac = _vee(one).transpose(0, 1, 3, 2) / h  # d u / d psi_j (R, n-1, 3 (u), 3 (a)); d / d psi_i is minus it
        jac = np.concatenate((-jac, jac), axis=-1)  # (R, n-1, 3, 6)
        sym = _vee(0.5 * (two + two.transpose(0, 1, 3, 2, 4, 5))) / h  # (R, n-1, 3 (a), 3 (b), 3 (u))
        cross = -_vee(two) / h
        hess_u = np.zeros(frame.shape[:1] + (n - 1, 3, 6, 6))  # d2 u_c / dx dx, x = (psi_i, psi_j)
        hess_u[..., :3, :3] = sym.transpose(0, 1, 4, 2, 3)
        hess_u[..., 3:, 3:] = sym.transpose(0, 1, 4, 2, 3)
        hess_u[..., :3, 3:] = cross.transpose(0, 1, 4, 2, 3)
        hess_u[..., 3:, :3] = cross.transpose(0, 1, 4, 3, 2)
        kz = self.k[rows, None] * (self.strain(frame) - self.u0e[rows])  # (R, n-1, 3)
        g6 = h * np.einsum("recx,rec->rex", jac, kz)
        h6 = h * (np.einsum("recx,rc,recy->rexy", jac, self.k[rows], jac) + np.einsum("rec,recxy->rexy", kz, hess_u))
        grad = np.zeros((r, n, 3))
        grad[:, :-1] += g6[..., :3]
        grad[:, 1:] += g6[..., 3:]
        diag = np.zeros((r, n, 3, 3))
        diag[:, :-1] += h6[..., :3, :3]
        diag[:, 1:] += h6[..., 3:, 3:]
        up = h6[:, 1:, :3, 3:]
        # the load, -eta w_i f_i . exp([psi_i]) d3_i: gradient -eta w_i d3_i x f_i, Hessian eta w_i P_i
        d3 = frame[:, :, 2]
        wf = np.broadcast_to(self.wf, d3.shape)
        grad -= eta[:, None, None] * np.cross(d3, wf)
        p = np.einsum("rni,rni->rn", wf, d3)[..., None, None] * np.eye(3)
        p -= 0.5 * (wf[..., :, None] * d3[..., None, :] + d3[..., :, None] * wf[..., None, :])
        diag += eta[:, None, None, None] * p
        return grad[:, 1:], diag[:, 1:], up


def _turn(frame: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Frames (R, n, 3, 3) with node i's rows turned by exp([psi_i]x) (psi (R, n-1, 3), node 0 fixed)."""
    out = frame.copy()
    out[:, 1:] = frame[:, 1:] @ _rotation(psi).transpose(0, 1, 3, 2)
    return out


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The largest rotation (R,) between frames a and b (R, n, 3, 3) over the nodes."""
    rel = a @ b.transpose(0, 1, 3, 2)
    cos = np.clip(0.5 * (np.einsum("rnii->rn", rel) - 1.0), -1.0, 1.0)
    return np.arctan2(np.linalg.norm(_vee(rel), axis=-1), cos).max(axis=1)


def _minimise(path: _Path, frame: np.ndarray, eta: np.ndarray, ids: np.ndarray, max_iter: int = 60):
    """Minimise eta E_h of R rods (the path's rows ids (R,)) at loads eta (R,) from frames (R, n, 3, 3), all at
    once. Returns the frames and the mask (R,) of rods that converged (a Newton step below 1e-10 at a
    positive-definite Hessian)."""
    r = frame.shape[0]
    done, failed = np.zeros(r, dtype=bool), np.zeros(r, dtype=bool)
    escapes = np.zeros(r, dtype=np.int64)
    f = path.energy(frame, eta, ids)
    eye = np.eye(3)
    for _ in range(max_iter):
        live = np.flatnonzero(~done)
        if not live.size:
            break
        fr, et = frame[live], eta[live]
        grad, diag, up = path.derivatives(fr, et, ids[live])
        step, pd = blockband.solve(diag, up, -grad)
        shift = np.zeros(live.size)
        todo = np.flatnonzero(~pd)
        scale = 1e-6 * np.abs(diag[todo]).max(axis=(1, 2, 3), initial=0.0)
        for _ in range(59):  # Levenberg: the smallest shift 4^j * scale that makes the Hessian positive definite
            if not todo.size:
                break
            shift[todo] = np.maximum(4 * shift[todo], scale)
            x, ok = blockband.solve(diag[todo] + shift[todo, None, None, None] * eye, up[todo], -grad[todo])
            step[todo[ok]] = x[ok]
            todo, scale = todo[~ok], scale[~ok]
        failed[live[todo]] = True
        size = np.abs(step).max(axis=(1, 2))
        small = size < 1e-10
        conv = small & (shift == 0)
        saddle = small & (shift > 0)
        failed[live[saddle & (escapes[live] >= 4)]] = True
        for j in np.flatnonzero(saddle & (escapes[live] < 4)):  # leave a saddle along the negative curvature
            escapes[live[j]] += 1
            _, vec = blockband.lowest(diag[j : j + 1], up[j : j + 1])
            step[j] = 0.1 * vec[0] / np.abs(vec[0]).max()
        done[live[conv]] = True
        done |= failed
        move = np.flatnonzero(~done[live])
        # a quadratically converging step (below 1e-7) changes the energy by less than its rounding: taken as is
        quick = (size < 1e-7) & (shift == 0)
        slope = np.einsum("rni,rni->r", grad, step)
        alpha = np.ones(live.size)
        for _ in range(40):
            if not move.size:
                break
            trial = _turn(fr[move], alpha[move, None, None] * step[move])
            ft = path.energy(trial, et[move], ids[live[move]])
            ok = (np.isfinite(ft) & (ft <= f[live[move]] + 1e-4 * alpha[move] * slope[move])) | quick[move]
            take = live[move[ok]]
            frame[take], f[take] = trial[ok], ft[ok]
            alpha[move[~ok]] *= 0.5
            move = move[~ok]
        failed[live[move]] = True  # no descent found along the step
        done |= failed
    return frame, done & ~failed


def _natural_frames(clamp: np.ndarray, u0: np.ndarray, h: float) -> np.ndarray:
    """The unloaded rod, D_{i+1} = exp(-h [u0_e]x) D_i from the clamp frames (B, 3, 3), u0 (B, n-1, 3)."""
    steps = _rotation(-h * u0)
    out = [clamp]
    for e in range(u0.shape[1]):
        out.append(steps[:, e] @ out[-1])
    return np.stack(out, 1)


def _load_paths(path: _Path, natural: np.ndarray, eta_end: np.ndarray, length: float, max_turn: float,
                max_steps: int):
    """Follow the minimum of each of B rods from eta = 0 (the natural frames (B, n, 3, 3)) to eta_end (B,), all
    rods at once (one load step of every rod still loading per pass). Returns frames (B, n, 3, 3), steps, snaps
    and ok (B,)."""
    b = natural.shape[0]
    frame = natural.copy()
    eta = np.zeros(b)
    step = np.minimum(eta_end, 0.25 / length**3)
    floor = 1e-4 * np.maximum(eta_end, 1e-12)
    steps, snaps = np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64)
    ok = np.ones(b, dtype=bool)
    live = np.flatnonzero(eta < eta_end)
    while live.size:
        target = np.minimum(eta[live] + step[live], eta_end[live])
        new, conv = _minimise(path, frame[live].copy(), target, live)
        turn = _angle(new, frame[live])
        refine = (~conv | (turn > max_turn)) & (step[live] > floor[live])
        accept = ~refine & conv
        step[live[refine]] *= 0.5
        ok[live[~refine & ~conv]] = False
        idx = live[accept]
        snaps[idx] += turn[accept] > max_turn
        frame[idx], eta[idx] = new[accept], target[accept]
        steps[idx] += 1
        step[idx[turn[accept] < 0.5 * max_turn]] *= 1.5
        live = np.flatnonzero(ok & (eta < eta_end) & (steps < max_steps))
    ok &= eta >= eta_end
    return frame, steps, snaps, ok


def _positions(frame: np.ndarray, h: float) -> np.ndarray:
    c = np.cumsum(0.5 * h * (frame[:, 1:, 2] + frame[:, :-1, 2]), axis=1)
    return np.concatenate((np.zeros_like(c[:, :1]), c), axis=1)


def loading_space(u0, clamp, scene: Scene, target_positions, loads: SpaceLoads, tol: float = 1e-2,
                  n_nodes: int | None = None, imperfection: float = 1e-3, max_turn: float = 0.3,
                  max_steps: int = 2000, planar: bool = False) -> SpaceLoadingReport:
    """Quasi-static loading in space of B rods (module docstring), against target positions (B, N, 3) relative to
    the clamp. u0 (B, N, 3) rest Darboux vector on the N nodes, clamp (B, 3, 3) the clamp frames. n_nodes: the
    path's fine grid, a multiple of N - 1 intervals (default: >= 400 intervals and at most about 0.1 rad of rest
    curvature between neighbouring nodes); tol: reached when max |r_loaded - r_target| <= tol * S."""
    b, n = target_positions.shape[:2]
    length = loads.length
    if n_nodes is None:  # >= 400 intervals, and at most 0.1 rad of rest curvature between neighbouring nodes
        turn = float(np.abs(np.asarray(u0)).max(initial=0.0)) * math.sqrt(3) * length
        n_nodes = (n - 1) * math.ceil(max(400, turn / 0.1) / (n - 1)) + 1
    if not (isinstance(n_nodes, int) and n_nodes >= 3 and (n_nodes - 1) % (n - 1) == 0):
        raise ValueError(f"n_nodes must be an integer >= 3 with n_nodes - 1 a multiple of {n - 1}, got {n_nodes!r}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    s = np.linspace(0.0, length, n_nodes)
    h = s[1] - s[0]
    fine = CubicSpline(np.linspace(0.0, length, n), u0, axis=1)(np.linspace(0.0, length, 2 * n_nodes - 1))
    u0e = (fine[:, 0:-2:2] + 4 * fine[:, 1::2] + fine[:, 2::2]) / 6  # Simpson: element means
    u0e[..., 1] += imperfection
    if (h * np.linalg.norm(u0e, axis=-1)).max() > 0.5:
        raise ValueError(f"n_nodes={n_nodes} is too coarse for this rest shape (a rotation of more than 0.5 rad "
                         "between neighbouring nodes); give more nodes")
    w = np.full(n_nodes, h)
    w[0] = w[-1] = h / 2
    carried = loads.tip + (length - s)[:, None] * loads.q
    natural = _natural_frames(np.asarray(clamp, dtype=np.float64), u0e, h)
    path = _Path(np.zeros_like(u0e), loads.stiffness, w[:, None] * carried, h)
    path.u0e = path.strain(natural)  # the rest strains in the energy's own measure: the natural shape is exact
    frame, steps, snaps, ok = _load_paths(path, natural, loads.eta, length, max_turn, max_steps)
    pos = _positions(frame, h)
    every = (n_nodes - 1) // (n - 1)
    dist = np.linalg.norm(pos[:, ::every] - target_positions, axis=-1).max(axis=1)
    dist = np.where(ok, dist, np.inf)
    side = np.abs(pos[..., 2]).max(axis=1) if planar else np.full(b, np.nan)
    t = torch.from_numpy
    return SpaceLoadingReport(reached=t(dist <= tol * length), distance=t(dist), out_of_plane=t(side),
                              positions=t(pos), frame=t(frame), s=t(s), steps=t(steps), snaps=t(snaps))


def planar_loading_space(kappa0, scene: Scene, theta_target, tol: float = 1e-2, b2=None, twist_ratio=None,
                         imperfection: float = 1e-3, n_nodes: int | None = None) -> SpaceLoadingReport:
    """`loading_space` for B planar designs: kappa0 and theta_target (B, N) on N uniform nodes (module docstring);
    the rest shape (kappa0, imperfection, 0), the clamp frame of theta0."""
    th = np.asarray(theta_target.detach().cpu().double().numpy() if isinstance(theta_target, torch.Tensor)
                    else theta_target, np.float64)
    th = th[None] if th.ndim == 1 else th
    kap = np.asarray(kappa0.detach().cpu().double().numpy() if isinstance(kappa0, torch.Tensor) else kappa0,
                     np.float64)
    kap = np.broadcast_to(kap[None] if kap.ndim == 1 else kap, th.shape)
    b, n = th.shape
    loads = space_loads(scene, b, b2, twist_ratio)
    theta0 = scene.load_tensors(b, torch.float64, "cpu")["theta0"].numpy()
    frame = planar_frame(th)
    h = loads.length / (n - 1)
    target = _positions(frame, h)
    u0 = np.stack((kap, np.zeros_like(kap), np.zeros_like(kap)), -1)
    clamp = planar_frame(theta0[:, None])[:, 0]
    return loading_space(u0, clamp, scene, target, loads, tol=tol, n_nodes=n_nodes, imperfection=imperfection,
                         planar=True)


def spatial_loading(u0, frame, scene: Scene, tol: float = 1e-2, b2=None, twist_ratio=None,
                    imperfection: float = 1e-3, n_nodes: int | None = None) -> SpaceLoadingReport:
    """`loading_space` for B spatial designs: u0 (B, N, 3) and the target frames (B, N, 3, 3) (module docstring);
    the clamp frame is the target's first."""
    fr = _frame_rows(frame)
    b, n = fr.shape[:2]
    loads = space_loads(scene, b, b2, twist_ratio)
    u = np.asarray(u0.detach().cpu().double().numpy() if isinstance(u0, torch.Tensor) else u0, np.float64)
    u = np.broadcast_to(u[None] if u.ndim == 2 else u, (b, n, 3))
    target = _positions(fr, loads.length / (n - 1))
    return loading_space(u, fr[:, 0], scene, target, loads, tol=tol, n_nodes=n_nodes, imperfection=imperfection)


__all__ = ["SpaceLoadingReport", "planar_loading_space", "spatial_loading"]
