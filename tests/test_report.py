"""Plots and the 3D view of a plan: built from the plan's data, written atomically, the view self-contained
and shown by a real (headless) browser."""

import base64
import json
import math
import os
import re
from dataclasses import replace

import headless_browser
import numpy as np
import pytest

from waamopt.errors import InvalidInput
from waamopt.report import plots, write_plots, write_view
from waamopt.report.facts import joints_at, layers_before, step_starts
from waamopt.files import write_atomically
from waamopt.report.view import (FIELD_OF_VIEW_DEG, FRAMING, _keyframes, _pieces, bead_pieces, camera_pose, speed_colour,
                                  step_labels)


@pytest.fixture(scope="module")
def plan(wall_plan):
    return wall_plan


@pytest.fixture(scope="module")
def view(plan, tmp_path_factory):
    path = tmp_path_factory.mktemp("view") / "view.html"
    return write_view(plan.scene(), path, fps=10.0)


def read_png(path):
    import matplotlib.image

    return matplotlib.image.imread(path)[..., :3]


# ----------------------------------------------------------------------------------------------- plots


def test_plots_are_written_as_pngs(plan, tmp_path):
    paths = write_plots(plan, tmp_path / "plots")
    assert [p.name for p in paths] == ["layers.png", "joints.png", "torch_speed.png", "collision_margin.png"]
    assert sorted(os.listdir(tmp_path / "plots")) == sorted(p.name for p in paths)  # no temporary files left
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        image = read_png(path)
        assert image.shape[0] >= 400 and image.shape[1] >= 900
        assert image.std() > 0.05, f"{path.name} looks blank"


def test_layer_curves_are_the_plans_layers(plan):
    data = plots.layer_curves(plan)
    assert data.index == tuple(layer.index for layer in plan.layers)
    for points, layer in zip(data.points, plan.layers):
        np.testing.assert_array_equal(points, layer.points)
    assert [i for i, welded in zip(data.index, data.planned) if welded] == [0, 1]


def test_joint_series_are_the_trajectories_on_the_plan_clock(plan):
    data = plots.joint_series(plan, max_points=3000)
    assert len(data.t) <= 3000 + 2 * len(plan.steps)
    assert np.all(np.diff(data.t) >= 0)
    assert data.t[0] == 0 and data.t[-1] == pytest.approx(plan.cycle_time)
    np.testing.assert_array_equal(data.lower, plan.cell.lower)
    np.testing.assert_array_equal(data.upper, plan.cell.upper)
    # every plotted sample is the trajectory's joint vector at that plan time
    rows = np.linspace(0, len(data.t) - 1, 50).astype(int)
    q, _ = joints_at(plan, data.t[rows])
    np.testing.assert_allclose(data.q[rows], q, atol=1e-6)
    assert [kind for _, _, kind in data.spans] == [s.kind for s in plan.steps]


def test_plan_clock(plan):
    starts = step_starts(plan)
    assert starts[-1] == pytest.approx(plan.cycle_time)
    weld = next(i for i, s in enumerate(plan.steps) if s.kind == "weld")
    t = starts[weld] + np.array([0.0, 1.0, plan.steps[weld].trajectory.duration - 1e-6])
    q, index = joints_at(plan, t)
    assert np.all(index == weld)
    np.testing.assert_allclose(q[1], plan.steps[weld].trajectory.at(1.0), atol=1e-12)
    # the part grows after each weld: the retract of layer 0 sees layer 0, the approach of layer 1 too
    before = {(s.layer, s.kind): b for s, b in zip(plan.steps, layers_before(plan))}
    assert before[(0, "weld")] == () and before[(0, "retract")] == (0,)
    assert before[(1, "weld")] == (0,) and before[(1, "scan")] == (0, 1)


