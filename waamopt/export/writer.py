"""Timed motions -> INFORM jobs: a plan's layers as weld / scan / three-unit jobs, split to the point limit,
called in order from a parent job, written atomically.

Timing comes from the retimed Trajectory: the time of every written path sample is the exact inverse of
its parametrization s(t), so each motion line k lasts dt_k. A linear motion (approach, weld, retract, scan)
is `MOVL` with V = the robot tool point's chord in its base frame / dt_k (two_groups form) or the tool
point's chord relative to the part / dt_k (coordinated form, `SMOVL`), and every other unit list of the
line gets `+MOVJ` with VJ_k = 100 * max_i(|dq_i| / vmax_i) / dt_k, so all groups finish each segment
together and the torch moves relative to the part at the planned speed. Moves are `MOVJ` (one line when
the move is straight in joint space) with VJ from their duration.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..errors import ExportError, InvalidInput
from ..files import atomic_directory
from ..paths import JointPath, MotionKind
from ..plan import Plan
from ..retiming.trajectory import speeds_at, times_at
from .cell_units import CellUnits
from .fitting import FitSettings, fit_points
from .interpolation import Controller, UnitMove
from .job import (
    ARC_CONTINUED,
    ARC_CONTINUES,
    NAME_RULE,
    InformJob,
    Motion,
    Move,
    Position,
    controller_unit,
    position_kind,
    position_name,
)
from ..cell.pulses import from_pulses, pulse_ratios, to_pulses
from .reader import validate, validate_file
from .timing import joint_travel, linear_travel, planned_line_time, speed_unit, tool_points

WELD_FORMS = ("two_groups", "coordinated")
STRAIGHT_TOL_PULSES = 0.5  # a move whose samples stay this close to the joint-space chord is one MOVJ
STILL_PULSES = 0.5  # a segment in which no axis moves this much does not move at all
V_MIN, VJ_MIN, VJ_MAX = 0.1, 0.01, 100.0
V_STEP, VJ_STEP = 0.1, 0.01  # the written decimals
COMMENT_TEXT = 30  # characters of a section comment after its quote (the validator allows 32)


def speed_step(cell) -> float:
    """m/s: the step of a written V for this cell (V_STEP in its speed unit, the cell setting speed_unit): the
    finest difference between two torch speeds its controller runs."""
    return V_STEP / speed_unit(cell)[1]


class SpeedRoundingWarning(UserWarning):
    """Rounding V / VJ to the controller's decimals (or up to their minimum) changes segment times."""


@dataclass(frozen=True)
class ExportSettings:
    """How motions become jobs.

    max_points: most motion instructions per job; a longer layer job is split into sub-jobs (NAME_01,
      NAME_02, ...) at segment boundaries, whole motions kept together where they fit.
    fitting: how few points a linear motion is written with (`fitting.FitSettings`: the controller's
      interpolation within a path and a speed tolerance of the plan); None: every path sample.
    pl: PL of the points inside a motion (its last point, where a motion or the arc starts or ends: PL=0).
    weld_form: "two_groups" (MOVL V= robot speed in its base frame +MOVJ station VJ=) or "coordinated"
      (SMOVL V= speed relative to the part +MOVJ station without speed; needs the coordination option).
    arc_condition: ASF# of ARCON; None: round(feed_ipm / 10) + the cell setting arc_condition_offset.
    arc_across_split: keep the arc burning from one sub-job into the next (only if the controller allows
      it); False: ARCOF at the end of a sub-job and ARCON again at the start of the next.
    start_vj: VJ (percent) of the positioning MOVJ that opens every job (to where the job starts).
    speed_tolerance: relative change of a segment's time by rounding V / VJ above which a warning is given.
    tool_frames: tool frame per robot group (e.g. "R1.torch"); by default the last frame of the group
      with a tool_number in the cell file.
    job_prefix: first part of every job name (default: the problem name, upper case).
    date: the ///DATE of the jobs (default: now).
    """

    max_points: int = 900
    fitting: Optional[FitSettings] = FitSettings()
    pl: int = 1
    weld_form: str = "two_groups"
    arc_condition: Optional[int] = None
    arc_across_split: bool = False
    start_vj: float = 5.0
    speed_tolerance: float = 0.01
    tool_frames: tuple[str, ...] = ()
    job_prefix: Optional[str] = None
    date: Optional[datetime] = None

    def __post_init__(self):
        if not (isinstance(self.max_points, int) and self.max_points >= 2):
            raise InvalidInput(f"export settings: max_points must be an integer >= 2, got {self.max_points!r}")
        if self.fitting is not None and not isinstance(self.fitting, FitSettings):
            raise InvalidInput(f"export settings: fitting must be a FitSettings or None, got {self.fitting!r}")
        if not (isinstance(self.pl, int) and 0 <= self.pl <= 8):
            raise InvalidInput(f"export settings: pl must be 0-8, got {self.pl!r}")
        if self.weld_form not in WELD_FORMS:
            raise InvalidInput(f"export settings: weld_form must be one of {WELD_FORMS}, got {self.weld_form!r}")
        if self.arc_condition is not None and not (isinstance(self.arc_condition, int) and self.arc_condition >= 1):
            raise InvalidInput(f"export settings: arc_condition must be a positive integer, got {self.arc_condition!r}")
        if not VJ_MIN <= round(self.start_vj, 2) <= VJ_MAX:
            raise InvalidInput(f"export settings: start_vj must be {VJ_MIN}-{VJ_MAX} %, got {self.start_vj!r}")
        if not self.speed_tolerance >= 0:
            raise InvalidInput(f"export settings: speed_tolerance must be >= 0, got {self.speed_tolerance!r}")
        if self.job_prefix is not None and not NAME_RULE.match(self.job_prefix):
            raise InvalidInput(f"export settings: job_prefix {self.job_prefix!r} does not follow [A-Z][A-Z0-9_]*")


