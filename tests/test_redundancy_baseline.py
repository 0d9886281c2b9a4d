"""Baseline redundancy resolver: closed-form positioner + fixed-orientation Drake IK, point by point.

Every result is checked with the cell's own numpy FK (independent of Drake and of the resolver's code).
"""

import numpy as np
import pytest

from waamopt.errors import InvalidInput, Unreachable
from waamopt.redundancy.baseline import (
    closed_form_branches,
    polish_pose,
    resolve_weld_baseline,
    torch_orientation,
)
from waamopt.redundancy.resolve import Resolver
from waamopt.slicing.layer import Layer
from waamopt.toolpaths import weld_path

DEG = np.pi / 180
MAX_STEP = 2 * DEG  # rad: largest joint change between points 1 mm apart (a branch flip is >= tens of deg)


def rotation(axis, angle):
    """Rodrigues: rotation matrix about unit `axis` by `angle` (rad)."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def straight_layer(index=0, n=61, tilt_deg=(0.0, 0.0)):
    """60 mm line along x at z = 10 mm (S1.tcp frame), 1 mm spacing; normals tilted about the tangent x."""
    points = np.column_stack([np.linspace(-0.03, 0.03, n), np.zeros(n), np.full(n, 0.01)])
    normals = np.array([rotation([1, 0, 0], a) @ [0, 0, 1] for a in np.radians(np.linspace(*tilt_deg, n))])
    return Layer(index, points, normals, np.full(n, 0.002))


def curved_layer(index=1, n=61, radius=0.05, tilt_deg=(0.0, 20.0)):
    """60 mm arc (radius 50 mm) at z = 10 mm; normals rotating tilt_deg about the arc's tangent."""
    phi = (np.linspace(0, 1, n) - 0.5) * 0.06 / radius
    points = np.column_stack([radius * np.cos(phi), radius * np.sin(phi), np.full(n, 0.01)])
    tangents = np.column_stack([-np.sin(phi), np.cos(phi), np.zeros(n)])
    tilts = np.radians(np.linspace(*tilt_deg, n))
    normals = np.array([rotation(t, a) @ [0, 0, 1] for t, a in zip(tangents, tilts)])
    return Layer(index, points, normals, np.full(n, 0.002))


