"""A planning problem (problems/*.yaml): which part, on which cell, in which mode, with which settings."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional, Union

from pydantic import Field

from .redundancy.settings import ResolutionSettings
from .errors import SpecFileError
from .resources import bundled_names, resolve_file
from .scenario import problem_scenario
from .specfile import StrictModel, read_mapping, validate


class ProcessSpec(StrictModel):
    torch_speed_mm_s: Optional[float] = Field(default=None, gt=0)  # nominal; default from the deposition model
    scan_speed_mm_s: float = Field(default=10.0, gt=0)
    scan_standoff_mm: float = Field(default=95.0, ge=65.0, le=125.0)
    scan_extension_mm: float = Field(default=10.0, ge=0.0)
    # the scan slows down at corners so that its laser line (across the travel direction) turns at most this fast
    scan_turn_rate_deg_s: float = Field(default=60.0, gt=0.0, le=360.0)
    speed_min_mm_s: Optional[float] = Field(default=None, gt=0)  # default v_d / 1.5 (the paper's caps)
    speed_max_mm_s: Optional[float] = Field(default=None, gt=0)  # default min(2 v_d, 20)


class PlanningSpec(StrictModel):
    path_spacing_mm: float = Field(default=2.0, gt=0.1, le=20.0)  # joint path sample spacing along a layer
    approach_mm: float = Field(default=20.0, gt=0.0)  # torch approach / retract distance along the normal
    gravity_tolerance_deg: float = Field(default=1.0, gt=0.0, le=30.0)
    torch_tolerance_deg: float = Field(default=1.0, gt=0.0, le=30.0)
    max_layers: Optional[int] = Field(default=None, ge=1)  # plan only the first N layers (fast settings)
    clearance_window_mm: float = Field(default=25.0, gt=0.0)  # clearances are measured exactly below this
    # plan the top layer of each region alone before the rest: a part the cell cannot reach fails in seconds
    reach_check: bool = True
    # welds: "aligned" positioner in closed form + R1 NLP, or "optimised" (the 8-axis NLP), see ResolutionSettings
    positioner_mode: Literal["aligned", "optimised"] = "aligned"
    # welds: our NLP ("nlp"), or the published point-by-point Drake IK with a fixed torch orientation and the
    # closed-form positioner ("baseline", redundancy/baseline.py; step-wise only, for benchmarks)
    resolver: Literal["nlp", "baseline"] = "nlp"


CHECK_NAMES = ("replay", "torch_slowdown", "joint_margin")  # what a written plan must hold (plan/checks.py)


class AcceptanceSpec(StrictModel):
    # a plan that does not hold these is written and fails (`waamopt plan` exits 1), unless accepted by name
    max_torch_slowdown: float = Field(default=0.03, gt=0.0, lt=1.0)  # relative, a weld's torch below its command
    min_joint_margin_deg: float = Field(default=1.0, ge=0.0)  # every axis this far inside its limits
    accept: list[Literal["replay", "torch_slowdown", "joint_margin"]] = []  # checks the user accepts failing


class PlacementSpec(StrictModel):
    yaw_deg: Optional[float] = None
    offset_mm: tuple[float, float] = (0.0, 0.0)


class ProblemSpec(StrictModel):
    name: str
    part: str  # part spec file, relative to the problem file, or the name of a bundled part
    cell: Optional[str] = None  # cell file relative to the problem file; default the bundled reference cell
    mode: Optional[Literal["stepwise", "continuous"]] = None  # default: the part's
    process: ProcessSpec = ProcessSpec()
    planning: PlanningSpec = PlanningSpec()
    placement: Optional[PlacementSpec] = None  # overrides the part's
    acceptance: AcceptanceSpec = AcceptanceSpec()
    simulation: dict = {}  # the simulated plant and scanner scenario (see waamopt.sim; checked by load_problem)


@dataclass(frozen=True, eq=False)
class Problem:
    """A loaded problem: resolved file paths and typed settings (SI units)."""

    name: str
    source: Path
    part_path: Path
    cell_path: Optional[Path]
    spec: ProblemSpec

    @property
    def mode(self) -> Optional[str]:
        return self.spec.mode

    @property
    def resolution_settings(self) -> ResolutionSettings:
        p = self.spec.planning
        return ResolutionSettings(gravity_tolerance_deg=p.gravity_tolerance_deg, torch_tolerance_deg=p.torch_tolerance_deg,
                                  positioner_mode=p.positioner_mode)


def load_problem(path: Union[str, Path]) -> Problem:
    """Load a problem file, or a bundled problem by name (e.g. 'wall_er4043'). Everything the file says is
    checked here, before any work: a `simulation:` block too (its scenario file, keys and values), so that
    `plan` refuses what `simulate` would, instead of planning first. (An empty block stands for the bundled
    scenario of the part's material, which only a simulation needs: `problem_scenario` checks it then.)"""
    path = resolve_file(path, "problem")
    spec = validate(ProblemSpec, read_mapping(path), path)
    base = path.parent
    part = resolve_file(spec.part, "part", base, where=(path, "part"))
    cell = resolve_file(spec.cell, "cell", base, where=(path, "cell")) if spec.cell else None
    problem = Problem(spec.name, path, part, cell, spec)
    if spec.simulation:
        problem_scenario(problem)
    return problem


def part_problem(path: Union[str, Path]) -> Problem:
    """The problem a part is planned in when it is given alone (`waamopt check PART`): the part spec file (or a
    bundled part's name) on the reference cell, every setting at its default, named after the file."""
    path = resolve_file(path, "part")
    return Problem(path.stem, path, path, None, ProblemSpec(name=path.stem, part=str(path)))


def load_problem_or_part(name: Union[str, Path]) -> Problem:
    """A problem (file or bundled name, `load_problem`) or a part on its own (`part_problem`): a file with a
    `mesh:` key is a part spec; a bundled name is a problem's if one has it, else a part's."""
    try:
        path = resolve_file(name, "problem")
    except SpecFileError:
        try:
            path = resolve_file(name, "part")
        except SpecFileError:
            raise SpecFileError(name, "<file>", f"cannot read: no such file, and no bundled problem or part of that name "
                                                f"(bundled problems: {', '.join(bundled_names('problem'))}; parts: "
                                                f"{', '.join(bundled_names('part'))})") from None
    return part_problem(path) if path.is_file() and "mesh" in read_mapping(path) else load_problem(path)
