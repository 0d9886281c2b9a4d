"""Dense checks of a plan that the planner does not run on itself: each motion evaluated exactly every
millisecond (its own samples are every 2 ms), the weld's torch speed relative to the part by FK, and the
gravity alignment of every weld between its path samples."""

import numpy as np

from waamopt.retiming import relative_speed
from waamopt.slicing.curves import arclength

LIMIT_TOL = 0.01  # relative excess of a joint limit allowed (the retiming's own tolerance)
SPEED_TOL = 0.03  # relative torch speed error away from the ends of a weld (measured worst: 2.3 % on the star tube's 144 deg tips, 1.4 % on the square's 90 deg corners)
ALIGN_SLACK_DEG = 0.25  # alignment between path samples: the tolerance plus this


def assert_limits_hold_densely(plan, period=1e-3):
    cell = plan.cell
    for step in plan.steps:
        tr = step.trajectory
        q, qd, qdd = tr.evaluate(np.arange(0.0, tr.duration, period))
        moving = list(tr.moving)
        where = f"layer {step.layer} {step.kind}"
        assert np.all(cell.within_limits(q)), where
        assert np.all(np.abs(qd[:, moving]) <= cell.max_velocity[moving] * (1 + LIMIT_TOL)), where
        assert np.all(np.abs(qdd[:, moving]) <= cell.max_acceleration[moving] * (1 + LIMIT_TOL)), where


def weld_normals(layer, s):
    """The layer's build directions at path positions s (m) along its polyline (closed: back to the start)."""
    points, normals = np.asarray(layer.points), np.asarray(layer.normals)
    if layer.closed:
        points, normals = np.vstack([points, points[:1]]), np.vstack([normals, normals[:1]])
    along = arclength(points)
    n = np.column_stack([np.interp(s, along, normals[:, k]) for k in range(3)])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def assert_welds_follow_the_plan(plan, period=1e-3, edge=0.01):
    """Torch speed relative to the part (FK) within SPEED_TOL of the command away from the ends (`edge`, m);
    torch axis down and build direction up within the tolerances (+ ALIGN_SLACK_DEG) at every millisecond."""
    cell, settings = plan.cell, plan.problem.resolution_settings
    for step in (s for s in plan.steps if s.kind == "weld"):
        tr = step.trajectory
        layer = plan.layers[step.layer]
        v = relative_speed(tr, cell)
        command = tr.speeds.at(tr.s - tr.path.s[0])
        steady = (tr.s > tr.path.s[0] + edge) & (tr.s < tr.path.s[-1] - edge)
        if steady.any():  # (a pass shorter than two edges has no steady stretch)
            error = np.abs(v[steady] / command[steady] - 1).max()
            assert error < SPEED_TOL, f"layer {step.layer} torch speed {100 * error:.2f} % off"
        t = np.arange(0.0, tr.duration, period)
        s = tr.path_state(t)[0]
        q = tr.at(t)
        X_WS, X_WT = cell.pose(q, "S1.tcp"), cell.pose(q, "R1.torch")
        torch = np.degrees(np.arccos(np.clip(-X_WT[:, 2, 2], -1, 1)))
        up = np.einsum("nij,nj->ni", X_WS[:, :3, :3], weld_normals(layer, s - tr.path.s[0]))
        lean = np.degrees(np.arccos(np.clip(up[:, 2], -1, 1)))
        assert torch.max() <= settings.torch_tolerance_deg + ALIGN_SLACK_DEG, f"layer {step.layer}: torch {torch.max():.2f} deg"
        assert lean.max() <= settings.gravity_tolerance_deg + ALIGN_SLACK_DEG, f"layer {step.layer}: lean {lean.max():.2f} deg"
