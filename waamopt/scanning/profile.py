"""Scan -> HeightProfile: the layer's top surface sampled along its weld path, with metrics.

    register (kinematics at each profile's moment) -> crop around the layer (path coordinates) ->
    plate levelling (RANSAC, when the plate is in view) -> outlier removal (statistical + DBSCAN) ->
    top of each arc-length bin (a high quantile of the points within the cross window) -> smoothing along
    the path -> edges flagged

Path coordinates of a point p near the layer's weld curve, at its nearest curve point c(s): s (m, arc
length from arc on), d = b . (p - c) across the path (b = n x t), e = n . (p - c) along the local build
direction n. A bin's deviation is the top e; its height is the target's height above the plate (z of the
weld-curve point, exact for planar layers) plus the deviation, so non-planar layers are measured along
their local build direction too.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal, Mapping, Optional

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from ..cell.model import Cell
from ..errors import InvalidInput, ScanError
from ..slicing.curves import arclength
from ..slicing.layer import Layer
from ..units import MM, frozen_array
from .clean import CleaningSettings, Plane, fit_plate, inliers
from .register import register
from .scan import LaserSensor, Scan


@dataclass(frozen=True)
class ScanSettings:
    """Settings of scan processing (m, s).

    latency: profile timestamp lag (s), None = the scan's own; max_joint_gap: longer gaps in a joint log
    drop the profiles inside; bin_width: arc-length bin when no positions are requested (default 1 mm;
    requested positions get bins reaching halfway to their neighbours); cross_window: half width across
    the path of the points a bin's top is taken from;
    search_depth: points farther than this from the target along the build direction are ignored;
    top_quantile: the bin's top is this quantile of the points' e; min_bin_points: fewer points leave a bin
    invalid; smoothing: Gaussian sigma along the path (0 = none); edge_length: bins this close to arc on /
    off are edges; min_coverage: a scan with fewer valid bins than this fraction is a ScanError;
    max_offset: a median deviation beyond this means the scan is not of this layer (ScanError);
    level_plate / plate_threshold / plate_clearance / plate_band: RANSAC plate levelling on points farther
    than plate_clearance across the path and within plate_band of z = 0; spike (None = off): a bin whose
    top departs by more than this from the median of the valid bins within spike_window (m, centred) is
    invalid (what is left of spatter that the cleaning let through: a blob over a few profiles fills a bin
    or two; a step of the surface passes a median unchanged).
    """

    latency: Optional[float] = None
    max_joint_gap: float = 0.05
    bin_width: Optional[float] = None
    cross_window: float = 2.5e-3
    search_depth: float = 10e-3
    top_quantile: float = 0.9
    min_bin_points: int = 5
    smoothing: float = 0.5e-3
    edge_length: float = 7.5e-3
    min_coverage: float = 0.5
    max_offset: float = 6e-3
    level_plate: bool = True
    plate_threshold: float = 0.75e-3
    plate_clearance: float = 6e-3
    plate_band: float = 3e-3
    path_spacing: float = 0.25e-3
    cleaning: Optional[CleaningSettings] = CleaningSettings()  # None: no outlier removal
    top: Literal["quantile", "max"] = "quantile"
    spike: Optional[float] = None
    spike_window: float = 2e-3


@dataclass(frozen=True)
class LayerMetrics:
    """Height statistics of one layer (m) over its valid bins, with edges and without ('core')."""

    mean: float
    std: float
    rmse: float
    mean_core: float
    std_core: float
    rmse_core: float
    bins: int
    bins_core: int

    def as_mm(self) -> dict:
        return {f"{k}_mm" if k not in ("bins", "bins_core") else k: (round(v / MM, 4) if isinstance(v, float) else v)
                for k, v in self.__dict__.items()}


@dataclass(frozen=True, eq=False)
class HeightProfile:
    """A layer's measured top along its weld path.

    s (n,) m: bin centres (arc length from arc on); height (n,) m: top above the plate in the build
    direction, NaN-free (invalid bins are interpolated from their neighbours and flagged); target (n,) m:
    the planned top there; valid (n,): the bin had enough points; edge (n,): within edge_length of arc on
    / off; top_points (n, 3) m: the measured top in the part frame; normals (n, 3) the build directions;
    counts (n,) points per bin; info: what processing did (counts, plate levelling, times).
    """

    layer: int
    s: np.ndarray
    height: np.ndarray
    target: np.ndarray
    valid: np.ndarray
    edge: np.ndarray
    top_points: np.ndarray
    normals: np.ndarray
    counts: np.ndarray
    info: Mapping = field(default_factory=dict)

    def __post_init__(self):
        n = len(self.s)
        for name in ("s", "height", "target", "top_points", "normals"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))
        for name in ("valid", "edge"):
            value = np.array(getattr(self, name), dtype=bool)
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        counts = np.array(self.counts, dtype=np.int64)
        counts.flags.writeable = False
        object.__setattr__(self, "counts", counts)
        if any(len(getattr(self, k)) != n for k in ("height", "target", "valid", "edge", "counts", "top_points")):
            raise InvalidInput(f"height profile of layer {self.layer}: arrays of different lengths")
        if not (np.all(np.isfinite(self.height)) and np.all(np.isfinite(self.target))):
            raise InvalidInput(f"height profile of layer {self.layer}: heights must be finite")
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))

    @property
    def deviation(self) -> np.ndarray:
        """height - target (m) per bin."""
        return self.height - self.target

    def metrics(self) -> LayerMetrics:
        """Mean, STD (population) and RMSE against target of the valid bins, with and without edges."""
        def stats(mask):
            if not mask.any():
                return float("nan"), float("nan"), float("nan")
            h, dev = self.height[mask], self.deviation[mask]
            return float(h.mean()), float(h.std()), float(np.sqrt(np.mean(dev**2)))

        all_, core = self.valid, self.valid & ~self.edge
        return LayerMetrics(*stats(all_), *stats(core), int(all_.sum()), int(core.sum()))

    @classmethod
    def from_heights(cls, layer: Layer, s, height, valid=None, edge_length: float = 7.5e-3, counts=None,
                     top_points=None, info=None) -> "HeightProfile":
        """A profile from heights (m) at path positions s (m) of `layer` (e.g. a simulator's ground truth):
        targets, normals and edge flags from the layer; invalid bins filled from their neighbours."""
        s = np.asarray(s, dtype=float)
        height = np.asarray(height, dtype=float)
        valid = np.isfinite(height) if valid is None else (np.asarray(valid, dtype=bool) & np.isfinite(height))
        if not valid.any():
            raise ScanError(f"layer {layer.index}: no valid height along the path")
        curve = PathFrame(layer)
        points, normals = curve.at(s)
        target = points[:, 2]
        filled = fill_invalid(height, valid, s, layer.closed, curve.length)
        if top_points is None:
            top_points = points + (filled - target)[:, None] * normals
        return cls(layer.index, s, filled, target, valid, edge_mask(s, curve.length, edge_length), top_points,
                   normals, np.zeros(len(s), dtype=np.int64) if counts is None else counts, info or {})


def edge_mask(s: np.ndarray, length: float, edge_length: float) -> np.ndarray:
    """True where s (m) is within edge_length of arc on (s = 0) or arc off (s = length)."""
    return (s < edge_length) | (s > length - edge_length)


def fill_invalid(values: np.ndarray, valid: np.ndarray, s: np.ndarray, closed: bool, length: float) -> np.ndarray:
    """values with the invalid entries linearly interpolated from the valid ones (periodic if closed)."""
    out = np.array(values, dtype=float)
    if valid.all():
        return out
    if closed:
        out[~valid] = np.interp(s[~valid], s[valid], out[valid], period=length)
    else:
        out[~valid] = np.interp(s[~valid], s[valid], out[valid])
    return out


class PathFrame:
    """A layer's weld curve densely resampled, with its frame (tangent t, build direction n, across b =
    n x t) at every vertex: path coordinates of points near it (module docstring)."""

    def __init__(self, layer: Layer, spacing: float = 0.25e-3):
        pts = np.vstack([layer.points, layer.points[:1]]) if layer.closed else np.asarray(layer.points)
        nrm = np.vstack([layer.normals, layer.normals[:1]]) if layer.closed else np.asarray(layer.normals)
        s_in = arclength(pts)
        self.closed, self.length = layer.closed, float(s_in[-1])
        s = np.linspace(0.0, self.length, max(2, int(np.ceil(self.length / spacing - 1e-6)) + 1))
        self.s = s
        self.points = np.column_stack([np.interp(s, s_in, pts[:, k]) for k in range(3)])
        n = np.column_stack([np.interp(s, s_in, nrm[:, k]) for k in range(3)])
        t = np.gradient(self.points, s, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        n -= np.einsum("ij,ij->i", n, t)[:, None] * t  # orthogonal to the tangent
        self.normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        self.tangents = t
        self.across = np.cross(self.normals, t)
        self._tree = cKDTree(self.points)

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Curve points (k, 3) and unit build directions (k, 3) at path positions s (m)."""
        s = np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)
        p = np.column_stack([np.interp(s, self.s, self.points[:, k]) for k in range(3)])
        n = np.column_stack([np.interp(s, self.s, self.normals[:, k]) for k in range(3)])
        return p, n / np.linalg.norm(n, axis=1, keepdims=True)

    def moved(self, X: np.ndarray) -> "PathFrame":
        """The same curve moved rigidly by the 4x4 transform X (m)."""
        out = object.__new__(PathFrame)
        out.closed, out.length, out.s = self.closed, self.length, self.s
        out.points = self.points @ X[:3, :3].T + X[:3, 3]
        out.normals, out.tangents, out.across = (v @ X[:3, :3].T for v in (self.normals, self.tangents, self.across))
        out._tree = cKDTree(out.points)
        return out

    def coordinates(self, points: np.ndarray, seed: Optional[np.ndarray] = None, steps: int = 2) -> tuple[np.ndarray, ...]:
        """(s, d, e) (m) of points (N, 3) and the curve vertex (N,) each is measured from: from its nearest
        vertex (or the vertex `seed` (N,) gives), `steps` steps along the tangent to the vertex at the
        projected s (the vertices are uniform in s)."""
        i = self._tree.query(points)[1] if seed is None else np.asarray(seed)
        step, last = self.s[1] - self.s[0], len(self.s) - 1
        for _ in range(steps):
            s = self.s[i] + np.einsum("ij,ij->i", points - self.points[i], self.tangents[i])
            i = np.rint(s / step).astype(np.int64)
            i = np.mod(i, last) if self.closed else np.clip(i, 0, last)
        r = points - self.points[i]
        s = self.s[i] + np.einsum("ij,ij->i", r, self.tangents[i])
        if self.closed:
            s = np.mod(s, self.length)
        return s, np.einsum("ij,ij->i", r, self.across[i]), np.einsum("ij,ij->i", r, self.normals[i]), i

    def bounds(self, margin: float) -> tuple[np.ndarray, np.ndarray]:
        return self.points.min(axis=0) - margin, self.points.max(axis=0) + margin


