"""Continuous mode end to end on a short tube (2 base layers + 3 helix turns): one weld along the helix, the
positioner turning the part under a still torch, the scanner half a turn ahead on the same motion; the closed
loop along it through the real scan chain (chunks of simulated profiles registered, cleaned and binned),
stored per turn and resumed bit for bit."""

import dataclasses
import json

import numpy as np
import pytest

import scan_faults
from planning import short_tube_problem
from waamopt.errors import InvalidInput
from waamopt.loop import StopRun, simulate
from waamopt.loop.continuous import simulate_continuous
from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.scanning import chunk_heights, read_scan
from waamopt.scanning.profile import PathFrame
from waamopt.scanning.stream import STREAM_SETTINGS
from waamopt.units import MM

pytestmark = pytest.mark.slow  # whole problems planned or simulated


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    # 2 base layers + 3 turns of 1.8 mm
    return plan_part(load_problem(short_tube_problem(tmp_path_factory.mktemp("tube"), 5)))


def helix_step(plan):
    helix = next(layer for layer in plan.layers if layer.helical)
    (step,) = [s for s in plan.steps if s.kind == "weld" and s.layer == helix.index]
    return helix, step


def test_one_weld_follows_the_whole_helix(plan):
    cell = plan.cell
    helix, step = helix_step(plan)
    q = step.path.q
    X_WS, X_WT = cell.pose(q, "S1.tcp"), cell.pose(q, "R1.torch")
    p_ST = np.einsum("nji,nj->ni", X_WS[:, :3, :3], X_WT[:, :3, 3] - X_WS[:, :3, 3])
    from waamopt.slicing.curves import closest_points

    assert np.linalg.norm(p_ST - closest_points(p_ST, np.asarray(helix.points)), axis=1).max() < 1e-4
    assert p_ST[-1, 2] - p_ST[0, 2] == pytest.approx(helix.points[-1, 2] - helix.points[0, 2], abs=1e-4)
    assert np.degrees(np.arccos(-X_WT[:, 2, 2])).max() <= 1.0 + 1e-3


def test_the_positioner_turns_the_part_under_a_still_torch(plan):
    _, step = helix_step(plan)
    q = step.path.q
    turns = (q[-1, 13] - q[0, 13]) / (2 * np.pi)
    assert abs(turns) == pytest.approx(3.0, abs=0.2)
    assert np.degrees(np.ptp(q[:, :6], axis=0)).max() < 10.0  # R1 barely moves


def test_the_torch_works_on_its_robots_side_and_the_scanner_on_its(plan):
    """Seen from above the rotate axis: the torch lies towards the weld robot's base, the point the scanner
    looks at (half a turn on) towards the scanning robot's, each within 60 deg of its own robot."""
    cell = plan.cell
    _, step = helix_step(plan)
    q = step.path.q[::10]
    centre = cell.pose(q, "S1.tcp")[:, :3, 3]
    heading = lambda v: np.degrees(np.arctan2(v[..., 1], v[..., 0]))  # noqa: E731
    for tool, robot in (("R1.torch", "R1"), ("R2.scanner", "R2")):
        base = cell.pose(q[0], cell.chain(f"{robot}.flange")[0].name)[:3, 3]
        off = heading(cell.pose(q, tool)[:, :3, 3] - centre) - heading(base - centre[0])
        assert np.abs((off + 180.0) % 360.0 - 180.0).max() < 60.0, robot


def test_the_scanner_looks_half_a_turn_ahead_at_standoff(plan):
    cell = plan.cell
    _, step = helix_step(plan)
    q = step.path.q
    X_WS = cell.pose(q, "S1.tcp")
    local = lambda frame: np.einsum("nji,nj->ni", X_WS[:, :3, :3], cell.pose(q, frame)[:, :3, 3] - X_WS[:, :3, 3])
    torch, scanner = local("R1.torch"), local("R2.scanner")
    angle = np.degrees(np.abs(np.angle(np.exp(1j * (np.arctan2(scanner[:, 1], scanner[:, 0]) - np.arctan2(torch[:, 1], torch[:, 0]))))))
    assert np.median(angle) == pytest.approx(180.0, abs=5.0)
    assert np.all(scanner[:, 2] - torch[:, 2] > 0.08)  # standoff above the deposited turn


def test_continuous_plan_is_collision_free_and_joined(plan):
    for a, b in zip(plan.steps, plan.steps[1:]):
        np.testing.assert_allclose(a.trajectory.q[-1], b.trajectory.q[0], atol=1e-7)
    assert not any(s.collision.collides for s in plan.steps)
    assert all(np.all(plan.cell.within_limits(s.trajectory.q)) for s in plan.steps)


