"""Layer -> WeldPath, ScanPath: where the torch and the scanner go, in the part frame (= positioner TCP)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cell.model import frozen_array
from ..errors import InvalidInput
from ..paths import SpeedProfile
from ..slicing.curves import arclength, tangents
from ..slicing.layer import Layer


@dataclass(frozen=True, eq=False)
class ToolPath:
    """Points (n, 3) m, unit build normals (n, 3) and unit travel tangents (n, 3) in the part frame;
    s (n,) m arclength; `speeds`: commanded tool speed relative to the part along s."""

    layer: int
    points: np.ndarray
    normals: np.ndarray
    tangents: np.ndarray
    s: np.ndarray
    speeds: SpeedProfile

    @property
    def length(self) -> float:
        return float(self.s[-1])


@dataclass(frozen=True, eq=False)
class WeldPath(ToolPath):
    """The torch path of one layer: arc on at s = 0, off at s = length."""

    base: bool = False


@dataclass(frozen=True, eq=False)
class ScanPath(ToolPath):
    """The scanner's target points on the layer top (extended past open ends) and the standoff (m)."""

    standoff: float = 0.095


def tangents_of(points: np.ndarray) -> np.ndarray:
    """Unit travel tangents of an open polyline; refuses repeated points (no direction)."""
    if np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) < 1e-12):
        raise InvalidInput("tool path: repeated points, no travel direction")
    return tangents(points)


def resample(points: np.ndarray, normals: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n points uniformly spaced in arclength along the polyline (normals interpolated, renormalised)."""
    s = arclength(points)
    target = np.linspace(0.0, s[-1], n)
    p = np.column_stack([np.interp(target, s, points[:, k]) for k in range(3)])
    m = np.column_stack([np.interp(target, s, normals[:, k]) for k in range(3)])
    return p, m / np.linalg.norm(m, axis=1, keepdims=True)


def _polyline(layer: Layer) -> tuple[np.ndarray, np.ndarray]:
    if layer.closed:
        return np.vstack([layer.points, layer.points[:1]]), np.vstack([layer.normals, layer.normals[:1]])
    return np.asarray(layer.points), np.asarray(layer.normals)


def weld_path(layer: Layer, speed: float, n_points: int | None = None) -> WeldPath:
    """The weld path of a layer at a constant commanded speed (m/s), resampled to n_points if given."""
    points, normals = _polyline(layer)
    if n_points is not None:
        points, normals = resample(points, normals, n_points)
    s = arclength(points)
    return WeldPath(layer.index, frozen_array(points), frozen_array(normals),
                    frozen_array(tangents_of(points)), frozen_array(s),
                    SpeedProfile.constant(s[-1], speed), base=layer.base)


def scan_path(layer: Layer, speed: float, standoff: float = 0.095, extension: float = 0.010,
              n_points: int | None = None) -> ScanPath:
    """The scan path over a layer's top: open curves are extended by `extension` (m) past both ends along
    their end tangents, so the bead's start and end are inside the scanned stretch."""
    if not 0.065 <= standoff <= 0.125:
        raise InvalidInput(f"scan standoff {standoff * 1e3:.1f} mm is outside the scanner's 65-125 mm window")
    points, normals = _polyline(layer)
    if not layer.closed and extension > 0:
        t = tangents_of(points)
        points = np.vstack([points[0] - extension * t[0], points, points[-1] + extension * t[-1]])
        normals = np.vstack([normals[:1], normals, normals[-1:]])
    if n_points is not None:
        points, normals = resample(points, normals, n_points)
    s = arclength(points)
    return ScanPath(layer.index, frozen_array(points), frozen_array(normals),
                    frozen_array(tangents_of(points)), frozen_array(s),
                    SpeedProfile.constant(s[-1], speed), standoff=standoff)
