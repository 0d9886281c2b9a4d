"""The part as deposited so far, as collision shapes: Layers -> boxes per layer (`layer_boxes`) ->
PartGeometry (`deposited_geometry`: every box; `banded_geometry`: few convex hulls, what the planner checks)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import math

import numpy as np
from scipy.spatial import ConvexHull

from ..cell.collision import PartGeometry
from ..errors import InvalidInput
from ..units import frozen_array
from .layer import Layer


@dataclass(frozen=True, eq=False)
class LayerBoxes:
    """The bead of one deposited layer as boxes (one per straight stretch), in the layers' frame: centres,
    sizes (m, along the curve x bead width x thickness) and orientations (n, 3, 3)."""

    layer: int
    centers: np.ndarray  # (n, 3)
    sizes: np.ndarray  # (n, 3)
    rotations: np.ndarray  # (n, 3, 3)
    region: int = 0  # the region of the part the layer belongs to (banded separately)

    def __post_init__(self):
        for name, shape in (("centers", (-1, 3)), ("sizes", (-1, 3)), ("rotations", (-1, 3, 3))):
            object.__setattr__(self, name, frozen_array(np.reshape(getattr(self, name), shape)))
        if not len(self.centers) == len(self.sizes) == len(self.rotations):
            raise InvalidInput(f"layer {self.layer} boxes: {len(self.centers)} centres, {len(self.sizes)} sizes, "
                               f"{len(self.rotations)} rotations")

    def corners(self) -> np.ndarray:
        """(n, 8, 3) corners of every box."""
        return self.centers[:, None, :] + np.einsum("kij,klj->kli", self.rotations, _UNIT * self.sizes[:, None, :])


def layer_boxes(layer: Layer, bead_width: float, max_turn_deg: float = 8.0, max_box_length: float = 0.1) -> LayerBoxes:
    """One box per straight stretch of a deposited layer: along the curve, bead_width (m) wide, the
    layer's thickness tall, its top on the layer points. Consecutive segments whose direction turns less
    than max_turn_deg are merged (a straight wall layer is one box), up to max_box_length (m)."""
    centers, sizes, rotations = [], [], []
    cos_turn = np.cos(np.radians(max_turn_deg))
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
    return LayerBoxes(layer.index, centers, sizes, rotations, layer.region)


def deposited_geometry(layers: Sequence[Layer], bead_width: float, frame: str = "S1.tcp",
                       max_turn_deg: float = 8.0, max_box_length: float = 0.1,
                       stack_tolerance: float = 0.2e-3) -> PartGeometry:
    """One box per straight stretch of each deposited layer (`layer_boxes`). Boxes stacked on one another
    with the same orientation and footprint (within stack_tolerance, m; 0: never) become one box that bounds
    them (a planar wall is one box): fewer shapes for every collision query, never less volume. What the
    plots and the view draw; the planner's obstacle is `banded_geometry` (far fewer shapes)."""
    boxes = [layer_boxes(layer, bead_width, max_turn_deg, max_box_length) for layer in layers]
    centers = [c for b in boxes for c in b.centers]
    sizes = [s for b in boxes for s in b.sizes]
    rotations = [r for b in boxes for r in b.rotations]
    if not centers:
        return PartGeometry(frame, np.zeros((0, 3)), np.zeros((0, 3)))
    if stack_tolerance > 0:
        centers, sizes, rotations, _ = _stacked(centers, sizes, rotations, stack_tolerance)
    return PartGeometry(frame, np.array(centers), np.array(sizes), np.array(rotations))


