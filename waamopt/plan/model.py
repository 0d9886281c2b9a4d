"""The plan as a typed value: every motion of a part on a cell in execution order (`PlanStep`), what it was
planned from, and what the stages after planning ask of it (`Plan.welds()`, `Plan.weld_of(layer)`, ...)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..cell import Cell
from ..cell.collision import CollisionReport
from ..part import Part
from ..paths import JointPath, MotionKind
from ..problem import Problem
from ..retiming import Trajectory
from ..slicing.layer import Layer
from ..units import MM

SLOWDOWN_TOLERANCE = 0.03  # a weld whose torch runs more than this below its command is reported


@dataclass(frozen=True, eq=False)
class PlanStep:
    """One motion of the plan: its joint path, its timed trajectory and its collision report."""

    layer: int
    kind: MotionKind
    path: JointPath
    trajectory: Trajectory
    collision: CollisionReport
    solve_time: float = 0.0  # s spent resolving this path's joints (weld and scan paths)

    def __post_init__(self):
        object.__setattr__(self, "kind", MotionKind.of(self.kind, f"plan step (layer {self.layer})"))


@dataclass(frozen=True, eq=False)
class SceneStep:
    """One timed motion as a drawing reads it: its layer, kind and trajectory (`duration`, `at(t)`, `q`, `s`)."""

    layer: int
    kind: MotionKind
    trajectory: object  # retiming.Trajectory, or a replayed motion with the same interface

    def __post_init__(self):
        object.__setattr__(self, "kind", MotionKind.of(self.kind, f"scene step (layer {self.layer})"))


@dataclass(frozen=True, eq=False)
class PlanScene:
    """What the 3D view draws: the cell, the motions in order, the layers (part frame) they deposit, the
    bead width and scan standoff (m), the part's mesh if known. A Plan's (`Plan.scene`) or a job replay's."""

    name: str
    cell: Cell
    steps: tuple[SceneStep, ...]
    layers: tuple[Layer, ...]
    bead_width: float
    scan_standoff: float
    mesh: object = None  # trimesh.Trimesh in the part frame, or None


