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
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..errors import ExportError, InvalidInput
from ..retiming.trajectory import times_at
from .fitting import FitSettings, fit_points
from .interpolation import Controller, UnitMove, tool_points
from .job import (ARC_CONTINUED, ARC_CONTINUES, NAME_RULE, InformJob, Motion, Move, Position, controller_unit,
                  position_kind, position_name)
from .pulses import pulse_ratios, to_pulses
from .reader import validate, validate_file

SPEED_UNITS = {"mm/s": 1e3, "cm/min": 6e3}  # cell setting speed_unit -> factor from m/s
LINEAR_KINDS = ("approach", "weld", "retract", "scan")
MAIN_KINDS = ("weld", "scan")
WELD_FORMS = ("two_groups", "coordinated")
STRAIGHT_TOL_PULSES = 0.5  # a move whose samples stay this close to the joint-space chord is one MOVJ
STILL_PULSES = 0.5  # a segment in which no axis moves this much does not move at all
V_MIN, VJ_MIN, VJ_MAX = 0.1, 0.01, 100.0
V_STEP, VJ_STEP = 0.1, 0.01  # the written decimals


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
    speed_tolerance: float = 0.02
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


# ----- the cell as the controller sees it -----

class _Units:
    """Tool frames, tool numbers, base and part frames, speed unit of one cell (ExportError when missing)."""

    def __init__(self, cell, settings: ExportSettings):
        self.cell, self.settings = cell, settings
        unit = cell.settings.get("speed_unit")
        if unit not in SPEED_UNITS:
            raise ExportError(f"cell {cell.name!r} ({cell.source}): settings.speed_unit must be one of "
                              f"{sorted(SPEED_UNITS)}, got {unit!r}")
        self.speed_unit, self.speed_scale = unit, SPEED_UNITS[unit]
        self.positioner = next((g.name for g in cell.groups if g.role == "positioner"), None)
        self.part_frame = f"{self.positioner}.tcp" if self.positioner else None
        if self.part_frame not in cell.frame_specs:
            self.part_frame = None
        self.tool_frames = {}
        for frame in settings.tool_frames:
            spec = cell.frame_specs.get(frame)
            if spec is None or spec.tool_number is None:
                raise ExportError(f"unknown tool {frame!r}: not a tool frame (with a tool_number) of cell {cell.name!r}")
            self.tool_frames[frame.split(".", 1)[0]] = frame

    def group(self, name: str):
        try:
            return self.cell.group(name)
        except InvalidInput as exc:
            raise ExportError(str(exc)) from None

    def tool_frame(self, group: str) -> str:
        if group not in self.tool_frames:
            frames = [n for n, f in self.cell.frame_specs.items() if n.startswith(group + ".") and f.tool_number is not None]
            if not frames:
                raise ExportError(f"unknown tool: group {group} of cell {self.cell.name!r} has no tool frame with a "
                                  "tool_number (needed for its ///TOOL)")
            self.tool_frames[group] = frames[-1]
        return self.tool_frames[group]

    def tool_number(self, group: str) -> int:
        return self.cell.frame_specs[self.tool_frame(group)].tool_number

    def is_robot(self, group: str) -> bool:
        return self.group(group).role != "positioner" and position_kind(controller_unit(group)) == "C"

    def linear_robot(self, path) -> str:
        """The robot whose tool a linear motion moves: the only robot of the path, else the one whose role
        fits the motion (scan robot for scans, weld robot otherwise)."""
        robots = [g for g in path.groups if self.is_robot(g)]
        role = "scan" if path.kind == "scan" else "weld"
        fitting = [g for g in robots if self.group(g).role == role]
        if len(robots) == 1:
            return robots[0]
        if fitting:
            return fitting[0]
        raise ExportError(f"{path.kind} path (layer {path.layer}): no robot moves its tool along it "
                          f"(groups {path.groups})")

    def tool_points(self, q: np.ndarray, group: str, relative: bool) -> np.ndarray:
        """Tool point (m) of a robot at joint rows q, in its base frame or (relative) in the part frame."""
        frame = self.part_frame if relative and self.part_frame else f"{group}.base"
        return tool_points(self.cell, q, self.tool_frame(group), frame)

    def controller(self) -> Controller:
        """The controller's interpolation model on this cell (`interpolation.Controller`)."""
        return Controller(self.cell, self.part_frame, self.speed_scale)


# ----- trajectories -> segments -----

@dataclass(frozen=True, eq=False)
class _Segment:
    """One motion line to configuration q (n_joints, rad) lasting dt (s): MOVL of `linear`'s tool, or
    MOVJ (linear None); arc: the arc burns along it; where: the motion and sample, for messages."""

    q: np.ndarray
    dt: float
    linear: Optional[str]
    arc: bool
    pl: int
    where: str


