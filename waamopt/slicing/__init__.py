"""Slicing: a placed Part -> [Layer] (planar, non-planar fan, helical), one-bead weld curves on medial lines."""

from .layer import Layer
from .medial import MedialCurve, medial_curve
from .section import HeightPlane
from .slicer import slice_part

__all__ = ["HeightPlane", "Layer", "MedialCurve", "medial_curve", "slice_part"]
