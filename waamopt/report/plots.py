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

from ..errors import InvalidInput
from ..units import MM
from .facts import layers_before, part_frame, step_starts, tool_frame
from ..files import write_atomically

KIND_COLOURS = {"move": "0.55", "approach": "tab:purple", "weld": "tab:orange", "retract": "tab:green",
                "scan": "tab:blue"}
DPI = 110
MESH_MAX_FACES = 5000  # the part's mesh is drawn under the layers only up to this size


# --------------------------------------------------------------------------------------------- the data


@dataclass(frozen=True)
class LayerCurves:
    """The sliced layers in the part frame: index, points (n, 3) m, and whether the plan welds it."""

    index: tuple[int, ...]
    points: tuple[np.ndarray, ...]
    planned: tuple[bool, ...]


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
    """One weld layer: path position s (k,) m, torch speed relative to the part v (k,) m/s, command (k,) m/s."""

    layer: int
    s: np.ndarray
    v: np.ndarray
    command: np.ndarray


@dataclass(frozen=True)
class Margin:
    """One motion: plan times t (k,) s and the minimum signed distance (k,) m over all checked pairs with
    the part as deposited before it (distances beyond `window` read `window`); the closest pair."""

    step: int
    kind: str
    layer: int
    t: np.ndarray
    distance: np.ndarray
    window: float
    closest: str


def layer_curves(plan) -> LayerCurves:
    planned = {s.layer for s in plan.steps if s.kind == "weld"}
    return LayerCurves(tuple(layer.index for layer in plan.layers),
                       tuple(np.asarray(layer.points) for layer in plan.layers),
                       tuple(layer.index in planned for layer in plan.layers))


def joint_series(plan, max_points: int = 20000) -> JointSeries:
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


def torch_speeds(plan) -> list[TorchSpeed]:
    """Per weld step, the torch's speed relative to the part (forward kinematics and Jacobians at the
    trajectory's dense samples) and the commanded speed at the same path positions."""
    from ..retiming import relative_speed

    cell = plan.cell
    torch, table = tool_frame(cell, "weld"), part_frame(cell)
    if torch is None:
        raise InvalidInput(f"cell {cell.name!r}: no welding group with a 'torch' frame to plot the torch speed of")
    out = []
    for step in (s for s in plan.steps if s.kind == "weld"):
        tr = step.trajectory
        speeds = tr.speeds or step.path.speeds
        command = speeds.at(tr.s) if speeds is not None else np.full(len(tr.s), plan.nominal_speed)
        out.append(TorchSpeed(step.layer, np.asarray(tr.s), relative_speed(tr, cell, torch, table), np.asarray(command)))
    return out


def collision_margins(plan, period: float = 0.25, min_samples: int = 5, max_samples: int = 200, checker=None) -> list[Margin]:
    """Per motion, the minimum signed distance recomputed at trajectory samples about `period` s apart
    (min_samples to max_samples per motion) plus the configuration the plan's own dense check
    found closest, with the part as deposited before the motion (boxes as the planner built them)."""
    from ..cell.collision import CollisionChecker
    from ..slicing.deposited import deposited_geometry

    if not plan.steps:
        return []
    window = max(s.collision.max_distance for s in plan.steps)
    checker = checker or CollisionChecker(plan.cell, max_distance=window)
    layers = {layer.index: layer for layer in plan.layers}
    parts = {}
    starts = step_starts(plan)
    out = []
    for i, (step, before) in enumerate(zip(plan.steps, layers_before(plan))):
        if before not in parts:
            parts[before] = deposited_geometry([layers[k] for k in before], plan.part.bead_width, frame=part_frame(plan.cell))
        tr = step.trajectory
        n = int(np.clip(math.ceil(tr.duration / period) + 1, min_samples, max_samples))
        rows = np.unique(np.linspace(0, len(tr.t) - 1, n).round().astype(int))
        t, qs = list(starts[i] + tr.t[rows]), list(tr.q[rows])
        closest = step.collision.closest
        if closest is not None:  # where the plan's dense check found the minimum
            t.append(starts[i] + tr.t[min(closest.sample, len(tr.t) - 1)])
            qs.append(np.asarray(closest.q))
        order = np.argsort(t, kind="stable")
        reports = [checker.check(q, part=parts[before]) for q in qs]
        nearest = min(reports, key=lambda r: r.min_distance)
        pair = f"{nearest.closest.a} - {nearest.closest.b}" if nearest.closest else ""
        out.append(Margin(i, step.kind, step.layer, np.asarray(t)[order],
                          np.array([r.min_distance for r in reports])[order], window, pair))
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
    cmap, norm = _layer_colours(data.index)
    everything = np.concatenate(data.points) / MM
    xy = everything[:, :2] - everything[:, :2].mean(axis=0)
    u = np.linalg.eigh(xy.T @ xy)[1][:, -1]  # the long horizontal axis
    for index, points, planned in zip(data.index, data.points, data.planned):
        p = points / MM
        colour, width = (cmap(norm(index)), 1.6) if planned else ("0.75", 0.8)
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, lw=width)
        side.plot(p[:, :2] @ u, p[:, 2], color=colour, lw=width)
    if mesh is not None and len(mesh.faces) <= MESH_MAX_FACES:
        ax3.add_collection3d(Poly3DCollection(np.asarray(mesh.triangles) / MM, facecolor="0.55", edgecolor="none", alpha=0.18))
    span = np.ptp(everything, axis=0)
    ax3.set_box_aspect(np.maximum(span, span.max() * 0.25))
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    ax3.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)", title="layers in the part frame")
    side.set(xlabel="along the part (mm)", ylabel="z (mm)", title="side view")
    side.set_aspect("equal", adjustable="datalim")
    side.grid(alpha=0.3)
    fig.colorbar(ScalarMappable(norm, cmap), ax=side, label="layer (welded; grey: not planned)")
    if title:
        fig.suptitle(title)
    return _png(fig)