# ----- trajectories -> segments -----

@dataclass(frozen=True, eq=False)
class _Segment:
    """One motion line to configuration q (n_joints, rad) lasting dt (s): MOVL of `linear`'s tool, or
    MOVJ (linear None); arc: the arc burns along it; layer and kind: the plan motion it belongs to; where:
    the motion and sample, for messages. A linear motion's line also has `on_path`: where it runs on its
    planned motion, to time it between where its points are written (`_JobBuilder.at_written`)."""

    q: np.ndarray
    dt: float
    linear: Optional[str]
    arc: bool
    pl: int
    layer: int
    kind: MotionKind
    where: str
    on_path: Optional["_OnPath"] = None


@dataclass(frozen=True, eq=False)
class _OnPath:
    """A line of a linear motion on its planned path: the path positions s0, s1 (m) of its ends, the tool
    point relative to the part there p0, p1 (m) and the path's derivative dp/ds there tangent0, tangent1, and
    its trajectory (planned speeds and times)."""

    s0: float
    s1: float
    p0: np.ndarray
    p1: np.ndarray
    tangent0: np.ndarray
    tangent1: np.ndarray
    trajectory: object

    def time(self, d0: float, d1: float) -> Optional[float]:
        """`timing.planned_line_time` of the line with its ends d0, d1 further along the path."""
        tr = self.trajectory
        return planned_line_time(self.s0, self.s1, d0, d1, lambda s: speeds_at(tr, s),
                                 lambda a, b: float(np.diff(times_at(tr, [a, b]))[0]))


def _is_straight(cell, path) -> bool:
    q = path.q
    f = ((path.s - path.s[0]) / (path.s[-1] - path.s[0]))[:, None]
    chord = q[0] + f * (q[-1] - q[0])
    ratios = np.concatenate([pulse_ratios(cell, g.name) for g in cell.groups])
    return bool(np.all(np.abs(np.degrees(q - chord)) * ratios <= STRAIGHT_TOL_PULSES))


def _segments(trajectory, units: CellUnits, settings: ExportSettings, groups) -> list[_Segment]:
    """The motion lines of one timed motion in a job of unit lists `groups`: a linear motion at its fitted
    path positions (`_fitted`: the points the controller's interpolation needs; every sample with
    settings.fitting None); a move's end only when it is straight in joint space, else every sample."""
    path = trajectory.path
    linear = path.kind.linear
    robot = units.linear_robot(path) if linear else None
    for g in path.groups:
        controller_unit(units.group(g).name)  # unknown groups are errors here, before anything is written
    if linear:
        s = _fitted(trajectory, units, settings, groups, robot)
    elif not _is_straight(units.cell, path):
        s = path.s
    else:
        s = path.s[[0, -1]]
    sample = np.searchsorted(path.s, s)
    exact = path.s[np.minimum(sample, len(path.s) - 1)] == s
    q = np.where(exact[:, None], path.q[np.minimum(sample, len(path.s) - 1)], trajectory.geometry(s))
    index = np.interp(s, path.s, np.arange(len(path.s)))
    dt = np.diff(times_at(trajectory, s))
    last = len(s) - 1
    on_path = [None] * len(s)
    if linear and units.part_frame is not None:
        tool, frame, cell = units.tool_frame(robot), units.part_frame, units.cell
        h = 1e-6 * (path.s[-1] - path.s[0])
        ahead, behind = np.minimum(s + h, path.s[-1]), np.maximum(s - h, path.s[0])
        p = tool_points(cell, q, tool, frame)
        tangent = (tool_points(cell, trajectory.geometry(ahead), tool, frame)
                   - tool_points(cell, trajectory.geometry(behind), tool, frame)) / (ahead - behind)[:, None]
        on_path = [None] + [_OnPath(float(s[k - 1]), float(s[k]), p[k - 1], p[k], tangent[k - 1], tangent[k], trajectory)
                            for k in range(1, len(s))]
    return [_Segment(q[k], float(dt[k - 1]), robot, path.kind is MotionKind.WELD, settings.pl if k < last else 0,
                     path.layer, path.kind, f"layer {path.layer} {path.kind}, sample {index[k]:.4g}", on_path[k])
            for k in range(1, len(s))]


