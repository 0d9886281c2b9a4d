"""Torch speed update (the control law of scan-n-print).

Step-wise: per layer, the measured height per segment -> speeds for the next layer, as a constrained smoothing
QP in u = ln v (terms.py, qp.py; cvxpy with Parameters, and OSQP's own API as the fast path), or the paper's
direct inversion (direct.py) behind the same interface. Continuous: a look-ahead buffer of heights keyed by
path position and a speed command at the torch position at the scan rate (continuous.py).
"""

from .continuous import (
    ContinuousSettings,
    ContinuousSpeedController,
    LookAheadBuffer,
    SpeedCommand,
)
from .direct import direct_inversion
from .qp import (
    METHODS,
    LoadedLayer,
    SpeedQP,
    SpeedUpdater,
    build_speed_qp,
    solve_speed_update,
)
from .terms import AccelerationCap, HeightTracking, Smoothness, SpeedCap, speed_terms
from .values import (
    EDGE_LENGTH,
    SegmentedLayer,
    SegmentFlag,
    SpeedCaps,
    SpeedSettings,
    SpeedUpdate,
    SpeedUpdateInput,
)

__all__ = [
    "EDGE_LENGTH",
    "METHODS",
    "AccelerationCap",
    "ContinuousSettings",
    "ContinuousSpeedController",
    "HeightTracking",
    "LoadedLayer",
    "LookAheadBuffer",
    "SegmentFlag",
    "SegmentedLayer",
    "Smoothness",
    "SpeedCap",
    "SpeedCaps",
    "SpeedCommand",
    "SpeedQP",
    "SpeedSettings",
    "SpeedUpdate",
    "SpeedUpdateInput",
    "SpeedUpdater",
    "build_speed_qp",
    "direct_inversion",
    "solve_speed_update",
    "speed_terms",
]
