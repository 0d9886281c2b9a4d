"""The plan as a 3D animation in one self-contained HTML file (Drake's Meshcat, recorded and exported).

Every collision primitive of the cell is drawn on its frame; the moving frames are animated from the joint
values sampled at `fps` on the plan clock, keeping only the samples that the viewer's interpolation between
keyframes would not reproduce within 1 mm and 0.25 deg (a still frame keeps the ends of its still stretch).
The part grows along each weld: the layer is cut into short pieces that appear when the torch has passed them,
each coloured by the speed the plan commands there (`bead_pieces`; the scale is the plan's speed caps, shown
in a legend). A spark marks the contact tip while welding and a line the laser while scanning; the part's
target shape is a faint ghost on the table; each clearance that matters is marked (a red line between the
pair's closest points) around the moment it is closest. The camera starts framed on the part (`camera_pose`).
Meshcat's static HTML inlines its JavaScript and carries the scene as data: URLs, so it opens offline.
"""

from __future__ import annotations

import html as escape
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..cell.collision import CLEARANCE_KINDS
from ..cell.drake_plant import drake_shape
from ..errors import InvalidInput
from ..files import write_atomically
from ..paths import MotionKind
from ..plan import PlanScene
from ..slicing.deposited import deposited_geometry
from ..slicing.layer import Layer
from .facts import joints_at, step_starts

ROOT = "/waamopt"
COLOURS = {  # role or kind -> (r, g, b, a)
    "weld": (0.95, 0.55, 0.10, 1.0),
    "scan": (0.20, 0.45, 0.85, 1.0),
    "positioner": (0.55, 0.55, 0.60, 1.0),
    "obstacle": (0.80, 0.80, 0.78, 0.35),
    "ground": (0.45, 0.47, 0.50, 1.0),
    "tool": (0.15, 0.15, 0.15, 1.0),
    "part": (0.20, 0.75, 0.55, 1.0),
    "ghost": (0.72, 0.75, 0.80, 0.3),
    "spark": (1.0, 0.95, 0.4, 1.0),
    "laser": (1.0, 0.0, 0.0, 1.0),
    "mark": (0.9, 0.0, 0.1, 1.0),
}
GHOST_MAX_FACES = 20000  # a larger target mesh is left out of the view (it would bloat the file)
MAX_PIECES = 200  # per layer: a long layer (a helix) grows in coarser pieces
CAMERA_ELEVATION_DEG = 25.0  # the camera looks at the part from its side, this far above the horizontal
FIELD_OF_VIEW_DEG = 30.0  # the camera's vertical field of view (Meshcat's default, 75 deg, is a wide angle)
FRAMING = 0.45  # the part's bounding sphere fills this much of the view's height at the start ...
CAMERA_DISTANCE = (0.25, 3.5)  # ... from within these distances (m)
MARK_SHOWN = 2.0  # s: a clearance is marked this long around the moment it is closest
SPEED_COLOURS = "turbo"  # the beads' colour map (matplotlib's name), slow (dark blue) to fast (red): bright in the cell


@dataclass(frozen=True)
class ViewInfo:
    """What write_view wrote: the file, its size (bytes), the animation frames, and the time it took (s)."""

    path: Path
    size: int
    frames: int
    fps: float
    seconds: float


def write_view(plan: PlanScene, path, fps: float = 10.0, piece_length: float = 5e-3) -> ViewInfo:
    """Write the plan's animation (weld, scan and every move of all robots, the part growing) to one HTML
    file at `path`, atomically. plan: what to draw (`Plan.scene()`, or a job replay's `replayed_scene`). fps: animation samples per second of plan time; piece_length (m): how finely
    a layer grows along its weld."""
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and 0 < fps <= 120):
        raise InvalidInput(f"view: fps must be a number in (0, 120], got {fps!r}")
    if not piece_length > 0:
        raise InvalidInput(f"view: piece_length must be > 0 m, got {piece_length!r}")
    if not plan.steps:
        raise InvalidInput(f"view: the plan of {plan.name!r} has no motions")
    path = Path(path)
    t0 = time.perf_counter()
    html, frames = view_html(plan, fps, piece_length)
    data = html.encode("utf-8")
    write_atomically(path, data)
    return ViewInfo(path, len(data), frames, float(fps), time.perf_counter() - t0)


