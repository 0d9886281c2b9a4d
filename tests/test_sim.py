"""The simulated plant and scanner: scenarios, deposition along the real motion, edge effects, noise, the
surface carried layer to layer, calibration against the published open-loop statistics, and scans of the
simulated surface through a planned scan motion registered back onto the plant's ground truth."""

import time

import numpy as np
import pytest
import yaml

from waamopt.deps import open3d
from waamopt.errors import InvalidInput, SpecFileError
from waamopt.process import deposition_model
from waamopt.resources import data_path
from waamopt.scanning import ScanSettings, height_profile, read_scan, write_scan
from waamopt.sim import (EdgeScales, HelixPlant, JointSamples, PlantSpec, ScannerSpec, ScenarioSpec, SimulatedPlant,
                         SimulatedScanner, TorchMotion, correlated_noise, edge_profile, edge_scales, edge_shape, load_scenario,
                         problem_scenario, travel_direction)
from waamopt.sim.calibrate import open_loop, wall_layers
from waamopt.slicing.layer import Layer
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
    # the scanner sees each region's crest (a ray straight down hits it, not the plate under it): every
    # region's triangles index its own vertices
    o3d = open3d()
    for top in done[2:]:
        crest_points = top.top_points()[5:-5:10]
        rays = np.column_stack([crest_points + [0.0, 0.0, 0.05], np.tile([0.0, 0.0, -1.0], (len(crest_points), 1))])
        hit = plant.surface.raycasting_scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
        assert np.allclose(0.05 - hit, 0.0, atol=1e-5), top.index



def test_a_closed_loop_is_laid_once_around_its_seam():
    """Arc on and arc off meet at a loop's seam: the first and the last grid point are one place (one value),
    the pool blends the crater before the seam with the hump after it (no step), and alternating loops laid
    on each other do not grow a one-point spike there (the seam once grew 0.5-1 mm a layer)."""
    plant = SimulatedPlant.from_scenario(quiet(arc_start_mm=0.74, arc_stop_mm=-1.67), ALUMINIUM)
    angle = np.linspace(0.0, 2 * np.pi, 220, endpoint=False)
    ring = np.column_stack([0.035 * np.cos(angle), 0.035 * np.sin(angle), np.zeros(220)])
    up = np.tile([0.0, 0.0, 1.0], (220, 1))
    for k in range(6):
        points = ring[::-1] if k % 2 else ring  # alternating directions
        layer = Layer(k, points + [0.0, 0.0, (k + 1) * 2.34e-3], up, np.full(220, 2.34e-3), closed=True, level=k)
        done = plant.deposit(layer, TorchMotion.constant_speed(layer.length, 5e-3))
        assert done.deviation[0] == done.deviation[-1] and done.deposited[0] == done.deposited[-1]
        e = done.deviation[:-1]  # once around (periodic): no point off the mean of its two neighbours
        kink = np.abs(e - 0.5 * (np.roll(e, 1) + np.roll(e, -1)))
        assert kink.max() < 0.05e-3, (k, kink.max())  # (0.5 mm grid; the seam's spike was 1-3 mm)


# ----- edges that vary from layer to layer -------------------------------------------------------------


def edges_of(plant_keys: dict, layers, seed: int = 0):
    """Each layer's edge effect (m on its grid): what a plant with `plant_keys` deposits minus what the same
    plant without edges deposits (a quiet plant: no levelling, so the deposit does not depend on the top below)."""
    with_edges = SimulatedPlant(ALUMINIUM, quiet(**plant_keys).plant, seed=seed)
    without = SimulatedPlant(ALUMINIUM, quiet(**dict(plant_keys, arc_start_mm=0.0, arc_stop_mm=0.0)).plant, seed=seed)
    out = []
    for layer in layers:
        motion = TorchMotion.constant_speed(layer.length, 5e-3)
        out.append(with_edges.deposit(layer, motion).deposited - without.deposit(layer, motion).deposited)
    return out


