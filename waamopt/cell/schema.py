"""The cell file format (YAML), as a typed schema: what a user may write and what it means.

Every length key ends in ``_mm`` and every angle key in ``_deg`` (accelerations ``_rad_s2``); the loader
converts to SI. Unknown keys are errors, so a typo never passes silently.
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import AfterValidator, Field, field_validator, model_validator

from ..specfile import StrictModel

Vec3 = tuple[float, float, float]

_UNIT_TOL = 1e-6
_ROTATION_TOL = 1e-3  # published rotations are rounded to ~5 digits; they are projected onto SO(3)


def _unit(axis: Vec3) -> Vec3:
    norm = float(np.linalg.norm(axis))
    if abs(norm - 1.0) > _UNIT_TOL:
        raise ValueError(f"axis {list(axis)} is not a unit vector (norm {norm:.6g})")
    return axis


UnitVec3 = Annotated[Vec3, AfterValidator(_unit)]


class PoseSpec(StrictModel):
    """A fixed transform to a parent frame: rotation (rows) or roll-pitch-yaw, and a translation."""

    parent: str = "world"
    rotation: Optional[tuple[Vec3, Vec3, Vec3]] = None
    rpy_deg: Optional[Vec3] = None
    translation_mm: Vec3 = (0.0, 0.0, 0.0)

    @field_validator("rotation")
    @classmethod
    def _is_rotation(cls, rows):
        if rows is None:
            return rows
        R = np.asarray(rows, dtype=float)
        err = np.abs(R @ R.T - np.eye(3)).max()
        if err > _ROTATION_TOL or np.linalg.det(R) <= 0:
            raise ValueError(
                f"not a rotation matrix (|R R^T - I| = {err:.2g}, det = {np.linalg.det(R):.4g})"
            )
        return rows

    @model_validator(mode="after")
    def _one_rotation(self):
        if self.rotation is not None and self.rpy_deg is not None:
            raise ValueError("give either rotation or rpy_deg, not both")
        return self


class ToolSpec(PoseSpec):
    """A tool frame on a group (torch, scanner, positioner TCP); `tool_number` is the controller's."""

    parent: str = "flange"
    tool_number: Optional[int] = Field(default=None, ge=0, le=63)


class BoxSpec(StrictModel):
    """An axis-aligned box in its frame: either min_mm/max_mm corners or center_mm/size_mm."""

    min_mm: Optional[Vec3] = None
    max_mm: Optional[Vec3] = None
    center_mm: Optional[Vec3] = None
    size_mm: Optional[Vec3] = None

    @model_validator(mode="after")
    def _corners_or_size(self):
        corners = self.min_mm is not None and self.max_mm is not None
        sized = self.center_mm is not None and self.size_mm is not None
        if corners == sized:
            raise ValueError("a box needs exactly one of (min_mm, max_mm) or (center_mm, size_mm)")
        size = np.subtract(self.max_mm, self.min_mm) if corners else np.asarray(self.size_mm)
        if np.any(size <= 0):
            raise ValueError(f"box extent {size.tolist()} mm must be positive on every axis")
        return self

    def center_and_size_mm(self) -> tuple[np.ndarray, np.ndarray]:
        if self.size_mm is not None:
            return np.asarray(self.center_mm, float), np.asarray(self.size_mm, float)
        lo, hi = np.asarray(self.min_mm, float), np.asarray(self.max_mm, float)
        return (lo + hi) / 2, hi - lo


class RoundSpec(StrictModel):
    """A cylinder or capsule: centre, radius, length (of the straight part) along `axis`."""

    center_mm: Vec3 = (0.0, 0.0, 0.0)
    radius_mm: float = Field(gt=0)
    length_mm: float = Field(gt=0)
    axis: UnitVec3 = (0.0, 0.0, 1.0)


class SphereSpec(StrictModel):
    center_mm: Vec3 = (0.0, 0.0, 0.0)
    radius_mm: float = Field(gt=0)


class ShapeSpec(StrictModel):
    """One collision primitive. `name` defaults to its link's; `frame` defaults to its link's frame."""

    name: Optional[str] = None
    frame: Optional[str] = None
    box: Optional[BoxSpec] = None
    cylinder: Optional[RoundSpec] = None
    capsule: Optional[RoundSpec] = None
    sphere: Optional[SphereSpec] = None

    @model_validator(mode="after")
    def _one_kind(self):
        kinds = [k for k in ("box", "cylinder", "capsule", "sphere") if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError(f"a shape needs exactly one of box, cylinder, capsule, sphere (got {kinds})")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in ("box", "cylinder", "capsule", "sphere") if getattr(self, k) is not None)


