"""The closed loop on the simulated process: strategies, storage and resume, bad scans, replay,
identification in the loop, continuous mode, and the simulate / update commands."""

import dataclasses
import json
import math

import numpy as np
import pytest
import scan_faults
from planning import fast_problem

from waamopt.cli import main
from waamopt.errors import InvalidInput, ScanError
from waamopt.loop import LoopSettings, StopRun, simulate
from waamopt.loop.identification import identify_in_loop
from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.process import identification_schedule
from waamopt.scanning import read_scan

FAST = LoopSettings(save_scans=False)


@pytest.fixture(scope="session")
def short(tmp_path_factory):
    """The bundled wall planned for its first 6 layers (2 base + 4): the loop tests' plan (one planning),
    its scanner at 150 points a profile (400 in the scenario) to keep the tests quick."""
    problem = load_problem(fast_problem(tmp_path_factory.mktemp("wall6"), max_layers=6,
                                        simulation__scanner={"points_per_profile": 150}))
    return problem, plan_part(problem)


@pytest.fixture(scope="session")
def runs(short, tmp_path_factory):
    """Every scanning strategy on the short plan; qp stored with its scans, edge_learning stored without
    (the resume, replay and update tests read these folders instead of running again)."""
    problem, plan = short
    folder = tmp_path_factory.mktemp("runs")
    stored = {"qp": LoopSettings(), "edge_learning": FAST}
    return {name: simulate(problem, name, plan=plan, out=folder / name if name in stored else None,
                           settings=stored.get(name, FAST))
            for name in ("open_loop", "inversion", "qp", "edge_learning")}


@pytest.mark.slow
def test_closed_loop_strategies_flatten_the_wall(runs):
    base = runs["open_loop"].summary()
    assert base["layers"] == 6 and 0.4 < base["height_std_mm"] < 1.0  # the calibrated plant's edges
    for name in ("inversion", "qp", "edge_learning"):
        s = runs[name].summary()
        assert s["height_std_mm"] < 0.75 * base["height_std_mm"], name
        assert s["rmse_mm"] < 0.75 * base["rmse_mm"], name
        for profile in runs[name].commands:  # within the caps (to half a 0.1 mm/s step of the controller), finite
            assert np.all(np.isfinite(profile.speeds))
            assert profile.speeds.min() >= 3.338e-3 - 0.05e-3 and profile.speeds.max() <= 10.015e-3 + 0.05e-3
    # base layers at nominal, open loop always nominal, closed loop changes the speeds
    assert all(np.allclose(p.speeds, 5.00715e-3, rtol=1e-4) for p in runs["open_loop"].commands)
    assert all(np.allclose(p.speeds, runs["qp"].commands[0].speeds[0]) for p in runs["qp"].commands[:2])
    assert np.ptp(runs["qp"].commands[-1].speeds) > 1e-3
    # the learned feed-forward keeps the part nearer its planned height than the plain QP
    assert abs(runs["edge_learning"].figures.final_mean) < abs(runs["qp"].figures.final_mean)


def test_fan_layer_caps_follow_the_feed_forward_speed_along_the_layer():
    from waamopt.loop.strategies import feedforward_speeds, layer_caps, segments_of
    from waamopt.process import deposition_model
    from waamopt.slicing.layer import Layer
    from waamopt.speed import SpeedCaps

    model = deposition_model("ER4043", 100)
    x = np.linspace(0.0, 0.08, 81)
    fan = Layer(2, np.c_[x, 0 * x, 0.01 + 0 * x], np.tile([0.0, 0.0, 1.0], (81, 1)), np.linspace(2.85e-3, 1.69e-3, 81))
    segments = segments_of(0.08)
    nominal = float(model.speed_mm_s(2.34)) * 1e-3
    v_d = feedforward_speeds(model, fan, segments)
    assert v_d[0] < 3.7e-3 and v_d[-1] > 8.3e-3  # the thick end slow, the thin end fast
    lo, hi = layer_caps(model, fan, segments, SpeedCaps(nominal / 1.5, 2 * nominal, 0.05), nominal).bounds(segments.n)
    np.testing.assert_allclose(lo, v_d / 1.5, rtol=1e-9)  # the paper's blade caps, per segment
    np.testing.assert_allclose(hi, np.minimum(2 * v_d, 0.02), rtol=1e-9)
    # the thick end may deposit up to 3.6 mm (0.75 mm over its 2.85), where the nominal caps allowed 3.0 mm
    assert model.height_mm(lo[0] / 1e-3) > 3.6 > 3.05 > model.height_mm(nominal / 1.5 / 1e-3)


