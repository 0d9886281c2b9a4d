"""The state of `waamopt update` on a plan folder: a journal of updated layers that an operator can trust.

    DIR/updates/L###/     one folder per updated layer (weld pass), renamed into place whole
                          (`files.atomic_directory`): the layer's jobs, speeds and re-timed weld (runtime.py)
        state.json        the entry: the plan it belongs to (`PlanFolder.fingerprint`), the layer, its region
                          and level, the scan it was computed from (path and SHA-256), and the region's state
                          after the update (the law's state, the measured top, the command): what the next
                          update of the region continues from
    DIR/.updates.lock     held for the whole update: one update at a time per plan folder

Rules (`Journal.continue_from`): a region's update continues from the entry of its highest level below the
layer it updates; if the region has an entry at a higher level the scan is of an older layer and is refused;
a layer that has an entry is refused unless asked to redo it, and is then computed again from the entry
before it. An entry is read strictly (a JSON object without NaN, its keys and their types, this plan's
fingerprint): a damaged one or another plan's is refused (InvalidInput) naming the file and the way out.
Under the lock, what a killed update left in DIR/updates/ (temporary folders, their locks) is removed first.
Nothing here changes the folder unless an update is written.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import shutil
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterator, Optional

from ..errors import InvalidInput
from ..files import atomic_directory, exclusive
from ..plan.folder import PlanFolder

FORMAT = "waamopt-update"
VERSION = 1
ENTRY = "state.json"
LOCK_WAIT_S = 10.0  # how long a second update of the same plan folder waits for the first to finish
_ENTRY_NAME = re.compile(r"^L(\d{3,})$")
_LEFTOVERS = (".L*.partial-*", ".L*.old-*", ".L*.lock", ".state.json.*")  # what a killed writer leaves


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Journal:
    """The updates of the plan folder `folder` (its layers: `layers`, index -> Layer). Use under `locked()`."""

    def __init__(self, folder: PlanFolder, layers: dict):
        self.folder, self.layers = folder, layers
        self.dir = folder.path / "updates"
        self._plan: Optional[str] = None

    @property
    def plan(self) -> str:
        """The plan folder's fingerprint (what every entry names)."""
        if self._plan is None:
            self._plan = self.folder.fingerprint()
        return self._plan

    @contextmanager
    def locked(self, wait: float = LOCK_WAIT_S) -> Iterator["Journal"]:
        """Hold the plan folder's update lock (waiting up to `wait` s for another update, then InvalidInput),
        refuse a state of an older waamopt, and remove the leftovers of a killed update."""
        busy = (f"{self.folder.path}: another `waamopt update` is running on this plan folder (its lock "
                f"{self.folder.path / '.updates.lock'} is held); nothing was written: wait for it to finish, then run "
                "this update again")
        with exclusive(self.folder.path / ".updates.lock", busy, wait):
            legacy = self.dir / "state.json"
            if legacy.exists() or legacy.is_symlink():
                raise InvalidInput(f"{legacy}: the update state of an older waamopt (one file, without the plan it "
                                   "belongs to or a state per layer); nothing was written. To go on: move "
                                   f"{self.dir} away; this plan's updates then start afresh from the next scan")
            for pattern in _LEFTOVERS:
                for stray in self.dir.glob(pattern):
                    if stray.is_dir():
                        shutil.rmtree(stray, ignore_errors=True)
                    else:
                        stray.unlink(missing_ok=True)
            yield self

    def entries(self) -> dict[int, Path]:
        """layer -> its entry folder DIR/updates/L###; InvalidInput for a folder of a layer the plan lacks."""
        if not self.dir.is_dir():
            return {}
        found = {}
        for path in self.dir.iterdir():
            match = _ENTRY_NAME.match(path.name)
            if match is None:
                continue
            layer = int(match.group(1))
            if layer not in self.layers:
                raise InvalidInput(f"{path}: an update of layer {layer}, which this plan does not have (the updates "
                                   f"of another plan?); nothing was written. To go on: move {path} away")
            found[layer] = path
        return dict(sorted(found.items()))

    def continue_from(self, layer: int, redo: bool, scan_sha256: str = "") -> tuple[dict, Optional[int]]:
        """The region state the update of `layer` continues from and the layer of its entry ({} and None: the
        region's first update). InvalidInput if the region has an entry above `layer` (an older layer's
        scan) or one of `layer` itself without `redo` (scan_sha256: of the scan being updated from, to say
        whether it is the one the entry was computed from)."""
        target = self.layers[layer]
        region = {k: path for k, path in self.entries().items() if self.layers[k].region == target.region}
        higher = [k for k in region if self.layers[k].level > target.level]
        if higher:
            last = max(higher, key=lambda k: self.layers[k].level)
            raise InvalidInput(f"layer {layer} is older than the last update of its region ({region[last]}, layer "
                               f"{last}): updating it would wind the law's state back; nothing was written. The "
                               f"next update of this region is from the scan of layer {last}, once it is welded")
        if layer in region and not redo:
            entry = self.read(layer)
            same = " (this scan)" if scan_sha256 and entry.get("scan_sha256") == scan_sha256 else ""
            raise InvalidInput(f"layer {layer} was updated already, from the scan {entry['scan']}{same}: its jobs are "
                               f"in {region[layer] / 'jobs'}; nothing was written. To compute it again from the state "
                               "before it (e.g. from a new scan of the layer below), add --redo")
        below = [k for k in region if self.layers[k].level < target.level]
        if not below:
            return {}, None
        last = max(below, key=lambda k: self.layers[k].level)
        return self.read(last)["state"], last

    def latest_estimate(self, layer: int) -> Optional[dict]:
        """The shared model estimate (one per material and feed) of the latest update before `layer`, of any
        region; None if none kept one."""
        for k in sorted((k for k in self.entries() if k < layer), reverse=True):
            estimate = self.read(k)["state"].get("model_estimate")
            if estimate:
                return estimate
        return None

    def read(self, layer: int) -> dict:
        """The entry of `layer`, checked (`check_entry`)."""
        path = self.dir / f"L{layer:03d}" / ENTRY
        undo = (f"To go on: move {path.parent} away (its update is then undone: the next update of its region "
                f"continues from the one before it, or starts the law afresh), or put back a good copy of {path}")
        if path.is_dir() or not path.is_file():
            raise InvalidInput(f"{path}: {'a folder, not' if path.is_dir() else 'missing:'} the update's state file; "
                               f"nothing was written. {undo}")
        try:
            entry = json.loads(path.read_text(), parse_constant=_no_constant)
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise InvalidInput(f"{path}: not a readable update state ({exc}); nothing was written. {undo}") from None
        problem = check_entry(entry, layer, self.layers[layer])
        if problem:
            raise InvalidInput(f"{path}: not an update state: {problem}; nothing was written. {undo}")
        if entry["plan"] != self.plan:
            raise InvalidInput(f"{path}: the update state of another plan (plan {entry['plan']} of problem "
                               f"{entry.get('problem')!r}; this folder's plan is {self.plan}): its speeds and law state "
                               f"do not belong to these motions; nothing was written. To go on: move {self.dir} away; "
                               "this plan's updates then start afresh from the next scan")
        return entry

    def write(self, layer: int, write: Callable[[Path], None], scan_file: Path, scan_sha256: str, scanned: int,
              state: dict) -> Path:
        """DIR/updates/L<layer>/ filled by write(tmp_folder) with its entry (the region `state` after the
        update from the scan of layer `scanned`), renamed into place whole (a redone one replaced only once
        the new one is complete)."""
        target = self.dir / f"L{layer:03d}"
        entry = {"format": FORMAT, "version": VERSION, "plan": self.plan, "problem": self.folder.summary.get("problem"),
                 "layer": layer, "region": self.layers[layer].region, "level": self.layers[layer].level,
                 "scanned_layer": scanned, "scan": str(Path(scan_file).resolve()),
                 "scan_sha256": scan_sha256,
                 "written": datetime.now(timezone.utc).isoformat(timespec="seconds"), "state": state}
        text = json.dumps(entry, allow_nan=False) + "\n"  # (a NaN in the state is a bug: refused here, not stored)
        with atomic_directory(target, force=True) as tmp:
            write(tmp)
            (tmp / ENTRY).write_text(text)
        return target


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number an update state holds")


