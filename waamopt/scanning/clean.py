"""Outlier removal and plate levelling of registered points (open3d), and the published cleaning chain.

Our chain works on the points near the layer's top only (the caller crops them): voxel grid (numpy), then
open3d's statistical outlier removal and DBSCAN on the voxel centroids, and the verdict of each voxel is
handed back to its points. The published chain (voxel 0.1 mm, statistical 40 / 1.5, DBSCAN eps 1 mm on the
whole cloud) is here for the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..deps import open3d


@dataclass(frozen=True)
class CleaningSettings:
    """voxel (m): grid of the downsampled cloud; neighbours / std_ratio: statistical outlier removal;
    cluster_eps (m) / cluster_min_points: DBSCAN on the voxel centroids; clusters with fewer voxels than
    min_cluster_fraction of the largest are outliers (spatter)."""

    voxel: float = 0.25e-3
    neighbours: int = 20
    std_ratio: float = 2.5
    cluster_eps: float = 0.75e-3
    cluster_min_points: int = 4
    min_cluster_fraction: float = 0.1


def _cloud(points: np.ndarray):
    o3d = open3d()
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=float)))


def voxel_groups(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel of each point (N,) and the centroids (M, 3) of the occupied voxels (m)."""
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inverse = np.unique(flat, return_inverse=True)
    counts = np.bincount(inverse)
    centroids = np.column_stack([np.bincount(inverse, weights=points[:, k]) for k in range(3)]) / counts[:, None]
    return inverse, centroids


def statistical_inliers(points: np.ndarray, neighbours: int, std_ratio: float) -> np.ndarray:
    """(N,) True for points open3d's statistical outlier removal keeps."""
    keep = np.zeros(len(points), dtype=bool)
    if len(points) > neighbours:
        _, index = _cloud(points).remove_statistical_outlier(nb_neighbors=neighbours, std_ratio=std_ratio)
        keep[np.asarray(index, dtype=np.int64)] = True
    else:
        keep[:] = True
    return keep


def cluster_labels(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """DBSCAN labels (N,) (-1 for noise) from open3d."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.asarray(_cloud(points).cluster_dbscan(eps=eps, min_points=min_points), dtype=np.int64)


def inliers(points: np.ndarray, settings: CleaningSettings = CleaningSettings()) -> np.ndarray:
    """Our chain: (N,) True for the points kept (see the module docstring)."""
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    voxel_of, centroids = voxel_groups(points, settings.voxel)
    keep = statistical_inliers(centroids, settings.neighbours, settings.std_ratio)
    labels = np.full(len(centroids), -1, dtype=np.int64)
    labels[keep] = cluster_labels(centroids[keep], settings.cluster_eps, settings.cluster_min_points)
    sizes = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.zeros(0, dtype=np.int64)
    if len(sizes):
        big = sizes >= settings.min_cluster_fraction * sizes.max()
        keep &= (labels >= 0) & big[np.maximum(labels, 0)]
    else:
        keep[:] = False
    return keep[voxel_of]


@dataclass(frozen=True)
class Plane:
    """A plane n . p + offset = 0 (unit n pointing +z), fitted to `inliers` points."""

    normal: np.ndarray
    offset: float
    inliers: int

    @property
    def tilt(self) -> float:
        """Angle (rad) between the plane's normal and +z."""
        return float(np.arccos(np.clip(self.normal[2], -1.0, 1.0)))

    def levelling(self) -> np.ndarray:
        """4x4 rigid transform mapping the plane onto z = 0 (the smallest rotation, about the plane's point
        nearest the origin)."""
        n = self.normal
        axis = np.cross(n, (0.0, 0.0, 1.0))
        sin, cos = np.linalg.norm(axis), n[2]
        R = np.eye(3)
        if sin > 1e-12:
            k = axis / sin
            K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            R = np.eye(3) + sin * K + (1 - cos) * K @ K
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = -R @ (-self.offset * n)  # the foot of the origin on the plane goes to the origin
        return X


def fit_plate(points: np.ndarray, threshold: float = 0.75e-3, min_points: int = 300, max_points: int = 20000,
              seed: int = 0) -> Optional[Plane]:
    """RANSAC plane (open3d segment_plane, `threshold` m) through plate points, or None if fewer than
    min_points are given or fewer than half of them fit."""
    if len(points) < min_points:
        return None
    if len(points) > max_points:
        points = points[np.random.default_rng(seed).choice(len(points), max_points, replace=False)]
    o3d = open3d()
    o3d.utility.random.seed(seed)
    (a, b, c, d), index = _cloud(points).segment_plane(distance_threshold=threshold, ransac_n=3, num_iterations=200)
    if len(index) < 0.5 * len(points):
        return None
    # open3d's RANSAC runs threaded and is not repeatable to the last digit: refine by least squares on the
    # inliers until the inlier set settles, which makes the plane a function of the points alone
    n, d = np.array([a, b, c], dtype=float), float(d)
    for _ in range(5):
        scale = np.linalg.norm(n)
        inliers = np.abs(points @ (n / scale) + d / scale) <= threshold
        centre = points[inliers].mean(axis=0)
        n_new = np.linalg.svd(points[inliers] - centre, full_matrices=False)[2][-1]
        d_new = -float(n_new @ centre)
        settled = np.array_equal(inliers, np.abs(points @ n_new + d_new) <= threshold)
        n, d = n_new, d_new
        if settled:
            break
    sign = 1.0 if n[2] >= 0 else -1.0
    count = int(np.count_nonzero(np.abs(points @ n + d) <= threshold))
    return Plane(sign * n, sign * d, count)


# ----------------------------------------------------------------------------------------------------------
# the published chain (benchmark reference)


@dataclass(frozen=True)
class PublishedSettings:
    """The published cleaning parameters: voxel 0.1 mm, statistical (40 neighbours, std ratio 1.5),
    DBSCAN eps 1 mm with min points 100 (their range: 100-300)."""

    voxel: float = 0.1e-3
    neighbours: int = 40
    std_ratio: float = 1.5
    cluster_eps: float = 1.0e-3
    cluster_min_points: int = 100


def published_chain(points: np.ndarray, settings: PublishedSettings = PublishedSettings()) -> np.ndarray:
    """The published chain on the whole cloud: the cleaned, downsampled points (M, 3)."""
    cloud = _cloud(points).voxel_down_sample(settings.voxel)
    cloud, _ = cloud.remove_statistical_outlier(nb_neighbors=settings.neighbours, std_ratio=settings.std_ratio)
    down = np.asarray(cloud.points)
    labels = cluster_labels(down, settings.cluster_eps, settings.cluster_min_points)
    return down[labels >= 0]