def test_torch_speed_is_the_speed_relative_to_the_part(plan):
    """Checked against finite differences of the torch point in the part frame (FK only)."""
    data = plots.torch_speeds(plan)
    welds = [s for s in plan.steps if s.kind == "weld"]
    assert [d.layer for d in data] == [s.layer for s in welds]
    for d, step in zip(data, welds):
        tr = step.trajectory
        np.testing.assert_allclose(d.command, plan.nominal_speed)
        X_WS, X_WT = plan.cell.pose(tr.q, "S1.tcp"), plan.cell.pose(tr.q, "R1.torch")
        p_ST = np.einsum("nji,nj->ni", X_WS[:, :3, :3], X_WT[:, :3, 3] - X_WS[:, :3, 3])
        v_fd = np.linalg.norm(np.gradient(p_ST, tr.t, axis=0), axis=1)
        steady = (tr.s > 0.005) & (tr.s < tr.s[-1] - 0.005)
        np.testing.assert_allclose(d.v[steady], v_fd[steady], rtol=2e-3)
        assert np.abs(d.v[steady] / d.command[steady] - 1).max() < 0.01


def test_collision_margins_agree_with_the_plans_checks(plan):
    data = plots.collision_margins(plan)
    starts = step_starts(plan)
    assert [m.step for m in data] == list(range(len(plan.steps)))
    for m, step in zip(data, plan.steps):
        assert 5 <= len(m.t) <= 201
        assert np.all(np.diff(m.t) >= 0)
        assert starts[m.step] - 1e-9 <= m.t[0] and m.t[-1] <= starts[m.step + 1] + 1e-9
        assert np.all(m.distance <= m.window + 1e-12)
        # the plan's dense check found its minimum at a configuration the plot includes
        assert m.distance.min() == pytest.approx(step.collision.min_distance, abs=1e-9)
        assert np.all(m.distance > 0)


# ------------------------------------------------------------------------------------------------ view


def data_payloads(html: str) -> list[bytes]:
    """The scene commands the static page carries as base64 data: URLs."""
    return [base64.b64decode(p) for p in re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)]


def test_view_is_one_self_contained_animated_file(plan, view):
    html = view.path.read_text()
    assert view.size == view.path.stat().st_size < 8_000_000
    assert os.listdir(view.path.parent) == ["view.html"]  # no temporary file left
    # nothing is loaded from elsewhere: no remote scripts, styles, images or frames
    assert not re.search(r'<(script|link|img|iframe)[^>]+(src|href)\s*=\s*["\']?(https?:)?//', html, re.IGNORECASE)
    assert "<script" in html and "MeshCat" in html  # the viewer is inlined
    assert view.frames == math.floor(plan.cycle_time * view.fps + 1e-9) + 1
    payloads = data_payloads(html)
    animation = [p for p in payloads if b"set_animation" in p]
    assert len(animation) == 1
    for frame in ("R1.link_1", "R1.link_6", "R2.link_6", "S1.table", "S1.tcp"):  # every robot moves
        assert f"/waamopt/cell/{frame}".encode() in animation[0]
    scene = b"".join(payloads)
    for layer in (0, 1):  # the part grows along each weld
        assert f"part/layer_{layer}/piece_0_0".encode() in animation[0]
        assert f"part/layer_{layer}/piece_12_0".encode() in scene  # 65 mm in 5 mm pieces


def test_view_of_a_failed_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "view.html"
    path.write_text("old")
    with pytest.raises(TypeError):
        write_atomically(path, 12345)
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["view.html"]


def test_view_refuses_bad_settings(plan, tmp_path):
    from dataclasses import replace

    with pytest.raises(InvalidInput, match="fps"):
        write_view(plan.scene(), tmp_path / "v.html", fps=0)
    with pytest.raises(InvalidInput, match="no motions"):
        write_view(replace(plan.scene(), steps=()), tmp_path / "v.html")
    with pytest.raises(InvalidInput, match="no motions"):
        write_plots(replace(plan, steps=()), tmp_path / "plots")
    assert os.listdir(tmp_path) == []


def test_keyframes_replay_the_motion_within_tolerance():
    """What the viewer does between keyframes (linear position, slerp rotation) reproduces every sample."""
    from scipy.spatial.transform import Rotation, Slerp

    t = np.linspace(0.0, 10.0, 1001)
    angle = 0.5 * np.sin(t)
    X = np.repeat(np.eye(4)[None], len(t), axis=0)
    X[:, :3, :3] = Rotation.from_rotvec(np.outer(angle, [0.3, 0.0, 1.0])).as_matrix()
    X[:, :3, 3] = np.column_stack([np.cos(angle), np.sin(angle), 0.1 * t])
    X[400:600] = X[400]  # standing still
    keep = _keyframes(X, position_tol=1e-3, angle_tol=np.radians(0.25))
    assert keep[0] == 0 and keep[-1] == len(t) - 1 and len(keep) < 150
    assert {400, 599} <= set(keep) and not set(keep) & set(range(401, 599))
    rows = np.arange(len(t))
    p = np.column_stack([np.interp(rows, keep, X[keep, j, 3]) for j in range(3)])
    assert np.linalg.norm(p - X[:, :3, 3], axis=1).max() <= 1e-3 + 1e-12
    slerp = Slerp(keep, Rotation.from_matrix(X[keep, :3, :3]))
    assert (slerp(rows) * Rotation.from_matrix(X[:, :3, :3]).inv()).magnitude().max() <= np.radians(0.25) + 1e-9