def bin_positions(layer_length: float, positions, bin_width: Optional[float]) -> tuple[np.ndarray, np.ndarray]:
    """Bin centres (n,) and edges (n+1,) (m) for the requested positions (default: every bin_width or 1 mm)."""
    if positions is None:
        width = bin_width or 1e-3
        n = max(1, int(round(layer_length / width)))
        edges = np.linspace(0.0, layer_length, n + 1)
        return 0.5 * (edges[1:] + edges[:-1]), edges
    s = np.asarray(positions, dtype=float)
    if s.ndim != 1 or len(s) < 1 or not np.all(np.isfinite(s)) or np.any(np.diff(s) <= 0):
        raise InvalidInput("height profile: positions must be a non-empty increasing 1-d array (m)")
    if s[0] < -1e-9 or s[-1] > layer_length + 1e-9:
        raise InvalidInput(f"height profile: positions {s[0]:.4f}..{s[-1]:.4f} m leave the layer (0..{layer_length:.4f} m)")
    mid = 0.5 * (s[1:] + s[:-1])
    half = (s[1] - s[0]) / 2 if len(s) > 1 else 0.5e-3
    last = (s[-1] - s[-2]) / 2 if len(s) > 1 else 0.5e-3
    return s, np.concatenate([[s[0] - half], mid, [s[-1] + last]])