def test_learning_keeps_what_repeats_and_forgets_what_does_not():
    from waamopt.loop.strategies import make_strategy, segments_of
    from waamopt.process import deposition_model
    from waamopt.speed import SpeedCaps

    beta, gamma = 0.9, 0.4
    strategy = make_strategy("edge_learning", deposition_model("ER4043", 100), 5e-3, SpeedCaps(3.3e-3, 10e-3, 0.05),
                             LoopSettings(learning_rate=gamma, forgetting=beta))
    segments = segments_of(0.065)
    c = segments.centres
    dip = np.where(c > 0.065 - 7.5e-3, -1.5e-3, 0.0) + 0.1e-3  # an arc-off dip and a bias, every layer
    rng = np.random.default_rng(0)
    for _ in range(30):
        strategy.learn(segments, dip + rng.normal(0, 0.1e-3, segments.n))
    steady = beta * gamma / (1 - beta * (1 - gamma))  # the ends: F = beta (F + gamma (E - F)) at rest
    learned = strategy.learned(segments)
    assert abs(learned[-1] - (0.1e-3 + steady * -1.5e-3)) < 0.15e-3  # the repeatable dip, point by point
    assert abs(np.mean(learned[(c > 0.015) & (c < 0.05)]) - 0.1e-3) < 0.03e-3  # the interior: its mean (bias)
    assert np.ptp(learned[(c > 0.015) & (c < 0.05)]) < 1e-12  # ... not the noise
    with pytest.raises(InvalidInput, match="forgetting"):
        make_strategy("edge_learning", strategy.model, 5e-3, strategy.caps, LoopSettings(forgetting=0.0))
    for _ in range(20):  # the error stops: the learned one decays
        strategy.learn(segments, np.zeros(segments.n))
    assert np.abs(strategy.learned(segments)).max() < 0.02 * 1.5e-3


def test_summary_has_the_contract_keys(runs):
    s = runs["qp"].summary()
    for key in ("height_std_mm", "height_std_no_edges_mm", "rmse_mm", "cad_mean_mm", "cad_max_mm", "layers", "time_s"):
        assert key in s and s[key] is not None and math.isfinite(s[key])


def test_the_simulation_writes_each_layers_jobs_and_they_replay_clean(runs):
    """simulate walks the real path: every stored layer holds the jobs `waamopt update` would write for it
    (next_layer.py), valid, replayed clean, the weld at the commanded per-segment speeds."""
    from waamopt.export import read_job, validate_file

    run = runs["qp"]
    for k, profile in enumerate(run.commands):
        folder = run.out / "layers" / f"L{k:03d}"
        files = sorted((folder / "jobs").glob("*.JBI"))
        assert [f.name for f in files] == [f"WALL_ER4043_L{k:03d}_{n}.JBI" for n in ("MAIN", "SCAN", "WELD")]
        assert all(validate_file(f) == [] for f in files)
        assert json.loads((folder / "replay.json").read_text())["ok"], k
        job = read_job(folder / "jobs" / f"WALL_ER4043_L{k:03d}_WELD.JBI")
        arc, written = False, []
        for instruction in job.instructions:
            if isinstance(instruction, str):
                arc = {"ARCON": True, "ARCOF": False}.get(instruction.split(" ")[0], arc)
            elif arc:
                written.append(instruction.moves[0].v)
        if np.ptp(profile.speeds) > 0:  # closed loop: one line per speed at least, each at a commanded speed
            assert len(written) >= np.count_nonzero(np.diff(profile.speeds)) + 1
            assert set(np.round(written[1:-1], 1)) <= set(np.round(profile.speeds / 1e-3, 1))
    assert not run.unclean_jobs


def test_jobs_that_do_not_replay_clean_are_a_warning_of_the_simulation(short, tmp_path, monkeypatch):
    from waamopt.export import FollowTolerance, ReplaySettings
    from waamopt.loop import next_layer, run as run_module

    problem, plan = short

    def strictly(step, folder, cell, refuse=True):
        return next_layer.write_layer_jobs(step, folder, cell, replay=ReplaySettings(tolerance=FollowTolerance(path_mm=1e-6)), refuse=refuse)

    monkeypatch.setattr(run_module, "write_layer_jobs", strictly)
    result = simulate(problem, "qp", plan=plan, out=tmp_path / "run", settings=FAST)
    assert len(result.unclean_jobs) == 6 and "`waamopt update` would refuse them" in result.unclean_jobs[0]
    assert any("do not replay clean" in w for w in result.summary()["warnings"])
    stored = json.loads((tmp_path / "run" / "layers" / "L002" / "state.json").read_text())
    assert any("do not replay clean" in n for n in stored["notes"])  # (kept for a resumed run)