def _fitted(trajectory, units: CellUnits, settings: ExportSettings, groups, robot: str) -> np.ndarray:
    """The path positions a linear motion is written at (`fitting.fit_points`), checked under every command
    its robot's unit list may be written with: MOVL (SMOVL in the coordinated form), and also MOVJ when the
    robot shares its list with the station (the builder times such a line by VJ where V is too coarse). A
    weld of several speeds (a layer re-timed with per-segment speeds) is fitted stretch by stretch, cut where
    its speed profile changes speed: every line runs at one speed of the profile."""
    path = trajectory.path
    if settings.fitting is None:
        return path.s
    speeds = trajectory.speeds
    changes = [] if speeds is None else np.flatnonzero(np.diff(speeds.speeds)) + 1  # breaks where the speed changes
    if path.kind is not MotionKind.WELD or not len(changes):
        return _fit(trajectory, units, settings, groups, robot)
    breaks = np.concatenate([[path.s[0]], path.s[0] + speeds.breaks[changes], [path.s[-1]]])
    out = [path.s[:1]]
    for a, b in zip(breaks, breaks[1:]):
        s = np.concatenate([[a], path.s[(path.s > a + 1e-9) & (path.s < b - 1e-9)], [b]])
        sample = np.minimum(np.searchsorted(path.s, s), len(path.s) - 1)
        q = np.where((path.s[sample] == s)[:, None], path.q[sample], trajectory.geometry(s))
        piece = replace(trajectory, path=JointPath(path.kind, path.layer, s, q, path.groups, path.speeds))
        out.append(_fit(piece, units, settings, groups, robot)[1:])
    return np.concatenate(out)


def _fit(trajectory, units: CellUnits, settings: ExportSettings, groups, robot: str) -> np.ndarray:
    path = trajectory.path
    tool = units.tool_frame(robot)
    part = next((p for p in groups if robot in p), (robot,))
    others = tuple(g for p in groups for g in p if g != robot) or tuple(g for g in path.groups if g != robot)
    rest = (UnitMove(others, "MOVJ"),) if others else ()
    if settings.weld_form == "coordinated":
        commands = ("SMOVL",)
    else:
        commands = ("MOVL", "MOVJ") if len(part) > 1 else ("MOVL",)
    variants = [(UnitMove((robot,), c, robot=robot, tool=tool if c != "MOVJ" else None),) + rest for c in commands]
    riders = [(g, units.tool_frame(g)) for g in path.groups if g != robot and units.is_robot(g)]
    return fit_points(trajectory, units.controller(), variants, [(robot, tool)] + riders, settings.fitting)


# ----- jobs -----

@dataclass(frozen=True, eq=False)
class _Draft:
    """The motions that become one job (before splitting)."""

    layer: int
    label: str
    groups: tuple[tuple[str, ...], ...]  # cell group names per ///GROUP line
    trajectories: tuple


def _layout(units: CellUnits, members: set, primary: Optional[str]) -> tuple[tuple[str, ...], ...]:
    """///GROUP lines for a set of cell groups: one robot -> robot, station(s) as their own groups
    (RB1 + ST1); two robots -> the primary robot combined with the station(s), then the other robot
    (RB1,ST1 + RB2)."""
    order = [g.name for g in units.cell.groups if g.name in members]
    robots = [g for g in order if units.is_robot(g)]
    others = [g for g in order if g not in robots]
    if len(robots) <= 1:
        return tuple((g,) for g in robots + others)
    primary = primary or next((g for g in robots if units.group(g).role == "weld"), robots[0])
    return ((primary, *others),) + tuple((g,) for g in robots if g != primary)


def _drafts(units: CellUnits, trajectories: Sequence, by_layer: bool = True) -> list[_Draft]:
    """Consecutive motions of one layer share a job while their groups fit it: a job's groups grow until its
    weld or scan, and a linear motion of another robot starts a new job. The positioner is in every job.
    by_layer=False: the layer index does not separate jobs."""
    drafts, current = [], None
    for trajectory in trajectories:
        path = trajectory.path
        members = set(path.groups) | ({units.positioner} if units.positioner else set())
        robot = units.linear_robot(path) if path.kind.linear else None
        fits = current is not None and (current["layer"] == path.layer or not by_layer) and (
            members <= current["members"] or not current["main"]) and (robot is None or current["primary"] in (None, robot))
        if not fits:
            current = {"layer": path.layer, "members": set(), "primary": None, "main": False, "steps": []}
            drafts.append(current)
        current["members"] |= members
        current["primary"] = current["primary"] or robot
        current["main"] = current["main"] or path.kind.main
        current["steps"].append(trajectory)
    out = []
    for d in drafts:
        kinds = [t.path.kind for t in d["steps"]]
        label = "WELD" if MotionKind.WELD in kinds else "SCAN" if MotionKind.SCAN in kinds else "MOVE"
        out.append(_Draft(d["layer"], label, _layout(units, d["members"], d["primary"]), tuple(d["steps"])))
    return out


class ArcRestartWarning(UserWarning):
    """A weld longer than a job is cut into sub-jobs with the arc stopped and started again at each cut."""