def bin_tops(s: np.ndarray, e: np.ndarray, edges: np.ndarray, quantile: float, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Per bin [edges[k], edges[k+1]): the top of e (quantile, or max) and the count of points."""
    n = len(edges) - 1
    k = np.searchsorted(edges, s, side="right") - 1
    inside = (k >= 0) & (k < n)
    k, e = k[inside], e[inside]
    counts = np.bincount(k, minlength=n)
    tops = np.full(n, np.nan)
    if len(k) == 0:
        return tops, counts
    order = np.lexsort((e, k))
    sorted_e = e[order]
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    has = counts > 0
    if kind == "max":
        pick = start + counts - 1
    else:
        pick = start + np.floor(quantile * (counts - 1)).astype(np.int64)
    tops[has] = sorted_e[pick[has]]
    return tops, counts


def spike_mask(centres: np.ndarray, tops: np.ndarray, valid: np.ndarray, threshold: float, window: float) -> np.ndarray:
    """(n,) True for valid bins whose top departs by more than `threshold` (m) from the median of the valid
    tops within +-window / 2 (m) of its centre (itself included)."""
    out = np.zeros(len(tops), dtype=bool)
    if valid.sum() < 3:
        return out
    half = window / 2
    lo = np.searchsorted(centres, centres - half - 1e-12, side="left")
    hi = np.searchsorted(centres, centres + half + 1e-12, side="right")
    for i in np.flatnonzero(valid):
        near = tops[lo[i]:hi[i]][valid[lo[i]:hi[i]]]
        out[i] = len(near) >= 3 and abs(tops[i] - np.median(near)) > threshold
    return out


def height_profile(scan: Scan, cell: Cell, layer: Layer, weld_path_positions=None,
                   settings: ScanSettings = ScanSettings(), sensor: LaserSensor = LaserSensor(),
                   part_frame: str = "S1.tcp", expected: float = 0.0) -> HeightProfile:
    """The measured top of `layer` along its weld path from a scan of it (module docstring).

    weld_path_positions (n,) m: where to sample (arc length from arc on; each bin reaches halfway to its
    neighbours); default a bin every bin_width (1 mm). expected m: where the top should be relative to the
    planned top, along the build direction (what was measured below plus what was welded): the search window
    (search_depth) and the offset check (max_offset) are centred on it. ScanError for a scan of another layer,
    an empty or all-invalid scan, joint logs that do not cover it, or too little of the layer seen.
    """
    if scan.layer != layer.index:
        raise ScanError(f"scan of layer {scan.layer} given for layer {layer.index}")
    t0 = time.perf_counter()
    cloud = register(scan, cell, settings.latency, sensor, part_frame=part_frame, max_gap=settings.max_joint_gap)
    t1 = time.perf_counter()
    profile = profile_from_points(cloud.points, layer, weld_path_positions, settings, expected=expected)
    info = dict(profile.info, samples=cloud.n_samples, invalid_samples=cloud.n_invalid,
                dropped_profiles=int(cloud.dropped.sum()), registration_s=round(t1 - t0, 4))
    return HeightProfile(profile.layer, profile.s, profile.height, profile.target, profile.valid, profile.edge,
                         profile.top_points, profile.normals, profile.counts, info)


def profile_from_points(points: np.ndarray, layer: Layer, weld_path_positions=None,
                        settings: ScanSettings = ScanSettings(), outliers=None, expected: float = 0.0) -> HeightProfile:
    """The HeightProfile of `layer` from registered points (N, 3) m in the part frame. `outliers`
    overrides the cleaning: a function (points (M, 3)) -> kept mask (M,) applied to the cropped points;
    `expected` m: the top's expected offset from the planned top (height_profile)."""
    expected = float(expected)
    if not math.isfinite(expected):
        raise InvalidInput(f"scan of layer {layer.index}: expected offset {expected} m is not finite")
    t0 = time.perf_counter()
    where = f"scan of layer {layer.index}"
    curve = PathFrame(layer, settings.path_spacing)
    info: dict = {"points": len(points)}
    plane = _plate(points, curve, settings) if settings.level_plate else None
    # crop to a box around the layer, then to the path window: first one point per seed voxel, then the
    # points of the voxels whose point is near the window
    reach = np.hypot(settings.search_depth + abs(expected), settings.cross_window) + (0.0 if layer.closed else settings.edge_length)
    lo, hi = curve.bounds(reach)
    box = (points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0]) & (points[:, 1] >= lo[1]) & (points[:, 1] <= hi[1])
    box &= (points[:, 2] >= lo[2]) & (points[:, 2] <= hi[2])
    near = points[box]
    info["plate_levelled"] = plane is not None
    measure = curve  # the curve where the levelled plate puts it: no point is moved
    if plane is not None:
        info["plate_tilt_deg"] = round(float(np.degrees(plane.tilt)), 4)
        info["plate_offset_mm"] = round(plane.offset / MM, 4)
        measure = curve.moved(np.linalg.inv(plane.levelling()))
    seeds, voxel_of = _seed_voxels(near, SEED_VOXEL)
    s, d, e, vertex = measure.coordinates(near[seeds])
    close = _in_window(s, d, e - expected, curve, settings, SEED_VOXEL * np.sqrt(3.0))
    candidates = close[voxel_of]
    near = near[candidates]
    s, d, e, _ = measure.coordinates(near, vertex[voxel_of[candidates]], steps=1)
    window = _in_window(s, d, e - expected, curve, settings, 0.0)
    s, e, near = s[window], e[window], near[window]
    info["points_near_layer"] = len(near)
    if len(near) == 0:
        raise ScanError(f"{where}: no point within {settings.search_depth / MM:g} mm of the layer's expected top "
                        f"({expected / MM:+.2f} mm from its planned top; the scan does not see this layer)")
    t1 = time.perf_counter()
    if outliers is not None:
        keep = outliers(near)
    elif settings.cleaning is not None:
        keep = inliers(near, settings.cleaning)
    else:
        keep = np.ones(len(near), dtype=bool)
    info["outliers_removed"] = int((~keep).sum())
    t2 = time.perf_counter()
    centres, edges = bin_positions(curve.length, weld_path_positions, settings.bin_width)
    tops, counts = bin_tops(s[keep], e[keep], edges, settings.top_quantile, settings.top)
    valid = (counts >= settings.min_bin_points) & np.isfinite(tops)
    if settings.spike is not None:
        spikes = spike_mask(centres, tops, valid, settings.spike, settings.spike_window)
        valid &= ~spikes
        info["spikes"] = int(spikes.sum())
    coverage = valid.mean()
    if coverage < settings.min_coverage:
        raise ScanError(f"{where}: only {valid.sum()} of {len(valid)} bins along the path have a measured top "
                        f"({100 * coverage:.0f} % < {100 * settings.min_coverage:.0f} %)")
    deviation = fill_invalid(tops, valid, centres, layer.closed, curve.length)
    if settings.smoothing > 0 and len(centres) > 1:
        sigma = settings.smoothing / np.median(np.diff(centres))
        mode = "wrap" if layer.closed else "nearest"
        weights = gaussian_filter1d(valid.astype(float), sigma, mode=mode)
        smoothed = gaussian_filter1d(np.where(valid, deviation, 0.0), sigma, mode=mode)
        deviation = np.where(weights > 1e-6, smoothed / np.maximum(weights, 1e-12), deviation)
    median = float(np.median(deviation[valid]))
    if abs(median - expected) > settings.max_offset:
        raise ScanError(f"{where}: the measured top is {median / MM:+.2f} mm from the layer's planned top, "
                        f"{(median - expected) / MM:+.2f} mm from where it was expected (limit "
                        f"{settings.max_offset / MM:g} mm): is this a scan of another layer?")
    points_c, normals = curve.at(centres)
    info.update(bins=len(centres), valid_bins=int(valid.sum()), processing_s=round(time.perf_counter() - t0, 4),
                cleaning_s=round(t2 - t1, 4))
    return HeightProfile(layer.index, centres, points_c[:, 2] + deviation, points_c[:, 2], valid,
                         edge_mask(centres, curve.length, settings.edge_length),
                         points_c + deviation[:, None] * normals, normals, counts, info)


