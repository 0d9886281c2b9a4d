"""Plots and the 3D view of a plan: built from the plan's data, written atomically, the view self-contained
and shown by a real (headless) browser."""

import base64
import math
import os
import re

import headless_browser
import numpy as np
import pytest

from waamopt.errors import InvalidInput
from waamopt.report import plots, write_plots, write_view
from waamopt.report.facts import joints_at, layers_before, step_starts
from waamopt.files import write_atomically
from waamopt.report.view import _keyframes, _pieces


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
def test_browser_shows_the_cell_offline(view, tmp_path):
    """Headless Chromium, network blocked: no console error, no remote request, and a screenshot with the
    cell in it (the orange welding robot and the blue scanning robot, among many colours)."""
    if headless_browser.chromium() is None:
        if os.environ.get("WAAMOPT_REQUIRE_BROWSER") == "1":
            pytest.fail("chromium is required (WAAMOPT_REQUIRE_BROWSER=1) but not installed")
        pytest.skip("chromium is not installed (apt-get install chromium); set WAAMOPT_REQUIRE_BROWSER=1 to require it")
    shot = tmp_path / "view.png"
    status = "document.getElementById('waamopt-status').textContent"
    report = headless_browser.open_page(view.path.resolve().as_uri(), str(shot), settle=3.0,
                                        expressions=("document.title", status))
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
    blue = (b > 0.5) & (r < 0.3) & (g < 0.6)
    assert orange.mean() > 0.005, "no welding robot (orange) in the screenshot"
    assert blue.mean() > 0.005, "no scanning robot (blue) in the screenshot"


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
    apart read as a flat line of thousandths); now every layer, coloured by layer, speeds in plain mm/s, the
    problem in the title."""
    from waamopt.loop import plots as loop_plots

    layers = [[4.299 + 0.001 * k, 4.3, 4.301 - 0.0005 * k] for k in range(9)]
    results = {"open_loop": _run("open_loop", layers[:1] * 9), "qp": _run("qp", layers)}
    runs = loop_plots.speed_commands(results)
    assert [(r.strategy, r.layers) for r in runs] == [("qp", tuple(range(9)))]
    for profile, wanted in zip(runs[0].profiles, layers):
        np.testing.assert_allclose(profile.speeds, np.asarray(wanted) * 1e-3)
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = loop_plots.speeds_figure(results)
    FigureCanvasAgg(fig).draw()
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 9
    assert ax.yaxis.get_major_formatter().get_offset() == ""
    low, high = ax.get_ylim()
    assert high - low >= 1.0  # thousandths of a mm/s are not blown up to fill the axis
    assert fig._suptitle.get_text().startswith("wall_er4043: ")
    for figure in (loop_plots.heights_figure, loop_plots.layer_std_figure):
        assert figure({"qp": _run("qp", layers)})._suptitle.get_text().startswith("wall_er4043: ")
