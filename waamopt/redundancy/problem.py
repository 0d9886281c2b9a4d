"""One builder for the redundancy NLPs: tasks supply residuals, limits supply inequality rows.

A `Term` is a block of rows g(x, p) over all path points with bounds [lower, upper]; the same term is a
hard constraint or (squared, weighted) a cost by the list it goes in. `build_nlp` stacks them into one
CasADi NLP with parameters, so one IPOPT solver serves every layer of the same shape (warm-started).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Term:
    """Rows `expr` (n_points * per_point, or fewer for path-level rows) with bounds, named for errors.

    `unit` and `scale` say how a violation is reported (value / scale in unit).
    """

    name: str
    expr: object  # casadi SX column
    lower: object  # float or array (or casadi expression of parameters for parameter-dependent bounds)
    upper: object
    per_point: int  # rows per path point (for naming the point of a violation)
    unit: str = ""
    scale: float = 1.0
    weight: object = 1.0  # as a cost: weight * sum(expr^2), or sum(weight_row * expr_row^2) for a column
    along: str = "points"  # rows are grouped per path "points" or per "segments" (between points)
    odd: bool = False  # the rows change sign when the path is reversed (differences along the path)


@dataclass(frozen=True, eq=False)
class NLP:
    """The inspectable problem: variables, parameters, cost, stacked constraint rows, and their origin."""

    x: object
    p: object
    cost: object
    g: object
    lbg: np.ndarray
    ubg: np.ndarray
    constraints: tuple[Term, ...]
    costs: tuple[Term, ...]
    offsets: tuple[int, ...]  # first row of each constraint term in g

    def reverse_rows(self, values: np.ndarray) -> np.ndarray:
        """Constraint-row values (e.g. multipliers) of a solution, mapped to the same path reversed."""
        out = np.empty_like(values)
        for term, start in zip(self.constraints, self.offsets):
            n = term.expr.shape[0]
            block = values[start : start + n].reshape(-1, term.per_point)[::-1]
            out[start : start + n] = (-block if term.odd else block).ravel()
        return out

    def violations(self, g_value: np.ndarray) -> list[tuple[float, Term, int, float]]:
        """(violation / scale, term, point, value) for every violated row, worst first."""
        out = []
        g_value = np.asarray(g_value).ravel()
        for term, start in zip(self.constraints, self.offsets):
            n = term.expr.shape[0]
            value = g_value[start : start + n]
            lo, hi = self.lbg[start : start + n], self.ubg[start : start + n]
            excess = np.maximum(lo - value, value - hi)
            for row in np.flatnonzero(excess > 0):
                out.append((float(excess[row] / term.scale), term, int(row // max(term.per_point, 1)), float(value[row])))
        return sorted(out, key=lambda v: -v[0])


def build_nlp(x, p, constraints: list[Term], costs: list[Term], regularization=0) -> NLP:
    """Stack constraint terms into g with bounds, and costs into one objective."""
    import casadi as ca

    offsets, rows, lbg, ubg = [], [], [], []
    start = 0
    for term in constraints:
        n = term.expr.shape[0]
        offsets.append(start)
        rows.append(term.expr)
        lbg.append(np.broadcast_to(np.asarray(term.lower, dtype=float), (n,)))
        ubg.append(np.broadcast_to(np.asarray(term.upper, dtype=float), (n,)))
        start += n
    cost = regularization
    for term in costs:
        w = term.weight
        if isinstance(w, (ca.SX, ca.MX, ca.DM)) and w.numel() > 1:  # one weight per row
            cost = cost + ca.dot(w, term.expr * term.expr)
        else:
            cost = cost + w * ca.sumsqr(term.expr)
    return NLP(x, p, cost, ca.vertcat(*rows), np.concatenate(lbg), np.concatenate(ubg),
               tuple(constraints), tuple(costs), tuple(offsets))
