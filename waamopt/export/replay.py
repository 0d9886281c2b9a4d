"""Job replay: read INFORM jobs back, reconstruct the motion the controller interpolates between their
points, and report it against the plan (`replay_jobs`, `waamopt replay JOBS_DIR --cell CELL`).

The jobs are read with the validator (`reader.parse_job`, against the cell) and run in the order the parent
job calls them (`CALL JOB:`, expanded where it stands). Every motion line moves from the previous line's
point to its own under the controller model of `interpolation.Controller` (MOVJ joint-linear, MOVL the
tool straight in its robot's base frame, SMOVL straight relative to the part, the Cartesian robot's joints
by IK from the line's start), its time from the written pulses and speeds by the writer's rule (each unit
list its written length / its written speed, the line the longest). PL is ignored: every line runs at
constant speed from rest at one point to rest at the next (exact stops, no acceleration ramps). Each line
is reconstructed at a few instants (`ReplaySettings.samples_per_line`), not every controller cycle.

Against a plan (a `Plan`, or a plan folder read through `output.PlanFolder`): every line's end is found on
the planned motion (in joint space, in order), which gives its planned times and motion; the tool of a
linear motion (the torch, the scanner) is compared relative to the part with the plan's tool path: its
distance from it and its speed along it where the plan's speed is steady (`interpolation.follow`), and each
line's time with the planned time between its points. Also checked: the joint limits at every
reconstructed instant, collisions (Drake, `cell/collision.py`) of robots with each other, the cell and the
part as deposited (the layers whose weld is over, `slicing.deposited.Deposits`, as the planner checks),
cycle time per job and in total. TIMER waits add to the cycle time; WAIT for an input is counted, its
duration unknown.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from ..cell.collision import CollisionChecker
from ..cell.ik import tool_ik
from ..errors import ExportError, InvalidInput
from ..paths import JointSamples, MotionKind
from ..plan import Plan, PlanScene, SceneStep
from ..plan.folder import PlanFolder
from ..report import write_view
from ..retiming.trajectory import speeds_at, times_at
from ..slicing.deposited import Deposits
from ..units import MM
from .cell_units import CellUnits
from .interpolation import (CARTESIAN, IK_ANGLE_TOL, IK_POSITION_TOL, Controller, FollowTolerance, PlannedPath, UnitMove,
                            project)
from .job import ARC_CONTINUED, Motion, cell_group_name
from .reader import ReadJob, job_files, parse_job
from .timing import job_line_times, job_rows, planned_line_time, tool_frame_of, tool_points
from .writer import WELD_FORMS

CIRCULAR = ("MOVC", "SMOVC")
MATCH_DEG = 0.01  # a written point farther than this (every axis) from the planned motion is reported
REFINE = 4  # planned rows per path sample interval (a Plan's reference)
MAX_SAMPLES_PER_LINE = 100  # instants per line at most: the reconstruction (IK, collision checks) grows with them,
# and max_step_mm (2 mm) already samples long lines finer; a million per line ran out of memory instead of refusing


@dataclass(frozen=True)
class ReplaySettings:
    """How jobs are replayed and judged.

    samples_per_line: instants per motion line at which the motion is reconstructed (intervals), more where
      a robot's tool travels more than max_step_mm between them relative to the part.
    tolerance: how closely a linear motion's tool follows the plan relative to the part
      (`interpolation.FollowTolerance`, the criterion the fitting writes the points for: 0.1 mm, 1 % over
      5 mm; the error of each line's own mean speed and between single reconstructed instants are
      reported, not judged: the written pulses place the torch to ~0.01 mm, up to ~1 % of a 2 mm line);
      line_time: relative error of a weld or scan line's time against the planned time between its points,
      judged where the plan's speed is steady by the tolerance's criterion over most of the line
      (`STEADY_SHARE` of its time; a line of a start from rest, a stop or a change of speed cannot run at the
      plan's varying speed, and its V is written no closer than 0.1 of a low speed: its time is reported, not
      judged, as its speed is).
    together: every unit list of a line spread over the whole line (True), or each at its own written speed
      (False; whether the DX200 synchronises the groups of a line is not known).
    timing: "written" (each line's time from its written pulses and speeds) or "planned" (the plan's time
      between its points: what the interpolation alone does, without the rounding of V / VJ).
    weld_form: what V of a Cartesian list that holds a robot and the station (RB1,ST1) means: "two_groups"
      (the robot's base frame) or "coordinated" (relative to the part); the job text does not say.
    collisions: check collisions (Drake); collision_step_deg: the largest joint step between checked
      configurations; clearance_every: the clearance is measured at every k-th; clearance_mm: clearances are
      exact below this.
    """

    samples_per_line: int = 4
    max_step_mm: float = 2.0
    tolerance: FollowTolerance = FollowTolerance()
    line_time: float = 0.01
    together: bool = True
    timing: str = "written"
    weld_form: str = "two_groups"
    collisions: bool = True
    collision_step_deg: float = 1.0
    clearance_every: int = 4
    clearance_mm: float = 25.0

    def __post_init__(self):
        if not (isinstance(self.samples_per_line, int) and 1 <= self.samples_per_line <= MAX_SAMPLES_PER_LINE):
            raise InvalidInput(f"replay settings: samples_per_line must be an integer from 1 to {MAX_SAMPLES_PER_LINE}, "
                               f"got {self.samples_per_line!r}")
        if not isinstance(self.tolerance, FollowTolerance):
            raise InvalidInput(f"replay settings: tolerance must be a FollowTolerance, got {self.tolerance!r}")
        for name in ("max_step_mm", "line_time", "collision_step_deg", "clearance_mm"):
            if not getattr(self, name) > 0:
                raise InvalidInput(f"replay settings: {name} must be > 0, got {getattr(self, name)!r}")
        if self.timing not in ("written", "planned"):
            raise InvalidInput(f"replay settings: timing must be 'written' or 'planned', got {self.timing!r}")
        if self.weld_form not in WELD_FORMS:
            raise InvalidInput(f"replay settings: weld_form must be one of {WELD_FORMS}, got {self.weld_form!r}")


# ----- reading the jobs -----

@dataclass(frozen=True, eq=False)
class JobFile:
    """A job read from its file: the path and the parsed job with its line numbers."""

    path: Path
    read: ReadJob

    @property
    def name(self) -> str:
        return self.read.job.name

    def where(self, line: int) -> str:
        return f"{self.path.name}:{line}"


def read_jobs(folder, cell) -> list[JobFile]:
    """Every job of a folder (*.JBI), parsed and validated against the cell, in execution order: the parent
    job (the one no other calls) first, every job where it is called. InvalidInput naming the file and line
    for a missing folder, no jobs, a malformed job or one of another cell, a called job that is missing, a
    cycle of calls, or no single parent."""
    paths = job_files(folder)
    jobs: dict[str, JobFile] = {}
    for path in paths:
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise InvalidInput(f"{path}: cannot read: {exc.strerror or exc}") from None
        read, issues = parse_job(data, cell)
        if issues:
            shown = "; ".join(f"{path.name}:{i.line}: {i.message}" for i in issues[:5])
            more = f" (and {len(issues) - 5} more)" if len(issues) > 5 else ""
            raise InvalidInput(f"{path}: not a valid job for cell {cell.name!r}: {shown}{more}")
        if read.job.name in jobs:
            raise InvalidInput(f"{path}:2: job {read.job.name} is also in {jobs[read.job.name].path.name} (which "
                               "would the controller call?)")
        jobs[read.job.name] = JobFile(path, read)
    called = {}
    for job in jobs.values():
        for instruction, line in zip(job.read.job.instructions, job.read.instruction_lines):
            if isinstance(instruction, str) and instruction.startswith("CALL JOB:"):
                name = instruction[len("CALL JOB:"):]
                if name not in jobs:
                    raise InvalidInput(f"{job.path}:{line}: CALL JOB:{name}: no {name}.JBI in {folder}")
                called.setdefault(name, job.where(line))
    roots = [j for name, j in jobs.items() if name not in called]
    if len(roots) != 1:
        listed = ", ".join(j.path.name for j in roots) or "none (the calls form a cycle)"
        raise InvalidInput(f"{folder}: need one parent job that no other calls, found {listed}")
    order: list[JobFile] = []
    _expand(roots[0], jobs, order, ())
    return order


def _expand(job: JobFile, jobs: dict, order: list, stack: tuple) -> None:
    order.append(job)
    for instruction, line in zip(job.read.job.instructions, job.read.instruction_lines):
        if isinstance(instruction, str) and instruction.startswith("CALL JOB:"):
            name = instruction[len("CALL JOB:"):]
            if name in stack + (job.name,):
                raise InvalidInput(f"{job.path}:{line}: CALL JOB:{name} calls a job that is running (a cycle)")
            _expand(jobs[name], jobs, order, stack + (job.name,))


# ----- the plan to compare with -----

@dataclass(frozen=True, eq=False)
class PlannedStep:
    """One planned motion as rows: t (k,) s on the plan clock, its path position s (k,) and ds/dt (k,) (m and
    m/s for linear motions: the tool's arclength relative to the part), q (k, n_joints) rad."""

    index: int
    kind: MotionKind
    layer: int
    t: np.ndarray
    s: np.ndarray
    sd: np.ndarray
    q: np.ndarray
    trajectory: object = None  # the timed motion itself, when known (its speeds and times between the rows)

    def speed_at(self, s) -> np.ndarray:
        """Planned path speed at path positions s (m/s): exact from the trajectory, else between the rows."""
        return speeds_at(self.trajectory, s) if self.trajectory is not None else np.interp(s, self.s, self.sd)

    def time_at(self, s) -> np.ndarray:
        """Planned time (s, on the plan clock) at path positions s: exact from the trajectory, else between the rows."""
        if self.trajectory is None:
            return np.interp(s, self.s, self.t)
        return self.t[0] + times_at(self.trajectory, s) - times_at(self.trajectory, [self.s[0]])[0]


@dataclass(frozen=True, eq=False)
class PlanReference:
    """What the replay compares with: the planned motions in order, the layers (index -> Layer, part frame),
    the bead width (m, None: unknown) and the scan standoff (m) for the part as deposited and the view;
    `below`: the layers deposited before the first motion (motions of one layer of a part: the layers under it)."""

    steps: tuple[PlannedStep, ...]
    layers: dict
    bead_width: Optional[float]
    scan_standoff: float
    plan: object = None  # the Plan, when replayed against one (its part is drawn by the view)
    below: tuple = ()

    @property
    def cycle_time(self) -> float:
        return float(self.steps[-1].t[-1] - self.steps[0].t[0]) if self.steps else 0.0

    @classmethod
    def from_trajectories(cls, trajectories, layers=None, bead_width: Optional[float] = None,
                          scan_standoff: float = 95 * MM, plan=None, below=()) -> "PlanReference":
        """Timed motions in order (one after the other): every path sample and REFINE - 1 points between
        each pair, with the exact times and speeds of the parametrization; `below`: the layers deposited
        before them."""
        steps, start = [], 0.0
        u = np.arange(REFINE) / REFINE
        for i, tr in enumerate(trajectories):
            path = tr.path
            s = np.append((path.s[:-1, None] + u[None, :] * np.diff(path.s)[:, None]).ravel(), path.s[-1])
            q = tr.geometry(s)
            q[::REFINE] = path.q
            if tr.speeds is not None and len(tr.speeds.speeds) > 1:  # and where the planned speed changes
                s = np.union1d(s, path.s[0] + tr.speeds.breaks[1:-1])
                q = tr.geometry(s)
            steps.append(PlannedStep(i, path.kind, path.layer, start + times_at(tr, s), s, speeds_at(tr, s), q, tr))
            start += tr.duration
        return cls(tuple(steps), dict(layers or {}), bead_width, scan_standoff, plan, tuple(below))

    @classmethod
    def from_plan(cls, plan: Plan) -> "PlanReference":
        """A Plan's motions, layers, bead width and scan standoff."""
        return cls.from_trajectories([step.trajectory for step in plan.steps], {l.index: l for l in plan.layers},
                                     plan.part.bead_width, plan.scan_standoff, plan)

    @classmethod
    def from_folder(cls, folder, cell) -> "PlanReference":
        """A plan folder (`output.PlanFolder`): its trajectory CSVs (rows every sample period) and layers."""
        folder = folder if isinstance(folder, PlanFolder) else PlanFolder.open(folder)
        if folder.summary.get("cell") not in (None, cell.name):
            raise InvalidInput(f"{folder.path}: the plan is for cell {folder.summary.get('cell')!r}, not {cell.name!r}")
        steps, start = [], 0.0
        for i, row in enumerate(folder.summary["steps"]):
            t, s, sd, q = folder.trajectory(i, cell)
            kind = MotionKind.of(row.get("kind"), f"{folder.path / 'summary.json'}: step {i}")
            steps.append(PlannedStep(i, kind, int(row.get("layer", -1)), start + t, s, sd, q))
            start += float(t[-1])
        bead = folder.summary.get("bead_width_mm")
        return cls(tuple(steps), folder.layers(), None if bead is None else bead * MM,
                   float(folder.summary.get("scan_standoff_mm", 95.0)) * MM)


STEADY_SHARE = 0.9  # a line whose plan is steady (FollowTolerance) over this share of its time has its time judged

PlanSource = Union[Plan, PlanFolder, PlanReference, Path, str, None]  # what a replay is compared with


# ----- the replayed motion -----

@dataclass(frozen=True, eq=False)
class Line:
    """One replayed motion line: where it is written, its unit lists, its start and end configuration, its
    time (s) and start on the replay clock, whether the arc burns along it, and the reconstructed motion:
    instants tau (k,) on the replay clock, joints q (k, n_joints), whether IK reached every instant."""

    job: JobFile
    line: int
    first: bool  # the job's positioning line
    moves: tuple[UnitMove, ...]
    tools: dict  # robot group -> its tool frame at this line's point
    q0: np.ndarray
    q1: np.ndarray
    start: float
    time: float
    arc: bool
    tau: np.ndarray = field(repr=False, default=None)
    q: np.ndarray = field(repr=False, default=None)
    ik_ok: bool = True

    @property
    def where(self) -> str:
        return self.job.where(self.line)

    @property
    def cartesian(self) -> bool:
        return any(m.command in CARTESIAN for m in self.moves)


def _lines(jobs: Sequence[JobFile], cell, q_start: np.ndarray, settings: ReplaySettings) -> tuple[list[Line], float, int]:
    """Every motion line in execution order (timed, not yet reconstructed), the TIMER waits (s) and the
    number of WAITs for an input. Where each line ends and how long it takes: `timing.job_rows` and
    `timing.job_line_times` (the writer's line-time model) from where the job before ended."""
    lines, q, t, arc, dwell, waits = [], np.array(q_start, dtype=float), 0.0, False, 0.0, 0
    coordinated = settings.weld_form == "coordinated"
    for job in jobs:
        read = job.read.job
        if not read.motions:
            continue
        try:
            rows = job_rows(read, cell, q)
            durations = job_line_times(read, cell, q, coordinated=coordinated)
        except (ExportError, InvalidInput) as exc:
            raise InvalidInput(f"{job.path}: {exc}") from None
        positions = {p.name: p for p in read.positions}
        first, k = True, 0
        for instruction, number in zip(read.instructions, job.read.instruction_lines):
            if not isinstance(instruction, Motion):
                text = instruction
                if text == ARC_CONTINUED:
                    first = False
                    if not arc:
                        raise InvalidInput(f"{job.where(number)}: 'ARC CONTINUED but the arc is off (the job before "
                                           "did not leave it burning)")
                elif text.startswith("ARCON"):
                    arc = True
                elif text.startswith("ARCOF"):
                    arc = False
                elif text.startswith("TIMER T="):
                    dwell += float(text[len("TIMER T="):])
                    t += float(text[len("TIMER T="):])
                elif text.startswith("WAIT"):
                    waits += 1
                continue
            moves, tools = [], {}
            for move, units in zip(instruction.moves, read.groups):
                groups = tuple(cell_group_name(u) for u in units)
                if move.command in CIRCULAR:
                    raise InvalidInput(f"{job.where(number)}: {move.command}: circular lines are not modelled by the replay")
                robot = next((g for g, target in zip(groups, move.targets) if positions[target].kind == "C"), None)
                for target, group in zip(move.targets, groups):
                    if positions[target].kind == "C":
                        try:
                            tools[group] = tool_frame_of(cell, group, positions[target].tool)
                        except ExportError as exc:
                            raise InvalidInput(f"{job.where(number)}: {exc}") from None
                command = move.command if move.command in CARTESIAN else "MOVJ"  # (SMOVJ: joint-linear too)
                if command in CARTESIAN and coordinated and len(groups) > 1:
                    command = "SMOVL"  # V of a robot combined with the station: relative to the part
                key = "V" if move.v is not None else "VJ" if move.vj is not None else None
                value = move.v if key == "V" else move.vj if key == "VJ" else math.nan
                moves.append(UnitMove(groups, command, key, value, robot if command in CARTESIAN else None,
                                      tools.get(robot) if command in CARTESIAN else None))
            q1 = rows[k]
            lines.append(Line(job, number, first, tuple(moves), tools, q, q1, t, float(durations[k]), arc))
            first, k = False, k + 1
            q, t = q1, t + float(durations[k - 1])
    return lines, dwell, waits


def _reconstruct(lines: list[Line], controller: Controller, settings: ReplaySettings) -> list[Line]:
    """Every line at `samples_per_line` + 1 instants or more (a robot's tool moving at most `max_step_mm`
    relative to the part between them): joints by the interpolation model, the Cartesian robots by IK
    (batched over all lines)."""
    cell, together = controller.cell, settings.together
    rows, pending = [], {}  # per line its joint-linear rows; (robot, tool) -> [(line, targets, seeds)]
    for k, line in enumerate(lines):
        tau = np.linspace(0.0, 1.0, _instants(line, controller, settings) + 1) * line.time
        u = controller.fractions(line.moves, line.q0, line.q1, tau, line.time, together) if line.time > 0 else \
            np.ones((len(tau), len(line.moves)))
        q_lin = controller.joints_linear(line.moves, line.q0, line.q1, u)
        rows.append((tau, q_lin))
        for move in line.moves:
            if move.command in CARTESIAN:
                X = controller.tool_world(line.moves, line.q0, line.q1, u, move.robot, move.tool, q_linear=q_lin)
                pending.setdefault((move.robot, move.tool), []).append((k, X))
    solved = {k: rows[k][1].copy() for k in range(len(lines))}
    ok = np.ones(len(lines), dtype=bool)
    for (robot, tool), items in pending.items():
        X = np.concatenate([x for _, x in items])
        seeds = np.concatenate([solved[k] for k, _ in items])
        q, pos_err, ang_err = tool_ik(cell, tool, robot, X, seeds)
        good = (pos_err <= IK_POSITION_TOL) & (ang_err <= IK_ANGLE_TOL)
        idx = list(cell.group(robot).indices)
        at = 0
        for k, x in items:
            solved[k][:, idx] = q[at:at + len(x), idx]
            ok[k] &= bool(good[at:at + len(x)].all())
            at += len(x)
    return [replace(line, tau=line.start + rows[k][0], q=solved[k], ik_ok=bool(ok[k])) for k, line in enumerate(lines)]


def _instants(line: Line, controller: Controller, settings: ReplaySettings) -> int:
    """Intervals a line is reconstructed at: samples_per_line, more where a robot's tool travels farther
    than samples_per_line * max_step_mm relative to the part (its path length from a joint-linear sketch)."""
    if not line.tools or controller.part_frame is None or line.time <= 0:
        return settings.samples_per_line
    u = np.repeat(np.linspace(0.0, 1.0, 9)[:, None], len(line.moves), axis=1)
    q = controller.joints_linear(line.moves, line.q0, line.q1, u)
    longest = max(np.linalg.norm(np.diff(tool_points(controller.cell, q, tool, controller.part_frame), axis=0), axis=1).sum()
                  for tool in line.tools.values())
    return max(settings.samples_per_line, int(np.ceil(longest / (settings.max_step_mm * MM))))


# ----- the report -----

@dataclass(frozen=True)
class LineCheck:
    """One line against the plan: its kind (the planned motion's), layer, replayed and planned time (s),
    the largest distance of its tool from the planned path (m; NaN: not a linear motion), the worst error
    of the mean speed over a window of path touching it, the error of its own mean speed, and the worst
    error between its reconstructed instants (relative; NaN: not compared)."""

    where: str
    kind: MotionKind
    layer: int
    time: float
    planned_time: float
    deviation: float = math.nan
    speed_error: float = math.nan
    line_speed_error: float = math.nan
    within_error: float = math.nan
    steady: bool = False  # the plan's speed is steady over most of the line (STEADY_SHARE of its time): judged

    @property
    def time_error(self) -> float:
        return self.time / self.planned_time - 1.0 if self.planned_time > 1e-3 else math.nan


@dataclass(frozen=True)
class JobTimes:
    """One job's replayed and planned duration (s), its number of motion lines, and over its weld lines the
    largest tool distance from the planned path (m) and speed error (relative; NaN: none compared)."""

    name: str
    file: str
    lines: int
    time: float
    planned_time: float
    weld_deviation: float = math.nan
    weld_speed_error: float = math.nan


@dataclass(frozen=True, eq=False)
class ReplayReport:
    """What replaying a folder of jobs found. Per kind of motion (weld, scan, approach, retract, move) its
    lines' checks; per job its times; joint limits (the smallest margin, deg), collisions (the closest pair
    and every colliding pair named by job line), and `problems`: every finding outside the tolerances,
    each `FILE:LINE: message`. `lines`: the reconstructed motion (for the view)."""

    folder: Path
    settings: ReplaySettings
    jobs: tuple[JobTimes, ...]
    checks: tuple[LineCheck, ...]
    cycle_time: float
    planned_cycle_time: Optional[float]
    dwell: float
    waits: int
    joint_margin_deg: float
    min_clearance: Optional[float]
    closest_pair: Optional[str]
    problems: tuple[str, ...]
    seconds: float
    lines: tuple[Line, ...] = field(repr=False, default=())
    compared: bool = False
    part_checked: bool = False

    @property
    def ok(self) -> bool:
        return not self.problems

    def kind(self, kind: MotionKind) -> dict:
        """Figures of the lines of one planned kind: count, largest deviation (mm), speed error and line time
        error (relative, absolute value), and where the worst of each is."""
        checks = [c for c in self.checks if c.kind is kind]
        out = {"lines": len(checks)}
        for key, values in (("max_path_deviation_mm", [c.deviation / MM for c in checks]),
                            ("max_speed_error", [abs(c.speed_error) for c in checks]),
                            ("max_line_speed_error", [abs(c.line_speed_error) for c in checks]),
                            ("max_speed_error_within_lines", [abs(c.within_error) for c in checks]),
                            ("max_line_time_error", [abs(c.time_error) for c in checks])):
            finite = [(v, c.where) for v, c in zip(values, checks) if math.isfinite(v)]
            worst = max(finite, default=None)
            out[key] = None if worst is None else round(float(worst[0]), 6)
            out[key.replace("max_", "worst_")] = None if worst is None else worst[1]
        return out

    def summary(self) -> dict:
        """Plain data (summary.json "replay", `waamopt replay --json`)."""
        kinds = sorted({c.kind for c in self.checks}, key=lambda k: (not k.linear, k.value))
        s = self.settings
        return {
            "folder": str(self.folder),
            "ok": self.ok,
            "compared_with_plan": self.compared,
            "jobs": len(self.jobs),
            "lines": sum(j.lines for j in self.jobs),
            "cycle_time_s": round(self.cycle_time, 3),
            "planned_cycle_time_s": None if self.planned_cycle_time is None else round(self.planned_cycle_time, 3),
            "dwell_s": round(self.dwell, 3),
            "waits_for_input": self.waits,
            "by_kind": {k.value: self.kind(k) for k in kinds},
            "min_joint_limit_margin_deg": round(self.joint_margin_deg, 3),
            "min_clearance_mm": None if self.min_clearance is None else round(self.min_clearance / MM, 3),
            "closest_pair": self.closest_pair,
            "collisions_with_the_part_checked": self.part_checked,
            "problems": list(self.problems),
            "per_job": [{"job": j.name, "lines": j.lines, "time_s": round(j.time, 3),
                         "planned_time_s": None if math.isnan(j.planned_time) else round(j.planned_time, 3),
                         "weld_path_deviation_mm": None if math.isnan(j.weld_deviation) else round(j.weld_deviation / MM, 4),
                         "weld_speed_error": None if math.isnan(j.weld_speed_error) else round(j.weld_speed_error, 5)}
                        for j in self.jobs],
            "tolerances": {"path_mm": s.tolerance.path_mm, "speed": s.tolerance.speed,
                           "speed_window_mm": s.tolerance.speed_window_mm, "line_time": s.line_time},
            "model": {"samples_per_line": s.samples_per_line, "groups_finish_together": s.together, "timing": s.timing,
                      "weld_form": s.weld_form, "blending": "ignored (exact stops, no acceleration)"},
            "replay_time_s": round(self.seconds, 3),
        }


def replay_jobs(jobs_dir, cell, plan: PlanSource = None, settings: ReplaySettings = ReplaySettings(), checker=None) -> ReplayReport:
    """Replay the jobs of a folder on a cell; compare with `plan` (a Plan, a plan folder path or
    `plan.folder.PlanFolder`, or a PlanReference; None: no comparison, only limits, collisions without the part
    and times). checker: a CollisionChecker of the cell to reuse. InvalidInput (naming file and line) for
    jobs that cannot be read or belong to another cell."""
    t0 = time.perf_counter()
    try:
        units = CellUnits(cell)
    except ExportError as exc:
        raise InvalidInput(str(exc)) from None
    controller = units.controller()
    reference = _reference(plan, cell)
    jobs = read_jobs(jobs_dir, cell)
    q_start = reference.steps[0].q[0] if reference is not None and reference.steps else cell.home
    lines, dwell, waits = _lines(jobs, cell, q_start, settings)
    if not lines:
        raise InvalidInput(f"{jobs_dir}: the jobs hold no motion")
    problems: list[str] = []
    matched = None if reference is None else _match(lines, reference, problems)
    if settings.timing == "planned":
        if matched is None:
            raise InvalidInput("replay settings: timing 'planned' needs a plan to take the times from")
        lines = _planned_timing(lines, matched[2])
    lines = _reconstruct(lines, controller, settings)
    problems += [f"{line.where}: the controller's interpolation leaves the reach of "
                 f"{', '.join(m.robot for m in line.moves if m.command in CARTESIAN)} (IK fails)"
                 for line in lines if not line.ik_ok]
    checks, steps = ([], [None] * len(lines)) if reference is None else \
        _compare(lines, reference, matched, controller, units, settings, problems)
    margin = _joint_limits(lines, cell, problems)
    clearance, pair = (None, None)
    if settings.collisions:
        clearance, pair = _collisions(lines, steps, reference, cell, units, settings, problems, checker)
    job_times = []
    for k, line in enumerate(lines):  # one entry per call of a job, in execution order
        if k == 0 or line.job is not lines[k - 1].job or line.first:
            job_times.append([line.job, []])
        job_times[-1][1].append(k)
    job_times = [JobTimes(job.name, job.path.name, len(mine), sum(lines[k].time for k in mine),
                          sum(checks[k].planned_time for k in mine) if checks else math.nan,
                          *_worst_weld([checks[k] for k in mine] if checks else []))
                 for job, mine in job_times]
    cycle = float(sum(line.time for line in lines) + dwell)
    return ReplayReport(Path(jobs_dir), settings, tuple(job_times), tuple(checks), cycle,
                        None if reference is None else reference.cycle_time, dwell, waits, margin, clearance, pair,
                        tuple(problems), time.perf_counter() - t0, tuple(lines), reference is not None,
                        bool(settings.collisions and reference is not None and reference.bead_width is not None))


def _worst_weld(checks: Sequence[LineCheck]) -> tuple[float, float]:
    """The largest tool distance (m) and speed error (signed, the largest in magnitude) over weld lines."""
    welds = [c for c in checks if c.kind is MotionKind.WELD]
    deviations = [c.deviation for c in welds if math.isfinite(c.deviation)]
    return (max(deviations) if deviations else math.nan), _worst(np.array([c.speed_error for c in welds]))


def _reference(plan: PlanSource, cell) -> Optional[PlanReference]:
    if plan is None or isinstance(plan, PlanReference):
        return plan
    if isinstance(plan, Plan):
        if plan.cell.name != cell.name:
            raise InvalidInput(f"the plan is for cell {plan.cell.name!r}, the jobs are replayed on {cell.name!r}")
        return PlanReference.from_plan(plan)
    return PlanReference.from_folder(plan, cell)


def _match(lines: list[Line], reference: PlanReference, problems: list) -> tuple[list[int], list[float], list[float]]:
    """Where each line runs on the planned motion: its end found on the planned rows in order (`_locate`;
    a point off the plan is reported), the step it runs in (the one holding the middle of its span) and
    its planned duration (s). Returns the steps, the row positions of the ends and the durations."""
    rows_q = np.concatenate([s.q for s in reference.steps])
    rows_t = np.concatenate([s.t for s in reference.steps])
    rows_step = np.concatenate([np.full(len(s.t), k) for k, s in enumerate(reference.steps)])
    step_end = np.cumsum([len(s.t) for s in reference.steps])
    position, positions = 0.0, []
    for line in lines:
        position, distance = _locate(line.q1, position, rows_q, rows_step, step_end)
        positions.append(position)
        if distance > math.radians(MATCH_DEG):
            problems.append(f"{line.where}: its point is {math.degrees(distance):.3f} deg from the planned motion")
    index = np.arange(len(rows_t))
    steps, durations, previous = [], [], 0.0
    for end in positions:
        start, previous = previous, end
        steps.append(int(rows_step[min(int((start + end) / 2), len(rows_step) - 1)]))
        durations.append(max(float(np.interp(end, index, rows_t) - np.interp(start, index, rows_t)), 0.0))
    return steps, positions, durations


def _planned_timing(lines: list[Line], durations: list[float]) -> list[Line]:
    """The lines timed by the plan instead of their written speeds (waits between them kept)."""
    out, shift = [], 0.0
    for line, duration in zip(lines, durations):
        out.append(replace(line, start=line.start + shift, time=duration))
        shift += duration - line.time
    return out


def _compare(lines: list[Line], reference: PlanReference, matched, controller: Controller, units: CellUnits,
             settings: ReplaySettings, problems: list) -> tuple[list[LineCheck], list[int]]:
    """Each line against the planned motion (`_match`): its kind, layer and planned time; the lines of each
    linear motion together: their tool's distance from the planned path and its speed error (the mean over
    every `speed_window_mm` of path, and within lines). Returns the checks and each line's step index."""
    steps, _, durations = matched
    checks = [LineCheck(line.where, reference.steps[k].kind, reference.steps[k].layer, line.time, planned)
              for line, k, planned in zip(lines, steps, durations)]
    k = 0
    while k < len(lines):  # runs of lines in one linear motion, with the same tool
        j, step = k, reference.steps[steps[k]]
        tool = _step_tool(step, lines[k], units)
        while j + 1 < len(lines) and steps[j + 1] == steps[k] and _step_tool(step, lines[j + 1], units) == tool:
            j += 1
        if step.kind.linear and tool is not None:
            _follow_run(range(k, j + 1), lines, checks, step, tool, controller, settings)
        k = j + 1
    tolerance = settings.tolerance
    for line, check in zip(lines, checks):
        if check.deviation > tolerance.path_mm * MM:
            problems.append(f"{line.where}: the {check.kind}'s tool is {check.deviation / MM:.3f} mm from the planned "
                            f"path (tolerance {tolerance.path_mm:g} mm)")
        if tolerance.holds_speed(check.kind) and math.isfinite(check.speed_error) and abs(check.speed_error) > tolerance.speed:
            problems.append(f"{line.where}: the {check.kind}'s speed relative to the part is {check.speed_error:+.1%} off "
                            f"the plan over {tolerance.speed_window_mm:g} mm (tolerance {tolerance.speed:.0%})")
        if check.kind.main and check.steady and math.isfinite(check.time_error) and abs(check.time_error) > settings.line_time:
            problems.append(f"{line.where}: the {check.kind} line takes {check.time:.3f} s, planned {check.planned_time:.3f} s "
                            f"({check.time_error:+.1%}, tolerance {settings.line_time:.0%})")
    return checks, steps


def _follow_run(members, lines: list[Line], checks: list, step: PlannedStep, tool: str, controller: Controller,
                settings: ReplaySettings) -> None:
    """The lines `members` of one linear motion against its planned tool path: each line's largest distance,
    the worst windowed speed error over it and the worst error within it (in place in `checks`)."""
    cell = controller.cell
    timed = [k for k in members if lines[k].time > 0]
    if not timed:
        return
    tau = np.concatenate([lines[k].tau if n == 0 else lines[k].tau[1:] for n, k in enumerate(timed)])
    q = np.concatenate([lines[k].q if n == 0 else lines[k].q[1:] for n, k in enumerate(timed)])
    owner = np.concatenate([np.full(len(lines[k].tau) - (n > 0), k) for n, k in enumerate(timed)])
    planned = PlannedPath(step.t, step.s, step.sd, tool_points(cell, step.q, tool, controller.part_frame))
    following = settings.tolerance.follow(tau, tool_points(cell, q, tool, controller.part_frame), planned)
    interval_owner = np.searchsorted(timed, owner[1:])  # position in `timed` of each interval's line
    windowed = np.full(len(timed), np.nan)  # the worst windowed error over each line
    for a, b, error in zip(following.window_first, following.window_last, following.window_error):
        if math.isfinite(error):
            span = windowed[interval_owner[a]:interval_owner[b] + 1]
            replace_it = ~(np.abs(span) >= abs(error))  # NaN or smaller
            span[replace_it] = error
    for n, k in enumerate(timed):
        mine = np.flatnonzero(owner == k)
        first = mine[0] - (1 if n > 0 else 0)  # the line starts at the sample the one before ends on
        covered = following.planned_t[mine[-1]] - following.planned_t[first]
        own = interval_owner == n
        steady = np.isfinite(following.speed_error[own]).all()
        spans = np.abs(np.diff(following.planned_t[first:mine[-1] + 1]))
        share = spans[np.isfinite(following.speed_error[own])].sum() / max(spans.sum(), 1e-12)
        checks[k] = replace(checks[k], deviation=float(following.deviation[mine].max()),
                            speed_error=float(windowed[n]),
                            line_speed_error=covered / lines[k].time - 1.0 if steady else math.nan,
                            planned_time=_found_time(following.planned_t[[first, mine[-1]]], step,
                                                     checks[k].planned_time),
                            within_error=_worst(following.speed_error[own]), steady=bool(share >= STEADY_SHARE))


def _found_time(ends_t: np.ndarray, step: PlannedStep, in_joint_space: float) -> float:
    """The planned time of a linear motion's line whose tool was found on the planned path at planned times
    `ends_t` (start, end), by the writer's rule (`timing.planned_line_time`); where that gives none, the time
    between its points found in joint space."""
    s = np.interp(ends_t, step.t, step.s)
    time = planned_line_time(float(s[0]), float(s[1]), 0.0, 0.0, step.speed_at,
                             lambda a, b: float(np.diff(step.time_at(np.array([a, b])))[0]))
    return in_joint_space if time is None else time


def _worst(errors: np.ndarray) -> float:
    """The error of largest magnitude (NaN if none is finite)."""
    finite = errors[np.isfinite(errors)] if len(errors) else errors
    return float(finite[np.argmax(np.abs(finite))]) if len(finite) else math.nan


def _locate(q: np.ndarray, position: float, rows_q: np.ndarray, rows_step: np.ndarray, step_end: np.ndarray):
    """Where a written point lies on the planned motion, searching forward from `position` (a fractional
    row index) at most through the current motion and the three after it: the nearest point (joint space,
    the earliest of equally near ones) in a window that doubles while the nearest lies at its far end.
    Returns the new position and the distance (rad, largest axis)."""
    a = int(position)
    k = int(rows_step[min(a, len(rows_step) - 1)])
    limit = int(step_end[min(k + 3, len(step_end) - 1)])
    if limit - a < 2:
        return float(len(rows_q) - 1), float(np.abs(rows_q[-1] - q).max())
    width = 64
    while True:
        b = min(a + width, limit)
        window = rows_q[a:b]
        _, seg, f = project(q[None, :], window)
        j = int(seg[0])
        if b == limit or j < len(window) - 3:
            break
        width *= 2
    point = window[j] + f[0] * (window[j + 1] - window[j])
    return max(a + j + float(f[0]), position), float(np.abs(point - q).max())


def _step_tool(step: PlannedStep, line: Line, units: CellUnits) -> Optional[str]:
    """The tool a planned linear motion moves along its path (the scanner for scans, else the torch), as
    positioned on this line; None if its robot is not in the line."""
    group = units.cell.role_group(step.kind.tool_role)
    group = group.name if group is not None else None
    return line.tools.get(group)


def _joint_limits(lines: list[Line], cell, problems: list) -> float:
    """The smallest margin (deg) to a joint limit over every reconstructed instant; a line outside is named."""
    smallest = math.inf
    for line in lines:
        margin = np.minimum(line.q - cell.lower, cell.upper - line.q)
        worst = float(margin.min())
        smallest = min(smallest, worst)
        if worst < 0:
            j = int(np.argmin(margin.min(axis=0)))
            joint = cell.joints[j]
            problems.append(f"{line.where}: {joint.group}.{joint.name} leaves its limit by {math.degrees(-worst):.3f} deg")
    return math.degrees(smallest)


def _collisions(lines: list[Line], steps: list, reference: Optional[PlanReference], cell, units: CellUnits,
                settings: ReplaySettings, problems: list, checker) -> tuple[Optional[float], Optional[str]]:
    """Check the reconstructed motion for collisions, the part as deposited an obstacle (the layers whose
    weld is over; none without a plan). Returns the smallest clearance (m) and its pair."""
    checker = checker or CollisionChecker(cell, max_distance=settings.clearance_mm * MM)
    deposits = None
    if reference is not None and reference.bead_width is not None and units.part_frame is not None:
        deposits = Deposits(reference.bead_width, units.part_frame)
    done: list = [] if reference is None else list(reference.below)
    chunks, current, last_weld = [], [], None
    for k, line in enumerate(lines):
        step = None if steps[k] is None else reference.steps[steps[k]]
        if last_weld is not None and (step is None or step.index != last_weld.index):
            if last_weld.layer in reference.layers and reference.layers[last_weld.layer] not in done:
                if current:
                    chunks.append((tuple(done), current))
                done, current = done + [reference.layers[last_weld.layer]], []
            last_weld = None
        if step is not None and step.kind is MotionKind.WELD:
            last_weld = step
        current.append(k)
    if current:
        chunks.append((tuple(done), current))
    closest, where = None, None
    for layers, members in chunks:
        qs = np.concatenate([lines[k].q for k in members])
        owner = np.concatenate([np.full(len(lines[k].q), k) for k in members])
        part = deposits.after(list(layers)) if deposits is not None and layers else None
        report = checker.check_trajectory(qs, part=part, max_step=math.radians(settings.collision_step_deg),
                                          distance_every=settings.clearance_every)
        for p in report.collisions:
            problems.append(f"{lines[int(owner[p.sample])].where}: collision {p.a} vs {p.b} ({p.distance / MM:+.1f} mm)")
        near = report.headline  # the clearance that matters (a tool or a robot to the part, robot to robot, ...)
        if near is not None and (closest is None or near.distance < closest.distance):
            closest, where = near, lines[int(owner[near.sample])].where
    if closest is None:  # nothing that matters within the clearance window: at least that far
        return (settings.clearance_mm * MM if chunks else None), None
    return float(closest.distance), f"{closest.a} vs {closest.b} at {where}"


# ----- the view -----

@dataclass(frozen=True, eq=False)
class ReplayedTrajectory(JointSamples):
    """Replayed instants of one motion as the view reads a trajectory: t (k,) s from its start, q (k,
    n_joints) rad (JointSamples: `duration`, `at(t)`), s (k,) m the tool's path length relative to the part
    (0 for moves)."""

    s: np.ndarray


def replayed_scene(report: ReplayReport, cell, reference: Optional[PlanReference] = None) -> PlanScene:
    """The replayed motion as the report's view draws it (`report.write_view`): one step per planned motion
    (per job and arc state without a plan), the layers growing along the replayed welds."""
    lines = list(report.lines)
    kinds = [c.kind for c in report.checks] if report.checks else \
        [MotionKind.WELD if line.arc else MotionKind.MOVE for line in lines]
    layers = [c.layer for c in report.checks] if report.checks else [-1] * len(lines)
    keys = [(kinds[k], layers[k], None if report.checks else line.job.name) for k, line in enumerate(lines)]
    units = CellUnits(cell)
    welder = cell.role_group("weld")
    steps, k = [], 0
    while k < len(lines):
        j = k
        while j + 1 < len(lines) and keys[j + 1] == keys[k]:
            j += 1
        tau = np.concatenate([lines[i].tau if i == k else lines[i].tau[1:] for i in range(k, j + 1)])
        q = np.concatenate([lines[i].q if i == k else lines[i].q[1:] for i in range(k, j + 1)])
        s = np.zeros(len(tau))
        tool = units.tool_frame(welder.name) if kinds[k] is MotionKind.WELD and welder is not None else None
        if tool is not None and units.part_frame is not None:
            p = tool_points(cell, q, tool, units.part_frame)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        steps.append(SceneStep(layers[k], kinds[k], ReplayedTrajectory(tau - tau[0], q, s)))
        k = j + 1
    if reference is not None and reference.plan is not None:
        return replace(reference.plan.scene(), steps=tuple(steps))
    layer_list = tuple(reference.layers[i] for i in sorted(reference.layers)) if reference is not None else ()
    bead = reference.bead_width if reference is not None and reference.bead_width else 4e-3
    standoff = reference.scan_standoff if reference is not None else 95 * MM
    return PlanScene(report.folder.name, cell, tuple(steps), layer_list, bead, standoff)


def write_replay_view(report: ReplayReport, cell, path, plan: PlanSource = None):
    """The report's 3D view (`waamopt.report.write_view`) of the replayed motion, written atomically."""
    return write_view(replayed_scene(report, cell, _reference(plan, cell)), path)
