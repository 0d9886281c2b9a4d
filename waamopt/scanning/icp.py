"""The final part's point cloud against its CAD model: point-to-plane ICP (open3d), then the distance of
every aligned point to the mesh surface (mean and max), as the paper reports it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..deps import open3d
from ..errors import ScanError
from ..units import MM


@dataclass(frozen=True, eq=False)
class CadDistance:
    """transform (4x4, m): applied to the cloud to align it with the mesh; mean / max (m): distance of the
    aligned points to the mesh surface; fitness / inlier_rmse: open3d's ICP figures; points: cloud size."""

    transform: np.ndarray
    mean: float
    max: float
    fitness: float
    inlier_rmse: float
    points: int

    def as_mm(self) -> dict:
        return {"mean_mm": round(self.mean / MM, 4), "max_mm": round(self.max / MM, 4),
                "fitness": round(self.fitness, 4), "points": self.points}


def distance_to_cad(points: np.ndarray, mesh, init: Optional[np.ndarray] = None,
                    max_correspondence: tuple[float, ...] = (5e-3, 2e-3, 1e-3), target_points: int = 100_000,
                    iterations: int = 50, seed: int = 0) -> CadDistance:
    """Align a part's cloud (N, 3) m to its CAD `mesh` (trimesh.Trimesh, m, same frame roughly) by
    point-to-plane ICP against points sampled on the mesh (coarse to fine correspondence distances), and
    measure the aligned cloud's distance to the mesh surface."""
    o3d = open3d()
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 10 or not np.all(np.isfinite(points)):
        raise ScanError(f"distance to CAD: need a finite (N >= 10, 3) point cloud, got shape {points.shape}")
    tri = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, dtype=float)),
                                    o3d.utility.Vector3iVector(np.asarray(mesh.faces, dtype=np.int32)))
    tri.compute_triangle_normals()
    o3d.utility.random.seed(seed)
    target = tri.sample_points_uniformly(number_of_points=target_points, use_triangle_normal=True)
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    reg = o3d.pipelines.registration
    X = np.eye(4) if init is None else np.asarray(init, dtype=float)
    result = None
    for distance in max_correspondence:
        result = reg.registration_icp(source, target, distance, X, reg.TransformationEstimationPointToPlane(),
                                      reg.ICPConvergenceCriteria(max_iteration=iterations))
        X = np.asarray(result.transformation)
    aligned = points @ X[:3, :3].T + X[:3, 3]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(tri))
    d = scene.compute_distance(o3d.core.Tensor(aligned.astype(np.float32))).numpy().astype(float)
    return CadDistance(X.copy(), float(d.mean()), float(d.max()), float(result.fitness), float(result.inlier_rmse),
                       len(points))
