"""Gravity-aligned redundancy resolution with CasADi/IPOPT: tool paths -> joint paths.

Weld (R1 + S1, 8 dof): the torch TCP on the path relative to the part, the torch axis along gravity and the
local build direction against gravity (each within a tolerance), joint limits with a margin, joint speeds
within their limits at the commanded torch speed; the free roll about the torch axis and what the
positioner leaves are spent on smooth joint motion, alignment and distance from the joint limits.
Scan (R2 + S1, or R2 alone on a given positioner motion): the scanner at its standoff on the layer normal,
looking along it, its laser line across the bead (cells with a scanning robot only).
One solver per problem shape, reused and warm-started layer to layer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import ClassVar, NamedTuple, Optional

import casadi as ca
import numpy as np

from ..cell.model import Cell
from ..errors import InvalidInput, Unreachable, raise_if_interrupted
from ..paths import JointPath
from ..toolpaths import ScanPath, ToolPath, WeldPath
from ..units import MM_PER_M
from .alignment import aligning_positioner, rotate_facing
from .problem import NLP, Term, build_nlp
from .settings import ResolutionSettings

RESIDUAL_MM_PER_M = 1e3  # the tool position rows are in mm (conditioning); their violations are reported in mm


@dataclass(frozen=True, eq=False)
class Resolution:
    """A solved joint path and how the solve went."""

    path: JointPath
    iterations: int
    solve_time: float  # s
    status: str
    max_position_error: float  # m
    max_axis_error_deg: float
    max_normal_error_deg: float
    shape_key: tuple = ()
    tangents: Optional[np.ndarray] = field(default=None, repr=False)  # the tool path's travel directions
    x: Optional[np.ndarray] = field(default=None, repr=False)  # solver primal and dual, for warm starts
    lam_x: Optional[np.ndarray] = field(default=None, repr=False)
    lam_g: Optional[np.ndarray] = field(default=None, repr=False)
    cost: float = float("nan")  # the NLP's objective at the solution


class PathErrors(NamedTuple):
    """The independent numpy check of a joint path against its tool path (worst point of each)."""

    position: float  # m, tool point from its target
    axis_deg: float  # torch axis from gravity (weld), scanner view axis from the normal (scan)
    normal_deg: float  # build direction from world up (weld; 0 for a scan)


@dataclass(frozen=True)
class Arm:
    """The robot that moves a tool along a path: its group, joint indices and tool frame."""

    group: str
    joints: tuple[int, ...]
    tool: str

    @classmethod
    def of(cls, cell: Cell, group, tool: str) -> "Arm":
        return cls(group.name, tuple(group.indices), _tool_frame(cell, group, tool))


@dataclass(frozen=True)
class MotionRole:
    """What one kind of path asks of the arm that follows it: where the tool point goes, how the tool is
    oriented there (NLP rows, alignment costs, the independent numpy check) and which joints rest where.
    One object per kind (`WeldRole`, `ScanRole`), chosen once in the Resolver; nothing else branches on
    the kind."""

    arm: Arm
    kind: ClassVar[str]
    path_type: ClassVar[type]
    aligns_positioner: ClassVar[bool] = False  # warm starts take the positioner motion in closed form
    symmetric_roll: ClassVar[bool] = False  # the tool is the same turned half a turn about its axis

    def tool_x(self, normal: np.ndarray, tangent: np.ndarray) -> Optional[np.ndarray]:
        """The direction (3,) the tool's x axis should take at a path point of this normal and travel
        direction (None: any turn about the tool axis will do): for seeding, not a constraint."""
        return None

    def standoff(self, path: ToolPath) -> float:
        """Tool point above the path point along its normal (m)."""
        raise NotImplementedError

    def target(self, path: ToolPath) -> np.ndarray:
        """(n, 3) m: the tool point's targets in the part frame."""
        raise NotImplementedError

    def target_row(self, point, normal, standoff):
        """The tool point's target at one path point (CasADi; standoff a parameter)."""
        raise NotImplementedError

    def orientation(self, X_WT, R_WS, normal, tangent) -> tuple[tuple, object]:
        """At one path point: the rows of each orientation constraint (in `orientation_terms` order) and the
        4 alignment cost rows, from the tool pose in world and the part's rotation."""
        raise NotImplementedError

    def orientation_terms(self, rows: list, settings: ResolutionSettings) -> list[Term]:
        """The orientation constraints, from their rows stacked over the path points."""
        raise NotImplementedError

    def orientation_errors(self, X_WT: np.ndarray, n_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) deg each: the axis error and the build direction error, from the tool poses (n, 4, 4) and the
        normals in world (n, 3)."""
        raise NotImplementedError

    def positioner_rest_weight(self, settings: ResolutionSettings) -> float:
        """Weight of the positioner's rest posture (the parameter `rest` of a solve)."""
        return 0.0

    def check(self, cell: Cell, table: str, path: ToolPath, Q: np.ndarray) -> PathErrors:
        """Independent numpy check of joint values Q (n, n_joints) along the path."""
        X_WS = cell.pose(Q, table)
        X_WT = cell.pose(Q, self.arm.tool)
        n_W = np.einsum("nij,nj->ni", X_WS[:, :3, :3], path.normals)
        axis_err, normal_err = self.orientation_errors(X_WT, n_W)
        p_ST = np.einsum("nji,nj->ni", X_WS[:, :3, :3], X_WT[:, :3, 3] - X_WS[:, :3, 3])
        return PathErrors(float(np.linalg.norm(p_ST - self.target(path), axis=1).max()), float(axis_err.max()),
                          float(normal_err.max()))


