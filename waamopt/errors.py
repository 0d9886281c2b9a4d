"""One exception tree for waamopt: every message says what went wrong and where."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator


class WaamError(Exception):
    """Base class of every error waamopt raises on purpose."""


class InvalidInput(WaamError, ValueError):
    """A file, argument or value is malformed or out of range."""


class SpecFileError(InvalidInput):
    """A YAML file (cell, part, problem, material) is malformed; the message names the file and the key."""

    def __init__(self, path: object, key: str, problem: str):
        self.path = str(path)
        self.key = key
        self.problem = problem
        super().__init__(f"{self.path}: {key}: {problem}")


class CellFileError(SpecFileError):
    """A cell file is malformed."""


class MaterialFileError(SpecFileError):
    """A material file is malformed."""


class NoScanner(InvalidInput):
    """Something needs a scanning robot and the cell has none (a weld-only cell): plans for it are open loop.
    The message names the cell file and what needed the scanner."""

    def __init__(self, cell_file: object, needed_by: str):
        self.cell_file = str(cell_file)
        self.needed_by = needed_by
        super().__init__(f"{self.cell_file}: the cell has no group with role 'scan' (a weld-only cell, no scanning "
                         f"robot): {needed_by} needs one; a weld-only cell plans open-loop jobs (`waamopt plan`)")


class Unreachable(WaamError):
    """A pose cannot be reached within the joint limits."""


class CollisionFound(WaamError):
    """A configuration or trajectory collides; carries the collision report."""

    def __init__(self, message: str, report: object = None):
        super().__init__(message)
        self.report = report


class InfeasibleSpeed(WaamError):
    """The speed update has no solution within its caps; carries the solver status and the segment."""

    def __init__(self, message: str, status: str = "", segment: int | None = None):
        super().__init__(message)
        self.status = status
        self.segment = segment


class ExportError(WaamError):
    """A motion cannot be written as a controller job safely; the message names the job and the line."""


class JobsNotClean(ExportError):
    """Written jobs whose replay is not clean; `problems`: every finding, `FILE:LINE: message`."""

    def __init__(self, message: str, problems=()):
        super().__init__(message)
        self.problems = tuple(problems)


class ScanError(InvalidInput):
    """A scan is empty, malformed or does not fit its layer; the message names the file or the profile."""


class ScanRefused(WaamError):
    """A scan that was processed but cannot be trusted as the measurement of its pass (it reads the plate or
    a top below the layer beneath, is implausibly flat for a fresh bead, covers too little of the pass, or
    lies where another pass's top would); the message names the pass and the figure. Not bad input: a check
    of the loop failed (exit 1)."""


class SpeedsOnCap(WaamError):
    """A control law's speeds sat on a cap over most of a pass for several layers: the plant deposits more or
    less than the law can make up within its caps; the message names the pass, the layers and the cap."""


# ----- Ctrl-C and SIGTERM ------------------------------------------------------------------------------
# The CLI handles SIGINT (Ctrl-C) and SIGTERM (what `kill`, CI and systemd send) alike with `on_interrupt`:
# KeyboardInterrupt, so that every folder being written is removed on the way out. CasADi catches SIGINT inside
# an IPOPT solve and returns a failed solve instead of raising, so the planner would go on: the handler
# remembers the signal, and a solver call that comes back failed after it raises KeyboardInterrupt
# (`raise_if_interrupted`). Inside `interrupts_held()` (a few renames that must not be cut in two) the
# signal is remembered and raised when the block ends.

_INTERRUPTED = 0  # the signal number of the first SIGINT / SIGTERM since the handler was installed
_HOLDING = 0  # depth of interrupts_held blocks
_HELD = False  # a signal arrived inside one


def on_interrupt(signum: int = 2, frame=None) -> None:
    """SIGINT / SIGTERM handler: remember the signal and raise KeyboardInterrupt as Python's default SIGINT
    handler does (inside `interrupts_held`: when the block ends)."""
    global _INTERRUPTED, _HELD
    _INTERRUPTED = _INTERRUPTED or int(signum)
    if _HOLDING:
        _HELD = True
        return
    raise KeyboardInterrupt


def interrupted() -> bool:
    """A SIGINT or SIGTERM arrived since the handler was installed."""
    return bool(_INTERRUPTED)


def interrupt_signal() -> int:
    """The number of the signal that interrupted (0: none)."""
    return _INTERRUPTED


@contextmanager
def interrupts_held() -> Iterator[None]:
    """Hold a SIGINT / SIGTERM (its KeyboardInterrupt) until the block is done: for steps that must finish
    together once started (the renames that put a folder in place)."""
    global _HOLDING, _HELD
    _HOLDING += 1
    try:
        yield
    finally:
        _HOLDING -= 1
    if not _HOLDING and _HELD:
        _HELD = False
        raise KeyboardInterrupt


def raise_if_interrupted() -> None:
    """KeyboardInterrupt if a SIGINT or SIGTERM arrived (one a library swallowed)."""
    if _INTERRUPTED:
        raise KeyboardInterrupt
