"""Baseline redundancy resolution (the published scan-n-print approach), for benchmarks.

Point by point along a layer:

1. the positioner S1 from the published closed form that turns the layer normal m (positioner TCP frame)
   to world +z (gravity is -z), on the in-limit branch closest to the previous point's S1 joints. Where m
   is vertical q2 is free and the previous q2 is kept; for vertical points at the START of a layer the
   "previous" q2 is that of the first tilted point (its branch closest to the seed), so the positioner
   does not swing up to 90 deg between the first two points;
2. the welding robot R1 from Drake inverse kinematics: the torch TCP on the point, the torch orientation
   FIXED in world (torch z axis straight down, a constant roll about world z), seeded from the previous
   point's solution.

No optimisation along the path: this is what the NLP resolver in this package is measured against.
The published closed form leaves every normal 0.128 deg off vertical on the reference cell (its S1 base is
not exactly Rz(-90 deg) Ry(-15 deg)); that is inside the 0.2 deg accepted, so it is used as is unless a
tighter `align_tol_deg` asks for the numerical refinement (`refine_alignment`).

Torch orientation convention (`roll_deg`): R_WT = Rz(roll) @ diag(-1, 1, -1), i.e. torch z = -z_W and,
at roll 0, torch x = -x_W (torch y = +y_W); a positive roll turns the torch x axis from -x_W towards -y_W
(right-handed about +z_W). The torch x axis points from the contact tip back towards the R1 wrist, so roll 0
is the natural posture with the positioner in front of R1 (+x_W). (A reference with torch x = +x_W would
put the wrist beyond the torch tip: at the home positioner pose, rolls of about -60..0 deg in that
convention found no IK solution from 60 random seeds.)

IK accuracy: Drake's orientation constraint is trace(R_AB) >= 1 + 2 cos(theta_bound); near theta = 0 its
value changes with theta^2 and its gradient vanishes, so with SNOPT's default feasibility tolerance (1e-6)
the torch ends up to ~2e-3 rad off the target (bound 1e-4 rad), and tightening SNOPT's tolerance (1e-9,
1e-10) makes it stall (info 41) on most points. So the Drake solution is polished by Newton steps on the 6x6 pose Jacobian of R1
(Drake FK and Jacobian on the same context, 1-3 steps, to 1e-10 m / rad); if a polish step would leave the
joint limits or not converge, the Drake solution is kept as it is.
"""

from __future__ import annotations

import weakref

import numpy as np

from ..cell.drake_plant import DrakeCell, build_drake_cell
from ..cell.model import Cell
from ..errors import InvalidInput, Unreachable
from ..paths import JointPath
from ..slicing.layer import Layer
from ..units import MM

TILT_OFFSET = np.radians(15.0)  # rad: the nominal base tilt folded into the published closed form
VERTICAL_TOL = 1e-4  # |m_xy| of a unit normal (~ tilt, rad) below which it counts as vertical: q2 free
# (kept from the previous point; the alignment error this leaves is < 0.006 deg)
REFINE_DAMPING = 0.05  # rad per rad: joint-change penalty of the optional S1 refinement (refine_alignment)
POSITION_TOL = 1e-5  # m: half-width of the IK position box
ORIENTATION_TOL = 1e-4  # rad: IK orientation bound
POLISH_TOL, POLISH_ITERS = 1e-10, 6  # m and rad; Newton polish of the IK solution (module docstring)
TORCH_FRAME, TABLE_FRAME = "R1.torch", "S1.tcp"

_drake_cache: "weakref.WeakKeyDictionary[Cell, tuple]" = weakref.WeakKeyDictionary()


def torch_orientation(roll_deg: float = 0.0) -> np.ndarray:
    """R_WT (3x3) of the fixed torch orientation: z down, x along (-cos roll, -sin roll, 0) in world."""
    r = np.radians(roll_deg)
    c, s = np.cos(r), np.sin(r)
    return np.array([[-c, -s, 0.0], [-s, c, 0.0], [0.0, 0.0, -1.0]])


def closed_form_branches(m: np.ndarray, q2_hint: float) -> list[tuple[float, float]]:
    """Every (q1, q2) (rad) of the published closed form for unit "up" m (positioner TCP frame).

    q2 = atan2(m_y, m_x) + k pi (for a vertical m: q2_hint + k pi), q1 = atan2(m_x cos q2 + m_y sin q2, m_z)
    - 15 deg. (Odd k is the mirrored branch: there q1 = -(q1_0 + 15 deg) - 15 deg.) k in -4..4; the caller
    filters by joint limits.
    """
    m = np.asarray(m, dtype=float)
    q2_0 = q2_hint if np.hypot(m[0], m[1]) < VERTICAL_TOL else np.arctan2(m[1], m[0])
    branches = []
    for k in range(-4, 5):
        q2 = q2_0 + k * np.pi
        q1 = np.arctan2(m[0] * np.cos(q2) + m[1] * np.sin(q2), m[2]) - TILT_OFFSET
        branches.append((float(q1), float(q2)))
    return branches


