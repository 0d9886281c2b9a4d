"""The planning data flow, top to bottom: problem -> part -> layers -> tool paths -> joint paths ->
collision-checked, retimed trajectories (`plan_part`)."""

from __future__ import annotations

import logging
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Callable, Optional

import numpy as np

from .cell import Cell, load_cell
from .cell.collision import CollisionChecker, CollisionReport, PartGeometry
from .errors import CollisionFound, InvalidInput, Unreachable
from .part import load_part, place, placement_candidates
from .paths import JointPath, SpeedProfile
from .problem import Problem
from .process import deposition_model
from .redundancy.baseline import resolve_weld_baseline
from .redundancy.resolve import Resolution, Resolver, repeated
from .redundancy.settings import turning
from .retiming import RetimingSettings, retime
from .slicing import slice_part
from .slicing.deposited import Deposits
from .slicing.layer import Layer
from .toolpaths import (helix_perimeter, helix_window, look_ahead_path, path_samples, scan_path, straight_path,
                        weld_path)
from .units import MM

# Joint-space moves (between layers, away from the part) are checked for collision at every 0.5 deg sample;
# their clearance is measured at every 4th (2 deg). Process motions measure it at every sample.
MOVE_CLEARANCE_EVERY = 4


@dataclass(frozen=True, eq=False)
class PlanStep:
    """One motion of the plan: its joint path, its timed trajectory and its collision report."""

    layer: int
    kind: str  # "move", "approach", "weld", "retract", "scan" (only on a cell with a scanning robot)
    path: JointPath
    trajectory: object  # retiming.Trajectory
    collision: CollisionReport
    solve_time: float = 0.0  # s spent resolving this path's joints (weld and scan paths)


COLLISION_HINTS = {  # what a user can change when a motion of this kind collides
    "move": "another placement (placement.offset_mm / yaw_deg) would change it",
    "approach": "a shorter planning.approach_mm or another placement would change it",
    "retract": "a shorter planning.approach_mm or another placement would change it",
    "weld": "another placement (placement.offset_mm / yaw_deg) would change it",
    "scan": "another process.scan_standoff_mm (65-125) or placement would change it",
}
SLOWDOWN_TOLERANCE = 0.03  # a weld whose torch runs more than this below its command is reported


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
    def scanning(self) -> bool:
        """True if the plan scans its layers (its cell has a scanning robot): closed-loop capable. False for a
        weld-only cell: the plan, and its jobs, are open loop."""
        return self.cell.scans

    @property
    def cycle_time(self) -> float:
        """Total duration of all motions (s), welding and scanning included (no dwell or cooling)."""
        return float(sum(step.trajectory.duration for step in self.steps))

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
        for step in (s for s in self.steps if s.kind == "weld"):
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
        weld = [s for s in self.steps if s.kind == "weld"]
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
            "weld_time_s": round(sum(s.trajectory.duration for s in weld), 3),
            "joint_limit_margin_deg": {j.group + "." + j.name: round(math.degrees(m), 3) for j, m in zip(cell.joints, margin)},
            "min_joint_limit_margin_deg": round(math.degrees(margin.min()), 3),
            "min_collision_distance_mm": round(closest.min_distance / MM, 3),
            "closest_pair": str(closest.closest) if closest.closest else None,
            "max_speed_shortfall_mm_s": round(max((float(np.max(s.trajectory.shortfall, initial=0)) for s in weld), default=0.0) / MM, 4),
            "torch_slowdowns": self.torch_slowdowns(),
            "solver": self.solver_stats,
            "steps": [
                {"layer": s.layer, **self._where(s.layer), "kind": s.kind, "samples": len(s.path.s), "duration_s": round(s.trajectory.duration, 4),
                 "min_distance_mm": round(s.collision.min_distance / MM, 3)}
                for s in self.steps
            ],
        }


LOG = logging.getLogger("waamopt.plan")


class _Clock:
    def __init__(self):
        self.timings: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            took = time.perf_counter() - t0
            self.timings[name] = self.timings.get(name, 0.0) + took
            LOG.debug("%s: %.3f s (%.2f s in all)", name, took, self.timings[name])


