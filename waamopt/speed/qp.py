"""The step-wise speed update as a QP: terms and limits (terms.py) stacked by one builder into

- a cvxpy Problem with Parameters (DPP), solved by a named solver (CLARABEL, the accurate reference; OSQP),
- the same QP in OSQP's own form, 1/2 u'Pu + q'u s.t. l <= Au <= u, set up once per shape; per layer only
  q, l, u are updated and the solve is warm-started from the last layer (method "fast").

P and A are fixed by the layer's shape (segment lengths, edges, caps) and the settings; a new scan changes
only the tracking target and the bounds of the first segment. `SpeedUpdater` keeps one SpeedQP per shape.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Optional

import cvxpy as cp
import numpy as np
import osqp
import scipy.sparse as sp

from ..deps import FAST_QP_SOLVER, QP_SOLVER
from ..errors import InfeasibleSpeed, InvalidInput
from ..process import DepositionModel
from .direct import direct_inversion
from .targets import Targets, cap_bounds, cap_flags, layer_targets, speed_update_result
from .terms import AccelerationCap, HeightTracking, SpeedCap, speed_terms
from .values import (
    MM,
    SegmentedLayer,
    SegmentFlag,
    SpeedCaps,
    SpeedSettings,
    SpeedUpdate,
    SpeedUpdateInput,
)

METHODS = ("fast", QP_SOLVER, FAST_QP_SOLVER, "direct")  # "fast": OSQP's own API; the others through cvxpy
_ACTIVE_TOL = 1e-6  # rows within this of their bound (log-speed units) count as active
# OSQP on this QP (u = ln v is O(1)): rho 0.3 and checking termination every 5 iterations take ~30 warm iterations
# at 400 segments where the defaults (rho 0.1, every 25) take ~125; polishing is off because OSQP 1.1 prints a
# line on every solve without active rows, and at eps 1e-7 the iterate already matches Clarabel to ~1e-6.


@dataclass(frozen=True, eq=False)
class LoadedLayer:
    """One layer's data in the QP: targets, and the OSQP vectors q, l, u (bounds of u in log-speed)."""

    inp: SpeedUpdateInput
    targets: Targets
    q: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray


