"""Weld-only cells (issue 12, requirement 5): a cell without a scanning robot plans the welds (move, approach,
weld, retract, park) and exports open-loop jobs; what needs a scanner refuses it, naming the cell file."""

import json
import re
import warnings

import numpy as np
import pytest
import yaml

from planning import fast_problem, short_tube_problem
from waamopt.bench.combinations import combinations
from waamopt.cell import load_cell
from waamopt.cli import main
from waamopt.errors import CellFileError, NoScanner
from waamopt.export import ExportSettings, job_angles, plan_jobs, read_job, validate_file
from waamopt.export.reader import validate
from waamopt.cell.pulses import pulse_ratios
from waamopt.export.writer import times_at
from waamopt.loop import simulate
from waamopt.output import write_plan
from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.redundancy.resolve import ResolutionSettings, Resolver
from waamopt.resources import data_path

WELD_ONLY = data_path("cell", "rpi_testbed_weld_only.yaml")
NO_SCANNER = "no group with role 'scan'"


def assert_refusal(err: str, cell_file) -> None:
    assert str(cell_file) in err and NO_SCANNER in err, err


# ----- the cell -----

def test_the_weld_only_cell_is_the_reference_without_r2():
    cell, reference = load_cell(WELD_ONLY), load_cell()
    assert [g.name for g in cell.groups] == ["R1", "S1"] and cell.n_joints == 8
    assert not cell.scans and reference.scans
    assert not any(s.name.startswith("R2.") or s.link.startswith("R2.") for s in cell.shapes)
    assert not any(f.startswith("R2.") for f in cell.frames)
    assert cell.allowed_collisions == (("R1.link_4", "R1.link_6"),)
    kept = [s.name for s in reference.shapes if not s.name.startswith("R2.")]
    assert [s.name for s in cell.shapes] == kept
    q = np.concatenate([reference.home[:6], reference.home[12:]])  # same R1 and S1 as the reference
    for frame in ("R1.torch", "S1.tcp"):
        np.testing.assert_allclose(cell.pose(q, frame), reference.pose(reference.home, frame), atol=1e-12)
    with pytest.raises(NoScanner, match=re.escape(str(WELD_ONLY))):
        cell.scanner_group("a test")


def test_waamopt_cell_summarises_the_weld_only_cell(capsys):
    assert main(["cell", str(WELD_ONLY)]) == 0
    out = capsys.readouterr().out
    assert "8 axes" in out and "R2" not in out and "collision-free" in out


def test_removing_an_entry_that_is_not_there_or_badly_is_an_error(tmp_path):
    missing = tmp_path / "missing.yaml"
    missing.write_text(f"extends: {WELD_ONLY}\nname: x\ngroups:\n  - {{name: R2, remove: true}}\n")
    with pytest.raises(CellFileError, match=r"groups\[R2\].*cannot remove 'R2'"):
        load_cell(missing)
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"extends: {data_path('cell', 'rpi_testbed.yaml')}\nname: x\ngroups:\n  - {{name: R2, remove: yes please}}\n")
    with pytest.raises(CellFileError, match=r"groups\[R2\]\.remove"):
        load_cell(bad)


# ----- the resolver -----

def test_the_resolver_works_without_a_scan_group():
    cell = load_cell(WELD_ONLY)
    resolver = Resolver(cell, ResolutionSettings(separation_margin_mm=5.0))
    assert set(resolver.arms) == {"weld"} and resolver.arms["weld"].joints == tuple(range(6))
    nlp, moving, fixed = resolver.build("weld", 5)
    assert moving == list(range(8)) and fixed == []
    assert not any("separation" in term.name for term in nlp.constraints)  # one arm: nothing to keep apart
    with pytest.raises(NoScanner, match=re.escape(str(WELD_ONLY))) as info:
        resolver.resolve_scan(None, cell.home)
    assert NO_SCANNER in str(info.value) and "scan path" in str(info.value)
    # the reference cell still keeps its two arms apart
    two = Resolver(load_cell(), ResolutionSettings(separation_margin_mm=5.0))
    assert any("separation" in term.name for term in two.build("weld", 5)[0].constraints)


# ----- a step-wise plan and its jobs -----

