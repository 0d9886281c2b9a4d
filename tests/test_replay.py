"""The controller's interpolation model, the point fitting and the job replay (issue 14, requirements 3 and
1): MOVL straight in the base frame, the line-time rule, IK; fewer points that keep the plan; jobs read back
and replayed against the plan (path, speed, line times, limits, collisions, cycle), what the replay catches
(a point moved 2 mm, a speed halved, a torch driven into the part), bad input; the bundled plans (slow)."""

import dataclasses
import json
import re
import warnings
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from planning import fast_problem, short_tube_problem
from waamopt.cell.ik import tool_ik
from waamopt.cli import main
from waamopt.errors import InvalidInput
from waamopt.export import (ArcRestartWarning, ExportSettings, FitSettings, plan_jobs, read_job, replay_jobs,
                            trajectory_jobs, validate_file, write_jobs)
from waamopt.export.interpolation import Controller, FollowTolerance, PlannedPath, UnitMove, follow
from waamopt.cell.pulses import from_pulses, to_pulses
from waamopt.export.replay import PlanReference, ReplaySettings
from waamopt.export.timing import job_line_times, tool_points
from waamopt.output import write_plan
from waamopt.plan.folder import PlanFolder
from waamopt.paths import JointPath, SpeedProfile
from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.resources import data_path
from waamopt.retiming import retime
from weld_examples import WELD_POSE_R1_DEG, example_weld_path, relative_arclength

DATE = datetime(2024, 1, 2, 3, 4)
FITTED = ExportSettings(date=DATE)
EVERY_SAMPLE = ExportSettings(date=DATE, fitting=None)
NO_COLLISIONS = ReplaySettings(collisions=False)


def weld_pose(cell) -> np.ndarray:
    q = cell.home.copy()
    q[:6] = np.radians(WELD_POSE_R1_DEG)
    return q


def straight_weld(cell, n: int = 21, length: float = 0.04) -> JointPath:
    """The torch straight along world x (its orientation kept), the positioner still: a weld the
    controller's MOVL reproduces exactly."""
    q0 = weld_pose(cell)
    X0 = cell.pose(q0, "R1.torch")
    targets = np.repeat(X0[None], n, axis=0)
    targets[:, 0, 3] += np.linspace(0.0, length, n)
    q = np.tile(q0, (n, 1))
    for i in range(1, n):  # each from the last: one branch
        q[i], pos, ang = (a[0] for a in tool_ik(cell, "R1.torch", "R1", targets[i:i + 1], q[i - 1:i]))
        assert pos < 1e-8 and ang < 1e-8
    return JointPath("weld", 0, relative_arclength(cell, q), q, ("R1", "S1"))


def timed(cell, path: JointPath, speed: float):
    """The path retimed (TOPP-RA) at a constant torch speed (m/s) relative to the part."""
    return retime(dataclasses.replace(path, speeds=SpeedProfile.constant(path.s[-1], speed)), cell)


def write_one(folder: Path, job) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{job.name}.JBI").write_bytes(job.data())
    return folder


# ----- the interpolation model -----

