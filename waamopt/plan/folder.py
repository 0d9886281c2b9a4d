"""The plan folder's format, written and read here only: summary.json, layers.csv, trajectories/*.csv and
motions.npz (`write_plan_files`; `output.write_plan` adds the jobs, plots and view around them), read back by
`PlanFolder` (`waamopt update` on a real cell, `waamopt replay --plan`).

The trajectory CSVs are the motions sampled for people and other tools (every sample period); motions.npz
holds every motion exactly as planned (its path samples, the groups that move, its speed profile and its
time parametrization), from which `PlanFolder.motion` rebuilds the step's `Trajectory`: the runtime update
writes a layer's jobs from the same motions `waamopt plan` wrote its jobs from (a 20 ms sampling loses the
few-millisecond ramps at the ends of a motion)."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..cell import Cell, load_cell
from ..errors import InvalidInput
from ..paths import JointPath, MotionKind, SpeedProfile
from ..problem import load_problem
from ..retiming import RetimingSettings
from ..retiming.trajectory import PathGeometry, Trajectory, parametrized
from ..slicing.layer import Layer
from ..units import MM
from .model import Plan

MOTIONS = "motions.npz"  # every step's exact motion (write_motions), beside the trajectory CSVs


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
    write_motions(folder / MOTIONS, [step.trajectory for step in plan.steps])
    summary["motions"] = MOTIONS
    summary["sample_period_s"] = sample_period
    return summary


def write_motions(path: Path, trajectories) -> None:
    """motions.npz: per step i (key prefix `step<i>_`), its path samples `s` (m, or the 0..1 parameter of a
    move) and `q` (rad), the moving `groups`, the speed profile `breaks` / `speeds` (weld and scan), the
    parametrization `grid` / `grid_sd` and the per-segment `shortfall`. Plain arrays (no pickle)."""
    arrays = {}
    for i, tr in enumerate(trajectories):
        key = f"step{i}_"
        arrays.update({key + "s": tr.path.s, key + "q": tr.path.q, key + "groups": np.array(tr.path.groups, dtype=str),
                       key + "grid": tr.grid, key + "grid_sd": tr.grid_sd, key + "shortfall": tr.shortfall})
        if tr.speeds is not None:
            arrays.update({key + "breaks": tr.speeds.breaks, key + "speeds": tr.speeds.speeds})
    np.savez_compressed(path, **arrays)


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
        """The planned weld JointPath of `layer` (motions.npz)."""
        index = next((i for i, r in enumerate(self.summary["steps"])
                      if r.get("kind") == MotionKind.WELD and r.get("layer") == layer), None)
        if index is None:
            raise InvalidInput(f"{self.path}: the plan has no weld of layer {layer}")
        return self.motion(index, cell).path

    def layer_motions(self, layer: int, cell) -> list[Trajectory]:
        """The motions of layer (pass) `layer` in execution order (`motion`)."""
        return [self.motion(i, cell) for i, row in enumerate(self.summary["steps"]) if row.get("layer") == layer]

    def welded_before(self, layer: int) -> list[int]:
        """The layers (passes) the plan welds before layer `layer`, in order."""
        welds = [row.get("layer") for row in self.summary["steps"] if row.get("kind") == MotionKind.WELD]
        return welds[:welds.index(layer)] if layer in welds else welds

    def motion(self, index: int, cell) -> Trajectory:
        """The plan's step `index` as the Trajectory it was planned with (motions.npz: its path, parametrization,
        speed profile and shortfall exactly; dense samples at the retiming's default period). InvalidInput
        naming the file and the key if it is missing or does not fit the cell."""
        steps = self.summary["steps"]
        if not 0 <= index < len(steps):
            raise InvalidInput(f"{self.path / 'summary.json'}: no step {index}")
        file = self.path / MOTIONS
        where = f"{file}: step{index}"
        if not file.is_file():
            raise InvalidInput(f"{self.path}: no {MOTIONS} (a plan folder written by an older waamopt, which kept only "
                               "the sampled trajectories): plan it again to update it layer by layer")
        row = steps[index]
        kind = MotionKind.of(row.get("kind"), f"{self.path / 'summary.json'}: step {index}")
        try:
            with np.load(file, allow_pickle=False) as data:
                key = f"step{index}_"
                s, q, grid, grid_sd, shortfall = (np.array(data[key + k], dtype=float)
                                                  for k in ("s", "q", "grid", "grid_sd", "shortfall"))
                groups = tuple(str(g) for g in data[key + "groups"])
                speeds = (SpeedProfile(data[key + "breaks"], data[key + "speeds"]) if key + "breaks" in data.files
                          else None)
        except KeyError as exc:
            raise InvalidInput(f"{where}: no array {exc.args[0]!r} in {MOTIONS}") from None
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise InvalidInput(f"{file}: not a readable {MOTIONS} ({exc})") from None
        if q.ndim != 2 or q.shape[1] != cell.n_joints:
            raise InvalidInput(f"{where}_q: {q.shape} joint values, cell {cell.name!r} has {cell.n_joints} axes")
        unknown = [g for g in groups if g not in {group.name for group in cell.groups}]
        if unknown or not groups:
            raise InvalidInput(f"{where}_groups: {list(groups)} are not groups of cell {cell.name!r}")
        if not (grid.shape == grid_sd.shape and grid.ndim == 1 and len(grid) >= 2 and np.all(np.isfinite(grid_sd))):
            raise InvalidInput(f"{where}_grid: {grid.shape} gridpoints with {grid_sd.shape} path speeds")
        path = JointPath(kind, int(row.get("layer", -1)), s, q, groups, speeds)
        moving = tuple(sorted(i for g in groups for i in cell.group(g).indices))
        return parametrized(path, PathGeometry.from_path(path, moving), grid, grid_sd, RetimingSettings().sample_period,
                            speeds, shortfall)

    def fingerprint(self) -> str:
        """What identifies the plan's motions (the update's state names the plan it belongs to): a hash of the
        problem, the cell and every step's kind, layer, path and parametrization (motions.npz, rounded to
        1e-9 so that it reads the same everywhere)."""
        h = hashlib.sha256(json.dumps([self.summary.get("problem"), self.summary.get("cell")]).encode())
        file = self.path / MOTIONS
        try:
            with np.load(file, allow_pickle=False) as data:
                for i, row in enumerate(self.summary["steps"]):
                    h.update(f"{row.get('kind')}:{row.get('layer')}".encode())
                    for k in ("s", "q", "grid_sd"):
                        h.update(np.ascontiguousarray(np.round(data[f"step{i}_{k}"], 9)).tobytes())
        except FileNotFoundError:
            raise InvalidInput(f"{self.path}: no {MOTIONS} (a plan folder written by an older waamopt): plan it "
                               "again to update it layer by layer") from None
        except (KeyError, OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise InvalidInput(f"{file}: not a readable {MOTIONS} ({exc})") from None
        return h.hexdigest()[:16]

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
