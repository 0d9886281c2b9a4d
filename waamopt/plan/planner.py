"""Planning a problem, top to bottom: problem -> part -> placement -> layers -> checked, timed motions
(`plan_part`), trying each placement candidate until one works."""

from __future__ import annotations

import logging
import math
import time
from typing import Callable, Optional

import numpy as np

from ..cell import Cell, load_cell
from ..errors import CollisionFound, InvalidInput, Unreachable
from ..part import Part, load_part, place, placement_candidates
from ..problem import Problem
from ..process import deposition_model
from ..slicing import slice_part
from ..units import MM
from .continuous import ContinuousPlanner
from .model import Plan
from .sequencing import Sequencer
from .solvers import Clock, Solvers
from .stepwise import StepwisePlanner

LOG = logging.getLogger("waamopt.plan")


def speed_settings(problem: Problem, part: Part) -> tuple[float, tuple[float, float], tuple[float, float]]:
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


def plate_radius(cell: Cell) -> float:
    """Radius (m) of the largest disc on the build plate: from the cell's `plate` box, else 0.15 m."""
    link = cell.frame_specs[cell.require_part_frame()].link
    plates = [s for s in cell.shapes if s.link == link and s.kind == "box" and s.name.endswith("plate")]
    return min(plates[0].size[:2]) / 2 if plates else 0.15


def load_inputs(problem: Problem) -> tuple[Cell, Part]:
    """The problem's cell and part, checked against each other and the problem's settings."""
    cell = load_cell(problem.cell_path)
    part = load_part(problem.part_path)
    if problem.mode is not None and problem.mode != part.mode:
        raise InvalidInput(f"{problem.source}: mode {problem.mode!r} does not fit part {part.name!r} (mode {part.mode!r})")
    if problem.spec.planning.resolver == "baseline" and part.mode == "continuous":
        raise InvalidInput(f"{problem.source}: planning.resolver 'baseline' plans step-wise parts only "
                           f"(the published point-by-point method has no continuous mode; part {part.name!r})")
    return cell, part


def placements(problem: Problem, part: Part) -> tuple[list[Optional[float]], tuple[float, float]]:
    """The yaws (deg) to try, in order (the problem's, else the part's, else the candidates of the part's
    footprint), and the offset (mm) of the part on the plate."""
    placement = problem.spec.placement
    yaw = placement.yaw_deg if placement is not None else (None if part.yaw is None else math.degrees(part.yaw))
    offset = placement.offset_mm if placement is not None else tuple(v / MM for v in part.offset)
    return ([yaw] if yaw is not None else list(placement_candidates(part))), offset


def placed_layers(problem: Problem, cell: Cell, part: Part, thickness: tuple[float, float], clock: Clock):
    """Each placement to try, in order (`placements`): (yaw, the placed part, its layers, None), or (yaw,
    None, (), InvalidInput) where the part does not fit on the plate at that yaw. A part the slicer refuses
    raises InvalidInput (at any yaw)."""
    candidates, offset = placements(problem, part)
    radius = plate_radius(cell)
    for candidate in candidates:
        LOG.info("%s: placing part %r at yaw %s deg", problem.name, part.name, "PCA" if candidate is None else f"{candidate:.1f}")
        with clock.stage("place"):
            try:
                placed = place(part, yaw_deg=candidate, offset_mm=offset, plate_radius=radius)
            except InvalidInput as exc:  # e.g. this yaw puts the part over the plate's edge: try the next
                yield candidate, None, (), exc
                continue
        with clock.stage("slice"):
            layers = slice_part(placed, thickness)
        yield candidate, placed, layers, None


def planned(problem: Problem, layers):
    """The layers a plan plans (the first planning.max_layers)."""
    max_layers = problem.spec.planning.max_layers
    return layers[:max_layers] if max_layers else layers


