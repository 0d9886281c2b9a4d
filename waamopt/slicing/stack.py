"""Layers on a stack of layer surfaces (planes): section, medial curve, travel order, normals, thickness.

Shared by planar and non-planar (fan) slicing, and by the base layers of helical slicing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..errors import InvalidInput
from ..part import Part
from .corners import blend_corners
from .curves import closest_points, orient_loop, resample, start_at_angle, tangents
from .layer import Layer
from .medial import medial_curve
from .section import HeightPlane, section_regions

PLATE = HeightPlane(0.0)  # top of the build plate in the placed part frame
MAX_WIDTH_BEADS = 1.5  # a section wider than this many bead widths cannot be one bead
SAMPLES_PER_BEAD = 8  # boundary samples per bead width for the medial curve


@dataclass(frozen=True, eq=False)
class Curve:
    """A weld curve (n, 3) m in travel order; closed: a loop."""

    points: np.ndarray
    closed: bool


def stack_layers(part: Part, tops: Sequence[HeightPlane], cuts: Sequence[HeightPlane],
                 above: Optional[Curve] = None) -> list[Layer]:
    """Layers 0..len(tops)-1: layer k's curve is the medial curve of the section by cuts[k], lifted onto
    tops[k] (the top of its bead) where the two differ; its thickness is measured back to tops[k-1] (the plate
    for k = 0). `above`: the curve after the last one (e.g. the helix), for the last layer's build direction."""
    curves, start = [], None
    for k, (top, cut) in enumerate(zip(tops, cuts)):
        points, closed = section_curve(part, cut, f"part {part.name!r}: layer {k}")
        points = lift(points, top, curves)
        points, start = travel_order(points, closed, k, part.slicing.seam_angle, start)
        points = blend_corners(points, closed, part.corner_deviation_ratio * part.bead_width, part.point_spacing)
        curves.append(Curve(points, closed))
    layers = []
    for k, (curve, normals) in enumerate(zip(curves, growth_directions(curves, above))):
        below = tops[k - 1] if k else PLATE
        thickness = below.distance_along(curve.points, normals)
        layers.append(Layer(k, curve.points, normals, thickness, closed=curve.closed, base=k < part.base_layers))
    return layers


def section_curve(part: Part, cut: HeightPlane, where: str) -> tuple[np.ndarray, bool]:
    """The medial curve (m, 3) of the part's section by the plane `cut`, and whether it is closed."""
    bead = part.bead_width
    regions, to_3D = section_regions(part.mesh, cut, min_area=(0.1 * bead) ** 2)
    if not regions:
        raise InvalidInput(f"{where}: the section at {cut.describe()} is empty (a gap or an overhang in the part?)")
    if len(regions) > 1:
        raise InvalidInput(f"{where}: the section at {cut.describe()} has {len(regions)} separate regions; "
                           "one bead welds one connected wall")
    medial = medial_curve(regions[0], bead / SAMPLES_PER_BEAD, where=f"{where} ({cut.describe()})")
    if medial.width > MAX_WIDTH_BEADS * bead:
        raise InvalidInput(
            f"{where}: the wall is {medial.width * 1e3:.1f} mm thick at {cut.describe()}, more than "
            f"{MAX_WIDTH_BEADS} bead widths ({MAX_WIDTH_BEADS * bead * 1e3:.1f} mm): not a one-bead wall"
        )
    flat = np.column_stack([medial.points, np.zeros(len(medial.points)), np.ones(len(medial.points))])
    return (flat @ to_3D.T)[:, :3], medial.closed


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


def growth_directions(curves: Sequence[Curve], above: Optional[Curve] = None) -> list[np.ndarray]:
    """Per-point unit build direction of each curve: towards the closest point of the next curve (the last
    one: away from the previous curve), without its component along the curve tangent."""
    out = []
    for k, curve in enumerate(curves):
        after = curves[k + 1] if k + 1 < len(curves) else above
        if after is not None:
            d = closest_points(curve.points, after.points, after.closed) - curve.points
        elif k > 0:
            d = curve.points - closest_points(curve.points, curves[k - 1].points, curves[k - 1].closed)
        else:
            d = np.tile([0.0, 0.0, 1.0], (len(curve.points), 1))
        out.append(perpendicular_unit(d, tangents(curve.points, curve.closed)))
    return out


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
