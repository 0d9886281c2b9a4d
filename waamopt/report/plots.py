"""PNG plots of a plan (matplotlib `Figure` objects on the Agg canvas; pyplot's global state is not used).

Each plot has a data function that returns exactly what is drawn (SI units; tests check it against the
plan) and a drawing function: layers on the part, joints against their limits, torch speed along each weld
layer against its command, and the collision margin along the plan.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cell.collision import CLEARANCE_KINDS, CollisionChecker
from ..errors import InvalidInput
from ..files import write_atomically
from ..paths import MotionKind
from ..plan import Plan
from ..retiming import relative_speed
from ..slicing.deposited import deposited_geometry
from ..units import MM
from .facts import layers_before, step_starts

KIND_COLOURS = {MotionKind.MOVE: "0.55", MotionKind.APPROACH: "tab:purple", MotionKind.WELD: "tab:orange",
                MotionKind.RETRACT: "tab:green", MotionKind.SCAN: "tab:blue"}
DPI = 110
MESH_MAX_FACES = 5000  # the part's mesh is drawn under the layers only up to this size
CLEARANCE_WINDOW = 0.1  # m: clearances are measured up to this far (the torch stands off the part by ~15-25 mm)


# --------------------------------------------------------------------------------------------- the data


@dataclass(frozen=True)
class LayerCurves:
    """The sliced passes in the part frame: index (the pass), points (n, 3) m, whether the plan welds it, and
    the layer (level) it belongs to (what the colours show)."""

    index: tuple[int, ...]
    points: tuple[np.ndarray, ...]
    planned: tuple[bool, ...]
    level: tuple[int, ...] = ()


@dataclass(frozen=True)
class JointSeries:
    """Every axis over plan time: t (k,) s, q (k, n_joints) rad (trajectory samples, thinned to at most
    `max_points`), the limits (n_joints,) rad, and each step's [start, end] time and kind."""

    t: np.ndarray
    q: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    spans: tuple[tuple[float, float, str], ...]


@dataclass(frozen=True)
class TorchSpeed:
    """One weld pass: its index (`layer`, as the plan counts passes) and label (`Layer.label`: the layer, and
    the pass where passes are not layers), path position s (k,) m, torch speed relative to the part v (k,)
    m/s, command (k,) m/s."""

    layer: int
    s: np.ndarray
    v: np.ndarray
    command: np.ndarray
    label: str = ""


@dataclass(frozen=True)
class Margin:
    """One motion: plan times t (k,) s and the minimum signed distance (k,) m over all checked pairs with
    the part as deposited before it (distances beyond `window` read `window`); the same per kind of pair
    (`by_kind`: CLEARANCE_KINDS -> (k,) m: torch-part, scanner-part, robot-part, robot-robot, robot-cell, self); the
    closest pair and, per kind, its closest pair."""

    step: int
    kind: str
    layer: int
    t: np.ndarray
    distance: np.ndarray
    window: float
    closest: str
    by_kind: dict = None
    closest_by_kind: dict = None


def layer_curves(plan: Plan) -> LayerCurves:
    planned = plan.planned_layers()
    return LayerCurves(tuple(layer.index for layer in plan.layers),
                       tuple(np.asarray(layer.points) for layer in plan.layers),
                       tuple(layer.index in planned for layer in plan.layers),
                       tuple(layer.level for layer in plan.layers))


def joint_series(plan: Plan, max_points: int = 20000) -> JointSeries:
    """The trajectories' own samples on the plan clock (each step thinned by a stride to keep at most about
    max_points in all; every step keeps its first and last sample)."""
    starts = step_starts(plan)
    total = sum(len(s.trajectory.t) for s in plan.steps)
    stride = max(1, math.ceil(total / max_points))
    t, q = [], []
    for start, step in zip(starts, plan.steps):
        rows = np.unique(np.r_[np.arange(0, len(step.trajectory.t), stride), len(step.trajectory.t) - 1])
        t.append(start + step.trajectory.t[rows])
        q.append(step.trajectory.q[rows])
    spans = tuple((float(a), float(b), s.kind) for a, b, s in zip(starts, starts[1:], plan.steps))
    return JointSeries(np.concatenate(t), np.concatenate(q), np.asarray(plan.cell.lower), np.asarray(plan.cell.upper), spans)