@dataclass(frozen=True, eq=False)
class Plan:
    """The planned part: layers (part frame), every motion in execution order, and what it cost."""

    problem: Problem
    cell: Cell
    part: Part  # placed on the positioner
    layers: tuple[Layer, ...]
    steps: tuple[PlanStep, ...]
    nominal_speed: float  # m/s
    speed_range: tuple[float, float]  # m/s, the caps
    thickness_range: tuple[float, float]  # m
    timings: dict  # stage -> s
    solver_stats: dict = field(default_factory=dict)

    # ----- what the stages after planning ask -----
    @property
    def name(self) -> str:
        return self.problem.name

    @property
    def scanning(self) -> bool:
        """True if the plan scans its layers (its cell has a scanning robot): closed-loop capable. False for a
        weld-only cell: the plan, and its jobs, are open loop."""
        return self.cell.scans

    @property
    def scan_standoff(self) -> float:
        """The scanner's standoff from the layer it scans (m)."""
        return self.problem.spec.process.scan_standoff_mm * MM

    def steps_of(self, kind: MotionKind) -> tuple[PlanStep, ...]:
        """The motions of this kind, in execution order."""
        return tuple(step for step in self.steps if step.kind is kind)

    def welds(self) -> tuple[PlanStep, ...]:
        """The weld motions (one per weld pass; a continuous part: one along the helix), in order."""
        return self.steps_of(MotionKind.WELD)

    def scans(self) -> tuple[PlanStep, ...]:
        """The scan motions (none on a weld-only cell), in order."""
        return self.steps_of(MotionKind.SCAN)

    def layer_steps(self, layer: int) -> tuple[PlanStep, ...]:
        """The motions of layer (pass) `layer`, in execution order: the moves, weld and scan that make it."""
        return tuple(step for step in self.steps if step.layer == layer)

    def weld_of(self, layer: int) -> Optional[PlanStep]:
        """The weld of layer (pass) `layer`, None if the plan does not weld it."""
        return next((step for step in self.welds() if step.layer == layer), None)

    def scan_of(self, layer: int) -> Optional[PlanStep]:
        """The scan of layer (pass) `layer`, None if the plan does not scan it."""
        return next((step for step in self.scans() if step.layer == layer), None)

    def planned_layers(self) -> set[int]:
        """The indices of the layers (passes) the plan welds."""
        return {step.layer for step in self.welds()}

    @property
    def cycle_time(self) -> float:
        """Total duration of all motions (s), welding and scanning included (no dwell or cooling)."""
        return float(sum(step.trajectory.duration for step in self.steps))

    def scene(self) -> PlanScene:
        """The plan as the 3D view draws it."""
        return PlanScene(self.name, self.cell, tuple(SceneStep(s.layer, s.kind, s.trajectory) for s in self.steps),
                         self.layers, self.part.bead_width, self.scan_standoff, self.part.mesh)

    # ----- the summary -----
    def _where(self, index: int) -> dict:
        """The level and region of the layer (weld pass) with this index, for the summary."""
        if not 0 <= index < len(self.layers):
            return {}
        return {"level": self.layers[index].level, "region": self.layers[index].region}

    def torch_slowdowns(self, tolerance: float = SLOWDOWN_TOLERANCE, edge: float = 0.01) -> list[dict]:
        """Per weld pass whose timed motion runs the torch more than `tolerance` (relative) below its command
        somewhere away from its ends (`edge`, m): where (part frame, mm) and how slow, the worst point of each.
        A blended corner the cell cannot turn through at the weld speed shows here (the bead grows taller
        there): the part's `stop_turn_deg` below that corner's turn welds it stop-turn-go instead."""
        out = []
        for step in self.welds():
            tr, layer = step.trajectory, self.layers[step.layer]
            command = tr.speeds.at(tr.s - tr.path.s[0])
            inside = (tr.s > tr.path.s[0] + edge) & (tr.s < tr.path.s[-1] - edge)
            slow = np.where(inside, 1.0 - tr.sd / command, 0.0)
            i = int(np.argmax(slow))
            if slow[i] > tolerance:
                at = np.interp(tr.s[i] - tr.path.s[0], layer.arclength, np.arange(len(layer.points)))
                point = layer.points[int(round(at)) % len(layer.points)]
                out.append({"layer": step.layer, **self._where(step.layer),
                            "at_mm": [round(float(v) / MM, 2) for v in point],
                            "speed_mm_s": round(float(tr.sd[i]) / MM, 3), "command_mm_s": round(float(command[i]) / MM, 3)})
        return out

    def summary(self) -> dict:
        """Plain data for the plan summary JSON."""
        cell = self.cell
        q_all = np.concatenate([step.trajectory.q for step in self.steps])
        margin = np.minimum(q_all - cell.lower, cell.upper - q_all).min(axis=0)
        closest = min((s.collision for s in self.steps), key=lambda r: r.min_distance)
        welds = self.welds()
        return {
            "problem": self.problem.name,
            "part": self.part.name,
            "cell": cell.name,
            "cell_file": str(cell.source),
            "scanning": self.scanning,  # False: a weld-only cell, an open-loop plan (no scan steps)
            "mode": self.part.mode,
            "material": self.part.material,
            "feed_ipm": self.part.feed_ipm,
            "layers": len({layer.level for layer in self.layers}),  # levels (several regions: several passes each)
            "passes": len(self.layers),
            "placement_yaw_deg": round(math.degrees(math.atan2(self.part.X_S_part[1, 0], self.part.X_S_part[0, 0])), 3),
            "bead_width_mm": round(self.part.bead_width / MM, 4),
            "scan_standoff_mm": self.problem.spec.process.scan_standoff_mm,
            "nominal_speed_mm_s": round(self.nominal_speed / MM, 4),
            "speed_caps_mm_s": [round(v / MM, 4) for v in self.speed_range],
            "thickness_range_mm": [round(v / MM, 4) for v in self.thickness_range],
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
            "cycle_time_s": round(self.cycle_time, 3),
            "weld_time_s": round(sum(s.trajectory.duration for s in welds), 3),
            "joint_limit_margin_deg": {j.group + "." + j.name: round(math.degrees(m), 3) for j, m in zip(cell.joints, margin)},
            "min_joint_limit_margin_deg": round(math.degrees(margin.min()), 3),
            "min_collision_distance_mm": round(closest.min_distance / MM, 3),
            "closest_pair": str(closest.closest) if closest.closest else None,
            "max_speed_shortfall_mm_s": round(max((float(np.max(s.trajectory.shortfall, initial=0)) for s in welds), default=0.0) / MM, 4),
            "torch_slowdowns": self.torch_slowdowns(),
            "solver": self.solver_stats,
            "steps": [
                {"layer": s.layer, **self._where(s.layer), "kind": s.kind.value, "samples": len(s.path.s),
                 "duration_s": round(s.trajectory.duration, 4), "min_distance_mm": round(s.collision.min_distance / MM, 3)}
                for s in self.steps
            ],
        }

