"""The CSV layouts of recorded scans (`waamopt scan import` reads them, `waamopt scan export` writes them;
docs/scan_format.md, "Importing a recorded scan"): column names and their units, joint values in deg, rad or
pulses, and a CSV reader whose every complaint names the file and the line. Nothing here knows what a scan is.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence, Union

import numpy as np

from ..cell.model import Cell
from ..errors import InvalidInput
from ..cell.pulses import from_pulses, to_pulses
from ..units import MM

PathLike = Union[str, Path]

TIME_COLUMNS = ("t_s", "time_s", "timestamp_s")  # the timestamp column, seconds (the first of these is written)
LENGTH_UNITS = {"mm": MM, "m": 1.0}  # a sample column's suffix -> metres per unit
JOINT_UNITS = ("deg", "rad", "pulses")
PICKLE_SUFFIXES = (".pkl", ".pickle")


def refuse_pickle(path: PathLike) -> None:
    """InvalidInput for a Python pickle: unpickling a file runs whatever code it holds."""
    if Path(path).suffix.lower() in PICKLE_SUFFIXES:
        raise InvalidInput(f"{path}: a Python pickle; waamopt never loads pickles (unpickling runs whatever code the "
                           "file holds): save the profiles as plain arrays (.npy / .npz, numpy.save) or as CSV "
                           "(docs/scan_format.md, \"Importing a recorded scan\")")


def axis_columns(cell: Cell, group: str) -> list[str]:
    """The column names of a group's axes, as the cell names them: 'R2.S', ..., 'S1.rotate'."""
    return [f"{group}.{cell.joints[i].name}" for i in cell.group(group).indices]


def split_unit(column: str, units: Sequence[str]) -> tuple[str, Optional[str]]:
    """'R2.S_deg' -> ('R2.S', 'deg'); a name without one of `units` as its suffix -> (name, None)."""
    base, _, suffix = column.rpartition("_")
    return (base, suffix) if base and suffix in units else (column, None)


def to_radians(cell: Cell, group: str, values: np.ndarray, unit: str) -> np.ndarray:
    """A group's joint values (m, dof) in `unit` (deg, rad or pulses, the cell's pulses per degree) -> rad."""
    if unit == "pulses":
        return from_pulses(cell, group, values)
    return np.radians(values) if unit == "deg" else np.asarray(values, dtype=float)


def from_radians(cell: Cell, group: str, q: np.ndarray, unit: str) -> np.ndarray:
    """A group's joint values (m, dof) rad -> `unit` (pulses rounded to whole pulses, as a controller counts)."""
    if unit == "pulses":
        return to_pulses(cell, group, q)
    return np.degrees(q) if unit == "deg" else np.asarray(q, dtype=float)


@dataclass(frozen=True, eq=False)
class Table:
    """A CSV file of numbers: `header` the column names (empty for a file without a header row) on line
    `header_line`, `values` (n, columns) float, `lines` (n,) the file line of each row."""

    path: Path
    header: tuple[str, ...]
    values: np.ndarray
    lines: np.ndarray
    header_line: int = 0

    @property
    def at_header(self) -> str:
        """'FILE:LINE' of the header."""
        return f"{self.path}:{self.header_line}"

    def at(self, row: int) -> str:
        """'FILE:LINE' of a row."""
        return f"{self.path}:{self.lines[row]}"

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.header.index(name)]


def read_table(path: PathLike, header: Union[bool, str] = True, width: Optional[int] = None,
               nan_ok: Callable[[str], bool] = lambda column: False, hint: str = "") -> Table:
    """Read a CSV file of numbers (comma-separated, UTF-8). `header`: True, the first row names the columns;
    False, there is none; "optional", a first row that is not all numbers is a header. `width`: the number of
    columns a file without a header must have (its columns are named '1', '2', ...). Every cell must be a
    finite number, except that 'nan' is allowed in the columns for whose name `nan_ok` is true (a sample
    without a return); blank lines are skipped. InvalidInput names the file and the line (and the column)
    of any empty, non-numeric or non-finite cell, a row of the wrong length, an empty file, a pickle or a
    file that is not text; `hint` is said of an empty cell."""
    path = Path(path)
    refuse_pickle(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            rows, lines = [], []
            for row in reader:
                if any(cell.strip() for cell in row):
                    rows.append([cell.strip() for cell in row])
                    lines.append(reader.line_num)
    except FileNotFoundError:
        raise InvalidInput(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InvalidInput(f"{path}: a folder, not a CSV file") from None
    except UnicodeDecodeError:
        raise InvalidInput(f"{path}: not a text (UTF-8) CSV file") from None
    except csv.Error as exc:
        raise InvalidInput(f"{path}:{reader.line_num}: not valid CSV ({exc})") from None
    except OSError as exc:
        raise InvalidInput(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not rows:
        raise InvalidInput(f"{path}: empty (no rows)")
    if header == "optional":
        header = not all(_is_number(cell) for cell in rows[0])
    names: tuple[str, ...] = ()
    header_line = 0
    if header:
        names, header_line = tuple(rows.pop(0)), lines.pop(0)
        if not all(names):
            raise InvalidInput(f"{path}:{header_line}: the header has an empty column name: {','.join(names)}")
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            raise InvalidInput(f"{path}:{header_line}: column(s) {', '.join(twice)} appear twice in the header")
        width = len(names)
        if not rows:
            raise InvalidInput(f"{path}: a header and no data rows")
    width = len(rows[0]) if width is None else width
    labels = names or tuple(f"{i + 1}" for i in range(width))
    for row, line in zip(rows, lines):
        if len(row) != width:
            raise InvalidInput(f"{path}:{line}: {len(row)} fields, expected {width}"
                               + (f" ({', '.join(names)})" if names and width <= 16 else ""))
    allowed = np.array([bool(nan_ok(name)) for name in labels])
    try:
        values = np.array(rows, dtype=float)
    except ValueError:
        values = None
    if values is None or not np.all(np.isfinite(values) | (np.isnan(values) & allowed)):
        _locate_bad_cell(path, rows, lines, labels, allowed, hint)
    return Table(path, names, values.reshape(len(rows), width), np.array(lines), header_line)


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _locate_bad_cell(path: Path, rows, lines, labels, nan_ok, hint: str) -> None:
    """Raise InvalidInput naming the first cell of `rows` that is not an acceptable number."""
    for row, line in zip(rows, lines):
        for cell, label, allowed in zip(row, labels, nan_ok):
            where = f"{path}:{line}: column {label}"
            if not cell:
                raise InvalidInput(f"{where}: empty" + (f" ({hint})" if hint else ""))
            try:
                value = float(cell)  # (what numpy's conversion accepts)
            except ValueError:
                raise InvalidInput(f"{where}: {cell!r} is not a number") from None
            if np.isnan(value) and not allowed:
                raise InvalidInput(f"{where}: NaN (a timestamp or joint value must be a finite number)")
            if np.isinf(value):
                raise InvalidInput(f"{where}: {cell} (not a finite number)")
    raise AssertionError("read_table: no bad cell found")  # (cannot happen: numpy refused one)
