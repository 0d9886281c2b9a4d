"""Retiming (JointPath + SpeedProfile -> Trajectory): limits on a dense sampling, speed tracking, real
relative torch speed by FK, shortfall, moves, interpolation, the derating loop, bad input."""

import re
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings as hsettings, strategies as st

from waamopt.errors import InvalidInput, WaamError
from waamopt.paths import JointPath, SpeedProfile
from waamopt.retiming import RetimingSettings, retime, relative_speed, verify
from weld_examples import example_weld_path, piecewise_speeds

TOL = 0.01  # relative tolerance on limits and commanded speed
EDGE = 3e-3  # m: the tests' own transition distance around speed changes and ends (plus the ramp length)


# ---------------------------------------------------------------- helpers written for the tests only
def moving_indices(cell, path):
    return [i for g in path.groups for i in cell.group(g).indices]


def finite_difference_ratios(cell, trajectory):
    """Max |dq/dt|/vmax and |d2q/dt2|/amax of the moving joints from the sampled positions alone."""
    idx = moving_indices(cell, trajectory.path)
    t, q = trajectory.t, trajectory.q[:, idx]
    dt = np.diff(t)
    qd = np.diff(q, axis=0) / dt[:, None]
    qdd = np.diff(qd, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]
    return (np.abs(qd) / cell.max_velocity[idx]).max(), (np.abs(qdd) / cell.max_acceleration[idx]).max(), qd


def path_acceleration_floor(cell, path):
    """m/s^2: a path acceleration every moving joint allows at low speed (from finite differences of q(s))."""
    idx = moving_indices(cell, path)
    dq = np.abs(np.gradient(path.q[:, idx], path.s, axis=0)).max(axis=0)
    return float(np.min(cell.max_acceleration[idx] / np.maximum(dq, 1e-12)))


def away_from_transitions(trajectory, speeds, cell):
    """Mask of dense samples farther than EDGE + the time-optimal ramp length from every break and end."""
    a = path_acceleration_floor(cell, trajectory.path)
    v = np.r_[0.0, speeds.speeds, 0.0]
    ramps = EDGE + np.abs(np.diff(v**2)) / (2 * a)
    s_rel = trajectory.s - trajectory.path.s[0]
    return np.all(np.abs(s_rel[:, None] - speeds.breaks[None, :]) >= ramps[None, :], axis=1)


def assert_limits(cell, trajectory, factor=1.0):
    ratio_v, ratio_a, qd_fd = finite_difference_ratios(cell, trajectory)
    assert ratio_v <= factor * (1 + TOL), ratio_v
    assert ratio_a <= factor * (1 + TOL), ratio_a
    # the stored velocities are the derivative of the stored positions: the secant slope and the mean of
    # the end slopes differ by at most dt * max|qdd| / 4 (here bounded with the allowed acceleration)
    idx = moving_indices(cell, trajectory.path)
    qd_mid = 0.5 * (trajectory.qd[1:] + trajectory.qd[:-1])[:, idx]
    bound = 0.25 * np.diff(trajectory.t)[:, None] * factor * (1 + TOL) * cell.max_acceleration[idx]
    assert np.all(np.abs(qd_fd - qd_mid) <= bound + 1e-9)
    report = trajectory.report
    assert report.velocity_ratio <= factor * (1 + TOL) and report.acceleration_ratio <= factor * (1 + TOL)
    assert report.velocity_ratio == pytest.approx(ratio_v, rel=0.02, abs=1e-3)


def assert_at_rest_at_ends(trajectory):
    assert trajectory.sd[0] == 0 and trajectory.sd[-1] == pytest.approx(0, abs=1e-12)
    assert np.abs(trajectory.qd[0]).max() < 1e-12 and np.abs(trajectory.qd[-1]).max() < 1e-9
    np.testing.assert_allclose(trajectory.q[0], trajectory.path.q[0], atol=1e-12)
    np.testing.assert_allclose(trajectory.q[-1], trajectory.path.q[-1], atol=1e-9)