class SpeedQP:
    """The speed QP of one layer shape. Inspect `problem` (cvxpy, with `u` and `parameters`; built on first
    use), `costs`, `limits`, and the OSQP form `P`, `A`; `load(inp)` sets a layer's data, `solve(inp, method)`
    solves it."""

    def __init__(self, layer: SegmentedLayer, caps: SpeedCaps, model: DepositionModel, settings: SpeedSettings):
        self.layer, self.caps, self.model, self.settings = layer, caps, model, settings
        self.key = (layer.key(), caps.key())
        lo, hi = cap_bounds(caps, model, layer.n)
        self.costs, self.limits = speed_terms(layer, model, lo, hi, caps.acceleration, settings.smoothness,
                                              settings.smoothness_order, settings.edge_weight)
        self.tracking: HeightTracking = self.costs[0]
        self.speed_cap: SpeedCap = self.limits[0]
        self.acceleration_cap: Optional[AccelerationCap] = self.limits[1] if len(self.limits) > 1 else None

        self._problem: Optional[cp.Problem] = None  # built on first use (the fast path never needs it)
        self.u: Optional[cp.Variable] = None
        self.parameters: dict[str, cp.Parameter] = {}

        # the same QP in OSQP's form: sum ||J u - r||^2 = u' (sum J'J) u - 2 (sum J'r)' u + const
        self.P = (2.0 * sum(term.matrix.T @ term.matrix for term in self.costs)).tocsc()
        self.A = sp.vstack([limit.matrix for limit in self.limits], format="csc")
        self._tracking_q = (-2.0 * self.tracking.matrix.T).tocsr()
        fixed = [lim for lim in self.limits if not lim.varies]
        self._fixed_lower = np.concatenate([lim.lower if lim.lower is not None else np.full(lim.matrix.shape[0], -np.inf)
                                            for lim in fixed]) if fixed else np.zeros(0)
        self._fixed_upper = np.concatenate([lim.upper for lim in fixed]) if fixed else np.zeros(0)
        self._osqp: Optional[osqp.OSQP] = None
        self.loaded: Optional[LoadedLayer] = None

    @property
    def problem(self) -> cp.Problem:
        """The cvxpy Problem (variable `u`, per-layer vectors in `parameters`), stacked from the same rows."""
        if self._problem is None:
            self.u = cp.Variable(self.layer.n, name="log_speed")
            residuals = []
            for term in self.costs:
                if term.varies:
                    target = self.parameters[f"{term.name}_target"] = cp.Parameter(term.matrix.shape[0], name=f"{term.name}_target")
                    residuals.append(cp.sum_squares(term.matrix @ self.u - target))
                else:
                    residuals.append(cp.sum_squares(term.matrix @ self.u))
            constraints = []
            for limit in self.limits:
                rows = limit.matrix @ self.u
                if limit.varies:
                    lower = self.parameters[f"{limit.name}_lower"] = cp.Parameter(limit.matrix.shape[0], name=f"{limit.name}_lower")
                    upper = self.parameters[f"{limit.name}_upper"] = cp.Parameter(limit.matrix.shape[0], name=f"{limit.name}_upper")
                    constraints += [lower <= rows, rows <= upper]
                else:
                    constraints.append(rows <= limit.upper)
                    if limit.lower is not None:
                        constraints.append(limit.lower <= rows)
            self._problem = cp.Problem(cp.Minimize(cp.sum(residuals)), constraints)
        return self._problem

    # --- data -------------------------------------------------------------------------------------------

    def load(self, inp: SpeedUpdateInput, parameters: bool = True) -> LoadedLayer:
        """One layer's data as OSQP vectors and (if `parameters`) in the cvxpy Parameters; the shape must match."""
        if (inp.layer.key(), inp.caps.key()) != self.key:
            raise InvalidInput("speed QP: the input's segments or caps differ from the shape this QP was built for "
                               f"({self.layer.n} segments); build a new one (SpeedUpdater does this by itself)")
        targets = layer_targets(inp, self.settings.max_fill_gap)
        r = self.tracking.target(targets.desired)
        u_lo, u_hi = self.speed_cap.bounds(inp)
        if parameters:  # (validating Parameter values costs ~0.2 ms, so the fast path skips it)
            self.problem  # noqa: B018 (built on first use)
            self.parameters[f"{self.tracking.name}_target"].value = r
            self.parameters[f"{self.speed_cap.name}_lower"].value = u_lo
            self.parameters[f"{self.speed_cap.name}_upper"].value = u_hi
        loaded = LoadedLayer(inp, targets, self._tracking_q @ r, np.r_[u_lo, self._fixed_lower], np.r_[u_hi, self._fixed_upper],
                             u_lo, u_hi)
        self.loaded = loaded
        return loaded

    # --- solving ----------------------------------------------------------------------------------------

    def solve(self, inp: SpeedUpdateInput, method: str = "fast") -> SpeedUpdate:
        """Solve the layer: "fast" (OSQP's own API, warm-started), or "CLARABEL" / "OSQP" through cvxpy."""
        loaded = self.load(inp, parameters=method != "fast")
        if method == "fast":
            u, status = self._solve_osqp(loaded)
        elif method in (QP_SOLVER, FAST_QP_SOLVER):
            u, status = self._solve_cvxpy(method)
        else:
            raise InvalidInput(f"speed QP: unknown method {method!r}; known: fast, {QP_SOLVER}, {FAST_QP_SOLVER} "
                               "(and 'direct' through SpeedUpdater / solve_speed_update)")
        return self._result(loaded, u, status, method)

    def _solve_osqp(self, loaded: LoadedLayer) -> tuple[Optional[np.ndarray], str]:
        if self._osqp is None:
            solver = osqp.OSQP()
            eps = self.settings.osqp_eps
            solver.setup(P=sp.triu(self.P, format="csc"), q=loaded.q, A=self.A, l=loaded.lower, u=loaded.upper,
                         eps_abs=eps, eps_rel=eps, rho=0.3, check_termination=5, polishing=False, warm_starting=True,
                         verbose=False, max_iter=20000)
            self._osqp = solver
        else:
            self._osqp.update(q=loaded.q, l=loaded.lower, u=loaded.upper)
        result = self._osqp.solve(raise_error=False)
        status = str(result.info.status)
        return (np.array(result.x) if status == "solved" else None), status

    def _solve_cvxpy(self, solver: str) -> tuple[Optional[np.ndarray], str]:
        if solver == FAST_QP_SOLVER:
            options = {"eps_abs": self.settings.osqp_eps, "eps_rel": self.settings.osqp_eps}
        else:  # the reference: tighter than Clarabel's 1e-8 default, which leaves ~1e-5 near weakly active caps
            options = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}
        try:
            self.problem.solve(solver=solver, warm_start=True, **options)
        except cp.error.SolverError as exc:
            return None, f"solver error: {exc}"
        status = str(self.problem.status)
        return (np.array(self.u.value) if status == cp.OPTIMAL else None), status

    def _result(self, loaded: LoadedLayer, u: Optional[np.ndarray], status: str, method: str) -> SpeedUpdate:
        if u is None:
            segment = self.acceleration_cap.first_conflict(loaded.u_lo, loaded.u_hi) if self.acceleration_cap else None
            where = (f"the caps and the acceleration limit conflict at segment {segment}" if segment is not None
                     else "no conflict between the caps found (a numerical failure)")
            raise InfeasibleSpeed(f"speed QP ({self.layer.n} segments, {method}): solver status {status!r}; {where}",
                                  status=status, segment=segment)
        u = np.clip(u, loaded.u_lo, loaded.u_hi)  # solver tolerance
        speeds = np.exp(u) * MM
        lo, hi = np.exp(loaded.u_lo) * MM, np.exp(loaded.u_hi) * MM
        flags = cap_flags(loaded.targets.desired, lo, hi, self.model)
        if self.acceleration_cap is not None:
            n1 = self.layer.n - 1
            active = (self.acceleration_cap.matrix @ u >= self.acceleration_cap.upper - _ACTIVE_TOL)
            boundary = active[:n1] | active[n1:]
            flags[:-1][boundary] |= SegmentFlag.ACCELERATION
            flags[1:][boundary] |= SegmentFlag.ACCELERATION
        return speed_update_result(loaded.inp, self.model, loaded.targets, speeds, flags, status, method)


