"""The user's frame: where a target's points were measured, and how the design's frame relates to it.

A design works in a frame of its own, with the clamp at the origin and, with units="unit", a rod of unit length
(docs/physics.md §5.5). Everything a run hands back (files, plots, metrics) is in the user's frame: the file's
coordinates times `scale`. A `Frame` maps between the two,

    internal = (user - origin) * factor,        user = internal / factor + origin,

origin the clamp in the user's frame (given, or estimated by the fit; (x, y) in the plane, (x, y, z) in space)
and factor 1 / L (units="unit", L the rod
length in the user's frame, given or estimated) or 1 (units="physical"). Lengths scale by 1 / factor on the way
out, curvatures by factor, eta (1 / length^3) by factor^3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Frame:
    """internal = (user - origin) * factor.

    origin: (2,) the clamp in the user's frame, (3,) for a rod in space (an all-zero origin serves either);
    factor: internal units per user unit; units, scale: how the
    user's frame was made from the file ("unit" | "physical", the file units' size); clamp_source: "given",
    "estimated" (by the fit) or "frame" (the target's own origin, for generated targets); points: (n, 2) the
    user's points exactly as measured (None when a later measurement changed them); unit: what the user's
    lengths are in, for labels and the log: "m" (generated targets, units="physical" or a scale to metres, an
    image with px_to_m), "file units" (a points file as given) or "px" (an image without px_to_m).
    """

    origin: tuple = (0.0, 0.0)
    factor: float = 1.0
    units: str = "physical"
    scale: float = 1.0
    clamp_source: str = "frame"
    points: np.ndarray | None = None
    unit: str = "m"

    @property
    def is_identity(self) -> bool:
        return self.factor == 1.0 and not any(self.origin)

    def _origin(self, xy: np.ndarray) -> np.ndarray:
        """The origin as an array for positions xy (..., d): its own components, or zeros of d components when
        it is all zero (the identity's origin serves the plane and space)."""
        o = np.asarray(self.origin, dtype=np.float64)
        if xy.ndim and xy.shape[-1] != o.shape[-1]:
            if o.any():
                raise ValueError(f"the frame's origin has {o.shape[-1]} components but the positions have "
                                 f"{xy.shape[-1]}")
            return np.zeros(xy.shape[-1])
        return o

    @property
    def dim(self) -> int:
        """2 for a planar frame's origin, 3 for one in space."""
        return len(self.origin)

    def to_user(self, xy) -> np.ndarray:
        """(..., 2) or (..., 3) internal positions in the user's frame."""
        xy = np.asarray(xy, dtype=np.float64)
        return xy / self.factor + self._origin(xy)

    def to_internal(self, xy) -> np.ndarray:
        """(..., 2) or (..., 3) user positions in the design's frame."""
        xy = np.asarray(xy, dtype=np.float64)
        return (xy - self._origin(xy)) * self.factor

    def length(self, value):
        """A length (arc length, distance, sigma) in the user's units; None stays None."""
        return None if value is None else value / self.factor

    def label(self, value) -> str:
        """'0.35 m', '299 file units': a length in the user's units, with them (for the log)."""
        return f"{self.length(value):.6g} {self.unit}"

    def as_dict(self) -> dict:
        """What metrics.json records under `frame:`."""
        return dict(origin=[float(v) for v in self.origin], factor=float(self.factor), units=self.units,
                    scale=float(self.scale), clamp_source=self.clamp_source, unit=self.unit,
                    transform="internal = (user - origin) * factor; user = file * scale")


def frame_of(target) -> Frame:
    """The target's `Frame` (identity for targets made in the design's frame, e.g. generators)."""
    frame = target.meta.get("frame")
    return frame if isinstance(frame, Frame) else Frame()


def user_points(target) -> np.ndarray:
    """(n, 2) or (n, 3) the target's measured points in the user's frame (exactly as read, when nothing
    changed them)."""
    frame = frame_of(target)
    if frame.points is not None and frame.points.shape == target.points.shape:
        return frame.points
    return frame.to_user(target.points)


__all__ = ["Frame", "frame_of", "user_points"]
