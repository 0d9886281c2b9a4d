"""JointPath + SpeedProfile -> Trajectory with TOPP-RA (toppra, seidel solver wrapper).

Weld and scan paths: s is the arclength (m) of the tool point relative to the part, so the relative torch
speed is ds/dt. The TOPP-RA path is the cubic spline of the moving joints augmented with the path position
itself as one more coordinate; a varying velocity bound on that coordinate is the speed command v(s), so
TOPP-RA makes ds/dt <= v(s) and as large as the joint velocity and acceleration limits allow. The breaks
of the speed profile are gridpoints bounded by the slower of the two speeds; since sd^2 is linear in s
between gridpoints (constant path acceleration), sd <= v(s) then holds everywhere, not only on the grid.
Internally the path parameter is sigma = (s - s_0) / v_ref (v_ref the fastest command, or for moves the
path length over a rough duration), so path speeds are of order 1 for TOPP-RA's absolute tolerances.

Moves (approach, retract, move; s a 0..1 parameter): joint limits scaled by `move_speed_factor`.

Joint limits hold only at gridpoints, so every attempt is verified on a dense time sampling and, where a
limit is exceeded by more than the tolerance, the limits given to TOPP-RA are derated and the path retimed
(at most `max_attempts` times).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Optional

import numpy as np

from ..cell.model import Cell
from ..errors import InvalidInput, WaamError
from ..paths import JointPath, MotionKind, SpeedProfile
from ..units import frozen_array
from .settings import RetimingSettings
from .trajectory import PathGeometry, Trajectory, parametrized
from .verify import joint_label, path_acceleration_capability, transition_distances, verify

FIXED_JOINT_TOL = 1e-6  # rad: joints of groups that do not move must not vary more than this
LENGTH_TOL = 1e-6  # relative mismatch allowed between the speed profile and the path length
UNBOUNDED = 1e9  # bound on the augmented coordinate's acceleration (it is not limited)


@dataclass(frozen=True, eq=False)
class RetimingProblem:
    """The inspectable retiming problem (the `build` twin of `retime`).

    geometry: the smoothed path; grid (N+1,): TOPP-RA gridpoints (path positions); grid_speed (N+1,) m/s:
    the bound on ds/dt at each gridpoint (inf for moves); v_ref: scale of the internal parameter
    sigma = (s - s_0) / v_ref (the fastest command; for moves the path length over a rough duration);
    limit_factor: fraction of the cell limits the path may use (1 for weld and
    scan, `move_speed_factor` for moves); vmax, amax: the cell's limits of the moving joints.
    """

    path: JointPath
    speeds: Optional[SpeedProfile]
    geometry: PathGeometry
    grid: np.ndarray
    grid_speed: np.ndarray
    v_ref: float
    limit_factor: float
    vmax: np.ndarray
    amax: np.ndarray
    settings: RetimingSettings = field(repr=False)

    @property
    def where(self) -> str:
        return f"{self.path.kind} path (layer {self.path.layer})"

    def toppra_instance(self, velocity_scale: float, acceleration_scale: float):
        """A toppra TOPPRA instance with joint limits scaled by the given fractions of the cell limits."""
        import toppra
        import toppra.algorithm
        import toppra.constraint

        s0 = self.geometry.s_start
        sigma_samples = (self.path.s - s0) / self.v_ref
        sigma_grid = (self.grid - s0) / self.v_ref
        sigma_grid[0], sigma_grid[-1] = sigma_samples[0], sigma_samples[-1]  # toppra compares exactly
        waypoints = self.path.q[:, list(self.geometry.moving)]
        vlim = np.column_stack([-self.vmax, self.vmax]) * velocity_scale
        alim = np.column_stack([-self.amax, self.amax]) * acceleration_scale
        if self.speeds is None:
            tpath = toppra.SplineInterpolator(sigma_samples, waypoints)
            constraints = [_limit_constraint("velocity", tuple(vlim.ravel())),
                           _limit_constraint("acceleration", tuple(alim.ravel()))]
        else:
            tpath = toppra.SplineInterpolator(sigma_samples, np.column_stack([waypoints, sigma_samples]))
            bound = self.grid_speed / self.v_ref
            limits = np.repeat(np.vstack([vlim, [0.0, 0.0]])[None], len(sigma_grid), axis=0)
            limits[:, -1, 0], limits[:, -1, 1] = -bound, bound

            at_gridpoint = {float(x): i for i, x in enumerate(sigma_grid)}  # toppra asks at the gridpoints

            def vlim_at(sigma):
                i = at_gridpoint.get(float(sigma))
                if i is None:  # elsewhere: the nearest gridpoint's
                    i = int(np.clip(np.searchsorted(sigma_grid, sigma), 0, len(sigma_grid) - 1))
                    if i > 0 and abs(sigma_grid[i - 1] - sigma) < abs(sigma_grid[i] - sigma):
                        i -= 1
                return limits[i]

            constraints = [toppra.constraint.JointVelocityConstraintVarying(vlim_at),
                           _limit_constraint("acceleration", tuple(np.vstack([alim, [-UNBOUNDED, UNBOUNDED]]).ravel()))]
        return toppra.algorithm.TOPPRA(constraints, tpath, gridpoints=sigma_grid, solver_wrapper="seidel",
                                       parametrizer="ParametrizeConstAccel")

    def solve(self, velocity_scale: float, acceleration_scale: float) -> np.ndarray:
        """Path speeds ds/dt (N+1,) at the gridpoints, rest to rest; raises WaamError if TOPP-RA fails."""
        from toppra.algorithm import ParameterizationReturnCode

        instance = self.toppra_instance(velocity_scale, acceleration_scale)
        _, sd, _ = instance.compute_parameterization(0.0, 0.0)
        code = instance.problem_data.return_code
        if code != ParameterizationReturnCode.Ok or sd is None or not np.all(np.isfinite(sd)):
            raise WaamError(f"retiming {self.where}: TOPP-RA found no parametrization ({code}) with joint limits "
                            f"at {velocity_scale:.3f} (velocity) and {acceleration_scale:.3f} (acceleration) "
                            "of the cell's")
        sd = np.asarray(sd, dtype=float) * self.v_ref
        if np.any(sd[:-1] + sd[1:] <= 0):
            raise WaamError(f"retiming {self.where}: TOPP-RA returned a path speed of zero inside the path")
        return sd


@lru_cache(maxsize=256)
def _limit_constraint(kind: str, limits: tuple[float, ...]):
    """The toppra joint velocity or acceleration constraint of `limits` ((lower, upper) per coordinate,
    flattened; rad/s or rad/s^2): made once per distinct limits and shared (toppra constraints hold no state
    of a path; their constructor formats a description of the limits, which costs more than a solve of a move)."""
    import toppra.constraint

    box = np.array(limits, dtype=float).reshape(-1, 2)
    if kind == "velocity":
        return toppra.constraint.JointVelocityConstraint(box)
    return toppra.constraint.JointAccelerationConstraint(box)


def _check_path(path, cell: Cell) -> tuple[int, ...]:
    """Validate a (possibly duck-typed) path against the cell; return the indices of the moving joints."""
    where = f"{getattr(path, 'kind', '?')} path (layer {getattr(path, 'layer', '?')})"
    MotionKind.of(path.kind, f"retiming {where}")
    s = np.asarray(path.s, dtype=float)
    q = np.asarray(path.q, dtype=float)
    if s.ndim != 1 or len(s) < 2 or q.shape != (len(s), cell.n_joints):
        raise InvalidInput(f"retiming {where}: need n >= 2 samples of s (n,) and q (n, {cell.n_joints}), "
                           f"got s {s.shape} and q {q.shape}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(q))):
        raise InvalidInput(f"retiming {where}: s or q holds a non-finite value (NaN or inf)")
    if np.any(np.diff(s) <= 0):
        raise InvalidInput(f"retiming {where}: s must increase (sample {int(np.argmin(np.diff(s)))})")
    if not path.groups or len(set(path.groups)) != len(path.groups):
        raise InvalidInput(f"retiming {where}: groups {path.groups!r} must name each moving group once")
    moving = tuple(i for name in path.groups for i in cell.group(name).indices)
    fixed = np.setdiff1d(np.arange(cell.n_joints), moving)
    drift = np.abs(q[:, fixed] - q[0, fixed]).max(axis=0) if len(fixed) else np.zeros(0)
    if np.any(drift > FIXED_JOINT_TOL):
        j = int(fixed[np.argmax(drift)])
        raise InvalidInput(f"retiming {where}: joint {joint_label(cell, j)} is not in the moving groups "
                           f"{path.groups} but varies by {drift.max():.3g} rad")
    if np.abs(q[:, list(moving)] - q[0, list(moving)]).max() <= 1e-12:
        raise InvalidInput(f"retiming {where}: the moving joints do not move")
    return tuple(sorted(moving))


def _check_speeds(path, speeds: Optional[SpeedProfile]) -> Optional[SpeedProfile]:
    where = f"{path.kind} path (layer {path.layer})"
    speeds = getattr(path, "speeds", None) if speeds is None else speeds
    if not MotionKind.of(path.kind).linear:  # a joint-space move, s a 0..1 parameter
        if speeds is not None:
            raise InvalidInput(f"retiming {where}: moves take no speed profile (their s is a 0..1 parameter)")
        return None
    if speeds is None:
        raise InvalidInput(f"retiming {where}: a {path.kind} path needs a speed profile")
    if not isinstance(speeds, SpeedProfile):
        raise InvalidInput(f"retiming {where}: speeds must be a SpeedProfile, got {type(speeds).__name__}")
    if not (np.all(np.isfinite(speeds.speeds)) and np.all(speeds.speeds > 0)):
        raise InvalidInput(f"retiming {where}: speeds must be finite and > 0")
    length = float(path.s[-1] - path.s[0])
    if abs(speeds.length - length) > LENGTH_TOL * length:
        raise InvalidInput(f"retiming {where}: the speed profile is {speeds.length:.9g} m long but the path is "
                           f"{length:.9g} m (tolerance {LENGTH_TOL:g} relative)")
    return speeds


def _grid(path, speeds: Optional[SpeedProfile], settings: RetimingSettings) -> tuple[np.ndarray, np.ndarray]:
    """Gridpoints (path positions) and the ds/dt bound at each (inf for moves).

    Weld and scan: a uniform grid, the breaks of the speed profile (bounded by the slower neighbour), and
    refinement points at `refine_fractions` of the spacing on both sides of every break and end, so that
    speed changes can be as short as the joint accelerations allow.
    """
    s0, s1 = float(path.s[0]), float(path.s[-1])
    n_samples = len(path.s)
    if speeds is None:
        intervals = max(settings.move_gridpoints - 1, settings.gridpoints_per_sample * (n_samples - 1))
        intervals = int(min(intervals, settings.max_gridpoints - 1))
        return np.linspace(s0, s1, intervals + 1), np.full(intervals + 1, np.inf)
    j_breaks = np.arange(1, len(speeds.breaks) - 1)  # interior break j: between segments j-1 and j
    breaks = s0 + speeds.breaks[j_breaks]
    inside = (breaks > s0) & (breaks < s1)
    j_breaks, breaks = j_breaks[inside], breaks[inside]
    fractions = np.asarray(settings.refine_fractions, dtype=float)
    extra = len(breaks) * (1 + 2 * len(fractions)) + 2 * len(fractions)
    intervals = max(int(np.ceil((s1 - s0) / settings.grid_spacing)), settings.min_gridpoints - 1,
                    settings.gridpoints_per_sample * (n_samples - 1))
    intervals = int(max(min(intervals, settings.max_gridpoints - 1 - extra), 1))
    h = (s1 - s0) / intervals
    anchors = np.concatenate([[s0, s1], breaks])
    uniform = np.linspace(s0, s1, intervals + 1)[1:-1]
    uniform = uniform[np.min(np.abs(uniform[:, None] - anchors[None, :]), axis=1, initial=np.inf) > 0.25 * h]
    refine = (anchors[:, None] + h * np.concatenate([fractions, -fractions])[None, :]).ravel()
    candidates = np.concatenate([uniform, refine])
    candidates = candidates[(candidates > s0) & (candidates < s1)]
    candidates = candidates[np.min(np.abs(candidates[:, None] - anchors[None, :]), axis=1, initial=np.inf) > 1e-3 * h]
    candidates = np.unique(candidates)
    if len(candidates) > 1:
        candidates = candidates[np.concatenate([[True], np.diff(candidates) > 1e-3 * h])]
    grid = np.concatenate([[s0], candidates, breaks, [s1]])
    which = np.concatenate([[-1], np.full(len(candidates), -1), j_breaks, [-1]])  # break index or -1
    order = np.argsort(grid, kind="stable")
    grid, which = grid[order], which[order]
    grid[0], grid[-1] = s0, s1
    bound = speeds.at(np.clip(grid - s0, 0.0, speeds.length)).astype(float)
    at_break = which >= 0
    bound[at_break] = np.minimum(speeds.speeds[which[at_break] - 1], speeds.speeds[which[at_break]])
    return grid, bound


def build_retiming(path: JointPath, cell: Cell, speeds: Optional[SpeedProfile] = None,
                   settings: RetimingSettings = RetimingSettings()) -> RetimingProblem:
    """Validate the input and build the retiming problem (no TOPP-RA call yet)."""
    if not isinstance(settings, RetimingSettings):
        raise InvalidInput(f"retiming: settings must be RetimingSettings, got {type(settings).__name__}")
    moving = _check_path(path, cell)
    speeds = _check_speeds(path, speeds)
    grid, grid_speed = _grid(path, speeds, settings)
    factor = 1.0 if speeds is not None else settings.move_speed_factor
    geometry = PathGeometry.from_path(path, moving)
    if speeds is not None:
        v_ref = float(np.max(speeds.speeds))
    else:  # a rough duration so the internal path speed is of order 1
        travel = np.abs(np.asarray(path.q)[-1, list(moving)] - np.asarray(path.q)[0, list(moving)])
        vmax, amax = factor * cell.max_velocity[list(moving)], factor * cell.max_acceleration[list(moving)]
        estimate = float(np.max(np.maximum(travel / vmax, 2.0 * np.sqrt(travel / amax))))
        v_ref = float(path.s[-1] - path.s[0]) / estimate if estimate > 0 else 1.0
    return RetimingProblem(path=path, speeds=speeds, geometry=geometry, grid=frozen_array(grid),
                           grid_speed=frozen_array(grid_speed), v_ref=v_ref, limit_factor=factor,
                           vmax=frozen_array(cell.max_velocity[list(moving)]),
                           amax=frozen_array(cell.max_acceleration[list(moving)]), settings=settings)


def _trajectory(problem: RetimingProblem, grid_sd: np.ndarray, velocity_scale: float, acceleration_scale: float,
                attempts: int, cell: Cell) -> Trajectory:
    shortfall = np.zeros(0)
    if problem.speeds is not None:
        shortfall = segment_shortfall(problem, grid_sd, cell, acceleration_scale)
    return parametrized(problem.path, problem.geometry, problem.grid, grid_sd, problem.settings.sample_period,
                        problem.speeds, shortfall, velocity_scale, acceleration_scale, attempts)


def segment_shortfall(problem: RetimingProblem, grid_sd: np.ndarray, cell: Cell, acceleration_scale: float,
                      samples_per_segment: int = 64) -> np.ndarray:
    """Per segment (m,) m/s: commanded speed minus the mean path speed over the segment's interior (its
    part away from transitions; the middle tenth if nothing is left), >= 0; zero below the tolerance."""
    speeds, settings = problem.speeds, problem.settings
    s0 = problem.geometry.s_start
    capability = path_acceleration_capability(problem.geometry, problem.grid,
                                              cell.max_acceleration * acceleration_scale)
    distances = transition_distances(speeds, problem.grid - s0, capability, settings.transition_length)
    x = grid_sd**2
    shortfall = np.zeros(len(speeds.speeds))
    for k, v in enumerate(speeds.speeds):
        a, b = speeds.breaks[k] + distances[k], speeds.breaks[k + 1] - distances[k + 1]
        if b <= a:
            mid = 0.5 * (speeds.breaks[k] + speeds.breaks[k + 1])
            half = 0.05 * (speeds.breaks[k + 1] - speeds.breaks[k])
            a, b = mid - half, mid + half
        s_rel = np.linspace(a, b, samples_per_segment)
        achieved = np.sqrt(np.maximum(np.interp(s0 + s_rel, problem.grid, x), 0.0))  # sd^2 linear in s
        deficit = v - float(np.mean(achieved))
        shortfall[k] = deficit if deficit > settings.shortfall_tolerance * v else 0.0
    return shortfall


def refined(problem: RetimingProblem, trajectory: Trajectory, cell: Cell, tolerance: float) -> RetimingProblem:
    """The problem with a gridpoint added in the middle of every grid interval (and its neighbours) where the
    dense samples of `trajectory` exceed the limits it was timed with by more than `tolerance` (TOPP-RA
    enforces limits at gridpoints only; between them, where the path bends sharply, they can be exceeded).
    The same problem if the grid is full (`max_gridpoints`)."""
    moving = list(trajectory.moving)
    ratio = np.maximum(np.abs(trajectory.qd[:, moving]) / (cell.max_velocity[moving] * trajectory.velocity_scale),
                       np.abs(trajectory.qdd[:, moving]) / (cell.max_acceleration[moving] * trajectory.acceleration_scale))
    over = ratio.max(axis=1) > 1 + tolerance
    grid = problem.grid
    room = problem.settings.max_gridpoints - len(grid)
    if not over.any() or room <= 0:
        return problem
    hit = np.unique(np.clip(np.searchsorted(grid, trajectory.s[over], side="right") - 1, 0, len(grid) - 2))
    hit = np.unique(np.clip(np.concatenate([hit - 1, hit, hit + 1]), 0, len(grid) - 2))[:room]
    added = (grid[hit] + grid[hit + 1]) / 2
    bound = (np.full(len(added), np.inf) if problem.speeds is None
             else problem.speeds.at(np.clip(added - problem.geometry.s_start, 0.0, problem.speeds.length)).astype(float))
    order = np.argsort(np.concatenate([grid, added]), kind="stable")
    return replace(problem, grid=frozen_array(np.concatenate([grid, added])[order]),
                   grid_speed=frozen_array(np.concatenate([problem.grid_speed, bound])[order]))


def retime(path: JointPath, cell: Cell, speeds: Optional[SpeedProfile] = None,
           settings: RetimingSettings = RetimingSettings()) -> Trajectory:
    """Time a JointPath from rest to rest (see the module docstring).

    speeds: the commanded speed (m/s) of the tool relative to the part along a weld or scan path (default
    `path.speeds`); must be None for moves. Raises InvalidInput for bad input and WaamError if no timing
    within the joint limits is found (the message names the path kind, layer and the violated limit).
    Where the dense check finds a limit exceeded, the limits are derated and the grid refined there.
    """
    problem = build_retiming(path, cell, speeds, settings)
    factor = problem.limit_factor
    velocity_rel = acceleration_rel = settings.derate  # fractions of the path's allowed limits
    for attempt in range(1, settings.max_attempts + 1):
        grid_sd = problem.solve(velocity_rel * factor, acceleration_rel * factor)
        trajectory = _trajectory(problem, grid_sd, velocity_rel * factor, acceleration_rel * factor, attempt, cell)
        report = verify(trajectory, cell, settings=settings)
        velocity_excess = report.velocity_ratio / factor
        acceleration_excess = report.acceleration_ratio / factor
        if velocity_excess <= 1 + settings.tolerance and acceleration_excess <= 1 + settings.tolerance:
            return replace(trajectory, report=report)
        problem = refined(problem, trajectory, cell, settings.tolerance)
        if velocity_excess > 1 + settings.tolerance:
            velocity_rel *= settings.derate / velocity_excess
        if acceleration_excess > 1 + settings.tolerance:
            acceleration_rel *= settings.derate / acceleration_excess
    if velocity_excess > 1 + settings.tolerance:
        quantity, joint, excess = "velocity", report.velocity_joint, velocity_excess
    else:
        quantity, joint, excess = "acceleration", report.acceleration_joint, acceleration_excess
    raise WaamError(
        f"retiming {problem.where}: after {settings.max_attempts} attempt(s) joint {joint} still reaches "
        f"{excess:.3f} times its allowed {quantity} ({factor:g} of the cell limit) on the dense sampling "
        f"(tolerance {settings.tolerance:g}, {len(problem.grid)} gridpoints); the path bends too sharply for "
        "its samples: a larger corner_deviation_ratio (part file) or a smaller planning.path_spacing_mm (problem "
        "file) smooths it")
