import numpy as np
import pytest

from conftest import solve_torch_pose
from waamopt.cell.collision import PartGeometry, densify
from waamopt.errors import CollisionFound, InvalidInput

DEG = np.pi / 180
# R1 with its torch pushed 40 mm below the top of the build plate (found by IK, see solve_torch_pose).
R1_INTO_POSITIONER_DEG = [-20.8, 50.5, 28.7, 23.8, -67.7, -93.1]


def into_positioner(cell):
    q = cell.home.copy()
    q[:6] = np.radians(R1_INTO_POSITIONER_DEG)
    return q


def test_home_is_free(cell, checker):
    report = checker.check(cell.home)
    assert not report.collides and report.min_distance > 0.005  # S1 table to its base column: 10 mm
    assert not checker.collides(cell.home)


def test_r1_driven_into_the_positioner_collides(cell, checker):
    q = into_positioner(cell)
    assert checker.collides(q)
    report = checker.check(q)
    pairs = {(p.a, p.b) for p in report.collisions}
    assert ("R1.torch", "S1.plate") in pairs
    assert report.min_distance < -0.005
    assert "R1.torch vs S1.plate" in str(report)
    with pytest.raises(CollisionFound, match="R1.torch vs S1.plate") as info:
        report.raise_if_colliding("layer 3")
    assert info.value.report is report
    with pytest.raises(CollisionFound, match=r"^layer 3, move: .*R1.torch vs S1.plate.*; another placement"):
        report.raise_if_colliding("layer 3, move", "another placement would change it")


def test_r1_forearm_into_the_ground_names_the_link(cell, checker):
    q = cell.home.copy()
    q[1] = 150 * DEG  # L forward: the forearm sweeps down towards the floor
    q[2] = -80 * DEG
    report = checker.check(q)
    assert report.collides
    assert any(p.a.startswith("R1.") or p.b.startswith("R1.") for p in report.collisions)


def test_trajectory_reports_the_first_colliding_sample(cell, checker):
    start, stop = cell.home, into_positioner(cell)
    qs = start + np.linspace(0, 1, 200)[:, None] * (stop - start)
    report = checker.check_trajectory(qs)
    assert report.collides and report.n_samples == 200
    first = report.first_collision
    assert 0 < first.sample < 199
    assert not checker.collides(qs[first.sample - 1]) or first.sample == 1
    assert checker.collides(qs[min(first.sample + 1, 199)])
    free = checker.check_trajectory(qs[: first.sample - 1])
    assert not free.collides and free.min_distance >= 0


def test_dense_sampling_catches_a_collision_between_samples(cell, checker):
    """R1 swings its joint S from one side of the positioner to the other, the torch low: both end points
    are free, the middle of the swing passes through the table."""
    a, b = into_positioner(cell), into_positioner(cell)
    a[0] -= 40 * DEG
    b[0] += 40 * DEG
    assert not checker.collides(a) and not checker.collides(b)
    assert not checker.check_trajectory(np.array([a, b]), max_step=None).collides
    report = checker.check_trajectory(np.array([a, b]), max_step=1 * DEG)
    assert report.collides and report.first_collision.sample == 0  # reported on the segment's first sample
    assert any("S1." in p.a + p.b for p in report.collisions)


def test_adjacent_links_are_filtered_but_obstacles_are_not(cell, checker):
    insp = checker.drake.scene_graph.model_inspector()
    ids = {name: gid for gid, name in checker.drake.geometry_names.items()}
    assert insp.CollisionFiltered(ids["R1.link_1"], ids["R1.link_2"])
    assert insp.CollisionFiltered(ids["R1.link_1"], ids["R1.base"])
    assert not insp.CollisionFiltered(ids["R1.link_1"], ids["obstacle.welder"])
    assert not insp.CollisionFiltered(ids["R1.link_3"], ids["R1.link_5"])
    assert not insp.CollisionFiltered(ids["R1.torch"], ids["R1.link_4"])
    assert not insp.CollisionFiltered(ids["R1.torch"], ids["R2.scanner"])