SEED_VOXEL = 1e-3  # m: one KD-tree query per cell of this grid


def _seed_voxels(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """One point (its index) per occupied voxel, and the voxel (N,) of every point (a dense grid when it is
    small enough, so no sort)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    size = int(np.prod(span))
    if size > 4 * len(points) + 1_000_000:
        _, first, voxel_of = np.unique(flat, return_index=True, return_inverse=True)
        return first, voxel_of
    member = np.full(size, -1, dtype=np.int64)
    member[flat] = np.arange(len(flat))  # any point of a voxel represents it
    occupied = np.flatnonzero(member >= 0)
    number = np.empty(size, dtype=np.int64)
    number[occupied] = np.arange(len(occupied))
    return member[occupied], number[flat]


def _in_window(s, d, e, curve: PathFrame, settings: ScanSettings, slack: float) -> np.ndarray:
    ok = (np.abs(d) <= settings.cross_window + slack) & (np.abs(e) <= settings.search_depth + slack)
    if not curve.closed:
        ok &= (s >= -settings.edge_length - slack) & (s <= curve.length + settings.edge_length + slack)
    return ok


def _plate(points: np.ndarray, curve: PathFrame, settings: ScanSettings) -> Optional[Plane]:
    """The plate plane from points near z = 0 and away from the layer (None if the plate is out of view)."""
    band = np.abs(points[:, 2]) <= settings.plate_band
    if band.sum() < 300:
        return None
    candidates = points[band]
    if len(candidates) > 20000:
        candidates = candidates[np.random.default_rng(0).choice(len(candidates), 20000, replace=False)]
    flat = np.column_stack([curve.points[:, :2], np.zeros(len(curve.points))])
    distance, _ = cKDTree(flat).query(np.column_stack([candidates[:, :2], np.zeros(len(candidates))]))
    plane = fit_plate(candidates[distance > settings.plate_clearance], settings.plate_threshold)
    if plane is None or plane.tilt > np.radians(5.0) or abs(plane.offset) > settings.plate_band:
        return None
    return plane
