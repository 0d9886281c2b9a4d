"""`waamopt check PROBLEM|PART`: the checks before work, in seconds and without planning (issue 25, item 3)."""

import json
import re
import time

import pytest
import yaml

from planning import mesh_problem, tall_wall_problem
from waamopt.cli import main
from waamopt.plan.planner import speed_settings
from waamopt.plan.preflight import CHECKS, preflight
from waamopt.part import load_part
from waamopt.problem import load_problem, load_problem_or_part
from waamopt.process import deposition_model
from waamopt.resources import data_path


def test_check_of_a_problem_says_what_planning_will_meet_without_planning(capsys):
    """The wall: its nominal speed and caps are the planner's own (speed_settings), its layers the slicer's, no
    corner, the reach pre-check holds; in seconds."""
    t0 = time.perf_counter()
    assert main(["check", "wall_er4043", "--json"]) == 0
    assert time.perf_counter() - t0 < 30
    s = json.loads(capsys.readouterr().out)
    problem = load_problem("wall_er4043")
    part = load_part(problem.part_path)
    nominal, caps, thickness = speed_settings(problem, part)
    assert s["nominal_speed_mm_s"] == pytest.approx(nominal / 1e-3, abs=1e-4)
    assert s["speed_caps_mm_s"] == pytest.approx([c / 1e-3 for c in caps], abs=1e-4)
    assert s["thickness_range_mm"] == pytest.approx([t / 1e-3 for t in thickness], abs=1e-4)
    model = deposition_model("ER4043", 100)
    assert (s["deposition_model"]["a"], s["deposition_model"]["b"]) == (model.a, model.b)
    assert (s["layers"], s["passes"], s["corners"]) == (22, 22, [])
    assert list(s["checks"]) == list(CHECKS) and all(c["held"] for c in s["checks"].values()) and s["holds"]
    assert s["simulation"].startswith("scenario aluminium")


@pytest.mark.slow
def test_check_of_a_part_names_its_corners_and_how_each_is_welded(capsys):
    """A part alone is checked on the reference cell with default settings: the square tube's four 90 deg
    corners are blended on the arc the corner rule gives; the triangle's are stop-turn-go (stop_turn_deg 100)."""
    assert main(["check", "square_tube"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"corners: 4 a layer turning 90 deg \(layers 0-8\): blended on an arc of 2\.1 mm radius, within "
                     r"1\.00 mm of the corner .*\(stop_turn_deg not set\)", text), text
    assert re.search(r"nominal torch speed 5\.01 mm/s", text) and "all checks hold" in text
    s = preflight(load_problem_or_part("triangle_tube_er4043")).summary()
    assert [(c["how"], c["per_layer"], s["stop_turn_deg"]) for c in s["corners"]] == [("stop-turn-go", 3, 100.0)]
    assert 100 < s["corners"][0]["turn_deg"] < 125 and s["corners"][0]["radius_mm"] == 0


def test_a_feed_rate_without_a_model_fails_the_check_naming_the_known_ones(tmp_path, capsys):
    problem = mesh_problem(tmp_path, load_part("wall").mesh, "wall_105", part_keys={"feed_ipm": 105})
    assert main(["check", str(problem)]) == 1
    out = capsys.readouterr().out
    assert re.search(r"FAILED deposition model: .*wall_105\.yaml: material / feed_ipm: no deposition model for ER4043 at "
                     r"105 ipm; feed rates known: 100, 110, ", out), out
    assert re.search(r"\n\s+- speeds: not checked", out) and "a check failed" in out


@pytest.mark.slow
def test_a_part_the_cell_cannot_reach_fails_the_check_in_seconds(tmp_path, capsys):
    """An 800 mm wall: planned in order it fails at layer 282 after ~70 s; the check says so from its top layer."""
    t0 = time.perf_counter()
    assert main(["check", str(tall_wall_problem(tmp_path, 800.0, placement__yaw_deg=0.0)), "--json"]) == 1
    assert time.perf_counter() - t0 < 60
    s = json.loads(capsys.readouterr().out)
    assert s["checks"]["placement"]["held"] and s["checks"]["slicing"]["held"] and s["layers"] == 342
    assert s["checks"]["reach"]["held"] is False
    assert s["checks"]["reach"]["found"].startswith("pre-check (the top layer planned first, alone): layer 341")


def test_check_takes_a_part_or_a_problem_and_refuses_what_is_neither():
    assert load_problem_or_part("wall").part_path == data_path("parts", "wall.yaml")  # a part (no problem 'wall')
    assert load_problem_or_part("wall_er4043").source == data_path("problems", "wall_er4043.yaml")
    assert main(["check", "wal"]) == 2  # (the bad-input corpus checks the message)


def test_the_check_and_the_plan_agree_on_the_problem(tmp_path):
    """What the check calls the slicing is what plan_part slices (same placement, same layers)."""
    from waamopt.plan import plan_part
    from planning import fast_problem

    problem = load_problem(fast_problem(tmp_path, max_layers=2))
    checked = preflight(problem)
    plan = plan_part(problem)
    assert checked.holds and checked.yaw == pytest.approx(plan.summary()["placement_yaw_deg"])
    assert [layer.level for layer in checked.layers] == [layer.level for layer in plan.layers]
    assert checked.summary()["planned_passes"] == len(plan.planned_layers()) == 2
    spec = yaml.safe_load(problem.source.read_text())
    assert spec["planning"]["max_layers"] == 2