def check_entry(entry, layer: int, target) -> Optional[str]:
    """What is wrong with an entry read for `layer` (None: nothing): its format, its keys and their types."""
    if not isinstance(entry, dict):
        return f"a JSON {type(entry).__name__}, not an object"
    if entry.get("format") != FORMAT or entry.get("version") != VERSION:
        return f"format {entry.get('format')!r} version {entry.get('version')!r}, not {FORMAT!r} version {VERSION}"
    for key, kind in (("plan", str), ("scan", str), ("layer", int), ("region", int), ("state", dict)):
        if not isinstance(entry.get(key), kind) or isinstance(entry.get(key), bool):
            return f"key {key!r} is {entry.get(key)!r}, not a {kind.__name__}"
    if entry["layer"] != layer or entry["region"] != target.region:
        return f"it is the entry of layer {entry['layer']} (region {entry['region']}), in the folder of layer {layer}"
    state = entry["state"]
    for key, kind in (("layer", int), ("strategy", str), ("tracking", str), ("adapt", bool), ("law", dict),
                      ("command", dict)):
        if not isinstance(state.get(key), kind) or (kind is int and isinstance(state.get(key), bool)):
            return f"key 'state.{key}' is {state.get(key)!r}, not a {kind.__name__}"
    if not _number(state.get("top_offset_m")):
        return f"key 'state.top_offset_m' is {state.get('top_offset_m')!r}, not a number"
    points = state.get("top_points_m")
    if points is not None and not (isinstance(points, list) and all(
            isinstance(p, list) and len(p) == 3 and all(_number(v) for v in p) for p in points)):
        return "key 'state.top_points_m' is not a list of points [x, y, z] (m)"
    command = state["command"]
    if not isinstance(command.get("layer"), int) or not isinstance(command.get("kind"), str):
        return "keys 'state.command.layer' / 'kind' are not an integer and a name"
    breaks = command.get("breaks_m")
    if not (isinstance(breaks, list) and len(breaks) >= 2 and all(_number(v) for v in breaks)
            and all(a < b for a, b in zip(breaks, breaks[1:]))):
        return "key 'state.command.breaks_m' is not an increasing list of numbers"
    for key in ("speeds_m_s", "achieved_m_s"):
        values = command.get(key)
        if not (isinstance(values, list) and len(values) == len(breaks) - 1 and all(_number(v) and v > 0 for v in values)):
            return f"key 'state.command.{key}' is not a list of {len(breaks) - 1} positive numbers"
    desired = command.get("desired_m")
    if desired is not None and not (isinstance(desired, list) and all(_number(v) for v in desired)):
        return "key 'state.command.desired_m' is not a list of numbers"
    return None


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