def build_speed_qp(inp: SpeedUpdateInput, model: DepositionModel, settings: SpeedSettings = SpeedSettings()) -> SpeedQP:
    """The speed QP of `inp`'s shape with `inp`'s data loaded (inspect `.problem`, `.parameters`, `.P`, `.A`)."""
    qp = SpeedQP(inp.layer, inp.caps, model, settings)
    qp.load(inp)
    return qp


def solve_speed_update(inp: SpeedUpdateInput, model: DepositionModel, settings: SpeedSettings = SpeedSettings(),
                       method: str = "fast") -> SpeedUpdate:
    """One speed update from scratch (a fresh build). Layer after layer, use a SpeedUpdater (re-solves)."""
    if method == "direct":
        return direct_inversion(inp, model, settings)
    return SpeedQP(inp.layer, inp.caps, model, settings).solve(inp, method)


class SpeedUpdater:
    """Speed updates layer after layer with one method: one SpeedQP (cvxpy Problem + OSQP solver) per layer
    shape, kept (up to `max_shapes`, least recently used dropped) and re-solved with each new scan."""

    def __init__(self, model: DepositionModel, settings: SpeedSettings = SpeedSettings(), method: str = "fast",
                 max_shapes: int = 8):
        if method not in METHODS:
            raise InvalidInput(f"speed updater: unknown method {method!r}; known: {', '.join(METHODS)}")
        self.model, self.settings, self.method, self.max_shapes = model, settings, method, max_shapes
        self._qps: OrderedDict[tuple, SpeedQP] = OrderedDict()

    def qp(self, inp: SpeedUpdateInput) -> SpeedQP:
        """The SpeedQP of `inp`'s shape (built on first use)."""
        key = (inp.layer.key(), inp.caps.key())
        qp = self._qps.get(key)
        if qp is None:
            qp = self._qps[key] = SpeedQP(inp.layer, inp.caps, self.model, self.settings)
            while len(self._qps) > self.max_shapes:
                self._qps.popitem(last=False)
        self._qps.move_to_end(key)
        return qp

    def update(self, inp: SpeedUpdateInput) -> SpeedUpdate:
        if self.method == "direct":
            return direct_inversion(inp, self.model, self.settings)
        return self.qp(inp).solve(inp, self.method)
