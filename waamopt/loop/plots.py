"""PNG plots of closed-loop runs (matplotlib Figure API on the Agg canvas, no pyplot state):

- heights.png: every layer's true top (deviation from plan, mm) along the path, one panel per strategy;
- layer_std.png: per-layer height STD (with and without edges) and tracking RMSE for each strategy;
- speeds.png: the speed commands along the path of a few layers, per closed-loop strategy (the paper's figure
  of the speed updates along a layer).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Mapping

import numpy as np

from ..files import write_atomically
from ..units import MM
from .metrics import binned

DPI = 110


def _png(fig) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    return buffer.getvalue()


def heights_figure(results: Mapping[str, object]):
    from matplotlib.figure import Figure

    names = list(results)
    fig = Figure(figsize=(4.2 * len(names), 3.6), layout="constrained")
    axes = fig.subplots(1, len(names), squeeze=False, sharey=True)[0]
    for ax, name in zip(axes, names):
        result = results[name]
        deposited = [d for d in result.deposited if not d.layer.base]
        for i, d in enumerate(deposited):
            s, e = binned(d.s, d.deviation, float(d.frame.length))
            colour = (i / max(1, len(deposited) - 1), 0.3, 1 - i / max(1, len(deposited) - 1))
            ax.plot(s / MM, e / MM, color=colour, lw=0.8)
        ax.set_title(name)
        ax.set_xlabel("path position from arc on (mm)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("true top - plan (mm), blue: first, red: last layer")
    return fig


def layer_std_figure(results: Mapping[str, object]):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.8), layout="constrained")
    axes = fig.subplots(1, 3)
    for name, result in results.items():
        part = [m for m in result.metrics if not m.base]
        index = [m.index for m in part]
        for ax, key in zip(axes, ("std", "std_core", "rmse")):
            ax.plot(index, [getattr(m, key) / MM for m in part], marker=".", label=name)
    for ax, title in zip(axes, ("height STD with edges", "height STD without edges", "tracking RMSE")):
        ax.set_title(title)
        ax.set_xlabel("layer (turn in continuous mode)")
        ax.set_ylabel("mm")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return fig


def speeds_figure(results: Mapping[str, object], layers: int = 4):
    from matplotlib.figure import Figure

    closed = {k: r for k, r in results.items() if k not in ("open_loop",)}
    fig = Figure(figsize=(4.2 * max(1, len(closed)), 3.6), layout="constrained")
    axes = fig.subplots(1, max(1, len(closed)), squeeze=False, sharey=True)[0]
    for ax, (name, result) in zip(axes, closed.items()):
        commands = list(result.commands)
        picks = np.unique(np.linspace(len(commands) // 3, len(commands) - 1, min(layers, len(commands))).astype(int))
        for k in picks:
            p = commands[k]
            ax.step(p.breaks / MM, np.r_[p.speeds, p.speeds[-1]] / MM, where="post", lw=0.9,
                    label=f"layer {k}" if result.mode == "stepwise" else "helix")
        ax.set_title(f"{name}: speed commands")
        ax.set_xlabel("path position from arc on (mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("torch speed (mm/s)")
    return fig


def write_loop_plots(results: Mapping[str, object], folder: Path) -> list[Path]:
    """Render the three plots in memory, then write each atomically into `folder`."""
    images = {"heights.png": _png(heights_figure(results)), "layer_std.png": _png(layer_std_figure(results)),
              "speeds.png": _png(speeds_figure(results))}
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [write_atomically(folder / name, data) for name, data in images.items()]
