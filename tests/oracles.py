"""Independent reference answers for the tests. Nothing here imports the solver under test."""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid, solve_bvp


def bvp_oracle(kappa0, eta, length=1.0, theta0=0.0, tip=(0.0, 0.0), follower=0.0, n_eta=40, tol=1e-9):
    """The paper's full 6-state BVP (`eq:ODE`, `eq:clamped_BC`, `eq:free_BC`) by scipy collocation.

    Continuation in eta from ~0 follows the branch that starts at the natural shape.
    kappa0: numpy callable of s. Returns a function s -> (theta, M, V, T, x, y), each shaped like s.
    """
    px, py = tip

    def make(e):
        def fun(s, q):
            th, m, v, t = q[0], q[1], q[2], q[3]
            k = e * m + kappa0(s)
            return np.vstack([k, v, -np.cos(th) + t * k, np.sin(th) - v * k, np.cos(th), np.sin(th)])

        def bc(qa, qb):
            th = qb[0]
            return np.array([qa[0] - theta0, qa[4], qa[5], qb[1],
                             qb[2] - (px * np.sin(th) - py * np.cos(th)),
                             qb[3] - (px * np.cos(th) + py * np.sin(th) + follower)])
        return fun, bc

    s = np.linspace(0.0, length, 801)
    th = theta0 + cumulative_trapezoid(kappa0(s) * np.ones_like(s), s, initial=0.0)
    q = np.vstack([th, 0 * s, 0 * s, 0 * s, cumulative_trapezoid(np.cos(th), s, initial=0.0),
                   cumulative_trapezoid(np.sin(th), s, initial=0.0)])
    etas = np.concatenate([[0.0], np.geomspace(min(1e-3, eta) if eta > 0 else 1e-3, eta, n_eta)]) if eta > 0 else [0.0]
    sol = None
    for e in etas:
        fun, bc = make(e)
        sol = solve_bvp(fun, bc, s, q, tol=tol, bc_tol=tol, max_nodes=1000000)
        if sol.status != 0:
            raise RuntimeError(f"oracle solve_bvp failed at eta={e}: {sol.message}")
        q = sol.sol(s)  # back onto the base mesh, so refinement does not pile up along the path
    return sol.sol
