"""Scanning: the scan format, registration through the kinematics, cleaning, HeightProfile and metrics,
ICP against CAD, bad input. (Scans of simulated surfaces through planned motions: tests/test_sim.py.)"""

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from waamopt.errors import InvalidInput, ScanError
from waamopt.scanning import (CleaningSettings, HeightProfile, JointLog, LaserSensor, PathFrame, Scan, ScanSettings,
                              distance_to_cad, height_profile, inliers, profile_from_points, read_ply, read_scan,
                              register, write_ply, write_scan)
from waamopt.scanning.register import joints_at
from waamopt.slicing import Layer
from waamopt.units import MM


def straight_layer(index=0, length=0.065, z=2.34e-3, base=False):
    x = np.linspace(-length / 2, length / 2, 66)
    return Layer(index, np.column_stack([x, np.zeros_like(x), np.full_like(x, z)]), np.tile([0, 0, 1.0], (66, 1)),
                 np.full(66, 2.34e-3), base=base)


def moving_joints(cell, t):
    """Joint values (k, n) that move R2 and S1 smoothly over time t (s)."""
    q = np.tile(cell.home, (len(t), 1))
    r2, s1 = cell.group("R2"), cell.group("S1")
    q[:, r2.start] += 0.2 * np.sin(t)
    q[:, r2.start + 2] += 0.1 * t
    q[:, s1.start + 1] += 0.3 * t
    return q


def synthetic_scan(cell, latency=0.005, n_profiles=50, per_profile=30, seed=0):
    """A scan whose samples are known points: returns the scan and the true part-frame points."""
    rng = np.random.default_rng(seed)
    captured = np.linspace(0.0, 1.0, n_profiles)
    q = moving_joints(cell, captured)
    X_WC, X_WS = cell.pose(q, "R2.scanner"), cell.pose(q, "S1.tcp")
    X_SC = np.linalg.inv(X_WS) @ X_WC
    X = rng.uniform(-0.02, 0.02, (n_profiles, per_profile))
    Z = rng.uniform(0.07, 0.12, (n_profiles, per_profile))
    p_C = np.stack([-X, np.zeros_like(X), Z, np.ones_like(X)], axis=-1)
    truth = np.einsum("kij,knj->kni", X_SC, p_C)[..., :3].reshape(-1, 3)
    t_log = np.arange(-0.05, 1.06, 0.008)
    q_log = moving_joints(cell, t_log)
    logs = [JointLog(g, t_log, q_log[:, cell.group(g).start:cell.group(g).stop]) for g in ("R2", "S1")]
    scan = Scan.from_profiles(3, captured + latency, list(zip(X, Z)), logs, cell=cell.name, latency=latency)
    return scan, truth


# ----- the format --------------------------------------------------------------------------------------


def test_scan_round_trip_is_exact(tmp_path, cell):
    scan, _ = synthetic_scan(cell)
    scan = Scan(scan.layer, scan.t, scan.offsets, np.where(np.arange(scan.n_samples) % 7 == 0, np.nan, scan.x), scan.z,
                scan.joint_logs, cell=scan.cell, latency=scan.latency, metadata={"source": "test", "sensor": {"rate": 100}})
    path = write_scan(scan, tmp_path / "layer3.npz")
    back = read_scan(path)
    assert (back.layer, back.cell, back.latency, dict(back.metadata)) == (3, cell.name, scan.latency, dict(scan.metadata))
    for name in ("t", "offsets", "x", "z"):
        np.testing.assert_array_equal(getattr(back, name), getattr(scan, name))
    for a, b in zip(back.joint_logs, scan.joint_logs):
        assert a.group == b.group
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.q, b.q)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["layer3.npz"]  # no temporary left


