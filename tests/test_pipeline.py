"""plan_part end to end on the bundled wall (first layers only, to keep the suite fast)."""

import json

import numpy as np
import pytest
import yaml

from waamopt.cli import main
from waamopt.errors import InvalidInput, Unreachable
from waamopt.plan import plan_part
from waamopt.problem import load_problem
from planning import fast_problem
from waamopt.resources import data_path


@pytest.fixture(scope="module")
def plan(wall_plan):
    return wall_plan


def test_steps_follow_the_scan_n_print_sequence(plan):
    kinds = [s.kind for s in plan.steps if s.layer == 0]
    assert kinds == ["move", "approach", "weld", "retract", "move", "move", "scan", "move"]
    assert {s.layer for s in plan.steps} == {0, 1}


def test_motions_join_without_jumps(plan):
    for a, b in zip(plan.steps, plan.steps[1:]):
        np.testing.assert_allclose(a.trajectory.q[-1], b.trajectory.q[0], atol=1e-7,
                                   err_msg=f"jump between {a.kind} and {b.kind} of layer {a.layer}")
    np.testing.assert_allclose(plan.steps[0].trajectory.q[0], plan.cell.home, atol=1e-9)
    np.testing.assert_allclose(plan.steps[-1].trajectory.q[-1], plan.cell.home, atol=1e-9)


def test_limits_hold_and_nothing_collides(plan):
    cell = plan.cell
    for step in plan.steps:
        tr = step.trajectory
        assert np.all(cell.within_limits(tr.q))
        assert np.all(np.abs(tr.qd) <= cell.max_velocity * 1.01)
        assert np.all(np.abs(tr.qdd) <= cell.max_acceleration * 1.01)
        assert not step.collision.collides
    assert plan.summary()["min_collision_distance_mm"] > 0


def test_weld_is_on_the_layer_gravity_aligned_at_the_commanded_speed(plan):
    from waamopt.retiming import relative_speed

    cell = plan.cell
    for step in (s for s in plan.steps if s.kind == "weld"):
        layer = plan.layers[step.layer]
        q = step.path.q
        X_WS, X_WT = cell.pose(q, "S1.tcp"), cell.pose(q, "R1.torch")
        p_ST = np.einsum("nji,nj->ni", X_WS[:, :3, :3], X_WT[:, :3, 3] - X_WS[:, :3, 3])
        # every path sample lies on the layer curve (distance to the polyline)
        from waamopt.slicing.curves import closest_points

        gap = np.linalg.norm(p_ST - closest_points(p_ST, np.asarray(layer.points)), axis=1)
        assert gap.max() < 5e-5
        assert np.degrees(np.arccos(-X_WT[:, 2, 2])).max() <= 1.0 + 1e-3  # torch down within tolerance
        up = np.einsum("nij,nj->ni", X_WS[:, :3, :3], np.asarray(layer.normals)[[0]].repeat(len(q), 0))
        assert np.degrees(np.arccos(up[:, 2])).max() <= 1.0 + 1e-3  # layer normal up within tolerance
        v = relative_speed(step.trajectory, cell)
        steady = (step.trajectory.s > 0.01) & (step.trajectory.s < step.trajectory.s[-1] - 0.01)
        assert np.abs(v[steady] / plan.nominal_speed - 1).max() < 0.01


def test_scans_keep_the_scanner_at_standoff(plan):
    cell = plan.cell
    for step in (s for s in plan.steps if s.kind == "scan"):
        X_WS, X_WC = cell.pose(step.path.q, "S1.tcp"), cell.pose(step.path.q, "R2.scanner")
        top = max(plan.layers[step.layer].points[:, 2])
        p_SC = np.einsum("nji,nj->ni", X_WS[:, :3, :3], X_WC[:, :3, 3] - X_WS[:, :3, 3])
        np.testing.assert_allclose(p_SC[:, 2], top + 0.095, atol=1e-4)


def test_summary_is_plain_json(plan):
    summary = json.loads(json.dumps(plan.summary()))
    assert summary["layers"] == len(plan.layers) and summary["cycle_time_s"] > 0
    assert set(summary["timings_s"]) >= {"slice", "resolve", "retime", "collision", "total"}


