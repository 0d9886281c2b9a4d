"""Continuous planning: one weld along the whole helix, the positioner turning the part under a torch that
stays put, the scanner (on a cell with one) riding half a perimeter ahead; the helix's reach pre-check."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from ..errors import CollisionFound, Unreachable
from ..paths import JointPath, MotionKind, SpeedProfile
from ..redundancy.resolve import repeated
from ..retiming import RetimingSettings
from ..slicing.layer import Layer
from ..toolpaths import helix_perimeter, helix_window, look_ahead_path, weld_path
from ..units import MM
from .sequencing import Sequencer


@dataclass(frozen=True, eq=False)
class HelixWindows:
    """A helix cut into windows of one turn: n path positions (m) each, the positioner's closed-form motion
    over all of them (None: the NLP chooses it), and the layers below the helix."""

    helix: Layer
    perimeter: float  # m
    n: int
    table: Optional[np.ndarray]
    s: list
    base_layers: list


class ContinuousPlanner:
    """Plans the helix of a continuous part onto a Sequencer's motions (after its step-wise base layers)."""

    def __init__(self, motions: Sequencer):
        self.motions = motions
        self.cell, self.clock, self.layers, self.nominal = motions.cell, motions.clock, motions.layers, motions.nominal
        self.process = motions.problem.spec.process
        self.turning = motions.solvers.turning
        self.spacing = motions.problem.spec.planning.path_spacing_mm * MM

    def plan(self, helix: Layer, q: np.ndarray) -> np.ndarray:
        """One weld along the whole helix from q. The positioner's motion is closed-form
        (`Resolver.facing_positioner`: the torch on the weld robot's side, the look-ahead point on the scanning
        robot's); where it would turn too fast, the 8-axis NLP chooses it. Solved window by window (one turn
        each), every window pinned to the last and warm-started from its motion repeated. Returns the
        configuration after it."""
        windows = self.helix_windows(helix, q)
        windows_q, previous, q_window = [], (None, None), None
        for w in range(len(windows.s)):
            combined, previous = self.helix_window(windows, w, q if q_window is None else q_window, *previous)
            windows_q.append(combined if w == 0 else combined[1:])
            q_window = combined[-1]
            self.motions.progress(len(windows.base_layers) + (w + 1) / len(windows.s))
        q_helix = np.concatenate(windows_q)
        s_helix = np.concatenate([s[(0 if w == 0 else 1):] for w, s in enumerate(windows.s)])
        path = JointPath(MotionKind.WELD, helix.index, s_helix, q_helix, tuple(g.name for g in self.cell.groups),
                         SpeedProfile.constant(helix.arclength[-1], self.nominal))
        return self.add_motions(helix, path, windows.base_layers, q)

    def helix_windows(self, helix: Layer, q: np.ndarray) -> HelixWindows:
        """The helix cut into windows of one turn each, with the positioner's closed-form motion from q."""
        s_all = helix.arclength
        perimeter = helix_perimeter(helix)
        n_windows = max(1, math.ceil(s_all[-1] / perimeter - 1e-6))
        n = max(3, math.ceil(perimeter / self.spacing) + 1)
        with self.clock.stage("resolve"):
            table = self.turning.facing_positioner(helix_window(helix, 0.0, s_all[-1], n_windows * (n - 1) + 1,
                                                                self.nominal), q)
        edges = np.linspace(0.0, s_all[-1], n_windows + 1)
        return HelixWindows(helix, perimeter, n, table, [np.linspace(edges[w], edges[w + 1], n) for w in range(n_windows)],
                            [layer for layer in self.layers if layer.index < helix.index])

    def helix_window(self, windows: HelixWindows, w: int, start: np.ndarray, previous_weld=None, previous_scan=None):
        """Window w's weld (and scan, on a scanning cell) from start: pinned to it and warm-started from the
        last window's resolutions when they are given. Returns the window's joint values and its resolutions."""
        helix, n, s = windows.helix, windows.n, windows.s[w]
        continuing = previous_weld is not None
        weld_tool = helix_window(helix, s[0], s[-1], n, self.nominal)
        positioner = None if windows.table is None else windows.table[w * (n - 1): w * (n - 1) + n]
        with self.clock.stage("resolve"):  # a continued window repeats the last one's motion (one more turn)
            weld = self.turning.resolve_path(weld_tool, start, repeated(previous_weld) if continuing else None,
                                             positioner=positioner, pin_start=continuing)
        scan = (self.scan_ahead(self.motions.solvers.helix, helix, s, windows.perimeter, start, weld, previous_scan,
                                pinned=continuing) if self.motions.scanning else None)
        self.motions.iterations["weld"].append(weld.iterations)
        combined = weld.path.q.copy()
        if scan is not None:
            combined[:, self.motions.scan_arm] = scan.path.q[:, self.motions.scan_arm]
        return combined, (weld, scan if scan is not None else previous_scan)

    def check_top(self, helix: Layer) -> None:
        """The reach pre-check of a continuous part: the helix's last turn resolved alone, from home, and
        checked against the base (as the helix is); Unreachable or CollisionFound, prefixed "pre-check"."""
        try:
            windows = self.helix_windows(helix, self.cell.home)
            q, _ = self.helix_window(windows, len(windows.s) - 1, self.cell.home)
            with self.clock.stage("collision"):
                report = self.motions.checker.check_trajectory(q, part=self.motions.deposited(windows.base_layers),
                                                               max_step=math.radians(0.5), distances=False)
            report.raise_if_colliding(f"layer {helix.index}, weld (last turn)", MotionKind.WELD.collision_hint)
        except (Unreachable, CollisionFound) as exc:
            exc.args = (f"pre-check (the helix's last turn planned first, alone): {exc.args[0]}",) + exc.args[1:]
            raise

    def scan_ahead(self, resolver, helix: Layer, s: np.ndarray, perimeter: float, start: np.ndarray, weld,
                   previous, pinned: bool):
        """The scanner's motion over one helix window (path positions s), on the weld's positioner motion:
        it looks half a turn ahead of the torch, at the surface there: the turn deposited half a turn ago (on
        the first half turn, the base top one layer below the helix). Warm-started from the last window's."""
        motions = self.motions
        scan_tool = look_ahead_path(helix, s, perimeter, self.nominal, self.process.scan_standoff_mm * MM)
        with self.clock.stage("resolve"):
            positioner = weld.path.q[:, resolver.positioner_joints]
            q_start = np.where(motions.scan_arm, start, weld.path.q[0])
            guess = None  # the first window: from the same scan without the arms' separation if it keeps them apart
            if previous is None:
                try:
                    guess = self.turning.resolve_scan(scan_tool, q_start, positioner=positioner, pin_start=pinned).path.q.copy()
                    guess[:, motions.weld_arm] = weld.path.q[0, motions.weld_arm]
                except Unreachable:
                    pass  # the separated NLP below seeds itself
                if guess is not None and resolver.arm_separation(guess) < resolver.settings.separation_margin_mm * MM:
                    guess = None
            scan = resolver.resolve_scan(scan_tool, q_start, None if previous is None else repeated(previous),
                                         positioner, pin_start=pinned, guess=guess)
        motions.iterations["scan"].append(scan.iterations)
        return scan

    def add_motions(self, helix: Layer, path: JointPath, base_layers, q: np.ndarray) -> np.ndarray:
        """The helix's approach, weld and retract from q, with the scanner's moves in and away."""
        motions, cell, scan_arm = self.motions, self.cell, self.motions.scan_arm
        with self.clock.stage("resolve"):
            approach, retract = motions.approach_and_retract(weld_path(helix, self.nominal), path.q[0], path.q[-1])
        below, done = motions.deposited(base_layers), motions.deposited(base_layers + [helix])
        motions.move(q, np.where(scan_arm, q, approach.q[0]), helix.index, below)
        motions.add(MotionKind.APPROACH, replace(approach, q=np.where(scan_arm, q, approach.q)), below)
        motions.move(np.where(scan_arm, q, approach.q[-1]), path.q[0], helix.index, below)
        # one arc over the whole helix: checked against the base (the helix grows under the torch and
        # behind the scanner, who both stay above its top)
        motions.add(MotionKind.WELD, path, below, RetimingSettings(sample_period=0.01, max_gridpoints=8000))
        scanner_parked = np.where(scan_arm, cell.home, path.q[-1])
        motions.move(path.q[-1], scanner_parked, helix.index, done)
        retract = replace(retract, q=np.where(scan_arm, scanner_parked, retract.q))
        motions.add(MotionKind.RETRACT, retract, done)
        return retract.q[-1]
