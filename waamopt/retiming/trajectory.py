"""A JointPath in time: the smooth geometric path and its constant-acceleration time parametrization."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy.interpolate import CubicSpline

from ..paths import JointPath, SpeedProfile
from ..units import frozen_array


@dataclass(frozen=True)
class RetimingReport:
    """What a dense sampling of a trajectory shows (ratios are of the cell's full joint limits).

    velocity_ratio, acceleration_ratio: max |qd|/vmax and |qdd|/amax over the moving joints and samples,
    reached on joints `velocity_joint`, `acceleration_joint` ("R1.S"); speed_error: max |sd - v|/v away
    from transitions (0 for moves); overspeed: max (sd - v)/v anywhere, >= 0; rest_velocity (rad/s):
    max |qd| at the first and last sample; samples: how many samples were checked.
    """

    velocity_ratio: float
    velocity_joint: str
    acceleration_ratio: float
    acceleration_joint: str
    speed_error: float
    overspeed: float
    rest_velocity: float
    samples: int

    def within(self, velocity: float = 1.0, acceleration: float = 1.0, tolerance: float = 0.01) -> bool:
        """True if the ratios stay below the given fractions of the limits times (1 + tolerance)."""
        return (self.velocity_ratio <= velocity * (1 + tolerance)
                and self.acceleration_ratio <= acceleration * (1 + tolerance))


@dataclass(frozen=True, eq=False)
class PathGeometry:
    """The smoothed geometric path: a not-a-knot cubic spline through the samples of the moving joints over s
    (m, or the 0..1 parameter of moves); the other joints hold their value of the first sample (rad)."""

    s_start: float
    s_end: float
    moving: tuple[int, ...]
    q_fixed: np.ndarray
    spline: CubicSpline = field(repr=False)

    @classmethod
    def from_path(cls, path: JointPath, moving: tuple[int, ...]) -> "PathGeometry":
        spline = CubicSpline(path.s, path.q[:, list(moving)], bc_type="not-a-knot", axis=0)
        return cls(float(path.s[0]), float(path.s[-1]), tuple(moving), frozen_array(path.q[0]), spline)

    def __call__(self, s, order: int = 0) -> np.ndarray:
        """Full joint vectors (k, n_joints) at path positions s (k,): order 0 rad, 1 rad/m, 2 rad/m^2."""
        s = np.clip(np.asarray(s, dtype=float), self.s_start, self.s_end)
        out = np.zeros((len(s), len(self.q_fixed))) if order else np.tile(self.q_fixed, (len(s), 1))
        out[:, list(self.moving)] = self.spline(s, order)
        return out


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A JointPath timed: same call interface as the path (`path.at(s)`, `trajectory.at(t)`).

    Dense samples every `sample_period` plus the gridpoint times: t (k,) s; q, qd, qdd (k, n_joints) rad, rad/s,
    rad/s^2; s (k,) path position (m for weld/scan, the path's parameter for moves), sd and sdd its first
    and second time derivatives (m/s, m/s^2). `shortfall` (m,) m/s: per segment of `speeds`, commanded
    speed minus the mean achieved path speed over the segment's interior, >= 0 (empty for moves).
    The exact parametrization: TOPP-RA gridpoints `grid` (path positions) with path speeds `grid_sd` and
    times `grid_t`; the path acceleration is constant between gridpoints.
    `velocity_scale` / `acceleration_scale`: fraction of the cell's joint limits given to TOPP-RA on the
    attempt that was kept; `attempts`: how many retimings that took; `report`: its dense verification.
    """

    path: JointPath
    speeds: Optional[SpeedProfile]
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    s: np.ndarray
    sd: np.ndarray
    sdd: np.ndarray
    shortfall: np.ndarray
    grid: np.ndarray
    grid_sd: np.ndarray
    grid_t: np.ndarray
    velocity_scale: float
    acceleration_scale: float
    attempts: int
    geometry: PathGeometry = field(repr=False)
    report: Optional[RetimingReport] = None

    @property
    def duration(self) -> float:
        """Total time (s), from rest to rest."""
        return float(self.grid_t[-1])

    @property
    def kind(self) -> str:
        return self.path.kind

    @property
    def moving(self) -> tuple[int, ...]:
        """Indices of the joints of the moving groups."""
        return self.geometry.moving

    def path_state(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Path position, speed and acceleration (s, sd, sdd), each (k,), at times t (k,) s (clipped to the
        trajectory)."""
        return parametrization_at(self.grid, self.grid_sd, self.grid_t, t)

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint positions, velocities, accelerations (each (k, n_joints)) at times t (k,) s, exactly."""
        s, sd, sdd = self.path_state(t)
        return joint_state(self.geometry, s, sd, sdd)

    def at(self, t) -> np.ndarray:
        """Joint values at times t (s): shape (len(t), n_joints), or (n_joints,) for a scalar t."""
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        q = self.geometry(self.path_state(t_arr)[0])
        return q[0] if np.ndim(t) == 0 else q


def parametrized(path: JointPath, geometry: PathGeometry, grid: np.ndarray, grid_sd: np.ndarray, sample_period: float,
                 speeds: Optional[SpeedProfile] = None, shortfall: np.ndarray = np.zeros(0), velocity_scale: float = 1.0,
                 acceleration_scale: float = 1.0, attempts: int = 0) -> Trajectory:
    """The Trajectory of a path under the parametrization (gridpoints `grid`, path speeds `grid_sd` at them):
    its times and the dense samples every `sample_period` (`dense_times`). Retiming makes every trajectory
    with it; a plan folder's exact motions (`plan.folder`) are rebuilt with it."""
    grid_t = parametrization_times(grid, grid_sd)
    t = dense_times(grid_t, sample_period)
    s, sd, sdd = parametrization_at(grid, grid_sd, grid_t, t)
    q, qd, qdd = joint_state(geometry, s, sd, sdd)
    return Trajectory(path=path, speeds=speeds, t=frozen_array(t), q=frozen_array(q), qd=frozen_array(qd),
                      qdd=frozen_array(qdd), s=frozen_array(s), sd=frozen_array(sd), sdd=frozen_array(sdd),
                      shortfall=frozen_array(shortfall), grid=frozen_array(grid), grid_sd=frozen_array(grid_sd),
                      grid_t=frozen_array(grid_t), velocity_scale=float(velocity_scale),
                      acceleration_scale=float(acceleration_scale), attempts=attempts, geometry=geometry)


def dense_times(grid_t: np.ndarray, period: float) -> np.ndarray:
    """Sample times (s): every `period` from 0, plus every gridpoint time (so short speed changes between
    close gridpoints are sampled too) and the end."""
    t = np.union1d(np.arange(0.0, grid_t[-1], period), grid_t)
    return t[np.concatenate([np.diff(t) > 1e-9, [True]])] if len(t) > 1 else t


def parametrization_times(grid: np.ndarray, grid_sd: np.ndarray) -> np.ndarray:
    """Times (s) of the gridpoints when the path speed varies so that sd^2 is linear in s between them
    (constant path acceleration, as toppra's ParametrizeConstAccel)."""
    ds = np.diff(grid)
    mean = grid_sd[:-1] + grid_sd[1:]
    return np.concatenate([[0.0], np.cumsum(2.0 * ds / mean)])


def parametrization_at(grid, grid_sd, grid_t, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Path position, speed and acceleration at times t under constant acceleration between gridpoints."""
    t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, grid_t[-1])
    u = (grid_sd[1:] ** 2 - grid_sd[:-1] ** 2) / (2.0 * np.diff(grid))
    i = np.clip(np.searchsorted(grid_t, t, side="right") - 1, 0, len(u) - 1)
    tau = t - grid_t[i]
    sd = np.maximum(grid_sd[i] + u[i] * tau, 0.0)
    s = np.clip(grid[i] + grid_sd[i] * tau + 0.5 * u[i] * tau**2, grid[i], grid[i + 1])
    return s, sd, u[i]


def times_at(trajectory, s) -> np.ndarray:
    """Times (s) at which a trajectory passes path positions s: the exact inverse of its constant-acceleration
    parametrization between gridpoints."""
    grid, sd, grid_t = trajectory.grid, trajectory.grid_sd, trajectory.grid_t
    s = np.clip(np.asarray(s, dtype=float), grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, s, side="right") - 1, 0, len(grid) - 2)
    ds = s - grid[i]
    u = (sd[i + 1] ** 2 - sd[i] ** 2) / (2.0 * (grid[i + 1] - grid[i]))
    denominator = sd[i] + np.sqrt(np.maximum(sd[i] ** 2 + 2.0 * u * ds, 0.0))
    tau = np.divide(2.0 * ds, denominator, out=np.zeros_like(ds), where=denominator > 0)
    return grid_t[i] + tau


def speeds_at(trajectory, s) -> np.ndarray:
    """Path speed ds/dt (m/s, or the parameter's rate for moves) of a trajectory at path positions s: sd^2
    linear in s between gridpoints."""
    grid, sd = trajectory.grid, trajectory.grid_sd
    s = np.clip(np.asarray(s, dtype=float), grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, s, side="right") - 1, 0, len(grid) - 2)
    f = (s - grid[i]) / (grid[i + 1] - grid[i])
    return np.sqrt(np.maximum(sd[i] ** 2 + f * (sd[i + 1] ** 2 - sd[i] ** 2), 0.0))


def joint_state(geometry: PathGeometry, s, sd, sdd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, qd = q'(s) sd, qdd = q''(s) sd^2 + q'(s) sdd, each (k, n_joints)."""
    q = geometry(s)
    dq = geometry(s, 1)
    ddq = geometry(s, 2)
    return q, dq * sd[:, None], ddq * (sd**2)[:, None] + dq * sdd[:, None]
