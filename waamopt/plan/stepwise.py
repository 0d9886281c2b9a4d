"""Step-wise planning: each layer (weld pass) welded (move, approach, weld, retract, torch away), then
scanned when the cell has a scanning robot (scanner in, scan, scanner away); the reach pre-check."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import replace

import numpy as np

from ..errors import CollisionFound, InvalidInput, Unreachable
from ..part import Part
from ..paths import MotionKind
from ..process import deposition_model
from ..redundancy.baseline import resolve_weld_baseline
from ..redundancy.resolve import Resolution
from ..slicing.layer import Layer
from ..toolpaths import path_samples, scan_path, weld_path
from ..units import MM
from .sequencing import Sequencer

LOG = logging.getLogger("waamopt.plan")


class StepwisePlanner:
    """Plans step-wise layers onto a Sequencer's motions; keeps the warm starts of each pass (per kind and
    region: a pass continues its own bead's solution one level below)."""

    def __init__(self, motions: Sequencer, part: Part, caps: tuple[float, float]):
        self.motions, self.part, self.caps = motions, part, caps
        self.cell, self.clock, self.layers = motions.cell, motions.clock, motions.layers
        self.process, self.planning = motions.problem.spec.process, motions.problem.spec.planning
        self.resolver, self.turning = motions.solvers.resolver, motions.solvers.turning
        self.spacing = self.planning.path_spacing_mm * MM
        self.extension = self.process.scan_extension_mm * MM
        stepwise = [layer for layer in self.layers if not layer.helical]  # one solver shape for all their paths:
        self.n_weld = max((path_samples(layer, self.spacing) for layer in stepwise), default=0)  # samples
        self.n_scan = max((path_samples(layer, self.spacing, self.extension) for layer in stepwise), default=0)
        self.previous = {}  # warm starts per (kind, region)

    def plan(self, layers, q: np.ndarray) -> np.ndarray:
        """Every step-wise layer from q: welded, then scanned when the cell has a scanning robot, so a
        weld-only cell's layers are move, approach, weld, retract, park. Returns the configuration after."""
        for layer in layers:
            q = self.layer(layer, q)
            LOG.info("%s planned: %d motions so far, %.1f s of cycle", layer.name, len(self.motions.steps),
                     sum(step.trajectory.duration for step in self.motions.steps))
            self.motions.progress(layer.index + 1)
        return q

    def layer(self, layer: Layer, q: np.ndarray) -> np.ndarray:
        """One step-wise layer from q; returns the configuration after it. Failures name the layer by level
        and region."""
        try:
            weld, q = self.weld_layer(layer.index, layer, q, self.n_weld)
            return self.scan_layer(layer.index, layer, weld, q, self.n_scan) if self.motions.scanning else q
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
                self.layer(layer, self.cell.home.copy())
            except (Unreachable, CollisionFound) as exc:
                exc.args = (f"pre-check (the top layer planned first, alone): {exc.args[0]}",) + exc.args[1:]
                raise

    def pass_speed(self, layer: Layer) -> float:
        """The nominal torch speed (m/s) of one weld pass: the plan's, or for a bead of a multi-bead layer the
        speed at which beads `stepover` bead widths apart lay the layer's thickness (the deposition model
        overlapped); InvalidInput naming the setting if that is outside the speed caps."""
        if layer.stepover == 1:
            return self.motions.nominal
        height = float(np.mean(layer.thickness))
        v = deposition_model(self.part.material, self.part.feed_ipm).bead_speed(height, layer.stepover)
        lo, hi = self.caps
        if not lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9):
            raise InvalidInput(
                f"{layer.name}: a bead of this multi-bead layer ({layer.stepover:g} bead widths apart) lays "
                f"{height / MM:.2f} mm at {v / MM:.2f} mm/s, outside the speed caps [{lo / MM:.2f}, {hi / MM:.2f}] "
                "mm/s: change stepover_ratio or layer_height_mm (part file) or the caps (process.speed_min_mm_s, "
                "speed_max_mm_s)")
        return v

    def baseline_weld(self, resolver, tool, q: np.ndarray):
        """The weld by the published point-by-point method (Drake IK with a fixed torch orientation on the
        closed-form positioner, redundancy/baseline.py), timed and checked like the NLP's resolution."""
        t0 = time.perf_counter()
        points = Layer(tool.layer, tool.points, tool.normals, np.ones(len(tool.points)))  # thickness unused
        path = replace(resolve_weld_baseline(points, self.cell, q), speeds=tool.speeds)
        return Resolution(path, 0, time.perf_counter() - t0, "baseline", *resolver.check(tool, path.q))

    def weld_layer(self, k: int, layer: Layer, q: np.ndarray, n_weld: int):
        """Weld one layer: move, approach, weld, retract, torch away. Returns the weld's Resolution and the
        configuration after it (the welder parked)."""
        motions = self.motions
        resolver = self.turning if layer.closed else self.resolver
        below, with_layer = motions.deposited(self.layers[:k]), motions.deposited(self.layers[: k + 1])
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
            approach, retract = motions.approach_and_retract(tool, weld.path.q[0], weld.path.q[-1])
        self.previous["weld", layer.region] = weld
        motions.iterations["weld"].append(weld.iterations)
        welder_parked = np.where(motions.weld_arm, self.cell.home, retract.q[-1])  # the torch leaves the part
        motions.move(q, approach.q[0], k, below)
        motions.add(MotionKind.APPROACH, approach, below)
        motions.add(MotionKind.WELD, weld.path, below, solve_time=weld.solve_time)
        motions.add(MotionKind.RETRACT, retract, with_layer)
        motions.move(retract.q[-1], welder_parked, k, with_layer)
        return weld, welder_parked

    def scan_layer(self, k: int, layer: Layer, weld, q: np.ndarray, n_scan: int) -> np.ndarray:
        """Scan one welded layer from q (the welder parked): scanner in, scan, scanner away. Returns the
        configuration after it (both robots parked)."""
        motions, process = self.motions, self.process
        resolver = self.turning if layer.closed else self.resolver
        with_layer = motions.deposited(self.layers[: k + 1])
        with self.clock.stage("resolve"):
            scan_tool = scan_path(layer, process.scan_speed_mm_s * MM, process.scan_standoff_mm * MM, self.extension,
                                  n_scan, math.radians(process.scan_turn_rate_deg_s))
            along = np.clip(scan_tool.s - (self.extension if not layer.closed else 0.0), 0.0, weld.path.s[-1])
            rest = np.tile(q, (len(along), 1))
            table = ~(motions.weld_arm | motions.scan_arm)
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
        motions.iterations["scan"].append(scan.iterations)
        scanner_parked = np.where(motions.scan_arm, self.cell.home, scan.path.q[-1])
        motions.move(q, scan.path.q[0], k, with_layer)
        motions.add(MotionKind.SCAN, scan.path, with_layer, solve_time=scan.solve_time)
        motions.move(scan.path.q[-1], scanner_parked, k, with_layer)
        return scanner_parked