def wall(cell, n_layers=10, layer_height=0.002):
    return PartGeometry.stacked_layers("S1.tcp", 0.065, 0.004, [layer_height] * n_layers)


def test_torch_welding_on_top_of_the_part_is_free_but_plunging_collides(cell, checker):
    part = wall(cell)
    X_WS = cell.pose(cell.home, "S1.tcp")
    top = X_WS[:3, 3] + X_WS[:3, 2] * (part.centers[-1, 2] + part.sizes[-1, 2] / 2)
    q_weld = solve_torch_pose(cell, into_positioner(cell), top + [0, 0, 0.002], np.array([0, 0, -1.0]))
    assert not checker.collides(q_weld, part=part)
    q_plunge = solve_torch_pose(cell, q_weld, top - [0, 0, 0.040], np.array([0, 0, -1.0]))
    report = checker.check(q_plunge, part=part)
    assert report.collides
    names = {n for p in report.collisions for n in (p.a, p.b)}
    assert "R1.torch" in names and any(n.startswith("part.box_") for n in names)
    # the same pose without the part does not collide with the part: the part is state, not cell
    assert not any(n.startswith("part.") for p in checker.check(q_plunge).collisions for n in (p.a, p.b))


def test_part_on_the_table_does_not_collide_with_its_carrier(cell, checker):
    report = checker.check(cell.home, part=wall(cell, n_layers=30))
    assert not report.collides


def test_part_moves_with_the_positioner(cell, checker):
    """A tall part hits the torch at home only when the table is rotated under it."""
    part = PartGeometry("S1.tcp", [[0.0, 0.0, 0.3]], [0.05, 0.05, 0.6])
    X_WS = cell.pose(cell.home, "S1.tcp")
    tcp = X_WS[:3, 3] + [0.0, 0.0, 0.15]
    q = solve_torch_pose(cell, into_positioner(cell), tcp + [0.0, 0.12, 0.0], np.array([0, 0, -1.0]))
    assert not checker.collides(q, part=part)
    shifted = PartGeometry("S1.tcp", [[0.0, -0.12, 0.3]], [0.05, 0.05, 0.6])
    shifted_world = (X_WS @ np.r_[shifted.centers[0], 1.0])[:3]
    assert np.linalg.norm(shifted_world[:2] - (tcp + [0, 0.12, 0])[:2]) < 0.2
    assert checker.collides(q, part=shifted) or checker.check(q, part=shifted).min_distance < 0.05


def test_densify_bounds_the_step_and_keeps_the_samples():
    qs = np.array([[0.0, 0.0], [0.1, -0.05], [0.1, -0.05], [0.4, 0.0]])
    dense, origin = densify(qs, 0.02)
    assert np.abs(np.diff(dense, axis=0)).max() <= 0.02 + 1e-12
    for i, q in enumerate(qs):
        assert any(np.allclose(d, q) for d in dense[origin == i])
    assert np.all(np.diff(origin) >= 0) and origin[-1] == 3


def test_bad_configurations_are_clear_errors(cell, checker):
    with pytest.raises(InvalidInput, match="shape"):
        checker.check(np.zeros(6))
    q = cell.home.copy()
    q[3] = np.nan
    with pytest.raises(InvalidInput, match="non-finite"):
        checker.check_trajectory(np.array([cell.home, q]))
    with pytest.raises(InvalidInput, match="unknown frame"):
        checker.check(cell.home, part=PartGeometry("S9.tcp", [[0, 0, 0]], [[1, 1, 1]]))
    with pytest.raises(InvalidInput, match="positive sizes"):
        PartGeometry("S1.tcp", [[0, 0, 0]], [[0.1, 0.0, 0.1]])


