"""The scan-to-segment-heights adapter: a layer's measured top -> heights per segment of the next weld path.

Heights are expressed against a layer's *target* curve: the measured top points are projected onto the
layer's weld curve and their elevation e along its build direction is averaged per segment (samples farther
than OUTLIER from the layer's median dropped, as the paper does). `expected_offset` says where a scan should
find a layer's top, from what was measured below it and what the speeds welded deposit (the scan window
follows the part, not the plan).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from ..process import DepositionModel
from ..scanning.profile import PathFrame
from ..slicing.layer import Layer
from ..speed import SegmentedLayer
from ..speed.targets import interior_mean
from ..units import MM

OUTLIER = 3e-3  # m: samples this far from the layer's median are dropped (the paper)
SEGMENT_LENGTH = 1.625e-3  # m: the paper's wall has 40 segments over 65 mm


def segments_of(length: float) -> SegmentedLayer:
    """The segments of a weld path of `length` (m): equal, about SEGMENT_LENGTH long, edges 7.5 mm."""
    return SegmentedLayer.uniform(length, max(4, int(round(length / SEGMENT_LENGTH))))


def segment_heights(top_points: np.ndarray, layer: Layer, segments: SegmentedLayer) -> np.ndarray:
    """(n,) m: mean elevation of measured top points (k, 3) (part frame) along `layer`'s build direction,
    relative to its target curve, per segment of its weld path (NaN where no point falls)."""
    n = segments.n
    if top_points is None or len(top_points) == 0:
        return np.full(n, np.nan)
    s, _, e, _ = PathFrame(layer).coordinates(np.asarray(top_points, dtype=float))
    k = np.searchsorted(segments.breaks, s, side="right") - 1
    ok = (k >= 0) & (k < n) & np.isfinite(e)
    if not ok.any():
        return np.full(n, np.nan)
    ok &= np.abs(e - np.median(e[ok])) <= OUTLIER
    counts = np.bincount(k[ok], minlength=n)
    sums = np.bincount(k[ok], e[ok], minlength=n)
    with np.errstate(invalid="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def planned_thickness(layer: Layer, segments: SegmentedLayer) -> np.ndarray:
    """(n,) m: the layer's planned thickness at the segment centres (the weld path's length mapped onto the
    layer's)."""
    scale = layer.length / float(segments.breaks[-1])
    return np.interp(segments.centres * scale, layer.arclength, layer.thickness)


def layer_height_of(layer: Layer, segments: SegmentedLayer) -> float:
    """Length-weighted interior mean (m) of the layer's planned thickness at the segment centres."""
    return interior_mean(segments, planned_thickness(layer, segments))


def deposited(model: DepositionModel, speeds: np.ndarray) -> np.ndarray:
    """(n,) m: what `model` deposits at torch speeds (m/s), clipped into its identified range."""
    return model.height_mm(np.clip(np.asarray(speeds, dtype=float) / MM, *model.speed_range_mm_s)) * MM


def expected_offset(model: DepositionModel, layer: Layer, segments: SegmentedLayer, achieved: np.ndarray,
                    below: float) -> float:
    """m: where the top of `layer`, welded at the `achieved` segment speeds (m/s), should lie relative to its
    planned top, along the build direction: the offset `below` (m) of the top it was laid on, plus what the
    speeds deposit beyond the planned thickness (interior means)."""
    extra = deposited(model, achieved) - planned_thickness(layer, segments)
    return float(below) + interior_mean(segments, extra)


def top_offset(heights: Optional[np.ndarray], segments: SegmentedLayer) -> Optional[float]:
    """m: interior mean of measured segment heights relative to their layer's planned top (None: no data)."""
    if heights is None:
        return None
    ok = np.isfinite(heights)
    if not ok.any():
        return None
    return interior_mean(segments, np.where(ok, heights, np.nanmean(heights)))
