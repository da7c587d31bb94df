"""An independent reference for the forward problem: the paper's full BVP by scipy's collocation.

Nothing here imports the solver it checks (`rodnet.shooting`): the tests compare rodnet's answers with it, and
the studies (benchmarks/calibration_study.py) make their measured rods with it. It lives in the package so that
both can import it without reaching into each other's folders.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import cumulative_trapezoid, solve_bvp, solve_ivp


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


def _quat_to_frame(q: np.ndarray) -> np.ndarray:
    """The frame of quaternions q (4, M), scalar first, read from q/|q|: R (M, 3, 3) with columns d1, d2, d3."""
    w, x, y, z = q / np.linalg.norm(q, axis=0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _frame_to_quat(rot: np.ndarray) -> np.ndarray:
    """The unit quaternion (4,), scalar first, of a rotation matrix (3, 3) (Shepperd: the largest pivot)."""
    tr = np.trace(rot)
    k = int(np.argmax([tr, rot[0, 0], rot[1, 1], rot[2, 2]]))
    if k == 0:
        t = np.sqrt(1.0 + tr) * 2
        q = [0.25 * t, (rot[2, 1] - rot[1, 2]) / t, (rot[0, 2] - rot[2, 0]) / t, (rot[1, 0] - rot[0, 1]) / t]
    elif k == 1:
        t = np.sqrt(1.0 + rot[0, 0] - rot[1, 1] - rot[2, 2]) * 2
        q = [(rot[2, 1] - rot[1, 2]) / t, 0.25 * t, (rot[0, 1] + rot[1, 0]) / t, (rot[0, 2] + rot[2, 0]) / t]
    elif k == 2:
        t = np.sqrt(1.0 + rot[1, 1] - rot[0, 0] - rot[2, 2]) * 2
        q = [(rot[0, 2] - rot[2, 0]) / t, (rot[0, 1] + rot[1, 0]) / t, 0.25 * t, (rot[1, 2] + rot[2, 1]) / t]
    else:
        t = np.sqrt(1.0 + rot[2, 2] - rot[0, 0] - rot[1, 1]) * 2
        q = [(rot[1, 0] - rot[0, 1]) / t, (rot[0, 2] + rot[2, 0]) / t, (rot[1, 2] + rot[2, 1]) / t, 0.25 * t]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _check_frame(clamp_frame) -> np.ndarray:
    """clamp_frame (3, 3), rows d1, d2, d3, checked orthonormal and right-handed to 1e-10."""
    f = np.asarray(clamp_frame, dtype=np.float64)
    if f.shape != (3, 3) or not np.all(np.isfinite(f)):
        raise ValueError(f"clamp_frame must be a finite (3, 3) array (rows d1, d2, d3), got {f!r}")
    if np.abs(f @ f.T - np.eye(3)).max() > 1e-10 or np.linalg.det(f) < 0:
        raise ValueError(f"clamp_frame must be orthonormal and right-handed (rows d1, d2, d3), got {f.tolist()}")
    return f


def _vector(name: str, value, shape=(3,)) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != shape or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite array of shape {shape}, got {value!r}")
    return v


def bvp_reference_spatial(u0: Callable | None, eta: float, length: float = 1.0, b2: float = 1.0,
                          twist_ratio: float = 2.0 / 3.0, gravity=(0.0, -1.0, 0.0), origin=(0.0, 0.0, 0.0),
                          clamp_frame=None, tip=(0.0, 0.0, 0.0), follower: float = 0.0, n_eta: int = 40,
                          tol: float = 1e-10, n_mesh: int = 801, path_tol: float = 1e-6) -> Callable:
    """The textbook 13-state spatial Kirchhoff rod (docs/physics.md, "Rods in space") by scipy collocation.

    States r (3), the frame's unit quaternion q (4, scalar first), n (3) and m (3), all in the lab frame, scaled
    as the paper (forces in rho*A*g, eta = rho*A*g/B1):
        r' = d3,  q' = q (x) (0, u) / 2  (so d_i' = omega x d_i, omega = u1 d1 + u2 d2 + u3 d3),
        u = u0(s) + eta diag(1, b2, twist_ratio)^-1 R^T m,  n' = -gravity,  m' = -d3 x n,
    clamped r(0) = origin, q(0) = the clamp frame's, free n(S) = tip + follower d3(S), m(S) = 0.

    The quaternion's norm: the ODE's matrix is skew, so |q| is a first integral of the equations, and the clamp
    pins it at 1; the 13 boundary conditions then fix the 13 states and the linearised problem is as regular as
    the rod's own. The frame R (columns d1, d2, d3) is read from q/|q|, so it is orthonormal at every Newton
    iterate, and the solution's |q| - 1 (collocation drift, of the order of tol) is checked at the end.

    u0: numpy callable s (M,) -> (3, M), the rest Darboux vector (kappa1, kappa2, tau) on the material frame
    (None: straight and untwisted). gravity (3,): the distributed dead load w g (a zero vector for none).
    clamp_frame (3, 3): rows d1, d2, d3 at s = 0 (None: the identity). tip (3,): a dead tip force; follower: a
    tension along d3(S). Continuation in eta from 0 (the natural shape) through n_eta geometric steps, each to
    tol on a base mesh of n_mesh nodes (the steps before the last to path_tol, which only has to keep the
    path on its branch). Returns a function s -> dict of (3, M) arrays r, d1, d2, d3, n, m, u
    (u on the material frame) and qnorm (M,). Raises RuntimeError where a step does not converge.
    """
    if not (math.isfinite(eta) and eta >= 0):
        raise ValueError(f"eta must be a finite number >= 0, got {eta!r}")
    if not (math.isfinite(b2) and b2 > 0):
        raise ValueError(f"b2 must be a finite number > 0, got {b2!r}")
    if not (math.isfinite(twist_ratio) and twist_ratio > 0):
        raise ValueError(f"twist_ratio must be a finite number > 0, got {twist_ratio!r}")
    if u0 is None:
        def u0(s):
            return np.zeros((3, np.size(s)))
    g, r0, f_tip = _vector("gravity", gravity), _vector("origin", origin), _vector("tip", tip)
    frame0 = np.eye(3) if clamp_frame is None else _check_frame(clamp_frame)
    q0 = _frame_to_quat(frame0.T)
    stiff = np.array([1.0, b2, twist_ratio])

    def state(s, y, e):
        rot = _quat_to_frame(y[3:7])  # (M, 3, 3)
        m_mat = np.einsum("mji,jm->im", rot, y[10:13])  # R^T m, (3, M)
        u = np.asarray(u0(s), dtype=np.float64).reshape(3, -1) + e * m_mat / stiff[:, None]
        return rot, u

    def make(e):
        def fun(s, y):
            rot, u = state(s, y, e)
            q, d3 = y[3:7], rot[:, :, 2].T
            dq = 0.5 * np.vstack([-(q[1:] * u).sum(0), q[0] * u + np.cross(q[1:], u, axis=0)])
            return np.vstack([d3, dq, -np.repeat(g[:, None], s.size, 1), -np.cross(d3, y[7:10], axis=0)])

        def bc(ya, yb):
            d3_tip = _quat_to_frame(yb[3:7, None])[0, :, 2]
            return np.concatenate([ya[:3] - r0, ya[3:7] - q0, yb[7:10] - f_tip - follower * d3_tip, yb[10:13]])
        return fun, bc

    s = np.linspace(0.0, length, n_mesh)
    y = _natural_guess(u0, s, r0, q0)
    y[7:10] = (f_tip[:, None] + np.outer(g, length - s))
    etas = np.concatenate([[0.0], np.geomspace(min(1e-3, eta), eta, n_eta)]) if eta > 0 else [0.0]
    sol = None
    for k, e in enumerate(etas):
        fun, bc = make(e)
        # the path's steps only need to stay on the branch: to tol at the last step alone
        step_tol = tol if k == len(etas) - 1 else max(tol, path_tol)
        sol = solve_bvp(fun, bc, s, y, tol=step_tol, bc_tol=step_tol, max_nodes=1000000)
        if sol.status != 0:
            raise RuntimeError(f"spatial reference solve_bvp failed at eta={e}: {sol.message}")
        y = sol.sol(s)  # back onto the base mesh, so refinement does not pile up along the path
    drift = np.abs(np.linalg.norm(sol.y[3:7], axis=0) - 1.0).max()
    if drift > 1e3 * tol:
        raise RuntimeError(f"spatial reference: the quaternion's norm drifted by {drift:.1e} (tol {tol:.0e})")

    def evaluate(s_eval) -> dict:
        s_eval = np.atleast_1d(np.asarray(s_eval, dtype=np.float64))
        yy = sol.sol(s_eval)
        rot, u = state(s_eval, yy, etas[-1])
        return {"r": yy[:3], "d1": rot[:, :, 0].T, "d2": rot[:, :, 1].T, "d3": rot[:, :, 2].T, "n": yy[7:10],
                "m": yy[10:13], "u": u, "qnorm": np.linalg.norm(yy[3:7], axis=0)}
    return evaluate


def _natural_guess(u0: Callable, s: np.ndarray, r0: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """The 13 states on mesh s with r and q of the natural shape (u = u0, by a tight solve_ivp), n = m = 0."""
    def rhs(t, z):
        q = z[3:7]
        u = np.asarray(u0(np.array([t])), dtype=np.float64).reshape(3)
        d3 = _quat_to_frame(q[:, None])[0, :, 2]
        return np.concatenate([d3, 0.5 * np.concatenate([[-q[1:] @ u], q[0] * u + np.cross(q[1:], u)])])

    z = solve_ivp(rhs, (s[0], s[-1]), np.concatenate([r0, q0]), t_eval=s, rtol=1e-12, atol=1e-12).y
    return np.vstack([z, np.zeros((6, s.size))])