def _shade_steps(ax, spans) -> None:
    for a, b, kind in spans:
        if kind in ("weld", "scan"):
            ax.axvspan(a, b, color=KIND_COLOURS[kind], alpha=0.12, lw=0)


def plot_joints(data: JointSeries, cell, title: str = "") -> bytes:
    """One panel per group: every axis as its position within its range (0 = lower, 1 = upper limit) over
    plan time; welds and scans shaded."""
    fig = _figure(12, 2.6 * len(cell.groups))
    axes = fig.subplots(len(cell.groups), 1, sharex=True, squeeze=False)[:, 0]
    fraction = (data.q - data.lower) / (data.upper - data.lower)
    for ax, group in zip(axes, cell.groups):
        _shade_steps(ax, data.spans)
        for i in group.indices:
            joint = cell.joints[i]
            ax.plot(data.t, fraction[:, i], lw=1.0,
                    label=f"{joint.name} [{math.degrees(joint.lower):.0f}, {math.degrees(joint.upper):.0f}] deg")
        for limit in (0.0, 1.0):
            ax.axhline(limit, color="tab:red", lw=1.0, ls="--")
        ax.set(ylim=(-0.05, 1.05), ylabel=f"{group.name}\nposition in range")
        ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8, frameon=False)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("plan time (s)   (shaded: weld orange, scan blue; dashed: joint limits)")
    if title:
        fig.suptitle(title)
    return _png(fig)


def plot_torch_speed(data: list[TorchSpeed], caps=None, title: str = "") -> bytes:
    """Top: torch speed relative to the part along each weld layer (mm/s) and its command (dashed);
    bottom: achieved / commanded."""
    from matplotlib.cm import ScalarMappable

    fig = _figure(11, 6.5)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    if not data:
        top.text(0.5, 0.5, "no weld in this plan", ha="center", va="center", transform=top.transAxes)
    else:
        cmap, norm = _layer_colours([d.layer for d in data])
        for d in data:
            colour = cmap(norm(d.layer))
            top.plot(d.s / MM, d.v / MM, color=colour, lw=1.2)
            top.plot(d.s / MM, d.command / MM, color="k", lw=0.8, ls=(0, (4, 4)), zorder=3)
            bottom.plot(d.s / MM, d.v / d.command, color=colour, lw=1.0)
        fig.colorbar(ScalarMappable(norm, cmap), ax=[top, bottom], label="layer")
    if caps is not None:
        for cap in caps:
            top.axhline(cap / MM, color="0.5", lw=0.8, ls=":")
    top.set(ylabel="torch speed rel. part (mm/s)", title="achieved (coloured by layer) and commanded (black dashed); "
            "dotted: speed caps")
    bottom.axhline(1.0, color="k", lw=0.8, ls="--")
    bottom.set(xlabel="path position along the layer (mm)", ylabel="achieved / commanded", ylim=(0.9, 1.05))
    bottom.text(0.01, 0.04, "the start and stop ramps run off this scale", transform=bottom.transAxes, fontsize=8)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return _png(fig)


def plot_collision_margin(data: list[Margin], title: str = "") -> bytes:
    """Minimum signed distance (mm) over plan time, one line per motion coloured by kind; zero in red."""
    fig = _figure(12, 4.5)
    ax = fig.add_subplot()
    seen = set()
    for m in data:
        ax.plot(m.t, m.distance / MM, color=KIND_COLOURS.get(m.kind, "k"), lw=1.2, marker=".", ms=3,
                label=None if m.kind in seen else m.kind)
        seen.add(m.kind)
    if data:
        worst = min(data, key=lambda m: m.distance.min())
        k = int(np.argmin(worst.distance))
        ax.annotate(f"{worst.distance[k] / MM:.1f} mm: {worst.closest}\n(layer {worst.layer}, {worst.kind})",
                    (worst.t[k], worst.distance[k] / MM), xytext=(10, 25), textcoords="offset points", fontsize=8,
                    arrowprops={"arrowstyle": "->", "lw": 0.8})
        ax.axhline(data[0].window / MM, color="0.5", lw=0.8, ls=":")
        ax.set_ylim(min(0.0, min(m.distance.min() for m in data) / MM) - 5, data[0].window / MM * 1.08)
    ax.axhline(0.0, color="tab:red", lw=1.0)
    ax.set(xlabel="plan time (s)", ylabel="min signed distance (mm)",
           title="collision margin with the part as deposited (dotted: search window; farther reads as the window)")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return _png(fig)


def write_plots(plan, folder) -> list[Path]:
    """Write layers.png, joints.png, torch_speed.png and collision_margin.png into `folder` (made if
    missing; all four are rendered before any is written, and each is written atomically). Returns the paths."""
    if not plan.steps:
        raise InvalidInput(f"plots: the plan of {plan.problem.name!r} has no motions")
    name = f"{plan.problem.name}: {len(plan.layers)} layers sliced, {len({s.layer for s in plan.steps if s.kind == 'weld'})} planned"
    images = {
        "layers.png": plot_layers(layer_curves(plan), getattr(plan.part, "mesh", None), name),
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