def up_error(cell: Cell, q: np.ndarray, m: np.ndarray) -> float:
    """Angle (rad) between world +z and the positioner-TCP vector m mapped to world at joints q (14,)."""
    up = cell.pose(q, TABLE_FRAME)[:3, :3] @ m
    return float(np.arccos(np.clip(up[2] / np.linalg.norm(up), -1.0, 1.0)))


def refine_alignment(cell: Cell, q: np.ndarray, m: np.ndarray, *, iters: int = 20) -> np.ndarray:
    """Gauss-Newton on the two S1 joints: min |(R_WS(q) m)_xy|^2 + REFINE_DAMPING^2 |q_S1 - q_S1,start|^2.

    d(R m)/dq_j = w_j x (R m), w_j the joint's world axis (angular rows of the geometric Jacobian). The
    damping term keeps q2 from swinging where m is near the table axis (there q2 hardly moves m; the
    reference cell cannot align the table axis itself better than 0.066 deg). Returns a corrected copy (14,).
    """
    s1 = list(cell.group("S1").indices)
    q = np.array(q, dtype=float)
    start = q[s1].copy()
    for _ in range(iters):
        up = cell.pose(q, TABLE_FRAME)[:3, :3] @ m
        W = cell.jacobian(q, TABLE_FRAME)[:3, s1]
        J = np.vstack([np.cross(W.T, up).T[:2], REFINE_DAMPING * np.eye(2)])
        r = np.r_[up[:2], REFINE_DAMPING * (q[s1] - start)]
        step = np.linalg.lstsq(J, r, rcond=None)[0]
        q[s1] -= step
        if np.abs(step).max() < 1e-12:
            break
    return q


def positioner_joints(
    cell: Cell, m: np.ndarray, q_prev: np.ndarray, *, align_tol: float = np.radians(0.2)
) -> np.ndarray:
    """S1 joints (2,) rad for layer normal m: the in-limit closed-form branch closest to q_prev (14,).

    If the closed form leaves m more than `align_tol` (rad) from world +z on this cell (its base is not
    exactly Rz(-90 deg) Ry(-15 deg)), the joints are refined (`refine_alignment`) and the refinement kept
    if it stays in the limits and aligns better. Raises `Unreachable` if no branch is inside the S1 limits.
    """
    s1 = list(cell.group("S1").indices)
    prev = q_prev[s1]
    lo, hi = cell.lower[s1], cell.upper[s1]
    candidates = [np.array(b) for b in closed_form_branches(m, prev[1])]
    inside = [b for b in candidates if np.all(b >= lo) and np.all(b <= hi)]
    if not inside:
        raise Unreachable(f"no closed-form S1 branch inside the limits for normal {np.round(m, 4).tolist()}")
    q = np.array(q_prev, dtype=float)
    q[s1] = min(inside, key=lambda b: float(np.linalg.norm(b - prev)))
    error = up_error(cell, q, m)
    if error > align_tol:
        refined = refine_alignment(cell, q, m)
        if np.all(refined[s1] >= lo) and np.all(refined[s1] <= hi) and up_error(cell, refined, m) < error:
            q = refined
    return q[s1]


def _drake(cell: Cell):
    """The cell's Drake plant and one plant context, built once per cell and reused."""
    entry = _drake_cache.get(cell)
    if entry is None:
        drake: DrakeCell = build_drake_cell(cell)
        diagram_context = drake.diagram.CreateDefaultContext()
        plant_context = drake.plant.GetMyMutableContextFromRoot(diagram_context)
        entry = (drake, diagram_context, plant_context)  # the diagram context owns the plant context
        _drake_cache[cell] = entry
    return entry[0], entry[2]


def polish_pose(
    drake: DrakeCell, plant_context, q: np.ndarray, p_WT: np.ndarray, R_WT: np.ndarray, moving: list[int]
) -> tuple[bool, np.ndarray]:
    """Newton steps on joints `moving` (6 for R1) so the torch pose is (p_WT, R_WT) to POLISH_TOL (m, rad).

    Residual (rotation vector of R_WT(q) R_WT^T (small-angle vee), p_WT(q) - p_WT), Jacobian = the torch
    frame's spatial-velocity Jacobian in world. Returns (converged inside the cell's limits, 14-vector).
    """
    from pydrake.multibody.tree import JacobianWrtVariable

    plant, cell = drake.plant, drake.cell
    torch, world = drake.frames[TORCH_FRAME], plant.world_frame()
    cols = drake.drake_index[moving]
    q = np.array(q, dtype=float)
    for _ in range(POLISH_ITERS + 1):
        plant.SetPositions(plant_context, drake.to_drake_positions(q))
        X = plant.CalcRelativeTransform(plant_context, world, torch)
        E = X.rotation().matrix() @ R_WT.T
        r = np.r_[0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]]), X.translation() - p_WT]
        if np.abs(r).max() < POLISH_TOL:
            return bool(cell.within_limits(q)), q
        J = plant.CalcJacobianSpatialVelocity(
            plant_context, JacobianWrtVariable.kQDot, torch, np.zeros(3), world, world
        )[:, cols]
        q[moving] -= np.linalg.solve(J, r)
    return False, q


