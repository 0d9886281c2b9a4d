"""A waamopt scan -> the CSV files `waamopt scan import` reads back (`waamopt scan export`; layouts in
docs/scan_format.md, "Importing a recorded scan"): the profiles, one row per sample (or one per profile when
every profile has the same number of samples), and the joint feedback, one file when every group's log has
the same stamps, else one per group. Written as recorded (nothing sorted or merged), numbers at full
precision, into a folder that appears whole or not at all."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Union

import numpy as np

from ..cell.model import Cell
from ..errors import InvalidInput
from ..files import atomic_directory
from ..units import MM
from .scan import Scan
from .tables import JOINT_UNITS, TIME_COLUMNS, axis_columns, from_radians

PROFILES_CSV = "profiles.csv"
JOINTS_CSV = "joints.csv"  # (joints_<G>.csv per group when the groups' stamps differ)
LAYOUTS = ("samples", "profiles")


def export_scan(scan: Scan, cell: Cell, out: Union[str, Path], layout: str = "samples", units: str = "deg",
                force: bool = False) -> tuple[Path, ...]:
    """Write `scan` into the folder `out` as PROFILES_CSV (mm; `layout` "samples": t_s,x_mm,z_mm, a profile
    without samples has no row; "profiles": t_s,x0_mm..,z0_mm..) and the joint CSVs (t_s and the cell's
    axes with `units` as their suffix: deg, rad or pulses, rounded to whole pulses). An existing non-empty
    folder is replaced only with `force`. Returns the files written."""
    if layout not in LAYOUTS:
        raise InvalidInput(f"layout {layout!r}: one of {', '.join(LAYOUTS)}")
    if units not in JOINT_UNITS:
        raise InvalidInput(f"units {units!r}: one of {', '.join(JOINT_UNITS)}")
    if scan.cell and scan.cell != cell.name:
        raise InvalidInput(f"the scan was recorded on cell {scan.cell!r}, not {cell.name!r} (pass its cell)")
    for log in scan.joint_logs:
        if log.dof != cell.group(log.group).dof:
            raise InvalidInput(f"joint log of {log.group}: {log.dof} axes, the cell's group has {cell.group(log.group).dof}")
    header, rows = _profile_rows(scan, layout)
    tables = {PROFILES_CSV: (header, rows)}
    logs = scan.joint_logs
    if logs and all(np.array_equal(log.t, logs[0].t) for log in logs):
        tables[JOINTS_CSV] = _joint_rows(cell, logs, units)
    else:
        tables.update({f"joints_{log.group}.csv": _joint_rows(cell, (log,), units) for log in logs})
    with atomic_directory(out, force=force) as tmp:
        for name, (header, rows) in tables.items():
            with open(tmp / name, "w", newline="", encoding="utf-8") as handle:
                writer = csv.writer(handle, lineterminator="\n")
                writer.writerow(header)
                writer.writerows(rows)
    return tuple(Path(out) / name for name in tables)


def _profile_rows(scan: Scan, layout: str) -> tuple[list[str], list]:
    x_mm, z_mm = scan.x / MM, scan.z / MM
    if layout == "samples":
        t = scan.t[scan.profile_index]
        return [TIME_COLUMNS[0], "x_mm", "z_mm"], np.column_stack([t, x_mm, z_mm]).tolist()
    widths = np.unique(np.diff(scan.offsets))
    if len(widths) > 1:
        raise InvalidInput(f"scan of layer {scan.layer}: its profiles have {widths.min()} to {widths.max()} samples; the "
                           "per-profile layout needs one number of samples for all (use the per-sample layout)")
    n = int(widths[0]) if len(widths) else 0
    header = [TIME_COLUMNS[0]] + [f"x{i}_mm" for i in range(n)] + [f"z{i}_mm" for i in range(n)]
    values = np.column_stack([scan.t, x_mm.reshape(-1, n), z_mm.reshape(-1, n)]) if n else scan.t[:, None]
    return header, values.tolist()


def _joint_rows(cell: Cell, logs, units: str) -> tuple[list[str], list]:
    header = [TIME_COLUMNS[0]] + [f"{name}_{units}" for log in logs for name in axis_columns(cell, log.group)]
    values = [from_radians(cell, log.group, log.q, units) for log in logs]
    rows = [[t, *row] for t, row in zip(logs[0].t.tolist(), np.hstack(values).tolist())]
    return header, rows
