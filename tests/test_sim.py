"""The simulated plant and scanner: scenarios, deposition along the real motion, edge effects, noise, the
surface carried layer to layer, calibration against the published open-loop statistics, and scans of the
simulated surface through a planned scan motion registered back onto the plant's ground truth."""

import time

import numpy as np
import pytest
import yaml

from waamopt.errors import InvalidInput, SpecFileError
from waamopt.process import deposition_model
from waamopt.resources import data_path
from waamopt.scanning import ScanSettings, height_profile, read_scan, write_scan
from waamopt.sim import (JointSamples, SimulatedPlant, SimulatedScanner, TorchMotion, correlated_noise, load_scenario,
                         problem_scenario)
from waamopt.sim.calibrate import open_loop, wall_layers
from waamopt.units import MM

ALUMINIUM = deposition_model("ER4043", 100)
STEEL = deposition_model("ER70S-6", 200)


def quiet(**plant):
    """A scenario with no edge effects, noise, drift or levelling unless asked for."""
    base = {"arc_start_mm": 0.0, "arc_stop_mm": 0.0, "noise_mm": 0.0, "drift_per_layer": 0.0, "levelling": 0.0,
            "a_scale": 1.0, "b_offset": 0.0}
    return load_scenario({"name": "quiet", "plant": dict(base, **plant)})


# ----- scenarios ---------------------------------------------------------------------------------------


def test_bundled_scenarios_load_and_overrides_merge(tmp_path):
    al = load_scenario(None, material="ER4043")
    assert al.name == "aluminium" and al.plant.arc_stop_mm < 0 < al.plant.arc_start_mm
    assert load_scenario(None, material="er70s-6").name == "steel"
    merged = load_scenario({"scenario": "aluminium", "plant": {"noise_mm": 0.5}, "seed": 9})
    assert merged.plant.noise_mm == 0.5 and merged.seed == 9 and merged.plant.arc_start_mm == al.plant.arc_start_mm
    with pytest.raises(SpecFileError, match="plant.noise_mmm"):
        load_scenario({"scenario": "aluminium", "plant": {"noise_mmm": 0.5}})
    with pytest.raises(SpecFileError, match="levelling"):
        load_scenario({"name": "x", "plant": {"levelling": 2.0}})
    with pytest.raises(InvalidInput, match="no bundled scenario"):
        load_scenario(None, material="unobtainium")
    problem = yaml.safe_load(data_path("problems", "wall_er4043.yaml").read_text())
    problem["part"] = str(data_path("parts", "wall.yaml"))
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(problem))
    from waamopt.problem import load_problem

    assert problem_scenario(load_problem(tmp_path / "p.yaml")).name == "aluminium"
    problem["simulation"] = {"scenario": "steel", "scanner": {"rate_hz": 50}}
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(problem))
    sc = problem_scenario(load_problem(tmp_path / "p.yaml"))
    assert sc.name == "steel" and sc.scanner.rate_hz == 50


# ----- the plant ---------------------------------------------------------------------------------------


def test_plant_has_its_own_true_model_and_follows_the_actual_speed():
    scenario = load_scenario("aluminium")
    plant = SimulatedPlant.from_scenario(scenario, ALUMINIUM)
    assert plant.true_height_mm(5.0) != pytest.approx(ALUMINIUM.height_mm(5.0), rel=1e-3)
    quiet_plant = SimulatedPlant.from_scenario(quiet(), ALUMINIUM)
    layer = wall_layers(1, 2.34e-3)[0]
    # half speed over the middle third: more metal there, by the model's ratio
    s = np.linspace(0, layer.length, 2000)
    v = np.where((s > layer.length / 3) & (s < 2 * layer.length / 3), 2.5e-3, 5e-3)
    t = np.concatenate([[0.0], np.cumsum(np.diff(s) / v[1:])])
    done = quiet_plant.deposit(layer, TorchMotion(t, s))
    middle = np.abs(done.s - layer.length / 2) < 5e-3
    outside = (np.abs(done.s - layer.length / 6) < 3e-3)
    assert done.deposited[middle].mean() / MM == pytest.approx(ALUMINIUM.height_mm(2.5), rel=0.01)
    assert done.deposited[outside].mean() / MM == pytest.approx(ALUMINIUM.height_mm(5.0), rel=0.01)
    np.testing.assert_allclose(done.speed[middle], 2.5e-3, rtol=0.02)


