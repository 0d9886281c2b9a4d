"""The closed loop on the simulated process: strategies, storage and resume, bad scans, replay,
identification in the loop, continuous mode, and the simulate / update commands."""

import dataclasses
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from planning import fast_problem

from waamopt.cli import main
from waamopt.errors import InvalidInput, ScanError
from waamopt.loop import LoopSettings, StopRun, simulate
from waamopt.loop.identification import identify_in_loop
from waamopt.pipeline import plan_part
from waamopt.problem import load_problem
from waamopt.scanning import Scan, read_scan

FAST = LoopSettings(save_scans=False)


@pytest.fixture(scope="session")
def full(tmp_path_factory):
    """The bundled wall planned whole (22 layers: what the identification print needs)."""
    problem = load_problem(fast_problem(tmp_path_factory.mktemp("wall22"), max_layers=22))
    return problem, plan_part(problem)


@pytest.fixture(scope="session")
def short(full):
    """The same plan cut to its first 6 layers (2 base + 4): the loop tests' plan."""
    problem, plan = full
    return problem, dataclasses.replace(plan, steps=tuple(s for s in plan.steps if s.layer < 6))


@pytest.fixture(scope="session")
def runs(short):
    problem, plan = short
    return {name: simulate(problem, name, plan=plan, settings=FAST)
            for name in ("open_loop", "inversion", "qp", "edge_learning")}


def test_closed_loop_strategies_flatten_the_wall(runs):
    base = runs["open_loop"].summary()
    assert base["layers"] == 6 and 0.4 < base["height_std_mm"] < 1.0  # the calibrated plant's edges
    for name in ("inversion", "qp", "edge_learning"):
        s = runs[name].summary()
        assert s["height_std_mm"] < 0.75 * base["height_std_mm"], name
        assert s["rmse_mm"] < 0.75 * base["rmse_mm"], name
        for profile in runs[name].commands:  # within the caps, finite
            assert np.all(np.isfinite(profile.speeds))
            assert profile.speeds.min() >= 3.338e-3 * (1 - 1e-6) and profile.speeds.max() <= 10.015e-3 * (1 + 1e-6)
    # base layers at nominal, open loop always nominal, closed loop changes the speeds
    assert all(np.allclose(p.speeds, 5.00715e-3, rtol=1e-4) for p in runs["open_loop"].commands)
    assert all(np.allclose(p.speeds, runs["qp"].commands[0].speeds[0]) for p in runs["qp"].commands[:2])
    assert np.ptp(runs["qp"].commands[-1].speeds) > 1e-3
    # the learned feed-forward keeps the part nearer its planned height than the plain QP
    assert abs(runs["edge_learning"].figures.final_mean) < abs(runs["qp"].figures.final_mean)


def test_summary_has_the_contract_keys(runs):
    s = runs["qp"].summary()
    for key in ("height_std_mm", "height_std_no_edges_mm", "rmse_mm", "cad_mean_mm", "cad_max_mm", "layers", "time_s"):
        assert key in s and s[key] is not None and math.isfinite(s[key])


def test_resume_after_a_kill_equals_the_uninterrupted_run(short, tmp_path):
    problem, plan = short
    whole = simulate(problem, "edge_learning", plan=plan, out=tmp_path / "whole")

    def kill(done, total):
        if done == 3:
            raise StopRun()

    with pytest.raises(StopRun):
        simulate(problem, "edge_learning", plan=plan, out=tmp_path / "cut", progress=kill)
    stored = sorted(p.name for p in (tmp_path / "cut" / "layers").iterdir())
    assert stored == ["L000", "L001", "L002"]
    with pytest.raises(InvalidInput, match="--resume"):
        simulate(problem, "edge_learning", plan=plan, out=tmp_path / "cut")
    with pytest.raises(InvalidInput, match="strategy"):
        simulate(problem, "qp", plan=plan, out=tmp_path / "cut", resume=True)
    resumed = simulate(problem, "edge_learning", plan=plan, out=tmp_path / "cut", resume=True)
    for a, b in zip(whole.commands, resumed.commands):
        np.testing.assert_array_equal(a.speeds, b.speeds)
    for a, b in zip(whole.metrics, resumed.metrics):
        assert a == b
    layer = tmp_path / "cut" / "layers" / "L005"
    for name in ("command.csv", "update.json", "weld_trajectory.csv", "scan.npz", "height_profile.csv", "state.json"):
        assert (layer / name).is_file(), name
    assert read_scan(layer / "scan.npz").layer == 5
    run = json.loads((tmp_path / "cut" / "run.json").read_text())
    assert run["strategy"] == "edge_learning" and run["scenario"]["name"] == "aluminium"


