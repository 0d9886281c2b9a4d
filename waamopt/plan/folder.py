"""The plan folder's format, written and read here only: summary.json, layers.csv and trajectories/*.csv
(`write_plan_files`; `output.write_plan` adds the jobs, plots and view around them), read back by
`PlanFolder` (`waamopt update` on a real cell, `waamopt replay --plan`)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..cell import Cell, load_cell
from ..errors import InvalidInput
from ..paths import JointPath, MotionKind
from ..problem import load_problem
from ..slicing.layer import Layer
from ..units import MM
from .model import Plan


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


SAMPLE_PERIOD_RANGE = (1e-3, 1.0)  # s: a trajectory CSV sampled finer than the controller's 1 ms interpolation
# says nothing more and grows without bound (1e-6 s: gigabytes a layer); coarser than 1 s hides the motion


def check_sample_period(sample_period) -> float:
    """The trajectory CSV sample period (s), or InvalidInput: a number within SAMPLE_PERIOD_RANGE."""
    lo, hi = SAMPLE_PERIOD_RANGE
    if not (isinstance(sample_period, (int, float)) and math.isfinite(sample_period) and lo <= sample_period <= hi):
        raise InvalidInput(f"sample period {sample_period!r} s: must be a number from {lo:g} to {hi:g} s")
    return float(sample_period)


def write_plan_files(plan: Plan, folder: Path, sample_period: float) -> dict:
    """The plan's own files into `folder` (an empty folder being written): trajectories/NNN_LLL_kind.csv (see
    write_trajectory_csv) and layers.csv. Returns the summary (`Plan.summary`) with each step's file and rows,
    for summary.json (written by the caller once everything else is in)."""
    check_sample_period(sample_period)
    (folder / "trajectories").mkdir()
    summary = plan.summary()
    for i, (step, row) in enumerate(zip(plan.steps, summary["steps"])):
        name = f"{i:03d}_L{max(step.layer, 0):03d}_{step.kind}.csv"
        row["file"] = f"trajectories/{name}"
        row["rows"] = write_trajectory_csv(folder / "trajectories" / name, step.trajectory, plan.cell, sample_period)
    write_layers_csv(folder / "layers.csv", plan.layers)
    summary["sample_period_s"] = sample_period
    return summary


def write_summary(folder: Path, summary: dict) -> None:
    """summary.json of a plan folder being written."""
    (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


@dataclass(frozen=True)
class PlanFolder:
    """A plan folder written by `write_plan`: its summary.json (`summary`) and its files, read on demand."""

    path: Path
    summary: dict

    @classmethod
    def open(cls, path) -> "PlanFolder":
        """InvalidInput, naming the folder, if it is not a complete plan folder."""
        path = Path(path)
        summary_path = path / "summary.json"
        if not summary_path.is_file():
            raise InvalidInput(f"{path}: not a plan folder (no summary.json)")
        try:
            summary = json.loads(summary_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InvalidInput(f"{summary_path}: not a readable plan summary ({exc})") from None
        if not isinstance(summary, dict) or not isinstance(summary.get("steps"), list):
            raise InvalidInput(f"{summary_path}: not a plan summary (no list of steps)")
        return cls(path, summary)

    def value(self, key: str):
        """summary.json's `key`; InvalidInput naming the key and the file if it has none."""
        if key not in self.summary:
            raise InvalidInput(f"{self.path / 'summary.json'}: no {key!r} (not a summary `waamopt plan` writes, or "
                               "one of an older version: plan again)")
        return self.summary[key]

    def layers(self) -> dict[int, Layer]:
        """layers.csv -> {index: Layer} (part frame, m)."""
        return read_layers_csv(self.path / "layers.csv")

    def weld_file(self, layer: int) -> Optional[Path]:
        """The trajectory CSV of the weld of `layer` (None: the plan does not weld it)."""
        row = next((r for r in self.summary["steps"] if r.get("kind") == MotionKind.WELD and r.get("layer") == layer), None)
        return None if row is None else self.path / row["file"]

    def trajectory(self, index: int, cell) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rows (t, s, ds/dt, q) of the plan's step `index` from its trajectory CSV (`read_trajectory_csv`)."""
        steps = self.summary["steps"]
        if not 0 <= index < len(steps) or "file" not in steps[index]:
            raise InvalidInput(f"{self.path}: summary.json has no trajectory file for step {index}")
        return read_trajectory_csv(self.path / steps[index]["file"], cell)

    def weld_path(self, layer: int, cell) -> JointPath:
        """The planned weld JointPath of `layer` from its trajectory CSV."""
        path = self.weld_file(layer)
        if path is None:
            raise InvalidInput(f"{self.path}: the plan has no weld of layer {layer}")
        return read_weld_path(path, cell, layer)

    def cell(self, cell_file: Optional[str] = None) -> Cell:
        """The cell the plan was made for: `cell_file`, else the plan's (summary.json `cell_file`, else its
        problem's cell), else the bundled one."""
        if cell_file:
            return load_cell(cell_file)
        if self.summary.get("cell_file") and Path(self.summary["cell_file"]).is_file():
            return load_cell(self.summary["cell_file"])
        try:
            return load_cell(load_problem(self.summary["problem"]).cell_path)
        except (InvalidInput, KeyError):
            return load_cell()