def _chunks(steps: list[list[_Segment]], capacity: int) -> list[list[_Segment]]:
    """Pack the motions' segments into sub-jobs of at most `capacity` segments; a motion that does not fit
    the current sub-job but fits an empty one starts a new sub-job, longer ones are cut between segments."""
    chunks: list[list[_Segment]] = [[]]
    for segments in steps:
        if chunks[-1] and len(chunks[-1]) + len(segments) > capacity and len(segments) <= capacity:
            chunks.append([])
        for segment in segments:
            if len(chunks[-1]) == capacity:
                chunks.append([])
            chunks[-1].append(segment)
    return chunks


@dataclass(frozen=True)
class _Speed:
    """One unit list's part of a written line: command, "V" / "VJ" / None (no speed: the station under
    SMOVL), the written value, and the travel it covers (timing.py: the list's time = travel / value)."""

    command: str
    key: Optional[str]
    value: Optional[float]
    travel: float

    def time(self) -> float:
        return self.travel / self.value if self.key and self.travel > 0 else 0.0


class _JobBuilder:
    """Renders segments as one InformJob: positions, motion lines with speeds, arc, scanner and comment
    lines.

    Speeds come from what is written: each unit list's travel between the rounded positions of its line
    (timing.py) over the segment's planned time dt, rounded to the controller's decimals so that the line's
    time (its slowest list) is nearest dt; lines still off by more than speed_tolerance are recorded."""

    def __init__(self, units: CellUnits, settings: ExportSettings, date: str, arc_condition: Optional[int]):
        self.units, self.settings, self.date, self.arc_condition = units, settings, date, arc_condition
        self.io = units.cell.job_io
        self.rounding: list[tuple[str, int, str, float]] = []  # (job, file line, where, time change) beyond tolerance

    def build(self, name: str, groups, q_start: np.ndarray, segments: list[_Segment], arc_in: bool,
              arc_out: bool, comment: str) -> InformJob:
        units, cell = self.units, self.units.cell
        Q = np.vstack([q_start] + [s.q for s in segments])
        members = [g for part in groups for g in part]
        pulses = {g: to_pulses(cell, g, Q[:, units.group(g).start:units.group(g).stop]) for g in members}
        exact = {g: np.degrees(Q[:, units.group(g).start:units.group(g).stop]) * pulse_ratios(cell, g) for g in members}
        written = Q.copy()  # the positions as the controller reads them back from the pulses
        for g in members:
            written[:, units.group(g).start:units.group(g).stop] = from_pulses(cell, g, pulses[g])
        segments = self.at_written(segments, written)
        dt = np.array([math.nan] + [s.dt for s in segments])
        travel = self._travel(Q, written, groups, segments)
        rows = ([] if arc_in else [(0, None)]) + [(i + 1, s) for i, s in enumerate(segments)]
        lines = {row: self._line(segment, row, groups, travel) for row, segment in rows}
        comments = self._comments(rows, lines, travel, dt) if self.io.section_comments else {}
        errors: list[tuple[int, str]] = []
        late: list[tuple[int, str, float]] = []  # (instruction, where, time change)
        counters = {"C": 0, "BC": 0, "EC": 0}
        positions: dict[str, list[Position]] = {"C": [], "BC": [], "EC": []}
        instructions: list = []
        arc, scanning = arc_in, False
        if arc_in:
            instructions.append(ARC_CONTINUED)
        for row, segment in rows:
            problem = None
            if segment is not None:
                if not (math.isfinite(segment.dt) and segment.dt > 0):
                    problem = f"zero-speed segment ({segment.where}): it takes {segment.dt} s"
                elif all(np.abs(exact[g][row] - exact[g][row - 1]).max() < STILL_PULSES for g in members):
                    problem = f"zero-speed segment ({segment.where}): nothing moves in {segment.dt:.3f} s"
                elif all(np.array_equal(pulses[g][row], pulses[g][row - 1]) for g in members):
                    problem = f"zero-speed segment ({segment.where}): no axis moves by a pulse in {segment.dt:.3f} s"
                scan = self._scanning(segment, members)
                if scanning and not scan:
                    instructions.append(f"DOUT OT#({self.io.scanner_output}) OFF")
                if arc and not segment.arc:
                    instructions.append("ARCOF")
                if row in comments:
                    instructions.append(comments[row])
                if segment.arc and not arc:
                    instructions.append(f"ARCON ASF#({self.arc_condition})")
                if scan and not scanning:
                    instructions.append(f"DOUT OT#({self.io.scanner_output}) ON")
                arc, scanning = segment.arc, scan
            targets = []
            for part in groups:
                targets.append(())
                for g in part:
                    kind = position_kind(controller_unit(g))
                    targets[-1] += (position_name(kind, counters[kind]),)
                    counters[kind] += 1
                    tool = units.tool_number(g) if kind == "C" else None
                    positions[kind].append(Position(targets[-1][-1], tuple(int(p) for p in pulses[g][row]), tool))
            instructions.append(Motion(tuple(self._moves(lines[row], targets, segment))))
            if problem:
                errors.append((len(instructions) - 1, problem))
            elif segment is not None:
                change = max(s.time() for s in lines[row]) / segment.dt - 1.0
                if abs(change) > self.settings.speed_tolerance:
                    late.append((len(instructions) - 1, segment.where, change))
        if scanning:
            instructions.append(f"DOUT OT#({self.io.scanner_output}) OFF")
        if arc:
            instructions.append(ARC_CONTINUES if arc_out else "ARCOF")
        job = InformJob(name, tuple(tuple(controller_unit(g) for g in part) for part in groups),
                        tuple(positions["C"] + positions["BC"] + positions["EC"]), tuple(instructions),
                        self.date, comment)
        if errors:
            raise ExportError(f"job {name}: " + "; ".join(f"line {job.instruction_line(i)}: {m}" for i, m in errors))
        self.rounding += [(name, job.instruction_line(i), where, change) for i, where, change in late]
        return job

    def at_written(self, segments: list[_Segment], written: np.ndarray) -> list[_Segment]:
        """The lines of linear motions timed between where their points are written (rows of `written`, the
        first the start): the pulses' rounding moves a point along its path by d (~0.01 mm at the torch), and
        each line lasts `timing.planned_line_time` with its ends moved so, the rule the replay judges by, so
        that its tool keeps the planned speed. (Timed between the unrounded points instead, a 1.6 mm line of a
        re-timed weld ran up to 2 % off its speed.)"""
        frame, out = self.units.part_frame, []
        for k, segment in enumerate(segments, start=1):
            where = segment.on_path
            if where is None:
                out.append(segment)
                continue
            moved = tool_points(self.units.cell, written[[k - 1, k]], self.units.tool_frame(segment.linear), frame)
            d0, d1 = ((m - p) @ t / (t @ t) for m, p, t in zip(moved, (where.p0, where.p1), (where.tangent0, where.tangent1)))
            dt = where.time(float(d0), float(d1))
            out.append(replace(segment, dt=dt) if dt is not None and dt > 0.5 * segment.dt else segment)
        return out

    def _travel(self, Q: np.ndarray, written: np.ndarray, groups, segments) -> dict:
        """What each list's speed covers per line (index row - 1), from the written positions: ("J", k) the
        joint travel of list k, ("L", robot) its tool's chord as V measures it; and ("R", robot) the planned
        chord relative to the part (the comment's speed)."""
        cell, scale = self.units.cell, self.units.speed_scale
        out = {("J", k): joint_travel(cell, part, written) for k, part in enumerate(groups)}
        for robot in {s.linear for s in segments if s.linear}:
            tool = self.units.tool_frame(robot)
            out["L", robot] = linear_travel(cell, robot, tool, written, self.settings.weld_form == "coordinated", scale)
            if self.io.section_comments:
                out["R", robot] = linear_travel(cell, robot, tool, Q, True, scale)
        return out

    def _line(self, segment, row, groups, travel) -> list[_Speed]:
        """The written speeds of one line. The linear robot's list is MOVL (SMOVL in the coordinated two-group
        form) with V; combined with the station (three units, two_groups form) it is MOVJ with VJ instead
        when half a step of V is more than the tolerance and a step of VJ is a smaller fraction of its speed
        (a robot that barely moves while the station turns the part). The station under SMOVL has no speed; every other
        list is MOVJ with VJ. The positioning line (segment None) moves every list at start_vj."""
        if segment is None:
            return [_Speed("MOVJ", "VJ", round(self.settings.start_vj, 2), 0.0) for _ in groups]
        coordinated = self.settings.weld_form == "coordinated"
        options = []
        for k, part in enumerate(groups):
            joint = ("MOVJ", "VJ", float(travel["J", k][row - 1]))
            if segment.linear is None or segment.linear not in part:
                under_smovl = segment.linear and coordinated and len(groups[0]) == 1 and \
                    not any(self.units.is_robot(g) for g in part)
                options.append(("MOVJ", None, 0.0) if under_smovl else joint)
            elif k != 0:
                raise ExportError(f"{segment.where}: the linear motion of {segment.linear} must be in GROUP1")
            else:
                linear = float(travel["L", segment.linear][row - 1])
                if coordinated:
                    options.append(("SMOVL" if len(part) == 1 and len(groups) > 1 else "MOVL", "V", linear))
                else:
                    v_step, vj_step = _resolution("V", linear, segment.dt), _resolution("VJ", joint[2], segment.dt)
                    by_vj = len(part) > 1 and v_step / 2 > self.settings.speed_tolerance and vj_step < v_step
                    options.append(joint if by_vj else ("MOVL", "V", linear))
        return _rounded(options, segment.dt)

    def _moves(self, speeds: list[_Speed], targets, segment) -> list[Move]:
        pl = 0 if segment is None else segment.pl
        return [Move(s.command, names, v=s.value if s.key == "V" else None, vj=s.value if s.key == "VJ" else None,
                     pl=pl if k == 0 else None) for k, (s, names) in enumerate(zip(speeds, targets))]

    def _scanning(self, segment, members) -> bool:
        """The scanner records along this segment: a scan, or (continuous mode) a weld the scan robot rides
        along. Only with a scanner output in the cell file."""
        if self.io.scanner_output is None:
            return False
        return segment.kind is MotionKind.SCAN or (segment.kind is MotionKind.WELD and self.units.scan_robot in members)

    def _comments(self, rows, lines, travel, dt) -> dict[int, str]:
        """A comment line at the first row of each section (one motion of the plan) of the job: layer, kind
        and the commanded speed (linear motions: the planned speed relative to the part, min-max in the
        cell's unit; moves: the highest written VJ)."""
        sections: list[tuple[tuple, list[int], Optional[str]]] = []
        for row, segment in rows:
            if segment is None:
                continue
            key = (segment.layer, segment.kind)
            if not sections or sections[-1][0] != key:
                sections.append((key, [], segment.linear))
            sections[-1][1].append(row)
        out = {}
        for (layer, kind), section_rows, robot in sections:
            head = f"L{layer} {kind.value.upper()}"
            if robot is not None:
                speed = np.array([travel["R", robot][r - 1] / dt[r] for r in section_rows])
                lo, hi = f"{np.nanmin(speed):.1f}", f"{np.nanmax(speed):.1f}"
                unit = self.units.speed_unit.upper()
                text = f"{head} {lo}-{hi} {unit}" if lo != hi else f"{head} {hi} {unit}"
                if len(text) > COMMENT_TEXT:
                    text = f"{head} MAX {hi} {unit}"
            else:
                vj = max(s.value for r in section_rows for s in lines[r] if s.key == "VJ")
                text = f"{head} VJ={vj:.2f}"
            out[section_rows[0]] = "'" + text[:COMMENT_TEXT]
        return out


