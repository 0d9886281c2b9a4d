"""Layer -> WeldPath, ScanPath: where the torch and the scanner go, in the part frame (= positioner TCP)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInput
from ..paths import SpeedProfile
from ..slicing.curves import arclength, tangents
from ..slicing.layer import Layer
from ..units import MM, frozen_array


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


MAX_TURN_PER_SAMPLE = np.radians(6.0)  # tool path samples are denser where the curve bends sharper


def curvature(points: np.ndarray) -> np.ndarray:
    """(n,) 1/m at each point of an open polyline: one over the circumradius of it and its neighbours (0 at
    the ends)."""
    a, b, c = points[:-2], points[1:-1], points[2:]
    sides = np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1) * np.linalg.norm(a - c, axis=1)
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return np.concatenate([[0.0], 2 * twice_area / np.maximum(sides, 1e-300), [0.0]])


def _sample_mass(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Arclength s (m) of the polyline's points and the number of samples wanted up to each of them: one per
    `spacing` (m), more where the curve bends so sharply that a step would turn the direction by more than
    MAX_TURN_PER_SAMPLE (a gently curved path stays evenly sampled)."""
    s = arclength(points)
    density = np.maximum(1.0, spacing * curvature(points) / MAX_TURN_PER_SAMPLE) / spacing  # per metre
    return s, np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(s))])


def path_samples(layer: Layer, spacing: float, extension: float = 0.0) -> int:
    """How many samples a tool path over the layer needs for steps of about `spacing` (m) on its straight
    stretches and finer ones where it bends (see `resample`); `extension` (m): added at each open end."""
    points, _ = _polyline(layer)
    return max(3, int(np.ceil(_sample_mass(points, spacing)[1][-1] + (0 if layer.closed else 2 * extension / spacing))) + 1)


def resample(points: np.ndarray, normals: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n points along the polyline (normals interpolated, renormalised): evenly spaced in arclength where it
    is straight or gently curved, closer where it bends sharply (a blended corner): a step there turns the
    direction by about MAX_TURN_PER_SAMPLE when n is `path_samples`."""
    s, mass = _sample_mass(points, arclength(points)[-1] / max(n - 1, 1))
    target = np.interp(np.linspace(0.0, mass[-1], n), mass, s)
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


def turn_limited_speeds(points: np.ndarray, speed: float, turn_rate: float) -> SpeedProfile:
    """Speed (m/s) per segment of a polyline: `speed`, lowered where the travel direction turns so that it
    turns at most `turn_rate` (rad/s) (the scanner's laser line follows it round a corner); consecutive
    segments of equal speed are merged."""
    t = tangents_of(points)
    s = arclength(points)
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", t[:-1], t[1:]), -1.0, 1.0))  # rad over each segment
    ds = np.diff(s)
    v = np.minimum(speed, turn_rate * ds / np.maximum(turn, 1e-12))
    v = np.round(v / speed, 3) * speed  # 0.1 % steps: merges the runs of (nearly) equal speed
    change = np.concatenate([[True], v[1:] != v[:-1]])
    return SpeedProfile(np.append(s[:-1][change], s[-1]), v[change])


def scan_path(layer: Layer, speed: float, standoff: float = 0.095, extension: float = 0.010,
              n_points: int | None = None, turn_rate: float = np.inf) -> ScanPath:
    """The scan path over a layer's top: open curves are extended by `extension` (m) past both ends along
    their end tangents, so the bead's start and end are inside the scanned stretch. The speed is `speed`
    (m/s), lowered at corners so that the travel direction (and the laser line across it) turns at most
    `turn_rate` (rad/s)."""
    if not 0.065 <= standoff <= 0.125:
        raise InvalidInput(f"scan standoff {standoff / MM:.1f} mm is outside the scanner's 65-125 mm window")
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
                    turn_limited_speeds(points, speed, turn_rate), standoff=standoff)


def straight_path(layer: int, start: np.ndarray, end: np.ndarray, normal: np.ndarray, speed: float,
                  n_points: int = 5) -> WeldPath:
    """A straight torch path from `start` to `end` (m, part frame) with the build normal `normal` at every
    point, at `speed` (m/s): the approach and retract at a weld path's ends."""
    points = np.linspace(start, end, n_points)
    s = arclength(points)
    return WeldPath(layer, frozen_array(points), frozen_array(np.tile(normal, (n_points, 1))),
                    frozen_array(tangents_of(points)), frozen_array(s), SpeedProfile.constant(s[-1], speed))


def helix_perimeter(helix: Layer) -> float:
    """Arclength (m) of one turn of a helical layer: its length over its turns (rise / mean thickness, at
    least one)."""
    turns = max(1.0, (helix.points[-1, 2] - helix.points[0, 2]) / float(np.mean(helix.thickness)))
    return float(helix.arclength[-1] / turns)


def on_helix(helix: Layer, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (k, 3) m and unit build normals (k, 3) of a helical layer at path positions s (k,) m, clipped to
    its ends (linear between its points)."""
    s_all = helix.arclength
    s = np.clip(s, 0.0, s_all[-1])
    points = np.column_stack([np.interp(s, s_all, helix.points[:, j]) for j in range(3)])
    normals = np.column_stack([np.interp(s, s_all, helix.normals[:, j]) for j in range(3)])
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def helix_window(helix: Layer, s_from: float, s_to: float, n_points: int, speed: float) -> WeldPath:
    """The torch path over the helix from path position `s_from` to `s_to` (m) in `n_points` evenly spaced
    samples at `speed` (m/s): one window of the continuous weld (its s from 0)."""
    s = np.linspace(s_from, s_to, n_points)
    points, normals = on_helix(helix, s)
    return WeldPath(helix.index, frozen_array(points), frozen_array(normals), frozen_array(tangents_of(points)),
                    frozen_array(s - s[0]), SpeedProfile.constant(s[-1] - s[0], speed))


def look_ahead_path(helix: Layer, s: np.ndarray, perimeter: float, speed: float, standoff: float) -> ScanPath:
    """The scanner's path while the torch welds the helix at path positions s (n,) m at `speed` (m/s): half a
    turn (`perimeter`, m) round from the torch, on the turn deposited half a turn earlier (s - perimeter / 2)
    or, on the first half turn, on the base top (half a turn on, one mean layer thickness lower); timed to
    take as long as the torch. `standoff` (m) as in `scan_path`."""
    dh = float(np.mean(helix.thickness))
    behind, behind_normals = on_helix(helix, s - perimeter / 2)
    first, first_normals = on_helix(helix, s + perimeter / 2)
    early = (s < perimeter / 2)[:, None]
    points = np.where(early, first - dh * first_normals, behind)
    normals = np.where(early, first_normals, behind_normals)
    scan_s = arclength(points)
    speeds = SpeedProfile(np.array([0.0, scan_s[-1]]), np.array([speed * scan_s[-1] / (s[-1] - s[0])]))
    return ScanPath(helix.index, frozen_array(points), frozen_array(normals), frozen_array(tangents_of(points)),
                    frozen_array(scan_s), speeds, standoff=standoff)