def no_placement(problem: Problem, part: Part, failures) -> Exception:
    """The error when no placement works: the one failure, or every yaw's (the first that is not about the
    plate's edge decides its type)."""
    if len(failures) == 1:
        return failures[0][1]
    detail = "; ".join(f"yaw {c:.1f} deg: {e}" for c, e in failures)
    kind = next((type(e) for _, e in failures if not isinstance(e, InvalidInput)), InvalidInput)
    return kind(f"{problem.name}: no placement of part {part.name!r} works: {detail}")


def plan_part(problem: Problem, progress: Optional[Callable[[int, int], None]] = None) -> Plan:
    """Slice, place, resolve, check and retime every layer of a problem's part. Raises Unreachable or
    CollisionFound (naming the layer, the motion and the point or pair) when no placement works."""
    clock = Clock()
    with clock.stage("load"):
        cell, part = load_inputs(problem)
        nominal, caps, thickness = speed_settings(problem, part)
    solvers = Solvers(problem, cell, clock)
    failures = []
    for candidate, placed, layers, misfit in placed_layers(problem, cell, part, thickness, clock):
        if misfit is not None:
            failures.append((candidate, misfit))
            continue
        try:
            steps, stats = plan_layers(problem, cell, placed, planned(problem, layers), nominal, caps, clock, progress,
                                       solvers)
        except (Unreachable, CollisionFound) as exc:
            LOG.info("yaw %s deg does not work: %s", candidate, exc)
            failures.append((candidate, exc))
            if progress:
                progress(0, 0)
            continue
        return Plan(problem, cell, placed, tuple(layers), tuple(steps), nominal, caps, thickness,
                    dict(clock.timings, total=sum(clock.timings.values())), stats)
    raise no_placement(problem, part, failures)


def reach_check(check: Sequencer, part: Part, caps: tuple[float, float]) -> None:
    """The reach pre-check of a placement's layers (`check.layers`): the top layer of each region (a continuous
    part: the helix's last turn) planned alone, from home, the part below it an obstacle; Unreachable or
    CollisionFound, prefixed "pre-check", where the cell cannot reach or clear it (a part of one step-wise
    layer has nothing below its top: no pre-check)."""
    helix = [layer for layer in check.layers if layer.helical]
    stepwise = [layer for layer in check.layers if not layer.helical]
    if helix:
        ContinuousPlanner(check).check_top(helix[0])
    elif len(stepwise) > 1:
        StepwisePlanner(check, part, caps).check_top(stepwise)


def plan_layers(problem: Problem, cell: Cell, part: Part, layers, nominal: float, caps: tuple[float, float],
                clock: Clock, progress, solvers: Solvers):
    """The motions of one placement (step-wise layers, then the helix of a continuous part, then home) and the
    solver statistics; the reach pre-check first (`planning.reach_check`)."""
    helix = [layer for layer in layers if layer.helical]
    stepwise = [layer for layer in layers if not layer.helical]
    check = Sequencer(problem, cell, layers, part.bead_width, nominal, clock, solvers)
    t0 = time.perf_counter()
    if problem.spec.planning.reach_check:  # its time is in the stages (resolve, collision, ...) and the stats
        reach_check(check, part, caps)
    reach_check_s = time.perf_counter() - t0
    motions = Sequencer(problem, cell, layers, part.bead_width, nominal, clock, solvers, progress, deposits=check.deposits)
    q = StepwisePlanner(motions, part, caps).plan(stepwise, cell.home.copy())
    if helix:
        q = ContinuousPlanner(motions).plan(helix[0], q)
    motions.park_home(q)
    median = lambda values: float(np.median(values)) if values else None  # a weld-only cell has no scans
    stats = {"weld_iterations_median": median(motions.iterations["weld"]),
             "scan_iterations_median": median(motions.iterations["scan"]),
             "reach_check_s": round(reach_check_s, 3),
             "solver_build_s": round(solvers.build_time, 3)}
    return motions.steps, stats
