"""What every speed update shares: caps checked against the model, missing heights filled, the layer's target
and the desired deposition per segment, and the result with its residual bookkeeping.

Target of the next layer: T = reference + layer_height + carry, where reference is the length-weighted mean
measured height of the interior segments (edges excluded; all measured segments if the layer has no measured
interior): the paper's, relative to what was measured. With absolute tracking (`SpeedUpdateInput.target`)
T is the planned top itself: a shortfall or excess stays in the next scan, and the next layer asks for it
again within the caps, until the part is back on its plan. Desired deposition per segment: D_k = T - h_k.
The per-segment part of what a layer failed to deposit shows up in the next scan by itself; only its interior
mean is lost when the target is re-referenced to the measured mean, so only that mean (`SpeedUpdate.carry`) is
carried into the next target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InfeasibleSpeed, InvalidInput
from ..process import DepositionModel
from ..process.deposition import RANGE_RTOL
from .values import (
    MM,
    SegmentedLayer,
    SegmentFlag,
    SpeedCaps,
    SpeedUpdate,
    SpeedUpdateInput,
)


def cap_bounds(caps: SpeedCaps, model: DepositionModel, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment (v_min, v_max) m/s; caps outside the model's range are InvalidInput, v_min > v_max at a
    segment is InfeasibleSpeed naming it."""
    lo, hi = caps.bounds(n)
    lo_model, hi_model = model.speed_range_mm_s
    for name, v in (("v_min", lo), ("v_max", hi)):
        out = (v / MM < lo_model * (1 - RANGE_RTOL)) | (v / MM > hi_model * (1 + RANGE_RTOL))
        if out.any():
            k = int(np.argmax(out))
            raise InvalidInput(f"speed caps: {name} = {v[k] / MM:.6g} mm/s at segment {k} is outside the deposition "
                               f"model's range {lo_model:.6g}..{hi_model:.6g} mm/s ({model.material} at {model.feed_ipm:g} ipm)")
    conflict = lo > hi
    if conflict.any():
        k = int(np.argmax(conflict))
        raise InfeasibleSpeed(f"speed caps conflict at segment {k}: v_min {lo[k] / MM:.6g} mm/s > v_max {hi[k] / MM:.6g} mm/s",
                              status="caps_conflict", segment=k)
    return lo, hi


def transition_lengths(layer: SegmentedLayer) -> np.ndarray:
    """(n-1,) m: distance over which the torch changes speed between segments k and k+1 (centre to centre)."""
    return 0.5 * (layer.lengths[1:] + layer.lengths[:-1])


def start_speed_bounds(inp: SpeedUpdateInput, lo: float, hi: float) -> tuple[float, float]:
    """Speed bounds (m/s) of segment 0 reachable from `inp.start_speed` within half the first segment, met
    with the caps [lo, hi]; an empty intersection is InfeasibleSpeed at segment 0."""
    if inp.start_speed is None or math.isinf(inp.caps.acceleration):
        return lo, hi
    v0, c = inp.start_speed, inp.caps.acceleration * inp.layer.lengths[0]  # 2 a (L_0 / 2), m^2/s^2
    reach_lo, reach_hi = math.sqrt(max(v0 * v0 - c, 0.0)), math.sqrt(v0 * v0 + c)
    if reach_lo > hi or reach_hi < lo:
        raise InfeasibleSpeed(
            f"start speed {v0 / MM:.6g} mm/s reaches only {reach_lo / MM:.6g}..{reach_hi / MM:.6g} mm/s within half of "
            f"segment 0 at {inp.caps.acceleration:g} m/s^2, outside its caps {lo / MM:.6g}..{hi / MM:.6g} mm/s",
            status="caps_conflict", segment=0)
    return max(lo, reach_lo), min(hi, reach_hi)