def test_movl_moves_the_tool_straight_in_its_base_frame_and_the_joints_follow_by_ik(cell):
    q0 = weld_pose(cell)
    q1 = q0.copy()
    q1[:6] += np.radians([3.0, -2.0, 2.5, 4.0, -3.0, 6.0])
    q1[12:] += np.radians([2.0, 15.0])
    controller = Controller(cell, "S1.tcp", 1e3)
    moves = (UnitMove(("R1",), "MOVL", "V", 5.0, "R1", "R1.torch"), UnitMove(("S1",), "MOVJ", "VJ", 3.0))
    u = np.repeat(np.linspace(0, 1, 9)[:, None], 2, axis=1)
    q, ok = controller.joints(moves, q0, q1, u)
    assert ok.all()
    np.testing.assert_allclose(q[[0, -1]], [q0, q1], atol=1e-9)
    p = tool_points(cell, q, "R1.torch", "R1.base")
    chord = p[-1] - p[0]
    along = (p - p[0]) @ chord / (chord @ chord)
    np.testing.assert_allclose(along, u[:, 0], atol=1e-9)  # at constant speed along the chord ...
    assert np.abs(np.cross(p - p[0], chord)).max() / np.linalg.norm(chord) < 1e-9  # ... and on it
    np.testing.assert_allclose(q[:, 12:], q0[12:] + u[:, 1:] * (q1[12:] - q0[12:]), atol=1e-12)  # station joint-linear
    # the orientation turns about one axis at a constant rate (slerp), and the joint-linear motion does not
    R = np.linalg.solve(cell.pose(q0, "R1.base"), cell.pose(q, "R1.torch"))[:, :3, :3]
    angle = lambda A, B: np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1))  # noqa: E731
    total = angle(R[0], R[-1])
    np.testing.assert_allclose([angle(R[0], r) for r in R], u[:, 0] * total, atol=1e-9)
    joint_linear = controller.joints_linear((UnitMove(("R1", "S1"), "MOVJ"),), q0, q1, u[:, :1])
    p_joint = tool_points(cell, joint_linear, "R1.torch", "R1.base")
    assert np.abs(np.cross(p_joint - p_joint[0], chord)).max() / np.linalg.norm(chord) > 1e-4  # MOVJ bows


def test_each_unit_list_takes_its_travel_over_its_speed_and_the_line_its_slowest(cell, tmp_path):
    q0 = weld_pose(cell)
    q1 = q0.copy()
    q1[0] += np.radians(0.5)
    q1[13] += np.radians(8.0)
    controller = Controller(cell, "S1.tcp", 1e3)
    robot = UnitMove(("R1",), "MOVL", "V", 4.0, "R1", "R1.torch")
    station = UnitMove(("S1",), "MOVJ", "VJ", 2.5)
    chord = np.linalg.norm(np.diff(tool_points(cell, np.vstack([q0, q1]), "R1.torch", "R1.base"), axis=0))
    t_robot = chord * 1e3 / 4.0
    t_station = np.radians(8.0) / cell.max_velocity[13] / 0.025
    assert controller.unit_time(robot, q0, q1) == pytest.approx(t_robot)
    assert controller.unit_time(station, q0, q1) == pytest.approx(t_station)
    T = max(t_robot, t_station)
    tau = np.array([0.0, min(t_robot, t_station), T])
    together = controller.fractions((robot, station), q0, q1, tau, T)
    own = controller.fractions((robot, station), q0, q1, tau, T, together=False)
    np.testing.assert_allclose(together[1], min(t_robot, t_station) / T)
    assert own[1].max() == pytest.approx(1.0) and own[1].min() < 1.0  # the faster list waits at its end
    np.testing.assert_allclose(together[-1], 1.0)
    # the replay times every line of a job by the writer's model (timing.job_line_times)
    trajectory = timed(cell, example_weld_path(cell, n_samples=9), 0.006)
    (job,) = trajectory_jobs("WELD", [trajectory], cell, FITTED, arc_condition=210)
    report = replay_jobs(write_one(tmp_path, job), cell, None, NO_COLLISIONS)
    expected = job_line_times(job, cell, cell.home)  # (without a plan the replay starts at home)
    np.testing.assert_allclose([line.time for line in report.lines], expected, rtol=1e-12)


def test_tool_ik_reaches_a_pose_from_a_nearby_seed(cell):
    rng = np.random.default_rng(3)
    q_true = np.tile(weld_pose(cell), (20, 1))
    q_true[:, :6] += rng.uniform(-0.2, 0.2, (20, 6))
    X = cell.pose(q_true, "R1.torch")
    seed = q_true + np.concatenate([rng.uniform(-0.05, 0.05, (20, 6)), np.zeros((20, 8))], axis=1)
    q, pos, ang = tool_ik(cell, "R1.torch", "R1", X, seed)
    assert pos.max() < 1e-8 and ang.max() < 1e-8
    np.testing.assert_allclose(q[:, 6:], seed[:, 6:])  # only R1 moves
    np.testing.assert_allclose(cell.pose(q, "R1.torch"), X, atol=1e-8)