def test_edges_hump_at_arc_on_dip_at_arc_off_and_follow_the_travel_direction():
    plant = SimulatedPlant.from_scenario(quiet(arc_start_mm=0.5, arc_stop_mm=-1.0), ALUMINIUM)
    first, second = wall_layers(2, 2.34e-3)
    a = plant.deposit(first, TorchMotion.constant_speed(first.length, 5e-3))
    nominal = ALUMINIUM.height_mm(5.0) * MM
    assert a.deposited[0] - nominal == pytest.approx(0.5e-3, abs=0.1e-3)
    assert a.deposited[-1] - nominal == pytest.approx(-1.0e-3, abs=0.15e-3)
    assert abs(a.deposited[len(a.s) // 2] - nominal) < 1e-6
    b = plant.deposit(second, TorchMotion.constant_speed(second.length, 5e-3))
    # the second layer starts where the first stopped: hump on the dip; the top is carried over
    assert b.top_points()[0, 0] == pytest.approx(a.top_points()[-1, 0], abs=1e-9)
    np.testing.assert_allclose(b.deviation, b.deposited + a.deviation_at(first.length - b.s) - 2.34e-3, atol=2e-6)


def test_correlated_noise_has_its_std_and_correlation_length():
    rng = np.random.default_rng(0)
    samples = np.stack([correlated_noise(rng, 400, 0.5e-3, 0.2e-3, 5e-3) for _ in range(300)])
    assert samples.std() == pytest.approx(0.2e-3, rel=0.05)
    corr = lambda lag: np.mean(samples[:, :-lag] * samples[:, lag:]) / samples.var()  # noqa: E731
    # a Gaussian kernel of sigma l gives a correlation exp(-d^2 / (4 l^2))
    assert corr(10) == pytest.approx(np.exp(-(5e-3) ** 2 / (4 * (5e-3) ** 2)), abs=0.05)
    assert corr(40) < 0.1


def test_levelling_and_seeded_noise():
    layers = wall_layers(12, 2.34e-3)
    run = lambda sc: [SimulatedPlant.from_scenario(sc, ALUMINIUM).deposit(L, TorchMotion.constant_speed(L.length, 5e-3))  # noqa: E731
                      for L in layers][-1]
    a, b = run(quiet(noise_mm=0.2)), run(quiet(noise_mm=0.2))
    np.testing.assert_array_equal(a.deviation, b.deviation)  # seeded
    plant = SimulatedPlant.from_scenario(quiet(noise_mm=0.2), ALUMINIUM)
    plant2 = SimulatedPlant.from_scenario(quiet(noise_mm=0.2, levelling=0.5), ALUMINIUM)
    for L in layers:
        top, top2 = (p.deposit(L, TorchMotion.constant_speed(L.length, 5e-3)) for p in (plant, plant2))
    assert top2.deviation.std() < 0.7 * top.deviation.std()


@pytest.mark.parametrize("name, model, speed, height, targets", [
    ("aluminium", ALUMINIUM, 5e-3, 2.34e-3, (1.38e-3, 0.33e-3)),
    ("steel", STEEL, 7e-3, 1.35e-3, (0.74e-3, 0.31e-3)),
])
def test_calibrated_scenarios_reproduce_the_published_open_loop_std(name, model, speed, height, targets):
    layers = wall_layers(round(52.0 / (height / MM)), height)
    stats = open_loop(load_scenario(name), model, speed, layers)
    assert stats.mean_std == pytest.approx(targets[0], rel=0.1)
    assert stats.mean_std_core == pytest.approx(targets[1], rel=0.1)
    # variation accumulates with the layer number
    assert np.mean(stats.per_layer_std[-5:]) > 1.5 * np.mean(stats.per_layer_std[:5])


def test_fifty_layer_open_loop_wall_is_cheap():
    layers = wall_layers(50, 2.34e-3)
    t0 = time.perf_counter()
    open_loop(load_scenario("aluminium"), ALUMINIUM, 5e-3, layers)
    assert time.perf_counter() - t0 < 2.0


def test_plant_refuses_a_motion_of_another_layer():
    plant = SimulatedPlant.from_scenario(quiet(), ALUMINIUM)
    layer = wall_layers(1, 2.34e-3)[0]
    with pytest.raises(InvalidInput, match="covers"):
        plant.deposit(layer, TorchMotion.constant_speed(0.03, 5e-3))


# ----- the scanner on a planned scan motion ------------------------------------------------------------


@pytest.fixture(scope="module")
def planned(wall_plan):
    """The bundled wall planned through the real pipeline (first layers): its first weld and scan."""
    plan = wall_plan
    weld = next(s for s in plan.steps if s.kind == "weld")
    scan = next(s for s in plan.steps if s.kind == "scan")
    return plan, weld.trajectory, scan.trajectory


@pytest.fixture(scope="module")
def scanned(planned):
    plan, weld, scan = planned
    scenario = load_scenario({"scenario": "aluminium", "scanner": {"points_per_profile": 300}})
    plant = SimulatedPlant.from_scenario(scenario, ALUMINIUM, plan.part.bead_width)
    layer = plan.layers[0]
    truth = plant.deposit(layer, weld)
    scanner = SimulatedScanner(plan.cell, scenario.scanner, scenario.seed)
    return plan, layer, truth, scanner.scan(scan, plant.surface, layer.index), scanner, plant


def test_simulated_scan_is_a_real_format_scan(scanned, tmp_path):
    plan, layer, truth, scan, scanner, _ = scanned
    duration = next(s for s in plan.steps if s.kind == "scan").trajectory.duration
    assert scan.layer == 0 and scan.cell == plan.cell.name
    assert scan.n_profiles == pytest.approx(duration * 100, rel=0.02)
    assert np.diff(scan.t).min() == pytest.approx(0.01, abs=1e-9)
    finite = np.isfinite(scan.z)
    assert 0.5 < finite.mean() < 0.999  # dropouts, out-of-window and occluded samples have no return
    assert scan.z[finite].min() >= 0.065 and scan.z[finite].max() <= 0.125
    assert np.abs(scan.x[finite]).max() <= 0.030
    for log in scan.joint_logs:
        assert log.t[0] < scan.t[0] - scan.latency and log.t[-1] > scan.t[-1]
        assert len(np.unique(log.t)) < len(log.t)  # duplicated samples, as real logs have
    back = read_scan(write_scan(scan, tmp_path / "scan.npz"))
    np.testing.assert_array_equal(back.z, scan.z)


def test_scan_registered_through_the_kinematics_recovers_the_plant_truth(scanned):
    plan, layer, truth, scan, _, _ = scanned
    profile = height_profile(scan, plan.cell, layer)
    assert profile.valid.mean() > 0.95 and profile.info["plate_levelled"]
    error = profile.height - truth.height_at(profile.s)
    assert np.sqrt(np.mean(error**2)) < 0.05e-3
    assert np.abs(error).max() < 0.2e-3
    measured, actual = profile.metrics(), truth.profile(profile.s).metrics()
    assert measured.std == pytest.approx(actual.std, abs=0.03e-3)
    assert measured.std_core == pytest.approx(actual.std_core, abs=0.02e-3)


def test_a_wrong_latency_setting_misplaces_the_profiles(planned):
    """On a surface that varies along the path, registering with a latency off by dt shifts every profile by
    the scan speed times dt: the error against the truth grows with dt."""
    plan, weld, trajectory = planned
    scenario = load_scenario({"scenario": "aluminium", "scanner": {"points_per_profile": 120},
                              "plant": {"noise_mm": 0.4, "noise_correlation_mm": 1.5}})
    plant = SimulatedPlant.from_scenario(scenario, ALUMINIUM, plan.part.bead_width)
    layer = plan.layers[0]
    truth = plant.deposit(layer, weld)
    scan = SimulatedScanner(plan.cell, scenario.scanner, scenario.seed).scan(trajectory, plant.surface, 0)
    rms = []
    for offset in (0.0, 0.03, 0.06):
        profile = height_profile(scan, plan.cell, layer, settings=ScanSettings(latency=scan.latency - offset))
        rms.append(np.sqrt(np.mean((profile.height - truth.height_at(profile.s)) ** 2)))
    assert rms[0] < 0.06e-3 and rms[0] < rms[1] < rms[2] and rms[2] > 2 * rms[0]


def test_occlusion_and_spatter_are_there(scanned, planned):
    plan, layer, truth, scan, scanner, plant = scanned
    trajectory = planned[2]
    clear = SimulatedScanner(plan.cell, scanner.spec.model_copy(update={
        "occlusion": False, "spatter_fraction": 0.0, "spatter_blobs_per_s": 0.0, "dropout_fraction": 0.0,
        "profile_dropout": 0.0, "range_noise_mm": 0.0}), scanner.seed)
    ideal = clear.scan(trajectory, plant.surface, 0)
    assert np.isfinite(ideal.z).sum() > np.isfinite(scan.z).sum()
    samples = JointSamples(trajectory.t, trajectory.q)  # a recorded motion replays the same
    replay = clear.scan(samples, plant.surface, 0)
    same = np.isfinite(replay.z) & np.isfinite(ideal.z)
    assert np.abs(replay.z[same] - ideal.z[same]).max() < 1e-5
    raw = height_profile(scan, plan.cell, layer, settings=ScanSettings(cleaning=None, top="max", max_offset=0.02))
    assert np.abs(raw.height - truth.height_at(raw.s)).max() > 0.5e-3  # spatter ruins an uncleaned maximum


def test_each_region_lands_on_its_own_previous_layer_and_the_scanner_sees_every_region():
    from waamopt.slicing.layer import Layer

    plant = SimulatedPlant.from_scenario(quiet(), ALUMINIUM)
    a0, a1 = wall_layers(2, 2.34e-3)
    shift = np.array([0.0, 0.03, 0.0])  # a second wall 30 mm over

    def region(layer, r, index):
        points = layer.points + (shift if r else 0.0)
        return Layer(index, points, layer.normals, layer.thickness, level=layer.index, region=r)

    passes = [region(a0, 0, 0), region(a0, 1, 1), region(a1, 0, 2), region(a1, 1, 3)]
    slow = [5e-3, 2.5e-3, 5e-3, 5e-3]  # region 1's first layer is taller (slower)
    done = [plant.deposit(p, TorchMotion.constant_speed(p.length, v)) for p, v in zip(passes, slow)]
    middle = len(done[0].s) // 2
    # level 1 of each region carries its own region's excess over (not the other region's)
    step = done[0].deviation[middle]  # what one nominal layer leaves over its target (the quiet plant's model)
    assert done[1].deviation[middle] > step + 0.5e-3  # region 1's slow first layer stands taller
    assert done[2].deviation[middle] == pytest.approx(2 * step, abs=1e-6)  # region 0: untouched by region 1
    assert done[3].deviation[middle] == pytest.approx(done[1].deviation[middle] + step, abs=1e-6)  # carried on
    assert [t.layer.index for t in plant.surface.tops] == [2, 3]
    vertices, _ = plant.surface.mesh()
    crest = vertices[:, 2].max()
    assert np.any(np.abs(vertices[:, 1] - 0.03) < 3e-3) and np.any(np.abs(vertices[:, 1]) < 3e-3)  # both walls
    assert crest == pytest.approx(max(d.top_points()[:, 2].max() for d in done[2:]), abs=1e-9)
