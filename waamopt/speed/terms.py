"""Terms and limits of the speed QP, each a block of rows in the variable u = ln(v / 1 mm/s) (one per segment).

In u the deposition model ln(dh_mm) = a u + b is linear, so tracking the desired log-deposition is an exact
least-squares term and the speed caps are bounds. A cost supplies rows J and a target r (cost ||J u - r||^2,
r = 0 when it has none); a limit supplies rows C and bounds (lo <= C u <= hi, lo None for one-sided rows).
`varies` says whether the vector changes layer to layer (a cvxpy Parameter, an OSQP vector update) or is
fixed for the problem shape. The builder (qp.py) stacks them for cvxpy and for OSQP alike.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
import scipy.sparse as sp

from ..process import DepositionModel
from ..units import MM
from .targets import start_speed_bounds, transition_lengths
from .values import SegmentedLayer, SpeedUpdateInput


class HeightTracking:
    """sum_k w_k (a u_k + b - ln D_k)^2: the log of the deposition the speeds give against the desired one.

    w_k = (L_k / mean L) x (edge_weight on edge segments), so the cost approximates an integral along the path.
    D_k is clipped to the heights the segment's caps can deposit before the log (a desired deposition <= 0,
    a segment already above the target, asks for the maximum speed).
    """

    name = "height_tracking"
    varies = True

    def __init__(self, layer: SegmentedLayer, model: DepositionModel, lo: np.ndarray, hi: np.ndarray, edge_weight: float):
        weights = layer.lengths / layer.lengths.mean() * np.where(layer.edges, edge_weight, 1.0)
        self.sqrt_weights = np.sqrt(weights)
        self.a, self.b = model.a, model.b
        self.matrix = sp.diags(self.sqrt_weights * model.a, format="csr")
        self.height_range_mm = (model.height_mm(hi / MM), model.height_mm(lo / MM))  # (at v_max, at v_min)

    def target(self, desired: np.ndarray) -> np.ndarray:
        """r for the desired deposition (n,) m."""
        dh_mm = np.clip(desired / MM, *self.height_range_mm)
        return self.sqrt_weights * (np.log(dh_mm) - self.b)


class Smoothness:
    """weight sum_j (a (Delta^p u)_j)^2 over the differences of order p that stay inside one zone.

    This is the low-pass filter of the paper made a term: in log-deposition, tracking + smoothness is the
    Whittaker-Henderson smoother (when no limit is active the solution is exactly the filtered target); the
    zones keep the edges from being blurred into the interior.
    """

    name = "smoothness"
    varies = False

    def __init__(self, layer: SegmentedLayer, model: DepositionModel, weight: float, order: int):
        n = layer.n
        diff = sp.eye(n, format="csr")
        for _ in range(order):
            diff = (diff[1:] - diff[:-1]).tocsr()
        zones = layer.zones
        inside = zones[order:] == zones[:-order] if n > order else np.zeros(0, dtype=bool)
        self.matrix = (math.sqrt(weight) * abs(model.a) * diff[np.flatnonzero(inside)]).tocsr()


class SpeedCap:
    """lo_k <= u_k <= hi_k: the speed caps, and for segment 0 the speeds reachable from a fixed start speed."""

    name = "speed_cap"
    varies = True

    def __init__(self, layer: SegmentedLayer, lo: np.ndarray, hi: np.ndarray):
        self.matrix = sp.eye(layer.n, format="csr")
        self.lo, self.hi = lo, hi  # m/s

    def bounds(self, inp: SpeedUpdateInput) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.lo.copy(), self.hi.copy()
        lo[0], hi[0] = start_speed_bounds(inp, lo[0], hi[0])
        return np.log(lo / MM), np.log(hi / MM)


class AccelerationCap:
    """|v_{k+1}^2 - v_k^2| <= c_k = 2 a_max d_k, as linear rows in u (conservative, exact at one speed).

    Accelerating, the condition is u_{k+1} <= G(u_k) = ln(e^{2 u_k} + c_k) / 2, with G convex; its tangent at
    u* = ln(v_lin), v_lin the larger of the two segments' max caps, lies below G, so the rows
        u_{k+1} - g_k u_k <= h_k   and   u_k - g_k u_{k+1} <= h_k   (decelerating, by symmetry),
        g_k = v_lin^2 / (v_lin^2 + c_k),   h_k = ln(v_lin^2 + c_k) / 2 - g_k ln(v_lin)
    imply the true cap, equal it when the slower of the two speeds is v_lin, are tighter the slower the speeds
    (at 10 mm/s caps and c = 32.5 mm^2/s^2, a step up from 5 mm/s may reach 6.8 mm/s where 7.6 mm/s would be
    allowed), and keep every constant speed within the caps feasible. The coefficients depend only on the shape (lengths, caps), not on the layer's data.
    """

    name = "acceleration_cap"
    varies = False

    def __init__(self, layer: SegmentedLayer, lo: np.ndarray, hi: np.ndarray, acceleration: float):
        n = layer.n
        c = 2.0 * acceleration * transition_lengths(layer) / MM**2  # mm^2/s^2
        v_lin = np.maximum(hi[1:], hi[:-1]) / MM  # mm/s
        self.g = v_lin**2 / (v_lin**2 + c)
        self.h = 0.5 * np.log(v_lin**2 + c) - self.g * np.log(v_lin)
        self.c = c * MM**2  # m^2/s^2
        k = np.arange(n - 1)
        rows = np.r_[k, k, n - 1 + k, n - 1 + k]
        cols = np.r_[k + 1, k, k, k + 1]
        vals = np.r_[np.ones(n - 1), -self.g, np.ones(n - 1), -self.g]
        self.matrix = sp.csr_matrix((vals, (rows, cols)), shape=(2 * (n - 1), n))
        self.upper = np.r_[self.h, self.h]
        self.lower: Optional[np.ndarray] = None

    def first_conflict(self, lo: np.ndarray, hi: np.ndarray) -> Optional[int]:
        """The first segment whose bounds (u) no speed reachable through the rows from segment 0 meets, or None.

        Exact for the chain: the reachable set of u_k given segments 0..k-1 is an interval, propagated forward.
        """
        a, b = lo[0], hi[0]
        if a > b:
            return 0
        for k in range(len(self.g)):
            g, h = self.g[k], self.h[k]
            a, b = max(lo[k + 1], (a - h) / g), min(hi[k + 1], h + g * b)
            if a > b + 1e-12:
                return k + 1
        return None


def speed_terms(layer: SegmentedLayer, model: DepositionModel, lo: np.ndarray, hi: np.ndarray, acceleration: float,
                smoothness: float, order: int, edge_weight: float) -> tuple[tuple, tuple]:
    """The costs and limits of the speed QP of one shape (rows that would be empty are left out)."""
    costs = [HeightTracking(layer, model, lo, hi, edge_weight)]
    if smoothness > 0:
        term = Smoothness(layer, model, smoothness, order)
        if term.matrix.shape[0]:
            costs.append(term)
    limits = [SpeedCap(layer, lo, hi)]
    if layer.n > 1 and math.isfinite(acceleration):
        limits.append(AccelerationCap(layer, lo, hi, acceleration))
    return tuple(costs), tuple(limits)
