"""PNG plots of closed-loop runs (matplotlib Figure API on the Agg canvas, no pyplot state), each titled with
the problem's name:

- heights.png: per strategy, every layer's true top (deviation from plan, mm) along the path, and beside it
  what the loop measured of the same layers (the scans' height profiles): what the loop saw;
- layer_std.png: per layer, the height STD (with and without edges) and the interior mean against the plan,
  the truth solid and the measured dashed, for each strategy;
- speeds.png: per strategy, every layer's speed command along the path over its caps (the band), and per
  layer the lowest and highest speed commanded against the lowest and highest cap.

`plot_data(results)` is what they draw, as plain arrays (mm, mm/s): the figures read nothing else.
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


def _mm(value):
    return None if value is None else value / MM


def plot_data(results: Mapping[str, object]) -> dict:
    """What the plots draw: {"problem", "strategies": {name: {"mode", "layers": [per layer: index, base,
    true (s_mm, e_mm), measured (s_mm, e_mm) or None, std / std_core / mean (mm) true and measured, the
    command (breaks_mm, speeds_mm_s) and its caps (v_min_mm_s, v_max_mm_s per segment, None: replayed)]}}}.
    A continuous run has one command (the helix) and its metrics per turn."""
    problems = sorted({result.problem for result in results.values()})
    out = {"problem": ", ".join(problems), "strategies": {}}
    for name, result in results.items():
        layers = []
        truth = {d.index: d for d in result.deposited}
        for k, m in enumerate(result.metrics):
            done = truth.get(m.index)
            entry = {"index": m.index, "base": m.base, "std_mm": m.std / MM, "std_core_mm": m.std_core / MM,
                     "mean_mm": m.mean / MM, "measured_std_mm": _mm(m.measured_std),
                     "measured_std_core_mm": _mm(m.measured_std_core), "measured_mean_mm": _mm(m.measured_mean),
                     "true": None, "measured": None}
            if done is not None and result.mode == "stepwise":
                s, e = binned(done.s, done.deviation, float(done.frame.length))
                entry["true"] = (s / MM, e / MM)
            elif result.mode == "continuous" and not m.base and "turn_length_mm" in result.extra:
                helix, turn = result.deposited[-1], result.extra["turn_length_mm"] * MM
                k0 = m.index - helix.index  # the turn
                inside = (helix.s >= k0 * turn) & (helix.s < (k0 + 1) * turn)
                if inside.any():
                    s, e = binned(helix.s[inside] - k0 * turn, helix.deviation[inside], turn)
                    entry["true"] = (s / MM, e / MM)
            seen = result.measured[k] if k < len(result.measured) else None
            if seen is not None:
                entry["measured"] = (np.asarray(seen[0]) / MM, np.asarray(seen[1]) / MM)
            layers.append(entry)
        commands = []
        for k, profile in enumerate(result.commands):
            caps = result.caps[k] if k < len(result.caps) else None
            commands.append({"breaks_mm": profile.breaks / MM, "speeds_mm_s": profile.speeds / MM,
                             "v_min_mm_s": None if caps is None else np.asarray(caps[0]) / MM,
                             "v_max_mm_s": None if caps is None else np.asarray(caps[1]) / MM})
        out["strategies"][name] = {"mode": result.mode, "layers": layers, "commands": commands}
    return out


def _colour(i: int, n: int):
    t = i / max(1, n - 1)
    return (t, 0.3, 1 - t)


def heights_figure(data: dict):
    from matplotlib.figure import Figure

    names = list(data["strategies"])
    fig = Figure(figsize=(4.2 * len(names), 6.6), layout="constrained")
    axes = fig.subplots(2, len(names), squeeze=False, sharey=True)
    for col, name in enumerate(names):
        layers = [layer for layer in data["strategies"][name]["layers"] if not layer["base"]]
        for row, key in enumerate(("true", "measured")):
            ax = axes[row, col]
            for i, layer in enumerate(layers):
                if layer[key] is not None:
                    ax.plot(*layer[key], color=_colour(i, len(layers)), lw=0.8)
            ax.set_title(f"{data['problem']}: {name}, {'true top' if key == 'true' else 'as the loop measured it'}",
                         fontsize=9)
            ax.set_xlabel("path position from arc on (mm)")
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("true top - plan (mm), blue: first, red: last layer")
    axes[1, 0].set_ylabel("measured top - plan (mm)")
    return fig


def layer_std_figure(data: dict):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.8), layout="constrained")
    axes = fig.subplots(1, 3)
    for n, (name, run) in enumerate(data["strategies"].items()):
        part = [layer for layer in run["layers"] if not layer["base"]]
        index = [layer["index"] for layer in part]
        colour = f"C{n}"
        for ax, key in zip(axes, ("std_mm", "std_core_mm", "mean_mm")):
            ax.plot(index, [layer[key] for layer in part], marker=".", color=colour, label=f"{name} (true)")
            measured = [layer[f"measured_{key}"] for layer in part]
            if any(v is not None for v in measured):
                ax.plot(index, [np.nan if v is None else v for v in measured], ls="--", color=colour, lw=0.9,
                        label=f"{name} (measured)")
    for ax, title in zip(axes, ("height STD with edges", "height STD without edges", "interior mean - plan")):
        ax.set_title(f"{data['problem']}: {title}", fontsize=9)
        ax.set_xlabel("layer (turn in continuous mode)")
        ax.set_ylabel("mm")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    return fig


MIN_SPEED_SPAN = 1.0  # mm/s: the least a speed axis shows


def speeds_figure(data: dict):
    from matplotlib.figure import Figure

    runs = data["strategies"]
    fig = Figure(figsize=(4.2 * max(1, len(runs)), 6.6), layout="constrained")
    axes = fig.subplots(2, max(1, len(runs)), squeeze=False)
    for col, (name, run) in enumerate(runs.items()):
        commands = run["commands"]
        ax = axes[0, col]
        for i, c in enumerate(commands):
            colour = _colour(i, len(commands))
            ax.step(c["breaks_mm"], np.r_[c["speeds_mm_s"], c["speeds_mm_s"][-1]], where="post", lw=0.7, color=colour)
            if c["v_min_mm_s"] is not None:
                lo, hi = (np.broadcast_to(c[k], c["speeds_mm_s"].shape) for k in ("v_min_mm_s", "v_max_mm_s"))
                ax.fill_between(c["breaks_mm"], np.r_[lo, lo[-1]], np.r_[hi, hi[-1]], step="post", color=colour,
                                alpha=0.04, lw=0)
        ax.set_title(f"{data['problem']}: {name}, every {'layer' if run['mode'] == 'stepwise' else 'tick'} "
                     "over its caps (band)", fontsize=9)
        ax.set_xlabel("path position from arc on (mm)")
        ax.set_ylabel("torch speed (mm/s), blue: first, red: last")
        ax.grid(alpha=0.3)
        ax = axes[1, col]
        index = np.arange(len(commands))
        ax.plot(index, [c["speeds_mm_s"].min() for c in commands], "v-", ms=3, lw=0.8, label="lowest speed")
        ax.plot(index, [c["speeds_mm_s"].max() for c in commands], "^-", ms=3, lw=0.8, label="highest speed")
        capped = [c for c in commands if c["v_min_mm_s"] is not None]
        if capped:
            where = [i for i, c in enumerate(commands) if c["v_min_mm_s"] is not None]
            ax.plot(where, [np.min(c["v_min_mm_s"]) for c in capped], "k--", lw=0.8, label="lowest cap")
            ax.plot(where, [np.max(c["v_max_mm_s"]) for c in capped], "k:", lw=0.8, label="highest cap")
        ax.set_title(f"{data['problem']}: {name}, per {'layer' if run['mode'] == 'stepwise' else 'run'} against the caps",
                     fontsize=9)
        ax.set_xlabel("command (layer in welding order)")
        ax.set_ylabel("mm/s")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes.ravel():  # plain mm/s: speeds a few thousandths apart are not blown up to fill the axis
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        low, high = ax.get_ylim()
        if high - low < MIN_SPEED_SPAN:
            middle = 0.5 * (low + high)
            ax.set_ylim(middle - MIN_SPEED_SPAN / 2, middle + MIN_SPEED_SPAN / 2)
    return fig


def write_loop_plots(results: Mapping[str, object], folder: Path) -> list[Path]:
    """Render the three plots in memory, then write each atomically into `folder`."""
    data = plot_data(results)
    images = {"heights.png": _png(heights_figure(data)), "layer_std.png": _png(layer_std_figure(data)),
              "speeds.png": _png(speeds_figure(data))}
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [write_atomically(folder / name, data) for name, data in images.items()]