@pytest.fixture(scope="module")
def problem_file(tmp_path_factory):
    path = fast_problem(tmp_path_factory.mktemp("weld_only"), "wall_er4043_weld_only", max_layers=2)
    spec = yaml.safe_load(path.read_text())
    assert (path.parent / spec["cell"]).resolve() != WELD_ONLY.resolve()  # relative to problems/: make it absolute
    spec["cell"] = str(WELD_ONLY)
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.fixture(scope="module")
def plan(problem_file):
    return plan_part(load_problem(problem_file))


@pytest.fixture(scope="module")
def written(plan, tmp_path_factory):
    out = tmp_path_factory.mktemp("plan") / "out"
    write_plan(plan, out)
    return out


def test_weld_only_layers_are_move_approach_weld_retract_park(plan):
    assert not plan.scanning
    for layer in (0, 1):
        assert [s.kind for s in plan.steps if s.layer == layer][:5] == ["move", "approach", "weld", "retract", "move"]
    assert not any(s.kind == "scan" for s in plan.steps)
    parked = [s for s in plan.steps if s.layer == 0][4]
    np.testing.assert_allclose(parked.trajectory.q[-1, :6], plan.cell.home[:6], atol=1e-12)  # the torch parked
    for a, b in zip(plan.steps, plan.steps[1:]):
        np.testing.assert_allclose(a.trajectory.q[-1], b.trajectory.q[0], atol=1e-7)


def test_every_weld_is_collision_checked_and_timed(plan):
    welds = [s for s in plan.steps if s.kind == "weld"]
    assert [s.layer for s in welds] == [0, 1]
    for step in welds:
        assert step.trajectory.duration > 0 and step.solve_time > 0
        assert not step.collision.collides and 0 < step.collision.min_distance < np.inf
        assert np.all(plan.cell.within_limits(step.trajectory.q))
        # the timing the retiming verified: the torch moves at the nominal speed relative to the part
        assert np.max(step.trajectory.shortfall, initial=0.0) < 1e-6
        assert step.trajectory.duration == pytest.approx(step.path.s[-1] / plan.nominal_speed, rel=0.1)


def test_summary_says_open_loop(plan, written):
    summary = json.loads((written / "summary.json").read_text())
    assert summary["scanning"] is False and summary["cell_file"] == str(WELD_ONLY)
    assert summary["solver"]["scan_iterations_median"] is None
    assert {row["kind"] for row in summary["steps"]} == {"move", "approach", "weld", "retract"}
    assert plan.summary()["scanning"] is False and load_cell().scans  # the reference cell's plans scan


def test_plots_and_view_are_written(written):
    assert {p.name for p in (written / "plots").iterdir()} >= {"joints.png", "layers.png"}
    assert (written / "view.html").stat().st_size > 10_000


def test_jobs_are_weld_jobs_and_a_main_that_pass_the_validator(written, capsys):
    jobs = sorted((written / "jobs").glob("*.JBI"))
    names = [p.stem for p in jobs]
    assert len(names) == 3 and names[-1].endswith("_MAIN")
    assert [n.rsplit("_", 2)[-2:] for n in names[:2]] == [["L000", "WELD"], ["L001", "WELD"]]
    main_job = read_job(written / "jobs" / f"{names[-1]}.JBI")
    assert main_job.instructions == tuple(f"CALL JOB:{n}" for n in names[:2])
    for path in jobs:
        assert b"RB2" not in path.read_bytes()
        assert read_job(path).groups in ((("RB1",), ("ST1",)),)
        assert validate_file(path, load_cell(WELD_ONLY)) == []
    assert main(["validate", *map(str, jobs), "--cell", str(WELD_ONLY)]) == 0
    assert capsys.readouterr().out.count(": ok") == 3


# ----- what needs a scanner refuses, before any planning -----

