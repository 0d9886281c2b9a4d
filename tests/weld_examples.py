"""Synthetic but honest paths for tests, benchmarks and examples (not used by the planner).

`example_weld_path` moves R1 and S1 smoothly around a welding pose with the torch over the positioner;
its s is the true arclength (m) of the R1.torch point in the S1.tcp frame, integrated by FK.
"""

from __future__ import annotations

import numpy as np

from waamopt.cell.model import Cell
from waamopt.paths import JointPath, SpeedProfile

WELD_POSE_R1_DEG = (-20.8, 50.5, 28.7, 23.8, -67.7, -93.1)  # torch over the positioner (reference cell)


def weld_joint_curve(cell: Cell, tau: np.ndarray, s1_turn_deg: float = 90.0) -> np.ndarray:
    """Joint vectors (k, n_joints) at curve parameters tau in [0, 1]: R1 sweeps about 5 deg on S plus small
    smooth wrist and arm variations; S1 turns `s1_turn_deg` and tilts a little (reference-cell groups)."""
    tau = np.asarray(tau, dtype=float)[:, None]
    r1, s1 = cell.group("R1"), cell.group("S1")
    q = np.tile(cell.home, (tau.shape[0], 1))
    base = np.radians(WELD_POSE_R1_DEG)
    wave = np.sin(np.pi * tau)
    twice = np.sin(2 * np.pi * tau)
    delta = np.radians(np.hstack([5.0 * (tau - 0.5), 1.5 * wave, -1.0 * twice, 3.0 * twice, 2.0 * wave, 4.0 * twice]))
    q[:, r1.start:r1.stop] = base + delta
    q[:, s1.start:s1.stop] = cell.home[s1.start:s1.stop] + np.radians(
        np.hstack([4.0 * wave, s1_turn_deg * (tau - 0.5)]))
    return q


def relative_arclength(cell: Cell, q: np.ndarray, tool_frame: str = "R1.torch",
                       part_frame: str = "S1.tcp") -> np.ndarray:
    """Cumulative chord length (m) of the tool point in the part frame along joint samples q (k, n_joints)."""
    X_WT, X_WP = cell.pose(q, tool_frame), cell.pose(q, part_frame)
    p = np.einsum("kji,kj->ki", X_WP[:, :3, :3], X_WT[:, :3, 3] - X_WP[:, :3, 3])  # p_PT = R_WP^T (p_WT - p_WP)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def example_weld_path(cell: Cell, n_samples: int = 65, s1_turn_deg: float = 90.0, layer: int = 0,
                      dense: int = 40) -> JointPath:
    """A weld JointPath of n_samples (R1 + S1 moving); s by FK on a `dense`-times finer sampling of the curve."""
    tau_dense = np.linspace(0.0, 1.0, dense * (n_samples - 1) + 1)
    s_dense = relative_arclength(cell, weld_joint_curve(cell, tau_dense, s1_turn_deg))
    tau = tau_dense[::dense]
    return JointPath(kind="weld", layer=layer, s=s_dense[::dense], q=weld_joint_curve(cell, tau, s1_turn_deg),
                     groups=("R1", "S1"))


def piecewise_speeds(length: float, speeds) -> SpeedProfile:
    """Equal-length segments over `length` (m) with the given speeds (m/s)."""
    speeds = np.asarray(speeds, dtype=float)
    return SpeedProfile(np.linspace(0.0, length, len(speeds) + 1), speeds)
