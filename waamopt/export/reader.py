"""Reading and validating INFORM jobs: bytes -> (InformJob, issues), every issue with its line number.

Checks (shared/reference/inform.md): CRLF after every line including END, ASCII, the section order
(/JOB, //NAME, //POS, ///NPOS, position lines, //INST, ///DATE, ///ATTR, ///GROUPn, NOP ... END), NPOS
counts equal the lines, positions listed C then BC then EC, each defined once and used by exactly one
motion instruction in the order of their numbers, motion syntax per group (V > 0 one decimal, VJ
0.01-100 two decimals, PL 0-8), balanced ARCON/ARCOF, the cell-side I/O lines (TIMER T= 0-655.35 s with two
decimals, DOUT OT#(n) ON|OFF, WAIT IN#(n)=ON|OFF, n 1-4096), comments of at most 32 characters,
job names `[A-Z][A-Z0-9_]{0,31}`; an unknown instruction is an error; with a cell also
the number of axes of each unit, the tool numbers and the soft limits in pulses.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np

from ..cell.schema import IO_SIGNAL_MAX, TIMER_MAX_S
from ..errors import ExportError, InvalidInput
from .job import (ARC_CONTINUED, ARC_CONTINUES, NAME_RULE, POSITION_KINDS as POSITION_ORDER, UNIT_RULE, InformJob,
                  Motion, Move, Position, cell_group_name, position_kind)
from ..cell.pulses import from_pulses, soft_limits

MAX_LISTED = 10  # line-ending / encoding issues listed one by one before they are summarised
COMMENT_CHARS = 32
MOTION_COMMANDS = {"MOVJ", "MOVL", "MOVC", "SMOVJ", "SMOVL", "SMOVC"}
POSITION_LINE = re.compile(r"(C|BC|EC)(\d{5})=(.*)\Z")
TARGET = re.compile(r"(C|BC|EC)\d{5}\Z")
OTHER_INSTRUCTIONS = [
    re.compile(r"ARCON( ASF#\([1-9][0-9]*\))?\Z"),
    re.compile(r"ARCSET ASF#\([1-9][0-9]*\)\Z"),
    re.compile(r"ARCOF( AEF#\([1-9][0-9]*\))?\Z"),
    re.compile(r"CALL JOB:\S+\Z"),
]
CELL_IO = {  # instruction word -> (its form, what a malformed one is told; the number's range: cell/schema.py)
    "TIMER": (re.compile(r"TIMER T=(\d{1,3}\.\d\d)\Z"), f"expected TIMER T=<s> with 0-{TIMER_MAX_S} s and two decimals"),
    "DOUT": (re.compile(r"DOUT OT#\(([1-9][0-9]*)\) (?:ON|OFF)\Z"),
             f"expected DOUT OT#(<n>) ON or OFF with n a positive integer up to {IO_SIGNAL_MAX}"),
    "WAIT": (re.compile(r"WAIT IN#\(([1-9][0-9]*)\)=(?:ON|OFF)\Z"),
             f"expected WAIT IN#(<n>)=ON or =OFF with n a positive integer up to {IO_SIGNAL_MAX}"),
}
CELL_IO_MAX = {"TIMER": TIMER_MAX_S, "DOUT": IO_SIGNAL_MAX, "WAIT": IO_SIGNAL_MAX}
HEADER_KEYS = {"DATE", "COMM", "ATTR", "LVARS", "FRAME"}


@dataclass(frozen=True)
class Issue:
    """One problem found in a job file: its 1-based line (0: the file as a whole) and what is wrong."""

    line: int
    message: str

    def __str__(self) -> str:
        return f"line {self.line}: {self.message}"


@dataclass(frozen=True)
class ReadJob:
    """A parsed job with its text lines (no endings) and the 1-based file line of each position (by name)
    and of each instruction."""

    job: InformJob
    lines: tuple[str, ...]
    position_lines: dict
    instruction_lines: tuple[int, ...]

    def units(self) -> dict[str, str]:
        """Position name -> the controller unit (RB1, ST1, ...) of the motion part that uses it."""
        units: dict[str, str] = {}
        for motion in self.job.motions:
            for move, group in zip(motion.moves, self.job.groups):
                for target, unit in zip(move.targets, group):
                    units.setdefault(target, unit)
        return units


def read_lines(data: bytes, issues: list[Issue]) -> list[str]:
    """Split bytes into lines, checking CRLF endings (the last line included) and ASCII."""
    pieces = data.split(b"\n")
    last = pieces.pop()  # after the final "\n": empty when the file ends with a line ending
    lf_only, non_ascii, lines = [], [], []
    for number, piece in enumerate(pieces, start=1):
        if piece.endswith(b"\r"):
            piece = piece[:-1]
        else:
            lf_only.append(number)
        if b"\r" in piece:
            issues.append(Issue(number, "carriage return inside the line"))
        try:
            lines.append(piece.decode("ascii"))
        except UnicodeDecodeError:
            non_ascii.append(number)
            lines.append(piece.decode("ascii", errors="replace"))
    if last:
        lines.append(last.decode("ascii", errors="replace"))
        issues.append(Issue(len(lines), "the last line has no line ending (CRLF required, also after END)"))
        if any(b > 127 for b in last):
            non_ascii.append(len(lines))
    _listed(issues, lf_only, "line ends with LF only (CRLF required)")
    _listed(issues, non_ascii, "non-ASCII character (the controller reads plain ASCII)")
    return lines


def _listed(issues: list[Issue], numbers: list[int], message: str) -> None:
    for number in numbers[:MAX_LISTED]:
        issues.append(Issue(number, message))
    if len(numbers) > MAX_LISTED:
        issues.append(Issue(numbers[MAX_LISTED], f"{message}: and {len(numbers) - MAX_LISTED} more lines"))


class _Parser:
    def __init__(self, lines: list[str], issues: list[Issue]):
        self.lines, self.issues, self.i = lines, issues, 0

    def problem(self, message: str, line: Optional[int] = None) -> None:
        self.issues.append(Issue(self.i + 1 if line is None else line, message))

    def peek(self) -> Optional[str]:
        return self.lines[self.i] if self.i < len(self.lines) else None

    def expect(self, pattern: str, what: str) -> Optional[re.Match]:
        line = self.peek()
        m = re.fullmatch(pattern, line) if line is not None else None
        if m is None:
            self.problem(f"expected {what}, found {line!r}" if line is not None else f"expected {what}, found the end of the file",
                         min(self.i + 1, max(len(self.lines), 1)))
            return None
        self.i += 1
        return m

    def parse(self) -> Optional[ReadJob]:
        if self.expect(r"/JOB", "/JOB") is None:
            return None
        m = self.expect(r"//NAME (.*)", "//NAME <job name>")
        name = m.group(1) if m else ""
        if m and not NAME_RULE.match(name):
            self.problem(f"job name {name!r} does not follow [A-Z][A-Z0-9_]{{0,31}}", self.i)
        if self.expect(r"//POS", "//POS") is None:
            return None
        npos_line = self.i + 1
        m = self.expect(r"///NPOS (\d+),(\d+),(\d+),(\d+),(\d+),(\d+)", "///NPOS C,BC,EC,P,BP,EX")
        npos = tuple(int(v) for v in m.groups()) if m else None
        positions, position_lines = self.positions()
        if npos is not None:
            counts = [sum(p.kind == k for p in positions) for k in ("C", "BC", "EC")] + [0, 0, 0]
            for label, want, have in zip(("C", "BC", "EC", "P", "BP", "EX"), npos, counts):
                if want != have:
                    self.problem(f"NPOS gives {want} {label} positions but {have} {label} lines follow", npos_line)
        if self.expect(r"//INST", "//INST") is None:
            return None
        headers = self.headers()
        groups = headers.pop("groups")
        instructions, instruction_lines = self.instructions()
        job = InformJob(name, groups, tuple(positions), tuple(instructions), headers.get("DATE", ""),
                        headers.get("COMM"), headers.get("ATTR", ""))
        return ReadJob(job, tuple(self.lines), position_lines, tuple(instruction_lines))

    def positions(self) -> tuple[list[Position], dict]:
        positions, lines, tool, order = [], {}, None, []
        postype_seen = False
        while (line := self.peek()) is not None and not line.startswith("//INST"):
            number = self.i + 1
            self.i += 1
            if m := re.fullmatch(r"///TOOL (\d+)", line):
                tool = int(m.group(1))
            elif line == "///POSTYPE PULSE":
                postype_seen = True
            elif line.startswith("///POSTYPE"):
                self.problem(f"only pulse positions are supported, found {line!r}", number)
            elif line == "///PULSE" or line.startswith("///RCONF"):
                continue
            elif m := POSITION_LINE.match(line):
                kind, name = m.group(1), m.group(1) + m.group(2)
                try:
                    pulses = tuple(int(v) for v in m.group(3).split(","))
                except ValueError:
                    self.problem(f"{name}: pulse counts must be integers, found {m.group(3)!r}", number)
                    continue
                if not postype_seen:
                    self.problem(f"{name}: ///POSTYPE PULSE must come before the position lines", number)
                    postype_seen = True
                if name in lines:
                    self.problem(f"{name} is defined twice (first on line {lines[name]})", number)
                    continue
                if order and POSITION_ORDER.index(kind) < POSITION_ORDER.index(order[-1]):
                    self.problem(f"{name}: positions must be listed C, then BC, then EC", number)
                order.append(kind)
                lines[name] = number
                positions.append(Position(name, pulses, tool if kind == "C" else None))
            else:
                self.problem(f"unexpected line in the position block: {line!r}", number)
        return positions, lines

    def headers(self) -> dict:
        headers: dict = {"groups": ()}
        groups = []
        while (line := self.peek()) is not None and line.startswith("///"):
            number = self.i + 1
            self.i += 1
            if m := re.fullmatch(r"///GROUP(\d+) (\S+)", line):
                if int(m.group(1)) != len(groups) + 1:
                    self.problem(f"expected ///GROUP{len(groups) + 1}, found ///GROUP{m.group(1)}", number)
                units = tuple(m.group(2).split(","))
                for unit in units:
                    if not UNIT_RULE.match(unit):
                        self.problem(f"unknown unit {unit!r} in ///GROUP{m.group(1)} (expected RB<n>, ST<n>, BS<n>)", number)
                groups.append(units)
                continue
            key, _, value = line[3:].partition(" ")
            if key not in HEADER_KEYS:
                self.problem(f"unknown header line {line!r}", number)
            elif key == "DATE" and not re.fullmatch(r"\d{4}/\d\d/\d\d \d\d:\d\d", value):
                self.problem(f"///DATE must read YYYY/MM/DD HH:MM, found {value!r}", number)
            elif key == "COMM" and len(value) > COMMENT_CHARS:
                self.problem(f"///COMM is longer than {COMMENT_CHARS} characters", number)
            headers[key] = value
        if "DATE" not in headers:
            self.problem("missing ///DATE", self.i + 1)
        if "ATTR" not in headers:
            self.problem("missing ///ATTR", self.i + 1)
        if not groups:
            self.problem("missing ///GROUP1", self.i + 1)
        headers["groups"] = tuple(groups)
        return headers

    def instructions(self) -> tuple[list, list[int]]:
        self.expect(r"NOP", "NOP as the first instruction")
        instructions, numbers = [], []
        end = None
        while (line := self.peek()) is not None:
            number = self.i + 1
            self.i += 1
            if line == "END":
                end = number
                break
            if line == "NOP":
                self.problem("NOP must be the first instruction only", number)
                continue
            instructions.append(parse_motion(line) or line)
            numbers.append(number)
        if end is None:
            self.problem("END not found (END must be the last instruction)", len(self.lines))
        elif self.i < len(self.lines):
            self.problem(f"text after END: {self.lines[self.i]!r}", self.i + 1)
        return instructions, numbers


def parse_motion(line: str) -> Optional[Motion]:
    """A motion line -> Motion (syntax only; values are checked by the validator); None for other lines."""
    if line.split(" ", 1)[0] not in MOTION_COMMANDS:
        return None
    moves = []
    for part in line.split(" +"):
        words = part.split()
        command, targets, v, vj, pl = words[0], [], None, None, None
        for word in words[1:]:
            if TARGET.match(word):
                targets.append(word)
            elif word.startswith("V="):
                v = _number(word[2:])
            elif word.startswith("VJ="):
                vj = _number(word[3:])
            elif word.startswith("PL="):
                pl = int(word[3:]) if word[3:].isdigit() else -1
            else:
                targets.append(word)  # reported by the validator
        moves.append(Move(command, tuple(targets), v, vj, pl))
    return Motion(tuple(moves))


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def _check_motion(line: str, number: int, motion: Motion, groups, issues: list[Issue]) -> None:
    parts = line.split(" +")
    if len(motion.moves) > len(groups):
        issues.append(Issue(number, f"{len(motion.moves)} motion parts but the job has {len(groups)} groups"))
    for k, (move, text) in enumerate(zip(motion.moves, parts)):
        group = groups[k] if k < len(groups) else ()
        if move.command not in MOTION_COMMANDS:
            issues.append(Issue(number, f"unknown motion command {move.command!r}"))
        bad = [t for t in move.targets if not TARGET.match(t)]
        if bad:
            issues.append(Issue(number, f"cannot read {' '.join(bad)!r} in {move.command}"))
        targets = [t for t in move.targets if TARGET.match(t)]
        known = all(UNIT_RULE.match(u) for u in group)  # an unknown unit is reported on its ///GROUP line
        kinds = [position_kind(u) for u in group] if known else []
        if group and known and [t.rstrip("0123456789") for t in targets] != kinds:
            issues.append(Issue(number, f"GROUP{k + 1} ({','.join(group)}) needs positions {'/'.join(kinds)}, "
                                        f"found {' '.join(targets) or 'none'}"))
        linear = move.command in ("MOVL", "MOVC", "SMOVL", "SMOVC")
        coordinated_slave = k > 0 and motion.moves[0].command.startswith("S")
        if linear:
            m = re.search(r"(?:^| )V=(\S*)", text)
            if m is None:
                issues.append(Issue(number, f"{move.command} needs V="))
            elif not re.fullmatch(r"\d+\.\d", m.group(1)) or not move.v > 0:
                issues.append(Issue(number, f"V={m.group(1)}: must be > 0 with one decimal"))
        elif move.command == "MOVJ" and not coordinated_slave:
            m = re.search(r"(?:^| )VJ=(\S*)", text)
            if m is None:
                issues.append(Issue(number, "MOVJ needs VJ="))
            elif not re.fullmatch(r"\d+\.\d\d", m.group(1)) or not 0.01 <= move.vj <= 100.0:
                issues.append(Issue(number, f"VJ={m.group(1)}: must be 0.01-100 with two decimals"))
        m = re.search(r"(?:^| )PL=(\S*)", text)
        if m is not None and not re.fullmatch(r"[0-8]", m.group(1)):
            issues.append(Issue(number, f"PL={m.group(1)}: must be 0-8"))


def _check_other(line: str, number: int, issues: list[Issue], arc: list) -> None:
    if line.startswith("'"):
        if len(line) - 1 > COMMENT_CHARS:
            issues.append(Issue(number, f"comment longer than {COMMENT_CHARS} characters"))
        return
    word = line.split(" ", 1)[0]
    if word in CELL_IO:
        form, expected = CELL_IO[word]
        m = form.match(line)
        if m is None or float(m.group(1)) > CELL_IO_MAX[word]:
            issues.append(Issue(number, f"malformed {word} {line!r}: {expected}"))
        return
    if not any(p.match(line) for p in OTHER_INSTRUCTIONS):
        issues.append(Issue(number, f"unknown or malformed instruction {line!r}"))
        return
    if line.startswith("CALL JOB:") and not NAME_RULE.match(line[9:]):
        issues.append(Issue(number, f"called job name {line[9:]!r} does not follow [A-Z][A-Z0-9_]{{0,31}}"))
    if line.startswith("ARCON"):
        if arc[0]:
            issues.append(Issue(number, f"ARCON while the arc is already on (ARCON on line {arc[0]})"))
        arc[0] = number
    elif line.startswith("ARCSET") and not arc[0]:
        issues.append(Issue(number, "ARCSET while the arc is off"))
    elif line.startswith("ARCOF"):
        if not arc[0]:
            issues.append(Issue(number, "ARCOF without a matching ARCON"))
        arc[0] = 0


def check_job(read: ReadJob, issues: list[Issue], cell=None) -> None:
    """Check instructions, position use and (with a cell) axes, tools and soft limits."""
    job = read.job
    arc = [0]  # line of the ARCON in effect, 0: off
    lines = read.instruction_lines
    if job.instructions and job.instructions[0] == ARC_CONTINUED:
        arc[0] = lines[0]
    used: dict[str, int] = {}
    for instruction, number in zip(job.instructions, lines):
        if isinstance(instruction, Motion):
            _check_motion(read.lines[number - 1], number, instruction, job.groups, issues)
            for target in instruction.targets:
                if not TARGET.match(target):
                    continue
                if target in used:
                    issues.append(Issue(number, f"{target} is already used on line {used[target]} "
                                                "(each position belongs to one motion)"))
                used.setdefault(target, number)
                if target not in read.position_lines:
                    issues.append(Issue(number, f"{target} is not defined in the position block"))
        else:
            _check_other(instruction, number, issues, arc)
    if arc[0] and not (job.instructions and job.instructions[-1] == ARC_CONTINUES):
        issues.append(Issue(arc[0], "ARCON without a matching ARCOF before END"))
    for position in job.positions:
        if position.name not in used:
            issues.append(Issue(read.position_lines[position.name], f"{position.name} is not used by any motion"))
    for kind in POSITION_ORDER:
        in_use = sorted((line, name) for name, line in used.items() if name.startswith(kind) and
                        name.rstrip("0123456789") == kind)
        for expected, (line, name) in enumerate(in_use):
            if int(name[len(kind):]) != expected:
                issues.append(Issue(line, f"{name} is used where {kind}{expected:05d} is next: positions are "
                                          "numbered in the order of use"))
                break
    _check_positions(read, issues, cell)


def _check_positions(read: ReadJob, issues: list[Issue], cell) -> None:
    dof: dict[str, tuple[int, str]] = {}
    tools = _cell_tools(cell) if cell is not None else None
    units = read.units()
    reported = set()  # (unit, tool) pairs already reported as unknown
    for position in read.job.positions:
        number = read.position_lines[position.name]
        unit = units.get(position.name)
        if unit is None or not UNIT_RULE.match(unit):
            continue  # unused, or its group line is already reported
        first = dof.setdefault(unit, (len(position.pulses), position.name))
        if cell is None:
            if len(position.pulses) != first[0]:
                issues.append(Issue(number, f"{position.name} has {len(position.pulses)} axes but {first[1]} of "
                                            f"{unit} has {first[0]}"))
            continue
        group = cell_group_name(unit)
        try:
            g = cell.group(group)
        except InvalidInput:
            issues.append(Issue(number, f"{position.name}: unit {unit} is not in cell {cell.name!r} (no group {group})"))
            continue
        if len(position.pulses) != g.dof:
            issues.append(Issue(number, f"{position.name} has {len(position.pulses)} axes; {unit} ({group}) has {g.dof}"))
            continue
        if position.kind == "C" and position.tool not in tools.get(group, ()) and (unit, position.tool) not in reported:
            reported.add((unit, position.tool))
            issues.append(Issue(number, f"{position.name}: unknown tool {position.tool} for {unit} "
                                        f"(cell tools of {group}: {sorted(tools.get(group, ())) or 'none'})"))
        lower, upper = soft_limits(cell, group)
        for axis, (p, lo, hi) in enumerate(zip(position.pulses, lower, upper)):
            if not lo <= p <= hi:
                joint = cell.joints[g.start + axis]
                issues.append(Issue(number, f"{position.name} axis {group}.{joint.name}: pulse {p} "
                                            f"({p / joint.pulses_per_deg:.4f} deg) is outside the soft limit "
                                            f"[{lo}, {hi}] ([{np.degrees(joint.lower):g}, {np.degrees(joint.upper):g}] deg)"))


def _cell_tools(cell) -> dict[str, set]:
    tools: dict[str, set] = {}
    for name, spec in cell.frame_specs.items():
        if spec.tool_number is not None:
            tools.setdefault(name.split(".", 1)[0], set()).add(spec.tool_number)
    return tools


def parse_job(data: Union[bytes, str], cell=None) -> tuple[Optional[ReadJob], list[Issue]]:
    """Parse and validate a job's bytes. Returns the parsed job (None if its structure cannot be read) and
    every issue found, in line order."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    issues: list[Issue] = []
    lines = read_lines(data, issues)
    read = _Parser(lines, issues).parse()
    if read is not None:
        check_job(read, issues, cell)
    issues.sort(key=lambda issue: issue.line)
    return read, issues


