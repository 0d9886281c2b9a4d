"""Bad scans, made from a good one: what a real acquisition can hand the scan chain (shared by the step-wise
and the continuous loop tests)."""

import dataclasses

import numpy as np

from waamopt.scanning import Scan


def empty(scan):
    """No profile at all."""
    return Scan(scan.layer, np.zeros(0), np.zeros(1, dtype=np.int64), np.zeros(0), np.zeros(0), scan.joint_logs,
                cell=scan.cell, latency=scan.latency)


def no_return(scan):
    """Every sample NaN (no laser return)."""
    return dataclasses.replace(scan, x=np.full_like(scan.x, np.nan), z=np.full_like(scan.z, np.nan))


def out_of_window(scan):
    """Every sample at 200 mm, beyond the sensor's standoff window."""
    return dataclasses.replace(scan, z=np.full_like(scan.z, 0.2))


def one_range(scan):
    """Every sample at one range inside the sensor's window (a stuck sensor)."""
    return dataclasses.replace(scan, z=np.where(np.isfinite(scan.z), 0.095, np.nan))


def short_logs(scan):
    """Joint logs that stop a third of the way into the scan."""
    logs = tuple(dataclasses.replace(log, t=log.t[: len(log.t) // 3], q=log.q[: len(log.t) // 3]) for log in scan.joint_logs)
    return dataclasses.replace(scan, joint_logs=logs)


def wrong_layer(scan):
    """A scan labelled with the next layer."""
    return dataclasses.replace(scan, layer=scan.layer + 1)


ALL = (empty, no_return, out_of_window, one_range, short_logs, wrong_layer)
