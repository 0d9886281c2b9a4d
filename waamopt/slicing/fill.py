"""Multi-bead sections: a region wider than one bead filled with beads laid side by side.

Contour-parallel fill: bead i follows the region's boundary offset inwards by w/2 + i * p (w the bead width,
p = stepover * w the distance between neighbouring bead centres), as closed loops (one per ring of the offset:
around the outside and around every hole), while the offset region is at least a step wide; what is left
inside the last loops (a core thinner than a step, or one too narrow for another loop but wider than a bead)
gets one last bead on its centre line. Neighbouring beads
overlap by (1 - stepover) w. A bead laid p apart from its neighbour spreads the cross-section the deposition
model gives for a single-bead wall over p instead of w: the layer grows dh(v) / stepover
(`DepositionModel.overlapped`). Beads are returned outside in.
"""

from __future__ import annotations

import numpy as np
import shapely

from ..errors import InvalidInput
from .medial import medial_curve

MIN_AREA = 0.01  # pieces of an offset smaller than this many bead widths squared are dropped
SAMPLES_PER_BEAD = 8


def contour_beads(region: shapely.Polygon, bead_width: float, stepover: float,
                  where: str) -> list[tuple[np.ndarray, bool]]:
    """The bead curves (k, 2) m of a wide region in its plane coordinates, outside in, each with whether it
    is closed (see the module docstring)."""
    if not 0 < stepover <= 1:
        raise InvalidInput(f"{where}: stepover_ratio {stepover} must be in (0, 1]")
    step = stepover * bead_width
    beads: list[tuple[np.ndarray, bool]] = []
    inner = region.buffer(-bead_width / 2, join_style="mitre", mitre_limit=10.0)
    for _ in range(10_000):  # (bounded: every pass moves the offset inwards by a step)
        pieces = _pieces(inner, bead_width)
        if not pieces:
            break
        for piece in pieces:
            if piece.buffer(-step / 2).is_empty:  # thinner than a step: the last bead, on its centre line
                beads.append(_centre_line(piece, bead_width, where))
                continue
            for ring in (piece.exterior, *piece.interiors):
                beads.append((np.asarray(ring.coords)[:-1], True))
            # no room for another loop inside, but more than a bead between its sides: a bead down the middle
            if not _pieces(piece.buffer(-step), bead_width) and not piece.buffer(-bead_width / 2).is_empty:
                beads.append(_centre_line(piece, bead_width, where))
        inner = inner.buffer(-step, join_style="mitre", mitre_limit=10.0)
    return beads


def _pieces(geometry, bead_width: float) -> list:
    """The polygons of an offset region, slivers (below MIN_AREA bead widths squared) dropped."""
    return [p for p in getattr(geometry, "geoms", [geometry]) if not p.is_empty and p.area >= MIN_AREA * bead_width**2]


def _centre_line(piece, bead_width: float, where: str) -> tuple[np.ndarray, bool]:
    """The medial curve of a thin piece of the fill (points (k, 2) m, closed)."""
    width = 2 * piece.area / piece.length  # (a thin strip's mean width)
    spacing = min(bead_width / SAMPLES_PER_BEAD, max(width / 4, bead_width / 200))
    medial = medial_curve(piece, spacing, where=f"{where} (the core of a multi-bead fill)")
    return medial.points, medial.closed
