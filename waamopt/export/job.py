"""An INFORM job (.JBI) as an immutable typed value, and its text (CRLF, ASCII).

Layout and rules: shared/reference/inform.md. Positions are pulse counts; the position block lists all C
(robot) lines, then BC (base axis), then EC (station), each kind numbered from 0 in order of use, with
`///TOOL n` repeated whenever the tool of the next robot position changes. Every motion instruction uses
new position indices for each of its units.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Optional, Union

from ..errors import ExportError

NAME_RULE = re.compile(r"[A-Z][A-Z0-9_]{0,31}\Z")
UNIT_RULE = re.compile(r"(RB|BS|ST)([1-9][0-9]*)\Z")
GROUP_PREFIX = {"R": "RB", "B": "BS", "S": "ST"}  # cell group name R1 / B1 / S1 -> controller unit RB1 / BS1 / ST1
POSITION_KIND = {"RB": "C", "BS": "BC", "ST": "EC"}  # unit type -> position variable kind
POSITION_KINDS = ("C", "BC", "EC")  # their order in the position block (then P, BP, EX: not written)
ARC_CONTINUES = "'ARC CONTINUES"  # last instruction of a sub-job that leaves the arc burning
ARC_CONTINUED = "'ARC CONTINUED"  # first instruction of a sub-job that starts with the arc burning
CRLF = "\r\n"


def controller_unit(group: str) -> str:
    """The controller's name of a cell group: R1 -> RB1, S1 -> ST1, B1 -> BS1; ExportError otherwise."""
    m = re.fullmatch(r"([RBS])([1-9][0-9]*)", group)
    if m is None:
        raise ExportError(f"unknown group {group!r}: cell groups are named R<n> (robot), S<n> (station) or B<n> "
                          "(base axis) to map to the controller's RB<n>, ST<n>, BS<n>")
    return GROUP_PREFIX[m.group(1)] + m.group(2)


def cell_group_name(unit: str) -> str:
    """The cell group of a controller unit: RB1 -> R1, ST1 -> S1, BS1 -> B1."""
    m = UNIT_RULE.match(unit)
    if m is None:
        raise ExportError(f"unknown controller unit {unit!r} (expected RB<n>, ST<n> or BS<n>)")
    return m.group(1)[0] + m.group(2)


def position_kind(unit: str) -> str:
    """C for robots, BC for base axes, EC for stations."""
    return POSITION_KIND[unit[:2]]


def position_name(kind: str, index: int) -> str:
    return f"{kind}{index:05d}"


@dataclass(frozen=True)
class Position:
    """One line of the position block: `name` (e.g. C00003), pulse counts, and the tool number in effect
    (robot positions; None for stations and base axes)."""

    name: str
    pulses: tuple[int, ...]
    tool: Optional[int] = None

    @property
    def kind(self) -> str:
        return self.name.rstrip("0123456789")

    def text(self) -> str:
        return f"{self.name}=" + ",".join(str(int(p)) for p in self.pulses)


@dataclass(frozen=True)
class Move:
    """One unit list's part of a motion line: `MOVL C00003 V=6.5 PL=1` or `MOVJ EC00003 VJ=2.40`.
    v: V= (one decimal, the controller's speed unit); vj: VJ= (percent, two decimals); pl: PL= (0-8)."""

    command: str
    targets: tuple[str, ...]
    v: Optional[float] = None
    vj: Optional[float] = None
    pl: Optional[int] = None

    def text(self) -> str:
        words = [self.command, *self.targets]
        if self.v is not None:
            words.append(f"V={self.v:.1f}")
        if self.vj is not None:
            words.append(f"VJ={self.vj:.2f}")
        if self.pl is not None:
            words.append(f"PL={self.pl}")
        return " ".join(words)


@dataclass(frozen=True)
class Motion:
    """A motion instruction: the GROUP1 part first, then the parts of the other groups after `+`."""

    moves: tuple[Move, ...]

    def text(self) -> str:
        return " +".join(m.text() for m in self.moves)

    @property
    def targets(self) -> tuple[str, ...]:
        return tuple(t for m in self.moves for t in m.targets)


Instruction = Union[Motion, str]  # a motion, or any other instruction line as written (ARCON ..., CALL JOB:...)


@dataclass(frozen=True)
class InformJob:
    """One job file. groups: the unit lists of ///GROUP1, ///GROUP2 ... (e.g. (("RB1",), ("ST1",)) or
    (("RB1", "ST1"), ("RB2",))); positions in file order; instructions between NOP and END; date
    "YYYY/MM/DD HH:MM"; comment: the ///COMM line (optional)."""

    name: str
    groups: tuple[tuple[str, ...], ...]
    positions: tuple[Position, ...]
    instructions: tuple[Instruction, ...]
    date: str
    comment: Optional[str] = None
    attr: str = "SC,RW"

    @property
    def npos(self) -> tuple[int, int, int, int, int, int]:
        """///NPOS counts: C, BC, EC, P, BP, EX."""
        kinds = [p.kind for p in self.positions]
        return (kinds.count("C"), kinds.count("BC"), kinds.count("EC"), 0, 0, 0)

    @property
    def motions(self) -> tuple[Motion, ...]:
        return tuple(i for i in self.instructions if isinstance(i, Motion))

    def _position_lines(self) -> list[str]:
        lines: list[str] = []
        tool = None
        for i, p in enumerate(self.positions):
            if i == 0 or (p.tool is not None and p.tool != tool):
                if p.tool is not None:
                    lines.append(f"///TOOL {p.tool}")
                    tool = p.tool
                if i == 0:
                    lines += ["///POSTYPE PULSE", "///PULSE"]
            lines.append(p.text())
        return lines

    def _header_lines(self) -> list[str]:
        lines = ["//INST", f"///DATE {self.date}"]
        if self.comment:
            lines.append(f"///COMM {self.comment}")
        lines.append(f"///ATTR {self.attr}")
        lines += [f"///GROUP{k + 1} " + ",".join(units) for k, units in enumerate(self.groups)]
        return lines

    def lines(self) -> list[str]:
        """The file's lines without line endings."""
        npos = ",".join(str(n) for n in self.npos)
        lines = ["/JOB", f"//NAME {self.name}", "//POS", f"///NPOS {npos}", *self._position_lines(),
                 *self._header_lines(), "NOP"]
        lines += [i.text() if isinstance(i, Motion) else i for i in self.instructions]
        lines.append("END")
        return lines

    def text(self) -> str:
        """The file as text: CRLF after every line, END included."""
        return CRLF.join(self.lines()) + CRLF

    def data(self) -> bytes:
        """The file's bytes (ASCII); ExportError if some text is not ASCII."""
        try:
            return self.text().encode("ascii")
        except UnicodeEncodeError as exc:
            raise ExportError(f"job {self.name}: not ASCII: {exc}") from None

    def instruction_line(self, i: int) -> int:
        """The 1-based file line of instructions[i]."""
        return 4 + len(self._position_lines()) + len(self._header_lines()) + 2 + i
