"""Torch speed update: QP in u = ln v (fast OSQP path vs cvxpy/Clarabel vs a dense KKT solve), the paper's direct
inversion, gaps, edges, caps, infeasibility, residual bookkeeping over layers, and the continuous controller."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from waamopt.errors import InfeasibleSpeed, InvalidInput
from waamopt.paths import SpeedProfile
from waamopt.process import deposition_model
from waamopt.speed import (
    METHODS,
    AccelerationCap,
    SegmentedLayer,
    SegmentFlag,
    SpeedCaps,
    SpeedSettings,
    SpeedUpdateInput,
    SpeedUpdater,
    build_speed_qp,
    direct_inversion,
    solve_speed_update,
)
from waamopt.speed.continuous import (
    ContinuousSettings,
    ContinuousSpeedController,
    LookAheadBuffer,
)
from waamopt.units import MM

MODEL = deposition_model("ER4043", 100)
DH = 2.34e-3  # m, the paper's wall: 5 mm/s at 100 ipm
V_NOM = MODEL.speed_mm_s(DH / MM) * MM  # m/s
CAPS = SpeedCaps(V_NOM / 1.5, min(2 * V_NOM, 0.02), 0.02)
WALL = SegmentedLayer.uniform(0.065, 40)
SPEED_RTOL = 1e-5  # fast path vs reference, relative speed


def wall_input(heights, caps=CAPS, layer=WALL, **kw):
    return SpeedUpdateInput(layer, np.asarray(heights, dtype=float), DH, caps, **kw)


def flat(layer=WALL, level=0.02):
    return np.full(layer.n, level)


def accel_ok(update, caps, layer, rtol=1e-6):
    v = update.speeds
    c = 2 * caps.acceleration * 0.5 * (layer.lengths[1:] + layer.lengths[:-1])
    return np.all(np.abs(v[1:] ** 2 - v[:-1] ** 2) <= c * (1 + rtol) + 1e-15)


# --- values ---------------------------------------------------------------------------------------------------


def test_segmented_layer_edges_and_breaks():
    layer = SegmentedLayer.uniform(0.065, 40)  # 1.625 mm segments: centres within 7.5 mm of an end -> 5 each
    assert layer.edges.sum() == 10 and layer.edges[:5].all() and layer.edges[-5:].all() and not layer.edges[5:-5].any()
    assert np.allclose(layer.breaks, np.linspace(0, 0.065, 41))
    assert list(np.unique(layer.zones)) == [0, 1, 2]
    with pytest.raises(InvalidInput, match="segment 1"):
        SegmentedLayer([1e-3, 0.0], [False, False])
    with pytest.raises(InvalidInput, match="heights have shape"):
        wall_input(np.zeros(39))
    with pytest.raises(InvalidInput, match="NaN for no data"):
        wall_input(np.r_[np.inf, np.zeros(39)])


def test_to_speed_profile_is_si():
    update = solve_speed_update(wall_input(flat()), MODEL)
    profile = update.to_speed_profile()
    assert isinstance(profile, SpeedProfile)
    assert profile.length == pytest.approx(0.065) and np.allclose(profile.speeds, V_NOM, rtol=1e-6)


# --- on target, dips and bumps ----------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_on_target_gives_nominal_speeds_and_zero_residual(method):
    update = solve_speed_update(wall_input(flat()), MODEL, method=method)
    assert np.allclose(update.speeds, V_NOM, rtol=1e-6)
    assert np.allclose(update.residual, 0.0, atol=1e-9) and abs(update.carry) < 1e-9
    assert update.target_height == pytest.approx(0.02 + DH) and update.flags.sum() == 0
    assert update.method == method


@pytest.mark.parametrize("method", METHODS)
def test_dip_slows_down_and_bump_speeds_up(method):
    h = flat()
    h[10:14] -= 0.5e-3  # dip: needs more deposition
    h[25:29] += 0.5e-3  # bump: needs less
    update = solve_speed_update(wall_input(h), MODEL, method=method)
    assert update.speeds[10:14].max() < V_NOM * 0.99
    assert update.speeds[25:29].min() > V_NOM * 1.01
    assert np.all(update.predicted[10:14] > DH) and np.all(update.predicted[25:29] < DH)


def test_qp_without_active_limits_is_the_filtered_inverse():
    """No limit active: the QP solution is the Whittaker smoother of the log-deposition target (dense solve)."""
    rng = np.random.default_rng(3)
    h = flat() + 0.1e-3 * rng.standard_normal(40)
    s = SpeedSettings(smoothness=2.0, smoothness_order=2)
    inp = wall_input(h, caps=SpeedCaps(CAPS.v_min, CAPS.v_max, math.inf))
    update = solve_speed_update(inp, MODEL, s)
    assert update.flags.sum() == 0
    # dense reference, written out independently: min sum w (a u + b - y)^2 + lam sum (a D2 u)^2 within zones
    target = np.mean(h[~WALL.edges]) + DH
    y = np.log((target - h) / MM)
    w = np.ones(40)
    D2 = np.diff(np.eye(40), n=2, axis=0)
    zones = WALL.zones
    D2 = D2[(zones[2:] == zones[:-2])]
    a, b = MODEL.a, MODEL.b
    u = np.linalg.solve(a * a * (np.diag(w) + 2.0 * D2.T @ D2), a * w * (y - b))
    assert np.allclose(update.speeds, np.exp(u) * MM, rtol=1e-6)
    # and the smoothing keeps the mean log-deposition
    assert np.mean(a * u + b) == pytest.approx(np.mean(y), abs=1e-9)


def _active_set_kkt(qp, loaded, x, tol=1e-7):
    """Solve the equality-constrained QP on the rows active at x, densely; return (x, multipliers, signs)."""
    A = qp.A.toarray()
    Ax = A @ x
    at_upper = np.abs(Ax - loaded.upper) < tol
    at_lower = np.abs(Ax - loaded.lower) < tol
    rows = np.flatnonzero(at_upper | at_lower)
    n = len(x)
    K = np.zeros((n + len(rows), n + len(rows)))
    K[:n, :n] = qp.P.toarray()
    K[:n, n:] = A[rows].T
    K[n:, :n] = A[rows]
    rhs = np.r_[-loaded.q, np.where(at_upper[rows], loaded.upper[rows], loaded.lower[rows])]
    sol = np.linalg.solve(K, rhs)
    return sol[:n], sol[n:], np.where(at_upper[rows], 1.0, -1.0)


def test_fast_path_matches_clarabel_and_dense_kkt_with_active_caps():
    rng = np.random.default_rng(7)
    h = flat() + 0.3e-3 * rng.standard_normal(40)
    h[:5] -= 2.5e-3  # low start edge
    h[8:16] -= 2.5e-3  # a long low stretch: hits the minimum speed
    h[24:32] += 2.5e-3  # a long high stretch: hits the maximum speed
    caps = SpeedCaps(CAPS.v_min, CAPS.v_max, 0.01)  # binds at the ends of the stretches
    inp = wall_input(h, caps=caps)
    s = SpeedSettings(smoothness=0.3)
    fast = solve_speed_update(inp, MODEL, s, method="fast")
    ref = solve_speed_update(inp, MODEL, s, method="CLARABEL")
    via_osqp = solve_speed_update(inp, MODEL, s, method="OSQP")
    assert fast.has(SegmentFlag.AT_MIN).any() and fast.has(SegmentFlag.AT_MAX).any() and fast.has(SegmentFlag.ACCELERATION).any()
    assert np.allclose(fast.speeds, ref.speeds, rtol=SPEED_RTOL)
    assert np.allclose(via_osqp.speeds, ref.speeds, rtol=SPEED_RTOL)
    qp = build_speed_qp(inp, MODEL, s)
    x_kkt, multipliers, signs = _active_set_kkt(qp, qp.loaded, np.log(ref.speeds / MM))
    assert np.allclose(np.exp(x_kkt) * MM, fast.speeds, rtol=SPEED_RTOL)
    assert np.all(multipliers * signs > -1e-8)  # the active rows push the right way: a true optimum


def test_build_is_an_inspectable_dpp_problem_re_solved_layer_to_layer():
    qp = build_speed_qp(wall_input(flat()), MODEL)
    assert qp.problem.is_dpp() and {"height_tracking_target", "speed_cap_lower", "speed_cap_upper"} <= set(qp.parameters)
    assert [t.name for t in qp.costs] == ["height_tracking", "smoothness"]
    assert [t.name for t in qp.limits] == ["speed_cap", "acceleration_cap"]
    updater = SpeedUpdater(MODEL)
    first = updater.qp(wall_input(flat()))
    h = flat()
    h[3] += 1e-4
    assert updater.qp(wall_input(h)) is first  # same shape: same QP, same OSQP solver
    assert updater.qp(wall_input(flat(SegmentedLayer.uniform(0.07, 40)), layer=SegmentedLayer.uniform(0.07, 40))) is not first
    with pytest.raises(InvalidInput, match="differ from the shape"):
        first.load(wall_input(flat(), caps=SpeedCaps(CAPS.v_min, CAPS.v_max, 0.01)))
    with pytest.raises(InvalidInput, match="unknown method"):
        SpeedUpdater(MODEL, method="MOSEK")


# --- caps ------------------------------------------------------------------------------------------------------


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(2, 60),
    seed=st.integers(0, 2**31),
    amplitude_mm=st.floats(0.0, 3.0),
    accel=st.floats(0.002, 0.2),
    lo_factor=st.floats(1.1, 2.0),
    hi_factor=st.floats(1.1, 3.0),
    start=st.one_of(st.none(), st.floats(0.0, 1.0)),  # where within the caps (within: always feasible)
)
def test_caps_hold_for_random_profiles(n, seed, amplitude_mm, accel, lo_factor, hi_factor, start):
    rng = np.random.default_rng(seed)
    layer = SegmentedLayer.from_breaks(np.r_[0, np.cumsum(rng.uniform(0.5e-3, 3e-3, n))])
    heights = 0.03 + amplitude_mm * MM * rng.standard_normal(n)
    heights[rng.random(n) < 0.1] = np.nan
    caps = SpeedCaps(max(V_NOM / lo_factor, 2 * MM), min(V_NOM * hi_factor, 20 * MM), accel)
    v_start = None if start is None else float(caps.v_min + start * (caps.v_max - caps.v_min))
    inp = SpeedUpdateInput(layer, heights, DH, caps, start_speed=v_start)
    for method in ("fast", "direct"):
        update = solve_speed_update(inp, MODEL, method=method)
        v = update.speeds
        assert np.all(np.isfinite(v)) and np.all(v >= caps.v_min * (1 - 1e-9)) and np.all(v <= caps.v_max * (1 + 1e-9))
        assert accel_ok(update, caps, layer), method
        if start is not None:  # reachable from the start speed within half the first segment
            assert abs(v[0] ** 2 - v_start**2) <= caps.acceleration * layer.lengths[0] * (1 + 1e-6)
        assert np.all(np.isfinite(update.residual)) and math.isfinite(update.carry)


@settings(max_examples=50, deadline=None)
@given(v1=st.floats(3.4, 10.0), ratio=st.floats(0.3, 3.0), c=st.floats(1.0, 200.0))
def test_acceleration_rows_are_conservative_and_exact_at_the_linearisation_speed(v1, ratio, c):
    """The tangent rows in u imply |v2^2 - v1^2| <= c (mm^2/s^2) for speeds up to v_lin = 10 mm/s."""
    v_lin = 10.0
    layer = SegmentedLayer([1e-3, 1e-3], [False, False])
    caps = SpeedCaps(2 * MM, v_lin * MM, c * MM**2 / (2 * 1e-3))  # c = 2 a d with d = 1 mm
    rows = AccelerationCap(layer, np.full(2, 2 * MM), np.full(2, v_lin * MM), caps.acceleration)
    v2 = min(v1 * ratio, v_lin)
    u = np.log([v1, v2])
    if np.all(rows.matrix @ u <= rows.upper + 1e-12):
        assert abs(v2**2 - v1**2) <= c * (1 + 1e-9)
    # exact when the slower speed is v_lin: the step up the rows allow is the true one
    u_fast = rows.upper[0] + rows.g[0] * math.log(v_lin)
    assert math.exp(u_fast) == pytest.approx(math.sqrt(v_lin**2 + c), rel=1e-12)


# --- gaps and edges --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["fast", "direct"])
def test_gaps_are_filled_or_kept_nominal_and_flagged(method):
    h = flat()
    h[12:14] = np.nan  # short gap: filled from neighbours
    h[20:30] = np.nan  # long gap (> max_fill_gap): nominal
    h[11] = h[14] = 0.02 - 0.4e-3  # the neighbours of the short gap are low
    update = solve_speed_update(wall_input(h), MODEL, method=method)
    assert np.all(np.isfinite(update.speeds)) and np.all(update.speeds > 0)
    assert update.has(SegmentFlag.FILLED)[12:14].all() and update.has(SegmentFlag.NOMINAL)[20:30].all()
    assert not (update.has(SegmentFlag.FILLED) | update.has(SegmentFlag.NOMINAL))[np.r_[0:12, 14:20, 30:40]].any()
    assert np.allclose(update.desired[20:30], DH)  # nominal deposition
    assert update.speeds[12:14].max() < V_NOM  # filled low, so slowed down like its neighbours


def test_no_data_at_all_gives_nominal_speeds():
    update = solve_speed_update(wall_input(np.full(40, np.nan)), MODEL)
    assert np.allclose(update.speeds, V_NOM, rtol=1e-6) and update.has(SegmentFlag.NOMINAL).all()
    assert math.isnan(update.target_height) and abs(update.carry) < 1e-9


def test_edges_are_their_own_zone():
    """Edges: excluded from the reference, filled and smoothed only within their zone."""
    h = flat()
    h[:5] -= 1.5e-3  # the arc-start edge is low
    update = solve_speed_update(wall_input(h), MODEL)
    assert update.reference_height == pytest.approx(0.02)  # interior mean, edges excluded
    assert np.all(update.speeds[:5] < 0.8 * V_NOM)
    assert np.allclose(update.speeds[5:-5], V_NOM, rtol=1e-6)  # the edge is not blurred into the interior
    gappy = h.copy()
    gappy[3:5] = np.nan  # filled from the edge zone, not from the interior next to it
    filled = solve_speed_update(wall_input(gappy), MODEL)
    assert np.allclose(filled.desired[3:5], update.desired[3:5])


# --- infeasibility ---------------------------------------------------------------------------------------------


def test_conflicting_caps_raise_with_the_segment():
    v_min = np.full(40, CAPS.v_min)
    v_min[17] = CAPS.v_max * 1.01
    with pytest.raises(InfeasibleSpeed) as err:
        solve_speed_update(wall_input(flat(), caps=SpeedCaps(v_min, CAPS.v_max, 0.02)), MODEL)
    assert err.value.segment == 17 and err.value.status == "caps_conflict"
    # caps that the acceleration limit cannot join: segment 25 must be fast, segment 24 slow
    v_min, v_max = np.full(40, 3.4 * MM), np.full(40, 10 * MM)
    v_max[24] = 3.5 * MM
    v_min[25] = 9.5 * MM
    caps = SpeedCaps(v_min, v_max, 0.005)
    for method in ("fast", "CLARABEL"):
        with pytest.raises(InfeasibleSpeed) as err:
            solve_speed_update(wall_input(flat(), caps=caps), MODEL, method=method)
        assert err.value.segment == 25 and "infeasible" in err.value.status.lower()
    with pytest.raises(InfeasibleSpeed) as err:
        direct_inversion(wall_input(flat(), caps=caps), MODEL)
    assert err.value.segment == 25


def test_start_speed_out_of_reach_raises_at_segment_0():
    inp = wall_input(flat(), caps=SpeedCaps(CAPS.v_min, CAPS.v_max, 0.001), start_speed=1 * MM)
    with pytest.raises(InfeasibleSpeed) as err:
        solve_speed_update(inp, MODEL)
    assert err.value.segment == 0 and err.value.status == "caps_conflict"


def test_caps_outside_the_model_range_are_invalid():
    with pytest.raises(InvalidInput, match="outside the deposition model's range"):
        solve_speed_update(wall_input(flat(), caps=SpeedCaps(1 * MM, 10 * MM, 0.01)), MODEL)


def test_caps_around_feed_forward_speeds_scale_per_segment_within_the_model_range():
    v_d = np.array([2.5, 5.0, 8.0, 12.0]) * MM  # a fan layer's feed-forward speeds
    caps = CAPS.around(v_d, V_NOM, (2 * MM, 20 * MM))
    lo, hi = caps.bounds(4)
    np.testing.assert_allclose(lo, np.maximum(v_d / 1.5, 2 * MM), rtol=1e-12)  # the paper: v_d / 1.5 ...
    np.testing.assert_allclose(hi, np.minimum(2 * v_d, 20 * MM), rtol=1e-12)  # ... min(2 v_d, 20 mm/s)
    assert caps.acceleration == CAPS.acceleration
    flat_caps = CAPS.around(np.full(3, V_NOM), V_NOM, (2 * MM, 20 * MM))  # at the nominal speed: the caps
    np.testing.assert_allclose(flat_caps.bounds(3)[0], CAPS.v_min)
    np.testing.assert_allclose(flat_caps.bounds(3)[1], CAPS.v_max)
    with pytest.raises(InvalidInput, match="scalar"):
        caps.around(v_d, V_NOM, (2 * MM, 20 * MM))


# --- residual bookkeeping over layers --------------------------------------------------------------------------


def _interior_mean(h):
    return float(np.mean(h[~WALL.edges]))


@pytest.mark.parametrize("method", ["fast", "direct"])
def test_residual_is_carried_until_the_lag_is_made_up(method):
    """Plant = model. Two layers with a min cap above the nominal speed deposit too little; the carried residual
    makes it up afterwards, and ref_N + carry_N = ref_0 + N dh exactly (nothing is lost or counted twice)."""
    updater = SpeedUpdater(MODEL, method=method)
    tight = SpeedCaps(1.25 * V_NOM, CAPS.v_max, CAPS.acceleration)
    x = WALL.centres
    h0 = 0.01 + 0.3e-3 * np.sin(x * 150)
    for carry_on in (True, False):
        h, carry = h0.copy(), 0.0
        for layer in range(8):
            caps = tight if layer in (1, 2) else CAPS
            update = updater.update(wall_input(h, caps=caps, carry=carry if carry_on else 0.0))
            if layer in (1, 2):
                assert update.has(SegmentFlag.AT_MIN)[~WALL.edges].all() and update.carry > 0.1 * DH
            h = h + update.predicted  # the plant
            carry = update.carry
        lag = _interior_mean(h0) + 8 * DH - _interior_mean(h)
        if carry_on:
            assert lag == pytest.approx(carry, abs=1e-12)  # the bookkeeping identity
            assert abs(lag) < 0.02 * DH  # made up
        else:
            assert lag > 0.2 * DH  # without the carry the lag stays


# --- direct inversion ------------------------------------------------------------------------------------------


def test_direct_inversion_is_the_filtered_per_segment_inverse():
    rng = np.random.default_rng(11)
    h = flat() + 0.2e-3 * rng.standard_normal(40)
    inp = wall_input(h, caps=SpeedCaps(CAPS.v_min, CAPS.v_max, math.inf))
    update = direct_inversion(inp, MODEL, SpeedSettings(filter_window=5))
    padded = np.r_[[h[0]] * 2, h, [h[-1]] * 2]
    smooth = np.convolve(padded, np.ones(5) / 5, mode="valid")
    target = np.mean(h[~WALL.edges]) + DH
    expected = MODEL.speed_mm_s(np.clip((target - smooth) / MM, *MODEL.height_range_mm())) * MM
    assert np.allclose(update.speeds, np.clip(expected, CAPS.v_min, CAPS.v_max), rtol=1e-9)


# --- continuous mode -------------------------------------------------------------------------------------------


def test_look_ahead_buffer_orders_deduplicates_and_discards():
    buf = LookAheadBuffer()
    buf.insert([0.003, 0.001, 0.002], [3.0, 1.0, 2.0])
    buf.insert([0.002, 0.0025, 0.004], [20.0, np.nan, 4.0])  # duplicate (newest wins), dropout skipped
    assert np.allclose(buf.positions, [0.001, 0.002, 0.003, 0.004]) and np.allclose(buf.heights, [1, 20, 3, 4])
    buf.insert(0.005, 5.0)  # in order: appended
    assert buf.mean(0.0015, 0.0035) == (pytest.approx(11.5), 2)
    buf.discard_before(0.003)
    assert len(buf) == 3 and buf.mean(0.0, 0.001)[1] == 0
    with pytest.raises(InvalidInput):
        buf.insert([0.1, np.nan], [1.0, 1.0])


TURN = round(2 * math.pi * 0.035 / 1e-4) * 1e-4  # m: the paper's cylinder (r = 35 mm), a whole number of plant cells
CYL = deposition_model("ER4043", 160)
CYL_DH = 1.8e-3
CYL_NOM = CYL.speed_mm_s(CYL_DH / MM) * MM


def _run_helix(ctl, turns, bump=None, plant_gain=1.0, caps_until=None, tight=None, dt=0.01, spacing=1e-4):
    """Simulate the helix: the surface at s + turn = surface at s + deposition at s; the scanner reports the
    surface up to half a turn ahead. Returns the surface (grid, z) and the commands."""
    k_turn = int(round(TURN / spacing))
    grid = np.arange((turns + 1) * k_turn + 2) * spacing
    z = np.full(len(grid), np.nan)
    z[:k_turn] = CYL_DH * grid[:k_turn] / TURN + (bump(grid[:k_turn]) if bump else 0.0)
    scanned, s, commands, loose = 0, 0.0, [], ctl.caps
    while s < turns * TURN:
        ahead = min(int((s + TURN / 2) / spacing), len(z))
        known = np.flatnonzero(~np.isnan(z[scanned:ahead])) + scanned
        if len(known):
            ctl.buffer.insert(grid[known], z[known])
            scanned = known[-1] + 1
        if tight is not None:
            ctl.set_caps(tight if s < caps_until else loose)
        c = ctl.command(s)
        commands.append(c)
        s_new = s + c.speed * dt
        for k in range(int(math.ceil(s / spacing)), int(math.ceil(s_new / spacing))):
            if k + k_turn < len(z):
                z[k + k_turn] = z[k] + plant_gain * CYL.height_mm(c.speed / MM) * MM
        s = s_new
    return grid, z, commands, k_turn


def test_continuous_on_target_holds_the_nominal_speed():
    caps = SpeedCaps(CYL_NOM / 1.5, min(2 * CYL_NOM, 0.02), 0.05)
    ctl = ContinuousSpeedController(CYL, caps, CYL_DH, TURN)
    _, _, commands, _ = _run_helix(ctl, 2)
    v = np.array([c.speed for c in commands])
    assert np.allclose(v, CYL_NOM, rtol=1e-9) and max(abs(c.residual) for c in commands) < 1e-12


def test_continuous_corrects_a_dip_within_the_caps():
    caps = SpeedCaps(CYL_NOM / 1.5, min(2 * CYL_NOM, 0.02), 0.05)
    dip = lambda x: -0.4e-3 * np.exp(-(((x - 0.6 * TURN) / 0.004) ** 2))
    ctl = ContinuousSpeedController(CYL, caps, CYL_DH, TURN)
    grid, z, commands, k_turn = _run_helix(ctl, 3, bump=dip)
    s = np.array([c.position for c in commands])
    v = np.array([c.speed for c in commands])
    near = np.abs(s - 0.6 * TURN) < 0.002
    assert v[near].min() < 0.9 * CYL_NOM  # slower over the dip
    assert np.all(v >= caps.v_min * (1 - 1e-12)) and np.all(v <= caps.v_max * (1 + 1e-12))
    dv2 = np.abs(np.diff(v**2))
    assert np.all(dv2 <= 2 * caps.acceleration * np.diff(s) * (1 + 1e-9) + 1e-18)
    dev = lambda t: z[t * k_turn:(t + 1) * k_turn] - CYL_DH * grid[t * k_turn:(t + 1) * k_turn] / TURN
    assert np.nanstd(dev(1)) < 0.3 * np.nanstd(dev(0))  # the dip is filled in the next turn


def test_continuous_no_data_keeps_nominal_and_flags():
    caps = SpeedCaps(CYL_NOM / 1.5, min(2 * CYL_NOM, 0.02), 0.05)
    ctl = ContinuousSpeedController(CYL, caps, CYL_DH, TURN)
    command = ctl.command(0.01)
    assert command.speed == pytest.approx(CYL_NOM) and command.flags & SegmentFlag.NOMINAL
    ctl.buffer.insert([0.0125], [0.0])  # one sample just outside the window: filled from the wider look
    command = ctl.command(0.012)
    assert command.flags & SegmentFlag.FILLED and math.isfinite(command.speed)
    with pytest.raises(InvalidInput, match="went back"):
        ctl.command(0.011)


def test_continuous_carry_makes_up_a_capped_turn():
    """A min cap above nominal for the first turn: the shortfall is carried and made up in the next one."""
    caps = SpeedCaps(CYL_NOM / 1.5, min(2 * CYL_NOM, 0.02), 0.05)
    ctl = ContinuousSpeedController(CYL, caps, CYL_DH, TURN, settings=ContinuousSettings())
    tight = SpeedCaps(1.3 * CYL_NOM, caps.v_max, caps.acceleration)
    grid, z, _, k_turn = _run_helix(ctl, 4, tight=tight, caps_until=TURN)
    dev = [np.nanmean(z[t * k_turn:(t + 1) * k_turn] - CYL_DH * grid[t * k_turn:(t + 1) * k_turn] / TURN) for t in range(5)]
    shortfall = CYL_DH - CYL.height_mm(1.3 * CYL_NOM / MM) * MM
    assert dev[1] == pytest.approx(-shortfall, rel=0.1)  # the capped turn left this lag
    assert max(abs(d) for d in dev[2:]) < 0.02 * shortfall  # made up by the next turn, and stays so


def test_a_restored_controller_continues_identically():
    import json

    caps = SpeedCaps(CYL_NOM / 1.5, min(2 * CYL_NOM, 0.02), 0.05)
    dip = lambda x: -0.4e-3 * np.exp(-(((x - 0.6 * TURN) / 0.004) ** 2))
    ctl = ContinuousSpeedController(CYL, caps, CYL_DH, TURN)
    _run_helix(ctl, 2, bump=dip)  # a turn and more of history, a reference and a filled buffer
    twin = ContinuousSpeedController(CYL, caps, CYL_DH, TURN)
    twin.restore(json.loads(json.dumps(ctl.state())))
    assert len(twin.buffer) == len(ctl.buffer) > 0
    s0 = ctl.position
    for s in s0 + np.arange(1, 200) * 0.8e-3:
        a, b = ctl.command(s), twin.command(s)
        assert a == b  # every field, bit for bit
    with pytest.raises(InvalidInput, match="increasing"):
        twin.buffer.restore({"s_m": [0.2, 0.1], "h_m": [0.0, 0.0]})


@pytest.mark.parametrize("method", METHODS)
def test_an_absolute_target_makes_up_a_layer_that_lags_its_plan_and_the_relative_one_does_not(method):
    """Heights measured from the next layer's planned top: the layer below lags it by 0.5 mm. The paper's
    relative target asks for one layer height again (the lag stays); the absolute target asks for the
    0.5 mm too, within the caps (slower everywhere), and a later lag within the caps is all made up."""
    behind = np.full(WALL.n, -DH - 0.5e-3)
    relative = solve_speed_update(wall_input(behind), MODEL, method=method)
    absolute = solve_speed_update(wall_input(behind, target=0.0), MODEL, method=method)
    interior = ~WALL.edges
    np.testing.assert_allclose(relative.desired, DH, rtol=1e-9)
    np.testing.assert_allclose(absolute.desired, DH + 0.5e-3, rtol=1e-9)
    assert absolute.target_height == 0.0 and np.all(absolute.speeds[interior] < relative.speeds[interior])
    np.testing.assert_allclose(absolute.predicted[interior], DH + 0.5e-3, rtol=1e-3)  # within the caps: all of it
    # a layer with no data at all: the absolute target still lays one layer height
    empty = solve_speed_update(wall_input(np.full(WALL.n, np.nan), target=0.0), MODEL, method=method)
    np.testing.assert_allclose(empty.speeds, V_NOM, rtol=1e-6)
    with pytest.raises(InvalidInput, match="target = nan"):
        wall_input(behind, target=math.nan)
