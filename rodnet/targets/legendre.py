"""Legendre Vandermonde matrices and series derivatives, memoised where the points repeat.

A design fits every target on its own grid, and targets measured at the same arc lengths share that grid: the
fit's Gauss nodes, the start's smooth-curve points, the theory baseline's collocation points (one set per
length and number of modes). `legendre_matrix` builds d^nu P_j(x) / dx^nu (j = 0..degree) once per point set
and returns the stored array after that.

Why the matrices are built exactly as numpy builds them (legvander, times legder's matrix for a derivative),
not by a cheaper recurrence for the derivatives: the noise-aware fit (`rodnet.targets.curvefit`) stops its
Gauss-Newton iteration on a predicted decrease and halves steps on the realised one, so a change in the last
bit of its basis can end it one step earlier or later, which moves the fit by up to ~1e-3 on some targets; the
memo keeps every fit, and so every design, the same to the bit.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from numpy.polynomial import legendre as L

CACHE_BYTES = 64 * 2**20  # the memoised matrices' total size; the least recently used go first


class Store(OrderedDict):
    """(points' bytes, degree, nu) -> read-only (m, degree + 1), least recently used first, with its total
    size kept as matrices come and go."""

    def __init__(self):
        super().__init__()
        self.nbytes = 0


_MATRICES = Store()


def legendre_matrix(x: np.ndarray, degree: int, nu: int = 0) -> np.ndarray:
    """d^nu P_j / dx^nu at x (m,) for j = 0..degree: (m, degree + 1), read-only, memoised on the points' bytes.

    The same array, memory layout included, as L.legvander(x, degree) (nu = 0) or
    L.legvander(x, degree - nu) @ L.legder(I, nu, axis=0) (zeros for nu > degree)."""
    x = np.ascontiguousarray(x, dtype=np.float64).ravel()
    key = (x.tobytes(), int(degree), int(nu))
    out = _MATRICES.get(key)
    if out is not None:
        _MATRICES.move_to_end(key)
        return out
    if nu == 0:
        out = L.legvander(x, degree)
    elif nu > degree:
        out = np.zeros((x.size, degree + 1))
    else:
        out = L.legvander(x, degree - nu) @ L.legder(np.eye(degree + 1), nu, axis=0)
    out.setflags(write=False)
    _MATRICES[key] = out
    _MATRICES.nbytes += out.nbytes
    while _MATRICES.nbytes > CACHE_BYTES and len(_MATRICES) > 1:
        _MATRICES.nbytes -= _MATRICES.popitem(last=False)[1].nbytes
    return out


def legder(c: np.ndarray, nu: int) -> np.ndarray:
    """numpy's legder of a 1-D series c, to the bit (the same operations on Python floats, without its
    per-call overhead, which dominated evaluating a fit's derivatives at a few points)."""
    c = [float(v) for v in np.asarray(c, dtype=np.float64).ravel()]
    if nu >= len(c):
        return np.zeros(1) if nu else np.array(c)
    for _ in range(nu):
        n = len(c) - 1
        der = [0.0] * n
        for j in range(n, 2, -1):
            der[j - 1] = (2 * j - 1) * c[j]
            c[j - 2] += c[j]
        if n > 1:
            der[1] = 3 * c[2]
        der[0] = c[1]
        c = der
    return np.array(c)
