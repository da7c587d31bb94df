"""An independent reference for the forward problem: the paper's full BVP by scipy's collocation.

Nothing here imports the solver it checks (`rodnet.shooting`): the tests compare rodnet's answers with it, and
the studies (benchmarks/calibration_study.py) make their measured rods with it. It lives in the package so that
both can import it without reaching into each other's folders.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.integrate import cumulative_trapezoid, solve_bvp


def bvp_reference(kappa0: Callable | None, eta: float, length: float = 1.0, theta0: float = 0.0,
                  tip: tuple[float, float] = (0.0, 0.0), follower: float = 0.0, n_eta: int = 40, tol: float = 1e-9,
                  n_mesh: int = 801) -> Callable:
    """The paper's full 6-state BVP (`eq:ODE`, `eq:clamped_BC`, `eq:free_BC`) by scipy collocation.

    kappa0: numpy callable of s (None: a straight rod); eta: the material group (1/length^3); tip: a dead tip
    force (fx, fy) and follower: a tip tension along the tangent, both in rho*A*g units. Continuation in eta,
    from 0 through n_eta geometric steps, follows the branch that starts at the natural shape; each step is
    solved to tol on a base mesh of n_mesh nodes. Returns a function s -> (theta, M, V, T, x, y), each shaped
    like s. Raises RuntimeError where a step does not converge.
    """
    if kappa0 is None:
        def kappa0(s):
            return np.zeros_like(np.asarray(s, dtype=float))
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

    s = np.linspace(0.0, length, n_mesh)
    th = theta0 + cumulative_trapezoid(kappa0(s) * np.ones_like(s), s, initial=0.0)
    q = np.vstack([th, 0 * s, 0 * s, 0 * s, cumulative_trapezoid(np.cos(th), s, initial=0.0),
                   cumulative_trapezoid(np.sin(th), s, initial=0.0)])
    etas = np.concatenate([[0.0], np.geomspace(min(1e-3, eta), eta, n_eta)]) if eta > 0 else [0.0]
    sol = None
    for e in etas:
        fun, bc = make(e)
        sol = solve_bvp(fun, bc, s, q, tol=tol, bc_tol=tol, max_nodes=1000000)
        if sol.status != 0:
            raise RuntimeError(f"reference solve_bvp failed at eta={e}: {sol.message}")
        q = sol.sol(s)  # back onto the base mesh, so refinement does not pile up along the path
    return sol.sol
