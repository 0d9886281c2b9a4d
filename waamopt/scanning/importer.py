"""What a laser line scanner and a controller record -> a waamopt-scan `Scan` (`waamopt scan import`).

Two forms, both laid out in docs/scan_format.md ("Importing a recorded scan"):
- CSV files: the profiles (one row per sample: t_s, x_mm, z_mm; or one row per profile: t_s, x0_mm..,
  z0_mm..) and the joint feedback (t_s and the cell's axes, e.g. R2.S .. S1.rotate, in deg, rad or pulses),
  on one clock (`import_csv`);
- the folder the published cell saves: scan_js_exe.csv (one row per sample, R2 then S1, rad),
  scan_robot_stamps.csv (s) and the profiles as .npy / .npz arrays (one [X, Z] per sample, mm)
  (`import_published`). A pickle is never loaded.

What a real log holds and what becomes of it (the same rules for both forms):
- profiles are put in time order (stable); a profile is a run of rows with one timestamp (one row in the
  per-profile layout); a profile repeated exactly (same stamp, same samples) is dropped, two different
  profiles with one stamp are refused; in the published layout a profile identical to the one before it
  (the scanner had no new line when the next feedback sample came) is dropped too, so that it keeps the
  stamp at which it was first read;
- each joint log is sorted and samples with the same stamp merged into their mean (`JointLog.cleaned`,
  registration's own rule); it is kept at its own stamps (registration interpolates it at every profile's
  capture time, stamp - latency: interpolating here as well would interpolate twice);
- every profile's capture time must be one registration can interpolate the joints at, by its own limits
  (`register`'s tolerance and max_gap): a capture up to TOLERANCE_S outside a joint log is taken at the
  log's end value, one up to MAX_GAP_S outside is dropped (the first profiles of a scan stamped at the
  feedback samples precede the first sample by the latency), and one further outside, or inside a gap of a
  log longer than MAX_GAP_S, is refused naming the file and the time;
- a timestamp or joint value that is empty, NaN or not a number, a row of the wrong length, a missing axis,
  a pulse count that is not whole, a joint value outside its axis's limits (wrong units?), or profiles none
  of whose samples lies inside the sensor's window (wrong length units?) are refused naming the file and
  the line. A sample written 'nan' is a sample without a return (as in the scan format).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from ..cell.model import Cell
from ..errors import InvalidInput, NoScanner
from ..units import MM
from .register import needed_groups
from .scan import JointLog, LaserSensor, Scan
from .tables import (JOINT_UNITS, LENGTH_UNITS, PICKLE_SUFFIXES, TIME_COLUMNS, Table, axis_columns, read_table,
                     refuse_pickle, split_unit, to_radians)

PathLike = Union[str, Path]

# registration's defaults (register(max_gap=, tolerance=)): a profile it would refuse or drop is refused or
# dropped here, where the message can name the file
MAX_GAP_S = 0.05
TOLERANCE_S = 0.01
SCAN_FRAMES = ("R2.scanner", "S1.tcp")  # the frames registration places the profiles with (its defaults)
LIMIT_MARGIN_DEG = 5.0  # a joint value this far outside its axis's limits is refused (the file's units are wrong)

PUBLISHED_JOINTS = "scan_js_exe.csv"
PUBLISHED_STAMPS = "scan_robot_stamps.csv"
PROFILE_ARRAY_SUFFIXES = (".npy", ".npz")


@dataclass(frozen=True, eq=False)
class ImportedScan:
    """The scan and what the import did to the log to make it (`notes`: sorted, merged, dropped)."""

    scan: Scan
    notes: tuple[str, ...]
    files: tuple[Path, ...]
    joint_unit: str


@dataclass(frozen=True, eq=False)
class RecordedProfiles:
    """Profiles as a file holds them, in its order: t (k,) s, offsets (k+1,), x, z (N,) m (NaN: no return);
    where (k,) 'FILE:LINE' (or 'FILE: entry') of each profile."""

    path: Path
    t: np.ndarray
    offsets: np.ndarray
    x: np.ndarray
    z: np.ndarray
    where: tuple[str, ...]

    def samples(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.offsets[i], self.offsets[i + 1]
        return self.x[a:b], self.z[a:b]

    def same(self, i: int, j: int) -> bool:
        """Profiles i and j hold the same samples (NaN equal to NaN)."""
        (xi, zi), (xj, zj) = self.samples(i), self.samples(j)
        return np.array_equal(xi, xj, equal_nan=True) and np.array_equal(zi, zj, equal_nan=True)

    def select(self, keep: np.ndarray) -> "RecordedProfiles":
        """The profiles `keep` (indices), in that order."""
        counts = np.diff(self.offsets)[keep]
        index = np.concatenate([np.arange(self.offsets[i], self.offsets[i + 1]) for i in keep] or [np.zeros(0, int)])
        return RecordedProfiles(self.path, self.t[keep], np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                                self.x[index], self.z[index], tuple(self.where[i] for i in keep))


@dataclass(frozen=True, eq=False)
class RecordedJoints:
    """One joint-feedback file as recorded: t (m,) s and q[group] (m, dof) rad, in the file's order."""

    path: Path
    t: np.ndarray
    q: dict