def speed_settings(problem: Problem, part) -> tuple[float, tuple[float, float], tuple[float, float]]:
    """Nominal torch speed, speed caps (m/s) and the layer thickness they allow (m), from the deposition
    model of the part's material and wire feed (the paper's caps [v_d / 1.5, min(2 v_d, 20)] by default)."""
    try:
        model = deposition_model(part.material, part.feed_ipm)
    except InvalidInput as exc:  # an unknown material or feed rate: say which file sets it
        raise InvalidInput(f"{problem.part_path}: material / feed_ipm: {exc}") from None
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
    clock = _Clock()
    with clock.stage("load"):
        cell = load_cell(problem.cell_path)
        part = load_part(problem.part_path)
        if problem.mode is not None and problem.mode != part.mode:
            raise InvalidInput(f"{problem.source}: mode {problem.mode!r} does not fit part {part.name!r} (mode {part.mode!r})")
        nominal, caps, thickness = speed_settings(problem, part)
        if problem.spec.planning.resolver == "baseline" and part.mode == "continuous":
            raise InvalidInput(f"{problem.source}: planning.resolver 'baseline' plans step-wise parts only "
                               f"(the published point-by-point method has no continuous mode; part {part.name!r})")
    placement = problem.spec.placement
    yaw = placement.yaw_deg if placement is not None else (None if part.yaw is None else math.degrees(part.yaw))
    offset = placement.offset_mm if placement is not None else tuple(v / MM for v in part.offset)
    candidates = [yaw] if yaw is not None else list(placement_candidates(part))
    table = _positioner_tcp(cell)
    solvers = _Solvers(problem, cell, clock)
    failures = []
    for candidate in candidates:
        LOG.info("%s: placing part %r at yaw %s deg", problem.name, part.name, "PCA" if candidate is None else f"{candidate:.1f}")
        with clock.stage("place"):
            try:
                placed = place(part, yaw_deg=candidate, offset_mm=offset, plate_radius=plate_radius(cell, table))
            except InvalidInput as exc:  # e.g. this yaw puts the part over the plate's edge: try the next
                failures.append((candidate, exc))
                continue
        with clock.stage("slice"):
            layers = slice_part(placed, thickness)
        max_layers = problem.spec.planning.max_layers
        try:
            steps, stats = _plan_layers(problem, cell, placed, layers[:max_layers] if max_layers else layers,
                                        nominal, clock, progress, solvers)
        except (Unreachable, CollisionFound) as exc:
            LOG.info("yaw %s deg does not work: %s", candidate, exc)
            failures.append((candidate, exc))
            if progress:
                progress(0, 0)
            continue
        return Plan(problem, cell, placed, tuple(layers), tuple(steps), nominal, caps, thickness,
                    dict(clock.timings, total=sum(clock.timings.values())), stats)
    if len(failures) == 1:
        raise failures[0][1]
    detail = "; ".join(f"yaw {c:.1f} deg: {e}" for c, e in failures)
    kind = next((type(e) for _, e in failures if not isinstance(e, InvalidInput)), InvalidInput)
    raise kind(f"{problem.name}: no placement of part {part.name!r} works: {detail}")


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


@dataclass(frozen=True, eq=False)
class _HelixWindows:
    """A helix cut into windows of one turn: n path positions (m) each, the positioner's closed-form motion
    over all of them (None: the NLP chooses it), and the layers below the helix."""

    helix: Layer
    perimeter: float  # m
    n: int
    table: Optional[np.ndarray]
    s: list
    base_layers: list