class JointSpec(StrictModel):
    name: str
    axis: UnitVec3
    lower_deg: float
    upper_deg: float
    max_vel_deg_s: float = Field(gt=0)
    max_acc_rad_s2: float = Field(gt=0)
    pulses_per_deg: float = Field(gt=0)

    @model_validator(mode="after")
    def _ordered_limits(self):
        if self.lower_deg >= self.upper_deg:
            raise ValueError(f"lower_deg {self.lower_deg} is not below upper_deg {self.upper_deg}")
        return self


class LinkSpec(StrictModel):
    """A rigid link: entry 0 of a group is its base, entry i moves with joint i."""

    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_]*$")
    origin_mm: Optional[Vec3] = None  # URDF-style link frame origin at q = 0, base frame; default joint point
    collision: list[ShapeSpec] = []


class GroupSpec(StrictModel):
    name: str = Field(pattern=r"^[A-Z][A-Z0-9]*$")
    model: str = ""
    role: Literal["weld", "scan", "positioner", "other"] = "other"
    base: PoseSpec
    joints: list[JointSpec] = Field(min_length=1)
    offsets_mm: list[Vec3]
    flange: PoseSpec = PoseSpec()
    home_deg: Optional[list[float]] = None
    tools: dict[str, ToolSpec] = {}
    links: list[LinkSpec] = []
    tool_collision: list[ShapeSpec] = []

    @model_validator(mode="after")
    def _sizes(self):
        n = len(self.joints)
        if len(self.offsets_mm) != n + 1:
            raise ValueError(f"offsets_mm needs {n + 1} entries (P0..P{n}) for {n} joints, got {len(self.offsets_mm)}")
        if self.links and len(self.links) != n + 1:
            raise ValueError(f"links needs {n + 1} entries (base + one per joint), got {len(self.links)}")
        if self.home_deg is not None and len(self.home_deg) != n:
            raise ValueError(f"home_deg needs {n} values, got {len(self.home_deg)}")
        return self


# What a DX200 job takes (docs/usage.md, the cell file): TIMER T= 0-655.35 s in 0.01 s steps
# (shared/reference/inform.md); general-purpose signal numbers IN#(n) / OT#(n) 1-4096 (the DX200's I/O map:
# general inputs at addresses 00010-05127 and outputs at 10010-15127, 512 bytes of 8 signals each, as
# Yaskawa's MotoROS2 lists them; a controller has only as many as its I/O boards carry). Strict: `true`
# is not the number 1.
TIMER_MAX_S = 655.35
IO_SIGNAL_MAX = 4096


class InterpassSpec(StrictModel):
    """The wait between layers, in the parent job before the first job of every layer after the first:
    `TIMER T=<timer_s>` and/or `WAIT IN#(<wait_input>)=ON` (timer first)."""

    timer_s: Optional[float] = Field(default=None, ge=0, le=TIMER_MAX_S, strict=True)
    wait_input: Optional[int] = Field(default=None, ge=1, le=IO_SIGNAL_MAX, strict=True)

    @field_validator("timer_s")
    @classmethod
    def _two_decimals(cls, value):
        if value is not None and abs(round(value, 2) - value) > 1e-9:
            raise ValueError(f"{value} s has more than two decimals (TIMER T= takes 0.01 s steps)")
        return value

    @model_validator(mode="after")
    def _something(self):
        if self.timer_s is None and self.wait_input is None:
            raise ValueError("give timer_s (TIMER) or wait_input (WAIT IN#), or both")
        return self


class ExportSpec(StrictModel):
    """Cell-side I/O and readability of the INFORM jobs (all off by default: the jobs are then unchanged).

    section_comments: a comment line (`'L3 WELD 4.9-7.3 MM/S`) before each motion of a job;
    interpass: the wait between layers; scanner_output: the output (`DOUT OT#(n)`) switched ON where a
    scan starts and OFF where it stops."""

    section_comments: bool = Field(default=False, strict=True)
    interpass: Optional[InterpassSpec] = None
    scanner_output: Optional[int] = Field(default=None, ge=1, le=IO_SIGNAL_MAX, strict=True)


class CellSpec(StrictModel):
    name: str
    description: str = ""
    settings: dict[str, object] = {}
    export: ExportSpec = ExportSpec()
    fixed_frames: dict[str, PoseSpec] = {}
    groups: list[GroupSpec] = Field(min_length=1)
    obstacles: list[ShapeSpec] = []
    allowed_collisions: list[tuple[str, str]] = []
