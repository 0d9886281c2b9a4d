"""Closed-form positioner postures that turn a layer's build directions up (against gravity).

A tilt/rotate positioner has two axes; turning one vector (the build direction n, part frame) onto another
(world up) with two rotations is Paden-Kahan subproblem 2: in the first axis' frame, find q1, q2 with
Rot(a, q1) Rot(b, q2) v = w (a, b the axes, v = n carried to that frame, w = up seen from it). It has two
branches, and where n lies along the rotate axis q2 is free: the positioner's singularity, near which the
exact q2 swings fast. So the rotate angle is taken as the smoothest curve (least squares on its second
differences, a small QP solved with OSQP) that stays, point by point, within the band of angles
whose residual tilt error is inside the gravity tolerance: for a normal at angle theta from the rotate axis,
turning q2 by d from the exact value leaves an error asin(sin theta sin d), so |d| <= asin(sin tol / sin
theta), unbounded where theta <= tol. The tilt then aligns exactly for that rotate angle.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..cell.model import Cell
from ..errors import InvalidInput

BAND_SAFETY = 0.9  # fraction of the tolerance the rotate band uses (the rest absorbs the tilt's rounding)


def _angle_about(axis: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed angles (rad) that turn vectors a (k, 3) towards b (k, 3) about the unit axis (3,)."""
    a_p = a - np.outer(a @ axis, axis)
    b_p = b - np.outer(b @ axis, axis)
    return np.arctan2(np.cross(a_p, b_p) @ axis, np.einsum("ij,ij->i", a_p, b_p))


def _rotated(axis: np.ndarray, angles: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors v (k, 3) turned by angles (k,) rad about the unit axis (Rodrigues)."""
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    return v * c + np.cross(axis, v) * s + np.outer(v @ axis, axis) * (1 - c)


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _whole_turns(angles: np.ndarray, reference: float, lower: float, upper: float) -> float:
    """The multiple of 2 pi to add to a continuous run of angles (rad) so that it starts nearest the
    reference among the shifts that keep the whole run inside [lower, upper] (nearest overall if none do)."""
    k0 = np.round((reference - angles[0]) / (2 * np.pi))
    shifts = 2 * np.pi * (k0 + np.arange(-3, 4))
    inside = [d for d in shifts if angles.min() + d >= lower and angles.max() + d <= upper]
    return float(min(inside or shifts, key=lambda d: abs(angles[0] + d - reference)))


def aligning_positioner(cell: Cell, table: str, normals: np.ndarray, s: np.ndarray, q_reference: np.ndarray,
                        tolerance: float = np.radians(1.0), tangents: np.ndarray | None = None,
                        margin: float = 0.0) -> np.ndarray:
    """Positioner joint values (k, 2) rad that point the build directions `normals` (k, 3, in the `table`
    frame) up within `tolerance` (rad) along a path at positions s (k,) m: branch by branch nearest the
    previous point (starting nearest q_reference (n_joints,)), the rotate angle the smoothest within its
    tolerance band, on the whole turn nearest q_reference that fits the joint limits. Where every normal
    lies along the rotate axis (a planar layer on a level table) the rotate angle is free: it stays at
    q_reference's, or with `tangents` (k, 3, the path's travel directions in the `table` frame) it turns the
    part so that the travel direction stays where it starts (a closed loop turned under a still tool), from
    the start angle nearest q_reference's that keeps the whole turn `margin` (rad) inside the limits."""
    chain = [f for f in cell.chain(table) if f.joint is not None]
    if len(chain) != 2:
        raise InvalidInput(f"{table}: a closed-form alignment needs a 2-axis positioner, found {len(chain)} axes")
    j1, j2 = chain[0].joint, chain[1].joint
    q0 = np.array(q_reference, dtype=float)
    q0[[j1, j2]] = 0.0
    R_W1 = cell.pose(q0, chain[0].name)[:3, :3]
    R_W2 = cell.pose(q0, chain[1].name)[:3, :3]
    R_WS = cell.pose(q0, table)[:3, :3]
    a = chain[0].axis / np.linalg.norm(chain[0].axis)
    b = R_W1.T @ R_W2 @ (chain[1].axis / np.linalg.norm(chain[1].axis))
    v = np.asarray(normals, dtype=float) @ (R_W1.T @ R_WS).T  # normals in the first axis' frame
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    w = R_W1.T @ np.array([0.0, 0.0, 1.0])
    k = len(v)

    # both branches of the intermediate vector c = Rot(b, q2) v = Rot(a, -q1) w: a.c = a.w, b.c = b.v, |c| = 1
    ab, axb = float(a @ b), np.cross(a, b)
    alpha = ((a @ w) - ab * (v @ b)) / (1.0 - ab * ab)
    beta = ((v @ b) - ab * (a @ w)) / (1.0 - ab * ab)
    gamma = np.sqrt(np.maximum(1.0 - alpha**2 - beta**2 - 2 * alpha * beta * ab, 0.0) / float(axb @ axb))
    tilts, rotates = [], []
    for sign in (1.0, -1.0):
        c = np.outer(alpha, a) + np.outer(beta, b) + np.outer(sign * gamma, axb)
        tilts.append(_angle_about(a, c, np.tile(w, (k, 1))))
        rotates.append(_angle_about(b, v, c))
    tilts, rotates = np.array(tilts), np.array(rotates)

    # follow the branch nearest the previous point (joint distance, the rotate unwrapped onto it)
    tilt_ref, rotate_prev = q_reference[j1], q_reference[j2]
    exact = np.empty(k)
    for i in range(k):
        rot = rotate_prev + _wrap(rotates[:, i] - rotate_prev)
        best = int(np.argmin(np.abs(tilts[:, i] - tilt_ref) + np.abs(rot - rotate_prev)))
        exact[i], tilt_ref, rotate_prev = rot[best], tilts[best, i], rot[best]

    # the smoothest rotate angle inside the band whose tilt error stays within the tolerance
    sin_theta = np.sqrt(np.maximum(1.0 - (v @ b) ** 2, 0.0))
    limit = BAND_SAFETY * np.sin(tolerance)
    band = np.where(sin_theta > limit, np.arcsin(np.minimum(1.0, limit / np.maximum(sin_theta, 1e-12))), np.inf)
    if k >= 3 and np.any(np.isfinite(band)):
        rotate = _smoothest_within(exact, band, np.asarray(s, dtype=float))
    elif np.any(np.isfinite(band)):
        rotate = exact
    elif tangents is None:  # every normal along the rotate axis: any rotate angle aligns; keep the reference's
        rotate = np.full(k, float(q_reference[j2]))
    else:  # ... or turn the part so the travel direction stays put (from any start: the nearest that fits)
        t = np.asarray(tangents, dtype=float) @ (R_W1.T @ R_WS).T  # in the first axis' frame, like v
        rotate = float(q_reference[j2]) + np.unwrap(_angle_about(b, t, np.tile(t[0], (k, 1))))
        low, high = cell.lower[j2] + margin - rotate.min(), cell.upper[j2] - margin - rotate.max()
        rotate = rotate + (float(np.clip(0.0, low, high)) if low <= high else 0.0)
    if tangents is None or np.any(np.isfinite(band)):
        rotate = rotate + _whole_turns(rotate, q_reference[j2], cell.lower[j2] + margin, cell.upper[j2] - margin)
    # with the rotate angle set, the tilt that brings each normal nearest to up
    tilt = _angle_about(a, _rotated(b, rotate, v), np.tile(w, (k, 1)))
    return np.clip(np.column_stack([tilt, rotate]), cell.lower[[j1, j2]] + margin, cell.upper[[j1, j2]] - margin)


