"""The step-wise runtime step on a real cell (`waamopt update SCAN_FILE --plan DIR`): ingest the last layer's
scan, write the next layer's speed profile and its re-timed weld trajectory.

Reads the plan folder `waamopt plan` writes (`output.PlanFolder`: summary.json with material, feed, nominal
speed, caps, the steps and their trajectory files; layers.csv with every layer's points), the scan
(waamopt-scan .npz). The scan's header names the layer; the next layer's weld trajectory CSV gives the planned
joint motion along the path (its samples with increasing path position), which is re-timed with the new
speeds. The control law's state is kept in DIR/updates/state.json between layers. Everything for layer
N+1 appears at once in DIR/updates/L<N+1>/ (speeds.csv, update.json, weld_trajectory.csv).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InvalidInput, NoScanner, ScanError, ScanRefused, SpeedsOnCap
from ..files import atomic_directory, write_atomically
from ..paths import SpeedProfile
from ..plan.folder import PlanFolder, write_trajectory_csv
from ..process import deposition_model
from ..retiming import retime
from ..scanning import ScanSettings, height_profile, read_scan
from ..speed import SegmentedLayer, SpeedCaps
from ..units import MM
from .adaptation import ModelEstimate
from .heights import check_measurement, expected_offset, level_shares, pass_scan_settings, segment_heights, top_offset
from .settings import LoopSettings
from .store import update_json, write_command_csv
from .strategies import CLOSED_LOOP, Command, achieved_speeds, for_pass, make_strategy

NEEDS = "`waamopt update` (the runtime step reads the last layer's scan)"


def update_from_scan(scan_file: Path, plan_dir: Path, cell=None, acceleration: float = 0.05,
                     tracking: str = "relative", strategy: str = "qp", adapt: bool = False) -> Path:
    """Compute and write the next layer's speeds from the scan of the last layer with the closed-loop
    `strategy` (inversion, qp, edge_learning, adaptive; loop/strategies.py); returns the folder
    DIR/updates/L###/ of the next layer. tracking: the target, "relative" (the paper's) or "absolute" (the
    planned top); adapt: the law uses the online model estimate (the adaptive strategy always does). The law's
    state (carry, learned error, model estimate), the command and the measured top are kept per region in
    DIR/updates/state.json, so each update continues the last. NoScanner for the plan of a weld-only cell."""
    if strategy not in CLOSED_LOOP:
        raise InvalidInput(f"update: strategy {strategy!r} is not a closed-loop law; one of {', '.join(CLOSED_LOOP)}")
    folder = PlanFolder.open(plan_dir)
    plan_dir, summary = folder.path, folder.summary
    if summary.get("scanning") is False:  # a weld-only cell's plan: open loop
        raise NoScanner(summary.get("cell_file", summary.get("cell")), NEEDS)
    cell = cell or folder.cell()
    cell.scanner_group(NEEDS)
    if summary.get("mode") != "stepwise":
        raise InvalidInput(f"{plan_dir}: update is the step-wise runtime step; this plan is {summary.get('mode')!r}")
    layers = folder.layers()
    scan = read_scan(scan_file)
    if scan.layer not in layers:
        raise InvalidInput(f"{scan_file}: scan of layer {scan.layer}, which the plan does not have")
    scanned = layers[scan.layer]
    nxt = next_pass(layers, scanned)
    if nxt is None or folder.weld_file(nxt) is None:
        raise InvalidInput(f"{scan_file}: layer {scan.layer} is the plan's last welded {scanned.name}"
                           f"{' of its region' if any(layer.region for layer in layers.values()) else ''}; nothing to update")
    if scan.cell and scan.cell != cell.name:
        raise InvalidInput(f"{scan_file}: recorded on cell {scan.cell!r}, not {cell.name!r} (pass the right cell)")
    layer = layers[nxt]
    settings = LoopSettings(acceleration=acceleration, tracking=tracking, adapt=adapt)
    v_min, v_max = (v * MM for v in summary["speed_caps_mm_s"])
    library = deposition_model(summary["material"], summary["feed_ipm"])
    model, nominal, plan_caps = for_pass(library, layer, summary["nominal_speed_mm_s"] * MM,
                                         SpeedCaps(v_min, v_max, acceleration))
    estimate = ModelEstimate(library, settings.adaptation)  # one per material and feed, shared by the regions
    law = make_strategy(strategy, model, nominal, plan_caps, settings, estimate=estimate, stepover=layer.stepover,
                        share=level_shares(layers.values())[layer.region])
    state_path = plan_dir / "updates" / "state.json"
    stored = json.loads(state_path.read_text()) if state_path.is_file() else {}
    regions = stored.get("regions", {"0": stored} if "layer" in stored else {})  # (a plan of one region: flat)
    state = regions.get(str(scanned.region), {})
    notes = []
    if state.get("layer") != previous_pass(layers, scanned) or state.get("layer") is None:
        state = {}  # the region's first update, or the last one was of another layer: nothing continues
    elif state.get("strategy") == strategy and "law" in state:
        law.restore(state["law"])
    else:  # written by another law (or before laws were kept): only the carry continues
        law.carry = float(state.get("law", state).get("carry_m", 0.0))
        notes.append(f"the last update used {state.get('strategy', 'qp')!r}: only its carry continues")
    if law.estimate is estimate and stored.get("model_estimate"):
        estimate.restore(stored["model_estimate"])  # the latest, whichever region's update it came from
    # what layer `scan.layer` was welded with: the last update's command, else the plan's nominal speeds
    welded = state.get("command")
    if welded is not None and welded.get("layer") == scan.layer:
        breaks = np.array(welded["breaks_m"])
        desired = None if welded.get("desired_m") is None else np.array(welded["desired_m"])
        command = Command(SpeedProfile(breaks, np.array(welded["speeds_m_s"])), None, welded["kind"],
                          SegmentedLayer.from_breaks(breaks), desired=desired)
        achieved = np.array(welded["achieved_m_s"])
    else:
        scanned_path = folder.weld_path(scan.layer, cell)
        command = law.nominal_command(scanned, float(scanned_path.s[-1]))
        achieved = command.profile.speeds
    expected = expected_offset(law.model, scanned, command.segments, achieved, float(state.get("top_offset_m", 0.0)))
    try:
        scan_settings = pass_scan_settings(ScanSettings(bin_width=0.5e-3), scanned, summary.get("bead_width_mm", 4.0) * MM)
        profile = height_profile(scan, cell, scanned, settings=scan_settings, expected=expected)
    except ScanError as exc:
        raise ScanError(f"{scan_file}: {exc}; nothing was written") from None
    before = None if state.get("top_points_m") is None else np.array(state["top_points_m"])
    after = profile.top_points[profile.valid]
    measured = top_offset(segment_heights(after, scanned, command.segments), command.segments)
    try:  # the loop's own criterion (heights.check_measurement)
        check_measurement(scanned, command.segments, after, before, expected)
    except ScanRefused as exc:
        raise ScanRefused(f"{scan_file}: {exc}; nothing was written") from None
    law.observe(scanned, command, achieved, before, after)
    path = folder.weld_path(nxt, cell)
    new = law.command(layer, float(path.s[-1]), after)
    capped = law.take_notes()
    if capped:
        raise SpeedsOnCap(f"{scan_file}: {'; '.join(capped)}; nothing was written")
    trajectory = retime(path, cell, new.profile)
    new_achieved = achieved_speeds(new, trajectory.shortfall)
    target = plan_dir / "updates" / f"L{nxt:03d}"
    with atomic_directory(target, force=True) as tmp:
        write_command_csv(tmp / "speeds.csv", new, new_achieved)
        data = dict(update_json(new), scan=str(Path(scan_file).resolve()), scanned_layer=scan.layer, layer=nxt,
                    strategy=strategy, tracking=law.tracking,
                    valid_bins=int(profile.valid.sum()), bins=len(profile.valid),
                    expected_offset_mm=round(expected / MM, 4),
                    measured_offset_mm=None if measured is None else round(measured / MM, 4), notes=notes, **law.summary())
        (tmp / "update.json").write_text(json.dumps(data, indent=1) + "\n")
        write_trajectory_csv(tmp / "weld_trajectory.csv", trajectory, cell, summary.get("sample_period_s", 0.02))
    regions[str(scanned.region)] = {
        "layer": scan.layer, "strategy": strategy, "tracking": tracking, "adapt": adapt, "law": law.state(),
        "top_points_m": after.tolist(), "top_offset_m": expected if measured is None else measured,
        "command": {"layer": nxt, "kind": new.kind, "breaks_m": new.profile.breaks.tolist(),
                    "speeds_m_s": new.profile.speeds.tolist(), "achieved_m_s": new_achieved.tolist(),
                    "desired_m": None if new.desired is None else np.asarray(new.desired).tolist()}}
    shared = estimate.state() if law.estimate is estimate else stored.get("model_estimate")
    write_atomically(state_path, json.dumps({"regions": regions, **({"model_estimate": shared} if shared else {})}) + "\n")
    return target


def next_pass(layers: dict, layer) -> Optional[int]:
    """The index of the pass that welds the layer's region one level up (None: its last)."""
    above = [k for k, other in layers.items() if other.region == layer.region and other.level == layer.level + 1]
    return min(above) if above else None


def previous_pass(layers: dict, layer) -> Optional[int]:
    """The index of the pass that welded the layer's region one level below (None: its first)."""
    below = [k for k, other in layers.items() if other.region == layer.region and other.level == layer.level - 1]
    return max(below) if below else None
