"""The plan as a 3D animation in one self-contained HTML file (Drake's Meshcat, recorded and exported).

Every collision primitive of the cell is drawn on its frame; the moving frames are animated from the joint
values sampled at `fps` on the plan clock, keeping only the samples that the viewer's interpolation between
keyframes would not reproduce within 1 mm and 0.25 deg (a still frame keeps the ends of its still stretch).
The part grows along each weld: the layer is cut into short pieces that appear when the torch has passed them. A spark marks the contact tip while welding and a
line the laser while scanning; the part's target shape is a faint ghost on the table.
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

import numpy as np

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
}
GHOST_MAX_FACES = 20000  # a larger target mesh is left out of the view (it would bloat the file)
MAX_PIECES = 200  # per layer: a long layer (a helix) grows in coarser pieces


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


def _titled(html: str, plan: PlanScene) -> str:
    """The page with the plan's name as its title and a status line over the view: plan time, the layer, and
    what is moving (weld with the arc on, scan, move), read from the animation's clock."""
    name = escape.escape(plan.name)
    starts = step_starts(plan)
    steps = [[round(float(a), 3), round(float(b), 3), s.kind, f"layer {s.layer}"] for a, b, s in zip(starts, starts[1:], plan.steps)]
    status = (
        '<div id="waamopt-status" style="position:fixed;left:12px;top:10px;z-index:10;font:14px sans-serif;'
        'color:#111;background:rgba(255,255,255,0.85);padding:4px 8px;border-radius:4px">' + name + '</div>\n'
        "<script>(function () {\n"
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
        from pydrake.geometry import Rgba, Sphere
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
        # frame the part: looking at its middle from the robots' side, far enough to show it and the torch
        table = self.cell.pose(q0, self.part_frame)
        mesh = self.plan.mesh
        extent = float(np.max(mesh.extents)) if mesh is not None else 0.1
        centre = mesh.bounds.mean(axis=0) if mesh is not None else np.zeros(3)
        target = table[:3, :3] @ centre + table[:3, 3]
        direction = np.array([0.6, -3.0, 2.2]) / np.linalg.norm([0.6, -3.0, 2.2])
        m.SetCameraPose(target + direction * float(np.clip(10.0 * extent, 0.8, 3.5)), target)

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
        self.record_part(starts, fps, piece_length)
        animation = m.get_mutable_recording()
        animation.set_autoplay(True)
        animation.set_clamp_when_finished(True)
        m.StopRecording()
        m.PublishRecording()
        return n

    def record_part(self, starts: np.ndarray, fps: float, piece_length: float) -> None:
        """Each welded layer as pieces of about piece_length, each shown once the torch has passed it."""
        from pydrake.geometry import Box, Rgba
        from pydrake.math import RigidTransform, RotationMatrix

        m, plan = self.meshcat, self.plan
        layers = {layer.index: layer for layer in plan.layers}
        bead = plan.bead_width
        for i, step in enumerate(plan.steps):
            if step.kind is not MotionKind.WELD or step.layer not in layers:
                continue
            trajectory = step.trajectory
            for j, (piece, s_end) in enumerate(_pieces(layers[step.layer], piece_length)):
                geometry = deposited_geometry([piece], bead, frame=self.part_frame)
                # the weld path runs along the layer (its length may differ slightly after resampling)
                s_path = s_end / layers[step.layer].length * trajectory.s[-1]
                t_shown = starts[i] + float(np.interp(s_path, trajectory.s, trajectory.t))
                t_shown = math.ceil(t_shown * fps - 1e-9) / fps
                for b, (centre, size, rotation) in enumerate(zip(geometry.centers, geometry.sizes, geometry.rotations)):
                    path = f"{ROOT}/cell/{self.part_frame}/part/layer_{step.layer}/piece_{j}_{b}"
                    m.SetObject(path, Box(*size), Rgba(*COLOURS["part"]))
                    m.SetTransform(path, RigidTransform(RotationMatrix(np.array(rotation)), centre))
                    m.SetProperty(path, "visible", False, 0.0)
                    m.SetProperty(path, "visible", True, t_shown)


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