# ----------------------------------------------------------------------------------------------------------
# reading the files


def _time_column(table: Table) -> str:
    found = [name for name in table.header if name in TIME_COLUMNS]
    if len(found) != 1:
        raise InvalidInput(f"{table.at_header}: {'no' if not found else 'more than one'} timestamp column (one of "
                           f"{', '.join(TIME_COLUMNS)}, seconds); the header is {','.join(table.header[:8])}"
                           f"{',...' if len(table.header) > 8 else ''}")
    return found[0]


def read_profiles_csv(path: PathLike) -> RecordedProfiles:
    """Profiles from CSV, the layout told by the header: t_s,x_mm,z_mm (one row per sample; the rows of a
    profile are consecutive and share its timestamp) or t_s,x0_mm..x{n-1}_mm,z0_mm..z{n-1}_mm (one row per
    profile); _m instead of _mm for metres; other columns are ignored."""
    table = read_table(path, nan_ok=lambda column: column not in TIME_COLUMNS, hint="a sample without a return is nan")
    t = table.column(_time_column(table))
    columns = {}  # (axis, index or None) -> (column, metres per unit)
    for c, name in enumerate(table.header):
        base, unit = split_unit(name, tuple(LENGTH_UNITS))
        match = re.fullmatch(r"([xz])(\d*)", base)
        if unit is not None and match:
            columns[(match[1], int(match[2]) if match[2] else None)] = (c, LENGTH_UNITS[unit])
    if ("x", None) in columns and ("z", None) in columns:  # one row per sample
        (cx, sx), (cz, sz) = columns[("x", None)], columns[("z", None)]
        starts = np.flatnonzero(np.r_[True, t[1:] != t[:-1]])
        return RecordedProfiles(table.path, t[starts], np.r_[starts, len(t)].astype(np.int64), table.values[:, cx] * sx,
                                table.values[:, cz] * sz, tuple(table.at(i) for i in starts))
    n = sum(1 for axis, i in columns if axis == "x" and i is not None)
    wanted = [(axis, i) for axis in "xz" for i in range(n)]
    if n == 0 or any(key not in columns for key in wanted):
        raise InvalidInput(f"{table.at_header}: the header names neither one sample per row (t_s,x_mm,z_mm) nor one "
                           f"profile per row (t_s,x0_mm,...,x{{n-1}}_mm,z0_mm,...,z{{n-1}}_mm): "
                           f"{','.join(table.header[:8])}{',...' if len(table.header) > 8 else ''}")
    cols = np.array([columns[key][0] for key in wanted])
    scale = np.array([columns[key][1] for key in wanted])
    xz = table.values[:, cols] * scale
    k = len(t)
    return RecordedProfiles(table.path, t, np.arange(k + 1, dtype=np.int64) * n, xz[:, :n].ravel(), xz[:, n:].ravel(),
                            tuple(table.at(i) for i in range(k)))