def test_thinning_keeps_every_dropped_sample_near_a_kept_one():
    from waamopt.cell.collision import thin

    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(scale=0.002, size=(500, 3)), axis=0)
    spike = np.array([[0.0], [1.0], [0.0], [0.0]])  # out and back within one sample: must not be dropped
    for qs in (walk, spike):
        kept = thin(qs, 0.01)
        assert kept[0] == 0 and kept[-1] == len(qs) - 1
        for i in range(len(qs)):
            before = kept[kept <= i].max()
            assert np.abs(qs[i] - qs[before]).max() <= 0.01 + 1e-12
    assert len(thin(walk, 0.01)) < 250


def test_positioner_clears_its_own_base_over_the_tilt_range(cell, checker):
    for tilt in np.linspace(cell.lower[12], cell.upper[12], 39):
        for rotate in (0.0, np.pi / 3, np.pi):
            q = cell.home.copy()
            q[12:] = tilt, rotate
            assert not checker.collides(q), f"S1 at tilt {np.degrees(tilt):.0f} deg"


def _greedy_thin(qs, max_step):
    """The definition of thinning, one sample at a time (reference for the vectorised `thin`)."""
    keep = [0]
    for i in range(1, len(qs)):
        if np.abs(qs[i] - qs[keep[-1]]).max() > max_step:
            if i - 1 > keep[-1]:
                keep.append(i - 1)
            if np.abs(qs[i] - qs[keep[-1]]).max() > max_step:
                keep.append(i)
    if keep[-1] != len(qs) - 1:
        keep.append(len(qs) - 1)
    return np.asarray(keep)


def test_thinning_equals_the_one_by_one_definition():
    from waamopt.cell.collision import thin

    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 300))
        still = rng.random((n, 1)) < rng.uniform(0.0, 0.9)  # stretches where nothing moves
        qs = np.cumsum(rng.normal(scale=rng.uniform(1e-4, 0.05), size=(n, 3)) * ~still, axis=0)
        step = rng.uniform(0.002, 0.1)
        np.testing.assert_array_equal(thin(qs, step), _greedy_thin(qs, step))


def test_densify_equals_linear_interpolation_of_each_interval():
    rng = np.random.default_rng(4)
    for _ in range(100):
        qs = np.cumsum(rng.normal(scale=0.05, size=(int(rng.integers(1, 30)), 4)), axis=0)
        dense, origin = densify(qs, 0.02)
        expected, source = [qs[:1]], [0]
        for i in range(len(qs) - 1):
            pieces = max(1, int(np.ceil(np.abs(qs[i + 1] - qs[i]).max() / 0.02)))
            for k in range(1, pieces + 1):
                expected.append(qs[i:i + 1] + k / pieces * (qs[i + 1] - qs[i]))
                source.append(i if k < pieces else i + 1)
        np.testing.assert_allclose(dense, np.concatenate(expected), atol=1e-12)
        np.testing.assert_array_equal(origin, source)


def test_sparser_clearance_still_checks_every_sample(cell, checker):
    q_free, q_hit = cell.home.copy(), into_positioner(cell)
    path = np.array([q_free, q_hit, q_free])
    every, sparse = (checker.check_trajectory(path, max_step=np.radians(1.0), distance_every=k) for k in (1, 5))
    assert every.collides and sparse.collides
    assert {(p.a, p.b) for p in every.collisions} == {(p.a, p.b) for p in sparse.collisions}
    free = np.array([cell.home, cell.home + np.r_[np.zeros(6), np.radians([20, 0, 0, 0, 0, 0]), 0, 0]])
    exact, sampled = (checker.check_trajectory(free, max_step=np.radians(0.5), distance_every=k) for k in (1, 4))
    assert not exact.collides and not sampled.collides
    assert sampled.closest.distance >= exact.closest.distance - 1e-12  # a subset of the same samples
    with pytest.raises(InvalidInput, match="distance_every"):
        checker.check_trajectory(free, distance_every=0)


# ------------------------------------------------------------------ convex hulls (the part as deposited)


def _as_hulls(part):
    """The same boxes as convex hulls of their corners."""
    unit = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    hulls = tuple(c + (unit * s) @ R.T for c, s, R in zip(part.centers, part.sizes, part.rotations))
    return PartGeometry(part.frame, np.zeros((0, 3)), np.zeros((0, 3)), hulls=hulls)


