"""Sequencing and routing: the plan's motions in execution order as the planners add them, each retimed,
held to the joint limits and collision-checked (the part as deposited so far an obstacle); joint-space moves
routed around collisions; approach and retract at a weld's ends."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable, Optional

import numpy as np

from ..cell import Cell
from ..cell.collision import PartGeometry
from ..errors import CollisionFound, Unreachable
from ..paths import JointPath, MotionKind
from ..problem import Problem
from ..retiming import RetimingSettings, retime
from ..slicing.deposited import Deposits
from ..toolpaths import straight_path
from ..units import MM
from .model import PlanStep
from .solvers import Clock, Solvers


class Sequencer:
    """The motions of one placement's plan as they are added (`steps`), and what every planner of it shares:
    the problem, the cell, the layers, the solvers, the clock, the part as deposited, the solver iterations."""

    def __init__(self, problem: Problem, cell: Cell, layers, bead_width: float, nominal: float, clock: Clock,
                 solvers: Solvers, on_progress: Optional[Callable[[float, int], None]] = None,
                 deposits: Optional[Deposits] = None):
        self.problem, self.cell, self.layers, self.nominal, self.clock = problem, cell, layers, nominal, clock
        self.solvers, self.checker, self.on_progress = solvers, solvers.checker, on_progress
        self.approach = problem.spec.planning.approach_mm * MM
        self.weld_arm, self.scan_arm = cell.role_mask("weld"), cell.role_mask("scan")
        self.scanning = cell.scans  # a weld-only cell: no scans, open-loop plans (decided here, once)
        self.steps: list[PlanStep] = []
        self.iterations = {"weld": [], "scan": []}
        self.deposits = deposits or Deposits(bead_width, cell.require_part_frame())  # per layer made once

    def add(self, kind: MotionKind, path: Optional[JointPath], part_so_far: PartGeometry, retiming=None,
            solve_time: float = 0.0) -> None:
        """Retime, collision-check (dense, the part so far an obstacle) and append one motion."""
        if path is None:
            return
        kind = MotionKind.of(kind)
        with self.clock.stage("retime"):
            trajectory = retime(path, self.cell, settings=retiming or RetimingSettings())
        inside = self.cell.within_limits(trajectory.q)
        if not np.all(inside):  # a path inside the limits at its samples can still leave them between them
            k = int(np.argmin(inside))
            over = np.maximum(self.cell.lower - trajectory.q[k], trajectory.q[k] - self.cell.upper)
            j = int(np.argmax(over))
            joint = self.cell.joints[j]
            raise Unreachable(f"layer {path.layer}, {kind}: {joint.group}.{joint.name} leaves its limit by "
                              f"{math.degrees(over[j]):.2f} deg at t = {trajectory.t[k]:.3f} s of the timed motion")
        with self.clock.stage("collision"):
            report = self.checker.check_trajectory(trajectory.q, part=part_so_far, max_step=math.radians(0.5),
                                                   distance_every=kind.clearance_every)
        report.raise_if_colliding(f"layer {path.layer}, {kind}", kind.collision_hint)
        self.steps.append(PlanStep(path.layer, kind, path, trajectory, report, solve_time))

    def move(self, q_from: np.ndarray, q_to: np.ndarray, layer: int, part_so_far: PartGeometry) -> None:
        """Add a collision-free joint-space move: straight if that is free, else in two phases (an arm's
        shoulder and elbow before or after its base and wrist axes, or through its parked shoulder and
        elbow). CollisionFound if none of these is free."""
        cell = self.cell
        if np.abs(q_to - q_from).max() <= 1e-9:
            return
        routes = self.routes(q_from, q_to)
        next(routes)  # straight, the common case: timed and checked as the step itself
        try:
            self.add(MotionKind.MOVE, straight_move(q_from, q_to, cell, layer), part_so_far)
            return
        except CollisionFound as exc:
            straight = exc.report
        for route in routes:  # phased routes, each leg checked (yes / no, 1 deg) before any is added
            if all(not self.checker.check_trajectory(np.array([a, b]), part=part_so_far, max_step=math.radians(1.0),
                                                     distances=False).collides
                   for a, b in zip(route, route[1:])):
                for a, b in zip(route, route[1:]):
                    self.add(MotionKind.MOVE, straight_move(a, b, cell, layer), part_so_far)
                return
        straight.raise_if_colliding(f"layer {layer}, move (no free route found)", MotionKind.MOVE.collision_hint)

    def routes(self, q_from: np.ndarray, q_to: np.ndarray):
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

    def approach_and_retract(self, tool, q_first: np.ndarray, q_last: np.ndarray):
        """Approach and retract along the normals at a weld path's ends, pinned to its end configurations (no
        jump); the approach is solved upwards and travelled down. The last layer's retract is this layer's
        approach one layer lower (alternating directions): warm-start from it."""
        layer, resolver = tool.layer, self.solvers.resolver
        start, end = tool.points[0], tool.points[-1]
        n0, n1 = tool.normals[0], tool.normals[-1]
        speed = 4 * self.nominal  # away from the part: faster than the weld
        up_from_start = resolver.resolve_weld(straight_path(layer, start, start + self.approach * n0, n0, speed),
                                              q_first, pin_start=True)
        up = resolver.resolve_weld(straight_path(layer, end, end + self.approach * n1, n1, speed), q_last,
                                   pin_start=True)
        return up_from_start.path.reversed(MotionKind.APPROACH), replace(up.path, kind=MotionKind.RETRACT)

    def park_home(self, q: np.ndarray) -> None:
        """The last move, from q: every axis home (multi-turn axes at the equivalent angle nearest q)."""
        self.move(q, nearest_equivalent(self.cell, self.cell.home, q), self.layers[-1].index,
                  self.deposited(self.layers))

    def progress(self, done: float) -> None:
        if self.on_progress:
            self.on_progress(done, len(self.layers))


def straight_move(q_from: np.ndarray, q_to: np.ndarray, cell: Cell, layer: int, samples: int = 20) -> Optional[JointPath]:
    """A straight joint-space move (None if nothing moves)."""
    delta = q_to - q_from
    moving = tuple(g.name for g in cell.groups if np.abs(delta[g.start : g.stop]).max() > 1e-9)
    if not moving:
        return None
    s = np.linspace(0.0, 1.0, samples)
    return JointPath(MotionKind.MOVE, layer, s, q_from + s[:, None] * delta, moving)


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
