"""Scan + Cell -> points in the part frame: every profile through the cell kinematics at its own moment.

Each joint log is cleaned (sorted, duplicate timestamps merged), the joint values are interpolated linearly
at the capture time of every profile (its timestamp minus the latency), and the scanner pose relative to the
positioner TCP comes from one batched FK of 'R2.scanner' and 'S1.tcp'. Logs that do not cover the scan are
refused; profiles that fall in a gap of a log (longer than `max_gap`) are dropped and flagged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..cell.model import Cell
from ..errors import ScanError
from ..units import MM
from .scan import LaserSensor, Scan


@dataclass(frozen=True, eq=False)
class RegisteredCloud:
    """The scan's valid samples as points (N, 3) m in `frame`; `profile` (N,) the profile of each point;
    X_FC (k, 4, 4) scanner pose in `frame` per profile (NaN for dropped ones); `dropped` (k,) profiles not
    registered (in a joint-log gap); `n_samples` the samples in the scan, `n_invalid` those without a
    return or outside the sensor's window."""

    layer: int
    frame: str
    points: np.ndarray
    profile: np.ndarray
    X_FC: np.ndarray
    dropped: np.ndarray
    n_samples: int
    n_invalid: int


def needed_groups(cell: Cell, frames: tuple[str, ...]) -> list[str]:
    """The groups whose joints move any of `frames`."""
    joints = {f.joint for frame in frames for f in cell.chain(frame) if f.joint is not None}
    return [g.name for g in cell.groups if any(j in joints for j in g.indices)]


def joints_at(scan: Scan, cell: Cell, times: np.ndarray, groups: list[str], max_gap: float = 0.05,
              tolerance: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Full joint vectors (k, n_joints) rad at `times` (k,) s from the scan's logs of `groups` (the other
    axes at the cell's home), and a mask (k,) of the times that fall in a gap longer than max_gap (s) of
    any log. A log that starts after the first time or ends before the last one (by more than
    `tolerance`, s) is a ScanError."""
    q = np.tile(cell.home, (len(times), 1))
    in_gap = np.zeros(len(times), dtype=bool)
    for name in groups:
        group = cell.group(name)
        log = scan.joint_log(name).cleaned()
        where = f"scan of layer {scan.layer}: joint log of {name}"
        if log.dof != group.dof:
            raise ScanError(f"{where}: {log.dof} axes, the cell's group has {group.dof}")
        if len(log.t) < 2:
            raise ScanError(f"{where}: needs at least 2 samples, has {len(log.t)}")
        if times.min() < log.t[0] - tolerance or times.max() > log.t[-1] + tolerance:
            raise ScanError(f"{where} covers {log.t[0]:.3f}..{log.t[-1]:.3f} s, but the profiles were captured at "
                            f"{times.min():.3f}..{times.max():.3f} s: the log does not cover the scan")
        for j in range(group.dof):
            q[:, group.start + j] = np.interp(times, log.t, log.q[:, j])
        k = np.clip(np.searchsorted(log.t, times), 1, len(log.t) - 1)
        in_gap |= (log.t[k] - log.t[k - 1]) > max_gap
    return q, in_gap


DEGENERATE_SPREAD = 1e-6  # m: a scan whose samples all read within this of one range is refused


def register(scan: Scan, cell: Cell, latency: Optional[float] = None, sensor: LaserSensor = LaserSensor(),
             scanner_frame: str = "R2.scanner", part_frame: str = "S1.tcp", max_gap: float = 0.05,
             tolerance: float = 0.01) -> RegisteredCloud:
    """The scan's valid samples in `part_frame` (see the module docstring). `latency` (s) overrides the
    scan's own; samples without a return or outside the sensor's window are left out. ScanError for an
    empty scan, a scan with no valid sample, logs that miss a group or do not cover the scan, or a scan
    whose every profile lies in a log gap."""
    where = f"scan of layer {scan.layer}"
    if scan.n_profiles == 0 or scan.n_samples == 0:
        raise ScanError(f"{where}: the scan is empty ({scan.n_profiles} profiles, {scan.n_samples} samples)")
    valid = sensor.in_window(scan.x, scan.z)
    if not valid.any():
        finite = np.isfinite(scan.x) & np.isfinite(scan.z)
        reason = ("every sample is NaN" if not finite.any() else
                  f"every sample lies outside the sensor's window ({sensor.standoff_min / MM:g}-"
                  f"{sensor.standoff_max / MM:g} mm standoff)")
        raise ScanError(f"{where}: no valid sample: {reason}")
    if np.ptp(scan.z[valid]) < DEGENERATE_SPREAD:
        raise ScanError(f"{where}: every valid sample reads the same range (Z = {scan.z[valid][0] / MM:.3f} mm): "
                        "a degenerate scan (a laser line across a bead never reads one range)")
    lag = scan.latency if latency is None else float(latency)
    captured = scan.t - lag
    q, dropped = joints_at(scan, cell, captured, needed_groups(cell, (scanner_frame, part_frame)), max_gap, tolerance)
    if dropped.all():
        raise ScanError(f"{where}: every profile falls in a gap of the joint logs (longer than {max_gap} s)")
    X_WC, X_WP = cell.pose(q, scanner_frame), cell.pose(q, part_frame)
    R_WP = X_WP[:, :3, :3]
    X_PC = np.empty_like(X_WC)
    X_PC[:, :3, :3] = np.einsum("kji,kjl->kil", R_WP, X_WC[:, :3, :3])
    X_PC[:, :3, 3] = np.einsum("kji,kj->ki", R_WP, X_WC[:, :3, 3] - X_WP[:, :3, 3])
    X_PC[:, 3] = (0.0, 0.0, 0.0, 1.0)
    X_PC[dropped] = np.nan
    profile = scan.profile_index
    keep = valid & ~dropped[profile]
    k, x, z = profile[keep], scan.x[keep], scan.z[keep]
    # sensor sample (X, Z) is the scanner-frame point (-X, 0, Z)
    origin, line, view = (np.ascontiguousarray(X_PC[:, :3, c]) for c in (3, 0, 2))
    points = origin[k]
    points -= x[:, None] * line[k]
    points += z[:, None] * view[k]
    return RegisteredCloud(scan.layer, part_frame, points, k, X_PC, dropped, scan.n_samples, int((~valid).sum()))
