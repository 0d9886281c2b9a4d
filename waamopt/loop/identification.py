"""Model identification in the loop: the paper's identification print on the simulated process, fitted from
its scans.

Two base layers, then the torch speed 20 -> 2 mm/s in 2 mm/s steps, two layers each, at the part's feed rate
(`process.identification_schedule`). Every layer is welded along the plan's weld motion retimed at its speed,
scanned along the plan's scan motion by the simulated scanner and measured through the scan chain
(HeightProfile); its deposited height is the interior mean of its measured top minus the measured top of the
layer below (edges excluded: the arc on / off transients are not the model's). `fit_from_schedule` fits
ln(dh) = a ln(v) + b with its covariance.

The layers are not where the plan put them (a 20 mm/s layer is 1 mm, a 2 mm/s layer 4 mm), so each layer's
target curve is the planned one moved to the layer below's measured mean top plus the library model's guess
(only the scan's search window depends on it, not the fit). The weld and scan joint motions stay the plan's,
and layers beyond the plan's last reuse its motions: the simulated plant has no torch-to-work-distance effect
and the scanner's standoff window (65-125 mm) covers offsets up to 30 mm (beyond, the scan is refused:
ScanError); a real identification print needs its own plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import InvalidInput, ScanError
from ..paths import SpeedProfile
from ..plan import Plan, plan_part
from ..problem import Problem, load_problem
from ..process import DepositionModel, IdentificationSchedule, fit_from_schedule, identification_schedule
from ..retiming import retime
from ..scanning import ScanSettings, height_profile
from ..sim import SimulatedScanner
from ..slicing.layer import Layer
from ..units import MM
from .result import loop_context


@dataclass(frozen=True, eq=False)
class Identification:
    """The fitted model (with covariance), the schedule, the measured deposited height per layer (mm, base
    layers NaN), and the plant's true coefficients (a, b) it should recover."""

    model: DepositionModel
    schedule: IdentificationSchedule
    heights_mm: np.ndarray
    true_ab: tuple[float, float]

    def sigmas_off(self) -> tuple[float, float]:
        """How many standard errors the fit's (a, b) lie from the true ones."""
        se_a, se_b = self.model.standard_errors
        return (abs(self.model.a - self.true_ab[0]) / se_a, abs(self.model.b - self.true_ab[1]) / se_b)

    def as_json(self) -> dict:
        se = self.model.standard_errors
        return {"a": self.model.a, "b": self.model.b, "se_a": se[0], "se_b": se[1], "rmse_mm": self.model.rmse_mm,
                "true_a": self.true_ab[0], "true_b": self.true_ab[1], "sigmas_off": list(self.sigmas_off()),
                "speeds_mm_s": self.schedule.speeds_mm_s.tolist(),
                "heights_mm": [None if not math.isfinite(h) else round(float(h), 5) for h in self.heights_mm]}


def _moved(layer: Layer, z: float, index: int, base: bool) -> Layer:
    """`layer` moved to mean height z (m) as layer `index` of the print."""
    points = np.array(layer.points, dtype=float)
    points[:, 2] += z - float(np.mean(points[:, 2]))
    return Layer(index, points, layer.normals, layer.thickness, layer.closed, layer.helical, base)


def identify_in_loop(problem, plan: Optional[Plan] = None, seed: int = 0, schedule: Optional[IdentificationSchedule] = None,
                     base_speed_mm_s: Optional[float] = None) -> Identification:
    """Print the identification schedule on the simulated process of `problem` (a planar step-wise part; layer
    j is welded and scanned along the motions of planned layer j, or of the last planned layer beyond the
    plan) and fit the deposition model from the scans."""
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    if plan is None:
        plan = plan_part(problem)
    base_speed = base_speed_mm_s or plan.nominal_speed / MM
    schedule = schedule or identification_schedule(base_layers=2, base_speed_mm_s=base_speed)
    welds = {s.layer: s for s in plan.welds()}
    scans = {s.layer: s for s in plan.scans()}
    layers = [plan.layers[i] for i in sorted(welds)]
    if not layers or any(layer.closed or layer.helical for layer in layers) or set(scans) < set(welds):
        raise InvalidInput(f"identification of {problem.name}: needs a plan of open step-wise layers, each welded "
                           f"and scanned")
    scenario, model, plant = loop_context(problem, plan, seed)
    scanner = SimulatedScanner(plan.cell, scenario.scanner, scenario.seed)
    settings = ScanSettings(bin_width=1e-3)
    heights = np.full(schedule.n_layers, np.nan)
    below = None  # measured interior mean top of the layer below (m)
    for j, v_mm in enumerate(schedule.speeds_mm_s):
        planned = layers[min(j, len(layers) - 1)]
        guess = float(model.height_mm(v_mm, extrapolate=True)) * MM
        z = (below if below is not None else 0.0) + guess
        layer = _moved(planned, z, j, bool(schedule.base[j]))
        weld = welds[planned.index]
        length = float(weld.path.s[-1] - weld.path.s[0])
        trajectory = retime(weld.path, plan.cell, SpeedProfile.constant(length, v_mm * MM))
        plant.deposit(layer, trajectory)
        scan = scanner.scan(scans[planned.index].trajectory, plant.surface, j)
        try:
            profile = height_profile(scan, plan.cell, layer, settings=settings)
        except ScanError as exc:
            raise ScanError(f"identification layer {j} ({v_mm:g} mm/s): {exc}") from exc
        core = profile.valid & ~profile.edge
        top = float(np.mean(profile.height[core]))
        if below is not None and not schedule.base[j]:
            heights[j] = (top - below) / MM
        below = top
    measured = np.where(schedule.base, 1.0, heights)  # base layers are ignored by the fit
    fitted = fit_from_schedule(schedule, measured, material=plan.part.material, feed_ipm=plan.part.feed_ipm,
                               source=f"identification in the loop ({problem.name}, scenario {scenario.name})")
    return Identification(fitted, schedule, heights, (plant.a_true, plant.b_true))
