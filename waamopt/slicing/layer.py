"""A layer: one curve to weld, with a build direction and the height to deposit at every point."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import InvalidInput
from ..units import frozen_array


@dataclass(frozen=True)
class Corner:
    """A sharp corner of the section a weld pass follows, as the slicer welds it (slicing/corners.py): the
    corner point (3,) m in the part frame (a blended corner is cut on an arc inside it), how far the travel
    direction turns there (deg), the radius (m) of the arc that blends it (0: not blended) and whether it is
    welded stop-turn-go (the pass ends at it and the next starts there)."""

    point: tuple[float, float, float]
    turn_deg: float
    radius: float
    stop_turn_go: bool

    @property
    def how(self) -> str:
        """How it is welded: "blended", "stop-turn-go" or "sharp" (corner_deviation_ratio 0)."""
        return "stop-turn-go" if self.stop_turn_go else "blended" if self.radius > 0 else "sharp"


@dataclass(frozen=True, eq=False)
class Layer:
    """One layer of a sliced part, in the part frame (= positioner TCP frame once placed), SI units.

    points (n, 3) m: the weld curve in travel order; normals (n, 3): unit build direction at each point
    (the direction this layer grows the part in, which the positioner turns against gravity);
    thickness (n,) m: the height this layer deposits at each point (measured along the normal).
    `closed`: the curve is a loop (the last point connects to the first); `helical`: one continuous path
    over many turns (continuous mode); `base`: a base layer (welded before the part proper).
    A layer is one weld pass: `index` counts the passes in welding order; `level` (default: the index) is the
    height level it belongs to and `region` which region of the section at that level it welds (a part of
    several walls or islands has several layers per level, each continuing its region of the level below;
    each bead of a section wider than a bead is a region of its own). `stepover` (0, 1]: the distance to the
    neighbouring bead of the same level in bead widths (1: a single bead): the bead's deposit spreads over it,
    so the layer grows by the single-bead height over stepover (`DepositionModel.overlapped`). `corners`: the
    sharp corners of its section on this pass (a stop-turn-go corner at a pass's end belongs to both passes).
    """

    index: int
    points: np.ndarray
    normals: np.ndarray
    thickness: np.ndarray
    closed: bool = False
    helical: bool = False
    base: bool = False
    level: Optional[int] = None
    region: int = 0
    stepover: float = 1.0
    corners: tuple[Corner, ...] = ()

    def __post_init__(self):
        if self.level is None:
            object.__setattr__(self, "level", self.index)
        if not 0 < self.stepover <= 1:
            raise InvalidInput(f"layer {self.index}: stepover {self.stepover} must be in (0, 1]")
        points = frozen_array(self.points)
        normals = frozen_array(self.normals)
        thickness = frozen_array(self.thickness)
        n = len(points)
        if n < 2 or points.shape != (n, 3) or normals.shape != (n, 3) or thickness.shape != (n,):
            raise InvalidInput(
                f"layer {self.index}: need >= 2 points with matching normals and thickness, got "
                f"{points.shape}, {normals.shape}, {thickness.shape}"
            )
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals)) and np.all(np.isfinite(thickness))):
            raise InvalidInput(f"layer {self.index}: non-finite point, normal or thickness")
        if np.any(np.abs(np.linalg.norm(normals, axis=1) - 1.0) > 1e-6):
            raise InvalidInput(f"layer {self.index}: normals must be unit vectors")
        if np.any(thickness <= 0):
            raise InvalidInput(f"layer {self.index}: thickness must be positive (point {int(np.argmin(thickness))})")
        for name, value in (("points", points), ("normals", normals), ("thickness", thickness)):
            object.__setattr__(self, name, value)

    @property
    def name(self) -> str:
        """How messages name it: "layer <level>", with its region where that is not 0."""
        return f"layer {self.level}" + (f" region {self.region}" if self.region else "")

    @property
    def label(self) -> str:
        """How a location names it: its name, and its pass where the passes are not the levels ("layer 3
        region 1 (pass 7)"; a part of one region: "layer 3")."""
        return self.name + ("" if self.index == self.level else f" (pass {self.index})")

    @property
    def segment_lengths(self) -> np.ndarray:
        """(n-1,) m, or (n,) for a closed curve (the last segment returns to the first point)."""
        pts = np.vstack([self.points, self.points[:1]]) if self.closed else self.points
        return np.linalg.norm(np.diff(pts, axis=0), axis=1)

    @property
    def arclength(self) -> np.ndarray:
        """(n,) m: path position of each point from the first."""
        return np.concatenate([[0.0], np.cumsum(self.segment_lengths[: len(self.points) - 1])])

    @property
    def length(self) -> float:
        return float(self.segment_lengths.sum())
