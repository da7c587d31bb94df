"""A spatial rod's centre line between the solver's nodes, and the feet of points on it (docs/physics.md §9).

Between nodes the curve is the cubic through the four nearest node positions (Lagrange, the window clipped at
the two ends): fourth order like the RK4 solve, and linear in the node positions, so the curve's derivative in
the design is the same stencil applied to the nodes' sensitivities (`rodnet.spatial_tangents`) or, in reverse,
to their cotangents (`rodnet.spatial_positions`). The planar rod keeps its Hermite curve (`rodnet.curve`).
"""

from __future__ import annotations

import torch

from .curve import hermite_basis


def stencil(s: torch.Tensor, h: float, n_nodes: int):
    """The four nodes (B, n, 4) of each query s (B, n) and the cubic's weights for the value, the first and
    the second derivative in s, each (B, n, 4)."""
    u_all = s / h
    j = torch.floor(u_all).long().clamp(1, n_nodes - 3) - 1  # the window j .. j + 3 around the interval
    t = u_all - j  # in [0, 3]: the nodes sit at t = 0, 1, 2, 3
    nodes = j[..., None] + torch.arange(4, device=s.device)
    d = [t - k for k in range(4)]
    den = (-6.0, 2.0, -2.0, 6.0)  # prod_{k != i} (i - k)
    w, dw, d2w = [], [], []
    for i in range(4):
        a, b, c = (d[k] for k in range(4) if k != i)
        w.append(a * b * c / den[i])
        dw.append((a * b + b * c + a * c) / (den[i] * h))
        d2w.append(2.0 * (a + b + c) / (den[i] * h * h))
    return nodes, torch.stack(w, -1), torch.stack(dw, -1), torch.stack(d2w, -1)


def gather(values: torch.Tensor, nodes: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """sum_k weights[..., k] values[nodes[..., k]]: values (B, N, *tail), nodes and weights (B, n, 4) ->
    (B, n, *tail)."""
    b, n = nodes.shape[:2]
    tail = values.shape[2:]
    flat = values.reshape(b, values.shape[1], -1)
    picked = torch.gather(flat, 1, nodes.reshape(b, -1, 1).expand(-1, -1, flat.shape[-1]))
    picked = picked.view(b, n, 4, -1)
    return (weights[..., None] * picked).sum(2).reshape(b, n, *tail)


def space_curve(positions: torch.Tensor, s: torch.Tensor, h: float) -> torch.Tensor:
    """Positions (B, n, 3) at s (B, n) of the curves through node positions (B, N, 3) spaced h apart."""
    nodes, w, _, _ = stencil(s, h, positions.shape[1])
    return gather(positions, nodes, w)


def hermite_space(positions: torch.Tensor, tangents: torch.Tensor, s: torch.Tensor, h: float) -> torch.Tensor:
    """Positions (B, n, 3) at s (B, n) of the cubic Hermite curves through the node positions (B, N, 3) with the
    node tangents d3 (B, N, 3): the written dense curve (`rodnet.user_design.dense_curve`), with about a
    sixteenth of the stencil's error between nodes where the rod bends sharply (h^4 / 384 against h^4 / 24
    times the fourth derivative)."""
    j, h00, h10, h01, h11 = hermite_basis(s, h, positions.shape[1])

    def at(v, idx):
        return torch.gather(v, 1, idx[..., None].expand(-1, -1, 3))

    return (h00[..., None] * at(positions, j) + h01[..., None] * at(positions, j + 1)
            + h * (h10[..., None] * at(tangents, j) + h11[..., None] * at(tangents, j + 1)))


def curve_tangent(positions: torch.Tensor, s: torch.Tensor, h: float) -> torch.Tensor:
    """The unit tangents (B, n, 3) of the interpolating curve at s (B, n)."""
    nodes, _, dw, _ = stencil(s, h, positions.shape[1])
    t = gather(positions, nodes, dw)
    return t / t.norm(dim=-1, keepdim=True).clamp(min=1e-300)


def project_feet(positions: torch.Tensor, points: torch.Tensor, s: torch.Tensor, h: float,
                 steps: int = 4) -> torch.Tensor:
    """Arc lengths (B, n) of the feet of points (B, n, 3) on the curves through positions (B, N, 3), by Newton
    steps from stations s (B, n) on the stationarity of |p - r(s)|^2: s += r'.(p - r) / (|r'|^2 - r''.(p - r)),
    a gradient step where that curvature term is not clearly positive. Local steps keep every point on its own
    stretch of a curve that comes back near itself, as in the plane (`rodnet.gradients.project_feet`); the
    stations stay in [0, S]. No gradient flows through the feet (at a foot d|p - r|/ds = 0)."""
    length = h * (positions.shape[1] - 1)
    with torch.no_grad():
        s = s.clamp(0.0, length).clone()
        for _ in range(steps):
            nodes, w, dw, d2w = stencil(s, h, positions.shape[1])
            r = points - gather(positions, nodes, w)
            t, k = gather(positions, nodes, dw), gather(positions, nodes, d2w)
            num = (t * r).sum(-1)
            tt = t.square().sum(-1)
            den = tt - (k * r).sum(-1)
            ok = den > 0.3 * tt
            s = (s + num / torch.where(ok, den, tt)).clamp(0.0, length)
    return s


def nearest_nodes(positions: torch.Tensor, points: torch.Tensor, chunk: int = 64) -> torch.Tensor:
    """(B, n) the index of each point's nearest node, computed in chunks of rods (the distance table is
    B n N)."""
    out = []
    for lo in range(0, positions.shape[0], chunk):
        out.append(torch.cdist(points[lo:lo + chunk], positions[lo:lo + chunk]).argmin(-1))
    return torch.cat(out)


def clean_distance(positions: torch.Tensor, clean: torch.Tensor, mask: torch.Tensor, h: float) -> torch.Tensor:
    """(B,) mean distance from clean points (B, n, 3) (mask (B, n): real points) to each rod's curve, every
    point at its foot on the curve from its nearest node (the spatial twin of
    `rodnet.inverse.result.clean_distance`)."""
    start = nearest_nodes(positions, clean).to(clean.dtype) * h
    feet = project_feet(positions, clean, start, h, steps=6)
    dist = (space_curve(positions, feet, h) - clean).norm(dim=-1)
    return (dist * mask).sum(1) / mask.sum(1)


__all__ = ["clean_distance", "curve_tangent", "gather", "hermite_space", "nearest_nodes", "project_feet", "space_curve",
           "stencil"]