def test_edge_shapes_differ_from_the_raised_cosine_as_documented():
    u = np.array([0.0, 0.25, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(edge_shape(u, "raised_cosine"), [1.0, 0.5 + 0.5 * np.cos(np.pi / 4), 0.5, 0.0, 0.0],
                               atol=1e-12)
    np.testing.assert_allclose(edge_shape(u, "linear"), [1.0, 0.75, 0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(edge_shape(u, "exponential"), np.exp(-3.0 * u), atol=1e-12)  # length = 3 e-foldings
    layer = wall_layers(1, 2.34e-3)[0]
    keys = {"arc_start_mm": 1.0, "arc_start_length_mm": 8.0, "arc_stop_mm": -1.0, "arc_stop_length_mm": 8.0}
    at = {}
    for shape in ("raised_cosine", "linear", "exponential"):
        (edge,) = edges_of(dict(keys, edge_shape=shape), [layer])
        s = np.arange(len(edge)) * 0.5e-3  # the plant's grid
        at[shape] = np.interp([2e-3, 4e-3], s, edge) / MM  # a quarter and half of the start's length
    assert at["raised_cosine"] == pytest.approx([0.854, 0.5], abs=2e-3)
    assert at["linear"] == pytest.approx([0.75, 0.5], abs=2e-3)
    assert at["exponential"] == pytest.approx([np.exp(-0.75), np.exp(-1.5)], abs=2e-3)
    with pytest.raises(SpecFileError, match="edge_shape"):
        quiet(edge_shape="square")


def test_edge_amplitudes_and_lengths_vary_from_layer_to_layer_seeded_by_layer():
    layers = [layer for i, layer in enumerate(wall_layers(7, 2.34e-3)) if i % 2 == 0]  # all welded the same way
    keys = {"arc_start_mm": 0.8, "arc_stop_mm": -1.5, "arc_stop_length_mm": 10.0}
    fixed = edges_of(keys, layers)
    for edge in fixed[1:]:
        np.testing.assert_array_equal(edge, fixed[0])  # no variation: the same edges on every layer
    varying = dict(keys, edge_amplitude_variation=0.25, edge_length_variation=0.15)
    runs = edges_of(varying, layers)
    starts = [edge[0] for edge in runs]
    assert len(set(np.round(starts, 9))) == len(runs) and min(starts) > 0  # every layer its own hump, still a hump
    assert max(e[-1] for e in runs) < 0  # and its own dip, still a dip
    spec = quiet(**varying).plant
    for layer, edge in zip(layers, runs):  # the layer's own factors: the hump's height and where it dies out
        scales = edge_scales(spec, 0, layer.index, forward=True)
        assert edge[0] == pytest.approx(0.8e-3 * scales.start, rel=1e-9)
        end = np.flatnonzero(np.abs(edge[: len(edge) // 2]) > 1e-12).max() * 0.5e-3
        assert end == pytest.approx(8e-3 * scales.start_length, abs=0.5e-3)
    assert len({round(edge_scales(spec, 0, layer.index).start_length, 9) for layer in layers}) == len(layers)
    np.testing.assert_array_equal(edges_of(varying, layers)[2], runs[2])  # reproducible
    np.testing.assert_array_equal(edges_of(varying, layers[2:])[0], runs[2])  # the draw is the layer's, not the order's
    assert not np.array_equal(edges_of(varying, layers, seed=1)[2], runs[2])
    # the deposition noise draws are not touched: with noise, only the edges differ
    plain, var = (SimulatedPlant(ALUMINIUM, quiet(noise_mm=0.2, **k).plant) for k in (keys, varying))
    a, b = (p.deposit(layers[1], TorchMotion.constant_speed(layers[1].length, 5e-3)) for p in (plain, var))
    middle = slice(len(a.s) // 2 - 20, len(a.s) // 2 + 20)
    np.testing.assert_allclose(a.deposited[middle], b.deposited[middle], atol=1e-12)


def test_edge_factors_are_lognormal_with_the_stated_relative_std():
    spec = quiet(edge_amplitude_variation=0.25, edge_length_variation=0.15).plant
    scales = [edge_scales(spec, 3, i) for i in range(3000)]
    for name, std in (("start", 0.25), ("stop", 0.25), ("start_length", 0.15), ("stop_length", 0.15)):
        values = np.array([getattr(sc, name) for sc in scales])
        assert values.min() > 0
        assert values.mean() == pytest.approx(1.0, abs=0.02)
        assert values.std() == pytest.approx(std, rel=0.1)
    assert np.corrcoef([sc.start for sc in scales], [sc.stop for sc in scales])[0, 1] == pytest.approx(0, abs=0.06)
    assert edge_scales(quiet().plant, 3, 5) == EdgeScales()  # no variation: exactly 1


def test_edge_direction_asymmetry_follows_the_weld_direction_not_the_layer_parity():
    first, second = wall_layers(2, 2.34e-3)
    lift = lambda layer, k: Layer(k, layer.points + [0.0, 0.0, k * 2.34e-3], layer.normals, layer.thickness)  # noqa: E731
    # forward, forward, reverse, forward: an index parity would get the second and third wrong
    layers = [lift(first, 0), lift(first, 1), lift(second, 2), lift(first, 3)]
    keys = {"arc_start_mm": 0.5, "arc_stop_mm": -1.0}
    symmetric = edges_of(keys, layers)
    skewed = edges_of(dict(keys, edge_direction_asymmetry=0.2), layers)
    for edge, base, factor in zip(skewed, symmetric, (1.2, 1.2, 0.8, 1.2)):
        assert edge[0] == pytest.approx(factor * base[0], rel=1e-9)  # the hump at arc on
        assert edge[-1] == pytest.approx(factor * base[-1], rel=1e-9)  # the dip at arc off
    # a closed loop: its winding about the build direction against the region's first loop's
    angle = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    ring = np.column_stack([0.02 * np.cos(angle), 0.02 * np.sin(angle), np.zeros_like(angle)])
    loop = lambda k, way: Layer(k, ring[::way] + [0.0, 0.0, (k + 1) * 2.34e-3], np.tile([0.0, 0.0, 1.0], (200, 1)),  # noqa: E731
                                np.full(200, 2.34e-3), closed=True)
    assert travel_direction(loop(0, 1)) @ [0.0, 0.0, 1.0] > 0 > travel_direction(loop(1, -1)) @ [0.0, 0.0, 1.0]
    plant = SimulatedPlant(ALUMINIUM, quiet(edge_direction_asymmetry=0.2, **keys).plant)
    scales = []
    for k, way in enumerate((1, -1, -1, 1)):
        scales.append(plant.edge_scales(loop(k, way)).start)
        plant.deposit(loop(k, way), TorchMotion.constant_speed(loop(k, way).length, 5e-3))
    assert scales == pytest.approx([1.2, 0.8, 0.8, 1.2])


def test_the_helix_plant_takes_its_edges_from_the_plant_edge_profile():
    turns, radius, rise = 3, 0.035, 1.8e-3
    angle = np.linspace(0.0, 2 * np.pi * turns, 2000)
    points = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), rise * (1 + angle / (2 * np.pi))])
    helix = Layer(2, points, np.tile([0.0, 0.0, 1.0], (len(angle), 1)), np.full(len(angle), rise), helical=True)
    keys = {"arc_start_mm": 0.6, "arc_start_length_mm": 8.0, "arc_stop_mm": -1.2, "arc_stop_length_mm": 8.0}
    hp = HelixPlant(SimulatedPlant(ALUMINIUM, quiet(edge_shape="exponential", **keys).plant), helix, 2 * np.pi * radius)
    assert np.interp(4e-3, hp.s, hp.edge) == pytest.approx(0.6e-3 * np.exp(-1.5), rel=1e-3)  # half the length
    assert np.interp(hp.length - 4e-3, hp.s, hp.edge) == pytest.approx(-1.2e-3 * np.exp(-1.5), rel=1e-3)
    plant = SimulatedPlant(ALUMINIUM, quiet(edge_amplitude_variation=0.3, **keys).plant, seed=4)
    hp = HelixPlant(plant, helix, 2 * np.pi * radius)
    scales = edge_scales(plant.spec, 4, helix.index)  # its own draw, no weld direction (one weld)
    assert scales.start != 1.0 and hp.edge[0] == pytest.approx(0.6e-3 * scales.start, rel=1e-9)
    np.testing.assert_allclose(hp.edge, edge_profile(plant.spec, hp.s, hp.length, scales), atol=1e-15)


# ----- scanner errors ----------------------------------------------------------------------------------

CLEAR = {"occlusion": False, "spatter_fraction": 0.0, "spatter_blobs_per_s": 0.0, "dropout_fraction": 0.0,
         "profile_dropout": 0.0, "range_noise_mm": 0.0, "points_per_profile": 120}


def test_a_latency_error_shifts_the_timestamps_but_not_the_declared_latency(scanned, planned):
    plan, _, _, _, _, plant = scanned
    trajectory = planned[2]
    spec = load_scenario({"scenario": "aluminium", "scanner": {"points_per_profile": 60}}).scanner
    exact = SimulatedScanner(plan.cell, spec, 3).scan(trajectory, plant.surface, 0)
    late = SimulatedScanner(plan.cell, spec.model_copy(update={"latency_error_ms": 15.0}), 3).scan(
        trajectory, plant.surface, 0)
    assert late.latency == exact.latency == pytest.approx(5e-3)
    np.testing.assert_allclose(late.t - exact.t, 15e-3, atol=1e-12)
    np.testing.assert_array_equal(late.z, exact.z)  # the same profiles, stamped later
    for a, b in zip(late.joint_logs, exact.joint_logs):
        np.testing.assert_array_equal(a.t, b.t)  # the joint clock is not the scanner's


def test_a_base_pose_error_moves_the_registered_points_and_leaves_the_nominal_cell(scanned, planned):
    """0.5 mm up on R2's base (the scanner really higher) reads everything 0.5 mm lower through the nominal
    cell; 0.5 mm up on S1's (the part really higher) reads it higher: the plate and the bead's crest alike."""
    from waamopt.scanning.register import register

    plan, _, _, _, _, plant = scanned
    cell, trajectory = plan.cell, planned[2]
    q = trajectory.at(0.5 * trajectory.duration)
    X_WC = cell.pose(q, "R2.scanner")
    nominal = register(SimulatedScanner(cell, load_scenario({"name": "clear", "scanner": CLEAR}).scanner).scan(
        trajectory, plant.surface, 0), cell).points
    up = cell.pose(q, "S1.tcp")[:3, :3].T @ [0.0, 0.0, 0.5e-3]  # 0.5 mm up in the world, in the part frame
    for group, frame, sign in (("R2", "R2.scanner", -1.0), ("S1", "S1.tcp", 1.0)):
        error = {group: {"translation_mm": [0.0, 0.0, 0.5]}}
        scanner = SimulatedScanner(cell, load_scenario({"name": "e", "scanner": dict(CLEAR, base_pose_error=error)}).scanner)
        np.testing.assert_array_equal(cell.pose(q, "R2.scanner"), X_WC)  # the nominal cell is untouched
        assert scanner.true_cell.pose(q, frame)[:3, 3] - cell.pose(q, frame)[:3, 3] == pytest.approx([0, 0, 0.5e-3])
        scan = scanner.scan(trajectory, plant.surface, 0)
        assert scan.cell == cell.name
        shifted = register(scan, cell).points
        plate = [np.median(c[np.abs(c[:, 2]) < 1.5e-3, 2]) for c in (shifted, nominal)]
        crest = [np.quantile(c[(np.abs(c[:, 1]) < 1e-3) & (np.abs(c[:, 0]) < 0.02), 2], 0.95) for c in (shifted, nominal)]
        assert plate[0] - plate[1] == pytest.approx(sign * up[2], abs=0.03e-3)
        assert crest[0] - crest[1] == pytest.approx(sign * up[2], abs=0.03e-3)


def test_a_base_rotation_error_turns_the_base_about_its_own_origin(cell):
    scanner = SimulatedScanner(cell, load_scenario({"name": "e", "scanner": {
        "base_pose_error": {"R2": {"translation_mm": [0.2, -0.1, 0.3], "rotation_deg": [0.0, 0.0, 0.1]}}}}).scanner)
    q = cell.home
    p_B = cell.pose(q, cell.base_frame("R2"))[:3, 3]
    p_C, p_C_true = cell.pose(q, "R2.scanner")[:3, 3], scanner.true_cell.pose(q, "R2.scanner")[:3, 3]
    c, s = np.cos(np.radians(0.1)), np.sin(np.radians(0.1))
    R_E = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(p_C_true, p_B + R_E @ (p_C - p_B) + [0.2e-3, -0.1e-3, 0.3e-3], atol=1e-12)
    np.testing.assert_array_equal(scanner.true_cell.pose(q, "S1.tcp"), cell.pose(q, "S1.tcp"))
    assert SimulatedScanner(cell, ScannerSpec()).true_cell is cell  # no error: the nominal cell itself


def test_scanner_errors_are_validated_and_name_the_key(cell):
    def spec(**scanner):
        return load_scenario({"scenario": "aluminium", "scanner": scanner}).scanner

    with pytest.raises(InvalidInput, match=r"scanner\.base_pose_error\.R3: .* no group 'R3'"):
        SimulatedScanner(cell, spec(base_pose_error={"R3": {"translation_mm": [0.5, 0, 0]}}))
    with pytest.raises(InvalidInput, match=r"scanner\.base_pose_error\.R1: R1 moves neither the scanner nor the part"):
        SimulatedScanner(cell, spec(base_pose_error={"R1": {"translation_mm": [0.5, 0, 0]}}))
    with pytest.raises(SpecFileError, match=r"scanner\.base_pose_error\.R2\.translation_mm\[1\]: .*finite"):
        spec(base_pose_error={"R2": {"translation_mm": [0.0, float("inf"), 0.0]}})
    with pytest.raises(SpecFileError, match=r"scanner\.base_pose_error\.R2\.rotation_deg: .*at most"):
        spec(base_pose_error={"R2": {"rotation_deg": [0.0, 30.0, 0.0]}})
    with pytest.raises(SpecFileError, match=r"scanner\.base_pose_error\.R2\.rotation_dg"):
        spec(base_pose_error={"R2": {"rotation_dg": [0.0, 0.1, 0.0]}})
    with pytest.raises(SpecFileError, match=r"scanner\.latency_error_ms: .*finite"):
        spec(latency_error_ms=float("nan"))
    with pytest.raises(SpecFileError, match=r"scanner\.latency_error_ms"):
        spec(latency_error_ms=1000.0)
    for key, bad in (("edge_amplitude_variation", float("nan")), ("edge_length_variation", -0.1),
                     ("edge_direction_asymmetry", 1.0)):
        with pytest.raises(SpecFileError, match=rf"plant\.{key}"):
            load_scenario({"scenario": "aluminium", "plant": {key: bad}})


def test_the_new_keys_at_their_defaults_leave_a_run_record_as_it_was():
    """run.json holds the scenario's dump and resume compares it: without the keys added for the harder plant
    the dump is what it was before them (stored runs stay resumable); with them, they are recorded."""
    import json

    plain = json.loads(load_scenario("aluminium").model_dump_json())
    for section, spec in (("plant", PlantSpec), ("scanner", ScannerSpec)):
        assert set(plain[section]) == set(spec.model_fields) - set(spec.LATER_KEYS)
    harder = load_scenario({"scenario": "aluminium", "plant": {"edge_amplitude_variation": 0.25},
                            "scanner": {"base_pose_error": {"R2": {"rotation_deg": [0.0, 0.0, 0.1]}}}})
    dump = json.loads(harder.model_dump_json())
    assert dump["plant"]["edge_amplitude_variation"] == 0.25 and "edge_shape" not in dump["plant"]
    assert dump["scanner"]["base_pose_error"]["R2"]["rotation_deg"] == [0.0, 0.0, 0.1]
    assert ScenarioSpec.model_validate(dump) == harder


# ----- the scenario files ------------------------------------------------------------------------------

HARDER = {"aluminium_deposits_more": 1.22, "aluminium_deposits_less": 0.82, "aluminium_varying_edges": 0.98,
          "aluminium_miscalibrated": 0.98}  # the plant's deposit over the library model's at 5 mm/s


@pytest.mark.parametrize("name", sorted(HARDER))
def test_the_harder_scenario_files_load_and_keep_the_calibrated_aluminium_keys(name):
    path = data_path("problems", "scenarios", f"{name}.yaml")
    assert path.read_text().startswith("#")  # a header says what it is
    scenario, aluminium = load_scenario(name), load_scenario("aluminium")
    assert scenario.name == name and scenario.material == "ER4043" and scenario.seed == aluminium.seed
    plant = SimulatedPlant.from_scenario(scenario, ALUMINIUM)
    assert plant.true_height_mm(5.0) / ALUMINIUM.height_mm(5.0) == pytest.approx(HARDER[name], abs=0.01)
    calibrated = ("arc_start_mm", "arc_stop_mm", "arc_start_length_mm", "arc_stop_length_mm", "noise_mm",
                  "noise_correlation_mm", "drift_per_layer", "drift_layers", "levelling", "bead_crown_mm")
    assert {k: getattr(scenario.plant, k) for k in calibrated} == {k: getattr(aluminium.plant, k) for k in calibrated}
    varying = scenario.plant.edge_amplitude_variation > 0
    assert varying == (name != "aluminium_miscalibrated")
    scanner_errors = scenario.scanner.latency_error_ms != 0 and "R2" in scenario.scanner.base_pose_error
    assert scanner_errors == (name == "aluminium_miscalibrated")
    stats = open_loop(scenario, ALUMINIUM, 5e-3, wall_layers(22, 2.34e-3))
    assert np.isfinite(stats.mean_std) and stats.mean_std > stats.mean_std_core > 0
