"""The controller's motion between written points: the model `replay.py` reconstructs jobs with and
`fitting.py` chooses the written points by (one model, so what is fitted is what is replayed).

A motion line moves each of its unit lists from the previous line's point to its own:
- MOVJ: joint-linear over the list's axes.
- MOVL: the robot's tool point straight in the robot's base frame, its orientation turning about one axis
  (slerp); a station in the same list (RB1,ST1) joint-linear.
- SMOVL (coordinated): the tool point straight relative to the part (positioner TCP frame), the station
  joint-linear.
The joints of a Cartesian list's robot follow by IK (`cell/ik.py`) from the joint-linear interpolation of the
line (which starts at the line's start configuration).

Timing: the line-time model of `timing.py` (the writer's): each unit list covers its travel at its written
speed (a Cartesian list its tool chord in its base frame for MOVL, relative to the part for SMOVL, over V;
a MOVJ list 100 max_i(|dq_i| / vmax_i) over VJ; a list without a speed, the station under SMOVL, moves with
the line), the line lasts the longest (`timing.job_line_times`). Within the line, by default every list is
spread over the whole line (they finish together); `together=False` lets each run at its own speed and
wait at its end (whether the DX200 synchronises the groups of one non-coordinated line is not known: both
are offered). Every line starts and ends at rest at its points at constant speed in between: PL
(blending) and the controller's acceleration ramps are not modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from ..cell.ik import tool_ik
from ..errors import ExportError, InvalidInput
from ..units import MM
from .timing import joint_travel, linear_travel

CARTESIAN = ("MOVL", "SMOVL")
COMMANDS = ("MOVJ",) + CARTESIAN
IK_POSITION_TOL = 1e-6  # m: an IK solution farther than this from the interpolated pose is a failure
IK_ANGLE_TOL = 1e-5  # rad


@dataclass(frozen=True)
class UnitMove:
    """One unit list of a motion line as the controller moves it: its cell groups, the command, the
    written speed (key "V", controller unit, or "VJ", percent; None: it moves with the line) and, for a
    Cartesian command, the robot whose tool it moves and that tool's frame."""

    groups: tuple[str, ...]
    command: str
    key: Optional[str] = None
    value: float = math.nan
    robot: Optional[str] = None
    tool: Optional[str] = None

    def __post_init__(self):
        if self.command not in COMMANDS:
            raise ExportError(f"interpolation: unknown motion command {self.command!r} (known: {', '.join(COMMANDS)})")
        if self.command in CARTESIAN and (self.robot is None or self.tool is None):
            raise ExportError(f"interpolation: {self.command} of {self.groups} needs its robot and tool frame")


def frame_pose(cell, q: np.ndarray, frame: str, reference: str) -> np.ndarray:
    """Pose (k, 4, 4) of `frame` in the frame `reference` at joint rows q (k, n_joints)."""
    X_WR, X_WF = cell.pose(q, reference), cell.pose(q, frame)
    return np.linalg.solve(X_WR, X_WF)


