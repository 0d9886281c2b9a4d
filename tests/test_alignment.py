"""Closed-form positioner alignment (redundancy/alignment.py) and the weld resolution built on it: build
directions turned up within the tolerance, through the positioner's singularity without flips."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import least_squares

from waamopt.errors import InvalidInput
from waamopt.paths import SpeedProfile
from waamopt.redundancy.alignment import aligning_positioner, rotate_facing
from waamopt.redundancy.resolve import ResolutionSettings, Resolver, wrist_twin
from waamopt.toolpaths import WeldPath, tangents_of

S1 = slice(12, 14)


def up_error_deg(cell, q_s1: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Angle (deg) between world up and each normal (table frame) at positioner joints q_s1 (k, 2)."""
    q = np.tile(cell.home, (len(q_s1), 1))
    q[:, S1] = q_s1
    R = cell.pose(q, "S1.tcp")[:, :3, :3]
    up = np.einsum("nij,nj->ni", R, normals)
    return np.degrees(np.arccos(np.clip(up[:, 2], -1.0, 1.0)))


def sweeping_normals(k: int, min_tilt_deg: float, sweep_deg: float = 180.0) -> np.ndarray:
    """Normals whose tilt from the table axis dips to min_tilt_deg mid-path while their azimuth sweeps."""
    u = np.linspace(-1.0, 1.0, k)
    tilt = np.radians(min_tilt_deg + 12.0 * u**2)
    azimuth = np.radians(sweep_deg / 2) * np.tanh(10 * u)
    return np.column_stack([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])


def max_rotate_step(q_s1: np.ndarray) -> float:
    return float(np.degrees(np.abs(np.diff(q_s1[:, 1]))).max())


