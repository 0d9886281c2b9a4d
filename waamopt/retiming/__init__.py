"""Retiming: JointPath (+ SpeedProfile) -> Trajectory with TOPP-RA, verified on a dense time sampling.

toppra is imported lazily (its import costs ~1.4 s because it loads pyplot).
"""

from .retime import RetimingProblem, build_retiming, retime
from .settings import RetimingSettings
from .trajectory import PathGeometry, RetimingReport, Trajectory
from .verify import relative_speed, verify

__all__ = [
    "PathGeometry",
    "RetimingProblem",
    "RetimingReport",
    "RetimingSettings",
    "Trajectory",
    "build_retiming",
    "relative_speed",
    "retime",
    "verify",
]