def interpolate_poses(X0: np.ndarray, X1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Poses (k, 4, 4) between X0 and X1 (4, 4) at fractions u (k,): position linear, rotation about one
    axis (slerp, the short way)."""
    u = np.asarray(u, dtype=float)
    out = np.tile(np.eye(4), (len(u), 1, 1))
    out[:, :3, 3] = X0[:3, 3] + u[:, None] * (X1[:3, 3] - X0[:3, 3])
    turn = Rotation.from_matrix(X0[:3, :3].T @ X1[:3, :3]).as_rotvec()
    out[:, :3, :3] = X0[:3, :3] @ Rotation.from_rotvec(u[:, None] * turn).as_matrix()
    return out


class Controller:
    """The interpolation model on one cell: the part frame SMOVL moves relative to and the factor from m/s
    to the controller's V unit (mm/s: 1000)."""

    def __init__(self, cell, part_frame: Optional[str], speed_scale: float):
        self.cell, self.part_frame, self.speed_scale = cell, part_frame, float(speed_scale)

    def indices(self, groups: Sequence[str]) -> list[int]:
        return [i for g in groups for i in self.cell.group(g).indices]

    def reference(self, move: UnitMove) -> str:
        """The frame a Cartesian list's tool moves straight in: the robot's base, or the part (SMOVL)."""
        if move.command == "SMOVL":
            if self.part_frame is None:
                raise ExportError(f"SMOVL of {move.robot}: the cell has no part frame (positioner TCP)")
            return self.part_frame
        return self.cell.base_frame(move.robot)

    def unit_time(self, move: UnitMove, q0: np.ndarray, q1: np.ndarray) -> float:
        """Time (s) a list takes at its written speed: its travel (`timing.linear_travel` /
        `timing.joint_travel`) over V or VJ; 0 for a list without a speed (it moves with the line)."""
        if move.key is None:
            return 0.0
        Q = np.vstack([q0, q1])
        if move.command in CARTESIAN:
            travel = linear_travel(self.cell, move.robot, move.tool, Q, move.command == "SMOVL", self.speed_scale)[0]
        else:
            travel = joint_travel(self.cell, move.groups, Q)[0]
        return float(travel / move.value)

    def fractions(self, moves: Sequence[UnitMove], q0, q1, tau: np.ndarray, duration: float,
                  together: bool = True) -> np.ndarray:
        """Progress (k, n_lists) in [0, 1] of each list at times tau (k,) s into a line lasting `duration`
        (s): tau / duration for all (together), or each list at its own speed (its `unit_time`, scaled so
        that the slowest takes the line's duration), then waiting."""
        tau = np.asarray(tau, dtype=float)
        own = np.full(len(moves), float(duration))
        if not together:
            times = np.array([self.unit_time(m, q0, q1) for m in moves])
            if times.max(initial=0.0) > 0:
                own = np.where(times > 0, times * (duration / times.max()), duration)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(own[None, :] > 0, tau[:, None] / own[None, :], 1.0)
        return np.clip(u, 0.0, 1.0)

    def joints_linear(self, moves: Sequence[UnitMove], q0, q1, u: np.ndarray) -> np.ndarray:
        """Joint rows (k, n_joints): every list's axes joint-linear at its fraction u[:, list]; axes in no
        list stay at q1 (they did not move: q0 = q1 there)."""
        q = np.tile(np.asarray(q1, dtype=float), (len(u), 1))
        for k, move in enumerate(moves):
            idx = self.indices(move.groups)
            q[:, idx] = q0[idx] + u[:, k, None] * (q1[idx] - q0[idx])
        return q

    def tool_world(self, moves: Sequence[UnitMove], q0, q1, u: np.ndarray, robot: str, tool: str,
                   q_linear: Optional[np.ndarray] = None) -> np.ndarray:
        """World poses (k, 4, 4) of a robot's tool at fractions u: interpolated in the Cartesian list's
        reference frame (itself placed by the joint-linear axes), or by forward kinematics of the joint-linear
        motion when its list is MOVJ."""
        q_lin = self.joints_linear(moves, q0, q1, u) if q_linear is None else q_linear
        k = next((i for i, m in enumerate(moves) if robot in m.groups), None)
        if k is None or moves[k].command not in CARTESIAN:
            return self.cell.pose(q_lin, tool)
        reference = self.reference(moves[k])
        ends = frame_pose(self.cell, np.vstack([q0, q1]), moves[k].tool, reference)
        if moves[k].tool != tool:
            raise ExportError(f"interpolation: {moves[k].command} moves {moves[k].tool}, not {tool}")
        return self.cell.pose(q_lin, reference) @ interpolate_poses(ends[0], ends[1], u[:, k])

    def joints(self, moves: Sequence[UnitMove], q0, q1, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint rows (k, n_joints) the controller passes at fractions u, with the IK of each Cartesian list's
        robot (seeded from the joint-linear rows), and per row whether IK reached the interpolated pose."""
        q = self.joints_linear(moves, q0, q1, u)
        ok = np.ones(len(q), dtype=bool)
        for k, move in enumerate(moves):
            if move.command not in CARTESIAN:
                continue
            X = self.tool_world(moves, q0, q1, u, move.robot, move.tool, q_linear=q)
            solved, pos_err, ang_err = tool_ik(self.cell, move.tool, move.robot, X, q)
            idx = self.indices((move.robot,))
            q[:, idx] = solved[:, idx]
            ok &= (pos_err <= IK_POSITION_TOL) & (ang_err <= IK_ANGLE_TOL)
        return q, ok


# ----- against a planned path -----

@dataclass(frozen=True, eq=False)
class PlannedPath:
    """A planned tool path relative to the part as rows at increasing time: t (k,) s, s (k,) m its path
    position, sd (k,) m/s the planned speed along it, p (k, 3) m the tool point in the part frame."""

    t: np.ndarray
    s: np.ndarray
    sd: np.ndarray
    p: np.ndarray

    def rows(self, a: int, b: int) -> "PlannedPath":
        """Rows a to b - 1."""
        return PlannedPath(self.t[a:b], self.s[a:b], self.sd[a:b], self.p[a:b])

    def window(self, t0: float, t1: float) -> "PlannedPath":
        """The rows from the last at or before t0 to the first at or after t1."""
        a = max(int(np.searchsorted(self.t, t0, side="right")) - 1, 0)
        b = min(int(np.searchsorted(self.t, t1, side="left")) + 1, len(self.t))
        return self.rows(a, max(b, min(a + 2, len(self.t))))


BRUTE_FORCE = 200_000  # point x segment pairs up to which every pair is measured


def project(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point (m, d) onto the nearest segment of a polyline (n, d): distance (m,), segment index (m,),
    fraction along it (m,). Large problems measure only the two segments at each point's nearest vertex
    (exact for polylines whose vertices are dense compared with the distances)."""
    points, polyline = np.atleast_2d(points), np.atleast_2d(polyline)
    m, n = len(points), len(polyline)
    if n == 1:
        return np.linalg.norm(points - polyline[0], axis=1), np.zeros(m, int), np.zeros(m)
    if m * (n - 1) <= BRUTE_FORCE:
        candidates = np.broadcast_to(np.arange(n - 1), (m, n - 1))
    else:
        from scipy.spatial import cKDTree

        _, vertex = cKDTree(polyline).query(points)
        candidates = np.column_stack([np.maximum(vertex - 1, 0), np.minimum(vertex, n - 2)])
    a, d = polyline[candidates], polyline[candidates + 1] - polyline[candidates]  # (m, c, dim)
    dd = np.einsum("mcj,mcj->mc", d, d)
    rel = points[:, None, :] - a
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(dd > 0, np.einsum("mcj,mcj->mc", rel, d) / dd, 0.0)
    f = np.clip(f, 0.0, 1.0)
    dist = np.linalg.norm(rel - f[:, :, None] * d, axis=2)
    best = np.argmin(dist, axis=1)
    rows = np.arange(m)
    return dist[rows, best], candidates[rows, best], f[rows, best]


@dataclass(frozen=True)
class Following:
    """How an interpolated motion follows a planned path. Per sample: its distance to the path (m), the
    planned time (s) and path position (m) where it is closest. Per interval between samples: the speed
    error (relative: the planned time of the stretch it covers over its interpolated time, minus 1). Per
    window (consecutive intervals covering at least `window` m of path, `first` and `last` interval): the
    same error of the window's mean speed. Speed errors are NaN where the plan's speed is not steady (a
    start from or stop to rest, a change of the commanded speed)."""

    deviation: np.ndarray
    planned_t: np.ndarray
    planned_s: np.ndarray
    speed_error: np.ndarray
    window_first: np.ndarray
    window_last: np.ndarray
    window_error: np.ndarray

    @property
    def max_deviation(self) -> float:
        return float(self.deviation.max(initial=0.0))

    @property
    def max_speed_error(self) -> float:
        """The largest error of a window's mean speed (absolute value; 0 if none is compared)."""
        finite = self.window_error[np.isfinite(self.window_error)]
        return float(np.abs(finite).max(initial=0.0))


@dataclass(frozen=True)
class FollowTolerance:
    """How closely the controller's motion must follow the plan along a linear motion: the one criterion that
    the job fitting writes points for and the job replay judges by. The tool within `path_mm` of its planned
    path relative to the part; for a weld or scan (`holds_speed`), its mean speed within `speed` (relative) of the plan's over every
    `speed_window_mm` of path where the planned speed varies by no more than `speed` (5 mm: shorter than the
    weld pool whose length the bead height responds over)."""

    path_mm: float = 0.1
    speed: float = 0.01
    speed_window_mm: float = 5.0

    def __post_init__(self):
        for name in ("path_mm", "speed"):
            if not getattr(self, name) > 0:
                raise InvalidInput(f"follow tolerance: {name} must be > 0, got {getattr(self, name)!r}")
        if not self.speed_window_mm >= 0:
            raise InvalidInput(f"follow tolerance: speed_window_mm must be >= 0, got {self.speed_window_mm!r}")

    @staticmethod
    def holds_speed(kind) -> bool:
        """Whether the speed of a motion of this kind (`paths.MotionKind`) is held: where the arc deposits or
        the laser measures (weld, scan); an approach or retract only keeps its path."""
        return kind.main

    def follow(self, tau: np.ndarray, p: np.ndarray, planned: PlannedPath) -> "Following":
        """`follow` with this criterion's steadiness and window: what the fitting and the replay measure."""
        return follow(tau, p, planned, steady=self.speed, window=self.speed_window_mm * MM)


def follow(tau: np.ndarray, p: np.ndarray, planned: PlannedPath, steady: float = 0.01, window: float = 0.0) -> Following:
    """Compare samples of an interpolated motion (times tau (k,) s, tool points p (k, 3) m in the part
    frame) with the planned path: each sample's distance to it and the planned time and position at its
    nearest point; per interval the planned time it covers over the interpolated time, minus 1 (the speed
    error), and the same for windows of consecutive intervals at least `window` (m) of planned path long
    (0: every interval), judged only where the planned speed over it varies by no more than `steady`."""
    dist, seg, f = project(p, planned.p)
    if len(planned.t) > 1:
        planned_t = planned.t[seg] + f * (planned.t[seg + 1] - planned.t[seg])
        planned_s = planned.s[seg] + f * (planned.s[seg + 1] - planned.s[seg])
    else:
        planned_t, planned_s = planned.t[seg], planned.s[seg]
    n = max(len(tau) - 1, 0)
    first, last = _windows(np.abs(np.diff(planned_s)), window) if n else (np.zeros(0, int), np.zeros(0, int))
    errors = []
    for lo_i, hi_i in ((np.arange(n), np.arange(n)), (first, last)):
        dt = tau[hi_i + 1] - tau[lo_i]
        t_a, t_b = planned_t[lo_i], planned_t[hi_i + 1]
        sd_lo, sd_hi = _speed_range(planned, np.minimum(t_a, t_b), np.maximum(t_a, t_b))
        ok = (dt > 0) & (sd_hi > 0) & (sd_lo >= (1.0 - steady) * sd_hi)
        error = np.full(len(lo_i), np.nan)
        error[ok] = (t_b - t_a)[ok] / dt[ok] - 1.0
        errors.append(error)
    return Following(dist, planned_t, planned_s, errors[0], first, last, errors[1])


def _windows(lengths: np.ndarray, window: float) -> tuple[np.ndarray, np.ndarray]:
    """Windows of consecutive intervals (first, last index), one starting at every interval from which the
    rest is at least `window` long, each the shortest that is; all intervals as one window if the whole is
    shorter."""
    n = len(lengths)
    ends = np.concatenate([[0.0], np.cumsum(lengths)])
    first = np.flatnonzero(ends[:-1] + window <= ends[-1] * (1 + 1e-12))
    if len(first) == 0:
        return np.zeros(1, int), np.full(1, n - 1)
    last = np.searchsorted(ends, ends[first] + window * (1 - 1e-12), side="left") - 1
    return first, np.clip(np.maximum(last, first), 0, n - 1)


def _speed_range(planned: PlannedPath, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest planned speed over each time interval [lo, hi] (rows inside and both ends)."""
    at_lo, at_hi = np.interp(lo, planned.t, planned.sd), np.interp(hi, planned.t, planned.sd)
    a = np.searchsorted(planned.t, lo, side="right")
    b = np.searchsorted(planned.t, hi, side="left")
    inside_min, inside_max = _range_extrema(planned.sd, a, b)
    return np.minimum(np.minimum(at_lo, at_hi), inside_min), np.maximum(np.maximum(at_lo, at_hi), inside_max)


def _range_extrema(values: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min and max of values[a_i:b_i] for every i (+inf / -inf where empty), by a sparse table."""
    n = len(values)
    lows, highs = [np.asarray(values, dtype=float)], [np.asarray(values, dtype=float)]
    while 2 ** len(lows) <= n:
        h = 2 ** (len(lows) - 1)
        lows.append(np.minimum(lows[-1][:-h], lows[-1][h:]))
        highs.append(np.maximum(highs[-1][:-h], highs[-1][h:]))
    a, b = np.asarray(a, int), np.asarray(b, int)
    empty = b <= a
    span = np.where(empty, 1, b - a)
    level = np.floor(np.log2(span)).astype(int)
    smallest, largest = np.full(len(a), np.inf), np.full(len(a), -np.inf)
    for k in np.unique(level[~empty]):
        rows = np.flatnonzero((level == k) & ~empty)
        first, second = a[rows], b[rows] - 2 ** k
        smallest[rows] = np.minimum(lows[k][first], lows[k][second])
        largest[rows] = np.maximum(highs[k][first], highs[k][second])
    return smallest, largest
