"""Curve geometry shared by the target generators and the fits: arc length and tangent quadrature.

A curve is a tangent field t(s) on [0, S], in the plane or in space; its points are
Gamma(s) = Gamma(0) + int_0^s t (`positions_from_tangent`). A plane curve is a tangent angle theta(s),
t = (cos, sin)(theta) (`positions_from_theta`). The integrals use composite Gauss-Legendre on panels no longer
than S / `panels`, split at every requested station, so they are accurate to ~1e-14 for a smooth tangent however
coarse the stations are.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

GAUSS_ORDER = 12
DEFAULT_PANELS = 256


class Quadrature:
    """Composite Gauss-Legendre rule on [0, max(stations)] with a break at every station.

    Args:
        stations: (m,) sorted, non-negative positions at which cumulative integrals are wanted.
        length: the curve length S; sets the longest panel S / panels.
        panels: number of panels over [0, S] before the stations are inserted.
        order: Gauss points per panel.

    Attributes:
        nodes: (Q,) quadrature nodes, weights: (Q,), panel_of_station: (m,) index of the last panel ending at
        each station (-1 for a station at 0).
    """

    def __init__(self, stations: np.ndarray, length: float, panels: int = DEFAULT_PANELS,
                 order: int = GAUSS_ORDER):
        stations = np.asarray(stations, dtype=np.float64)
        if stations.ndim != 1 or np.any(np.diff(stations) < 0) or (stations.size and stations[0] < 0):
            raise ValueError("stations must be a sorted 1-D array of positions >= 0")
        top = max(float(stations.max()) if stations.size else 0.0, 0.0)
        grid = np.linspace(0.0, length, panels + 1)
        breaks = np.unique(np.concatenate(([0.0], grid[grid < top], stations)))
        x, w = np.polynomial.legendre.leggauss(order)
        a, b = breaks[:-1, None], breaks[1:, None]
        self.nodes = (0.5 * (b - a) * x + 0.5 * (a + b)).ravel()
        self.weights = (0.5 * (b - a) * w).ravel()
        self.order = order
        self.n_panels = breaks.size - 1
        self.panel_of_station = np.searchsorted(breaks, stations) - 1

    def cumulative(self, values: np.ndarray) -> np.ndarray:
        """int_0^{station} f for values f at the nodes, shape (..., Q) -> (..., m)."""
        per_panel = (values * self.weights).reshape(*values.shape[:-1], self.n_panels, self.order).sum(-1)
        total = np.concatenate((np.zeros((*values.shape[:-1], 1)), np.cumsum(per_panel, axis=-1)), axis=-1)
        return total[..., self.panel_of_station + 1]


def positions_from_tangent(tangent: Callable[[np.ndarray], np.ndarray], s: np.ndarray, length: float,
                           origin=None) -> np.ndarray:
    """Points Gamma(s_i) = origin + int_0^{s_i} t of the curve with tangent field t(s), in the plane or in space.

    tangent: vectorised callable of s (Q,) -> (d, Q), d = 2 or 3 (a unit vector for an arc-length
    parametrisation; any field is integrated as given). s: (m,) stations in [0, S], any order.
    origin: (d,) the point at s = 0 (None: the origin). Returns (m, d).
    """
    s = np.asarray(s, dtype=np.float64)
    order = np.argsort(s, kind="stable")
    quad = Quadrature(s[order], length)
    field = np.asarray(tangent(quad.nodes), dtype=np.float64)
    if field.ndim != 2 or field.shape[0] not in (2, 3) or field.shape[1] != quad.nodes.size:
        raise ValueError(f"tangent must return shape (2, Q) or (3, Q) for Q = {quad.nodes.size} nodes, "
                         f"got {field.shape}")
    xy = quad.cumulative(field)
    out = np.empty((s.size, field.shape[0]))
    out[order] = xy.T + (np.zeros(field.shape[0]) if origin is None else np.asarray(origin, dtype=np.float64))
    return out


def positions_from_theta(theta: Callable[[np.ndarray], np.ndarray], s: np.ndarray, length: float,
                         origin=(0.0, 0.0)) -> np.ndarray:
    """Points Gamma(s_i) of the plane curve with tangent angle theta(s), clamped at `origin`.

    theta: vectorised callable of s (Q,) -> (Q,). s: (m,) stations in [0, S], any order. Returns (m, 2).
    """
    def tangent(nodes):
        th = theta(nodes)
        return np.stack((np.cos(th), np.sin(th)))

    return positions_from_tangent(tangent, s, length, origin=origin)


def chord_length(points: np.ndarray) -> np.ndarray:
    """Cumulative chord length of a polyline, (n, 2) or (n, 3) -> (n,), starting at 0."""
    points = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate(([0.0], np.cumsum(seg)))


def resample_uniform(points: np.ndarray, n_points: int) -> np.ndarray:
    """Resample a polyline (m, 2) at n_points equally spaced in chord length (linear between vertices)."""
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points!r}")
    s = chord_length(points)
    t = np.linspace(0.0, s[-1], n_points)
    return np.stack((np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])), axis=1)


def distance_to_polyline(points: np.ndarray, curve: np.ndarray, candidates: int = 8) -> np.ndarray:
    """Distance from each of `points` (n, 2) to the polyline `curve` (m, 2), (n,).

    Exact for the segments next to each point's `candidates` nearest vertices (a KD-tree finds them), which
    holds the nearest segment unless the polyline's segments are much longer than the point's distance.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    curve = np.asarray(curve, dtype=np.float64)
    k = min(candidates, len(curve))
    _, idx = cKDTree(curve).query(points, k=k)
    idx = idx.reshape(len(points), k)
    seg = np.concatenate((idx - 1, idx), axis=1).clip(0, len(curve) - 2)  # (n, 2k) segment indices
    a, b = curve[seg], curve[seg + 1]
    ab = b - a
    p = points[:, None, :]
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-300), 0.0, 1.0)
    d = p - (a + t[..., None] * ab)
    return np.sqrt((d**2).sum(-1)).min(-1)
