"""What one problem's planning builds once and every placement it tries shares: the stage clock, the
redundancy solvers (one per problem shape, built on first use) and the collision checker."""

from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from dataclasses import replace
from typing import Optional

from ..cell import Cell
from ..cell.collision import CollisionChecker
from ..problem import Problem
from ..redundancy.resolve import Resolver
from ..redundancy.settings import turning
from ..units import MM

LOG = logging.getLogger("waamopt.plan")


class Clock:
    """Time spent per planning stage (s), summed over every entry of a stage."""

    def __init__(self):
        self.timings: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            took = time.perf_counter() - t0
            self.timings[name] = self.timings.get(name, 0.0) + took
            LOG.debug("%s: %.3f s (%.2f s in all)", name, took, self.timings[name])


class Solvers:
    """The solvers (one per problem shape, built on first use) and the collision checker of one problem's
    planning, shared by every placement it tries."""

    def __init__(self, problem: Problem, cell: Cell, clock: Clock):
        with clock.stage("build"):
            self.resolver = Resolver(cell, problem.resolution_settings)
            self.turning = Resolver(cell, turning(problem.resolution_settings))  # closed loops
            self.checker = CollisionChecker(cell, max_distance=problem.spec.planning.clearance_window_mm * MM)
        self.problem, self.cell, self.clock = problem, cell, clock
        self._helix: Optional[Resolver] = None

    @property
    def helix(self) -> Resolver:
        """The helix's scan resolver (built on first use): the scanner works beside the torch, so it keeps
        their wrists apart."""
        if self._helix is None:
            with self.clock.stage("build"):
                self._helix = Resolver(self.cell, replace(turning(self.problem.resolution_settings),
                                                          separation_margin_mm=5.0))
        return self._helix

    @property
    def build_time(self) -> float:
        """s spent building the solvers so far."""
        return sum(r.build_time for r in (self.resolver, self.turning, self._helix) if r is not None)