def approach_path(cell, layer=3):
    """An R1 move from its zero pose to the welding pose through two offset waypoints (s a 0..1 parameter)."""
    q0 = cell.home.copy()
    q0[:6] = 0.0
    q1 = cell.home.copy()
    q1[:6] = np.radians([-20.8, 50.5, 28.7, 23.8, -67.7, -93.1])
    q = np.array([q0 + (q1 - q0) * a for a in (0.0, 0.3, 0.7, 1.0)])
    q[1, 1] += 0.2
    q[2, 2] -= 0.2
    return JointPath("move", layer, np.linspace(0.0, 1.0, 4), q, ("R1",))


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def weld(cell):
    return example_weld_path(cell, n_samples=65)


@pytest.fixture(scope="module")
def weld_speeds(weld):
    return piecewise_speeds(weld.s[-1], [0.008, 0.012, 0.005, 0.02, 0.01, 0.007])


@pytest.fixture(scope="module")
def weld_trajectory(cell, weld, weld_speeds):
    return retime(weld, cell, weld_speeds)


# ---------------------------------------------------------------- the example path is honest
def test_example_weld_path_is_honest(cell, weld):
    assert weld.groups == ("R1", "S1") and cell.within_limits(weld.q).all()
    # s is the relative arclength: chord lengths of the torch point in the part frame by FK match ds
    X_WT, X_WS = cell.pose(weld.q, "R1.torch"), cell.pose(weld.q, "S1.tcp")
    p_ST = np.einsum("kji,kj->ki", X_WS[:, :3, :3], X_WT[:, :3, 3] - X_WS[:, :3, 3])
    chord = np.linalg.norm(np.diff(p_ST, axis=0), axis=1)
    np.testing.assert_allclose(chord, np.diff(weld.s), rtol=2e-3)
    assert 0.1 < weld.s[-1] < 0.5
    # R2 is parked
    assert np.ptp(weld.q[:, 6:12], axis=0).max() == 0


# ---------------------------------------------------------------- weld paths
def test_weld_limits_hold_on_dense_sampling(cell, weld_trajectory):
    assert_limits(cell, weld_trajectory)
    assert np.max(np.diff(weld_trajectory.t)) <= 2e-3 + 1e-12
    assert np.all(np.isin(weld_trajectory.grid_t, weld_trajectory.t))  # every gridpoint time is sampled
    # joints of the parked group do not move
    assert np.ptp(weld_trajectory.q[:, 6:12], axis=0).max() == 0


def test_weld_speed_follows_piecewise_command(cell, weld_trajectory, weld_speeds):
    tr = weld_trajectory
    command = weld_speeds.at(tr.s - tr.path.s[0])
    far = away_from_transitions(tr, weld_speeds, cell)
    assert far.mean() > 0.8  # most of the path is checked
    np.testing.assert_allclose(tr.sd[far], command[far], rtol=TOL)
    assert np.all(tr.sd <= command * (1 + 1e-6))  # never faster than commanded, transitions included
    assert tr.report.speed_error < TOL and tr.report.overspeed < 1e-6
    np.testing.assert_array_equal(tr.shortfall, np.zeros(6))
    # each segment takes about its length over its speed (ends: start/stop ramps are short)
    durations = np.diff(np.interp(weld_speeds.breaks, tr.s - tr.path.s[0], tr.t))
    np.testing.assert_allclose(durations, np.diff(weld_speeds.breaks) / weld_speeds.speeds, rtol=0.02)
    assert tr.duration == pytest.approx(np.sum(np.diff(weld_speeds.breaks) / weld_speeds.speeds), rel=0.01)
    assert_at_rest_at_ends(tr)


def test_relative_torch_speed_by_fk_matches_path_speed(cell, weld_trajectory):
    tr = weld_trajectory
    v = relative_speed(tr, cell)
    moving = tr.sd > 1e-4
    np.testing.assert_allclose(v[moving], tr.sd[moving], rtol=0.02)
    # relative_speed itself against finite differences of the torch position in the part frame
    X_WT, X_WS = cell.pose(tr.q, "R1.torch"), cell.pose(tr.q, "S1.tcp")
    p_ST = np.einsum("kji,kj->ki", X_WS[:, :3, :3], X_WT[:, :3, 3] - X_WS[:, :3, 3])
    v_fd = np.linalg.norm(np.diff(p_ST, axis=0), axis=1) / np.diff(tr.t)
    v_mid = 0.5 * (v[1:] + v[:-1])
    steady = moving[1:] & moving[:-1] & (np.abs(np.diff(tr.sd)) < 1e-3 * tr.sd[1:])  # not inside a ramp
    assert steady.mean() > 0.95
    np.testing.assert_allclose(v_fd[steady], v_mid[steady], rtol=0.005)