def test_pieces_cover_the_layer(plan):
    layer = plan.layers[0]
    pieces = list(_pieces(layer, 5e-3))
    ends = [end for _, end in pieces]
    assert len(pieces) == math.ceil(layer.length / 5e-3)
    assert ends[-1] == pytest.approx(layer.length)
    assert sum(piece.length for piece, _ in pieces) == pytest.approx(layer.length, rel=1e-9)
    np.testing.assert_allclose(pieces[0][0].points[0], layer.points[0])
    np.testing.assert_allclose(pieces[-1][0].points[-1], layer.points[-1])


# --------------------------------------------------------------------------------------------- browser


@pytest.mark.slow
def test_browser_shows_the_cell_offline(plan, view, tmp_path):
    """Headless Chromium, network blocked: no console error, no remote request, and a screenshot with the
    cell in it (the orange welding robot and the blue scanning robot, among many colours)."""
    if headless_browser.chromium() is None:
        if os.environ.get("WAAMOPT_REQUIRE_BROWSER") == "1":
            pytest.fail("chromium is required (WAAMOPT_REQUIRE_BROWSER=1) but not installed")
        pytest.skip("chromium is not installed (apt-get install chromium); set WAAMOPT_REQUIRE_BROWSER=1 to require it")
    shot = tmp_path / "view.png"
    status = "document.getElementById('waamopt-status').textContent"
    report = headless_browser.open_page(view.path.resolve().as_uri(), str(shot), settle=3.0,
                                        expressions=("document.title", status, CAMERA))
    assert report.loaded
    # the tab says what it shows; the status line gives plan time, layer and what moves (issue 15, item 11)
    assert report.values["document.title"] == "wall_er4043 - waamopt"
    assert re.fullmatch(r"wall_er4043: t = \d+\.\d of \d+ s, layer \d+, (weld, arc on|scan, laser on|approach|retract|move)",
                        report.values[status]), report.values[status]
    assert report.errors == []
    assert report.remote_requests == []
    assert report.canvases >= 1
    image = read_png(shot)
    assert image.shape[:2] == (800, 1280)
    pixels = image.reshape(-1, 3)
    background = np.median(pixels, axis=0)
    assert (np.abs(pixels - background).max(axis=1) > 0.1).mean() > 0.2, "the page is (nearly) blank"
    assert len(np.unique((pixels * 15).round(), axis=0)) > 100
    r, g, b = pixels.T
    orange = (r > 0.6) & (g > 0.25) & (g < 0.75) & (b < 0.3)
    assert orange.mean() > 0.005, "no welding robot (orange) in the screenshot"
    # the page opens framed on the part (issue 25, item 8: it showed the part a few pixels wide): its camera is
    # the one camera_pose places (three.js is y-up: world (x, y, z) is (x, z, -y) there), at our field of view;
    # the scanning robot is out of that frame
    fov, camera, target = json.loads(report.values[CAMERA])
    wanted_camera, wanted_target = camera_pose(plan.scene())
    y_up = lambda p: [p[0], p[2], -p[1]]  # noqa: E731
    assert fov == FIELD_OF_VIEW_DEG
    np.testing.assert_allclose(target, y_up(wanted_target), atol=1e-6)
    np.testing.assert_allclose(camera, y_up(wanted_camera), atol=1e-6)


CAMERA = ("JSON.stringify([viewer.camera.fov, viewer.camera.matrixWorld.elements.slice(12, 15), "
          "viewer.controls.target.toArray()])")  # the page's camera: field of view, position, target (three.js)