@dataclass(frozen=True)
class Banding:
    """How `banded_geometry` groups the part's boxes into few convex shapes.

    Layers are grouped from the top down: the top `tight_layers` layers each alone, then bands of
    `band_layers` layers, each next band twice as tall as the one above (a part of n layers has O(log n)
    groups). A group is cut into sectors about its centre (the mean of its box centres in the frame's xy
    plane), as many as make a sector's arc at the farthest box at most `tight_length` (m; tight layers) or
    `band_length` (bands) long; each sector's boxes become their convex hull (a single box stays a box).
    A hull fills the concave side of a curved bead up to the arc's sagitta: 40 mm of a 35 mm radius, ~6 mm
    inwards; it never grows on the convex side."""

    tight_layers: int = 1
    tight_length: float = 0.04
    band_layers: int = 4
    band_length: float = 0.06

    def __post_init__(self):
        if self.tight_layers < 1 or self.band_layers < 1 or not (self.tight_length > 0 and self.band_length > 0):
            raise InvalidInput(f"banding: need tight_layers, band_layers >= 1 and positive lengths, got {self}")

    def groups(self, n: int) -> list[tuple[int, int, float]]:
        """(first position, last position + 1, sector arc length) of each group of n layers (positions in
        deposition order), from the top down."""
        out = [(k, k + 1, self.tight_length) for k in range(n - 1, max(n - self.tight_layers, 0) - 1, -1)]
        top, size = n - self.tight_layers, self.band_layers
        while top > 0:
            out.append((max(top - size, 0), top, self.band_length))
            top, size = top - size, 2 * size
        return out


def sectors(xy: np.ndarray, arc_length: float) -> tuple[np.ndarray, int]:
    """Sector index of each point (n, 2) about their mean, and the number of sectors: as many as make the
    arc of a sector at the farthest point at most arc_length (m) long (1 if the points are that close)."""
    d = xy - xy.mean(axis=0)
    radius = float(np.linalg.norm(d, axis=1).max(initial=0.0))
    n = max(1, math.ceil(2 * math.pi * radius / arc_length))
    angle = np.arctan2(d[:, 1], d[:, 0])  # [-pi, pi]
    return np.minimum((angle + math.pi) / (2 * math.pi) * n, n - 1).astype(int), n


def banded_geometry(boxes: Sequence[LayerBoxes], frame: str = "S1.tcp", banding: Banding = Banding(),
                    stack_tolerance: float = 0.2e-3) -> PartGeometry:
    """The part as deposited as few convex shapes for collision checking. In each layer group of `banding`,
    boxes stacked with the same orientation and footprint become their bounding box (as in
    `deposited_geometry`), and the boxes of each sector (`Banding`) become their convex hull (a sector
    holding a single box keeps it); boxes of different groups that stack are merged again (a planar wall
    stays one box). Every bead box lies inside one shape: never less volume. Labels name the layers and the
    sector: `layer12.sector3of7` (a tight layer), `layers0-7.sector0of4` (a band), `layers0-21.stack0`.
    A part of several regions is banded region by region (labels `region1.layer12.sector3of7`), so no shape
    spans the gap between two regions and each region's own top layers stay tight."""
    regions = sorted({b.region for b in boxes})
    if len(regions) > 1:
        parts = [banded_geometry([b for b in boxes if b.region == r], frame, banding, stack_tolerance) for r in regions]
        return PartGeometry(frame, np.concatenate([p.centers for p in parts]), np.concatenate([p.sizes for p in parts]),
                            np.concatenate([p.rotations for p in parts]), tuple(h for p in parts for h in p.hulls),
                            tuple([f"region{r}.{label}" for r, p in zip(regions, parts) for label in p.labels[:len(p.centers)]]
                                  + [f"region{r}.{label}" for r, p in zip(regions, parts) for label in p.labels[len(p.centers):]]))
    found_boxes, found_hulls = [], []  # (centre, size, rotation, first layer, last layer, label) / (vertices, label)
    for first, stop, arc in reversed(banding.groups(len(boxes))):  # bottom up: the order stacking expects
        group = [b for b in boxes[first:stop] if len(b.centers)]
        if not group:
            continue
        layer_of = np.concatenate([np.full(len(b.centers), b.layer) for b in group])
        c, s, r, members = _stacked_layers(group, stack_tolerance)
        which, n_sectors = sectors(c[:, :2], arc)
        for j in np.unique(which):
            in_sector = np.flatnonzero(which == j)
            layers = layer_of[np.concatenate([members[k] for k in in_sector])]
            a, z = int(layers.min()), int(layers.max())
            label = f"{f'layer{a}' if a == z else f'layers{a}-{z}'}.sector{j}of{n_sectors}"
            if len(in_sector) == 1:
                k = in_sector[0]
                found_boxes.append((c[k], s[k], r[k], a, z, label))
                continue
            points = LayerBoxes(0, c[in_sector], s[in_sector], r[in_sector]).corners().reshape(-1, 3)
            found_hulls.append((points[ConvexHull(points).vertices], label))
    centers, sizes, rotations, labels = [], [], [], []
    if found_boxes:  # boxes of neighbouring groups that stack (a wall's bands) become one
        c, s, r, a, z, label = zip(*found_boxes)
        for column in zip(*_stacked(c, s, r, stack_tolerance)):
            held = column[3]
            centers.append(column[0]), sizes.append(column[1]), rotations.append(column[2])
            first, last = min(a[k] for k in held), max(z[k] for k in held)
            labels.append(label[held[0]] if len(held) == 1 else f"layers{first}-{last}.stack{len(labels)}")
    return PartGeometry(frame, np.reshape(centers, (-1, 3)), np.reshape(sizes, (-1, 3)),
                        np.reshape(rotations, (-1, 3, 3)), tuple(h for h, _ in found_hulls),
                        tuple(labels + [label for _, label in found_hulls]))