def test_follow_measures_distance_and_speed_against_the_planned_path():
    t = np.linspace(0.0, 1.0, 11)  # a straight 10 mm at 10 mm/s
    planned = PlannedPath(t, 0.01 * t, np.full(11, 0.01), np.column_stack([0.01 * t, 0 * t, 0 * t]))
    exact = follow(t, planned.p, planned, window=0.002)
    assert exact.max_deviation == 0.0 and exact.max_speed_error == pytest.approx(0.0, abs=1e-12)
    beside = follow(t, planned.p + [0.0, 2e-4, 0.0], planned, window=0.002)
    assert beside.max_deviation == pytest.approx(2e-4)
    late = follow(np.linspace(0.0, 2.0, 11), planned.p, planned, window=0.002)  # half the speed
    assert late.max_speed_error == pytest.approx(0.5)


# ----- the point fitting -----

def test_a_straight_weld_over_a_still_positioner_is_one_line(cell):
    trajectory = timed(cell, straight_weld(cell), 0.006)
    (fitted,) = trajectory_jobs("LINE", [trajectory], cell, FITTED, arc_condition=210)
    (every,) = trajectory_jobs("LINE", [trajectory], cell, EVERY_SAMPLE, arc_condition=210)
    assert len(every.motions) == 1 + 20
    assert len(fitted.motions) == 1 + 1  # the positioning line and the weld
    assert fitted.instructions[1] == "ARCON ASF#(210)" and fitted.instructions[-1] == "ARCOF"


def replayed_weld(cell, trajectory, settings, folder):
    (job,) = trajectory_jobs("WELD", [trajectory], cell, settings, arc_condition=210)
    report = replay_jobs(write_one(folder, job), cell, PlanReference.from_trajectories([trajectory]), NO_COLLISIONS)
    return len(job.motions) - 1, report, report.summary()["by_kind"]["weld"]


def test_fitted_points_keep_the_controllers_motion_on_the_plan(cell, tmp_path):
    """A 282 mm weld whose positioner turns 90 deg. Sampled every 7 mm, its samples alone leave the torch
    0.1 mm off the planned path between them: the fitting adds points (halving intervals) until it is within
    its 0.05 mm. Sampled every 0.9 mm, the fitting drops most of them and stays within its tolerances; a
    tighter fitting writes more points and follows closer."""
    coarse = timed(cell, example_weld_path(cell, n_samples=41), 0.006)
    n_every, every, every_weld = replayed_weld(cell, coarse, EVERY_SAMPLE, tmp_path / "every")
    n_fitted, fitted, fitted_weld = replayed_weld(cell, coarse, FITTED, tmp_path / "fitted")
    assert every_weld["max_path_deviation_mm"] > 0.1 and not every.ok
    assert fitted_weld["max_path_deviation_mm"] <= 0.05 + 0.01 and fitted.ok, fitted.problems  # (+ pulse rounding)
    assert n_fitted > n_every == 40
    fine = timed(cell, example_weld_path(cell, n_samples=321), 0.006)
    n_every, _, _ = replayed_weld(cell, fine, EVERY_SAMPLE, tmp_path / "fine_every")
    n_fitted, fitted, fitted_weld = replayed_weld(cell, fine, FITTED, tmp_path / "fine_fitted")
    assert n_fitted < n_every / 3 and fitted.ok, fitted.problems
    assert fitted_weld["max_path_deviation_mm"] <= 0.06 and fitted_weld["max_speed_error"] <= 0.01
    assert not any("from the planned motion" in p for p in fitted.problems)  # every written point is a planned one
    tight = dataclasses.replace(FITTED, fitting=FitSettings(margin=0.1))
    n_tight, _, tight_weld = replayed_weld(cell, fine, tight, tmp_path / "tight")
    assert n_tight > n_fitted and tight_weld["max_path_deviation_mm"] < fitted_weld["max_path_deviation_mm"]
    with pytest.raises(InvalidInput, match="path_mm"):
        FitSettings(FollowTolerance(path_mm=0.0))
    with pytest.raises(InvalidInput, match="margin"):
        FitSettings(margin=1.5)
    with pytest.raises(InvalidInput, match="min_ramp_s"):
        FitSettings(min_ramp_s=-0.01)