def _smoothest_within(exact: np.ndarray, band: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The curve r (k,) rad nearest to having zero second derivative along s (m) with |r - exact| <= band
    (inf: free): min |D2 r|^2 + eps |r - exact|^2, a small QP (Clarabel, interior point)."""
    import clarabel

    k = len(exact)
    ds = np.diff(s)
    h0, h1 = ds[:-1], ds[1:]
    rows = np.repeat(np.arange(k - 2), 3)
    cols = (np.arange(k - 2)[:, None] + np.arange(3)).ravel()
    values = (2.0 / (h0 + h1))[:, None] * np.column_stack([1 / h0, -(1 / h0 + 1 / h1), 1 / h1])
    D2 = sp.csc_matrix((values.ravel() / np.abs(values).max(), (rows, cols)), shape=(k - 2, k))
    eps = 1e-8
    P = sp.triu(D2.T @ D2 + eps * sp.eye(k), format="csc")
    finite = np.flatnonzero(np.isfinite(band))
    box = sp.csc_matrix((np.ones(len(finite)), (np.arange(len(finite)), finite)), shape=(len(finite), k))
    A = sp.vstack([box, -box], format="csc")  # A r + slack = b, slack >= 0
    b = np.concatenate([exact[finite] + band[finite], band[finite] - exact[finite]])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solution = clarabel.DefaultSolver(P, -eps * exact, A, b, [clarabel.NonnegativeConeT(len(b))], settings).solve()
    r = np.array(solution.x)
    if str(solution.status) not in ("Solved", "AlmostSolved") or not np.all(np.isfinite(r)):
        return exact
    return np.clip(r, exact - band, exact + band)


def rotate_facing(cell: Cell, table: str, point: np.ndarray, q: np.ndarray, toward: np.ndarray) -> float:
    """The positioner's rotate angle (rad), within half a turn of q's, at which the part point `point` (3,,
    `table` frame) lies in the direction `toward` (3,, world) from the rotate axis (both seen across the
    axis; q's other joints kept). To the nearest 0.5 deg."""
    chain = [f for f in cell.chain(table) if f.joint is not None]
    if len(chain) != 2:
        raise InvalidInput(f"{table}: a closed-form alignment needs a 2-axis positioner, found {len(chain)} axes")
    rotate = chain[1].joint
    angles = q[rotate] + np.radians(np.arange(-180.0, 180.0, 0.5))
    Q = np.tile(np.asarray(q, dtype=float), (len(angles), 1))
    Q[:, rotate] = angles
    X_WS = cell.pose(Q, table)
    p = np.einsum("nij,j->ni", X_WS[:, :3, :3], np.asarray(point, dtype=float)) + X_WS[:, :3, 3]
    radial = p - p.mean(axis=0)  # the point's circle about the rotate axis, from its centre
    axis = np.cross(radial[0], radial[len(radial) // 4])
    if np.linalg.norm(axis) < 1e-12:  # the point lies on the rotate axis: every angle faces every way
        return float(q[rotate])
    axis /= np.linalg.norm(axis)
    across = lambda v: v - np.outer(v @ axis, axis)  # noqa: E731
    direction = across(np.asarray(toward, dtype=float)[None])[0]
    return float(angles[np.argmax(across(radial) @ direction / np.linalg.norm(across(radial), axis=1))])
