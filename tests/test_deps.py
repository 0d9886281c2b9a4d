"""The library fixes of waamopt.deps work on this machine."""

import numpy as np

from waamopt import deps


def test_open3d_imports_and_computes():
    o3d = deps.open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).normal(size=(200, 3))))
    assert len(cloud.voxel_down_sample(0.5).points) > 0


def test_cvxpy_solves_with_the_named_solvers():
    import cvxpy as cp

    x = cp.Variable(3)
    for solver in (deps.QP_SOLVER, deps.FAST_QP_SOLVER):
        problem = cp.Problem(cp.Minimize(cp.sum_squares(x - np.arange(3))), [x <= 1.5])
        problem.solve(solver=solver)
        np.testing.assert_allclose(x.value, [0, 1, 1.5], atol=1e-4)
