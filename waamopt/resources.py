"""Where the bundled data (cell/, parts/, problems/) lives: the source tree, or inside the installed wheel;
and the one resolver of a file argument that may be a bundled name (`resolve_file`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

from .errors import SpecFileError

_PACKAGE = Path(__file__).resolve().parent

# what may be named by a bundled name, and the folder its files are in
BUNDLED = {"cell": ("cell",), "problem": ("problems",), "part": ("parts",), "scenario": ("problems", "scenarios")}


def data_path(*parts: str) -> Path:
    """Path of a bundled data file, e.g. data_path('cell', 'rpi_testbed.yaml')."""
    for root in (_PACKAGE / "_data", _PACKAGE.parent):  # installed wheel, then source checkout
        candidate = root.joinpath(*parts)
        if candidate.exists():
            return candidate
    return _PACKAGE.parent.joinpath(*parts)  # reported as missing by the caller


def bundled_names(kind: str) -> list[str]:
    """The names of the bundled files of a kind ('cell', 'problem', 'part', 'scenario'), sorted."""
    return sorted(path.stem for path in data_path(*BUNDLED[kind]).glob("*.yaml"))


def resolve_file(name: Union[str, Path], kind: str, base: Optional[Path] = None,
                 where: Optional[tuple[object, str]] = None, error: type[SpecFileError] = SpecFileError) -> Path:
    """The file a file argument or key stands for: the path as given (relative to `base` if given, else to the
    working folder), else the bundled file of that `kind` by name (`rpi_testbed` or `rpi_testbed.yaml`).

    Otherwise `error` naming the file and key of `where` (a problem file's `part` key, say; by default the
    name itself) and listing the bundled names."""
    given = Path(name) if base is None else Path(base) / name
    folder = data_path(*BUNDLED[kind])
    for candidate in (given, folder / str(name), folder / f"{name}.yaml"):
        if candidate.is_file():
            return candidate
    if given.exists():  # a folder: the reader says it cannot read it
        return given
    file, key = where or (name, "<file>")
    what = "" if where is None else f" {str(name)!r}" + ("" if base is None or Path(name).is_absolute() else
                                                       f" in {base}")
    raise error(file, key, f"cannot read: no such file{what}, and no bundled {kind} of that name "
                           f"(bundled {kind}s: {', '.join(bundled_names(kind))})")
