"""Streaming scan processing: one chunk of a running acquisition (the profiles and joint logs of a few tenths
of a second) -> heights at path positions of a curve, for continuous mode's look-ahead.

    register (as for a whole layer) -> the curve cut to the stretch the chunk looks at -> profile_from_points
    (crop, cleaning, robust per-bin top, smoothing) on bins at the requested positions -> HeightSamples

The chunk is told where it looks (`positions`, bin centres along the curve): on a helix the nearest point of
the whole curve is ambiguous (the turn above and below are a layer apart), on the cut stretch it is not. A
chunk that yields nothing usable (empty, all NaN, outside the standoff window, joint logs that do not cover
it, too few bins seen, the wrong layer) is a flagged gap: `HeightSamples.gap` says why and every height is
NaN (no height is made up); the caller skips it (the look-ahead buffer fills from the neighbours or keeps
the nominal speed). A live cell feeds the same function its profiles and joint feedback.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Optional

import numpy as np

from ..cell.model import Cell
from ..errors import InvalidInput, ScanError
from ..slicing.layer import Layer
from ..units import frozen_array
from .profile import PathFrame, ScanSettings, profile_from_points
from .register import register
from .scan import LaserSensor, Scan

# continuous-mode defaults: the plate is out of most chunks' view (no levelling per chunk); a chunk counts
# when a quarter of its bins is seen (a chunk is short: part of it lost is still news); the top is taken on
# the bead's crest only (+-1.2 mm of a 4 mm bead: where the camera's view of a lower stretch is shadowed, e.g.
# behind the helix's seam step, the plate beside a thin wall must not stand in for the missing bead); bins
# 0.25 mm off the median of their +-2 mm are spatter (a chunk's cloud is small: a blob can outweigh the
# cleaning's cluster-size test, never a median along the path as long as the spatter covers less than half
# its window: blobs on neighbouring profiles merge into runs of 1.5 mm and more)
STREAM_SETTINGS = ScanSettings(bin_width=0.5e-3, level_plate=False, min_coverage=0.25, cross_window=1.2e-3,
                               spike=0.25e-3, spike_window=4e-3)


@dataclass(frozen=True, eq=False)
class HeightSamples:
    """Heights of one scan chunk along a curve: s (n,) m path positions (bin centres); deviation (n,) m: the
    measured top's elevation along the curve's build direction relative to the curve point at s, NaN where
    the bin had too few points; counts (n,) points per bin; gap: None, or why the chunk gave no height at
    all; info: what processing did."""

    layer: int
    s: np.ndarray
    deviation: np.ndarray
    counts: np.ndarray
    gap: Optional[str] = None
    info: Mapping = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "s", frozen_array(self.s))
        object.__setattr__(self, "deviation", frozen_array(self.deviation))
        counts = np.array(self.counts, dtype=np.int64)
        counts.flags.writeable = False
        object.__setattr__(self, "counts", counts)
        if not (len(self.s) == len(self.deviation) == len(counts)):
            raise InvalidInput(f"height samples of layer {self.layer}: arrays of different lengths")
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.deviation)


def curve_section(curve: PathFrame, start: float, end: float, index: int) -> tuple[Layer, float]:
    """The stretch [start, end] m of `curve` (clipped to it; at least two vertices) as an open Layer, and the
    curve's path position (m) of its first point."""
    i0 = int(np.clip(np.searchsorted(curve.s, start, side="right") - 1, 0, len(curve.s) - 2))
    i1 = int(np.clip(np.searchsorted(curve.s, end, side="left"), i0 + 1, len(curve.s) - 1))
    points, normals = curve.points[i0:i1 + 1], curve.normals[i0:i1 + 1]
    return Layer(index, points, normals, np.ones(len(points))), float(curve.s[i0])


def chunk_heights(scan: Scan, cell: Cell, curve: PathFrame, positions, layer: Optional[int] = None,
                  settings: ScanSettings = STREAM_SETTINGS, sensor: LaserSensor = LaserSensor(),
                  part_frame: str = "S1.tcp", expected: float = 0.0) -> HeightSamples:
    """Heights (module docstring) of the chunk `scan` at `positions` (n,) m along `curve` (increasing; each
    bin reaches halfway to its neighbours), `layer` the index the chunk must be labelled with (default: the
    scan's own); `expected` m: where the top should lie from the curve along its build direction (the search
    window and the offset check are centred on it: what the last chunk measured, so the window follows a part
    that drifts from its plan). A bad chunk is a gap, never an exception; InvalidInput only for bad positions."""
    s = np.asarray(positions, dtype=float)
    if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(np.diff(s) <= 0):
        raise InvalidInput("chunk heights: positions must be an increasing 1-d array of finite path positions (m)")
    if len(s) and (s[0] < -1e-9 or s[-1] > curve.length + 1e-9):
        raise InvalidInput(f"chunk heights: positions {s[0]:.4f}..{s[-1]:.4f} m leave the curve (0..{curve.length:.4f} m)")
    layer = scan.layer if layer is None else int(layer)
    nan = np.full(len(s), np.nan)
    if len(s) == 0:
        return HeightSamples(layer, s, nan, np.zeros(0), "no positions to measure")
    try:
        if scan.layer != layer:
            raise ScanError(f"scan chunk of layer {scan.layer} given for layer {layer}")
        cloud = register(scan, cell, settings.latency, sensor, part_frame=part_frame, max_gap=settings.max_joint_gap)
        half = (s[1] - s[0]) / 2 if len(s) > 1 else 0.5e-3
        reach = half + settings.cross_window
        section, start = curve_section(curve, s[0] - reach, s[-1] + reach, layer)
        local = np.clip(s - start, 0.0, section.length)
        profile = profile_from_points(cloud.points, section, local, settings, expected=expected)
    except ScanError as exc:
        return HeightSamples(layer, s, nan, np.zeros(len(s)), str(exc), {"profiles": scan.n_profiles})
    deviation = np.where(profile.valid, profile.deviation, np.nan)
    info = dict(profile.info, profiles=scan.n_profiles, samples=cloud.n_samples, invalid_samples=cloud.n_invalid,
                dropped_profiles=int(cloud.dropped.sum()))
    return HeightSamples(layer, s, deviation, profile.counts, None, info)