def test_a_hull_reports_like_the_box_it_equals(cell, checker):
    """Collisions, penetration depth and clearance against a hull of a box's corners equal those against the
    box (Drake Convex vs Box), and the pairs name the hulls."""
    boxes = wall(cell)
    hulls = _as_hulls(boxes)
    assert hulls.names[0] == "part.hull_0" and hulls.n_shapes == boxes.n_shapes
    X_WS = cell.pose(cell.home, "S1.tcp")
    top = X_WS[:3, 3] + X_WS[:3, 2] * (boxes.centers[-1, 2] + boxes.sizes[-1, 2] / 2)
    q_weld = solve_torch_pose(cell, into_positioner(cell), top + [0, 0, 0.002], np.array([0, 0, -1.0]))
    q_plunge = solve_torch_pose(cell, q_weld, top - [0, 0, 0.040], np.array([0, 0, -1.0]))
    for q in (q_weld, q_plunge, cell.home):
        a, b = checker.check(q, part=boxes), checker.check(q, part=hulls)
        assert a.collides == b.collides
        assert b.min_distance == pytest.approx(a.min_distance, abs=1e-6)
    plunge = checker.check(q_plunge, part=hulls)
    assert plunge.min_distance < -0.005 and any(p.b.startswith("part.hull_") or p.a.startswith("part.hull_")
                                                 for p in plunge.collisions)


def test_banded_part_finds_the_plunge_and_frees_the_weld_on_its_top(cell, checker):
    """A tube as deposited (few hulls per band): the torch 2 mm above the top layer's bead is free, 40 mm
    down into the wall collides, named by the top layer's shape."""
    from waamopt.part import Part, place
    from meshes import tube_mesh
    from waamopt.slicing import slice_part
    from waamopt.slicing.deposited import banded_geometry, layer_boxes

    part = place(Part(name="tube", mesh=tube_mesh(height=0.024), layer_height=2.34e-3, bead_width=4e-3), yaw_deg=0.0)
    layers = slice_part(part, (1.5e-3, 3e-3))
    deposited = banded_geometry([layer_boxes(layer, 4e-3) for layer in layers])
    assert len(layers) >= 9 and deposited.n_shapes < 20 and deposited.hulls
    X_WS = cell.pose(cell.home, "S1.tcp")
    k = int(np.argmax(layers[-1].points[:, 1]))  # the rim point farthest along +y of the table
    rim = (X_WS @ np.r_[layers[-1].points[k], 1.0])[:3]
    q_weld = solve_torch_pose(cell, into_positioner(cell), rim + [0, 0, 0.002], np.array([0, 0, -1.0]))
    free = checker.check(q_weld, part=deposited)
    assert not free.collides
    q_plunge = solve_torch_pose(cell, q_weld, rim - [0, 0, 0.040], np.array([0, 0, -1.0]))  # the torch box: 26 mm up
    hit = checker.check(q_plunge, part=deposited)
    assert hit.collides and hit.min_distance < 0
    top = f"part.layer{layers[-1].index}."
    assert any(n.startswith(top) for p in hit.collisions for n in (p.a, p.b) if n.startswith("part."))


def test_part_geometry_refuses_flat_hulls_and_wrong_labels():
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 0.01
    with pytest.raises(InvalidInput, match="flat"):
        PartGeometry("S1.tcp", np.zeros((0, 3)), np.zeros((0, 3)), hulls=(cube * [1, 1, 0],))
    with pytest.raises(InvalidInput, match="labels"):
        PartGeometry("S1.tcp", [[0, 0, 0]], [[0.01, 0.01, 0.01]], hulls=(cube,), labels=("a",))
    with pytest.raises(InvalidInput, match="labels"):
        PartGeometry("S1.tcp", [[0, 0, 0]], [[0.01, 0.01, 0.01]], hulls=(cube,), labels=("a", "a"))
    named = PartGeometry("S1.tcp", [[0, 0, 0]], [[0.01, 0.01, 0.01]], hulls=(cube,), labels=("layer0.box", "layers0-3.sector1of4"))
    assert named.names == ["part.layer0.box", "part.layers0-3.sector1of4"]


