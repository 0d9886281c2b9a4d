"""The plan: its typed model (`Plan`, `PlanStep`, `MotionKind`), the planners that make it (`plan_part`:
sequencing and routing, step-wise, continuous) and its folder format (`plan.folder`)."""

from ..paths import MotionKind
from .model import Plan, PlanScene, PlanStep, SceneStep
from .planner import plan_part, speed_settings

__all__ = ["MotionKind", "Plan", "PlanScene", "PlanStep", "SceneStep", "plan_part", "speed_settings"]
