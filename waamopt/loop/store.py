"""A closed-loop run on disk, written as it goes so that a killed run resumes from its last complete layer.

    OUT/run.json             problem, strategy, seed, scenario, settings, plan fingerprint, versions
    OUT/layers/L###/         one folder per complete layer, each renamed into place whole (atomic):
        jobs/*.JBI           the layer's INFORM jobs, as `waamopt update` writes them (next_layer.py), the
                             parent <P>_L###_MAIN first; replay.json: their replay against the layer's motions
        command.csv          the speed command per segment (mm, mm/s), the speed reached, measured heights
        update.json          the command's speeds (mm/s) and the SpeedUpdate behind it (mm), or its kind
                             (nominal / replay)
        weld_trajectory.csv  the retimed weld (plan.folder.write_trajectory_csv)
        scan.npz             the scan used (waamopt-scan format); scan_failed_<a>.npz for refused attempts
        height_profile.csv   the HeightProfile of that scan
        state.json           what the next layer needs: the plant's new layer (arrays), the strategy's state
                             (carry, learned error), the measured top points, the command (full precision),
                             the layer's metrics. No pickle: plain JSON, floats round-trip exactly.
    OUT/turns/T###/          continuous mode: one folder per complete helix turn, atomic likewise (the base
                             layers are layers/L###); its contents are continuous.py's (commands, heights,
                             scans/C#####.npz, state.json)

The plant's noise and the scanner are seeded per (seed, layer), so no random-generator state is carried.
"""

from __future__ import annotations

import csv
import hashlib
import json
import re
import shutil
from pathlib import Path
from typing import Optional

import numpy as np
import scipy

from .. import __version__
from ..errors import InvalidInput
from ..files import atomic_directory
from ..paths import SpeedProfile
from ..plan import Plan
from ..units import MM

FORMAT = "waamopt-loop"
VERSION = 1
_NUMBERED = re.compile(r"^([LT])(\d{3,})$")  # L### layer folders, T### helix-turn folders


def versions() -> dict:
    return {"waamopt": __version__, "numpy": np.__version__, "scipy": scipy.__version__}


def recorded_run(folder) -> Path:
    """The folder of a recorded run (its run.json), or InvalidInput naming what it is not."""
    folder = Path(folder)
    if not (folder / "run.json").is_file():
        raise InvalidInput(f"{folder}: not a recorded run (no run.json): --replay-from needs the folder of a "
                           "`waamopt simulate` run of a closed-loop strategy, e.g. OUT/edge_learning")
    return folder


class RunStore:
    """The run folder `out` (see the module docstring)."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.layers_dir = self.out / "layers"
        self.turns_dir = self.out / "turns"

    def open(self, meta: dict, resume: bool) -> list[int]:
        """Start a new run (refused if `out` holds anything unless resuming) or resume one whose run.json
        matches `meta` on the keys that decide the result. Returns the complete layers already stored."""
        run = self.out / "run.json"
        if run.is_file():
            if not resume:
                raise InvalidInput(f"{self.out}: holds a run already (use --resume to continue it, or a new folder)")
            stored = json.loads(run.read_text())
            for key in ("format", "problem", "strategy", "seed", "scenario", "settings", "plan", "replay_from"):
                if stored.get(key) != meta.get(key):
                    raise InvalidInput(f"{self.out}: cannot resume: the stored run's {key!r} differs from this one's "
                                       f"({_short(stored.get(key))} vs {_short(meta.get(key))})")
            for stray in [*self.layers_dir.glob(".L*"), *self.turns_dir.glob(".T*")]:  # being written when killed
                shutil.rmtree(stray, ignore_errors=True)
            return self.complete_layers()
        if self.out.exists() and (not self.out.is_dir() or any(self.out.iterdir())):
            raise InvalidInput(f"{self.out}: exists and is not an empty folder (nothing to resume in it)")
        self.layers_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.out / ".run.json.partial"
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
        tmp.replace(run)
        return []

    def complete_layers(self) -> list[int]:
        return _complete(self.layers_dir, "L")

    def layer_dir(self, index: int) -> Path:
        return self.layers_dir / f"L{index:03d}"

    def state(self, index: int) -> dict:
        return json.loads((self.layer_dir(index) / "state.json").read_text())

    def write_layer(self, index: int, write) -> Path:
        """Write layer `index`'s folder with write(tmp_folder), renamed into place only when complete."""
        return _write_whole(self.layer_dir(index), write)

    # continuous mode: helix turns
    def complete_turns(self) -> list[int]:
        return _complete(self.turns_dir, "T")

    def turn_dir(self, turn: int) -> Path:
        return self.turns_dir / f"T{turn:03d}"

    def turn_state(self, turn: int) -> dict:
        return json.loads((self.turn_dir(turn) / "state.json").read_text())

    def write_turn(self, turn: int, write) -> Path:
        """Write helix turn `turn`'s folder with write(tmp_folder), renamed into place only when complete."""
        return _write_whole(self.turn_dir(turn), write)


