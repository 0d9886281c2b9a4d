"""The part as deposited so far, as collision boxes: Layers -> PartGeometry."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..cell.collision import PartGeometry
from .layer import Layer


def deposited_geometry(layers: Sequence[Layer], bead_width: float, frame: str = "S1.tcp",
                       max_turn_deg: float = 8.0, max_box_length: float = 0.1,
                       stack_tolerance: float = 0.2e-3) -> PartGeometry:
    """One box per straight stretch of each deposited layer: along the curve, bead_width (m) wide, the
    layer's thickness tall, its top on the layer points. Consecutive segments whose direction turns less
    than max_turn_deg are merged (a straight wall layer is one box). Boxes stacked on one another with the
    same orientation and footprint (within stack_tolerance, m; 0: never) become one box that bounds them
    (a planar wall is one box): fewer shapes for every collision query, never less volume."""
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
    if stack_tolerance > 0:
        centers, sizes, rotations = _stacked(centers, sizes, rotations, stack_tolerance)
    return PartGeometry(frame, np.array(centers), np.array(sizes), np.array(rotations))


_SAME_BOX = (np.eye(3), np.diag([-1.0, -1.0, 1.0]))


def _stacked(centers, sizes, rotations, tolerance: float):
    """Boxes (in deposition order) merged where one sits on another: same orientation (axes within
    tolerance / box size, up to a half turn about z), the same footprint and its bottom on the other's top
    (within tolerance, m). The merged box is the bounding box of both in the lower one's frame, so it
    contains them. The latest matching column takes the box."""
    n = len(centers)
    C, S, R = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3, 3))
    m = 0  # columns so far
    unit = np.array(np.meshgrid(*[[-0.5, 0.5]] * 3)).reshape(3, -1).T  # corners of the unit box
    for c, size, rot in zip(centers, sizes, rotations):
        c, size, rot = np.asarray(c, float), np.asarray(size, float), np.asarray(rot, float)
        relative = np.einsum("kji,jl->kil", R[:m], rot)  # each column's frame to the box's
        turn = np.minimum(*(np.abs(relative - same).max(axis=(1, 2)) for same in _SAME_BOX)) * float(size.max())
        local = np.einsum("kji,kj->ki", R[:m], c - C[:m])  # the box's centre in each column's frame
        match = ((turn <= tolerance) & (np.abs(local[:, :2]).max(axis=1) <= tolerance)
                 & (np.abs(size[:2] - S[:m, :2]).max(axis=1) <= tolerance)
                 & (np.abs(local[:, 2] - size[2] / 2 - S[:m, 2] / 2) <= tolerance))
        hits = np.flatnonzero(match)
        if not len(hits):
            C[m], S[m], R[m] = c, size, rot
            m += 1
            continue
        k = int(hits[-1])
        inside = ((unit * size) @ rot.T + c - C[k]) @ R[k]
        lo = np.minimum(inside.min(axis=0), -S[k] / 2)
        hi = np.maximum(inside.max(axis=0), S[k] / 2)
        C[k], S[k] = C[k] + R[k] @ ((lo + hi) / 2), hi - lo
    return list(C[:m]), list(S[:m]), list(R[:m])
