"""How long a written motion line takes: the line-time model of the writer, applied to what is written.

Each unit list of a line covers a "travel" at its written speed: MOVJ travel = 100 * max over the list's
axes of |dq| / max joint speed (s at VJ=100 %), so its time = travel / VJ; MOVL / SMOVL travel = the chord
of the list robot's tool point between the written poses (in the controller's speed unit of length), in the
robot's base frame, or relative to the part (positioner TCP frame) for SMOVL and in the coordinated form,
so its time = travel / V. A list without a speed (the station under SMOVL) follows the others. The line
takes the longest list time. Positions are the written pulse counts read back to angles (`pulses.py`), so
the times are those of the job file, not of the unrounded plan.

The same functions serve the writer (choosing V / VJ, `writer._JobBuilder`) and anything that reads jobs
back (`job_line_times`).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from ..errors import ExportError
from .job import InformJob, cell_group_name, position_kind
from ..cell.pulses import from_pulses

SPEED_UNITS = {"mm/s": 1e3, "cm/min": 6e3}  # cell setting speed_unit -> factor from m/s
AT_SPEED = 0.25  # an end of a line planned slower than this fraction of the line's speed halfway along is in
# a start from or stop to rest (`planned_line_time`)
HELD = 0.01  # a plan "holds one speed" over a line when its speed a quarter, half and three quarters along
# agrees to this (relative)


def planned_line_time(s0: float, s1: float, d0: float, d1: float, speed_at, located) -> Optional[float]:
    """The planned time of a line of a linear motion from path position s0 to s1 (m) whose written end
    points lie d0 and d1 further along the path (the rounding of the pulses, ~0.01 mm at the torch): the one
    rule of the writer (which times the line by it) and the replay (which judges the line against it).
    Both ends at speed (`AT_SPEED`): located(s0 + d0, s1 + d1), the plan's time between where the points
    are. Else, from or to rest, where the plan holds one speed v over the line (`HELD`):
    (s1 + d1 - s0 - d0) / v (a line has no ramps in the controller model; the plan's ramp at a re-timed
    weld's end takes 1.2 % of a 1.6 mm line, and near rest a point a pulse off would read as milliseconds).
    Else None (the caller's own time). speed_at(s): the planned path speed (m/s) at path positions s."""
    held = speed_at(s0 + np.array([0.25, 0.5, 0.75]) * (s1 - s0))
    middle = float(held[1])
    if np.all(speed_at(np.array([s0, s1])) >= AT_SPEED * middle):
        return float(located(s0 + d0, s1 + d1))
    if middle > 0 and np.ptp(held) <= HELD * middle:
        return float((s1 + d1 - s0 - d0) / middle)
    return None
LINEAR_COMMANDS = ("MOVL", "SMOVL", "MOVC", "SMOVC")


def speed_unit(cell) -> tuple[str, float]:
    """The cell's V unit and its factor from m/s; ExportError naming the cell file and key otherwise."""
    unit = cell.settings.get("speed_unit")
    if unit not in SPEED_UNITS:
        raise ExportError(f"cell {cell.name!r} ({cell.source}): settings.speed_unit must be one of "
                          f"{sorted(SPEED_UNITS)}, got {unit!r}")
    return unit, SPEED_UNITS[unit]


def tool_points(cell, Q: np.ndarray, tool_frame: str, frame: str) -> np.ndarray:
    """Tool point (m) of `tool_frame` at joint rows Q (N, n_joints), expressed in `frame`: (N, 3)."""
    X_WT, X_WF = cell.pose(Q, tool_frame), cell.pose(Q, frame)
    return np.einsum("kji,kj->ki", X_WF[:, :3, :3], X_WT[:, :3, 3] - X_WF[:, :3, 3])


def joint_travel(cell, groups, Q: np.ndarray) -> np.ndarray:
    """MOVJ travel of a unit list between consecutive rows of Q: 100 * max over its axes |dq| / vmax
    (VJ percent x seconds), shape (N-1,)."""
    idx = [i for g in groups for i in cell.group(g).indices]
    return 100.0 * (np.abs(np.diff(Q[:, idx], axis=0)) / cell.max_velocity[idx]).max(axis=1)


def linear_travel(cell, robot: str, tool_frame: str, Q: np.ndarray, relative: bool, scale: float) -> np.ndarray:
    """MOVL travel of a robot's tool point between consecutive rows of Q: its chord in the robot's base
    frame, or relative to the part when `relative` (and the cell has a part frame), in the controller's
    speed unit times seconds (scale: factor from m/s), shape (N-1,)."""
    frame = cell.part_frame if relative and cell.part_frame else f"{robot}.base"
    return np.linalg.norm(np.diff(tool_points(cell, Q, tool_frame, frame), axis=0), axis=1) * scale


def tool_frame_of(cell, group: str, tool: Optional[int]) -> str:
    """The cell frame of a robot group with controller tool number `tool` (the last such frame, as the
    writer's default); ExportError if none."""
    frames = [n for n, f in cell.frame_specs.items() if n.startswith(group + ".") and f.tool_number == tool]
    if not frames:
        raise ExportError(f"cell {cell.name!r}: group {group} has no tool frame with tool number {tool}")
    return frames[-1]


def job_rows(job: InformJob, cell, start: Optional[np.ndarray] = None) -> np.ndarray:
    """Joint rows (n_motions, n_joints, rad) of a job: row k = where motion line k ends, from its written
    pulses; axes of groups the job does not move keep `start` (default: the cell's home)."""
    q = np.array(cell.home if start is None else start, dtype=float)
    names = {p.name: p for p in job.positions}
    rows = []
    for number, motion in enumerate(job.motions):
        for move, units in zip(motion.moves, job.groups):
            for target, unit in zip(move.targets, units):
                if target not in names:
                    raise ExportError(f"job {job.name}: motion {number + 1}: {target} is not defined")
                g = cell.group(cell_group_name(unit))
                q[g.start:g.stop] = from_pulses(cell, g.name, names[target].pulses)
        rows.append(q.copy())
    return np.array(rows).reshape(len(rows), cell.n_joints)


def job_line_times(job: InformJob, cell, start: Optional[np.ndarray] = None,
                   coordinated: bool = False) -> np.ndarray:
    """Time (s) of each motion line of a job from its written pulses and speeds (model above), shape
    (n_motions,). Line 0 starts at `start` (joint vector, e.g. where the previous job ended); without it
    line 0's time is NaN. coordinated: V of a MOVL in a unit list with a station is relative to the part
    (the writer's coordinated form; SMOVL always is)."""
    _, scale = speed_unit(cell)
    rows = job_rows(job, cell, start)
    Q = np.vstack([rows[:1] if start is None else np.asarray(start, dtype=float)[None, :], rows])
    tools = {}
    for p in job.positions:
        if p.kind == "C":
            tools.setdefault(p.name, p.tool)
    times = np.zeros(len(job.motions))
    for k, motion in enumerate(job.motions):
        pair = Q[k:k + 2]
        coordinated_line = motion.moves[0].command.startswith("S")
        longest = 0.0
        for part, (move, units) in enumerate(zip(motion.moves, job.groups)):
            groups = [cell_group_name(u) for u in units]
            if move.command in LINEAR_COMMANDS and move.v is not None:
                robot_k = next(i for i, u in enumerate(units) if position_kind(u) == "C")
                robot = groups[robot_k]
                frame = tool_frame_of(cell, robot, tools.get(move.targets[robot_k]))
                relative = move.command.startswith("S") or (coordinated and len(units) > 1)
                travel = linear_travel(cell, robot, frame, pair, relative, scale)[0]
                longest = max(longest, travel / move.v)
            elif move.command.endswith("MOVJ") and move.vj is not None:
                longest = max(longest, joint_travel(cell, groups, pair)[0] / move.vj)
            elif not (part > 0 and coordinated_line):
                raise ExportError(f"job {job.name}: motion {k + 1}: {move.command} without a speed")
        times[k] = longest
    if start is None and len(times):
        times[0] = np.nan
    return times

