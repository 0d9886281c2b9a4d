"""Continuous mode end to end on a short tube (2 base layers + 3 helix turns): one weld along the helix, the
positioner turning the part under a still torch, the scanner half a turn ahead on the same motion."""

import numpy as np
import pytest

from planning import short_tube_problem
from waamopt.pipeline import plan_part
from waamopt.problem import load_problem


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    # 2 base layers + 3 turns of 1.8 mm
    return plan_part(load_problem(short_tube_problem(tmp_path_factory.mktemp("tube"), 5)))


def helix_step(plan):
    helix = next(layer for layer in plan.layers if layer.helical)
    (step,) = [s for s in plan.steps if s.kind == "weld" and s.layer == helix.index]
    return helix, step


def test_one_weld_follows_the_whole_helix(plan):
    cell = plan.cell
    helix, step = helix_step(plan)
    q = step.path.q
    X_WS, X_WT = cell.pose(q, "S1.tcp"), cell.pose(q, "R1.torch")
    p_ST = np.einsum("nji,nj->ni", X_WS[:, :3, :3], X_WT[:, :3, 3] - X_WS[:, :3, 3])
    from waamopt.slicing.curves import closest_points

    assert np.linalg.norm(p_ST - closest_points(p_ST, np.asarray(helix.points)), axis=1).max() < 1e-4
    assert p_ST[-1, 2] - p_ST[0, 2] == pytest.approx(helix.points[-1, 2] - helix.points[0, 2], abs=1e-4)
    assert np.degrees(np.arccos(-X_WT[:, 2, 2])).max() <= 1.0 + 1e-3


def test_the_positioner_turns_the_part_under_a_still_torch(plan):
    _, step = helix_step(plan)
    q = step.path.q
    turns = (q[-1, 13] - q[0, 13]) / (2 * np.pi)
    assert abs(turns) == pytest.approx(3.0, abs=0.2)
    assert np.degrees(np.ptp(q[:, :6], axis=0)).max() < 10.0  # R1 barely moves


def test_the_scanner_looks_half_a_turn_ahead_at_standoff(plan):
    cell = plan.cell
    _, step = helix_step(plan)
    q = step.path.q
    X_WS = cell.pose(q, "S1.tcp")
    local = lambda frame: np.einsum("nji,nj->ni", X_WS[:, :3, :3], cell.pose(q, frame)[:, :3, 3] - X_WS[:, :3, 3])
    torch, scanner = local("R1.torch"), local("R2.scanner")
    angle = np.degrees(np.abs(np.angle(np.exp(1j * (np.arctan2(scanner[:, 1], scanner[:, 0]) - np.arctan2(torch[:, 1], torch[:, 0]))))))
    assert np.median(angle) == pytest.approx(180.0, abs=5.0)
    assert np.all(scanner[:, 2] - torch[:, 2] > 0.08)  # standoff above the deposited turn


def test_continuous_plan_is_collision_free_and_joined(plan):
    for a, b in zip(plan.steps, plan.steps[1:]):
        np.testing.assert_allclose(a.trajectory.q[-1], b.trajectory.q[0], atol=1e-7)
    assert not any(s.collision.collides for s in plan.steps)
    assert all(np.all(plan.cell.within_limits(s.trajectory.q)) for s in plan.steps)
