"""The cell file format: invalid files name the file and the key; other cells need no code changes."""

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from waamopt.cell import load_cell
from waamopt.errors import CellFileError, InvalidInput
from waamopt.resources import data_path

REFERENCE = data_path("cell", "rpi_testbed.yaml")


def reference_data():
    return yaml.safe_load(REFERENCE.read_text())


def write(tmp_path: Path, data, name="cell.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def group(data, name):
    return next(g for g in data["groups"] if g["name"] == name)


def expect_error(tmp_path, data, key_pattern, problem_pattern):
    path = write(tmp_path, data)
    with pytest.raises(CellFileError) as info:
        load_cell(path)
    err = info.value
    assert err.path == str(path) and str(path) in str(err)
    assert re.fullmatch(key_pattern, err.key), err.key
    assert re.search(problem_pattern, err.problem), err.problem


def test_missing_key(tmp_path):
    data = reference_data()
    del group(data, "R2")["joints"][3]["pulses_per_deg"]
    expect_error(tmp_path, data, r"groups\[1\]\.joints\[3\]\.pulses_per_deg", "[Ff]ield required")


def test_non_unit_axis(tmp_path):
    data = reference_data()
    group(data, "R1")["joints"][1]["axis"] = [0, 2, 0]
    expect_error(tmp_path, data, r"groups\[0\]\.joints\[1\]\.axis", "not a unit vector")


def test_lower_limit_above_upper(tmp_path):
    data = reference_data()
    group(data, "S1")["joints"][0]["lower_deg"] = 100
    expect_error(tmp_path, data, r"groups\[2\]\.joints\[0\]", "lower_deg 100.* not below upper_deg 95")


def test_unknown_frame_name(tmp_path):
    data = reference_data()
    group(data, "R1")["tools"]["torch"]["parent"] = "torch_bdy"
    expect_error(tmp_path, data, r"groups\[0\]\.tools\.torch\.parent", "unknown frame 'torch_bdy'")


def test_unknown_obstacle_frame(tmp_path):
    data = reference_data()
    data["obstacles"][0]["frame"] = "floor2"
    expect_error(tmp_path, data, r"obstacles\[0\]\.frame", "unknown frame 'floor2'")


def test_misspelt_key_is_not_ignored(tmp_path):
    data = reference_data()
    group(data, "R1")["joints"][0]["max_vel_deg"] = 1.0
    expect_error(tmp_path, data, r"groups\[0\]\.joints\[0\]\.max_vel_deg",
                 r"^unknown key 'max_vel_deg' \(did you mean 'max_vel_deg_s'\?\)$")


def test_a_misspelt_key_is_named_with_the_closest_known_one(tmp_path):
    """A misspelt required key was reported as the missing one ("Field required (and 1 more problems)"), the
    typo itself unnamed (issue 25); a key like no other lists the keys allowed there."""
    data = reference_data()
    joint = group(data, "S1")["joints"][1]
    joint["pulses_per_dge"] = joint.pop("pulses_per_deg")
    expect_error(tmp_path, data, r"groups\[2\]\.joints\[1\]\.pulses_per_dge",
                 r"^unknown key 'pulses_per_dge' \(did you mean 'pulses_per_deg'\?\)$")  # the missing key: not counted
    data = reference_data()
    data["obstacles"][0]["box"]["colour"] = "red"
    data["export"] = {"interpas": {"timer_s": 5.0}}
    expect_error(tmp_path, data, r"export\.interpas",
                 r"^unknown key 'interpas' \(did you mean 'interpass'\?\) \(and 1 more problem\)$")
    data = reference_data()
    data["obstacles"][0]["box"]["colour"] = "red"
    expect_error(tmp_path, data, r"obstacles\[0\]\.box\.colour",
                 r"^unknown key 'colour' \(the keys here: center_mm, max_mm, min_mm, size_mm\)$")


def test_a_bundled_cell_by_name(tmp_path):
    assert load_cell("rpi_testbed_weld_only").source == str(data_path("cell", "rpi_testbed_weld_only.yaml"))
    assert load_cell("rpi_testbed.yaml").name == load_cell().name
    with pytest.raises(CellFileError, match=r"rpi: <file>: cannot read: no such file, and no bundled cell of that name "
                                            r"\(bundled cells: rpi_testbed, rpi_testbed_multiturn, rpi_testbed_weld_only\)"):
        load_cell("rpi")


def test_not_a_rotation(tmp_path):
    data = reference_data()
    group(data, "R2")["base"]["rotation"] = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]
    expect_error(tmp_path, data, r"groups\[1\]\.base\.rotation", "not a rotation")


def test_wrong_number_of_offsets(tmp_path):
    data = reference_data()
    group(data, "R1")["offsets_mm"].pop()
    expect_error(tmp_path, data, r"groups\[0\]", "offsets_mm needs 7")


def test_home_outside_limits(tmp_path):
    data = reference_data()
    group(data, "S1")["home_deg"] = [-15, 400]
    expect_error(tmp_path, data, r"groups\[2\]\.home_deg", "outside the joint limits")


def test_unknown_allowed_collision(tmp_path):
    data = reference_data()
    data["allowed_collisions"].append(["R1.link_9", "S1.table"])
    expect_error(tmp_path, data, r"allowed_collisions\[\d+\]", "unknown shape or link 'R1.link_9'")


