"""Collision checking of configurations and joint trajectories with Drake's SceneGraph.

The cell is built into one Drake diagram once; the part deposited so far is state passed to each query
and registered in the checker's context only when it changes. Distances in metres; a negative distance is
a penetration depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Optional, Sequence

import numpy as np

from ..errors import CollisionFound, InvalidInput
from ..units import MM, frozen_array
from .drake_plant import build_drake_cell
from .model import Cell

PART = "part"
# what a pair of shapes is (`CollisionChecker.pair_kind`) -> how a message names it
CLEARANCE_KINDS = {"torch-part": "torch to part", "scanner-part": "scanner to part", "robot-part": "robot to part",
                   "robot-robot": "robot to robot", "robot-cell": "robot to cell", "self": "a robot to itself"}
# the clearances that matter, the headline of a plan: not a robot against its own links (its wrist parts sit a
# few millimetres apart in every posture; a self-collision is still found and refused)
HEADLINE_KINDS = tuple(kind for kind in CLEARANCE_KINDS if kind != "self")


@dataclass(frozen=True, eq=False)
class PartGeometry:
    """The part built so far as boxes and convex hulls in one cell frame (normally the positioner TCP):
    box centres, sizes (m) and optional orientations (n, 3, 3) in that frame (default: aligned with it);
    `hulls`, convex hulls given by their vertices (m_i >= 4, 3) in the frame (m); `labels`, one per shape
    (boxes first, then hulls), naming it in reports as `part.<label>` (default `box_<i>`, `hull_<i>`)."""

    frame: str
    centers: np.ndarray  # (n, 3)
    sizes: np.ndarray  # (n, 3)
    rotations: Optional[np.ndarray] = None  # (n, 3, 3)
    hulls: tuple = ()  # of (m_i, 3) vertex arrays
    labels: Optional[tuple] = None  # of str, n + len(hulls)

    def __post_init__(self):
        centers = frozen_array(np.reshape(self.centers, (-1, 3)))
        sizes = frozen_array(np.reshape(self.sizes, (-1, 3)))
        if centers.shape != sizes.shape or not (np.all(np.isfinite(centers)) and np.all(sizes > 0)):
            raise InvalidInput(f"part geometry: need matching (n, 3) centres and positive sizes, got {centers.shape} and {sizes.shape}")
        rotations = np.broadcast_to(np.eye(3), (len(centers), 3, 3)) if self.rotations is None else np.asarray(self.rotations, float)
        if rotations.shape != (len(centers), 3, 3):
            raise InvalidInput(f"part geometry: rotations must be ({len(centers)}, 3, 3), got {rotations.shape}")
        hulls = tuple(frozen_array(h) for h in self.hulls)
        for i, h in enumerate(hulls):
            if h.ndim != 2 or h.shape[1] != 3 or len(h) < 4 or not np.all(np.isfinite(h)):
                raise InvalidInput(f"part geometry: hull {i} needs (m >= 4, 3) finite vertices, got {h.shape}")
            if np.linalg.matrix_rank(h - h.mean(axis=0), tol=1e-9) < 3:
                raise InvalidInput(f"part geometry: hull {i} is flat (its {len(h)} vertices span no volume)")
        n = len(centers) + len(hulls)
        labels = tuple([f"box_{i}" for i in range(len(centers))] + [f"hull_{i}" for i in range(len(hulls))]) \
            if self.labels is None else tuple(str(label) for label in self.labels)
        if len(labels) != n or len(set(labels)) != n:
            raise InvalidInput(f"part geometry: need {n} distinct labels (boxes, then hulls), got {len(labels)} ({len(set(labels))} distinct)")
        object.__setattr__(self, "centers", centers)
        object.__setattr__(self, "sizes", sizes)
        object.__setattr__(self, "rotations", frozen_array(rotations))
        object.__setattr__(self, "hulls", hulls)
        object.__setattr__(self, "labels", labels)

    @classmethod
    def stacked_layers(cls, frame: str, length: float, width: float, heights: Sequence[float]) -> "PartGeometry":
        """A straight wall as one box per layer, centred on the frame origin, layers of `heights` (m) upward."""
        heights = np.asarray(heights, dtype=float)
        tops = np.cumsum(heights)
        centers = np.column_stack([np.zeros_like(tops), np.zeros_like(tops), tops - heights / 2])
        sizes = np.column_stack([np.full_like(tops, length), np.full_like(tops, width), heights])
        return cls(frame, centers, sizes)

    @property
    def n_shapes(self) -> int:
        return len(self.centers) + len(self.hulls)

    @property
    def names(self) -> list[str]:
        """`part.<label>` of every shape: boxes, then hulls."""
        return [f"{PART}.{label}" for label in self.labels]


@dataclass(frozen=True)
class Proximity:
    """Two named shapes at signed distance `distance` (m) at trajectory sample `sample` (configuration q):
    what kind of pair they are (CLEARANCE_KINDS) and their closest points (2, 3) in the world frame (m)."""

    a: str
    b: str
    distance: float
    sample: int
    q: np.ndarray
    kind: str = ""
    points: Optional[np.ndarray] = None

    def __str__(self) -> str:
        return f"{self.a} vs {self.b} at sample {self.sample} ({self.distance / MM:+.1f} mm)"

    @property
    def pair(self) -> str:
        return f"{self.a} vs {self.b}"


@dataclass(frozen=True)
class CollisionReport:
    """Result of a check: every colliding pair (at its first sample) and the closest pair overall.

    `min_distance` is exact below `max_distance`; farther than that it reads `max_distance`. `by_kind`: the
    closest pair of each kind of pair (CLEARANCE_KINDS) within `max_distance`, leaving out pairs that the
    checked motion cannot move relative to each other (no joint between them moves: their distance is
    constant); `clearance` is the smallest of the HEADLINE_KINDS, the clearance that matters.
    """

    n_samples: int
    collisions: tuple[Proximity, ...]
    closest: Optional[Proximity]
    max_distance: float
    by_kind: Mapping[str, Proximity] = field(default_factory=dict)

    @property
    def collides(self) -> bool:
        return bool(self.collisions)

    @property
    def min_distance(self) -> float:
        return self.closest.distance if self.closest is not None else self.max_distance

    @property
    def headline(self) -> Optional[Proximity]:
        """The closest pair of the kinds that matter (HEADLINE_KINDS), None if none is within max_distance."""
        found = [self.by_kind[kind] for kind in HEADLINE_KINDS if kind in self.by_kind]
        return min(found, key=lambda p: p.distance) if found else None

    @property
    def clearance(self) -> float:
        """The headline pair's distance (m); `max_distance` if none is nearer."""
        return self.headline.distance if self.headline is not None else self.max_distance

    @property
    def first_collision(self) -> Optional[Proximity]:
        return min(self.collisions, key=lambda p: p.sample) if self.collisions else None

    def __str__(self) -> str:
        if self.collides:
            pairs = "; ".join(str(p) for p in sorted(self.collisions, key=lambda p: p.sample))
            return f"collision in {self.n_samples} samples: {pairs}"
        if self.closest is None:
            return f"collision-free in {self.n_samples} samples (nothing within {self.max_distance / MM:.0f} mm)"
        return f"collision-free in {self.n_samples} samples; closest {self.closest}"

    def raise_if_colliding(self, where: str = "", hint: str = "") -> "CollisionReport":
        """CollisionFound naming `where`, the pairs and `hint` (what would change it) if this collides."""
        if self.collides:
            raise CollisionFound(f"{where + ': ' if where else ''}{self}{'; ' + hint if hint else ''}", self)
        return self


