"""What a benchmark runs: planners and loop strategies by name, and the combinations (problem, planner,
strategy or none, seed) of a suite.

A problem on a weld-only cell (no group with role `scan`) runs plan-only or open loop: a closed-loop strategy
needs every layer's scan. Named explicitly with one, the suite is refused (NoScanner); found in a folder, its
closed-loop combinations are left out with a note.

A planner is a set of `planning:` keys of the problem file (PlanningSpec), so a problem names its own planner
(`planning.resolver`, `planning.positioner_mode`) and `--planners` overrides it. A strategy is the speed update
of the closed loop (`waamopt.loop.simulate(problem, strategy, ...)`); no strategy = plan only.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional, Sequence

from .. import __version__
from ..cell import load_cell
from ..errors import InvalidInput
from ..loop.strategies import CLOSED_LOOP, STEPWISE, require_scanner
from ..problem import PlanningSpec, Problem, load_problem
from ..specfile import read_mapping

# planner name -> the planning keys it sets
PLANNERS: dict[str, dict] = {
    "nlp": {"resolver": "nlp", "positioner_mode": "aligned"},  # ours: closed-form positioner + R1 NLP (default)
    "nlp_optimised": {"resolver": "nlp", "positioner_mode": "optimised"},  # ours: the 8-axis NLP
    "baseline": {"resolver": "baseline"},  # the published point-by-point IK, fixed torch orientation
}
# loop strategies (waamopt.loop.strategies, every step-wise law but replay): the paper's open loop and inversion, the
# speed QP, edge learning, and the laws on the online model estimate (adaptive, adaptive_learning)
STRATEGIES: tuple[str, ...] = tuple(name for name in STEPWISE if name != "replay")  # replay needs a recorded run
PLAN_ONLY = "plan"  # how a combination without a strategy is named in keys and tables


def planner_of(spec: PlanningSpec) -> str:
    """The name of the planner a problem's planning settings select."""
    if spec.resolver == "baseline":
        return "baseline"
    return "nlp" if spec.positioner_mode == "aligned" else "nlp_optimised"


def with_planner(problem: Problem, planner: str, max_layers: Optional[int] = None) -> Problem:
    """The problem with the planning keys of `planner` (and planning.max_layers, if given) set."""
    if planner not in PLANNERS:
        raise InvalidInput(f"unknown planner {planner!r} (known: {', '.join(PLANNERS)})")
    keys = dict(PLANNERS[planner], **({"max_layers": max_layers} if max_layers is not None else {}))
    planning = PlanningSpec.model_validate({**problem.spec.planning.model_dump(), **keys})
    return dataclasses.replace(problem, spec=problem.spec.model_copy(update={"planning": planning}))


@dataclass(frozen=True)
class Combination:
    """One run of a benchmark: a problem (name and file), a planner, a loop strategy
    (None: plan only) and a seed (the loop's noise; plan-only runs with several seeds repeat the plan)."""

    problem: str  # the problem's name (from its file)
    source: str  # its file, or a bundled problem's name, as given to the runner
    planner: str
    strategy: Optional[str]
    seed: int
    max_layers: Optional[int] = None  # planning.max_layers override (fast suites)
    fingerprint: str = ""  # hash of everything the run depends on in files (problem, part, scenario specs)

    @property
    def key(self) -> str:
        """A file-name-safe identifier, unique within a suite."""
        layers = "" if self.max_layers is None else f".L{self.max_layers}"
        return f"{self.problem}.{self.planner}.{self.strategy or PLAN_ONLY}.s{self.seed}{layers}"

    def task(self) -> dict:
        """Plain data for a worker process (no waamopt objects cross process or machine boundaries)."""
        return dataclasses.asdict(self)


def fingerprint(problem: Problem) -> str:
    """SHA-256 (16 hex) of the problem's, its part's and its cell's files and the waamopt version: a finished
    run whose inputs changed since is run again."""
    digest = hashlib.sha256(__version__.encode())
    for path in (problem.source, problem.part_path, problem.cell_path):
        if path is not None:
            digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:16]


def part_mode(problem: Problem) -> str:
    """'stepwise' or 'continuous': the problem's mode, else its part's."""
    return problem.mode or str(read_mapping(problem.part_path).get("mode", "stepwise"))


def combinations(problems: Sequence[str], planners: Optional[Sequence[str]] = None,
                 strategies: Sequence[Optional[str]] = (None,), seeds: int = 1,
                 max_layers: Optional[int] = None) -> tuple[list[Combination], list[str]]:
    """Every (problem, planner, strategy, seed) of a suite, and notes on the combinations left out (the baseline
    plans step-wise parts only). problems: files, bundled names or folders of problem files; planners None:
    each problem's own planner (its planning keys)."""
    if seeds < 1:
        raise InvalidInput(f"seeds must be >= 1, got {seeds}")
    if max_layers is not None and max_layers < 1:
        raise InvalidInput(f"max_layers must be >= 1, got {max_layers}")
    unknown = [p for p in planners or () if p not in PLANNERS]
    if unknown:
        raise InvalidInput(f"unknown planner(s) {', '.join(map(repr, unknown))} (known: {', '.join(PLANNERS)})")
    strategies = [None if s in (None, PLAN_ONLY, "none") else s for s in strategies] or [None]
    unknown = [s for s in strategies if s is not None and s not in STRATEGIES]
    if unknown:
        raise InvalidInput(f"unknown strategy(ies) {', '.join(map(repr, unknown))} "
                           f"(known: {', '.join(STRATEGIES)}, or '{PLAN_ONLY}' for planning only)")
    combos, notes, names = [], [], {}
    closed = [s for s in strategies if s in CLOSED_LOOP]
    named = {item for item in problems if not Path(item).is_dir()}
    for source in problem_files(problems):
        problem = load_problem(source)
        runs, cell = strategies, load_cell(problem.cell_path) if closed else None
        if cell is not None and not cell.scans:  # a weld-only cell: plan-only / open loop
            if source in named:
                require_scanner(cell, closed, f"`waamopt bench` of {problem.name!r}")
            runs = [s for s in strategies if s not in CLOSED_LOOP]
            notes.append(f"{problem.name}: strategies {', '.join(closed)} left out (a weld-only cell, "
                         f"{cell.source}, has no scanning robot: plan-only or open loop)")
        if problem.name in names:
            raise InvalidInput(f"{source}: problem name {problem.name!r} is also the name of {names[problem.name]}")
        names[problem.name] = source
        sha = fingerprint(problem)
        for planner in planners or [planner_of(problem.spec.planning)]:
            if planner == "baseline" and part_mode(problem) == "continuous":
                notes.append(f"{problem.name}: planner 'baseline' left out (it plans step-wise parts only)")
                continue
            for strategy in dict.fromkeys(runs):
                for seed in range(seeds):
                    combos.append(Combination(problem.name, str(source), planner, strategy, seed, max_layers, sha))
    return combos, notes


def problem_files(items: Iterable[str]) -> list[str]:
    """Problem arguments as given: files, bundled names, or folders (every *.yaml directly inside)."""
    out = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            files = sorted(str(p) for p in path.glob("*.yaml"))
            if not files:
                raise InvalidInput(f"{item}: folder holds no problem files (*.yaml)")
            out += files
        else:
            out.append(item)
    return out
