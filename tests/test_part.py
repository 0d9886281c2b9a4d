"""Part specs, mesh loading and repair, placement on the build plate."""

import math
import re

import numpy as np
import pytest
import trimesh
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from waamopt.errors import InvalidInput
from waamopt.part import (
    HelicalSlicing,
    MeshRepairWarning,
    NonplanarSlicing,
    Part,
    PlanarSlicing,
    load_mesh,
    load_part,
    place,
    place_as_specified,
    placement_candidates,
    principal_yaw,
)
from meshes import BUNDLED, blade_mesh, tube_mesh, wall_mesh, write_bundled_meshes
from waamopt.resources import data_path
from waamopt.units import MM

PARTS = data_path("parts")


def rot_z(deg):
    return trimesh.transformations.rotation_matrix(math.radians(deg), [0, 0, 1])


def part_of(mesh, **kw):
    kw.setdefault("layer_height", 2.34 * MM)
    kw.setdefault("bead_width", 4 * MM)
    return Part(name=kw.pop("name", "test"), mesh=mesh, **kw)


def write_spec(tmp_path, change=None, drop=(), base="wall.yaml"):
    """A copy of a bundled spec in tmp_path with keys changed or dropped; the mesh points at the bundled one."""
    data = yaml.safe_load((PARTS / base).read_text())
    data["mesh"] = str(PARTS / data["mesh"])
    data.update(change or {})
    for key in drop:
        data.pop(key)
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


# ------------------------------------------------------------------------------------------ bundled parts

EXPECTED = {  # from the brief: name -> (slicing type, mode, layer height mm, feed ipm, extents mm or None)
    "wall": (PlanarSlicing, "stepwise", 2.34, 100, (65, 4, 52)),
    "blade": (NonplanarSlicing, "stepwise", 2.34, 100, None),
    "cylinder": (HelicalSlicing, "continuous", 1.8, 160, (74, 74, 50)),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bundled_spec_loads_in_si(name):
    part = load_part(PARTS / f"{name}.yaml")
    kind, mode, dh_mm, feed, extents = EXPECTED[name]
    assert part.name == name and isinstance(part.slicing, kind) and part.mode == mode
    assert part.layer_height == pytest.approx(dh_mm * MM) and part.base_layer_height == part.layer_height
    assert part.feed_ipm == feed and part.material == "ER4043" and part.base_layers == 2
    assert part.bead_width == pytest.approx(4 * MM) and part.point_spacing == pytest.approx(1 * MM)
    assert part.mesh.is_volume and part.notes == () and not part.placed
    assert part.source == PARTS / f"{name}.yaml" and part.mesh_source.name == f"{name}.stl"
    if extents:
        np.testing.assert_allclose(part.mesh.extents, np.array(extents) * MM, atol=1e-6)
    assert (PARTS / f"{name}.stl").stat().st_size < 1_000_000


def test_bundled_blade_matches_the_brief():
    mesh = load_part(PARTS / "blade.yaml").mesh
    assert mesh.bounds[1, 2] == pytest.approx(0.058, abs=1e-6)
    short_end = mesh.vertices[mesh.vertices[:, 0] < mesh.bounds[0, 0] + 0.002]
    assert short_end[:, 2].max() == pytest.approx(0.036, abs=0.5 * MM)
    assert 0.075 < mesh.extents[0] < 0.09  # ~80 mm chord


def test_bundled_meshes_are_what_part_meshes_writes(tmp_path):
    written = write_bundled_meshes(tmp_path)
    assert sorted(p.stem for p in written) == sorted(BUNDLED)
    for path in written:
        fresh, bundled = trimesh.load(path), trimesh.load(PARTS / path.name)
        assert len(fresh.faces) == len(bundled.faces)
        np.testing.assert_allclose(fresh.bounds, bundled.bounds, atol=1e-4)
        assert fresh.volume == pytest.approx(bundled.volume, rel=1e-6)


def test_place_as_specified_uses_the_spec_placement(tmp_path):
    path = write_spec(tmp_path, {"placement": {"yaw_deg": 90, "offset_mm": [10, -5]}})
    part = place_as_specified(load_part(path))
    lo, hi = part.mesh.bounds
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, [0.010, -0.005], atol=1e-9)
    np.testing.assert_allclose(part.mesh.extents, [0.004, 0.065, 0.052], atol=1e-9)