def test_failed_write_leaves_the_old_file(tmp_path, cell, monkeypatch):
    scan, _ = synthetic_scan(cell)
    path = write_scan(scan, tmp_path / "scan.npz")
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError):
        write_scan(scan, path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.npz"]


def test_bad_files_are_scan_errors(tmp_path, cell):
    scan, _ = synthetic_scan(cell)
    good = write_scan(scan, tmp_path / "good.npz")
    data = dict(np.load(good))
    with pytest.raises(ScanError, match="not a readable"):
        (tmp_path / "junk.npz").write_bytes(b"not a zip")
        read_scan(tmp_path / "junk.npz")
    broken = {k: v for k, v in data.items() if k != "sample_z_m"}
    np.savez(tmp_path / "missing.npz", **broken)
    with pytest.raises(ScanError, match="missing entry 'sample_z_m'"):
        read_scan(tmp_path / "missing.npz")
    np.savez(tmp_path / "pickled.npz", **dict(data, sample_x_m=np.array([object()] * len(data["sample_x_m"]))),
             allow_pickle=True)
    with pytest.raises(ScanError):
        read_scan(tmp_path / "pickled.npz")
    header = bytes(data["header"]).decode().replace('"version": 1', '"version": 99')
    np.savez(tmp_path / "future.npz", **dict(data, header=np.frombuffer(header.encode(), np.uint8)))
    with pytest.raises(ScanError, match="version 99"):
        read_scan(tmp_path / "future.npz")
    np.savez(tmp_path / "offsets.npz", **dict(data, profile_offsets=data["profile_offsets"][::-1]))
    with pytest.raises(ScanError, match="offsets"):
        read_scan(tmp_path / "offsets.npz")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_messy_joint_logs_round_trip_and_interpolate(tmp_path_factory, data):
    """Duplicates, jitter, out-of-order samples and gaps: the file keeps them as logged; cleaning sorts and
    merges them; interpolation follows the true motion; times inside a gap are flagged."""
    seed = data.draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    n = data.draw(st.integers(20, 200))
    t = np.sort(rng.uniform(0.0, 2.0, n))
    t[0], t[-1] = 0.0, 2.0
    jitter = data.draw(st.floats(0.0, 0.002))
    stamps = t + rng.normal(0.0, jitter, n)
    duplicate = rng.random(n) < data.draw(st.floats(0.0, 0.3))
    order = rng.permutation(np.concatenate([np.arange(n), np.flatnonzero(duplicate)]))
    log = JointLog("S1", stamps[order], np.column_stack([np.sin(stamps), np.cos(stamps)])[order])
    scan = Scan.from_profiles(0, [0.5], [(np.zeros(1), np.full(1, 0.1))], [log])
    path = write_scan(scan, tmp_path_factory.mktemp("log") / "s.npz")
    back = read_scan(path).joint_log("S1")
    np.testing.assert_array_equal(back.t, log.t)  # as logged, order and duplicates kept
    clean = back.cleaned()
    assert np.all(np.diff(clean.t) > 0)
    assert set(clean.t) == set(log.t)
    query = np.linspace(clean.t[0], clean.t[-1], 50)

    class Cell2:  # the two positioner axes only
        home = np.zeros(2)

        @staticmethod
        def group(name):
            from types import SimpleNamespace
            return SimpleNamespace(dof=2, start=0, stop=2, indices=range(2))

    q, gap = joints_at(scan, Cell2, query, ["S1"], max_gap=0.05)
    ok = ~gap
    dt = np.diff(clean.t).max(initial=0)
    assert gap.any() == (dt > 0.05) or not ok.all()
    # linear interpolation of sin between samples at most max_gap apart: error <= gap^2 / 8
    np.testing.assert_allclose(q[ok, 0], np.sin(query[ok]), atol=0.05**2 / 8 + 1e-12)


def test_ply_round_trip(tmp_path):
    points = np.random.default_rng(1).normal(size=(500, 3)) * 0.01
    path = write_ply(points, tmp_path / "cloud.ply")
    np.testing.assert_allclose(read_ply(path), points, atol=1e-12)
    with pytest.raises(ScanError):
        write_ply(np.full((3, 3), np.nan), tmp_path / "bad.ply")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.ply"]


# ----- registration ------------------------------------------------------------------------------------


def test_registration_puts_every_sample_at_its_moment(cell):
    scan, truth = synthetic_scan(cell, latency=0.02)
    cloud = register(scan, cell)
    assert cloud.frame == "S1.tcp" and len(cloud.points) == len(truth)
    # the joint log is sampled every 8 ms: linear interpolation of the smooth motion is good to ~1e-5 m
    assert np.abs(cloud.points - truth).max() < 2e-5
    errors = [np.abs(register(scan, cell, latency=lat).points - truth).max() for lat in (0.02, 0.0, -0.03)]
    assert errors[0] < errors[1] < errors[2]
    assert errors[2] > 5e-4


def test_registration_refuses_what_it_cannot_register(cell):
    scan, _ = synthetic_scan(cell)
    short = [JointLog(g.group, g.t[g.t < 0.5], g.q[g.t < 0.5]) for g in scan.joint_logs]
    with pytest.raises(ScanError, match="does not cover the scan"):
        register(Scan(scan.layer, scan.t, scan.offsets, scan.x, scan.z, short), cell)
    with pytest.raises(ScanError, match="no joint log of group S1"):
        register(Scan(scan.layer, scan.t, scan.offsets, scan.x, scan.z, scan.joint_logs[:1]), cell)
    with pytest.raises(ScanError, match="every sample is NaN"):
        register(Scan(scan.layer, scan.t, scan.offsets, np.full(scan.n_samples, np.nan), scan.z, scan.joint_logs), cell)
    with pytest.raises(ScanError, match="outside the sensor's window"):
        register(Scan(scan.layer, scan.t, scan.offsets, scan.x, scan.z + 0.2, scan.joint_logs), cell)
    with pytest.raises(ScanError, match="empty"):
        register(Scan(3, np.zeros(0), np.zeros(1, np.int64), np.zeros(0), np.zeros(0), scan.joint_logs), cell)
    # a gap in a log drops the profiles inside it and keeps the rest
    log = scan.joint_logs[0]
    holed = JointLog(log.group, log.t[(log.t < 0.3) | (log.t > 0.5)], log.q[(log.t < 0.3) | (log.t > 0.5)])
    cloud = register(Scan(scan.layer, scan.t, scan.offsets, scan.x, scan.z, (holed, scan.joint_logs[1]),
                          latency=scan.latency), cell)
    captured = scan.t - scan.latency
    np.testing.assert_array_equal(cloud.dropped, (captured > 0.3 - 0.008) & (captured < 0.5 + 0.008))
    assert np.isnan(cloud.X_FC[cloud.dropped]).all() and not np.isnan(cloud.points).any()


def test_sensor_window_and_fan():
    sensor = LaserSensor()
    assert sensor.apex == pytest.approx(-0.055)
    half_line = lambda z: (z - sensor.apex) * np.tan(sensor.half_angle)  # noqa: E731
    assert 2 * half_line(0.065) == pytest.approx(0.040) and 2 * half_line(0.125) == pytest.approx(0.060)
    x = np.array([0.0, 0.0, 0.0, 0.026, 0.024, np.nan])
    z = np.array([0.064, 0.095, 0.126, 0.095, 0.095, 0.095])
    np.testing.assert_array_equal(sensor.in_window(x, z), [False, True, False, False, True, False])


# ----- profile, cleaning, metrics -----------------------------------------------------------------------


def bead_cloud(layer, deviation, rng, width=4e-3, crown=0.8e-3, spacing=0.1e-3):
    """Points on a crowned bead over the layer's curve, top at the target + deviation(s)."""
    frame = PathFrame(layer)
    s = np.arange(0.0, frame.length, spacing)
    d = np.linspace(-width / 2, width / 2, 41)
    S, D = np.meshgrid(s, d, indexing="ij")
    p, n = frame.at(S.ravel())
    b = np.cross(n, np.gradient(frame.points, axis=0)[np.clip(np.rint(S.ravel() / frame.s[1]).astype(int), 0, len(frame.s) - 1)])
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    e = deviation(S.ravel()) - crown * (2 * D.ravel() / width) ** 2
    return p + D.ravel()[:, None] * b + e[:, None] * n + rng.normal(0, 0.01e-3, (S.size, 3))


def test_profile_follows_the_top_of_a_known_bead_and_flags_edges():
    layer = straight_layer()
    rng = np.random.default_rng(0)
    truth = lambda s: 0.5e-3 * np.sin(2 * np.pi * s / 0.03)  # noqa: E731
    profile = profile_from_points(bead_cloud(layer, truth, rng), layer, settings=ScanSettings(level_plate=False))
    assert profile.valid.all() and np.isfinite(profile.height).all()
    np.testing.assert_allclose(profile.deviation, truth(profile.s), atol=0.06e-3)
    np.testing.assert_array_equal(profile.edge, (profile.s < 7.5e-3) | (profile.s > layer.length - 7.5e-3))
    np.testing.assert_allclose(profile.top_points[:, 2], profile.height)


def test_outlier_removal_takes_out_spatter():
    layer = straight_layer()
    rng = np.random.default_rng(2)
    surface = bead_cloud(layer, lambda s: np.zeros_like(s), rng)
    frame = PathFrame(layer)
    spatter = frame.at(rng.uniform(0, layer.length, 300))[0] + [0, 0, 1] * rng.uniform(1e-3, 8e-3, (300, 1))
    blob = frame.at(np.full(40, 0.03))[0] + rng.normal(0, 0.1e-3, (40, 3)) + [0, 0, 3e-3]
    cloud = np.vstack([surface, spatter, blob])
    keep = inliers(cloud, CleaningSettings())
    assert keep[: len(surface)].mean() > 0.99
    assert keep[len(surface):].mean() < 0.02
    noisy = profile_from_points(cloud, layer, settings=ScanSettings(level_plate=False, cleaning=None, top="max",
                                                                     max_offset=0.02))
    clean = profile_from_points(cloud, layer, settings=ScanSettings(level_plate=False, top="max"))
    assert np.abs(noisy.deviation).max() > 1e-3 > 0.1e-3 > np.abs(clean.deviation).max()


def test_metrics_match_hand_computed_values():
    layer = straight_layer(z=10e-3)
    s = np.array([1, 5, 20, 30, 40, 60, 64]) * 1e-3
    heights = np.array([11.0, 9.0, 10.2, 9.8, 10.0, 8.0, np.nan]) * 1e-3
    profile = HeightProfile.from_heights(layer, s, heights)
    m = profile.metrics()
    h = heights[:6] / MM
    core = h[[2, 3, 4]]
    assert profile.valid.tolist() == [True] * 6 + [False]
    assert profile.edge.tolist() == [True, True, False, False, False, True, True]
    assert profile.height[-1] == pytest.approx(8e-3)  # the invalid end is filled, not NaN
    assert m.mean / MM == pytest.approx(h.mean()) and m.std / MM == pytest.approx(h.std())
    assert m.rmse / MM == pytest.approx(np.sqrt(np.mean((h - 10.0) ** 2)))
    assert m.mean_core / MM == pytest.approx(10.0) and m.std_core / MM == pytest.approx(core.std())
    assert m.rmse_core / MM == pytest.approx(np.sqrt(np.mean((core - 10.0) ** 2)))
    assert (m.bins, m.bins_core) == (6, 3)


def test_path_coordinates_on_a_tilted_curved_layer():
    """Non-planar: a quarter arc whose build direction leans; coordinates agree with a brute-force
    projection, and heights are measured along the local build direction."""
    a = np.linspace(0, np.pi / 2, 80)
    r = 0.04
    points = np.column_stack([r * np.cos(a), r * np.sin(a), 0.01 + 0.005 * a])
    lean = np.radians(20) * a / a[-1]
    radial = np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])
    normals = np.cos(lean)[:, None] * [0, 0, 1] + np.sin(lean)[:, None] * radial
    layer = Layer(5, points, normals, np.full(80, 2e-3))
    frame = PathFrame(layer)
    rng = np.random.default_rng(3)
    s_true = rng.uniform(0.005, frame.length - 0.005, 400)
    d_true, e_true = rng.uniform(-2e-3, 2e-3, 400), rng.uniform(-3e-3, 3e-3, 400)
    c, n = frame.at(s_true)
    i = np.clip(np.rint(s_true / frame.s[1]).astype(int), 0, len(frame.s) - 1)
    p = c + d_true[:, None] * frame.across[i] + e_true[:, None] * n
    s, d, e, _ = frame.coordinates(p)
    np.testing.assert_allclose(s, s_true, atol=2e-5)
    np.testing.assert_allclose(d, d_true, atol=2e-5)
    np.testing.assert_allclose(e, e_true, atol=2e-5)
    profile = profile_from_points(bead_cloud(layer, lambda s: np.full_like(s, 0.4e-3), rng), layer,
                                  settings=ScanSettings(level_plate=False))
    np.testing.assert_allclose(profile.deviation, 0.4e-3, atol=0.05e-3)


