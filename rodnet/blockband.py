"""Batched symmetric block-tridiagonal linear algebra: solves and the lowest eigenpair, B matrices at once.

A toolkit with no physics in it, the block analogue of `rodnet.tridiagonal`: `rodnet.stability_space` builds its
matrices (the spatial second variation, the spatial loading path's Hessians) and calls these. A matrix is m
diagonal blocks D (m, k, k) and m - 1 coupling blocks U (m - 1, k, k), U_i = H[i, i + 1]; B of them come as
D (B, m, k, k) and U (B, m - 1, k, k).

Why banded LAPACK: a block-tridiagonal matrix with k x k blocks is a symmetric band matrix of half-bandwidth
2k - 1. Stacked into one block-diagonal band system (zero coupling between rods, so every rod is factored
exactly as alone), the B systems cost one Cholesky (dpbtrf) and one solve (dpbtrs), O(B m k^3) work and no
Python loop over rods or nodes. dpbtrf stops at the first minor that is not positive definite, which names a rod
that is not; the factorisation resumes after that rod.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import eig_banded, lapack


def band(d: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The lower band storage (2k, B * m * k) of B block-tridiagonal matrices, stacked with no coupling:
    ab[j, p] = H[p + j, p], as LAPACK's dpbtrf (lower) reads it."""
    b, m, k, _ = d.shape
    ab = np.zeros((2 * k, b, m * k))
    for a in range(k):
        for c in range(a + 1):  # within a diagonal block: H[ik + a, ik + c]
            ab[a - c, :, c::k] = d[:, :, a, c]
        for c in range(k):  # below it: H[(i + 1)k + a, ik + c] = U_i[c, a]
            ab[k + a - c, :, c : (m - 1) * k : k] = u[:, :, c, a]
    return ab.reshape(2 * k, b * m * k)


def apply(d: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """H v for B block-tridiagonal H (d (B, m, k, k), u (B, m - 1, k, k)) and v (B, m, k)."""
    out = np.einsum("bmij,bmj->bmi", d, v)
    out[:, :-1] += np.einsum("bmij,bmj->bmi", u, v[:, 1:])
    out[:, 1:] += np.einsum("bmji,bmj->bmi", u, v[:, :-1])
    return out


def solve(d: np.ndarray, u: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve H x = r (r, x (B, m, k)) for B block-tridiagonal H, and say which H are positive definite (pd (B,)).
    Where pd is False, x is meaningless."""
    b, m, k, _ = d.shape
    n = m * k
    ab = band(d, u)
    pd = np.ones(b, dtype=bool)
    lo = 0
    while lo < b * n:
        c, info = lapack.dpbtrf(ab[:, lo:], lower=1)
        ab[:, lo:] = c
        if info == 0:
            break
        bad = (lo + info - 1) // n
        pd[bad] = False
        ab[:, bad * n : (bad + 1) * n] = 0.0
        ab[0, bad * n : (bad + 1) * n] = 1.0  # a harmless identity in its place, for dpbtrs
        lo = (bad + 1) * n  # the rods after it are untouched: no coupling reaches them
    x, _ = lapack.dpbtrs(ab, r.reshape(-1), lower=1)
    return x.reshape(b, m, k), pd


def count_below(d: np.ndarray, u: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Number of eigenvalues below shift (B,) of each of B block-tridiagonal matrices (LAPACK's dsbevx by
    bisection, one rod at a time: it is only asked for the few rods whose lowest eigenvalue is near or below 0)."""
    b, m, k, _ = d.shape
    ab = band(d, u).reshape(2 * k, b, m * k)
    out = np.zeros(b, dtype=np.int64)
    for r in range(b):
        values = eig_banded(ab[:, r], lower=True, eigvals_only=True, select="v", select_range=(-np.inf, shift[r]))
        out[r] = len(values)
    return out


def _lapack_lowest(d: np.ndarray, u: np.ndarray) -> tuple[float, np.ndarray]:
    m, k = d.shape[0], d.shape[1]
    ab = band(d[None], u[None])
    value, vec = eig_banded(ab, lower=True, select="i", select_range=(0, 0))
    return float(value[0]), vec[:, 0].reshape(m, k)


def lowest(d: np.ndarray, u: np.ndarray, max_iter: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Lowest eigenvalue (B,) and unit eigenvector (B, m, k) of B symmetric block-tridiagonal matrices.

    Shifted inverse iteration, all rods at once, as `rodnet.tridiagonal.lowest`: the shift is always one for which
    H - shift I is positive definite, so it lies below lambda_1; it follows the Rayleigh quotient down to
    rho - 2 |r| (quadratic convergence) and falls back to the last positive-definite shift where that overshoots.
    A rod not converged in max_iter steps, or with an eigenvalue below the one found, is redone by LAPACK.
    """
    b, m, k, _ = d.shape
    eye = np.eye(k)
    radius = np.abs(d).sum(axis=3) - np.abs(np.einsum("bmii->bmi", d))
    radius[:, :-1] += np.abs(u).sum(axis=3)
    radius[:, 1:] += np.abs(u).sum(axis=2)
    diag = np.einsum("bmii->bmi", d)
    safe = (diag - radius).reshape(b, -1).min(axis=1)  # Gershgorin
    safe = safe - 1e-3 * (1.0 + np.abs(safe))
    tol = 1e-12 * (np.abs(diag) + radius).reshape(b, -1).max(axis=1)
    values, vectors = np.zeros(b), np.zeros((b, m, k))
    rows = np.arange(b)
    shift = safe.copy()
    # a start with a component along every mode a rod may have: a smooth positive profile, a different weight per
    # component and a fixed pseudo-random ripple
    profile = np.sin(0.5 * np.pi * np.arange(1, m + 1) / m)[:, None] * np.linspace(1.0, 0.5, k)
    ripple = 0.1 * np.random.default_rng(0).standard_normal((m, k))
    v = np.broadcast_to(profile + ripple, (b, m, k)).copy()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(max_iter):
            dr, ur = d[rows], u[rows]
            y, pd = solve(dr - shift[:, None, None, None] * eye, ur, v)
            if not pd.all():
                shift[~pd] = safe[~pd]
                y[~pd], _ = solve(dr[~pd] - safe[~pd, None, None, None] * eye, ur[~pd], v[~pd])
            safe = np.maximum(safe, shift)
            v = y / np.linalg.norm(y.reshape(len(rows), -1), axis=1)[:, None, None]
            hv = apply(dr, ur, v)
            rho = np.einsum("bmi,bmi->b", v, hv)
            res = np.linalg.norm((hv - rho[:, None, None] * v).reshape(len(rows), -1), axis=1)
            done = res <= tol[rows]
            values[rows[done]], vectors[rows[done]] = rho[done], v[done]
            keep = ~done
            rows, v, safe = rows[keep], v[keep], safe[keep]
            if not rows.size:
                break
            shift = np.maximum(safe, rho[keep] - 2.0 * res[keep])
    redo = np.zeros(b, dtype=bool)
    redo[rows] = True
    below = values - 1e-6 * (1.0 + np.abs(values))
    _, above = solve(d - below[:, None, None, None] * eye, u, np.zeros((b, m, k)))
    redo |= ~above  # an eigenvalue below the one found: not lambda_1
    for r in np.flatnonzero(redo):
        values[r], vectors[r] = _lapack_lowest(d[r], u[r])
    return values, vectors
