"""The cell as an immutable typed value: frames, joints, groups, collision shapes, and its kinematics.

Joint vector: the axes of all groups in file order (reference cell: 14 = R1 (6), R2 (6), S1 (2)), radians,
pulse-sign convention. Poses are 4x4 homogeneous transforms in metres, in the world frame (= R1 robot
frame, z up).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from types import MappingProxyType
from typing import Mapping, Optional

import numpy as np

from ..errors import InvalidInput, NoScanner
from ..units import frozen_array
from . import kinematics
from .kinematics import Frame

WORLD = "world"


@dataclass(frozen=True)
class Joint:
    """One axis of the cell: limits in rad, rad/s, rad/s^2; pulses per degree of the controller."""

    group: str
    name: str
    index: int
    lower: float
    upper: float
    max_velocity: float
    max_acceleration: float
    pulses_per_deg: float


@dataclass(frozen=True)
class Group:
    """A motion group as the controller names it (R1, R2, S1): its slice of the joint vector."""

    name: str
    model: str
    role: str
    start: int
    stop: int
    home: np.ndarray  # rad

    @property
    def indices(self) -> range:
        return range(self.start, self.stop)

    @property
    def dof(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True, eq=False)
class Shape:
    """A collision primitive on a frame. Sizes in m: box (lx, ly, lz); cylinder/capsule (radius, length);
    sphere (radius,). `link` is the rigid link it belongs to (adjacency filtering); `name` is reported."""

    name: str
    link: str
    frame: str
    kind: str
    size: tuple[float, ...]
    X_FG: np.ndarray


@dataclass(frozen=True)
class JobIO:
    """Cell-side I/O written into the INFORM jobs (cell file key `export`): a comment line per job section,
    the wait between layers (TIMER seconds and / or an input to wait for), the scanner trigger output.
    None / False: not written."""

    section_comments: bool = False
    interpass_timer_s: Optional[float] = None
    interpass_input: Optional[int] = None
    scanner_output: Optional[int] = None


@dataclass(frozen=True, eq=False)
class Cell:
    """The robot cell. Built once by `load_cell`, never mutated; joint values are passed in."""

    name: str
    source: str
    groups: tuple[Group, ...]
    joints: tuple[Joint, ...]
    frame_specs: Mapping[str, Frame]
    shapes: tuple[Shape, ...]
    link_parents: Mapping[str, str]  # link -> the link it is jointed to (adjacent pair)
    allowed_collisions: tuple[tuple[str, str], ...]
    settings: Mapping[str, object]
    job_io: JobIO = JobIO()

    # ----- structure -----
    @property
    def frames(self) -> tuple[str, ...]:
        """Names of every frame of the cell, e.g. 'R1.torch', 'R2.scanner', 'S1.tcp'."""
        return tuple(self.frame_specs)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    def group(self, name: str) -> Group:
        for group in self.groups:
            if group.name == name:
                return group
        raise InvalidInput(f"cell {self.name!r}: unknown group {name!r} (groups: {[g.name for g in self.groups]})")

    def role_group(self, role: str) -> Optional[Group]:
        """The group with this role ('weld', 'scan', 'positioner'), None if the cell has none; InvalidInput if
        it has several."""
        groups = [g for g in self.groups if g.role == role]
        if len(groups) > 1:
            raise InvalidInput(f"{self.source}: cell {self.name!r} has {len(groups)} groups with role {role!r} "
                               f"({[g.name for g in groups]}); at most one is supported")
        return groups[0] if groups else None

    @property
    def scans(self) -> bool:
        """True if the cell has a scanning robot (a group with role 'scan'); False for a weld-only cell."""
        return self.role_group("scan") is not None

    def scanner_group(self, needed_by: str) -> Group:
        """The scanning robot's group; NoScanner (naming the cell file and `needed_by`) if there is none."""
        group = self.role_group("scan")
        if group is None:
            raise NoScanner(self.source, needed_by)
        return group

    @cached_property
    def part_frame(self) -> Optional[str]:
        """The frame the part is built in and moves with: the positioner's TCP ('S1.tcp'); None in a cell
        without one (`require_part_frame` says why)."""
        group = self.role_group("positioner")
        frame = f"{group.name}.tcp" if group is not None else None
        return frame if frame in self.frame_specs else None

    def require_part_frame(self) -> str:
        """`part_frame`, or InvalidInput naming the cell file if the cell has no positioner TCP."""
        if self.part_frame is None:
            raise InvalidInput(f"{self.source}: cell {self.name!r} needs a positioner group with a 'tcp' tool frame")
        return self.part_frame

    def tool_frame(self, role: str) -> Optional[str]:
        """The tool frame of the group with this role ('weld': '<group>.torch', 'scan': '<group>.scanner'),
        None if the cell has no such group or frame."""
        group = self.role_group(role)
        frame = f"{group.name}.{ {'weld': 'torch', 'scan': 'scanner'}[role]}" if group is not None else None
        return frame if frame in self.frame_specs else None

    def role_mask(self, role: str) -> np.ndarray:
        """(n_joints,) bool: True on the axes of the group with this role (none if the cell has none)."""
        mask = np.zeros(self.n_joints, dtype=bool)
        group = self.role_group(role)
        if group is not None:
            mask[group.start : group.stop] = True
        return mask

    @cached_property
    def lower(self) -> np.ndarray:
        return frozen_array([j.lower for j in self.joints])

    @cached_property
    def upper(self) -> np.ndarray:
        return frozen_array([j.upper for j in self.joints])

    @cached_property
    def max_velocity(self) -> np.ndarray:
        return frozen_array([j.max_velocity for j in self.joints])

    @cached_property
    def max_acceleration(self) -> np.ndarray:
        return frozen_array([j.max_acceleration for j in self.joints])

    @cached_property
    def home(self) -> np.ndarray:
        return frozen_array(np.concatenate([g.home for g in self.groups]))

    def base_frame(self, group: str) -> str:
        """The name of a group's base frame (the parent of its first joint's frame)."""
        g = self.group(group)
        return next(f.parent for f in self.frame_specs.values() if f.joint == g.start)

    def with_base_errors(self, errors: Mapping[str, np.ndarray]) -> "Cell":
        """A new cell whose group bases are off by `errors` (group -> 4x4 X_E, in the base's parent frame's
        axes): the base is rotated by R_E about its own origin and translated by p_E (X_PB -> [R_E R_PB,
        p_PB + p_E]). Names and everything else stay; this cell is not changed (e.g. the true cell of a
        simulated calibration error)."""
        frames = dict(self.frame_specs)
        for group, X_E in errors.items():
            X_E = np.asarray(X_E, dtype=float)
            if X_E.shape != (4, 4) or not np.all(np.isfinite(X_E)):
                raise InvalidInput(f"cell {self.name!r}: base error of {group!r} must be a finite 4x4 transform")
            name = self.base_frame(group)
            X_PB = frames[name].X_PF
            moved = np.eye(4)
            moved[:3, :3] = X_E[:3, :3] @ X_PB[:3, :3]
            moved[:3, 3] = X_PB[:3, 3] + X_E[:3, 3]
            frames[name] = replace(frames[name], X_PF=frozen_array(moved))
        return replace(self, frame_specs=MappingProxyType(frames))

    # ----- kinematics -----
    def chain(self, frame: str) -> tuple[Frame, ...]:
        """The frames from the root down to `frame`."""
        return self._chains[self._frame(frame).name]

    @cached_property
    def _chains(self) -> Mapping[str, tuple[Frame, ...]]:
        chains: dict[str, tuple[Frame, ...]] = {}
        for name, spec in self.frame_specs.items():  # parents come first
            chains[name] = (chains[spec.parent] if spec.parent != WORLD else ()) + (spec,)
        return MappingProxyType(chains)

    def _frame(self, frame: str) -> Frame:
        try:
            return self.frame_specs[frame]
        except KeyError:
            raise InvalidInput(f"cell {self.name!r}: unknown frame {frame!r} (frames: {list(self.frames)})") from None

    def _batch(self, q) -> tuple[np.ndarray, bool]:
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        q2 = q.reshape(1, -1) if single else q
        if q2.ndim != 2 or q2.shape[1] != self.n_joints:
            raise InvalidInput(f"joint vector must have shape ({self.n_joints},) or (N, {self.n_joints}), got {q.shape}")
        return q2, single

    def pose(self, q, frame: str) -> np.ndarray:
        """World pose (4x4, m) of `frame` at joint values q (n_joints,) or batched (N, n_joints) -> (N, 4, 4)."""
        q2, single = self._batch(q)
        X = kinematics.fold(self.chain(frame), q2, kinematics.NumpyOps)[-1]
        X = np.array(X)  # a fixed frame broadcasts; hand out a fresh array
        return X[0] if single else X

    def jacobian(self, q, frame: str) -> np.ndarray:
        """Geometric Jacobian (6, n_joints) of `frame` in world, rows (angular; linear velocity of its origin)."""
        q2, single = self._batch(q)
        chain = self.chain(frame)
        J = kinematics.geometric_jacobian(chain, kinematics.fold(chain, q2, kinematics.NumpyOps), self.n_joints)
        return J[0] if single else J

    def pose_expression(self, q, frame: str):
        """World pose of `frame` as a 4x4 CasADi expression of the symbolic joint column q (n_joints)."""
        return kinematics.fold(self.chain(frame), q, kinematics.CasadiOps())[-1]

    def casadi_pose(self, frame: str):
        """CasADi Function q (n_joints) -> 4x4 world pose of `frame` (built once per frame)."""
        import casadi

        name = self._frame(frame).name
        if name not in self._casadi_cache:
            q = casadi.SX.sym("q", self.n_joints)
            X = self.pose_expression(q, name)
            self._casadi_cache[name] = casadi.Function(f"X_W_{name.replace('.', '_')}", [q], [X], ["q"], ["X"])
        return self._casadi_cache[name]

    @cached_property
    def _casadi_cache(self) -> dict:
        return {}

    def within_limits(self, q, tol: float = 0.0) -> np.ndarray:
        """True where every axis of q (n_joints or (N, n_joints)) is inside [lower - tol, upper + tol]."""
        q2, single = self._batch(q)
        ok = np.all((q2 >= self.lower - tol) & (q2 <= self.upper + tol), axis=1)
        return ok[0] if single else ok