# ----- replay of a plan -----

@pytest.fixture(scope="module")
def wall_jobs(wall_plan, tmp_path_factory):
    folder = tmp_path_factory.mktemp("wall") / "jobs"
    write_jobs(wall_plan, folder, FITTED)
    return folder


def copy_jobs(source: Path, target: Path) -> Path:
    target.mkdir()
    for path in source.iterdir():
        (target / path.name).write_bytes(path.read_bytes())
    return target


def weld_line(path: Path, which: int = 0) -> tuple[int, str]:
    """(1-based file line, text) of the `which`-th motion line after ARCON."""
    lines = path.read_bytes().decode().split("\r\n")
    on = lines.index(next(line for line in lines if line.startswith("ARCON")))
    number = on + 2 + which
    return number, lines[number - 1]


def test_replay_of_the_wall_is_within_tolerance(wall_plan, wall_jobs):
    report = replay_jobs(wall_jobs, wall_plan.cell, wall_plan)
    s = report.summary()
    assert report.ok, report.problems
    weld, scan = s["by_kind"]["weld"], s["by_kind"]["scan"]
    assert weld["max_path_deviation_mm"] <= 0.1 and weld["max_speed_error"] <= 0.01 and weld["max_line_time_error"] <= 0.01
    assert scan["max_path_deviation_mm"] <= 0.1 and scan["max_speed_error"] <= 0.01
    assert s["cycle_time_s"] == pytest.approx(wall_plan.cycle_time, rel=0.005)
    assert [j["job"] for j in s["per_job"]] == ["WALL_ER4043_L000_WELD", "WALL_ER4043_L000_SCAN",
                                                "WALL_ER4043_L001_WELD", "WALL_ER4043_L001_SCAN"]
    assert weld["lines"] <= 2 * 3  # a straight wall weld: a line or three per layer (33 samples each)
    for job in s["per_job"]:  # per job: its time against the plan, and its welds
        assert job["time_s"] == pytest.approx(job["planned_time_s"], rel=0.01)
        if job["job"].endswith("_WELD"):
            assert job["weld_path_deviation_mm"] <= 0.1 and abs(job["weld_speed_error"]) <= 0.01
        else:
            assert job["weld_path_deviation_mm"] is None
    assert s["min_clearance_mm"] > 0 and s["min_joint_limit_margin_deg"] > 0


def move_weld_end(plan, folder: Path, job: str, shift) -> int:
    """Move the torch at the end of `job`'s first weld line by `shift` (function of the weld's world
    tangent, -> world offset, m) through IK, rewriting that position's pulses; returns the line's number."""
    cell = plan.cell
    path = folder / f"{job}.JBI"
    number, text = weld_line(path)
    name = re.search(r"C\d{5}", text).group(0)
    data = path.read_bytes().decode()
    pulses = [int(v) for v in re.search(rf"{name}=(\S+)\r\n", data).group(1).split(",")]
    q = cell.home.copy()
    q[:6] = from_pulses(cell, "R1", pulses)
    weld = next(s for s in plan.steps if s.kind == "weld")
    tangent = np.diff(cell.pose(weld.path.q[-2:], "R1.torch")[:, :3, 3], axis=0)[0]
    X = cell.pose(q, "R1.torch")
    X[:3, 3] += shift(tangent / np.linalg.norm(tangent))
    moved = to_pulses(cell, "R1", tool_ik(cell, "R1.torch", "R1", X[None], q[None])[0][0, :6])
    path.write_bytes(data.replace(f"{name}={','.join(map(str, pulses))}\r\n",
                                  f"{name}={','.join(map(str, moved))}\r\n").encode())
    assert validate_file(path, cell) == []  # a valid job: only the replay sees what is wrong
    return number