def view_html(plan: PlanScene, fps: float = 10.0, piece_length: float = 5e-3) -> tuple[str, int]:
    """The static HTML of the recorded animation and its number of frames."""
    from pydrake.geometry import Meshcat, MeshcatParams  # pydrake's imports are deferred to where they draw

    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(max(level, logging.WARNING))  # not "Meshcat listening for connections at ..."
    try:  # a private server on localhost, stopped when `meshcat` goes away; nothing connects to it
        meshcat = Meshcat(MeshcatParams(host="localhost", show_stats_plot=False))
    finally:
        drake_log.setLevel(level)
    scene = _Scene(plan, meshcat)
    scene.draw_static()
    frames = scene.record(fps, piece_length)
    return _titled(meshcat.StaticHtml(), plan), frames


@dataclass(frozen=True)
class BeadPiece:
    """A piece of a welded layer as the view draws it: its layer (pass index), its number along the layer, the
    piece (a Layer, part frame), the weld path's position at its middle (m), when it appears (s, plan time, on
    a frame of the animation), the speed the plan commands at its middle (m/s; None if the scene has no command
    for the layer) and its colour (r, g, b, a)."""

    layer: int
    number: int
    piece: Layer
    middle: float
    shown: float
    speed: Optional[float]
    colour: tuple


def speed_scale(plan: PlanScene) -> tuple[float, float]:
    """The beads' colour scale (m/s): the plan's speed caps, else the range of its commands."""
    if plan.speed_range is not None:
        return tuple(float(v) for v in plan.speed_range)
    speeds = [float(v) for profile in plan.bead_speeds.values() for v in profile.speeds]
    return (min(speeds), max(speeds)) if speeds else (0.0, 1.0)


def speed_colour(speed, scale: tuple[float, float]) -> tuple:
    """The colour (r, g, b, a) of a bead welded at `speed` (m/s) on the scale; the plain part colour for None."""
    from matplotlib import colormaps  # (deferred as in plots.py: only what draws loads matplotlib)

    if speed is None:
        return COLOURS["part"]
    lo, hi = scale
    return tuple(float(c) for c in colormaps[SPEED_COLOURS](float(np.clip((speed - lo) / max(hi - lo, 1e-12), 0.0, 1.0))))


def bead_pieces(plan: PlanScene, fps: float = 10.0, piece_length: float = 5e-3) -> list[BeadPiece]:
    """Each welded layer cut into pieces of about piece_length (m), each shown once the torch has passed it
    (on the next frame at `fps`), coloured by the commanded speed at its middle."""
    layers = {layer.index: layer for layer in plan.layers}
    starts, scale = step_starts(plan), speed_scale(plan)
    out = []
    for i, step in enumerate(plan.steps):
        if step.kind is not MotionKind.WELD or step.layer not in layers:
            continue
        trajectory, layer = step.trajectory, layers[step.layer]
        profile = plan.bead_speeds.get(step.layer)
        along = trajectory.s[-1] / layer.length  # the weld path runs along the layer (its length may differ slightly)
        begin = 0.0
        for j, (piece, s_end) in enumerate(_pieces(layer, piece_length)):
            t_shown = starts[i] + float(np.interp(s_end * along, trajectory.s, trajectory.t))
            middle = (begin + s_end) / 2 * along
            speed = None if profile is None else float(profile.at(np.clip(middle, 0.0, profile.length)))
            out.append(BeadPiece(step.layer, j, piece, middle, math.ceil(t_shown * fps - 1e-9) / fps, speed,
                                 speed_colour(speed, scale)))
            begin = s_end
    return out


