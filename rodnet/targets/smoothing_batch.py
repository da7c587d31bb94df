"""`Smoother` over a batch of problems at once: B penalised least-squares problems that share the penalty.

The problem b: x_b(lam) = argmin_x |J_b x - z_b|^2 + lam |F x|^2, with J_b (m, q), z_b (m, k) and the
penalty P = F^T F given by its factor F (r, q); the formulas, the ridge and the rules for lam are
`rodnet.targets.smoothing`'s (its module docstring), per problem. Either every problem has its own J_b
(`Smoothers(j, z, factor)`, j (B, m, q): the linearised problems of B Gauss-Newton fits), or all share one J
(`Smoothers.shared(j, z, factor)`, j (m, q), z (B, m, k): B point sets at the same stations), whose
decomposition is then done once.

Why the factor: R^-T P R^-1 = (F R^-1)^T (F R^-1), so its eigenvalues d are the squared singular values of
F R^-1 and its eigenvectors their right singular vectors. An eigen-decomposition of the product itself (as
`Smoother` does) loses the smallest non-zero d to round-off of the largest, since they span ~1e17 for the
fits' Legendre penalties; those set the top of the lam grid and the smoothest modes' shrinkage, so the lam
chosen would follow the round-off. The SVD of F R^-1 keeps them to ~1e-7.

Why a batch: the problems are tiny (q ~ 35), so one at a time their cost is Python's and LAPACK's call
overhead; stacked, numpy and torch loop over them in C. Why it gives the same answer for problem b whatever
else is in the batch: every operation acts on one problem's slice with the same shapes (stacked QR, inverse,
SVD and matmuls, elementwise arithmetic, and sums by `fold_sum`), so a fit in
a batch equals the same fit alone to the bit (tests/test_fit_batch.py), and a design of many targets equals
each designed alone (docs/design.md §2). The lam search is vectorised over the problems: each one's grid is
its own (padded with +inf scores), refined as `Smoother.choose` does.
"""

from __future__ import annotations

import math

import numpy as np

from .smoothing import DECADES, GCV_GAMMA, PER_DECADE, REFINE, RIDGE, RULES, SUB

RULE_CODES = {rule: i for i, rule in enumerate(RULES)}  # "ubre" 0, "gcv" 1, "discrepancy" 2


def _inverse(r: np.ndarray) -> np.ndarray:
    """R^-1 of triangular R (B, q, q), stacked.

    Why one inverse and products rather than triangular solves: R serves several solves per problem (F R^-1
    and every x), and numpy has no stacked triangular solve; np.linalg.inv's LU of a triangular matrix does
    not pivot (the entries below the pivot are 0), so it is the substitution itself. torch's batched
    triangular solve rounds a problem differently with the batch size, which would make a fit depend on its
    batch."""
    return np.linalg.inv(r)


def fold_sum(a: np.ndarray) -> np.ndarray:
    """The sum over the last axis, by folding it in halves with elementwise adds.

    Why not a.sum(-1): numpy picks its reduction loop order from the array's shape, so a problem's sum
    could round differently in a batch than alone; elementwise adds in a fixed tree cannot."""
    if not a.shape[-1]:
        return np.zeros(a.shape[:-1])
    while a.shape[-1] > 1:
        half = a.shape[-1] // 2
        folded = a[..., :half] + a[..., half:2 * half]
        if a.shape[-1] % 2:
            folded[..., 0] += a[..., -1]
        a = folded
    return a[..., 0]


def rule_codes(sigma: np.ndarray, rule: str | None) -> np.ndarray:
    """Per problem, the code of `rule` (default "ubre" where sigma > 0 is known, else "gcv"); sigma (B,), nan
    or 0 where unknown. Raises ValueError for an unknown rule or one that needs sigma where it is unknown."""
    known = np.isfinite(sigma) & (sigma > 0)
    if rule is None:
        return np.where(known, RULE_CODES["ubre"], RULE_CODES["gcv"])
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    if rule != "gcv" and not known.all():
        raise ValueError(f"rule {rule!r} needs sigma > 0, got {sigma[~known][0]!r}")
    return np.full(len(sigma), RULE_CODES[rule])


