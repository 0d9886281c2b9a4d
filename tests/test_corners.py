"""Corner blending of weld curves (slicing/corners.py) and the scan's corner speeds (toolpaths): a blended
curve stays within the allowed deviation of the sharp one and turns at a bounded rate; straight and smooth
curves stay where they are; a scan slows down so its travel direction turns at most at the given rate."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from meshes import polygon_tube_mesh, polyline_wall_mesh
from waamopt.slicing.corners import blend_corners, corner_radius
from waamopt.slicing.curves import arclength, closest_points, resample, tangents
from waamopt.toolpaths import turn_limited_speeds

SPACING = 1e-3


def regular_polygon(sides, radius=0.02, z=0.0):
    a = np.arange(sides) * 2 * np.pi / sides
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(sides, z)])


def deviation(sharp, blended, closed):
    """Largest distance (m) from the sharp curve (finely sampled) to the blended polyline, and back."""
    fine = resample(sharp, 2e-5, closed)
    there = np.linalg.norm(fine - closest_points(fine, blended, closed), axis=1).max()
    back = np.linalg.norm(blended - closest_points(blended, fine, closed), axis=1).max()
    return max(there, back)


def max_turn_per_length(points, closed):
    """Largest curvature (1/m): one over the smallest circumradius of three neighbouring points."""
    p = np.vstack([points[-1:], points, points[:1]]) if closed else points
    a, b, c = p[:-2], p[1:-1], p[2:]
    ab, bc, ca = (np.linalg.norm(x, axis=1) for x in (b - a, c - b, a - c))
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)  # twice the triangle's area
    return float((2 * area2 / (ab * bc * ca)).max())


@pytest.mark.parametrize("sides", [3, 4, 6])
@pytest.mark.parametrize("allowed", [0.5e-3, 1e-3])
def test_polygon_corners_stay_within_the_deviation_and_turn_at_a_bounded_rate(sides, allowed):
    sharp = regular_polygon(sides)
    blended = blend_corners(resample(sharp, 1e-4, True), True, allowed, SPACING)
    assert deviation(sharp, blended, True) <= allowed + 1e-6  # (+ the 0.1 mm sampling of the sharp input)
    assert deviation(sharp, blended, True) >= 0.2 * allowed  # it did round the corners
    # the sharp polygon turns by 2 pi / sides at a point; blended, on an arc of the radius the deviation allows
    radius = corner_radius(2 * np.pi / sides, 7 / 8 * allowed)
    assert max_turn_per_length(blended, True) <= 1.05 / radius
    assert np.diff(arclength(blended, True)).max() <= SPACING * (1 + 1e-9)


def test_open_polyline_keeps_its_ends_and_its_straight_stretches():
    sharp = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.03, 0.02, 0.0], [0.05, 0.04, 0.0]])
    blended = blend_corners(resample(sharp, 1e-4), False, 1e-3, SPACING)
    np.testing.assert_allclose(blended[[0, -1]], sharp[[0, -1]], atol=1e-12)
    assert deviation(sharp, blended, False) <= 1e-3
    on_first_leg = blended[blended[:, 0] < 0.025]  # well before the first corner: untouched
    np.testing.assert_allclose(on_first_leg[:, 1:], 0.0, atol=1e-12)


def test_smooth_curves_barely_move():
    circle = regular_polygon(720, radius=0.035)
    blended = blend_corners(circle, True, 1e-3, SPACING)
    r = np.linalg.norm(blended[:, :2], axis=1)
    assert np.abs(r - 0.035).max() <= 1e-3 / 8  # the simplification's tolerance
    for radius in (0.004, 0.010):  # tight curves stay within the deviation too
        circle = regular_polygon(int(2 * np.pi * radius / 1e-4), radius=radius)
        assert deviation(circle, blend_corners(circle, True, 1e-3, SPACING), True) <= 1e-3
    line = np.column_stack([np.linspace(0, 0.06, 61), np.zeros(61), np.zeros(61)])
    np.testing.assert_allclose(blend_corners(line, False, 1e-3, SPACING), line, atol=1e-12)


def test_no_deviation_only_resamples():
    sharp = resample(regular_polygon(4), 1e-4, True)
    np.testing.assert_allclose(blend_corners(sharp, True, 0.0, SPACING), resample(sharp, SPACING, True))


@settings(max_examples=30, deadline=None)
@given(turns=st.lists(st.floats(-120.0, 120.0), min_size=1, max_size=4), allowed=st.floats(0.3e-3, 1.5e-3))
def test_any_zigzag_up_to_120_deg_turns_stays_within_the_deviation(turns, allowed):
    heading, p, points = 0.0, np.zeros(3), [np.zeros(3)]
    for turn in [0.0] + turns:
        heading += math.radians(turn)
        p = p + 0.015 * np.array([math.cos(heading), math.sin(heading), 0.0])
        points.append(p)
    sharp = np.array(points)
    blended = blend_corners(resample(sharp, 1e-4), False, allowed, SPACING)
    assert deviation(sharp, blended, False) <= allowed + 1e-6


def test_sliced_corner_parts_follow_their_centre_line_within_the_deviation():
    from waamopt.part import Part, place
    from waamopt.slicing import slice_part

    part = place(Part("square", polygon_tube_mesh(4, width=0.040, wall=0.004, height=0.006), layer_height=2e-3,
                      bead_width=4e-3, base_layers=0, corner_deviation_ratio=0.25), yaw_deg=0.0)
    layers = slice_part(part, (1e-3, 3e-3))
    for layer in layers:  # the centre line of the wall is the square of half-width 18 mm
        off = np.maximum(np.abs(layer.points[:, 0]), np.abs(layer.points[:, 1])) - 0.018
        assert np.abs(off).max() <= 0.25 * 4e-3
        # no kink left: the arc is at least half the radius the deviation allows (the section's centre line
        # comes already rounded a little, the blend's corner is then split in two)
        assert max_turn_per_length(layer.points, True) <= 2.0 / corner_radius(np.pi / 2, 7 / 8 * 1e-3)


def test_scan_speed_slows_down_so_the_direction_turns_at_most_at_the_rate():
    square = resample(regular_polygon(4), 1e-4, True)
    path = blend_corners(square, True, 1e-3, 2e-3)
    path = np.vstack([path, path[:1]])
    rate = math.radians(60.0)
    speeds = turn_limited_speeds(path, 0.010, rate)
    t = tangents(path)
    s = arclength(path)
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", t[:-1], t[1:]), -1, 1))
    v = speeds.at(s[:-1])
    assert np.all(v * turn / np.diff(s) <= rate * 1.002)
    assert v.max() == pytest.approx(0.010) and v.min() < 0.005  # full speed on the sides, slow at corners
    assert len(speeds.speeds) < len(path) - 1  # runs of equal speed are one segment
    straight = np.column_stack([np.linspace(0, 0.05, 26), np.zeros(26), np.zeros(26)])
    assert turn_limited_speeds(straight, 0.010, rate).speeds.tolist() == [0.010]


def test_corner_meshes_are_closed_solids():
    for mesh in (polygon_tube_mesh(4), polygon_tube_mesh(6), polygon_tube_mesh(5, star_depth=0.6),
                 polyline_wall_mesh([[0, 0], [0.05, 0], [0.05, 0.04]])):
        assert mesh.is_volume


@pytest.fixture(scope="module")
def triangle_plans(tmp_path_factory):
    """A triangular tube (120 deg corners) two levels tall, planned blended and stop-turn-go."""
    from planning import polygon_tube_problem
    from waamopt.plan import plan_part
    from waamopt.problem import load_problem

    return {mode: plan_part(load_problem(polygon_tube_problem(tmp_path_factory.mktemp(mode), 3, 0.0047, **keys)))
            for mode, keys in (("blended", {}), ("stop", {"stop_turn_deg": 100}))}


@pytest.mark.slow
def test_a_blend_the_cell_cannot_turn_through_at_speed_is_reported_where_it_slows(triangle_plans):
    plan = triangle_plans["blended"]
    slow = plan.summary()["torch_slowdowns"]
    assert slow, "the 120 deg blends slow the torch: reported"
    tip = 1e3 * max(np.linalg.norm(layer.points[:, :2], axis=1).max() for layer in plan.layers)  # mm
    for entry in slow:
        assert entry["speed_mm_s"] < 0.97 * entry["command_mm_s"]
        assert np.linalg.norm(entry["at_mm"][:2]) > 0.8 * tip  # at a corner (the tips lie farthest out)
        assert 100 < entry["turn_deg"] < 140  # a triangle's corner turns the travel direction by 120 deg
        assert entry["stop_turn_deg"] < entry["turn_deg"]  # the stop_turn_deg offered welds it stop-turn-go
        assert 0 <= entry["t_s"] <= max(s.trajectory.duration for s in plan.welds())
    from waamopt.plan.checks import slowdown_text

    text = slowdown_text(slow[0])
    assert f"pass {slow[0]['layer']}" in text and f"stop_turn_deg: {slow[0]['stop_turn_deg']:g}" in text
    assert f"turning {slow[0]['turn_deg']:.0f} deg" in text


@pytest.mark.slow
def test_stop_turn_go_welds_each_side_as_its_own_pass_at_the_commanded_speed(triangle_plans):
    import plan_checks

    plan = triangle_plans["stop"]
    for level in sorted({layer.level for layer in plan.layers}):
        sides = [layer for layer in plan.layers if layer.level == level]
        assert len(sides) == 3 and not any(side.closed for side in sides)
        for a, b in zip(sides, sides[1:] + sides[:1]):  # each ends where the next starts, round the loop
            assert np.linalg.norm(a.points[-1] - b.points[0]) < 1e-9
    assert len({layer.region for layer in plan.layers}) == 3  # a side continues the side below it
    assert plan.summary()["torch_slowdowns"] == []
    plan_checks.assert_welds_follow_the_plan(plan)
    plan_checks.assert_limits_hold_densely(plan)
