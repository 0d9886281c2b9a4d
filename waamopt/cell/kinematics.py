"""Forward kinematics over the cell's frame tree, written once for two array back ends.

A frame F with parent P has the pose  X_WF = X_WP @ X_PF @ Rot(axis, q[joint])  (the rotation only for
a joint frame). The same fold runs on numpy (batched over configurations, float64) and on CasADi
(symbolic, for the optimizers), so the two cannot drift apart; Drake's plant is built from the same tree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from ..units import frozen_array


def skew4(axis: np.ndarray) -> np.ndarray:
    """4x4 homogeneous form of the cross-product matrix of a unit axis."""
    x, y, z = axis
    K = np.zeros((4, 4))
    K[:3, :3] = [[0, -z, y], [z, 0, -x], [-y, x, 0]]
    return K


@dataclass(frozen=True, eq=False)
class Frame:
    """A named frame: X_WF = X_WP @ X_PF @ Rot(axis, q[joint]) (rotation only for joint frames).

    `link` names the rigid link the frame moves with ("world" for fixed frames).
    """

    name: str
    parent: str
    X_PF: np.ndarray
    link: str
    joint: Optional[int] = None
    axis: Optional[np.ndarray] = None
    tool_number: Optional[int] = None
    K: Optional[np.ndarray] = field(default=None, repr=False)
    K2: Optional[np.ndarray] = field(default=None, repr=False)

    def __post_init__(self):
        if self.axis is not None:
            K = skew4(self.axis)
            object.__setattr__(self, "K", frozen_array(K))
            object.__setattr__(self, "K2", frozen_array(K @ K))


class NumpyOps:
    """Batched back end: poses are (N, 4, 4) arrays, q is (N, n_joints)."""

    @staticmethod
    def constant(X: np.ndarray, q: np.ndarray) -> np.ndarray:
        return np.broadcast_to(X, (q.shape[0], 4, 4))

    @staticmethod
    def rotation(frame: Frame, q: np.ndarray) -> np.ndarray:
        angle = q[:, frame.joint, None, None]
        return np.eye(4) + np.sin(angle) * frame.K + (1.0 - np.cos(angle)) * frame.K2

    @staticmethod
    def compose(A, B):
        return A @ B


class CasadiOps:
    """Symbolic back end: poses are 4x4 CasADi expressions, q is a column of n_joints symbols."""

    def __init__(self):
        import casadi

        self.ca = casadi

    def constant(self, X: np.ndarray, q):
        return self.ca.DM(X)

    def rotation(self, frame: Frame, q):
        angle = q[frame.joint]
        return self.ca.DM.eye(4) + self.ca.sin(angle) * self.ca.DM(frame.K) + (
            1 - self.ca.cos(angle)
        ) * self.ca.DM(frame.K2)

    def compose(self, A, B):
        return self.ca.mtimes(A, B)


def fold(chain: Sequence[Frame], q, ops) -> list:
    """Poses in world of every frame of `chain` (root first), each after its own joint rotation."""
    poses = []
    X = None
    for frame in chain:
        X_PF = ops.constant(frame.X_PF, q)
        X = X_PF if X is None else ops.compose(X, X_PF)
        if frame.joint is not None:
            X = ops.compose(X, ops.rotation(frame, q))
        poses.append(X)
    return poses


def geometric_jacobian(chain: Sequence[Frame], poses: Sequence[np.ndarray], n_joints: int) -> np.ndarray:
    """Batched (N, 6, n_joints) Jacobian of the last frame of `chain`: rows (angular; linear) in world.

    Column j maps joint rate j to the frame's angular velocity and the velocity of its origin.
    """
    X_WE = poses[-1]
    J = np.zeros((X_WE.shape[0], 6, n_joints))
    for frame, X_WJ in zip(chain, poses):
        if frame.joint is None:
            continue
        w = X_WJ[:, :3, :3] @ frame.axis
        J[:, :3, frame.joint] = w
        J[:, 3:, frame.joint] = np.cross(w, X_WE[:, :3, 3] - X_WJ[:, :3, 3])
    return J
