"""The multiple-shooting Newton matrix in block form, and its solves by block elimination along the segments.

With K segments of d states, the shooting equations (rodnet/shooting.py) are, per rod,

    G_k dz_k + H_k dz_{k+1} = r_k  (k < K - 1: continuity),   C dz_0 = r_c,   T dz_{K-1} = r_t  (clamp, tip),

with c clamp rows and d - c tip rows. `blocks` (B, K, d, 2d) holds row k < K - 1 as [G_k | H_k] and row K - 1 as
[C over zeros | zeros over T]: memory linear in K, where the dense matrix is (Kd)^2.

Why elimination along the segments, with pivoting inside a stage: ordered clamp, continuity 0 .. K-2, tip, the
matrix is banded, and Gaussian elimination with partial pivoting only ever picks pivots among the c rows carried
from the previous stage and the d continuity rows of this one. So each stage factors a (c + d) x 2d block:
d pivot rows that give dz_k from dz_{k+1}, and c rows on dz_{k+1} alone carried on. This is partial pivoting on
the whole matrix, as stable as the dense solve; condensing to the clamp unknowns instead would multiply the
segment propagators together and bring back the single-shooting conditioning (docs/physics.md §4).
The transposed solve (the adjoint) applies the same factors transposed, in reverse order.

Small systems are solved dense (`DENSE_MAX`): below it one LAPACK call beats K small ones, and its numbers are
the planar solver's of before.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

DENSE_MAX = 1 << 22  # entries of the batch's dense matrices (B (Kd)^2; 32 MB in float64) up to which they are formed


def dense(blocks: torch.Tensor) -> torch.Tensor:
    """The Newton matrix (B, Kd, Kd) from its blocks (B, K, d, 2d), rows and columns in segment order."""
    b, k, d, _ = blocks.shape
    jac = blocks.new_zeros(b, k, d, k, d)
    ar = torch.arange(k - 1, device=blocks.device)
    jac[:, ar, :, ar, :] = blocks[:, :-1, :, :d].transpose(0, 1)
    jac[:, ar, :, ar + 1, :] = blocks[:, :-1, :, d:].transpose(0, 1)
    jac[:, k - 1, :, 0, :] += blocks[:, -1, :, :d]
    jac[:, k - 1, :, k - 1, :] += blocks[:, -1, :, d:]
    return jac.reshape(b, k * d, k * d)


@dataclass
class Factors:
    """Block elimination of B shooting matrices (see the module docstring); c clamp rows, m = c + d."""

    c: int
    perm: torch.Tensor  # (K-1, B, m, m) each stage's row permutation P (window = P L U)
    lower: torch.Tensor  # (K-1, B, m, m) unit lower-triangular L
    u11: torch.Tensor  # (K-1, B, d, d) upper-triangular pivot block on dz_k
    u12: torch.Tensor  # (K-1, B, d, d) the pivot rows on dz_{k+1}
    last_lu: torch.Tensor  # (B, d, d) the final square block [carry; T], LU-factored
    last_pivots: torch.Tensor  # (B, d)
    ok: torch.Tensor  # (B,) bool: no zero pivot met


def factor(blocks: torch.Tensor, c: int) -> Factors:
    """Factor B shooting matrices given as blocks (B, K, d, 2d) with c clamp rows."""
    b, k, d, _ = blocks.shape
    carry = blocks[:, -1, :c, :d]  # (B, c, d): the clamp rows, on dz_0
    perms, lowers, u11s, u12s = [], [], [], []
    ok = torch.ones(b, dtype=torch.bool, device=blocks.device)
    zeros = blocks.new_zeros(b, c, d)
    for j in range(k - 1):
        window = torch.cat((torch.cat((carry, zeros), -1), blocks[:, j]), -2)  # (B, c+d, 2d)
        lu, piv, _ = torch.linalg.lu_factor_ex(window)
        p, low, up = torch.lu_unpack(lu, piv)
        ok &= (torch.diagonal(up[..., :d, :d], dim1=-2, dim2=-1) != 0).all(-1) & torch.isfinite(up).flatten(1).all(-1)
        perms.append(p)
        lowers.append(low)
        u11s.append(up[:, :d, :d])
        u12s.append(up[:, :d, d:])
        carry = up[:, d:, d:]  # (B, c, d): the carried rows, now on dz_{j+1}
    last = torch.cat((carry, blocks[:, -1, c:, d:]), -2)
    last_lu, last_piv, info = torch.linalg.lu_factor_ex(last)
    ok &= (info == 0) & torch.isfinite(last_lu).flatten(1).all(-1)
    st = (lambda v, shape: torch.stack(v) if v else blocks.new_zeros(0, b, *shape))  # noqa: E731
    return Factors(c, st(perms, (c + d, c + d)), st(lowers, (c + d, c + d)), st(u11s, (d, d)), st(u12s, (d, d)),
                   last_lu, last_piv, ok)


def solve(f: Factors, rhs: torch.Tensor) -> torch.Tensor:
    """x (B, Kd, C) with J x = rhs (B, Kd, C), J the factored matrices."""
    km1, b = f.perm.shape[:2]
    d, c = f.last_lu.shape[-1], f.c
    r = rhs.view(b, km1 + 1, d, -1)
    rho = r[:, -1, :c]  # the clamp rows' right-hand side
    ys = []
    for j in range(km1):
        window = f.perm[j].transpose(-1, -2) @ torch.cat((rho, r[:, j]), -2)  # (B, c+d, C)
        window = torch.linalg.solve_triangular(f.lower[j], window, upper=False, unitriangular=True)
        ys.append(window[:, :d])
        rho = window[:, d:]
    out = [torch.linalg.lu_solve(f.last_lu, f.last_pivots, torch.cat((rho, r[:, -1, c:]), -2))]
    for j in range(km1 - 1, -1, -1):
        out.append(torch.linalg.solve_triangular(f.u11[j], ys[j] - f.u12[j] @ out[-1], upper=True))
    return torch.cat(out[::-1], 1)


def solve_transpose(f: Factors, rhs: torch.Tensor) -> torch.Tensor:
    """y (B, Kd, C) with J^T y = rhs (B, Kd, C): the factors' transposes, in reverse order."""
    km1, b = f.perm.shape[:2]
    d, c = f.last_lu.shape[-1], f.c
    r = rhs.view(b, km1 + 1, d, -1)
    # U^T v = rhs, forward over the stages (U's block row j is [U11_j U12_j] on dz_j, dz_{j+1})
    vs, prev = [], None
    for j in range(km1):
        t = r[:, j] if prev is None else r[:, j] - prev
        vs.append(torch.linalg.solve_triangular(f.u11[j].transpose(-1, -2), t, upper=False))
        prev = f.u12[j].transpose(-1, -2) @ vs[-1]
    t = r[:, -1] if prev is None else r[:, -1] - prev
    v_last = torch.linalg.lu_solve(f.last_lu, f.last_pivots, t, adjoint=True)
    # y = W^T v: undo the stages from the last; each maps (pivot rows, carried rows) back to (carry in, continuity)
    y = [None] * (km1 + 1)
    carry = v_last[:, :c]
    for j in range(km1 - 1, -1, -1):
        out = torch.linalg.solve_triangular(f.lower[j].transpose(-1, -2), torch.cat((vs[j], carry), -2), upper=True,
                                            unitriangular=True)
        back = f.perm[j] @ out
        carry, y[j] = back[:, :c], back[:, c:]
    y[km1] = torch.cat((carry, v_last[:, c:]), -2)
    return torch.cat(y, 1)


def solve_newton(blocks: torch.Tensor, c: int, rhs: torch.Tensor, transpose: bool = False):
    """x (B, Kd, C) with J x = rhs (or J^T x = rhs), and ok (B,): dense below `DENSE_MAX`, else by blocks."""
    b, k, d, _ = blocks.shape
    if b * (k * d) ** 2 <= DENSE_MAX:
        jac = dense(blocks)
        x, info = torch.linalg.solve_ex(jac.transpose(-1, -2) if transpose else jac, rhs)
        return x, info == 0
    f = factor(blocks, c)
    x = solve_transpose(f, rhs) if transpose else solve(f, rhs)
    return x, f.ok
