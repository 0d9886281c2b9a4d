"""The ground floor: unit factors and array helpers every stage shares (imports nothing from waamopt).

SI inside (m, rad, s); millimetres only at the edges: `x_mm * MM` is metres, `x / MM` millimetres.
"""

from __future__ import annotations

import numpy as np

MM = 1e-3  # metres per millimetre
MM_PER_M = 1e3  # millimetres per metre (x_mm / MM_PER_M is metres, not always to the last bit x_mm * MM)


def frozen_array(values) -> np.ndarray:
    """A read-only float copy of `values`: arrays held by immutable values cannot be changed in place."""
    array = np.array(values, dtype=float)
    array.flags.writeable = False
    return array
