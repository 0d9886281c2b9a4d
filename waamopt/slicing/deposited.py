"""The part as deposited so far, as collision boxes: Layers -> PartGeometry."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..cell.collision import PartGeometry
from .layer import Layer


def deposited_geometry(layers: Sequence[Layer], bead_width: float, frame: str = "S1.tcp",
                       max_turn_deg: float = 8.0, max_box_length: float = 0.1) -> PartGeometry:
    """One box per straight stretch of each deposited layer: along the curve, bead_width (m) wide, the
    layer's thickness tall, its top on the layer points. Consecutive segments whose direction turns less
    than max_turn_deg are merged (a straight wall layer is one box)."""
    centers, sizes, rotations = [], [], []
    cos_turn = np.cos(np.radians(max_turn_deg))
    for layer in layers:
        pts = np.vstack([layer.points, layer.points[:1]]) if layer.closed else np.asarray(layer.points)
        normals = np.vstack([layer.normals, layer.normals[:1]]) if layer.closed else np.asarray(layer.normals)
        thick = np.append(layer.thickness, layer.thickness[0]) if layer.closed else np.asarray(layer.thickness)
        d = np.diff(pts, axis=0)
        lengths = np.linalg.norm(d, axis=1)
        keep = lengths > 1e-9
        start = 0
        idx = np.flatnonzero(keep)
        while start < len(idx):
            end = start
            u0 = d[idx[start]] / lengths[idx[start]]
            run_length = lengths[idx[start]]
            while end + 1 < len(idx):
                u = d[idx[end + 1]] / lengths[idx[end + 1]]
                if u @ u0 < cos_turn or run_length + lengths[idx[end + 1]] > max_box_length:
                    break
                end += 1
                run_length += lengths[idx[end]]
            a, b = pts[idx[start]], pts[idx[end] + 1]
            x = (b - a) / np.linalg.norm(b - a)
            n = normals[idx[start] : idx[end] + 2].mean(axis=0)
            z = n - (n @ x) * x
            z /= np.linalg.norm(z)
            y = np.cross(z, x)
            h = float(thick[idx[start] : idx[end] + 2].mean())
            centers.append((a + b) / 2 - z * h / 2)
            sizes.append([np.linalg.norm(b - a), bead_width, h])
            rotations.append(np.column_stack([x, y, z]))
            start = end + 1
    if not centers:
        return PartGeometry(frame, np.zeros((0, 3)), np.zeros((0, 3)))
    return PartGeometry(frame, np.array(centers), np.array(sizes), np.array(rotations))
