"""The planning data flow, top to bottom: problem -> part -> layers -> tool paths -> joint paths ->
collision-checked, retimed trajectories (`plan_part`)."""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Callable, Optional

import numpy as np

from .cell import Cell, load_cell
from .cell.collision import CollisionChecker, CollisionReport, PartGeometry
from .errors import CollisionFound, InvalidInput, Unreachable, WaamError
from .paths import JointPath, SpeedProfile
from .problem import Problem
from .slicing.layer import Layer

MM = 1e-3


@dataclass(frozen=True, eq=False)
class PlanStep:
    """One motion of the plan: its joint path, its timed trajectory and its collision report."""

    layer: int
    kind: str  # "move", "approach", "weld", "retract", "scan"
    path: JointPath
    trajectory: object  # retiming.Trajectory
    collision: CollisionReport


@dataclass(frozen=True, eq=False)
class Plan:
    """The planned part: layers (part frame), every motion in execution order, and what it cost."""

    problem: Problem
    cell: Cell
    part: object  # the placed part.Part
    layers: tuple[Layer, ...]
    steps: tuple[PlanStep, ...]
    nominal_speed: float  # m/s
    speed_range: tuple[float, float]  # m/s, the caps
    thickness_range: tuple[float, float]  # m
    timings: dict  # stage -> s
    solver_stats: dict = field(default_factory=dict)

    @property
    def cycle_time(self) -> float:
        """Total duration of all motions (s), welding and scanning included (no dwell or cooling)."""
        return float(sum(step.trajectory.duration for step in self.steps))

    def summary(self) -> dict:
        """Plain data for the plan summary JSON."""
        cell = self.cell
        q_all = np.concatenate([step.trajectory.q for step in self.steps])
        margin = np.minimum(q_all - cell.lower, cell.upper - q_all).min(axis=0)
        closest = min((s.collision for s in self.steps), key=lambda r: r.min_distance)
        weld = [s for s in self.steps if s.kind == "weld"]
        return {
            "problem": self.problem.name,
            "part": self.part.name,
            "cell": cell.name,
            "mode": self.part.mode,
            "material": self.part.material,
            "feed_ipm": self.part.feed_ipm,
            "layers": len(self.layers),
            "placement_yaw_deg": round(math.degrees(math.atan2(self.part.X_S_part[1, 0], self.part.X_S_part[0, 0])), 3),
            "nominal_speed_mm_s": round(self.nominal_speed / MM, 4),
            "speed_caps_mm_s": [round(v / MM, 4) for v in self.speed_range],
            "thickness_range_mm": [round(v / MM, 4) for v in self.thickness_range],
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
            "cycle_time_s": round(self.cycle_time, 3),
            "weld_time_s": round(sum(s.trajectory.duration for s in weld), 3),
            "joint_limit_margin_deg": {j.group + "." + j.name: round(math.degrees(m), 3) for j, m in zip(cell.joints, margin)},
            "min_joint_limit_margin_deg": round(math.degrees(margin.min()), 3),
            "min_collision_distance_mm": round(closest.min_distance / MM, 3),
            "closest_pair": str(closest.closest) if closest.closest else None,
            "max_speed_shortfall_mm_s": round(max((float(np.max(s.trajectory.shortfall, initial=0)) for s in weld), default=0.0) / MM, 4),
            "solver": self.solver_stats,
            "steps": [
                {"layer": s.layer, "kind": s.kind, "samples": len(s.path.s), "duration_s": round(s.trajectory.duration, 4),
                 "min_distance_mm": round(s.collision.min_distance / MM, 3)}
                for s in self.steps
            ],
        }


class _Clock:
    def __init__(self):
        self.timings: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def speed_settings(problem: Problem, part) -> tuple[float, tuple[float, float], tuple[float, float]]:
    """Nominal torch speed, speed caps (m/s) and the layer thickness they allow (m), from the deposition
    model of the part's material and wire feed (the paper's caps [v_d / 1.5, min(2 v_d, 20)] by default)."""
    from .process import deposition_model

    model = deposition_model(part.material, part.feed_ipm)
    spec = problem.spec.process
    v_d = spec.torch_speed_mm_s or float(model.speed_mm_s(part.layer_height / MM))
    lo, hi = model.speed_range_mm_s
    v_min = spec.speed_min_mm_s or max(v_d / 1.5, lo)
    v_max = spec.speed_max_mm_s or min(2.0 * v_d, 20.0, hi)
    if not lo <= v_min < v_max <= hi:
        raise InvalidInput(f"{problem.source}: speed caps [{v_min:.3g}, {v_max:.3g}] mm/s must lie inside the model's "
                           f"identified range [{lo:.3g}, {hi:.3g}] mm/s ({part.material} at {part.feed_ipm:g} ipm)")
    if not v_min <= v_d <= v_max:
        raise InvalidInput(f"{problem.source}: nominal torch speed {v_d:.3g} mm/s is outside the caps [{v_min:.3g}, {v_max:.3g}] mm/s")
    thickness = (float(model.height_mm(v_max)) * MM, float(model.height_mm(v_min)) * MM)
    return v_d * MM, (v_min * MM, v_max * MM), thickness


