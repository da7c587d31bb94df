"""The direct statics inverse of a rod in space: the rest Darboux vector u0 that makes a given centreline an
equilibrium under dead loads (docs/physics.md §8, "Rods in space: the independent reference and the direct
inverse").

For dead loads the internal force and moment along a *given* centreline r(s) follow from statics alone:
    n(s) = F + (S - s) w g,   m(s) = (r(S) - r(s)) x F + w int_s^S (r(t) - r(s)) x g dt,
with F the tip force (a follower tension along the target's tip tangent added). A material frame on the curve
(d1, d2, d3 = r') gives its Darboux vector u = R^T omega, and the constitutive law inverted gives
    u0 = u - eta K^-1 R^T m,   K = diag(1, b2, twist_ratio).
The frame is the rotation-minimising (parallel-transport) frame started from the clamp's d1: omega = d3 x d3'
has no twist, so u = (-d3'.d2, d3'.d1, 0). For b2 = 1 any other frame on the same curve only rewrites u0 (the
natural centreline is the same); for b2 != 1 the frame is part of the design and this is the choice made.

How the target is given (`direct_u0_space`):
- positions at N uniform nodes over [0, S] (B, N, 3): r' and r'' at the nodes and at the Gauss points come from
  the polynomial of degree `order` (even; 8 by default) through the order + 1 nearest nodes, applied as fixed
  stencils (one 1-D convolution in the interior; the windows at the two ends are clipped to the nodes). This is
  the version for measured data: the nodes must lie at arc length, and be smooth, since r'' amplifies noise
  by 1/h^2.
- a smooth callable s (M,) -> (r, r', r''), each (B, M, 3), with n_nodes: the clean version, exact up to the
  quadrature (a curve from a forward solve gives r' = d3 and r'' = omega x d3 from its states).
Between nodes the transport R' = [omega]x R is stepped by the fourth-order Magnus method with the two Gauss
points of each interval, and int r dt by the corrected trapezoid rule h/2 (r_j + r_j+1) + h^2/12 (r'_j - r'_j+1),
so both are O(h^4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

GAUSS = (0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0)  # two-point Gauss-Legendre on [0, 1]


@dataclass
class SpaceInverse:
    """The direct inverse of B centrelines on N uniform nodes s (N,) over [0, S].

    u0, u (B, N, 3): the rest and the deformed Darboux vectors on the material frame (kappa1, kappa2, tau);
    frame (B, N, 3, 3): rows d1, d2, d3 at every node (frame[:, 0] is the clamp frame a forward solve of u0
    starts from); n, m (B, N, 3): the internal force and moment in the lab frame.
    """

    s: torch.Tensor
    u0: torch.Tensor
    u: torch.Tensor
    frame: torch.Tensor
    n: torch.Tensor
    m: torch.Tensor


def _fornberg(z: np.ndarray, x: np.ndarray, order: int) -> np.ndarray:
    """Weights (M, P, order + 1) of the derivatives 0..order at z (M,) of the polynomial through the values at
    stencils x (M, P) (Fornberg 1988, vectorised over the M stations)."""
    m, p = x.shape
    c = np.zeros((m, p, order + 1))
    c[:, 0, 0] = 1.0
    c1, c4 = np.ones(m), x[:, 0] - z
    for i in range(1, p):
        mn, c2, c5, c4 = min(i, order), np.ones(m), c4, x[:, i] - z
        for j in range(i):
            c3 = x[:, i] - x[:, j]
            c2 = c2 * c3
            if j == i - 1:
                for k in range(mn, 0, -1):
                    c[:, i, k] = c1 * (k * c[:, i - 1, k - 1] - c5 * c[:, i - 1, k]) / c2
                c[:, i, 0] = -c1 * c5 * c[:, i - 1, 0] / c2
            for k in range(mn, 0, -1):
                c[:, j, k] = (c4 * c[:, j, k] - k * c[:, j, k - 1]) / c3
            c[:, j, 0] = c4 * c[:, j, 0] / c3
        c1 = c2
    return c


# the stations a node target is differentiated at: (offset in the interval, derivative)
CHUNK = 1024  # strands per pass (benchmarks/bench_spatial.py: 10 000 in one pass is slower)
KINDS = ((0.0, 1), (0.0, 2), (GAUSS[0], 1), (GAUSS[0], 2), (GAUSS[1], 1), (GAUSS[1], 2))


@lru_cache(maxsize=32)
def _stencils(n: int, half: int) -> tuple:
    """The weights of every kind in `KINDS` on n nodes, each station j + offset (in node spacings; j = 0..n-1
    at the nodes, 0..n-2 in the intervals) taking the polynomial through the window of 2 half + 1 nodes that
    starts at clip(j - half, 0, n - 2 half - 1): the interior stations' common weights (K, W), and the clipped
    ones' at the left (K, half, W) and right ends (a list of (count, W) per kind)."""
    width = 2 * half + 1
    interior, left, right = [], [], []
    for offset, k in KINDS:
        count = n if offset == 0.0 else n - 1
        start = np.clip(np.arange(count) - half, 0, n - width)
        w = _fornberg(np.arange(count) + offset, (start[:, None] + np.arange(width)).astype(np.float64), 2)[..., k]
        interior.append(w[half])
        left.append(w[:half])
        right.append(w[n - half:])
    return np.stack(interior), np.stack(left), right