# ----- the closed loop along the helix: the real scan chain, per-turn storage, resume -----------------------

BAD = {5: scan_faults.no_return, 9: scan_faults.out_of_window, 13: scan_faults.short_logs, 17: scan_faults.wrong_layer,
       21: scan_faults.empty}


def _faults(scan, layer, chunk):
    return BAD.get(chunk, lambda s: s)(scan)


@pytest.fixture(scope="module")
def problem(plan, tmp_path_factory):
    """The tube's problem with the scanner at 150 points a profile (400 in the scenario): test cost."""
    import yaml

    path = plan.problem.source
    data = yaml.safe_load(path.read_text())
    data["simulation"] = {"scenario": "aluminium", "scanner": {"points_per_profile": 150}}
    fast = path.parent / "problem_150.yaml"
    fast.write_text(yaml.safe_dump(data))
    return load_problem(fast)


@pytest.fixture(scope="module")
def stored(plan, problem, tmp_path_factory):
    """edge_learning along the helix through `simulate`, stored turn by turn with its scan chunks; five chunks
    made bad."""
    out = tmp_path_factory.mktemp("runs") / "whole"
    return simulate(problem, "edge_learning", 0, out, plan=plan, faults=_faults)  # faults reach continuous mode


def _samples(run_folder):
    """Every chunk's (bin positions, deviations) from a run's stored turns, by chunk."""
    out = {}
    for folder in sorted((run_folder / "turns").iterdir()):
        state = json.loads((folder / "state.json").read_text())["samples"]
        for c, s, e in zip(state["chunk"], state["s_m"], state["deviation_m"]):
            out[c] = (np.array(s), np.array([np.nan if v is None else v for v in e], dtype=float))
    return out


def _truth_under(result, s):
    """The plant's true top one turn below path positions s (m), along the helix's build direction at s,
    relative to the helix's target there (what the chain measures)."""
    truth = result.deposited[0]
    turn = result.extra["turn_length_mm"] * MM
    p, n = truth.frame.at(s)
    pb, nb = truth.frame.at(s - turn)
    return np.einsum("ij,ij->i", n, pb + truth.deviation_at(s - turn)[:, None] * nb - p)


def test_the_chunks_measure_the_simulated_truth_through_the_scan_chain(plan, stored):
    turn = stored.extra["turn_length_mm"] * MM
    samples = _samples(stored.out)
    s = np.concatenate([v[0] for v in samples.values()])
    e = np.concatenate([v[1] for v in samples.values()])
    ok = np.isfinite(e) & (s > turn + 2e-3)  # the turns above the first (which sees the base)
    assert ok.sum() > 0.8 * (s > turn + 2e-3).sum()
    d = e[ok] - _truth_under(stored, s[ok])
    spread = np.abs(d - np.median(d))
    assert abs(np.median(d)) < 0.05 * MM  # the crest's quantile lies a little below it
    assert np.percentile(spread, 95) < 0.03 * MM and spread.max() < 0.4 * MM  # (worst: the seam's 2 mm step)
    assert np.std(_truth_under(stored, s[ok])) > 0.2 * MM  # there was something to measure
    # a stored chunk is an ordinary scan file: processed again it gives the heights the loop used
    path = sorted((stored.out / "turns" / "T001" / "scans").glob("C*.npz"))[3]
    chunk = int(path.stem[1:])
    scan = read_scan(path)
    assert scan.layer == helix_step(plan)[0].index and {log.group for log in scan.joint_logs} == {"R2", "S1"}
    steps = np.diff(scan.t) / 0.01  # 100 Hz, a dropped profile now and then
    assert steps.min() > 1 - 1e-6 and np.allclose(steps, np.round(steps), atol=1e-6)
    positions, heights = samples[chunk]
    again = chunk_heights(scan, plan.cell, PathFrame(helix_step(plan)[0], 0.5e-3), positions)  # the loop's settings
    assert again.gap is None
    np.testing.assert_allclose(again.deviation, heights, atol=1e-9)


