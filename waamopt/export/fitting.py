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
halved on the planned path until its pieces pass (or `max_split` is reached). Another robot moving in the same motion (the scanner riding ahead
of the torch in continuous mode) has its tool kept within `rider_mm` of its own planned path (its speed is
not held: a scan is registered from the recorded joints, and the scanner only has to look where planned).
No axis turns more than `max_turn_deg` in one line. Every plateau of the planned speed starts and ends at a
written point; between them, greedy from the first sample: the farthest b that passes is found by doubling
and bisection (a line that passes is assumed to pass when shortened).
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
    min_ramp_s: a start from or stop to rest quicker than this (s, some of the controller's interpolation
      periods; a weld's takes ~3 ms) is written as part of its plateau's first or last line, not as a line of
      its own whose V could not be written closer than its own size.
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
    min_ramp_s: float = 0.05

    def __post_init__(self):
        if not isinstance(self.tolerance, FollowTolerance):
            raise InvalidInput(f"fit settings: tolerance must be a FollowTolerance, got {self.tolerance!r}")
        if not 0 < self.margin <= 1:
            raise InvalidInput(f"fit settings: margin must be in (0, 1], got {self.margin!r}")
        if not (isinstance(self.min_ramp_s, (int, float)) and self.min_ramp_s >= 0):
            raise InvalidInput(f"fit settings: min_ramp_s must be a number >= 0 s, got {self.min_ramp_s!r}")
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
        self.holds_speed = settings.tolerance.holds_speed(trajectory.path.kind)
        self.turn = np.radians(settings.max_turn_deg)

    def rows(self, s: np.ndarray, q=None) -> _Rows:
        return _Rows(self.trajectory, self.controller, [tool for _, tool in self.tools], s, q)

    def check(self, q: np.ndarray, t: np.ndarray, paths: Sequence[PlannedPath], before=None,
              speed: bool = True) -> tuple[float, object]:
        """A line from q[0] to q[-1] over the planned time t[0]..t[-1], checked at the rows between: every
        tool's distance from its path, and the motion's own tool's speed over windows of path (the line
        before it, one window's length of them, so that windows across their common points count).
        Returns its score, the worst error over its tolerance (the line passes at <= 1; inf: it takes no time or turns an axis too far),
        and what the next line needs as `before` (the interpolated samples of the motion's tool and their
        planned rows). speed=False: the path alone."""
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
                windows = following.window_error[following.window_last >= skip] if self.holds_speed and speed \
                    else np.zeros(0)
                score = max(score, following.deviation[skip:].max() / self.tolerance[0],
                            np.abs(windows[np.isfinite(windows)]).max(initial=0.0) / self.speed_tolerance,
                            self.shortcut(p[skip:], planned.p[skip:]))
                t = tau + t[skip]  # (this line's own times again for the next variant)
        return score, record

    def shortcut(self, p: np.ndarray, planned: np.ndarray) -> float:
        """How far (over the path tolerance) the line's tool path is shorter than the planned path it stands
        for: a line across a closed loop's start and end stays on the path (every point of it is near the
        loop) yet welds nothing; 0 where the lengths agree within twice the tolerance."""
        length = lambda points: float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
        return max(0.0, length(planned) - length(p) - self.tolerance[0]) / self.tolerance[0]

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

    Every plateau of the planned speed (`steady_plateaus`) starts and ends at a written point (a path sample
    within a short line of it gives way): a line from a start from rest, a stop or a change of speed into a
    plateau would run at the mean of both, which the replay judges inside the plateau. Between these points
    lines are chosen greedily, each to its farthest sample that passes path and speed (windows over a change
    of speed are not judged: the planned speed is not steady there); where even two neighbouring samples do
    not pass, their interval is halved on the planned path (`FitSettings.max_split`)."""
    samples = trajectory.path.s
    if controller.part_frame is None:
        return np.array(samples, dtype=float)
    plateaus = steady_plateaus(trajectory, settings.tolerance.speed, settings.min_line_mm * MM)
    ends = plateaus.ravel()
    t_ends, (t_first, t_last) = times_at(trajectory, ends), times_at(trajectory, samples[[0, -1]])
    ends = ends[(t_ends - t_first > settings.min_ramp_s) & (t_last - t_ends > settings.min_ramp_s)]  # a start or stop
    short = settings.min_line_mm * MM  # quicker than min_ramp_s is written as part of the plateau's line
    near = (np.abs(samples[:, None] - ends[None, :]) < short).any(axis=1)
    near[[0, -1]] = False  # a path sample within a short line of a plateau's end gives way to it
    s = np.unique(np.concatenate([samples[~near], ends]))  # the path samples and the plateaus' exact ends
    n = len(s)
    fit = _Fit(trajectory, controller, variants, tools, settings)
    k = settings.checks_per_interval
    u = np.arange(k) / k
    grid = np.append((s[:-1, None] + u[None, :] * np.diff(s)[:, None]).ravel(), s[-1])
    q = trajectory.geometry(grid)
    sample = np.isin(s, samples)
    q[::k][sample] = trajectory.path.q[np.searchsorted(samples, s[sample])]  # the samples exactly
    rows = fit.rows(grid, q)
    breaks = np.unique(np.concatenate([[0, n - 1], np.searchsorted(s, ends)]))

    def line(a: int, b: int, before=None, speed: bool = True) -> tuple[float, object]:
        return fit.check(*rows.window(a * k, b * k), before, speed)

    def reach(a: int, limit: int, before, every: bool = False, backwards: bool = False) -> tuple[int, float, object]:
        """The farthest end b <= limit of a passing line from a (backwards: the earliest start of a passing
        line ending at `limit`), its score and record: the length doubled until a line fails, then bisection
        past the longest that passed. every: every doubling is tried (a line that takes in a start from or
        stop to rest passes only when long enough to spread it); if none passes, the least bad of them."""
        span = limit - a
        lengths = sorted({min(2 ** j, span) for j in range(0, int(np.ceil(np.log2(span))) + 1)} | {span})
        evaluate = (lambda d: line(limit - d, limit)) if backwards else (lambda d: line(a, a + d, before))
        tried = {}
        for d in lengths:
            tried[d] = evaluate(d)
            if d > 1 and tried[d][0] > 1.0 and not every:
                break
        passed = [d for d, (score, _) in tried.items() if score <= 1.0]
        if passed:
            good = max(passed)
            bad = min((d for d in tried if d > good), default=None)
            while bad is not None and bad - good > 1:
                mid = (good + bad) // 2
                tried[mid] = evaluate(mid)
                good, bad = (mid, bad) if tried[mid][0] <= 1.0 else (good, mid)
        else:  # the least bad in speed that keeps the path (never the path for the speed), else one interval
            keeps = [d for d in tried if math.isfinite(tried[d][0]) and every and
                     (line(limit - d, limit, speed=False) if backwards else line(a, a + d, before, speed=False))[0] <= 1.0]
            good = min(keeps, key=lambda d: (tried[d][0], -d)) if keeps else 1
        score, record = tried[good]
        return (limit - good if backwards else a + good), score, record

    def steady_lines(a: int, b: int, from_rest: bool, to_rest: bool) -> list[float]:
        """Positions after sample a up to sample b of lines that keep path and speed, greedily; a stretch that
        takes in the motion's start from rest (from_rest) or its stop to rest (to_rest, its last line chosen
        first) tries every doubling of that line."""
        out, before, first = [], None, from_rest
        last = reach(a, b, None, every=True, backwards=True)[0] if to_rest and b - a > 1 else b
        while a < last:
            end, score, record = reach(a, last, before, every=first)
            if end == a + 1 and score > 1.0 and not first:
                depth = min(settings.max_split, int(np.log2(max((s[end] - s[a]) / (settings.min_line_mm * MM), 1))))
                pieces, before = fit.split(float(s[a]), float(s[end]), before, depth)
                out += pieces
            else:
                out.append(float(s[end]))
                before = record if not first else None  # the start from rest's slowness is not the next line's
            a, first = end, False
        return out + ([float(s[b])] if last < b else [])

    out = [float(s[0])]
    for a, b in zip(breaks, breaks[1:]):  # a plateau, or the change of speed between two
        out += steady_lines(int(a), int(b), from_rest=bool(a == 0), to_rest=bool(b == n - 1))
    return np.asarray(out)


def steady_plateaus(trajectory, steady: float, shortest: float) -> np.ndarray:
    """The plateaus of the timed motion's speed, (m, 2) path positions (m) of their ends: stretches at least
    `shortest` (m) long over which the planned speed (on the trajectory's dense samples) varies by no more
    than `steady` (relative), each as long as it goes from where it starts. A line across a plateau's end
    would run at the mean of the change of speed and the plateau, which the replay judges inside the plateau."""
    s, sd = np.asarray(trajectory.s, dtype=float), np.asarray(trajectory.sd, dtype=float)
    inside = (s >= trajectory.path.s[0]) & (s <= trajectory.path.s[-1])  # (a piece of a motion: its own stretch)
    s, sd = s[inside], sd[inside]
    out, a = [], 0
    while a < len(s) - 1:
        lo = np.minimum.accumulate(sd[a:])
        hi = np.maximum.accumulate(sd[a:])
        ok = np.flatnonzero(~(lo >= (1.0 - steady) * hi))
        b = a + (int(ok[0]) - 1 if len(ok) else len(s) - 1 - a)
        if s[b] - s[a] >= shortest:
            out.append((s[a], s[b]))
        a = max(b, a + 1)
    return np.asarray(out) if out else np.zeros((0, 2))
