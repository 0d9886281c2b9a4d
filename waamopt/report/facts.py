"""What the plots and the view read off a plan: the plan clock (when each motion starts, the joints at any
plan time) and the layers deposited before each motion (what the planner checked it against). `plan`: a
plan.Plan or plan.PlanScene (both have `name`, `cell` and `steps`)."""

from __future__ import annotations

from typing import Union

import numpy as np

from ..errors import InvalidInput
from ..paths import MotionKind
from ..plan import Plan, PlanScene
from ..plan.model import plan_clock


def step_starts(plan: Union[Plan, PlanScene]) -> np.ndarray:
    """Start time (s) of every step on the plan clock, plus the end of the plan: (len(steps) + 1,)."""
    return plan_clock(plan.steps)


def joints_at(plan: Union[Plan, PlanScene], times) -> tuple[np.ndarray, np.ndarray]:
    """Joint values (k, n_joints) rad at plan times (k,) s (clipped to the plan), and the index (k,) of the
    step each time falls in (a time on a boundary belongs to the step that starts there)."""
    if not plan.steps:
        raise InvalidInput(f"plan of {plan.name!r} has no motions")
    times = np.clip(np.asarray(times, dtype=float), 0.0, None)
    starts = step_starts(plan)
    index = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(plan.steps) - 1)
    q = np.empty((len(times), plan.cell.n_joints))
    for i in np.unique(index):
        rows = index == i
        q[rows] = plan.steps[i].trajectory.at(times[rows] - starts[i])
    return q, index


def layers_before(plan: Union[Plan, PlanScene]) -> list[tuple[int, ...]]:
    """For every step, the layer indices deposited before it starts: a layer counts once its weld step is
    over (so a layer's approach and weld see the layers below it; its retract and scan see it too)."""
    done: list[int] = []
    before = []
    for step in plan.steps:
        before.append(tuple(done))
        if step.kind is MotionKind.WELD:
            done.append(step.layer)
    return before