# ----- issue 25, item 6: the clearance that matters, per kind, without pairs a motion does not move -----

def test_pairs_are_kinds_torch_and_scanner_apart(cell, checker):
    """The torch and the scanner against the part are kinds of their own (one 'tool-part' line hid which)."""
    kind = checker.pair_kind
    assert kind("R1.torch", "part.box_0") == kind("part.hull_2", "R1.torch") == "torch-part"
    assert kind("part.box_0", "R2.scanner") == "scanner-part"
    assert kind("S1.tilt", "part.box_0") == kind("R1.link_6", "part.box_0") == "robot-part"
    assert kind("R1.torch", "S1.plate") == kind("R1.link_4", "R2.link_4") == "robot-robot"
    assert kind("R1.link_1", "obstacle.wall") == "robot-cell"
    assert kind("R2.link_4", "R2.scanner") == "self"


def test_a_pair_the_motion_does_not_move_is_no_clearance_of_it(cell, checker):
    """At home the positioner's table is 10 mm from its own base column. A motion of R1 alone cannot change
    that distance: it is no clearance of that motion (the headline of every plan was such a pair, 'min
    clearance 3.6 mm', R2.link_4 vs R2.scanner); a motion that tilts the table can, and reports it."""
    arm = np.tile(cell.home, (5, 1))
    arm[:, 0] += np.linspace(0.0, 0.3, 5)  # R1.S turns
    report = checker.check_trajectory(arm)
    assert report.closest.pair == "S1.base_column vs S1.table"  # (still the nearest pair of all)
    assert "S1.base_column vs S1.table" not in {p.pair for p in report.by_kind.values()}
    assert all(p.a.startswith("R1.") or p.b.startswith("R1.") for p in report.by_kind.values())  # what R1 moves
    tilt = np.tile(cell.home, (5, 1))
    tilt[:, 12] += np.linspace(0.0, 0.05, 5)  # S1.tilt moves the table relative to the column
    report = checker.check_trajectory(tilt)
    assert report.by_kind["self"].pair == "S1.base_column vs S1.table"
    assert report.closest.kind == "self" and report.headline.kind != "self"  # a group against itself: no headline
    assert report.clearance == report.headline.distance > report.min_distance
    single = checker.check(cell.home)  # one configuration: every pair counts
    assert single.by_kind["self"].distance == pytest.approx(single.min_distance)


def test_the_closest_pair_of_each_kind_carries_its_points(cell, checker):
    """Each kind's closest pair is the minimum over the samples, with its witness points in the world frame
    (their distance is the pair's), its sample and configuration: where it is."""
    part = PartGeometry.stacked_layers("S1.tcp", length=0.065, width=0.004, heights=[0.002] * 5)
    q = cell.home.copy()
    X_WS = cell.pose(q, "S1.tcp")
    z = X_WS[:3, 2]
    qs = np.array([solve_torch_pose(cell, q, X_WS[:3, 3] + (0.010 + 0.004 * k) * z + 0.02 * k * X_WS[:3, 0], -z)
                   for k in range(4)])
    report = checker.check_trajectory(qs, part=part, max_step=None)
    torch = report.by_kind["torch-part"]
    assert torch.kind == "torch-part" and torch.a == "R1.torch" and torch.b.startswith("part.")
    assert np.linalg.norm(torch.points[1] - torch.points[0]) == pytest.approx(abs(torch.distance), abs=1e-6)
    each = [checker.clearances(q_k, part=part)["torch-part"].distance for q_k in qs]
    assert torch.distance == pytest.approx(min(each)) and torch.sample == int(np.argmin(each))
    np.testing.assert_array_equal(torch.q, qs[torch.sample])
    assert report.headline.kind in ("torch-part", "robot-part", "robot-robot")
    assert report.clearance == min(p.distance for k, p in report.by_kind.items() if k != "self")
