"""Rotations of the spatial rod's material frame: the exponential map of so(3), its log and its Jacobians.

A frame is a rotation matrix R (..., 3, 3) whose columns are the directors d1, d2, d3 (R e_i = d_i). A rotation
vector psi (..., 3) acts on the right, R exp([psi]x), i.e. about axes written in the material frame; this is the
frame update of the spatial model (docs/physics.md "Rods in space: the model"). Every function here is smooth at
psi = 0 (series below a small angle) and differentiable by torch's forward and reverse modes.
"""

from __future__ import annotations

import torch

_SMALL = 1e-3  # rad: below it the trigonometric ratios switch to their Taylor series (error < 1e-16 there)


def hat(v: torch.Tensor) -> torch.Tensor:
    """[v]x (..., 3, 3) with [v]x w = v x w, from v (..., 3)."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack((o, -z, y, z, o, -x, -y, x, o), -1).unflatten(-1, (3, 3))


def cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a x b over the last axis (written out: it broadcasts and every AD mode handles it)."""
    a1, a2, a3 = a.unbind(-1)
    b1, b2, b3 = b.unbind(-1)
    return torch.stack((a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1), -1)


def _ratios(psi: torch.Tensor):
    """sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3 and 1/t^2 - cot(t/2) / (2 t), t = |psi|."""
    t2 = (psi * psi).sum(-1)
    small = t2 < _SMALL**2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = t2s.sqrt()
    s, c = torch.sin(t), torch.cos(t)
    a = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, s / t)
    b = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - c) / t2s)
    g = torch.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (t - s) / (t2s * t))
    d = torch.where(small, 1 / 12 + t2 / 720 + t2 * t2 / 30240,
                    1 / t2s - torch.cos(t / 2) / (2 * t * torch.sin(t / 2)))  # finite up to t = 2 pi
    return a, b, g, d


def exp(psi: torch.Tensor) -> torch.Tensor:
    """exp([psi]x) (..., 3, 3) by Rodrigues' formula, from psi (..., 3)."""
    a, b, _, _ = _ratios(psi)
    k = hat(psi)
    eye = torch.eye(3, dtype=psi.dtype, device=psi.device)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def right_jacobian(psi: torch.Tensor) -> torch.Tensor:
    """J_r(psi) (..., 3, 3): exp(psi + delta) = exp(psi) exp(J_r(psi) delta) to first order."""
    _, b, g, _ = _ratios(psi)
    k = hat(psi)
    eye = torch.eye(3, dtype=psi.dtype, device=psi.device)
    return eye - b[..., None, None] * k + g[..., None, None] * (k @ k)


def right_jacobian_inv_apply(psi: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """J_r(psi)^-1 w (..., 3): the rate psi' of R = R0 exp(psi) turning at the body rate w (R' = R [w]x).

    Why apply rather than build the matrix: for w parallel to psi (a rod in its plane) the cross products vanish
    exactly, so psi' = w to the last bit and the planar angle's equation comes out unchanged.
    """
    _, _, _, d = _ratios(psi)
    pw = cross(psi, w)
    return w + 0.5 * pw + d[..., None] * cross(psi, pw)


def right_jacobian_inv(psi: torch.Tensor) -> torch.Tensor:
    """J_r(psi)^-1 (..., 3, 3)."""
    _, _, _, d = _ratios(psi)
    k = hat(psi)
    eye = torch.eye(3, dtype=psi.dtype, device=psi.device)
    return eye + 0.5 * k + d[..., None, None] * (k @ k)


def log(r: torch.Tensor) -> torch.Tensor:
    """psi (..., 3) with exp([psi]x) = r, for rotations r (..., 3, 3) within pi of the identity.

    Used only on relative rotations that Newton drives to the identity (the shooting's frame continuity), so
    the branch at pi is never approached near an answer.
    """
    v = torch.stack((r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]), -1)
    sin = 0.5 * v.norm(dim=-1)
    cos = 0.5 * (r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1)
    t = torch.atan2(sin, cos)
    small = (sin < _SMALL) & (cos > 0)
    safe = torch.where(small, torch.ones_like(sin), sin)
    ratio = torch.where(small, 0.5 + t * t / 12 + 7 * t**4 / 720, t / (2 * safe))
    return ratio[..., None] * v


