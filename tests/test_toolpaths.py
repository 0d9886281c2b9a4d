"""Tool paths built from typed values: straight approach/retract paths, helix windows and the scanner's
look-ahead path on a helix (properties: lengths, tangents, points on the helix, half a turn ahead)."""

import numpy as np
import pytest

from waamopt.slicing.layer import Layer
from waamopt.toolpaths import (ScanPath, WeldPath, helix_perimeter, helix_window, look_ahead_path, on_helix,
                               straight_path)

RADIUS = 0.05  # m
RISE = 0.0018  # m per turn (= the layer thickness)
TURNS = 3
SAMPLES_PER_TURN = 720


@pytest.fixture(scope="module")
def helix() -> Layer:
    angle = np.linspace(0.0, 2 * np.pi * TURNS, SAMPLES_PER_TURN * TURNS + 1)
    points = np.column_stack([RADIUS * np.cos(angle), RADIUS * np.sin(angle), 0.01 + RISE * angle / (2 * np.pi)])
    normals = np.tile([0.0, 0.0, 1.0], (len(angle), 1))
    return Layer(4, points, normals, np.full(len(angle), RISE), helical=True)


def _radius(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points[:, :2], axis=1)


def test_straight_path_runs_from_start_to_end_along_one_tangent():
    start, end, normal = np.array([0.1, 0.0, 0.02]), np.array([0.1, 0.0, 0.05]), np.array([0.0, 0.0, 1.0])
    path = straight_path(7, start, end, normal, 0.04)
    assert isinstance(path, WeldPath) and path.layer == 7 and len(path.points) == 5
    np.testing.assert_allclose(path.points[[0, -1]], [start, end])
    assert path.length == pytest.approx(0.03)
    np.testing.assert_allclose(path.s, np.linspace(0.0, 0.03, 5), atol=1e-15)
    np.testing.assert_allclose(path.tangents, np.tile(normal, (5, 1)), atol=1e-12)  # straight up
    np.testing.assert_allclose(path.normals, np.tile(normal, (5, 1)))
    assert path.speeds.length == pytest.approx(path.length) and list(path.speeds.speeds) == [0.04]
    assert not path.points.flags.writeable


def test_helix_perimeter_is_one_turn(helix):
    one_turn = np.hypot(2 * np.pi * RADIUS, RISE)
    assert helix_perimeter(helix) == pytest.approx(one_turn, rel=1e-5)


def test_points_on_the_helix_are_on_it_and_clipped_to_its_ends(helix):
    s = np.array([-0.01, 0.0, 0.1, 0.5, helix.length, helix.length + 0.01])
    points, normals = on_helix(helix, s)
    np.testing.assert_allclose(_radius(points), RADIUS, rtol=1e-5)
    np.testing.assert_allclose(points[[0, 1]], helix.points[[0, 0]])
    np.testing.assert_allclose(points[[-2, -1]], helix.points[[-1, -1]])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_helix_window_follows_the_helix_over_its_stretch(helix):
    perimeter = helix_perimeter(helix)
    window = helix_window(helix, perimeter, 2 * perimeter, 91, 0.009)
    assert isinstance(window, WeldPath) and window.layer == helix.index and len(window.points) == 91
    assert window.s[0] == 0.0 and window.s[-1] == pytest.approx(perimeter, rel=1e-4)
    assert window.speeds.length == pytest.approx(perimeter) and list(window.speeds.speeds) == [0.009]
    np.testing.assert_allclose(_radius(window.points), RADIUS, rtol=1e-5)
    np.testing.assert_allclose(window.points[0], on_helix(helix, np.array([perimeter]))[0][0])
    assert window.points[-1, 2] - window.points[0, 2] == pytest.approx(RISE, rel=1e-4)  # one turn up
    # unit tangents, along the circle (across the radius; at the ends along the chord, half a step off) and
    # rising with the helix
    np.testing.assert_allclose(np.linalg.norm(window.tangents, axis=1), 1.0)
    radial = window.points[:, :2] / _radius(window.points)[:, None]
    outwards = np.einsum("ij,ij->i", window.tangents[:, :2], radial)
    assert np.abs(outwards[1:-1]).max() < 1e-9 and np.abs(outwards).max() < np.sin(np.pi / 90) + 1e-9
    assert np.all(window.tangents[:, 2] > 0)


def test_look_ahead_point_is_half_a_turn_from_the_torch_half_a_layer_below(helix):
    perimeter = helix_perimeter(helix)
    for start in (0.0, perimeter):  # the first window (base top, its first half) and a later one
        s = np.linspace(start, start + perimeter, 61)
        torch = helix_window(helix, s[0], s[-1], len(s), 0.009)
        scan = look_ahead_path(helix, s, perimeter, 0.009, 0.095)
        assert isinstance(scan, ScanPath) and scan.standoff == 0.095 and len(scan.points) == len(s)
        # opposite the torch across the axis, on the surface half a turn (half a layer) below the torch
        np.testing.assert_allclose(scan.points[:, :2], -torch.points[:, :2], atol=1e-5)
        np.testing.assert_allclose(scan.points[:, 2], torch.points[:, 2] - RISE / 2, atol=1e-6)
        later = s >= perimeter / 2  # on the helix itself, half a perimeter back along it
        np.testing.assert_allclose(scan.points[later], on_helix(helix, s[later] - perimeter / 2)[0])
        # the scan takes as long as the torch's window
        assert scan.length / scan.speeds.speeds[0] == pytest.approx(torch.length / 0.009)
        np.testing.assert_allclose(np.linalg.norm(scan.tangents, axis=1), 1.0)
