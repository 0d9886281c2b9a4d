"""Helical slicing (continuous mode): planar base loops, then one helix climbing one layer height per turn.

The mid loop of the tube's section is taken at every turn boundary z_j = z_base + j dh (j = 0..turns), each
loop oriented like the helix and started at the seam angle, with the same number of uniform samples. Turn j
blends loop j into loop j+1 along the turn while z rises linearly from z_j to z_j+1, so the path is
continuous even where the tube's section changes with height. It runs from the base top to the part top;
by convention its thickness is the layer height everywhere (on the first turn the bead lands on the flat base
top, so the real deposit ramps up there: a start transient of continuous mode).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidInput
from ..part import Part
from .curves import arclength, orient_loop, resample, start_at_angle, tangents
from .layer import Layer
from .planar import base_tops, layers_above_base
from .section import HeightPlane
from .stack import Curve, lift, perpendicular_unit, section_curve, stack_layers

BLEND_SAMPLES_PER_SPACING = 4  # loop samples per point spacing when blending turn to turn


def helical_layers(part: Part) -> list[Layer]:
    where = f"part {part.name!r}"
    dh, seam = part.layer_height, part.slicing.seam_angle
    base = base_tops(part)
    z_base = base[-1].z0 if base else 0.0
    turns = layers_above_base(part, dh)
    counter_clockwise = part.base_layers % 2 == 0  # the helix is layer `base_layers`; directions alternate
    heights = z_base + dh * np.arange(turns + 1)
    loops = []
    for j, z in enumerate(heights):
        cut = HeightPlane(float(np.clip(z, dh / 2, part.height - dh / 2)))
        points, closed = section_curve(part, cut, f"{where}: helix turn {j}")
        if not closed:
            raise InvalidInput(f"{where}: helical slicing needs a tube (an annular section); the section at "
                               f"{cut.describe()} is an open wall")
        points = lift(points, HeightPlane(float(z)), [Curve(loop, True) for loop in loops[-2:]])
        loops.append(start_at_angle(orient_loop(points, counter_clockwise), seam))
    perimeter = max(arclength(loop, closed=True)[-1] for loop in loops)
    samples = max(64, math.ceil(perimeter / (part.point_spacing / BLEND_SAMPLES_PER_SPACING)))
    rings = np.stack([resample(loop, arclength(loop, closed=True)[-1] / samples, closed=True) for loop in loops])
    u = np.arange(samples)[:, None] / samples
    turns_dense = [(1 - u) * rings[j] + u * rings[j + 1] for j in range(turns)]
    dense = np.vstack(turns_dense + [rings[-1][:1]])
    c_dense = np.concatenate([j + u[:, 0] for j in range(turns)] + [[float(turns)]])
    dense[:, 2] = z_base + dh * c_dense
    points = resample(dense, part.point_spacing)
    c = (points[:, 2] - z_base) / dh
    normals = perpendicular_unit(_towards_next_turn(points, c, dense, c_dense, turns), tangents(points))
    helix = Layer(part.base_layers, points, normals, np.full(len(points), dh), helical=True)
    above = Curve(rings[1], closed=True)  # one layer height above the base top
    return (stack_layers(part, base, base, above=above) if base else []) + [helix]


def _towards_next_turn(points, c, dense, c_dense, turns) -> np.ndarray:
    """Vector from each helix point to the helix one turn later (last turn: from the turn before)."""
    def at(cc):
        return np.column_stack([np.interp(cc, c_dense, dense[:, k]) for k in range(3)])

    d = np.zeros_like(points)
    ahead = c + 1 <= turns
    behind = ~ahead & (c - 1 >= 0)
    d[ahead] = at(c[ahead] + 1) - points[ahead]
    d[behind] = points[behind] - at(c[behind] - 1)
    return d