def read_joints_csv(path: PathLike, cell: Cell, unit: Optional[str] = None) -> tuple[RecordedJoints, str, tuple[str, ...]]:
    """Joint feedback from CSV: a timestamp column and the axes of whole groups named as the cell names them
    ('R2.S', ..., 'S1.rotate'), optionally with their unit as a suffix ('R2.S_deg', '_rad', '_pulses');
    `unit` is the unit of columns without one (default deg) and must agree with the suffixes. Returns the
    joints in rad, the unit read and the columns ignored (not an axis of the cell)."""
    table = read_table(path)
    time = _time_column(table)
    axes = {name: (g.name, k) for g in cell.groups for k, name in enumerate(axis_columns(cell, g.name))}
    found: dict[str, dict[int, int]] = {}
    suffixes, ignored = set(), []
    for c, name in enumerate(table.header):
        base, suffix = split_unit(name, JOINT_UNITS)
        if name == time:
            continue
        if base not in axes:
            ignored.append(name)
            continue
        group, k = axes[base]
        if k in found.setdefault(group, {}):
            raise InvalidInput(f"{table.at_header}: axis {base} has two columns")
        found[group][k] = c
        suffixes.add(suffix)
    if not found:
        raise InvalidInput(f"{table.at_header}: no column names an axis of cell {cell.name!r} (e.g. "
                           f"{', '.join(axis_columns(cell, cell.groups[-1].name))}, optionally with _deg, _rad or _pulses)")
    if len(suffixes) > 1:
        raise InvalidInput(f"{table.at_header}: the axis columns mix units "
                           f"({', '.join(sorted(s or 'none given' for s in suffixes))}): write them all in one")
    named = suffixes.pop()
    if named is not None and unit is not None and named != unit:
        raise InvalidInput(f"{table.at_header}: the columns say {named} (suffix _{named}) but the units given are {unit}")
    unit = named or unit or "deg"
    q = {}
    for group, cols in found.items():
        names = axis_columns(cell, group)
        missing = [names[k] for k in range(len(names)) if k not in cols]
        if missing:
            raise InvalidInput(f"{table.at_header}: group {group} lacks column(s) {', '.join(missing)} "
                               f"(a group's axes come together: {', '.join(names)})")
        q[group] = _joint_radians(table, cell, group, [cols[k] for k in range(len(names))], unit)
    return RecordedJoints(table.path, table.column(time), q), unit, tuple(ignored)


def _joint_radians(table: Table, cell: Cell, group: str, cols: list[int], unit: str) -> np.ndarray:
    """The group's columns of `table` in `unit` -> rad, refusing fractional pulses and values outside the
    axes' limits (by LIMIT_MARGIN_DEG) with the line and column."""
    values = table.values[:, cols]
    columns = [table.header[c] if table.header else f"{c + 1}" for c in cols]
    if unit == "pulses":
        fractional = np.abs(values - np.rint(values)) > 1e-6
        if fractional.any():
            row, k = np.argwhere(fractional)[0]
            raise InvalidInput(f"{table.at(row)}: column {columns[k]}: {values[row, k]:.10g} pulses is not a whole number "
                               "(are the values in pulses?)")
    q = to_radians(cell, group, values, unit)
    joints = [cell.joints[i] for i in cell.group(group).indices]
    margin = np.radians(LIMIT_MARGIN_DEG)
    lower, upper = (np.array([getattr(j, side) for j in joints]) for side in ("lower", "upper"))
    outside = (q < lower - margin) | (q > upper + margin)
    if outside.any():
        row, k = np.argwhere(outside)[0]
        j = joints[k]
        value = f"{values[row, k]:.10g} {unit}" + ("" if unit == "deg" else f" = {np.degrees(q[row, k]):.1f} deg")
        raise InvalidInput(f"{table.at(row)}: column {columns[k]}: {value} is outside the axis's limits "
                           f"[{np.degrees(j.lower):.0f}, {np.degrees(j.upper):.0f}] deg (are the values in {unit}? "
                           "--units deg, rad or pulses)")
    return q