def thin(qs: np.ndarray, max_step: float) -> np.ndarray:
    """Indices of a subset of samples, first and last included, such that every dropped sample lies within
    max_step (rad, every joint) of the kept sample before it: dense time samples -> what is worth checking.
    Greedy: from a kept sample a, the next kept one is the last sample before the first one beyond max_step
    of qs[a] (or that one itself if it is a's neighbour); searched in growing vectorised windows."""
    n = len(qs)
    if n <= 2:
        return np.arange(n)
    keep, window = [0], 16
    while keep[-1] < n - 1:
        anchor = keep[-1]
        lo, hi = anchor + 1, min(n, anchor + 1 + window)
        beyond = np.flatnonzero(np.abs(qs[lo:hi] - qs[anchor]).max(axis=1) > max_step)
        if len(beyond):
            j = lo + int(beyond[0])
            keep.append(j - 1 if j - 1 > anchor else j)
            window = max(16, 2 * (keep[-1] - anchor))
        elif hi == n:
            keep.append(n - 1)
        else:
            window *= 4
    return np.asarray(keep)


def densify(qs: np.ndarray, max_step: float) -> tuple[np.ndarray, np.ndarray]:
    """Insert linearly interpolated samples so no joint moves more than max_step (rad) between samples.

    Returns the dense samples and, for each, the index of the input sample at or before it.
    """
    if len(qs) < 2:
        return qs.copy(), np.zeros(len(qs), dtype=int)
    steps = np.abs(np.diff(qs, axis=0)).max(axis=1)
    pieces = np.maximum(1, np.ceil(steps / max_step).astype(int))
    interval = np.repeat(np.arange(len(pieces)), pieces)  # the input interval of each inserted sample
    fraction = (np.arange(len(interval)) - np.repeat(np.cumsum(pieces) - pieces, pieces) + 1) / pieces[interval]
    inserted = qs[interval] + fraction[:, None] * (qs[interval + 1] - qs[interval])
    origin = np.where(fraction < 1.0, interval, interval + 1)
    return np.concatenate([qs[:1], inserted]), np.concatenate([[0], origin])


