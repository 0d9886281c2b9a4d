"""Layers on a stack of layer surfaces (planes): section, medial curve, travel order, normals, thickness.

Shared by planar and non-planar (fan) slicing, and by the base layers of helical slicing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..errors import InvalidInput
from ..part import Part
from ..units import MM
from .corners import blend_corners, corners as curve_corners
from .curves import arclength, closest_points, orient_loop, start_at_angle, tangents
from .fill import contour_beads
from .layer import Corner, Layer
from .medial import medial_curves
from .section import HeightPlane, section_regions

PLATE = HeightPlane(0.0)  # top of the build plate in the placed part frame
MAX_WIDTH_BEADS = 1.5  # a section wider than this many bead widths cannot be one bead
SAMPLES_PER_BEAD = 8  # boundary samples per bead width for the medial curve
GROWTH_WINDOW = 4.0  # build directions: the median over this many bead widths along the curve


@dataclass(frozen=True, eq=False)
class Curve:
    """A weld curve (n, 3) m in travel order; closed: a loop."""

    points: np.ndarray
    closed: bool


def stack_layers(part: Part, tops: Sequence[HeightPlane], cuts: Sequence[HeightPlane],
                 above: Optional[Curve] = None) -> list[Layer]:
    """The layers on the level surfaces tops[0..]: at level k, one layer (a weld pass) per bead of each region
    of the section by cuts[k] (one bead on the medial curve of a thin region, several side by side in a wide
    one, slicing/fill.py), its curve lifted onto tops[k] (the top of its bead) where the two differ, its
    thickness measured back to tops[k-1] (the plate for k = 0). A bead continues the bead of the level below
    that it lies on (its `region` number, the bead's track; one that splits off gets a new one). The regions
    of a level are welded in the order of shortest travel from the end of the last one, the beads of a wide
    region outside in on even levels and inside out on odd ones (so neither side of it always comes first).
    `above`: the curve after the last level (e.g. the helix), for a one-bead part's last build direction."""
    tracks: list[list[tuple[int, Curve]]] = []  # per track: its (level, curve), oldest first
    starts: list[Optional[np.ndarray]] = []  # per track: the canonical start of its open curve, for the next
    beads = {}  # (level, track) -> (group of the level, order in the group, stepover)
    corners = {}  # (level, track) -> indices of the curve's stop-turn-go corners
    found = {}  # (level, track) -> the curve's sharp corners, each with the index of the point nearest it
    spacing, deviation = part.point_spacing, part.corner_deviation_ratio * part.bead_width
    for k, (top, cut) in enumerate(zip(tops, cuts)):
        taken = set()
        below = [(c.points[0], c.points[-1]) for track in tracks for level, c in track[-1:]
                 if level == k - 1 and not c.closed]
        for g, section in enumerate(section_beads(part, cut, f"part {part.name!r}: layer {k}", below)):
            for j, (points, closed, stepover) in enumerate(section):
                r = _continued_track(points, tracks, k, part.bead_width)
                if r is None or r in taken:  # a new track (or a split): its history is the one it stands on
                    history = [] if r is None else [c for level, c in tracks[r] if level < k]
                    tracks.append([(-1, c) for c in history])
                    starts.append(None if r is None else starts[r])
                    r = len(tracks) - 1
                taken.add(r)
                # blended before the travel order: identical sections give identical curves, whichever
                # way and from wherever a layer travels them (their build directions then stay straight)
                lifted = lift(points, top, [c for _, c in tracks[r]])
                points = blend_corners(lifted, closed, deviation, spacing, part.stop_turn)
                points, starts[r] = travel_order(points, closed, k, part.slicing.seam_angle, starts[r])
                if closed:  # (the loop restarted at the seam: its first and last points may now crowd)
                    points = _without_crowding(points, spacing)
                vertices, turns, radii, stop = curve_corners(lifted, closed, deviation, part.stop_turn)
                stops = _nearest(points, vertices[stop])
                if closed and len(stops):  # a loop welded stop-turn-go starts at the corner nearest its seam
                    points = np.roll(points, -stops[0], axis=0)
                    stops = np.sort((stops - stops[0]) % len(points))
                corners[k, r] = stops
                found[k, r] = [(int(np.argmin(np.linalg.norm(points - v, axis=1))),
                                Corner(tuple(float(c) for c in v), round(float(np.degrees(t)), 3), float(radius), bool(at_stop)))
                               for v, t, radius, at_stop in zip(vertices, turns, radii, stop)]
                tracks[r].append((k, Curve(points, closed)))
                beads[k, r] = (g, j, stepover)
    passes = {}  # (level, track) -> (curve, normals)
    for r, track in enumerate(tracks):
        normals = growth_directions([c for _, c in track], above if len(tracks) == 1 else None, GROWTH_WINDOW * part.bead_width)
        passes.update({(level, r): (c, n) for (level, c), n in zip(track, normals) if level >= 0})
    layers, end, sides = [], None, _Sides(len(tracks), part.bead_width)
    for k in range(len(tops)):
        below = tops[k - 1] if k else PLATE
        groups = {}
        for (level, r), (g, j, _) in sorted(beads.items()):
            if level == k:
                groups.setdefault(g, []).append((j, r))
        ordered = [[r for _, r in sorted(members, reverse=k % 2 == 1)] for members in groups.values()]
        for group in _shortest_travel(ordered, [passes[k, r][0] for r in sum(ordered, [])], end):
            for r in group:
                curve, normals = passes[k, r]
                thickness = below.distance_along(curve.points, normals)
                for region, piece, closed in sides.passes(r, curve, corners[k, r]):  # one, or one per side
                    on_it = set(np.arange(len(curve.points))[piece])
                    layers.append(Layer(len(layers), curve.points[piece], normals[piece], thickness[piece],
                                        closed=closed, base=k < part.base_layers, level=k, region=region,
                                        stepover=beads[k, r][2], corners=tuple(c for i, c in found[k, r] if i in on_it)))
                end = curve.points[0] if curve.closed else curve.points[-1]
    return layers


def _nearest(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Sorted indices of the points nearest each target (k, 3)."""
    if not len(targets):
        return np.zeros(0, dtype=int)
    return np.unique([int(np.argmin(np.linalg.norm(points - t, axis=1))) for t in targets])


class _Sides:
    """The weld passes of a track's curve at one level: the whole curve, or with stop-turn-go corners, one
    open pass per side between them (in travel order, each ending where the next starts), each side a track
    of its own that continues the side of the level below whose middle is nearest (within 2 bead widths)."""

    def __init__(self, first_free: int, bead_width: float):
        self.next_id, self.bead_width = first_free, bead_width
        self.middles: dict[int, list[tuple[int, np.ndarray]]] = {}  # track -> its sides' (region, middle)

    def passes(self, track: int, curve: Curve, stops: np.ndarray):
        n = len(curve.points)
        if not len(stops):
            return [(track, slice(None), curve.closed)]
        cuts = list(stops) + ([n] if curve.closed else [])
        if not curve.closed:
            cuts = [0] + [c for c in cuts if 0 < c < n - 1] + [n - 1]
        out, previous, now = [], self.middles.get(track, []), []
        for a, b in zip(cuts[:-1], cuts[1:]):
            index = np.arange(a, b + 1) % n  # (a loop's last side ends at its start)
            middle = curve.points[index[len(index) // 2]]
            near = [(np.linalg.norm(m - middle), region) for region, m in previous if region not in {r for r, _ in now}]
            region = min(near)[1] if near and min(near)[0] < 2 * self.bead_width else None
            if region is None:
                region, self.next_id = self.next_id, self.next_id + 1
            now.append((region, middle))
            out.append((region, index, False))
        self.middles[track] = now
        return out


def _without_crowding(loop: np.ndarray, spacing: float) -> np.ndarray:
    """The loop without points closer than a twentieth of `spacing` (m) to the point before them (the
    point where a loop was restarted may land next to a sample)."""
    step = np.linalg.norm(np.diff(np.vstack([loop, loop[:1]]), axis=0), axis=1)
    keep = np.concatenate([[True], step[:-1] >= spacing / 20])
    if step[-1] < spacing / 20 and len(loop) > 3:
        keep[-1] = False
    return loop[keep]


def _continued_track(points: np.ndarray, tracks, level: int, bead_width: float) -> Optional[int]:
    """The track whose curve one level below this curve lies on (mean distance within a bead width; the
    nearest of several), or None."""
    best, best_distance = None, bead_width
    for r, track in enumerate(tracks):
        if not track or track[-1][0] != level - 1:
            continue
        curve = track[-1][1]
        sample = points[:: max(1, len(points) // 32)]  # (a mean distance: a few dozen points tell it)
        distance = float(np.mean(np.linalg.norm(sample - closest_points(sample, curve.points, curve.closed), axis=1)))
        if distance < best_distance:
            best, best_distance = r, distance
    return best


def _shortest_travel(groups: list[list[int]], curves: list[Curve], end: Optional[np.ndarray]):
    """The groups (lists of tracks, each welded in its order) of one level in travel order: each next the one
    whose first curve starts nearest the last one's end (the first: nearest `end`, the end of the level
    below; with none, the one starting at the smallest x, y). `curves`: the curves of the tracks, in the
    order of the groups' tracks."""
    curve_of = dict(zip(sum(groups, []), curves))
    start = lambda group: curve_of[group[0]].points[0]  # noqa: E731
    left = list(groups)
    while left:
        if end is None:
            i = min(range(len(left)), key=lambda j: tuple(start(left[j])[:2]))
        else:
            i = min(range(len(left)), key=lambda j: float(np.linalg.norm(start(left[j]) - end)))
        group = left.pop(i)
        yield group
        last = curve_of[group[-1]]
        end = last.points[0] if last.closed else last.points[-1]


def section_beads(part: Part, cut: HeightPlane, where: str, below: Sequence[tuple[np.ndarray, np.ndarray]] = ()
                  ) -> list[list[tuple[np.ndarray, bool, float]]]:
    """Per region of the part's section by the plane `cut`: its beads (points (m, 3), closed, stepover): the
    medial curve of a region at most MAX_WIDTH_BEADS bead widths thick (stepover 1; a branched one, a T or a
    Y: its longest centre line, or the one continuing an open curve of the level below (`below`: their
    (start, end) points, m, part frame), then one bead per arm from the first bead's edge), else a contour
    fill of beads `part.stepover_ratio` bead widths apart, outside in. Raises InvalidInput if the section is
    empty."""
    bead = part.bead_width
    regions, to_3D = section_regions(part.mesh, cut, min_area=(0.1 * bead) ** 2)
    if not regions:
        raise InvalidInput(f"{where}: the section at {cut.describe()} is empty (a gap or an overhang in the part?)")

    def lifted(points2d):
        flat = np.column_stack([points2d, np.zeros(len(points2d)), np.ones(len(points2d))])
        return (flat @ to_3D.T)[:, :3]

    to_plane = np.linalg.inv(to_3D)

    def flat(point):  # a point (3,) m of the part frame in the section plane's coordinates (2,)
        return (to_plane @ np.append(point, 1.0))[:2]

    sections = []
    for i, region in enumerate(regions):
        at = cut.describe() + (f" (region {i} of {len(regions)})" if len(regions) > 1 else "")
        if region.buffer(-MAX_WIDTH_BEADS * bead / 2).is_empty:  # at most 1.5 beads wide: one on its centre line
            medial = medial_curves(region, bead / SAMPLES_PER_BEAD, where=f"{where} ({at})",  # (a T: one per arm)
                                   previous=[(flat(start), flat(end)) for start, end in below])
            if medial[0].width <= MAX_WIDTH_BEADS * bead:
                sections.append([(lifted(curve.points), curve.closed, 1.0) for curve in medial])
                continue
        fill = contour_beads(region, bead, part.stepover_ratio, f"{where} ({at})")
        if not fill:  # (a wall about one bead wide that widens past 1.5 beads only locally: a fold, a bulge)
            c = np.asarray(region.representative_point().coords[0]) / MM
            raise InvalidInput(f"{where} ({at}): no bead fits the region around ({c[0]:.1f}, {c[1]:.1f}) mm in the "
                               f"section plane: it is wider than {MAX_WIDTH_BEADS:g} bead widths only in places, too "
                               "thin for a bead inside its outline; another bead_width_mm would change it")
        sections.append([(lifted(points), closed, part.stepover_ratio) for points, closed in fill])
    return sections


def section_curve(part: Part, cut: HeightPlane, where: str) -> tuple[np.ndarray, bool]:
    """The medial curve of a section that must be one region one bead wide (helical slicing), and whether it
    is closed."""
    sections = section_beads(part, cut, where)
    if len(sections) > 1 or len(sections[0]) > 1:
        what = f"{len(sections)} separate regions" if len(sections) > 1 else f"a region {len(sections[0])} beads wide"
        raise InvalidInput(f"{where}: the section at {cut.describe()} has {what}; a helix follows one one-bead tube")
    points, closed, _ = sections[0][0]
    return points, closed


def lift(points: np.ndarray, top: HeightPlane, below: Sequence[Curve]) -> np.ndarray:
    """Move curve points onto the plane `top` along the wall's growth direction, estimated over a whole
    layer: from the curve two below to the curve just below (straight up without two curves below; the
    section is often too close to the curve just below for a direction from it). Points already on `top`
    stay."""
    if np.allclose(top.height(points), points[:, 2], rtol=0, atol=1e-12):
        return points
    if len(below) < 2:
        return top.onto(points)
    near = closest_points(points, below[-1].points, below[-1].closed)
    d = near - closest_points(near, below[-2].points, below[-2].closed)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return points - top.distance_along(points, d)[:, None] * d


def travel_order(points: np.ndarray, closed: bool, index: int, seam_angle: float,
                 previous_start: Optional[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Order a layer's curve for travel; returns (points, canonical start for the next layer).

    Loops: counter-clockwise (seen from +z) on even layers, clockwise on odd ones, starting at the seam
    angle. Open curves: the canonical direction starts at the end nearest the previous layer's canonical
    start (layer 0: the end with the smaller x, then y); even layers travel it, odd layers reverse it.
    """
    if closed:
        return start_at_angle(orient_loop(points, counter_clockwise=index % 2 == 0), seam_angle), None
    a, b = points[0], points[-1]
    if previous_start is None:
        flip = (b[0], b[1]) < (a[0], a[1])
    else:
        flip = np.linalg.norm(b - previous_start) < np.linalg.norm(a - previous_start)
    canonical = points[::-1] if flip else points
    return (canonical[::-1] if index % 2 else canonical).copy(), canonical[0]


def growth_directions(curves: Sequence[Curve], above: Optional[Curve] = None, window: float = 0.0) -> list[np.ndarray]:
    """Per-point unit build direction of each curve: towards the closest point of the next curve (the last
    one: away from the previous curve), the median over `window` (m) of the curve (where two blended corners
    differ a little, the closest points jump: the wall does not lean there), without its component along the
    curve tangent."""
    out = []
    for k, curve in enumerate(curves):
        after = curves[k + 1] if k + 1 < len(curves) else above
        if after is not None:
            d = closest_points(curve.points, after.points, after.closed) - curve.points
        elif k > 0:
            d = curve.points - closest_points(curve.points, curves[k - 1].points, curves[k - 1].closed)
        else:
            d = np.tile([0.0, 0.0, 1.0], (len(curve.points), 1))
        out.append(perpendicular_unit(averaged_along(d, curve, window), tangents(curve.points, curve.closed)))
    return out


def averaged_along(values: np.ndarray, curve: Curve, window: float) -> np.ndarray:
    """values (n, k) at the curve's points: each the median of the points within window / 2 (m, by arclength)
    on either side (a loop wraps round, an open curve's window shrinks to fit at its ends; a median, so a
    short stretch where two blended corners differ does not tilt its neighbours); window 0: as given."""
    if window <= 0 or len(values) < 3:
        return values
    s = arclength(curve.points, curve.closed)
    total, s = s[-1], s[:len(curve.points)]
    if curve.closed:
        s_all, v_all = np.concatenate([s - total, s, s + total]), np.vstack([values] * 3)
    else:
        s_all, v_all = s, values
    half = np.full(len(s), window / 2) if curve.closed else np.minimum(window / 2, np.minimum(s, s[-1] - s))
    lo = np.searchsorted(s_all, s - half - 1e-12, side="left")
    hi = np.searchsorted(s_all, s + half + 1e-12, side="right")
    return np.array([np.median(v_all[a:b], axis=0) for a, b in zip(lo, hi)])


def perpendicular_unit(d: np.ndarray, t: np.ndarray) -> np.ndarray:
    """d without its component along the unit tangents t, normalised (+z, made perpendicular, if nothing is
    left)."""
    n = d - np.einsum("ij,ij->i", d, t)[:, None] * t
    norm = np.linalg.norm(n, axis=1)
    flat = norm < 1e-12
    if flat.any():
        up = np.array([0.0, 0.0, 1.0]) - t[flat, 2:3] * t[flat]
        n[flat], norm[flat] = up, np.linalg.norm(up, axis=1)
    return n / norm[:, None]
