import dataclasses

import casadi
import numpy as np
import pytest

from waamopt.errors import InvalidInput

DEG = np.pi / 180
FRAMES = ["R1.flange", "R1.torch", "R2.flange", "R2.scanner", "S1.tcp"]


def random_configs(cell, n, seed=0):
    return np.random.default_rng(seed).uniform(cell.lower, cell.upper, size=(n, cell.n_joints))


def test_reference_cell_layout(cell):
    assert cell.n_joints == 14
    assert [(g.name, g.start, g.stop) for g in cell.groups] == [("R1", 0, 6), ("R2", 6, 12), ("S1", 12, 14)]
    for frame in FRAMES:
        assert frame in cell.frames


def test_torch_tcp_at_zero(cell):
    X = cell.pose(np.zeros(14), "R1.torch")
    np.testing.assert_allclose(X[:3, 3] * 1e3, [1815.91, 0.0, 910.01], atol=0.01)
    np.testing.assert_allclose(X[:3, 2], [0.9272, 0.0, -0.3746], atol=1e-4)
    np.testing.assert_allclose(cell.pose(np.zeros(14), "R1.flange")[:3, 3] * 1e3, [1332, 0, 960], atol=1e-9)


@pytest.mark.parametrize(
    "q_s1_deg, position_mm, normal",
    [
        ((-15, 180), (1651.8, -812.3, -252.4), (-0.0011, -0.0019, 1.0000)),
        ((0, 0), (1651.5, -765.7, -258.4), (-0.0027, 0.2570, 0.9664)),
    ],
)
def test_positioner_tcp_check_values(cell, q_s1_deg, position_mm, normal):
    q = np.zeros(14)
    q[12:] = np.radians(q_s1_deg)
    X = cell.pose(q, "S1.tcp")
    np.testing.assert_allclose(X[:3, 3] * 1e3, position_mm, atol=0.1)
    np.testing.assert_allclose(X[:3, 2], normal, atol=1e-4)


def test_closed_form_gravity_alignment_levels_the_table(cell):
    """The published closed form (q2 = atan2(m_y, m_x), q1 = atan2(...) - 15 deg) makes m point up."""
    m = np.array([0.3, -0.2, 0.9])
    m /= np.linalg.norm(m)
    q2 = np.arctan2(m[1], m[0])
    q1 = np.arctan2(m[0] * np.cos(q2) + m[1] * np.sin(q2), m[2]) - 15 * DEG
    q = np.zeros(14)
    q[12:] = q1, q2
    up = cell.pose(q, "S1.tcp")[:3, :3] @ m
    assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < 0.2  # the base tilt is 14.89 deg, not 15


def test_numpy_casadi_drake_agree(cell):
    from waamopt.cell.drake_plant import build_drake_cell

    drake = build_drake_cell(cell)
    plant = drake.plant
    context = plant.CreateDefaultContext()
    configs = random_configs(cell, 25)
    for frame in FRAMES + ["R1.link_4", "S1.table", "floor"]:
        numpy_poses = cell.pose(configs, frame)
        f = cell.casadi_pose(frame)
        for q, X_np in zip(configs, numpy_poses):
            X_ca = np.array(f(q))
            plant.SetPositions(context, drake.to_drake_positions(q))
            X_dr = plant.CalcRelativeTransform(context, plant.world_frame(), drake.frames[frame]).GetAsMatrix4()
            np.testing.assert_allclose(X_ca, X_np, atol=1e-9)
            np.testing.assert_allclose(X_dr, X_np, atol=1e-9)


def test_casadi_pose_is_symbolic_and_differentiable(cell):
    q = casadi.SX.sym("q", 14)
    X = cell.pose_expression(q, "R1.torch")
    J = casadi.Function("J", [q], [casadi.jacobian(X[:3, 3], q)])
    q0 = random_configs(cell, 1, seed=3)[0]
    np.testing.assert_allclose(np.array(J(q0)), cell.jacobian(q0, "R1.torch")[3:], atol=1e-9)


@pytest.mark.parametrize("frame", FRAMES)
def test_jacobian_matches_finite_differences(cell, frame):
    eps = 1e-6
    for q in random_configs(cell, 5, seed=1):
        J = cell.jacobian(q, frame)
        X0 = cell.pose(q, frame)
        for j in range(14):
            dq = np.zeros(14)
            dq[j] = eps
            Xp, Xm = cell.pose(q + dq, frame), cell.pose(q - dq, frame)
            v = (Xp[:3, 3] - Xm[:3, 3]) / (2 * eps)
            W = (Xp[:3, :3] - Xm[:3, :3]) / (2 * eps) @ X0[:3, :3].T  # skew(omega)
            w = np.array([W[2, 1], W[0, 2], W[1, 0]])
            np.testing.assert_allclose(J[3:, j], v, atol=1e-7)
            np.testing.assert_allclose(J[:3, j], w, atol=1e-7)


def test_only_the_groups_own_joints_move_a_frame(cell):
    J = cell.jacobian(random_configs(cell, 1)[0], "R2.scanner")
    assert np.all(J[:, :6] == 0) and np.all(J[:, 12:] == 0) and np.any(J[:, 6:12] != 0)


def test_batched_equals_single(cell):
    configs = random_configs(cell, 7, seed=2)
    batch = cell.pose(configs, "R2.scanner")
    assert batch.shape == (7, 4, 4)
    for q, X in zip(configs, batch):
        np.testing.assert_array_equal(cell.pose(q, "R2.scanner"), X)
    assert cell.jacobian(configs, "S1.tcp").shape == (7, 6, 14)


def test_limits_in_si(cell):
    assert cell.lower[0] == pytest.approx(-np.pi) and cell.upper[1] == pytest.approx(155 * DEG)
    assert cell.max_velocity[13] == pytest.approx(160.4 * DEG)
    assert cell.max_acceleration[5] == pytest.approx(24.11)
    assert cell.within_limits(cell.home)
    q = cell.home.copy()
    q[4] = 91 * DEG
    assert not cell.within_limits(q)


def test_cell_is_immutable(cell):
    with pytest.raises(dataclasses.FrozenInstanceError):
        cell.name = "other"
    with pytest.raises(ValueError):
        cell.lower[0] = 0.0
    with pytest.raises(ValueError):
        cell.frame_specs["R1.torch"].X_PF[0, 0] = 2.0
    with pytest.raises(TypeError):
        cell.frame_specs["x"] = None


def test_bad_queries_are_clear_errors(cell):
    with pytest.raises(InvalidInput, match="unknown frame 'R1.laser'"):
        cell.pose(np.zeros(14), "R1.laser")
    with pytest.raises(InvalidInput, match="shape"):
        cell.pose(np.zeros(13), "R1.torch")
    with pytest.raises(InvalidInput, match="unknown group"):
        cell.group("R3")
