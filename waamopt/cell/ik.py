"""Inverse kinematics of one robot's tool frame on the cell's own kinematics (`Cell.pose`, `Cell.jacobian`):
damped Newton steps on the robot's joints, batched over many target poses, each from its own seed."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InvalidInput

POSITION_TOL = 1e-8  # m
ANGLE_TOL = 1e-8  # rad
MAX_STEP = 0.2  # rad: largest change of a joint in one Newton step
DAMPING = 1e-9  # of the normal equations, m^2 (keeps near-singular wrists finite)


def tool_ik(cell, frame: str, group: str, X_WT: np.ndarray, q_seed: np.ndarray, max_iterations: int = 30):
    """Joint values that put `frame` at the world poses X_WT (k, 4, 4) by moving only `group`'s joints, each
    row solved from its row of q_seed (k, n_joints) rad (the nearest solution: seed with a configuration on
    the wanted branch). Returns q (k, n_joints) and the remaining error of each row: position (m) and angle
    (rad); a row that did not converge keeps its last iterate (its error says so)."""
    X_WT = np.asarray(X_WT, dtype=float).reshape(-1, 4, 4)
    q = np.array(q_seed, dtype=float).reshape(len(X_WT), -1)
    g = cell.group(group)
    if not any(spec.joint in g.indices for spec in cell.chain(frame)):
        raise InvalidInput(f"ik: frame {frame!r} does not move with group {group}")
    cols = list(g.indices)
    active = np.ones(len(q), dtype=bool)
    pos_err = np.full(len(q), np.inf)
    ang_err = np.full(len(q), np.inf)
    for _ in range(max_iterations + 1):
        X = cell.pose(q[active], frame)
        e_pos = X_WT[active, :3, 3] - X[:, :3, 3]
        e_ang = Rotation.from_matrix(X_WT[active, :3, :3] @ np.transpose(X[:, :3, :3], (0, 2, 1))).as_rotvec()
        pos_err[active] = np.linalg.norm(e_pos, axis=1)
        ang_err[active] = np.linalg.norm(e_ang, axis=1)
        done = (pos_err[active] <= POSITION_TOL) & (ang_err[active] <= ANGLE_TOL)
        rows = np.flatnonzero(active)
        active[rows[done]] = False
        if not active.any():
            break
        keep = ~done
        J = cell.jacobian(q[active], frame)[:, :, cols]  # (m, 6, dof): rows angular, linear
        e = np.concatenate([e_ang[keep], e_pos[keep]], axis=1)
        JT = np.transpose(J, (0, 2, 1))
        dq = np.linalg.solve(JT @ J + DAMPING * np.eye(len(cols)), np.einsum("kij,kj->ki", JT, e)[..., None])[..., 0]
        scale = np.minimum(1.0, MAX_STEP / np.maximum(np.abs(dq).max(axis=1), 1e-300))
        q[np.ix_(active, cols)] += dq * scale[:, None]
    return q, pos_err, ang_err