class CollisionChecker:
    """Drake collision queries on a cell. One checker per thread (it owns one Drake context).

    `max_distance` (m) bounds the distance search: pairs farther apart are not reported as closest.
    """

    def __init__(self, cell: Cell, max_distance: float = 0.1):
        self.cell = cell
        self.max_distance = float(max_distance)
        self.drake = build_drake_cell(cell)
        self._context = self.drake.diagram.CreateDefaultContext()
        self._plant_context = self.drake.plant.GetMyMutableContextFromRoot(self._context)
        self._sg_context = self.drake.scene_graph.GetMyMutableContextFromRoot(self._context)
        self._query_port = self.drake.scene_graph.get_query_output_port()
        self._names = dict(self.drake.geometry_names)
        self._frames = {gid: _shape_frames(cell)[name] for gid, name in self._names.items()}  # GeometryId -> its frame
        self._kinds: dict = {}  # (shape name, shape name) -> kind of pair
        self._between: dict = {}  # (frame, frame) -> the joints whose motion moves one relative to the other
        self._part: Optional[PartGeometry] = None
        self._part_ids: list = []

    # ----- state -----
    def _set_part(self, part: Optional[PartGeometry]):
        if part is self._part:
            return
        from pydrake.geometry import Box, CollisionFilterDeclaration, GeometryInstance, GeometrySet, ProximityProperties
        from pydrake.math import RigidTransform, RotationMatrix

        sg, source = self.drake.scene_graph, self.drake.plant.get_source_id()
        for gid in self._part_ids:
            sg.RemoveGeometry(self._sg_context, source, gid)
            del self._names[gid], self._frames[gid]
        self._part_ids = []
        self._part = part
        if part is None or part.n_shapes == 0:
            return
        if part.frame not in self.drake.frames:
            raise InvalidInput(f"part geometry: unknown frame {part.frame!r} (frames: {list(self.cell.frames)})")
        frame = self.drake.frames[part.frame]
        frame_id = self.drake.plant.GetBodyFrameIdOrThrow(frame.body().index())
        X_BF = frame.GetFixedPoseInBodyFrame()
        names = part.names
        shapes = [(RigidTransform(RotationMatrix(np.array(rotation)), center), Box(*size))
                  for center, size, rotation in zip(part.centers, part.sizes, part.rotations)]
        shapes += [(RigidTransform(), _convex(vertices, name)) for vertices, name in zip(part.hulls, names[len(part.centers):])]
        for name, (X_FG, shape) in zip(names, shapes):
            instance = GeometryInstance(X_BF @ X_FG, shape, name)
            instance.set_proximity_properties(ProximityProperties())
            gid = sg.RegisterGeometry(self._sg_context, source, frame_id, instance)
            self._part_ids.append(gid)
            self._names[gid], self._frames[gid] = name, part.frame
        # The part rests on the link that carries it: never a collision with that link's own shapes.
        link = self.cell.frame_specs[part.frame].link
        carrier = [g for g, l in self.drake.geometry_links.items() if l == link]
        if carrier:
            manager = sg.collision_filter_manager(self._sg_context)
            manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(self._part_ids), GeometrySet(carrier)))

    def _query(self, q: np.ndarray):
        self.drake.plant.SetPositions(self._plant_context, self.drake.to_drake_positions(q))
        return self._query_port.Eval(self._sg_context)

    def _configs(self, qs) -> np.ndarray:
        qs = np.asarray(qs, dtype=float)
        if qs.ndim == 1:
            qs = qs[None]
        if qs.ndim != 2 or qs.shape[1] != self.cell.n_joints or len(qs) == 0:
            raise InvalidInput(f"configurations must have shape (N, {self.cell.n_joints}) with N >= 1, got {np.shape(qs)}")
        if not np.all(np.isfinite(qs)):
            bad = int(np.argwhere(~np.isfinite(qs))[0, 0])
            raise InvalidInput(f"configuration {bad} has a non-finite joint value")
        return qs

    # ----- queries -----
    def collides(self, q, part: Optional[PartGeometry] = None) -> bool:
        """Fast yes/no for one configuration (n_joints,) rad."""
        self._set_part(part)
        return bool(self._query(self._configs(q)[0]).HasCollisions())

    def check(self, q, part: Optional[PartGeometry] = None) -> CollisionReport:
        """Colliding pairs and the closest pair of one configuration (n_joints,) rad."""
        return self.check_trajectory(self._configs(q)[:1], part=part, max_step=None)

    def check_trajectory(
        self, qs, part: Optional[PartGeometry] = None, max_step: Optional[float] = np.radians(1.0),
        distances: bool = True, distance_every: int = 1,
    ) -> CollisionReport:
        """Check samples (N, n_joints) rad so that no joint moves more than `max_step` rad between checks:
        samples closer than that are thinned out, farther ones interpolated (None: the samples as given).
        Sample indices in the report refer to the input rows. distances=False: only yes/no per sample (fast;
        pairs are named where a sample collides, and no closest pair is reported). distance_every=k: every
        sample is checked yes/no, clearances are measured at every k-th checked sample (and the last)."""
        if int(distance_every) != distance_every or distance_every < 1:
            raise InvalidInput(f"distance_every must be an integer >= 1, got {distance_every}")
        qs = self._configs(qs)
        self._set_part(part)
        if max_step is not None and len(qs) > 1:
            kept = thin(qs, max_step)
            dense, origin = densify(qs[kept], max_step)
            origin = kept[origin]
        else:
            dense, origin = qs, np.arange(len(qs))
        first: dict[tuple[str, str], Proximity] = {}
        closest: Optional[Proximity] = None
        by_kind: dict[str, Proximity] = {}
        # a pair that no joint moving in this motion moves relative to each other keeps its distance: it is not
        # a clearance of the motion (a single configuration: every pair counts)
        moving = np.ptp(qs, axis=0) > 1e-9 if len(qs) > 1 else np.ones(qs.shape[1], dtype=bool)
        last = len(dense) - 1
        for i, (q, sample) in enumerate(zip(dense, origin)):
            query = self._query(q)
            measured = distances and (i % distance_every == 0 or i == last)
            if not measured and not query.HasCollisions():
                continue
            # pairs farther apart than the closest of every kind found so far cannot change the report: a window
            # that shrinks to it keeps the broadphase from handing every nearby part box to the narrowphase
            window = self.max_distance
            if len(by_kind) == len(CLEARANCE_KINDS):
                window = min(window, max(max(p.distance for p in by_kind.values()), 0.0))
            pairs = query.ComputeSignedDistancePairwiseClosestPoints(window if measured else 0.0)
            if not pairs:
                continue
            nearest = min(pairs, key=lambda p: p.distance)
            if closest is None or nearest.distance < closest.distance:
                closest = self._proximity(nearest, sample, q, query)
            for pair in pairs:
                ids = (pair.id_A, pair.id_B)
                kind = self._kind(ids)
                if (kind not in by_kind or pair.distance < by_kind[kind].distance) and moving[self._joints_between(ids)].any():
                    by_kind[kind] = self._proximity(pair, sample, q, query)
                if pair.distance < 0.0:
                    names = tuple(sorted((self._names[pair.id_A], self._names[pair.id_B])))
                    if names not in first:
                        first[names] = self._proximity(pair, sample, q, query)
        return CollisionReport(len(qs), tuple(first.values()), closest, self.max_distance, by_kind)

    def clearances(self, q, part: Optional[PartGeometry] = None) -> dict[str, Proximity]:
        """The closest pair of each kind (CLEARANCE_KINDS, `pair_kind`) within max_distance at one
        configuration (n_joints,) rad; a kind with no pair that near is left out."""
        q = self._configs(q)[0]
        self._set_part(part)
        out: dict[str, Proximity] = {}
        query = self._query(q)
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(self.max_distance):
            kind = self._kind((pair.id_A, pair.id_B))
            if kind not in out or pair.distance < out[kind].distance:
                out[kind] = self._proximity(pair, 0, q, query)
        return out

    def pair_kind(self, a: str, b: str) -> str:
        """What a pair of named shapes is (CLEARANCE_KINDS): the torch (the weld tool frame's shape) or the
        scanner against the part, another shape of a robot against the part, robots of different groups (or
        the positioner), a robot against the cell's obstacles, or a group against itself."""
        group_a, group_b = (name.split(".", 1)[0] for name in (a, b))
        if PART in (group_a, group_b):
            other = b if group_a == PART else a
            return {self.cell.tool_frame("weld"): "torch-part", self.cell.tool_frame("scan"): "scanner-part"}.get(
                other, "robot-part")
        if "obstacle" in (group_a, group_b):
            return "robot-cell"
        return "self" if group_a == group_b else "robot-robot"

    def _kind(self, ids) -> str:
        """pair_kind of two geometries (GeometryIds), remembered by their names."""
        key = (self._names[ids[0]], self._names[ids[1]])
        if key not in self._kinds:
            self._kinds[key] = self.pair_kind(*key)
        return self._kinds[key]

    def _joints_between(self, ids) -> list[int]:
        """The joints on the kinematic chain between two geometries (GeometryIds): those whose motion moves one
        relative to the other (remembered by their frames)."""
        key = (self._frames[ids[0]], self._frames[ids[1]])
        if key not in self._between:
            a, b = ({s.joint for s in self.cell.chain(frame) if s.joint is not None} for frame in key)
            self._between[key] = sorted(a ^ b)
        return self._between[key]

    def _proximity(self, pair, sample, q, query) -> Proximity:
        ends = ((self._names[pair.id_A], query.GetPoseInWorld(pair.id_A) @ pair.p_ACa),
                (self._names[pair.id_B], query.GetPoseInWorld(pair.id_B) @ pair.p_BCb))
        (a, p_a), (b, p_b) = sorted(ends, key=lambda end: end[0])
        return Proximity(a, b, float(pair.distance), int(sample), frozen_array(q), self._kind((pair.id_A, pair.id_B)),
                         frozen_array(np.array([p_a, p_b])))


def _shape_frames(cell: Cell) -> dict[str, str]:
    """Shape name -> the frame it is on."""
    return {shape.name: shape.frame for shape in cell.shapes}


def _convex(vertices: np.ndarray, label: str):
    """A Drake Convex from vertices (m): an OBJ of vertex lines in memory (Drake takes their convex hull)."""
    from pydrake.common import MemoryFile
    from pydrake.geometry import Convex, InMemoryMesh

    obj = "".join(f"v {x:.12g} {y:.12g} {z:.12g}\n" for x, y, z in vertices)
    return Convex(InMemoryMesh(mesh_file=MemoryFile(obj, ".obj", label)))
