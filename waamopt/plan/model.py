"""The plan as a typed value: every motion of a part on a cell in execution order (`PlanStep`), what it was
planned from, and what the stages after planning ask of it (`Plan.welds()`, `Plan.weld_of(layer)`, ...)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Optional

import numpy as np

from ..cell import Cell
from ..cell.collision import CLEARANCE_KINDS, HEADLINE_KINDS, CollisionReport
from ..part import Part
from ..paths import JointPath, MotionKind, SpeedProfile
from ..problem import Problem
from ..retiming import Trajectory
from ..slicing.layer import Layer
from ..units import MM

CORNER_TURN = 20.0  # deg: a slowdown where the travel direction turns more than this is at a corner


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


@dataclass(frozen=True)
class ClearanceMark:
    """A clearance the view marks: its kind (CLEARANCE_KINDS), the pair, its distance (m), the plan time (s) at
    which it is that close and the pair's closest points (2, 3) in the world frame (m)."""

    kind: str
    pair: str
    distance: float
    t: float
    points: np.ndarray


@dataclass(frozen=True, eq=False)
class PlanScene:
    """What the 3D view draws: the cell, the motions in order, the layers (part frame) they deposit, the
    bead width and scan standoff (m), the part's mesh if known. A Plan's (`Plan.scene`) or a job replay's.
    `bead_speeds`: per welded layer (pass index) its planned speed command (the beads are coloured by it, on
    the scale of `speed_range`, m/s); `marks`: the clearances that matter, marked where and when they are."""

    name: str
    cell: Cell
    steps: tuple[SceneStep, ...]
    layers: tuple[Layer, ...]
    bead_width: float
    scan_standoff: float
    mesh: object = None  # trimesh.Trimesh in the part frame, or None
    bead_speeds: Mapping[int, SpeedProfile] = field(default_factory=dict)
    speed_range: Optional[tuple[float, float]] = None
    marks: tuple[ClearanceMark, ...] = ()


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
        """The plan as the 3D view draws it: with each weld's speed command and the clearances that matter."""
        starts = plan_clock(self.steps)
        speeds = {step.layer: step.trajectory.speeds or step.path.speeds for step in self.welds()}
        marks = tuple(ClearanceMark(kind, near.pair, near.distance, self._time_of(i, near, starts), near.points)
                      for kind, (near, i) in self._closest_by_kind().items()
                      if kind in HEADLINE_KINDS and near.points is not None)
        return PlanScene(self.name, self.cell, tuple(SceneStep(s.layer, s.kind, s.trajectory) for s in self.steps),
                         self.layers, self.part.bead_width, self.scan_standoff, self.part.mesh,
                         {layer: profile for layer, profile in speeds.items() if profile is not None}, self.speed_range, marks)

    # ----- the summary -----
    def _where(self, index: int) -> dict:
        """The level and region of the layer (weld pass) with this index, for the summary."""
        if not 0 <= index < len(self.layers):
            return {}
        return {"level": self.layers[index].level, "region": self.layers[index].region}

    def torch_slowdowns(self, tolerance: Optional[float] = None, edge: float = 0.01) -> list[dict]:
        """Per weld pass whose timed motion runs the torch more than `tolerance` (relative; default the problem's
        acceptance.max_torch_slowdown) below its command somewhere away from its ends (`edge`, m): where (part
        frame, mm; the time into the weld, s) and how slow, the worst point of each. A blended corner the cell
        cannot turn through at the weld speed shows here (the bead grows taller there): its turn (deg) and the
        part's `stop_turn_deg` below it that welds it stop-turn-go instead."""
        tolerance = self.problem.spec.acceptance.max_torch_slowdown if tolerance is None else tolerance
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
                turn = corner_turn(layer, float(tr.s[i] - tr.path.s[0]), 2 * self.part.bead_width)
                corner = {} if turn < CORNER_TURN else {"turn_deg": round(turn, 1),
                                                        "stop_turn_deg": max(1.0, math.floor(turn) - 5.0)}
                out.append({"layer": step.layer, **self._where(step.layer), "t_s": round(float(tr.t[i]), 3),
                            "at_mm": [round(float(v) / MM, 2) for v in point],
                            "speed_mm_s": round(float(tr.sd[i]) / MM, 3), "command_mm_s": round(float(command[i]) / MM, 3),
                            **corner})
        return out

    def clearances(self) -> dict[str, Optional[dict]]:
        """Per kind of pair (CLEARANCE_KINDS), the closest pair over the plan, leaving out pairs a motion does
        not move relative to each other (CollisionReport.by_kind), and where: the pass (`layer`, as the
        summary counts them), its level and region, the motion, the plan time (s) and all of it as text.
        None: no pair of that kind within the clearance window (planning.clearance_window_mm)."""
        starts = plan_clock(self.steps)
        closest = self._closest_by_kind()
        out = {}
        for kind in CLEARANCE_KINDS:
            if kind not in closest:
                out[kind] = None
                continue
            near, i = closest[kind]
            step = self.steps[i]
            t = self._time_of(i, near, starts)
            layer = self.layers[step.layer].label if 0 <= step.layer < len(self.layers) else f"layer {step.layer}"
            out[kind] = {"distance_mm": round(near.distance / MM, 3), "pair": near.pair, "layer": step.layer,
                         **self._where(step.layer), "motion": step.kind.value, "t_s": round(t, 3),
                         "where": f"{layer}, {step.kind.value}, t = {t:.1f} s",
                         "points_mm": (np.asarray(near.points) / MM).round(3).tolist() if near.points is not None else None}
        return out

    def _closest_by_kind(self) -> dict:
        """Kind of pair -> (its closest Proximity over the plan, the index of its step), for the kinds found."""
        out = {}
        for i, step in enumerate(self.steps):
            for kind, near in step.collision.by_kind.items():
                if kind not in out or near.distance < out[kind][0].distance:
                    out[kind] = (near, i)
        return out

    def _time_of(self, i: int, near, starts) -> float:
        """The plan time (s) of a Proximity of step i."""
        t = self.steps[i].trajectory.t
        return float(starts[i] + t[min(near.sample, len(t) - 1)])

    def summary(self) -> dict:
        """Plain data for the plan summary JSON."""
        cell = self.cell
        q_all = np.concatenate([step.trajectory.q for step in self.steps])
        margin = np.minimum(q_all - cell.lower, cell.upper - q_all).min(axis=0)
        window = max(step.collision.max_distance for step in self.steps)
        clearances = self.clearances()
        headline = [(kind, clearances[kind]) for kind in HEADLINE_KINDS if clearances[kind] is not None]
        closest = min(headline, key=lambda entry: entry[1]["distance_mm"]) if headline else None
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
            # the clearance that matters (HEADLINE_KINDS; the window's value if nothing is nearer) and where
            "min_collision_distance_mm": round(closest[1]["distance_mm"] if closest else window / MM, 3),
            "closest_pair": f"{closest[1]['pair']} ({CLEARANCE_KINDS[closest[0]]}) at {closest[1]['where']}" if closest else None,
            "clearances": clearances,
            "clearance_window_mm": round(window / MM, 3),
            "max_speed_shortfall_mm_s": round(max((float(np.max(s.trajectory.shortfall, initial=0)) for s in welds), default=0.0) / MM, 4),
            "torch_slowdowns": self.torch_slowdowns(),
            "solver": self.solver_stats,
            "steps": [
                {"layer": s.layer, **self._where(s.layer), "kind": s.kind.value, "samples": len(s.path.s),
                 "duration_s": round(s.trajectory.duration, 4), "clearance_mm": round(s.collision.clearance / MM, 3)}
                for s in self.steps
            ],
        }


