"""Settings of the redundancy NLPs (tolerances in deg, margins, weights): plain data, light to import (the
problem file is read without loading CasADi)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, Optional


@dataclass(frozen=True)
class ResolutionSettings:
    """Tolerances (deg), margins and weights of the redundancy NLPs."""

    gravity_tolerance_deg: float = 1.0  # build direction vs world up
    torch_tolerance_deg: float = 1.0  # torch axis vs world down
    scan_view_tolerance_deg: float = 3.0  # scanner z vs -normal
    scan_line_tolerance_deg: float = 15.0  # laser line vs perpendicular to travel (a 40-60 mm line still crosses the bead)
    limit_margin_deg: float = 2.0  # joints stay this far inside their limits
    velocity_derate: float = 0.8  # fraction of each joint's speed limit usable on the path
    weight_velocity: float = 1.0
    weight_acceleration: float = 1.0e3  # second differences are tiny at welding speeds: weigh them up
    weight_alignment: float = 10.0
    weight_centering: float = 1e-3
    positioner_motion_weight: float = 10.0  # relative cost of positioner joint speed
    scan_positioner_rest_weight: float = 1.0  # scans keep the positioner near its q_start
    arm_still_weight: float = 0.0  # > 0: the tool's arm stays put along a path (the positioner turns the part)
    separation_margin_mm: Optional[float] = None  # keep the two arms' wrists and tools apart (sphere proxies)
    weight_continuity: float = 0.01  # first point near the previous layer's last
    max_iterations: int = 500
    position_tolerance_mm: float = 0.01  # accepted residual after the solve
    # Welds. "aligned": the positioner follows the closed-form posture that turns the build directions up
    # (redundancy/alignment.py) and the NLP resolves R1 on it; the 8-axis NLP only where that fails.
    # "optimised": the 8-axis NLP, started from the aligned solution. "turning" (closed loops, helices): the
    # 8-axis NLP with the arms still and the positioner turning the part under them.
    positioner_mode: Literal["aligned", "optimised", "turning"] = "aligned"


def turning(settings: ResolutionSettings) -> ResolutionSettings:
    """Settings for closed loops and helices: the arms stay put, the positioner turns the part under them."""
    return replace(settings, positioner_motion_weight=0.01, arm_still_weight=10.0, scan_positioner_rest_weight=0.0,
                   positioner_mode="turning")
