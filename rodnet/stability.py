"""Is an equilibrium the shape a real rod hangs in? The second variation and an independent loading path.

Two questions, two checks (docs/physics.md §3.5-3.6 and §4.5), both for B rods at once:

- `stability`: is the equilibrium theta(s) a local minimum of the energy? For dead loads the scaled energy is
  a local functional of theta alone. With x, y integrated by parts (int_0^S y ds = int_0^S (S - t) sin theta dt),

      E[theta] = int_0^S 0.5 (theta' - kappa0)^2 / eta + W(t, theta) dt,
      W(t, theta) = -f_x(t) cos theta - f_y(t) sin theta,   f(t) = (S - t) q + P,

  where q is the distributed dead load (gravity: q = (0, -1)) and P the dead tip force, both in rho*A*g units;
  f(t) is the load carried beyond t. The Euler-Lagrange equation is M' = W_theta with M = (theta' - kappa0)/eta,
  i.e. `eq:ODE` with V, T in closed form (fact 1). Over admissible variations u (u(0) = 0 at the clamp, free
  at S) the second variation is

      d2E[u] = int_0^S u'^2 / eta + W_tt(t, theta) u^2 dt,   W_tt = f_x cos theta + f_y sin theta,

  and the equilibrium is stable when d2E is positive definite. We report the lowest eigenvalue of the
  Sturm-Liouville problem -u'' + eta W_tt u = lambda u, u(0) = 0, u'(S) = 0, made dimensionless by S^2:
  `min_eigenvalue` = S^2 lambda_1 = S^2 min_u (eta d2E[u]) / int u^2. It is pi^2/4 for an unloaded rod
  and crosses zero where the rod buckles; its sign is that of the Jacobi conjugate-point test (a conjugate
  point in (0, S] exists iff lambda_1 < 0), and `morse_index` counts the unstable directions.

  Why an eigenvalue and not the bare conjugate-point test: it says *how* stable (a margin that can be
  tracked along a design), and on the grid it is the lowest eigenvalue of a symmetric tridiagonal matrix,
  O(N) per rod by shifted inverse iteration (`rodnet.tridiagonal.lowest`), all rods in the same array operations.

  Discretisation: linear finite elements for u on the solver's grid with the mass and potential lumped on
  the nodes (trapezoid rule), i.e. the standard second-order finite-difference operator with the half cell at
  the free end. The eigenvalue error is O(h^2); when N - 1 is even the value on every other node is used
  for one Richardson step, (4 lambda_h - lambda_2h) / 3, which is O(h^4). Greenhill's column (straight rod
  clamped upward) is reproduced to ~1e-8 relative on N = 101 (tests/test_stability.py).

- `reached_by_loading`: does quasi-static loading from eta = 0 end on that equilibrium? An independent
  path-following that shares no code with `rodnet.shooting`: the energy above, discretised with linear
  elements in theta on a fine grid, is *minimised* at each of a sequence of loads eta_k from 0 (where the
  minimiser is the natural shape) up to eta. Each minimisation is a damped Newton with a Levenberg shift on
  the tridiagonal Hessian (L D L^T, LAPACK pttrf); a point where the Hessian is indefinite is left along its
  negative-curvature direction, so every load ends in a local minimum. Why minimise instead of solving the
  equilibrium equations: an overdamped real rod follows a local minimum of its energy and, where that
  minimum disappears (a fold), snaps to another one. A descent method does the same; a root finder may
  follow an unstable branch or stall at the fold.

A follower force (a tip force along the tip tangent) has no potential, so neither check applies to it: for such
a scene `verify_design` uses `dynamic_stability` (the linearised dynamics: flutter and divergence) and
`follower_loading` (the equilibrium continued in load by the shooting solver, judged at every level), docs/physics.md
§3.7.

Batching: the B rods advance together, one Newton iteration of every rod still loading per pass of one loop
(`_load_paths`); each rod keeps its own load step, iterate, shift, line search and verdict, and leaves the
batch when it arrives or fails. The tridiagonal systems of all rods go to LAPACK as one block-diagonal system
(`rodnet.tridiagonal.solve`). A rod's answer is that of the same algorithm run on it alone, up to rounding:
tests/test_stability.py compares both checks with the per-rod code path they replaced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from scipy.interpolate import CubicSpline
from scipy.linalg import eigh_tridiagonal

from . import tridiagonal
from .scene import Scene


@dataclass
class StabilityReport:
    """Second-variation verdict for B rods.

    stable (B,) bool; min_eigenvalue (B,) float64, S^2 times the lowest eigenvalue of eta * d2E (module
    docstring; pi^2/4 for an unloaded rod, < 0 when unstable); morse_index (B,) number of negative discrete
    eigenvalues (unstable directions); mode (B, N) the lowest eigenfunction on the nodes (u(0) = 0, max
    |u| = 1); equilibrium_residual (B,) max |theta' - kappa0 - eta M| on the nodes with theta' by second-order
    differences and M the moment of the loads beyond s: how far theta is from an equilibrium of kappa0
    (O(h^2) for a true one).
    """

    stable: torch.Tensor
    min_eigenvalue: torch.Tensor
    morse_index: torch.Tensor
    mode: torch.Tensor
    equilibrium_residual: torch.Tensor


@dataclass
class LoadingReport:
    """Outcome of quasi-static loading from eta = 0 for B rods.

    reached (B,) bool: the end shape lies within `tol` of the target everywhere; distance (B,) max
    |Gamma_loaded(s) - Gamma_target(s)| over the fine grid; theta (B, n) the loaded end shape on the fine grid
    s (n,); steps (B,) accepted load steps; snaps (B,) load steps across which the minimum the rod sat in
    disappeared and it jumped to another one (a fold, buckling).
    """

    reached: torch.Tensor
    distance: torch.Tensor
    theta: torch.Tensor
    s: torch.Tensor
    steps: torch.Tensor
    snaps: torch.Tensor


# -- inputs ---------------------------------------------------------------------------------------------
def conservative_loads(scene: Scene, batch: int) -> dict[str, torch.Tensor]:
    """`Scene.load_tensors` of B rods in float64 on the CPU, for the energy tests (here and in
    `rodnet.stability_space`): refused for a follower force (no energy) or a scene of another batch size."""
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a rodnet.Scene, got {type(scene).__name__}")
    if scene.needs_general_shooting:
        raise ValueError("scene has a follower force: it is not conservative, so the energy test does not apply")
    if scene.batch_size not in (1, batch):
        raise ValueError(f"scene has batch size {scene.batch_size} but the rods have B={batch}")
    return scene.load_tensors(batch, torch.float64, "cpu")


def _loads(scene: Scene, batch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """eta (B,), theta0 (B,), q (2,) distributed dead load, p (2,) dead tip force, as numpy float64."""
    t = conservative_loads(scene, batch)
    return t["eta"].numpy(), t["theta0"].numpy(), t["q"].numpy(), t["tip"].numpy()


def _as_rows(value, name: str) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().double().numpy()
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(f"{name} must have shape (B, N) or (N,) with N >= 3, got {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


def _kappa_rows(kappa0, n: int, length: float, batch: int) -> np.ndarray:
    """kappa0 (B, n) on n uniform nodes from a (B, N)/(N,) tensor or a callable of s."""
    if callable(kappa0) and not isinstance(kappa0, torch.Tensor):
        s = torch.linspace(0.0, length, n, dtype=torch.float64)
        out = torch.as_tensor(kappa0(s), dtype=torch.float64)
        arr = _as_rows(out.expand(n) if out.ndim == 0 else out, "kappa0")
    else:
        arr = _as_rows(kappa0, "kappa0")
        if arr.shape[1] != n:
            arr = CubicSpline(np.linspace(0.0, length, arr.shape[1]), arr, axis=1)(np.linspace(0.0, length, n))
    if arr.shape[0] not in (1, batch):
        raise ValueError(f"kappa0 has B={arr.shape[0]} rods but theta has B={batch}")
    return np.broadcast_to(arr, (batch, n))


def _carried(s: np.ndarray, length: float, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """f(s) = (S - s) q + P, the dead load carried beyond s: (fx, fy), each (n,)."""
    return (length - s) * q[0] + p[0], (length - s) * q[1] + p[1]


# -- batched linear algebra --------------------------------------------------------------------------------
def _cos_sin(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of an array, through torch: numpy's float64 cos/sin are scalar loops, about 10x slower than
    torch's vectorised ones, and they are most of the loading path's arithmetic."""
    t = torch.from_numpy(np.require(theta, np.float64, ["C", "W"]))
    return torch.cos(t).numpy(), torch.sin(t).numpy()