def torch_speeds(plan: Plan) -> list[TorchSpeed]:
    """Per weld step, the torch's speed relative to the part (forward kinematics and Jacobians at the
    trajectory's dense samples) and the commanded speed at the same path positions."""
    cell = plan.cell
    torch, table = cell.tool_frame("weld"), cell.require_part_frame()
    if torch is None:
        raise InvalidInput(f"cell {cell.name!r}: no welding group with a 'torch' frame to plot the torch speed of")
    out = []
    for step in plan.welds():
        tr = step.trajectory
        speeds = tr.speeds or step.path.speeds
        command = speeds.at(tr.s) if speeds is not None else np.full(len(tr.s), plan.nominal_speed)
        out.append(TorchSpeed(step.layer, np.asarray(tr.s), relative_speed(tr, cell, torch, table), np.asarray(command),
                              plan.layers[step.layer].label))
    return out


@dataclass(frozen=True)
class SpeedMap:
    """Torch speed relative to the part on a grid of weld layers x path position: layers (L,), s (M,) m bin
    centres, speed and ratio (L, M) (m/s; achieved / commanded), NaN past a layer's end."""

    layers: tuple[int, ...]
    s: np.ndarray
    speed: np.ndarray
    ratio: np.ndarray


def speed_map(data: list[TorchSpeed], bin_width: float = 0.5e-3) -> SpeedMap:
    """The weld layers' torch speeds (`torch_speeds`) binned along the path: each bin the mean over the
    trajectory samples in it (interpolated where a bin holds none)."""
    length = max((float(d.s[-1]) for d in data), default=0.0)
    n = max(1, int(math.ceil(length / bin_width)))
    s = (np.arange(n) + 0.5) * bin_width
    speed, ratio = np.full((len(data), n), np.nan), np.full((len(data), n), np.nan)
    for row, d in enumerate(data):
        inside = s <= d.s[-1]
        speed[row, inside] = np.interp(s[inside], d.s, d.v)
        ratio[row, inside] = np.interp(s[inside], d.s, d.v / d.command)
    return SpeedMap(tuple(d.layer for d in data), s, speed, ratio)


@dataclass(frozen=True)
class SpeedScale:
    """The colour scale of the torch speed map (m/s): from the slowest to the fastest of the speeds drawn and
    the caps (a stop reads as a stop, not as the lower cap), and the caps, marked on it."""

    lo: float
    hi: float
    caps: tuple[float, ...]


def speed_scale(m: SpeedMap, caps=None) -> SpeedScale:
    """The scale that shows every speed of the map as it is: it spans the map's speeds and the caps."""
    values = m.speed[np.isfinite(m.speed)]
    bounds = [float(v) for v in (*(caps or ()), *((values.min(), values.max()) if len(values) else ()))]
    lo, hi = (min(bounds), max(bounds)) if bounds else (0.0, 1.0)
    return SpeedScale(lo, hi if hi > lo else lo + 1e-3, tuple(caps or ()))