# ------------------------------------------------------------------------------------------ spec errors


@pytest.mark.parametrize(
    "change, drop, key",
    [
        ({}, ("bead_width_mm",), "bead_width_mm"),
        ({"layer_hieght_mm": 2.0}, (), "layer_hieght_mm"),
        ({"layer_height_mm": -2.34}, (), "layer_height_mm"),
        ({"base_layers": 1.5}, (), "base_layers"),
        ({"slicing": "spiral"}, (), "slicing"),
        ({"placement": {"yaw": 10}}, (), "placement.yaw"),
        ({"point_spacing_mm": 0}, (), "point_spacing_mm"),
        # issue 15: outside a wire-arc process (a planner fed these ran out of memory or never ended), NaN
        ({"point_spacing_mm": 1e-5}, (), "point_spacing_mm"),
        ({"bead_width_mm": 0.01}, (), "bead_width_mm"),
        ({"bead_width_mm": 1000}, (), "bead_width_mm"),
        ({"layer_height_mm": 50}, (), "layer_height_mm"),
        ({"feed_ipm": float("inf")}, (), "feed_ipm"),
        ({"placement": {"yaw_deg": float("nan")}}, (), "placement.yaw_deg"),
        ({"mesh_units": "furlong"}, (), "mesh_units"),
    ],
)
def test_bad_spec_key_is_named(tmp_path, change, drop, key):
    path = write_spec(tmp_path, change, drop)
    with pytest.raises(InvalidInput, match=re.escape(f"{path}: {key}")):
        load_part(path)


def test_inconsistent_method_blocks_and_modes_are_refused(tmp_path):
    with pytest.raises(InvalidInput, match="block 'helical' given but slicing is 'planar'"):
        load_part(write_spec(tmp_path, {"helical": {"seam_angle_deg": 0}}))
    with pytest.raises(InvalidInput, match="continuous"):
        load_part(write_spec(tmp_path, {"mode": "continuous"}))


def test_missing_mesh_and_bad_yaml_name_the_file(tmp_path):
    with pytest.raises(InvalidInput, match=r"spec\.yaml: mesh \(nowhere\.stl\): no such mesh file"):
        load_part(write_spec(tmp_path, {"mesh": "nowhere.stl"}))
    path = tmp_path / "broken.yaml"
    path.write_text("name: wall\nmesh: [unclosed\n")
    with pytest.raises(InvalidInput, match=r"broken\.yaml: line \d+, column \d+: not valid YAML"):
        load_part(path)
    with pytest.raises(InvalidInput, match="cannot read"):
        load_part(tmp_path / "absent.yaml")


def test_part_value_checks():
    with pytest.raises(InvalidInput, match="layer_height"):
        part_of(wall_mesh(), layer_height=-1e-3)
    with pytest.raises(InvalidInput, match="continuous mode goes with helical"):
        part_of(wall_mesh(), mode="continuous")
    with pytest.raises(InvalidInput, match="closed"):
        part_of(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]))


# ----------------------------------------------------------------------------------------- broken meshes


def unit_box_mm():
    return trimesh.creation.box(extents=(20.0, 10.0, 5.0))


def write_stl(tmp_path, vertices, faces, name="broken.stl"):
    path = tmp_path / name
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    return path


def test_box_with_a_missing_face_is_filled_and_noted(tmp_path):
    box = unit_box_mm()
    path = write_stl(tmp_path, box.vertices, box.faces[1:])
    with pytest.warns(MeshRepairWarning, match="filled holes"):
        mesh, notes = load_mesh(path)
    assert mesh.is_volume and any("filled holes" in n for n in notes)
    assert mesh.volume == pytest.approx(20 * 10 * 5 * 1e-9)