@pytest.mark.slow
def test_unreachable_cell_names_the_layer_and_point(tmp_path):
    cell = yaml.safe_load(data_path("cell", "rpi_testbed.yaml").read_text())
    s1 = next(g for g in cell["groups"] if g["name"] == "S1")
    s1["base"]["translation_mm"] = [4000.0, -909.6, -799.6]  # positioner 2.3 m beyond R1's reach
    (tmp_path / "far.yaml").write_text(yaml.safe_dump(cell))
    problem = fast_problem(tmp_path)
    data = yaml.safe_load(problem.read_text())
    data["cell"] = str(tmp_path / "far.yaml")
    data["placement"] = {"yaw_deg": 0}
    problem.write_text(yaml.safe_dump(data))
    with pytest.raises(Unreachable, match=r"layer 0: no weld configuration reaches .* weld point \d+ of 2 at "
                                          r"\(.*\) mm \(part frame\): constraint '.*' violated .*would change it|"
                                          r"out of reach: the part's placement"):
        plan_part(load_problem(problem))


def test_speed_outside_the_caps_or_the_model_is_refused(tmp_path):
    with pytest.raises(InvalidInput, match="outside the caps"):
        plan_part(load_problem(fast_problem(tmp_path, process__torch_speed_mm_s=9.0, process__speed_max_mm_s=8.0)))
    with pytest.raises(InvalidInput, match=r"caps .* must lie inside the model's identified range"):
        plan_part(load_problem(fast_problem(tmp_path, process__speed_max_mm_s=25.0)))


def test_layer_height_the_model_cannot_deposit(tmp_path):
    # 15 mm/s deposits ~1.1 mm: with the caps around it, the part's 2.34 mm layers are out of reach
    with pytest.raises(InvalidInput, match=r"layer_height_mm = 2.340 .* outside the depositable thickness range"):
        plan_part(load_problem(fast_problem(tmp_path, process__torch_speed_mm_s=15.0)))


def test_bad_problem_files(tmp_path):
    path = fast_problem(tmp_path, planning__path_spacing_mm=-1)
    with pytest.raises(InvalidInput, match=r"planning\.path_spacing_mm"):
        load_problem(path)
    data = yaml.safe_load(path.read_text())
    data["planning"]["path_spacing_mm"] = 2
    data["part"] = "no_such_part.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(InvalidInput, match=r"part: cannot read: no such file 'no_such_part.yaml' in .*bundled parts: .*wall"):
        load_problem(path)


