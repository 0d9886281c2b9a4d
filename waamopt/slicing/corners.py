"""Corner blending of weld curves: each sharp corner is replaced by a circular arc within a given deviation.

A weld curve from a section with sharp corners (a square or hexagonal tube, an L or a star outline) has a
kink where the travel direction jumps; a torch or a scanner that follows it would have to turn about the
build direction in no time. Welders blend such corners: the torch cuts the corner on an arc that stays
within a fraction of the bead width of it.

Method: the curve is simplified (Douglas-Peucker, to `deviation` / 8), and chords shorter than 4 deviations
collapsed into the vertex where their neighbours meet, so that a corner (cut or rounded a little by the
sampling of the section) is one vertex and a smooth stretch a chain of chords; at every vertex, where the travel direction turns by theta, an arc
tangent to both chords replaces the vertex. Its radius is the largest whose middle stays within 7/8 of the
deviation of the vertex, r = d / (1 / cos(theta / 2) - 1) with d = 7/8 deviation, but its tangent points stay on
the neighbouring chords within what the arcs of the neighbours leave (at most half a chord each, none for a
vertex that turns less than 1 deg), so arcs never overlap; on a smooth stretch the arcs of its chords
rebuild the curve. The arc is sampled finely (its chords within a hundredth of the deviation) and the straight stretches
at the point spacing: the points of a blended curve are not evenly spaced. A curve that nowhere turns its
direction by 40 deg or more within 4 deviations of arclength has no corner: it is only resampled evenly (the
bundled wall, blade and cylinder are sliced as before; so is a 12-sided polygon, whose 30 deg kinks stay).
"""

from __future__ import annotations

import numpy as np
import shapely

from .curves import resample

SIMPLIFY = 1 / 8  # Douglas-Peucker tolerance per unit of deviation
ARC_CHORD_ERROR = 0.01  # arc sampling: chord sagitta per unit of deviation
MERGE = 0.05  # points closer than this fraction of the spacing are one
MERGE_CHORD = 4.0  # chords shorter than this many deviations are a cut corner: merged into one vertex
CORNER_TURN = np.radians(40.0)  # a curve that never turns this much within MERGE_CHORD deviations has no corner
MIN_TURN = np.radians(1.0)  # a vertex that turns the direction less than this keeps its (tiny) kink


def corner_radius(turn: np.ndarray, deviation: float) -> np.ndarray:
    """Radius (m) of the arc through a corner that turns the travel direction by `turn` (rad) whose middle is
    `deviation` (m) from the corner point."""
    return deviation / (1.0 / np.cos(np.asarray(turn) / 2) - 1.0)


def blend_corners(points: np.ndarray, closed: bool, deviation: float, spacing: float,
                  stop_turn: float = np.pi) -> np.ndarray:
    """The curve (n, 3) m with every corner replaced by an arc within `deviation` (m) of it (see the module
    docstring); straight stretches at about `spacing` (m). deviation <= 0: only resampled at `spacing`.
    Corners that turn the travel direction by more than `stop_turn` (rad) stay sharp (`stop_corners`)."""
    points = np.asarray(points, dtype=float)
    vertices = _corner_vertices(points, closed, deviation) if deviation > 0 else None
    if vertices is None:  # the curve as it is, evenly resampled
        return resample(points, spacing, closed)
    ring, units, lengths, turn = _turns(vertices, closed)
    kinked, reach = _arcs(lengths, turn, deviation, stop_turn)
    pieces = [] if closed else [ring[:1]]
    for i in range(1, len(ring) - 1):
        k = i - 1
        if not kinked[k] or reach[k] <= 0:
            pieces.append(ring[i][None])
            continue
        r = reach[k] / np.tan(turn[k] / 2)
        pieces.append(_arc(ring[i], units[i - 1], units[i], float(turn[k]), float(r), float(reach[k]),
                           ARC_CHORD_ERROR * deviation))
    if not closed:
        pieces.append(ring[-1:])
    blended = _fill(np.vstack(pieces), closed, spacing)
    if closed:  # start where the given loop starts (its seam)
        blended = np.roll(blended, -int(np.argmin(np.linalg.norm(blended - points[0], axis=1))), axis=0)
    return blended


