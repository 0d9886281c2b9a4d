"""What a closed-loop run is judged by, from the plant's ground truth (m inside, mm in `as_mm`).

Per layer, on 1 mm bins along the weld path (arc length from arc on), with the deviation e of the true top
from the layer's planned top along its build direction:

- std / std_core: the STD of e over the layer, with and without the edges (7.5 mm from arc on / off);
  for planar layers this is the STD of the layer height the paper reports;
- rmse: the tracking error, RMSE of e - e_ref with e_ref the interior mean deviation of the layer below
  (the layer's desired top is the measured mean of the layer below plus the layer height: the paper's h_d);
- mean: the interior mean of e (how far the part lags its plan);
- plan_rmse: the RMSE of e itself (the error to the planned top, edges included).

The run's figures are means over the layers above the base; against the plan: plan_mean (the mean of the
layers' means), plan_rmse (the RMS over the layers) and final_mean (the last layer's mean).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional, Sequence

import numpy as np

EDGE = 7.5e-3  # m
BIN = 1e-3  # m


@dataclass(frozen=True)
class LayerMetrics:
    """One layer's figures (m): see the module docstring."""

    index: int
    base: bool
    std: float
    std_core: float
    rmse: float
    mean: float
    measured_std: Optional[float] = None  # the same STD from the scan's height profile (None: not scanned)
    measured_std_core: Optional[float] = None
    plan_rmse: float = math.nan  # RMSE of e against the planned top (stored runs of earlier versions: NaN)
    measured_mean: Optional[float] = None  # the interior mean deviation the scan measured (None: not scanned)

    def as_json(self) -> dict:
        return {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, data: dict) -> "LayerMetrics":
        return cls(**{k: (math.nan if v is None and k in ("std", "std_core", "rmse", "mean", "plan_rmse") else v)
                      for k, v in data.items()})


def binned(s: np.ndarray, values: np.ndarray, length: float, closed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Bin centres (m) every ~1 mm over [0, length] and the mean of `values` in each (empty bins dropped)."""
    n = max(1, int(round(length / BIN)))
    edges = np.linspace(0.0, length, n + 1)
    k = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, n - 1)
    counts = np.bincount(k, minlength=n)
    sums = np.bincount(k, values, minlength=n)
    keep = counts > 0
    return (0.5 * (edges[1:] + edges[:-1]))[keep], sums[keep] / counts[keep]


def deviation_metrics(index: int, base: bool, s: np.ndarray, deviation: np.ndarray, length: float,
                      reference: float, edges: bool = True) -> LayerMetrics:
    """LayerMetrics of a deviation profile along a path of `length` (m); `reference` the interior mean
    deviation of the layer below (NaN: none, rmse against the layer's own plan); `edges`: the path has arc
    on / off ends (False for a helix turn in the middle of the build)."""
    centres, e = binned(np.asarray(s, float), np.asarray(deviation, float), length)
    edge = ((centres < EDGE) | (centres > length - EDGE)) if edges else np.zeros(len(centres), dtype=bool)
    core = e[~edge] if (~edge).any() else e
    ref = 0.0 if not math.isfinite(reference) else reference
    return LayerMetrics(index, base, float(e.std()), float(core.std()), float(np.sqrt(np.mean((e - ref) ** 2))),
                        float(core.mean()), plan_rmse=float(np.sqrt(np.mean(e ** 2))))


def truth_metrics(done, reference: float) -> LayerMetrics:
    """LayerMetrics of a DepositedLayer (the plant's truth)."""
    return deviation_metrics(done.index, done.layer.base, done.s, done.deviation, float(done.frame.length), reference)


@dataclass(frozen=True)
class RunFigures:
    """Means over the layers above the base (m)."""

    std: float
    std_core: float
    rmse: float
    final_mean: float
    layers: int
    plan_mean: float = math.nan
    plan_rmse: float = math.nan

    @classmethod
    def of(cls, metrics: Sequence[LayerMetrics]) -> "RunFigures":
        part = [m for m in metrics if not m.base]
        if not part:
            return cls(math.nan, math.nan, math.nan, math.nan, len(metrics))
        return cls(float(np.mean([m.std for m in part])), float(np.mean([m.std_core for m in part])),
                   float(np.mean([m.rmse for m in part])), part[-1].mean, len(metrics),
                   float(np.mean([m.mean for m in part])), float(np.sqrt(np.mean([m.plan_rmse ** 2 for m in part]))))


def improvement(baseline: float, value: float) -> Optional[float]:
    """Percentage improvement of `value` over `baseline` (lower is better), rounded to 0.1 %."""
    if not (math.isfinite(baseline) and math.isfinite(value)) or baseline <= 0:
        return None
    return round(100.0 * (1.0 - value / baseline), 1)
