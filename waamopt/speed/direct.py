"""The paper's strategy as the baseline: per-segment inversion of the deposition model with caps, no optimisation.

Heights are low-pass filtered (a centred moving average over `filter_window` segments, the whole layer at once,
edges included, as the paper filters the profile before inverting), the desired deposition of each segment is
inverted through the model, clipped to the speed caps, and then rate-limited by the acceleration cap in one
forward pass (exact in v^2). Same input and output types as the QP.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import uniform_filter1d

from ..errors import InfeasibleSpeed
from ..process import DepositionModel
from ..units import MM
from .targets import (
    cap_bounds,
    cap_flags,
    layer_targets,
    speed_update_result,
    start_speed_bounds,
    transition_lengths,
)
from .values import SegmentFlag, SpeedSettings, SpeedUpdate, SpeedUpdateInput


def direct_inversion(inp: SpeedUpdateInput, model: DepositionModel, settings: SpeedSettings = SpeedSettings()) -> SpeedUpdate:
    """v_k = f^-1(T - filtered h_k) clipped to the caps, then limited by the acceleration cap (forward pass)."""
    n = inp.layer.n
    lo, hi = cap_bounds(inp.caps, model, n)
    lo[0], hi[0] = start_speed_bounds(inp, lo[0], hi[0])
    targets = layer_targets(inp, settings.max_fill_gap)
    filtered = uniform_filter1d(targets.heights, size=settings.filter_window, mode="nearest")
    wanted_mm = np.clip((targets.desired + targets.heights - filtered) / MM,
                        model.height_mm(hi / MM), model.height_mm(lo / MM))
    speeds = np.clip(model.speed_mm_s(wanted_mm) * MM, lo, hi)
    flags = cap_flags(targets.desired + targets.heights - filtered, lo, hi, model)
    if n > 1 and math.isfinite(inp.caps.acceleration):
        c = 2.0 * inp.caps.acceleration * transition_lengths(inp.layer)
        v = speeds.tolist()
        for k in range(1, n):
            v_prev, ck = v[k - 1], c[k - 1]
            reach_lo, reach_hi = math.sqrt(max(v_prev * v_prev - ck, 0.0)), math.sqrt(v_prev * v_prev + ck)
            if reach_lo > hi[k] or reach_hi < lo[k]:
                raise InfeasibleSpeed(
                    f"direct inversion: segment {k} cannot reach its caps {lo[k] / MM:.6g}..{hi[k] / MM:.6g} mm/s from "
                    f"{v_prev / MM:.6g} mm/s at {inp.caps.acceleration:g} m/s^2", status="caps_conflict", segment=k)
            limited = min(max(v[k], reach_lo, lo[k]), reach_hi, hi[k])
            if limited != v[k]:
                flags[k - 1 : k + 1] |= SegmentFlag.ACCELERATION
                v[k] = limited
        speeds = np.array(v)
    return speed_update_result(inp, model, targets, speeds, flags, "direct", "direct")