def read_layers_csv(path: Path) -> dict[int, Layer]:
    """layers.csv of a plan folder -> {index: Layer} (part frame, m)."""
    rows: dict[int, list] = {}
    try:
        with Path(path).open(newline="") as handle:
            for row in csv.DictReader(handle):
                rows.setdefault(int(row["layer"]), []).append(row)
    except (OSError, KeyError, ValueError) as exc:
        raise InvalidInput(f"{path}: not a readable plan layers.csv ({exc})") from None
    layers = {}
    for index, items in rows.items():
        points = np.array([[float(r[k]) for k in ("x_mm", "y_mm", "z_mm")] for r in items]) * MM
        normals = np.array([[float(r[k]) for k in ("nx", "ny", "nz")] for r in items])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        thickness = np.array([float(r["thickness_mm"]) for r in items]) * MM
        first = items[0]  # (plan folders written before levels and regions have neither column)
        layers[index] = Layer(index, points, normals, thickness, base=bool(int(first["base"])),
                              closed=bool(int(first.get("closed") or 0)), level=int(first.get("level") or index),
                              region=int(first.get("region") or 0), stepover=float(first.get("stepover") or 1.0))
    return layers


def read_trajectory_csv(path: Path, cell) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A trajectory CSV (`write_trajectory_csv`) -> its rows: t (k,) s, s (k,) m, ds/dt (k,) m/s, q (k, n_joints)
    rad (for moves s and ds/dt are the 0..1 parameter and its rate)."""
    try:
        with Path(path).open(newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader)
            data = np.array([[float(v) for v in row] for row in reader])
    except (OSError, StopIteration, ValueError) as exc:
        raise InvalidInput(f"{path}: not a readable trajectory CSV ({exc})") from None
    joints = joint_columns(cell)
    if header[:3] != ["t_s", "s_mm", "speed_mm_s"] or header[3:] != joints or data.ndim != 2 or len(data) < 2:
        raise InvalidInput(f"{path}: columns do not match cell {cell.name!r} (expected t_s, s_mm, speed_mm_s, {joints[0]}...)")
    return data[:, 0], data[:, 1] * MM, data[:, 2] * MM, np.radians(data[:, 3:])


def read_weld_path(path: Path, cell, layer: int) -> JointPath:
    """The planned weld JointPath from its trajectory CSV: samples at increasing path position."""
    _, s, _, q = read_trajectory_csv(path, cell)
    keep = np.concatenate([[True], np.diff(s) > 1e-7])
    s, q = s[keep], q[keep]
    moving = tuple(g.name for g in cell.groups if np.ptp(q[:, g.start:g.stop], axis=0).max() > 1e-9)
    q[:, [i for g in cell.groups if g.name not in moving for i in g.indices]] = q[0, [i for g in cell.groups
                                                                                       if g.name not in moving for i in g.indices]]
    return JointPath(MotionKind.WELD, layer, s - s[0], q, moving)