def node_curve(positions: torch.Tensor, length: float, order: int = 8) -> tuple[list, list]:
    """The plain-node target's stations: positions (B, N, 3) at N uniform nodes over [0, length] -> [r, r', r'']
    at the nodes and, for each Gauss point, [None, r', r''] at it in every interval, each component first
    (3, B, N) and (3, B, N - 1), from local polynomials of degree `order` (even; fewer nodes: N - 1 or N - 2)
    (module note).

    Why one convolution: in the interior every kind's weights are the same at every station, so all six
    (r' and r'' at the nodes and at the two Gauss points) are one pass over the nodes; only the `half`
    stations at either end, whose windows are clipped, take their own weights."""
    b, n, _ = positions.shape
    h = length / (n - 1)
    half = min(order // 2, (n - 1) // 2)
    width = 2 * half + 1
    x = positions.permute(2, 0, 1).reshape(3 * b, n)
    interior, left, right = _stencils(n, half)
    per_h = np.array([h**-k for _, k in KINDS])  # the weights of d^k/ds^k, in the nodes' spacing h
    dev = {"dtype": x.dtype, "device": x.device}
    mid = torch.nn.functional.conv1d(x[:, None, :], torch.as_tensor((per_h[:, None] * interior)[:, None, :], **dev))
    ends = torch.einsum("cw,kjw->kcj", x[:, :width], torch.as_tensor(per_h[:, None, None] * left, **dev))
    out = []
    for i, (offset, _) in enumerate(KINDS):  # (3B, K, L) in the interior, the clipped windows at the ends
        values = torch.empty(3 * b, n if offset == 0.0 else n - 1, **dev)
        values[:, :half] = ends[i]
        values[:, half:n - half] = mid[:, i]
        torch.matmul(x[:, n - width:], torch.as_tensor(per_h[i] * right[i].T, **dev), out=values[:, n - half:])
        out.append(values.view(3, b, -1))
    return [positions.permute(2, 0, 1), out[0], out[1]], [[None, out[2], out[3]], [None, out[4], out[5]]]


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a . b of component-first vectors (3, ...) -> (...)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a x b of component-first vectors (3, ...): written out, since the batch is large and the 3 is small."""
    return torch.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _check(name: str, value, low: float = 0.0, strict: bool = True) -> float:
    ok = isinstance(value, (int, float)) and math.isfinite(value) and (value > low if strict else value >= low)
    if not ok:
        raise ValueError(f"{name} must be a finite number {'>' if strict else '>='} {low}, got {value!r}")
    return float(value)


def _vector(name: str, value, dev: dict) -> torch.Tensor:
    v = torch.as_tensor(value, **dev)
    if v.shape != (3,) or not bool(torch.isfinite(v).all()):
        raise ValueError(f"{name} must be a finite vector of shape (3,), got {value!r}")
    return v


def _clamp_frames(clamp_frame, batch: int, dev: dict) -> torch.Tensor | None:
    """The clamp frames (B, 3, 3) (rows d1, d2, d3) from one (3, 3) or B of them, checked orthonormal and
    right-handed; None stays None."""
    if clamp_frame is None:
        return None
    f = torch.as_tensor(clamp_frame, **dev)
    if f.shape[-2:] != (3, 3) or f.ndim not in (2, 3) or not bool(torch.isfinite(f).all()):
        raise ValueError(f"clamp_frame must be a finite (3, 3) or (B, 3, 3) array, got shape {tuple(f.shape)}")
    if f.ndim == 3 and f.shape[0] != batch:
        raise ValueError(f"clamp_frame must hold one frame or B = {batch}, got {f.shape[0]}")
    eye = torch.eye(3, **dev)
    err = float((f @ f.transpose(-1, -2) - eye).abs().amax())
    det = torch.linalg.det(f)
    if err > 1e-10 or bool((det < 0).any()):
        raise ValueError(f"clamp_frame must be orthonormal and right-handed (rows d1, d2, d3), got "
                         f"|F F^T - I| = {err:.1e}, det = {det.reshape(-1)[:4].tolist()}")
    return f.expand(batch, 3, 3)


def _clamp_d1(frames: torch.Tensor | None, t0: torch.Tensor) -> torch.Tensor:
    """d1 (3, B) at s = 0: the clamp frames' (B, 3, 3) d1 projected normal to the target's first tangent
    t0 (3, B); without frames, the lab axis least aligned with t0, projected (for a clamp in the x-y plane that
    is ez, the plane's default frame)."""
    if frames is None:
        d1 = torch.nn.functional.one_hot(t0.abs().argmin(dim=0), 3).to(t0.dtype).T
    else:
        d1 = frames[:, 0, :].T
    d1 = d1 - _dot(d1, t0) * t0
    norm = torch.sqrt(_dot(d1, d1))
    if float(norm.min()) < 1e-6:
        raise ValueError("clamp_frame's d1 is (nearly) along the target's first tangent; it must be normal to it")
    return d1 / norm


def _tangents(r1: torch.Tensor, r2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The unit tangent d3 and omega = d3 x d3' (the transport's angular velocity) from r', r'' (3, ...):
    d3 x (r'' - (r''.d3) d3) / |r'| = r' x r'' / |r'|^2."""
    speed2 = _dot(r1, r1)
    if float(speed2.min()) <= 0.0:
        raise ValueError("the target has a zero tangent r'(s) somewhere (repeated nodes?)")
    return r1 / torch.sqrt(speed2), _cross(r1, r2) / speed2


def _rotations(omega: torch.Tensor) -> torch.Tensor:
    """exp([omega]x) for omega (3, B, M), by Rodrigues' formula E = (1 - b |w|^2) I + b w w^T + a [w]x with
    a = sin|w|/|w|, b = (1 - cos|w|)/|w|^2 (series where |w| is small): (M, 3, 3, B), one step's matrix
    contiguous, for the transport loop."""
    theta2 = _dot(omega, omega)
    small = theta2 < 1e-8
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / (theta * theta))
    e = (b * omega)[:, None] * omega[None]  # b w w^T, then cos|w| on the diagonal (1 - b |w|^2) and a [w]x
    cos = 1.0 - b * theta2
    aw = a * omega
    for i in range(3):
        e[i, i] += cos
    e[0, 1] -= aw[2]
    e[1, 0] += aw[2]
    e[0, 2] += aw[1]
    e[2, 0] -= aw[1]
    e[1, 2] -= aw[0]
    e[2, 1] += aw[0]
    return e.permute(3, 0, 1, 2).contiguous()


def direct_u0_space(target, eta: float, length: float = 1.0, *, n_nodes: int | None = None, b2: float = 1.0,
                    twist_ratio: float = 2.0 / 3.0, gravity=(0.0, -1.0, 0.0), tip=(0.0, 0.0, 0.0),
                    follower: float = 0.0, clamp_frame=None, order: int = 8) -> SpaceInverse:
    """The direct inverse in space (module note; docs/physics.md §8): u0 (B, N, 3) that holds a centreline.

    target: positions (B, N, 3) float at N >= 4 uniform nodes over [0, length] (the clamp at node 0), or a
    smooth callable s (M,) -> (r, r', r'') each (B, M, 3), with n_nodes (s comes as float64 on the CPU, and the
    results take the dtype and device of what it returns). eta: the material group rho*A*g/B1;
    b2 = B2/B1, twist_ratio = C/B1; gravity (3,): the distributed dead load w g; tip (3,): a dead tip force;
    follower: a tension along the target's tip tangent; clamp_frame: the clamp's frame (rows d1, d2, d3), whose
    d1 starts the rotation-minimising frame (None: see `_clamp_d1`). order: the local polynomials' degree for
    node positions. Everything is batched over B and stays on the target's device and dtype.
    """
    eta, length, b2 = _check("eta", eta, strict=False), _check("length", length), _check("b2", b2)
    twist_ratio, follower = _check("twist_ratio", twist_ratio), _check("follower", follower, -math.inf)
    if not (isinstance(order, int) and order >= 2 and order % 2 == 0):
        raise ValueError(f"order must be an even integer >= 2 (a centred stencil), got {order!r}")
    callable_target = callable(target) and not isinstance(target, torch.Tensor)
    if callable_target:
        if not (isinstance(n_nodes, int) and n_nodes >= 4):
            raise ValueError(f"n_nodes must be an integer >= 4 with a callable target, got {n_nodes!r}")
        n, h = n_nodes, length / (n_nodes - 1)
        s = torch.linspace(0.0, length, n, dtype=torch.float64)
        values = [torch.as_tensor(v).permute(2, 0, 1) for v in target(torch.cat([s] + [s[:-1] + c * h
                                                                                   for c in GAUSS]))]
        if not all(bool(torch.isfinite(v).all()) for v in values):
            raise ValueError("the target callable returned non-finite values (NaN or inf)")
    else:
        positions = torch.as_tensor(target)
        if positions.ndim != 3 or positions.shape[-1] != 3 or positions.shape[1] < 4:
            raise ValueError(f"target positions must have shape (B, N, 3) with N >= 4 nodes, got "
                             f"{tuple(positions.shape)}")
        if not positions.is_floating_point() or not bool(torch.isfinite(positions).all()):
            raise ValueError("target positions must be finite floats (no NaN or inf)")
        if n_nodes is not None and n_nodes != positions.shape[1]:
            raise ValueError(f"n_nodes must be None or the targets' N = {positions.shape[1]}, got {n_nodes!r}")
        n, h = positions.shape[1], length / (positions.shape[1] - 1)
    dev = {"dtype": (values[0] if callable_target else positions).dtype,
           "device": (values[0] if callable_target else positions).device}
    s = torch.linspace(0.0, length, n, **dev)
    g, f_tip = _vector("gravity", gravity, dev), _vector("tip", tip, dev)
    batch = values[0].shape[1] if callable_target else positions.shape[0]
    frames = _clamp_frames(clamp_frame, batch, dev)
    # the results live component first, as they are computed, and are handed out as (B, N, 3) views
    buffers = {k: torch.empty((3, 3, batch, n) if k == "frame" else (3, batch, n), **dev)
               for k in ("u0", "u", "frame", "n", "m")}
    for lo in range(0, batch, CHUNK):  # chunks of strands keep the temporaries in cache
        rows = slice(lo, lo + CHUNK)
        if callable_target:  # the stations are the nodes, then each Gauss point of every interval
            nodes = [v[:, rows, :n] for v in values]
            gauss = [[None] + [v[:, rows, n + i * (n - 1):n + (i + 1) * (n - 1)] for v in values[1:]] for i in (0, 1)]
        else:
            nodes, gauss = node_curve(positions[rows], length, order)
        _invert(buffers, rows, s, h, nodes, gauss, eta, (1.0, b2, twist_ratio), g, f_tip, follower,
                None if frames is None else frames[rows])
    return SpaceInverse(s=s, frame=buffers.pop("frame").permute(2, 3, 0, 1),
                        **{k: v.permute(1, 2, 0) for k, v in buffers.items()})


def _invert(out: dict, rows: slice, s, h, nodes, gauss, eta, stiff, g, f_tip, follower, frames) -> None:
    """`direct_u0_space` on the stations of the strands `rows`, written into the buffers `out` (component first,
    (3, B, N); the frame (3 rows, 3, B, N)) at those rows: nodes [r, r', r'']
    (3, b, N) each, gauss two lists [_, r', r''] (3, b, N - 1); stiff = (1, b2, twist_ratio); frames the clamp
    frames (b, 3, 3) or None."""
    r, r1, r2 = nodes
    t, omega = _tangents(r1, r2)
    omega_a, omega_b = (_tangents(gp[1], gp[2])[1] for gp in gauss)
    # fourth-order Magnus: Omega = h/2 (A1 + A2) - sqrt(3)/12 h^2 [A1, A2], and [A1, A2] = (a1 x a2)^
    step = 0.5 * h * (omega_a + omega_b) - math.sqrt(3.0) / 12.0 * h * h * _cross(omega_a, omega_b)
    turns = _rotations(step)  # (N - 1, 3, 3, b)
    d1 = torch.empty_like(t.permute(2, 0, 1))  # (N, 3, b), one node's vectors contiguous
    d1[0] = _clamp_d1(frames, t[:, :, 0])
    for j, turn in enumerate(turns):  # the one sequential part: N - 1 matrix-vector products over the batch
        torch.sum(turn * d1[j][None], 1, out=d1[j + 1])
    d1 = d1.permute(1, 2, 0).contiguous()  # (3, b, N), as everything else
    # the transported d1 is normal to the transported d3, which is the target's tangent to O(h^4): put it
    # back normal to the target's own tangent, so that the frame and the curve are one
    d1 = d1 - _dot(d1, t) * t
    d1 = d1 / torch.sqrt(_dot(d1, d1))
    d2 = _cross(t, d1)
    force = f_tip[:, None] + follower * t[:, :, -1]  # (3, b)
    lever_len = s[-1] - s  # (N,)
    n = force[:, :, None] + lever_len * g[:, None, None]
    # int r over each interval to O(h^5), from the nodes (the corrected trapezoid rule of Euler-Maclaurin)
    pieces = 0.5 * h * (r[:, :, 1:] + r[:, :, :-1]) + h * h / 12.0 * (r1[:, :, :-1] - r1[:, :, 1:])
    tail = torch.cat([pieces.flip(2).cumsum(2).flip(2), torch.zeros_like(pieces[:, :, :1])], 2)  # int_s^S r
    m = _cross(r[:, :, -1:] - r, force[:, :, None].expand_as(r)) + _cross(tail - lever_len * r,
                                                                         g[:, None, None].expand_as(r))
    frame = out["frame"][:, :, rows]
    frame[0], frame[1], frame[2] = d1, d2, t
    # u = R^T omega: omega = d3 x d3' is normal to d3, so the frame's twist u3 is zero exactly
    u, u0 = out["u"][:, rows], out["u0"][:, rows]
    u[0], u[1], u[2] = _dot(omega, d1), _dot(omega, d2), 0.0
    u0[0] = u[0] - eta / stiff[0] * _dot(m, d1)
    u0[1] = u[1] - eta / stiff[1] * _dot(m, d2)
    u0[2] = -eta / stiff[2] * _dot(m, t)
    out["n"][:, rows], out["m"][:, rows] = n, m
