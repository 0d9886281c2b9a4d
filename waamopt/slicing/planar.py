"""Planar slicing: base layers first, then layers of the desired height up to the top, horizontal or normal
to a tilted build axis (a leaning part sliced along its lean, so that each bead lands square on the one
below and the positioner tilts the axis up)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidInput
from ..part import Part
from ..units import MM
from .layer import Layer
from .section import HeightPlane
from .stack import section_beads, stack_layers


def base_tops(part: Part) -> list[HeightPlane]:
    """Tops of the base layers: z = (k + 1) * base_layer_height."""
    return [HeightPlane((k + 1) * part.base_layer_height) for k in range(part.base_layers)]


def layers_above_base(part: Part, height: float) -> int:
    """How many layers of `height` (m) fill the part above its base: the rest / height rounded (a tie
    rounds down, so the last layer never sticks out by half a layer), at least one."""
    base = part.base_layers * part.base_layer_height
    count = math.ceil((part.height - base) / height - 0.5)
    if count < 1:
        raise InvalidInput(
            f"part {part.name!r}: {part.height / MM:.2f} mm tall, no room for a layer of {height / MM:.2f} mm "
            f"above its {part.base_layers} base layers ({base / MM:.2f} mm)"
        )
    return count


def with_last_cut_inside(tops: list[HeightPlane], ceiling: float = math.inf) -> list[HeightPlane]:
    """Section planes: each layer's top, but for the last layer (whose top may be at or above the part's
    top) the plane midway between the previous top and the last top, a horizontal one capped at `ceiling`
    (m, the part's top)."""
    below = tops[-2] if len(tops) > 1 else HeightPlane(0.0)
    last = tops[-1]
    if not (last.gx or last.gy):
        last = HeightPlane(min(last.z0, ceiling))
    return tops[:-1] + [below.blend(last, 0.5)]


def planar_layers(part: Part) -> list[Layer]:
    """Uniform layers on planes normal to the part's build axis, the last layer's top within half a layer of
    the part's top: horizontal by default, else `axis_tops` (a leaning part sliced along its lean)."""
    base = base_tops(part)
    z_base = base[-1].z0 if base else 0.0
    if np.allclose(part.build_axis, [0.0, 0.0, 1.0], atol=1e-9):
        count = layers_above_base(part, part.layer_height)
        tops = base + [HeightPlane(z_base + j * part.layer_height) for j in range(1, count + 1)]
    else:
        tops = base + axis_tops(part, z_base)
    return stack_layers(part, tops, with_last_cut_inside(tops, part.height))


def axis_tops(part: Part, z_base: float) -> list[HeightPlane]:
    """Layer tops above a horizontal base top at z_base (m), normal to the part's tilted build axis and
    `layer_height` apart along it: the first one layer height along the axis above the highest bead on the
    base top, the last within half a layer of the part's top along the axis (the mean of its faces that
    face within 60 deg of the axis, area weighted: the middle of a top cut square to the part's lean or
    not). The first layer fills the wedge between the base and the tilted planes (the slicer's thickness
    check refuses one the process cannot lay)."""
    axis, h = part.build_axis, part.layer_height
    footing = HeightPlane(z_base + 1e-6)  # just above the base top (on the plate: its bottom face)
    where = f"part {part.name!r} (planar.build_axis {list(np.round(axis, 4))})"
    beads = np.vstack([points for region in section_beads(part, footing, where) for points, _, _ in region])
    first = float((beads @ axis).max()) + h  # along the axis
    mesh = part.mesh
    facing = mesh.face_normals @ axis >= 0.5  # the top as seen along the axis: its faces within 60 deg of it
    top = (float(np.average(mesh.triangles_center[facing] @ axis, weights=mesh.area_faces[facing])) if facing.any()
           else float((mesh.vertices @ axis).max()))
    count = max(1, math.floor((top - first) / h + 0.5) + 1)
    return [HeightPlane((first + j * h) / axis[2], -axis[0] / axis[2], -axis[1] / axis[2]) for j in range(count)]
