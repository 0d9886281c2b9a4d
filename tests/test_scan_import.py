"""`waamopt scan import` / `export`: what a scanner and a controller record (CSV, or the published cell's folder)
-> a waamopt-scan file and back; real logs (duplicate stamps, jitter, gaps, rows out of order), pulses against
degrees, pickles refused, malformed files named by file and line, the CLI's exit codes."""

import os
import pickle
import re
import shutil

import numpy as np
import pytest

from waamopt.cell import load_cell
from waamopt.cli import main
from waamopt.errors import InvalidInput
from waamopt.cell.pulses import from_pulses, to_pulses
from waamopt.resources import data_path
from waamopt.scanning import JointLog, Scan, height_profile, read_scan, register, write_scan
from waamopt.scanning.exporter import export_scan
from waamopt.scanning.importer import import_csv, import_published
from waamopt.units import MM

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "docs", "examples", "scan_import")


def recorded_scan(cell, n_profiles=40, per_profile=12, latency=0.005, seed=0, joint_period=0.008):
    """A scan as a cell would record it: profiles of known samples inside the sensor's window every 20 ms,
    joint feedback of R2 and S1 (moving) every `joint_period` s from 40 ms before to 40 ms after."""
    rng = np.random.default_rng(seed)
    stamps = np.arange(n_profiles) * 0.02 + latency
    X = rng.uniform(-0.02, 0.02, (n_profiles, per_profile))
    Z = rng.uniform(0.08, 0.11, (n_profiles, per_profile))
    t = np.arange(-0.04, stamps[-1] + 0.04, joint_period)
    r2 = np.column_stack([0.1 * np.sin(t), 0.35 + 0.05 * t, -0.1 + 0 * t, 0 * t, -1.08 + 0.1 * t, 0.05 + 0 * t])
    s1 = np.column_stack([np.full_like(t, -0.26), np.pi + 0.3 * t])
    logs = (JointLog("R2", t, r2), JointLog("S1", t, s1))
    return Scan.from_profiles(2, stamps, list(zip(X, Z)), logs, cell=cell.name, latency=latency)


def assert_same_scan(imported, original, tol=1e-9):
    """Profiles as the original's, joint logs as the original's cleaned ones, to within tol (m, rad)."""
    assert (imported.layer, imported.cell, imported.latency) == (original.layer, original.cell, original.latency)
    np.testing.assert_array_equal(imported.t, original.t)
    np.testing.assert_array_equal(imported.offsets, original.offsets)
    for name in ("x", "z"):
        np.testing.assert_allclose(getattr(imported, name), getattr(original, name), rtol=0, atol=tol, equal_nan=True)
    assert [log.group for log in imported.joint_logs] == [log.group for log in original.joint_logs]
    for log in original.joint_logs:
        clean = log.cleaned()
        np.testing.assert_array_equal(imported.joint_log(log.group).t, clean.t)
        np.testing.assert_allclose(imported.joint_log(log.group).q, clean.q, rtol=0, atol=tol)


def lines_of(path):
    return path.read_text().splitlines()