def collision_margins(plan: Plan, period: float = 0.25, min_samples: int = 5, max_samples: int = 200, checker=None) -> list[Margin]:
    """Per motion, the minimum signed distance recomputed at trajectory samples about `period` s apart
    (min_samples to max_samples per motion) plus the configuration the plan's own dense check
    found closest, with the part as deposited before the motion (boxes as the planner built them)."""
    if not plan.steps:
        return []
    window = max(max(s.collision.max_distance for s in plan.steps), CLEARANCE_WINDOW)
    checker = checker or CollisionChecker(plan.cell, max_distance=window)
    layers = {layer.index: layer for layer in plan.layers}
    parts = {}
    starts = step_starts(plan)
    out = []
    for i, (step, before) in enumerate(zip(plan.steps, layers_before(plan))):
        if before not in parts:
            parts[before] = deposited_geometry([layers[k] for k in before], plan.part.bead_width, frame=plan.cell.require_part_frame())
        tr = step.trajectory
        n = int(np.clip(math.ceil(tr.duration / period) + 1, min_samples, max_samples))
        rows = np.unique(np.linspace(0, len(tr.t) - 1, n).round().astype(int))
        t, qs = list(starts[i] + tr.t[rows]), list(tr.q[rows])
        closest = step.collision.closest
        if closest is not None:  # where the plan's dense check found the minimum
            t.append(starts[i] + tr.t[min(closest.sample, len(tr.t) - 1)])
            qs.append(np.asarray(closest.q))
        order = np.argsort(t, kind="stable")
        reports = [checker.clearances(q, part=parts[before]) for q in qs]
        by_kind = {kind: np.array([r[kind].distance if kind in r else window for r in reports])[order]
                   for kind in CLEARANCE_KINDS}
        closest_by_kind = {}
        for kind in CLEARANCE_KINDS:
            found = [r[kind] for r in reports if kind in r]
            if found:
                near = min(found, key=lambda p: p.distance)
                closest_by_kind[kind] = f"{near.a} - {near.b}"
        overall = np.min(np.vstack(list(by_kind.values())), axis=0)
        kinds = [k for k in CLEARANCE_KINDS if k in closest_by_kind]
        worst = min(kinds, key=lambda k: by_kind[k].min()) if kinds else None
        out.append(Margin(i, step.kind, step.layer, np.asarray(t)[order], overall, window,
                          closest_by_kind.get(worst, ""), by_kind, closest_by_kind))
    return out


# ------------------------------------------------------------------------------------------ the drawings


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=DPI, layout="constrained")


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    return buffer.getvalue()


def _layer_colours(indices):
    from matplotlib import colormaps
    from matplotlib.colors import Normalize

    norm = Normalize(min(indices), max(max(indices), min(indices) + 1))
    return colormaps["viridis"], norm