# -- second variation ------------------------------------------------------------------------------------
def _operator(w_tt: np.ndarray, eta: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-u'' + eta W_tt u on the nodes 1..n-1 of a uniform grid for B rods (w_tt (B, n)), in the symmetric form
    M^-1/2 K M^-1/2 with the lumped mass M: diagonal (B, n-1), off-diagonal (n-2,) and mass (n-1,)."""
    n = w_tt.shape[1]
    mass = np.full(n - 1, h)
    mass[-1] = h / 2
    diag = np.full(n - 1, 2.0 / h)
    diag[-1] = 1.0 / h
    diag = (diag + eta[:, None] * mass * w_tt[:, 1:]) / mass
    return diag, -1.0 / h / np.sqrt(mass[:-1] * mass[1:]), mass


def _positions(theta: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """x, y (B, n) from the clamp by the trapezoid rule, for theta (B, n)."""
    c, s = _cos_sin(theta)
    zero = np.zeros((theta.shape[0], 1))
    x = np.concatenate((zero, np.cumsum(0.5 * h * (c[:, 1:] + c[:, :-1]), axis=1)), axis=1)
    y = np.concatenate((zero, np.cumsum(0.5 * h * (s[:, 1:] + s[:, :-1]), axis=1)), axis=1)
    return x, y


def _equilibrium_residual(theta, kappa, eta, h, length, q, p) -> np.ndarray:
    """max |theta' - kappa0 - eta M| (B,) for theta, kappa (B, n), eta (B,), with the moment of the loads beyond s
    M(s) = ((Gamma(S) - Gamma(s)) x P + int_s^S (Gamma(t) - Gamma(s)) x q dt)_z."""
    x, y = _positions(theta, h)

    def tail(v):  # int_s^S v dt by the trapezoid rule
        c = np.cumsum(0.5 * h * (v[:, 1:] + v[:, :-1]), axis=1)
        return np.concatenate((c[:, -1:], c[:, -1:] - c), axis=1)

    rest = length - np.arange(theta.shape[1]) * h
    dx = tail(x) - rest * x
    dy = tail(y) - rest * y
    moment = dx * q[1] - dy * q[0] + (x[:, -1:] - x) * p[1] - (y[:, -1:] - y) * p[0]
    slope = np.gradient(theta, h, axis=1, edge_order=2)
    return np.abs(slope - kappa - eta[:, None] * moment).max(axis=1)


def stability(kappa0, scene: Scene, theta, margin: float = 0.0) -> StabilityReport:
    """Second-variation stability of the equilibria theta of B rods, all at once (module docstring).

    Args:
        kappa0: (B, N) or (N,) natural curvature on the N uniform nodes of theta, or a callable of s. Only the
            equilibrium check uses it: the second variation depends on theta and the loads alone.
        scene: the rods' `Scene` (dead loads only; a follower force is not conservative: `dynamic_stability`).
        theta: (B, N) or (N,) equilibrium angles on N >= 3 uniform nodes over [0, S].
        margin: a rod is `stable` when min_eigenvalue > margin.

    Returns:
        `StabilityReport`.
    """
    th = _as_rows(theta, "theta")
    b, n = th.shape
    length = float(scene.length)
    eta, _, q, p = _loads(scene, b)
    kap = _kappa_rows(kappa0, n, length, b)
    h = length / (n - 1)
    s = np.linspace(0.0, length, n)
    fx, fy = _carried(s, length, q, p)
    c, sn = _cos_sin(th)
    w_tt = fx * c + fy * sn
    diag, off, mass = _operator(w_tt, eta, h)
    lam, vec = tridiagonal.lowest(diag, off)
    index = np.zeros(b, dtype=np.int64)
    near = lam - 1e-6 * (1.0 + np.abs(lam)) <= 0.0  # elsewhere `tridiagonal.lowest` has shown all eigenvalues > 0
    if near.any():
        index[near] = tridiagonal.count_below(diag[near], off, np.zeros(int(near.sum())))
    modes = np.concatenate((np.zeros((b, 1)), vec / np.sqrt(mass)), axis=1)
    modes = modes / np.take_along_axis(modes, np.abs(modes).argmax(axis=1)[:, None], axis=1)
    lam = lam * length**2
    if n >= 21 and (n - 1) % 2 == 0:  # one Richardson step with the every-other-node grid
        coarse, _ = tridiagonal.lowest(*_operator(w_tt[:, ::2], eta, 2 * h)[:2])
        lam = (4 * lam - coarse * length**2) / 3
    resid = _equilibrium_residual(th, kap, eta, h, length, q, p)
    lam_t = torch.from_numpy(lam)
    return StabilityReport(stable=lam_t > margin, min_eigenvalue=lam_t, morse_index=torch.from_numpy(index),
                           mode=torch.from_numpy(modes), equilibrium_residual=torch.from_numpy(resid))



# -- a follower load: the linearised dynamics ----------------------------------------------------------------
def dynamic_stability(kappa0, scene: Scene, theta, margin: float = 0.0) -> StabilityReport:
    """Lyapunov stability of the equilibria theta of B rods under loads that may follow the rod (a tip follower
    force), from the linearised dynamics (docs/physics.md §3.7). A follower force does no work derivable from a
    potential, so `stability`'s energy test does not apply: an equilibrium can lose stability by flutter (two
    vibration frequencies merge and grow complex) with no adjacent equilibrium at all (Beck's column).

    On the solver's N nodes, with u (N-1,) the angle perturbations (u_0 = 0 at the clamp), the small motions
    obey M u'' + K u = 0 with K = K_dead + K_follow: K_dead the second variation of `stability` with the tip
    force frozen at its equilibrium value P + F t(S), and K_follow[i, N-1] = -eta F m_i cos(theta(S) - theta_i)
    the turning of the follower with the tip (not symmetric), m_i the lumped node weights; M the kinetic
    energy's mass in angle coordinates, M_il = sum_j m_j C_ji C_jl cos(theta_i - theta_l), C_ji = d Gamma_j /
    d theta_i by the trapezoid rule (rotary inertia neglected). The rod is stable when every eigenvalue mu of
    K u = mu M u is real and positive (mu = omega^2 rho A / (E I)).

    Args:
        kappa0: (B, N) or (N,) natural curvature on the nodes of theta, or a callable of s (only the
            equilibrium check uses it).
        scene: the rods' `Scene`: dead loads and a tip follower force.
        theta: (B, N) or (N,) equilibrium angles on N >= 3 uniform nodes over [0, S].
        margin: a rod is `stable` when every eigenvalue is real and min_eigenvalue > margin.

    Returns:
        `StabilityReport` with min_eigenvalue (B,) = S^4 min Re mu (the unloaded cantilever's is 1.8751^4 =
        12.36), morse_index (B,) the number of eigenvalues that are not real and positive, mode (B, N) the
        real part of the lowest mode, equilibrium_residual as in `stability` with the follower at its
        equilibrium direction.
    """
    th = _as_rows(theta, "theta")
    b, n = th.shape
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a rodnet.Scene, got {type(scene).__name__}")
    if scene.batch_size not in (1, b):
        raise ValueError(f"scene has batch size {scene.batch_size} but the rods have B={b}")
    loads = scene.load_tensors(b, torch.float64, "cpu")
    eta, q, follower = loads["eta"].numpy(), loads["q"].numpy(), float(loads["follower"])
    length = float(scene.length)
    kap = _kappa_rows(kappa0, n, length, b)
    h = length / (n - 1)
    s = np.linspace(0.0, length, n)
    c, sn = _cos_sin(th)
    tip = loads["tip"].numpy()[None] + follower * np.stack((c[:, -1], sn[:, -1]), 1)  # (B, 2) at equilibrium
    fx, fy = (length - s) * q[0] + tip[:, :1], (length - s) * q[1] + tip[:, 1:]
    diag, off, mass = _operator(fx * c + fy * sn, eta, h)
    m = n - 1
    k = np.zeros((b, m, m))
    k[:, np.arange(m), np.arange(m)] = diag * mass  # _operator's symmetric form times M^1/2 on both sides
    k[:, np.arange(m - 1), np.arange(1, m)] = k[:, np.arange(1, m), np.arange(m - 1)] = -1.0 / h
    k[:, :, -1] -= (eta * follower)[:, None] * mass * np.cos(th[:, -1:] - th[:, 1:])
    weights = np.full(n, h)
    weights[0] = weights[-1] = h / 2
    cmat = h * np.tri(n, m, -2) + 0.5 * h * np.eye(n, m, -1)  # d Gamma_j / d theta_i, i = 1..N-1
    inertia = (cmat.T * weights) @ cmat
    mmat = inertia * np.cos(th[:, 1:, None] - th[:, None, 1:])
    chol = np.linalg.cholesky(mmat)
    a = np.linalg.solve(chol, np.swapaxes(np.linalg.solve(chol, np.swapaxes(k, 1, 2)), 1, 2))  # L^-1 K L^-T
    mu, vec = np.linalg.eig(a)
    mu = mu * length**4
    # LAPACK returns isolated real eigenvalues with a zero imaginary part; a flutter pair's grows as the
    # square root of the load past its onset, so a relative 1e-6 is far below any pair worth the name
    bad = (np.abs(mu.imag) > 1e-6 * np.abs(mu)) | (mu.real <= 0.0)
    low = np.argmin(mu.real, axis=1)
    lam = mu.real[np.arange(b), low]
    mode = np.linalg.solve(np.swapaxes(chol, 1, 2), vec[np.arange(b), :, low][..., None].real)[..., 0]
    modes = np.concatenate((np.zeros((b, 1)), mode), axis=1)
    modes = modes / np.take_along_axis(modes, np.abs(modes).argmax(axis=1)[:, None], axis=1)
    resid = _equilibrium_residual(th, kap, eta, h, length, q, (tip[:, :1], tip[:, 1:]))
    lam_t = torch.from_numpy(lam)
    return StabilityReport(stable=torch.from_numpy(~bad.any(axis=1)) & (lam_t > margin), min_eigenvalue=lam_t,
                           morse_index=torch.from_numpy(bad.sum(axis=1)), mode=torch.from_numpy(modes),
                           equilibrium_residual=torch.from_numpy(resid))


def follower_loading(kappa0, scene: Scene, theta_target, tol: float = 1e-2, levels: int = 8) -> LoadingReport:
    """Whether proportional loading from eta = 0 (every load, the follower too, grown together) ends on the
    equilibrium theta_target (B, N) while staying stable, for a scene with a follower load (docs/physics.md
    §3.7). The path is the equilibrium continued in load by the shooting solver (`rodnet.shooting.solve`,
    each level warm-started from the last) at `levels` equal steps of eta; `dynamic_stability` judges every
    level. A rod has reached its target when every level converged and is stable and the last ends within
    tol * S of the target everywhere; snaps counts the levels that were not stable (the rod would have left the
    path there by flutter or divergence). kappa0: (B, N) or (N,) on theta_target's nodes."""
    from .shooting import solve  # the solver imports nothing from here; a top-level import would be a cycle risk

    th = _as_rows(theta_target, "theta_target")
    b, n = th.shape
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    if isinstance(levels, bool) or not isinstance(levels, int) or levels < 1:
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}")
    length = float(scene.length)
    kap = torch.from_numpy(np.array(_kappa_rows(kappa0, n, length, b)))  # a writable copy
    eta = scene.load_tensors(b, torch.float64, "cpu")["eta"]
    ok, unstable, sol = torch.ones(b, dtype=torch.bool), torch.zeros(b, dtype=torch.int64), None
    for k in range(1, levels + 1):
        level = replace(scene, eta=eta * (k / levels))
        sol = solve(kap, level, init=sol)
        stable = dynamic_stability(kap, level, sol.theta).stable
        ok &= sol.converged
        unstable += (~stable).long()
    h = length / (n - 1)
    (x, y), (xt, yt) = _positions(sol.theta.numpy(), h), _positions(th, h)
    dist = torch.from_numpy(np.where(ok.numpy(), np.hypot(x - xt, y - yt).max(axis=1), np.inf))
    return LoadingReport(reached=(dist <= tol * length) & (unstable == 0), distance=dist, theta=sol.theta,
                         s=torch.linspace(0.0, length, n, dtype=torch.float64), steps=torch.full((b,), levels),
                         snaps=unstable)

