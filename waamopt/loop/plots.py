"""PNG plots of closed-loop runs (matplotlib Figure API on the Agg canvas, no pyplot state):

- heights.png: every layer's true top (deviation from plan, mm) along the path, one panel per strategy;
- layer_std.png: per-layer height STD (with and without edges) and tracking RMSE for each strategy;
- speeds.png: the speed commands along the path of every layer, coloured by layer, per closed-loop strategy
  (the paper's figure of the speed updates along a layer; `speed_commands` is what it draws).

Every figure's title names the problem.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from ..files import write_atomically
from ..paths import SpeedProfile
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
    _problem_title(fig, results, "true top against the plan, every layer")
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
    _problem_title(fig, results, "height per layer")
    return fig


@dataclass(frozen=True)
class SpeedCommands:
    """What speeds.png draws of one closed-loop run: its strategy and mode, and every layer it welded (its
    index in the run, k) with the speed command it was welded with."""

    strategy: str
    mode: str
    layers: tuple[int, ...]
    profiles: tuple[SpeedProfile, ...]


def speed_commands(results: Mapping[str, object]) -> list[SpeedCommands]:
    """Every layer's command of every run but open loop's (its commands are the plan's)."""
    return [SpeedCommands(name, result.mode, tuple(range(len(result.commands))), tuple(result.commands))
            for name, result in results.items() if name != "open_loop"]


def _problem_title(fig, results: Mapping[str, object], what: str) -> None:
    problems = sorted({result.problem for result in results.values()})
    fig.suptitle(f"{', '.join(problems)}: {what}")


def speeds_figure(results: Mapping[str, object]):
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    runs = speed_commands(results)
    fig = Figure(figsize=(4.2 * max(1, len(runs)) + 1.0, 3.8), layout="constrained")
    axes = fig.subplots(1, max(1, len(runs)), squeeze=False, sharey=True)[0]
    speeds = np.concatenate([p.speeds for run in runs for p in run.profiles] or [np.zeros(1)]) / MM
    pad = max(0.1 * float(np.ptp(speeds)), 0.5)  # a near-constant command is not blown up to its last digits
    cmap = colormaps["viridis"]
    norm = Normalize(0, max(1, max((len(run.layers) - 1 for run in runs), default=1)))
    for ax, run in zip(axes, runs):
        for k, p in zip(run.layers, run.profiles):
            ax.step(p.breaks / MM, np.r_[p.speeds, p.speeds[-1]] / MM, where="post", lw=0.9, color=cmap(norm(k)))
        ax.set_title(f"{run.strategy}: speed commands" + ("" if run.mode == "stepwise" else " (helix)"))
        ax.set_xlabel("path position from arc on (mm)")
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
    axes[0].set_ylim(float(speeds.min()) - pad, float(speeds.max()) + pad)
    axes[0].set_ylabel("torch speed (mm/s)")
    if runs:
        fig.colorbar(ScalarMappable(norm, cmap), ax=list(axes), label="layer welded (in order)")
    _problem_title(fig, results, "the speed command of every layer")
    return fig


def write_loop_plots(results: Mapping[str, object], folder: Path) -> list[Path]:
    """Render the three plots in memory, then write each atomically into `folder`."""
    images = {"heights.png": _png(heights_figure(results)), "layer_std.png": _png(layer_std_figure(results)),
              "speeds.png": _png(speeds_figure(results))}
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [write_atomically(folder / name, data) for name, data in images.items()]