def plate_radius(cell: Cell, frame: str) -> float:
    """Radius (m) of the largest disc on the build plate: from the cell's `plate` box, else 0.15 m."""
    link = cell.frame_specs[frame].link
    plates = [s for s in cell.shapes if s.link == link and s.kind == "box" and s.name.endswith("plate")]
    return min(plates[0].size[:2]) / 2 if plates else 0.15


def plan_part(problem: Problem, progress: Optional[Callable[[int, int], None]] = None) -> Plan:
    """Slice, place, resolve, check and retime every layer of a problem's part. Raises Unreachable or
    CollisionFound (naming the layer, the motion and the point or pair) when no placement works."""
    from .part import load_part, place, placement_candidates

    clock = _Clock()
    with clock.stage("load"):
        cell = load_cell(problem.cell_path)
        part = load_part(problem.part_path)
        if problem.mode is not None and problem.mode != part.mode:
            raise InvalidInput(f"{problem.source}: mode {problem.mode!r} does not fit part {part.name!r} (mode {part.mode!r})")
        nominal, caps, thickness = speed_settings(problem, part)
    placement = problem.spec.placement
    yaw = placement.yaw_deg if placement is not None else (None if part.yaw is None else math.degrees(part.yaw))
    offset = placement.offset_mm if placement is not None else tuple(v / MM for v in part.offset)
    candidates = [yaw] if yaw is not None else list(placement_candidates(part))
    table = _positioner_tcp(cell)
    failures = []
    for candidate in candidates:
        with clock.stage("place"):
            placed = place(part, yaw_deg=candidate, offset_mm=offset, plate_radius=plate_radius(cell, table))
        with clock.stage("slice"):
            from .slicing import slice_part

            layers = slice_part(placed, thickness)
        max_layers = problem.spec.planning.max_layers
        try:
            steps, stats = _plan_layers(problem, cell, placed, layers[:max_layers] if max_layers else layers,
                                        nominal, clock, progress)
        except (Unreachable, CollisionFound) as exc:
            failures.append((candidate, exc))
            if progress:
                progress(0, 0)
            continue
        return Plan(problem, cell, placed, tuple(layers), tuple(steps), nominal, caps, thickness,
                    dict(clock.timings, total=sum(clock.timings.values())), stats)
    if len(failures) == 1:
        raise failures[0][1]
    detail = "; ".join(f"yaw {c:.1f} deg: {e}" for c, e in failures)
    raise type(failures[-1][1])(f"{problem.name}: no placement of part {part.name!r} works: {detail}")


def _positioner_tcp(cell: Cell) -> str:
    group = next((g for g in cell.groups if g.role == "positioner"), None)
    if group is None or f"{group.name}.tcp" not in cell.frame_specs:
        raise InvalidInput(f"cell {cell.name!r}: needs a positioner group with a 'tcp' tool frame")
    return f"{group.name}.tcp"


def _move(q_from: np.ndarray, q_to: np.ndarray, cell: Cell, layer: int, samples: int = 20) -> Optional[JointPath]:
    """A straight joint-space move (None if nothing moves)."""
    delta = q_to - q_from
    moving = tuple(g.name for g in cell.groups if np.abs(delta[g.start : g.stop]).max() > 1e-9)
    if not moving:
        return None
    s = np.linspace(0.0, 1.0, samples)
    return JointPath("move", layer, s, q_from + s[:, None] * delta, moving)