def test_plate_levelling_removes_a_tilted_plate():
    layer = straight_layer()
    rng = np.random.default_rng(4)
    bead = bead_cloud(layer, lambda s: np.zeros_like(s), rng)
    xy = rng.uniform(-0.04, 0.04, (20000, 2))
    xy = xy[np.abs(xy[:, 1]) > 8e-3]
    plate = np.column_stack([xy, np.zeros(len(xy))])
    cloud = np.vstack([bead, plate])
    tilt = np.radians(0.5)
    R = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]])
    tilted = cloud @ R.T + [0, 0, 0.3e-3]
    flat = profile_from_points(tilted, layer, settings=ScanSettings(level_plate=False))
    level = profile_from_points(tilted, layer)
    assert level.info["plate_levelled"] and level.info["plate_tilt_deg"] == pytest.approx(0.5, abs=0.02)
    assert np.abs(flat.deviation).max() > 0.2e-3
    assert np.abs(level.deviation).max() < 0.05e-3


def test_wrong_layer_and_unseen_layer_are_errors(cell):
    layer = straight_layer(index=4)
    rng = np.random.default_rng(5)
    low = bead_cloud(layer, lambda s: np.full_like(s, -8e-3), rng)
    with pytest.raises(ScanError, match="another layer"):
        profile_from_points(low, layer, settings=ScanSettings(level_plate=False))
    with pytest.raises(ScanError, match="does not see this layer"):
        profile_from_points(low + [0, 0.05, 0], layer, settings=ScanSettings(level_plate=False))
    short = bead_cloud(layer, lambda s: np.zeros_like(s), rng)
    with pytest.raises(ScanError, match="bins along the path"):
        profile_from_points(short[short[:, 0] < -0.01], layer, settings=ScanSettings(level_plate=False))
    scan, _ = synthetic_scan(cell)
    with pytest.raises(ScanError, match="scan of layer 3 given for layer 4"):
        height_profile(scan, cell, layer)