def _empty(scan):
    return Scan(scan.layer, np.zeros(0), np.zeros(1, dtype=np.int64), np.zeros(0), np.zeros(0), scan.joint_logs,
                cell=scan.cell, latency=scan.latency)


def _no_return(scan):
    return dataclasses.replace(scan, x=np.full_like(scan.x, np.nan), z=np.full_like(scan.z, np.nan))


def _out_of_window(scan):
    return dataclasses.replace(scan, z=np.full_like(scan.z, 0.2))


def _short_logs(scan):
    logs = tuple(dataclasses.replace(log, t=log.t[: len(log.t) // 2], q=log.q[: len(log.t) // 2]) for log in scan.joint_logs)
    return dataclasses.replace(scan, joint_logs=logs)


def _wrong_layer(scan):
    return dataclasses.replace(scan, layer=scan.layer - 1)


@pytest.mark.parametrize("fault", [_empty, _no_return, _out_of_window, _short_logs, _wrong_layer])
def test_each_bad_scan_is_refused_by_the_scan_chain(short, fault):
    from waamopt.scanning import height_profile
    from waamopt.sim import SimulatedPlant, SimulatedScanner, problem_scenario
    from waamopt.process import deposition_model

    problem, plan = short
    scenario = problem_scenario(problem)
    plant = SimulatedPlant.from_scenario(scenario, deposition_model("ER4043", 100), plan.part.bead_width)
    weld, scan_step = (next(s for s in plan.steps if s.kind == k and s.layer == 0) for k in ("weld", "scan"))
    plant.deposit(plan.layers[0], weld.trajectory)
    scan = SimulatedScanner(plan.cell, scenario.scanner.model_copy(update={"points_per_profile": 60}), 0).scan(
        scan_step.trajectory, plant.surface, 0)
    with pytest.raises(ScanError):
        height_profile(fault(scan), plan.cell, plan.layers[0])


def test_bad_scans_are_rescanned_or_leave_nominal_speeds_never_nan(short):
    problem, plan = short
    faults = {(2, 0): _no_return, (3, 0): _wrong_layer, (3, 1): _out_of_window, (4, 0): _short_logs, (4, 1): _empty}

    def inject(scan, layer, attempt):
        return faults.get((layer, attempt), lambda s: s)(scan)

    result = simulate(problem, "qp", plan=plan, settings=FAST, faults=inject)
    notes = " ".join(result.notes)
    assert "layer 2: scan attempt 1 refused" in notes and "rescanning" in notes
    assert "layer 3: scan attempt 2 refused" in notes and "keeps nominal speeds" in notes
    # layer 2 was rescanned: layer 3 is closed loop; layers 3 and 4 were never measured: 4 and 5 nominal
    speeds = [p.speeds for p in result.commands]
    assert np.ptp(speeds[3]) > 1e-4
    assert np.allclose(speeds[4], plan.nominal_speed) and np.allclose(speeds[5], plan.nominal_speed)
    for m in result.metrics:
        assert all(math.isfinite(v) for v in (m.std, m.std_core, m.rmse, m.mean))
    assert all(np.all(np.isfinite(s)) for s in speeds)


def test_replay_welds_the_recorded_speeds_blind(short, tmp_path):
    problem, plan = short
    recorded = simulate(problem, "edge_learning", plan=plan, out=tmp_path / "rec", settings=FAST)
    replay = simulate(problem, "replay", seed=1, plan=plan, out=tmp_path / "rep", replay_from=tmp_path / "rec")
    for a, b in zip(recorded.commands, replay.commands):
        np.testing.assert_array_equal(a.speeds, b.speeds)
        np.testing.assert_array_equal(a.breaks, b.breaks)
    assert not list((tmp_path / "rep").rglob("*.npz"))  # no scanning
    open_loop = simulate(problem, "open_loop", seed=1, plan=plan, settings=FAST)
    assert replay.figures.std < open_loop.figures.std  # a new part (seed 1) keeps the edge corrections
    with pytest.raises(InvalidInput, match="replay"):
        simulate(problem, "replay", plan=plan)


def test_identification_print_recovers_the_plants_true_coefficients(full):
    problem, plan = full
    result = identify_in_loop(problem, plan)
    assert result.schedule.n_layers == 22 and np.isnan(result.heights_mm[:2]).all()
    assert result.heights_mm[-1] > 3 * result.heights_mm[2]  # 2 mm/s layers are much taller than 20 mm/s ones
    off_a, off_b = result.sigmas_off()
    assert off_a < 3 and off_b < 3
    assert result.model.standard_errors[0] < 0.05 and result.model.rmse_mm < 0.2  # an informative fit


def test_continuous_mode_closes_the_loop_along_the_helix(tmp_path):
    from waamopt.part import load_part, place
    from waamopt.part_meshes import tube_mesh
    from waamopt.pipeline import speed_settings
    from waamopt.resources import data_path
    from waamopt.sim import TorchMotion
    from waamopt.slicing import slice_part
    d = tmp_path
    mesh = tube_mesh(height=0.0018 * 7)
    mesh.apply_scale(1e3)
    mesh.export(d / "tube.stl")
    spec = yaml.safe_load(data_path("parts", "cylinder.yaml").read_text())
    spec.update(name="short_tube", mesh="tube.stl")
    (d / "tube.yaml").write_text(yaml.safe_dump(spec))
    problem_spec = yaml.safe_load(data_path("problems", "cylinder_er4043.yaml").read_text())
    problem_spec.update(part=str(d / "tube.yaml"), cell=str(data_path("cell", "rpi_testbed_multiturn.yaml")))
    (d / "problem.yaml").write_text(yaml.safe_dump(problem_spec))
    problem = load_problem(d / "problem.yaml")
    part = place(load_part(problem.part_path), yaw_deg=0.0, offset_mm=(0, 0), plate_radius=0.15)
    nominal, caps, thickness = speed_settings(problem, part)
    layers = slice_part(part, thickness)
    # a plan-like value: the continuous runner reads the layers, the base welds' motions and the caps
    steps = [SimpleNamespace(kind="weld", layer=layer.index,
                             trajectory=None if layer.helical else TorchMotion.constant_speed(layer.length, nominal))
             for layer in layers]
    plan = SimpleNamespace(layers=layers, steps=steps, part=part, nominal_speed=nominal, speed_range=caps, problem=problem)
    results = {name: simulate(problem, name, plan=plan) for name in ("open_loop", "inversion", "edge_learning")}
    base = results["open_loop"].summary()
    assert base["mode"] == "continuous" and base["layers"] == 2 + 5
    for name in ("inversion", "edge_learning"):
        s = results[name].summary()
        assert s["height_std_no_edges_mm"] < 0.8 * base["height_std_no_edges_mm"], name
        v = results[name].commands[0].speeds
        assert np.all(np.isfinite(v)) and v.min() >= caps[0] * (1 - 1e-9) and v.max() <= caps[1] * (1 + 1e-9)
        assert abs(s["speed_updates"] - layers[-1].length / 0.8e-3) < 2


def test_simulate_command_writes_summary_and_plots(tmp_path, capsys):
    problem = fast_problem(tmp_path, max_layers=3)  # 2 base layers + 1: the form, not the figures
    out = tmp_path / "sim"
    assert main(["simulate", str(problem), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["strategies"]) == {"open_loop", "inversion", "qp", "edge_learning"}
    for entry in summary["strategies"].values():
        for key in ("height_std_mm", "height_std_no_edges_mm", "rmse_mm"):
            assert isinstance(entry[key], float) and entry[key] > 0
    for name in ("heights.png", "layer_std.png", "speeds.png"):
        assert (out / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "qp" / "layers" / "L002" / "state.json").is_file()
    assert main(["simulate", str(problem), "--out", str(out), "--quiet"]) == 2  # not empty, no --resume
    # resumed: qp is complete (nothing re-run), replay runs from it
    assert main(["simulate", str(problem), "--out", str(out), "--quiet", "--resume", "--strategy", "qp",
                 "--strategy", "replay"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["strategies"]) == {"qp", "replay"}


def test_update_command_on_a_plan_folder(short, tmp_path, capsys):
    from waamopt.output import write_plan

    problem, plan = short
    folder = write_plan(plan, tmp_path / "plan", jobs=False, plots=False, view=False)
    run = simulate(problem, "qp", plan=plan, out=tmp_path / "run")
    scan = tmp_path / "run" / "layers" / "L002" / "scan.npz"
    assert main(["update", str(scan), "--plan", str(folder)]) == 0
    target = folder / "updates" / "L003"
    update = json.loads((target / "update.json").read_text())
    assert update["layer"] == 3 and update["scanned_layer"] == 2
    # the runtime step computes what the loop commanded for layer 3 (same scan, same law; bins of the CSV path)
    np.testing.assert_allclose(np.array(update["speeds_mm_s"]) * 1e-3, run.commands[3].speeds, rtol=0.02)
    rows = (target / "weld_trajectory.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,s_mm,speed_mm_s") and len(rows) > 100
    assert json.loads((folder / "updates" / "state.json").read_text())["layer"] == 2
    last = tmp_path / "run" / "layers" / "L005" / "scan.npz"
    assert main(["update", str(last), "--plan", str(folder)]) == 2  # the last planned layer: nothing to update