@dataclass(frozen=True)
class WeldRole(MotionRole):
    """The torch on the path point, its axis along gravity and the build direction against it."""

    kind: ClassVar[str] = "weld"
    path_type: ClassVar[type] = WeldPath
    aligns_positioner: ClassVar[bool] = True

    def standoff(self, path: WeldPath) -> float:
        return 0.0

    def target(self, path: WeldPath) -> np.ndarray:
        return path.points

    def target_row(self, point, normal, standoff):
        return point

    def orientation(self, X_WT, R_WS, normal, tangent) -> tuple[tuple, object]:
        n_W = ca.mtimes(R_WS, normal)
        # torch z axis, world z component (want -1); build direction, world z component (want 1)
        return (X_WT[2, 2], n_W[2]), ca.vertcat(X_WT[0, 2], X_WT[1, 2], n_W[0], n_W[1])

    def orientation_terms(self, rows: list, settings: ResolutionSettings) -> list[Term]:
        axis, up = rows
        cos_torch = np.cos(np.radians(settings.torch_tolerance_deg))
        cos_grav = np.cos(np.radians(settings.gravity_tolerance_deg))
        return [Term("torch axis along gravity", axis, -1.0, -cos_torch, 1, "(cos)"),
                Term("build direction against gravity", up, cos_grav, 1.0, 1, "(cos)")]

    def orientation_errors(self, X_WT: np.ndarray, n_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        axis_err = np.degrees(np.arccos(np.clip(-X_WT[:, 2, 2], -1, 1)))
        return axis_err, np.degrees(np.arccos(np.clip(n_W[:, 2], -1, 1)))


@dataclass(frozen=True)
class ScanRole(MotionRole):
    """The scanner at its standoff on the normal, looking along it, its laser line across the bead; the
    positioner near where the weld left it."""

    kind: ClassVar[str] = "scan"
    path_type: ClassVar[type] = ScanPath
    symmetric_roll: ClassVar[bool] = True  # the laser line either way round measures the same profile

    def standoff(self, path: ScanPath) -> float:
        return path.standoff

    def target(self, path: ScanPath) -> np.ndarray:
        return path.points + path.standoff * path.normals

    def target_row(self, point, normal, standoff):
        return point + standoff * normal

    def orientation(self, X_WT, R_WS, normal, tangent) -> tuple[tuple, object]:
        z_S = ca.mtimes(R_WS.T, X_WT[:3, 2])  # scanner view axis in the part frame
        x_S = ca.mtimes(R_WS.T, X_WT[:3, 0])  # laser line direction in the part frame
        # view axis along -normal (want -1), laser line across the travel direction (want 0)
        return (ca.dot(z_S, normal), ca.dot(x_S, tangent)), ca.vertcat(z_S + normal, ca.dot(x_S, tangent))

    def orientation_terms(self, rows: list, settings: ResolutionSettings) -> list[Term]:
        view, line = rows
        cos_view = np.cos(np.radians(settings.scan_view_tolerance_deg))
        sin_line = np.sin(np.radians(settings.scan_line_tolerance_deg))
        return [Term("scanner looking along the normal", view, -1.0, -cos_view, 1, "(cos)"),
                Term("laser line across the bead", line, -sin_line, sin_line, 1, "(sin)")]

    def orientation_errors(self, X_WT: np.ndarray, n_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        axis_err = np.degrees(np.arccos(np.clip(-np.einsum("ni,ni->n", X_WT[:, :3, 2], n_W), -1, 1)))
        return axis_err, np.zeros(len(X_WT))

    def positioner_rest_weight(self, settings: ResolutionSettings) -> float:
        return settings.scan_positioner_rest_weight

    def tool_x(self, normal: np.ndarray, tangent: np.ndarray) -> np.ndarray:
        return np.cross(normal, tangent)  # the laser line across the bead


ROLES = (WeldRole, ScanRole)


def _required(cell: Cell, role: str):
    group = cell.role_group(role)
    if group is None:
        raise InvalidInput(f"{cell.source}: cell {cell.name!r} needs a group with role {role!r}")
    return group


def _tool_frame(cell: Cell, group, tool: str) -> str:
    name = f"{group.name}.{tool}"
    if name not in cell.frame_specs:
        raise InvalidInput(f"{cell.source}: cell {cell.name!r}: group {group.name} has no frame {name!r}")
    return name


def wrist_spheres(cell: Cell, group: str) -> list[tuple[str, np.ndarray, float]]:
    """Spheres (frame, centre in that frame (m), radius (m)) covering the collision boxes of a group's last
    three links and its tools: coarse proxies of where two arms can meet, made from the cell's own shapes."""
    g = cell.group(group)
    links = {spec.link for spec in cell.frame_specs.values() if spec.joint in list(g.indices)[-3:]}
    spheres = []
    for shape in cell.shapes:
        if shape.link not in links or shape.kind != "box":
            continue
        size = np.asarray(shape.size)
        axis = int(np.argmax(size))
        others = np.delete(size, axis)
        k = max(1, int(np.ceil(size[axis] / others.max())))
        radius = float(np.sqrt((others[0] / 2) ** 2 + (others[1] / 2) ** 2 + (size[axis] / (2 * k)) ** 2))
        for i in range(k):
            p = np.zeros(3)
            p[axis] = -size[axis] / 2 + size[axis] * (i + 0.5) / k
            spheres.append((shape.frame, (shape.X_FG @ np.r_[p, 1.0])[:3], radius))
    return spheres


class _Shape:
    """A built NLP and its IPOPT solvers for one (kind, n points, moving joints) shape: `solver` for cold
    starts and `warm_solver` (primal-dual warm start), each built on first use (a build costs ~0.5-1 s)."""

    def __init__(self, nlp: NLP, moving: list[int], fixed: list[int], n: int, settings: ResolutionSettings):
        self.nlp, self.moving, self.fixed, self.n = nlp, moving, fixed, n
        self.options = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.max_iter": settings.max_iterations,
            "ipopt.tol": 1e-6,
            "ipopt.acceptable_tol": 1e-4,
            "ipopt.acceptable_iter": 3,
            "ipopt.acceptable_constr_viol_tol": 1e-5,
            "ipopt.mu_strategy": "adaptive",
            "ipopt.sb": "yes",
        }
        # (no mu_init: with the adaptive barrier strategy IPOPT reads it in monotone mode only)
        self.warm_options = {**self.options, "ipopt.warm_start_init_point": "yes",
                             "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_bound_frac": 1e-9,
                             "ipopt.warm_start_slack_bound_push": 1e-9, "ipopt.warm_start_slack_bound_frac": 1e-9,
                             "ipopt.warm_start_mult_bound_push": 1e-9}
        self.g_function = ca.Function("g", [nlp.x, nlp.p], [nlp.g])
        self._solvers: dict[str, object] = {}
        self.build_time = 0.0

    def _solver(self, name: str, options: dict):
        if name not in self._solvers:
            t0 = time.perf_counter()
            problem = {"x": self.nlp.x, "p": self.nlp.p, "f": self.nlp.cost, "g": self.nlp.g}
            self._solvers[name] = ca.nlpsol(name, "ipopt", problem, options)
            self.build_time += time.perf_counter() - t0
        return self._solvers[name]

    @property
    def solver(self):
        return self._solver("resolve", self.options)

    @property
    def warm_solver(self):
        return self._solver("resolve_warm", self.warm_options)


# what a user can change when a constraint cannot be met (by the constraint's name, first words)
WHAT_CHANGES_IT = {
    "tool position": "the point is out of reach: the part's placement (placement.offset_mm / yaw_deg) or the cell",
    "torch axis along gravity": "a larger planning.torch_tolerance_deg would change it",
    "build direction against gravity": "a larger planning.gravity_tolerance_deg (or a gentler lean) would change it",
    "scanner looking along the normal": "another process.scan_standoff_mm (65-125) or the placement would change it",
    "laser line across the bead": "another process.scan_standoff_mm or the placement would change it",
    "joint velocity limit": ("a slower process.torch_speed_mm_s / scan_speed_mm_s, a larger corner_deviation_ratio "
                             "or a stop_turn_deg (part file) would change it"),
    "separation of the arms": "another process.scan_standoff_mm or the placement would change it",
}


def _what_changes_it(term_name: str) -> str:
    return next((hint for name, hint in WHAT_CHANGES_IT.items() if term_name.startswith(name)),
                "the placement (placement.offset_mm / yaw_deg) would change it")


def wrist_twin(cell: Cell, arm: Arm, q: np.ndarray) -> Optional[np.ndarray]:
    """The configuration with the arm's wrist on its other branch (R + pi, -B, T + pi, each turned by the sign
    that stays within the limits) if it gives the same tool pose, else None."""
    r, b, t = arm.joints[-3:]
    twin = np.asarray(q, dtype=float).copy()
    twin[b] = -twin[b]
    for j in (r, t):
        turned = [twin[j] + d for d in (np.pi, -np.pi) if cell.lower[j] <= twin[j] + d <= cell.upper[j]]
        if not turned:
            return None
        twin[j] = min(turned, key=abs)
    if not (cell.lower[b] <= twin[b] <= cell.upper[b]):
        return None
    if not np.allclose(cell.pose(twin, arm.tool), cell.pose(q, arm.tool), atol=1e-9):
        return None
    return twin


CHUNK = 9  # points per chunk of a continued cold-start guess
SEPARATION_STRIDE = 8  # arm separation is constrained at every 8th path point (the arms move slowly)


def rolled_half_turn(cell: Cell, role: "MotionRole", q: np.ndarray) -> Optional[np.ndarray]:
    """q with the arm's last axis turned half a turn (towards the middle of its range), where the role's
    tool is the same either way round about its axis (a laser line: `symmetric_roll`); else None."""
    if not role.symmetric_roll:
        return None
    last = role.arm.joints[-1]
    middle = (cell.lower[last] + cell.upper[last]) / 2
    turned = q.copy()
    turned[last] += -np.pi if q[last] > middle else np.pi
    return turned if cell.lower[last] <= turned[last] <= cell.upper[last] else None


def continued(resolution: "Resolution", overlap: int = 1) -> "Resolution":
    """A resolution to warm-start the next chunk from: its motion continued past its end, `overlap` samples
    of it shared with the next chunk. Its multipliers are reused as they are."""
    x = resolution.x.reshape(len(resolution.path.q), -1)
    step = (x[-1] - x[0]) / (len(x) - 1)
    x_next = x[len(x) - overlap] + step * np.arange(len(x))[:, None]
    return replace(resolution, x=x_next.ravel(), tangents=None)


def repeated(resolution: "Resolution") -> "Resolution":
    """A resolution to warm-start the next window of a periodic motion from (the next turn of a helix): its
    motion played again from its end, shifted by its net change. Its multipliers are reused as they are."""
    x = resolution.x.reshape(len(resolution.path.q), -1)
    return replace(resolution, x=(x + (x[-1] - x[0])).ravel(), tangents=None)


class Resolver:
    """Resolves weld and scan paths on one cell. Keeps one solver per problem shape (reuse across layers).

    The cell needs a weld robot and a positioner; a scanning robot is optional (a weld-only cell resolves
    welds only, and asking it for a scan raises NoScanner)."""

    def __init__(self, cell: Cell, settings: ResolutionSettings = ResolutionSettings()):
        self.cell, self.settings = cell, settings
        self.roles: dict[str, MotionRole] = {"weld": WeldRole(Arm.of(cell, _required(cell, "weld"), "torch"))}
        scanner = cell.role_group("scan")
        if scanner is not None:  # optional: a weld-only cell has none
            self.roles["scan"] = ScanRole(Arm.of(cell, scanner, "scanner"))
        positioner = _required(cell, "positioner")
        self.positioner_joints = list(positioner.indices)
        self.table = _tool_frame(cell, positioner, "tcp")
        self._shapes: dict[tuple, _Shape] = {}
        self._nlp_build_time = 0.0

    @property
    def arms(self) -> dict[str, Arm]:
        """The arm of each path kind the cell can follow ("weld", and "scan" on a cell with a scanner)."""
        return {kind: role.arm for kind, role in self.roles.items()}

    def role(self, kind: str) -> MotionRole:
        """The role of a path kind; NoScanner for "scan" on a cell without a scanning robot."""
        if kind not in self.roles:
            self.cell.scanner_group(f"resolving a {kind} path")
        return self.roles[kind]

    def role_of(self, path: ToolPath) -> MotionRole:
        """The role that follows this path, by its type (WeldPath: "weld", ScanPath: "scan")."""
        kind = next((role.kind for role in ROLES if isinstance(path, role.path_type)), None)
        if kind is None:
            raise InvalidInput(f"no resolver role follows a {type(path).__name__} (a WeldPath or a ScanPath)")
        return self.role(kind)

    @property
    def build_time(self) -> float:
        """Seconds spent building NLPs and their solvers so far."""
        return self._nlp_build_time + sum(shape.build_time for shape in self._shapes.values())

    # ----- problem construction -----
    def _shape(self, kind: str, n: int, positioner_free: bool = True) -> _Shape:
        key = (kind, n, positioner_free)
        if key not in self._shapes:
            t0 = time.perf_counter()
            nlp, moving, fixed = self.build(kind, n, positioner_free)
            self._shapes[key] = _Shape(nlp, moving, fixed, n, self.settings)
            self._nlp_build_time += time.perf_counter() - t0
        return self._shapes[key]

    def build(self, kind: str, n: int, positioner_free: bool = True) -> tuple[NLP, list[int], list[int]]:
        """The inspectable NLP of a weld or scan path of n points (the `build_` twin of `resolve_*`)."""
        cell, st, role = self.cell, self.settings, self.role(kind)
        moving = list(role.arm.joints) + (self.positioner_joints if positioner_free else [])
        fixed = [j for j in range(cell.n_joints) if j not in moving]
        nm, nf = len(moving), len(fixed)
        X = ca.SX.sym("q", nm, n)
        P_points = ca.SX.sym("points", 3, n)
        P_normals = ca.SX.sym("normals", 3, n)
        P_tangents = ca.SX.sym("tangents", 3, n)
        P_dt = ca.SX.sym("dt", 1, n - 1)
        P_fixed = ca.SX.sym("fixed", nf, n)  # parked groups, or the given positioner motion
        P_prev = ca.SX.sym("q_prev", nm, 1)
        P_standoff = ca.SX.sym("standoff")
        P_continuity = ca.SX.sym("continuity_weight")
        P_rest = ca.SX.sym("q_rest", nm, n)  # postures to stay near along the path, per joint weight below
        P_rest_weight = ca.SX.sym("rest_weight", nm, 1)
        P_still_weight = ca.SX.sym("still_weight", nm, 1)  # joints that should not move along the path
        params = [P_points, P_normals, P_tangents, P_dt, P_fixed, P_prev, P_standoff, P_continuity, P_rest,
                  P_rest_weight, P_still_weight]

        Sm = np.zeros((cell.n_joints, nm))
        Sm[moving, range(nm)] = 1.0
        Sf = np.zeros((cell.n_joints, nf))
        Sf[fixed, range(nf)] = 1.0
        Q = ca.mtimes(ca.DM(Sm), X) + ca.mtimes(ca.DM(Sf), P_fixed)  # (n_joints, n)

        f_tool = cell.casadi_pose(role.arm.tool).map(n)
        f_table = cell.casadi_pose(self.table).map(n)
        X_WT = f_tool(Q)  # 4 x 4n
        X_WS = f_table(Q)

        pos, orientation, align = [], [], []
        for i in range(n):
            T = X_WT[:, 4 * i : 4 * i + 4]
            S = X_WS[:, 4 * i : 4 * i + 4]
            R_WS, p_WS = S[:3, :3], S[:3, 3]
            p_ST = ca.mtimes(R_WS.T, T[:3, 3] - p_WS)  # tool point in the part frame
            target = role.target_row(P_points[:, i], P_normals[:, i], P_standoff)
            pos.append(RESIDUAL_MM_PER_M * (p_ST - target))
            rows, alignment = role.orientation(T, R_WS, P_normals[:, i], P_tangents[:, i])
            orientation.append(rows)
            align.append(alignment)

        vmax = ca.DM(cell.max_velocity[moving])
        dq = X[:, 1:] - X[:, :-1]
        speed_use = dq / ca.mtimes(vmax * st.velocity_derate, P_dt)  # fraction of the derated limit
        ddq = X[:, 2:] - 2 * X[:, 1:-1] + X[:, :-2]
        dt_mid = (P_dt[:, 1:] + P_dt[:, :-1]) / 2
        accel = ddq / ca.mtimes(vmax, dt_mid)
        lower, upper = cell.lower[moving], cell.upper[moving]
        centre, half = (lower + upper) / 2, (upper - lower) / 2
        centering = (X - ca.DM(centre)) / ca.DM(half)

        constraints = [Term("tool position", ca.vertcat(*pos), 0.0, 0.0, 3, "mm", 1.0)]
        constraints += role.orientation_terms([ca.vertcat(*rows) for rows in zip(*orientation)], st)
        constraints.append(Term("joint velocity limit", ca.vec(speed_use), -1.0, 1.0, nm, "of limit",
                                along="segments", odd=True))
        others = [other.arm for other in self.roles.values() if other is not role]
        if st.separation_margin_mm is not None and others:  # two arms side by side (none to keep apart from: none)
            constraints.append(self._separation(role.arm, others[0], Q, n))
        # Positioner motion costs more: it swings the whole part (and its scan) around.
        w_joint = np.array([st.positioner_motion_weight if j in self.positioner_joints else 1.0 for j in moving])
        costs = [
            Term("joint velocity", ca.vec(ca.mtimes(ca.DM(np.diag(np.sqrt(w_joint))), speed_use)), 0, 0, nm,
                 weight=st.weight_velocity / n),
            Term("joint acceleration", ca.vec(accel), 0, 0, nm, weight=st.weight_acceleration / n),
            Term("alignment", ca.vertcat(*align), 0, 0, 4, weight=st.weight_alignment / n),
            Term("limit centering", ca.vec(centering), 0, 0, nm, weight=st.weight_centering / n),
            Term("continuity", (X[:, 0] - P_prev) / ca.DM(half), 0, 0, nm, weight=P_continuity),
            Term("rest posture", ca.vec((X - P_rest) / ca.DM(half)), 0, 0, nm, weight=ca.repmat(P_rest_weight, n, 1) / n),
            Term("staying still", ca.vec((X - ca.repmat(X[:, 0], 1, n)) / ca.DM(half)), 0, 0, nm,
                 weight=ca.repmat(P_still_weight, n, 1) / n),
        ]
        x = ca.vec(X)
        p = ca.vertcat(*[ca.vec(v) for v in params])
        return build_nlp(x, p, constraints, costs), moving, fixed

    def arm_separation(self, Q: np.ndarray) -> float:
        """The smallest distance (m) between the wrist spheres of the weld and the scanning robot over joint
        values Q (n, n_joints), their radii taken off (the NLP's separation rows without the margin); inf on
        a cell with one arm."""
        if len(self.roles) < 2:
            return np.inf
        Q = np.atleast_2d(Q)
        centres = []
        for role in self.roles.values():
            spheres = wrist_spheres(self.cell, role.arm.group)
            X = {f: self.cell.pose(Q, f) for f in {f for f, _, _ in spheres}}
            centres.append((np.stack([X[f][:, :3, :3] @ p + X[f][:, :3, 3] for f, p, _ in spheres], axis=1),
                            np.array([r for _, _, r in spheres])))
        (a, ra), (b, rb) = centres
        gaps = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=-1) - ra[:, None] - rb[None, :]
        return float(gaps.min())

    def _separation(self, mine: Arm, other: Arm, Q, n: int) -> Term:
        """Rows (per point, per sphere pair): distance between the two arms' wrist/tool spheres minus their
        radii and the margin, >= 0 (m)."""
        cell = self.cell
        a, b = wrist_spheres(cell, mine.group), wrist_spheres(cell, other.group)
        frames = sorted({f for f, _, _ in a + b})
        poses = {f: cell.casadi_pose(f).map(n)(Q) for f in frames}
        margin = self.settings.separation_margin_mm / MM_PER_M
        rows = []
        points = sorted(set(range(0, n, SEPARATION_STRIDE)) | {n - 1})
        radii_a, radii_b = [r for _, _, r in a], [r for _, _, r in b]
        for i in points:
            centres = lambda spheres: [ca.mtimes(poses[f][:3, 4 * i : 4 * i + 3], ca.DM(p)) + poses[f][:3, 4 * i + 3]
                                       for f, p, _ in spheres]  # noqa: B023 (used right here)
            for pa, ra in zip(centres(a), radii_a):
                for pb, rb in zip(centres(b), radii_b):
                    rows.append(ca.norm_2(pa - pb) - (ra + rb + margin))
        return Term("separation of the arms (every %d points)" % SEPARATION_STRIDE, ca.vertcat(*rows), 0.0, np.inf,
                    len(a) * len(b), "mm", 1e-3)

    # ----- solving -----
    def resolve_weld(self, path: WeldPath, q_start: np.ndarray, previous: Optional["Resolution"] = None,
                     seed: Optional[np.ndarray] = None, pin_start: bool = False) -> "Resolution":
        """Joint path of R1 + S1 along a weld path. q_start (n_joints,): the cell's configuration before the
        layer (parked groups stay there; the first point stays close to it). previous: the last layer's
        resolution of the same shape, to warm-start from (primal and dual; reversed if the path is).
        seed (n_joints,): a configuration near the path to start from (default: solved from q_start).
        pin_start: the first point is q_start exactly (to continue a motion without a jump)."""
        t0 = time.perf_counter()
        resolution, mode, weld = None, self.settings.positioner_mode, self.role("weld")
        if mode != "turning" and not pin_start and len(path.points) > 2:
            aligned = self.aligned_positioner(path, previous.path.q[-1] if previous is not None else q_start)
            if aligned is not None:
                try:
                    resolution = self._resolve(weld, path, q_start, previous, aligned, seed=seed)
                except Unreachable:
                    pass  # the 8-axis NLP below may still find a way within the gravity tolerance
        if resolution is None or mode == "optimised":
            guess = None if resolution is None else resolution.path.q
            resolution = self._resolve(weld, path, q_start, previous, None, pin_start=pin_start, seed=seed,
                                       guess=guess)
        return replace(resolution, solve_time=time.perf_counter() - t0)  # everything: guess, attempts, solves

    def aligned_positioner(self, path: ToolPath, q_reference: np.ndarray, turning: bool = False) -> Optional[np.ndarray]:
        """The closed-form positioner motion (n, 2) rad that turns the path's build directions up, on the
        branch nearest q_reference (`turning`: where the rotate angle is free, it turns the part so that the
        travel direction stays put); None if it would move faster than the derated speed limits at the
        path's commanded speeds."""
        st = self.settings
        q = self._aligning(path, q_reference, turning)
        dt = np.diff(path.s) / path.speeds.at(path.s[:-1])
        speed = np.abs(np.diff(q, axis=0)) / dt[:, None]
        return q if np.all(speed <= st.velocity_derate * self.cell.max_velocity[self.positioner_joints]) else None

    def facing_positioner(self, path: ToolPath, q_reference: np.ndarray) -> Optional[np.ndarray]:
        """The closed-form turning motion (n, 2) rad of `aligned_positioner(..., turning=True)`, started with
        the path's first point on the weld robot's side of the rotate axis and, on a cell with a scanning
        robot, the point half a turn on towards the scanning robot (the bisector of the two directions, one
        taken negative): the torch and a scanner looking half a turn ahead each stay on their own robot's
        side as the part turns under them. None if the positioner would move too fast."""
        q = np.asarray(q_reference, dtype=float).copy()
        centre = self.cell.pose(q, self.table)[:3, 3]
        toward = np.zeros(3)
        for kind, sign in (("weld", 1.0), ("scan", -1.0)):
            if kind in self.roles:
                base = self.cell.chain(f"{self.roles[kind].arm.group}.flange")[0]
                d = self.cell.pose(q, base.name)[:3, 3] - centre
                d[2] = 0.0
                toward += sign * d / max(float(np.linalg.norm(d)), 1e-9)
        if np.linalg.norm(toward) > 1e-6:  # (no side to prefer: the rotate angle stays where it is)
            q[self.positioner_joints[-1]] = rotate_facing(self.cell, self.table, path.points[0], q, toward)
        return self.aligned_positioner(path, q, turning=True)

    def _aligning(self, path: ToolPath, q_reference: np.ndarray, turning: bool = False) -> np.ndarray:
        return aligning_positioner(self.cell, self.table, path.normals, path.s, q_reference,
                                   tolerance=np.radians(self.settings.gravity_tolerance_deg),
                                   tangents=path.tangents if turning else None,
                                   margin=np.radians(self.settings.limit_margin_deg) if turning else 0.0)

    def resolve_scan(self, path: ScanPath, q_start: np.ndarray, previous: Optional["Resolution"] = None,
                     positioner: Optional[np.ndarray] = None, seed: Optional[np.ndarray] = None,
                     rest: Optional[np.ndarray] = None, pin_start: bool = False,
                     guess: Optional[np.ndarray] = None) -> "Resolution":
        """Joint path of R2 (+ S1 unless `positioner` (n, 2) rad gives the positioner's motion). rest
        (n, n_joints): positioner postures to stay near along the path (default: q_start's). pin_start: the
        first point is q_start exactly. guess (n, n_joints): joint values to start from (e.g. the solution
        of a simpler problem on the same path). NoScanner on a cell without a scanning robot."""
        return self._resolve(self.role("scan"), path, q_start, previous, positioner, pin_start, seed=seed,
                             rest=rest, guess=guess)

    def resolve_path(self, path: ToolPath, q_start: np.ndarray, previous: Optional["Resolution"] = None,
                     positioner: Optional[np.ndarray] = None, pin_start: bool = False) -> "Resolution":
        """One NLP along a weld or scan path (the role by the path's type), with no closed-form positioner
        motion tried first: for windows of one motion, each pinned to the last (`pin_start`) and warm-started
        from its motion `continued` (previous). Arguments as in `resolve_weld` and `resolve_scan`."""
        return self._resolve(self.role_of(path), path, q_start, previous, positioner, pin_start)

    def check(self, path: ToolPath, Q: np.ndarray) -> PathErrors:
        """Independent numpy check of joint values Q (n, n_joints) along a weld or scan path: the worst tool
        position error (m), axis error and build direction error (deg)."""
        return self.role_of(path).check(self.cell, self.table, path, Q)

    def _resolve(self, role: MotionRole, path: ToolPath, q_start, previous, positioner, pin_start: bool = False,
                 seed: Optional[np.ndarray] = None, rest: Optional[np.ndarray] = None,
                 guess: Optional[np.ndarray] = None, cold: bool = False) -> "Resolution":
        cell, st, kind = self.cell, self.settings, role.kind
        q_start = np.asarray(q_start, dtype=float)
        if q_start.shape != (cell.n_joints,) or not np.all(np.isfinite(q_start)):
            raise InvalidInput(f"layer {path.layer}: q_start must be {cell.n_joints} finite joint values")
        n = len(path.points)
        key = (kind, n, positioner is None)
        shape = self._shape(*key)
        nm = len(shape.moving)
        Q_fixed = np.tile(q_start, (n, 1))
        if positioner is not None:
            positioner = np.asarray(positioner, dtype=float)
            if positioner.shape != (n, len(self.positioner_joints)):
                raise InvalidInput(f"layer {path.layer}: positioner motion must be ({n}, {len(self.positioner_joints)})")
            Q_fixed[:, self.positioner_joints] = positioner
        rest = np.tile(q_start, (n, 1)) if rest is None else np.asarray(rest, dtype=float)
        if rest.shape != (n, cell.n_joints):
            raise InvalidInput(f"layer {path.layer}: rest postures must be ({n}, {cell.n_joints}), got {rest.shape}")
        dt = np.diff(path.s) / path.speeds.at(path.s[:-1])
        standoff = role.standoff(path)
        # Layer to layer continuity: start near where the previous (alternating) layer ended.
        q_continue = previous.path.q[-1] if previous is not None else q_start
        continuity = st.weight_continuity if previous is not None else 0.0
        # A scan keeps the positioner near where the weld left it (no swinging of the part between them);
        # with arm_still_weight > 0 the tool's arm stays put along the path and the positioner turns the part
        # under it (closed loops, helices).
        arm = role.arm.joints
        rest_weight = np.array([role.positioner_rest_weight(st) if j in self.positioner_joints else 0.0
                                for j in shape.moving])
        still_weight = np.array([st.arm_still_weight if j in arm else 0.0 for j in shape.moving])
        p = np.concatenate([
            path.points.T.ravel(order="F"), path.normals.T.ravel(order="F"), path.tangents.T.ravel(order="F"),
            dt, Q_fixed[:, shape.fixed].T.ravel(order="F"), q_continue[shape.moving], [standoff, continuity], rest[:, shape.moving].T.ravel(order="F"), rest_weight, still_weight,
        ])
        margin = np.radians(st.limit_margin_deg)
        lbx = np.tile(cell.lower[shape.moving] + margin, n)
        ubx = np.tile(cell.upper[shape.moving] - margin, n)
        if pin_start:
            lbx[:nm] = ubx[:nm] = np.clip(q_start[shape.moving], lbx[:nm], ubx[:nm])

        args = dict(p=p, lbx=lbx, ubx=ubx, lbg=shape.nlp.lbg, ubg=shape.nlp.ubg)
        warm = previous is not None and previous.shape_key == key
        if pin_start and not warm and guess is None:
            # continuing a motion: q_start (and the given positioner motion, both in Q_fixed) moved onto each point
            guess = self._moved_onto(role, path, Q_fixed)
        if warm:
            # reversed if this path runs against the previous one (alternating layers), judged by the travel
            # directions point by point (end points alone are ambiguous for closed loops)
            reverse = previous.tangents is not None and (
                np.sum(path.tangents * previous.tangents) < -np.sum(path.tangents * previous.tangents[::-1]))
            x0, lam_x, lam_g = previous.x, previous.lam_x, previous.lam_g
            if reverse:
                x0 = x0.reshape(n, nm)[::-1].ravel()
                lam_x = lam_x.reshape(n, nm)[::-1].ravel()
                lam_g = shape.nlp.reverse_rows(lam_g)
            Q0 = Q_fixed.copy()
            Q0[:, shape.moving] = x0.reshape(n, nm)
            if role.aligns_positioner and positioner is None and st.positioner_mode != "turning":
                Q0[:, self.positioner_joints] = self._aligning(path, Q0[0])
            x0 = self._moved_onto(role, path, Q0)[:, shape.moving].ravel()
            args.update(x0=np.clip(x0, lbx, ubx), lam_x0=lam_x, lam_g0=lam_g)
        elif n <= CHUNK and guess is None:
            if seed is None:
                seed = q_start if n == 2 else self._seed(role, path, q_start, positioner, pin_start, rest)
            args["x0"] = np.clip(np.tile(seed[shape.moving], n), lbx, ubx)
        else:  # a whole-path start: given (e.g. the aligned solution) or continued chunk by chunk along it
            if guess is None:
                guess = self._continued_guess(role, path, q_start, positioner, pin_start, seed, rest)
            args["x0"] = np.clip(np.asarray(guess)[:, shape.moving].ravel(), lbx, ubx)
            if not cold:  # near-optimal already: the warm solver from it (no multipliers) takes a few steps
                args.update(lam_x0=np.zeros(len(lbx)), lam_g0=np.zeros(len(shape.nlp.lbg)))
                warm = True

        solver = shape.warm_solver if warm else shape.solver
        t0 = time.perf_counter()
        sol = solver(**args)
        solve_time = time.perf_counter() - t0
        stats = solver.stats()
        if not stats["success"]:
            raise_if_interrupted()  # a Ctrl-C that CasADi turned into a failed solve
        x = np.array(sol["x"]).ravel()
        g = np.array(shape.g_function(x, p)).ravel()
        tol = {"mm": st.position_tolerance_mm}
        bad = [v for v in shape.nlp.violations(g) if v[0] > tol.get(v[1].unit, 1e-6)]
        if bad and warm:  # a warm start that went astray: solve again from scratch
            return self._resolve(role, path, q_start, None, positioner, pin_start, seed, rest, guess,
                                 cold=guess is not None)
        if bad:
            excess, term, point, value = bad[0]
            at = np.round(1e3 * np.asarray(path.points[min(point, n - 1)]), 2)
            raise Unreachable(
                f"layer {path.layer}: {kind} point {point} of {n} at ({at[0]}, {at[1]}, {at[2]}) mm (part frame): "
                f"constraint '{term.name}' violated by {excess:.4g} {term.unit} (solver status: "
                f"{stats['return_status']}); {_what_changes_it(term.name)}"
            )
        Q = Q_fixed.copy()
        Q[:, shape.moving] = x.reshape(n, nm)
        moved = shape.moving + ([] if positioner is None else self.positioner_joints)
        joint_path = JointPath(kind, path.layer, path.s, Q, self._groups(moved), path.speeds)
        return Resolution(joint_path, int(stats["iter_count"]), solve_time, stats["return_status"],
                          *role.check(cell, self.table, path, Q), shape_key=key, tangents=path.tangents, x=x,
                          lam_x=np.array(sol["lam_x"]).ravel(), lam_g=np.array(sol["lam_g"]).ravel(),
                          cost=float(sol["f"]))

    def _moved_onto(self, role: MotionRole, path: ToolPath, Q: np.ndarray) -> np.ndarray:
        """One batched Newton step of the arm alone that moves its tool point onto the path, keeping the
        tool orientation: turns the previous layer's solution into a near-feasible start for this one."""
        arm, tool = list(role.arm.joints), role.arm.tool
        X_WS = self.cell.pose(Q, self.table)
        p_W = np.einsum("nij,nj->ni", X_WS[:, :3, :3], role.target(path)) + X_WS[:, :3, 3]
        error = np.zeros((len(Q), 6))
        error[:, 3:] = p_W - self.cell.pose(Q, tool)[:, :3, 3]
        J = self.cell.jacobian(Q, tool)[:, :, arm]
        Q = Q.copy()
        Q[:, arm] += np.linalg.solve(J + 1e-9 * np.eye(6), error[..., None])[..., 0]
        return Q

    def _continued_guess(self, role: MotionRole, path: ToolPath, q_start, positioner, pin_start: bool, seed, rest) -> np.ndarray:
        """Joint values along the whole path from short overlapping chunks, each solved pinned to the end of
        the last and started from the last one's motion continued: follows a path that winds (a loop the
        positioner turns through 360 deg) where one solve from a constant guess would not."""
        n = len(path.points)
        starts = list(range(0, n - 1, CHUNK - 1))
        guess, q, previous = [], q_start, None
        for a in starts:
            b = min(a + CHUNK, n)
            if b - a < CHUNK:  # the last chunk: same shape, overlapping further back
                a, b = n - CHUNK, n
            chunk = type(path)(**{**path.__dict__, "points": path.points[a:b], "normals": path.normals[a:b],
                                  "tangents": path.tangents[a:b], "s": path.s[a:b] - path.s[a]})
            fixed = None if positioner is None else positioner[a:b]
            first = previous is None
            q = q if first else guess[a]
            res = self._resolve(role, chunk, q, None if first else continued(previous, len(guess) - a),
                                fixed, pin_start=pin_start or not first, seed=seed if first else None,
                                rest=rest[a:b])
            guess = (guess[:a] if guess else []) + list(res.path.q)
            previous = res
        return np.array(guess[:n])

    def _seed(self, role: MotionRole, path: ToolPath, q_start: np.ndarray, positioner, pin_start: bool, rest=None) -> np.ndarray:
        """A configuration at the path's start: the same NLP on its first two points, from q_start and then
        from generic arm postures aimed at the target, nearest first (multi-start)."""
        head = type(path)(**{**path.__dict__, "points": path.points[:2], "normals": path.normals[:2],
                             "tangents": path.tangents[:2], "s": path.s[:2]})
        fixed = None if positioner is None else positioner[:2]
        rest = None if rest is None else rest[:2]
        if pin_start:
            return self._resolve(role, head, q_start, None, fixed, pin_start, seed=q_start, rest=rest).path.q[0]
        failure = None
        for candidate in self._postures(role, path, q_start):
            try:
                found = self._resolve(role, head, candidate, None, fixed, seed=candidate, rest=rest)
            except Unreachable as exc:
                failure = exc
                continue
            # the same tool pose on the other wrist branch may be far better (e.g. away from a limit, and
            # not sweeping the tool through the forearm on the way there): keep the cheaper of the two
            q0 = found.path.q[0]
            for other_start in (wrist_twin(self.cell, role.arm, q0), rolled_half_turn(self.cell, role, q0)):
                if other_start is None:
                    continue
                try:
                    other = self._resolve(role, head, other_start, None, fixed, seed=other_start, rest=rest)
                    if other.cost < found.cost:
                        found = other
                except Unreachable:
                    pass
            return found.path.q[0]
        raise Unreachable(f"layer {path.layer}: no {role.kind} configuration reaches the path's first point "
                          f"(tried {len(self._postures(role, path, q_start))} starts; last: {failure})")

    def _postures(self, role: MotionRole, path: ToolPath, q_start: np.ndarray) -> list[np.ndarray]:
        """q_start, then q_start with the arm in generic postures (first joint turned towards the target;
        shoulder, elbow and wrist bend on a coarse grid), sorted by how near their tool point is to it."""
        arm, tool = list(role.arm.joints), role.arm.tool
        X_WS = self.cell.pose(q_start, self.table)
        target = X_WS[:3, :3] @ role.target(path)[0] + X_WS[:3, 3]
        base = self.cell.chain(f"{self.cell.joints[arm[0]].group}.flange")[0]
        p_B = np.linalg.solve(self.cell.pose(q_start, base.name), np.r_[target, 1.0])[:3]
        turn = np.arctan2(p_B[1], p_B[0])
        grid = np.radians([(l, u, b) for l in (30, 50, 10) for u in (10, 30, -10) for b in (-50, -30, -70)])
        candidates = []
        for l, u, b in grid:
            q = q_start.copy()
            q[arm] = np.clip([turn, l, u, 0.0, b, 0.0], self.cell.lower[arm], self.cell.upper[arm])
            candidates.append(q)
        candidates = np.array(candidates)
        x_wanted = role.tool_x(X_WS[:3, :3] @ path.normals[0], X_WS[:3, :3] @ path.tangents[0])
        if x_wanted is not None:  # the last joint turned so that the tool's x axis points where the role wants
            X = self.cell.pose(candidates, tool)
            z, x = X[:, :3, 2], X[:, :3, 0]
            wanted = x_wanted[None] - (z @ x_wanted)[:, None] * z  # seen across the tool axis
            turn_x = np.arctan2(np.einsum("ni,ni->n", np.cross(x, wanted), z), np.einsum("ni,ni->n", x, wanted))
            last = arm[-1]
            for q, d in zip(candidates, turn_x):
                options = [q[last] + d + k * np.pi for k in (-2, -1, 0, 1, 2)]  # the line either way round
                inside = [v for v in options if self.cell.lower[last] <= v <= self.cell.upper[last]]
                q[last] = min(inside or [q[last]], key=abs)
        distance = np.linalg.norm(self.cell.pose(candidates, tool)[:, :3, 3] - target, axis=1)
        return [q_start] + [candidates[i] for i in np.argsort(distance)]

    def _groups(self, moving: list[int]) -> tuple[str, ...]:
        return tuple(g.name for g in self.cell.groups if set(g.indices) <= set(moving))
