"""slice_part: a placed Part -> its layers, with the depositable-thickness checks every method shares."""

from __future__ import annotations

import numpy as np

from ..errors import InvalidInput
from ..part import HelicalSlicing, NonplanarSlicing, Part, PlanarSlicing
from ..units import MM
from .curves import closest_points
from .fan import fan_layers
from .helical import helical_layers
from .layer import Layer
from .planar import planar_layers

_TOL = 1e-9  # m: thickness rounding allowance at the range ends


def slice_part(part: Part, thickness_range: tuple[float, float]) -> tuple[Layer, ...]:
    """Layers of a placed part, in its frame (m), numbered from 0, base layers first.

    thickness_range (m): (min, max) layer thickness the deposition model can deposit at the allowed speeds.
    Each layer's points lie on the top of its bead, in travel order (alternating layer to layer); normals are
    the local build directions and thickness the local distance to the previous layer's top along them.
    Raises InvalidInput naming the layer (and point) for a gap in the part, a section one bead cannot
    follow, or a thickness outside thickness_range.
    """
    lo, hi = (float(v) for v in thickness_range)
    if not 0 < lo < hi:
        raise InvalidInput(f"slice_part: thickness_range must be 0 < min < max (m), got {thickness_range}")
    where = f"part {part.name!r}"
    if not part.placed or abs(part.mesh.bounds[0, 2]) > 1e-9:
        raise InvalidInput(f"{where}: not placed on the build plate (bottom at z = 0): call place() first")
    checks = [("layer_height_mm", part.layer_height, f"layers {part.base_layers}..")]
    if part.base_layers:
        checks.append(("base_layer_height_mm", part.base_layer_height, f"layers 0..{part.base_layers - 1}"))
    for key, value, layers in checks:
        if not lo - _TOL <= value <= hi + _TOL:
            raise InvalidInput(f"{where}: {key} = {value / MM:.3f} ({layers}) is outside the depositable "
                               f"thickness range [{lo / MM:.3f}, {hi / MM:.3f}] mm")
    if isinstance(part.slicing, PlanarSlicing):
        layers = planar_layers(part)
    elif isinstance(part.slicing, NonplanarSlicing):
        layers = fan_layers(part, (lo, hi))
    elif isinstance(part.slicing, HelicalSlicing):
        layers = helical_layers(part)
    else:
        raise InvalidInput(f"{where}: unknown slicing {part.slicing!r}")
    for layer in layers:
        bead = layer.thickness * layer.stepover  # what one bead must lay (a multi-bead layer's beads overlap)
        bad = np.flatnonzero((bead < lo - _TOL) | (bead > hi + _TOL))
        if len(bad):
            i = int(bad[np.argmax(np.abs(bead[bad] - (lo + hi) / 2))])
            p = layer.points[i] / MM
            overlap = (f" (a bead of a multi-bead layer lays thickness x stepover_ratio {layer.stepover:g} = "
                       f"{bead[i] / MM:.3f} mm)" if layer.stepover < 1 else "")
            hint = ("; another layer_height_mm (base_layer_height_mm for a base layer) in the part file or other "
                    "speed caps (process.speed_min_mm_s / speed_max_mm_s) would change it")
            if layer.level == part.base_layers and not np.allclose(part.build_axis, [0.0, 0.0, 1.0], atol=1e-9):
                hint = ("; the first layer on planes normal to planar.build_axis fills the wedge between the "
                        "horizontal base and them: a smaller tilt of planar.build_axis would change it")
            raise InvalidInput(
                f"{where}: {layer.name} point {i} at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) mm: thickness "
                f"{layer.thickness[i] / MM:.3f} mm{overlap} is outside the depositable range [{lo / MM:.3f}, "
                f"{hi / MM:.3f}] mm ({len(bad)} points of the layer are){hint}"
            )
    check_support(part, layers)
    return tuple(layers)


def check_support(part: Part, layers) -> None:
    """Every bead lands on the one below: going back from a layer's points along their build directions by
    their thickness ends on the layer below's curve, within `max_bead_offset_ratio` bead widths of it (the
    positioner turns each build direction up, so a part that leans is printed along its lean; a step out
    into the air is refused). Helical layers (their turns land on each other) and the first layer (on the
    plate) are not checked."""
    limit = part.max_bead_offset_ratio * part.bead_width
    for layer in layers:
        below = [b for b in layers if b.level == layer.level - 1 and not b.helical]
        if layer.helical or not below:
            continue
        foot = layer.points - layer.thickness[:, None] * layer.normals
        offset = np.min([np.linalg.norm(foot - closest_points(foot, b.points, b.closed), axis=1) for b in below], axis=0)
        i = int(np.argmax(offset))
        if offset[i] > limit:
            p = layer.points[i] / MM
            raise InvalidInput(
                f"part {part.name!r}: {layer.name} point {i} at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) mm sits "
                f"{offset[i] / MM:.2f} mm off the beads below, more than max_bead_offset_ratio = "
                f"{part.max_bead_offset_ratio:g} bead widths ({limit / MM:.2f} mm): an overhang with nothing "
                "under it (a larger max_bead_offset_ratio in the part file accepts it)")
