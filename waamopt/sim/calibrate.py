"""Open-loop runs of the simulated plant without the robots, and the calibration of a scenario against the
published open-loop statistics (mean per-layer height STD with and without edges; docs/simulation.md).

The wall is synthetic here (straight layers along x, build direction +z, travel direction alternating) and
the torch moves at a constant speed with short ramps: the plant sees the same inputs as from planned
trajectories, without IK or retiming. Heights go through the same HeightProfile metrics as scans.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
from scipy.optimize import least_squares

from ..process.deposition import DepositionModel
from ..slicing.layer import Layer
from ..units import MM
from .plant import SimulatedPlant, TorchMotion
from ..scenario import ScenarioSpec


def wall_layers(n_layers: int, layer_height: float, length: float = 0.065, base_layers: int = 2,
                spacing: float = 1e-3) -> list[Layer]:
    """A straight wall along x centred on the origin: n_layers layers (m), every other one reversed."""
    x = np.linspace(-length / 2, length / 2, int(round(length / spacing)) + 1)
    layers = []
    for i in range(n_layers):
        xs = x if i % 2 == 0 else x[::-1]
        points = np.column_stack([xs, np.zeros_like(xs), np.full_like(xs, (i + 1) * layer_height)])
        layers.append(Layer(i, points, np.tile([0.0, 0.0, 1.0], (len(xs), 1)), np.full(len(xs), layer_height),
                            base=i < base_layers))
    return layers


@dataclass(frozen=True)
class OpenLoopStats:
    """Mean over the layers above the base of the per-layer height STD (m), with and without edges; the
    per-layer values; the mean layer height error against the plan at the top layer (m)."""

    mean_std: float
    mean_std_core: float
    per_layer_std: tuple[float, ...]
    per_layer_std_core: tuple[float, ...]
    top_error: float

    def as_mm(self) -> dict:
        return {"mean_std_mm": round(self.mean_std / MM, 4), "mean_std_core_mm": round(self.mean_std_core / MM, 4),
                "top_layer_mean_error_mm": round(self.top_error / MM, 4)}


def open_loop(scenario: ScenarioSpec, model: DepositionModel, speed: float, layers: Sequence[Layer],
              bead_width: float = 4e-3, seed: Optional[int] = None, edge_length: float = 7.5e-3) -> OpenLoopStats:
    """Weld `layers` at a constant torch speed (m/s) on a fresh plant and measure each layer's truth."""
    plant = SimulatedPlant(model, scenario.plant, bead_width, scenario.seed if seed is None else seed)
    stds, cores, last = [], [], None
    for layer in layers:
        done = plant.deposit(layer, TorchMotion.constant_speed(layer.length, speed))
        if layer.base:
            continue
        metrics = done.profile(edge_length=edge_length).metrics()
        stds.append(metrics.std)
        cores.append(metrics.std_core)
        last = metrics
    return OpenLoopStats(float(np.mean(stds)), float(np.mean(cores)), tuple(stds), tuple(cores),
                         float(last.mean - layers[-1].points[0, 2]))


def scaled(scenario: ScenarioSpec, edge_scale: float, noise_scale: float) -> ScenarioSpec:
    """The scenario with its arc start / stop amplitudes and its noise STD multiplied."""
    p = scenario.plant
    plant = p.model_copy(update={"arc_start_mm": p.arc_start_mm * edge_scale, "arc_stop_mm": p.arc_stop_mm * edge_scale,
                                 "noise_mm": p.noise_mm * noise_scale})
    return scenario.model_copy(update={"plant": plant})


def calibrate(scenario: ScenarioSpec, model: DepositionModel, speed: float, n_layers: int, layer_height: float,
              target_std: float, target_std_core: float, seeds: Sequence[int] = tuple(range(8)),
              seed_candidates: Sequence[int] = tuple(range(32)), bead_width: float = 4e-3) -> tuple[ScenarioSpec, dict]:
    """Scale the edge amplitudes and the noise STD of `scenario` so that the open-loop mean STD with and
    without edges, averaged over `seeds`, hit the targets (m); then pick as the scenario's seed the
    candidate whose own run comes closest to both targets (a typical realisation, not a lucky average).
    Returns the calibrated scenario and a report (expected values over the seeds, the chosen seed's)."""
    layers = wall_layers(n_layers, layer_height)

    def stats(sc: ScenarioSpec, seed_list) -> np.ndarray:
        runs = [open_loop(sc, model, speed, layers, bead_width, seed) for seed in seed_list]
        return np.array([np.mean([r.mean_std for r in runs]), np.mean([r.mean_std_core for r in runs])])

    targets = np.array([target_std, target_std_core])

    def residual(x):
        return np.log(stats(scaled(scenario, np.exp(x[0]), np.exp(x[1])), seeds) / targets)

    fit = least_squares(residual, np.zeros(2), diff_step=1e-3, xtol=1e-6, ftol=1e-6)
    calibrated = scaled(scenario, float(np.exp(fit.x[0])), float(np.exp(fit.x[1])))
    p = calibrated.plant
    plant = p.model_copy(update={"arc_start_mm": round(p.arc_start_mm, 4), "arc_stop_mm": round(p.arc_stop_mm, 4),
                                 "noise_mm": round(p.noise_mm, 4)})
    calibrated = calibrated.model_copy(update={"plant": plant})
    expected = stats(calibrated, seeds)

    def miss(seed):
        run = open_loop(calibrated, model, speed, layers, bead_width, seed)
        return max(abs(run.mean_std / target_std - 1), abs(run.mean_std_core / target_std_core - 1))

    calibrated = calibrated.model_copy(update={"seed": int(min(seed_candidates, key=miss))})
    own = open_loop(calibrated, model, speed, layers, bead_width)
    report = {"targets_mm": [round(float(v) / MM, 4) for v in targets],
              "expected_over_seeds_mm": [round(float(v) / MM, 4) for v in expected], "seeds": list(seeds),
              "own_seed": calibrated.seed, "own_seed_mm": [round(own.mean_std / MM, 4), round(own.mean_std_core / MM, 4)],
              "top_layer_mean_error_mm": round(own.top_error / MM, 4),
              "arc_start_mm": p.arc_start_mm, "arc_stop_mm": p.arc_stop_mm, "noise_mm": p.noise_mm,
              "layers": n_layers, "speed_mm_s": round(speed / MM, 4), "layer_height_mm": round(layer_height / MM, 4)}
    return calibrated, report