def recorded_command(run_folder: Path, index: int):
    """The SpeedProfile a recorded run welded layer `index` with (full precision, from its state.json)."""
    path = Path(run_folder) / "layers" / f"L{index:03d}" / "state.json"
    if not path.is_file():
        raise InvalidInput(f"replay: {path} does not exist (the recorded run has no complete layer {index})")
    command = json.loads(path.read_text())["command"]
    return SpeedProfile(np.array(command["breaks_m"]), np.array(command["speeds_m_s"]))


def write_command_csv(path: Path, command, achieved: np.ndarray) -> None:
    update = command.update
    heights = command.heights if command.heights is not None else np.full(command.segments.n, np.nan)
    flags = update.flags if update is not None else np.zeros(command.segments.n, dtype=int)
    breaks = command.profile.breaks
    with path.open("w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(["segment", "start_mm", "end_mm", "edge", "speed_mm_s", "reached_mm_s", "measured_height_mm", "flags"])
        for k in range(len(command.profile.speeds)):
            edge = int(command.segments.edges[k]) if k < command.segments.n else 0
            h = heights[k] if k < len(heights) else np.nan
            w.writerow([k, f"{breaks[k] / MM:.4f}", f"{breaks[k + 1] / MM:.4f}", edge,
                        f"{command.profile.speeds[k] / MM:.6f}", f"{achieved[k] / MM:.6f}",
                        "" if not np.isfinite(h) else f"{h / MM:.5f}", int(flags[k]) if k < len(flags) else 0])


def update_json(command) -> dict:
    """update.json: the command's kind and speeds (mm, mm/s) and, for a closed-loop one, the SpeedUpdate behind it."""

    def mm(values):
        return [round(float(v) / MM, 6) for v in values]

    u = command.update
    welded = {"kind": command.kind, "breaks_mm": mm(command.profile.breaks), "speeds_mm_s": mm(command.profile.speeds)}
    if u is None:  # nominal or replayed: the speeds alone
        return welded

    return {**welded, "method": u.method, "status": u.status, "update_speeds_mm_s": mm(u.speeds),
            "desired_mm": mm(u.desired), "predicted_mm": mm(u.predicted),
            "residual_mm": mm(u.residual), "carry_mm": round(u.carry / MM, 6), "flags": [int(f) for f in u.flags],
            "reference_height_mm": None if not np.isfinite(u.reference_height) else round(u.reference_height / MM, 6),
            "target_height_mm": None if not np.isfinite(u.target_height) else round(u.target_height / MM, 6)}


def write_profile_csv(path: Path, profile) -> None:
    with path.open("w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(["s_mm", "height_mm", "target_mm", "valid", "edge", "top_x_mm", "top_y_mm", "top_z_mm", "points"])
        for i in range(len(profile.s)):
            w.writerow([f"{profile.s[i] / MM:.4f}", f"{profile.height[i] / MM:.5f}", f"{profile.target[i] / MM:.5f}",
                        int(profile.valid[i]), int(profile.edge[i]), *(f"{v / MM:.5f}" for v in profile.top_points[i]),
                        int(profile.counts[i])])


def _short(value) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) < 80 else text[:77] + "..."


def plan_fingerprint(plan: Plan, layers) -> dict:
    """What identifies the motions a run is welded and scanned along (a resumed run must use the same)."""
    h = hashlib.sha256()
    for step in plan.steps:
        if step.kind.main and step.layer in layers:
            h.update(step.kind.value.encode())
            h.update(np.ascontiguousarray(np.round(step.path.q, 9)).tobytes())
    return {"problem": plan.name, "layers": sorted(layers), "motions_sha256": h.hexdigest()[:16]}


def optional(value: Optional[float]) -> Optional[float]:
    return None if value is None or not np.isfinite(value) else float(value)


def _complete(folder: Path, prefix: str) -> list[int]:
    """Numbers of the complete `prefix`### folders in `folder` (those holding a state.json), sorted."""
    if not folder.is_dir():
        return []
    matches = (_NUMBERED.match(p.name) for p in folder.iterdir() if p.is_dir())
    found = [int(m.group(2)) for m in matches if m and m.group(1) == prefix]
    return sorted(i for i in found if (folder / f"{prefix}{i:03d}" / "state.json").is_file())


def _write_whole(target: Path, write) -> Path:
    """Fill `target` with write(tmp_folder) in a temporary folder renamed into place only when complete."""
    with atomic_directory(target, force=True) as tmp:
        write(tmp)
    return target