def corners(points: np.ndarray, closed: bool, deviation: float, stop_turn: float = np.pi):
    """The sharp corners of a curve and how `blend_corners` welds them: vertices (k, 3) m, the turn of the
    travel direction at each (k,) rad, the radius (k,) m of the arc that blends it (0: not blended), and whether
    it is welded stop-turn-go (k,): turning by more than `stop_turn` (rad). A corner is a vertex of the curve
    simplified to its corners (module docstring; at a deviation of at least a millimetre's tenth) that turns by
    CORNER_TURN or more, or by more than stop_turn; a curve without a corner gives none. deviation <= 0: corners
    stay sharp (radius 0)."""
    none = (np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))
    vertices = _corner_vertices(np.asarray(points, dtype=float), closed, max(deviation, 1e-4))
    if vertices is None:
        return none
    ring, _, lengths, turn = _turns(vertices, closed)
    radius = np.zeros(len(turn))
    if deviation > 0:
        kinked, reach = _arcs(lengths, turn, deviation, stop_turn)
        with np.errstate(divide="ignore", invalid="ignore"):
            radius = np.where(kinked & (reach > 0), reach / np.tan(turn / 2), 0.0)
    stop = turn > stop_turn
    keep = (turn >= CORNER_TURN) | stop
    return ring[1:-1][keep], turn[keep], radius[keep], stop[keep]


def stop_corners(points: np.ndarray, closed: bool, deviation: float, stop_turn: float) -> np.ndarray:
    """The corners (k, 3) m of the curve that turn its travel direction by more than `stop_turn` (rad)
    (`corners`): where a stop-turn-go ends one weld pass and starts the next."""
    vertices, _, _, stop = corners(points, closed, deviation, stop_turn)
    return vertices[stop]


def _arcs(lengths: np.ndarray, turn: np.ndarray, deviation: float, stop_turn: float):
    """Which vertices get an arc (turning by MIN_TURN..stop_turn) and each arc's tangent length (m): what its
    deviation allows, within what its neighbours leave of each chord (a neighbour takes at most half of the
    chord they share; a vertex below MIN_TURN takes none)."""
    kinked = (turn >= MIN_TURN) & (turn <= stop_turn)
    with np.errstate(divide="ignore", invalid="ignore"):
        wanted = np.where(kinked, corner_radius(turn, (1 - SIMPLIFY) * deviation) * np.tan(turn / 2), 0.0)
    claim = np.concatenate([[0.0], wanted, [0.0]])  # (the ends of an open curve claim nothing)
    claim_before = np.minimum(claim[:-2], lengths[:-1] / 2)
    claim_after = np.minimum(claim[2:], lengths[1:] / 2)
    reach = np.minimum(wanted, np.minimum(lengths[:-1] - claim_before, lengths[1:] - claim_after))
    return kinked, np.minimum(reach, np.maximum(lengths[:-1] / 2, lengths[1:] / 2))


def _corner_vertices(points: np.ndarray, closed: bool, deviation: float):
    """The curve simplified to its corners (module docstring), or None if it has none."""
    if len(points) < 3:
        return None
    simple = _simplified(points, closed, SIMPLIFY * deviation)
    if not _has_corner(simple, closed, MERGE_CHORD * deviation):
        return None
    vertices = _merged(simple, closed, MERGE_CHORD * deviation)
    return vertices if len(vertices) >= 3 else None


def _turns(vertices: np.ndarray, closed: bool):
    """The ring of vertices (a loop: wrapped one vertex each way), its chords' unit vectors and lengths and
    the turn of the travel direction (rad) at each of ring[1:-1]."""
    ring = np.vstack([vertices[-1:], vertices, vertices[:1]]) if closed else vertices
    chords = np.diff(ring, axis=0)
    lengths = np.linalg.norm(chords, axis=1)
    units = chords / np.maximum(lengths, 1e-300)[:, None]
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", units[:-1], units[1:]), -1.0, 1.0))
    return ring, units, lengths, turn


def _simplified(points: np.ndarray, closed: bool, tolerance: float) -> np.ndarray:
    """Douglas-Peucker simplification (shapely; distances in xy, z carried) of the curve's vertices; a closed
    curve is returned without repeating its start."""
    line = shapely.LineString(np.vstack([points, points[:1]]) if closed else points)
    simple = np.asarray(line.simplify(tolerance, preserve_topology=False).coords)
    if simple.shape[1] == 2:  # (a curve in a plane z = const comes back 2D)
        simple = np.column_stack([simple, np.full(len(simple), points[0, 2])])
    return simple[:-1] if closed else simple