def angle(u, v):
    """Angle (rad) between vectors u and v (rows)."""
    u, v = np.atleast_2d(u), np.atleast_2d(v)
    c = np.sum(u * v, axis=1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
    return np.arccos(np.clip(c, -1.0, 1.0))


def check_path(cell, layer, path, q_seed, roll_deg=0.0):
    """The properties every baseline path must have (numpy FK of the cell, not Drake)."""
    n = len(layer.points)
    assert path.kind == "weld" and path.layer == layer.index and path.groups == ("R1", "S1")
    assert path.q.shape == (n, 14)
    np.testing.assert_allclose(path.s, layer.arclength)
    np.testing.assert_array_equal(path.q[:, 6:12], np.tile(q_seed[6:12], (n, 1)))  # R2 parked at the seed
    assert np.all(cell.within_limits(path.q))

    X_WS = cell.pose(path.q, "S1.tcp")
    X_WT = cell.pose(path.q, "R1.torch")
    target = np.einsum("nij,nj->ni", X_WS[:, :3, :3], layer.points) + X_WS[:, :3, 3]
    assert np.linalg.norm(X_WT[:, :3, 3] - target, axis=1).max() < 1e-4
    assert angle(X_WT[:, :3, 2], [0, 0, -1]).max() < 1e-3  # torch straight down
    r = roll_deg * DEG
    assert angle(X_WT[:, :3, 0], [-np.cos(r), -np.sin(r), 0]).max() < 1e-3  # fixed roll (convention)
    up = np.einsum("nij,nj->ni", X_WS[:, :3, :3], layer.normals)
    assert np.degrees(angle(up, [0, 0, 1])).max() < 0.2  # gravity aligned
    assert np.abs(np.diff(path.q, axis=0)).max() < MAX_STEP  # no branch flips
    assert np.abs(path.q[0, :6] - q_seed[:6]).max() > 10 * DEG  # the seed (home) is not itself a solution


@pytest.fixture(scope="module")
def straight(cell):
    layer = straight_layer()
    return layer, resolve_weld_baseline(layer, cell, cell.home)


@pytest.fixture(scope="module")
def curved(cell):
    layer = curved_layer()
    return layer, resolve_weld_baseline(layer, cell, cell.home)


def test_straight_line_with_vertical_normals(cell, straight):
    layer, path = straight
    check_path(cell, layer, path, cell.home)
    # m vertical everywhere: q2 free, so it stays at the seed's; q1 = atan2(0, 1) - 15 deg.
    np.testing.assert_allclose(path.q[:, 12:], np.tile([-15 * DEG, cell.home[13]], (len(path.q), 1)), atol=1e-12)


def test_curved_line_with_tilted_normals(cell, curved):
    layer, path = curved
    check_path(cell, layer, path, cell.home)
    tilt = np.degrees(path.q[:, 12] + 15 * DEG)
    assert abs(abs(tilt[-1]) - 20) < 0.5  # the positioner tilts by the normal's tilt (up to the base tilt)
    # The first normal is vertical: its q2 is taken from the first tilted point, not the seed's 180 deg.
    assert abs(path.q[0, 13] - path.q[1, 13]) < MAX_STEP and abs(path.q[0, 13] - cell.home[13]) > 10 * DEG


def test_normals_crossing_vertical_stay_on_one_branch(cell):
    """Tilt -10..+10 deg about the tangent: q2 = atan2(m_y, m_x) jumps by pi at the crossing; the
    resolver must switch to the mirrored branch instead (q2 constant, q1 passing through -15 deg)."""
    layer = straight_layer(index=2, tilt_deg=(-10.0, 10.0))
    path = resolve_weld_baseline(layer, cell, cell.home)
    check_path(cell, layer, path, cell.home)
    assert np.ptp(path.q[:, 13]) < 1e-9
    q1 = path.q[:, 12]
    assert np.all(np.diff(q1) < 0) or np.all(np.diff(q1) > 0)
    assert q1.min() < -15 * DEG < q1.max()


def test_roll_is_held_about_world_z(cell):
    layer = straight_layer(index=3, n=21)
    path = resolve_weld_baseline(layer, cell, cell.home, roll_deg=30.0)
    check_path(cell, layer, path, cell.home, roll_deg=30.0)
    np.testing.assert_allclose(torch_orientation(30.0) @ [1, 0, 0], [-np.cos(30 * DEG), -np.sin(30 * DEG), 0])


def test_every_closed_form_branch_turns_the_normal_up(cell):
    """Both families of branches align m within 0.2 deg on the reference cell (0.128 deg: the base is
    tilted 14.89 deg, not 15). The mirrored branch is (-q1 - 30 deg, q2 + pi), not (-q1, q2 + pi)."""
    rng = np.random.default_rng(3)
    q = cell.home.copy()
    for _ in range(20):
        m = rng.normal(size=3)
        m[2] = 2 + abs(m[2])
        m /= np.linalg.norm(m)
        errors = []
        for q1, q2 in closed_form_branches(m, q2_hint=0.0):
            q[12:] = q1, q2
            errors.append(np.degrees(angle(cell.pose(q, "S1.tcp")[:3, :3] @ m, [0, 0, 1])[0]))
        assert 0.1 < min(errors) and max(errors) < 0.2
        q1, q2 = closed_form_branches(m, q2_hint=0.0)[4]  # k = 0: the published formula
        q[12:] = -q1, q2 + np.pi
        assert np.degrees(angle(cell.pose(q, "S1.tcp")[:3, :3] @ m, [0, 0, 1])[0]) > 20


def test_tight_alignment_tolerance_refines_the_positioner(cell):
    """Closed form: 0.128 deg everywhere. Refined: tilted normals exactly up; a normal along the table axis
    only down to 0.066 deg (q2 cannot move it; the tilt axis is 0.066 deg off horizontal)."""
    layer = curved_layer(index=4)
    plain = resolve_weld_baseline(layer, cell, cell.home)
    path = resolve_weld_baseline(layer, cell, cell.home, align_tol_deg=0.1)
    check_path(cell, layer, path, cell.home)

    def up_error_deg(p):
        up = np.einsum("nij,nj->ni", cell.pose(p.q, "S1.tcp")[:, :3, :3], layer.normals)
        return np.degrees(angle(up, [0, 0, 1]))

    np.testing.assert_allclose(up_error_deg(plain), 0.1276, atol=5e-4)
    refined = up_error_deg(path)
    assert refined.max() < 0.1
    assert 0.06 < refined[0] < 0.07  # vertical normal: the cell's floor
    assert refined[-20:].max() < 0.01  # normals tilted 13-20 deg


def test_polish_pose_is_a_no_op_at_a_solution_and_converges_near_one(cell, straight):
    from waamopt.cell.drake_plant import build_drake_cell

    drake = build_drake_cell(cell)
    context = drake.plant.GetMyMutableContextFromRoot(drake.diagram.CreateDefaultContext())
    _, path = straight
    q_exact = path.q[30]
    X = cell.pose(q_exact, "R1.torch")
    R1 = list(range(6))
    ok, q = polish_pose(drake, context, q_exact, X[:3, 3], X[:3, :3], R1)
    assert ok and np.abs(q - q_exact).max() < 1e-9
    q_off = q_exact.copy()
    q_off[:6] += 2e-3 * np.array([1, -1, 1, 1, -1, 1])
    ok, q = polish_pose(drake, context, q_off, X[:3, 3], X[:3, :3], R1)
    assert ok
    X_polished = cell.pose(q, "R1.torch")
    assert np.abs(X_polished - X).max() < 1e-9
    np.testing.assert_array_equal(q[6:], q_exact[6:])


def test_unreachable_layer_names_layer_point_and_target(cell):
    n = 5
    points = np.column_stack([np.full(n, 3.0), np.linspace(0, 0.004, n), np.full(n, 0.01)])  # 3 m away
    layer = Layer(7, points, np.tile([0, 0, 1.0], (n, 1)), np.full(n, 0.002))
    X_WS = cell.pose(cell.home, "S1.tcp")  # vertical normal: S1 stays at the seed's pose
    p = (X_WS[:3, :3] @ points[0] + X_WS[:3, 3]) * 1e3
    with pytest.raises(Unreachable, match=r"layer 7, point 0") as info:
        resolve_weld_baseline(layer, cell, cell.home)
    assert f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm" in str(info.value)

    points = np.array([[0, 0, 0.01], [0.001, 0, 0.01], [0.002, 0, 0.01], [3.0, 0, 0.01]])
    layer = Layer(4, points, np.tile([0, 0, 1.0], (4, 1)), np.full(4, 0.002))
    with pytest.raises(Unreachable, match=r"layer 4, point 3: R1 IK failed"):
        resolve_weld_baseline(layer, cell, cell.home)


def test_normal_the_positioner_cannot_turn_up_is_unreachable(cell):
    layer = Layer(5, [[0, 0, 0.01], [0.001, 0, 0.01]], [[0, 0, -1.0], [0, 0, -1.0]], [0.002, 0.002])
    with pytest.raises(Unreachable, match=r"layer 5, point 0: no closed-form S1 branch"):
        resolve_weld_baseline(layer, cell, cell.home)


def test_bad_seed_is_invalid_input(cell):
    layer = straight_layer(index=6, n=3)
    with pytest.raises(InvalidInput, match="q_seed"):
        resolve_weld_baseline(layer, cell, cell.home[:12])
    q = cell.home.copy()
    q[0] = 4.0  # beyond R1 S's +-180 deg
    with pytest.raises(InvalidInput, match="limits"):
        resolve_weld_baseline(layer, cell, q)


def test_resolver_check_agrees_with_the_baseline_path(cell, curved):
    """The Resolver's public check (the weld role's numpy errors) of a baseline path: on the points, the torch
    down and the build direction up within the tolerances the path was made to."""
    layer, path = curved
    errors = Resolver(cell).check(weld_path(layer, 0.01), path.q)
    assert errors.position < 1e-4 and errors.axis_deg < 0.06 and errors.normal_deg < 0.2
    with pytest.raises(InvalidInput, match="WeldPath or a ScanPath"):
        Resolver(cell).check(layer, path.q)