def angle(r: torch.Tensor) -> torch.Tensor:
    """Rotation angle in [0, pi] (...,) of rotations r (..., 3, 3)."""
    v = torch.stack((r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]), -1)
    return torch.atan2(0.5 * v.norm(dim=-1), 0.5 * (r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1))


def right_jacobian_inv_apply_grad(psi: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """d (J_r(psi)^-1 w) / d psi (..., 3, 3) at fixed w.

    With J_r^-1 w = w + psi x w / 2 + d(t) psi x (psi x w) and psi x (psi x w) = psi (psi . w) - w t^2:
    -[w]x / 2 + d'(t)/t (psi x (psi x w)) psi^T + d(t) ((psi . w) I + psi w^T - 2 w psi^T).
    """
    t2 = (psi * psi).sum(-1)
    small = t2 < _SMALL**2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = t2s.sqrt()
    half = t / 2
    cot, csc2 = torch.cos(half) / torch.sin(half), 1 / torch.sin(half) ** 2
    d = torch.where(small, 1 / 12 + t2 / 720 + t2 * t2 / 30240, 1 / t2s - cot / (2 * t))
    e = torch.where(small, 1 / 360 + t2 / 7560 + t2 * t2 / 201600,
                    (-2 / (t2s * t) + (t * csc2 + 2 * cot) / (4 * t2s)) / t)
    pw = cross(psi, w)
    ppw = cross(psi, pw)
    eye = torch.eye(3, dtype=psi.dtype, device=psi.device)
    outer = lambda a, b: a[..., :, None] * b[..., None, :]  # noqa: E731
    dot = (psi * w).sum(-1)
    return (-0.5 * hat(w) + e[..., None, None] * outer(ppw, psi)
            + d[..., None, None] * (dot[..., None, None] * eye + outer(psi, w) - 2 * outer(w, psi)))


def kinematics(psi: torch.Tensor):
    """Everything the spatial model's right-hand side needs of psi (..., 3), from one evaluation of the ratios:
    [psi]x, exp([psi]x), J_r, J_r^-1 (..., 3, 3) and the scalars d, d'/t (...,) of `right_jacobian_inv_apply_grad`.

    Why fused: the right-hand side runs four times per RK4 step on small batches, where each torch call's
    overhead, not its arithmetic, is the cost.
    """
    t2 = (psi * psi).sum(-1)
    small = t2 < _SMALL**2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = t2s.sqrt()
    sh, ch = torch.sin(t / 2), torch.cos(t / 2)
    ratio = sh / t  # sin(t/2)/t: sin t / t = 2 ratio ch, (1 - cos t)/t^2 = 2 ratio^2
    cot = ch / sh
    a = torch.where(small, 1 - t2 / 6, 2 * ratio * ch)
    b = torch.where(small, 0.5 - t2 / 24, 2 * ratio * ratio)
    g = torch.where(small, 1 / 6 - t2 / 120, (1 - a) / t2s)
    d = torch.where(small, 1 / 12 + t2 / 720, 1 / t2s - cot / (2 * t))
    e = torch.where(small, 1 / 360 + t2 / 7560, (-2 / (t2s * t) + (t / (sh * sh) + 2 * cot) / (4 * t2s)) / t)
    k = hat(psi)
    k2 = k @ k
    eye = torch.eye(3, dtype=psi.dtype, device=psi.device)
    col = lambda v: v[..., None, None]  # noqa: E731
    return (k, eye + col(a) * k + col(b) * k2, eye - col(b) * k + col(g) * k2, eye + 0.5 * k + col(d) * k2, d, e)
