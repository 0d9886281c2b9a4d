"""Settings of the retiming stage (SI units)."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import InvalidInput


@dataclass(frozen=True)
class RetimingSettings:
    """How a JointPath is timed and checked.

    grid_spacing (m): TOPP-RA grid spacing along s for weld and scan paths (speed changes are added to the
      grid); the grid has at least `min_gridpoints`, at least `gridpoints_per_sample` intervals per path
      sample interval, and at most `max_gridpoints` points.
    refine_fractions: extra gridpoints at these fractions of the spacing on both sides of every speed change
      and path end (weld/scan), so speed changes can be as short as the joint accelerations allow.
    move_gridpoints: grid size for approach / retract / move paths (s is a 0..1 parameter).
    derate: fraction of the joint limits handed to TOPP-RA on the first attempt (the margin for the excess
      between grid points).
    move_speed_factor: fraction of the joint velocity and acceleration limits that moves may use.
    sample_period (s): dense time sampling stored on the Trajectory and used for verification.
    tolerance: relative excess of a limit (measured on the dense sampling) that triggers a further derating.
    max_attempts: bound on the derate-and-retime loop.
    transition_length (m): distance from a speed change or a path end inside which the speed is not compared
      with the command; it grows to cover the distance needed to change speed at the path's acceleration
      capability, rounded out to the gridpoints.
    shortfall_tolerance: relative speed deficit of a segment below which it counts as met (shortfall 0).
    """

    grid_spacing: float = 1e-3
    min_gridpoints: int = 30
    max_gridpoints: int = 4000
    gridpoints_per_sample: int = 1
    refine_fractions: tuple[float, ...] = (0.02, 0.1, 0.3)
    move_gridpoints: int = 50
    derate: float = 0.95
    move_speed_factor: float = 0.3
    sample_period: float = 2e-3
    tolerance: float = 0.01
    max_attempts: int = 4
    transition_length: float = 1e-3
    shortfall_tolerance: float = 1e-3

    def __post_init__(self):
        positive = ("grid_spacing", "sample_period", "tolerance", "transition_length", "shortfall_tolerance")
        for name in positive:
            value = getattr(self, name)
            if not (value > 0 and value < float("inf")):
                raise InvalidInput(f"retiming settings: {name} must be finite and > 0, got {value}")
        for name in ("derate", "move_speed_factor"):
            value = getattr(self, name)
            if not (0 < value <= 1):
                raise InvalidInput(f"retiming settings: {name} must be in (0, 1], got {value}")
        for name, low in (("min_gridpoints", 2), ("max_gridpoints", 2), ("move_gridpoints", 2),
                          ("gridpoints_per_sample", 1), ("max_attempts", 1)):
            value = getattr(self, name)
            if int(value) != value or value < low:
                raise InvalidInput(f"retiming settings: {name} must be an integer >= {low}, got {value}")
        if any(not (0 < f < 0.5) for f in self.refine_fractions):
            raise InvalidInput(f"retiming settings: refine_fractions must lie in (0, 0.5), got {self.refine_fractions}")
        if self.max_gridpoints < self.min_gridpoints:
            raise InvalidInput(
                f"retiming settings: max_gridpoints ({self.max_gridpoints}) < min_gridpoints ({self.min_gridpoints})")
