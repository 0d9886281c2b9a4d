"""INFORM export: pulses, job files (golden), timing, splitting, round trip with a real plan, validation and
every kind of bad input."""

import dataclasses
import json
import os
import re
import warnings
from datetime import datetime
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest
from conftest import solve_torch_pose
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from waamopt.cli import main
from waamopt.errors import ExportError, InvalidInput
from waamopt.export import (ExportSettings, Issue, SpeedRoundingWarning, from_pulses, job_angles, parse_job,
                            pulse_ratios, read_job, soft_limits, times_at, to_pulses, trajectory_jobs, validate,
                            validate_file, write_jobs)
from waamopt.export import writer as writer_module
from waamopt.paths import JointPath
from weld_examples import WELD_POSE_R1_DEG, example_weld_path, relative_arclength, weld_joint_curve
from waamopt.retiming.trajectory import PathGeometry, Trajectory, joint_state, parametrization_times, speeds_at

GOLDEN = Path(__file__).parent / "golden"
DATE = datetime(2024, 1, 2, 3, 4)
SETTINGS = ExportSettings(date=DATE, fitting=None)  # every path sample written (the fitting: test_replay.py)
MOTION = re.compile(r"(S?MOV[JLC]) ")
R2_SCAN_POSE_DEG = (35.521, 65.7516, 21.1823, -78.2675, 33.4785, 100.7489)


# ----- synthetic, deterministic trajectories (no TOPP-RA) -----

def timed(cell, path: JointPath, speed: float) -> Trajectory:
    """The path at a constant path speed (m/s), from rest to rest with constant acceleration on the first and
    last interval: gridpoints = samples."""
    grid = path.s
    sd = np.full(len(grid), speed)
    sd[0] = sd[-1] = 0.0
    grid_t = parametrization_times(grid, sd)
    u = (sd[1:] ** 2 - sd[:-1] ** 2) / (2 * np.diff(grid))
    sdd = np.append(u, u[-1])
    moving = tuple(i for g in path.groups for i in cell.group(g).indices)
    geometry = PathGeometry.from_path(path, moving)
    q, qd, qdd = joint_state(geometry, grid, sd, sdd)
    return Trajectory(path, path.speeds, grid_t, q, qd, qdd, grid, sd, sdd, np.zeros(0), grid, sd, grid_t, 1.0, 1.0, 1,
                      geometry)


def scan_path(cell, n=6) -> JointPath:
    """R2 sweeping a little around a scanning pose while S1 turns 20 deg."""
    tau = np.linspace(0, 1, n)[:, None]
    q = np.tile(cell.home, (n, 1))
    q[:, 6:12] = np.radians(R2_SCAN_POSE_DEG) + np.radians(np.hstack([6 * (tau - 0.5), 2 * np.sin(np.pi * tau),
                                                                      -np.sin(np.pi * tau), 0 * tau, tau, 0 * tau]))
    q[:, 12:] = cell.home[12:] + np.radians(np.hstack([0 * tau, 20 * (tau - 0.5)]))
    return JointPath("scan", 0, relative_arclength(cell, q, "R2.scanner"), q, ("R2", "S1"))


