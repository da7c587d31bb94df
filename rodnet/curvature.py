"""Natural curvature kappa0(s) as the solver sees it: values on a uniform grid, or a callable of s."""

from __future__ import annotations

from collections.abc import Callable

import torch


def lagrange_weights(u: torch.Tensor, p: int) -> torch.Tensor:
    """Weights of the p-point Lagrange interpolant on nodes 0..p-1 at local positions u.

    u: any shape; returns shape u.shape + (p,).
    """
    weights = []
    for j in range(p):
        w = torch.ones_like(u)
        for m in range(p):
            if m != j:
                w = w * (u - m) / (j - m)
        weights.append(w)
    return torch.stack(weights, dim=-1)


class GridCurvature:
    """kappa0 given on N uniform nodes over [0, S], shape (B, N).

    Between nodes it is read off the local cubic through the four nearest nodes (one-sided at the ends).
    Why cubic: RK4 samples kappa0 inside each step, and linear interpolation would cap the whole solve at
    second order. The interpolant is linear in the nodal values, which the adjoint relies on.
    """

    def __init__(self, values: torch.Tensor, length: float):
        if values.ndim != 2:
            raise ValueError(f"kappa0 must have shape (B, N), got {tuple(values.shape)}")
        if values.shape[1] < 2:
            raise ValueError(f"kappa0 grid needs at least 2 nodes, got N={values.shape[1]}")
        if not torch.isfinite(values).all():
            raise ValueError("kappa0 contains non-finite values (NaN or inf)")
        self.values = values
        self.length = float(length)
        self.n = values.shape[1]
        self.h = self.length / (self.n - 1)
        self.p = min(4, self.n)

    @property
    def batch_size(self) -> int:
        return self.values.shape[0]

    def stencil(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Node indices (M, p) and weights (M, p) that give kappa0 at positions s of shape (M,)."""
        x = s.clamp(0.0, self.length) / self.h
        j = torch.floor(x).long().clamp(0, self.n - 2)
        base = (j - 1).clamp(0, self.n - self.p)
        idx = base[:, None] + torch.arange(self.p, device=s.device)
        return idx, lagrange_weights(x - base.to(x.dtype), self.p)

    def __call__(self, s: torch.Tensor) -> torch.Tensor:
        """kappa0 at positions s of shape (M,); returns (B, M)."""
        idx, w = self.stencil(s)
        return (self.values[:, idx] * w).sum(-1)


class CallableCurvature:
    """kappa0 as a callable of s. It gets s of shape (M,) and returns (M,) or (B, M)."""

    def __init__(self, fn: Callable[[torch.Tensor], torch.Tensor], length: float, nodes: torch.Tensor):
        self.fn = fn
        self.length = float(length)
        sample = self(nodes)
        if not torch.isfinite(sample).all():
            raise ValueError("kappa0 callable returned non-finite values (NaN or inf) on the grid")
        self._batch = sample.shape[0]

    @property
    def batch_size(self) -> int:
        return self._batch

    def __call__(self, s: torch.Tensor) -> torch.Tensor:
        out = torch.as_tensor(self.fn(s.clamp(0.0, self.length)), dtype=s.dtype, device=s.device)
        if out.ndim == 0:
            out = out.expand(s.shape)
        return out if out.ndim == 2 else out.reshape(1, -1).expand(1, s.shape[0])


class DarbouxCurvature:
    """The rest Darboux vector u0 = (kappa1, kappa2, tau) of a spatial rod, shape (B, M, 3) at positions s (M,).

    From a grid tensor (B, N, 3) (each component read off `GridCurvature`'s cubic), a callable of s returning
    (M, 3) or (B, M, 3), or a planar curvature (a `GridCurvature` / `CallableCurvature`), which is (kappa0, 0, 0)
    (docs/physics.md "Rods in space: the model": the plane's kappa0 is kappa1).
    """

    def __init__(self, source, length: float, nodes: torch.Tensor | None = None):
        self.length = float(length)
        self.planar = None
        self.fn = None
        if isinstance(source, (GridCurvature, CallableCurvature)):
            self.planar = source
            self._batch = source.batch_size
            self.values = getattr(source, "values", None)
        elif isinstance(source, torch.Tensor):
            if source.ndim != 3 or source.shape[-1] != 3:
                raise ValueError(f"a spatial rest curvature must have shape (B, N, 3), got {tuple(source.shape)}")
            b, n, _ = source.shape
            self.grid = GridCurvature(source.permute(0, 2, 1).reshape(b * 3, n), length)
            self.values = source
            self._batch = b
        else:
            self.fn = source
            sample = self(nodes)
            if not torch.isfinite(sample).all():
                raise ValueError("the rest curvature callable returned non-finite values (NaN or inf) on the grid")
            self._batch = sample.shape[0]
            self.values = None

    @property
    def batch_size(self) -> int:
        return self._batch

    def stencil(self, s: torch.Tensor):
        return (self.planar or self.grid).stencil(s)

    def __call__(self, s: torch.Tensor) -> torch.Tensor:
        if self.planar is not None:
            k1 = self.planar(s)
            zero = torch.zeros_like(k1)
            return torch.stack((k1, zero, zero), -1)
        if self.fn is None:
            out = self.grid(s)
            return out.view(-1, 3, s.shape[0]).permute(0, 2, 1)
        out = torch.as_tensor(self.fn(s.clamp(0.0, self.length)), dtype=s.dtype, device=s.device)
        if out.shape[-2:] != (s.shape[0], 3) or out.ndim not in (2, 3):
            raise ValueError(f"a spatial rest curvature callable must return (M, 3) or (B, M, 3) for M = {s.shape[0]} "
                             f"positions, got {tuple(out.shape)}")
        return out if out.ndim == 3 else out[None]


def is_spatial_rest(values: torch.Tensor) -> bool:
    """True when a (.., 3) rest Darboux vector has kappa2 or tau non-zero somewhere (the rod leaves its plane)."""
    return bool((values[..., 1:] != 0).any())