@pytest.mark.slow
def test_cli_plan_writes_the_folder_and_refuses_to_overwrite(tmp_path, capsys):
    problem = fast_problem(tmp_path, max_layers=1)
    out = tmp_path / "out"
    assert main(["plan", str(problem), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    files = sorted((out / "trajectories").iterdir())
    assert len(files) == len(summary["steps"]) and (out / "layers.csv").is_file()
    header = files[0].read_text().splitlines()[0].split(",")
    assert header[:3] == ["t_s", "s_mm", "speed_mm_s"] and header[3] == "R1.S_deg" and len(header) == 17
    # the end-to-end command also exports the jobs (valid INFORM), the plots and the web view
    jobs = sorted((out / "jobs").glob("*.JBI"))
    assert [f"jobs/{p.name}" for p in jobs] == sorted(summary["jobs"])
    assert {"WALL_ER4043_MAIN.JBI", "WALL_ER4043_L000_WELD.JBI", "WALL_ER4043_L000_SCAN.JBI"} <= {p.name for p in jobs}
    assert main(["validate", *map(str, jobs)]) == 0
    assert "CALL JOB:WALL_ER4043_L000_WELD" in (out / "jobs" / "WALL_ER4043_MAIN.JBI").read_text()
    assert {p.name for p in (out / "plots").iterdir()} == {"layers.png", "joints.png", "torch_speed.png",
                                                          "collision_margin.png"}
    assert (out / "view.html").stat().st_size > 100_000 and summary["view"] == "view.html"
    assert main(["plan", str(problem), "--out", str(out), "--quiet"]) == 2
    assert "not empty" in capsys.readouterr().err


def test_cli_plan_export_failure_leaves_no_folder(tmp_path, monkeypatch, capsys):
    import waamopt.output as output
    from waamopt.errors import ExportError

    def refuse(plan, folder, settings=None, force=False):
        (folder).mkdir()
        (folder / "HALF.JBI").write_text("/JOB\r\n")
        raise ExportError("job HALF: line 3: refused for the test")

    monkeypatch.setattr(output, "write_jobs", refuse)  # where write_plan looks it up
    out = tmp_path / "never"
    problem = fast_problem(tmp_path, max_layers=1)
    assert main(["plan", str(problem), "--out", str(out), "--quiet", "--no-plots", "--no-view"]) == 1  # a check failed
    assert "job HALF: line 3" in capsys.readouterr().err
    assert not out.exists() and not any(p.name.startswith(".never") for p in tmp_path.iterdir())


def test_cli_plan_failure_leaves_no_folder(tmp_path, capsys):
    problem = fast_problem(tmp_path, process__torch_speed_mm_s=15.0)
    out = tmp_path / "never"
    assert main(["plan", str(problem), "--out", str(out), "--quiet"]) == 2
    assert not out.exists() and not any(p.name.startswith(".never") for p in tmp_path.iterdir())


def test_a_timed_motion_that_leaves_a_joint_limit_is_refused(tmp_path, monkeypatch):
    """Samples inside the limits do not make the timed motion inside them (a spline can overshoot between
    samples): plan_part checks the retimed trajectory itself."""
    import dataclasses

    import waamopt.plan.sequencing as sequencing

    real = sequencing.retime

    def overshooting(path, cell, speeds=None, settings=None):
        trajectory = real(path, cell, speeds, settings) if settings is not None else real(path, cell, speeds)
        if path.kind != "weld":
            return trajectory
        q = trajectory.q.copy()
        q[len(q) // 2, 13] = cell.upper[13] + np.radians(3.0)  # S1.rotate 3 deg past its limit mid-weld
        return dataclasses.replace(trajectory, q=q)

    monkeypatch.setattr(sequencing, "retime", overshooting)  # where the planner looks it up
    problem = load_problem(fast_problem(tmp_path, max_layers=1, placement__yaw_deg=0.0))
    with pytest.raises(Unreachable, match=r"layer 0, weld: S1.rotate leaves its limit by 3.00 deg"):
        plan_part(problem)


def test_the_wall_plans_at_its_first_placement_candidate(plan):
    """The PCA yaw works: a cold start on a flipped scanner wrist (whose move from its park sweeps the scanner
    through the forearm) once made the first two candidates fail."""
    from waamopt.part import load_part, placement_candidates

    X = plan.part.X_S_part
    yaw = np.degrees(np.arctan2(X[1, 0], X[0, 0]))
    first = list(placement_candidates(load_part(plan.problem.part_path)))[0]
    assert abs((yaw - first + 180) % 360 - 180) < 1e-6
    scan = next(s for s in plan.steps if s.kind == "scan")
    assert np.abs(np.degrees(scan.path.q[:, 9])).max() < 120  # R2's R axis far from its +-150 deg limits


@pytest.mark.slow
def test_a_pass_that_cannot_be_planned_is_named_by_its_level_and_region(tmp_path, monkeypatch):
    from waamopt.plan.stepwise import StepwisePlanner

    real = StepwisePlanner.scan_layer

    def failing(self, k, layer, *args):
        if layer.region:  # the second wall's pass
            raise Unreachable(f"layer {k}: scan point 3 of 40: constraint 'x' violated")
        return real(self, k, layer, *args)

    monkeypatch.setattr(StepwisePlanner, "scan_layer", failing)
    problem = load_problem(fast_problem(tmp_path, "two_walls_er4043", max_layers=2, placement__yaw_deg=0,
                                        planning__reach_check=False))  # the passes planned in order
    with pytest.raises(Unreachable, match=r"^layer 0 region 1 \(pass 1\): scan point 3 of 40"):
        plan_part(problem)


@pytest.mark.slow
def test_the_scans_of_a_symmetric_tee_keep_the_part_still(tmp_path):
    """A T wall's passes are its L-shaped first curve and the arm. Each pass is warm-started from its own bead
    one level below (it was the last pass, the other region's), and a scan starts its laser line on the half
    turn of the scanner's last axis that is cheaper: the L's scans used to turn R2.T to 2 deg from its limit
    and swing the part (tilt 57 deg, rotate 121 deg) round the corner instead."""
    import shapely
    from shapely.geometry import box

    from meshes import prism_mesh
    from planning import mesh_problem

    tee = prism_mesh(shapely.union(box(-0.03, -0.002, 0.03, 0.002), box(-0.002, 0.0, 0.002, 0.035)), 0.012)
    problem = mesh_problem(tmp_path, tee, "tee", part_keys={"layer_height_mm": 2.0, "base_layers": 1},
                           planning__max_layers=4, placement__yaw_deg=0.0)
    plan = plan_part(load_problem(problem))
    cell = plan.cell
    scans = [s for s in plan.steps if s.kind == "scan"]
    assert len(scans) == 4
    for scan in scans:
        q = scan.path.q
        assert np.degrees(np.ptp(q[:, 12:], axis=0)).max() < 5.0  # the positioner nearly still
        margin = np.minimum(q.min(axis=0) - cell.lower, cell.upper - q.max(axis=0))
        assert np.degrees(margin[6:12]).min() > 20.0  # R2 far from its limits


# ----- a plan that does not hold fails (issue 24) -----

def test_a_plan_under_its_joint_margin_floor_exits_1_and_is_written_saying_so(tmp_path, capsys):
    problem = fast_problem(tmp_path, max_layers=1, acceptance__min_joint_margin_deg=85.0)
    out = tmp_path / "plan"
    assert main(["plan", str(problem), "--out", str(out), "--quiet", "--no-plots", "--no-view"]) == 1
    err = capsys.readouterr().err
    assert "the plan does not hold: joint_margin:" in err and "floor 85 deg" in err and "--accept joint_margin" in err
    summary = json.loads((out / "summary.json").read_text())  # written, so that it can be looked at
    assert summary["holds"] is False and summary["checks"]["joint_margin"]["held"] is False
    assert summary["checks"]["replay"]["held"] is True and summary["checks"]["torch_slowdown"]["held"] is True
    again = tmp_path / "accepted"
    assert main(["plan", str(problem), "--out", str(again), "--quiet", "--no-plots", "--no-view",
                 "--accept", "joint_margin"]) == 0
    assert "warning: accepted: joint_margin" in capsys.readouterr().err
    summary = json.loads((again / "summary.json").read_text())
    assert summary["holds"] is True and summary["checks"]["joint_margin"] == dict(summary["checks"]["joint_margin"],
                                                                                  held=False, accepted=True)


def test_a_plan_whose_jobs_do_not_replay_clean_exits_1(tmp_path, monkeypatch, capsys):
    import waamopt.output as output
    from waamopt.export import FollowTolerance, ReplaySettings

    # the same jobs judged to 1 nm: every linear line is off the plan (what a fitting that misses looks like)
    monkeypatch.setattr(output, "ReplaySettings", lambda: ReplaySettings(tolerance=FollowTolerance(path_mm=1e-6)))
    problem = fast_problem(tmp_path, max_layers=1)
    out = tmp_path / "plan"
    assert main(["plan", str(problem), "--out", str(out), "--quiet", "--no-plots", "--no-view"]) == 1
    err = capsys.readouterr().err
    assert "the plan does not hold: replay:" in err and "from the planned path (tolerance 1e-06 mm)" in err
    assert json.loads((out / "summary.json").read_text())["checks"]["replay"]["held"] is False


def test_the_plans_replay_is_the_replay_command_on_its_folder(tmp_path, capsys):
    """One replay: the figures summary.json records are what `waamopt replay JOBS --plan DIR` prints."""
    out = tmp_path / "plan"
    assert main(["plan", str(fast_problem(tmp_path, max_layers=2)), "--out", str(out), "--quiet", "--no-plots",
                 "--no-view"]) == 0
    capsys.readouterr()
    recorded = json.loads((out / "summary.json").read_text())["replay"]
    status = main(["replay", str(out / "jobs"), "--plan", str(out), "--json"])
    standalone = json.loads(capsys.readouterr().out)
    assert status == (0 if recorded["ok"] else 1)
    for figures in (recorded, standalone):
        figures.pop("folder"), figures.pop("replay_time_s")
    assert standalone == recorded


def test_an_unknown_check_is_refused(tmp_path):
    with pytest.raises(SystemExit):
        main(["plan", "wall_er4043", "--out", str(tmp_path / "x"), "--accept", "nosuch"])


# ----- issue 25, item 6: the headline clearance is the one that matters, per kind, and says where -----

def _at_its_time(plan, entry):
    """The step and the configuration at an entry's plan time."""
    from waamopt.report.facts import joints_at

    q, index = joints_at(plan, [entry["t_s"]])
    return plan.steps[int(index[0])], q[0]


def test_the_headline_clearance_is_not_a_robot_against_its_own_wrist(plan):
    """'min clearance 3.6 mm' was R2.link_4 vs R2.scanner in every plan: the wrist's own parts. They are
    reported per kind as a robot against itself, never as the headline; every clearance says where it is as
    a user reads it (layer, motion, plan time; not 'sample 4339'), the time being the configuration's."""
    import re

    from waamopt.cell.collision import CLEARANCE_KINDS, HEADLINE_KINDS, CollisionChecker

    s = plan.summary()
    clearances = s["clearances"]
    assert list(clearances) == list(CLEARANCE_KINDS)
    own = clearances["self"]
    assert own["pair"] in ("R1.link_4 vs R1.torch", "R2.link_4 vs R2.scanner") and own["distance_mm"] < 10
    headline = [c["distance_mm"] for kind, c in clearances.items() if kind in HEADLINE_KINDS and c is not None]
    assert s["min_collision_distance_mm"] == min(headline, default=s["clearance_window_mm"]) > own["distance_mm"]
    assert s["clearance_window_mm"] == plan.problem.spec.planning.clearance_window_mm
    assert s["closest_pair"] is None or "sample" not in s["closest_pair"]
    checker = CollisionChecker(plan.cell, max_distance=0.05)
    for kind, entry in clearances.items():
        if entry is None:
            continue
        assert re.fullmatch(r"layer \d+, (move|approach|weld|retract|scan), t = \d+\.\d s", entry["where"]), entry
        step, q = _at_its_time(plan, entry)
        assert (step.layer, step.kind.value) == (entry["layer"], entry["motion"])
        if kind == "self":  # (no part needed to measure it again)
            assert checker.clearances(q)["self"].distance / 1e-3 == pytest.approx(entry["distance_mm"], abs=0.05)


@pytest.mark.slow
def test_plan_names_each_clearance_that_matters_with_where(tmp_path, capsys):
    """With a window wide enough to measure them, the torch to the part and the torch to the positioner's
    plate are the plan's clearances; the message and summary.json name each with its pair and where."""
    import re

    problem = fast_problem(tmp_path, max_layers=2, planning__clearance_window_mm=50.0)
    out = tmp_path / "plan"
    assert main(["plan", str(problem), "--out", str(out), "--quiet", "--no-view", "--no-plots", "--no-jobs"]) == 0
    printed = capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    torch, plate = s["clearances"]["torch-part"], s["clearances"]["robot-robot"]
    assert torch["pair"].startswith("R1.torch vs part.") and 20 < torch["distance_mm"] < 50
    assert plate["pair"] == "R1.torch vs S1.plate" and 20 < plate["distance_mm"] < 50
    headline = min((torch, plate), key=lambda c: c["distance_mm"])
    assert s["min_collision_distance_mm"] == headline["distance_mm"]
    assert s["closest_pair"].startswith(headline["pair"]) and headline["where"] in s["closest_pair"]
    line = next(line for line in printed.splitlines() if line.startswith("clearances: "))
    assert re.search(rf"torch to part {torch['distance_mm']:.1f} mm \(R1\.torch vs part\.\S+, layer \d, \w+, t = [\d.]+ s\)",
                     line), line
    assert "robot to robot" in line and "sample" not in line and "beyond 50 mm" in line  # (the scanner is farther)