class Deposits:
    """The part as deposited after some layers, as the planner's collision checks see it: the
    `banded_geometry` of every layer's bead boxes (`layer_boxes`, made once per layer), in `frame`. Shared
    by the planner and the job replay (`export/replay.py`), so both check against the same obstacle."""

    def __init__(self, bead_width: float, frame: str = "S1.tcp"):
        self.bead_width, self.frame = float(bead_width), frame
        self._boxes: dict[int, LayerBoxes] = {}

    def after(self, layers: Sequence[Layer]) -> PartGeometry:
        """The part once `layers` (in deposition order) are deposited."""
        for layer in layers:
            if layer.index not in self._boxes:
                self._boxes[layer.index] = layer_boxes(layer, self.bead_width)
        return banded_geometry([self._boxes[layer.index] for layer in layers], frame=self.frame)


_UNIT = np.array(np.meshgrid(*[[-0.5, 0.5]] * 3)).reshape(3, -1).T  # corners of the unit box


_SAME_BOX = (np.eye(3), np.diag([-1.0, -1.0, 1.0]))


def _stacked(centers, sizes, rotations, tolerance: float):
    """Boxes (in deposition order) merged where one sits on another: same orientation (axes within
    tolerance / box size, up to a half turn about z), the same footprint and its bottom on the other's top
    (within tolerance, m). The merged box is the bounding box of both in the lower one's frame, so it
    contains them. The latest matching column takes the box. Returns the columns' centres, sizes, rotations
    and the input indices each column holds."""
    n = len(centers)
    C, S, R = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3, 3))
    m = 0  # columns so far
    members: list[list[int]] = []
    for i, (c, size, rot) in enumerate(zip(centers, sizes, rotations)):
        c, size, rot = np.asarray(c, float), np.asarray(size, float), np.asarray(rot, float)
        # only a column whose top face is centred under this box's bottom can take it: centres this close
        near = np.flatnonzero(np.linalg.norm(C[:m] - c, axis=1) <= (S[:m, 2] + size[2]) / 2 + 2 * tolerance)
        relative = np.einsum("kji,jl->kil", R[near], rot)  # each column's frame to the box's
        turn = np.minimum(*(np.abs(relative - same).max(axis=(1, 2)) for same in _SAME_BOX)) * float(size.max())
        local = np.einsum("kji,kj->ki", R[near], c - C[near])  # the box's centre in each column's frame
        match = ((turn <= tolerance) & (np.abs(local[:, :2]).max(axis=1) <= tolerance)
                 & (np.abs(size[:2] - S[near, :2]).max(axis=1) <= tolerance)
                 & (np.abs(local[:, 2] - size[2] / 2 - S[near, 2] / 2) <= tolerance))
        hits = near[match]
        if not len(hits):
            C[m], S[m], R[m] = c, size, rot
            members.append([i])
            m += 1
            continue
        k = int(hits[-1])
        members[k].append(i)
        inside = ((_UNIT * size) @ rot.T + c - C[k]) @ R[k]
        lo = np.minimum(inside.min(axis=0), -S[k] / 2)
        hi = np.maximum(inside.max(axis=0), S[k] / 2)
        C[k], S[k] = C[k] + R[k] @ ((lo + hi) / 2), hi - lo
    return list(C[:m]), list(S[:m]), list(R[:m]), members