def _step(key: str) -> tuple[int, float]:
    """Decimals and minimum of a written V / VJ."""
    return (1, V_MIN) if key == "V" else (2, VJ_MIN)


def _resolution(key: str, travel: float, dt: float) -> float:
    """One step of a written V / VJ as a fraction of the speed that covers `travel` in dt (inf if it does
    not move or takes no time): rounding to the nearest step changes the time by up to half of it."""
    if not (travel > 0 and dt > 0):
        return math.inf
    return (V_STEP if key == "V" else VJ_STEP) / (travel / dt)


def _rounded(options: list[tuple[str, Optional[str], float]], dt: float) -> list[_Speed]:
    """Written speeds for one line's lists (command, key, travel) so that the line's time (the slowest
    list: travel / value) is nearest dt. Candidates: every list rounded up (finishing no later than dt),
    or one list (the pacer) rounded down or up and the others up; the best candidate wins, ties by the
    pacer whose step is the smallest fraction of its speed."""
    exact = [travel / dt if key and dt > 0 else 0.0 for _, key, travel in options]
    up = [_written(e, *_step(key), up=True) if key else None for e, (_, key, _) in zip(exact, options)]
    keyed = sorted((k for k, (_, key, _) in enumerate(options) if key), key=lambda k: _resolution(*options[k][1:], dt))
    candidates = []
    for k in keyed:
        decimals, minimum = _step(options[k][1])
        for value in (_written(exact[k], decimals, minimum), _written(exact[k], decimals, minimum, down=True), up[k]):
            candidates.append(up[:k] + [value] + up[k + 1:])
    candidates.append(up)

    def speeds(values) -> list[_Speed]:
        return [_Speed(command, key, value, travel) for (command, key, travel), value in zip(options, values)]

    def error(values) -> float:
        return abs(max(s.time() for s in speeds(values)) / dt - 1.0) if dt > 0 else 0.0

    return speeds(min(candidates, key=error))