def test_resume_after_a_kill_equals_the_uninterrupted_run(short, runs, tmp_path):
    problem, plan = short
    whole = runs["edge_learning"]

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


@pytest.mark.parametrize("fault", scan_faults.ALL)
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
    faults = {(2, 0): scan_faults.no_return, (3, 0): scan_faults.wrong_layer, (3, 1): scan_faults.out_of_window,
              (4, 0): scan_faults.short_logs, (4, 1): scan_faults.empty}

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
    summary = result.summary()  # said loudly: five refused attempts, two layers welded without feedback
    assert summary["scans_refused"] == 5 and summary["layers_without_feedback"] == 2
    assert any(w.startswith("5 scan(s) refused") for w in summary["warnings"])
    assert any(w.startswith("2 layer(s) welded without feedback") for w in summary["warnings"])


def test_replay_welds_the_recorded_speeds_blind(short, runs, tmp_path):
    problem, plan = short
    recorded = runs["edge_learning"]
    replay = simulate(problem, "replay", seed=1, plan=plan, out=tmp_path / "rep", replay_from=recorded.out)
    for a, b in zip(recorded.commands, replay.commands):
        np.testing.assert_array_equal(a.speeds, b.speeds)
        np.testing.assert_array_equal(a.breaks, b.breaks)
    assert not list((tmp_path / "rep").rglob("*.npz"))  # no scanning
    open_loop = simulate(problem, "open_loop", seed=1, plan=plan, settings=FAST)
    assert replay.figures.std < open_loop.figures.std  # a new part (seed 1) keeps the edge corrections
    with pytest.raises(InvalidInput, match="replay"):
        simulate(problem, "replay", plan=plan)


def test_identification_print_recovers_the_plants_true_coefficients(short):
    # one layer per speed (2 base + 20 -> 2 mm/s: 12 layers); beyond the plan's 6 layers the print reuses the
    # last planned layer's motions (the plant has no torch-distance effect, the scanner's window covers it)
    problem, plan = short
    schedule = identification_schedule(base_layers=2, layers_per_speed=1, base_speed_mm_s=plan.nominal_speed / 1e-3)
    result = identify_in_loop(problem, plan, schedule=schedule)
    assert result.schedule.n_layers == 12 and np.isnan(result.heights_mm[:2]).all()
    assert result.heights_mm[-1] > 3 * result.heights_mm[2]  # 2 mm/s layers are much taller than 20 mm/s ones
    off_a, off_b = result.sigmas_off()
    assert off_a < 3 and off_b < 3
    assert result.model.standard_errors[0] < 0.05 and result.model.rmse_mm < 0.2  # an informative fit