def camera_pose(plan: PlanScene) -> tuple[np.ndarray, np.ndarray]:
    """Where the camera starts and what it looks at (world, m): the middle of the part (its mesh, else its
    layers) on the table at the plan's first configuration, seen from its side (across the part's long axis,
    the part frame's x, on the side away from the welding robot, whose torch then stands behind the part, not
    before it), CAMERA_ELEVATION_DEG above the horizontal, from as far as makes the part's bounding sphere
    FRAMING of the view's height (within CAMERA_DISTANCE): the part fills the view, not a few pixels."""
    cell = plan.cell
    q0 = plan.steps[0].trajectory.q[0]
    table = cell.pose(q0, cell.require_part_frame())
    if plan.mesh is not None:
        bounds = np.asarray(plan.mesh.bounds)
    elif plan.layers:
        points = np.vstack([layer.points for layer in plan.layers])
        bounds = np.array([points.min(axis=0), points.max(axis=0)])
    else:
        bounds = np.zeros((2, 3))
    target = table[:3, :3] @ bounds.mean(axis=0) + table[:3, 3]
    welder = cell.role_group("weld")
    away = target - (cell.pose(q0, cell.base_frame(welder.name))[:3, 3] if welder is not None else np.zeros(3))
    side = np.array([-table[1, 0], table[0, 0], 0.0])  # horizontal, across the part's x axis
    if np.linalg.norm(side) < 1e-6:  # (the part's x axis vertical: look from where the robot is not)
        side = np.array([away[0], away[1], 0.0])
    side = side / max(np.linalg.norm(side), 1e-12) * (1.0 if side @ away >= 0 else -1.0)
    elevation = math.radians(CAMERA_ELEVATION_DEG)
    direction = math.cos(elevation) * side + math.sin(elevation) * np.array([0.0, 0.0, 1.0])
    radius = float(np.linalg.norm(bounds[1] - bounds[0])) / 2
    distance = 2 * radius / (FRAMING * 2 * math.tan(math.radians(FIELD_OF_VIEW_DEG) / 2))
    return target + direction * float(np.clip(distance, *CAMERA_DISTANCE)), target


def step_labels(plan: PlanScene) -> list[str]:
    """How the view's status line names each motion's layer: `Layer.label` (the pass where passes are not
    layers), "pass N" for a pass the scene has no layer of."""
    labels = {layer.index: layer.label for layer in plan.layers}
    return [labels.get(step.layer, f"pass {step.layer}") for step in plan.steps]


def _legend(plan: PlanScene) -> str:
    """The overlay's legend: the beads' speed colours (when the scene has commands) and the marked clearances."""
    parts = []
    if plan.bead_speeds:
        lo, hi = speed_scale(plan)
        stops = ", ".join("rgb({:.0f},{:.0f},{:.0f}) {:.0f}%".format(*(255 * np.asarray(speed_colour(lo + f * (hi - lo), (lo, hi))[:3])),
                                                                      100 * f) for f in np.linspace(0.0, 1.0, 6))
        parts.append(f'beads: planned speed <span style="display:inline-block;width:120px;height:10px;vertical-align:middle;'
                     f'background:linear-gradient(to right, {stops})"></span> {lo * 1e3:.1f}-{hi * 1e3:.1f} mm/s')
    for mark in plan.marks:
        parts.append(escape.escape(f"red: {CLEARANCE_KINDS[mark.kind]} {mark.distance * 1e3:.1f} mm ({mark.pair}) at "
                                   f"t = {mark.t:.1f} s"))
    return "<br>".join(parts)


