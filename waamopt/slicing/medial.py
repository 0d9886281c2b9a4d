"""The weld curve of a one-bead-wide section: its medial (centre) curve.

Method: sample the section boundary densely, take the Voronoi diagram of the samples and keep the edges
whose ends both lie inside the section: they approximate the medial axis (points with two nearest boundary
points). For an annulus the curve is the graph's cycle around the hole; for an open thin section it is the
longest path of the graph (a tree; its spanning tree if noise adds tiny cycles), cut at the last branch point
near each end (the spurs into the corners of a square end) and extended along its end tangent to the section
boundary, so the weld covers the full length of the wall.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import networkx as nx
import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Voronoi, cKDTree

from ..errors import InvalidInput
from ..units import MM
from .curves import resample

END_WINDOW = 3.0  # spurs into a corner are shorter than END_WINDOW inscribed radii (corners down to ~40 deg)
SMOOTHING_PASSES = 3
GOLDEN = 0.6180339887  # sample phase step between rings
BRANCH = 3.0  # a side branch longer than BRANCH inscribed radii is a real arm of the section (a T or Y) ...
ARM_START, ARM_WIDTH = 2.0, 0.75  # ... if beyond ARM_START radii it is still ARM_WIDTH of the radius wide
CONTINUE = 3.0  # a branched section's first curve continues the one below if its ends are this many radii from leaves


@dataclass(frozen=True, eq=False)
class MedialCurve:
    """points (m, 2) in section coordinates (m), in order; closed: a loop; width (m): the widest the section
    gets along the curve (twice the largest inscribed radius)."""

    points: np.ndarray
    closed: bool
    width: float


def medial_curve(polygon: shapely.Polygon, sample_spacing: float, where: str = "section") -> MedialCurve:
    """Medial curve of a thin section (no holes: open curve; one hole: closed loop). sample_spacing (m):
    boundary sampling, a fraction of the wall thickness. Raises InvalidInput naming `where` for a section a
    single bead cannot follow (several holes, a branched section)."""
    holes = len(polygon.interiors)
    if holes > 1:
        raise InvalidInput(f"{where}: the section has {holes} holes; one bead can follow an open wall or one loop")
    graph, vertices, samples = _voronoi_graph(polygon, sample_spacing)
    if graph.number_of_edges() == 0:
        raise InvalidInput(f"{where}: the section is too small to find its centre line")
    if holes:
        cycles = nx.cycle_basis(graph)
        if not cycles:
            raise InvalidInput(f"{where}: no centre loop found around the hole of the section")
        nodes = max(cycles, key=lambda cycle: _length(vertices[cycle + cycle[:1]]))
        points = vertices[nodes]
        width = 2 * float(_radius(samples, points).max())
        return MedialCurve(_smooth(points, sample_spacing, closed=True), True, width)
    curves, arms = _open_curves(graph, vertices, samples, polygon, sample_spacing)
    if arms:
        length, at = arms[0]
        raise InvalidInput(f"{where}: the section branches (an arm of {length / MM:.1f} mm at ({at[0] / MM:.1f}, "
                           f"{at[1] / MM:.1f}) mm in the section plane); one bead cannot follow a T or Y shape")
    return curves[0]


def medial_curves(polygon: shapely.Polygon, sample_spacing: float, where: str = "section",
                  previous: Sequence[tuple[np.ndarray, np.ndarray]] = ()) -> list[MedialCurve]:
    """The centre curves one bead each follows over a thin section: `medial_curve`'s, or for an open section
    that branches (a T, a Y, a cross, a comb) its longest centre line first, then each arm off it, from the
    edge of the first one's bead (an inscribed radius from its centre line: the junction is welded once) out
    to the section's boundary. `previous`: the (start, end) points (m, section plane) of the open curves one
    level below; a branched section's first curve continues the one of them whose ends it reaches (a
    symmetric T or a cross has several longest centre lines: the choice must not flip from level to level).
    InvalidInput for an arm that branches again."""
    if polygon.interiors:
        return [medial_curve(polygon, sample_spacing, where)]
    graph, vertices, samples = _voronoi_graph(polygon, sample_spacing)
    if graph.number_of_edges() == 0:
        raise InvalidInput(f"{where}: the section is too small to find its centre line")
    curves, arms = _open_curves(graph, vertices, samples, polygon, sample_spacing, follow_arms=True)
    if len(curves) > 1 or arms:  # branched: the first curve continues the one below where that works
        tree = _tree(graph)
        reference = float(np.median(_radius(samples, curves[0].points)))
        for nodes in _continuing_paths(tree, vertices, previous, CONTINUE * reference):
            followed, refused = _open_curves(graph, vertices, samples, polygon, sample_spacing, follow_arms=True,
                                             nodes=nodes)
            if not refused:
                return followed
    if arms:
        length, at = arms[0]
        raise InvalidInput(f"{where}: an arm of the section branches again (a branch of {length / MM:.1f} mm at "
                           f"({at[0] / MM:.1f}, {at[1] / MM:.1f}) mm in the section plane); one bead per arm "
                           "follows a T, Y, cross or comb, not a tree")
    return curves


def _open_curves(graph, vertices, samples, polygon, spacing, follow_arms: bool = False, nodes=None):
    """The open centre curve of a section's Voronoi graph (along the tree path `nodes`; default its longest)
    and the arms off it: (curves, refused) where refused lists (length m, point (2,)) of the arms not
    followed (all of them unless follow_arms; with it, the branches of the arms)."""
    tree = _tree(graph)
    nodes = _longest_path(tree) if nodes is None else nodes
    radius = _radius(samples, vertices[nodes])
    reference = float(np.median(radius))
    first, last = _trim_ends(tree, vertices, nodes, END_WINDOW * reference)
    arms = _arms(tree, nodes, first, last, vertices, samples, reference)
    kept = _smooth(vertices[nodes[first:last + 1]], spacing, closed=False)
    curves = [MedialCurve(_extend_to_boundary(polygon, kept, reference), False, 2 * float(radius[first:last + 1].max()))]
    if not follow_arms:
        return curves, [(length, vertices[node]) for node, _, length in arms]
    refused = []
    main = shapely.LineString(curves[0].points)
    for node, component, _ in arms:
        sub = tree.subgraph(component | {node})
        far, paths = nx.single_source_dijkstra(sub, node)
        path = paths[max(far, key=far.get)]
        _, end = _trim_ends(sub, vertices, path, END_WINDOW * reference)
        refused += [(length, vertices[n]) for n, _, length in _arms(sub, path, 0, end, vertices, samples, reference)]
        points = vertices[path[:end + 1]]
        outside = shapely.distance(shapely.points(points), main) >= reference  # off the first bead
        points = points[np.argmax(outside):] if outside.any() else points[-1:]
        if len(points) < 2:
            continue
        arm = _extend_to_boundary(polygon, _smooth(points, spacing, closed=False), reference, ends=(-1,))
        curves.append(MedialCurve(arm, False, 2 * float(_radius(samples, points).max())))
    return curves, refused


def _voronoi_graph(polygon, spacing):
    """The inside Voronoi edges of the boundary samples, largest connected piece (by length): (graph,
    vertices (k, 2), KD-tree of the boundary samples)."""
    rings = [polygon.exterior, *polygon.interiors]
    samples = np.vstack([_ring_samples(ring, spacing, (GOLDEN * i) % 1.0) for i, ring in enumerate(rings)])
    diagram = Voronoi(samples)
    vertices = diagram.vertices
    shapely.prepare(polygon)
    inside = shapely.contains_xy(polygon, vertices[:, 0], vertices[:, 1])
    ridges = np.array(diagram.ridge_vertices)
    ridges = ridges[np.all(ridges >= 0, axis=1)]
    ridges = ridges[inside[ridges].all(axis=1)]
    graph = nx.Graph()
    if len(ridges):
        lengths = np.linalg.norm(vertices[ridges[:, 0]] - vertices[ridges[:, 1]], axis=1)
        n = len(vertices)
        _, label = connected_components(coo_matrix((lengths, (ridges[:, 0], ridges[:, 1])), shape=(n, n)), directed=False)
        edge_label = label[ridges[:, 0]]
        biggest = np.argmax(np.bincount(edge_label, weights=lengths))
        pick = edge_label == biggest
        graph.add_weighted_edges_from(zip(ridges[pick, 0].tolist(), ridges[pick, 1].tolist(), lengths[pick].tolist()))
    return graph, vertices, cKDTree(samples)


def _ring_samples(ring, spacing, phase):
    """Uniform arclength samples of a closed ring, shifted by `phase` (fraction of a step). Different phases
    per ring keep samples of concentric rings from lining up radially: such cocircular quadruples are
    degenerate for Qhull and slow it down 20-fold."""
    coords = np.asarray(ring.coords)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(coords, axis=0), axis=1))])
    n = max(8, int(np.ceil(s[-1] / spacing)))
    t = (np.arange(n) + phase) * s[-1] / n
    return np.column_stack([np.interp(t, s, coords[:, 0]), np.interp(t, s, coords[:, 1])])


def _longest_path(tree) -> list:
    """The diameter of a tree (weighted), by two farthest-node searches."""
    start = next(iter(tree.nodes))
    far = nx.single_source_dijkstra_path_length(tree, start)
    a = max(far, key=far.get)
    far, paths = nx.single_source_dijkstra(tree, a)
    return paths[max(far, key=far.get)]


def _tree(graph):
    """The graph if it is a tree, else its minimum spanning tree (noise adds tiny cycles)."""
    return graph if nx.is_tree(graph) else nx.minimum_spanning_tree(graph)


def _continuing_paths(tree, vertices, previous, tolerance: float) -> list[list]:
    """The tree paths between two leaves that lie within `tolerance` (m) of the two ends of one of the
    `previous` curves ((start, end) points, m), longest first."""
    leaves = [n for n in tree.nodes if tree.degree(n) == 1]
    if len(leaves) < 2 or not len(previous):
        return []
    at = vertices[leaves]
    found = []
    for ends in previous:
        d = np.linalg.norm(at[:, None, :] - np.asarray(ends)[None, :, :2], axis=2)  # (leaves, 2)
        a, b = (int(i) for i in np.argmin(d, axis=0))
        if a != b and d[a, 0] <= tolerance and d[b, 1] <= tolerance:
            found.append(nx.single_source_dijkstra(tree, leaves[a], leaves[b]))
    return [path for _, path in sorted(found, key=lambda item: -item[0])]


def _trim_ends(tree, vertices, nodes, window) -> tuple[int, int]:
    """Indices of the first and last node to keep: the innermost branch node within `window` of each end
    (and in that end's half of the path)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(vertices[nodes], axis=0), axis=1))])
    degree = np.array([tree.degree(n) for n in nodes])
    branch = degree >= 3
    head = np.flatnonzero(branch & (s <= min(window, s[-1] / 2)))
    tail = np.flatnonzero(branch & (s >= max(s[-1] - window, s[-1] / 2)))
    first = int(head.max()) if len(head) else 0
    last = int(tail.min()) if len(tail) else len(nodes) - 1
    if last - first < 1:  # a stub shorter than two windows: keep the whole path
        return 0, len(nodes) - 1
    return first, last


def _arms(tree, nodes, first, last, vertices, samples, reference) -> list[tuple[int, set, float]]:
    """The side arms off the kept path nodes[first..last]: (the node they leave it at, their nodes, their
    reach (m)). An arm reaches more than BRANCH inscribed radii (`reference`, m) and keeps at least ARM_WIDTH of
    that radius beyond ARM_START radii from the path; a spur into a convex corner of the section (the outside
    of a sharp bend) narrows to nothing there and is not an arm."""
    keep = set(nodes[first:last + 1])
    rest = tree.copy()
    rest.remove_edges_from(zip(nodes[:-1], nodes[1:]))
    out = []
    for node in nodes[first + 1:last]:
        component = nx.node_connected_component(rest, node)
        if len(component) > 1 and not (component & (set(nodes) - keep)):
            reach = nx.single_source_dijkstra_path_length(rest.subgraph(component), node)
            for arm in nx.connected_components(rest.subgraph(component - {node})):  # (a cross: two at one node)
                length = max(reach[n] for n in arm)
                beyond = [n for n in arm if reach[n] > ARM_START * reference]
                if length > BRANCH * reference and beyond and _radius(samples, vertices[beyond]).max() >= ARM_WIDTH * reference:
                    out.append((node, arm, length))
    return out


def _extend_to_boundary(polygon, points, reach, ends=(0, -1)):
    """Prolong the ends (0: the first, -1: the last) along their end tangents (estimated over `reach`) up to
    the section boundary."""
    out = [points]
    for end in ends:
        tip = points[end]
        ordered = points[::-1] if end == -1 else points
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ordered, axis=0), axis=1))])
        back = np.array([np.interp(min(reach, s[-1]), s, ordered[:, k]) for k in range(2)])
        direction = tip - back
        norm = np.linalg.norm(direction)
        if norm == 0:
            continue
        ray = shapely.LineString([tip, tip + direction / norm * 4 * reach])
        hits = shapely.get_coordinates(ray.intersection(polygon.boundary))
        if len(hits):
            hit = hits[np.argmin(np.linalg.norm(hits - tip, axis=1))]
            if np.linalg.norm(hit - tip) > 1e-9:
                out.insert(0 if end == 0 else len(out), hit[None, :])
    return np.vstack(out)


def _smooth(points, spacing, closed, passes=SMOOTHING_PASSES):
    """Resample at the boundary sample spacing and low-pass with (1, 2, 1) / 4 (ends kept): removes the
    few-micrometre zigzag of Voronoi vertices between staggered samples (it would tilt the normals)."""
    points = resample(points, spacing, closed)
    if len(points) < 3:
        return points
    for _ in range(passes):
        if closed:
            points = (np.roll(points, 1, axis=0) + 2 * points + np.roll(points, -1, axis=0)) / 4
        else:
            points[1:-1] = (points[:-2] + 2 * points[1:-1] + points[2:]) / 4
    return points


def _radius(samples, points) -> np.ndarray:
    """Inscribed radius (m) at medial points: distance to the nearest boundary sample (over by < spacing^2/8r)."""
    return samples.query(points)[0]


def _length(points) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