def _written(exact: float, decimals: int, minimum: float, up: bool = False, down: bool = False) -> float:
    """A speed as written: `decimals` decimals (rounded up, down, or to the nearest), at least `minimum`.
    Values above the controller's maximum are kept for the validator to report."""
    scale = 10.0**decimals
    if up:
        value = math.ceil(exact * scale - 1e-6) / scale
    elif down:
        value = math.floor(exact * scale + 1e-6) / scale
    else:
        value = round(exact, decimals)
    return max(value, minimum)


def _job_prefix(settings: ExportSettings, default: str, longest_suffix: int) -> str:
    prefix = settings.job_prefix or (re.sub(r"[^A-Z0-9_]", "_", default.upper()).strip("_") or "JOB")
    if not prefix[0].isalpha():
        prefix = "J" + prefix
    room = 32 - longest_suffix
    if room < 1:
        raise ExportError(f"job names do not fit 32 characters (suffix of {longest_suffix})")
    return prefix[:room].rstrip("_") or prefix[0]


def _date(settings: ExportSettings) -> str:
    return (settings.date or datetime.now()).strftime("%Y/%m/%d %H:%M")


def _checked(job: InformJob, cell) -> InformJob:
    issues = validate(job.data(), cell)
    if issues:
        raise ExportError(f"job {job.name}: " + "; ".join(str(i) for i in issues))
    return job