def solve_torch_ik(
    drake: DrakeCell, plant_context, q_guess: np.ndarray, p_WT: np.ndarray, R_WT: np.ndarray, moving: list[int]
) -> tuple[bool, np.ndarray]:
    """One Drake IK: torch TCP at p_WT (m, box +-POSITION_TOL), orientation R_WT (within ORIENTATION_TOL rad).

    Only the cell joints in `moving` are free; every other joint is fixed at q_guess (bounds equal). Joint
    limits from the plant; SNOPT (default options) from q_guess; then `polish_pose`. Returns (success,
    14-vector in cell order).
    """
    from pydrake.math import RotationMatrix
    from pydrake.multibody.inverse_kinematics import InverseKinematics
    from pydrake.solvers import Solve

    plant = drake.plant
    ik = InverseKinematics(plant, plant_context, with_joint_limits=True)
    torch, world = drake.frames[TORCH_FRAME], plant.world_frame()
    ik.AddPositionConstraint(torch, np.zeros(3), world, p_WT - POSITION_TOL, p_WT + POSITION_TOL)
    ik.AddOrientationConstraint(world, RotationMatrix(R_WT), torch, RotationMatrix(), ORIENTATION_TOL)
    q_vars = ik.q()
    fixed = [j for j in range(len(q_guess)) if j not in set(moving)]
    ik.prog().AddBoundingBoxConstraint(q_guess[fixed], q_guess[fixed], q_vars[drake.drake_index[fixed]])
    result = Solve(ik.prog(), drake.to_drake_positions(q_guess))
    if not result.is_success():
        return False, q_guess
    q = np.asarray(result.GetSolution(q_vars))[drake.drake_index]
    q[fixed] = q_guess[fixed]  # equal bounds: already so up to round-off
    converged, q_polished = polish_pose(drake, plant_context, q, p_WT, R_WT, moving)
    return True, (q_polished if converged else q)


def resolve_weld_baseline(
    layer: Layer, cell: Cell, q_seed: np.ndarray, *, roll_deg: float = 0.0, align_tol_deg: float = 0.2
) -> JointPath:
    """Joint path of R1 + S1 along `layer` by the published point-by-point method (see module docstring).

    layer: points/normals in the positioner TCP frame (m). q_seed (14,) rad: the first point's IK seed and
    S1 branch reference; R2 stays at q_seed's values. roll_deg: fixed torch roll about world z (deg, see
    `torch_orientation`). align_tol_deg: allowed closed-form gravity-alignment error (deg) before the S1
    joints are refined numerically (default 0.2 deg: the published closed form is used as is on the
    reference cell, whose error is 0.128 deg at every normal).
    Returns JointPath(kind="weld", layer=layer.index, s=layer.arclength, q (n, 14) rad, groups=("R1", "S1")).
    Raises `Unreachable` naming the layer, the point and the target (mm) when S1 or the IK fails.
    """
    q_seed = np.asarray(q_seed, dtype=float)
    if q_seed.shape != (cell.n_joints,) or not np.all(np.isfinite(q_seed)):
        raise InvalidInput(f"layer {layer.index}: q_seed must be a finite ({cell.n_joints},) vector, got {q_seed.shape}")
    if not cell.within_limits(q_seed):
        raise InvalidInput(f"layer {layer.index}: q_seed is outside the joint limits")
    drake, plant_context = _drake(cell)
    r1, s1 = list(cell.group("R1").indices), list(cell.group("S1").indices)
    R_WT = torch_orientation(roll_deg)
    align_tol = np.radians(align_tol_deg)

    def s1_joints(i: int, q_ref: np.ndarray) -> np.ndarray:
        try:
            return positioner_joints(cell, layer.normals[i], q_ref, align_tol=align_tol)
        except Unreachable as err:
            raise Unreachable(f"layer {layer.index}, point {i}: {err}") from None

    # Leading vertical normals: take q2 from the first tilted point (q2 is free where m is vertical).
    q_prev = q_seed.copy()
    tilted = np.flatnonzero(np.hypot(layer.normals[:, 0], layer.normals[:, 1]) >= VERTICAL_TOL)
    if len(tilted) and tilted[0] > 0:
        q_prev[s1[1]] = s1_joints(int(tilted[0]), q_seed)[1]

    out = np.empty((len(layer.points), cell.n_joints))
    for i, p_S in enumerate(layer.points):
        q = q_prev.copy()
        q[s1] = s1_joints(i, q_prev)
        X_WS = cell.pose(q, TABLE_FRAME)
        p_WT = X_WS[:3, :3] @ p_S + X_WS[:3, 3]
        ok, q_sol = solve_torch_ik(drake, plant_context, q, p_WT, R_WT, r1)
        if not ok:
            raise Unreachable(
                f"layer {layer.index}, point {i}: R1 IK failed for the torch at "
                f"({p_WT[0] / MM:.1f}, {p_WT[1] / MM:.1f}, {p_WT[2] / MM:.1f}) mm in world, roll {roll_deg:g} deg"
            )
        out[i] = q_sol
        q_prev = q_sol
    return JointPath(kind="weld", layer=layer.index, s=layer.arclength, q=out, groups=("R1", "S1"))