@pytest.mark.slow
def test_simulate_command_writes_summary_and_plots(short, tmp_path, monkeypatch, capsys):
    # the command's form, not the figures: its planning is the short plan cut to 2 base layers + 1
    problem, plan = short
    three = dataclasses.replace(plan, steps=tuple(s for s in plan.steps if s.layer < 3))
    planned = []

    def plan_part(problem, progress=None):
        planned.append(problem.source)
        return three

    monkeypatch.setattr("waamopt.plan.plan_part", plan_part)
    problem = problem.source
    out = tmp_path / "sim"
    assert main(["simulate", str(problem), "--out", str(out), "--quiet"]) == 0
    assert planned == [problem]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["strategies"]) == {"open_loop", "adaptive_learning"}  # the baseline and the recommended law
    for entry in summary["strategies"].values():
        for key in ("height_std_mm", "height_std_no_edges_mm", "rmse_mm"):
            assert isinstance(entry[key], float) and entry[key] > 0
    for name in ("heights.png", "layer_std.png", "speeds.png"):
        assert (out / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "adaptive_learning" / "layers" / "L002" / "state.json").is_file()
    assert main(["simulate", str(problem), "--out", str(out), "--quiet"]) == 2  # not empty, no --resume
    # resumed: qp is complete (nothing re-run), replay runs from it
    capsys.readouterr()
    assert main(["simulate", str(problem), "--out", str(out), "--quiet", "--resume", "--strategy", "qp",
                 "--strategy", "replay", "--json"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["strategies"]) == {"qp", "replay"}
    assert json.loads(capsys.readouterr().out) == dict(summary, out=str(out))  # --json: the summary on stdout


def test_update_command_on_a_plan_folder(short, runs, tmp_path, capsys):
    from waamopt.output import write_plan

    problem, plan = short
    folder = write_plan(plan, tmp_path / "plan", jobs=False, plots=False, view=False)
    run = runs["qp"]
    scan = run.out / "layers" / "L002" / "scan.npz"
    assert main(["update", str(scan), "--plan", str(folder)]) == 0
    target = folder / "updates" / "L003"
    update = json.loads((target / "update.json").read_text())
    assert update["layer"] == 3 and update["scanned_layer"] == 2
    # the runtime step computes what the loop commanded for layer 3 (same scan, same law, same step: on the
    # controller's 0.1 mm/s steps; the update reads the plan's caps and nominal speed to 4 decimals, so a speed
    # halfway between two steps may go to the other)
    np.testing.assert_allclose(np.array(update["speeds_mm_s"]) * 1e-3, run.commands[3].speeds, rtol=0, atol=1.0001e-4)
    assert np.mean(np.isclose(np.array(update["speeds_mm_s"]) * 1e-3, run.commands[3].speeds)) > 0.9
    rows = (target / "weld_trajectory.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,s_mm,speed_mm_s") and len(rows) > 100
    assert json.loads((target / "state.json").read_text())["state"]["layer"] == 2
    capsys.readouterr()  # the same layer again, asked for, as JSON for a script
    assert main(["update", str(scan), "--plan", str(folder), "--json", "--redo"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["out"] == str(target) and printed["layer"] == 3 and printed["speeds_mm_s"] == update["speeds_mm_s"]
    assert printed["jobs"] and printed["replay"]["ok"] in (True, False)
    last = run.out / "layers" / "L005" / "scan.npz"
    assert main(["update", str(last), "--plan", str(folder)]) == 2  # the last planned layer: nothing to update
    # absolute tracking: the target is the planned top (0 from it), nothing carried; the relative one differs
    assert main(["update", str(scan), "--plan", str(folder), "--tracking", "absolute", "--redo"]) == 0
    absolute = json.loads((target / "update.json").read_text())
    assert absolute["target_height_mm"] == 0.0 and update["target_height_mm"] != 0.0
    assert absolute["speeds_mm_s"] != update["speeds_mm_s"]
    state = json.loads((target / "state.json").read_text())["state"]
    assert state["tracking"] == "absolute" and state["law"]["carry_m"] == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("name, passes", [("two_walls_er4043", 4), ("thick_wall_er4043", 4)])
def test_the_loop_runs_per_region_and_bead(name, passes, tmp_path):
    """Two walls on one plate, a block of two beads per layer: each pass lands on its own region's (bead's)
    layer below, the speed update runs per region, the part grows one layer height per level."""
    problem = load_problem(fast_problem(tmp_path, name, max_layers=passes))
    plan = plan_part(problem)
    assert len({layer.region for layer in plan.layers[:passes]}) == 2
    result = simulate(problem, "qp", plan=plan, settings=FAST)
    assert len(result.deposited) == passes
    for done in result.deposited:
        layer = done.layer
        below = [d for d in result.deposited if d.layer.region == layer.region and d.layer.level == layer.level - 1]
        middle = slice(len(done.s) // 4, 3 * len(done.s) // 4)
        crest = float(np.mean(done.top_points()[middle, 2]))
        if below:  # on its own track, about one layer height above it
            gain = crest - float(np.mean(below[0].top_points()[len(below[0].s) // 4: 3 * len(below[0].s) // 4, 2]))
            assert gain == pytest.approx(plan.part.layer_height, rel=0.15)
        else:
            assert crest == pytest.approx(plan.part.base_layer_height, rel=0.15)
    # each region's speeds come from its own scans: the second level's commands differ between regions
    second = [c for c, d in zip(result.commands, result.deposited) if d.layer.level == 1]
    assert len(second) == 2 and not np.array_equal(second[0].speeds, second[1].speeds)
    # stored per pass: killed after three passes (mid-level) and resumed, it equals the uninterrupted run
    def kill(done, total):
        if done == 3:
            raise StopRun()

    with pytest.raises(StopRun):
        simulate(problem, "qp", plan=plan, settings=FAST, out=tmp_path / "cut", progress=kill)
    resumed = simulate(problem, "qp", plan=plan, settings=FAST, out=tmp_path / "cut", resume=True)
    for a, b in zip(result.commands, resumed.commands):
        np.testing.assert_array_equal(a.speeds, b.speeds)


@pytest.mark.slow
def test_update_goes_to_the_next_pass_of_the_scanned_region(tmp_path):
    """On a plan of two walls, the scan of a pass updates the pass that welds the same wall one level up (not
    the next pass, which welds the other wall), with what the loop commanded for it."""
    from waamopt.output import write_plan

    problem = load_problem(fast_problem(tmp_path, "two_walls_er4043", max_layers=4))
    plan = plan_part(problem)
    folder = write_plan(plan, tmp_path / "plan", jobs=False, plots=False, view=False)
    run = simulate(problem, "qp", plan=plan, out=tmp_path / "run")
    first = plan.layers[0]
    above = next(layer.index for layer in plan.layers if layer.region == first.region and layer.level == 1)
    assert above != 1  # the pass right after welds the other wall
    assert main(["update", str(run.out / "layers" / "L000" / "scan.npz"), "--plan", str(folder)]) == 0
    update = json.loads((folder / "updates" / f"L{above:03d}" / "update.json").read_text())
    assert update["layer"] == above and update["scanned_layer"] == 0
    np.testing.assert_allclose(np.array(update["speeds_mm_s"]) * 1e-3, run.commands[above].speeds, rtol=0.02)
    entry = json.loads((folder / "updates" / f"L{above:03d}" / "state.json").read_text())
    assert entry["region"] == first.region and entry["state"]["layer"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("plant", [{"a_scale": 0.9, "b_offset": 0.1}, {"a_scale": 1.1, "b_offset": -0.1}],
                         ids=["deposits_more", "deposits_less"])
def test_absolute_tracking_keeps_a_biased_part_on_its_plan(tmp_path, plant):
    """A plant about 20 % off the model: the paper's relative target lets the part drift from its plan layer
    by layer; the absolute target keeps it within a fraction of a layer, and the run says how far it is."""
    problem = load_problem(fast_problem(tmp_path, max_layers=8, simulation__plant=plant,
                                        simulation__scanner={"points_per_profile": 150}))
    plan = plan_part(problem)
    runs = {tracking: simulate(problem, "qp", plan=plan, settings=dataclasses.replace(FAST, tracking=tracking))
            for tracking in ("relative", "absolute")}
    relative, absolute = (runs[t].summary() for t in ("relative", "absolute"))
    assert abs(relative["final_mean_deviation_mm"]) > 2.0  # ~0.5 mm a layer
    assert abs(absolute["final_mean_deviation_mm"]) < 0.7 and absolute["plan_error_rmse_mm"] < 0.5 * relative["plan_error_rmse_mm"]
    part = [m for m in runs["absolute"].metrics if not m.base]
    assert absolute["plan_error_rmse_mm"] == pytest.approx(1e3 * math.sqrt(np.mean([m.plan_rmse ** 2 for m in part])), abs=1e-4)
    assert absolute["plan_error_mean_mm"] == pytest.approx(1e3 * np.mean([m.mean for m in part]), abs=1e-4)
    with pytest.raises(InvalidInput, match="tracking 'sideways'"):
        simulate(problem, "qp", plan=plan, settings=dataclasses.replace(FAST, tracking="sideways"))


@pytest.mark.slow
def test_simulate_reports_a_drift_from_the_plan_and_strict_fails_on_it(tmp_path, capsys):
    problem = fast_problem(tmp_path, max_layers=7, simulation__plant={"a_scale": 0.9, "b_offset": 0.1},
                           simulation__scanner={"points_per_profile": 150})
    args = ["simulate", str(problem), "--strategy", "qp", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "relative"), "--strict"]) == 1
    err = capsys.readouterr().err
    assert "warning: qp:" in err and "mm from their planned top" in err
    summary = json.loads((tmp_path / "relative" / "summary.json").read_text())["strategies"]["qp"]
    assert summary["warnings"] and summary["final_mean_deviation_mm"] > 1.0
    assert main(args + ["--out", str(tmp_path / "lenient")]) == 0  # the same warnings, no --strict: exit 0
    assert main(args + ["--out", str(tmp_path / "absolute"), "--strict", "--tracking", "absolute"]) == 0
    summary = json.loads((tmp_path / "absolute" / "summary.json").read_text())["strategies"]["qp"]
    assert summary["warnings"] == [] and summary["scans_refused"] == 0 and abs(summary["final_mean_deviation_mm"]) < 1.0


@pytest.mark.slow
def test_the_scan_follows_a_part_that_grows_off_its_plan(tmp_path):
    """A plant laying ~40 % more than the model, welded open loop: the part ends ~8 mm above its plan, past
    the 6 mm a fixed window around the planned top allows; the window follows what was measured, so no scan
    is refused and the measured top is the true one."""
    problem = load_problem(fast_problem(tmp_path, max_layers=10, simulation__plant={"b_offset": 0.35},
                                        simulation__scanner={"points_per_profile": 150}))
    result = simulate(problem, "open_loop", plan=plan_part(problem), out=tmp_path / "run", settings=FAST)
    summary = result.summary()
    assert summary["final_mean_deviation_mm"] > 6.5 and summary["scans_refused"] == 0
    last = result.deposited[-1]  # the truth: its interior mean offset from the plan
    inside = (last.s > 7.5e-3) & (last.s < last.s[-1] - 7.5e-3)
    state = json.loads((tmp_path / "run" / "layers" / f"L{last.index:03d}" / "state.json").read_text())
    assert state["top_offset_m"] == pytest.approx(float(np.mean(last.deviation[inside])), abs=0.3e-3)


@pytest.mark.slow
def test_the_adaptive_law_learns_a_biased_plant_and_keeps_the_part_on_its_plan(tmp_path):
    """A plant laying ~20 % less than the model: the QP tracking the planned top on the library model runs
    on its lower cap; the adaptive law re-fits the model from every layer's measured deposition, moves its
    caps with it and ends on the plan, its estimate close to the plant's true deposition."""
    plant = {"a_scale": 1.1, "b_offset": -0.1}
    problem = load_problem(fast_problem(tmp_path, max_layers=10, simulation__plant=plant,
                                        simulation__scanner={"points_per_profile": 150}))
    plan = plan_part(problem)
    adaptive = simulate(problem, "adaptive", plan=plan, out=tmp_path / "adaptive", settings=FAST)
    fixed = simulate(problem, "qp", plan=plan, settings=dataclasses.replace(FAST, tracking="absolute")).summary()
    s = adaptive.summary()
    assert s["scans_refused"] == 0 and abs(s["final_mean_deviation_mm"]) < 0.5
    assert s["height_std_mm"] < fixed["height_std_mm"]
    estimate = s["model_estimate"]
    from waamopt.loop.result import loop_context

    _, model, truth = loop_context(problem, plan, 0)
    true_height = float(truth.true_height_mm(estimate["speed_mm_s"]))
    assert estimate["layers"] == 8 and estimate["height_mm"] == pytest.approx(true_height, rel=0.04)
    assert abs(model.height_mm(estimate["speed_mm_s"]) / true_height - 1) > 0.15  # the library model is off
    stored = json.loads((tmp_path / "adaptive" / "layers" / f"L{adaptive.metrics[-1].index:03d}" / "state.json").read_text())
    assert stored["strategy"]["model_estimate"]["layers"] == 8  # the estimate is stored with the run


def test_update_runs_any_closed_loop_law_and_keeps_its_state(short, runs, tmp_path):
    """`waamopt update --strategy adaptive`: the first update has no layer below to measure the deposition
    on; the second books the layer between the two scans into the model estimate, kept in state.json."""
    from waamopt.output import write_plan

    _, plan = short
    folder = write_plan(plan, tmp_path / "plan", jobs=False, plots=False, view=False)
    scans = runs["qp"].out / "layers"
    assert main(["update", str(scans / "L002" / "scan.npz"), "--plan", str(folder), "--strategy", "adaptive"]) == 0
    first = json.loads((folder / "updates" / "L003" / "update.json").read_text())
    assert first["strategy"] == "adaptive" and first["tracking"] == "absolute" and first["target_height_mm"] == 0.0
    assert "model_estimate" not in first or first["model_estimate"]["layers"] == 0
    assert main(["update", str(scans / "L003" / "scan.npz"), "--plan", str(folder), "--strategy", "adaptive"]) == 0
    second = json.loads((folder / "updates" / "L004" / "update.json").read_text())
    assert second["model_estimate"]["layers"] == 1 and second["expected_offset_mm"] is not None
    state = json.loads((folder / "updates" / "L004" / "state.json").read_text())["state"]
    assert state["strategy"] == "adaptive" and state["law"]["model_estimate"]["layers"] == 1
    assert state["command"]["layer"] == 4 and len(state["top_points_m"]) > 50
    from waamopt.loop.runtime import update_from_scan

    with pytest.raises(InvalidInput, match="not a closed-loop law"):
        update_from_scan(scans / "L002" / "scan.npz", folder, strategy="open_loop")


def test_the_cli_knows_the_laws_by_their_names():
    from waamopt import cli
    from waamopt.loop.strategies import CLOSED_LOOP, STEPWISE

    assert cli.STRATEGY_NAMES == STEPWISE and cli.CLOSED_LOOP_NAMES == CLOSED_LOOP


def test_update_refuses_a_scan_of_another_layer_and_a_degenerate_scan(short, runs, tmp_path):
    """A scan labelled two layers low lies within the 6 mm window around the planned top, but not where its
    layer's top is expected from the layer below; a stuck sensor reads one range. Neither writes a weld."""
    from waamopt.output import write_plan
    from waamopt.scanning import write_scan

    _, plan = short
    folder = write_plan(plan, tmp_path / "plan", jobs=False, plots=False, view=False)
    layers = runs["qp"].out / "layers"
    assert main(["update", str(layers / "L002" / "scan.npz"), "--plan", str(folder)]) == 0
    later = read_scan(layers / "L004" / "scan.npz")  # layer 4's top, labelled as layer 3
    write_scan(dataclasses.replace(later, layer=3), tmp_path / "mislabelled.npz")
    before = sorted(p.name for p in (folder / "updates").iterdir())
    assert main(["update", str(tmp_path / "mislabelled.npz"), "--plan", str(folder)]) == 1  # refused: a check failed
    write_scan(scan_faults.one_range(read_scan(layers / "L003" / "scan.npz")), tmp_path / "stuck.npz")
    assert main(["update", str(tmp_path / "stuck.npz"), "--plan", str(folder)]) == 2
    assert sorted(p.name for p in (folder / "updates").iterdir()) == before  # no L004 written
    assert main(["update", str(layers / "L003" / "scan.npz"), "--plan", str(folder)]) == 0  # the right scan passes


# ----- scans that cannot be trusted (issue 22) ---------------------------------------------------------


def _wall_pass(index=3, level=3):
    from waamopt.slicing.layer import Layer

    x = np.linspace(-0.0325, 0.0325, 66)
    z = (level + 1) * 2.34e-3
    return Layer(index, np.c_[x, 0 * x, z + 0 * x], np.tile([0.0, 0.0, 1.0], (66, 1)), np.full(66, 2.34e-3), level=level)


def _top(layer, offset, rough=0.1e-3, keep=None, seed=0):
    """Top points of `layer` `offset` m off its planned top (+ noise of STD `rough`), on the fraction `keep` of it."""
    s = np.linspace(0.0, layer.length, 400)
    if keep is not None:
        s = s[s <= keep * layer.length]
    x = layer.points[0, 0] + s
    e = offset + np.random.default_rng(seed).normal(0.0, rough, len(s)) if rough else np.full(len(s), offset)
    return np.c_[x, 0 * x, layer.points[0, 2] + e]


def test_a_scan_that_cannot_be_the_fresh_top_of_its_pass_is_refused():
    from waamopt.errors import ScanRefused
    from waamopt.loop.heights import check_measurement, segments_of

    layer = _wall_pass()
    segments = segments_of(layer.length)
    below = _top(layer, -2.34e-3, seed=1)  # the layer beneath as measured, one layer down
    check_measurement(layer, segments, _top(layer, 0.0), below, 0.0)  # a fresh bead where expected: accepted
    check_measurement(layer, segments, _top(layer, 0.6e-3), below, 0.2e-3)  # 20 % off the model: accepted
    cases = {"sees the plate": (_top(layer, -layer.points[0, 2]), None, 0.0),
             "sees a lower layer": (_top(layer, -2.2e-3), below, 0.0),
             "flat to": (_top(layer, 0.0, rough=0.0), below, 0.0),
             "does not cover its pass": (_top(layer, 0.0, keep=0.6), below, 0.0),
             "another pass": (_top(layer, 2.4e-3), below, 0.0)}
    for message, (after, before, expected) in cases.items():
        with pytest.raises(ScanRefused, match=message):
            check_measurement(layer, segments, after, before, expected)


def test_a_scan_of_the_plate_is_refused_loudly(short):
    """The issue's failure: the scan reads the plate under the bead (pass 1), or the top of the layer beneath
    (pass 3: the scan of pass 2 again). Each is refused, rescanned and refused again; the next pass of the
    region keeps the feed-forward speeds, and the run says so."""
    from waamopt.sim import PartSurface, SimulatedScanner, problem_scenario

    problem, plan = short
    scanner = SimulatedScanner(plan.cell, problem_scenario(problem).scanner, 0)
    plate = scanner.scan(plan.scan_of(1).trajectory, PartSurface(), 1)

    seen = {}

    def inject(scan, layer, attempt):
        seen.setdefault(layer, scan)
        if layer == 1:
            return plate
        if layer == 3:  # the scan of the pass beneath, labelled as this one's
            return dataclasses.replace(seen[2], layer=3)
        return scan

    result = simulate(problem, "adaptive_learning", plan=plan, settings=FAST, faults=inject)
    notes = " ".join(result.notes)
    assert "layer 1: scan attempt 2 refused" in notes and "sees the plate" in notes
    assert "layer 3: scan attempt 2 refused" in notes and "sees a lower layer" in notes
    summary = result.summary()
    assert summary["scans_refused"] == 4 and summary["layers_without_feedback"] == 2
    assert np.allclose(result.commands[4].speeds, plan.nominal_speed)  # the pass after: feed-forward
    assert any("refused" in w for w in summary["warnings"])


def test_passes_share_the_model_estimate_and_keep_their_own_carry_and_edges():
    """Physics: the deposition model is the wire's, at its feed (one estimate, shared); the carry, the learned
    edge error and the expected top belong to where a pass is welded (per pass). A pass of a multi-bead
    layer books its measured deposition x stepover into the shared single-bead estimate."""
    from waamopt.loop.adaptation import ModelEstimate
    from waamopt.loop.strategies import achieved_speeds, make_strategy
    from waamopt.process import deposition_model
    from waamopt.speed import SpeedCaps

    model = deposition_model("ER4043", 100)
    shared = ModelEstimate(model)
    caps = SpeedCaps(3.34e-3, 10e-3, 0.05)
    single = make_strategy("adaptive_learning", model, 5e-3, caps, estimate=shared, share=0.5)
    bead = make_strategy("adaptive_learning", model.overlapped(0.7), 8.9e-3, caps, estimate=shared, stepover=0.7,
                         share=0.5)
    assert single.estimate is bead.estimate is shared
    layer = _wall_pass()
    command = single.command(layer, layer.length, _top(_wall_pass(2, 2), 0.0))
    deposited = 1.2 * 2.34e-3  # the plant lays 20 % more than planned
    single.observe(layer, command, achieved_speeds(command, np.zeros(0)), _top(layer, -2.34e-3),
                   _top(layer, deposited - 2.34e-3, seed=2))
    assert shared.updates == 1 and shared.layers == 0.5  # one pass of a level of two
    # the other pass inverts the same (updated) estimate, for its stepover; its own state is untouched
    assert bead.model.b == pytest.approx(shared.model.b - math.log(0.7))
    assert shared.model.height_mm(5.0) > 1.02 * model.height_mm(5.0)
    assert bead.learned_layers == 0 and single.learned_layers == 1 and bead.carry == 0.0
    state = bead.state()
    assert state["model_estimate"] == shared.state() and "learned_start_m" in state


def test_a_law_whose_speeds_sit_on_a_cap_says_so():
    from waamopt.loop.strategies import CAP_LAYERS, make_strategy
    from waamopt.process import deposition_model
    from waamopt.speed import SpeedCaps

    law = make_strategy("qp", deposition_model("ER4043", 100), 5e-3, SpeedCaps(3.34e-3, 10e-3, 0.05),
                        LoopSettings(tracking="absolute"))
    notes = []
    for k in range(2, 2 + CAP_LAYERS + 1):  # the part 1.5 mm low every layer: more than the lower cap lays
        layer = _wall_pass(k, k)
        law.command(layer, layer.length, _top(_wall_pass(k - 1, k - 1), -1.5e-3))
        notes += law.take_notes()
    assert len(notes) == 1 and "lower speed cap" in notes[0] and f"layers 2, 3, 4" in notes[0]
    assert law.state()["capped"][0] == [2, "lower"]
    law.command(_wall_pass(9, 9), _wall_pass(9, 9).length, _top(_wall_pass(8, 8), 0.0))  # on its plan again
    assert law.take_notes() == [] and "capped" not in law.state()


def test_the_plots_show_what_the_loop_saw_beside_the_truth(short, runs):
    """Per layer the measured top beside the true one, every layer's speeds with the caps they were chosen
    within, the problem's name in every title."""
    from waamopt.loop.plots import heights_figure, layer_std_figure, plot_data, speeds_figure

    problem, plan = short
    data = plot_data({name: runs[name] for name in ("open_loop", "qp")})
    assert data["problem"] == problem.name
    for name, run in data["strategies"].items():
        assert len(run["layers"]) == len(run["commands"]) == 6
        for layer in run["layers"]:  # every layer scanned: the measured top beside the true one
            assert layer["measured"] is not None and layer["true"] is not None
            assert abs(layer["measured_mean_mm"] - layer["mean_mm"]) < 0.1
            s, e = layer["measured"]
            truth = np.interp(s, *layer["true"])
            assert np.median(np.abs(e - truth)) < 0.1  # mm: what the loop saw is the top
        for c in run["commands"]:  # each layer's speeds within the caps they were chosen within
            assert c["v_min_mm_s"] is not None
            half_step = 0.05 + 1e-9  # mm/s: commands are on the controller's 0.1 mm/s steps (next_layer)
            assert np.all(c["speeds_mm_s"] >= c["v_min_mm_s"] - half_step)
            assert np.all(c["speeds_mm_s"] <= c["v_max_mm_s"] + half_step)
    for figure in (heights_figure(data), layer_std_figure(data), speeds_figure(data)):
        titles = [ax.get_title() for ax in figure.axes]
        assert titles and all(problem.name in t for t in titles)
