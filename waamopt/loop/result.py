"""What a closed-loop run is and shares, below the step-wise and continuous runners: its result
(`LoopResult`), its context (scenario, model, plant), speed caps, stored metadata and the distance to CAD."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import trimesh.intersections

from ..errors import InvalidInput, ScanError
from ..paths import SpeedProfile
from ..plan import Plan
from ..problem import Problem
from ..process import deposition_model
from ..scanning import distance_to_cad
from ..sim import SimulatedPlant, problem_scenario
from ..speed import SpeedCaps
from ..units import MM
from .metrics import LayerMetrics, RunFigures
from .settings import LoopSettings
from .store import FORMAT, VERSION, plan_fingerprint, versions
from .strategies import CAP_NOTE

DRIFT_TOLERANCE = 1e-3  # m: a layer whose interior mean is farther from its planned top is reported


class StopRun(Exception):
    """Raised by a progress callback to stop a run after a layer (the stored layers stay resumable)."""


@dataclass(frozen=True, eq=False)
class LoopResult:
    """A finished run: per-layer metrics (truth), the commands each layer was welded with, the plant's
    deposited layers, the distance of the final part to CAD, times (s), notes (rescans, gaps), what the
    loop measured of each layer and each command's caps (the plots show them beside the truth)."""

    problem: str
    strategy: str
    seed: int
    mode: str
    metrics: tuple[LayerMetrics, ...]
    commands: tuple[SpeedProfile, ...]
    deposited: tuple = ()
    cad: object = None  # scanning.CadDistance
    time_s: float = 0.0
    plan_time_s: float = 0.0
    out: Optional[Path] = None
    notes: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)
    measured: tuple = ()  # per metrics entry: (s, deviation) m the scans gave (None: not measured)
    caps: tuple = ()  # per command: (v_min, v_max) m/s per segment of its caps (None: replayed)

    @property
    def figures(self) -> RunFigures:
        return RunFigures.of(self.metrics)

    @property
    def refused_scans(self) -> list[str]:
        """The notes of refused scan attempts (step-wise) and lost chunks (continuous)."""
        return [n for n in self.notes if "refused" in n or "a gap" in n]

    @property
    def blind_layers(self) -> list[str]:
        """The notes of layers whose next layer is welded without feedback (nominal speeds)."""
        return [n for n in self.notes if n.endswith("keeps nominal speeds")]

    @property
    def unclean_jobs(self) -> list[str]:
        """The notes of layers whose jobs do not replay clean (a real cell's update would refuse them)."""
        return [n for n in self.notes if "do not replay clean" in n]

    @property
    def capped(self) -> list[str]:
        """The notes of a law whose speeds sat on a cap over most of a pass for several layers in a row."""
        return [n for n in self.notes if CAP_NOTE in n]

    def warnings(self, drift_tolerance: float = DRIFT_TOLERANCE) -> list[str]:
        """What a process engineer must hear about this run: scans refused (or chunks lost), layers welded
        without feedback, layers whose jobs do not replay clean, speeds on a cap for several layers, layers
        farther than `drift_tolerance` (m) from their planned top."""
        out = []
        refused, blind, unclean, capped = self.refused_scans, self.blind_layers, self.unclean_jobs, self.capped
        if refused:
            out.append(f"{len(refused)} scan(s) refused or lost (first: {refused[0]})")
        if blind:
            out.append(f"{len(blind)} layer(s) welded without feedback (first: {blind[0]})")
        if unclean:
            out.append(f"{len(unclean)} layer(s) with jobs that do not replay clean (first: {unclean[0]})")
        if capped:
            out.append(f"{len(capped)} time(s) {CAP_NOTE} same speed cap for several layers (first: {capped[0]})")
        off = [m for m in self.metrics if not m.base and math.isfinite(m.mean) and abs(m.mean) > drift_tolerance]
        if off:
            worst = max(off, key=lambda m: abs(m.mean))
            out.append(f"{len(off)} layer(s) more than {drift_tolerance / MM:g} mm from their planned top (from layer "
                       f"{off[0].index}; worst layer {worst.index}: {worst.mean / MM:+.2f} mm)")
        return out

    def summary(self) -> dict:
        f = self.figures

        def mm(v):
            return None if v is None or not math.isfinite(v) else round(v / MM, 4)

        return {"problem": self.problem, "strategy": self.strategy, "seed": self.seed, "mode": self.mode,
                "height_std_mm": mm(f.std), "height_std_no_edges_mm": mm(f.std_core), "rmse_mm": mm(f.rmse),
                "final_mean_deviation_mm": mm(f.final_mean),
                "plan_error_mean_mm": mm(f.plan_mean), "plan_error_rmse_mm": mm(f.plan_rmse),
                "cad_mean_mm": mm(self.cad.mean) if self.cad is not None else None,
                "cad_max_mm": mm(self.cad.max) if self.cad is not None else None,
                "layers": f.layers, "time_s": round(self.time_s, 3), "plan_time_s": round(self.plan_time_s, 3),
                "scans_refused": len(self.refused_scans), "layers_without_feedback": len(self.blind_layers),
                "speeds_on_cap": len(self.capped),
                "warnings": self.warnings(), "notes": list(self.notes), **self.extra}


def loop_context(problem: Problem, plan: Plan, seed: int):
    """(scenario with the run's seed, library model, plant) of a run."""
    scenario = problem_scenario(problem)
    scenario = scenario.model_copy(update={"seed": scenario.seed + int(seed)})
    model = deposition_model(plan.part.material, plan.part.feed_ipm)
    plant = SimulatedPlant.from_scenario(scenario, model, plan.part.bead_width)
    return scenario, model, plant


def speed_caps(plan: Plan, settings: LoopSettings) -> SpeedCaps:
    return SpeedCaps(plan.speed_range[0], plan.speed_range[1], settings.acceleration)


def run_meta(problem: Problem, plan: Plan, strategy: str, seed: int, scenario, settings: LoopSettings, layers,
             replay_from) -> dict:
    return {"format": FORMAT, "version": VERSION, "problem": problem.name, "problem_file": str(problem.source),
            "strategy": strategy, "seed": int(seed), "scenario": json.loads(scenario.model_dump_json()),
            "settings": settings.as_json(), "plan": plan_fingerprint(plan, layers),
            "replay_from": None if replay_from is None else str(Path(replay_from).resolve()),
            "versions": versions()}


def cad_distance(plan: Plan, surface, last_layer):
    """Distance to CAD after ICP of the final part (the plant's surface) against the part's mesh, cut at the
    top of the last welded layer when the plan stops below the part's top (planning.max_layers)."""
    mesh = plan.part.mesh
    top = float(np.max(last_layer.points[:, 2]))
    if len(plan.layers) > last_layer.index + 1:
        mesh = trimesh.intersections.slice_mesh_plane(mesh, plane_normal=[0, 0, -1], plane_origin=[0, 0, top], cap=True)
    try:
        return distance_to_cad(surface.part_cloud(), mesh)
    except (ScanError, ValueError) as exc:  # pragma: no cover - a degenerate final part
        raise InvalidInput(f"distance to CAD of {plan.name}: {exc}") from exc