def test_malformed_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ngroups: [\n")
    with pytest.raises(CellFileError, match=r"bad\.yaml: line \d+"):
        load_cell(bad)
    with pytest.raises(CellFileError, match="cannot read"):
        load_cell(tmp_path / "nope.yaml")
    assert issubclass(CellFileError, InvalidInput)


def test_unsafe_yaml_tags_are_refused(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("name: !!python/object/apply:os.system ['echo hi']\ngroups: []\n")
    with pytest.raises(CellFileError, match="not valid YAML"):
        load_cell(path)


def test_calibrated_base_pose_swaps_in(tmp_path, cell):
    data = reference_data()
    base = group(data, "R2")["base"]
    base.pop("rotation")
    base["rpy_deg"] = [0, 0, 180]
    base["translation_mm"] = [2703.65, -422.32, 76.34]
    calibrated = load_cell(write(tmp_path, data))
    q = cell.home
    np.testing.assert_allclose(calibrated.pose(q, "R2.base")[:3, 3], [2.70365, -0.42232, 0.07634])
    np.testing.assert_allclose(calibrated.pose(q, "R1.torch"), cell.pose(q, "R1.torch"))
    moved = np.linalg.norm(calibrated.pose(q, "R2.scanner")[:3, 3] - cell.pose(q, "R2.scanner")[:3, 3])
    assert 0.03 < moved < 0.1


def test_another_cell_without_code_changes(tmp_path):
    """A different cell: one 3-axis planar arm on a 1-axis turntable, with its own names and tool."""
    data = {
        "name": "mini",
        "groups": [
            {
                "name": "R1",
                "base": {"translation_mm": [0, 0, 100]},
                "joints": [
                    {"name": f"J{i}", "axis": [0, 0, 1], "lower_deg": -90, "upper_deg": 90,
                     "max_vel_deg_s": 100, "max_acc_rad_s2": 5, "pulses_per_deg": 1000}
                    for i in range(3)
                ],
                "offsets_mm": [[0, 0, 0], [300, 0, 0], [200, 0, 0], [100, 0, 0]],
                "tools": {"pen": {"translation_mm": [0, 0, -50], "tool_number": 2}},
                "links": [{"name": n, "collision": [{"sphere": {"radius_mm": 20}}]} for n in ("base", "a", "b", "c")],
            },
            {
                "name": "S1",
                "role": "positioner",
                "base": {"translation_mm": [800, 0, 0]},
                "joints": [{"name": "turn", "axis": [0, 0, 1], "lower_deg": -360, "upper_deg": 360,
                            "max_vel_deg_s": 90, "max_acc_rad_s2": 5, "pulses_per_deg": 500}],
                "offsets_mm": [[0, 0, 0], [0, 0, 200]],
                "tools": {"tcp": {"translation_mm": [0, 0, 10]}},
            },
        ],
    }
    mini = load_cell(write(tmp_path, data))
    assert mini.n_joints == 4 and "R1.pen" in mini.frames and "R1.c" in mini.frames
    q = np.radians([90, 0, 0, 0])
    np.testing.assert_allclose(mini.pose(q, "R1.pen")[:3, 3], [0, 0.6, 0.05], atol=1e-12)
    np.testing.assert_allclose(mini.pose(q, "S1.tcp")[:3, 3], [0.8, 0, 0.21], atol=1e-12)
    from waamopt.cell.collision import CollisionChecker

    assert not CollisionChecker(mini).collides(np.zeros(4))


def test_extends_merges_named_entries_and_refuses_cycles(tmp_path):
    variant = tmp_path / "variant.yaml"
    variant.write_text(
        f"extends: {REFERENCE}\nname: variant\n"
        "groups:\n  - name: S1\n    joints:\n      - {name: rotate, lower_deg: -7200, upper_deg: 7200}\n"
    )
    cell = load_cell(variant)
    assert cell.name == "variant"
    assert np.degrees(cell.upper[13]) == pytest.approx(7200) and np.degrees(cell.upper[12]) == pytest.approx(95)
    assert cell.joints[13].pulses_per_deg == pytest.approx(1376.711214)  # untouched keys come from the base
    assert len(cell.shapes) == len(load_cell().shapes)
    loop = tmp_path / "loop.yaml"
    loop.write_text("extends: loop.yaml\nname: x\n")
    with pytest.raises(CellFileError, match="extends itself"):
        load_cell(loop)


@pytest.mark.parametrize("edit, key", [
    (lambda d: group(d, "S1")["joints"][0].update(max_vel_deg_s=float("inf")), r"groups\[2\]\.joints\[0\]\.max_vel_deg_s"),
    (lambda d: group(d, "R1")["joints"][1].update(axis=[0.0, float("nan"), 1.0]), r"groups\[0\]\.joints\[1\]\.axis.*"),
    (lambda d: group(d, "R2")["base"].update(translation_mm=[float("nan"), 0.0, 0.0]), r"groups\[1\]\.base\.translation_mm.*"),
    (lambda d: group(d, "R1")["joints"][0].update(lower_deg=float("nan")), r"groups\[0\]\.joints\[0\]\.lower_deg"),
], ids=["infinite speed", "nan axis", "nan base pose", "nan limit"])
def test_non_finite_numbers_are_refused_naming_the_key(tmp_path, edit, key):
    """NaN passes every range check (a comparison with NaN is false) and inf passes a lower bound: a cell
    with either was planned (an infinite speed) or failed deep inside Drake (issue 15, item 2)."""
    data = reference_data()
    edit(data)
    expect_error(tmp_path, data, key, "finite|NaN|nan|inf")