@dataclass(frozen=True, eq=False)
class Targets:
    """heights (n,) m: measured, gaps filled (NOMINAL segments at the reference, so they get the nominal
    deposition); desired (n,) m = target - heights; flags (n,) FILLED / NOMINAL bits; reference, target m
    (NaN when the layer has no data: every segment then gets layer_height + carry)."""

    heights: np.ndarray
    desired: np.ndarray
    flags: np.ndarray
    reference: float
    target: float


def layer_targets(inp: SpeedUpdateInput, max_fill_gap: int) -> Targets:
    """Fill the gaps of the measured heights and compute the target and desired deposition of each segment.

    A run of at most `max_fill_gap` segments without data is interpolated (linearly along the path; held at the
    end of a zone) from the measured segments of its own zone, so an edge is never filled from the interior;
    longer runs, and zones without any data, get the nominal deposition.
    """
    layer, h = inp.layer, inp.heights
    missing = np.isnan(h)
    measured = ~missing
    basis = measured & ~layer.edges
    if not basis.any():
        basis = measured
    reference = float(np.dot(layer.lengths[basis], h[basis]) / layer.lengths[basis].sum()) if basis.any() else math.nan
    tracking = inp.target is not None  # absolute: a fixed target (a layer without data lays the layer height)
    base = reference if basis.any() else (inp.target - inp.layer_height if tracking else 0.0)
    flags = np.zeros(layer.n, dtype=np.int64)
    filled = h.copy()
    if missing.any():
        centres, zones = layer.centres, layer.zones
        # runs of missing segments that stay inside one zone
        starts = np.flatnonzero(missing & np.r_[True, ~missing[:-1] | (zones[1:] != zones[:-1])])
        for start in starts:
            end = start
            while end + 1 < layer.n and missing[end + 1] and zones[end + 1] == zones[start]:
                end += 1
            in_zone = np.flatnonzero((zones == zones[start]) & measured)
            run = slice(start, end + 1)
            if len(in_zone) and end - start + 1 <= max_fill_gap:
                filled[run] = np.interp(centres[run], centres[in_zone], h[in_zone])
                flags[run] |= SegmentFlag.FILLED
            else:
                filled[run] = base
                flags[run] |= SegmentFlag.NOMINAL
    target = inp.target if tracking else base + inp.layer_height + inp.carry
    return Targets(filled, target - filled, flags, reference, target if basis.any() or tracking else math.nan)


def interior_mean(layer: SegmentedLayer, values: np.ndarray) -> float:
    """Length-weighted mean of `values` over the interior segments (over all if the layer is all edge)."""
    mask = ~layer.edges if (~layer.edges).any() else np.ones(layer.n, dtype=bool)
    return float(np.dot(layer.lengths[mask], values[mask]) / layer.lengths[mask].sum())


def speed_update_result(inp: SpeedUpdateInput, model: DepositionModel, targets: Targets, speeds: np.ndarray,
                        flags: np.ndarray, status: str, method: str) -> SpeedUpdate:
    """The SpeedUpdate of `speeds` (m/s, within the caps): predicted deposition, residual and carry."""
    predicted = model.height_mm(speeds / MM) * MM
    residual = targets.desired - predicted
    return SpeedUpdate(inp.layer.breaks, speeds, targets.desired, predicted, residual, interior_mean(inp.layer, residual),
                       targets.flags | flags, targets.reference, targets.target, status, method)


def cap_flags(desired: np.ndarray, lo: np.ndarray, hi: np.ndarray, model: DepositionModel, rtol: float = 1e-9) -> np.ndarray:
    """AT_MIN where the desired deposition (m) needs a speed below the minimum cap lo (m/s), AT_MAX where it
    needs one above the maximum cap hi: the caps keep these segments back."""
    flags = np.zeros(len(desired), dtype=np.int64)
    flags[desired > model.height_mm(lo / MM) * MM * (1 + rtol)] |= SegmentFlag.AT_MIN
    flags[desired < model.height_mm(hi / MM) * MM * (1 - rtol)] |= SegmentFlag.AT_MAX
    return flags