def test_the_speed_map_is_every_layers_speed_along_its_path(plan):
    data = plots.torch_speeds(plan)
    m = plots.speed_map(data, bin_width=1e-3)
    assert m.layers == tuple(d.layer for d in data) and m.speed.shape == (len(data), len(m.s))
    for row, d in enumerate(data):
        inside = m.s <= d.s[-1]
        np.testing.assert_allclose(m.speed[row, inside], np.interp(m.s[inside], d.s, d.v))
        assert np.all(np.isnan(m.speed[row, ~inside]))
        steady = inside & (m.s > 0.005) & (m.s < d.s[-1] - 0.005)
        assert np.abs(m.ratio[row, steady] - 1).max() < 0.01


def test_clearances_are_reported_by_kind(plan):
    """The torch-to-part clearance is its own line, apart from robot links, robots and the cell (issue 15:
    the margin plot named R2.link_4 vs R2.scanner, a pair of one robot, as the minimum)."""
    data = plots.collision_margins(plan)
    first = min(m.layer for m in data)
    welds = [m for m in data if m.kind == "weld" and m.layer > first]  # (on a part deposited before them)
    assert welds
    for m in data:
        np.testing.assert_allclose(m.distance, np.min(np.vstack(list(m.by_kind.values())), axis=0))
        for kind, pair in m.closest_by_kind.items():
            a, b = pair.split(" - ")
            if kind in ("torch-part", "scanner-part"):
                assert {a.split(".")[0], b.split(".")[0]} & {"part"} and ({a, b} & {"torch-part": {"R1.torch"},
                                                                                    "scanner-part": {"R2.scanner"}}[kind])
            elif kind == "self":
                assert a.split(".")[0] == b.split(".")[0]
            elif kind == "robot-robot":
                assert a.split(".")[0] != b.split(".")[0] and "part" not in (a.split(".")[0], b.split(".")[0])
    # while welding, the torch is the closest thing to the part, well under the search window
    assert all(m.by_kind["torch-part"].min() < m.by_kind["robot-part"].min() for m in welds)
    assert all(m.by_kind["torch-part"].min() < 0.5 * m.window for m in welds)


def test_joints_are_drawn_in_degrees_against_their_limits(plan):
    """joints.png showed every axis as a 0..1 fraction of its range: a multi-turn rotate axis (+-344 deg on
    the multi-turn cell, a few degrees of motion) became a flat line (issue 15, item 10)."""
    data = plots.joint_series(plan, max_points=3000)
    panels = plots.joint_panels(data, plan.cell)
    assert [p.name for p in panels] == [f"{j.group}.{j.name}" for j in plan.cell.joints]
    for panel, joint in zip(panels, plan.cell.joints):
        np.testing.assert_allclose(panel.degrees, np.degrees(data.q[:, joint.index]))
        assert (panel.lower, panel.upper) == pytest.approx((math.degrees(joint.lower), math.degrees(joint.upper)))
        lo, hi = panel.degrees.min(), panel.degrees.max()
        assert panel.view[0] < lo and hi < panel.view[1]  # the motion is in view ...
        assert panel.view[1] - panel.view[0] <= max(1.3 * (hi - lo) + 10.0 + 6.0, 0)  # ... and fills it
        assert panel.margin == pytest.approx(min(lo - panel.lower, panel.upper - hi))


