"""Non-planar slicing: a fan of planes from the horizontal base top to the part's (sloped) top face.

The top face is fitted with a plane z = a + b x + c y; layer j of N has the top surface
z = (1 - j/N) z_base + (j/N) (a + b x + c y). All these planes share the horizontal line where the base top
meets the top plane (the hinge), so the layers are not parallel: the thickness grows linearly with the height
left above the base, thin at the short end and thick at the tall end, and the last layer follows the top.
N is chosen so the mean thickness is the desired layer height, as closely as thickness_range allows.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import trimesh

from ..errors import InvalidInput
from ..part import Part
from ..units import MM
from .layer import Layer
from .planar import base_tops, with_last_cut_inside
from .section import HeightPlane
from .stack import stack_layers


def fit_top_plane(mesh: trimesh.Trimesh, max_angle: float, above: float, where: str) -> tuple[HeightPlane, float, np.ndarray]:
    """Least-squares plane (area weighted) through the up-facing faces (normal within max_angle rad of +z)
    above z = `above` (m); returns the plane, the largest distance (m, along z) of their vertices to it, and
    the mask of those faces."""
    up = (mesh.face_normals[:, 2] >= math.cos(max_angle)) & (mesh.triangles_center[:, 2] > above)
    if not up.any():
        raise InvalidInput(f"{where}: no up-facing top face above the base for the non-planar layers to follow")
    centres, weights = mesh.triangles_center[up], np.sqrt(mesh.area_faces[up])
    design = np.column_stack([np.ones(len(centres)), centres[:, 0], centres[:, 1]])
    coeffs = np.linalg.lstsq(design * weights[:, None], centres[:, 2] * weights, rcond=None)[0]
    plane = HeightPlane(*coeffs)
    vertices = mesh.vertices[np.unique(mesh.faces[up])]
    return plane, float(np.abs(vertices[:, 2] - plane.height(vertices)).max()), up


def fan_count(span_min: float, span_max: float, span_mean: float, layer_height: float, thickness_range) -> int:
    """Number of fan layers for heights above the base between span_min and span_max (mean span_mean), m:
    the mean thickness span_mean / N nearest the layer height with every thickness span / N in range (if
    any such N exists; otherwise the nearest to the layer height, and the thickness check reports it)."""
    lo_t, hi_t = thickness_range
    ideal = max(1, round(span_mean / layer_height))
    lo, hi = max(1, math.ceil(span_max / hi_t - 1e-9)), math.floor(span_min / lo_t + 1e-9)
    return min(max(ideal, lo), hi) if lo <= hi else ideal


def fan_layers(part: Part, thickness_range) -> list[Layer]:
    """Planar base layers, then the fan of planes up to the fitted top (thickness_range (m) sets the count)."""
    where = f"part {part.name!r}"
    base = base_tops(part)
    z_base = base[-1].z0 if base else 0.0
    top, residual, up = fit_top_plane(part.mesh, part.slicing.top_face_max_angle, z_base, where)
    if residual > part.layer_height / 2:
        warnings.warn(f"{where}: the top face is not planar (up to {residual / MM:.2f} mm off the fitted plane); "
                      "the last non-planar layer follows the plane", stacklevel=3)
    span = top.height(part.mesh.vertices) - z_base
    if span.min() <= 0:
        raise InvalidInput(f"{where}: the fitted top ({top.describe()}) dips to the base top "
                           f"({z_base / MM:.2f} mm) within the footprint")
    mean_span = float(np.average(top.height(part.mesh.triangles_center[up]) - z_base, weights=part.mesh.area_faces[up]))
    count = fan_count(float(span.min()), float(span.max()), mean_span, part.layer_height, thickness_range)
    layers = _fan(part, base, top, count)
    # The thickness along the build direction exceeds the vertical gap where the wall leans (a twisted blade's
    # tips): recount with the spans the first try really deposits (thickness x count), re-slice if it changes.
    t = np.concatenate([layer.thickness for layer in layers[len(base):]]) * count
    recount = fan_count(float(t.min()), float(t.max()), float(t.mean()), part.layer_height, thickness_range)
    return layers if recount == count else _fan(part, base, top, recount)


def _fan(part: Part, base: list[HeightPlane], top: HeightPlane, count: int) -> list[Layer]:
    start = HeightPlane(base[-1].z0 if base else 0.0)
    tops = base + [start.blend(top, j / count) for j in range(1, count + 1)]
    return stack_layers(part, tops, with_last_cut_inside(tops, part.height))
