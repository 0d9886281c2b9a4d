"""Values of the speed update: the segmented layer, caps, settings, the per-layer input and the result.

SI inside (m, m/s, m/s^2). The deposition model speaks mm and mm/s; conversions happen only where the model
is evaluated (`MM`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np

from ..errors import InvalidInput
from ..paths import SpeedProfile
from ..units import MM, frozen_array

EDGE_LENGTH = 7.5e-3  # m: the arc on/off zone at each end of a layer (the paper's edges)

ArrayLike = Union[float, np.ndarray]


class SegmentFlag(enum.IntFlag):
    """Per-segment flags of a SpeedUpdate (bits, combined with |)."""

    FILLED = 1  # no height data: filled from neighbours of the same zone
    NOMINAL = 2  # no height data near enough: kept at the nominal deposition
    AT_MIN = 4  # the desired deposition needs a speed below the minimum cap (the cap keeps it back)
    AT_MAX = 8  # the desired deposition needs a speed above the maximum cap
    ACCELERATION = 16  # an acceleration cap next to this segment is active


def _bools(values, n: int, what: str) -> np.ndarray:
    array = np.array(values, dtype=bool)
    if array.shape != (n,):
        raise InvalidInput(f"{what}: expected shape ({n},), got {array.shape}")
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class SegmentedLayer:
    """A layer's weld path cut into n segments, in the order the torch travels them (segment 0 first).

    lengths (n,) m; edges (n,) bool: the segment lies in an arc on/off zone (its centre within EDGE_LENGTH of
    either end of the path). Consecutive segments of the same kind form a zone (start edge, interior, end edge).
    """

    lengths: np.ndarray
    edges: np.ndarray

    def __post_init__(self):
        lengths = frozen_array(self.lengths)
        if lengths.ndim != 1 or len(lengths) < 1:
            raise InvalidInput(f"segmented layer: need n >= 1 segment lengths, got shape {lengths.shape}")
        bad = ~np.isfinite(lengths) | (lengths <= 0)
        if bad.any():
            k = int(np.argmax(bad))
            raise InvalidInput(f"segmented layer: segment {k} has length {lengths[k]} m (must be finite and > 0)")
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "edges", _bools(self.edges, len(lengths), "segmented layer edges"))

    @classmethod
    def from_breaks(cls, breaks, edge_length: float = EDGE_LENGTH) -> "SegmentedLayer":
        """Segments between increasing path positions `breaks` (m); edges within `edge_length` (m) of the ends."""
        breaks = np.asarray(breaks, dtype=float)
        if breaks.ndim != 1 or len(breaks) < 2:
            raise InvalidInput(f"segmented layer: need >= 2 breaks, got shape {breaks.shape}")
        if not math.isfinite(edge_length) or edge_length < 0:
            raise InvalidInput(f"segmented layer: edge_length = {edge_length} m must be finite and >= 0")
        centres = 0.5 * (breaks[1:] + breaks[:-1])
        edges = (centres - breaks[0] < edge_length) | (breaks[-1] - centres < edge_length)
        return cls(np.diff(breaks), edges)

    @classmethod
    def uniform(cls, length: float, n: int, edge_length: float = EDGE_LENGTH) -> "SegmentedLayer":
        """n equal segments over a path of `length` (m) (the paper's wall: 40)."""
        if not (math.isfinite(length) and length > 0) or int(n) != n or n < 1:
            raise InvalidInput(f"segmented layer: need length > 0 m and n >= 1 segments, got {length}, {n}")
        return cls.from_breaks(np.linspace(0.0, float(length), int(n) + 1), edge_length)

    @property
    def n(self) -> int:
        return len(self.lengths)

    @property
    def breaks(self) -> np.ndarray:
        """(n+1,) m: path positions of the segment ends, from 0."""
        return np.concatenate([[0.0], np.cumsum(self.lengths)])

    @property
    def centres(self) -> np.ndarray:
        """(n,) m: path positions of the segment centres."""
        return np.cumsum(self.lengths) - 0.5 * self.lengths

    @property
    def zones(self) -> np.ndarray:
        """(n,) int: zone label of each segment (consecutive segments of the same kind share a label)."""
        return np.concatenate([[0], np.cumsum(self.edges[1:] != self.edges[:-1])])

    def reversed(self) -> "SegmentedLayer":
        """The same segments travelled from the other end (the next layer of an alternating wall)."""
        return SegmentedLayer(self.lengths[::-1], self.edges[::-1])

    def key(self) -> tuple:
        return (self.lengths.tobytes(), self.edges.tobytes())


@dataclass(frozen=True, eq=False)
class SpeedCaps:
    """Torch speed caps: v_min, v_max (m/s, scalars or per-segment arrays) and the torch acceleration limit
    (m/s^2) bounding |v_{k+1}^2 - v_k^2| <= 2 acceleration d_k between neighbouring segments, d_k the distance
    between their centres (math.inf: no acceleration cap). Caps must lie in the deposition model's range."""

    v_min: ArrayLike
    v_max: ArrayLike
    acceleration: float

    def __post_init__(self):
        for name in ("v_min", "v_max"):
            value = np.array(getattr(self, name), dtype=float)
            if value.ndim > 1 or not np.all(np.isfinite(value)) or np.any(value <= 0):
                raise InvalidInput(f"speed caps: {name} must be finite and > 0 m/s (scalar or per segment), got {value}")
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        acc = float(self.acceleration)
        if math.isnan(acc) or acc <= 0:
            raise InvalidInput(f"speed caps: acceleration = {acc} m/s^2 must be > 0 (math.inf for none)")
        object.__setattr__(self, "acceleration", acc)

    def bounds(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(v_min, v_max) broadcast to n segments (m/s)."""
        try:
            return np.broadcast_to(self.v_min, (n,)).copy(), np.broadcast_to(self.v_max, (n,)).copy()
        except ValueError:
            raise InvalidInput(f"speed caps: per-segment caps have {np.size(self.v_min)}/{np.size(self.v_max)} "
                               f"values for a layer of {n} segments") from None

    def around(self, speeds, nominal: float, limits: tuple[float, float]) -> "SpeedCaps":
        """Per-segment caps around feed-forward speeds `speeds` (n,) m/s: these scalar caps, set around the
        `nominal` speed (m/s), scaled by speeds / nominal and kept within `limits` (m/s, the deposition model's
        range). The paper's blade caps [v_d / 1.5, min(2 v_d, 20 mm/s)] with v_d varying along a fan layer."""
        if self.v_min.ndim or self.v_max.ndim:
            raise InvalidInput("speed caps: around() scales scalar caps; these are per segment already")
        if not (math.isfinite(nominal) and nominal > 0):
            raise InvalidInput(f"speed caps: nominal = {nominal} m/s must be finite and > 0")
        scale = np.asarray(speeds, dtype=float) / nominal
        lo, hi = limits
        return SpeedCaps(np.clip(self.v_min * scale, lo, hi), np.clip(self.v_max * scale, lo, hi), self.acceleration)

    def key(self) -> tuple:
        return (self.v_min.tobytes(), self.v_min.shape, self.v_max.tobytes(), self.v_max.shape, self.acceleration)


@dataclass(frozen=True)
class SpeedSettings:
    """Settings of the speed update (dimensionless unless a unit is named).

    smoothness: weight of the difference term relative to height tracking (log-deposition differences, per
      segment; 0 turns the filter off); smoothness_order: 2 (second differences: passes ramps such as an
      edge's arc-start defect unchanged) or 1 (first differences: also damps the edge ramps).
    edge_weight: tracking weight of edge segments relative to interior ones.
    max_fill_gap: a gap of at most this many segments without data is filled from its neighbours; longer gaps
      are kept at the nominal deposition.
    filter_window: direct inversion only: the centred moving average (segments, odd) applied to the heights.
    osqp_eps: absolute and relative tolerance of the fast path (log-speed units, i.e. relative speed).
    """

    smoothness: float = 1.0
    smoothness_order: int = 2
    edge_weight: float = 1.0
    max_fill_gap: int = 3
    filter_window: int = 3
    osqp_eps: float = 1e-7

    def __post_init__(self):
        for name in ("smoothness", "edge_weight", "osqp_eps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInput(f"speed settings: {name} = {value} must be finite and >= 0")
        if self.edge_weight <= 0 or self.osqp_eps <= 0:
            raise InvalidInput("speed settings: edge_weight and osqp_eps must be > 0")
        if self.smoothness_order not in (1, 2):
            raise InvalidInput(f"speed settings: smoothness_order = {self.smoothness_order} must be 1 or 2")
        if int(self.max_fill_gap) != self.max_fill_gap or self.max_fill_gap < 0:
            raise InvalidInput(f"speed settings: max_fill_gap = {self.max_fill_gap} must be an integer >= 0")
        if int(self.filter_window) != self.filter_window or self.filter_window < 1 or self.filter_window % 2 == 0:
            raise InvalidInput(f"speed settings: filter_window = {self.filter_window} must be an odd integer >= 1")


@dataclass(frozen=True, eq=False)
class SpeedUpdateInput:
    """What the update of one layer needs.

    layer: the segments of the layer to weld, in travel order; heights (n,) m: measured top height per
    segment, in the same order (NaN: no data); layer_height m: the desired height increment dh_d; caps;
    carry m: the residual carried from the previous layer (its `SpeedUpdate.carry`; the target absorbs it);
    start_speed m/s: a fixed speed entering segment 0 (None: free); target m: the layer's top in the heights'
    frame (absolute tracking: the planned top, 0 when heights are measured from it; None: the paper's, the
    measured mean + layer_height + carry).
    """

    layer: SegmentedLayer
    heights: np.ndarray
    layer_height: float
    caps: SpeedCaps
    carry: float = 0.0
    start_speed: Optional[float] = None
    target: Optional[float] = None

    def __post_init__(self):
        heights = frozen_array(self.heights)
        if heights.shape != (self.layer.n,):
            raise InvalidInput(f"speed update: heights have shape {heights.shape}, the layer has {self.layer.n} segments")
        if np.isinf(heights).any():
            k = int(np.argmax(np.isinf(heights)))
            raise InvalidInput(f"speed update: segment {k} has height {heights[k]} m (use NaN for no data)")
        object.__setattr__(self, "heights", heights)
        dh = float(self.layer_height)
        if not (math.isfinite(dh) and dh > 0):
            raise InvalidInput(f"speed update: layer_height = {dh} m must be finite and > 0")
        object.__setattr__(self, "layer_height", dh)
        carry = float(self.carry)
        if not math.isfinite(carry):
            raise InvalidInput(f"speed update: carry = {carry} m must be finite")
        object.__setattr__(self, "carry", carry)
        if self.target is not None:
            if not math.isfinite(float(self.target)):
                raise InvalidInput(f"speed update: target = {self.target} m must be finite (or None)")
            object.__setattr__(self, "target", float(self.target))
        if self.start_speed is not None:
            v0 = float(self.start_speed)
            if not (math.isfinite(v0) and v0 >= 0):
                raise InvalidInput(f"speed update: start_speed = {v0} m/s must be finite and >= 0")
            object.__setattr__(self, "start_speed", v0)

    def reversed(self) -> "SpeedUpdateInput":
        """The same data for travel from the other end (start_speed dropped: it belongs to the old start)."""
        return SpeedUpdateInput(self.layer.reversed(), self.heights[::-1], self.layer_height, self.caps, self.carry,
                                target=self.target)


@dataclass(frozen=True, eq=False)
class SpeedUpdate:
    """The speeds of the next layer and the bookkeeping that goes with them (per segment, travel order).

    breaks (n+1,) m; speeds (n,) m/s; desired (n,) m: deposition the target asks for (target - height);
    predicted (n,) m: what the model deposits at the speeds; residual (n,) m = desired - predicted (what the
    caps, and the filter, kept back); carry m: length-weighted mean residual of the interior segments, to pass
    as the next layer's `carry`; flags (n,) int: SegmentFlag bits; reference_height / target_height m: the
    mean measured interior height and the next layer's target (NaN without data); status: solver status;
    method: "fast", "CLARABEL", "OSQP" or "direct".
    """

    breaks: np.ndarray
    speeds: np.ndarray
    desired: np.ndarray
    predicted: np.ndarray
    residual: np.ndarray
    carry: float
    flags: np.ndarray
    reference_height: float
    target_height: float
    status: str
    method: str

    def __post_init__(self):
        for name in ("breaks", "speeds", "desired", "predicted", "residual"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))
        flags = np.array(self.flags, dtype=np.int64)
        flags.flags.writeable = False
        object.__setattr__(self, "flags", flags)
        if not np.all(np.isfinite(self.speeds)) or np.any(self.speeds <= 0):
            k = int(np.argmax(~np.isfinite(self.speeds) | (self.speeds <= 0)))
            raise InvalidInput(f"speed update: segment {k} has speed {self.speeds[k]} m/s (must be finite and > 0)")

    def has(self, flag: SegmentFlag) -> np.ndarray:
        """(n,) bool: segments carrying `flag`."""
        return (self.flags & int(flag)) != 0

    def to_speed_profile(self) -> SpeedProfile:
        """The speeds as the retimer consumes them (breaks m, speeds m/s)."""
        return SpeedProfile(self.breaks, self.speeds)