class _Solvers:
    """The solvers (one per problem shape, built on first use) and the collision checker of one problem's
    planning, shared by every placement it tries."""

    def __init__(self, problem: Problem, cell: Cell, clock: _Clock):
        with clock.stage("build"):
            self.resolver = Resolver(cell, problem.resolution_settings)
            self.turning = Resolver(cell, turning(problem.resolution_settings))  # closed loops
            self.checker = CollisionChecker(cell, max_distance=problem.spec.planning.clearance_window_mm * MM)
        self.problem, self.cell, self.clock = problem, cell, clock
        self._helix: Optional[Resolver] = None

    @property
    def helix(self) -> Resolver:
        """The helix's scan resolver (built on first use): the scanner works beside the torch, so it keeps
        their wrists apart."""
        if self._helix is None:
            with self.clock.stage("build"):
                self._helix = Resolver(self.cell, replace(turning(self.problem.resolution_settings),
                                                          separation_margin_mm=5.0))
        return self._helix

    @property
    def build_time(self) -> float:
        """s spent building the solvers so far."""
        return sum(r.build_time for r in (self.resolver, self.turning, self._helix) if r is not None)


class _Planner:
    """Turns layers into checked, timed motions on one cell; owns the solvers and the collision checker."""

    def __init__(self, problem: Problem, cell: Cell, part, layers, nominal: float, clock: _Clock, solvers: "_Solvers",
                 on_progress: Optional[Callable[[float, int], None]] = None, deposits: Optional[Deposits] = None):
        self.problem, self.cell, self.part, self.layers, self.nominal, self.clock = problem, cell, part, layers, nominal, clock
        self.on_progress = on_progress
        self.process, self.planning = problem.spec.process, problem.spec.planning
        self.solvers = solvers
        self.resolver, self.turning, self.checker = solvers.resolver, solvers.turning, solvers.checker
        self.spacing = self.planning.path_spacing_mm * MM
        self.extension = self.process.scan_extension_mm * MM
        self.approach = self.planning.approach_mm * MM
        stepwise = [layer for layer in layers if not layer.helical]  # one solver shape for all their paths:
        self.n_weld = max((path_samples(layer, self.spacing) for layer in stepwise), default=0)  # samples
        self.n_scan = max((path_samples(layer, self.spacing, self.extension) for layer in stepwise), default=0)
        self.weld_arm, self.scan_arm = _role_mask(cell, "weld"), _role_mask(cell, "scan")
        self.scanning = cell.scans  # a weld-only cell: no scans, open-loop plans (decided here, once)
        self.steps: list[PlanStep] = []
        self.iterations = {"weld": [], "scan": []}
        self.previous = {}  # warm starts per (kind, region): a pass continues its own bead's solution one level below
        self.part_frame = _positioner_tcp(cell)
        self.deposits = deposits or Deposits(part.bead_width, self.part_frame)  # the part as deposited, per layer made once

    # ----- helpers -----
    def add(self, step_kind: str, path: Optional[JointPath], part_so_far: PartGeometry, retiming=None,
            solve_time: float = 0.0) -> None:
        """Retime, collision-check (dense, the part so far an obstacle) and append one motion."""
        if path is None:
            return
        with self.clock.stage("retime"):
            trajectory = retime(path, self.cell, settings=retiming or RetimingSettings())
        inside = self.cell.within_limits(trajectory.q)
        if not np.all(inside):  # a path inside the limits at its samples can still leave them between them
            k = int(np.argmin(inside))
            over = np.maximum(self.cell.lower - trajectory.q[k], trajectory.q[k] - self.cell.upper)
            j = int(np.argmax(over))
            joint = self.cell.joints[j]
            raise Unreachable(f"layer {path.layer}, {step_kind}: {joint.group}.{joint.name} leaves its limit by "
                              f"{math.degrees(over[j]):.2f} deg at t = {trajectory.t[k]:.3f} s of the timed motion")
        with self.clock.stage("collision"):
            report = self.checker.check_trajectory(trajectory.q, part=part_so_far, max_step=math.radians(0.5),
                                                   distance_every=MOVE_CLEARANCE_EVERY if step_kind == "move" else 1)
        report.raise_if_colliding(f"layer {path.layer}, {step_kind}", COLLISION_HINTS.get(step_kind, COLLISION_HINTS["move"]))
        self.steps.append(PlanStep(path.layer, step_kind, path, trajectory, report, solve_time))

    def move(self, q_from: np.ndarray, q_to: np.ndarray, layer: int, part_so_far: PartGeometry) -> None:
        """Add a collision-free joint-space move: straight if that is free, else in two phases (an arm's
        shoulder and elbow before or after its base and wrist axes, or through its parked shoulder and
        elbow). CollisionFound if none of these is free."""
        cell = self.cell
        if np.abs(q_to - q_from).max() <= 1e-9:
            return
        routes = self._routes(q_from, q_to)
        next(routes)  # straight, the common case: timed and checked as the step itself
        try:
            self.add("move", _move(q_from, q_to, cell, layer), part_so_far)
            return
        except CollisionFound as exc:
            straight = exc.report
        for route in routes:  # phased routes, each leg checked (yes / no, 1 deg) before any is added
            if all(not self.checker.check_trajectory(np.array([a, b]), part=part_so_far, max_step=math.radians(1.0),
                                                     distances=False).collides
                   for a, b in zip(route, route[1:])):
                for a, b in zip(route, route[1:]):
                    self.add("move", _move(a, b, cell, layer), part_so_far)
                return
        straight.raise_if_colliding(f"layer {layer}, move (no free route found)", COLLISION_HINTS["move"])

    def _routes(self, q_from: np.ndarray, q_to: np.ndarray):
        """Candidate routes (lists of configurations) from q_from to q_to, simplest first."""
        yield [q_from, q_to]
        for g in self.cell.groups:
            if g.role == "positioner" or g.dof < 6 or np.abs(q_to[g.start : g.stop] - q_from[g.start : g.stop]).max() < 1e-9:
                continue
            arm = np.zeros(self.cell.n_joints, dtype=bool)
            arm[g.start + 1 : g.start + 3] = True  # shoulder (L) and elbow (U)
            yield [q_from, np.where(arm, q_from, q_to), q_to]  # base and wrist first
            yield [q_from, np.where(arm, q_to, q_from), q_to]  # shoulder and elbow first
            parked = np.where(arm, self.cell.home, q_from)
            yield [q_from, parked, np.where(arm, self.cell.home, q_to), q_to]  # through the parked arm

    def deposited(self, layers) -> PartGeometry:
        """The part as deposited after `layers`, as the collision checker sees it: few convex shapes per layer
        band and region (`Deposits`: `banded_geometry`), the top layers tight."""
        with self.clock.stage("geometry"):
            return self.deposits.after(layers)

    def pass_speed(self, layer: Layer) -> float:
        """The nominal torch speed (m/s) of one weld pass: the plan's, or for a bead of a multi-bead layer the
        speed at which beads `stepover` bead widths apart lay the layer's thickness (the deposition model
        overlapped); InvalidInput naming the setting if that is outside the speed caps."""
        if layer.stepover == 1:
            return self.nominal
        height = float(np.mean(layer.thickness))
        v = deposition_model(self.part.material, self.part.feed_ipm).bead_speed(height, layer.stepover)
        _, (lo, hi), _ = speed_settings(self.problem, self.part)
        if not lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9):
            raise InvalidInput(
                f"{layer.name}: a bead of this multi-bead layer ({layer.stepover:g} bead widths apart) lays "
                f"{height / MM:.2f} mm at {v / MM:.2f} mm/s, outside the speed caps [{lo / MM:.2f}, {hi / MM:.2f}] "
                "mm/s: change stepover_ratio or layer_height_mm (part file) or the caps (process.speed_min_mm_s, "
                "speed_max_mm_s)")
        return v

    def approach_and_retract(self, tool, q_first: np.ndarray, q_last: np.ndarray):
        """Approach and retract along the normals at a weld path's ends, pinned to its end configurations (no
        jump); the approach is solved upwards and travelled down. The last layer's retract is this layer's
        approach one layer lower (alternating directions): warm-start from it."""
        layer = tool.layer
        start, end = tool.points[0], tool.points[-1]
        n0, n1 = tool.normals[0], tool.normals[-1]
        speed = 4 * self.nominal  # away from the part: faster than the weld
        up_from_start = self.resolver.resolve_weld(straight_path(layer, start, start + self.approach * n0, n0, speed),
                                                   q_first, pin_start=True)
        up = self.resolver.resolve_weld(straight_path(layer, end, end + self.approach * n1, n1, speed), q_last,
                                        pin_start=True)
        return up_from_start.path.reversed("approach"), replace(up.path, kind="retract")

    def baseline_weld(self, resolver, tool, q: np.ndarray):
        """The weld by the published point-by-point method (Drake IK with a fixed torch orientation on the
        closed-form positioner, redundancy/baseline.py), timed and checked like the NLP's resolution."""
        t0 = time.perf_counter()
        points = Layer(tool.layer, tool.points, tool.normals, np.ones(len(tool.points)))  # thickness unused
        path = replace(resolve_weld_baseline(points, self.cell, q), speeds=tool.speeds)
        return Resolution(path, 0, time.perf_counter() - t0, "baseline", *resolver.check(tool, path.q))

    # ----- step-wise -----
    def weld_layer(self, k: int, layer: Layer, q: np.ndarray, n_weld: int):
        """Weld one layer: move, approach, weld, retract, torch away. Returns the weld's Resolution and the
        configuration after it (the welder parked)."""
        resolver = self.turning if layer.closed else self.resolver
        below, with_layer = self.deposited(self.layers[:k]), self.deposited(self.layers[: k + 1])
        with self.clock.stage("resolve"):
            tool = weld_path(layer, self.pass_speed(layer), n_weld)
            if self.planning.resolver == "baseline":
                weld = self.baseline_weld(resolver, tool, q)
            elif layer.closed:  # the part turned under the torch; where that fails, the torch traces the loop
                try:
                    weld = resolver.resolve_weld(tool, q, previous=self.previous.get(("weld", layer.region)))
                except Unreachable:
                    weld = self.resolver.resolve_weld(tool, q)
            else:
                weld = resolver.resolve_weld(tool, q, previous=self.previous.get(("weld", layer.region)))
            approach, retract = self.approach_and_retract(tool, weld.path.q[0], weld.path.q[-1])
        self.previous["weld", layer.region] = weld
        self.iterations["weld"].append(weld.iterations)
        welder_parked = np.where(self.weld_arm, self.cell.home, retract.q[-1])  # the torch leaves the part
        self.move(q, approach.q[0], k, below)
        self.add("approach", approach, below)
        self.add("weld", weld.path, below, solve_time=weld.solve_time)
        self.add("retract", retract, with_layer)
        self.move(retract.q[-1], welder_parked, k, with_layer)
        return weld, welder_parked

    def scan_layer(self, k: int, layer: Layer, weld, q: np.ndarray, n_scan: int) -> np.ndarray:
        """Scan one welded layer from q (the welder parked): scanner in, scan, scanner away. Returns the
        configuration after it (both robots parked)."""
        process, resolver = self.process, self.turning if layer.closed else self.resolver
        with_layer = self.deposited(self.layers[: k + 1])
        with self.clock.stage("resolve"):
            scan_tool = scan_path(layer, process.scan_speed_mm_s * MM, process.scan_standoff_mm * MM, self.extension,
                                  n_scan, math.radians(process.scan_turn_rate_deg_s))
            along = np.clip(scan_tool.s - (self.extension if not layer.closed else 0.0), 0.0, weld.path.s[-1])
            rest = np.tile(q, (len(along), 1))
            table = ~(self.weld_arm | self.scan_arm)
            rest[:, table] = weld.path.at(along)[:, table]
            # open layers: the positioner is free in the scan but stays near the weld's gravity-aligned motion.
            # Closed loops: the part turns under the scanner, so its laser line keeps its direction (at a
            # corner the part turns, not the scanner's wrist): as it turned under the torch if the weld
            # turned it by half a turn or more, else by the gravity-aligned motion that keeps the travel
            # direction put (free if the positioner cannot follow that)
            given = None
            if layer.closed:
                swept = float(np.ptp(weld.path.q[:, resolver.positioner_joints[-1]]))
                given = rest[:, table] if swept >= np.pi else resolver.aligned_positioner(scan_tool, q, turning=True)
            scan = resolver.resolve_scan(scan_tool, q, previous=self.previous.get(("scan", layer.region)), positioner=given, rest=rest)
        self.previous["scan", layer.region] = scan
        self.iterations["scan"].append(scan.iterations)
        scanner_parked = np.where(self.scan_arm, self.cell.home, scan.path.q[-1])
        self.move(q, scan.path.q[0], k, with_layer)
        self.add("scan", scan.path, with_layer, solve_time=scan.solve_time)
        self.move(scan.path.q[-1], scanner_parked, k, with_layer)
        return scanner_parked

    def stepwise(self, layers, q: np.ndarray) -> np.ndarray:
        """Every step-wise layer: welded, then scanned when the cell has a scanning robot (`scanning`), so a
        weld-only cell's layers are move, approach, weld, retract, park."""
        for layer in layers:
            q = self.stepwise_layer(layer, q)
            LOG.info("%s planned: %d motions so far, %.1f s of cycle", layer.name, len(self.steps),
                     sum(step.trajectory.duration for step in self.steps))
            self.progress(layer.index + 1)
        return q

    def stepwise_layer(self, layer: Layer, q: np.ndarray) -> np.ndarray:
        """One step-wise layer from q; returns the configuration after it. Failures name the layer by level
        and region."""
        try:
            weld, q = self.weld_layer(layer.index, layer, q, self.n_weld)
            return self.scan_layer(layer.index, layer, weld, q, self.n_scan) if self.scanning else q
        except (Unreachable, CollisionFound) as exc:
            counted = f"layer {layer.index}"  # the motions count passes: say which level and region
            if layer.name != counted and str(exc.args[0]).startswith(counted):
                exc.args = (f"{layer.name} (pass {layer.index}){exc.args[0][len(counted):]}",) + exc.args[1:]
            raise

    def check_top(self, layers) -> None:
        """The reach pre-check: the last step-wise layer of each region planned alone, from home, the part
        below it an obstacle (its motions are not kept). Where the part is too tall or too wide for the cell,
        Unreachable or CollisionFound (prefixed "pre-check") comes in seconds, not after the layers below."""
        for layer in {layer.region: layer for layer in layers}.values():
            try:
                self.stepwise_layer(layer, self.cell.home.copy())
            except (Unreachable, CollisionFound) as exc:
                exc.args = (f"pre-check (the top layer planned first, alone): {exc.args[0]}",) + exc.args[1:]
                raise

    # ----- continuous -----
    def continuous(self, helix: Layer, q: np.ndarray) -> np.ndarray:
        """One weld along the whole helix, the positioner turning the part under a torch that stays put, the
        scanner (when the cell has one) riding half a perimeter ahead on the positioner's motion. The
        positioner's motion is closed-form (`Resolver.facing_positioner`: the torch on the weld robot's side,
        the look-ahead point on the scanning robot's); where it would turn too fast, the 8-axis NLP chooses
        it. Solved window by window (one turn each), every window pinned to the last and warm-started from
        its motion repeated."""
        windows = self.helix_windows(helix, q)
        windows_q, previous, q_window = [], (None, None), None
        for w in range(len(windows.s)):
            combined, previous = self.helix_window(windows, w, q if q_window is None else q_window, *previous)
            windows_q.append(combined if w == 0 else combined[1:])
            q_window = combined[-1]
            self.progress(len(windows.base_layers) + (w + 1) / len(windows.s))
        q_helix = np.concatenate(windows_q)
        s_helix = np.concatenate([s[(0 if w == 0 else 1):] for w, s in enumerate(windows.s)])
        path = JointPath("weld", helix.index, s_helix, q_helix, tuple(g.name for g in self.cell.groups),
                         SpeedProfile.constant(helix.arclength[-1], self.nominal))
        return self.continuous_motions(helix, path, windows.base_layers, q)

    def helix_windows(self, helix: Layer, q: np.ndarray) -> "_HelixWindows":
        """The helix cut into windows of one turn each, with the positioner's closed-form motion from q."""
        s_all = helix.arclength
        perimeter = helix_perimeter(helix)
        n_windows = max(1, math.ceil(s_all[-1] / perimeter - 1e-6))
        n = max(3, math.ceil(perimeter / self.spacing) + 1)
        with self.clock.stage("resolve"):
            table = self.turning.facing_positioner(helix_window(helix, 0.0, s_all[-1], n_windows * (n - 1) + 1,
                                                                self.nominal), q)
        edges = np.linspace(0.0, s_all[-1], n_windows + 1)
        return _HelixWindows(helix, perimeter, n, table, [np.linspace(edges[w], edges[w + 1], n) for w in range(n_windows)],
                             [layer for layer in self.layers if layer.index < helix.index])

    def helix_window(self, windows: "_HelixWindows", w: int, start: np.ndarray, previous_weld=None, previous_scan=None):
        """Window w's weld (and scan, on a scanning cell) from start: pinned to it and warm-started from the
        last window's resolutions when they are given. Returns the window's joint values and its resolutions."""
        helix, n, s = windows.helix, windows.n, windows.s[w]
        continuing = previous_weld is not None
        weld_tool = helix_window(helix, s[0], s[-1], n, self.nominal)
        positioner = None if windows.table is None else windows.table[w * (n - 1): w * (n - 1) + n]
        with self.clock.stage("resolve"):  # a continued window repeats the last one's motion (one more turn)
            weld = self.turning.resolve_path(weld_tool, start, repeated(previous_weld) if continuing else None,
                                             positioner=positioner, pin_start=continuing)
        scan = (self.scan_ahead(self.solvers.helix, helix, s, windows.perimeter, start, weld, previous_scan,
                                pinned=continuing) if self.scanning else None)
        self.iterations["weld"].append(weld.iterations)
        combined = weld.path.q.copy()
        if scan is not None:
            combined[:, self.scan_arm] = scan.path.q[:, self.scan_arm]
        return combined, (weld, scan if scan is not None else previous_scan)

    def check_helix_top(self, helix: Layer) -> None:
        """The reach pre-check of a continuous part: the helix's last turn resolved alone, from home, and
        checked against the base (as the helix is); Unreachable or CollisionFound, prefixed "pre-check"."""
        try:
            windows = self.helix_windows(helix, self.cell.home)
            q, _ = self.helix_window(windows, len(windows.s) - 1, self.cell.home)
            with self.clock.stage("collision"):
                report = self.checker.check_trajectory(q, part=self.deposited(windows.base_layers),
                                                       max_step=math.radians(0.5), distances=False)
            report.raise_if_colliding(f"layer {helix.index}, weld (last turn)", COLLISION_HINTS["weld"])
        except (Unreachable, CollisionFound) as exc:
            exc.args = (f"pre-check (the helix's last turn planned first, alone): {exc.args[0]}",) + exc.args[1:]
            raise

    def scan_ahead(self, resolver, helix: Layer, s: np.ndarray, perimeter: float, start: np.ndarray, weld,
                   previous, pinned: bool):
        """The scanner's motion over one helix window (path positions s), on the weld's positioner motion:
        it looks half a turn ahead of the torch, at the surface there: the turn deposited half a turn ago (on
        the first half turn, the base top one layer below the helix). Warm-started from the last window's."""
        scan_tool = look_ahead_path(helix, s, perimeter, self.nominal, self.process.scan_standoff_mm * MM)
        with self.clock.stage("resolve"):
            positioner = weld.path.q[:, resolver.positioner_joints]
            q_start = np.where(self.scan_arm, start, weld.path.q[0])
            guess = None  # the first window: from the same scan without the arms' separation if it keeps them apart
            if previous is None:
                try:
                    guess = self.turning.resolve_scan(scan_tool, q_start, positioner=positioner, pin_start=pinned).path.q.copy()
                    guess[:, self.weld_arm] = weld.path.q[0, self.weld_arm]
                except Unreachable:
                    pass  # the separated NLP below seeds itself
                if guess is not None and resolver.arm_separation(guess) < resolver.settings.separation_margin_mm * MM:
                    guess = None
            scan = resolver.resolve_scan(scan_tool, q_start, None if previous is None else repeated(previous),
                                         positioner, pin_start=pinned, guess=guess)
        self.iterations["scan"].append(scan.iterations)
        return scan

    def continuous_motions(self, helix: Layer, path: JointPath, base_layers, q: np.ndarray) -> np.ndarray:
        cell = self.cell
        with self.clock.stage("resolve"):
            approach, retract = self.approach_and_retract(weld_path(helix, self.nominal), path.q[0], path.q[-1])
        below, done = self.deposited(base_layers), self.deposited(base_layers + [helix])
        self.move(q, np.where(self.scan_arm, q, approach.q[0]), helix.index, below)
        self.add("approach", replace(approach, q=np.where(self.scan_arm, q, approach.q)), below)
        self.move(np.where(self.scan_arm, q, approach.q[-1]), path.q[0], helix.index, below)
        # one arc over the whole helix: checked against the base (the helix grows under the torch and
        # behind the scanner, who both stay above its top)
        self.add("weld", path, below, RetimingSettings(sample_period=0.01, max_gridpoints=8000))
        scanner_parked = np.where(self.scan_arm, cell.home, path.q[-1])
        self.move(path.q[-1], scanner_parked, helix.index, done)
        retract = replace(retract, q=np.where(self.scan_arm, scanner_parked, retract.q))
        self.add("retract", retract, done)
        return retract.q[-1]

    def progress(self, done: float) -> None:
        if self.on_progress:
            self.on_progress(done, len(self.layers))


