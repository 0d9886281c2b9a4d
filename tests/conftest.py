import numpy as np
import pytest
from scipy.optimize import least_squares

from waamopt.cell import load_cell


@pytest.fixture(scope="session")
def cell():
    return load_cell()


@pytest.fixture(scope="session")
def wall_plan(tmp_path_factory):
    """The bundled wall problem planned for its first two layers (shared by the tests that read a plan)."""
    from planning import fast_problem
    from waamopt.plan import plan_part
    from waamopt.problem import load_problem

    return plan_part(load_problem(fast_problem(tmp_path_factory.mktemp("wall"), max_layers=2)))


@pytest.fixture(scope="session")
def checker(cell):
    from waamopt.cell.collision import CollisionChecker

    return CollisionChecker(cell, max_distance=0.5)


def solve_torch_pose(cell, q_start, p_W, z_W, weight=0.2):
    """Move only R1 so the torch TCP reaches p_W (m) with its axis along z_W; returns the 14-vector."""

    def residual(x):
        q = q_start.copy()
        q[:6] = x
        X = cell.pose(q, "R1.torch")
        return np.r_[X[:3, 3] - p_W, weight * (X[:3, 2] - z_W)]

    sol = least_squares(residual, q_start[:6], bounds=(cell.lower[:6], cell.upper[:6]))
    q = q_start.copy()
    q[:6] = sol.x
    assert np.abs(residual(sol.x)).max() < 1e-6, "test set-up: torch pose not reached"
    return q
