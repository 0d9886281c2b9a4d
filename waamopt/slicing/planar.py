"""Planar slicing: horizontal layers, base layers first, then layers of the desired height up to the top."""

from __future__ import annotations

import math

from ..errors import InvalidInput
from ..part import Part
from .layer import Layer
from .section import HeightPlane
from .stack import stack_layers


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
            f"part {part.name!r}: {part.height * 1e3:.2f} mm tall, no room for a layer of {height * 1e3:.2f} mm "
            f"above its {part.base_layers} base layers ({base * 1e3:.2f} mm)"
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
    """Uniform horizontal layers: the last layer's top is within half a layer of the part's top."""
    base = base_tops(part)
    z_base = base[-1].z0 if base else 0.0
    count = layers_above_base(part, part.layer_height)
    tops = base + [HeightPlane(z_base + j * part.layer_height) for j in range(1, count + 1)]
    return stack_layers(part, tops, with_last_cut_inside(tops, part.height))