def test_relative_speed_sees_a_dishonest_s(cell, weld, weld_speeds):
    # the same joint path with s stretched by 20 %: ds/dt follows the command but the torch is 20 % slower
    stretched = JointPath("weld", 0, weld.s * 1.2, weld.q, weld.groups)
    speeds = SpeedProfile(weld_speeds.breaks * 1.2, weld_speeds.speeds)
    tr = retime(stretched, cell, speeds)
    mask = tr.sd > 1e-3
    ratio = relative_speed(tr, cell)[mask] / tr.sd[mask]
    assert np.median(ratio) == pytest.approx(1 / 1.2, rel=0.01)


@pytest.mark.parametrize("kind", ["weld", "scan"])
def test_constant_speed_and_default_profile_from_path(cell, weld, kind):
    speeds = SpeedProfile.constant(weld.s[-1], 0.01)
    path = JointPath(kind, 2, weld.s + 0.05, weld.q, weld.groups, speeds=speeds)  # s need not start at 0
    tr = retime(path, cell)  # the profile comes from the path
    assert tr.s[0] == pytest.approx(0.05) and tr.s[-1] == pytest.approx(0.05 + weld.s[-1])
    far = away_from_transitions(tr, speeds, cell)
    np.testing.assert_allclose(tr.sd[far], 0.01, rtol=TOL)
    assert tr.duration == pytest.approx(weld.s[-1] / 0.01, rel=0.005)
    assert_limits(cell, tr)
    assert_at_rest_at_ends(tr)


def test_command_too_fast_gives_shortfall_and_limits_hold(cell):
    path = example_weld_path(cell, n_samples=65, s1_turn_deg=180.0)
    speeds = piecewise_speeds(path.s[-1], [0.01, 1.5, 0.01])
    tr = retime(path, cell, speeds)
    assert_limits(cell, tr)
    assert tr.shortfall[0] == 0 and tr.shortfall[2] == 0
    assert tr.shortfall[1] > 0.1
    middle = (tr.s - path.s[0] > speeds.breaks[1]) & (tr.s - path.s[0] < speeds.breaks[2])
    assert tr.sd[middle].max() < 1.5 and 1.5 - tr.shortfall[1] < tr.sd[middle].max()
    # as fast as allowed: a joint limit binds on the fast segment
    assert max(tr.report.velocity_ratio, tr.report.acceleration_ratio) > 0.9
    # the slow segments still follow their command
    far = away_from_transitions(tr, speeds, cell) & ~middle
    np.testing.assert_allclose(tr.sd[far], 0.01, rtol=TOL)
    assert_at_rest_at_ends(tr)


@hsettings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.floats(0.003, 0.03), min_size=1, max_size=12), st.integers(20, 200))
def test_any_piecewise_profile_is_never_exceeded(cell, speeds_list, n_samples):
    path = example_weld_path(cell, n_samples=n_samples, dense=10)
    speeds = piecewise_speeds(path.s[-1], speeds_list)
    tr = retime(path, cell, speeds)
    assert np.all(tr.sd <= speeds.at(tr.s - path.s[0]) * (1 + 1e-6))
    assert tr.report.within(tolerance=TOL)
    assert tr.report.speed_error < TOL
    assert np.all(tr.shortfall == 0)


def test_verify_reports_a_profile_that_is_not_followed(cell, weld_trajectory, weld):
    other = SpeedProfile.constant(weld.s[-1], 0.02)
    report = verify(weld_trajectory, cell, other)
    assert report.speed_error > 0.3  # the trajectory runs at 5..20 mm/s, not 20
    slower = SpeedProfile.constant(weld.s[-1], 0.004)
    assert verify(weld_trajectory, cell, slower).overspeed > 1.0
    with pytest.raises(InvalidInput, match="m long"):
        verify(weld_trajectory, cell, SpeedProfile.constant(weld.s[-1] * 1.1, 0.01))