def test_icp_recovers_a_known_offset():
    box = trimesh.creation.box(extents=(0.065, 0.004, 0.05))
    box.apply_translation((0, 0, 0.025))
    points, faces = trimesh.sample.sample_surface_even(box, 20000, seed=1)
    keep = box.face_normals[faces][:, 2] > -0.5  # no bottom: the plate hides it
    points, on_top = points[keep], box.face_normals[faces[keep]][:, 2] > 0.5
    angle = np.radians(1.0)
    X = np.eye(4)
    X[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    X[:3, 3] = (1.0e-3, -0.5e-3, 0.8e-3)
    moved = points @ X[:3, :3].T + X[:3, 3]
    result = distance_to_cad(moved, box)
    assert result.mean < 0.02e-3 and result.max < 0.1e-3
    np.testing.assert_allclose(result.transform @ X, np.eye(4), atol=1e-4)
    bumped = moved.copy()
    bumped[np.flatnonzero(on_top)[:10]] += [0, 0, 5e-3]  # a few top points 5 mm too high
    assert distance_to_cad(bumped, box).max > 4e-3


def test_plate_fit_is_repeatable_on_the_same_points():
    """open3d's RANSAC is threaded; the refined plane must still be a function of the points alone (the
    closed loop's resume gives identical results only then)."""
    from waamopt.scanning.clean import fit_plate

    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-0.1, 0.1, 30000), rng.uniform(-0.1, 0.1, 30000),
                              0.0005 + 2e-4 * rng.standard_normal(30000)])
    points[:3000, 2] += rng.uniform(0.002, 0.01, 3000)  # a bead on the plate
    planes = {(tuple(p.normal), p.offset, p.inliers) for p in (fit_plate(points) for _ in range(30))}
    assert len(planes) == 1
    (normal, offset, _), = planes
    assert abs(normal[2]) > 0.9999 and abs(offset + 0.0005) < 2e-5