def test_replay_catches_a_weld_point_moved_by_2_mm(wall_plan, wall_jobs, tmp_path):
    folder = copy_jobs(wall_jobs, tmp_path / "moved")
    across = lambda tangent: 0.002 * np.cross(tangent, [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(tangent, [0, 0, 1]))  # noqa: E731
    number = move_weld_end(wall_plan, folder, "WALL_ER4043_L001_WELD", across)
    report = replay_jobs(folder, wall_plan.cell, wall_plan, NO_COLLISIONS)
    assert not report.ok
    found = [p for p in report.problems if p.startswith(f"WALL_ER4043_L001_WELD.JBI:{number}: the weld's tool is")]
    assert found, report.problems
    assert 1.9 <= float(re.search(r"is ([\d.]+) mm", found[0]).group(1)) <= 2.1
    assert any(p.startswith(f"WALL_ER4043_L001_WELD.JBI:{number}:") and "from the planned motion" in p for p in report.problems)
    assert not any(p.startswith("WALL_ER4043_L000_") for p in report.problems)  # the other jobs stay clean


def test_replay_catches_a_halved_weld_speed(wall_plan, wall_jobs, tmp_path):
    folder = copy_jobs(wall_jobs, tmp_path / "slow")
    path = folder / "WALL_ER4043_L000_WELD.JBI"
    number, text = weld_line(path)
    v = float(re.search(r"V=([\d.]+)", text).group(1))
    lines = path.read_bytes().decode().split("\r\n")
    lines[number - 1] = text.replace(f"V={v:.1f}", f"V={v / 2:.1f}")
    path.write_bytes("\r\n".join(lines).encode())
    report = replay_jobs(folder, wall_plan.cell, wall_plan, NO_COLLISIONS)
    mine = [p for p in report.problems if p.startswith(f"WALL_ER4043_L000_WELD.JBI:{number}:")]
    assert any("speed relative to the part is -50" in p for p in mine), report.problems
    assert any("the weld line takes" in p and "(+10" in p for p in mine)
    assert report.cycle_time > wall_plan.cycle_time + 5.0


def test_replay_finds_a_torch_driven_into_the_plate(wall_plan, wall_jobs, tmp_path):
    """The second layer's weld ending 60 mm low: Drake finds the torch in the build plate, on that line; the
    jobs as written collide nowhere."""
    folder = copy_jobs(wall_jobs, tmp_path / "low")
    number = move_weld_end(wall_plan, folder, "WALL_ER4043_L001_WELD", lambda tangent: np.array([0.0, 0.0, -0.06]))
    report = replay_jobs(folder, wall_plan.cell, wall_plan)
    assert any(p.startswith(f"WALL_ER4043_L001_WELD.JBI:{number}: collision R1.torch vs S1.plate") for p in report.problems), \
        report.problems
    clean = replay_jobs(wall_jobs, wall_plan.cell, wall_plan)
    assert not any("collision" in p for p in clean.problems) and clean.min_clearance > 0


class RecordingChecker:
    """Stands in for the collision checker: records the part each stretch of motion is checked against."""

    def __init__(self):
        self.calls = []

    def check_trajectory(self, qs, part=None, **_):
        from waamopt.cell.collision import CollisionReport

        self.calls.append((len(qs), () if part is None else part.labels))
        return CollisionReport(len(qs), (), None, 0.025)


def test_the_part_is_an_obstacle_once_its_weld_is_over(wall_plan, wall_jobs):
    """As the planner checks: a layer's approach and weld against the layers below, its retract, the scan
    and what follows with it."""
    checker = RecordingChecker()
    report = replay_jobs(wall_jobs, wall_plan.cell, wall_plan, checker=checker)
    instants = [len(line.q) for line in report.lines]
    weld_ends = [max(k for k, c in enumerate(report.checks) if c.kind == "weld" and c.layer == layer) + 1 for layer in (0, 1)]
    assert [n for n, _ in checker.calls] == [sum(instants[:weld_ends[0]]), sum(instants[weld_ends[0]:weld_ends[1]]),
                                             sum(instants[weld_ends[1]:])]
    assert [labels for _, labels in checker.calls] == [(), ("layer0.sector0of1",), ("layers0-1.stack0",)]


def test_replay_against_the_plan_folder_and_the_command(wall_plan, tmp_path, capsys):
    out = write_plan(wall_plan, tmp_path / "plan", plots=False, view=False)
    summary = json.loads((out / "summary.json").read_text())
    replayed = summary["replay"]
    assert replayed["ok"] and replayed["compared_with_plan"] and replayed["folder"] == "jobs"
    assert replayed["by_kind"]["weld"]["max_path_deviation_mm"] <= 0.1
    from_folder = replay_jobs(out / "jobs", wall_plan.cell, PlanFolder.open(out), NO_COLLISIONS).summary()
    for kind in ("weld", "scan"):  # the CSV rows (every 20 ms) give the same figures to within their sampling
        assert from_folder["by_kind"][kind]["max_path_deviation_mm"] == pytest.approx(
            replayed["by_kind"][kind]["max_path_deviation_mm"], abs=0.01)
    assert from_folder["ok"] and from_folder["cycle_time_s"] == pytest.approx(replayed["cycle_time_s"], abs=1e-3)
    cell_file = str(wall_plan.cell.source)
    view = tmp_path / "replay.html"
    assert main(["replay", str(out / "jobs"), "--cell", cell_file, "--plan", str(out), "--view", str(view)]) == 0
    text = capsys.readouterr().out
    assert "weld within" in text and "WALL_ER4043_L001_SCAN" in text and view.stat().st_size > 100_000
    assert main(["replay", str(out / "jobs"), "--cell", cell_file, "--json", "--no-collisions"]) == 0
    alone = json.loads(capsys.readouterr().out)  # without a plan: times, limits, no comparison
    assert not alone["compared_with_plan"] and alone["by_kind"] == {} and alone["lines"] == replayed["lines"]
    # issue 25: with --plan and no --cell, the plan's cell (summary.json cell_file)
    assert main(["replay", str(out / "jobs"), "--plan", str(out), "--json", "--no-collisions"]) == 0
    assert json.loads(capsys.readouterr().out)["compared_with_plan"]


def test_bad_input_is_a_clear_error_naming_the_file(wall_plan, wall_jobs, tmp_path, capsys):
    cell_file = str(wall_plan.cell.source)

    def replay(folder, cell=cell_file):
        code = main(["replay", str(folder), "--cell", str(cell), "--no-collisions"])
        return code, capsys.readouterr().err

    assert replay(tmp_path / "nowhere") == (2, f"waamopt: error: {tmp_path / 'nowhere'}: no such folder of jobs\n")
    (tmp_path / "empty").mkdir()
    assert replay(tmp_path / "empty")[1].endswith("no job files (*.JBI)\n")
    broken = copy_jobs(wall_jobs, tmp_path / "broken")
    path = broken / "WALL_ER4043_L000_SCAN.JBI"
    lines = path.read_bytes().split(b"\r\n")
    k = next(i for i, line in enumerate(lines) if line.startswith(b"MOVL"))
    lines[k] = lines[k].replace(b"V=", b"V=x")
    path.write_bytes(b"\r\n".join(lines))
    code, err = replay(broken)
    assert code == 2 and f"WALL_ER4043_L000_SCAN.JBI:{k + 1}: V=x" in err and "Traceback" not in err
    code, err = replay(wall_jobs, data_path("cell", "rpi_testbed_weld_only.yaml"))
    assert code == 2 and "WALL_ER4043_L000_SCAN.JBI:" in err and "RB2 is not in cell" in err
    code, err = replay(wall_jobs, "rpi_testbed_weld_only")  # a bundled cell by name (issue 25)
    assert code == 2 and "RB2 is not in cell" in err
    # --view naming a folder ended, after the whole replay, in an IsADirectoryError traceback (issue 25)
    assert main(["replay", str(wall_jobs), "--cell", cell_file, "--no-collisions", "--view", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"waamopt: error: {tmp_path}: is a folder, not a file\n"
    with pytest.raises(InvalidInput, match="from 1 to 100"):
        ReplaySettings(samples_per_line=101)
    orphan = copy_jobs(wall_jobs, tmp_path / "orphan")
    (orphan / "WALL_ER4043_L001_SCAN.JBI").unlink()
    code, err = replay(orphan)
    assert code == 2 and "WALL_ER4043_MAIN.JBI:" in err and "CALL JOB:WALL_ER4043_L001_SCAN: no WALL_ER4043_L001_SCAN.JBI" in err
    (orphan / "WALL_ER4043_MAIN.JBI").unlink()
    code, err = replay(orphan)
    assert code == 2 and "need one parent job" in err
    circular = copy_jobs(wall_jobs, tmp_path / "circular")
    path = circular / "WALL_ER4043_L000_WELD.JBI"
    lines = path.read_bytes().split(b"\r\n")
    k = next(i for i, line in enumerate(lines) if line.startswith(b"MOVL"))
    lines[k] = lines[k].replace(b"MOVL", b"MOVC", 1)
    path.write_bytes(b"\r\n".join(lines))
    code, err = replay(circular)
    assert code == 2 and f"WALL_ER4043_L000_WELD.JBI:{k + 1}: MOVC: circular lines are not modelled" in err
    with pytest.raises(InvalidInput, match="timing 'planned' needs a plan"):
        replay_jobs(wall_jobs, wall_plan.cell, None, ReplaySettings(timing="planned"))


# ----- continuous mode -----

@pytest.mark.slow
def test_the_helix_of_a_short_tube_is_written_as_one_arc(tmp_path):
    """At a point limit the helix's every sample would need (4 sub-jobs, 3 arc restarts), the fitted helix
    fits one job with one ARCON, and its replay is within the tolerances."""
    plan = plan_part(load_problem(short_tube_problem(tmp_path, 5)))
    helix = next(layer for layer in plan.layers if layer.helical)
    prefix = f"{plan.problem.name.upper()}_L{helix.index:03d}_WELD"
    settings = dataclasses.replace(FITTED, max_points=100)
    with pytest.warns(ArcRestartWarning, match="arc restart"):
        every = [j for j in plan_jobs(plan, dataclasses.replace(settings, fitting=None)) if j.name.startswith(prefix)]
    assert len(every) > 1 and sum(j.text().count("ARCON") for j in every) == len(every)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ArcRestartWarning)
        fitted = [j for j in plan_jobs(plan, settings) if j.name.startswith(prefix)]
    assert [j.name for j in fitted] == [prefix] and fitted[0].text().count("ARCON") == 1
    folder = tmp_path / "jobs"
    write_jobs(plan, folder, settings)
    report = replay_jobs(folder, plan.cell, plan)
    weld = report.summary()["by_kind"]["weld"]
    assert weld["max_path_deviation_mm"] <= 0.1 and weld["max_speed_error"] <= 0.01
    # (a short, fast retract line carries the plan's stop to rest in its time: it may read ~1 % slow)
    assert not [p for p in report.problems if "weld" in p or "collision" in p or "limit" in p], report.problems


# ----- the bundled plans -----

@pytest.fixture(scope="module")
def bundled(tmp_path_factory):
    plans = {}

    def get(name):
        if name not in plans:
            plan = plan_part(load_problem(data_path("problems", f"{name}.yaml")))
            folder = tmp_path_factory.mktemp(name) / "jobs"
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # no line time changed by rounding, no arc restart
                write_jobs(plan, folder, FITTED)
            plans[name] = plan, folder
        return plans[name]
    return get


@pytest.mark.slow
@pytest.mark.parametrize("name", ["wall_er4043", "blade_er4043", "cylinder_er4043"])
def test_the_bundled_plans_replay_within_tolerance(bundled, name):
    """The controller's interpolation of the fitted points (line times from the plan, so that the fitting
    is measured apart from the rounding of V / VJ): every weld within 0.1 mm and 1 % of the plan."""
    plan, folder = bundled(name)
    report = replay_jobs(folder, plan.cell, plan, ReplaySettings(timing="planned"))
    weld = report.summary()["by_kind"]["weld"]
    assert weld["max_path_deviation_mm"] <= 0.1 and weld["max_speed_error"] <= 0.01, report.problems
    assert not any("collision" in p or "limit" in p or "IK" in p for p in report.problems)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["wall_er4043", "blade_er4043", "cylinder_er4043"])
def test_the_bundled_plans_replay_within_tolerance_with_their_written_speeds(bundled, name):
    """As written (V / VJ from the rounded pulses): every weld within 0.1 mm and 1 %, every weld and scan
    line within 1 % of its planned time, nothing else found."""
    plan, folder = bundled(name)
    report = replay_jobs(folder, plan.cell, plan)
    weld = report.summary()["by_kind"]["weld"]
    assert weld["max_path_deviation_mm"] <= 0.1 and weld["max_speed_error"] <= 0.01 and report.ok, report.problems


@pytest.mark.slow
def test_the_cylinders_helix_is_one_job_with_one_arc(bundled):
    plan, folder = bundled("cylinder_er4043")
    helix = next(layer for layer in plan.layers if layer.helical)
    jobs = [read_job(p) for p in sorted(folder.glob(f"CYLINDER_ER4043_L{helix.index:03d}_WELD*.JBI"))]
    assert len(jobs) == 1 and len(jobs[0].motions) < 900
    assert jobs[0].instructions.count(next(i for i in jobs[0].instructions if str(i).startswith("ARCON"))) == 1
    assert sum(1 for i in jobs[0].instructions if str(i).startswith("ARCOF")) == 1


@pytest.mark.slow
def test_a_closed_loop_is_not_written_as_one_line_across_its_seam(tmp_path):
    """A closed bead starts and ends at one place: a line from its start to its end stays on the loop at every
    point yet welds nothing. The fitting writes the loop, and its replay keeps path and speed."""
    plan = plan_part(load_problem(fast_problem(tmp_path, "thick_wall_er4043", max_layers=1)))
    weld = next(step for step in plan.welds() if plan.layers[step.layer].closed)
    jobs = write_jobs(plan, tmp_path / "jobs")
    text = next(p for p in jobs if f"L{weld.layer:03d}_WELD" in p.name).read_text()
    arc = text[text.index("ARCON"):text.index("ARCOF")]
    assert arc.count("MOVL") >= 8, arc  # the loop's straight sides and its rounded ends
    report = replay_jobs(tmp_path / "jobs", plan.cell, plan, NO_COLLISIONS)
    assert report.summary()["by_kind"]["weld"]["max_path_deviation_mm"] < 0.1
    assert not any("from the planned motion" in p for p in report.problems), report.problems