def _plan_layers(problem: Problem, cell: Cell, part, layers, nominal: float, clock: _Clock, progress):
    from .redundancy.resolve import Resolver
    from .retiming import retime
    from .slicing.deposited import deposited_geometry
    from .toolpaths import ScanPath, WeldPath, scan_path, tangents_of, weld_path

    spec, planning = problem.spec.process, problem.spec.planning
    with clock.stage("build"):
        resolver = Resolver(cell, problem.resolution_settings)
        checker = CollisionChecker(cell, max_distance=0.1)
    spacing = planning.path_spacing_mm * MM
    longest = max(layer.length for layer in layers)
    n_weld = max(3, math.ceil(longest / spacing) + 1)
    extension = spec.scan_extension_mm * MM
    n_scan = max(3, math.ceil((longest + 2 * extension) / spacing) + 1)
    approach = planning.approach_mm * MM
    approach_speed = 4 * nominal

    def straight(layer: Layer, start, end, normal) -> WeldPath:
        points = np.linspace(start, end, 3)
        normals = np.tile(normal, (3, 1))
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        return WeldPath(layer.index, points, normals, tangents_of(points, False), s, SpeedProfile.constant(s[-1], approach_speed))

    def checked(step_kind: str, path: JointPath, part_so_far: PartGeometry) -> PlanStep:
        with clock.stage("retime"):
            trajectory = retime(path, cell)
        with clock.stage("collision"):
            report = checker.check_trajectory(trajectory.q, part=part_so_far, max_step=math.radians(0.5))
        report.raise_if_colliding(f"layer {path.layer}, {step_kind}")
        return PlanStep(path.layer, step_kind, path, trajectory, report)

    weld_arm, scan_arm = _role_mask(cell, "weld"), _role_mask(cell, "scan")
    steps: list[PlanStep] = []
    q = cell.home.copy()
    prev_weld = prev_scan = prev_up = None
    iterations = {"weld": [], "scan": []}
    for k, layer in enumerate(layers):
        with clock.stage("geometry"):
            below = deposited_geometry(layers[:k], part.bead_width)
            with_layer = deposited_geometry(layers[: k + 1], part.bead_width)
        with clock.stage("resolve"):
            weld = resolver.resolve_weld(weld_path(layer, nominal, n_weld), q, previous=prev_weld)
            w = weld.path
            start, end = layer.points[0], layer.points[-1]
            n0, n1 = layer.normals[0], layer.normals[-1]
            # Approach and retract leave the weld's end configurations along the normal (pinned there, so
            # there is no jump); the approach is solved upwards and travelled down. The previous layer's
            # retract is this layer's approach path one layer lower: warm-start from it.
            up_from_start = resolver.resolve_weld(straight(layer, start, start + approach * n0, n0), w.q[0],
                                                  previous=prev_up, pin_start=True)
            up = resolver.resolve_weld(straight(layer, end, end + approach * n1, n1), w.q[-1],
                                       previous=up_from_start, pin_start=True)
            down = up_from_start
            welder_parked = np.where(weld_arm, cell.home, up.path.q[-1])  # the torch leaves before the scan
            scan = resolver.resolve_scan(scan_path(layer, spec.scan_speed_mm_s * MM, spec.scan_standoff_mm * MM,
                                                   extension, n_scan), welder_parked, previous=prev_scan)
        iterations["weld"].append(weld.iterations)
        iterations["scan"].append(scan.iterations)
        scanner_parked = np.where(scan_arm, cell.home, scan.path.q[-1])
        sequence = [
            ("move", _move(q, down.path.q[-1], cell, k), below),
            ("approach", down.path.reversed("approach"), below),
            ("weld", w, below),
            ("retract", replace(up.path, kind="retract"), with_layer),
            ("move", _move(up.path.q[-1], welder_parked, cell, k), with_layer),
            ("move", _move(welder_parked, scan.path.q[0], cell, k), with_layer),
            ("scan", scan.path, with_layer),
            ("move", _move(scan.path.q[-1], scanner_parked, cell, k), with_layer),
        ]
        for step_kind, path, geometry in sequence:
            if path is not None:
                steps.append(checked(step_kind, path, geometry))
        q = scanner_parked
        prev_weld, prev_scan, prev_up = weld, scan, up
        if progress:
            progress(k + 1, len(layers))
    home = _move(q, cell.home, cell, len(layers) - 1)
    if home is not None:
        steps.append(checked("move", home, deposited_geometry(layers, part.bead_width)))
    stats = {"weld_iterations_median": float(np.median(iterations["weld"])),
             "scan_iterations_median": float(np.median(iterations["scan"])),
             "solver_build_s": round(resolver.build_time, 3)}
    return steps, stats


def _role_mask(cell: Cell, role: str) -> np.ndarray:
    """True on the joints of the group(s) with this role."""
    mask = np.zeros(cell.n_joints, dtype=bool)
    for g in cell.groups:
        if g.role == role:
            mask[g.start : g.stop] = True
    return mask
