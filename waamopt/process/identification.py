"""Identifying a deposition model from measured layers, and the print schedule that produces the data.

The paper's procedure: weld two base layers, then lower the torch speed by 2 mm/s every two layers from
20 mm/s to 2 mm/s at a constant wire feed rate; measure each layer's mean deposited height; fit
ln(dh_mm) = a ln(v_mm_s) + b by least squares in log-log space and report the fit RMSE in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
import numpy as np

from ..errors import InvalidInput
from .deposition import DepositionModel

MIN_POINTS = 3  # a line has 2 parameters; its residual variance needs at least one more point
_DISTINCT_RTOL = 1e-12  # speeds closer than this (relative, in log space) count as one speed


def _as_data(values, name: str, unit: str) -> np.ndarray:
    try:
        x = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"fit: {name} must be an array of numbers in {unit}, got {values!r}") from None
    if x.ndim != 1:
        raise InvalidInput(f"fit: {name} must be a 1-D array, got shape {x.shape}")
    bad = ~np.isfinite(x) | (x <= 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise InvalidInput(f"fit: {name}[{i}] = {x[i]} {unit}; every value must be finite and > 0 ({int(bad.sum())} bad)")
    return x


def fit_deposition_model(
    speeds_mm_s,
    heights_mm,
    *,
    material: str,
    feed_ipm: float,
    source: str = "fit",
) -> DepositionModel:
    """Least-squares fit of ln(dh) = a ln(v) + b to measured (speed mm/s, deposited height mm) pairs.

    Unweighted ordinary least squares in log-log space. The returned model carries the classical OLS
    covariance of (a, b) (residual variance s^2 = RSS / (n - 2)), the fit RMSE in height space (mm,
    sqrt(mean((dh - e^b v^a)^2)), as the paper reports it), n_points, and the data's speed range as its
    valid range. Repeated speeds are fine (e.g. one point per layer, two layers per speed).
    """
    v = _as_data(speeds_mm_s, "speeds_mm_s", "mm/s")
    dh = _as_data(heights_mm, "heights_mm", "mm")
    if len(v) != len(dh):
        raise InvalidInput(f"fit: {len(v)} speeds but {len(dh)} heights; need one height per speed")
    n = len(v)
    if n < MIN_POINTS:
        raise InvalidInput(f"fit: {n} points; a line with an uncertainty needs at least {MIN_POINTS}")
    x, y = np.log(v), np.log(dh)
    if np.ptp(x) <= _DISTINCT_RTOL * max(1.0, float(np.abs(x).max())):
        raise InvalidInput(f"fit: every point has the same speed ({v[0]:.6g} mm/s); need at least two distinct speeds")

    x_mean, y_mean = x.mean(), y.mean()
    sxx = float(np.sum((x - x_mean) ** 2))
    a = float(np.sum((x - x_mean) * (y - y_mean)) / sxx)
    b = float(y_mean - a * x_mean)
    if not a < 0:
        raise InvalidInput(
            f"fit: slope a = {a:.6g} is not negative: in this data the height does not decrease with speed, "
            "so it cannot be a deposition model (check the speed and height columns)"
        )
    residual = y - (a * x + b)
    s2 = float(residual @ residual) / (n - 2)
    covariance = s2 * np.array(
        [[1.0 / sxx, -x_mean / sxx], [-x_mean / sxx, 1.0 / n + x_mean**2 / sxx]]
    )
    rmse = float(np.sqrt(np.mean((dh - np.exp(b + a * x)) ** 2)))
    return DepositionModel(
        material=material,
        feed_ipm=feed_ipm,
        a=a,
        b=b,
        v_min_mm_s=float(v.min()),
        v_max_mm_s=float(v.max()),
        rmse_mm=rmse,
        covariance_ab=covariance,
        n_points=n,
        source=source,
    )


@dataclass(frozen=True, eq=False)
class IdentificationSchedule:
    """Torch speed of every layer of an identification print, in weld order, base layers first.

    speeds_mm_s (n_layers,) mm/s; base (n_layers,) bool: True for a base layer (welded, not measured).
    """

    speeds_mm_s: np.ndarray
    base: np.ndarray

    def __post_init__(self):
        speeds = np.array(self.speeds_mm_s, dtype=float)
        base = np.array(self.base, dtype=bool)
        if speeds.ndim != 1 or base.shape != speeds.shape:
            raise InvalidInput(f"identification schedule: speeds {speeds.shape} and base flags {base.shape} must be equal 1-D")
        if not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
            raise InvalidInput("identification schedule: every speed must be finite and > 0 mm/s")
        speeds.flags.writeable = False
        base.flags.writeable = False
        object.__setattr__(self, "speeds_mm_s", speeds)
        object.__setattr__(self, "base", base)

    @property
    def n_layers(self) -> int:
        return len(self.speeds_mm_s)

    @property
    def n_base_layers(self) -> int:
        return int(self.base.sum())

    @property
    def measured_speeds_mm_s(self) -> np.ndarray:
        """Speeds (mm/s) of the layers that are measured and fitted (the non-base layers)."""
        return self.speeds_mm_s[~self.base]


def _positive(name: str, value, unit: str) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InvalidInput(f"identification schedule: {name} = {value} {unit} must be finite and > 0")
    return value


def _count(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise InvalidInput(f"identification schedule: {name} = {value!r} must be an integer >= {minimum}")
    return int(value)


def identification_schedule(
    base_layers: int = 2,
    start: float = 20.0,
    stop: float = 2.0,
    step: float = 2.0,
    layers_per_speed: int = 2,
    *,
    base_speed_mm_s: float = 5.0,
) -> IdentificationSchedule:
    """The paper's identification print: `base_layers` base layers, then speeds start, start -/+ step, ...,
    stop (mm/s, both ends included), each held for `layers_per_speed` layers, at constant feed rate.

    `step` (mm/s, > 0) must divide |stop - start|; start > stop sweeps down (as the paper), start < stop up.
    base_speed_mm_s: the paper does not give the base layers' speed; 5 mm/s (its baseline operating speed)
    is an assumption, so pass the cell's own value.
    """
    base_layers = _count("base_layers", base_layers, 0)
    layers_per_speed = _count("layers_per_speed", layers_per_speed, 1)
    start = _positive("start", start, "mm/s")
    stop = _positive("stop", stop, "mm/s")
    step = _positive("step", step, "mm/s")
    base_speed = _positive("base_speed_mm_s", base_speed_mm_s, "mm/s")
    if start == stop:
        raise InvalidInput(f"identification schedule: start = stop = {start} mm/s gives one speed; a fit needs two or more")
    intervals = abs(stop - start) / step
    n_speeds = round(intervals) + 1
    if abs(intervals - round(intervals)) > 1e-9 * max(1.0, intervals):
        raise InvalidInput(
            f"identification schedule: step {step} mm/s does not divide the sweep {start} -> {stop} mm/s "
            f"({intervals:.6g} steps); choose a step that lands on stop"
        )
    direction = -1.0 if stop < start else 1.0
    sweep = start + direction * step * np.arange(n_speeds)
    sweep[-1] = stop  # exact end point
    speeds = np.concatenate([np.full(base_layers, base_speed), np.repeat(sweep, layers_per_speed)])
    base = np.arange(len(speeds)) < base_layers
    return IdentificationSchedule(speeds, base)


def fit_from_schedule(
    schedule: IdentificationSchedule,
    layer_heights_mm,
    *,
    material: str,
    feed_ipm: float,
    source: str = "fit",
) -> DepositionModel:
    """Fit to one measured mean deposited height (mm) per layer of `schedule` (base layers included, and
    ignored), so base layers cannot be misaligned with the speeds."""
    heights = np.asarray(layer_heights_mm, dtype=float)
    if heights.shape != schedule.speeds_mm_s.shape:
        raise InvalidInput(
            f"fit: {heights.shape} layer heights for a schedule of {schedule.n_layers} layers "
            f"({schedule.n_base_layers} base); give one height per layer, base layers included"
        )
    return fit_deposition_model(
        schedule.measured_speeds_mm_s, heights[~schedule.base], material=material, feed_ipm=feed_ipm, source=source
    )


__all__ = [
    "IdentificationSchedule",
    "fit_deposition_model",
    "fit_from_schedule",
    "identification_schedule",
]
