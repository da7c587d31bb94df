"""Batched symmetric tridiagonal linear algebra: solves, Sturm counts and the lowest eigenpair, B matrices at once.

A toolkit with no physics in it: `rodnet.stability` builds its matrices (the second variation's Sturm-Liouville
operator, the loading path's Hessians) and calls these. Every function takes B matrices that share one
off-diagonal (m - 1,) and have their own diagonals (B, m), the shape both of its callers have, and works on all
of them in the same array operations; a matrix's answer is the one it would get alone, up to rounding.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import eigh_tridiagonal, lapack


def solve(d: np.ndarray, e: np.ndarray, r: np.ndarray, overwrite: bool = False
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Solve T x = r for B symmetric tridiagonal T at once, and say which T are positive definite.

    d (B, m) diagonal, e (m - 1,) off-diagonal, r (B, m); with overwrite, d and r (C-contiguous float64) are
    used as workspace. Returns x (B, m) and pd (B,) bool: T = L D L^T with every pivot in D > 0. Where pd is
    False, x is meaningless.

    Why one LAPACK call for all rods: stacked into one block-diagonal tridiagonal system (zero coupling between
    rods, so every rod is factored exactly as alone), the B systems cost one pttrf and one pttrs, a few ns per
    unknown, instead of B calls of Python overhead. pttrf stops at the first pivot <= 0, which names a rod that
    is not positive definite; the factorisation resumes after that rod, so a batch costs one call more than it
    has such rods (rare in practice: on 1000 random designs about one Newton iteration of the loading path
    (`rodnet.stability`) in 60 meets an indefinite Hessian, which its Levenberg shift then removes).
    """
    b, m = d.shape
    dd = (d if overwrite else d.copy()).reshape(-1)  # pttrf and pttrs work in place
    ee = np.empty(b * m)
    ee.reshape(b, m)[:, :-1] = e
    ee[m - 1 :: m] = 0.0  # no coupling between rods
    ee = ee[:-1]
    pd = np.ones(b, dtype=bool)
    lo = 0
    while lo < b * m:
        info = lapack.dpttrf(dd[lo:], ee[lo:], overwrite_d=1, overwrite_e=1)[2]
        if info == 0:
            break
        bad = (lo + info - 1) // m  # the rod of the first pivot <= 0
        pd[bad] = False
        dd[bad * m : (bad + 1) * m] = 1.0  # a harmless identity in its place, for pttrs
        ee[bad * m : (bad + 1) * m - 1] = 0.0
        lo = (bad + 1) * m
    x, _ = lapack.dpttrs(dd, ee, (r if overwrite else r.copy()).reshape(-1), overwrite_b=1)
    return x.reshape(b, m), pd


def count_below(d: np.ndarray, off: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Number of eigenvalues below shift (B,) of B symmetric tridiagonal matrices (d (B, m), common off (m - 1,)):
    the Sturm count (negative pivots of T - shift I in natural order), safeguarded as LAPACK's stebz does."""
    pivmin = np.finfo(np.float64).tiny * max(1.0, float(np.max(off**2, initial=0.0)))
    piv = d[:, 0] - shift
    count = np.zeros(d.shape[0], dtype=np.int64)
    for i in range(d.shape[1]):
        if i:
            piv = d[:, i] - shift - off[i - 1] ** 2 / piv
        piv = np.where(np.abs(piv) < pivmin, -pivmin, piv)
        count += piv < 0
    return count


def lowest(diag: np.ndarray, off: np.ndarray, max_iter: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Lowest eigenvalue (B,) and unit eigenvector (B, m) of B symmetric tridiagonal matrices.

    Shifted inverse iteration, all rods at once. The shift is always one for which T - shift I is positive
    definite (`solve` says so), so it lies below lambda_1 and lambda_1's component is the one
    amplified; it follows the Rayleigh quotient down to rho - 2 |r|, which makes the convergence quadratic, and
    falls back to the last positive-definite shift where that overshoots. A rod not converged in max_iter steps,
    or one with an eigenvalue below the one found (T - (value - 1e-6 (1 + |value|)) I not positive definite), is
    redone by LAPACK.
    """
    b, m = diag.shape

    def apply(d, v):
        out = d * v
        out[:, :-1] += off * v[:, 1:]
        out[:, 1:] += off * v[:, :-1]
        return out

    radius = np.zeros(m)
    radius[:-1] += np.abs(off)
    radius[1:] += np.abs(off)
    safe = (diag - radius).min(axis=1)  # Gershgorin: T - safe I > 0 once moved down a little
    safe = safe - 1e-3 * (1.0 + np.abs(safe))
    tol = 1e-13 * (np.abs(diag) + radius).max(axis=1)  # |r| at a few rounding errors of |T|
    values, vectors = np.zeros(b), np.zeros((b, m))
    rows = np.arange(b)
    shift = safe.copy()
    v = np.broadcast_to(np.sin(0.5 * np.pi * np.arange(1, m + 1) / m), (b, m))  # unloaded mode: positive,
    # like the lowest mode of every such T (negative off-diagonal), so never orthogonal to it
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(max_iter):
            d = diag[rows]
            y, pd = solve(d - shift[:, None], off, v)
            if not pd.all():
                shift[~pd] = safe[~pd]
                y[~pd], _ = solve(d[~pd] - safe[~pd, None], off, v[~pd])
            safe = np.maximum(safe, shift)
            v = y / np.linalg.norm(y, axis=1)[:, None]
            tv = apply(d, v)
            rho = np.einsum("ij,ij->i", v, tv)
            res = np.linalg.norm(tv - rho[:, None] * v, axis=1)
            done = res <= tol[rows]
            values[rows[done]], vectors[rows[done]] = rho[done], v[done]
            keep = ~done
            rows, v, safe = rows[keep], v[keep], safe[keep]
            if not rows.size:
                break
            shift = np.maximum(safe, rho[keep] - 2.0 * res[keep])
    redo = np.zeros(b, dtype=bool)
    redo[rows] = True
    _, above = solve(diag - (values - 1e-6 * (1.0 + np.abs(values)))[:, None], off, np.zeros((b, m)))
    redo |= ~above  # an eigenvalue below the one found: not lambda_1
    for r in np.flatnonzero(redo):
        value, vec = eigh_tridiagonal(diag[r], off, select="i", select_range=(0, 0))
        values[r], vectors[r] = value[0], vec[:, 0]
    return values, vectors