def test_inverted_duplicate_and_degenerate_faces_are_repaired(tmp_path):
    box = unit_box_mm()
    faces = np.vstack([box.faces[:, ::-1], box.faces[:1, ::-1]])  # inside out, one face twice
    vertices = np.vstack([box.vertices, box.vertices[:1] + [5.0, 0, 0]])
    faces = np.vstack([faces, [[0, 0, len(vertices) - 1]]])  # a sliver with a repeated vertex
    path = write_stl(tmp_path, vertices, faces)
    with pytest.warns(MeshRepairWarning):
        mesh, notes = load_mesh(path)
    text = " ".join(notes)
    assert "degenerate" in text and "duplicate" in text and "inward-facing" in text
    assert mesh.is_volume and mesh.volume == pytest.approx(1e-6)


def test_repairs_reach_the_part_notes(tmp_path):
    box = trimesh.creation.box(extents=(65.0, 4.0, 52.0))
    mesh_path = write_stl(tmp_path, box.vertices, box.faces[2:], "holed.stl")
    spec = write_spec(tmp_path, {"mesh": "holed.stl"})
    with pytest.warns(MeshRepairWarning, match="holed.stl"):
        part = load_part(spec)
    assert part.mesh_source == mesh_path.resolve() and any("filled" in n for n in part.notes)


@pytest.mark.parametrize(
    "vertices, faces",
    [
        ([[0, 0, 0], [10, 0, 0], [0, 10, 0]], [[0, 1, 2]]),  # a lone triangle
        ([[i, j, 0] for i in range(4) for j in range(2)], [[0, 2, 1], [1, 2, 3], [2, 4, 3], [3, 4, 5], [4, 6, 5], [5, 6, 7]]),
    ],
    ids=["lone triangle", "open strip"],
)
def test_hopeless_meshes_are_refused(tmp_path, vertices, faces):
    path = write_stl(tmp_path, np.array(vertices, float), np.array(faces))
    with pytest.raises(InvalidInput, match=re.escape(str(path)) + ": not a closed solid .*open edges"):
        load_mesh(path)


def test_open_tube_without_caps_is_refused(tmp_path):
    tube = trimesh.creation.cylinder(radius=10.0, height=20.0, sections=32)
    side = np.abs(tube.face_normals[:, 2]) < 0.5
    path = write_stl(tmp_path, tube.vertices, tube.faces[side])
    with pytest.raises(InvalidInput, match="not a closed solid"):
        load_mesh(path)


def test_obj_and_units(tmp_path):
    box = unit_box_mm()
    box.export(tmp_path / "box.obj")
    mesh, notes = load_mesh(tmp_path / "box.obj")
    assert notes == () and mesh.volume == pytest.approx(1e-6)
    mesh_m, _ = load_mesh(tmp_path / "box.obj", units="m")
    assert mesh_m.volume == pytest.approx(1000.0)
    soup = box.vertices[box.faces].reshape(-1, 3)  # every triangle with its own three vertices
    lines = [f"v {x} {y} {z}" for x, y, z in soup] + [f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}" for i in range(len(box.faces))]
    (tmp_path / "soup.obj").write_text("\n".join(lines) + "\n")
    with pytest.warns(MeshRepairWarning, match="merged 28 duplicate vertices"):
        merged, _ = load_mesh(tmp_path / "soup.obj")
    assert merged.is_volume and len(merged.vertices) == 8
    (tmp_path / "junk.stl").write_bytes(b"\x00\x01 not a mesh")
    with pytest.raises(InvalidInput, match="junk.stl"):
        load_mesh(tmp_path / "junk.stl")


# ------------------------------------------------------------------------------------------- placement


