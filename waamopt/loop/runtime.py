"""The step-wise runtime step on a real cell (`waamopt update SCAN_FILE --plan DIR`): ingest the last layer's
scan, write the next layer's speeds, its re-timed weld and its INFORM jobs.

Reads the plan folder `waamopt plan` writes (`plan.folder.PlanFolder`: summary.json with material, feed,
nominal speed, caps and the steps; layers.csv with every layer's points; motions.npz with every motion as
planned) and the scan (waamopt-scan .npz), whose header names the layer. The step itself is the simulated
loop's (`next_layer.py`): the law's command -> the next layer's planned weld re-timed with it -> that layer's
jobs (its weld and scan with the moves between, as planned, and a parent job that calls them), replayed
against its motions; jobs whose replay is not clean are refused (ExportError, exit 1) and nothing is written.
Everything for layer N+1 appears at once in DIR/updates/L<N+1>/ (jobs/*.JBI, speeds.csv, update.json,
weld_trajectory.csv, replay.json, state.json), an entry of the update journal (journal.py: the law's state
per layer, the plan it belongs to, one update at a time, older layers and repeated ones refused).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InvalidInput, NoScanner, ScanError, ScanRefused, SpeedsOnCap
from ..paths import SpeedProfile
from ..plan.folder import PlanFolder, write_trajectory_csv
from ..process import deposition_model
from ..scanning import ScanSettings, height_profile, read_scan
from ..speed import SegmentedLayer, SpeedCaps
from ..units import MM
from .adaptation import ModelEstimate
from .heights import check_measurement, expected_offset, level_shares, pass_scan_settings, segment_heights, top_offset
from .journal import LOCK_WAIT_S, Journal, file_sha256
from .next_layer import LayerMotions, next_layer, write_layer_jobs
from .settings import LoopSettings
from .store import update_json, write_command_csv
from .strategies import CLOSED_LOOP, Command, for_pass, make_strategy

NEEDS = "`waamopt update` (the runtime step reads the last layer's scan)"


@dataclass(frozen=True)
class Update:
    """An update written: its folder DIR/updates/L###, the layer it is for and the one scanned, update.json's
    record, the jobs to load on the controller (the parent, the one to start, first) and their replay."""

    folder: Path
    layer: int
    scanned_layer: int
    record: dict
    jobs: tuple[Path, ...]
    replay: dict


def update_from_scan(scan_file: Path, plan_dir: Path, cell=None, acceleration: float = 0.05,
                     tracking: str = "relative", strategy: str = "qp", adapt: bool = False, redo: bool = False,
                     wait: float = LOCK_WAIT_S) -> Update:
    """Compute and write the next layer's speeds, re-timed weld and jobs from the scan of the last layer with
    the closed-loop `strategy` (inversion, qp, edge_learning, adaptive; loop/strategies.py). tracking: the
    target, "relative" (the paper's) or "absolute" (the planned top); adapt: the law uses the online model
    estimate (the adaptive strategy always does); redo: compute a layer updated already again, from the
    state before it; wait: s to wait for another update of the plan folder. The law's state (carry, learned
    error, model estimate), the command and the measured top are kept per layer in the journal, so each
    update continues the last of its region. NoScanner for the plan of a weld-only cell; InvalidInput
    (nothing written) for a refused scan or state; JobsNotClean, an ExportError (nothing written), for jobs
    whose replay is not clean."""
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
    caps_mm_s, material, feed_ipm, nominal_mm_s = (folder.value(key) for key in (
        "speed_caps_mm_s", "material", "feed_ipm", "nominal_speed_mm_s"))  # (before any work)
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
    journal = Journal(folder, layers)
    scan_sha256 = file_sha256(scan_file)
    with journal.locked(wait):
        state, entry_layer = journal.continue_from(nxt, redo, scan_sha256)
        return _update(folder, journal, cell, scan_file, scan, scan_sha256, nxt, state, entry_layer,
                       LoopSettings(acceleration=acceleration, tracking=tracking, adapt=adapt), strategy)


def _update(folder: PlanFolder, journal: Journal, cell, scan_file: Path, scan, scan_sha256: str, nxt: int, state: dict,
            entry_layer: Optional[int], settings: LoopSettings, strategy: str) -> Update:
    """The update of layer `nxt` from `scan` continuing the region `state` (under the journal's lock)."""
    summary, layers = folder.summary, journal.layers
    scanned, layer = layers[scan.layer], layers[nxt]
    v_min, v_max = (v * MM for v in summary["speed_caps_mm_s"])
    library = deposition_model(summary["material"], summary["feed_ipm"])
    model, nominal, plan_caps = for_pass(library, layer, summary["nominal_speed_mm_s"] * MM,
                                         SpeedCaps(v_min, v_max, settings.acceleration))
    estimate = ModelEstimate(library, settings.adaptation)  # one per material and feed, shared by the regions
    law = make_strategy(strategy, model, nominal, plan_caps, settings, estimate=estimate, stepover=layer.stepover,
                        share=level_shares(layers.values())[layer.region])
    notes = []
    if state and state.get("layer") != previous_pass(layers, scanned):
        notes.append(f"the last update of this region (layer {entry_layer}) was from the scan of layer {state.get('layer')}, "
                     f"not of layer {previous_pass(layers, scanned)}: the law starts afresh")
        state = {}  # the last one was of another layer: nothing continues
    elif state and state.get("strategy") == strategy:
        try:
            law.restore(state["law"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"{journal.dir / f'L{entry_layer:03d}' / 'state.json'}: key 'state.law': not the state of "
                               f"{strategy!r} ({exc}); nothing was written. To go on: move its folder away") from None
    elif state:  # written by another law: only the carry continues
        law.carry = float(state["law"].get("carry_m", 0.0))
        notes.append(f"the last update used {state['strategy']!r}: only its carry continues")
    shared = journal.latest_estimate(nxt)
    if law.estimate is estimate and shared:
        estimate.restore(shared)  # the latest, whichever region's update it came from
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
    step = next_layer(law, LayerMotions.of_folder(folder, nxt, cell, layers), after, cell)
    new, trajectory, new_achieved = step.command, step.weld, step.achieved
    capped = law.take_notes()
    if capped:
        raise SpeedsOnCap(f"{scan_file}: {'; '.join(capped)}; nothing was written")
    record = dict(update_json(new), scan=str(Path(scan_file).resolve()), scanned_layer=scan.layer, layer=nxt,
                  strategy=strategy, tracking=law.tracking, valid_bins=int(profile.valid.sum()), bins=len(profile.valid),
                  expected_offset_mm=round(expected / MM, 4),
                  measured_offset_mm=None if measured is None else round(measured / MM, 4), notes=notes, **law.summary())
    written = {}

    def write(tmp: Path) -> None:
        jobs = write_layer_jobs(step, tmp / "jobs", cell)  # first: refused jobs leave nothing
        written["jobs"] = jobs
        record.update(jobs=[f"jobs/{path.name}" for path in jobs.files], start_job=jobs.parent)
        write_command_csv(tmp / "speeds.csv", new, new_achieved)
        (tmp / "update.json").write_text(json.dumps(record, indent=1) + "\n")
        write_trajectory_csv(tmp / "weld_trajectory.csv", trajectory, cell, summary.get("sample_period_s", 0.02))
        (tmp / "replay.json").write_text(json.dumps(jobs.replay, indent=1) + "\n")

    region_state = {
        "layer": scan.layer, "strategy": strategy, "tracking": settings.tracking, "adapt": settings.adapt,
        "law": law.state(), "top_points_m": after.tolist(), "top_offset_m": expected if measured is None else measured,
        "command": {"layer": nxt, "kind": new.kind, "breaks_m": new.profile.breaks.tolist(),
                    "speeds_m_s": new.profile.speeds.tolist(), "achieved_m_s": new_achieved.tolist(),
                    "desired_m": None if new.desired is None else np.asarray(new.desired).tolist()},
        **({"model_estimate": estimate.state()} if law.estimate is estimate else {})}
    target = journal.write(nxt, write, scan_file, scan_sha256, scan.layer, region_state)
    jobs = written["jobs"]
    return Update(target, nxt, scan.layer, record, tuple(target / "jobs" / path.name for path in jobs.files), jobs.replay)


def next_pass(layers: dict, layer) -> Optional[int]:
    """The index of the pass that welds the layer's region one level up (None: its last)."""
    above = [k for k, other in layers.items() if other.region == layer.region and other.level == layer.level + 1]
    return min(above) if above else None


def previous_pass(layers: dict, layer) -> Optional[int]:
    """The index of the pass that welded the layer's region one level below (None: its first)."""
    below = [k for k, other in layers.items() if other.region == layer.region and other.level == layer.level - 1]
    return max(below) if below else None
