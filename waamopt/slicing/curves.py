"""Polyline helpers shared by the slicers: uniform resampling, tangents, closest points, loop start/orientation."""

from __future__ import annotations

import numpy as np


def arclength(points: np.ndarray, closed: bool = False) -> np.ndarray:
    """Cumulative length (m) at each vertex; for a closed curve one more entry: the length back to the start."""
    pts = np.vstack([points, points[:1]]) if closed else points
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


def resample(points: np.ndarray, spacing: float, closed: bool = False) -> np.ndarray:
    """Points at uniform arclength along the polyline, as close to `spacing` (m) as a whole number of steps
    allows; an open curve keeps both ends, a closed one keeps its start and does not repeat it."""
    pts = np.vstack([points, points[:1]]) if closed else np.asarray(points, dtype=float)
    s = arclength(pts)
    steps = max(3 if closed else 1, int(round(s[-1] / spacing)))
    t = np.linspace(0.0, s[-1], steps + 1)
    out = np.column_stack([np.interp(t, s, pts[:, k]) for k in range(pts.shape[1])])
    return out[:-1] if closed else out


def tangents(points: np.ndarray, closed: bool = False) -> np.ndarray:
    """Unit tangents (central differences; one-sided at the ends of an open curve)."""
    if closed:
        d = np.roll(points, -1, axis=0) - np.roll(points, 1, axis=0)
    else:
        d = np.gradient(points, axis=0)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def closest_points(points: np.ndarray, polyline: np.ndarray, closed: bool = False) -> np.ndarray:
    """For each point (n, 3), the closest point on the polyline (its segments, exactly)."""
    pts = np.vstack([polyline, polyline[:1]]) if closed else polyline
    a, ab = pts[:-1], np.diff(pts, axis=0)
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty_like(points, dtype=float)
    chunk = max(1, 2_000_000 // max(1, len(a)))
    for start in range(0, len(points), chunk):
        p = points[start:start + chunk, None, :]
        t = np.clip(np.einsum("pij,ij->pi", p - a, ab) / ab2, 0.0, 1.0)
        foot = a + t[..., None] * ab
        best = np.argmin(np.einsum("pij,pij->pi", foot - p, foot - p), axis=1)
        out[start:start + chunk] = foot[np.arange(len(best)), best]
    return out


def signed_area_xy(loop: np.ndarray) -> float:
    """Area (m^2) of the loop projected on xy: > 0 counter-clockwise seen from +z."""
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def orient_loop(loop: np.ndarray, counter_clockwise: bool) -> np.ndarray:
    return loop if (signed_area_xy(loop) > 0) == counter_clockwise else loop[::-1].copy()


def start_at_angle(loop: np.ndarray, angle: float) -> np.ndarray:
    """The loop re-started where it crosses the ray from its centre (length-weighted centroid of its xy) at
    polar angle `angle` (rad, from +x); of several crossings the farthest from the centre."""
    closed = np.vstack([loop, loop[:1]])
    mid = (closed[:-1] + closed[1:]) / 2
    length = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    centre = (mid[:, :2] * length[:, None]).sum(axis=0) / length.sum()
    direction = np.array([np.cos(angle), np.sin(angle)])
    side = np.array([-direction[1], direction[0]])
    rel = closed[:, :2] - centre
    across, along = rel @ side, rel @ direction
    best, best_along = None, -np.inf
    for i in np.flatnonzero(np.sign(across[:-1]) != np.sign(across[1:])):
        t = across[i] / (across[i] - across[i + 1])
        reach = along[i] + t * (along[i + 1] - along[i])
        if reach > best_along:
            best, best_along = (i, t), reach
    if best is None:  # the ray misses (cannot happen for a loop around its centre): keep the start
        return loop
    i, t = best
    crossing = closed[i] + t * (closed[i + 1] - closed[i])
    rest = np.vstack([loop[i + 1:], loop[:i + 1]])
    if np.linalg.norm(rest[-1] - crossing) < 1e-12:
        rest = rest[:-1]
    return np.vstack([crossing, rest])
