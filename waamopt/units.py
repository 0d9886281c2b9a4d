"""The ground floor: unit factors and array helpers every stage shares (imports nothing from waamopt).

SI inside (m, rad, s); a value read in or written out in millimetres is converted here: `x_mm * MM` -> m,
`x / MM` -> mm.
"""

from __future__ import annotations

import numpy as np

MM = 1e-3  # metres per millimetre
MM_PER_M = 1e3  # millimetres per metre (x_mm / MM_PER_M: where a value was divided, not multiplied by MM)


def frozen_array(values) -> np.ndarray:
    """A read-only float copy of `values`: arrays held by immutable values cannot be changed in place."""
    array = np.array(values, dtype=float)
    array.flags.writeable = False
    return array
