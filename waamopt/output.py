"""Writing a plan to disk: an output folder that appears whole or not at all."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from .errors import InvalidInput
from .files import atomic_directory
from .units import MM


def joint_columns(cell) -> list[str]:
    return [f"{j.group}.{j.name}_deg" for j in cell.joints]


def write_trajectory_csv(path: Path, trajectory, cell, sample_period: float) -> int:
    """Columns: t_s, s_mm (path position), speed_mm_s (ds/dt: torch or scanner speed relative to the part
    for weld/scan/approach/retract; for moves s is a 0..1 parameter and these read s and ds/dt scaled by
    1000), then one column per joint in degrees (pulse-sign convention). Returns the number of rows."""
    duration = trajectory.duration
    t = np.append(np.arange(0.0, duration, sample_period), duration)
    q = trajectory.at(t)
    s = np.interp(t, trajectory.t, trajectory.s)
    sd = np.interp(t, trajectory.t, trajectory.sd)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t_s", "s_mm", "speed_mm_s"] + joint_columns(cell))
        for row in zip(t, s / MM, sd / MM, *np.degrees(q).T):
            writer.writerow([f"{v:.6f}" for v in row])
    return len(t)


def write_layers_csv(path: Path, layers) -> None:
    """One row per layer point, part (positioner TCP) frame: layer (the weld pass), level, region, closed,
    stepover, point, base, x/y/z_mm, normal nx/ny/nz, thickness_mm."""
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["layer", "level", "region", "closed", "stepover", "point", "base", "x_mm", "y_mm", "z_mm",
                         "nx", "ny", "nz", "thickness_mm"])
        for layer in layers:
            what = [layer.index, layer.level, layer.region, int(layer.closed), f"{layer.stepover:g}"]
            for i, (p, n, h) in enumerate(zip(layer.points, layer.normals, layer.thickness)):
                writer.writerow([*what, i, int(layer.base), *(f"{v / MM:.4f}" for v in p), *(f"{v:.6f}" for v in n),
                                 f"{h / MM:.4f}"])


def write_plan(plan, out: Path, force: bool = False, sample_period: float = 0.02, jobs: bool = True,
               plots: bool = True, view: bool = True, export_settings=None, on_stage=None) -> Path:
    """Write a plan, the whole folder or nothing: summary.json, layers.csv, trajectories/NNN_LLL_kind.csv (see
    write_trajectory_csv), and unless switched off jobs/*.JBI (INFORM, `waamopt.export`), plots/*.png and
    view.html (`waamopt.report`). on_stage(name): called before each part is written (progress)."""
    if not (isinstance(sample_period, (int, float)) and math.isfinite(sample_period) and sample_period > 0):
        raise InvalidInput(f"sample period must be a positive number of seconds, got {sample_period!r}")
    stage = on_stage or (lambda name: None)
    with atomic_directory(out, force) as tmp:
        stage("trajectories")
        (tmp / "trajectories").mkdir()
        summary = plan.summary()
        for i, (step, row) in enumerate(zip(plan.steps, summary["steps"])):
            name = f"{i:03d}_L{max(step.layer, 0):03d}_{step.kind}.csv"
            row["file"] = f"trajectories/{name}"
            row["rows"] = write_trajectory_csv(tmp / "trajectories" / name, step.trajectory, plan.cell, sample_period)
        write_layers_csv(tmp / "layers.csv", plan.layers)
        summary["sample_period_s"] = sample_period
        if jobs:
            stage("jobs")
            from .export import ExportSettings, write_jobs

            written = write_jobs(plan, tmp / "jobs", export_settings or ExportSettings())
            summary["jobs"] = [f"jobs/{path.name}" for path in written]
        if plots:
            stage("plots")
            from .report import write_plots

            summary["plots"] = [f"plots/{path.name}" for path in write_plots(plan, tmp / "plots")]
        if view:
            stage("view")
            from .report import write_view

            write_view(plan, tmp / "view.html")
            summary["view"] = "view.html"
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return Path(out)
