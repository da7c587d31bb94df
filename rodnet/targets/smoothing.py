"""The smoothing weight of a penalised least-squares fit, chosen from one eigen-decomposition.

The problem: x(lam) = argmin_x |J x - z|^2 + lam x^T P x, with J (m, q), z (m,) or (m, k) (k right-hand sides
sharing J, e.g. the x and y of points) and P (q, q) a positive semi-definite roughness penalty.

Why one decomposition serves every lam (Demmler and Reinsch 1975): with J = Q R (QR) and
R^-T P R^-1 = U diag(d) U^T (symmetric eigen-decomposition), the coordinates w = U^T R x decouple,
w_i = y_i / (1 + lam d_i) with y = U^T Q^T z, and
    rss(lam) = rss0 + sum_i y_i^2 (lam d_i / (1 + lam d_i))^2,   rss0 the unpenalised fit's,
    edf(lam) = trace of the hat matrix = sum_i 1 / (1 + lam d_i)   (per right-hand side).
Why QR and not the normal equations J^T J: those square the condition number, and clean points would then be
fitted only to ~1e-11 instead of round-off. A ridge block sqrt(eps) I under J keeps R invertible where J is
(nearly) rank deficient; it pulls x towards `center`, so in a Gauss-Newton step it damps the step only.
So after O(m q^2 + q^3) once, each lam costs O(q), and the choice is a 1-D search on exact formulas
(`Smoother.choose`), over n = m k residuals:
- "ubre" (sigma known, the default then): the unbiased risk estimate (Mallows' C_p) with the robust factor,
  rss(lam) + 2 gamma sigma^2 k edf(lam), minimised in log lam;
- "gcv" (sigma unknown, the default then): the robust GCV score n rss / (n - gamma k edf)^2 (Kim and Gu 2004);
- "discrepancy" (sigma known): the smoothest fit whose rss reaches the noise level,
  rss(lam) = sigma^2 (n - k edf(lam)), the expected rss of a fit at the noise floor (the largest root in
  log lam);
  when no lam reaches it, GCV.
gamma = 1.4: plain GCV and C_p (gamma = 1) now and then undersmooth. Why UBRE and not the discrepancy principle
by default: the discrepancy level sits above the rss of the risk-optimal fit (by sigma^2 sum_i s_i (1 - s_i),
s_i the shrink factors), so it oversmooths; on the paper's random targets with exact s its fits lie ~1.3x as
far from the clean curve as the UBRE or GCV ones (benchmarks/bench_fit.py).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import eigh, qr, solve_triangular, svd

GCV_GAMMA = 1.4
RIDGE = 1e-12  # the ridge's weight relative to J's mean squared column norm
DECADES = 4.0  # the lam grid reaches this many decades beyond 1 / max(d) and 1 / min(d > 0)
PER_DECADE = 8
RULES = ("ubre", "gcv", "discrepancy")
REFINE, SUB = 4, 17  # rounds of refining the best grid interval, points per round (a root to 2e-6 decades)


class Smoother:
    """The Demmler-Reinsch form of one penalised least-squares problem (see the module docstring).

    Args:
        j: (m, q) design matrix; z: (m,) or (m, k) data; pen: (q, q) positive semi-definite penalty.
        center: (q,) or (q, k) where the tiny ridge pulls x (default 0); a Gauss-Newton step passes its
            current iterate, so that the ridge damps the step, not the solution.
        factor: (r, q) with pen = F^T F, when known: d and u then come from the SVD of F R^-1, which keeps the
            smallest non-zero d that an eigen-decomposition of R^-T P R^-1 loses to round-off
            (`rodnet.targets.smoothing_batch` says why that matters).
    Attributes: d (q,) the penalty's eigenvalues in the fit's metric, y (q, k) the data's coordinates, rss0
    the unpenalised residual sum of squares, m rows, k right-hand sides.
    """

    def __init__(self, j: np.ndarray, z: np.ndarray, pen: np.ndarray, center: np.ndarray | None = None,
                 factor: np.ndarray | None = None):
        j = np.asarray(j, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        z2 = z.reshape(len(z), -1)
        if j.ndim != 2 or z2.shape[0] != j.shape[0] or pen.shape != (j.shape[1], j.shape[1]):
            raise ValueError(f"j must be (m, q), z (m,) or (m, k) and pen (q, q), got {j.shape}, {z.shape} and "
                             f"{pen.shape}")
        self.m, self.k = z2.shape
        q = j.shape[1]
        root = math.sqrt(RIDGE * max(float((j**2).sum()) / q, 1e-300))  # relative to the mean column norm^2
        aug = np.zeros((self.m + q, q + self.k))  # [J z; ridge rows]: one QR gives R and Q^T z
        aug[: self.m, :q], aug[: self.m, q:] = j, z2
        aug[self.m:, :q] = root * np.eye(q)
        if center is not None:
            aug[self.m:, q:] = root * np.asarray(center, dtype=np.float64).reshape(q, self.k)
        r_full = qr(aug, mode="r", check_finite=False)[0]
        self.r, qtz = r_full[:q, :q], r_full[:q, q:]
        if factor is not None:  # (F R^-1)^T (F R^-1) = R^-T P R^-1
            _, sv, vt = svd(solve_triangular(self.r, factor.T, trans="T", check_finite=False).T,
                            check_finite=False)
            self.d, self.u = np.concatenate((sv**2, np.zeros(q - len(sv)))), vt.T
        else:
            half = solve_triangular(self.r, pen, trans="T", check_finite=False)  # R^-T P
            m_pen = solve_triangular(self.r, half.T, trans="T", check_finite=False)  # R^-T P R^-1
            d, self.u = eigh(0.5 * (m_pen + m_pen.T), check_finite=False)
            self.d = np.maximum(d, 0.0)
        self.y = self.u.T @ qtz  # (q, k)
        self.y2 = (self.y**2).sum(1)
        # rss0 from the residual itself, not |z|^2 - |y|^2: near an exact fit (clean data, or z = J x - r of a
        # Gauss-Newton step, |z| >> |r|) the difference would cancel to round-off
        self.rss0 = float(((z2 - j @ self._x(self.y)) ** 2).sum())

    def _x(self, w: np.ndarray) -> np.ndarray:
        return solve_triangular(self.r, self.u @ w, check_finite=False)

    def _shrink(self, lam):
        lam = np.asarray(lam, dtype=np.float64)
        return 1.0 / (1.0 + lam[..., None] * self.d)  # (..., q)

    def rss(self, lam):
        """Residual sum of squares (over all k right-hand sides) at lam (scalar or array)."""
        s = self._shrink(lam)
        return self.rss0 + ((1.0 - s) ** 2 * self.y2).sum(-1)

    def edf(self, lam):
        """Effective degrees of freedom per right-hand side, the hat matrix's trace, at lam."""
        return self._shrink(lam).sum(-1)

    def solve(self, lam: float) -> np.ndarray:
        """x(lam): (q,) or (q, k) like z."""
        x = self._x(self._shrink(lam)[:, None] * self.y)
        return x[:, 0] if self.k == 1 else x

    def grid(self) -> np.ndarray:
        """The lam values searched: from well below 1 / max(d) (no smoothing) to well above 1 / min(d > 0)."""
        top = float(self.d.max()) if self.d.size else 0.0
        if top <= 0.0:
            return np.array([0.0])
        low = float(self.d[self.d > 1e-13 * top].min())
        a, b = -math.log10(top) - DECADES, -math.log10(low) + DECADES
        return np.logspace(a, b, int(math.ceil((b - a) * PER_DECADE)) + 1)

    def gcv(self, lam, gamma: float = GCV_GAMMA):
        """The robust GCV score n rss / (n - gamma edf)^2 over the n = m k residuals, at lam."""
        n = self.m * self.k
        dof = n - gamma * self.k * self.edf(lam)
        return np.where(dof > 0, n * self.rss(lam) / np.maximum(dof, 1e-300) ** 2, np.inf)

    def ubre(self, lam, sigma: float, gamma: float = GCV_GAMMA):
        """The robust unbiased risk estimate rss + 2 gamma sigma^2 k edf, at lam."""
        return self.rss(lam) + 2.0 * gamma * sigma**2 * self.k * self.edf(lam)

    def discrepancy(self, lam, sigma: float):
        """rss(lam) - sigma^2 (n - k edf(lam)): <= 0 where the fit is at or below the noise level."""
        return self.rss(lam) - sigma**2 * (self.m * self.k - self.k * self.edf(lam))

    def choose(self, sigma: float | None = None, rule: str | None = None, gamma: float = GCV_GAMMA) -> float:
        """The smoothing weight by `rule` (see the module docstring); default "ubre" when sigma > 0 is given,
        else "gcv"."""
        known = sigma is not None and sigma > 0
        rule = ("ubre" if known else "gcv") if rule is None else rule
        if rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
        if rule != "gcv" and not known:
            raise ValueError(f"rule {rule!r} needs sigma > 0, got {sigma!r}")
        lams = self.grid()
        if len(lams) == 1:
            return float(lams[0])
        if rule == "discrepancy":
            f = self.discrepancy(lams, sigma)
            below = np.flatnonzero(f <= 0)
            if not below.size:
                return self.choose(None, "gcv", gamma)
            i = int(below[-1])
            if i == len(lams) - 1:
                return float(lams[-1])
            lo, hi = math.log(lams[i]), math.log(lams[i + 1])
            for _ in range(REFINE):  # the bracket [lo, hi] of the root, narrowed on a vectorised sub-grid
                t = np.linspace(lo, hi, SUB)
                j = int(np.flatnonzero(self.discrepancy(np.exp(t), sigma) <= 0)[-1])
                lo, hi = t[j], t[min(j + 1, SUB - 1)]
            return float(math.exp(lo))
        if rule == "ubre":
            def score(lam):
                return self.ubre(lam, sigma, gamma)
        else:
            def score(lam):
                return self.gcv(lam, gamma)
        t = np.log(lams)
        i = int(np.argmin(score(lams)))
        for _ in range(REFINE):  # the minimum, between the neighbours of the best point of a finer sub-grid
            t = np.linspace(t[max(i - 1, 0)], t[min(i + 1, len(t) - 1)], SUB)
            i = int(np.argmin(score(np.exp(t))))
        return float(math.exp(t[i]))