class _Exporter:
    def __init__(self, cell, settings: ExportSettings, arc_condition: Optional[int]):
        self.cell, self.settings = cell, settings
        self.units = CellUnits(cell, settings.tool_frames)
        self.builder = _JobBuilder(self.units, settings, _date(settings), arc_condition)

    def jobs(self, name: str, draft: _Draft, comment: str) -> list[InformJob]:
        """One draft -> its job, or sub-jobs NAME_01, NAME_02 ... when longer than max_points."""
        steps = [_segments(t, self.units, self.settings, draft.groups) for t in draft.trajectories]
        if any(s.arc for segs in steps for s in segs) and self.builder.arc_condition is None:
            raise ExportError(f"job {name}: a weld needs an arc condition (ExportSettings.arc_condition or the "
                              "plan's wire feed with the cell setting arc_condition_offset)")
        chunks = _chunks(steps, self.settings.max_points - 1)
        cuts = sum(1 for a, b in zip(chunks, chunks[1:]) if a and b and a[-1].arc and b[0].arc)
        if cuts and not self.settings.arc_across_split:
            warnings.warn(f"job {name}: a weld of {sum(s.arc for segs in steps for s in segs)} lines is longer than "
                          f"max_points ({self.settings.max_points}) allows: cut into sub-jobs with {cuts} arc "
                          "restart(s) (ARCOF / ARCON); arc_across_split keeps it burning if the controller does",
                          ArcRestartWarning, stacklevel=4)
        q = draft.trajectories[0].path.q[0]
        jobs = []
        for j, chunk in enumerate(chunks):
            arc_in = bool(j > 0 and self.settings.arc_across_split and chunks[j - 1][-1].arc and chunk[0].arc)
            arc_out = bool(j + 1 < len(chunks) and self.settings.arc_across_split and chunk[-1].arc and chunks[j + 1][0].arc)
            sub = name if len(chunks) == 1 else f"{name}_{j + 1:02d}"
            note = comment if len(chunks) == 1 else f"{comment} {j + 1}/{len(chunks)}"
            jobs.append(_checked(self.builder.build(sub, draft.groups, q, chunk, arc_in, arc_out, note[:32]), self.cell))
            q = chunk[-1].q
        return jobs

    def parent(self, name: str, called: list[InformJob], comment: str, layers: Sequence[int] = (),
               welded: frozenset = frozenset(), wait_first: bool = False) -> InformJob:
        """The job that calls `called` in order. layers: the layer of each called job; before the first job
        of every welded layer after the first (and of the first too with wait_first), the cell's interpass
        wait (TIMER and / or WAIT IN#), and with section comments a comment line per layer."""
        io, instructions, first = self.units.cell.job_io, [], not wait_first
        for k, job in enumerate(called):
            if layers and (k == 0 or layers[k] != layers[k - 1]):
                if io.section_comments:
                    instructions.append(f"'LAYER {layers[k]}")
                if layers[k] in welded:
                    if not first:
                        instructions += _interpass(io)
                    first = False
            instructions.append(f"CALL JOB:{job.name}")
        job = InformJob(name, called[0].groups, (), tuple(instructions), self.builder.date, comment[:32])
        return _checked(job, self.cell)

    def warn(self, where: str) -> None:
        rounding = self.builder.rounding
        if rounding:
            worst = sorted(rounding, key=lambda r: -abs(r[3]))
            listed = "; ".join(f"job {job} line {line}: {change:+.1%} ({at})" for job, line, at, change in worst[:5])
            more = f"; and {len(rounding) - 5} more" if len(rounding) > 5 else ""
            warnings.warn(f"{where}: with the written V / VJ and pulses, {len(rounding)} segment(s) take more than "
                          f"{self.settings.speed_tolerance:.0%} longer or shorter than planned (V steps of "
                          f"{V_STEP} {self.units.speed_unit}, VJ of {VJ_STEP} %): {listed}{more}",
                          SpeedRoundingWarning, stacklevel=3)


def _interpass(io) -> list[str]:
    """The interpass wait of the cell file: TIMER, then WAIT for the input."""
    lines = []
    if io.interpass_timer_s is not None:
        lines.append(f"TIMER T={io.interpass_timer_s:.2f}")
    if io.interpass_input is not None:
        lines.append(f"WAIT IN#({io.interpass_input})=ON")
    return lines


def arc_condition(cell, feed_ipm: float, settings: ExportSettings = ExportSettings()) -> int:
    """ASF# of the arc start: the setting, else round(feed_ipm / 10) + cell setting arc_condition_offset."""
    if settings.arc_condition is not None:
        return settings.arc_condition
    offset = cell.settings.get("arc_condition_offset")
    if not isinstance(offset, int) or isinstance(offset, bool) or offset < 0:
        raise ExportError(f"cell {cell.name!r} ({cell.source}): settings.arc_condition_offset must be an integer "
                          f">= 0, got {offset!r}")
    condition = round(feed_ipm / 10) + offset
    if condition < 1:
        raise ExportError(f"arc condition {condition} from feed {feed_ipm} ipm is not a valid ASF# (>= 1)")
    return condition