def read_profile_arrays(path: PathLike) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Profiles as arrays, mm, one [X, Z] per sample: a .npy of shape (k, 2, n), or a .npz holding one such
    array or one (2, n_i) entry per profile ordered by the number its name ends in (what
    `numpy.savez(path, *profiles)` writes: arr_0, arr_1, ...). Loaded with allow_pickle=False. Returns
    (X, Z, where) per profile."""
    path = Path(path)
    refuse_pickle(path)
    if path.suffix.lower() not in PROFILE_ARRAY_SUFFIXES:
        raise InvalidInput(f"{path}: profiles of the published layout are .npy or .npz arrays (one [X, Z] per sample, mm)")
    try:
        if path.suffix.lower() == ".npy":
            entries = {"": np.load(path, allow_pickle=False)}
        else:
            with np.load(path, allow_pickle=False) as data:
                entries = {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError) as exc:
        raise InvalidInput(f"{path}: not a readable array file ({_pickle_hint(exc)})") from None
    if not entries:
        raise InvalidInput(f"{path}: holds no array")
    if len(entries) == 1 and next(iter(entries.values())).ndim == 3:
        name, stack = next(iter(entries.items()))
        label = f"{path}" + (f": entry {name!r}" if name else "")
        if stack.shape[1] != 2:
            raise InvalidInput(f"{label}: shape {stack.shape}; stacked profiles are (k, 2, n): [X, Z] per sample")
        profiles = [(stack[i, 0], stack[i, 1], f"{label}: profile {i}") for i in range(len(stack))]
    else:
        order = []
        for name in entries:
            number = re.search(r"(\d+)$", name)
            if number is None:
                raise InvalidInput(f"{path}: entry {name!r}: per-profile entries are named with their number at the end "
                                   "(arr_0, arr_1, ... as numpy.savez(path, *profiles) writes them)")
            order.append((int(number[1]), name))
        profiles = []
        for _, name in sorted(order):
            value = entries[name]
            if value.ndim != 2 or value.shape[0] != 2:
                raise InvalidInput(f"{path}: entry {name!r}: shape {value.shape}; a profile is (2, n): [X, Z]")
            profiles.append((value[0], value[1], f"{path}: entry {name!r}"))
    for x, z, where in profiles:
        if x.dtype.kind not in "fiu":
            raise InvalidInput(f"{where}: dtype {x.dtype}, expected numbers")
        if np.isinf(x).any() or np.isinf(z).any():
            raise InvalidInput(f"{where}: an infinite X or Z (NaN is a sample without a return; inf is not a reading)")
    return [(np.asarray(x, dtype=float), np.asarray(z, dtype=float), where) for x, z, where in profiles]


def _pickle_hint(exc: Exception) -> str:
    text = str(exc)
    if "allow_pickle" in text:
        return "it holds Python objects, which waamopt does not unpickle: save plain float arrays"
    return text


# ----------------------------------------------------------------------------------------------------------
# the two forms


def import_csv(profiles: PathLike, joints: Union[PathLike, Sequence[PathLike]], cell: Cell, layer: int,
               latency: float = 0.0, units: Optional[str] = None) -> ImportedScan:
    """A scan from a profiles CSV and one or more joint-feedback CSVs (each with whole groups; a group in one
    file only), `latency` (s) by which the profile stamps lag the capture, `units` of the joint columns
    without a unit suffix (deg when None). See the module docstring for the rules."""
    _check_layer_and_latency(layer, latency)
    _scan_groups(cell)  # (a cell without a scanner: refused before reading anything)
    joint_files = [joints] if isinstance(joints, (str, Path)) else list(joints)
    if not joint_files:
        raise InvalidInput("no joint-feedback file given")
    recorded = read_profiles_csv(profiles)
    tables, unit_of, notes = [], {}, []
    for path in joint_files:
        joints_read, unit, ignored = read_joints_csv(path, cell, units)
        for group in joints_read.q:
            if group in unit_of:
                raise InvalidInput(f"{path}: group {group} is in {unit_of[group][1]} too: give each group once")
            unit_of[group] = (unit, joints_read.path)
        if ignored:
            notes.append(f"{joints_read.path}: column(s) not an axis of the cell, ignored: {', '.join(ignored)}")
        tables.append(joints_read)
    unit = ",".join(sorted({u for u, _ in unit_of.values()}))
    return _assemble(cell, layer, latency, recorded, tables, notes, unit, published=False)


def import_published(folder: PathLike, cell: Cell, layer: int, latency: float = 0.0,
                     profiles: Optional[PathLike] = None, units: str = "rad") -> ImportedScan:
    """A scan from the folder the published cell saves: scan_js_exe.csv (one row per sample: the axes of
    the groups that move the scanner and the part in the cell's order, R2 then S1; `units`, rad as the cell
    saves them), scan_robot_stamps.csv (one stamp per row, s) and the profiles, `profiles` or else the one
    .npy / .npz file in the folder (see `read_profile_arrays`; mm). A pickle is refused, never loaded."""
    _check_layer_and_latency(layer, latency)
    folder = Path(folder)
    if not folder.is_dir():
        raise InvalidInput(f"{folder}: not a folder (the published layout is a folder holding {PUBLISHED_JOINTS}, "
                           f"{PUBLISHED_STAMPS} and the profiles)")
    if profiles is None:
        profiles = _profile_file(folder)
    groups = _scan_groups(cell)
    names = [name for g in groups for name in axis_columns(cell, g)]
    js = read_table(folder / PUBLISHED_JOINTS, header="optional", width=len(names))
    stamps = read_table(folder / PUBLISHED_STAMPS, header="optional", width=1)
    if js.values.shape[1] != len(names):
        raise InvalidInput(f"{js.at_header}: {js.values.shape[1]} columns, expected {len(names)} ({', '.join(names)})")
    if stamps.values.shape[1] != 1:
        raise InvalidInput(f"{stamps.at_header}: {stamps.values.shape[1]} columns, expected one (the stamp, s)")
    arrays = read_profile_arrays(profiles)
    counts = {js.path: len(js.values), stamps.path: len(stamps.values), Path(profiles): len(arrays)}
    if len(set(counts.values())) != 1:
        raise InvalidInput("the published files disagree on the number of samples: "
                           + ", ".join(f"{path}: {n}" for path, n in counts.items()))
    t = stamps.values[:, 0]
    q, start = {}, 0
    for g in groups:
        dof = cell.group(g).dof
        q[g] = _joint_radians(js, cell, g, list(range(start, start + dof)), units)
        start += dof
    sizes = [len(x) for x, _, _ in arrays]
    for x, z, where in arrays:
        if len(z) != len(x):
            raise InvalidInput(f"{where}: X has {len(x)} samples and Z {len(z)}")
    recorded = RecordedProfiles(Path(profiles), t, np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                                np.concatenate([x for x, _, _ in arrays]) * MM if arrays else np.zeros(0),
                                np.concatenate([z for _, z, _ in arrays]) * MM if arrays else np.zeros(0),
                                tuple(f"{where} (stamp at {stamps.at(i)})" for i, (_, _, where) in enumerate(arrays)))
    return _assemble(cell, layer, latency, recorded, [RecordedJoints(js.path, t, q)], [], units, published=True)


def _profile_file(folder: Path) -> Path:
    arrays = sorted(p for p in folder.iterdir() if p.suffix.lower() in PROFILE_ARRAY_SUFFIXES)
    if len(arrays) == 1:
        return arrays[0]
    pickles = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in PICKLE_SUFFIXES)
    if not arrays and pickles:
        raise InvalidInput(f"{folder}: the profiles are only a Python pickle ({', '.join(pickles)}); waamopt never "
                           "loads pickles (unpickling runs whatever code the file holds): convert them once, where "
                           "you trust the file, to plain arrays, e.g. numpy.savez('profiles.npz', *[numpy.asarray(p, "
                           "float) for p in profiles]) (docs/scan_format.md)")
    raise InvalidInput(f"{folder}: {'no' if not arrays else 'more than one'} .npy / .npz profile file "
                       f"({', '.join(p.name for p in arrays) or 'none'}): name the one with --profiles")


def _scan_groups(cell: Cell) -> list[str]:
    if cell.role_group("scan") is None:
        raise NoScanner(cell.source, "`waamopt scan import`")
    return needed_groups(cell, SCAN_FRAMES)


# ----------------------------------------------------------------------------------------------------------
# the rules, shared by both forms


def _check_layer_and_latency(layer: int, latency: float) -> None:
    if not isinstance(layer, (int, np.integer)) or layer < 0:
        raise InvalidInput(f"layer {layer!r}: the index of the layer scanned, a whole number >= 0")
    if not np.isfinite(latency):
        raise InvalidInput(f"latency {latency!r}: must be a finite number of seconds")


def _assemble(cell: Cell, layer: int, latency: float, recorded: RecordedProfiles, joint_files: list[RecordedJoints],
              notes: list[str], unit: str, published: bool) -> ImportedScan:
    present = {g for f in joint_files for g in f.q}
    for group in _scan_groups(cell):
        if group not in present:
            raise InvalidInput(f"{', '.join(str(f.path) for f in joint_files)}: no joint feedback of group {group} "
                               f"({', '.join(axis_columns(cell, group))}), which registration needs")
    if len(recorded.t) == 0:
        raise InvalidInput(f"{recorded.path}: no profile")
    profiles = _in_time_order(recorded, notes, published)
    for f in joint_files:
        late = int(np.sum(np.diff(f.t) < 0))
        merged = len(f.t) - len(np.unique(f.t))
        if late:
            notes.append(f"{f.path}: {late} joint sample(s) out of time order: sorted")
        if merged:
            notes.append(f"{f.path}: {merged} joint sample(s) with the stamp of another: merged into their mean")
    logs = tuple(JointLog(g, f.t, q).cleaned() for f in joint_files for g, q in f.q.items())
    profiles = _interpolable(profiles, joint_files, latency, notes)
    sensor = LaserSensor()
    if not sensor.in_window(profiles.x, profiles.z).any():
        finite = np.isfinite(profiles.x) & np.isfinite(profiles.z)
        raise InvalidInput(f"{profiles.path}: " + ("every sample is NaN (no return)" if not finite.any() else
                           f"no sample lies inside the sensor's window ({sensor.standoff_min / MM:g}-"
                           f"{sensor.standoff_max / MM:g} mm standoff, inside the laser fan): are X and Z in mm "
                           "(or, in a CSV, in the unit its columns say)?"))
    files = tuple(dict.fromkeys([recorded.path] + [f.path for f in joint_files]))
    metadata = {"source": "waamopt scan import", "layout": "published" if published else "csv",
                "files": [str(p) for p in files], "joint_units": unit, "notes": list(notes)}
    scan = Scan(int(layer), profiles.t, profiles.offsets, profiles.x, profiles.z, logs, cell=cell.name,
                latency=float(latency), metadata=metadata)
    return ImportedScan(scan, tuple(notes), files, unit)


def _in_time_order(recorded: RecordedProfiles, notes: list[str], published: bool) -> RecordedProfiles:
    """Profiles sorted by stamp (stable), exact repeats dropped, different profiles with one stamp refused;
    `published`: also a profile identical to the one before it (a stale line read again)."""
    t = recorded.t
    late = int(np.sum(np.diff(t) < 0))
    if late:
        notes.append(f"{recorded.path}: {late} profile(s) out of time order: sorted")
    keep, repeats, stale = [], 0, 0
    for i in np.argsort(t, kind="stable"):
        if keep and t[i] == t[keep[-1]]:
            if not recorded.same(i, keep[-1]):
                raise InvalidInput(f"{recorded.where[i]}: a profile stamped {t[i]:.6f} s that differs from the one at "
                                   f"{recorded.where[keep[-1]]} with the same stamp (a profile is the consecutive rows "
                                   "of one timestamp; a repeat must be exact to be dropped)")
            repeats += 1
        elif published and keep and recorded.same(i, keep[-1]):
            stale += 1
        else:
            keep.append(i)
    if repeats:
        notes.append(f"{recorded.path}: {repeats} profile(s) repeated with the same stamp: dropped")
    if stale:
        notes.append(f"{recorded.path}: {stale} profile(s) the same as the one before (no new line from the scanner "
                     "at that feedback sample): dropped, each profile kept at the stamp it was first read")
    return recorded.select(np.array(keep, dtype=np.int64))


def _interpolable(profiles: RecordedProfiles, joint_files: list[RecordedJoints], latency: float,
                  notes: list[str]) -> RecordedProfiles:
    """The profiles whose capture time (stamp - latency) registration can interpolate every joint log at:
    those up to MAX_GAP_S outside a log are dropped (noted), further outside or in a gap longer than
    MAX_GAP_S is refused with the file and the time."""
    captured = profiles.t - latency
    keep = np.ones(len(captured), dtype=bool)
    lag = f"latency {latency / MM:g} ms"
    stamps = [np.unique(f.t) for f in joint_files]  # (cleaned: sorted, duplicates merged)
    for f, t in zip(joint_files, stamps):
        if len(t) < 2:
            raise InvalidInput(f"{f.path}: {len(t)} joint sample(s) with distinct stamps; registration needs at least 2")
        far = (captured < t[0] - MAX_GAP_S) | (captured > t[-1] + MAX_GAP_S)
        if far.any():
            i = int(np.argmax(far))
            raise InvalidInput(f"{f.path}: the joint feedback covers {t[0]:.3f}..{t[-1]:.3f} s, but the profile at "
                               f"{profiles.where[i]} was captured at {captured[i]:.3f} s (stamp {profiles.t[i]:.3f} s, "
                               f"{lag}), more than {MAX_GAP_S / MM:g} ms outside it: are the files of one scan, on "
                               "one clock, and the latency right?")
        keep &= (captured >= t[0] - TOLERANCE_S) & (captured <= t[-1] + TOLERANCE_S)
    if not keep.all():
        notes.append(f"{profiles.path}: {int((~keep).sum())} profile(s) captured up to {MAX_GAP_S / MM:g} ms before "
                     f"the joint feedback begins or after it ends ({lag}): dropped")
    if not keep.any():
        raise InvalidInput(f"{profiles.path}: no profile was captured while the joints were recorded ({lag})")
    for f, t in zip(joint_files, stamps):
        k = np.clip(np.searchsorted(t, captured), 1, len(t) - 1)
        gap = (t[k] - t[k - 1] > MAX_GAP_S) & keep
        if gap.any():
            i = int(np.argmax(gap))
            a, b = t[k[i] - 1], t[k[i]]
            raise InvalidInput(f"{f.path}: no joint feedback from {a:.3f} to {b:.3f} s ({(b - a) / MM:.0f} ms), where "
                               f"the profile at {profiles.where[i]} was captured ({captured[i]:.3f} s, {lag}); the "
                               f"joints are interpolated across at most {MAX_GAP_S / MM:g} ms")
    return profiles.select(np.flatnonzero(keep))