def _is_straight(cell, path) -> bool:
    q = path.q
    f = ((path.s - path.s[0]) / (path.s[-1] - path.s[0]))[:, None]
    chord = q[0] + f * (q[-1] - q[0])
    ratios = np.concatenate([pulse_ratios(cell, g.name) for g in cell.groups])
    return bool(np.all(np.abs(np.degrees(q - chord)) * ratios <= STRAIGHT_TOL_PULSES))


def _segments(trajectory, units: _Units, settings: ExportSettings, groups) -> list[_Segment]:
    """The motion lines of one timed motion in a job of unit lists `groups`: a linear motion at its fitted
    path positions (`_fitted`: the points the controller's interpolation needs; every sample with
    settings.fitting None); a move's end only when it is straight in joint space, else every sample."""
    path = trajectory.path
    linear = path.kind in LINEAR_KINDS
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
    return [_Segment(q[k], float(dt[k - 1]), robot, path.kind == "weld", settings.pl if k < last else 0,
                     f"layer {path.layer} {path.kind}, sample {index[k]:.4g}")
            for k in range(1, len(s))]


def _fitted(trajectory, units: _Units, settings: ExportSettings, groups, robot: str) -> np.ndarray:
    """The path positions a linear motion is written at (`fitting.fit_points`), checked under every command
    its robot's unit list may be written with: MOVL (SMOVL in the coordinated form), and also MOVJ when the
    robot shares its list with the station (the builder times such a line by VJ where V is too coarse)."""
    path = trajectory.path
    if settings.fitting is None:
        return path.s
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


def _layout(units: _Units, members: set, primary: Optional[str]) -> tuple[tuple[str, ...], ...]:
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


def _drafts(units: _Units, trajectories: Sequence, by_layer: bool = True) -> list[_Draft]:
    """Consecutive motions of one layer share a job while their groups fit it: a job's groups grow until its
    weld or scan, and a linear motion of another robot starts a new job. The positioner is in every job.
    by_layer=False: the layer index does not separate jobs."""
    drafts, current = [], None
    for trajectory in trajectories:
        path = trajectory.path
        members = set(path.groups) | ({units.positioner} if units.positioner else set())
        robot = units.linear_robot(path) if path.kind in LINEAR_KINDS else None
        fits = current is not None and (current["layer"] == path.layer or not by_layer) and (
            members <= current["members"] or not current["main"]) and (robot is None or current["primary"] in (None, robot))
        if not fits:
            current = {"layer": path.layer, "members": set(), "primary": None, "main": False, "steps": []}
            drafts.append(current)
        current["members"] |= members
        current["primary"] = current["primary"] or robot
        current["main"] = current["main"] or path.kind in MAIN_KINDS
        current["steps"].append(trajectory)
    out = []
    for d in drafts:
        kinds = [t.path.kind for t in d["steps"]]
        label = "WELD" if "weld" in kinds else "SCAN" if "scan" in kinds else "MOVE"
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


