"""The part as deposited for collision checking: bead boxes per layer and the few convex shapes of
`banded_geometry` (containment, tightness of the top layer, shape counts), checked against independent
test-side geometry (scipy hulls of the box corners)."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from waamopt.errors import InvalidInput
from waamopt.part import Part, place
from meshes import funnel_mesh, tube_mesh, wall_mesh
from waamopt.slicing import slice_part
from waamopt.slicing.deposited import (Banding, _stacked, _stacked_layers, banded_geometry, deposited_geometry,
                                       layer_boxes)
from waamopt.units import MM

RANGE = (1.5 * MM, 3.0 * MM)


def sliced(mesh, layer_height=2.34 * MM):
    part = place(Part(name="test", mesh=mesh, layer_height=layer_height, bead_width=4 * MM), yaw_deg=0.0)
    return slice_part(part, RANGE)


@pytest.fixture(scope="module")
def funnel_layers():
    return sliced(funnel_mesh())


def corners(center, size, rotation):
    unit = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    return center + (unit * size) @ np.asarray(rotation).T


def shape_halfspaces(geometry):
    """(A, b) with A x + b <= 0 inside, for every shape of a PartGeometry (boxes, then hulls)."""
    hulls = [corners(c, s, r) for c, s, r in zip(geometry.centers, geometry.sizes, geometry.rotations)]
    return [ConvexHull(points).equations for points in hulls + list(geometry.hulls)]


def worst_outside(points, halfspaces) -> float:
    """How far (m) the points are outside the one shape that holds them best (<= 0: inside one shape)."""
    return min(float((eq[:, :3] @ points.T + eq[:, 3:]).max()) for eq in halfspaces)


def test_every_bead_box_lies_inside_one_shape(funnel_layers):
    beads = [layer_boxes(layer, 4 * MM) for layer in funnel_layers]
    part = banded_geometry(beads)
    n_boxes = sum(len(b.centers) for b in beads)
    assert n_boxes > 400 and part.n_shapes <= 20  # a few shapes per group, O(log n) groups
    halfspaces = shape_halfspaces(part)
    for b in beads:
        for c, s, r in zip(b.centers, b.sizes, b.rotations):
            assert worst_outside(corners(c, s, r), halfspaces) <= 1e-9  # all 8 corners in one convex shape: the box is


def test_the_top_layer_stays_tight(funnel_layers):
    """The top layer's shapes hold only its own beads (no band below reaches up into it), and a point
    2 mm above the top layer's bead, or 2 mm outside it, is outside every shape."""
    beads = [layer_boxes(layer, 4 * MM) for layer in funnel_layers]
    part = banded_geometry(beads)
    top = funnel_layers[-1]
    own = [label for label in part.labels if label.startswith(f"layer{top.index}.")]
    assert own and all(not label.startswith(f"layers") or not label.endswith(f"-{top.index}") for label in part.labels)
    z_top = top.points[:, 2].max()
    below = [h for h, label in zip(part.hulls, part.labels[len(part.centers):]) if label not in own]
    assert max(h[:, 2].max() for h in below) <= beads[-2].corners()[..., 2].max() + 0.2 * MM  # the layer below's top (stacked columns: 0.2 mm)
    above = top.points + 2 * MM * top.normals
    outward = top.points + (top.points - [0, 0, 0]) * [1, 1, 0] / np.linalg.norm(top.points[:, :2], axis=1)[:, None] * 4 * MM
    halfspaces = shape_halfspaces(part)
    for p in np.vstack([above, outward])[::7]:
        assert worst_outside(p[None], halfspaces) > 0.5 * MM, p
    assert z_top == pytest.approx(0.030, abs=0.003)


def test_a_straight_wall_stays_one_box():
    layers = sliced(wall_mesh(height=0.030))
    part = banded_geometry([layer_boxes(layer, 4 * MM) for layer in layers])
    assert len(part.centers) == 1 and not part.hulls
    np.testing.assert_allclose(part.sizes[0], [0.065, 0.004, layers[-1].points[:, 2].max()], atol=1e-9)
    merged = deposited_geometry(layers, 4 * MM)
    np.testing.assert_allclose(part.sizes, merged.sizes, atol=1e-12)


def test_groups_cover_every_layer_once_top_down():
    banding = Banding(tight_layers=2, band_layers=3)
    for n in (0, 1, 2, 3, 7, 30):
        groups = banding.groups(n)
        covered = sorted(k for first, stop, _ in groups for k in range(first, stop))
        assert covered == list(range(n))
        assert [stop - first for first, stop, _ in groups[: min(n, 2)]] == [1] * min(n, 2)  # the top layers alone
        sizes = [stop - first for first, stop, _ in groups[2:]]
        assert all(b >= a or b == sizes[-1] for a, b in zip(sizes, sizes[1:]))  # growing downwards
    assert len(Banding().groups(1000)) <= 10
    with pytest.raises(InvalidInput):
        Banding(tight_layers=0)


def test_layerwise_stacking_equals_the_one_by_one_reference():
    """The vectorised layer-to-layer stacking makes the same columns as `_stacked`, box by box."""
    layers = sliced(tube_mesh(height=0.020))
    beads = [layer_boxes(layer, 4 * MM) for layer in layers]
    C, S, R, members = _stacked_layers(beads, 0.2e-3)
    c_ref, s_ref, r_ref, m_ref = _stacked(np.concatenate([b.centers for b in beads]), np.concatenate([b.sizes for b in beads]),
                                          np.concatenate([b.rotations for b in beads]), 0.2e-3)
    assert sorted(map(sorted, members)) == sorted(map(sorted, m_ref))
    order = {tuple(sorted(m)): k for k, m in enumerate(m_ref)}
    for k, m in enumerate(members):
        j = order[tuple(sorted(m))]
        np.testing.assert_allclose(C[k], c_ref[j], atol=1e-12)
        np.testing.assert_allclose(S[k], s_ref[j], atol=1e-12)
    assert len(C) < sum(len(b.centers) for b in beads)  # some boxes of the tube's loops do stack


def test_regions_are_banded_apart():
    """Two parallel walls on one plate: every bead is inside a shape of its own region, and no shape reaches
    into the gap between the walls (a band of both regions would fill it)."""
    from meshes import walls_mesh

    layers = sliced(walls_mesh(2, length=0.05, height=0.02, gap=0.03))
    assert {layer.region for layer in layers} == {0, 1} and len(layers) > 10
    beads = [layer_boxes(layer, 4 * MM) for layer in layers]
    part = banded_geometry(beads)
    assert all(label.startswith(("region0.", "region1.")) for label in part.labels)
    halfspaces = shape_halfspaces(part)
    for b in beads:
        for c, s, r in zip(b.centers, b.sizes, b.rotations):
            assert worst_outside(corners(c, s, r), halfspaces) <= 1e-9
    x = np.linspace(-0.03, 0.03, 31)
    for z in (0.003, 0.012):  # 5 mm from either wall, anywhere along them, at any height: free
        for y in (-0.01, 0.0, 0.01):
            gap = np.column_stack([x, np.full(31, y), np.full(31, z)])
            assert min(worst_outside(p[None], halfspaces) for p in gap) > 2e-3
