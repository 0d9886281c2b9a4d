"""One layer's scan as an immutable value, and its on-disk format (docs/scan_format.md).

A `Scan` holds what the laser line scanner and the controller record, as recorded: profile timestamps,
the (X, Z) samples of every profile in the sensor's own coordinates, and the joint feedback of the groups
that move the scanner and the part (R2, S1), each with its own timestamps. Nothing is registered, sorted or
cleaned here: real logs have duplicate timestamps, jitter, gaps and out-of-order samples, and `register`
deals with them (`JointLog.cleaned`). SI units: s, m, rad.

The sensor: a sample (X, Z) maps to the point (-X, 0, Z) of the scanner frame (laser line along scanner x,
range along scanner z); it measures only inside its standoff window (65-125 mm) and over a line that grows
from about 40 mm at 65 mm to 60 mm at 125 mm (reference/cell.md), i.e. a fan from an apex 55 mm behind
the scanner origin.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Mapping, Optional, Sequence, Union

import numpy as np

from ..deps import open3d
from ..errors import ScanError
from ..files import atomic_file
from ..units import frozen_array

PathLike = Union[str, os.PathLike]

FORMAT_NAME = "waamopt-scan"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class LaserSensor:
    """Geometry of the laser line sensor (m): standoff window along scanner z and the fan's line length at
    both ends of it (the line is centred on X = 0)."""

    standoff_min: float = 0.065
    standoff_max: float = 0.125
    line_min: float = 0.040  # line length at standoff_min
    line_max: float = 0.060  # line length at standoff_max

    @property
    def apex(self) -> float:
        """Scanner-frame z (m) of the fan's apex (negative: behind the origin)."""
        slope = (self.line_max - self.line_min) / (self.standoff_max - self.standoff_min)
        return self.standoff_min - self.line_min / slope

    @property
    def half_angle(self) -> float:
        """Half opening angle (rad) of the laser fan."""
        return float(np.arctan2(self.line_min / 2, self.standoff_min - self.apex))

    def in_window(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """True where samples (X, Z) (m) are finite, inside the standoff window and inside the fan."""
        with np.errstate(invalid="ignore"):
            inside = (z >= self.standoff_min) & (z <= self.standoff_max)
            return inside & (np.abs(x) <= (z - self.apex) * np.tan(self.half_angle) * (1 + 1e-9))


@dataclass(frozen=True, eq=False)
class JointLog:
    """Joint feedback of one motion group, as logged: t (m,) s on the scan's clock, q (m, dof) rad."""

    group: str
    t: np.ndarray
    q: np.ndarray

    def __post_init__(self):
        t, q = frozen_array(self.t), frozen_array(self.q)
        if t.ndim != 1 or q.ndim != 2 or len(q) != len(t):
            raise ScanError(f"joint log {self.group}: need t (m,) and q (m, dof), got {t.shape} and {q.shape}")
        bad = ~np.isfinite(t) | ~np.all(np.isfinite(q), axis=1)
        if bad.any():
            raise ScanError(f"joint log {self.group}: non-finite time or joint value at sample {int(np.argmax(bad))}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", q)

    @property
    def dof(self) -> int:
        return self.q.shape[1]

    def cleaned(self) -> "JointLog":
        """Sorted by time (stable), samples with the same timestamp merged into their mean."""
        if len(self.t) == 0:
            return self
        order = np.argsort(self.t, kind="stable")
        t, q = self.t[order], self.q[order]
        unique, first, counts = np.unique(t, return_index=True, return_counts=True)
        if len(unique) == len(t):
            return JointLog(self.group, t, q)
        groups = np.repeat(np.arange(len(unique)), counts)
        merged = np.zeros((len(unique), q.shape[1]))
        np.add.at(merged, groups, q)
        return JointLog(self.group, unique, merged / counts[:, None])


@dataclass(frozen=True, eq=False)
class Scan:
    """One layer's scan, as recorded (see the module docstring).

    t (k,) s: profile timestamps; offsets (k+1,): samples of profile i are x[offsets[i]:offsets[i+1]] and z
    likewise; x, z (N,) m: sensor X and Z (NaN = no return); joint_logs: one per group (R2, S1);
    layer: the layer index scanned; cell: the cell's name; latency: s by which the profile timestamps lag
    the moment of capture, as configured on the acquisition side (registration may override it);
    metadata: any further JSON-able facts (source, sensor, scenario...).
    """

    layer: int
    t: np.ndarray
    offsets: np.ndarray
    x: np.ndarray
    z: np.ndarray
    joint_logs: tuple[JointLog, ...]
    cell: str = ""
    latency: float = 0.0
    metadata: Mapping = field(default_factory=dict)

    def __post_init__(self):
        t, x, z = frozen_array(self.t), frozen_array(self.x), frozen_array(self.z)
        offsets = np.array(self.offsets, dtype=np.int64)
        offsets.flags.writeable = False
        where = f"scan of layer {self.layer}"
        if t.ndim != 1 or offsets.shape != (len(t) + 1,):
            raise ScanError(f"{where}: need t (k,) and offsets (k+1,), got {t.shape} and {offsets.shape}")
        if x.ndim != 1 or x.shape != z.shape:
            raise ScanError(f"{where}: samples x and z must be flat arrays of one length, got {x.shape} and {z.shape}")
        if offsets[0] != 0 or offsets[-1] != len(x) or np.any(np.diff(offsets) < 0):
            raise ScanError(f"{where}: offsets must rise from 0 to the number of samples {len(x)}")
        if not np.all(np.isfinite(t)):
            raise ScanError(f"{where}: profile {int(np.argmax(~np.isfinite(t)))} has a non-finite timestamp")
        if not np.isfinite(self.latency):
            raise ScanError(f"{where}: latency must be finite")
        groups = [log.group for log in self.joint_logs]
        if len(set(groups)) != len(groups):
            raise ScanError(f"{where}: joint logs of groups {groups}: a group appears twice")
        json.dumps(dict(self.metadata))  # must be plain data (raises TypeError otherwise)
        for name, value in (("t", t), ("offsets", offsets), ("x", x), ("z", z)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "joint_logs", tuple(self.joint_logs))
        object.__setattr__(self, "latency", float(self.latency))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    @classmethod
    def from_profiles(cls, layer: int, t, profiles: Sequence[tuple[np.ndarray, np.ndarray]], joint_logs,
                      **kwargs) -> "Scan":
        """A scan from per-profile (X, Z) arrays (m) of any lengths."""
        counts = [len(px) for px, _ in profiles]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        x = np.concatenate([np.asarray(px, float) for px, _ in profiles]) if profiles else np.zeros(0)
        z = np.concatenate([np.asarray(pz, float) for _, pz in profiles]) if profiles else np.zeros(0)
        return cls(layer, np.asarray(t, float), offsets, x, z, tuple(joint_logs), **kwargs)

    @property
    def n_profiles(self) -> int:
        return len(self.t)

    @property
    def n_samples(self) -> int:
        return len(self.x)

    @property
    def profile_index(self) -> np.ndarray:
        """(N,) the profile each sample belongs to."""
        return np.repeat(np.arange(self.n_profiles), np.diff(self.offsets))

    def profile(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(X, Z) samples (m) of profile i."""
        a, b = self.offsets[i], self.offsets[i + 1]
        return self.x[a:b], self.z[a:b]

    def joint_log(self, group: str) -> JointLog:
        for log in self.joint_logs:
            if log.group == group:
                return log
        raise ScanError(f"scan of layer {self.layer}: no joint log of group {group} "
                        f"(logs: {[log.group for log in self.joint_logs]})")


# ----------------------------------------------------------------------------------------------------------
# the file format: one .npz (no pickles) with a JSON header entry


def _header(scan: Scan) -> dict:
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "layer": int(scan.layer), "cell": scan.cell,
            "latency_s": scan.latency, "groups": [log.group for log in scan.joint_logs],
            "units": {"time": "s", "length": "m", "angle": "rad"}, "metadata": dict(scan.metadata)}


def write_scan(scan: Scan, path: PathLike) -> Path:
    """Write a scan as one .npz file (format in docs/scan_format.md), atomically: a temporary file in the
    same folder moved over `path`, so a failure leaves no partial file."""
    path = Path(path)
    arrays = {"header": np.frombuffer(json.dumps(_header(scan)).encode("utf-8"), dtype=np.uint8),
              "profile_t_s": scan.t, "profile_offsets": scan.offsets, "sample_x_m": scan.x, "sample_z_m": scan.z}
    for log in scan.joint_logs:
        arrays[f"joints_{log.group}_t_s"] = log.t
        arrays[f"joints_{log.group}_q_rad"] = log.q
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)
    return path


def read_scan(path: PathLike) -> Scan:
    """Read a scan written by `write_scan` (safe: no pickles); errors name the file and the entry."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            entries = {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # (a file that starts as a zip and is not one)
        raise ScanError(f"{path}: not a readable scan file ({exc})") from None
    if "header" not in entries:
        raise ScanError(f"{path}: no 'header' entry (not a {FORMAT_NAME} file)")
    try:
        header = json.loads(bytes(entries["header"].astype(np.uint8)).decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ScanError(f"{path}: header: not valid JSON ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise ScanError(f"{path}: header: format is not {FORMAT_NAME!r}")
    if header.get("version") != FORMAT_VERSION:
        raise ScanError(f"{path}: header: version {header.get('version')!r} is not supported (this reader: {FORMAT_VERSION})")

    def entry(key: str, kind: str = "f") -> np.ndarray:
        if key not in entries:
            raise ScanError(f"{path}: missing entry {key!r}")
        value = entries[key]
        allowed = ("f", "i", "u") if kind == "f" else ("i", "u")
        if value.dtype.kind not in allowed:
            raise ScanError(f"{path}: entry {key!r} has dtype {value.dtype}, expected {'numbers' if kind == 'f' else 'integers'}")
        return value

    try:
        logs = tuple(JointLog(g, entry(f"joints_{g}_t_s"), entry(f"joints_{g}_q_rad")) for g in header.get("groups", []))
        return Scan(int(header["layer"]), entry("profile_t_s"), entry("profile_offsets", "i"), entry("sample_x_m"),
                    entry("sample_z_m"), logs, cell=str(header.get("cell", "")),
                    latency=float(header.get("latency_s", 0.0)), metadata=header.get("metadata", {}))
    except ScanError as exc:
        raise ScanError(f"{path}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise ScanError(f"{path}: header: {exc}") from None


# ----------------------------------------------------------------------------------------------------------
# point clouds as PLY


def write_ply(points: np.ndarray, path: PathLike, normals: Optional[np.ndarray] = None) -> Path:
    """Write a point cloud (N, 3) m as binary PLY (open3d), atomically."""
    o3d = open3d()
    path = Path(path)
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise ScanError(f"{path}: a point cloud must be a finite (N, 3) array, got shape {points.shape}")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=float))
    with atomic_file(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=False):
            raise ScanError(f"{path}: open3d could not write the point cloud")
    return path


def read_ply(path: PathLike) -> np.ndarray:
    """Points (N, 3) m of a PLY point cloud."""
    path = Path(path)
    if not path.is_file():
        raise ScanError(f"{path}: no such point cloud file")
    cloud = open3d().io.read_point_cloud(str(path), format="ply")
    return np.asarray(cloud.points, dtype=float).copy()
