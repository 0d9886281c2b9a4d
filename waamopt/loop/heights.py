"""The scan-to-segment-heights adapter: a layer's measured top -> heights per segment of the next weld path.

Heights are expressed against a layer's *target* curve: the measured top points are projected onto the
layer's weld curve and their elevation e along its build direction is averaged per segment (samples farther
than OUTLIER from the layer's median dropped, as the paper does). `expected_offset` says where a scan should
find a layer's top, from what was measured below it and what the speeds welded deposit (the scan window
follows the part, not the plan). `check_measurement` refuses a processed scan that cannot be the fresh top
of its pass (ScanRefused): the one criterion of the simulated loop and of `waamopt update`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from ..errors import ScanRefused
from ..process import DepositionModel
from ..scanning import ScanSettings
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


def segment_heights(top_points: np.ndarray, layer: Layer, segments: SegmentedLayer,
                    outlier: float = OUTLIER) -> np.ndarray:
    """(n,) m: mean elevation of measured top points (k, 3) (part frame) along `layer`'s build direction,
    relative to its target curve, per segment of its weld path (NaN where no point falls; points farther
    than `outlier` m from their median are dropped)."""
    n = segments.n
    if top_points is None or len(top_points) == 0:
        return np.full(n, np.nan)
    s, _, e, _ = PathFrame(layer).coordinates(np.asarray(top_points, dtype=float))
    k = np.searchsorted(segments.breaks, s, side="right") - 1
    ok = (k >= 0) & (k < n) & np.isfinite(e)
    if not ok.any():
        return np.full(n, np.nan)
    ok &= np.abs(e - np.median(e[ok])) <= outlier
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


def pass_scan_settings(settings: ScanSettings, layer: Layer, bead_width: float) -> ScanSettings:
    """The scan settings of one pass: a bead of a multi-bead layer is measured where no neighbour reaches,
    within (stepover - 1/2) bead widths of its centre line (a neighbour's foot is a stepover minus half a
    bead width away; at least a fifth of a bead width), so that where this bead is low (an arc-off crater)
    the flank of the neighbour overlapping it is not read as its top (`settings` unchanged for a single
    bead)."""
    if layer.stepover >= 1:
        return settings
    clear = max(0.2, layer.stepover - 0.5) * bead_width
    return replace(settings, cross_window=min(settings.cross_window, clear))


def level_shares(layers) -> dict[int, float]:
    """Per region: its passes' mean share of their level's welded length (1 for a region that is alone on its
    levels): the weight of one pass's observations in a model estimate shared by a level's passes."""
    totals: dict[int, float] = {}
    for layer in layers:
        totals[layer.level] = totals.get(layer.level, 0.0) + layer.length
    shares: dict[int, list[float]] = {}
    for layer in layers:
        shares.setdefault(layer.region, []).append(layer.length / totals[layer.level])
    return {r: float(np.mean(v)) for r, v in shares.items()}


@dataclass(frozen=True)
class Plausibility:
    """When a processed scan is refused as the measurement of its pass (`check_measurement`). Over the pass's
    interior segments (farther than `zone` m from arc on / off): the fresh top must stand at least
    `min_deposit` planned thicknesses above the top measured beneath it (the layer beneath, or the plate for
    a region's first pass) - a scan of the plate, or of a lower layer, does not; its STD along the whole pass
    must be at least `min_std` m (a fresh bead, its arc-on hump and arc-off crater included, is never flatter:
    the plate reads 0.001-0.006 mm, a bead 0.1-1 mm; the interior of a short pass alone can be 0.01 mm flat);
    at least `min_coverage` of all the pass's segments must be measured; and its mean must lie
    within `offset_layers` planned thicknesses (at least `min_offset` m) of where the pass's top is expected
    (`expected_offset`: the layer beneath as measured plus what the speeds welded lay) - farther, it is
    another pass's top (a scan labelled with the wrong layer)."""

    min_deposit: float = 0.25
    min_std: float = 0.01e-3
    min_coverage: float = 0.8
    offset_layers: float = 0.5
    min_offset: float = 1e-3
    zone: float = 7.5e-3


PLAUSIBILITY = Plausibility()


def plate_offset(layer: Layer, segments: SegmentedLayer) -> np.ndarray:
    """(n,) m: the plate (z = 0) at the segment centres, along the layer's build direction from its planned
    top (what a scan of the bare plate measures)."""
    frame = PathFrame(layer)
    points, normals = frame.at(segments.centres * frame.length / float(segments.breaks[-1]))
    return -points[:, 2] / np.maximum(normals[:, 2], 1e-6)


def check_measurement(layer: Layer, segments: SegmentedLayer, after: Optional[np.ndarray], before: Optional[np.ndarray],
                      expected: float, checks: Plausibility = PLAUSIBILITY) -> None:
    """ScanRefused, naming the pass and the figure, if the measured top points `after` (k, 3) m of `layer`
    (over `before`, the top measured beneath it, None: not measured) cannot be the fresh top of the pass
    welded on `segments` (Plausibility); `expected` m: where its top should lie from its planned top."""
    where = f"the scan of pass {layer.index} (level {layer.level}, region {layer.region})"
    heights = segment_heights(after, layer, segments)
    measured = np.isfinite(heights)
    coverage = float(np.isfinite(segment_heights(after, layer, segments, np.inf)).mean())  # seen, outliers or not
    if coverage < checks.min_coverage:
        raise ScanRefused(f"{where} measures {100 * coverage:.0f} % of the pass's {segments.n} segments "
                          f"(< {100 * checks.min_coverage:.0f} %): it does not cover its pass")
    c, length = segments.centres, float(segments.breaks[-1])
    inside = measured & (c >= checks.zone) & (c <= length - checks.zone)
    if inside.sum() < 2:
        inside = measured
    thickness = layer_height_of(layer, segments)
    top = float(np.median(heights[inside]))
    plate = float(np.median(plate_offset(layer, segments)[inside]))
    if top - plate < checks.min_deposit * thickness:
        raise ScanRefused(f"{where} reads a top {(top - plate) / MM:.2f} mm above the plate where the pass should stand "
                          f"{-plate / MM:.2f} mm: it sees the plate, not the part")
    if before is not None:
        below = segment_heights(before, layer, segments)
        both = inside & np.isfinite(below)
        if both.sum() >= 2:
            fresh = float(np.median(heights[both] - below[both]))
            if fresh < checks.min_deposit * thickness:
                raise ScanRefused(f"{where} reads a top {fresh / MM:+.2f} mm above the one measured beneath it (a "
                                  f"{thickness / MM:.2f} mm layer was welded): it sees a lower layer, not the fresh bead")
    spread = float(np.std(heights[measured]))  # the whole pass: a bead's arc on / off ends are never flat
    if spread < checks.min_std:
        raise ScanRefused(f"{where} is flat to {spread / MM:.4f} mm along the pass (a fresh bead is rougher than "
                          f"{checks.min_std / MM:g} mm): is it the plate or a stuck sensor?")
    offset = top_offset(heights, segments)
    limit = max(checks.offset_layers * thickness, checks.min_offset)
    if offset is not None and abs(offset - expected) > limit:
        raise ScanRefused(f"{where} reads its top {(offset - expected) / MM:+.2f} mm from where it is expected "
                          f"({expected / MM:+.2f} mm from its plan: the layer beneath as measured and what was welded on "
                          f"it; limit {limit / MM:.2f} mm): is this a scan of another pass?")

