"""Every problem file of the suite (problems/*.yaml) plans with fast settings: step-wise problems their first
layer, continuous ones on their part shortened to the base layers and two helix turns (the pipeline is the
same; the helix's first window is what costs, see tests/test_continuous.py)."""

import dataclasses

import numpy as np
import pytest
import yaml

from waamopt.part import load_part
from waamopt.plan import plan_part, speed_settings
from waamopt.problem import PlanningSpec, load_problem
from waamopt.resources import data_path
from waamopt.scenario import problem_scenario
from waamopt.specfile import read_mapping

from plan_checks import assert_limits_hold_densely, assert_welds_follow_the_plan

pytestmark = pytest.mark.slow  # whole problems planned or simulated

PROBLEMS = sorted(data_path("problems").glob("*.yaml"))
HELIX_TURNS = 2


def fast(problem, tmp_path):
    """The problem with fast settings: the first layer (step-wise), or a part with few helix turns."""
    part = read_mapping(problem.part_path)
    if part["mode"] == "stepwise":
        planning = PlanningSpec.model_validate({**problem.spec.planning.model_dump(), "max_layers": 1})
        return dataclasses.replace(problem, spec=problem.spec.model_copy(update={"planning": planning}))
    mesh = load_part(problem.part_path).mesh.copy()  # metres
    height = (part["base_layers"] + HELIX_TURNS) * part["layer_height_mm"] * 1e-3
    mesh.apply_transform(np.diag([1.0, 1.0, height / mesh.extents[2], 1.0]))
    mesh.apply_scale(1e3)
    mesh.export(tmp_path / "short.stl")
    part.update(mesh="short.stl", mesh_units="mm", name=f"{part['name']}_short")
    (tmp_path / "part.yaml").write_text(yaml.safe_dump(part))
    spec = read_mapping(problem.source)
    spec.update(part=str(tmp_path / "part.yaml"))
    if problem.cell_path is not None:
        spec["cell"] = str(problem.cell_path)
    (tmp_path / "problem.yaml").write_text(yaml.safe_dump(spec))
    return load_problem(tmp_path / "problem.yaml")


def test_the_suite_has_the_issue_problems():
    names = {load_problem(p).name for p in PROBLEMS}
    assert {"wall_er4043", "wall_er70s6", "blade_er4043", "cylinder_er4043", "wall_reach_limit", "wall_tall",
            "blade_twist", "square_tube_er4043", "hex_tube_er4043", "star_tube_er4043", "l_wall_er4043"} <= names


@pytest.mark.parametrize("name, material, feed_ipm, dh_mm, speed_mm_s, mode", [
    ("wall_er4043", "ER4043", 100, 2.34, 5.0, "stepwise"),
    ("wall_er70s6", "ER70S-6", 200, 1.35, 7.0, "stepwise"),
    ("blade_er4043", "ER4043", 100, 2.34, 5.0, "stepwise"),
    ("cylinder_er4043", "ER4043", 160, 1.8, None, "continuous"),
])
def test_the_paper_cases_have_the_published_process(name, material, feed_ipm, dh_mm, speed_mm_s, mode):
    problem = load_problem(name)
    part = load_part(problem.part_path)
    assert (part.material, part.feed_ipm, part.mode, problem.mode) == (material, feed_ipm, mode, mode)
    assert part.layer_height == pytest.approx(dh_mm * 1e-3)
    if speed_mm_s is not None:  # the deposition model gives the published speed for this height
        assert speed_settings(problem, part)[0] == pytest.approx(speed_mm_s * 1e-3, rel=0.02)
    assert problem_scenario(problem).material == material


@pytest.mark.parametrize("path", PROBLEMS, ids=[p.stem for p in PROBLEMS])
def test_problem_plans_with_fast_settings(path, tmp_path):
    problem = load_problem(path)
    assert problem.name == path.stem  # one name per file: the benchmark's keys and tables use it
    scenario = problem_scenario(problem)  # every problem names a loadable simulation scenario
    assert problem.spec.simulation and scenario.material == read_mapping(problem.part_path)["material"]
    plan = plan_part(fast(problem, tmp_path))
    welds = [s for s in plan.steps if s.kind == "weld"]
    planned = {s.layer for s in welds}
    assert planned and all(s.trajectory.duration > 0 for s in welds)
    assert plan.part.mode == (problem.mode or plan.part.mode)
    if plan.part.mode == "continuous":
        assert any(plan.layers[k].helical for k in planned)
    else:
        assert planned == {0}
    cell = plan.cell
    for a, b in zip(plan.steps, plan.steps[1:]):  # one motion continues the last
        np.testing.assert_allclose(a.trajectory.q[-1], b.trajectory.q[0], atol=1e-7)
    # a problem on a weld-only cell (no scanning robot) plans open loop: no scans (its scenario serves the
    # open-loop simulation; closed-loop runs refuse it, tests/test_weld_only.py)
    scanned = {s.layer for s in plan.steps if s.kind == "scan"}
    assert plan.scanning == cell.scans
    if cell.scans and plan.part.mode == "stepwise":
        assert scanned == planned
    if not cell.scans:
        assert not scanned and plan.summary()["scanning"] is False
    assert not any(s.collision.collides for s in plan.steps)
    assert all(np.all(cell.within_limits(s.trajectory.q)) for s in plan.steps)
    assert_limits_hold_densely(plan)  # joint limits, speeds and accelerations every millisecond
    assert_welds_follow_the_plan(plan)  # torch speed relative to the part, gravity alignment between samples