def plot_layers(data: LayerCurves, mesh=None, title: str = "") -> bytes:
    """Left: the layer curves in 3D (on a faint drawing of the part's mesh, if given and not too large);
    right: a side view along the part's long horizontal axis (mm). Welded layers coloured by index, the
    rest grey."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.ticker import MaxNLocator
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = _figure(12, 5)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    side = fig.add_subplot(1, 2, 2)
    levels = data.level or data.index
    cmap, norm = _layer_colours(levels)
    everything = np.concatenate(data.points) / MM
    xy = everything[:, :2] - everything[:, :2].mean(axis=0)
    u = np.linalg.eigh(xy.T @ xy)[1][:, -1]  # the long horizontal axis
    for level, points, planned in zip(levels, data.points, data.planned):
        p = points / MM
        colour, width = (cmap(norm(level)), 1.6) if planned else ("0.75", 0.8)
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, lw=width)
        side.plot(p[:, :2] @ u, p[:, 2], color=colour, lw=width)
    if mesh is not None and len(mesh.faces) <= MESH_MAX_FACES:
        ax3.add_collection3d(Poly3DCollection(np.asarray(mesh.triangles) / MM, facecolor="0.55", edgecolor="none", alpha=0.18))
    span = np.ptp(everything, axis=0)
    ax3.set_box_aspect(np.maximum(span, span.max() * 0.25))
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    # (the 3D view's z label would stand right beside the side view's: one z label, the side view's)
    ax3.set(xlabel="x (mm)", ylabel="y (mm)", title="layers in the part frame (x, y, z in mm)")
    side.set(xlabel="along the part (mm)", ylabel="z (mm)", title="side view")
    side.set_aspect("equal", adjustable="datalim")
    side.grid(alpha=0.3)
    fig.colorbar(ScalarMappable(norm, cmap), ax=side, label="layer (welded; grey: not planned)")
    if title:
        fig.suptitle(title)
    return _png(fig)


def _shade_steps(ax, spans) -> None:
    for a, b, kind in spans:
        if kind.main:
            ax.axvspan(a, b, color=KIND_COLOURS[kind], alpha=0.12, lw=0)


@dataclass(frozen=True)
class JointPanel:
    """One axis as joints.png draws it: its name, its values (k,) deg over the series' time, its limits
    (deg), the y range shown (deg: the motion and the nearer limits) and its margin to the limits (deg)."""

    name: str
    degrees: np.ndarray
    lower: float
    upper: float
    view: tuple[float, float]
    margin: float


def joint_panels(data: JointSeries, cell) -> list[JointPanel]:
    """Every axis in degrees against its limits; the view spans the motion (padded) and the limits within
    3 deg of it, so a multi-turn rotate axis shows its turns instead of a flat line."""
    out = []
    for joint in cell.joints:
        values = np.degrees(data.q[:, joint.index])
        lower, upper = math.degrees(joint.lower), math.degrees(joint.upper)
        lo, hi = float(values.min()), float(values.max())
        pad = max(0.15 * (hi - lo), 5.0)
        out.append(JointPanel(f"{joint.group}.{joint.name}", values, lower, upper,
                              (max(lower - 3.0, lo - pad), min(upper + 3.0, hi + pad)), min(lo - lower, upper - hi)))
    return out


def plot_joints(data: JointSeries, cell, title: str = "") -> bytes:
    """One panel per axis, a column per group: the axis in degrees over plan time with its limits (red
    dashed; the panel spans the motion and the nearer limits, so a multi-turn rotate axis shows its turns);
    welds and scans shaded."""
    rows = max(len(g.indices) for g in cell.groups)
    fig = _figure(4.2 * len(cell.groups), 1.45 * rows + 0.8)
    axes = fig.subplots(rows, len(cell.groups), sharex=True, squeeze=False)
    panels = joint_panels(data, cell)
    for col, group in enumerate(cell.groups):
        for row in range(rows):
            ax = axes[row, col]
            if row >= len(group.indices):
                ax.set_visible(False)
                continue
            panel = panels[group.indices[row]]
            _shade_steps(ax, data.spans)
            ax.plot(data.t, panel.degrees, lw=1.0, color="tab:blue")
            for limit in (panel.lower, panel.upper):
                if panel.view[0] <= limit <= panel.view[1]:
                    ax.axhline(limit, color="tab:red", lw=1.0, ls="--")
            ax.set_ylim(*panel.view)
            ax.set_ylabel(f"{panel.name} (deg)", fontsize=8)
            ax.set_title(f"limits [{panel.lower:.0f}, {panel.upper:.0f}] deg; margin {panel.margin:.1f}", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        axes[len(group.indices) - 1, col].set_xlabel("plan time (s)")
    fig.supxlabel("shaded: weld orange, scan blue; red dashed: joint limits (shown where within view)", fontsize=8)
    if title:
        fig.suptitle(title)
    return _png(fig)


def plot_torch_speed(data: list[TorchSpeed], caps=None, title: str = "") -> bytes:
    """The torch speed relative to the part as a map of weld layer x path position (mm/s; caps, if given,
    bound the colour scale), and beside it achieved / commanded (1 = on command; the start and stop ramps
    are the blue ends)."""
    from matplotlib.colors import TwoSlopeNorm

    fig = _figure(12, 5.5)
    left, right = fig.subplots(1, 2, sharey=True)
    if not data:
        left.text(0.5, 0.5, "no weld in this plan", ha="center", va="center", transform=left.transAxes)
    else:
        m = speed_map(data)
        rows = np.arange(len(m.layers) + 1) - 0.5
        edges = np.append(m.s - (m.s[1] - m.s[0] if len(m.s) > 1 else m.s[0]) / 2, m.s[-1] + (m.s[1] - m.s[0] if len(m.s) > 1 else m.s[0]) / 2)
        scale = speed_scale(m, caps)
        image = left.pcolormesh(edges / MM, rows, m.speed / MM, cmap="viridis", vmin=scale.lo / MM, vmax=scale.hi / MM,
                                shading="flat")
        bar = fig.colorbar(image, ax=left, label="torch speed rel. part (mm/s)" + ("; white: the caps" if scale.caps else ""))
        for cap in scale.caps:
            bar.ax.axhline(cap / MM, color="white", lw=1.5)
        ratio = right.pcolormesh(edges / MM, rows, m.ratio, cmap="coolwarm_r", norm=TwoSlopeNorm(1.0, 0.9, 1.05),
                                 shading="flat")
        fig.colorbar(ratio, ax=right, label="achieved / commanded", extend="both")
        ticks = np.arange(len(m.layers)) if len(m.layers) <= 25 else np.linspace(0, len(m.layers) - 1, 12).round().astype(int)
        names = [d.label or f"pass {d.layer}" for d in data]
        left.set_yticks(ticks, [names[k].removeprefix("layer ") for k in ticks])
    left.set(xlabel="path position along the pass (mm)", ylabel="layer (and pass, where a layer has several)",
             title="torch speed")
    right.set(xlabel="path position along the pass (mm)", title="achieved / commanded (start and stop ramps: blue)")
    if title:
        fig.suptitle(title)
    return _png(fig)


KIND_STYLES = {"torch-part": "tab:red", "scanner-part": "tab:blue", "robot-part": "tab:orange", "robot-robot": "tab:purple",
               "robot-cell": "tab:brown", "self": "0.5"}


def plot_collision_margin(data: list[Margin], title: str = "") -> bytes:
    """Clearance (mm) over plan time by kind of pair: the tools (torch, scanner) to the part as deposited,
    the robots to the part, robot to robot, robot to the cell, a group to itself; the closest pair of each
    kind named in the legend; zero in red; welds and scans shaded."""
    fig = _figure(12, 5)
    ax = fig.add_subplot()
    if not data:
        ax.text(0.5, 0.5, "no motion in this plan", ha="center", va="center", transform=ax.transAxes)
    window = data[0].window if data else 0.0
    for kind, colour in KIND_STYLES.items():
        t = np.concatenate([m.t for m in data]) if data else np.zeros(0)
        d = np.concatenate([m.by_kind[kind] for m in data]) if data else np.zeros(0)
        if not len(d) or d.min() >= window:
            continue
        k = int(np.argmin(d))
        pair = next((m.closest_by_kind.get(kind, "") for m in data if m.by_kind[kind].min() <= d[k]), "")
        ax.plot(t, d / MM, color=colour, lw=1.1, marker=".", ms=2.5, label=f"{kind}: min {d[k] / MM:.1f} mm ({pair})")
    for m in data:
        if m.kind.main:
            ax.axvspan(m.t[0], m.t[-1], color=KIND_COLOURS[m.kind], alpha=0.08, lw=0)
    if data:
        ax.axhline(window / MM, color="0.5", lw=0.8, ls=":")
        ax.set_ylim(min(0.0, min(m.distance.min() for m in data) / MM) - 5, window / MM * 1.08)
    ax.axhline(0.0, color="tab:red", lw=1.0)
    ax.set(xlabel="plan time (s)   (shaded: weld orange, scan blue)", ylabel="clearance (mm)",
           title="clearance by kind with the part as deposited (dotted: search window; farther reads as the window)")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return _png(fig)


def plot_title_counts(plan: Plan) -> str:
    """What a plot's title says of the plan: its layers, and its passes where they are not its layers."""
    levels = len({layer.level for layer in plan.layers})
    planned = {plan.layers[i].level for i in plan.planned_layers()}
    passes = f" ({len(plan.layers)} passes)" if len(plan.layers) != levels else ""
    return f"{levels} layers sliced{passes}, {len(planned)} planned"


def write_plots(plan: Plan, folder) -> list[Path]:
    """Write layers.png, joints.png, torch_speed.png and collision_margin.png into `folder` (made if
    missing; all four are rendered before any is written, and each is written atomically). Returns the paths."""
    if not plan.steps:
        raise InvalidInput(f"plots: the plan of {plan.name!r} has no motions")
    name = f"{plan.name}: {plot_title_counts(plan)}"
    images = {
        "layers.png": plot_layers(layer_curves(plan), plan.part.mesh, name),
        "joints.png": plot_joints(joint_series(plan), plan.cell, name),
        "torch_speed.png": plot_torch_speed(torch_speeds(plan), plan.speed_range, name),
        "collision_margin.png": plot_collision_margin(collision_margins(plan), name),
    }
    folder = Path(folder)
    paths = []
    for filename, data in images.items():
        write_atomically(folder / filename, data)
        paths.append(folder / filename)
    return paths