def trajectory_jobs(name: str, trajectories: Sequence, cell, settings: ExportSettings = ExportSettings(),
                    arc_condition: Optional[int] = None) -> list[InformJob]:
    """Consecutive trajectories (joined end to start) as ONE job named `name`, or its sub-jobs NAME_01 ...
    when longer than settings.max_points. Their groups (plus the positioner) must fit one layout."""
    if not NAME_RULE.match(name) or len(name) > 29:
        raise ExportError(f"job name {name!r} must follow [A-Z][A-Z0-9_]{{0,28}} (room for a sub-job suffix)")
    if not trajectories:
        raise ExportError(f"job {name}: no motions")
    exporter = _Exporter(cell, settings, settings.arc_condition if settings.arc_condition is not None else arc_condition)
    drafts = _drafts(exporter.units, trajectories, by_layer=False)
    if len(drafts) != 1:
        raise ExportError(f"job {name}: the motions need {len(drafts)} different group layouts; export them as "
                          "separate jobs")
    jobs = exporter.jobs(name, drafts[0], f"{drafts[0].label} {name}")
    exporter.warn(f"job {name}")
    return jobs


def plan_jobs(plan: Plan, settings: ExportSettings = ExportSettings()) -> list[InformJob]:
    """Every job of a plan, the parent first: <PREFIX>_MAIN calls the layer jobs (<PREFIX>_L000_WELD,
    <PREFIX>_L000_SCAN, ...; sub-jobs _01, _02 ... when split) in execution order."""
    return _program(plan.name, [step.trajectory for step in plan.steps], plan.cell, plan.part.feed_ipm, settings,
                    "MAIN", lambda layers: f"{plan.name} {layers} LAYERS", f"plan {plan.name}")


def layer_jobs(name: str, layer: int, trajectories: Sequence, cell, feed_ipm: float,
               settings: ExportSettings = ExportSettings(), interpass: bool = True, digits: int = 3) -> list[InformJob]:
    """The jobs of one layer's motions (the plan's steps of that pass, in order, e.g. with a re-timed weld), the
    parent first: <PREFIX>_L###_MAIN calls <PREFIX>_L###_WELD, <PREFIX>_L###_SCAN ... named as `plan_jobs`
    names them in a plan of `name` with layer numbers of `digits` digits, so they take the place of the plan's
    jobs of that layer on the controller. interpass: the cell's interpass wait before the weld (every layer
    after the part's first, as in the plan's parent job)."""
    if any(tr.path.layer != layer for tr in trajectories):
        raise ExportError(f"layer {layer} jobs: motions of layers {sorted({tr.path.layer for tr in trajectories})}")
    width = max(3, digits, len(str(layer)))
    return _program(name, trajectories, cell, feed_ipm, settings, f"L{layer:0{width}d}_MAIN",
                    lambda layers: f"{name} LAYER {layer}", f"layer {layer} of {name}", interpass, digits)


def _program(title: str, trajectories: Sequence, cell, feed_ipm: float, settings: ExportSettings, parent: str,
             comment, where: str, wait_first: bool = False, digits: int = 3) -> list[InformJob]:
    """Timed motions in order as jobs (one per weld / scan and the moves with them, `_drafts`), the parent job
    <PREFIX>_<parent> that calls them first; comment(n_layers): the parent's comment."""
    exporter = _Exporter(cell, settings, arc_condition(cell, feed_ipm, settings))
    drafts = _drafts(exporter.units, trajectories)
    width = max(3, digits, len(str(max(d.layer for d in drafts))))
    names, labels = [], {}
    for d in drafts:
        key = (d.layer, d.label)
        labels[key] = labels.get(key, 0) + 1
        names.append(f"L{d.layer:0{width}d}_{d.label}" + (str(labels[key]) if labels[key] > 1 else ""))
    longest = max(len(n) for n in names + [parent]) + 1 + 3  # "_" + a sub-job suffix "_NN"
    prefix = _job_prefix(settings, title, longest)
    jobs, job_layers = [], []
    for d, n in zip(drafts, names):
        made = exporter.jobs(f"{prefix}_{n}", d, f"LAYER {d.layer} {d.label}")
        jobs += made
        job_layers += [d.layer] * len(made)
    exporter.warn(where)
    layers = len({d.layer for d in drafts})
    welded = frozenset(d.layer for d in drafts if d.label == "WELD")
    main = exporter.parent(f"{prefix}_{parent}", jobs, comment(layers).upper(), job_layers, welded, wait_first)
    return [main] + jobs


def write_jobs(plan: Plan, folder, settings: ExportSettings = ExportSettings(), force: bool = False) -> list[Path]:
    """Write every job of a plan as folder/<NAME>.JBI (parent first in the returned list): `write_job_files`."""
    return write_job_files(plan_jobs(plan, settings), folder, plan.cell, force)


def write_job_files(jobs: Sequence[InformJob], folder, cell, force: bool = False) -> list[Path]:
    """Write jobs as folder/<NAME>.JBI (in the order given). All files are written into a temporary folder
    beside `folder`, each read back and validated against the cell, and only then renamed into place: a
    failure leaves nothing (ExportError / InvalidInput)."""
    folder = Path(folder)
    with atomic_directory(folder, force) as tmp:
        for job in jobs:
            path = tmp / f"{job.name}.JBI"
            try:
                path.write_bytes(job.data())
            except OSError as exc:
                raise ExportError(f"job {job.name}: cannot write {folder / path.name}: {exc.strerror or exc}") from None
            issues = validate_file(path, cell)
            if issues:
                raise ExportError(f"job {job.name} as written: " + "; ".join(str(i) for i in issues))
    return [folder / f"{job.name}.JBI" for job in jobs]