# ---------------------------------------------------------------- the parametrization and at(t)
def test_at_interpolates_and_matches_toppra_const_accel(cell, weld_trajectory):
    import toppra

    tr = weld_trajectory
    assert tr.at(0.0).shape == (cell.n_joints,) and tr.at([0.0, 1.0]).shape == (2, cell.n_joints)
    np.testing.assert_allclose(tr.at(0.0), tr.path.q[0], atol=1e-12)
    np.testing.assert_allclose(tr.at(tr.duration), tr.path.q[-1], atol=1e-9)
    np.testing.assert_allclose(tr.at(tr.t[::97]), tr.q[::97], atol=1e-12)
    # between dense samples at(t) stays within dt^2 max|qdd| / 8 of the linear interpolation of neighbours
    t_mid = 0.5 * (tr.t[1:] + tr.t[:-1])
    lin = 0.5 * (tr.q[1:] + tr.q[:-1])
    bound = np.diff(tr.t)[:, None] ** 2 * (1 + TOL) * cell.max_acceleration / 8
    assert np.all(np.abs(tr.at(t_mid) - lin) <= bound + 1e-12)
    assert np.abs(tr.at(t_mid) - lin).max() > 0  # and it is not the linear interpolation itself
    # the path passes through the input samples: at the time the path reaches s_i, q = q_i
    t_i = np.interp(tr.path.s[5:60:6], tr.s, tr.t)
    np.testing.assert_allclose(tr.at(t_i), tr.path.q[5:60:6], atol=1e-6)
    # toppra's own ParametrizeConstAccel (slow, per-sample loop) as the reference
    idx = list(tr.moving)
    reference = toppra.ParametrizeConstAccel(toppra.SplineInterpolator(tr.path.s, tr.path.q[:, idx]),
                                             tr.grid, tr.grid_sd)
    assert reference.duration == pytest.approx(tr.duration, rel=1e-12)
    t = np.linspace(0, tr.duration, 301)
    q, qd, qdd = tr.evaluate(t)
    np.testing.assert_allclose(reference(t), q[:, idx], atol=1e-10)
    np.testing.assert_allclose(reference(t, 1), qd[:, idx], atol=1e-10)
    np.testing.assert_allclose(reference(t, 2), qdd[:, idx], atol=1e-7)


# ---------------------------------------------------------------- moves
def test_move_starts_and_ends_at_rest_within_scaled_limits(cell):
    path = approach_path(cell)
    tr = retime(path, cell)
    assert tr.shortfall.shape == (0,) and tr.speeds is None
    assert_at_rest_at_ends(tr)
    assert_limits(cell, tr, factor=0.3)
    # time-optimal for the scaled limits: some joint uses (nearly) its share
    assert max(tr.report.velocity_ratio, tr.report.acceleration_ratio) > 0.27
    # the reported peak acceleration is what the positions show (second differences, ~4 samples per interval)
    assert tr.report.acceleration_ratio == pytest.approx(finite_difference_ratios(cell, tr)[1], rel=0.05)
    assert np.ptp(tr.q[:, 6:], axis=0).max() == 0  # R2 and S1 stay
    faster = retime(path, cell, settings=RetimingSettings(move_speed_factor=0.6))
    assert faster.duration < 0.8 * tr.duration
    assert_limits(cell, faster, factor=0.6)


def test_tiny_and_two_sample_moves(cell):
    q0 = cell.home.copy()
    q1 = q0.copy()
    q1[12:] += [1e-3, -2e-3]
    tr = retime(JointPath("move", -1, [0.0, 1.0], [q0, q1], ("S1",)), cell)
    assert_at_rest_at_ends(tr)
    assert_limits(cell, tr, factor=0.3)
    # rest to rest along a line at the acceleration limit: T = 2 sqrt(d / a) for the slowest axis
    expected = max(2 * np.sqrt(2e-3 / (0.3 * 15.0)), 2 * np.sqrt(1e-3 / (0.3 * 10.0)))
    assert tr.duration == pytest.approx(expected, rel=0.08)


def test_derating_loop_and_its_error(cell):
    path = approach_path(cell)
    coarse = RetimingSettings(move_gridpoints=10, derate=1.0)
    tr = retime(path, cell, settings=coarse)  # overshoots between the 10 gridpoints, derates once
    assert tr.attempts >= 2 and tr.acceleration_scale < 0.3
    assert_limits(cell, tr, factor=0.3)
    with pytest.raises(WaamError, match=r"move path \(layer 3\).*R1\.\w+.*acceleration"):
        retime(path, cell, settings=replace(coarse, max_attempts=1))