class Smoothers:
    """The Demmler-Reinsch forms of B penalised least-squares problems (module docstring).

    Args:
        j: (B, m, q) design matrices; z: (B, m) or (B, m, k) data; factor: (r, q), the shared penalty
            F^T F (zero or r = 0: none); center: (B, q) where the tiny ridge pulls each x (default 0), as in `Smoother`.
    Attributes: d (B, q) or (1, q) the penalty's eigenvalues in each fit's metric, y (B, q, k) the data's
    coordinates, y2 (B, q), rss0 (B,) the unpenalised residual sums of squares, m rows, k right-hand sides.
    """

    def __init__(self, j: np.ndarray, z: np.ndarray, factor: np.ndarray, center: np.ndarray | None = None):
        j, z = np.asarray(j, dtype=np.float64), np.asarray(z, dtype=np.float64)
        z3 = z.reshape(z.shape[0], z.shape[1], -1)
        if j.ndim != 3 or z3.shape[:2] != j.shape[:2] or factor.ndim != 2 or factor.shape[1] != j.shape[2]:
            raise ValueError(f"j must be (B, m, q), z (B, m) or (B, m, k) and factor (r, q), got {j.shape}, "
                             f"{z.shape} and {factor.shape}")
        nb, self.m, q = j.shape
        self.k = z3.shape[2]
        root = np.sqrt(RIDGE * np.maximum(fold_sum((j**2).reshape(nb, -1)) / q, 1e-300))  # (B,), as Smoother's
        aug = np.zeros((nb, self.m + q, q + self.k))  # [J z; ridge rows]: one QR gives R and Q^T z
        aug[:, : self.m, :q], aug[:, : self.m, q:] = j, z3
        aug[:, self.m:, :q] = root[:, None, None] * np.eye(q)
        if center is not None:
            aug[:, self.m:, q:] = root[:, None, None] * np.asarray(center, dtype=np.float64).reshape(nb, q, self.k)
        r_full = np.linalg.qr(aug, mode="r")
        self.r_inv, qtz = _inverse(r_full[:, :q, :q]), r_full[:, :q, q:]
        self._decompose(factor, nb)
        self.y = np.matmul(self.u.transpose(0, 2, 1), qtz)  # (B, q, k)
        self._finish(j, z3)

    @classmethod
    def shared(cls, j: np.ndarray, z: np.ndarray, factor: np.ndarray) -> Smoothers:
        """B problems with one design matrix j (m, q), data z (B, m) or (B, m, k): one QR and one SVD."""
        j, z = np.asarray(j, dtype=np.float64), np.asarray(z, dtype=np.float64)
        z3 = z.reshape(z.shape[0], z.shape[1], -1)
        self = cls.__new__(cls)
        self.m, q = j.shape
        self.k = z3.shape[2]
        root = math.sqrt(RIDGE * max(float((j**2).sum()) / q, 1e-300))
        qm, r = np.linalg.qr(np.vstack((j, root * np.eye(q))))
        self.r_inv = _inverse(r[None])
        self._decompose(factor, 1)
        self.y = np.matmul((qm[: self.m] @ self.u[0]).T, z3)  # (B, q, k): U^T Q^T z (the ridge rows' data is 0)
        self._finish(np.broadcast_to(j, (len(z3), *j.shape)), z3)
        return self

    def _decompose(self, factor: np.ndarray, nb: int) -> None:
        """d, u: the eigen-decomposition of R^-T P R^-1, per problem, from the SVD of F R^-1 (module
        docstring; none needed for a zero penalty)."""
        q = factor.shape[1]
        if not factor.any():  # unpenalised (a truncated series): d = 0, and any orthonormal u; take I
            self.d, self.u = np.zeros((nb, q)), np.broadcast_to(np.eye(q), (nb, q, q))
            return
        _, sv, vt = np.linalg.svd(np.matmul(factor, self.r_inv), full_matrices=True)
        d = np.zeros((len(sv), q))
        d[:, : sv.shape[1]] = sv**2  # r < q: the remaining right singular vectors are unpenalised
        self.d, self.u = d, vt.transpose(0, 2, 1)

    def _finish(self, j: np.ndarray, z3: np.ndarray) -> None:
        self.y2 = fold_sum(self.y**2)
        # rss0 from the residual itself (Smoother says why)
        self.rss0 = fold_sum(((z3 - np.matmul(j, self._x(self.y))) ** 2).reshape(len(z3), -1))

    def _x(self, w: np.ndarray) -> np.ndarray:
        return np.matmul(self.r_inv, np.matmul(self.u, w))

    def _shrink(self, lam: np.ndarray) -> np.ndarray:
        """1 / (1 + lam d): lam (B,) or (B, L) -> (B, q) or (B, L, q)."""
        lam = np.asarray(lam, dtype=np.float64)
        d = self.d if lam.ndim == 1 else self.d[:, None, :]
        return 1.0 / (1.0 + lam[..., None] * d)

    def rss(self, lam: np.ndarray) -> np.ndarray:
        """Residual sums of squares at lam (B,) or (B, L), per problem."""
        s = self._shrink(lam)
        y2 = self.y2 if np.ndim(lam) == 1 else self.y2[:, None, :]
        return (self.rss0 if np.ndim(lam) == 1 else self.rss0[:, None]) + fold_sum((1.0 - s) ** 2 * y2)

    def edf(self, lam: np.ndarray) -> np.ndarray:
        """Effective degrees of freedom per right-hand side at lam (B,) or (B, L)."""
        return fold_sum(self._shrink(lam))

    def _rss_edf(self, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`rss` and `edf` at lam (B, L), from one shrink and one fold."""
        s = self._shrink(lam)
        total = fold_sum(np.stack(((1.0 - s) ** 2 * self.y2[:, None, :], s)))
        return self.rss0[:, None] + total[0], total[1]

    def solve(self, lam: np.ndarray) -> np.ndarray:
        """x(lam (B,)): (B, q) for one right-hand side, else (B, q, k)."""
        x = self._x(self._shrink(lam)[:, :, None] * self.y)
        return x[:, :, 0] if self.k == 1 else x

    def _score(self, lam: np.ndarray, code: int, sigma: np.ndarray, gamma: float) -> np.ndarray:
        """The rule's score at lam (B, L), sigma (B,): UBRE, GCV (`Smoother.ubre`, `gcv`) or the discrepancy."""
        rss, edf = self._rss_edf(lam)
        if code == RULE_CODES["gcv"]:
            n = self.m * self.k
            dof = n - gamma * self.k * edf
            return np.where(dof > 0, n * rss / np.maximum(dof, 1e-300) ** 2, np.inf)
        s2 = (sigma**2)[:, None]
        if code == RULE_CODES["ubre"]:
            return rss + 2.0 * gamma * s2 * self.k * edf
        return rss - s2 * (self.m * self.k - self.k * edf)

    def grids(self) -> tuple[np.ndarray, np.ndarray]:
        """Each problem's lam grid (`Smoother.grid`), padded: log lam (B, L) and the grid lengths (B,);
        a problem without a positive eigenvalue has the grid [0] (log lam = -inf)."""
        d = np.broadcast_to(self.d, (len(self.y), self.d.shape[1]))
        top = d.max(1) if d.shape[1] else np.zeros(len(d))
        pos = top > 0.0
        low = np.where(d > 1e-13 * top[:, None], d, np.inf).min(1)
        a = np.where(pos, -np.log10(np.where(pos, top, 1.0)) - DECADES, 0.0)
        b = np.where(pos, -np.log10(np.where(pos, low, 1.0)) + DECADES, 0.0)
        size = np.where(pos, np.ceil((b - a) * PER_DECADE).astype(np.int64) + 1, 1)
        k = np.arange(size.max())[None, :]
        step = (b - a) / np.maximum(size - 1, 1)
        expo = np.where(k == size[:, None] - 1, b[:, None], a[:, None] + k * step[:, None])  # np.logspace's
        with np.errstate(divide="ignore"):
            t = np.where(pos[:, None], np.log(10.0**expo), -np.inf)
        return np.where(k < size[:, None], t, np.nan), size

    def choose(self, sigma: np.ndarray, codes: np.ndarray, gamma: float = GCV_GAMMA) -> np.ndarray:
        """Each problem's lam (B,) by its rule code (`rule_codes`), as `Smoother.choose` chooses it."""
        t, size = self.grids()
        lam = np.zeros(len(t))
        rows = np.arange(len(t))
        root = rows[(codes == RULE_CODES["discrepancy"]) & (size > 1)]
        if root.size:
            lam[root], found = self._root(t[root], size[root], sigma[root], root)
            codes = codes.copy()
            codes[root[~found]] = RULE_CODES["gcv"]  # no lam reaches the noise level: GCV
        for code in (RULE_CODES["ubre"], RULE_CODES["gcv"]):
            sel = rows[(codes == code) & (size > 1)]
            if sel.size:
                lam[sel] = self._minimum(t[sel], size[sel], sigma[sel], sel, code, gamma)
        return lam

    def _part(self, rows: np.ndarray) -> Smoothers:
        """The problems `rows` alone (views of their arrays)."""
        part = Smoothers.__new__(Smoothers)
        part.m, part.k = self.m, self.k
        part.d = self.d if len(self.d) == 1 else self.d[rows]
        part.y2, part.rss0, part.y = self.y2[rows], self.rss0[rows], self.y[rows]
        return part

    def _minimum(self, t, size, sigma, rows, code, gamma) -> np.ndarray:
        """The minimiser of the score on each grid, refined REFINE times between its neighbours."""
        part, idx = self._part(rows), np.arange(len(t))
        score = np.where(np.isnan(t), np.inf, part._score(np.exp(np.nan_to_num(t)), code, sigma, gamma))
        i = np.argmin(score, axis=1)
        frac = np.linspace(0.0, 1.0, SUB)
        for _ in range(REFINE):
            lo, hi = t[idx, np.maximum(i - 1, 0)], t[idx, np.minimum(i + 1, size - 1)]
            t = _linspace(lo, hi, frac)
            size = np.full(len(t), SUB)
            i = np.argmin(part._score(np.exp(t), code, sigma, gamma), axis=1)
        return np.exp(t[idx, i])

    def _root(self, t, size, sigma, rows) -> tuple[np.ndarray, np.ndarray]:
        """The discrepancy rule: the largest lam of each grid whose score is <= 0, its bracket refined
        REFINE times. Returns lam and whether one was found (else the caller takes GCV)."""
        part, idx = self._part(rows), np.arange(len(t))
        f = np.where(np.isnan(t), np.inf, part._score(np.exp(np.nan_to_num(t)), RULE_CODES["discrepancy"], sigma, 0))
        below = f <= 0
        found = below.any(1)
        i = np.where(found, t.shape[1] - 1 - np.argmax(below[:, ::-1], axis=1), 0)
        at_end = i == size - 1
        lo = t[idx, i]
        hi = t[idx, np.minimum(i + 1, size - 1)]
        frac = np.linspace(0.0, 1.0, SUB)
        for _ in range(REFINE):
            tt = _linspace(lo, hi, frac)
            below = part._score(np.exp(tt), RULE_CODES["discrepancy"], sigma, 0) <= 0
            j = SUB - 1 - np.argmax(below[:, ::-1], axis=1)
            lo, hi = tt[idx, j], tt[idx, np.minimum(j + 1, SUB - 1)]
        lam = np.where(at_end, np.exp(t[idx, i]), np.exp(lo))
        return lam, found


def _linspace(lo: np.ndarray, hi: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """np.linspace(lo_b, hi_b, len(frac)) for every b: (B, len(frac)), its ends exact."""
    t = lo[:, None] + frac[None, :] * (hi - lo)[:, None]
    t[:, -1] = hi
    return t
