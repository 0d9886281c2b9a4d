"""Where the bundled data (cell/, parts/, problems/) lives: the source tree, or inside the installed wheel."""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def data_path(*parts: str) -> Path:
    """Path of a bundled data file, e.g. data_path('cell', 'rpi_testbed.yaml')."""
    for root in (_PACKAGE / "_data", _PACKAGE.parent):  # installed wheel, then source checkout
        candidate = root.joinpath(*parts)
        if candidate.exists():
            return candidate
    return _PACKAGE.parent.joinpath(*parts)  # reported as missing by the caller