def test_the_derating_error_names_settings_the_files_have(cell):
    """Its advice names keys a user can set (issue 15, item 13): the part file's and the problem file's."""
    from waamopt.part import PartSpec
    from waamopt.problem import PlanningSpec

    with pytest.raises(WaamError) as failure:
        retime(approach_path(cell), cell, settings=RetimingSettings(move_gridpoints=10, derate=1.0, max_attempts=1))
    message = str(failure.value)
    part_keys = re.findall(r"(\w+) \(part file\)", message)
    problem_keys = re.findall(r"planning\.(\w+) \(problem file\)", message)
    assert part_keys and problem_keys
    assert set(part_keys) <= set(PartSpec.model_fields) and set(problem_keys) <= set(PlanningSpec.model_fields)


# ---------------------------------------------------------------- bad input
def fake_path(weld, **changes):
    fields = dict(kind="weld", layer=7, s=weld.s, q=weld.q, groups=weld.groups, speeds=None)
    fields.update(changes)
    return SimpleNamespace(**fields)


def test_bad_paths(cell, weld, weld_speeds):
    with pytest.raises(InvalidInput):
        JointPath("weld", 0, [0.0], weld.q[:1], ("R1",))
    with pytest.raises(InvalidInput):
        JointPath("weld", 0, [], np.zeros((0, cell.n_joints)), ("R1",))
    q_nan = weld.q.copy()
    q_nan[10, 3] = np.nan
    with pytest.raises(InvalidInput):
        JointPath("weld", 0, weld.s, q_nan, weld.groups)
    # retime checks its input itself, whatever built the path
    for bad in (dict(q=q_nan), dict(s=weld.s[:1], q=weld.q[:1]), dict(s=np.zeros(0), q=np.zeros((0, 14))),
                dict(q=weld.q[:, :8]), dict(s=weld.s[::-1].copy()), dict(kind="hover"), dict(groups=()),
                dict(groups=("R1", "S9"))):
        with pytest.raises(InvalidInput):
            retime(fake_path(weld, **bad), cell, weld_speeds)
    s_nan = weld.s.copy()
    s_nan[3] = np.nan
    with pytest.raises(InvalidInput, match="non-finite"):
        retime(fake_path(weld, s=s_nan), cell, weld_speeds)
    q_r2 = weld.q.copy()
    q_r2[:, 7] += np.linspace(0, 0.01, len(q_r2))
    with pytest.raises(InvalidInput, match="R2.L"):
        retime(JointPath("weld", 0, weld.s, q_r2, weld.groups), cell, weld_speeds)
    still = JointPath("move", 0, [0.0, 0.5, 1.0], np.tile(cell.home, (3, 1)), ("R1",))
    with pytest.raises(InvalidInput, match="do not move"):
        retime(still, cell)


def test_bad_speed_profiles(cell, weld):
    length = weld.s[-1] - weld.s[0]
    for speeds in ([0.01, 0.0], [0.01, -0.01], [0.01, np.nan]):
        with pytest.raises(InvalidInput):
            piecewise_speeds(length, speeds)
    with pytest.raises(InvalidInput, match="weld path needs a speed profile"):
        retime(weld, cell)
    with pytest.raises(InvalidInput, match="m long"):
        retime(weld, cell, SpeedProfile.constant(length * 1.001, 0.01))
    with pytest.raises(InvalidInput, match="m long"):
        retime(weld, cell, SpeedProfile.constant(length * 0.99, 0.01))
    tr = retime(weld, cell, SpeedProfile.constant(length * (1 + 5e-7), 0.01))  # within 1e-6 relative
    assert tr.duration > 0
    with pytest.raises(InvalidInput, match="no speed profile"):
        retime(approach_path(cell), cell, SpeedProfile.constant(1.0, 0.1))


def test_bad_settings():
    for bad in (dict(derate=0.0), dict(derate=1.2), dict(sample_period=0.0), dict(move_speed_factor=-1),
                dict(max_attempts=0), dict(grid_spacing=np.nan), dict(min_gridpoints=500, max_gridpoints=100)):
        with pytest.raises(InvalidInput):
            RetimingSettings(**bad)

