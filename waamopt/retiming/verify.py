"""Dense verification of a Trajectory: joint limits, commanded path speed, and the real relative torch speed."""

from __future__ import annotations

from typing import Optional

import numpy as np

from ..cell.model import Cell
from ..errors import InvalidInput
from ..paths import MotionKind, SpeedProfile
from .settings import RetimingSettings
from .trajectory import PathGeometry, RetimingReport, Trajectory


def joint_label(cell: Cell, index: int) -> str:
    joint = cell.joints[index]
    return f"{joint.group}.{joint.name}"


def path_acceleration_capability(geometry: PathGeometry, s: np.ndarray, amax: np.ndarray) -> float:
    """A lower bound (m/s^2) of the path acceleration |sdd| the joints allow at low path speed along s:
    min over s and moving joints of amax_j / |q_j'(s)| (the q'' sd^2 term is neglected)."""
    moving = list(geometry.moving)
    dq = np.abs(geometry(s, 1)[:, moving])
    with np.errstate(divide="ignore"):
        capability = np.where(dq > 0, amax[moving] / np.where(dq > 0, dq, 1.0), np.inf)
    value = float(np.min(capability))
    return value if np.isfinite(value) else 1e12


def transition_distances(speeds: SpeedProfile, grid_rel: np.ndarray, capability: float,
                         transition_length: float) -> np.ndarray:
    """Per break of the profile (m+1,) m: how far from it the speed may still be changing.

    The ramp r = |v_after^2 - v_before^2| / (2 capability) (at rest beyond the ends) ends at the first
    gridpoint r or more from the break; the distance is that of the gridpoint after it, at least
    `transition_length`. grid_rel: TOPP-RA gridpoints measured from the path start (m).
    """
    v = np.concatenate([[0.0], speeds.speeds, [0.0]])
    ramp = np.abs(v[1:] ** 2 - v[:-1] ** 2) / (2.0 * capability)
    b = speeds.breaks
    n = len(grid_rel) - 1
    after = np.clip(np.searchsorted(grid_rel, b + ramp, side="left") + 1, 0, n)
    before = np.clip(np.searchsorted(grid_rel, b - ramp, side="right") - 2, 0, n)
    reach = np.maximum(grid_rel[after] - b, b - grid_rel[before])
    return np.maximum(transition_length, reach)


def near_transition(s_rel: np.ndarray, speeds: SpeedProfile, distances: np.ndarray) -> np.ndarray:
    """True where the path position s_rel (m from the path start) is within its distance of a break."""
    gap = np.abs(np.asarray(s_rel)[:, None] - speeds.breaks[None, :])
    return np.any(gap < distances[None, :], axis=1)


def _speeds_for(trajectory: Trajectory, speeds: Optional[SpeedProfile]) -> Optional[SpeedProfile]:
    speeds = trajectory.speeds if speeds is None else speeds
    if speeds is None:
        return None
    if not MotionKind.of(trajectory.kind).linear:  # a move: no speed relative to the part
        raise InvalidInput(f"verify: a {trajectory.kind} path has no speed command (its s is a 0..1 parameter)")
    length = float(trajectory.path.s[-1] - trajectory.path.s[0])
    if abs(speeds.length - length) > 1e-6 * length:
        raise InvalidInput(f"verify: the speed profile is {speeds.length:.9g} m long but the path is {length:.9g} m")
    return speeds


def verify(trajectory: Trajectory, cell: Cell, speeds: Optional[SpeedProfile] = None,
           settings: RetimingSettings = RetimingSettings()) -> RetimingReport:
    """Check the trajectory's dense samples against the cell's joint limits and the speed command
    (`speeds`, default the one it was timed with); see RetimingReport."""
    speeds = _speeds_for(trajectory, speeds)
    moving = list(trajectory.moving)
    vel = np.abs(trajectory.qd[:, moving]) / cell.max_velocity[moving]
    acc = np.abs(trajectory.qdd[:, moving]) / cell.max_acceleration[moving]
    jv = int(np.argmax(vel.max(axis=0)))
    ja = int(np.argmax(acc.max(axis=0)))
    rest = float(max(np.abs(trajectory.qd[0]).max(), np.abs(trajectory.qd[-1]).max()))
    speed_error = overspeed = 0.0
    if speeds is not None:
        s_rel = trajectory.s - trajectory.path.s[0]
        command = speeds.at(s_rel)
        relative = (trajectory.sd - command) / command
        overspeed = max(0.0, float(np.max(relative)))
        capability = path_acceleration_capability(
            trajectory.geometry, trajectory.grid, cell.max_acceleration * trajectory.acceleration_scale)
        far = ~near_transition(s_rel, speeds, transition_distances(
            speeds, trajectory.grid - trajectory.path.s[0], capability, settings.transition_length))
        speed_error = float(np.max(np.abs(relative[far]))) if np.any(far) else 0.0
    return RetimingReport(
        velocity_ratio=float(vel[:, jv].max()), velocity_joint=joint_label(cell, moving[jv]),
        acceleration_ratio=float(acc[:, ja].max()), acceleration_joint=joint_label(cell, moving[ja]),
        speed_error=speed_error, overspeed=overspeed, rest_velocity=rest, samples=len(trajectory.t))


def relative_speed(trajectory: Trajectory, cell: Cell, tool_frame: str = "R1.torch", part_frame: str = "S1.tcp",
                   tool_point=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Speed (k,) m/s of the tool point (m, in `tool_frame`) relative to `part_frame` at the dense samples,
    from FK and the geometric Jacobians: |R_WP^T (v_point - v_P - w_P x (p_point - p_P))|."""
    q, qd = trajectory.q, trajectory.qd
    X_WT, X_WP = cell.pose(q, tool_frame), cell.pose(q, part_frame)
    J_T, J_P = cell.jacobian(q, tool_frame), cell.jacobian(q, part_frame)
    twist_T = np.einsum("kij,kj->ki", J_T, qd)
    twist_P = np.einsum("kij,kj->ki", J_P, qd)
    r = X_WT[:, :3, :3] @ np.asarray(tool_point, dtype=float)
    p = X_WT[:, :3, 3] + r
    v_point = twist_T[:, 3:] + np.cross(twist_T[:, :3], r)
    v_rel = v_point - twist_P[:, 3:] - np.cross(twist_P[:, :3], p - X_WP[:, :3, 3])
    return np.linalg.norm(v_rel, axis=1)