def _has_corner(vertices: np.ndarray, closed: bool, window: float) -> bool:
    """True if the polyline turns its direction by CORNER_TURN or more within `window` (m) of arclength
    somewhere (summed over its vertices there): a corner, not a smooth bend."""
    _, _, lengths, turn = _turns(vertices, closed)
    if not len(turn):
        return False
    at = np.cumsum(lengths[:-1])  # arclength of each vertex of ring[1:-1]
    if closed:  # the window wraps round a loop
        total = lengths[1:].sum()
        at, turn = np.concatenate([at - total, at, at + total]), np.tile(turn, 3)
    csum = np.concatenate([[0.0], np.cumsum(turn)])
    lo = np.searchsorted(at, at - window / 2, side="left")
    hi = np.searchsorted(at, at + window / 2, side="right")
    return bool(np.max(csum[hi] - csum[lo]) >= CORNER_TURN)


def _merged(vertices: np.ndarray, closed: bool, shortest: float) -> np.ndarray:
    """Vertices with every chord shorter than `shortest` (m) collapsed into one vertex where the chords before
    and after it meet (a corner that the sampling had cut into two or more vertices is one corner again);
    the end points of an open curve stay."""
    v = [np.asarray(p, dtype=float) for p in vertices]
    while len(v) > 3:
        n = len(v)
        lengths = [np.linalg.norm(v[(i + 1) % n] - v[i]) for i in range(n if closed else n - 1)]
        order = [i for i in np.argsort(lengths) if lengths[i] < shortest and (closed or 0 < i < n - 2)]
        if not order:
            break
        i = int(order[0])
        a, b = v[i], v[(i + 1) % n]
        before, after = v[i - 1], v[(i + 2) % n]
        v[i] = _meeting_point(before, a, b, after)
        del v[(i + 1) % n]
    return np.array(v)


def _meeting_point(p0, p1, p2, p3) -> np.ndarray:
    """Where the line p0-p1 and the line p3-p2 come closest (their intersection in a plane); the middle of
    p1 and p2 if they are parallel or meet far from both."""
    d1, d2 = p1 - p0, p2 - p3
    A = np.array([[d1 @ d1, -d1 @ d2], [d1 @ d2, -d2 @ d2]])
    rhs = np.array([(p3 - p0) @ d1, (p3 - p0) @ d2])
    middle = (p1 + p2) / 2
    if abs(np.linalg.det(A)) < 1e-12 * (d1 @ d1) * (d2 @ d2):
        return middle
    t, u = np.linalg.solve(A, rhs)
    meet = (p0 + t * d1 + p3 + u * d2) / 2
    return meet if np.linalg.norm(meet - middle) <= 2 * np.linalg.norm(p2 - p1) + 1e-12 else middle


def _arc(corner, a, b, turn, r, reach, chord_error) -> np.ndarray:
    """Samples of the arc of radius r tangent to the incoming direction a and the outgoing b at `reach` from
    the corner, from the incoming tangent point to the outgoing one."""
    start, end = corner - reach * a, corner + reach * b
    if r <= 0 or reach <= 0:
        return corner[None]
    bisector = (b - a) / np.linalg.norm(b - a)
    centre = corner + r / np.cos(turn / 2) * bisector
    u, v = start - centre, end - centre
    steps = max(2, int(np.ceil(turn / (2 * np.arccos(max(0.0, 1 - chord_error / r))))))
    w = np.linspace(0.0, 1.0, steps + 1)[:, None]
    # slerp between the two radius vectors (the same length r, turn apart)
    return centre + (np.sin((1 - w) * turn) * u + np.sin(w * turn) * v) / np.sin(turn)


def _fill(points: np.ndarray, closed: bool, spacing: float) -> np.ndarray:
    """Points at most `spacing` apart: every chord longer than that divided evenly; points within a
    twentieth of the spacing of the last kept one dropped."""
    ring = np.vstack([points, points[:1]]) if closed else points
    keep = [0]
    for i in range(1, len(ring) - 1):
        if np.linalg.norm(ring[i] - ring[keep[-1]]) >= MERGE * spacing:
            keep.append(i)
    if len(keep) > 1 and np.linalg.norm(ring[-1] - ring[keep[-1]]) < MERGE * spacing:
        keep.pop()  # the last point (the loop's start again, or the open curve's end) is kept instead
    ring = ring[keep + [len(ring) - 1]]
    out = []
    for p, q in zip(ring[:-1], ring[1:]):
        length = np.linalg.norm(q - p)
        k = max(1, int(np.ceil(length / spacing - 1e-9)))
        out.append(p + np.linspace(0.0, 1.0, k, endpoint=False)[:, None] * (q - p))
    if not closed:
        out.append(ring[-1:])
    return np.vstack(out)