# -- loading path by energy minimisation -------------------------------------------------------------------
@dataclass
class _Grid:
    """The fine grid of the loading path, common to all rods: spacing h, the carried dead load of `_carried`
    times the trapezoid weights, w fx and w fy (n,), and the bending part of the Hessian diagonal (n-1,)."""

    h: float
    wfx: np.ndarray
    wfy: np.ndarray
    bend: np.ndarray

    def potential(self, theta: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """eta w W_tt = eta w (fx cos theta + fy sin theta) = -eta w W and eta w W_t = eta w (fx sin theta -
        fy cos theta), both (B, n), at theta (B, n) and load eta (B,): all that the energy and its derivatives
        need of the angles."""
        c, s = _cos_sin(theta)
        ey = eta[:, None] * self.wfy
        if not self.wfx.any():  # gravity alone: half the products
            np.multiply(s, ey, out=s)
            np.multiply(c, np.negative(ey, out=ey), out=c)
            return s, c
        ex = eta[:, None] * self.wfx
        w_tt, w_t = ex * c, ex * s
        w_tt += ey * s
        w_t -= ey * c
        return w_tt, w_t

    def energy(self, theta, hk, w_tt) -> tuple[np.ndarray, np.ndarray]:
        """eta E_h (B,) at theta (B, n) with w_tt from `potential`, and the strains z = theta_{e+1} - theta_e -
        h k_e (B, n-1); hk is h times the element means of kappa0. eta E_h = sum_e z_e^2 / (2h) + eta sum_i w_i
        W(s_i, theta_i): scaling by eta keeps eta = 0 regular."""
        z = np.subtract(theta[:, 1:], theta[:, :-1])
        z -= hk
        return np.einsum("ij,ij->i", z, z) / (2 * self.h) - w_tt.sum(axis=1), z

    def derivatives(self, z, w_tt, w_t) -> tuple[np.ndarray, np.ndarray]:
        """Gradient and Hessian diagonal of eta E_h, both (B, n-1), in the unknowns theta_1..theta_{n-1}
        (theta_0 clamped), from the strains z of `energy` and w_tt, w_t of `potential`; the Hessian's
        off-diagonal is -1/h throughout."""
        grad = np.empty_like(z)
        np.subtract(z[:, :-1], z[:, 1:], out=grad[:, :-1])
        grad[:, -1] = z[:, -1]
        grad /= self.h
        grad += w_t[:, 1:]
        return grad, self.hessian_diagonal(w_tt)

    def hessian_diagonal(self, w_tt) -> np.ndarray:
        return w_tt[:, 1:] + self.bend


class _Rods:
    """The rods still loading, one row each in every array; `keep` drops the others from all of them."""

    def __init__(self, **arrays):
        self.__dict__.update(arrays)

    def keep(self, mask: np.ndarray) -> None:
        for name, value in vars(self).items():
            setattr(self, name, value[mask])


def _newton(rods: _Rods, grid: _Grid, max_iter: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """One iteration of every rod's minimisation of its energy at its load `target`, from its iterate x: a
    Levenberg-damped Newton step with a backtracking line search, leaving saddles along the Hessian's
    negative-curvature direction. Returns the masks (B,) finished and converged; x, f, z, w_tt, w_t are
    updated."""
    b, m = rods.x.shape[0], rods.x.shape[1] - 1
    off = np.full(m - 1, -1.0 / grid.h)
    rods.its += 1
    grad, diag = grid.derivatives(rods.z, rods.w_tt, rods.w_t)
    shift = np.zeros(b)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        step, pd = tridiagonal.solve(diag, off, -grad, overwrite=True)
        todo = np.flatnonzero(~pd)
        diag[todo] = grid.hessian_diagonal(rods.w_tt[todo])  # the solve used diag
        scale = 1e-6 * np.abs(diag[todo]).max(axis=1, initial=0.0)
        for _ in range(59):
            if not todo.size:
                break
            shift[todo] = np.maximum(4 * shift[todo], scale)
            x, pd = tridiagonal.solve(diag[todo] + shift[todo, None], off, -grad[todo])
            step[todo[pd]] = x[pd]
            todo, scale = todo[~pd], scale[~pd]
    broken = np.zeros(b, dtype=bool)
    broken[todo] = True  # no positive-definite shift found: give up on it
    size = np.abs(step).max(axis=1)
    small = (size < 1e-11) & ~broken
    converged = small & (shift == 0.0)
    saddle = small & (shift != 0.0)
    stuck = saddle & (rods.escapes >= 4)
    for r in np.flatnonzero(saddle & ~stuck):
        # a saddle with zero gradient (e.g. a perfectly straight column past buckling): leave it along the
        # negative-curvature direction, which lowers the energy to second order
        rods.escapes[r] += 1
        _, vec = eigh_tridiagonal(diag[r], off, select="i", select_range=(0, 0))
        step[r] = 0.1 * vec[:, 0] / np.abs(vec[:, 0]).max()
    # quadratic convergence (a step below 1e-6): energy differences are below rounding, so the step is taken
    # unchecked; every other step is searched
    quick = ~small & ~broken & (shift == 0.0) & (size < 1e-6)
    move = (~small & ~broken) | (saddle & ~stuck)
    step[~move] = 0.0
    failed = broken | stuck | _line_search(rods, grid, grad, step, quick)
    finished = converged | failed
    finished |= rods.its >= max_iter
    return finished, converged


def _line_search(rods: _Rods, grid: _Grid, grad: np.ndarray, step: np.ndarray, unchecked: np.ndarray) -> np.ndarray:
    """Backtrack every rod along its step (B, n-1) from x until the energy drops enough (Armijo, halving the
    step up to 40 times), except that the `unchecked` rods take their full step as it is; x, f, w_tt, w_t move
    to the accepted point (and z, the strains there). Returns the mask (B,) of rods that found none.

    The full step is tried on all rods at once (a zero step leaves a rod where it is), so that the common case
    costs no gathering of rows."""
    slope = np.einsum("ij,ij->i", grad, step)
    trial = np.empty_like(rods.x)
    trial[:, 0] = rods.x[:, 0]
    np.add(rods.x[:, 1:], step, out=trial[:, 1:])
    w_tt, w_t = grid.potential(trial, rods.target)
    f, z = grid.energy(trial, rods.hk, w_tt)
    todo = np.flatnonzero(~(unchecked | (np.isfinite(f) & (f <= rods.f + 1e-4 * slope))))
    for name, new in (("x", trial), ("w_tt", w_tt), ("w_t", w_t), ("f", f), ("z", z)):
        new[todo] = getattr(rods, name)[todo]
        setattr(rods, name, new)
    alpha = np.ones(step.shape[0])
    for _ in range(39):
        if not todo.size:
            break
        alpha[todo] *= 0.5
        trial = rods.x[todo]
        trial[:, 1:] += alpha[todo, None] * step[todo]
        w_tt, w_t = grid.potential(trial, rods.target[todo])
        f, z = grid.energy(trial, rods.hk[todo], w_tt)
        ok = np.isfinite(f) & (f <= rods.f[todo] + 1e-4 * alpha[todo] * slope[todo])
        took = todo[ok]
        rods.x[took], rods.f[took], rods.z[took] = trial[ok], f[ok], z[ok]
        rods.w_tt[took], rods.w_t[took] = w_tt[ok], w_t[ok]
        todo = todo[~ok]
    failed = np.zeros(step.shape[0], dtype=bool)
    failed[todo] = True
    return failed


def _begin(rods: _Rods, grid: _Grid, rows: np.ndarray) -> None:
    """Start the next load step of the given rows (a mask): its target load, the secant predictor as the first
    iterate x, and the energy and potential terms there."""
    eta, target = rods.eta[rows], np.minimum(rods.eta[rows] + rods.step[rows], rods.eta_end[rows])
    rods.target[rows] = target
    u, back = rods.u[rows], eta - rods.eta_prev[rows]
    lead = np.divide(target - eta, back, out=np.zeros_like(back), where=back > 0)  # none on the first step
    pred = u - rods.u_prev[rows]
    pred *= lead[:, None]
    pred += u
    rods.pred[rows] = pred
    rods.x[rows] = pred
    rods.escapes[rows] = 0
    rods.its[rows] = 0
    w_tt, w_t = grid.potential(pred, target)
    rods.w_tt[rows], rods.w_t[rows] = w_tt, w_t
    rods.f[rows], rods.z[rows] = grid.energy(pred, rods.hk[rows], w_tt)


def _load_paths(kappa_mean: np.ndarray, theta0: np.ndarray, eta_end: np.ndarray, s: np.ndarray, length: float,
                q: np.ndarray, p: np.ndarray, max_turn: float, max_steps: int):
    """Follow the minimum of each of B rods from eta = 0 (its natural shape) to its eta_end, all rods at once.

    kappa_mean (B, n-1) element means of kappa0 on the fine grid s (n,); theta0, eta_end (B,). Returns theta
    (B, n), steps (B,), snaps (B,), ok (B,). Every rod keeps its own load step, Newton iterate and line search;
    one pass of the loop is one Newton iteration of every rod still loading, and a rod leaves when it reaches
    eta_end or fails.

    Per rod: steps in eta start at 0.25 / S^3, grow by 1.5 after an easy step and halve when the minimum
    found turns by more than `max_turn` from the predictor; a step still refused at a 1e-4 fraction of the
    load is accepted as a snap (the minimum the rod sat in has gone).
    """
    b, n = kappa_mean.shape[0], s.size
    h = s[1] - s[0]
    w = np.full(n, h)
    w[0] = w[-1] = h / 2
    fx, fy = _carried(s, length, q, p)
    bend = np.full(n - 1, 2.0 / h)
    bend[-1] = 1.0 / h
    grid = _Grid(h, w * fx, w * fy, bend)
    hk = h * kappa_mean
    natural = theta0[:, None] + np.concatenate((np.zeros((b, 1)), np.cumsum(hk, axis=1)), axis=1)
    theta, steps, snaps, ok = natural.copy(), np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64), np.ones(b, bool)
    zeros, ints, shapes = np.zeros(b), np.zeros(b, dtype=np.int64), np.zeros((b, n))
    rods = _Rods(
        id=np.arange(b), hk=hk, eta_end=eta_end.copy(), floor=1e-4 * np.maximum(eta_end, 1e-12),
        eta=zeros.copy(), eta_prev=zeros.copy(), step=np.minimum(eta_end, 0.25 / length**3), steps=ints.copy(),
        snaps=ints.copy(), u=natural, u_prev=natural.copy(),  # the path: accepted loads and shapes
        target=zeros.copy(), pred=natural.copy(), x=natural.copy(), f=zeros.copy(), z=np.zeros((b, n - 1)),
        w_tt=shapes.copy(), w_t=shapes.copy(), escapes=ints.copy(), its=ints.copy())  # the minimisation
    rods.keep(rods.eta < rods.eta_end)

    def retire(mask, reached):
        ids = rods.id[mask]
        theta[ids], steps[ids], snaps[ids], ok[ids] = rods.u[mask], rods.steps[mask], rods.snaps[mask], reached
        rods.keep(~mask)

    begin = np.ones(rods.id.size, dtype=bool)
    while rods.id.size:
        over = begin & (rods.steps >= max_steps)
        if over.any():
            retire(over, False)
            begin = begin[~over]
            if not rods.id.size:
                break
        if begin.any():
            _begin(rods, grid, begin)
        finished, converged = _newton(rods, grid)
        turn = np.full(rods.id.size, np.inf)
        turn[converged] = np.abs(rods.x[converged] - rods.pred[converged]).max(axis=1)
        refine = finished & (turn > max_turn) & (rods.step > rods.floor)
        rods.step[refine] *= 0.5
        failed = finished & ~refine & ~converged
        accept = finished & ~refine & converged
        rods.snaps[accept] += turn[accept] > max_turn
        rods.u_prev[accept], rods.eta_prev[accept] = rods.u[accept], rods.eta[accept]
        rods.u[accept], rods.eta[accept] = rods.x[accept], rods.target[accept]
        rods.steps[accept] += 1
        rods.step[accept & (turn < 0.5 * max_turn)] *= 1.5
        arrived = accept & (rods.eta >= rods.eta_end)
        begin = refine | (accept & ~arrived)
        if failed.any():
            retire(failed, False)
            begin, arrived = begin[~failed], arrived[~failed]
        if arrived.any():
            retire(arrived, True)
            begin = begin[~arrived]
    return theta, steps, snaps, ok


def reached_by_loading(kappa0, scene: Scene, theta_target, tol: float = 1e-2, n_nodes: int | None = None,
                       max_turn: float = 0.3, max_steps: int = 2000) -> LoadingReport:
    """Whether quasi-static loading from eta = 0 ends on the equilibrium theta_target, for B rods at once
    (module docstring).

    Args:
        kappa0: (B, N) or (N,) natural curvature on the N uniform nodes of theta_target, or a callable of s.
        scene: the rods' `Scene` (dead loads only).
        theta_target: (B, N) or (N,) target equilibrium angles on N >= 3 uniform nodes over [0, S].
        tol: a rod has `reached` when max_s |Gamma_loaded - Gamma_target| <= tol * S.
        n_nodes: the path's fine grid (default: the first multiple of N - 1 intervals with >= 400 intervals).
            kappa0 and theta_target are carried onto it by cubic splines.
        max_turn: rad; the largest change of angle accepted in one load step without refining it.
        max_steps: cap on accepted load steps per rod.

    Returns:
        `LoadingReport`. The loaded shape is accurate to O(h^2) on the fine grid: ~5e-6 S at n = 401 over
        the hard-case catalogue (tests/test_hard_cases.py, up to eta S^3 = 1e4 and four turns), far below the
        default tol.
    """
    th = _as_rows(theta_target, "theta_target")
    b, n = th.shape
    length = float(scene.length)
    eta, theta0, q, p = _loads(scene, b)
    if n_nodes is None:
        n_nodes = (n - 1) * math.ceil(400 / (n - 1)) + 1
    if not (isinstance(n_nodes, int) and n_nodes >= 3):
        raise ValueError(f"n_nodes must be an integer >= 3, got {n_nodes!r}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    s_fine = np.linspace(0.0, length, n_nodes)
    h = s_fine[1] - s_fine[0]
    kap = _kappa_rows(kappa0, 2 * n_nodes - 1, length, b)  # nodes and element midpoints
    kappa_mean = (kap[:, 0:-2:2] + 4 * kap[:, 1::2] + kap[:, 2::2]) / 6  # Simpson: element means
    target = CubicSpline(np.linspace(0.0, length, n), th, axis=1)(s_fine)
    out, steps, snaps, ok = _load_paths(kappa_mean, theta0, eta, s_fine, length, q, p, max_turn, max_steps)
    (x, y), (xt, yt) = _positions(out, h), _positions(target, h)
    dist = np.where(ok, np.hypot(x - xt, y - yt).max(axis=1), np.inf)
    dist_t = torch.from_numpy(dist)
    return LoadingReport(reached=dist_t <= tol * length, distance=dist_t, theta=torch.from_numpy(out),
                         s=torch.from_numpy(s_fine), steps=torch.from_numpy(steps), snaps=torch.from_numpy(snaps))


# -- the verdict -------------------------------------------------------------------------------------------
def _plain(values):
    out = [v.item() if isinstance(v, torch.Tensor) else v for v in values]
    return out[0] if len(out) == 1 else out


def _section_given(scene: Scene, b2, twist_ratio) -> bool:
    """Whether the rod's section is known beyond the planar default: b2 or twist_ratio given, or a scene whose
    section is not the default round rubber rod (b2 = 1, poisson = 0.5, no twist_ratio)."""
    if b2 is not None or twist_ratio is not None:
        return True
    return (float(getattr(scene, "b2", 1.0)) != 1.0 or getattr(scene, "twist_ratio", None) is not None
            or float(getattr(scene, "poisson", 0.5)) != 0.5)


def verify_design(kappa0, scene: Scene, solution, tol: float = 1e-2, margin: float = 0.0, b2=None,
                  twist_ratio=None, space: bool | None = None) -> dict:
    """Will the designed rod really hang in its designed equilibrium? For metrics.json and the summary.

    Args:
        kappa0: (B, N) or (N,) the designed natural curvature on the solution's nodes (None: solution.kappa0);
            (B, N, 3) u0 for a spatial solution.
        scene: the design's `Scene`. With a follower force the energy tests do not apply: `dynamic_stability`
            and `follower_loading` give the verdicts instead (docs/physics.md §3.7).
        solution: the `rodnet.Solution` of the designed rod (its theta, or for a spatial rod its frame, on N nodes
            is the equilibrium judged).
        tol, margin: as in `reached_by_loading` and `stability`.
        b2, twist_ratio: float or (B,), in place of the scene's.
        space: how a planar design is judged out of its plane (docs/physics.md "Rods in space: stability").
            None (default): its out-of-plane modes always (for the scene's section, by default the round rubber
            rod b2 = 1, poisson 0.5), and the loading path in space when the section is given (b2 or twist_ratio
            here, or a scene whose section is not the default); True: both always; False: the plane alone. A
            spatial solution is always checked in space.

    Returns:
        dict(stable, stable_in_plane, reached_by_loading, min_eigenvalue, min_eigenvalue_space, lowest_mode,
        loading_distance, loading_distance_space, out_of_plane_distance, morse_index, morse_index_space, warning):
        plain Python values for one rod, lists for B > 1. For a planar design min_eigenvalue and morse_index are
        the in-plane modes' (`stability`), the *_space ones all modes' (the out-of-plane ones by
        `rodnet.stability_space.out_of_plane`), and lowest_mode says which family is lowest ("in-plane" |
        "out-of-plane"); stable is all modes' verdict and stable_in_plane the in-plane one. loading_distance is
        the planar path's (`reached_by_loading`), loading_distance_space and out_of_plane_distance (max |z|) the
        path in space with an out-of-plane imperfection (`rodnet.loading_space`); reached_by_loading needs both
        when the path in space ran (else those two are None). With space=False (and for a follower load) the
        spatial fields are None and stable, reached_by_loading are the planar verdicts. For a spatial design the
        same keys: min_eigenvalue = min_eigenvalue_space over all modes, lowest_mode the lowest mode's family
        ("bend-d1" | "bend-d2" | "twist"), stable_in_plane and out_of_plane_distance None. warning is None when
        every check passes, else a sentence that says what fails and what a real rod would do.
    """
    from .loading_space import planar_loading_space, spatial_loading  # they build on this module's inputs
    from .stability_space import out_of_plane, stability_space

    kappa0 = solution.kappa0 if kappa0 is None else kappa0
    if getattr(solution, "frame", None) is not None:
        st = stability_space(solution.frame, scene, u0=kappa0, margin=margin, b2=b2, twist_ratio=twist_ratio)
        ld = spatial_loading(kappa0, solution.frame, scene, tol=tol, b2=b2, twist_ratio=twist_ratio)
        warnings = _warnings(solution, scene, st, None, ld, None, tol, margin)
        return dict(stable=_plain(st.stable), stable_in_plane=None, reached_by_loading=_plain(ld.reached),
                    min_eigenvalue=_plain(st.min_eigenvalue), min_eigenvalue_space=_plain(st.min_eigenvalue),
                    lowest_mode=_plain(st.family), loading_distance=_plain(ld.distance),
                    loading_distance_space=_plain(ld.distance), out_of_plane_distance=None,
                    morse_index=_plain(st.morse_index), morse_index_space=_plain(st.morse_index), warning=warnings)
    theta = solution.theta
    follower = scene.needs_general_shooting  # not conservative: the linearised dynamics judge (§3.7)
    st = (dynamic_stability if follower else stability)(kappa0, scene, theta, margin=margin)
    ld = (follower_loading if follower else reached_by_loading)(kappa0, scene, theta, tol=tol)
    out = dict(stable=_plain(st.stable), stable_in_plane=_plain(st.stable), reached_by_loading=_plain(ld.reached),
               min_eigenvalue=_plain(st.min_eigenvalue), min_eigenvalue_space=None, lowest_mode=None,
               loading_distance=_plain(ld.distance), loading_distance_space=None, out_of_plane_distance=None,
               morse_index=_plain(st.morse_index), morse_index_space=None)
    if follower or space is False:
        return dict(out, warning=_warnings(solution, scene, st, None, ld, None, tol, margin))
    # The out-of-plane modes are cheap (2 x 2 blocks) and judged for every planar design: a round rod can fall out
    # of its plane too (docs/physics.md "Rods in space: stability"). The loading path in space costs seconds a
    # batch, and runs when the section is given or space=True.
    side = out_of_plane(theta, scene, margin=margin, b2=b2, twist_ratio=twist_ratio)
    family = ["in-plane" if a <= b else "out-of-plane" for a, b in zip(st.min_eigenvalue, side.min_eigenvalue)]
    out.update(stable=_plain(st.stable & side.stable),
               min_eigenvalue_space=_plain(torch.minimum(st.min_eigenvalue, side.min_eigenvalue)),
               lowest_mode=_plain(family), morse_index_space=_plain(st.morse_index + side.morse_index))
    lds = None
    if space or _section_given(scene, b2, twist_ratio):
        lds = planar_loading_space(kappa0, scene, theta, tol=tol, b2=b2, twist_ratio=twist_ratio)
        out.update(reached_by_loading=_plain(ld.reached & lds.reached), loading_distance_space=_plain(lds.distance),
                   out_of_plane_distance=_plain(lds.out_of_plane))
    return dict(out, warning=_warnings(solution, scene, st, side, ld, lds, tol, margin))


def _warnings(solution, scene, st, side, ld, lds, tol, margin) -> str | None:
    """verify_design's warning: what fails, rod by rod ("rod r: ..." for B > 1), joined by " | "; None if nothing.
    st, ld: the in-plane (or spatial) second variation and loading, or for a follower load the linearised
    dynamics and its load path (docs/physics.md §3.7); side, lds: the out-of-plane ones, or None."""
    rods = st.stable.shape[0]
    follower = scene.needs_general_shooting and side is None and not hasattr(st, "family")
    warnings = []
    for r in range(rods):
        parts = []
        if not bool(solution.converged[r]):
            parts.append(f"the forward solve did not converge (residual {float(solution.residual[r]):.3g})")
        if not bool(st.stable[r]):
            mode = f", mostly {st.family[r]}" if hasattr(st, "family") else ""
            test = "eigenvalue of the linearised dynamics" if follower else "second-variation eigenvalue"
            parts.append(f"the designed equilibrium is unstable (lowest {test} "
                         f"{float(st.min_eigenvalue[r]):.3g} <= {margin:g}{' or not real' if follower else ''}{mode}, "
                         f"{int(st.morse_index[r])} unstable direction(s)): the slightest disturbance moves the rod "
                         "out of it")
        if side is not None and not bool(side.stable[r]):
            parts.append(f"the designed equilibrium is unstable out of its plane (lowest out-of-plane "
                         f"eigenvalue {float(side.min_eigenvalue[r]):.3g} <= {margin:g}, mostly {side.family[r]}, "
                         f"{int(side.morse_index[r])} unstable direction(s)): a real rod of this section would "
                         "fall out of its plane")
        if not bool(ld.reached[r]):
            parts.append(f"loading the rod quasi-statically from eta = 0 ends {float(ld.distance[r]):.3g} away "
                         f"from the designed shape (tolerance {tol * float(scene.length):.3g})"
                         + (f", unstable at {int(ld.snaps[r])} of its {int(ld.steps[r])} load levels" if follower
                            else "") + ": a real rod would hang differently")
        elif lds is not None and not bool(lds.reached[r]):
            parts.append(f"loading the rod in space from eta = 0, with {1e-3:g} of out-of-plane rest curvature, ends "
                         f"{float(lds.distance[r]):.3g} away from the designed shape ({float(lds.out_of_plane[r]):.3g} "
                         "out of its plane): a real rod would fall out of its plane")
        prefix = f"rod {r}: " if rods > 1 else ""
        warnings.append(prefix + "; ".join(parts) if parts else None)
    text = [w for w in warnings if w]
    return " | ".join(text) if text else None


__all__ = ["LoadingReport", "StabilityReport", "dynamic_stability", "follower_loading", "reached_by_loading",
           "stability", "verify_design"]
