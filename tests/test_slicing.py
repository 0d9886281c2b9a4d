"""Slicing: properties of the layers of generated walls, blades and tubes, and the errors it must raise."""

import math

import numpy as np
import pytest
import shapely
import trimesh
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, box

from waamopt.errors import InvalidInput
from waamopt.part import HelicalSlicing, NonplanarSlicing, Part, PlanarSlicing, load_part, place, place_as_specified
from meshes import blade_mesh, polyline_wall_mesh, prism_mesh, tube_mesh, wall_mesh
from waamopt.resources import data_path
from waamopt.slicing import medial_curve, slice_part
from waamopt.slicing.medial import medial_curves
from waamopt.units import MM

RANGE = (1.5 * MM, 3.0 * MM)  # ER4043 100 ipm within speed caps of about 3.3..10 mm/s
# Few examples, no shrinking: one slicing takes ~0.1-0.5 s and shrinking a failure would take minutes.
FEW = settings(max_examples=8, deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate])


def placed(mesh, yaw_deg=None, **kw):
    kw.setdefault("layer_height", 2.34 * MM)
    kw.setdefault("bead_width", 4 * MM)
    return place(Part(name=kw.pop("name", "test"), mesh=mesh, **kw), yaw_deg=yaw_deg)


def polyline_distance(points, polyline, closed):
    """Distance of each point to a polyline (brute force, test-side)."""
    pts = np.vstack([polyline, polyline[:1]]) if closed else polyline
    a, b = pts[:-1], pts[1:]
    ab = b - a
    t = np.clip(np.einsum("pij,ij->pi", points[:, None] - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    foot = a + t[..., None] * ab
    return np.linalg.norm(foot - points[:, None], axis=2).min(axis=1)


def xy_area(loop):
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def check_layers(part, layers, thickness_range, surface_tol=0.3 * MM, stack_tol=0.3 * MM):
    """The invariants every slicing must keep."""
    lo, hi = thickness_range
    assert [layer.index for layer in layers] == list(range(len(layers)))
    assert [layer.base for layer in layers] == [k < part.base_layers for k in range(len(layers))]
    assert all(np.all(layer.thickness[layer.base] == layer.thickness[layer.base]) for layer in layers)
    mean_z = [layer.points[:, 2].mean() for layer in layers]
    assert np.all(np.diff(mean_z) > 0)
    query = trimesh.proximity.ProximityQuery(part.mesh)
    for k, layer in enumerate(layers):
        assert len(layer.points) >= 2 and layer.length > 0
        np.testing.assert_allclose(np.linalg.norm(layer.normals, axis=1), 1.0, atol=1e-9)
        assert np.all(layer.thickness >= lo - 1e-9) and np.all(layer.thickness <= hi + 1e-9)
        steps = layer.segment_lengths  # even, or (a blended corner) finer where the curve bends
        assert np.all(steps <= 1.1 * part.point_spacing) and np.median(steps) >= 0.9 * part.point_spacing
        # normals are perpendicular to the curve
        tangent = np.gradient(layer.points, axis=0)
        cos = np.einsum("ij,ij->i", tangent, layer.normals) / np.linalg.norm(tangent, axis=1)
        assert np.all(np.abs(cos[1:-1]) < 0.05)
        # the curve lies within the wall: within half a bead (and a little) of the mesh surface
        sample = layer.points[:: max(1, len(layer.points) // 150)]
        assert np.all(np.abs(query.signed_distance(sample)) <= part.bead_width / 2 + surface_tol)
        # going back along the normal by the thickness lands on the previous layer's top (or on the plate)
        foot = layer.points - layer.thickness[:, None] * layer.normals
        if layer.helical:  # after the first turn the foot lands on the turn below
            later = layer.points[:, 2] >= layer.points[0, 2] + part.layer_height
            assert polyline_distance(foot[later][::7], layer.points, False).max() < 0.05 * MM
        elif k == 0:
            np.testing.assert_allclose(foot[:, 2], 0.0, atol=1e-9)
        else:
            previous = layers[k - 1]
            miss = polyline_distance(foot, previous.points, previous.closed)
            s = layer.arclength
            inner = layer.closed | ((s > part.bead_width) & (s < s[-1] - part.bead_width))
            assert miss[inner].max() <= stack_tol
            # at the ends of a tilted layer the normal (square to the curve) leans off the wall's end face
            tilt = np.sqrt(np.clip(1 - layer.normals[:, 2] ** 2, 0, 1))
            assert np.all(miss <= stack_tol + layer.thickness * tilt)
            # and this layer is above the previous one along its build direction
            assert np.all(np.einsum("ij,ij->i", layer.points - foot, layer.normals) > 0)
    flat = [layer for layer in layers if not layer.helical]
    for a, b in zip(flat, flat[1:]):  # travel directions alternate
        if a.closed and b.closed:
            assert np.sign(xy_area(a.points)) == -np.sign(xy_area(b.points))
        elif not a.closed and not b.closed:
            assert np.dot(a.points[-1] - a.points[0], b.points[-1] - b.points[0]) < 0


# ------------------------------------------------------------------------------------------ medial curve


def test_medial_curve_of_a_rectangle_spans_its_length_on_the_midline():
    curve = medial_curve(box(-0.0325, -0.002, 0.0325, 0.002), 0.0005)
    assert not curve.closed and curve.width == pytest.approx(0.004, abs=0.0002)
    assert np.abs(curve.points[:, 1]).max() < 1e-6
    assert sorted([curve.points[0, 0], curve.points[-1, 0]]) == pytest.approx([-0.0325, 0.0325], abs=1e-6)


def test_medial_curve_of_an_annulus_is_the_mid_circle():
    ring = Point(0, 0).buffer(0.037, 128).difference(Point(0, 0).buffer(0.033, 128))
    curve = medial_curve(ring, 0.0005)
    assert curve.closed
    np.testing.assert_allclose(np.hypot(*curve.points.T), 0.035, atol=2e-5)
    angles = np.unwrap(np.arctan2(curve.points[:, 1], curve.points[:, 0]))
    assert abs(angles[-1] - angles[0]) == pytest.approx(2 * math.pi, abs=0.05)


@given(radius=st.floats(0.02, 0.1), sweep=st.floats(0.5, 2.5), width=st.floats(0.002, 0.006))
@settings(max_examples=15, deadline=None)
def test_medial_curve_of_an_arc_strip(radius, sweep, width):
    arc = shapely.LineString([(radius * math.cos(t), radius * math.sin(t)) for t in np.linspace(0, sweep, 200)])
    curve = medial_curve(arc.buffer(width / 2, cap_style="flat"), width / 8)
    r = np.hypot(*curve.points.T)
    assert np.all(np.abs(r - radius) < 0.03 * width + width**2 / (4 * radius))  # tangent end extensions
    span = np.ptp(np.arctan2(curve.points[:, 1], curve.points[:, 0]))
    assert span == pytest.approx(sweep, abs=width / radius * 0.2)


def test_branched_section_is_refused():
    tee = shapely.union(box(-0.03, -0.002, 0.03, 0.002), box(-0.002, 0.0, 0.002, 0.025))
    with pytest.raises(InvalidInput, match="branches"):
        medial_curve(tee, 0.0005, "tee")


# ------------------------------------------------------------------------------------------ planar walls


@FEW
@given(
    length=st.floats(30, 120), height=st.floats(20, 70), dh=st.floats(1.6, 2.8), base=st.integers(0, 2),
    spacing=st.sampled_from([0.8, 1.0, 1.5]),
)
def test_planar_wall_layers(length, height, dh, base, spacing):
    part = placed(wall_mesh(length * MM, 4 * MM, height * MM), layer_height=dh * MM, base_layers=base,
                  point_spacing=spacing * MM)
    layers = slice_part(part, RANGE)
    check_layers(part, layers, RANGE)
    assert len(layers) == math.ceil(height / dh - 0.5)  # rounded, a tie down
    top = layers[-1].points[:, 2]
    assert np.all(np.abs(top - height * MM) <= dh * MM / 2 + 1e-9)
    for layer in layers:
        # (micrometre-level section/medial noise: a 2 um offset between layers 2 mm apart tilts a normal by 1e-3)
        np.testing.assert_allclose(layer.normals, np.tile([0, 0, 1.0], (len(layer.points), 1)), atol=5e-3)
        np.testing.assert_allclose(layer.thickness, dh * MM, rtol=1e-6)
        np.testing.assert_allclose(layer.points[:, 1], 0.0, atol=5e-5)  # on the wall's mid-plane
        assert sorted(layer.points[[0, -1], 0]) == pytest.approx([-length * MM / 2, length * MM / 2], abs=1e-6)
    # thicknesses add up to the height at every point
    stacked = sum(layer.thickness.mean() for layer in layers)
    assert stacked == pytest.approx(top.mean())


def test_leaning_wall_grows_along_its_lean():
    lean = 20.0
    part = placed(wall_mesh(lean_deg=lean), base_layers=1)
    layers = slice_part(part, (1.5 * MM, 3.0 * MM))
    check_layers(part, layers, RANGE)
    c, s = math.cos(math.radians(lean)), math.sin(math.radians(lean))
    y0 = part.mesh.bounds[0, 1] + 0.002  # the mid-plane at z = 0
    for layer in layers:
        np.testing.assert_allclose(layer.normals[:, :2] @ [0, 1], s, atol=1e-6)
        np.testing.assert_allclose(layer.normals[:, 2], c, atol=1e-6)
        np.testing.assert_allclose(layer.thickness, 2.34 * MM / c, rtol=1e-6)
        np.testing.assert_allclose(layer.points[:, 1], y0 + layer.points[:, 2] * s / c, atol=5e-5)


# -------------------------------------------------------------------------------------- non-planar blade


@FEW
@given(
    twist=st.floats(15, 25), chord=st.floats(70, 90), short=st.floats(35, 40), tall=st.floats(52, 58),
    camber=st.floats(0.0, 10.0),
)
@pytest.mark.slow
def test_blade_fan_layers(twist, chord, short, tall, camber):
    """(Blades in this box can be fanned within RANGE; a 34 -> 60 mm blade with a strong twist cannot: its
    thin end needs 1.5 mm layers when its leaning tall end needs 3.1 mm, see the error test below.)"""
    mesh = blade_mesh(chord=chord * MM, height_short=short * MM, height_tall=tall * MM, camber=camber * MM,
                      twist_deg=twist)
    part = placed(mesh, slicing=NonplanarSlicing())
    layers = slice_part(part, RANGE)
    check_layers(part, layers, RANGE)
    fan = layers[part.base_layers:]
    for layer in fan:  # not parallel: the thickness changes along every layer
        t = layer.thickness
        assert (t.max() - t.min()) / t.mean() > 0.10
        assert layer.points[np.argmax(t), 0] > layer.points[np.argmin(t), 0]  # thick at the tall end (+x)
    # the number of fan layers is the best the range allows: one layer more or less (all thicknesses scaled by
    # n / (n -+ 1)) would be either out of range or farther from the desired layer height on average
    t = np.concatenate([layer.thickness for layer in fan])
    n = len(fan)
    for other in (n - 1, n + 1):
        scaled = t * n / other
        in_range = scaled.min() >= RANGE[0] * 1.005 and scaled.max() <= RANGE[1] * 0.995  # clearly feasible
        assert not in_range or abs(scaled.mean() - part.layer_height) >= abs(t.mean() - part.layer_height) - 0.01 * MM
    # the last layer follows the sloped top edge, from the short end to the tall end
    last = layers[-1].points
    assert np.abs(trimesh.proximity.ProximityQuery(part.mesh).signed_distance(last[::5])).max() < 2.5 * MM
    assert last[:, 2].min() == pytest.approx(short * MM, abs=1.0 * MM)
    assert last[:, 2].max() == pytest.approx(tall * MM, abs=1.0 * MM)
    # the curves run along the middle of the wall, half a bead from both faces (away from the ends)
    query = trimesh.proximity.ProximityQuery(part.mesh)
    for layer in layers[:-2:3]:  # (the top two layers come within half a bead of the sloped top face)
        inner = layer.points[4:-4:4]
        np.testing.assert_allclose(query.signed_distance(inner), part.bead_width / 2, atol=0.15 * MM)


@pytest.mark.slow
def test_bundled_parts_slice():
    for name, thickness_range in (("wall", RANGE), ("blade", RANGE), ("cylinder", (1.3 * MM, 2.2 * MM)), ("funnel", RANGE)):
        part = place_as_specified(load_part(data_path("parts", f"{name}.yaml")))
        layers = slice_part(part, thickness_range)
        check_layers(part, layers, thickness_range)
        assert layers[-1].points[:, 2].max() == pytest.approx(part.height, abs=part.layer_height / 2)


# ----------------------------------------------------------------------------------------- helical tube


@FEW
@given(radius=st.floats(20, 60), height=st.floats(20, 50), dh=st.floats(1.4, 2.0), base=st.integers(0, 3),
       seam=st.floats(-180, 180))
@pytest.mark.slow
def test_helical_tube(radius, height, dh, base, seam):
    part = placed(tube_mesh(radius * MM, 4 * MM, height * MM), layer_height=dh * MM, base_layers=base,
                  slicing=HelicalSlicing(seam_angle=math.radians(seam)), mode="continuous")
    thickness_range = (1.3 * MM, 2.2 * MM)
    layers = slice_part(part, thickness_range)
    check_layers(part, layers, thickness_range)
    assert len(layers) == base + 1
    assert all(layer.closed and not layer.helical for layer in layers[:-1])
    helix = layers[-1]
    assert helix.helical and not helix.closed and not helix.base
    p = helix.points
    z_base = base * dh * MM
    turns = round((height - base * dh) / dh)
    assert p[0, 2] == pytest.approx(z_base, abs=1e-9)
    assert p[-1, 2] == pytest.approx(z_base + turns * dh * MM, abs=1e-9)
    assert abs(p[-1, 2] - height * MM) <= dh * MM / 2 + 1e-9
    # one continuous path: uniform steps, z linear in path position
    s = helix.arclength
    assert np.ptp(helix.segment_lengths) < 0.02 * MM
    fit = np.polyfit(s, p[:, 2], 1)
    assert np.abs(np.polyval(fit, s) - p[:, 2]).max() < 0.02 * MM
    # one layer height per turn, on the tube's mid radius
    angle = np.unwrap(np.arctan2(p[:, 1], p[:, 0]))
    direction = 1 if base % 2 == 0 else -1  # the helix is layer `base`: directions alternate from ccw at 0
    assert np.all(direction * np.diff(angle) > 0)
    assert abs(angle[-1] - angle[0]) == pytest.approx(2 * math.pi * turns, rel=1e-3)
    rise = np.polyfit(direction * (angle - angle[0]), p[:, 2], 1)[0] * 2 * math.pi
    assert rise == pytest.approx(dh * MM, rel=2e-3)
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), radius * MM, atol=0.05 * MM)
    np.testing.assert_allclose(helix.thickness, dh * MM)
    assert np.all(helix.normals[:, 2] > 0.999)
    # every loop and the helix start at the seam angle
    for layer in layers:
        start = math.degrees(math.atan2(layer.points[0, 1], layer.points[0, 0]))
        assert abs((start - seam + 180) % 360 - 180) < 0.5


def test_planar_tube_loops_alternate_and_share_their_seam():
    part = placed(tube_mesh(0.03, 0.004, 0.02), layer_height=1.8 * MM, slicing=PlanarSlicing(math.radians(-120)))
    layers = slice_part(part, (1.3 * MM, 2.2 * MM))
    check_layers(part, layers, (1.3 * MM, 2.2 * MM))
    assert all(layer.closed for layer in layers) and len(layers) == math.ceil(20 / 1.8 - 0.5)
    for layer in layers:
        np.testing.assert_allclose(np.hypot(layer.points[:, 0], layer.points[:, 1]), 0.03, atol=0.05 * MM)
        start = math.degrees(math.atan2(layer.points[0, 1], layer.points[0, 0]))
        assert start == pytest.approx(-120, abs=0.5)
        np.testing.assert_allclose(layer.thickness, 1.8 * MM, rtol=1e-4)


# ------------------------------------------------------------------------------------------------ errors


def test_gap_in_the_part_is_named():
    lower = wall_mesh(height=0.02)
    upper = wall_mesh(height=0.02)
    upper.apply_translation((0, 0, 0.03))
    part = placed(trimesh.util.concatenate([lower, upper]))
    with pytest.raises(InvalidInput, match=r"layer \d+: the section at z = 2\d\.\d+ mm is empty"):
        slice_part(part, RANGE)


def test_two_walls_side_by_side_are_two_regions_per_level():
    left, right = wall_mesh(height=0.02), wall_mesh(length=0.04, height=0.02)
    left.apply_translation((0, -0.01, 0))
    right.apply_translation((0, 0.01, 0))
    part = placed(trimesh.util.concatenate([left, right]))
    layers = slice_part(part, RANGE)
    levels = sorted({layer.level for layer in layers})
    assert [layer.index for layer in layers] == list(range(len(layers)))
    assert len(layers) == 2 * len(levels)  # each level welds both walls, one after the other
    for level in levels:
        passes = [layer for layer in layers if layer.level == level]
        assert sorted(p.region for p in passes) == [0, 1]
        # each pass stays on its own wall (y = -10 or +10 mm) at its level's height, the same region as below
        for p in passes:
            assert np.abs(np.abs(p.points[:, 1]) - 0.01).max() < 0.5e-3
        sides = {p.region: np.sign(p.points[0, 1]) for p in passes}
        assert sides == {p.region: np.sign(p.points[0, 1]) for p in layers if p.level == levels[0]}
    for a, b in zip(layers, layers[1:]):  # a level's passes before the next level's
        assert b.level in (a.level, a.level + 1)
    check_support_of = [layer for layer in layers if layer.level > 0]
    assert all(np.all(layer.thickness > 0) for layer in check_support_of)


def test_regions_are_welded_in_order_of_shortest_travel():
    walls = []
    for x in (-0.05, 0.0, 0.05):  # three short walls along x: the middle one is never skipped
        wall = wall_mesh(length=0.02, height=0.006)
        wall.apply_translation((x, 0, 0))
        walls.append(wall)
    layers = slice_part(placed(trimesh.util.concatenate(walls)), RANGE)
    for level in sorted({layer.level for layer in layers}):
        centres = [float(layer.points[:, 0].mean()) for layer in layers if layer.level == level]
        assert centres == sorted(centres) or centres == sorted(centres, reverse=True)


BRANCHED = {  # one-bead sections that branch: (outline, number of beads)
    "tee": (shapely.union(box(-0.03, -0.002, 0.03, 0.002), box(-0.002, 0.0, 0.002, 0.025)), 2),
    "cross": (shapely.union(box(-0.03, -0.002, 0.03, 0.002), box(-0.002, -0.025, 0.002, 0.025)), 3),
    "comb": (shapely.union_all([box(-0.03, -0.002, 0.03, 0.002)]
                               + [box(x - 0.002, 0, x + 0.002, 0.02) for x in (-0.02, 0, 0.02)]), 4),
    "y": (shapely.union_all([shapely.LineString(line).buffer(0.002, cap_style="flat") for line in
                             ([(0, 0), (0, 0.02)], [(0, 0.02), (0.015, 0.035)], [(0, 0.02), (-0.015, 0.035)])]), 2),
}


@pytest.mark.parametrize("name", BRANCHED)
def test_a_branched_section_is_one_bead_per_arm_covering_it_once(name):
    outline, beads = BRANCHED[name]
    curves = medial_curves(outline, 0.0005, name)
    assert len(curves) == beads and not any(c.closed for c in curves)
    cover = [shapely.LineString(c.points).buffer(0.002, cap_style="flat") for c in curves]  # 4 mm beads
    union = shapely.union_all(cover)
    assert union.intersection(outline).area > 0.97 * outline.area  # the whole section is welded ...
    assert sum(c.area for c in cover) - union.area < 0.01 * outline.area  # ... and the junctions once
    assert union.difference(outline).area < 0.01 * outline.area


def test_an_arm_that_branches_again_is_refused_naming_the_point():
    tree = shapely.union_all([box(-0.04, -0.002, 0.04, 0.002), box(-0.002, 0, 0.002, 0.03), box(0, 0.013, 0.012, 0.017)])
    with pytest.raises(InvalidInput, match=r"an arm of the section branches again .* at \(0\.\d, 15\.\d\) mm"):
        medial_curves(tree, 0.0005, "tree")


def test_a_tee_wall_is_welded_as_a_pass_along_the_top_and_one_up_the_stem():
    stem = trimesh.creation.box(extents=(0.004, 0.03, 0.012))
    stem.apply_translation((0, 0.015, 0.006))
    tee = trimesh.boolean.union([wall_mesh(height=0.012), stem])
    layers = slice_part(placed(tee, yaw_deg=0.0, base_layers=1), RANGE)
    for level in sorted({layer.level for layer in layers}):
        passes = [layer for layer in layers if layer.level == level]
        assert len(passes) == 2
        top, arm = sorted(passes, key=lambda layer: np.ptp(layer.points[:, 0]), reverse=True)
        assert np.ptp(top.points[:, 0]) > 0.06 and np.abs(arm.points[:, 0]).max() < 0.5 * MM
        y0 = top.points[:, 1].mean()  # from the top bead's edge out to the stem's end
        assert arm.points[:, 1].min() - y0 > 1.5 * MM and arm.points[:, 1].max() - y0 > 29.5 * MM
    assert len({layer.region for layer in layers}) == 2  # each arm continues the one below


@pytest.mark.parametrize("key, kw", [
    ("layer_height_mm", {"layer_height": 4.0 * MM}),
    ("layer_height_mm", {"layer_height": 1.0 * MM}),
    ("base_layer_height_mm", {"base_layer_height": 3.5 * MM}),
])
def test_layer_height_outside_the_range_is_named(key, kw):
    with pytest.raises(InvalidInput, match=key + r" = \d\.\d+ \(layers"):
        slice_part(placed(wall_mesh(), **kw), RANGE)


def test_a_taller_part_just_gets_more_layers():
    assert len(slice_part(placed(wall_mesh(height=0.2)), RANGE)) == round(200 / 2.34)


def test_blade_too_steep_for_the_range_names_layer_point_and_thickness():
    part = placed(blade_mesh(height_short=0.015, height_tall=0.060), slicing=NonplanarSlicing())
    with pytest.raises(InvalidInput, match=r"layer \d+ point \d+ at \(.*\) mm: thickness \d\.\d+ mm is outside .*; another layer_height_mm"):
        slice_part(part, RANGE)


def test_helical_slicing_needs_a_tube():
    with pytest.raises(InvalidInput, match="tube"):
        slice_part(placed(wall_mesh(), slicing=HelicalSlicing(), mode="continuous"), RANGE)


def test_unplaced_part_and_bad_range_are_refused():
    unplaced = Part(name="raw", mesh=wall_mesh(), layer_height=2.34 * MM, bead_width=4 * MM)
    with pytest.raises(InvalidInput, match="place"):
        slice_part(unplaced, RANGE)
    with pytest.raises(InvalidInput, match="thickness_range"):
        slice_part(placed(wall_mesh()), (3 * MM, 1.5 * MM))


def test_part_shorter_than_its_base_is_refused():
    with pytest.raises(InvalidInput, match="no room"):
        slice_part(placed(wall_mesh(height=0.005), base_layers=2), RANGE)


def _box_corners(center, size, rotation):
    unit = np.array(np.meshgrid(*[[-0.5, 0.5]] * 3)).reshape(3, -1).T
    return (unit * size) @ np.asarray(rotation).T + center


def _inside_some_box(points, geometry, tol=1e-9):
    return any(np.all(np.abs((points - c) @ R) <= s / 2 + tol)
               for c, s, R in zip(geometry.centers, geometry.sizes, geometry.rotations))


def _layer(index, points, dh):
    from waamopt.slicing.layer import Layer

    points = np.asarray(points, dtype=float)
    return Layer(index, points, np.tile([0.0, 0.0, 1.0], (len(points), 1)), np.full(len(points), dh))


def test_stacked_layers_become_one_box_that_bounds_them():
    from waamopt.slicing.deposited import deposited_geometry

    dh, x = 2e-3, np.linspace(-0.0325, 0.0325, 14)
    wall = [_layer(k, np.column_stack([x if k % 2 == 0 else x[::-1], 0 * x, np.full_like(x, (k + 1) * dh)]), dh)
            for k in range(10)]  # alternating travel directions
    per_layer = deposited_geometry(wall, 4e-3, stack_tolerance=0)
    merged = deposited_geometry(wall, 4e-3)
    assert len(per_layer.centers) == 10 and len(merged.centers) == 1
    np.testing.assert_allclose(merged.sizes[0], [0.065, 4e-3, 10 * dh], atol=1e-12)
    np.testing.assert_allclose(merged.centers[0], [0.0, 0.0, 5 * dh], atol=1e-12)
    # an arc of a tube stacked 6 times with a slight twist on the last 3: the twisted ones stay apart
    t = np.linspace(0.0, 1.0, 20)
    ring = lambda k, twist: np.column_stack([0.035 * np.cos(t + twist), 0.035 * np.sin(t + twist), np.full_like(t, (k + 1) * dh)])
    stack = [_layer(k, ring(k, 0.0 if k < 3 else 0.02 * (k - 2)), dh) for k in range(6)]
    separate = deposited_geometry(stack, 4e-3, stack_tolerance=0)
    together = deposited_geometry(stack, 4e-3)
    boxes_per_arc = len(separate.centers) // 6
    assert len(together.centers) == boxes_per_arc * (1 + 3)  # the first three stacked, the twisted ones not
    for c, s, R in zip(separate.centers, separate.sizes, separate.rotations):
        assert _inside_some_box(_box_corners(c, s, R), together)  # never less volume


def jogged_wall(jog: float, ratio: float):
    """A wall whose upper half is shifted sideways by `jog` (m): a bead there sits off the one below."""
    low = prism_mesh(shapely.box(-0.025, -0.002, 0.025, 0.002), 0.0105)
    high = prism_mesh(shapely.box(-0.025, -0.002 + jog, 0.025, 0.002 + jog), 0.01)
    high.apply_translation((0, 0, 0.0105))
    part = Part("jog", trimesh.boolean.union([low, high]), layer_height=2.34e-3, bead_width=4e-3, base_layers=1,
                max_bead_offset_ratio=ratio)
    return place(part, yaw_deg=0.0)


def test_a_bead_that_would_land_off_the_one_below_is_refused_with_its_setting():
    layers = slice_part(jogged_wall(1.5e-3, 0.5), (1.2e-3, 3.5e-3))  # 1.5 mm off: lands on the bead below
    offsets = [np.abs((b.points - b.thickness[:, None] * b.normals)[:, 1] - a.points[:, 1].mean()).max()
               for a, b in zip(layers, layers[1:])]
    assert 1e-3 < max(offsets) <= 2e-3  # one bead sits off the one below, within half a bead width
    with pytest.raises(InvalidInput, match=r"layer \d point \d+ .* mm off the beads below, more than "
                                           r"max_bead_offset_ratio = 0.25 bead widths"):
        slice_part(jogged_wall(1.5e-3, 0.25), (1.2e-3, 3.5e-3))


def test_a_leaning_wall_is_sliced_along_its_lean():
    part = placed(wall_mesh(length=0.05, height=0.03, lean_deg=30.0))
    layers = slice_part(part, (1.2e-3, 3.5e-3))
    lean = [np.degrees(np.arccos(layer.normals[:, 2].mean())) for layer in layers[1:-1]]
    np.testing.assert_allclose(lean, 30.0, atol=0.5)  # the build directions follow the wall
    thick = np.concatenate([layer.thickness for layer in layers[1:]])
    np.testing.assert_allclose(thick, part.layer_height / np.cos(np.radians(30.0)), rtol=0.02)


def test_a_wide_section_is_filled_with_overlapping_beads_outside_in_then_inside_out():
    part = placed(wall_mesh(length=0.05, thickness=0.010, height=0.007), stepover_ratio=0.7)
    layers = slice_part(part, (1.2e-3, 3.5e-3))
    levels = sorted({layer.level for layer in layers})
    assert len(levels) == 3
    for level in levels:
        beads = [layer for layer in layers if layer.level == level]
        assert [b.closed for b in beads] == ([True, False] if level % 2 == 0 else [False, True])  # loop, centre
        assert all(b.stepover == 0.7 for b in beads)
        loop = next(b for b in beads if b.closed)
        centre = next(b for b in beads if not b.closed)
        # the loop runs half a bead inside the 10 mm wide section, the centre bead on its centre line
        assert np.abs(np.abs(loop.points[:, 1]).max() - 3e-3) < 0.05e-3
        assert np.abs(centre.points[:, 1]).max() < 0.05e-3
        # neighbouring beads overlap (their centres less than a bead width apart): no gap in the section
        long_side = np.abs(loop.points[:, 0]) < 0.02
        assert np.abs(loop.points[long_side, 1]).min() - np.abs(centre.points[:, 1]).max() < 4e-3
    # each bead continues its own bead of the level below
    for layer in layers:
        if layer.level:
            below = [b for b in layers if b.level == layer.level - 1 and b.region == layer.region]
            assert len(below) == 1 and below[0].closed == layer.closed


def test_overlapped_beads_are_held_to_the_depositable_range_of_one_bead():
    # 2.34 mm layers of beads 0.7 apart need 1.64 mm beads: inside [1.2, 3.5]; beads 0.4 apart need 0.94 mm: no
    with pytest.raises(InvalidInput, match=r"thickness x stepover_ratio 0.4 = 0.936 mm\) is outside"):
        slice_part(placed(wall_mesh(length=0.05, thickness=0.010, height=0.007), stepover_ratio=0.4), (1.2e-3, 3.5e-3))


def test_the_overlapped_model_lays_the_layer_height_of_beads_a_stepover_apart():
    from waamopt.process import deposition_model

    model = deposition_model("ER4043", 100)
    beads = model.overlapped(0.7)
    assert beads.height_mm(6.0) == pytest.approx(model.height_mm(6.0) / 0.7)
    assert beads.speed_mm_s(2.34) == pytest.approx(model.speed_mm_s(2.34 * 0.7))
    assert model.bead_speed(2.34e-3, 0.7) == pytest.approx(model.speed_mm_s(2.34 * 0.7) * 1e-3)
    assert model.overlapped(1.0) is model
    with pytest.raises(InvalidInput, match="stepover"):
        model.overlapped(0.0)


@pytest.mark.parametrize("name, section, worst", [
    ("a disc", shapely.Point(0, 0).buffer(0.012, 64), 2.0e-3),
    ("a 9 mm ring", shapely.Point(0, 0).buffer(0.0345, 64).difference(shapely.Point(0, 0).buffer(0.0255, 64)), 2.0e-3),
    ("a 9 mm L", shapely.LineString([[-0.03, 0], [0.02, 0], [0.02, 0.03]]).buffer(0.0045, cap_style="flat",
                                                                                 join_style="mitre"), 2.0e-3 * 2**0.5),
    ("a block with a hole", box(-0.02, -0.01, 0.02, 0.01).difference(box(-0.005, -0.003, 0.005, 0.003)), 2.0e-3 * 2**0.5),
])
def test_the_contour_fill_covers_the_section(name, section, worst):
    """Every point of the section lies within half a bead of a bead's centre line (a sharp corner of the
    section within half a bead diagonal: a round bead cannot fill it)."""
    from waamopt.slicing.fill import contour_beads

    beads = contour_beads(section, 4e-3, 0.7, name)
    lines = [shapely.LinearRing(p) if closed else shapely.LineString(p) for p, closed in beads]
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = section.bounds
    points = rng.uniform([x0, y0], [x1, y1], (3000, 2))
    points = points[shapely.contains_xy(section, points[:, 0], points[:, 1])]
    distance = np.min([shapely.distance(line, shapely.points(points)) for line in lines], axis=0)
    assert distance.max() <= worst + 0.05e-3


def _axis(tilt_deg: float, towards: str = "y") -> tuple[float, float, float]:
    t = math.radians(tilt_deg)
    return (0.0, math.sin(t), math.cos(t)) if towards == "y" else (math.sin(t), 0.0, math.cos(t))


@pytest.mark.parametrize("lean", [30.0, 50.0])
def test_a_leaning_wall_sliced_along_its_axis_stacks_square_beads(lean):
    """Layers normal to a tilted build axis: every bead one layer height thick along the axis, right on the
    bead below; horizontal layers of the same wall are h / cos(lean) thick along the lean (out of range at
    50 deg: refused)."""
    mesh = wall_mesh(length=0.05, height=0.03, lean_deg=lean)
    part = placed(mesh, yaw_deg=0.0, base_layers=0, slicing=PlanarSlicing(build_axis=_axis(lean)))
    layers = slice_part(part, RANGE)
    # (the last one, cut inside the wall's horizontal top, sits a little off the middle: the last two lean
    # a few degrees off the axis)
    np.testing.assert_allclose(np.concatenate([l.thickness for l in layers]), part.layer_height, rtol=0.01)
    for layer in layers[:-2]:
        np.testing.assert_allclose(layer.normals @ part.build_axis, 1.0, atol=1e-4)
    for a, b in zip(layers[:-3], layers[1:-2]):  # each bead right on the one below (the last two: near it)
        assert polyline_distance(b.points - b.thickness[:, None] * b.normals, a.points, a.closed).max() < 0.05 * MM
    v = part.mesh.vertices
    top_middle = v[v[:, 2] > v[:, 2].max() - 1e-9].mean(axis=0) @ part.build_axis  # of the top face, along the axis
    assert abs(float((layers[-1].points @ part.build_axis).mean()) - top_middle) < part.layer_height
    flat = placed(mesh, yaw_deg=0.0, base_layers=0)
    if part.layer_height / math.cos(math.radians(lean)) > RANGE[1]:
        with pytest.raises(InvalidInput, match="outside the depositable range"):
            slice_part(flat, RANGE)
    else:
        assert len(slice_part(flat, RANGE)) < len(layers)  # thicker beads, fewer of them


def test_a_wedge_under_the_first_tilted_layer_that_the_process_cannot_lay_is_refused_with_its_setting():
    """The axis tilted along a wall 50 mm long: the first plane normal to it lies 17 mm higher at one end of
    the horizontal base than at the other, one bead cannot fill that."""
    mesh = wall_mesh(length=0.05, height=0.03)
    shear = np.eye(4)
    shear[0, 2] = math.tan(math.radians(20.0))
    mesh.apply_transform(shear)
    part = placed(mesh, yaw_deg=0.0, base_layers=1, slicing=PlanarSlicing(build_axis=_axis(20.0, "x")))
    with pytest.raises(InvalidInput, match=r"layer 1 .* outside the depositable range .*planar.build_axis"):
        slice_part(part, RANGE)
    assert len(slice_part(placed(mesh, yaw_deg=0.0, base_layers=1), RANGE)) > 1  # horizontal layers: fine


def test_the_build_axis_turns_with_the_placement_and_is_checked():
    part = Part(name="w", mesh=wall_mesh(), layer_height=2.34 * MM, bead_width=4 * MM,
                slicing=PlanarSlicing(build_axis=_axis(30.0)))
    np.testing.assert_allclose(place(part, yaw_deg=90.0).build_axis, [-0.5, 0.0, math.cos(math.radians(30))], atol=1e-12)
    from waamopt.part import PartSpec

    base = dict(name="w", mesh="w.stl", material="ER4043", feed_ipm=100, layer_height_mm=2.34, base_layers=1,
                bead_width_mm=4, slicing="planar", mode="stepwise")
    assert PartSpec(**base, planar={"build_axis": [0, 1, 1]}).slicing_settings().build_axis == pytest.approx(
        (0.0, math.sqrt(0.5), math.sqrt(0.5)))
    for bad, what in (([0, 0, 0], "non-zero"), ([1, 0, 0.1], "leans 84.3 deg"), ([0, 0, float("nan")], "finite")):
        with pytest.raises(ValueError, match=f"(?s)planar.build_axis.*{what}"):
            PartSpec(**base, planar={"build_axis": bad})


def test_a_sharp_bend_is_one_bead_not_an_arm_and_a_fold_no_bead_fits_is_refused():
    """The outside of a 135 deg bend of a one-bead wall has a long spur of its centre line into the corner:
    not an arm (it narrows to nothing), so the wall stays one bead a level. Folded back further (158 deg),
    the wall widens past 1.5 beads only at the fold, where no bead fits: refused, not sliced into nothing."""
    bent = polyline_wall_mesh([[-0.03, 0.0], [0.0, 0.0], [-0.02, 0.02], [0.02, 0.02]], thickness=0.004, height=0.006)
    layers = slice_part(placed(bent, yaw_deg=0.0, base_layers=1), RANGE)
    assert [len([l for l in layers if l.level == k]) for k in range(3)] == [1, 1, 1]
    folded = polyline_wall_mesh([[-0.03, 0.0], [0.0, 0.0], [-0.025, 0.01]], thickness=0.004, height=0.006)
    with pytest.raises(InvalidInput, match=r"layer 0 .*no bead fits the region .* bead_width_mm"):
        slice_part(placed(folded, yaw_deg=0.0, base_layers=1), RANGE)


SYMMETRIC = {  # branched walls with several centre lines of the same length: which is longest flips with noise
    "tee": shapely.union(box(-0.03, -0.002, 0.03, 0.002), box(-0.002, 0.0, 0.002, 0.035)),
    "cross": shapely.union(box(-0.03, -0.002, 0.03, 0.002), box(-0.002, -0.03, 0.002, 0.03)),
}


@pytest.mark.parametrize("name", ["tee", pytest.param("cross", marks=pytest.mark.xfail(strict=True, reason=(
    "known limit: with an L as its first curve, a cross's other two arms can join off it in the Voronoi graph "
    "(refused as an arm that branches), and the first curve then falls back to another longest line")))])
def test_a_symmetric_branched_wall_keeps_its_beads_from_level_to_level(name):
    """Each bead continues the one below: the same ends at every level, straight up (planar layers: the
    thickness is the layer height). The first curve used to flip between the equally long centre lines, and
    the build directions leaned to the other branch (a thickness outside the range at the junction)."""
    from meshes import prism_mesh

    layers = slice_part(placed(prism_mesh(SYMMETRIC[name], 0.012), yaw_deg=0.0, layer_height=2.0 * MM, base_layers=1),
                        RANGE)
    first = {layer.region: layer.points[[0, -1], :2] for layer in layers if layer.level == 0}
    assert len(first) > 1  # one bead per arm
    for layer in layers:
        ends, below = layer.points[[0, -1], :2], first[layer.region]
        assert min(np.abs(ends - below).max(), np.abs(ends[::-1] - below).max()) < 1.0 * MM  # either way round
        np.testing.assert_allclose(layer.thickness, 2.0 * MM, rtol=1e-3)  # (straight up, within 2.6 deg)
