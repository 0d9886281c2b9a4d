"""The step-wise runtime step on a real cell (`waamopt update SCAN_FILE --plan DIR`): ingest the last layer's
scan, write the next layer's speed profile and its re-timed weld trajectory.

Reads the plan folder `waamopt plan` writes (summary.json: material, feed, nominal speed, caps, the steps and
their trajectory files; layers.csv: every layer's points, build directions and thickness), the scan
(waamopt-scan .npz). The scan's header names the layer; the next layer's weld trajectory CSV gives the planned
joint motion along the path (its samples with increasing path position), which is re-timed with the new
speeds. The carry of the speed update is kept in DIR/updates/state.json between layers. Everything for layer
N+1 appears at once in DIR/updates/L<N+1>/ (speeds.csv, update.json, weld_trajectory.csv).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InvalidInput, NoScanner
from ..files import atomic_directory, write_atomically
from ..paths import JointPath
from ..slicing.layer import Layer
from ..units import MM
from .store import update_json, write_command_csv

NEEDS = "`waamopt update` (the runtime step reads the last layer's scan)"


def read_plan_layers(path: Path) -> dict[int, Layer]:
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


def read_weld_path(path: Path, cell, layer: int) -> JointPath:
    """The planned weld JointPath from its trajectory CSV: samples at increasing path position."""
    try:
        with Path(path).open(newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader)
            data = np.array([[float(v) for v in row] for row in reader])
    except (OSError, StopIteration, ValueError) as exc:
        raise InvalidInput(f"{path}: not a readable trajectory CSV ({exc})") from None
    joints = [f"{j.group}.{j.name}_deg" for j in cell.joints]
    if header[:3] != ["t_s", "s_mm", "speed_mm_s"] or header[3:] != joints:
        raise InvalidInput(f"{path}: columns do not match cell {cell.name!r} (expected t_s, s_mm, speed_mm_s, {joints[0]}...)")
    s, q = data[:, 1] * MM, np.radians(data[:, 3:])
    keep = np.concatenate([[True], np.diff(s) > 1e-7])
    s, q = s[keep], q[keep]
    moving = tuple(g.name for g in cell.groups if np.ptp(q[:, g.start:g.stop], axis=0).max() > 1e-9)
    q[:, [i for g in cell.groups if g.name not in moving for i in g.indices]] = q[0, [i for g in cell.groups
                                                                                       if g.name not in moving for i in g.indices]]
    return JointPath("weld", layer, s - s[0], q, moving)


def update_from_scan(scan_file: Path, plan_dir: Path, cell=None, acceleration: float = 0.05,
                     tracking: str = "relative") -> Path:
    """Compute and write the next layer's speeds (speed QP) from the scan of the last layer; returns the
    folder DIR/updates/L###/ of the next layer. tracking: the target, "relative" (the paper's) or "absolute"
    (the planned top; loop/strategies.py). NoScanner for the plan of a weld-only cell."""
    from ..process import deposition_model
    from ..retiming import retime
    from ..scanning import ScanSettings, height_profile, read_scan
    from ..speed import SpeedCaps, solve_speed_update
    from .strategies import Command, for_pass, layer_caps, segment_heights, segments_of, update_input

    plan_dir = Path(plan_dir)
    summary_path = plan_dir / "summary.json"
    if not summary_path.is_file():
        raise InvalidInput(f"{plan_dir}: not a plan folder (no summary.json)")
    summary = json.loads(summary_path.read_text())
    if summary.get("scanning") is False:  # a weld-only cell's plan: open loop
        raise NoScanner(summary.get("cell_file", summary.get("cell")), NEEDS)
    cell = cell or cell_of_plan(plan_dir, None)
    cell.scanner_group(NEEDS)
    if summary.get("mode") != "stepwise":
        raise InvalidInput(f"{plan_dir}: update is the step-wise runtime step; this plan is {summary.get('mode')!r}")
    layers = read_plan_layers(plan_dir / "layers.csv")
    scan = read_scan(scan_file)
    if scan.layer not in layers:
        raise InvalidInput(f"{scan_file}: scan of layer {scan.layer}, which the plan does not have")
    scanned = layers[scan.layer]
    nxt = next_pass(layers, scanned)
    weld_rows = [r for r in summary["steps"] if r["kind"] == "weld" and r["layer"] == nxt]
    if nxt is None or not weld_rows:
        raise InvalidInput(f"{scan_file}: layer {scan.layer} is the plan's last welded {scanned.name}"
                           f"{' of its region' if any(layer.region for layer in layers.values()) else ''}; nothing to update")
    if scan.cell and scan.cell != cell.name:
        raise InvalidInput(f"{scan_file}: recorded on cell {scan.cell!r}, not {cell.name!r} (pass the right cell)")
    profile = height_profile(scan, cell, layers[scan.layer], settings=ScanSettings(bin_width=0.5e-3))
    path = read_weld_path(plan_dir / weld_rows[0]["file"], cell, nxt)
    layer = layers[nxt]
    segments = segments_of(float(path.s[-1]))
    heights = segment_heights(profile.top_points[profile.valid], layer, segments)
    v_min, v_max = (v * MM for v in summary["speed_caps_mm_s"])
    model, nominal, plan_caps = for_pass(deposition_model(summary["material"], summary["feed_ipm"]), layer,
                                         summary["nominal_speed_mm_s"] * MM, SpeedCaps(v_min, v_max, acceleration))
    state_path = plan_dir / "updates" / "state.json"
    stored = json.loads(state_path.read_text()) if state_path.is_file() else {}
    regions = stored.get("regions", {"0": stored} if "layer" in stored else {})  # (a plan of one region: flat)
    state = regions.get(str(scanned.region), {})
    previous = previous_pass(layers, scanned)
    carry = float(state.get("carry_m", 0.0)) if state.get("layer") in (previous, None) else 0.0
    caps = layer_caps(model, layer, segments, plan_caps, nominal)
    inp = update_input(segments, heights, layer, caps, carry, tracking)
    update = solve_speed_update(inp, model)
    command = Command(update.to_speed_profile(), update, "closed_loop", segments, heights)
    trajectory = retime(path, cell, command.profile)
    from ..output import write_trajectory_csv

    target = plan_dir / "updates" / f"L{nxt:03d}"
    with atomic_directory(target, force=True) as tmp:
        achieved = np.maximum(command.profile.speeds - trajectory.shortfall, 1e-4)
        write_command_csv(tmp / "speeds.csv", command, achieved)
        data = dict(update_json(command), scan=str(Path(scan_file).resolve()), scanned_layer=scan.layer,
                    layer=nxt, valid_bins=int(profile.valid.sum()), bins=len(profile.valid))
        (tmp / "update.json").write_text(json.dumps(data, indent=1) + "\n")
        write_trajectory_csv(tmp / "weld_trajectory.csv", trajectory, cell, summary.get("sample_period_s", 0.02))
    predicted = model.height_mm(np.clip(achieved / MM, *model.speed_range_mm_s)) * MM
    from ..speed.targets import interior_mean

    owed = 0.0 if inp.target is not None else interior_mean(segments, update.desired - predicted)  # absolute: none
    regions[str(scanned.region)] = {"layer": scan.layer, "carry_m": owed, "tracking": tracking}
    write_atomically(state_path, json.dumps({"regions": regions}) + "\n")
    return target


def next_pass(layers: dict, layer) -> Optional[int]:
    """The index of the pass that welds the layer's region one level up (None: its last)."""
    above = [k for k, other in layers.items() if other.region == layer.region and other.level == layer.level + 1]
    return min(above) if above else None


def previous_pass(layers: dict, layer) -> Optional[int]:
    """The index of the pass that welded the layer's region one level below (None: its first)."""
    below = [k for k, other in layers.items() if other.region == layer.region and other.level == layer.level - 1]
    return max(below) if below else None


def cell_of_plan(plan_dir: Path, cell_file: Optional[str]):
    """The cell to register scans with: `cell_file`, else the plan's (summary.json `cell_file`, else its
    problem's cell), else the bundled one."""
    from ..cell import load_cell

    if cell_file:
        return load_cell(cell_file)
    summary = json.loads((Path(plan_dir) / "summary.json").read_text())
    if summary.get("cell_file") and Path(summary["cell_file"]).is_file():
        return load_cell(summary["cell_file"])
    try:
        from ..problem import load_problem

        problem = load_problem(summary["problem"])
        return load_cell(problem.cell_path)
    except (InvalidInput, KeyError):
        return load_cell()