def _titled(html: str, plan: PlanScene) -> str:
    """The page with the plan's name as its title, a status line over the view (plan time, the layer, and what
    is moving: weld with the arc on, scan, move; read from the animation's clock) and the legend."""
    name = escape.escape(plan.name)
    starts = step_starts(plan)
    steps = [[round(float(a), 3), round(float(b), 3), s.kind, label]
             for a, b, s, label in zip(starts, starts[1:], plan.steps, step_labels(plan))]
    legend = _legend(plan)
    status = (
        '<div id="waamopt-status" style="position:fixed;left:12px;top:10px;z-index:10;font:14px sans-serif;'
        'color:#111;background:rgba(255,255,255,0.85);padding:4px 8px;border-radius:4px">' + name + '</div>\n'
        + ('<div id="waamopt-legend" style="position:fixed;left:12px;bottom:10px;z-index:10;font:13px sans-serif;'
           'color:#111;background:rgba(255,255,255,0.85);padding:4px 8px;border-radius:4px">' + legend + '</div>\n'
           if legend else "")
        + "<script>(function () {\n"
        f"  const steps = {json.dumps(steps)}, total = {float(starts[-1]):.3f}, name = {json.dumps(plan.name)};\n"
        "  const what = {weld: 'weld, arc on', scan: 'scan, laser on', approach: 'approach', retract: 'retract', move: 'move'};\n"
        "  function show() {\n"
        "    const t = (typeof viewer !== 'undefined' && viewer.animator) ? viewer.animator.time : 0;\n"
        "    const step = steps.find(s => t < s[1]) || steps[steps.length - 1];\n"
        "    document.getElementById('waamopt-status').textContent =\n"
        "      `${name}: t = ${t.toFixed(1)} of ${total.toFixed(0)} s, ${step[3]}, ${what[step[2]] || step[2]}`;\n"
        "  }\n"
        "  show(); setInterval(show, 200);\n"
        "})();</script>\n")
    html = html.replace("<title>Drake MeshCat</title>", f"<title>{name} - waamopt</title>", 1)
    return html.replace("</body>", status + "</body>", 1) if "</body>" in html else html + status