def _stacked_layers(group: Sequence[LayerBoxes], tolerance: float):
    """`_stacked` on whole layers at once (vectorised): a box of a layer can only sit on a column topped by a
    box of the layer before; each column takes at most one box of each layer (the first that fits).
    Returns the columns' centres, sizes, rotations (arrays) and the indices (into the group's boxes in order)
    each column holds."""
    C, S, R = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3))
    members: list[list[int]] = []
    active = np.zeros(0, dtype=int)  # columns topped by the previous layer
    offset = 0
    for boxes in group:
        c, size, rot = boxes.centers, boxes.sizes, boxes.rotations
        n = len(c)
        taker = np.full(n, -1)
        if len(active) and n and tolerance > 0:
            Ca, Sa, Ra = C[active], S[active], R[active]
            relative = np.einsum("kji,njl->nkil", Ra, rot)  # (box, column, 3, 3): column frame to box frame
            turn = np.minimum(*(np.abs(relative - same).max(axis=(2, 3)) for same in _SAME_BOX)) * size.max(axis=1)[:, None]
            local = np.einsum("kji,nkj->nki", Ra, c[:, None, :] - Ca[None])  # box centre in each column's frame
            match = ((turn <= tolerance) & (np.abs(local[..., :2]).max(axis=2) <= tolerance)
                     & (np.abs(size[:, None, :2] - Sa[None, :, :2]).max(axis=2) <= tolerance)
                     & (np.abs(local[..., 2] - size[:, None, 2] / 2 - Sa[None, :, 2] / 2) <= tolerance))
            free = np.ones(len(active), dtype=bool)
            for i in np.flatnonzero(match.any(axis=1)):
                hits = np.flatnonzero(match[i] & free)
                if len(hits):
                    free[hits[-1]] = False
                    taker[i] = active[hits[-1]]
        stacked = np.flatnonzero(taker >= 0)
        if len(stacked):  # each column grows to the bounding box of itself and its new box, in its own frame
            k = taker[stacked]
            inside = np.einsum("nij,nlj->nli", rot[stacked], _UNIT * size[stacked, None, :]) + (c[stacked] - C[k])[:, None, :]
            inside = np.einsum("nli,nij->nlj", inside, R[k])
            lo = np.minimum(inside.min(axis=1), -S[k] / 2)
            hi = np.maximum(inside.max(axis=1), S[k] / 2)
            C[k] = C[k] + np.einsum("nij,nj->ni", R[k], (lo + hi) / 2)
            S[k] = hi - lo
            for i, col in zip(stacked, k):
                members[col].append(offset + int(i))
        new = np.flatnonzero(taker < 0)
        first_new = len(C)
        C, S, R = np.concatenate([C, c[new]]), np.concatenate([S, size[new]]), np.concatenate([R, rot[new]])
        members += [[offset + int(i)] for i in new]
        active = np.concatenate([taker[stacked], first_new + np.arange(len(new))]).astype(int)
        offset += n
    return C, S, R, members