@settings(max_examples=15, deadline=None)
@given(yaw=st.floats(-180, 180), shift=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-1, 1)))
def test_pca_puts_a_rotated_wall_along_x(yaw, shift):
    mesh = wall_mesh()
    mesh.apply_transform(rot_z(yaw))
    mesh.apply_translation(shift)
    part = part_of(mesh)
    placed = place(part)
    lo, hi = placed.mesh.bounds
    np.testing.assert_allclose(hi - lo, [0.065, 0.004, 0.052], atol=1e-9)
    np.testing.assert_allclose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 0, atol=1e-9)
    np.testing.assert_allclose(trimesh.transform_points(mesh.vertices, placed.X_S_part), placed.mesh.vertices, atol=1e-12)
    assert part.mesh.vertices == pytest.approx(mesh.vertices)  # the input part is untouched
    turn = math.degrees(math.atan2(placed.X_S_part[1, 0], placed.X_S_part[0, 0]))
    residue = (turn + yaw) % 180.0  # the wall's turn is undone up to its 180 deg symmetry
    assert min(residue, 180.0 - residue) < 1e-6


@settings(max_examples=10, deadline=None)
@given(yaw=st.floats(-180, 180))
def test_pca_sign_is_a_property_of_the_part(yaw):
    """The same blade modelled at any yaw lands the same way on the plate (tall end towards +x)."""
    reference = place(part_of(blade_mesh()))
    turned = blade_mesh()
    turned.apply_transform(rot_z(yaw))
    placed = place(part_of(turned))
    np.testing.assert_allclose(placed.mesh.vertices, reference.mesh.vertices, atol=1e-9)
    tall = placed.mesh.vertices[np.argmax(placed.mesh.vertices[:, 2])]
    assert tall[0] > 0.03


def test_yaw_override_offset_and_idempotence():
    part = part_of(wall_mesh())
    across = place(part, yaw_deg=90.0)
    np.testing.assert_allclose(across.mesh.extents, [0.004, 0.065, 0.052], atol=1e-9)
    moved = place(part, offset_mm=(20.0, -10.0))
    lo, hi = moved.mesh.bounds
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, [0.020, -0.010], atol=1e-12)
    again = place(place(across, yaw_deg=30.0), yaw_deg=90.0)  # placement always starts from the file frame
    np.testing.assert_allclose(again.mesh.vertices, across.mesh.vertices, atol=1e-12)
    np.testing.assert_allclose(again.X_S_part, across.X_S_part, atol=1e-12)


def test_too_large_a_part_says_by_how_much():
    long_wall = part_of(wall_mesh(length=0.4))
    reach = math.hypot(200.0, 2.0)
    with pytest.raises(InvalidInput, match=f"reaches {reach:.1f} mm .* {reach - 150:.1f} mm beyond the plate radius 150.0 mm"):
        place(long_wall)
    place(long_wall, plate_radius=0.25)
    with pytest.raises(InvalidInput, match="beyond"):
        place(part_of(wall_mesh()), offset_mm=(130.0, 0.0))


def test_placement_candidates():
    mesh = wall_mesh()
    mesh.apply_transform(rot_z(25.0))
    part = part_of(mesh)
    candidates = placement_candidates(part)
    assert len(candidates) == 4 and all(-180 < c <= 180 for c in candidates)
    assert candidates[0] == pytest.approx(math.degrees(principal_yaw(part)))
    offsets = sorted(round((c - candidates[0]) % 360, 9) % 360 for c in candidates)
    assert offsets == [0, 90, 180, 270]
    for c in candidates:
        extents = place(part, yaw_deg=c).mesh.extents
        along_x = abs(round((c - candidates[0]) / 90)) % 2 == 0
        assert (extents[0] > 0.06) == along_x and (extents[1] > 0.06) != along_x


def test_isotropic_footprint_keeps_its_yaw():
    assert principal_yaw(part_of(tube_mesh(), slicing=HelicalSlicing(), mode="continuous")) == 0.0