def test_joints_png_draws_the_panels_in_degrees(plan, monkeypatch):
    """The figure itself: each axis's curve is its values in degrees, its y range the panel's view, its red
    dashed lines the limits in view, its label in degrees (the drawing, not only the data behind it)."""
    drawn = []
    monkeypatch.setattr(plots, "_png", lambda fig: drawn.append(fig) or b"")
    data = plots.joint_series(plan, max_points=3000)
    plots.plot_joints(data, plan.cell)
    panels = {p.name: p for p in plots.joint_panels(data, plan.cell)}
    axes = [ax for ax in drawn[0].axes if ax.get_visible()]
    assert len(axes) == len(panels)
    for ax in axes:
        panel = panels[ax.get_ylabel().removesuffix(" (deg)")]
        assert ax.get_ylabel().endswith(" (deg)") and ax.get_ylim() == pytest.approx(panel.view)
        curve = next(line for line in ax.get_lines() if line.get_linestyle() == "-")
        np.testing.assert_allclose(curve.get_ydata(), panel.degrees)
        limits = sorted(line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--")
        assert limits == pytest.approx([v for v in (panel.lower, panel.upper) if panel.view[0] <= v <= panel.view[1]])


# ------------------------------------------------------------- issue 25, item 8: read at a glance


def _drawn(monkeypatch, module=plots):
    """The figures a plot function draws (instead of their PNG bytes)."""
    figures = []
    monkeypatch.setattr(module, "_png", lambda fig: figures.append(fig) or b"")
    return figures


def test_the_speed_scale_shows_a_stop_as_a_stop(plan, monkeypatch):
    """torch_speed.png's colours were clipped at the speed caps: a torch standing still read as the lower cap
    (4.3 mm/s). The scale spans every speed drawn and the caps, which are marked on it."""
    caps = plan.speed_range
    s = np.linspace(0.0, 0.06, 121)
    v = np.full_like(s, plan.nominal_speed)
    v[60:64] = 0.2e-3  # the torch all but stops for 2 mm
    stopping = plots.TorchSpeed(5, s, v, np.full_like(s, plan.nominal_speed), "layer 5")
    m = plots.speed_map([stopping], bin_width=0.5e-3)
    scale = plots.speed_scale(m, caps)
    assert scale.lo <= np.nanmin(m.speed) <= 0.3e-3 < caps[0] and scale.hi >= max(np.nanmax(m.speed), caps[1])
    assert scale.caps == tuple(caps)
    figures = _drawn(monkeypatch)
    plots.plot_torch_speed([stopping], caps, "stop")
    mesh = figures[0].axes[0].collections[0]
    assert (mesh.norm.vmin, mesh.norm.vmax) == pytest.approx((scale.lo / 1e-3, scale.hi / 1e-3))
    bar = next(ax for ax in figures[0].axes if ax.get_ylabel().startswith("torch speed"))
    assert sorted(line.get_ydata()[0] for line in bar.get_lines()) == pytest.approx([c / 1e-3 for c in caps])
    # the plan's own welds: every speed on the scale, each row named by its layer (and pass)
    data = plots.torch_speeds(plan)
    assert [d.label for d in data] == [plan.layers[d.layer].label for d in data]
    drawn = plots.speed_map(data)
    scale = plots.speed_scale(drawn, caps)
    assert scale.lo <= np.nanmin(drawn.speed) and scale.hi >= np.nanmax(drawn.speed)


def test_layers_png_labels_z_once_and_every_plot_names_the_problem(plan, monkeypatch, tmp_path):
    """The 3D view's z label stood beside the side view's: 'z (mm)' twice; each title names the problem."""
    figures = _drawn(monkeypatch)
    write_plots(plan, tmp_path)
    assert len(figures) == 4
    layers = figures[0]
    labels = [label for ax in layers.axes for label in (ax.get_xlabel(), ax.get_ylabel(), getattr(ax, "get_zlabel", str)())]
    assert labels.count("z (mm)") == 1, labels
    for fig in figures:
        assert fig._suptitle.get_text().startswith(f"{plan.name}: 22 layers sliced, 2 planned")


def _run(strategy, speeds_mm_s, problem="wall_er4043"):
    from waamopt.loop.result import LoopResult
    from waamopt.paths import SpeedProfile

    commands = tuple(SpeedProfile(np.linspace(0.0, 0.065, len(v) + 1), np.asarray(v) * 1e-3) for v in speeds_mm_s)
    return LoopResult(problem, strategy, 0, "stepwise", (), commands)


def test_speeds_png_draws_every_layer_without_an_axis_offset(monkeypatch):
    """speeds.png drew 4 layers of the run with a '+4.299' offset on its speed axis (commands a few thousandths
    apart read as a flat line of thousandths); now every layer, speeds in plain mm/s, the problem in the title."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from waamopt.loop import plots as loop_plots

    layers = [[4.299 + 0.001 * k, 4.3, 4.301 - 0.0005 * k] for k in range(9)]
    data = loop_plots.plot_data({"open_loop": _run("open_loop", layers[:1] * 9), "qp": _run("qp", layers)})
    fig = loop_plots.speeds_figure(data)
    FigureCanvasAgg(fig).draw()
    ax = next(a for a in fig.axes if a.get_title().startswith("wall_er4043: qp"))
    assert len([line for line in ax.get_lines() if len(line.get_xdata()) > 1]) >= 9  # every layer's command
    assert ax.yaxis.get_major_formatter().get_offset() == ""
    low, high = ax.get_ylim()
    assert high - low >= 1.0  # thousandths of a mm/s are not blown up to fill the axis
    assert all(a.get_title().startswith("wall_er4043: ") for a in fig.axes if a.get_title())


def scene_messages(html: str) -> list[dict]:
    """The scene commands of the static page, decoded (msgpack, as Meshcat sends them; dask's distributed,
    a dependency, brings the reader)."""
    import msgpack

    return [msgpack.unpackb(p, raw=False, strict_map_key=False) for p in data_payloads(html)]


def test_the_view_opens_framed_on_the_part(plan, view):
    """It opened with the part a few pixels wide (0.8 m away at Meshcat's 75 deg). The camera looks at the
    middle of the part from its side, away from the welding robot, close enough that the part's bounding
    sphere fills FRAMING of the view's height; the page carries that camera."""
    scene = plan.scene()
    camera, target = camera_pose(scene)
    X_WS = plan.cell.pose(plan.steps[0].trajectory.q[0], "S1.tcp")
    bounds = plan.part.mesh.bounds
    np.testing.assert_allclose(target, X_WS[:3, :3] @ bounds.mean(axis=0) + X_WS[:3, 3], atol=1e-12)
    radius, distance = np.linalg.norm(bounds[1] - bounds[0]) / 2, np.linalg.norm(camera - target)
    assert math.tan(FIELD_OF_VIEW_DEG * math.pi / 360) * FRAMING == pytest.approx(radius / distance, rel=1e-9)
    assert 2 * math.atan(radius / distance) > 0.4 * math.radians(FIELD_OF_VIEW_DEG)
    base = plan.cell.pose(plan.steps[0].trajectory.q[0], "R1.base")[:3, 3]
    assert (camera - target)[:2] @ (target - base)[:2] > 0 and camera[2] > target[2]  # away from R1, above
    y_up = lambda p: pytest.approx([p[0], p[2], -p[1]], abs=1e-9)  # noqa: E731  (three.js world)
    messages = scene_messages(view.path.read_text())
    lens = next(m for m in messages if m["type"] == "set_object" and m["path"] == "/Cameras/default/rotated")
    assert lens["object"]["object"]["fov"] == FIELD_OF_VIEW_DEG
    assert next(m for m in messages if m["type"] == "set_target")["value"] == y_up(target)
    assert next(m["value"] for m in messages if m["type"] == "set_property" and m["property"] == "position"
                and m["path"] == "/Cameras/default/rotated/<object>") == y_up(camera)


def _channels(rgb: int) -> np.ndarray:
    """The 0-255 channels of a three.js colour (0xRRGGBB)."""
    return np.array([(rgb >> 16) & 255, (rgb >> 8) & 255, rgb & 255])


def test_beads_are_coloured_by_their_planned_speed(plan, tmp_path):
    """Beads were all one colour. Each piece takes the colour of the speed commanded at its middle, on the
    scale of the speed caps; the page draws it so and its legend gives the scale."""
    scene = plan.scene()
    assert set(scene.bead_speeds) == {0, 1} and scene.speed_range == plan.speed_range
    nominal = speed_colour(plan.nominal_speed, plan.speed_range)
    for bead in bead_pieces(scene):
        assert bead.speed == pytest.approx(plan.nominal_speed) and bead.colour == nominal
    lo, hi = plan.speed_range
    length = plan.weld_of(0).trajectory.s[-1]
    from waamopt.paths import SpeedProfile

    varied = replace(scene, bead_speeds={0: SpeedProfile(np.array([0.0, length / 2, length]), np.array([lo, hi]))},
                     steps=tuple(s for s in scene.steps if s.layer == 0))
    beads = bead_pieces(varied)
    assert [b.speed for b in beads] == pytest.approx([lo if b.middle < length / 2 else hi for b in beads], rel=1e-9)
    slow, fast = speed_colour(lo, plan.speed_range), speed_colour(hi, plan.speed_range)
    assert beads[0].colour == slow and beads[-1].colour == fast and slow[2] > slow[0] and fast[0] > fast[2]  # blue, red
    path = tmp_path / "varied.html"
    write_view(varied, path)
    html = path.read_text()
    drawn = {m["path"]: m["object"]["materials"][0]["color"] for m in scene_messages(html)
             if m["type"] == "set_object" and "/part/layer_0/piece_" in m["path"]}
    for bead in beads:
        colour = _channels(drawn[f"/waamopt/cell/S1.tcp/part/layer_0/piece_{bead.number}_0"])
        assert np.abs(colour - 255 * np.asarray(bead.colour[:3])).max() <= 1  # (to the 8 bits a channel has)
    assert f"beads: planned speed" in html and f"{lo * 1e3:.1f}-{hi * 1e3:.1f} mm/s" in html


def test_the_closest_pair_is_marked_when_it_is_closest(plan, tmp_path):
    """The clearances that matter are marked in the view: a red line between the pair's closest points,
    shown for a while around the moment it is closest, and named in the legend."""
    from waamopt.plan.model import ClearanceMark

    points = np.array([[1.66, -0.81, -0.2146], [1.66, -0.81, -0.2421]])
    mark = ClearanceMark("torch-part", "R1.torch vs part.box_0", 0.0275, 5.0, points)
    path = tmp_path / "marked.html"
    write_view(replace(plan.scene(), marks=(mark,)), path)
    html = path.read_text()
    messages = scene_messages(html)
    line = next(m for m in messages if m["type"] == "set_object" and m["path"] == "/waamopt/marks/0_torch-part/line")
    array = line["object"]["geometries"][0]["data"]["attributes"]["position"]["array"]  # (a little-endian Float32Array)
    drawn = np.frombuffer(array.data, dtype="<f4").reshape(-1, 3)
    np.testing.assert_allclose(drawn, points, atol=1e-6)
    animation = next(m for m in messages if m["type"] == "set_animation")
    track = next(a for a in animation["animations"] if a["path"] == "/waamopt/marks/0_torch-part")
    keys = track["clip"]["tracks"][0]["keys"]
    fps = track["clip"]["fps"]
    assert [(k["time"] / fps, k["value"]) for k in keys] == [(0.0, False), (4.0, True), (6.0, False)]
    assert "red: torch to part 27.5 mm (R1.torch vs part.box_0) at t = 5.0 s" in html


def test_a_pass_is_not_called_a_layer(plan, tmp_path):
    """The status line said 'layer 1' for the second pass of layer 0; it names the layer, and the pass where
    passes are not layers."""
    scene = plan.scene()
    second = replace(plan.layers[1], level=0, region=1)  # as if layer 0 had two regions
    relabelled = replace(scene, layers=(plan.layers[0], second) + tuple(plan.layers[2:]))
    labels = step_labels(relabelled)
    assert {label for label, step in zip(labels, scene.steps) if step.layer == 1} == {"layer 0 region 1 (pass 1)"}
    assert {label for label, step in zip(labels, scene.steps) if step.layer == 0} == {"layer 0"}
    path = tmp_path / "passes.html"
    write_view(relabelled, path)
    assert '"layer 0 region 1 (pass 1)"' in path.read_text()


@pytest.mark.slow
def test_a_plans_marks_are_its_clearances_that_matter(tmp_path):
    """Plan.scene() marks each kind that matters the plan measured (a window wide enough for the torch to the
    part and to the positioner's plate): the summary's pair, distance, time and points."""
    from planning import fast_problem
    from waamopt.cell.collision import HEADLINE_KINDS
    from waamopt.plan import plan_part
    from waamopt.problem import load_problem

    near = plan_part(load_problem(fast_problem(tmp_path, max_layers=2, planning__clearance_window_mm=50.0)))
    clearances, marks = near.clearances(), near.scene().marks
    assert {m.kind for m in marks} == {k for k in HEADLINE_KINDS if clearances[k]} == {"torch-part", "robot-robot"}
    for mark in marks:
        entry = clearances[mark.kind]
        assert (mark.pair, mark.distance / 1e-3, mark.t) == (entry["pair"], pytest.approx(entry["distance_mm"], abs=1e-3),
                                                            pytest.approx(entry["t_s"], abs=1e-3))
        np.testing.assert_allclose(mark.points / 1e-3, entry["points_mm"], atol=1e-3)