def validate(data: Union[bytes, str], cell=None) -> list[Issue]:
    """Every issue of a job's bytes (empty: valid)."""
    return parse_job(data, cell)[1]


def validate_file(path: Union[str, Path], cell=None) -> list[Issue]:
    """Every issue of a job file; InvalidInput if it cannot be read."""
    return validate(_read_bytes(path), cell)


def job_files(folder: Union[str, Path]) -> list[Path]:
    """The job files (*.JBI, any case) directly inside a folder, sorted; InvalidInput naming the folder if it
    is missing or holds none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InvalidInput(f"{folder}: no such folder of jobs")
    paths = sorted(p for p in folder.iterdir() if p.suffix.upper() == ".JBI" and p.is_file())
    if not paths:
        raise InvalidInput(f"{folder}: no job files (*.JBI)")
    return paths


def _read_bytes(path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise InvalidInput(f"{path}: cannot read: {exc.strerror or exc}") from None


def read_job(path: Union[str, Path], cell=None) -> InformJob:
    """A valid job file -> InformJob; ExportError listing every issue otherwise."""
    read, issues = parse_job(_read_bytes(path), cell)
    if issues:
        raise ExportError(f"{path}: " + "; ".join(str(i) for i in issues))
    return read.job


def job_angles(job: InformJob, cell) -> dict[str, np.ndarray]:
    """Joint angles (rad) of each cell group of a job, one row per motion instruction in order:
    {group: (n_motions, dof)}."""
    names = {p.name: p for p in job.positions}
    rows: dict[str, list] = {}
    for motion in job.motions:
        for move, units in zip(motion.moves, job.groups):
            for target, unit in zip(move.targets, units):
                if target not in names:
                    raise ExportError(f"job {job.name}: {target} is not defined")
                group = cell_group_name(unit)
                rows.setdefault(group, []).append(from_pulses(cell, group, names[target].pulses))
    return {group: np.array(values) for group, values in rows.items()}


