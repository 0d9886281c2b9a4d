"""One layer's step from the control law to the controller, the same for `waamopt update` on a real cell
(runtime.py) and for the simulated step-wise loop (run.py):

    the law's command for the layer -> the planned weld re-timed with it -> the layer's INFORM jobs

`next_layer` computes the command and re-times the weld (only the weld's timing changes: the plan's joint
motion is never re-solved, and the moves and the scan of the layer stay as planned); `write_layer_jobs`
writes the layer's jobs with export's writer, fitting and validation (`export.layer_jobs`,
`export.write_job_files`: named as `waamopt plan` names them, with a parent job that calls them in order)
and replays them against the layer's motions (`export.replay_jobs`, the part deposited below the layer an
obstacle); jobs whose replay is not clean are refused (JobsNotClean) and nothing of them is kept, or, in the
simulation, kept with their replay as a warning of the run.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import JobsNotClean
from ..export import ExportSettings, ReplaySettings, layer_jobs, replay_jobs, speed_step, write_job_files
from ..export.replay import PlanReference
from ..paths import MotionKind, SpeedProfile
from ..plan import Plan
from ..plan.folder import PlanFolder
from ..retiming import Trajectory, retime
from ..slicing.layer import Layer
from ..units import MM
from .strategies import Command, Strategy, achieved_speeds

SHOWN_PROBLEMS = 5  # replay problems quoted in the refusal


@dataclass(frozen=True, eq=False)
class LayerMotions:
    """The motions of one weld pass as planned, in execution order (its weld among them), and what its jobs
    and their replay need of the plan: `name` (the problem's: the jobs' prefix), `feed_ipm` (the arc
    condition), `below` (the layers welded before it: the part the replay checks collisions with),
    `bead_width` and `scan_standoff` (m), `first` (the part's first weld: no interpass wait before it) and
    `digits` (of the plan's layer numbers in job names)."""

    layer: Layer
    trajectories: tuple[Trajectory, ...]
    name: str
    feed_ipm: float
    below: tuple[Layer, ...]
    bead_width: float
    scan_standoff: float
    first: bool
    digits: int = 3

    @property
    def weld(self) -> Trajectory:
        return next(tr for tr in self.trajectories if tr.path.kind is MotionKind.WELD)

    def planned_timing(self, command: Command) -> bool:
        """True if `command` asks for the one speed the planned weld is timed at (to 1e-4: a plan folder's
        summary gives the nominal speed to 4 decimals): the plan's own timing welds it."""
        speeds = self.weld.speeds
        return (speeds is not None and np.ptp(speeds.speeds) == 0
                and np.allclose(command.profile.speeds, speeds.speeds[0], rtol=1e-4, atol=0))

    def with_weld(self, weld: Trajectory) -> "LayerMotions":
        """The same motions with the weld timed by `weld` (the same path)."""
        return replace(self, trajectories=tuple(weld if tr.path.kind is MotionKind.WELD else tr
                                                for tr in self.trajectories))

    @classmethod
    def of_plan(cls, plan: Plan, index: int) -> "LayerMotions":
        """Layer (pass) `index` of a Plan."""
        before = [step.layer for step in plan.welds()]
        before = before[:before.index(index)]
        return cls(plan.layers[index], tuple(step.trajectory for step in plan.layer_steps(index)), plan.name,
                   plan.part.feed_ipm, tuple(plan.layers[i] for i in before), plan.part.bead_width,
                   plan.scan_standoff, not before, _digits(max(layer.index for layer in plan.layers)))

    @classmethod
    def of_folder(cls, folder: PlanFolder, index: int, cell, layers: dict) -> "LayerMotions":
        """Layer (pass) `index` of a plan folder (its exact motions, motions.npz); layers: its layers.csv."""
        s = folder.summary
        before = folder.welded_before(index)
        return cls(layers[index], tuple(folder.layer_motions(index, cell)), s["problem"], s["feed_ipm"],
                   tuple(layers[i] for i in before), s["bead_width_mm"] * MM,
                   s["scan_standoff_mm"] * MM, not before, _digits(max(layers)))


def _digits(last_layer: int) -> int:
    return max(3, len(str(last_layer)))


@dataclass(frozen=True, eq=False)
class NextLayer:
    """What the controller is to run for a layer: the law's command, the weld re-timed with it, the speed
    each segment reaches (m/s: the command minus the re-timing's shortfall) and the layer's motions with
    that weld."""

    command: Command
    weld: Trajectory
    achieved: np.ndarray
    motions: LayerMotions


def next_layer(law: Strategy, motions: LayerMotions, top: Optional[np.ndarray], cell) -> NextLayer:
    """The law's command for the layer from the measured top points (k, 3) m of the layer below (None: no
    usable scan), on the controller's speed steps (`on_speed_steps`), and the planned weld re-timed with it
    (`retime`; a command of the plan's own speed keeps the plan's timing: `LayerMotions.planned_timing`)."""
    weld = motions.weld
    command = law.command(motions.layer, float(weld.path.s[-1] - weld.path.s[0]), top)
    if motions.planned_timing(command):
        trajectory = weld
    else:
        command = on_speed_steps(command, speed_step(cell), law.model.speed_range_mm_s)
        trajectory = retime(weld.path, cell, command.profile)
    return NextLayer(command, trajectory, achieved_speeds(command, trajectory.shortfall), motions.with_weld(trajectory))


def on_speed_steps(command: Command, step: float, range_mm_s: tuple[float, float]) -> Command:
    """The command with every segment's speed on the nearest of the controller's speed steps (`step` m/s,
    `export.speed_step`: 0.1 mm/s on the reference cell), within the deposition model's range (mm/s): what
    a MOVL line runs. (A speed between two steps is written to the nearer, up to half a step off: 1.5 % at
    3.3 mm/s, more than the replay allows a weld line's time; the law books what is welded, so the next
    layer makes up for it. A speed at a cap may so end up to half a step outside it.)"""
    low = math.ceil(range_mm_s[0] * MM / step - 1e-9) * step
    high = math.floor(range_mm_s[1] * MM / step + 1e-9) * step
    speeds = np.clip(np.round(command.profile.speeds / step) * step, low, high)
    return replace(command, profile=SpeedProfile(command.profile.breaks, speeds))


@dataclass(frozen=True)
class LayerJobs:
    """A layer's jobs as written (the parent first: the one to start) and their replay's summary."""

    files: tuple[Path, ...]
    replay: dict

    @property
    def parent(self) -> str:
        return self.files[0].stem


def write_layer_jobs(step: NextLayer, folder: Path, cell, settings: ExportSettings = ExportSettings(),
                     replay: ReplaySettings = ReplaySettings(), refuse: bool = True) -> LayerJobs:
    """The layer's jobs into `folder` (a new folder, whole or not at all), replayed against the layer's
    motions (collisions with the layers below included); JobsNotClean (an ExportError) naming the problems if
    the replay is not clean (the folder is then removed), unless refuse=False (the simulation: its record
    keeps them, `LayerJobs.replay["ok"]` false)."""
    motions = step.motions
    index = motions.layer.index
    jobs = layer_jobs(motions.name, index, motions.trajectories, cell, motions.feed_ipm, settings,
                      interpass=not motions.first, digits=motions.digits)
    files = write_job_files(jobs, folder, cell)
    reference = PlanReference.from_trajectories(motions.trajectories, {l.index: l for l in (*motions.below, motions.layer)},
                                                motions.bead_width, motions.scan_standoff, below=motions.below)
    try:
        report = replay_jobs(folder, cell, reference, replay)
        if refuse and not report.ok:
            shown = "; ".join(report.problems[:SHOWN_PROBLEMS])
            more = f" (and {len(report.problems) - SHOWN_PROBLEMS} more)" if len(report.problems) > SHOWN_PROBLEMS else ""
            raise JobsNotClean(f"layer {index}: the replay of its jobs is not clean: {shown}{more}", report.problems)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return LayerJobs(tuple(files), report.summary())