def plan_clock(steps) -> np.ndarray:
    """Start time (s) of every step on the plan clock, plus the end of the plan: (len(steps) + 1,)."""
    return np.concatenate([[0.0], np.cumsum([step.trajectory.duration for step in steps])])


def clearances_text(clearances: dict, window_mm: float) -> str:
    """The summary's clearances (`Plan.clearances`) that matter as one line: each kind found within the
    window with its distance, pair and where; the kinds beyond the window together."""
    near = [f"{CLEARANCE_KINDS[kind]} {c['distance_mm']:.1f} mm ({c['pair']}, {c['where']})"
            for kind in HEADLINE_KINDS if (c := clearances.get(kind)) is not None]
    far = [CLEARANCE_KINDS[kind] for kind in HEADLINE_KINDS if clearances.get(kind) is None]
    beyond = f"{', '.join(far)}: beyond {window_mm:g} mm (planning.clearance_window_mm)" if far else ""
    return "; ".join(near + ([beyond] if beyond else []))


def corner_turn(layer: Layer, s: float, span: float) -> float:
    """How far (deg) the layer's travel direction turns between `span` (m) of arclength before and after
    path position s (m): a blended corner's whole turn. A closed loop wraps around."""
    points, arclength, length = np.asarray(layer.points), layer.arclength, layer.length

    def direction(at: float) -> np.ndarray:
        if layer.closed:
            at %= length
        at = float(np.clip(at, 0.0, arclength[-1]))
        i = int(np.clip(np.searchsorted(arclength, at, side="right") - 1, 0, len(points) - 1))
        j = (i + 1) % len(points) if layer.closed else min(i + 1, len(points) - 1)
        i = i if i != j else max(i - 1, 0)
        d = points[j] - points[i]
        return d / max(np.linalg.norm(d), 1e-12)

    cos = float(np.clip(direction(s - span) @ direction(s + span), -1.0, 1.0))
    return math.degrees(math.acos(cos))