def _plan_layers(problem: Problem, cell: Cell, part, layers, nominal: float, clock: _Clock, progress, solvers):
    helix = [layer for layer in layers if layer.helical]
    stepwise = [layer for layer in layers if not layer.helical]
    check = _Planner(problem, cell, part, layers, nominal, clock, solvers)
    t0 = time.perf_counter()
    if problem.spec.planning.reach_check:  # its time is in the stages (resolve, collision, ...) and the stats
        if helix:
            check.check_helix_top(helix[0])
        elif len(stepwise) > 1:
            check.check_top(stepwise)
    reach_check_s = time.perf_counter() - t0
    planner = _Planner(problem, cell, part, layers, nominal, clock, solvers, progress, deposits=check.deposits)
    q = planner.stepwise(stepwise, cell.home.copy())
    if helix:
        q = planner.continuous(helix[0], q)
    planner.move(q, nearest_equivalent(cell, cell.home, q), layers[-1].index, planner.deposited(layers))
    median = lambda values: float(np.median(values)) if values else None  # a weld-only cell has no scans
    stats = {"weld_iterations_median": median(planner.iterations["weld"]),
             "scan_iterations_median": median(planner.iterations["scan"]),
             "reach_check_s": round(reach_check_s, 3),
             "solver_build_s": round(solvers.build_time, 3)}
    return planner.steps, stats


def nearest_equivalent(cell: Cell, q_target: np.ndarray, q_now: np.ndarray) -> np.ndarray:
    """q_target with every axis configured multi-turn (a range beyond +-360 deg, e.g. a rotate table) moved by
    whole turns to the equivalent angle nearest q_now: a part that turned 28 times is not unwound."""
    q = q_target.copy()
    multi = (cell.upper - cell.lower) > 4 * np.pi + 1e-9
    turns = np.round((q_now - q_target) / (2 * np.pi))
    shifted = q_target + 2 * np.pi * turns
    ok = multi & (shifted >= cell.lower) & (shifted <= cell.upper)
    q[ok] = shifted[ok]
    return q


def _role_mask(cell: Cell, role: str) -> np.ndarray:
    """True on the joints of the group(s) with this role."""
    mask = np.zeros(cell.n_joints, dtype=bool)
    for g in cell.groups:
        if g.role == role:
            mask[g.start : g.stop] = True
    return mask