def test_spatter_does_not_leak_into_the_heights(plan, stored):
    path = sorted((stored.out / "turns" / "T001" / "scans").glob("C*.npz"))[5]
    scan, positions = read_scan(path), _samples(stored.out)[int(path.stem[1:])][0]
    curve = PathFrame(helix_step(plan)[0], 0.5e-3)
    clean = chunk_heights(scan, plan.cell, curve, positions)
    rng = np.random.default_rng(3)
    z = scan.z.copy()
    valid = np.flatnonzero(np.isfinite(z))
    hit = rng.choice(valid, len(valid) // 20, replace=False)  # 5 % of the returns read 1-15 mm too close
    z[hit] -= rng.uniform(1e-3, 15e-3, len(hit))
    for i in rng.choice(scan.n_profiles - 3, 15, replace=False):  # and 15 blobs over 3 profiles
        for k in range(i, i + 3):
            a = scan.offsets[k] + rng.integers(0, np.diff(scan.offsets)[k] - 12)
            z[a:a + 12] -= 4e-3
    spattered = dataclasses.replace(scan, z=z)
    dirty = chunk_heights(spattered, plan.cell, curve, positions)
    both = clean.valid & dirty.valid
    assert both.sum() >= 0.7 * clean.valid.sum()  # a bin under a blob may go (a gap), none may be wrong
    assert np.abs(dirty.deviation[both] - clean.deviation[both]).max() < 0.05 * MM
    # without the cleaning and the spike test, with the bin's maximum, the same spatter shows: the test can fail
    naive = chunk_heights(spattered, plan.cell, curve, positions,
                          settings=dataclasses.replace(STREAM_SETTINGS, cleaning=None, top="max", spike=None))
    assert np.nanmax(naive.deviation - clean.deviation) > 0.5 * MM


@pytest.mark.parametrize("fault", BAD.values(), ids=[f.__name__ for f in BAD.values()])
def test_a_bad_chunk_is_a_flagged_gap_not_nan(plan, stored, fault):
    path = sorted((stored.out / "turns" / "T001" / "scans").glob("C*.npz"))[0]
    scan, positions = read_scan(path), _samples(stored.out)[int(path.stem[1:])][0]
    helix = helix_step(plan)[0]
    samples = chunk_heights(fault(scan), plan.cell, PathFrame(helix, 0.5e-3), positions, helix.index)
    assert samples.gap and np.isnan(samples.deviation).all() and len(samples.s) == len(positions)


def test_the_loop_keeps_going_through_gaps_and_beats_open_loop(plan, problem, stored):
    assert stored.extra["scan_gaps"] == len(BAD)
    gaps = [n for n in stored.notes if "a gap" in n]
    assert len(gaps) == len(BAD) and all(f"chunk {c} " in " ".join(gaps) for c in BAD)
    v = stored.commands[0].speeds
    lo, hi = plan.speed_range
    assert np.all(np.isfinite(v)) and v.min() >= lo * (1 - 1e-9) and v.max() <= hi * (1 + 1e-9)
    helix = helix_step(plan)[0]
    assert abs(stored.extra["speed_updates"] - helix.length / 0.8e-3) < 2
    assert stored.extra["scan_chunks"] > 90 and stored.extra["learned_bias_mm"] != 0.0
    open_loop = simulate(problem, "open_loop", plan=plan).summary()
    closed = stored.summary()
    assert open_loop["mode"] == "continuous" and open_loop["layers"] == closed["layers"] == 2 + 3
    assert closed["height_std_no_edges_mm"] < 0.8 * open_loop["height_std_no_edges_mm"]
    assert closed["rmse_mm"] < 0.85 * open_loop["rmse_mm"]
    scanned = [m for m in stored.metrics if m.measured_std is not None]  # the scanned STD beside the truth
    assert scanned and all(abs(m.measured_std - m.std) < 0.25 * m.std + 0.02 * MM for m in scanned)


def test_killed_after_a_turn_the_run_resumes_bit_for_bit(plan, problem, stored, tmp_path):
    out = tmp_path / "cut"

    def stop(done, total):
        if done == 2 + 1:  # the base layers and the first turn are stored
            raise StopRun()

    with pytest.raises(StopRun):
        simulate_continuous(problem, plan, "edge_learning", 0, out, stop, faults=_faults)
    assert [p.name for p in (out / "turns").iterdir()] == ["T000"] and (out / "layers" / "L001" / "state.json").is_file()
    with pytest.raises(InvalidInput, match="seed"):  # the meta check of the step-wise runs
        simulate_continuous(problem, plan, "edge_learning", 1, out, None, resume=True, faults=_faults)
    resumed = simulate_continuous(problem, plan, "edge_learning", 0, out, None, resume=True, faults=_faults)
    np.testing.assert_array_equal(resumed.commands[0].speeds, stored.commands[0].speeds)
    np.testing.assert_array_equal(resumed.commands[0].breaks, stored.commands[0].breaks)
    assert resumed.metrics == stored.metrics and resumed.notes == stored.notes
    np.testing.assert_array_equal(resumed.deposited[0].deviation, stored.deposited[0].deviation)
    assert resumed.extra == stored.extra
    for name in ("T001", "T002"):  # the turns written after the restart are the uninterrupted run's
        a, b = (json.loads((run / "turns" / name / "state.json").read_text()) for run in (out, stored.out))
        a.pop("elapsed_s"), b.pop("elapsed_s")
        assert a == b, name
        assert ((out / "turns" / name / "heights.csv").read_text()
                == (stored.out / "turns" / name / "heights.csv").read_text())


def test_replay_welds_the_recorded_continuous_speeds_blind(plan, problem, stored, tmp_path):
    replay = simulate(problem, "replay", seed=1, plan=plan, out=tmp_path / "rep", replay_from=stored.out)
    np.testing.assert_array_equal(replay.commands[0].speeds, stored.commands[0].speeds)
    assert not list((tmp_path / "rep").rglob("*.npz")) and replay.extra["scan_chunks"] == 0
    with pytest.raises(InvalidInput, match="not a recorded run"):  # (its turns/ folder, not the run)
        simulate(problem, "replay", plan=plan, replay_from=tmp_path / "rep" / "turns")


@pytest.fixture(scope="module")
def longer(tmp_path_factory):
    """A tube of 2 base layers + 8 helix turns: long enough for a biased plant to drift."""
    return plan_part(load_problem(short_tube_problem(tmp_path_factory.mktemp("tube10"), 10)))


def _biased(plan, folder, plant):
    import yaml

    data = yaml.safe_load(plan.problem.source.read_text())
    data["simulation"] = {"scenario": "aluminium", "plant": plant, "scanner": {"points_per_profile": 150}}
    path = folder / "biased.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_problem(path)


def test_the_continuous_adaptive_law_converges_on_a_biased_plant(longer, tmp_path):
    """A plant laying ~20 % less than the model: the look-ahead controller tracking the measured reference
    (the paper's) keeps the part flat but lets it sink a turn after turn; the adaptive law (the step-wise
    laws' ModelEstimate, booked from what each turn laid over the one below, tracking the planned top)
    ends on the plan, its estimate at the plant's true deposition, and flatter."""
    from waamopt.loop.result import loop_context

    problem = _biased(longer, tmp_path, {"a_scale": 1.1, "b_offset": -0.1})
    runs = {name: simulate(problem, name, plan=longer) for name in ("open_loop", "inversion", "adaptive")}
    base, relative, adaptive = (runs[n].summary() for n in ("open_loop", "inversion", "adaptive"))
    assert relative["final_mean_deviation_mm"] < -2.0 and abs(adaptive["final_mean_deviation_mm"]) < 0.5
    assert adaptive["height_std_mm"] < 0.5 * base["height_std_mm"] and adaptive["scans_refused"] == 0
    estimate = adaptive["model_estimate"]
    _, model, truth = loop_context(problem, longer, 0)
    true_height = float(truth.true_height_mm(estimate["speed_mm_s"]))
    assert estimate["height_mm"] == pytest.approx(true_height, rel=0.05)
    assert abs(model.height_mm(estimate["speed_mm_s"]) / true_height - 1) > 0.12  # the library model is off
    assert adaptive["tracking"] == "absolute" and estimate["layers"] > 5  # booked turn by turn


def test_the_chunks_window_follows_a_part_that_drifts_off_its_plan(longer, tmp_path):
    """A plant laying ~65 % more, welded open loop: the helix ends ~8 mm over its plan, past the 6 mm a window
    fixed on the plan allows (every chunk of the last turns was a gap); the window follows what the chunks
    before measured, so none is lost and the scanned STD is the true one."""
    problem = _biased(longer, tmp_path, {"b_offset": 0.5})
    result = simulate(problem, "open_loop", plan=longer)
    s = result.summary()
    assert s["final_mean_deviation_mm"] > 6.5 and s["scans_refused"] == 0 and result.extra["scan_gaps"] == 0
    for m in result.metrics[-4:-1]:  # (the last turn is scanned only in part)
        assert m.measured_std == pytest.approx(m.std, rel=0.25, abs=0.03e-3)


def test_every_law_runs_in_continuous_mode_with_its_options(plan, problem):
    from waamopt.loop import LoopSettings

    for name, settings in (("adaptive", LoopSettings()), ("adaptive_learning", LoopSettings()),
                           ("qp", LoopSettings(adapt=True)), ("inversion", LoopSettings(tracking="absolute"))):
        result = simulate(problem, name, plan=plan, settings=dataclasses.replace(settings, save_scans=False))
        assert np.all(np.isfinite(result.commands[0].speeds)), name
        assert result.extra["tracking"] == ("absolute" if name.startswith("adaptive") else settings.tracking)
        assert ("model_estimate" in result.extra) == (name.startswith("adaptive") or settings.adapt)