def test_the_stream_spike_test_removes_a_run_of_spatter_and_keeps_a_real_slope():
    from waamopt.scanning.profile import spike_mask
    from waamopt.scanning.stream import STREAM_SETTINGS as st

    centres = np.arange(31) * st.bin_width
    slope = 0.03 * centres / st.bin_width * 1e-3  # a real top rising 0.03 mm per bin: nothing to remove
    valid = np.ones(len(centres), dtype=bool)
    assert not spike_mask(centres, slope, valid, st.spike, st.spike_window).any()
    for run in (1, 2, 3):  # blobs on neighbouring profiles: up to 1.5 mm of path 4 mm too high
        tops = slope.copy()
        tops[14:14 + run] += 4e-3
        np.testing.assert_array_equal(spike_mask(centres, tops, valid, st.spike, st.spike_window),
                                      np.isin(np.arange(len(centres)), np.arange(14, 14 + run)))


def test_the_scan_window_follows_where_the_top_is_expected():
    """A top 7 mm above the plan is 'another layer' to a window around the planned top; expected there (what
    was measured below plus what was welded), the same points give the true top."""
    layer = straight_layer(index=4)
    high = bead_cloud(layer, lambda s: np.full_like(s, 7e-3), np.random.default_rng(6))
    settings = ScanSettings(level_plate=False)
    with pytest.raises(ScanError, match="another layer"):
        profile_from_points(high, layer, settings=settings)
    profile = profile_from_points(high, layer, settings=settings, expected=7.5e-3)
    assert np.median(profile.deviation[profile.valid]) == pytest.approx(7e-3, abs=0.1e-3)
    with pytest.raises(ScanError, match="from where it was expected"):  # expected far below: refused again
        profile_from_points(high, layer, settings=settings, expected=-2e-3)
    with pytest.raises(InvalidInput, match="not finite"):
        profile_from_points(high, layer, settings=settings, expected=float("nan"))