class _Scene:
    def __init__(self, plan: PlanScene, meshcat):
        self.plan, self.cell, self.meshcat = plan, plan.cell, meshcat
        self.role = {g.name: g.role for g in self.cell.groups}
        self.part_frame = self.cell.require_part_frame()

    # ----- drawing -----
    def colour(self, shape) -> tuple:
        if shape.name.endswith("ground"):
            return COLOURS["ground"]
        if shape.link == "world":  # cell obstacles on the floor
            return COLOURS["obstacle"]
        if self.cell.frame_specs[shape.frame].joint is None and self.moving(shape.frame):  # on a flange: a tool
            return COLOURS["tool"]
        return COLOURS.get(self.role.get(shape.frame.split(".")[0], ""), COLOURS["obstacle"])

    def draw_static(self) -> None:
        from pydrake.geometry import Meshcat, Rgba, Sphere
        from pydrake.math import RigidTransform

        m = self.meshcat
        m.SetProperty("/Grid", "visible", False)
        m.SetProperty("/Axes", "visible", False)
        for shape in self.cell.shapes:
            path = f"{ROOT}/cell/{shape.frame}/{shape.name}"
            m.SetObject(path, drake_shape(shape), Rgba(*self.colour(shape)))
            m.SetTransform(path, RigidTransform(np.asarray(shape.X_FG)))
        torch, scanner = self.cell.tool_frame("weld"), self.cell.tool_frame("scan")
        if torch:
            m.SetObject(f"{ROOT}/cell/{torch}/spark", Sphere(0.006), Rgba(*COLOURS["spark"]))
        if scanner:
            standoff = self.plan.scan_standoff
            m.SetLine(f"{ROOT}/cell/{scanner}/laser", np.array([[0.0, 0.0], [0.0, 0.0], [0.0, standoff]]), 2.0,
                      Rgba(*COLOURS["laser"]))
        self.draw_ghost()
        q0 = self.plan.steps[0].trajectory.q[0]
        for frame in self.shape_frames():
            m.SetTransform(f"{ROOT}/cell/{frame}", RigidTransform(self.cell.pose(q0, frame)))
        m.SetCamera(Meshcat.PerspectiveCamera(fov=FIELD_OF_VIEW_DEG, near=0.01, far=100.0))
        m.SetCameraPose(*camera_pose(self.plan))

    def draw_ghost(self) -> None:
        from pydrake.geometry import Rgba

        mesh = self.plan.mesh
        if mesh is None or len(mesh.faces) > GHOST_MAX_FACES:
            return
        self.meshcat.SetTriangleMesh(f"{ROOT}/cell/{self.part_frame}/ghost", np.asarray(mesh.vertices, float).T,
                                     np.asarray(mesh.faces, np.int32).T, Rgba(*COLOURS["ghost"]))

    def shape_frames(self) -> list[str]:
        """Frames that carry something drawn, in cell order."""
        used = {s.frame for s in self.cell.shapes} | {self.part_frame}
        used |= {f for f in (self.cell.tool_frame("weld"), self.cell.tool_frame("scan")) if f}
        return [f for f in self.cell.frames if f in used]

    def moving(self, frame: str) -> bool:
        return any(spec.joint is not None for spec in self.cell.chain(frame))

    # ----- animation -----
    def record(self, fps: float, piece_length: float) -> int:
        from pydrake.math import RigidTransform

        m, plan = self.meshcat, self.plan
        starts = step_starts(plan)
        n = math.floor(starts[-1] * fps + 1e-9) + 1
        times = np.arange(n) / fps
        q, index = joints_at(plan, times)
        m.StartRecording(frames_per_second=fps, set_visualizations_while_recording=False)
        for frame in (f for f in self.shape_frames() if self.moving(f)):
            X = self.cell.pose(q, frame)
            for k in _keyframes(X):
                m.SetTransform(f"{ROOT}/cell/{frame}", RigidTransform(X[k]), time_in_recording=float(times[k]))
        kinds = [plan.steps[i].kind for i in index]
        for kind, name in ((MotionKind.WELD, "spark"), (MotionKind.SCAN, "laser")):
            frame = self.cell.tool_frame(kind.tool_role)
            if frame:
                on = np.array([k is kind for k in kinds])
                for k in _switches(on):
                    m.SetProperty(f"{ROOT}/cell/{frame}/{name}", "visible", bool(on[k]), float(times[k]))
        self.record_part(fps, piece_length)
        self.record_marks(fps)
        animation = m.get_mutable_recording()
        animation.set_autoplay(True)
        animation.set_clamp_when_finished(True)
        m.StopRecording()
        m.PublishRecording()
        return n

    def record_part(self, fps: float, piece_length: float) -> None:
        """Each welded layer as pieces (`bead_pieces`), each shown once the torch has passed it."""
        from pydrake.geometry import Box, Rgba
        from pydrake.math import RigidTransform, RotationMatrix

        m = self.meshcat
        for bead in bead_pieces(self.plan, fps, piece_length):
            geometry = deposited_geometry([bead.piece], self.plan.bead_width, frame=self.part_frame)
            for b, (centre, size, rotation) in enumerate(zip(geometry.centers, geometry.sizes, geometry.rotations)):
                path = f"{ROOT}/cell/{self.part_frame}/part/layer_{bead.layer}/piece_{bead.number}_{b}"
                m.SetObject(path, Box(*size), Rgba(*bead.colour))
                m.SetTransform(path, RigidTransform(RotationMatrix(np.array(rotation)), centre))
                m.SetProperty(path, "visible", False, 0.0)
                m.SetProperty(path, "visible", True, bead.shown)

    def record_marks(self, fps: float) -> None:
        """Each clearance that matters as a red line between its pair's closest points (world frame), with a
        dot at each end, shown for MARK_SHOWN around the moment it is closest."""
        from pydrake.geometry import Rgba, Sphere
        from pydrake.math import RigidTransform

        m = self.meshcat
        for k, mark in enumerate(self.plan.marks):
            path = f"{ROOT}/marks/{k}_{mark.kind}"
            m.SetLine(f"{path}/line", np.asarray(mark.points, float).T, 4.0, Rgba(*COLOURS["mark"]))
            for e, point in enumerate(mark.points):
                m.SetObject(f"{path}/end_{e}", Sphere(0.002), Rgba(*COLOURS["mark"]))
                m.SetTransform(f"{path}/end_{e}", RigidTransform(np.asarray(point, float)))
            m.SetProperty(path, "visible", False, 0.0)
            m.SetProperty(path, "visible", True, max(0.0, math.floor((mark.t - MARK_SHOWN / 2) * fps) / fps))
            m.SetProperty(path, "visible", False, math.ceil((mark.t + MARK_SHOWN / 2) * fps) / fps)