def test_exact_alignment_matches_an_independent_numerical_solve(cell):
    u = np.linspace(0.0, 1.0, 30)
    tilt = np.radians(5 + 35 * u**2)
    azimuth = np.radians(-100 + 200 * u)
    normals = np.column_stack([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
    s = np.arange(30) * 0.01
    q = aligning_positioner(cell, "S1.tcp", normals, s, cell.home, tolerance=1e-9)
    assert np.all(up_error_deg(cell, q, normals) < 1e-4)
    # a numerical solve of one point from the closed form's answer stays there (it is a solution)
    def residual(x):
        return up_error_deg(cell, x[None], normals[:1])
    assert least_squares(residual, q[0]).cost < 1e-8


@pytest.mark.parametrize("min_tilt", [0.0, 0.5, 1.6, 3.0])
def test_near_the_singularity_the_rotate_axis_does_not_flip(cell, min_tilt):
    k = 45
    normals = sweeping_normals(k, min_tilt)
    s = np.linspace(0.0, 0.088, k)
    q = aligning_positioner(cell, "S1.tcp", normals, s, cell.home, tolerance=np.radians(1.0))
    assert np.all(up_error_deg(cell, q, normals) <= 1.0 + 1e-6)
    # exact alignment turns the table up to 180 deg within a few points here; the band smooths that
    assert max_rotate_step(q) <= 0.75 * max_rotate_step(aligning_positioner(cell, "S1.tcp", normals, s, cell.home, 1e-9))
    assert np.all(q >= cell.lower[S1]) and np.all(q <= cell.upper[S1])


def test_vertical_normals_leave_the_table_where_it_is(cell):
    normals = np.tile([0.0, 0.0, 1.0], (10, 1))
    q = aligning_positioner(cell, "S1.tcp", normals, np.arange(10) * 0.002, cell.home)
    assert np.allclose(q[:, 1], cell.home[13])
    # the table axis itself: as close to up as the tilt alone brings it (the reference cell's S1 base is
    # slightly skewed, so not exactly)
    best = least_squares(lambda x: up_error_deg(cell, np.array([[x[0], cell.home[13]]]), normals[:1]), q[0, :1])
    assert np.allclose(up_error_deg(cell, q, normals), up_error_deg(cell, np.array([[best.x[0], cell.home[13]]]), normals[:1]), atol=1e-6)
    assert up_error_deg(cell, q, normals).max() < 0.1


def test_a_frame_that_is_not_on_a_two_axis_positioner_is_refused(cell):
    with pytest.raises(InvalidInput, match="2-axis positioner"):
        aligning_positioner(cell, "R1.torch", np.tile([0.0, 0.0, 1.0], (3, 1)), np.arange(3) * 0.01, cell.home)


@pytest.fixture(scope="module")
def tilted_weld():
    k = 31
    x = np.linspace(-0.03, 0.03, k)
    points = np.column_stack([x, np.zeros(k), np.full(k, 0.01)])
    s = x - x[0]
    return WeldPath(0, points, sweeping_normals(k, 1.6), tangents_of(points), s,
                    SpeedProfile.constant(float(s[-1]), 0.005))


@pytest.mark.parametrize("mode", ["aligned", "optimised"])
def test_weld_through_the_singular_region_is_gravity_aligned_and_smooth(cell, tilted_weld, mode):
    resolver = Resolver(cell, replace(ResolutionSettings(), positioner_mode=mode))
    result = resolver.resolve_weld(tilted_weld, cell.home)
    q = result.path.q
    assert result.max_position_error < 1e-5
    assert result.max_axis_error_deg <= 1.0 + 1e-3 and result.max_normal_error_deg <= 1.0 + 1e-3
    assert set(result.path.groups) == {"R1", "S1"}
    dt = np.diff(tilted_weld.s) / 0.005
    speed = np.abs(np.diff(q, axis=0)) / dt[:, None]
    assert np.all(speed <= cell.max_velocity + 1e-9)  # joint speeds within limits at the commanded speed
    exact = aligning_positioner(cell, "S1.tcp", tilted_weld.normals, tilted_weld.s, cell.home, 1e-9)
    assert max_rotate_step(q[:, S1]) <= 0.75 * max_rotate_step(exact)


@pytest.mark.parametrize("kind,frame,arm", [("weld", "R1.torch", slice(0, 6)), ("scan", "R2.scanner", slice(6, 12))])
def test_the_wrist_twin_reaches_the_same_pose_on_the_other_branch(cell, kind, frame, arm):
    resolver = Resolver(cell)
    q = cell.home.copy()
    q[arm] = np.radians([20.0, 30.0, 10.0, -148.0, 73.7, -155.9])  # a flipped wrist, as a cold start found
    twin = wrist_twin(cell, resolver.arms[kind], q)
    np.testing.assert_allclose(cell.pose(twin, frame), cell.pose(q, frame), atol=1e-9)
    np.testing.assert_allclose(np.degrees(twin[arm][3:]), [32.0, -73.7, 24.1], atol=1e-9)
    np.testing.assert_array_equal(twin[arm][:3], q[arm][:3])
    q[arm.start + 4] = np.radians(-120.0)  # B = -120: its twin (+120) is beyond the B limit (+90)
    assert wrist_twin(cell, resolver.arms[kind], q) is None


@pytest.mark.parametrize("tilt_deg", [-15.0, 10.0])
@pytest.mark.parametrize("heading_deg", [0.0, 100.0, -135.0])
def test_rotate_facing_turns_a_part_point_towards_a_direction(cell, tilt_deg, heading_deg):
    q = cell.home.copy()
    q[S1] = np.radians([tilt_deg, 30.0])
    point = np.array([0.03, -0.02, 0.01])
    toward = np.array([np.cos(np.radians(heading_deg)), np.sin(np.radians(heading_deg)), 0.0])
    q[13] = rotate_facing(cell, "S1.tcp", point, q, toward)
    assert abs(q[13] - np.radians(30.0)) <= np.pi + 1e-9  # within half a turn of where it was
    X_WS = cell.pose(q, "S1.tcp")
    axis = X_WS[:3, 2]  # the rotate axis is the table normal
    centre = X_WS[:3, 3] + axis * (point @ [0, 0, 1.0])
    radial = X_WS[:3, :3] @ point + X_WS[:3, 3] - centre
    across = toward - axis * (toward @ axis)
    cos = radial @ across / np.linalg.norm(radial) / np.linalg.norm(across)
    assert np.degrees(np.arccos(min(cos, 1.0))) < 0.5


def test_rotate_facing_a_point_on_the_rotate_axis_keeps_the_angle(cell):
    q = cell.home.copy()
    q[13] = 0.7
    assert rotate_facing(cell, "S1.tcp", np.array([0.0, 0.0, 0.02]), q, np.array([1.0, 0.0, 0.0])) == 0.7