@pytest.fixture
def no_planning(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("planned before refusing")

    monkeypatch.setattr("waamopt.plan.plan_part", refuse)


def test_simulate_refuses_with_exit_2(problem_file, tmp_path, capsys, no_planning):
    assert main(["simulate", str(problem_file), "--out", str(tmp_path / "sim"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert_refusal(err, WELD_ONLY)
    assert "'adaptive_learning'" in err and not (tmp_path / "sim").exists()
    with pytest.raises(NoScanner):
        simulate(problem_file, "edge_learning")


def test_update_refuses_with_exit_2(written, tmp_path, capsys):
    scan = tmp_path / "L000.npz"  # never read: the plan is refused first
    assert main(["update", str(scan), "--plan", str(written)]) == 2
    err = capsys.readouterr().err
    assert_refusal(err, WELD_ONLY)
    assert "waamopt update" in err and not (written / "updates").exists()


def test_bench_refuses_a_closed_loop_strategy_and_keeps_plan_and_open_loop(problem_file, tmp_path, capsys):
    assert main(["bench", str(problem_file), "--out", str(tmp_path / "b"), "--strategies", "inversion", "--quiet"]) == 2
    assert_refusal(capsys.readouterr().err, WELD_ONLY)
    assert not (tmp_path / "b").exists()
    combos, _ = combinations([str(problem_file)], ["nlp"], ["plan", "open_loop"])
    assert [c.strategy for c in combos] == [None, "open_loop"]
    folder = tmp_path / "suite"  # a folder of problems: the weld-only one's closed-loop runs are left out
    folder.mkdir()
    (folder / "weld_only.yaml").write_text(problem_file.read_text())
    (folder / "wall.yaml").write_text(fast_problem(tmp_path, "wall_er4043").read_text())
    combos, notes = combinations([str(folder)], ["nlp"], ["open_loop", "qp"])
    assert sorted(c.key for c in combos) == ["wall_er4043.nlp.open_loop.s0", "wall_er4043.nlp.qp.s0",
                                             "wall_er4043_weld_only.nlp.open_loop.s0"]
    assert any("wall_er4043_weld_only" in n and "qp" in n for n in notes)


def test_open_loop_runs_on_a_weld_only_plan_without_measuring(problem_file, plan):
    result = simulate(problem_file, "open_loop", plan=plan)
    assert result.figures.layers == 2 and result.notes == ()
    assert all(m.measured_std is None for m in result.metrics)  # not scanned


# ----- continuous mode: the helix without the look-ahead scanner -----

@pytest.fixture(scope="module")
def tube_plan(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tube")
    cell = folder / "weld_only_multiturn.yaml"
    cell.write_text(f"extends: {WELD_ONLY}\nname: weld_only_multiturn\ngroups:\n  - name: S1\n    joints:\n"
                    "      - {name: rotate, lower_deg: -72000, upper_deg: 72000}\n")
    problem = short_tube_problem(folder, 4)
    spec = yaml.safe_load(problem.read_text())
    spec["cell"] = str(cell)
    problem.write_text(yaml.safe_dump(spec))
    return plan_part(load_problem(problem))


@pytest.mark.slow
def test_the_helix_is_welded_without_a_scanner_and_exported_as_a_two_unit_job(tube_plan):
    plan, cell = tube_plan, tube_plan.cell
    helix = next(layer for layer in plan.layers if layer.helical)
    (step,) = [s for s in plan.steps if s.kind == "weld" and s.layer == helix.index]
    assert step.path.groups == ("R1", "S1") and not any(s.kind == "scan" for s in plan.steps)
    assert abs(step.path.q[-1, 7] - step.path.q[0, 7]) > np.pi  # the positioner turns the part
    assert not any(s.collision.collides for s in plan.steps)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no segment time changed by rounding V / VJ
        jobs = plan_jobs(plan, ExportSettings(fitting=None))  # every sample: the segment times below
    (job,) = [j for j in jobs if j.name.endswith(f"L{helix.index:03d}_WELD")]
    assert job.groups == (("RB1",), ("ST1",))
    for j in jobs:
        assert b"RB2" not in j.data() and validate(j.data(), cell) == []
    # each written helix line lasts the planned segment time: the station's VJ carries it, the torch (which
    # barely moves in its base frame) finishes within it
    station = job_angles(job, cell)["S1"]
    vj = np.array([m.moves[1].vj for m in job.motions[1:]])
    station_time = (np.abs(np.diff(station, axis=0)) / cell.max_velocity[6:8]).max(axis=1) / (vj / 100)
    reached = np.abs(np.degrees(station - step.path.q[1, 6:8])) * pulse_ratios(cell, "S1") <= 0.5 + 1e-6
    first = int(np.argmax(reached.all(axis=1))) - 1  # the line that reaches the helix's second sample
    dt = np.diff(times_at(step.trajectory, step.path.s))
    np.testing.assert_allclose(station_time[first:first + len(dt)], dt, rtol=0.02)
