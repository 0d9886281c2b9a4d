"""The fewest job points for a linear motion (approach, weld, retract, scan): a subset of its path samples
such that the controller's interpolation between them (`interpolation.Controller`, the model the replay
uses) keeps the tool within a tolerance of the planned tool path relative to the part, and its speed along
it within a tolerance of the planned speed wherever that is steady.

Each candidate line from sample a to sample b is checked at the planned samples between them and at the
points halfway between those on the planned (spline) path: the interpolated motion is sampled at the
planned times of these check points (every unit list spread over the line's planned time), and `follow`
measures how far each lies from the planned path and the planned time at its nearest point, from which the
speed error of each interval follows. Where even the line between two neighbouring samples does not
pass (the blade's tip, where the table turns fast under a torch that barely moves), the interval is
halved on the planned path until its pieces pass (or `max_split` is reached); not where the plan starts
from or stops to rest (no cut makes that constant-speed). Another robot moving in the same motion (the scanner riding ahead
of the torch in continuous mode) has its tool kept within `rider_mm` of its own planned path (its speed is
not held: a scan is registered from the recorded joints, and the scanner only has to look where planned).
No axis turns more than `max_turn_deg` in one line. Greedy from the first sample: the farthest b that passes is found by
doubling and bisection (a line that passes is assumed to pass when shortened).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import InvalidInput
from ..retiming.trajectory import speeds_at, times_at
from ..units import MM
from .interpolation import Controller, FollowTolerance, PlannedPath, UnitMove, project
from .timing import tool_points


@dataclass(frozen=True)
class FitSettings:
    """Tolerances of the point fitting.

    tolerance: the criterion the replay judges the jobs by (`interpolation.FollowTolerance`: the tool within
      0.1 mm of its planned path, its mean speed within 1 % over every 5 mm of path where the planned speed
      is steady to 1 %); the fitting measures the same windows where the same speed is steady, and holds
      each within `margin` of it, leaving room for the rounding of the written pulses (~0.01 mm at the
      torch) and of V / VJ.
    checks_per_interval: check points per interval between path samples (the samples and points between
      them on the planned path).
    rider_mm: the same distance for the tool of another robot moving in the motion (the scanner riding
      ahead of the torch: a fraction of its 40-60 mm laser line and 65-125 mm standoff range).
    max_split: how often an interval between two neighbouring samples that does not pass is halved on the
      planned path (3: into at most 8 lines), while the pieces stay at least min_line_mm long (the written
      pulses place the torch to ~0.01 mm, 2 % of a 0.5 mm line).
    max_turn_deg: the most any axis turns in one line (a multi-turn rotate axis could turn the part several
      times in one joint-linear line; whether the controller takes such a line as written is not known, so
      the default stays within a quarter turn).
    """

    tolerance: FollowTolerance = FollowTolerance()
    margin: float = 0.5
    checks_per_interval: int = 2
    rider_mm: float = 0.5
    max_split: int = 3
    min_line_mm: float = 0.5
    max_turn_deg: float = 90.0

    def __post_init__(self):
        if not isinstance(self.tolerance, FollowTolerance):
            raise InvalidInput(f"fit settings: tolerance must be a FollowTolerance, got {self.tolerance!r}")
        if not 0 < self.margin <= 1:
            raise InvalidInput(f"fit settings: margin must be in (0, 1], got {self.margin!r}")
        for name in ("rider_mm", "min_line_mm", "max_turn_deg"):
            if not getattr(self, name) > 0:
                raise InvalidInput(f"fit settings: {name} must be > 0, got {getattr(self, name)!r}")
        for name, low in (("checks_per_interval", 1), ("max_split", 0)):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= low):
                raise InvalidInput(f"fit settings: {name} must be an integer >= {low}, got {value!r}")


class _Rows:
    """Check points of a linear motion at path positions s: planned joints, times and, per checked tool, the
    planned path in the part frame (the speed is the motion's own, ds/dt)."""

    def __init__(self, trajectory, controller: Controller, tools: Sequence[str], s: np.ndarray, q=None):
        self.s = s
        self.q = trajectory.geometry(s) if q is None else q
        self.t = times_at(trajectory, s)
        sd = speeds_at(trajectory, s)
        self.paths = [PlannedPath(self.t, s, sd, tool_points(controller.cell, self.q, tool, controller.part_frame))
                      for tool in tools]

    def window(self, i0: int, i1: int) -> tuple[np.ndarray, np.ndarray, list[PlannedPath]]:
        return self.q[i0:i1 + 1], self.t[i0:i1 + 1], [p.rows(i0, i1 + 1) for p in self.paths]


class _Fit:
    """The check of one candidate line against the planned rows between its ends."""

    def __init__(self, trajectory, controller: Controller, variants, tools, settings: FitSettings):
        self.trajectory, self.controller, self.variants, self.tools = trajectory, controller, variants, tools
        self.settings = settings
        self.tolerance = [settings.margin * settings.tolerance.path_mm * MM] + [settings.rider_mm * MM] * (len(tools) - 1)
        self.speed_tolerance = settings.margin * settings.tolerance.speed
        self.turn = np.radians(settings.max_turn_deg)

    def rows(self, s: np.ndarray, q=None) -> _Rows:
        return _Rows(self.trajectory, self.controller, [tool for _, tool in self.tools], s, q)

    def check(self, q: np.ndarray, t: np.ndarray, paths: Sequence[PlannedPath], before=None,
              end: bool = False) -> tuple[float, object]:
        """A line from q[0] to q[-1] over the planned time t[0]..t[-1], checked at the rows between: every
        tool's distance from its path, and the motion's own tool's speed over windows of path (the line
        before it included, so that windows across their common point count); end: a line that starts or
        ends the motion, whose speed is also held between single rows where the plan's is steady (a
        window over its start from or stop to rest is not judged, its steady rest is). Returns its score, the worst
        error over its tolerance (the line passes at <= 1; inf: it takes no time or turns an axis too far),
        and what the next line needs as `before` (the interpolated samples of the motion's tool and their
        planned rows)."""
        tau = t - t[0]
        if tau[-1] <= 0 or np.abs(q[-1] - q[0]).max() > self.turn:
            return math.inf, None
        controller, settings = self.controller, self.settings
        record, score = None, 0.0
        for moves in self.variants:
            u = np.repeat((tau / tau[-1])[:, None], len(moves), axis=1)
            q_lin = controller.joints_linear(moves, q[0], q[-1], u)
            X_WP = controller.cell.pose(q_lin, controller.part_frame)
            for k, ((robot, tool), planned) in enumerate(zip(self.tools, paths)):
                X_WT = controller.tool_world(moves, q[0], q[-1], u, robot, tool, q_linear=q_lin)
                p = np.einsum("kji,kj->ki", X_WP[:, :3, :3], X_WT[:, :3, 3] - X_WP[:, :3, 3])
                if k > 0:
                    score = max(score, project(p, planned.p)[0].max() / self.tolerance[k])
                    continue
                if before is not None:
                    t, p = np.concatenate([before[0], t[1:]]), np.concatenate([before[1], p[1:]])
                    planned = PlannedPath(*(np.concatenate([getattr(before[2], f), getattr(planned, f)[1:]])
                                            for f in ("t", "s", "sd", "p")))
                skip = len(t) - len(tau)  # samples of the lines before
                record = record or self.history(t, p, planned)
                following = settings.tolerance.follow(t, p, planned)
                windows = following.window_error[following.window_last >= skip]
                if end:
                    windows = np.concatenate([windows, following.speed_error[skip:]])
                score = max(score, following.deviation[skip:].max() / self.tolerance[0],
                            np.abs(windows[np.isfinite(windows)]).max(initial=0.0) / self.speed_tolerance)
                t = tau + t[skip]  # (this line's own times again for the next variant)
        return score, record

    def history(self, t: np.ndarray, p: np.ndarray, planned: PlannedPath) -> tuple:
        """What the next line is checked with as the lines before it: the trailing samples that cover one
        speed window of planned path (every window the replay judges across their common points is seen)."""
        reach = planned.s[-1] - self.settings.tolerance.speed_window_mm * MM
        first = max(0, int(np.searchsorted(planned.s, reach, side="right")) - 1)
        return t[first:], p[first:], planned.rows(first, len(planned.t))

    def split(self, s0: float, s1: float, before, depth: int) -> tuple[list[float], object]:
        """Positions after s0 up to s1 of the lines that cover one sample interval, and the last one's
        record: the interval itself if it passes (or at the depth limit), else its halves, each split
        again, in order."""
        rows = self.rows(np.linspace(s0, s1, 2 * self.settings.checks_per_interval + 1))
        score, record = self.check(rows.q, rows.t, rows.paths, before)
        if score <= 1.0 or depth == 0:
            return [s1], record
        middle = 0.5 * (s0 + s1)
        first, before = self.split(s0, middle, before, depth - 1)
        second, before = self.split(middle, s1, before, depth - 1)
        return first + second, before


def fit_points(trajectory, controller: Controller, variants: Sequence[Sequence[UnitMove]],
               tools: Sequence[tuple[str, str]], settings: FitSettings = FitSettings()) -> np.ndarray:
    """Path positions (the motion's s) of the points to write for a linear motion, its first and last
    sample included: fewest path samples such that under every interpretation in `variants` (the unit lists
    a line may be written as, e.g. MOVL or MOVJ for a robot combined with the station) each (robot, tool
    frame) of `tools` (the motion's own first, then other robots moving with it) follows its planned path
    relative to the part within the settings' tolerances.

    The last line is chosen first (its earliest start that passes), then lines greedily from the start up
    to it, each to its farthest sample that passes. The first and last line hold the plan's start from and
    stop to rest, which a constant-speed line cannot follow: its time spread over a longer line weighs
    less, so where none passes the least bad one is taken. Elsewhere, where even two neighbouring samples
    do not pass, their interval is halved on the planned path (`FitSettings.max_split`)."""
    s = trajectory.path.s
    n = len(s)
    if n < 3 or controller.part_frame is None:
        return np.array(s, dtype=float)
    fit = _Fit(trajectory, controller, variants, tools, settings)
    k = settings.checks_per_interval
    u = np.arange(k) / k
    grid = np.append((s[:-1, None] + u[None, :] * np.diff(s)[:, None]).ravel(), s[-1])
    q = trajectory.geometry(grid)
    q[::k] = trajectory.path.q  # the samples exactly (the spline passes through them)
    rows = fit.rows(grid, q)

    def line(a: int, b: int, before=None) -> tuple[float, object]:
        return fit.check(*rows.window(a * k, b * k), before, end=a == 0 or b == n - 1)

    def reach(a: int, limit: int, before, backwards: bool = False) -> tuple[int, float, object]:
        """The farthest end b <= limit of a passing line from a (backwards: the earliest start of a passing
        line ending at `limit`), its score and record: the length doubled until a line fails (at an end of
        the motion every doubling is tried: a start from or stop to rest makes short lines fail where
        longer ones pass), then bisection past the longest that passed. If none passes: the single
        interval, or at an end of the motion the least bad length."""
        span = limit - a
        lengths = sorted({min(2 ** j, span) for j in range(0, int(np.ceil(np.log2(span))) + 1)} | {span})
        evaluate = (lambda d: line(limit - d, limit)) if backwards else (lambda d: line(a, a + d, before))
        tried = {}
        for d in lengths:
            tried[d] = evaluate(d)
            if d > 1 and tried[d][0] > 1.0 and not (backwards or a == 0):
                break
        passed = [d for d, (score, _) in tried.items() if score <= 1.0]
        if passed:
            good = max(passed)
            bad = min((d for d in tried if d > good), default=None)
            while bad is not None and bad - good > 1:
                mid = (good + bad) // 2
                tried[mid] = evaluate(mid)
                good, bad = (mid, bad) if tried[mid][0] <= 1.0 else (good, mid)
        elif backwards or a == 0:
            good = min(tried, key=lambda d: (tried[d][0], -d))
        else:
            good = 1
        score, record = tried[good]
        return (limit - good if backwards else a + good), score, record

    if line(0, n - 1)[0] <= 1.0:
        return np.array([s[0], s[-1]], dtype=float)
    last = reach(0, n - 1, None, backwards=True)[0]
    out, before, a = [float(s[0])], None, 0
    while a < last:
        b, score, record = reach(a, last, before)
        if b == a + 1 and score > 1.0 and a > 0:
            depth = min(settings.max_split, int(np.log2(max((s[b] - s[a]) / (settings.min_line_mm * MM), 1))))
            pieces, before = fit.split(float(s[a]), float(s[b]), before, depth)
            out += pieces
        else:
            out.append(float(s[b]))
            before = record if a > 0 else None  # the start from rest's own slowness is not the next line's
        a = b
    if last < n - 1:
        out.append(float(s[-1]))
    return np.asarray(out)
