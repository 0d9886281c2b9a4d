"""Layer surfaces as planes z = z0 + gx x + gy y, and the cross-section of a mesh by one of them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..errors import InvalidInput
from ..units import MM


@dataclass(frozen=True)
class HeightPlane:
    """The plane z = z0 + gx x + gy y (m; gx, gy: slopes), seen as a height field over the xy plane."""

    z0: float
    gx: float = 0.0
    gy: float = 0.0

    @property
    def normal(self) -> np.ndarray:
        """Unit normal on the +z side."""
        n = np.array([-self.gx, -self.gy, 1.0])
        return n / np.linalg.norm(n)

    @property
    def origin(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.z0])

    def height(self, xy) -> np.ndarray:
        """z (m) of the plane above the points xy (..., >= 2)."""
        xy = np.asarray(xy, dtype=float)
        return self.z0 + self.gx * xy[..., 0] + self.gy * xy[..., 1]

    def onto(self, points) -> np.ndarray:
        """The points moved along z onto the plane."""
        out = np.array(points, dtype=float)
        out[:, 2] = self.height(out)
        return out

    def distance_along(self, points, directions) -> np.ndarray:
        """s (m) such that points - s * directions lies on the plane (rays backwards along unit directions)."""
        p, d = np.asarray(points, dtype=float), np.asarray(directions, dtype=float)
        return (p[:, 2] - self.height(p)) / (d[:, 2] - self.gx * d[:, 0] - self.gy * d[:, 1])

    def blend(self, other: "HeightPlane", t: float) -> "HeightPlane":
        """(1 - t) self + t other: for planes that share a line, a plane of the fan about that hinge."""
        return HeightPlane(*((1 - t) * np.array([self.z0, self.gx, self.gy]) + t * np.array([other.z0, other.gx, other.gy])))

    def describe(self) -> str:
        text = f"z = {self.z0 / MM:.3f} mm"
        if self.gx or self.gy:
            text += f" {self.gx:+.4f} x {self.gy:+.4f} y"
        return text


def section_regions(mesh: trimesh.Trimesh, plane: HeightPlane, min_area: float) -> tuple[list, np.ndarray]:
    """Cross-section of the mesh by the plane: (shapely polygons in plane coordinates, to_3D 4x4).

    Plane coordinates: x along the plane's steepest-free direction of world x, z = 0 on the plane. Regions
    smaller than min_area (m^2, slivers of a grazing cut) are dropped; [] if the plane misses the part.
    """
    n = plane.normal
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    to_3D = np.eye(4)
    to_3D[:3, :3] = np.column_stack([e1, np.cross(n, e1), n])
    to_3D[:3, 3] = plane.origin
    path = mesh.section(plane_origin=plane.origin, plane_normal=n)
    if path is None:
        return [], to_3D
    try:
        flat, to_3D = path.to_2D(to_2D=np.linalg.inv(to_3D))
    except ValueError as exc:  # not flat: cannot happen for a plane section unless the mesh is broken
        raise InvalidInput(f"section at {plane.describe()}: {exc}") from None
    polygons = []
    for polygon in flat.polygons_full:
        if polygon is None:
            continue
        fixed = polygon if polygon.is_valid else polygon.buffer(0)
        polygons += [p for p in getattr(fixed, "geoms", [fixed]) if p.area >= min_area]
    return polygons, to_3D