def write_lines(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def cell():
    return load_cell()


@pytest.fixture
def exported(cell, tmp_path):
    """A recorded scan and its two CSV files (profiles one row per sample, joints in deg)."""
    scan = recorded_scan(cell)
    profiles, joints = export_scan(scan, cell, tmp_path / "csv")
    return scan, profiles, joints


# ----- round trips ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def simulated(wall_plan):
    """The bundled wall's first layer welded on the simulated plant and scanned by the simulated scanner
    (60 points a profile: cheap) along its planned scan motion."""
    from waamopt.process import deposition_model
    from waamopt.sim import SimulatedPlant, SimulatedScanner, load_scenario

    plan = wall_plan
    weld, scan = (next(s for s in plan.steps if s.kind == kind and s.layer == 0) for kind in ("weld", "scan"))
    scenario = load_scenario({"scenario": "aluminium", "scanner": {"points_per_profile": 60}})
    plant = SimulatedPlant.from_scenario(scenario, deposition_model("ER4043", 100), plan.part.bead_width)
    plant.deposit(plan.layers[0], weld.trajectory)
    return plan, SimulatedScanner(plan.cell, scenario.scanner, scenario.seed).scan(scan.trajectory, plant.surface, 0)


@pytest.mark.parametrize("layout, units", [("samples", "deg"), ("profiles", "pulses")])
def test_a_simulated_scan_round_trips_through_the_csv_files(simulated, tmp_path, layout, units):
    plan, scan = simulated
    assert np.isnan(scan.z).any() and any(len(np.unique(log.t)) < len(log.t) for log in scan.joint_logs)
    profiles, joints = export_scan(scan, plan.cell, tmp_path / "csv", layout=layout, units=units)
    imported = import_csv(profiles, joints, plan.cell, scan.layer, latency=scan.latency)
    assert_same_scan(imported.scan, scan)  # (the simulated encoder counts whole pulses: exact in pulses too)
    assert any("merged into their mean" in note for note in imported.notes)  # the simulated log's duplicates
    back = read_scan(write_scan(imported.scan, tmp_path / "L000.npz"))
    original, again = (height_profile(s, plan.cell, plan.layers[0]) for s in (scan, back))
    assert original.valid.mean() > 0.9
    np.testing.assert_array_equal(again.valid, original.valid)
    np.testing.assert_allclose(again.height, original.height, rtol=0, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(again.deviation, original.deviation, rtol=0, atol=1e-9, equal_nan=True)


def test_a_recorded_scan_round_trips_and_registers_to_the_same_points(cell, exported):
    scan, profiles, joints = exported
    assert lines_of(profiles)[0] == "t_s,x_mm,z_mm" and lines_of(joints)[0].startswith("t_s,R2.S_deg,R2.L_deg")
    imported = import_csv(profiles, joints, cell, scan.layer, latency=scan.latency)
    assert_same_scan(imported.scan, scan)
    assert imported.notes == () and imported.joint_unit == "deg"
    assert imported.scan.metadata["source"] == "waamopt scan import"
    np.testing.assert_allclose(register(imported.scan, cell).points, register(scan, cell).points, rtol=0, atol=1e-12)


def test_groups_with_their_own_stamps_export_one_file_each_and_import_back(cell, tmp_path):
    scan = recorded_scan(cell)
    r2, s1 = scan.joint_logs
    later = Scan(scan.layer, scan.t, scan.offsets, scan.x, scan.z, (r2, JointLog("S1", s1.t + 0.003, s1.q)),
                 cell=scan.cell, latency=scan.latency)
    files = export_scan(later, cell, tmp_path / "csv", units="rad")
    assert [f.name for f in files] == ["profiles.csv", "joints_R2.csv", "joints_S1.csv"]
    assert_same_scan(import_csv(files[0], files[1:], cell, 2, latency=scan.latency).scan, later)
    with pytest.raises(InvalidInput, match="group R2 is in .*joints_R2.csv too"):
        import_csv(files[0], [files[1], files[1]], cell, 2)


# ----- real logs -----------------------------------------------------------------------------------------


def test_duplicate_stamps_are_merged_or_dropped_by_the_stated_rules(cell, exported, tmp_path):
    scan, profiles, joints = exported
    rows = lines_of(joints)
    twice = write_lines(tmp_path / "twice.csv", rows[:10] + [rows[9]] + rows[10:20] + [rows[19], rows[19]] + rows[20:])
    imported = import_csv(profiles, twice, cell, 2, latency=scan.latency)
    assert_same_scan(imported.scan, scan)  # exact repeats merge into themselves
    assert any("3 joint sample(s) with the stamp of another: merged into their mean" in n for n in imported.notes)
    # one stamp, two readings: their mean
    t, *values = rows[9].split(",")
    other = ",".join([t] + [repr(float(v) + 0.002) for v in values])
    merged = import_csv(profiles, write_lines(tmp_path / "two.csv", rows[:10] + [other] + rows[10:]), cell, 2,
                        latency=scan.latency).scan
    r2 = merged.joint_log("R2")
    i = int(np.flatnonzero(r2.t == float(t))[0])
    np.testing.assert_allclose(r2.q[i], scan.joint_log("R2").q[8] + np.radians(0.001), atol=1e-12)
    # a profile logged twice (the same rows again) is dropped
    samples = lines_of(profiles)
    block = samples[1 + 12 * 5: 1 + 12 * 6]  # profile 5
    again = write_lines(tmp_path / "p.csv", samples[:1 + 12 * 7] + block + samples[1 + 12 * 7:])
    imported = import_csv(again, joints, cell, 2, latency=scan.latency)
    assert_same_scan(imported.scan, scan)
    assert any("1 profile(s) repeated with the same stamp: dropped" in n for n in imported.notes)
    assert any("out of time order: sorted" in n for n in imported.notes)  # (it came after profile 6)


def test_two_different_profiles_with_one_stamp_are_refused_naming_both(cell, exported, tmp_path):
    scan, profiles, joints = exported
    samples = lines_of(profiles)
    block = [re.sub(r",([^,]+)$", ",100.0", row) for row in samples[1 + 12 * 5: 1 + 12 * 6]]
    bad = write_lines(tmp_path / "p.csv", samples + block)
    with pytest.raises(InvalidInput, match=rf"p.csv:{len(samples) + 1}: a profile stamped 0.105000 s that differs "
                                           rf"from the one at .*p.csv:62 with the same stamp"):
        import_csv(bad, joints, cell, 2, latency=scan.latency)


def test_rows_out_of_order_are_sorted(cell, exported, tmp_path):
    scan, profiles, joints = exported
    rng = np.random.default_rng(3)
    rows = lines_of(joints)
    shuffled = write_lines(tmp_path / "j.csv", rows[:1] + [rows[1:][i] for i in rng.permutation(len(rows) - 1)])
    samples = lines_of(profiles)
    blocks = [samples[1 + 12 * k: 13 + 12 * k] for k in range(scan.n_profiles)]
    mixed = write_lines(tmp_path / "p.csv", samples[:1] + [r for k in rng.permutation(len(blocks)) for r in blocks[k]])
    imported = import_csv(mixed, shuffled, cell, 2, latency=scan.latency)
    assert_same_scan(imported.scan, scan)
    assert sum("out of time order: sorted" in n for n in imported.notes) == 2


def test_jittered_stamps_are_kept_as_recorded(cell, tmp_path):
    scan = recorded_scan(cell)
    rng = np.random.default_rng(4)
    t = scan.joint_logs[0].t + rng.uniform(-1e-3, 1e-3, len(scan.joint_logs[0].t))  # one stamp a controller packet
    jittered = Scan(scan.layer, scan.t + rng.uniform(-2e-3, 2e-3, scan.n_profiles), scan.offsets, scan.x, scan.z,
                    tuple(JointLog(log.group, t, log.q) for log in scan.joint_logs), cell=scan.cell, latency=scan.latency)
    profiles, joints = export_scan(jittered, cell, tmp_path / "csv")
    imported = import_csv(profiles, joints, cell, 2, latency=scan.latency)
    assert_same_scan(imported.scan, jittered)
    np.testing.assert_allclose(register(imported.scan, cell).points, register(jittered, cell).points, rtol=0, atol=1e-12)


def test_a_gap_in_the_joint_feedback_where_profiles_were_captured_is_refused(cell, exported, tmp_path):
    scan, profiles, joints = exported
    rows = lines_of(joints)
    t = np.array([float(r.split(",")[0]) for r in rows[1:]])
    gap = write_lines(tmp_path / "gap.csv", rows[:1] + [r for r, ti in zip(rows[1:], t) if not 0.30 < ti < 0.40])
    with pytest.raises(InvalidInput, match=r"gap.csv: no joint feedback from 0.296 to 0.400 s \(104 ms\), where the profile "
                                           r"at .*profiles.csv:\d+ was captured \(0.30\d s, latency 5 ms\)"):
        import_csv(profiles, gap, cell, 2, latency=scan.latency)
    short = write_lines(tmp_path / "short.csv", rows[:1] + [r for r, ti in zip(rows[1:], t) if not 0.30 < ti < 0.33])
    assert import_csv(profiles, short, cell, 2, latency=scan.latency).scan.n_profiles == scan.n_profiles  # 40 ms: fine
    # a gap where no profile was captured (the profiles have one there too) is harmless
    samples = lines_of(profiles)
    fewer = write_lines(tmp_path / "p.csv", [r for r in samples if r.startswith("t") or not 0.29 < float(r.split(",")[0]) < 0.41])
    assert import_csv(fewer, gap, cell, 2, latency=scan.latency).scan.n_profiles == scan.n_profiles - 6  # (0.305..0.405 s)


def test_profiles_captured_just_outside_the_joint_feedback_are_dropped_further_refused(cell, exported, tmp_path):
    scan, profiles, joints = exported
    rows = lines_of(joints)
    t = np.array([float(r.split(",")[0]) for r in rows[1:]])
    late = write_lines(tmp_path / "late.csv", rows[:1] + [r for r, ti in zip(rows[1:], t) if ti > 0.02])  # from 0.024 s
    imported = import_csv(profiles, late, cell, 2, latency=scan.latency)
    assert imported.scan.n_profiles == scan.n_profiles - 1 and imported.scan.t[0] == scan.t[1]  # capture 0.000 s: dropped
    assert any("1 profile(s) captured up to 50 ms before the joint feedback begins" in n for n in imported.notes)
    with pytest.raises(InvalidInput, match=r"late.csv: the joint feedback covers 0.024..0.8\d\d s, but the profile at "
                                           r".*profiles.csv:2 was captured at -0.045 s \(stamp 0.005 s, latency 50 ms\)"):
        import_csv(profiles, late, cell, 2, latency=0.05)


def test_pulses_and_degrees_give_the_same_joints(cell, tmp_path):
    scan = recorded_scan(cell)
    whole = tuple(JointLog(log.group, log.t, from_pulses(cell, log.group, to_pulses(cell, log.group, log.q)))
                  for log in scan.joint_logs)  # what an encoder reads: whole pulses
    scan = Scan(scan.layer, scan.t, scan.offsets, scan.x, scan.z, whole, cell=scan.cell, latency=scan.latency)
    profiles, in_pulses = export_scan(scan, cell, tmp_path / "p", units="pulses")
    _, in_degrees = export_scan(scan, cell, tmp_path / "d", units="deg")
    assert lines_of(in_pulses)[0].startswith("t_s,R2.S_pulses,") and re.fullmatch(r"[-\d.,e]+", lines_of(in_pulses)[1])
    a = import_csv(profiles, in_pulses, cell, 2, latency=scan.latency)
    b = import_csv(profiles, in_degrees, cell, 2, latency=scan.latency)
    assert (a.joint_unit, b.joint_unit) == ("pulses", "deg")
    for log in scan.joint_logs:
        np.testing.assert_allclose(a.scan.joint_log(log.group).q, log.q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.scan.joint_log(log.group).q, log.q, rtol=0, atol=1e-12)
    # without a suffix the unit is --units (default deg)
    rows = lines_of(in_pulses)
    bare = write_lines(tmp_path / "bare.csv", [rows[0].replace("_pulses", "")] + rows[1:])
    c = import_csv(profiles, bare, cell, 2, latency=scan.latency, units="pulses")
    np.testing.assert_array_equal(c.scan.joint_log("S1").q, a.scan.joint_log("S1").q)
    with pytest.raises(InvalidInput, match=r"bare.csv:2: column R2.S: -\d+ deg is outside the axis's limits \[-170, 170\] deg "
                                           r"\(are the values in deg\? --units deg, rad or pulses\)"):
        import_csv(profiles, bare, cell, 2)
    with pytest.raises(InvalidInput, match=r"p/joints.csv:1: the columns say pulses \(suffix _pulses\) but the units given are deg"):
        import_csv(profiles, in_pulses, cell, 2, units="deg")
    rows[3] = re.sub(r",(-?\d+)$", r",\1.5", rows[3])
    with pytest.raises(InvalidInput, match=r"half.csv:4: column S1.rotate_pulses: [-\d]+.5 pulses is not a whole number"):
        import_csv(profiles, write_lines(tmp_path / "half.csv", rows), cell, 2)


# ----- the published layout ------------------------------------------------------------------------------


def published_folder(cell, scan, folder, form="entries", repeat=None):
    """The folder the published cell saves for `scan`: a joint row (R2, S1, rad) and a profile per feedback
    sample at the profile stamps (s from the first one); `repeat`: a profile read twice at the next stamp."""
    folder.mkdir()
    t0 = scan.t[0]
    stamps = scan.t - t0
    q = np.hstack([np.column_stack([np.interp(scan.t, log.t, log.q[:, j]) for j in range(log.dof)])
                   for log in (scan.joint_log("R2").cleaned(), scan.joint_log("S1").cleaned())])
    profiles = [np.array(scan.profile(i)) / MM for i in range(scan.n_profiles)]
    if repeat is not None:
        profiles[repeat + 1] = profiles[repeat]
    np.savetxt(folder / "scan_js_exe.csv", q, delimiter=",")
    np.savetxt(folder / "scan_robot_stamps.csv", stamps, delimiter=",")
    if form == "entries":
        np.savez(folder / "profiles.npz", *profiles)
    elif form == "stacked npz":
        np.savez(folder / "profiles.npz", laser=np.stack(profiles))
    else:
        np.save(folder / "profiles.npy", np.stack(profiles))
    return stamps, q, profiles


@pytest.mark.parametrize("form", ["entries", "stacked npz", "npy"])
def test_the_published_layout_imports_from_arrays(cell, tmp_path, form):
    scan = recorded_scan(cell, latency=0.0)
    stamps, q, profiles = published_folder(cell, scan, tmp_path / "layer_2", form, repeat=9)
    imported = import_published(tmp_path / "layer_2", cell, 2, latency=0.008)
    s = imported.scan
    assert s.n_profiles == scan.n_profiles - 1
    assert any("1 profile(s) the same as the one before" in n for n in imported.notes)
    kept = [i for i in range(scan.n_profiles) if i != 10]
    np.testing.assert_array_equal(s.t, stamps[kept])
    for j, i in enumerate(kept):
        np.testing.assert_allclose(np.array(s.profile(j)), profiles[i] * MM, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(s.joint_log("R2").t, stamps)
    np.testing.assert_allclose(np.hstack([s.joint_log("R2").q, s.joint_log("S1").q]), q, rtol=0, atol=1e-15)
    assert s.latency == 0.008 and imported.joint_unit == "rad" and s.metadata["layout"] == "published"


def test_the_published_layout_drops_the_first_profiles_its_latency_puts_before_the_first_sample(cell, tmp_path):
    scan = recorded_scan(cell, latency=0.0)
    published_folder(cell, scan, tmp_path / "run")
    imported = import_published(tmp_path / "run", cell, 2, latency=0.030)
    assert imported.scan.n_profiles == scan.n_profiles - 1  # captured at -30 ms: dropped; at -10 ms: kept
    (tmp_path / "run" / "scan_robot_stamps.csv").write_text("0.0\n0.02\n")
    with pytest.raises(InvalidInput, match="the published files disagree on the number of samples: .*scan_js_exe.csv: 40, "
                                           ".*scan_robot_stamps.csv: 2, .*profiles.npz: 40"):
        import_published(tmp_path / "run", cell, 2)


def test_a_pickle_is_refused_and_never_loaded(cell, exported, tmp_path):
    scan, profiles, joints = exported
    marker = tmp_path / "unpickled"

    class Payload:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))  # what unpickling this file would do

    evil = tmp_path / "profiles.pkl"
    evil.write_bytes(pickle.dumps(Payload()))
    with pytest.raises(InvalidInput, match=r"profiles.pkl: a Python pickle; waamopt never loads pickles"):
        import_csv(evil, joints, cell, 2)
    folder = tmp_path / "run"
    published_folder(cell, recorded_scan(cell), folder)
    (folder / "profiles.npz").unlink()
    shutil.copy(evil, folder / "scan_laser.pickle")
    with pytest.raises(InvalidInput, match=r"run: the profiles are only a Python pickle \(scan_laser.pickle\); waamopt "
                                           r"never loads pickles"):
        import_published(folder, cell, 2)
    with pytest.raises(InvalidInput, match="never loads pickles"):
        import_published(folder, cell, 2, profiles=folder / "scan_laser.pickle")
    objects = np.empty(2, dtype=object)
    objects[:] = [np.zeros((2, 3)), np.zeros((2, 4))]
    np.save(folder / "profiles.npy", objects, allow_pickle=True)
    with pytest.raises(InvalidInput, match="profiles.npy: not a readable array file \\(it holds Python objects"):
        import_published(folder, cell, 2)
    assert not marker.exists()


# ----- malformed files -----------------------------------------------------------------------------------

HEADER = "t_s,x_mm,z_mm"


@pytest.mark.parametrize("text, message", [
    ("", r"p.csv: empty \(no rows\)"),
    (HEADER + "\n", r"p.csv: a header and no data rows"),
    (HEADER + "\n0.005,1.0,95\n0.005,1.0\n", r"p.csv:3: 2 fields, expected 3 \(t_s, x_mm, z_mm\)"),
    (HEADER + "\n0.005,abc,95\n", r"p.csv:2: column x_mm: 'abc' is not a number"),
    (HEADER + "\n0.005,1.0,95\n\n0.015,,95\n", r"p.csv:4: column x_mm: empty"),
    (HEADER + "\nnan,1.0,95\n", r"p.csv:2: column t_s: NaN \(a timestamp or joint value must be a finite number\)"),
    (HEADER + "\n0.005,inf,95\n", r"p.csv:2: column x_mm: inf \(not a finite number\)"),
    ("time,x_mm,z_mm\n0.005,1.0,95\n", r"p.csv:1: no timestamp column \(one of t_s, time_s, timestamp_s"),
    ("t_s,x,z\n0.005,1.0,95\n", r"p.csv:1: the header names neither one sample per row"),
    ("t_s,x0_mm,x1_mm,z0_mm\n0.005,1.0,2.0,95\n", r"p.csv:1: the header names neither"),
    (HEADER + "\n0.005,1.0,0.095\n", r"p.csv: no sample lies inside the sensor's window \(65-125 mm standoff"),
    (HEADER + "\n0.005,nan,nan\n", r"p.csv: every sample is NaN"),
])
def test_a_malformed_profiles_file_names_the_file_and_line(cell, exported, tmp_path, text, message):
    _, _, joints = exported
    path = tmp_path / "p.csv"
    path.write_text(text)
    with pytest.raises(InvalidInput, match=message):
        import_csv(path, joints, cell, 2, latency=0.005)


@pytest.mark.parametrize("edit, message", [
    (lambda rows: [rows[0].replace(",S1.rotate_deg", "")] + [r.rsplit(",", 1)[0] for r in rows[1:]],
     r"j.csv:1: group S1 lacks column\(s\) S1.rotate \(a group's axes come together"),
    (lambda rows: rows[:2] + [re.sub(r"^([^,]+),([^,]+),([^,]+)", r"\1,\2,nan", rows[2])] + rows[3:],
     r"j.csv:3: column R2.L_deg: NaN"),
    (lambda rows: [",".join(r.split(",")[:1] + r.split(",")[7:]) for r in rows], r"j.csv: no joint feedback of group R2"),
    (lambda rows: [rows[0].replace("S1.tilt_deg", "S1.tilt_rad")] + rows[1:], r"j.csv:1: the axis columns mix units"),
    (lambda rows: rows[:2] + [rows[1]], r"j.csv: 1 joint sample\(s\) with distinct stamps; registration needs at least 2"),
    (lambda rows: [rows[0].replace("t_s", "t_s,line")] + [r.replace(",", ",7,", 1) for r in rows[1:]], None),
])
def test_a_malformed_joints_file_names_the_file_and_line(cell, exported, tmp_path, edit, message):
    scan, profiles, joints = exported
    path = write_lines(tmp_path / "j.csv", edit(lines_of(joints)))
    if message is None:  # an extra column (a program line): ignored, and said
        imported = import_csv(profiles, path, cell, 2, latency=scan.latency)
        assert imported.notes == (f"{path}: column(s) not an axis of the cell, ignored: line",)
        return
    with pytest.raises(InvalidInput, match=message):
        import_csv(profiles, path, cell, 2, latency=scan.latency)


def test_files_that_are_not_csv_are_refused(cell, exported, tmp_path):
    scan, profiles, joints = exported
    binary = tmp_path / "p.csv"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(InvalidInput, match="p.csv: not a text"):
        import_csv(binary, joints, cell, 2)
    with pytest.raises(InvalidInput, match="nowhere.csv: no such file"):
        import_csv(tmp_path / "nowhere.csv", joints, cell, 2)
    with pytest.raises(InvalidInput, match="layer -1"):
        import_csv(profiles, joints, cell, -1)


# ----- the documented examples and the command -----------------------------------------------------------


def test_the_documented_examples_import(cell):
    def example(name):
        return os.path.join(EXAMPLES, name)

    a = import_csv(example("profiles_per_sample.csv"), example("joints_deg.csv"), cell, 0, latency=0.005).scan
    b = import_csv(example("profiles_per_profile.csv"), example("joints_pulses.csv"), cell, 0, latency=0.005,
                   units="pulses").scan
    assert a.n_profiles == 3 and a.n_samples == 12 and np.isnan(a.z).sum() == 1
    for name in ("t", "offsets", "x", "z"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    half_pulse = np.radians(0.5 / np.array([j.pulses_per_deg for j in cell.joints]))
    for log in a.joint_logs:
        g = cell.group(log.group)
        assert np.all(np.abs(log.q - b.joint_log(log.group).q) < half_pulse[g.start:g.stop])
    published = import_published(example("published"), cell, 0)
    assert published.scan.n_profiles == 4 and len(published.notes) == 1


def test_the_command_imports_and_exports_with_its_exit_codes(cell, tmp_path, capsys):
    scan = recorded_scan(cell)
    source = write_scan(scan, tmp_path / "L002.npz")
    assert main(["scan", "export", str(source), "--out", str(tmp_path / "csv"), "--units", "pulses"]) == 0
    out = capsys.readouterr().out
    assert "wrote 40 profiles of layer 2 (one row per sample, mm) and the joint feedback of R2, S1 (pulses)" in out
    assert "import back with: waamopt scan import --profiles" in out
    profiles, joints = tmp_path / "csv" / "profiles.csv", tmp_path / "csv" / "joints.csv"
    target = tmp_path / "back.npz"
    args = ["scan", "import", "--profiles", str(profiles), "--joints", str(joints), "--layer", "2", "--latency-ms", "5"]
    assert main(args + ["--out", str(target)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"imported layer 2: 40 profiles \(480 samples, 100 % inside the sensor's window\) stamped "
                     r"0.005..0.785 s, joint feedback of R2 \(\d+ samples\), S1 \(\d+ samples\) read in pulses, latency 5 ms", out)
    assert read_scan(target).n_profiles == 40
    assert main(args + ["--out", str(target)]) == 2  # exists
    assert "exists (use --force to replace it)" in capsys.readouterr().err
    assert main(args + ["--out", str(target), "--force"]) == 0
    capsys.readouterr()
    bad = write_lines(tmp_path / "bad.csv", lines_of(profiles)[:5] + ["0.025,x,90"])
    assert main(["scan", "import", "--profiles", str(bad), "--joints", str(joints), "--layer", "2",
                 "--out", str(tmp_path / "never.npz")]) == 2
    assert re.search(r"waamopt: error: .*bad.csv:6: column x_mm: 'x' is not a number", capsys.readouterr().err)
    assert not any(p.name.startswith((".never", "never")) for p in tmp_path.iterdir())  # nothing half-written
    assert main(["scan", "import", "--published", str(tmp_path), "--joints", str(joints), "--layer", "2",
                 "--out", str(tmp_path / "x.npz")]) == 2
    assert main(["scan", "import", "--profiles", str(profiles), "--layer", "2", "--out", str(tmp_path / "x.npz")]) == 2
    assert main(["scan", "import", "--profiles", str(profiles), "--joints", str(joints), "--layer", "2",
                 "--out", str(tmp_path / "x.csv")]) == 2
    assert main(["scan", "import", "--profiles", str(profiles), "--joints", str(joints), "--layer", "2",
                 "--cell", str(data_path("cell", "rpi_testbed_weld_only.yaml")), "--out", str(tmp_path / "x.npz")]) == 2
    assert "no group with role 'scan'" in capsys.readouterr().err
    assert main(["scan", "export", str(source), "--out", str(tmp_path / "csv")]) == 2  # not empty
    published_folder(cell, scan, tmp_path / "run")
    assert main(["scan", "import", "--published", str(tmp_path / "run"), "--layer", "2", "--out", str(tmp_path / "p.npz")]) == 0
    assert "40 profiles" in capsys.readouterr().out