class _JobBuilder:
    """Renders segments as one InformJob: positions, motion lines with speeds, arc instructions."""

    def __init__(self, units: _Units, settings: ExportSettings, date: str, arc_condition: Optional[int]):
        self.units, self.settings, self.date, self.arc_condition = units, settings, date, arc_condition
        self.rounding: list[tuple[str, float]] = []  # (where, relative time change) beyond the tolerance

    def build(self, name: str, groups, q_start: np.ndarray, segments: list[_Segment], arc_in: bool,
              arc_out: bool, comment: str) -> InformJob:
        units, cell = self.units, self.units.cell
        Q = np.vstack([q_start] + [s.q for s in segments])
        dt = np.array([math.nan] + [s.dt for s in segments])
        members = [g for part in groups for g in part]
        pulses = {g: to_pulses(cell, g, Q[:, units.group(g).start:units.group(g).stop]) for g in members}
        exact = {g: np.degrees(Q[:, units.group(g).start:units.group(g).stop]) * pulse_ratios(cell, g) for g in members}
        vj = {k: self._vj(Q, dt, part) for k, part in enumerate(groups)}
        v = {r: self._v(Q, dt, r) for r in {s.linear for s in segments if s.linear}}
        errors: list[tuple[int, str]] = []
        counters = {"C": 0, "BC": 0, "EC": 0}
        positions: dict[str, list[Position]] = {"C": [], "BC": [], "EC": []}
        instructions: list = []
        arc = arc_in
        if arc_in:
            instructions.append(ARC_CONTINUED)
        rows = ([] if arc_in else [(0, None)]) + [(i + 1, s) for i, s in enumerate(segments)]
        for row, segment in rows:
            problem = None
            if segment is not None:
                if not (math.isfinite(segment.dt) and segment.dt > 0):
                    problem = f"zero-speed segment ({segment.where}): it takes {segment.dt} s"
                elif all(np.abs(exact[g][row] - exact[g][row - 1]).max() < STILL_PULSES for g in members):
                    problem = f"zero-speed segment ({segment.where}): nothing moves in {segment.dt:.3f} s"
                if segment.arc and not arc:
                    instructions.append(f"ARCON ASF#({self.arc_condition})")
                elif arc and not segment.arc:
                    instructions.append("ARCOF")
                arc = segment.arc
            targets = []
            for part in groups:
                targets.append(())
                for g in part:
                    kind = position_kind(controller_unit(g))
                    targets[-1] += (position_name(kind, counters[kind]),)
                    counters[kind] += 1
                    tool = units.tool_number(g) if kind == "C" else None
                    positions[kind].append(Position(targets[-1][-1], tuple(int(p) for p in pulses[g][row]), tool))
            speeds = self._speeds(segment, row, v, vj, groups)
            moves = self._moves(speeds, targets, segment)
            self._note_rounding(speeds, moves, segment)
            instructions.append(Motion(tuple(moves)))
            if problem:
                errors.append((len(instructions) - 1, problem))
        if arc:
            instructions.append(ARC_CONTINUES if arc_out else "ARCOF")
        job = InformJob(name, tuple(tuple(controller_unit(g) for g in part) for part in groups),
                        tuple(positions["C"] + positions["BC"] + positions["EC"]), tuple(instructions),
                        self.date, comment)
        if errors:
            raise ExportError(f"job {name}: " + "; ".join(f"line {job.instruction_line(i)}: {m}" for i, m in errors))
        return job

    def _vj(self, Q: np.ndarray, dt: np.ndarray, part) -> np.ndarray:
        """Exact VJ (percent) of one unit list per row: the slowest-limited axis sets the time."""
        idx = [i for g in part for i in self.units.group(g).indices]
        ratio = np.abs(np.diff(Q[:, idx], axis=0)) / self.units.cell.max_velocity[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.concatenate([[math.nan], 100.0 * ratio.max(axis=1) / dt[1:]])

    def _v(self, Q: np.ndarray, dt: np.ndarray, robot: str) -> np.ndarray:
        """Exact V (controller unit) of a robot's tool per row: its chord in its base frame (two_groups) or
        relative to the part (coordinated) over the segment time."""
        p = self.units.tool_points(Q, robot, relative=self.settings.weld_form == "coordinated")
        chord = np.linalg.norm(np.diff(p, axis=0), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.concatenate([[math.nan], chord / dt[1:] * self.units.speed_scale])

    def _speeds(self, segment, row, v, vj, groups) -> list[tuple[str, Optional[str], float]]:
        """Per unit list of a line: (command, "V" / "VJ" / None, exact value). The linear robot's list is
        MOVL (SMOVL in the coordinated two-group form) with V; combined with the station (three units, two_groups
        form) it is MOVJ with VJ instead when rounding V would change the time by more than the tolerance
        and VJ expresses it more finely (a robot that barely moves while the station turns the part). The station under SMOVL has no speed; every other
        list is MOVJ with VJ."""
        coordinated = self.settings.weld_form == "coordinated"
        out = []
        for k, part in enumerate(groups):
            if segment is None:
                out.append(("MOVJ", "VJ", self.settings.start_vj))
            elif segment.linear is None or segment.linear not in part:
                under_smovl = segment.linear and coordinated and len(groups[0]) == 1 and \
                    not any(self.units.is_robot(g) for g in part)
                out.append(("MOVJ", None, math.nan) if under_smovl else ("MOVJ", "VJ", _finite(vj[k][row])))
            elif k != 0:
                raise ExportError(f"{segment.where}: the linear motion of {segment.linear} must be in GROUP1")
            else:
                speed = _finite(v[segment.linear][row])
                if coordinated:
                    out.append(("SMOVL" if len(part) == 1 and len(groups) > 1 else "MOVL", "V", speed))
                elif len(part) > 1 and 0.5 * V_STEP / max(speed, 1e-12) > self.settings.speed_tolerance and \
                        V_STEP / max(speed, 1e-12) > VJ_STEP / max(_finite(vj[k][row]), 1e-12):
                    out.append(("MOVJ", "VJ", _finite(vj[k][row])))
                else:
                    out.append(("MOVL", "V", speed))
        return out

    def _moves(self, speeds, targets, segment) -> list[Move]:
        """The written moves. One list's speed is rounded to the nearest step: the one whose step is the
        smallest fraction of its speed (it sets the line's time most precisely; under SMOVL always V). The
        others are rounded up, so they finish a hair early (by less than one step times dt) and never slow
        the line."""
        steps = [(V_STEP if key == "V" else VJ_STEP) / max(exact, 1e-12) if key else math.inf
                 for _, key, exact in speeds]
        nearest = 0 if segment is None or (segment.linear and self.settings.weld_form == "coordinated") \
            else int(np.argmin(steps))
        pl = 0 if segment is None else segment.pl
        moves = []
        for k, ((command, key, exact), names) in enumerate(zip(speeds, targets)):
            value = round(exact, 2) if segment is None else (
                _written(exact, 1 if key == "V" else 2, V_MIN if key == "V" else VJ_MIN, up=k != nearest) if key else None)
            moves.append(Move(command, names, v=value if key == "V" else None, vj=value if key == "VJ" else None,
                              pl=pl if k == 0 else None))
        return moves

    def _note_rounding(self, speeds, moves, segment) -> None:
        """Time of the line with the written speeds vs dt (each unit list takes dt * exact / written)."""
        if segment is None or not (math.isfinite(segment.dt) and segment.dt > 0):
            return
        times = [exact / (move.v if key == "V" else move.vj) for (_, key, exact), move in zip(speeds, moves) if key]
        change = max(times) - 1.0
        if abs(change) > self.settings.speed_tolerance:
            self.rounding.append((segment.where, change))


def _finite(value) -> float:
    return float(value) if math.isfinite(value) else 0.0


def _written(exact: float, decimals: int, minimum: float, up: bool = False) -> float:
    """A speed as written: `decimals` decimals (rounded up, or to the nearest), at least `minimum`. Values
    above the controller's maximum are kept for the validator to report."""
    scale = 10.0**decimals
    value = math.ceil(exact * scale - 1e-6) / scale if up else round(exact, decimals)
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
        self.units = _Units(cell, settings)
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

    def parent(self, name: str, called: list[InformJob], comment: str) -> InformJob:
        job = InformJob(name, called[0].groups, (), tuple(f"CALL JOB:{j.name}" for j in called),
                        self.builder.date, comment[:32])
        return _checked(job, self.cell)

    def warn(self, where: str) -> None:
        rounding = self.builder.rounding
        if rounding:
            worst = max(rounding, key=lambda r: abs(r[1]))
            warnings.warn(f"{where}: rounding V / VJ changes the time of {len(rounding)} segment(s) by more than "
                          f"{self.settings.speed_tolerance:.0%} (worst {worst[1]:+.1%} at {worst[0]})",
                          SpeedRoundingWarning, stacklevel=3)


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


def plan_jobs(plan, settings: ExportSettings = ExportSettings()) -> list[InformJob]:
    """Every job of a plan, the parent first: <PREFIX>_MAIN calls the layer jobs (<PREFIX>_L000_WELD,
    <PREFIX>_L000_SCAN, ...; sub-jobs _01, _02 ... when split) in execution order."""
    cell = plan.cell
    exporter = _Exporter(cell, settings, arc_condition(cell, plan.part.feed_ipm, settings))
    drafts = _drafts(exporter.units, [step.trajectory for step in plan.steps])
    width = max(3, len(str(max(d.layer for d in drafts))))
    names, labels = [], {}
    for d in drafts:
        key = (d.layer, d.label)
        labels[key] = labels.get(key, 0) + 1
        names.append(f"L{d.layer:0{width}d}_{d.label}" + (str(labels[key]) if labels[key] > 1 else ""))
    longest = max(len(n) for n in names) + 1 + 3  # "_" + a sub-job suffix "_NN"
    prefix = _job_prefix(settings, plan.problem.name, longest)
    jobs = []
    for d, n in zip(drafts, names):
        jobs += exporter.jobs(f"{prefix}_{n}", d, f"LAYER {d.layer} {d.label}")
    exporter.warn(f"plan {plan.problem.name}")
    layers = len({d.layer for d in drafts})
    return [exporter.parent(f"{prefix}_MAIN", jobs, f"{plan.problem.name} {layers} LAYERS".upper())] + jobs


def write_jobs(plan, folder, settings: ExportSettings = ExportSettings(), force: bool = False) -> list[Path]:
    """Write every job of a plan as folder/<NAME>.JBI (parent first in the returned list). All files are
    written into a temporary folder beside `folder`, each read back and validated against the cell, and
    only then renamed into place: a failure leaves nothing (ExportError / InvalidInput)."""
    from ..files import atomic_directory

    jobs = plan_jobs(plan, settings)
    folder = Path(folder)
    with atomic_directory(folder, force) as tmp:
        for job in jobs:
            path = tmp / f"{job.name}.JBI"
            try:
                path.write_bytes(job.data())
            except OSError as exc:
                raise ExportError(f"job {job.name}: cannot write {folder / path.name}: {exc.strerror or exc}") from None
            issues = validate_file(path, plan.cell)
            if issues:
                raise ExportError(f"job {job.name} as written: " + "; ".join(str(i) for i in issues))
    return [folder / f"{job.name}.JBI" for job in jobs]