def three_unit_path(cell, n=9, r1_still=False) -> JointPath:
    """R1 and S1 welding (example curve) while R2 moves too: one weld in which all three units move. With
    r1_still the torch stays where it is and only the positioner turns the part (as in continuous mode)."""
    tau = np.linspace(0, 1, n)
    q = weld_joint_curve(cell, tau)
    q[:, 6:12] = np.radians(R2_SCAN_POSE_DEG) + np.radians(10 * tau)[:, None]
    if r1_still:
        q[:, :6] = q[n // 2, :6] + np.radians(0.002 * tau)[:, None]
    return JointPath("weld", 3, relative_arclength(cell, q), q, ("R1", "R2", "S1"))


@pytest.fixture(scope="module")
def weld(cell):
    return timed(cell, example_weld_path(cell, n_samples=7), 0.006)


@pytest.fixture(scope="module")
def scan(cell):
    return timed(cell, scan_path(cell), 0.010)


# ----- independent checks on the text (not through the reader) -----

def assert_well_formed(data: bytes):
    assert data.endswith(b"END\r\n")
    assert data.count(b"\n") == data.count(b"\r\n") and b"\r\r" not in data
    data.decode("ascii")
    lines = data.decode("ascii").split("\r\n")[:-1]
    assert lines[0] == "/JOB" and re.fullmatch(r"//NAME [A-Z][A-Z0-9_]{0,31}", lines[1])
    npos = [int(v) for v in lines[3].removeprefix("///NPOS ").split(",")]
    defined = [line.split("=")[0] for line in lines if re.match(r"(C|BC|EC)\d{5}=", line)]
    assert npos == [sum(d.rstrip("0123456789") == k for d in defined) for k in ("C", "BC", "EC")] + [0, 0, 0]
    body = lines[lines.index("NOP") + 1: lines.index("END")]
    assert lines[-1] == "END" and lines.count("NOP") == 1
    used = [t for line in body if MOTION.match(line) for t in re.findall(r"\b(?:C|BC|EC)\d{5}\b", line)]
    assert sorted(used) == sorted(defined) and len(set(used)) == len(used)  # each position used exactly once
    for kind in ("C", "BC", "EC"):  # numbered in order of use
        assert [u for u in used if u.rstrip("0123456789") == kind] == [f"{kind}{i:05d}" for i in range(npos[("C", "BC", "EC").index(kind)])]
    arc = 0
    for line in body:
        for v in re.findall(r"\bV=(\S+)", line):
            assert re.fullmatch(r"\d+\.\d", v) and float(v) > 0
        for vj in re.findall(r"\bVJ=(\S+)", line):
            assert re.fullmatch(r"\d+\.\d\d", vj) and 0.01 <= float(vj) <= 100
        for pl in re.findall(r"\bPL=(\S+)", line):
            assert pl in "012345678" and len(pl) == 1
        if line.startswith("ARCON"):
            assert arc == 0
            arc = 1
        elif line.startswith("ARCOF"):
            assert arc == 1
            arc = 0
    if not body or body[-1] != "'ARC CONTINUES":
        assert arc == 0
    return lines


def motion_lines(job):
    return [line for line in job.text().split("\r\n") if MOTION.match(line)]


# ----- pulses -----

def test_pulse_check_values_from_inform_md(cell):
    q = np.radians([35.521, 65.7516, 21.1823, -78.2675, 33.4785, 100.7489])
    np.testing.assert_array_equal(to_pulses(cell, "R2", q), [50985, 85498, 30126, -75916, 32817, 45816])
    for deg, pulses in [((-15, 0), (-29914, 0)), ((-15, 90), (-29914, 123904)), ((-15, 360), (-29914, 495616))]:
        np.testing.assert_array_equal(to_pulses(cell, "S1", np.radians(deg)), pulses)


@pytest.mark.parametrize("group", ["R1", "R2", "S1"])
def test_pulses_round_trip_within_half_a_pulse(cell, group):
    g = cell.group(group)
    rng = np.random.default_rng(4)
    q = rng.uniform(cell.lower[g.start:g.stop], cell.upper[g.start:g.stop], (50, g.dof))
    back = from_pulses(cell, group, to_pulses(cell, group, q))
    assert np.all(np.abs(np.degrees(back - q)) * pulse_ratios(cell, group) <= 0.5 + 1e-9)


def test_soft_limits_round_inwards(cell):
    lower, upper = soft_limits(cell, "R1")
    assert lower[1] == -200305 and upper[1] == 295689  # -105 / 155 deg * 1907.674052 = -200305.8 / 295689.5
    assert from_pulses(cell, "R1", lower)[1] >= cell.lower[1] and from_pulses(cell, "R1", upper)[1] <= cell.upper[1]


def test_bad_pulse_queries(cell):
    with pytest.raises(InvalidInput, match="unknown group"):
        to_pulses(cell, "R3", np.zeros(6))
    with pytest.raises(InvalidInput, match="6 axes"):
        to_pulses(cell, "R1", np.zeros(2))
    with pytest.raises(InvalidInput, match="finite"):
        to_pulses(cell, "S1", [np.nan, 0.0])


# ----- golden files -----

def without_date(data: bytes) -> bytes:
    return re.sub(rb"///DATE [^\r]*\r\n", b"", data)


@pytest.mark.parametrize("name, fixture", [("weld_small", "weld"), ("scan_small", "scan")])
def test_golden_jobs(name, fixture, request, cell):
    (job,) = trajectory_jobs(name.upper(), [request.getfixturevalue(fixture)], cell, SETTINGS, arc_condition=210)
    path = GOLDEN / f"{name}.JBI"
    if os.environ.get("WAAMOPT_REGENERATE_GOLDEN"):
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(job.data())
    assert job.data() == path.read_bytes()
    other_day = trajectory_jobs(name.upper(), [request.getfixturevalue(fixture)], cell,
                                dataclasses.replace(SETTINGS, date=datetime(2030, 5, 6, 7, 8)), arc_condition=210)[0]
    assert b"///DATE 2030/05/06 07:08\r\n" in other_day.data()
    assert without_date(other_day.data()) == without_date(path.read_bytes())
    assert_well_formed(path.read_bytes())
    assert validate(path.read_bytes(), cell) == []


def test_golden_weld_layout(weld, cell):
    (job,) = trajectory_jobs("WELD_SMALL", [weld], cell, SETTINGS, arc_condition=210)
    lines = job.text().split("\r\n")
    assert lines[4] == "///TOOL 1"  # the torch's tool number in the cell file
    assert "///GROUP1 RB1" in lines and "///GROUP2 ST1" in lines
    moves = motion_lines(job)
    assert len(moves) == 7 and job.npos == (7, 0, 7, 0, 0, 0)
    assert moves[0] == "MOVJ C00000 VJ=5.00 PL=0 +MOVJ EC00000 VJ=5.00"  # the positioning line
    assert all(re.fullmatch(r"MOVL C\d{5} V=\d+\.\d PL=[01] \+MOVJ EC\d{5} VJ=\d+\.\d\d", m) for m in moves[1:])
    body = lines[lines.index("NOP") + 1: lines.index("END")]
    assert body[1] == "ARCON ASF#(210)" and body[-1] == "ARCOF"  # arc on at the first weld point, off at the last
    assert moves[-1].split()[3] == "PL=0" and moves[1].split()[3] == "PL=1"
    job_scan, = trajectory_jobs("S", [scan_path_timed(cell)], cell, SETTINGS)
    assert job_scan.text().split("\r\n")[4] == "///TOOL 0" and job_scan.groups == (("RB2",), ("ST1",))
    assert "ARCON" not in job_scan.text()


def scan_path_timed(cell):
    return timed(cell, scan_path(cell), 0.010)


# ----- timing -----

def segment_times(job, cell, trajectory):
    """Per MOVL line: planned dt, robot time at the written V, station time at the written VJ."""
    angles = job_angles(job, cell)
    r1, s1 = angles["R1"], angles["S1"]
    q = np.tile(cell.home, (len(r1), 1))
    q[:, 0:6], q[:, 12:14] = r1, s1
    X_WT, X_WB = cell.pose(q, "R1.torch"), cell.pose(q, "R1.base")
    p_B = np.einsum("kji,kj->ki", X_WB[:, :3, :3], X_WT[:, :3, 3] - X_WB[:, :3, 3])
    chord = np.linalg.norm(np.diff(p_B, axis=0), axis=1) * 1e3  # mm
    rows = [m for m in job.motions]
    v = np.array([m.moves[0].v for m in rows[1:]])
    vj = np.array([m.moves[1].vj for m in rows[1:]])
    station = (np.abs(np.diff(s1, axis=0)) / cell.max_velocity[12:14]).max(axis=1)
    dt = np.diff(times_at(trajectory, trajectory.path.s))
    return dt, chord / v, station / (vj / 100), q


def test_both_groups_finish_each_segment_together_at_the_planned_relative_speed(cell):
    """Each line lasts the plan's time between where its points are written (the pulses' rounding moves a
    point ~0.01 mm along the path, which the plan passes that much later), to half a step of V or VJ."""
    trajectory = timed(cell, example_weld_path(cell, n_samples=25), 0.006)
    (job,) = trajectory_jobs("WELD", [trajectory], cell, SETTINGS, arc_condition=210)
    _, robot_time, station_time, q = segment_times(job, cell, trajectory)
    dt = located_line_times(job, cell, trajectory)
    v = np.array([m.moves[0].v for m in job.motions[1:]])
    vj = np.array([m.moves[1].vj for m in job.motions[1:]])
    v_exact, vj_exact = v * robot_time / dt, vj * station_time / dt  # what would take exactly dt
    assert np.abs(v - v_exact).max() <= 0.1 and np.abs(vj - vj_exact).max() <= 0.01  # one rounding step
    # the finer-rounded group sets the line's time to half its step; the other finishes no later (slack:
    # the times here come from the pulse-rounded positions read back)
    finer = np.minimum(0.1 / v_exact, 0.01 / vj_exact)
    line_time = np.maximum(robot_time, station_time)
    assert np.all(np.abs(line_time / dt - 1) <= 0.5 * finer + 1e-3)
    assert np.all(np.minimum(robot_time, station_time) <= dt * (1 + 1e-3))
    relative = np.diff(relative_arclength(cell, q)) / dt
    assert np.abs(relative[1:-1] / 0.006 - 1).max() < 0.005  # the planned 6 mm/s relative to the part
    assert np.ptp(v) > 1.0  # ... although the base-frame V varies


def test_times_invert_the_parametrization(cell, weld):
    t = times_at(weld, weld.path.s)
    np.testing.assert_allclose(t, weld.grid_t, atol=1e-12)
    s_back, _, _ = weld.path_state(np.linspace(0, weld.duration, 37))
    np.testing.assert_allclose(times_at(weld, s_back), np.linspace(0, weld.duration, 37), atol=1e-9)


def test_retimed_trajectory_timing(cell):
    from waamopt.retiming import retime
    from weld_examples import piecewise_speeds

    path = dataclasses.replace(example_weld_path(cell, n_samples=9), speeds=None)
    path = dataclasses.replace(path, speeds=piecewise_speeds(path.s[-1], [0.004, 0.008]))
    trajectory = retime(path, cell)
    (job,) = trajectory_jobs("WELD", [trajectory], cell, SETTINGS, arc_condition=210)
    dt, robot_time, station_time, _ = segment_times(job, cell, trajectory)
    assert dt.sum() == pytest.approx(trajectory.duration, rel=1e-9)
    np.testing.assert_allclose(np.maximum(robot_time, station_time), dt, rtol=0.03)


def test_coordinated_form_writes_the_relative_speed(cell, weld):
    trajectory = timed(cell, example_weld_path(cell, n_samples=25), 0.006)
    (job,) = trajectory_jobs("WELD", [trajectory], cell, dataclasses.replace(SETTINGS, weld_form="coordinated"),
                             arc_condition=210)
    moves = motion_lines(job)
    assert all(re.fullmatch(r"SMOVL C\d{5} V=\d+\.\d PL=[01] \+MOVJ EC\d{5}", m) for m in moves[1:])
    v = np.array([m.moves[0].v for m in job.motions[1:]])
    assert np.all(v[1:-1] == 6.0)
    assert validate(job.data(), cell) == []


def test_speed_unit_and_arc_condition_come_from_the_cell(cell, weld):
    per_minute = dataclasses.replace(cell, settings=MappingProxyType({"speed_unit": "cm/min", "arc_condition_offset": 300}))
    (mm_s,) = trajectory_jobs("WELD", [weld], cell, SETTINGS, arc_condition=210)
    (cm_min,) = trajectory_jobs("WELD", [weld], per_minute, SETTINGS, arc_condition=210)
    v1 = np.array([m.moves[0].v for m in mm_s.motions[1:]])
    v2 = np.array([m.moves[0].v for m in cm_min.motions[1:]])
    np.testing.assert_allclose(v2, 6 * v1, atol=6 * 0.1 + 0.1)  # each within one rounding step of 6x
    assert np.mean(v2 / v1) == pytest.approx(6, rel=0.03)
    assert writer_module.arc_condition(per_minute, 100.0) == 310
    assert writer_module.arc_condition(cell, 130.0) == 213
    assert writer_module.arc_condition(cell, 100.0, ExportSettings(arc_condition=7)) == 7
    with pytest.raises(ExportError, match="speed_unit"):
        trajectory_jobs("WELD", [weld], dataclasses.replace(cell, settings=MappingProxyType({})), SETTINGS, 210)
    with pytest.raises(ExportError, match="arc_condition_offset"):
        writer_module.arc_condition(dataclasses.replace(cell, settings=MappingProxyType({"speed_unit": "mm/s"})), 100.0)
    with pytest.raises(ExportError, match="arc condition"):
        trajectory_jobs("WELD", [weld], cell, SETTINGS)


def test_rounding_that_changes_the_speed_is_reported(cell):
    slow = timed(cell, example_weld_path(cell, n_samples=7), 0.00013)
    with pytest.warns(SpeedRoundingWarning, match="segment"):
        (job,) = trajectory_jobs("SLOW", [slow], cell, SETTINGS, arc_condition=210)
    assert all(m.moves[0].v >= 0.1 for m in job.motions[1:])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        trajectory_jobs("FINE", [timed(cell, example_weld_path(cell, n_samples=7), 0.006)], cell, SETTINGS, 210)


# ----- three units -----

def test_three_unit_job(cell):
    trajectory = timed(cell, three_unit_path(cell), 0.006)
    (job,) = trajectory_jobs("HELIX", [trajectory], cell, SETTINGS, arc_condition=210)
    lines = assert_well_formed(job.data())
    assert job.groups == (("RB1", "ST1"), ("RB2",))
    moves = motion_lines(job)
    assert moves[0] == "MOVJ C00000 EC00000 VJ=5.00 PL=0 +MOVJ C00001 VJ=5.00"
    assert re.fullmatch(r"MOVL C00008 EC00004 V=\d+\.\d PL=1 \+MOVJ C00009 VJ=\d+\.\d\d", moves[4])
    assert job.npos == (2 * len(moves), 0, len(moves), 0, 0, 0)  # both robots' C points share one numbering
    tools = [line for line in lines if line.startswith("///TOOL")]
    assert tools[:2] == ["///TOOL 1", "///TOOL 0"] and len(tools) == 2 * len(moves)
    assert validate(job.data(), cell) == []
    angles = job_angles(job, cell)
    for group, rows in angles.items():
        g = cell.group(group)
        err = np.abs(np.degrees(rows - trajectory.path.q[:, g.start:g.stop])) * pulse_ratios(cell, group)
        assert err.max() <= 0.5 + 1e-6


def test_three_units_with_a_still_torch_time_the_combined_group_by_vj(cell):
    """Continuous mode: the torch barely moves in its base frame, so V (0.1 mm/s steps) cannot carry the
    segment time; the combined R1+S1 group moves by MOVJ with the station's VJ instead."""
    trajectory = timed(cell, three_unit_path(cell, r1_still=True), 0.006)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (job,) = trajectory_jobs("HELIX", [trajectory], cell, SETTINGS, arc_condition=210)
    moves = motion_lines(job)
    assert all(re.fullmatch(r"MOVJ C\d{5} EC\d{5} VJ=\d+\.\d\d PL=[01] \+MOVJ C\d{5} VJ=\d+\.\d\d", m) for m in moves)
    angles = job_angles(job, cell)
    q = np.hstack([angles["R1"], angles["S1"]])
    vmax = np.concatenate([cell.max_velocity[:6], cell.max_velocity[12:]])
    vj = np.array([m.moves[0].vj for m in job.motions[1:]])
    line_time = (np.abs(np.diff(q, axis=0)) / vmax).max(axis=1) / (vj / 100)
    dt = np.diff(times_at(trajectory, trajectory.path.s))
    np.testing.assert_allclose(line_time, dt, rtol=0.01)


# ----- a real plan -----

@pytest.fixture(scope="module")
def plan(wall_plan):
    return wall_plan


@pytest.fixture(scope="module")
def written(plan, tmp_path_factory):
    folder = tmp_path_factory.mktemp("out") / "jobs"
    return write_jobs(plan, folder, SETTINGS)


def called(folder: Path, main_job) -> list:
    return [read_job(folder / f"{line[9:]}.JBI") for line in main_job.instructions]


def expected_rows(plan):
    """What the jobs must hold after each job's positioning line: every sample of linear motions, the end
    of (straight) moves, in execution order."""
    rows = []
    for step in plan.steps:
        rows += list(step.path.q[1:] if step.kind != "move" else step.path.q[-1:])
    return rows


def read_rows(jobs, cell, skip_positioning=True):
    rows = []
    for job in jobs:
        angles = job_angles(job, cell)
        n = len(job.motions)
        start = 0 if (not skip_positioning or job.instructions[0] == "'ARC CONTINUED") else 1
        for k in range(start, n):
            rows.append({g: a[k] for g, a in angles.items()})
    return rows


def assert_rows_match(rows, expected, cell):
    assert len(rows) == len(expected)
    for got, want in zip(rows, expected):
        for group, q in got.items():
            g = cell.group(group)
            assert np.all(np.abs(np.degrees(q - want[g.start:g.stop])) * pulse_ratios(cell, group) <= 0.5 + 1e-6)


def test_plan_jobs_layout(plan, written):
    folder = written[0].parent
    assert sorted(p.name for p in folder.iterdir()) == sorted(p.name for p in written)
    assert [p.name for p in written] == ["WALL_ER4043_MAIN.JBI", "WALL_ER4043_L000_WELD.JBI", "WALL_ER4043_L000_SCAN.JBI",
                                         "WALL_ER4043_L001_WELD.JBI", "WALL_ER4043_L001_SCAN.JBI"]
    main_job = read_job(written[0], plan.cell)
    assert main_job.instructions == tuple(f"CALL JOB:{p.stem}" for p in written[1:])
    for path in written:
        assert_well_formed(path.read_bytes())
        assert validate_file(path, plan.cell) == []
    weld_job, scan_job = read_job(written[1]), read_job(written[2])
    assert weld_job.groups == (("RB1",), ("ST1",)) and scan_job.groups == (("RB2",), ("ST1",))
    assert "ARCON ASF#(210)" in weld_job.instructions and "ARCOF" in weld_job.instructions  # 100 ipm: 10 + 200
    assert {p.tool for p in weld_job.positions if p.kind == "C"} == {1}
    assert {p.tool for p in scan_job.positions if p.kind == "C"} == {0}


def test_plan_round_trip_within_one_pulse(plan, written):
    jobs = called(written[0].parent, read_job(written[0]))
    assert_rows_match(read_rows(jobs, plan.cell), expected_rows(plan), plan.cell)
    # arc on exactly at the first weld sample, off at the last
    weld_steps = [s for s in plan.steps if s.kind == "weld"]
    for job, step in zip([j for j in jobs if "ARCOF" in j.instructions], weld_steps):
        k_on = job.instructions.index("ARCON ASF#(210)")
        k_off = job.instructions.index("ARCOF")
        motions = [i for i in job.instructions[:k_on] if not isinstance(i, str)]
        on = job_angles(dataclasses.replace(job, instructions=tuple(motions)), plan.cell)["R1"][-1]
        assert np.abs(np.degrees(on - step.path.q[0, :6])).max() < 1e-3
        weld_lines = [i for i in job.instructions[k_on:k_off] if not isinstance(i, str)]
        assert len(weld_lines) == len(step.path.s) - 1


def test_splitting_into_sub_jobs(plan, tmp_path):
    settings = dataclasses.replace(SETTINGS, max_points=10)
    paths = write_jobs(plan, tmp_path / "jobs", settings)
    main_job = read_job(paths[0], plan.cell)
    names = [line[9:] for line in main_job.instructions]
    assert [p.stem for p in paths[1:]] == names
    assert "WALL_ER4043_L000_WELD_01" in names and "WALL_ER4043_L000_WELD_04" in names
    jobs = [read_job(p, plan.cell) for p in paths[1:]]
    assert all(len(j.motions) <= 10 for j in jobs)
    assert_rows_match(read_rows(jobs, plan.cell), expected_rows(plan), plan.cell)  # nothing lost or doubled
    weld_parts = [j for j in jobs if "_L000_WELD_" in j.name]
    arcs = [(j.instructions.count("ARCON ASF#(210)"), j.instructions.count("ARCOF")) for j in weld_parts]
    assert all(on == off for on, off in arcs)
    # the weld (33 segments) is cut: ARCOF ends a sub-job, ARCON follows the next one's positioning line
    cut = [j for j in weld_parts if j.instructions[-1] == "ARCOF"][0]
    after = weld_parts[weld_parts.index(cut) + 1]
    assert isinstance(after.instructions[0], type(after.motions[0])) and after.instructions[1] == "ARCON ASF#(210)"
    # a motion that fits a sub-job is not cut: the retract and the move away follow the arc-off point in the
    # same sub-job, or open the next one together (after its positioning line)
    steps = [s for s in plan.steps if s.layer == 0]
    assert [s.kind for s in steps[3:5]] == ["retract", "move"]
    retract_segments = len(steps[3].path.s) - 1
    last_weld = [j for j in weld_parts if "ARCOF" in j.instructions][-1]
    k_off = last_weld.instructions.index("ARCOF")
    after_off = [i for i in last_weld.instructions[k_off:] if not isinstance(i, str)]
    rest = weld_parts[weld_parts.index(last_weld) + 1:]
    if after_off:
        assert len(after_off) == retract_segments + 1 and not rest
    else:
        assert len(rest) == 1 and len(rest[0].motions) == 1 + retract_segments + 1
    weld_end = steps[2].path.q[-1]
    up_to_off = [i for i in last_weld.instructions[:k_off] if not isinstance(i, str)]
    off = job_angles(dataclasses.replace(last_weld, instructions=tuple(up_to_off)), plan.cell)["R1"][-1]
    assert np.abs(np.degrees(off - weld_end[:6])).max() < 1e-3


def test_arc_across_split(plan, tmp_path):
    settings = dataclasses.replace(SETTINGS, max_points=10, arc_across_split=True)
    paths = write_jobs(plan, tmp_path / "jobs", settings)
    jobs = [read_job(p, plan.cell) for p in paths[1:]]
    weld_parts = [j for j in jobs if "_L000_WELD_" in j.name]
    text = "".join(j.text() for j in weld_parts)
    assert text.count("ARCON") == 1 and text.count("ARCOF") == 1  # one arc over all sub-jobs
    continued = [j for j in weld_parts if j.instructions[0] == "'ARC CONTINUED"]
    assert continued and all(not isinstance(j.instructions[1], str) for j in continued)  # no positioning line
    assert_rows_match(read_rows(jobs, plan.cell), expected_rows(plan), plan.cell)
    assert all(validate_file(p, plan.cell) == [] for p in paths)


# ----- bad input -----

def shifted(cell, trajectory, axis: int, delta_deg: float, sample: int):
    q = trajectory.path.q.copy()
    q[sample, axis] += np.radians(delta_deg)
    return timed(cell, dataclasses.replace(trajectory.path, q=q), 0.006)


def test_outside_the_soft_limits_is_an_error_naming_job_line_and_axis(cell, weld):
    lower, upper = soft_limits(cell, "R1")
    ratio = pulse_ratios(cell, "R1")[4]
    q = weld.path.q.copy()
    q[3, 4] = np.radians(upper[4] / ratio)  # the last pulse inside: fine
    trajectory_jobs("EDGE", [timed(cell, dataclasses.replace(weld.path, q=q), 0.006)], cell, SETTINGS, 210)
    q[3, 4] = cell.upper[4]  # exactly on the limit, 88221.5 pulses: rounding would step outside
    with pytest.raises(ExportError, match=r"job OUT: line 11: C00003 axis R1\.B: pulse 88222 .*outside the soft limit"):
        trajectory_jobs("OUT", [timed(cell, dataclasses.replace(weld.path, q=q), 0.006)], cell, SETTINGS, 210)
    q[3, 4] = cell.upper[4] + np.radians(5)
    with pytest.raises(ExportError, match=r"job OUT: line 11: C00003 axis R1\.B"):
        trajectory_jobs("OUT", [timed(cell, dataclasses.replace(weld.path, q=q), 0.006)], cell, SETTINGS, 210)


def test_zero_speed_segment_is_an_error(cell, weld):
    q = weld.path.q.copy()
    q[4] = q[3]
    line = line_of(trajectory_jobs("STILL", [weld], cell, SETTINGS, 210)[0].data(), "MOVL C00004")
    with pytest.raises(ExportError, match=rf"job STILL: line {line}: zero-speed segment \(layer 0 weld, sample 4\)"):
        trajectory_jobs("STILL", [timed(cell, dataclasses.replace(weld.path, q=q), 0.006)], cell, SETTINGS, 210)


def test_too_fast_for_the_station_is_an_error(cell):
    fast = timed(cell, example_weld_path(cell, n_samples=7, s1_turn_deg=300), 1.5)
    with pytest.raises(ExportError, match=r"job FAST: line \d+: VJ=\d+\.\d\d: must be 0.01-100"):
        trajectory_jobs("FAST", [fast], cell, SETTINGS, 210)


def test_unknown_tool_or_group_is_an_error(cell, weld):
    with pytest.raises(ExportError, match="unknown tool 'R1.flange'"):
        trajectory_jobs("W", [weld], cell, dataclasses.replace(SETTINGS, tool_frames=("R1.flange",)), 210)
    specs = {n: (dataclasses.replace(f, tool_number=None) if n.startswith("R1.") else f) for n, f in cell.frame_specs.items()}
    toolless = dataclasses.replace(cell, frame_specs=MappingProxyType(specs))
    with pytest.raises(ExportError, match="unknown tool: group R1"):
        trajectory_jobs("W", [weld], toolless, SETTINGS, 210)
    stranger = dataclasses.replace(weld, path=dataclasses.replace(weld.path, groups=("X1", "S1")))
    with pytest.raises(ExportError, match="unknown group 'X1'"):
        trajectory_jobs("W", [stranger], cell, SETTINGS, 210)
    with pytest.raises(ExportError, match="job name"):
        trajectory_jobs("weld", [weld], cell, SETTINGS, 210)


def test_bad_settings_are_refused():
    for bad in [dict(pl=9), dict(max_points=1), dict(weld_form="together"), dict(arc_condition=0),
                dict(start_vj=0.0), dict(job_prefix="1ST")]:
        with pytest.raises(InvalidInput):
            ExportSettings(**bad)


def test_unwritable_folder_leaves_nothing(plan, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(InvalidInput, match="cannot write here"):
        write_jobs(plan, blocker / "jobs", SETTINGS)
    assert blocker.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]
    existing = tmp_path / "full"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    with pytest.raises(InvalidInput, match="not empty"):
        write_jobs(plan, existing, SETTINGS)
    assert [p.name for p in existing.iterdir()] == ["keep.txt"]


def test_failure_midway_leaves_no_partial_job_files(plan, tmp_path, monkeypatch):
    real = writer_module.validate_file
    seen = []

    def failing(path, cell=None):
        seen.append(path)
        if len(seen) == 3:
            return [Issue(5, "simulated read-back failure")]
        return real(path, cell)

    monkeypatch.setattr(writer_module, "validate_file", failing)
    with pytest.raises(ExportError, match="L000_SCAN as written: line 5: simulated"):
        write_jobs(plan, tmp_path / "jobs", SETTINGS)
    assert list(tmp_path.iterdir()) == []


# ----- the reader / validator -----

@pytest.fixture(scope="module")
def good(weld, cell) -> bytes:
    return trajectory_jobs("WELD_SMALL", [weld], cell, SETTINGS, arc_condition=210)[0].data()


def issues_of(data: bytes, cell=None):
    return [(i.line, i.message) for i in validate(data, cell)]


def line_of(data: bytes, start: str) -> int:
    return [k for k, line in enumerate(data.split(b"\r\n"), start=1) if line.startswith(start.encode())][0]


def test_parse_gives_back_the_job(good, weld, cell):
    read, issues = parse_job(good, cell)
    assert issues == []
    assert read.job == trajectory_jobs("WELD_SMALL", [weld], cell, SETTINGS, arc_condition=210)[0]
    assert read.job.text().encode() == good


def test_lf_line_endings(good):
    found = issues_of(good.replace(b"\r\n", b"\n"))
    assert found[0] == (1, "line ends with LF only (CRLF required)")
    assert any("more lines" in m for _, m in found)
    no_final = issues_of(good[:-2])
    assert no_final == [(good.count(b"\n"), "the last line has no line ending (CRLF required, also after END)")]


def test_wrong_npos(good):
    bad = good.replace(b"///NPOS 7,0,7,0,0,0", b"///NPOS 8,0,7,0,0,0")
    assert issues_of(bad) == [(4, "NPOS gives 8 C positions but 7 C lines follow")]


def test_missing_end(good):
    bad = good.replace(b"END\r\n", b"")
    found = issues_of(bad)
    assert len(found) == 1 and found[0][1].startswith("END not found") and found[0][0] == bad.count(b"\n")


def test_index_reused(good):
    bad = good.replace(b"MOVL C00002 ", b"MOVL C00001 ")
    line = line_of(bad, "MOVL C00001 V=") + 1
    found = issues_of(bad)
    assert (line, "C00001 is already used on line %d (each position belongs to one motion)" % (line - 1)) in found
    assert (line_of(bad, "C00002="), "C00002 is not used by any motion") in found


def test_non_ascii(good):
    bad = good.replace(b"///COMM WELD WELD_SMALL", "///COMM SCHWEISSNAHT Ü".encode())
    assert issues_of(bad) == [(line_of(bad, "///COMM"), "non-ASCII character (the controller reads plain ASCII)")]


@pytest.mark.parametrize("line, old, new, reported, message", [
    ("ARCOF", rb"ARCOF\r\n", b"", "ARCON", "ARCON without a matching ARCOF before END"),
    ("ARCON", rb"ARCON ASF#\(210\)\r\n", b"", "ARCOF", "ARCOF without a matching ARCON"),
    ("NOP", rb"NOP\r\n", b"", "MOVJ C00000", "expected NOP as the first instruction"),
    ("MOVL C00001", rb"VJ=\S+", b"VJ=100.01", "MOVL C00001", "VJ=100.01: must be 0.01-100 with two decimals"),
    ("MOVL C00001", rb"VJ=\S+", b"VJ=1.4", "MOVL C00001", "VJ=1.4: must be 0.01-100 with two decimals"),
    ("MOVL C00001", rb"V=[\d.]+ ", b"V=0.0 ", "MOVL C00001", "V=0.0: must be > 0 with one decimal"),
    ("MOVL C00001", rb"V=[\d.]+ ", b"V=4.90 ", "MOVL C00001", "V=4.90: must be > 0 with one decimal"),
    ("MOVL C00001", rb"PL=1", b"PL=9", "MOVL C00001", "PL=9: must be 0-8"),
    ("//NAME", rb"WELD_SMALL", b"weld-small", "//NAME", "job name 'weld-small' does not follow [A-Z][A-Z0-9_]{0,31}"),
    ("MOVL C00003", rb"EC00003", b"C00003", "MOVL C00003", "GROUP2 (ST1) needs positions EC, found C00003"),
    ("ARCOF", rb"ARCOF", b"ARCOFF", "ARCOFF", "unknown or malformed instruction 'ARCOFF'"),
])
def test_malformed_lines_are_reported_with_their_number(good, line, old, new, reported, message):
    start = good.index(b"\r\n" + line.encode()) + 2
    bad = good[:start] + re.sub(old, new, good[start:], count=1)
    found = [(n, m) for n, m in issues_of(bad) if m.startswith(message)]
    assert found == [(line_of(bad, reported), found[0][1] if found else None)], issues_of(bad)


def test_validator_checks_limits_and_tools_with_a_cell(good, cell):
    lower, upper = soft_limits(cell, "R1")
    line = good.split(b"\r\n")[9]  # C00002
    assert line.startswith(b"C00002=")
    values = line[7:].split(b",")
    values[1] = str(upper[1] + 1).encode()
    bad = good.replace(line, b"C00002=" + b",".join(values))
    assert issues_of(bad) == []  # structure is fine
    (found,) = issues_of(bad, cell)
    assert found[0] == 10 and found[1].startswith(f"C00002 axis R1.L: pulse {upper[1] + 1}")
    bad_tool = good.replace(b"///TOOL 1", b"///TOOL 4")
    assert issues_of(bad_tool, cell) == [(8, "C00000: unknown tool 4 for RB1 (cell tools of R1: [1])")]
    short = good.replace(b"EC00004=", b"EC00004=1,")
    assert any("has 3 axes; ST1 (S1) has 2" in m for _, m in issues_of(short, cell))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_the_reader_survives_any_damage(good, cell, data):
    """Deleting, doubling or swapping lines and changing bytes: the reader never fails, and reports every
    problem on a line of the file."""
    lines = good.split(b"\r\n")[:-1]
    for _ in range(data.draw(st.integers(1, 3))):
        k = data.draw(st.integers(0, len(lines) - 1))
        op = data.draw(st.sampled_from(["delete", "double", "swap", "byte", "word"]))
        if op == "delete" and len(lines) > 1:
            del lines[k]
        elif op == "double":
            lines.insert(k, lines[k])
        elif op == "swap" and k + 1 < len(lines):
            lines[k], lines[k + 1] = lines[k + 1], lines[k]
        elif op == "byte" and lines[k]:
            j = data.draw(st.integers(0, len(lines[k]) - 1))
            lines[k] = lines[k][:j] + bytes([data.draw(st.integers(0, 255))]) + lines[k][j + 1:]
        elif op == "word":  # one word of the line replaced by a word of the file or a stranger
            words = re.split(rb"([ ,=():+#])", lines[k])
            j = data.draw(st.integers(0, len(words) - 1))
            words[j] = data.draw(st.sampled_from(sorted(set(re.split(rb"[ ,=():+#\r\n]", good))) +
                                                 [b"XB1", b"RB3", b"ST1", b"-1", b"x", b"", b"99999999999", b"1.5"]))
            lines[k] = b"".join(words)
    damaged = b"\r\n".join(lines) + b"\r\n"
    read, issues = parse_job(damaged, cell)
    n = damaged.count(b"\n")
    assert all(1 <= i.line <= n for i in issues)
    if not issues:  # harmless damage (e.g. a repeated ///TOOL line): the job renders and reads back the same
        again, more = parse_job(read.job.data(), cell)
        assert more == [] and again.job == read.job


# ----- the command -----

def test_validate_command(good, cell, tmp_path, capsys):
    ok = tmp_path / "OK.JBI"
    ok.write_bytes(good)
    bad = tmp_path / "BAD.JBI"
    bad.write_bytes(good.replace(b"///NPOS 7,0,7,0,0,0", b"///NPOS 7,0,6,0,0,0").replace(b"\r\n", b"\n", 1))
    assert main(["validate", str(ok)]) == 0  # against the bundled cell by default
    assert capsys.readouterr().out == f"{ok}: ok (limits of cell {cell.name})\n1 jobs: 1 ok, 0 with problems\n"
    # a point past R1.T's limit: refused by default (it said "ok" without --cell: issue 15, item 5)
    c_line = next(line for line in good.split(b"\r\n") if line.startswith(b"C0000"))
    name, values = c_line.split(b"=")
    pulses = values.split(b",")
    t = next(j for j in cell.joints if j.group == "R1" and j.name == "T")
    pulses[5] = str(int(round((np.degrees(t.upper) + 10.0) * t.pulses_per_deg))).encode()
    far = tmp_path / "FAR.JBI"
    far.write_bytes(good.replace(c_line, name + b"=" + b",".join(pulses), 1))
    assert main(["validate", str(far)]) == 1
    assert "limit" in capsys.readouterr().out
    assert main(["validate", str(far), "--structure-only"]) == 0
    assert "structure only" in capsys.readouterr().out
    assert main(["validate", str(ok), "--cell", str(Path(cell.source))]) == 0
    capsys.readouterr()
    assert main(["validate", str(ok), str(bad)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out == [f"{ok}: ok (limits of cell {cell.name})", f"{bad}:1: line ends with LF only (CRLF required)",
                   f"{bad}:4: NPOS gives 6 EC positions but 7 EC lines follow", "2 jobs: 1 ok, 1 with problems"]
    assert main(["validate", str(tmp_path / "MISSING.JBI"), str(ok)]) == 2
    captured = capsys.readouterr()
    assert "cannot read" in captured.err and captured.out.endswith("2 jobs: 1 ok, 0 with problems, 1 unreadable\n")
    assert main(["validate", str(ok), "--cell", str(tmp_path / "nope.yaml")]) == 2
    # issue 25: a folder is every job in it, a bundled cell by name, the results as JSON for a script
    capsys.readouterr()
    assert main(["validate", str(tmp_path), "--cell", "rpi_testbed"]) == 1
    assert capsys.readouterr().out.splitlines()[-1] == "3 jobs: 1 ok, 2 with problems"
    assert main(["validate", str(tmp_path), str(ok), "--json"]) == 1
    printed = json.loads(capsys.readouterr().out)
    assert (printed["jobs"], printed["ok"], printed["with_problems"], printed["cell"]) == (4, 2, 2, cell.name)
    assert [(Path(f["file"]).name, f["ok"]) for f in printed["files"]] == [("BAD.JBI", False), ("FAR.JBI", False),
                                                                          ("OK.JBI", True), ("OK.JBI", True)]
    assert printed["files"][0]["issues"][0] == {"line": 1, "message": "line ends with LF only (CRLF required)"}


# ===== issue 14, requirements 2 and 4: timing from the written pulses; cell-side I/O and readability =====

def planned_line_times(job, cell, trajectory):
    """Planned time (s) of every motion line after the positioning line: the plan's time between the samples
    the line's end points were written from (matched by their pulse counts on every unit of the job)."""
    angles = job_angles(job, cell)
    t = times_at(trajectory, trajectory.path.s)
    sample_pulses = {g: to_pulses(cell, g, trajectory.path.q[:, cell.group(g).start:cell.group(g).stop]) for g in angles}
    matched = []
    for k in range(len(job.motions)):
        same = np.ones(len(t), dtype=bool)
        for g, rows in angles.items():
            same &= np.all(sample_pulses[g] == to_pulses(cell, g, rows[k]), axis=1)
        later = [i for i in np.flatnonzero(same) if not matched or i > matched[-1]]
        assert later, f"motion {k} is no sample of the trajectory"
        matched.append(later[0])
    return np.diff(t[matched])


def located_line_times(job, cell, trajectory, dense: int = 200):
    """Planned time (s) of every motion line after the positioning line between where its end points are
    written, found here (not through the writer): each written torch point relative to the part projected on
    the planned torch path (sampled `dense` times per sample interval), the plan's time there; a point
    planned slower than half the top speed (the start from and stop to rest) keeps its sample's time."""
    angles = job_angles(job, cell)
    q = np.tile(cell.home, (len(angles["R1"]), 1))
    q[:, 0:6], q[:, 12:14] = angles["R1"], angles["S1"]
    s = trajectory.path.s
    fine = np.append((s[:-1, None] + np.arange(dense)[None, :] / dense * np.diff(s)[:, None]).ravel(), s[-1])
    planned = np.diff(relative_arclength(cell, trajectory.geometry(fine)))  # chords of the planned path

    def part_points(rows):
        X_WT, X_WP = cell.pose(rows, "R1.torch"), cell.pose(rows, "S1.tcp")
        return np.einsum("kji,kj->ki", X_WP[:, :3, :3], X_WT[:, :3, 3] - X_WP[:, :3, 3])

    path_points = part_points(trajectory.geometry(fine))
    t_fine = times_at(trajectory, fine)
    exact = np.concatenate([[0.0], np.cumsum(planned_line_times(job, cell, trajectory))])
    out = []
    for k, point in enumerate(part_points(q)):
        d = path_points[1:] - path_points[:-1]
        f = np.clip(np.einsum("ij,ij->i", point - path_points[:-1], d) / np.einsum("ij,ij->i", d, d), 0, 1)
        i = int(np.argmin(np.linalg.norm(path_points[:-1] + f[:, None] * d - point, axis=1)))
        at = fine[i] + f[i] * (fine[i + 1] - fine[i])
        slow = speeds_at(trajectory, [at])[0] < 0.5 * np.max(trajectory.grid_sd)
        out.append(exact[k] + t_fine[0] if slow else float(times_at(trajectory, [at])[0]))
    return np.diff(out)


def two_group_line_times(job, cell):
    """Time (s) of every line after the first of an R1 + S1 job, computed here from the written pulses and
    speeds (not through the writer): the torch's chord in the R1 base frame / V, the station's slowest axis
    / (VJ / 100 * its max speed); the line takes the longer."""
    angles = job_angles(job, cell)
    q = np.tile(cell.home, (len(angles["R1"]), 1))
    q[:, 0:6], q[:, 12:14] = angles["R1"], angles["S1"]
    X_WT, X_WB = cell.pose(q, "R1.torch"), cell.pose(q, "R1.base")
    p_B = np.einsum("kji,kj->ki", X_WB[:, :3, :3], X_WT[:, :3, 3] - X_WB[:, :3, 3])
    chord_mm = np.linalg.norm(np.diff(p_B, axis=0), axis=1) * 1e3
    v = np.array([m.moves[0].v for m in job.motions[1:]])
    vj = np.array([m.moves[1].vj for m in job.motions[1:]])
    station = (np.abs(np.diff(angles["S1"], axis=0)) / cell.max_velocity[12:14]).max(axis=1) / (vj / 100)
    return np.maximum(chord_mm / v, station)


def turning_under_a_still_torch(cell, n=25, creep=1.0) -> JointPath:
    """S1 turns the part 60 deg under a torch 35 mm off the rotate axis that creeps by about `creep` x two
    pulses per axis and sample (as on the cylinder's base layers): the torch's chord in its base frame is
    ~0.05 mm, and rounding its pulses changes that chord by tens of percent."""
    q = np.tile(cell.home, (n, 1))
    q[:, :6] = np.radians(WELD_POSE_R1_DEG)
    X_WS = cell.pose(q[0], "S1.tcp")
    q[:, :6] = solve_torch_pose(cell, q[0], X_WS[:3, 3] + X_WS[:3, :3] @ [0.035, 0, 0], -X_WS[:3, 2])[:6]
    creep_pulses = np.array([2.3, 1.7, -2.1, 1.4, 0.9, 1.2])  # per sample
    q[:, :6] += np.radians(np.arange(n)[:, None] * creep * creep_pulses / pulse_ratios(cell, "R1"))
    q[:, 13] += np.radians(np.linspace(-30, 30, n))
    return JointPath("weld", 0, relative_arclength(cell, q), q, ("R1", "S1"))


@pytest.mark.parametrize("creep", [1.0, 1.2, 1.6])
def test_a_tiny_torch_chord_runs_in_its_planned_time_from_the_written_pulses(cell, creep):
    """The case of the cylinder's base layers. Computed from the unrounded trajectory (before issue 14), V of
    such lines was rounded up from a chord the pulses do not have: with creep 1.2 and 1.6, 6 and 7 lines
    ran more than 1 % long (the worst 17 %). (Planned time: between where the points are written.)"""
    trajectory = timed(cell, turning_under_a_still_torch(cell, creep=creep), 0.006)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no SpeedRoundingWarning: every line can be timed
        (job,) = trajectory_jobs("TURN", [trajectory], cell, SETTINGS, arc_condition=210)
    dt = located_line_times(job, cell, trajectory)
    v = np.array([m.moves[0].v for m in job.motions[1:]])
    assert v.max() <= 1.0  # the torch barely moves: V is a few steps of 0.1 mm/s
    np.testing.assert_allclose(two_group_line_times(job, cell), dt, rtol=0.01)


def test_a_line_that_cannot_be_timed_is_named_by_job_and_line(cell):
    """A slow torch over a still station: only V (0.1 mm/s steps) can time the lines, some cannot be within
    1 %; the warning names the worst by its job and file line."""
    q = weld_joint_curve(cell, np.linspace(0, 1, 9))
    q[:, 12:] = cell.home[12:]
    trajectory = timed(cell, JointPath("weld", 4, relative_arclength(cell, q), q, ("R1", "S1")), 0.00125)
    with pytest.warns(SpeedRoundingWarning) as caught:
        (job,) = trajectory_jobs("SLOW", [trajectory], cell, SETTINGS, arc_condition=210)
    error = two_group_line_times(job, cell) / planned_line_times(job, cell, trajectory) - 1
    off = np.flatnonzero(np.abs(error) > 0.01)
    assert len(off) > 0
    worst = int(np.argmax(np.abs(error)))
    lines = job.text().split("\r\n")
    line = next(n for n, text in enumerate(lines, start=1) if text.startswith(f"MOVL C{worst + 1:05d} "))
    message = str(caught[0].message)
    assert f"{len(off)} segment(s)" in message
    assert f"job SLOW line {line}: {error[worst]:+.1%} (layer 4 weld, sample {worst + 1})" in message
    listed = [int(n) for n in re.findall(r"job SLOW line (\d+):", message)]
    motion_line = {n: k for k, n in enumerate(
        [n for n, text in enumerate(lines, start=1) if MOTION.match(text)][1:])}  # file line -> line after positioning
    assert listed and all(motion_line[n] in off for n in listed)
    # what can be timed is: the other lines within 1 %, each V within one step of the exact speed
    assert np.all(np.abs(np.delete(error, off)) <= 0.01)


def test_the_time_model_of_read_back_jobs_agrees_with_the_independent_one(cell):
    from waamopt.export.timing import job_line_times

    trajectory = timed(cell, turning_under_a_still_torch(cell), 0.006)
    (job,) = trajectory_jobs("TURN", [trajectory], cell, SETTINGS, arc_condition=210)
    read = read_job_bytes(job.data(), cell)
    times = job_line_times(read, cell)
    assert np.isnan(times[0])
    np.testing.assert_allclose(times[1:], two_group_line_times(job, cell), rtol=1e-9)


def read_job_bytes(data: bytes, cell):
    read, issues = parse_job(data, cell)
    assert issues == []
    return read.job


# ----- cell-side I/O -----

def with_io(cell, **io):
    from waamopt.cell import JobIO

    return dataclasses.replace(cell, job_io=JobIO(**io))


@pytest.fixture(scope="module")
def io_jobs(plan):
    io = dict(section_comments=True, interpass_timer_s=30.0, interpass_input=5, scanner_output=12)
    io_plan = dataclasses.replace(plan, cell=with_io(plan.cell, **io))
    return {job.name: job for job in writer_module.plan_jobs(io_plan, SETTINGS)}


def body(job):
    return [i if isinstance(i, str) else i.text() for i in job.instructions]


def test_defaults_write_no_io_lines(plan):
    for job in writer_module.plan_jobs(plan, SETTINGS):
        assert not any(line.startswith(("'", "TIMER", "WAIT", "DOUT")) for line in body(job))


def test_io_settings_change_no_motion(plan, io_jobs):
    for job in writer_module.plan_jobs(plan, SETTINGS):
        assert io_jobs[job.name].motions == job.motions and io_jobs[job.name].positions == job.positions
        assert validate(io_jobs[job.name].data(), plan.cell) == []


def test_a_comment_line_opens_each_section(plan, io_jobs):
    weld = io_jobs["WALL_ER4043_L000_WELD"]
    lines = body(weld)
    comments = [line for line in lines if line.startswith("'")]
    assert [c.split()[:2] for c in comments] == [["'L0", kind] for kind in ("MOVE", "APPROACH", "WELD", "RETRACT", "MOVE")]
    assert all(len(c) <= 31 for c in comments)
    k = lines.index(comments[2])
    assert lines[k + 1] == "ARCON ASF#(210)" and lines[k + 2].startswith("MOVL")  # the weld's comment, then its arc
    # the weld's commanded speed relative to the part, as planned: min-max of its segments
    step = next(s for s in plan.steps if s.layer == 0 and s.kind == "weld")
    speed = np.diff(step.path.s) / np.diff(times_at(step.trajectory, step.path.s)) * 1e3
    low, high = re.fullmatch(r"'L0 WELD (\d+\.\d)(?:-(\d+\.\d))? MM/S", comments[2]).groups()
    high = high or low
    assert float(low) == pytest.approx(speed.min(), abs=0.05 + 0.01 * speed.min())
    assert float(high) == pytest.approx(speed.max(), abs=0.05 + 0.01 * speed.max())
    move = re.fullmatch(r"'L0 MOVE VJ=(\d+\.\d\d)", comments[0]).group(1)
    assert float(move) == max(m.vj for m in weld.motions[1:2] for m in m.moves)  # the move's one line
    assert body(io_jobs["WALL_ER4043_L001_SCAN"])[1].startswith("'L1 MOVE VJ=")


def test_interpass_wait_stands_between_layers_in_the_parent(io_jobs):
    main_lines = body(io_jobs["WALL_ER4043_MAIN"])
    assert main_lines == ["'LAYER 0", "CALL JOB:WALL_ER4043_L000_WELD", "CALL JOB:WALL_ER4043_L000_SCAN",
                          "'LAYER 1", "TIMER T=30.00", "WAIT IN#(5)=ON", "CALL JOB:WALL_ER4043_L001_WELD",
                          "CALL JOB:WALL_ER4043_L001_SCAN"]


def test_scanner_output_switches_at_scan_start_and_stop(plan, io_jobs):
    scan = io_jobs["WALL_ER4043_L000_SCAN"]
    lines = body(scan)
    on, off = lines.index("DOUT OT#(12) ON"), lines.index("DOUT OT#(12) OFF")
    assert lines.count("DOUT OT#(12) ON") == lines.count("DOUT OT#(12) OFF") == 1
    assert lines[on - 1] == "'L0 SCAN " + lines[on - 1].split(" ", 2)[2] and lines[on + 1].startswith("MOVL")
    step = next(s for s in plan.steps if s.layer == 0 and s.kind == "scan")
    motions_before = lambda k: len([i for i in scan.instructions[:k] if not isinstance(i, str)])
    r2 = job_angles(scan, plan.cell)["R2"]
    ratios = pulse_ratios(plan.cell, "R2")
    at_start, at_end = r2[motions_before(on) - 1], r2[motions_before(off) - 1]
    assert np.all(np.abs(np.degrees(at_start - step.path.q[0, 6:12])) * ratios <= 0.5 + 1e-6)
    assert np.all(np.abs(np.degrees(at_end - step.path.q[-1, 6:12])) * ratios <= 0.5 + 1e-6)
    assert all("DOUT" not in line for line in body(io_jobs["WALL_ER4043_L000_WELD"]))  # step-wise welds: no scan


def test_the_scanner_rides_along_the_helix_with_its_output_on(cell):
    trajectory = timed(cell, three_unit_path(cell), 0.006)
    (job,) = trajectory_jobs("HELIX", [trajectory], with_io(cell, scanner_output=3, section_comments=True), SETTINGS,
                             arc_condition=210)
    lines = body(job)
    assert lines[1:4] == [lines[1], "ARCON ASF#(210)", "DOUT OT#(3) ON"] and lines[1].startswith("'L3 WELD ")
    assert lines[-2:] == ["DOUT OT#(3) OFF", "ARCOF"]
    assert validate(job.data(), cell) == []


def test_a_split_scan_turns_the_scanner_off_and_on_at_the_cut(plan):
    settings = dataclasses.replace(SETTINGS, max_points=10)
    jobs = writer_module.plan_jobs(dataclasses.replace(plan, cell=with_io(plan.cell, scanner_output=7)), settings)
    for job in jobs:
        lines = body(job)
        assert lines.count("DOUT OT#(7) ON") == lines.count("DOUT OT#(7) OFF")  # no job leaves it on
        assert validate(job.data(), plan.cell) == []
    assert sum(body(j).count("DOUT OT#(7) ON") for j in jobs if "_L000_SCAN" in j.name) > 1


@pytest.mark.parametrize("line", ["TIMER T=0.00", "TIMER T=655.35", "TIMER T=12.50", "DOUT OT#(12) ON",
                                  "DOUT OT#(1) OFF", "WAIT IN#(5)=ON", "WAIT IN#(5)=OFF", "'L12 APPROACH 1.0-9.9 MM/S",
                                  "DOUT OT#(4096) ON", "WAIT IN#(4096)=ON"])
def test_the_validator_accepts_the_io_lines(good, cell, line):
    data = good.replace(b"\r\nARCOF\r\n", f"\r\nARCOF\r\n{line}\r\n".encode())
    assert issues_of(data, cell) == []


@pytest.mark.parametrize("line, message", [
    ("TIMER T=655.36", "malformed TIMER 'TIMER T=655.36': expected TIMER T=<s> with 0-655.35 s and two decimals"),
    ("TIMER T=5", "malformed TIMER"), ("TIMER T=-1.00", "malformed TIMER"), ("TIMER T=1.234", "malformed TIMER"),
    ("TIMER", "malformed TIMER"),
    ("DOUT OT#(0) ON", "malformed DOUT 'DOUT OT#(0) ON': expected DOUT OT#(<n>) ON or OFF with n a positive integer"),
    ("DOUT OT#(3) MAYBE", "malformed DOUT"), ("DOUT OT#(-3) ON", "malformed DOUT"), ("DOUT OT#(03) ON", "malformed DOUT"),
    ("WAIT IN#(x)=ON", "malformed WAIT"), ("WAIT IN#(2)", "malformed WAIT"), ("WAIT IN#(0)=ON", "malformed WAIT"),
    ("DOUT OT#(4097) ON", "malformed DOUT"), ("WAIT IN#(100000000)=ON", "malformed WAIT"),  # (the DX200 has 4096)
    ("DOUTS OT#(1) ON", "unknown or malformed instruction 'DOUTS OT#(1) ON'"),
    ("PULSE OT#(1) T=0.50", "unknown or malformed instruction"),
    ("'" + "X" * 33, "comment longer than 32 characters"),
])
def test_the_validator_rejects_malformed_io_lines(good, cell, line, message):
    data = good.replace(b"\r\nARCOF\r\n", f"\r\nARCOF\r\n{line}\r\n".encode())
    assert [(n, m) for n, m in issues_of(data, cell) if m.startswith(message)] == [(line_of(data, line), issues_of(data, cell)[0][1])]


def cell_file_with(tmp_path, export) -> Path:
    import yaml
    from waamopt.resources import data_path

    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump({"extends": str(data_path("cell", "rpi_testbed.yaml")), "export": export}))
    return path


def test_the_cell_file_sets_the_io(tmp_path):
    from waamopt.cell import JobIO, load_cell

    cell = load_cell(cell_file_with(tmp_path, {"section_comments": True, "interpass": {"timer_s": 45.5},
                                               "scanner_output": 12}))
    assert cell.job_io == JobIO(section_comments=True, interpass_timer_s=45.5, interpass_input=None, scanner_output=12)
    assert load_cell().job_io == JobIO()  # the bundled cell writes none of them


@pytest.mark.parametrize("export, key, problem", [
    ({"interpass": {"timer_s": 700}}, "export.interpass.timer_s", "less than or equal to 655.35"),
    ({"interpass": {"timer_s": 1.234}}, "export.interpass.timer_s", "more than two decimals"),
    ({"interpass": {"timer_s": -1}}, "export.interpass.timer_s", "greater than or equal to 0"),
    ({"interpass": {}}, "export.interpass", "give timer_s .* or wait_input"),
    ({"interpass": {"wait_input": 0}}, "export.interpass.wait_input", "greater than or equal to 1"),
    ({"scanner_output": 2.5}, "export.scanner_output", "valid integer"),
    ({"scanner_output": True}, "export.scanner_output", "valid integer"),
    ({"section_comments": "yes"}, "export.section_comments", "valid boolean"),
    ({"scaner_output": 3}, "export.scaner_output", r"unknown key 'scaner_output' \(did you mean 'scanner_output'\?\)"),
    # issue 25: what a DX200 takes (a boolean is not a number; signals 1-4096)
    ({"interpass": {"timer_s": True}}, "export.interpass.timer_s", "valid number"),
    ({"interpass": {"timer_s": "60"}}, "export.interpass.timer_s", "valid number"),
    ({"interpass": {"wait_input": 4097}}, "export.interpass.wait_input", "less than or equal to 4096"),
    ({"interpass": {"wait_input": True}}, "export.interpass.wait_input", "valid integer"),
    ({"scanner_output": 100000000}, "export.scanner_output", "less than or equal to 4096"),
])
def test_a_bad_io_setting_is_refused_naming_the_key(tmp_path, export, key, problem):
    from waamopt.cell import load_cell
    from waamopt.errors import CellFileError

    path = cell_file_with(tmp_path, export)
    with pytest.raises(CellFileError) as info:
        load_cell(path)
    assert info.value.path == str(path) and info.value.key == key and re.search(problem, info.value.problem)