def _pieces(layer, piece_length: float):
    """The layer cut by arclength into pieces of about piece_length (m): (Layer, arclength at its end)."""
    s = layer.arclength
    points, normals, thickness = np.asarray(layer.points), np.asarray(layer.normals), np.asarray(layer.thickness)
    if layer.closed:  # the last segment returns to the first point
        points, normals, thickness = (np.concatenate([a, a[:1]]) for a in (points, normals, thickness))
        s = np.append(s, layer.length)
    n = min(max(1, math.ceil(s[-1] / piece_length - 1e-9)), MAX_PIECES)
    edges = np.linspace(0.0, s[-1], n + 1)
    for a, b in zip(edges, edges[1:]):
        inside = (s > a) & (s < b)
        cut = np.concatenate([[a], s[inside], [b]])
        at_cut = np.column_stack([np.interp(cut, s, column) for column in np.column_stack([points, normals]).T])
        nrm = at_cut[:, 3:] / np.linalg.norm(at_cut[:, 3:], axis=1, keepdims=True)
        yield Layer(layer.index, at_cut[:, :3], nrm, np.interp(cut, s, thickness)), float(b)


def _keyframes(X: np.ndarray, position_tol: float = 1e-3, angle_tol: float = math.radians(0.25)) -> np.ndarray:
    """Indices of the poses (k, 4, 4), sampled at equal times, worth recording: the viewer interpolates
    between keyframes (position linearly, rotation by slerp), so a sample is dropped when that interpolation
    between the kept ones reproduces it within position_tol (m) and angle_tol (rad). Still stretches keep
    only their ends. Greedy from the first sample: the longest span is found by doubling and bisection."""
    from scipy.spatial.transform import Rotation

    n = len(X)
    if n <= 2:
        return np.arange(n)
    p = X[:, :3, 3]
    quat = Rotation.from_matrix(X[:, :3, :3]).as_quat()

    def spans(a: int, b: int) -> bool:  # does interpolating a..b reproduce every sample between?
        if b - a < 2:
            return True
        u = (np.arange(a + 1, b) - a) / (b - a)
        p_err = np.linalg.norm(p[a] + u[:, None] * (p[b] - p[a]) - p[a + 1 : b], axis=1).max()
        q0, q1 = quat[a], quat[b] * (1.0 if quat[a] @ quat[b] >= 0 else -1.0)  # the short way, as slerp does
        theta = math.acos(min(1.0, float(q0 @ q1)))
        if theta < 1e-9:
            q = np.tile(q0, (len(u), 1))
        else:
            q = (np.sin((1 - u) * theta)[:, None] * q0 + np.sin(u * theta)[:, None] * q1) / math.sin(theta)
        angle_err = 2 * np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", q, quat[a + 1 : b])), 0.0, 1.0)).max()
        return p_err <= position_tol and angle_err <= angle_tol

    keep, a = [0], 0
    while a < n - 1:
        step = 1
        while a + 2 * step < n and spans(a, a + 2 * step):
            step *= 2
        good, bad = a + step, min(a + 2 * step, n)  # spans(a, good) holds; bad fails or is past the end
        while bad - good > 1:
            mid = (good + bad) // 2
            good, bad = (mid, bad) if spans(a, mid) else (good, mid)
        keep.append(good)
        a = good
    return np.asarray(keep)


def _switches(on: np.ndarray) -> np.ndarray:
    """Indices where a boolean series starts or changes value."""
    return np.flatnonzero(np.concatenate([[True], on[1:] != on[:-1]]))
