"""Values passed between the planning stages: the kind of a motion, speed profiles along a path and joint paths.

A `JointPath` is geometric (joint values at path positions s); `retiming.Trajectory` is the same path in
time and has the same call interface: path.at(s) -> q, trajectory.at(t) -> q.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Optional

import numpy as np

from .errors import InvalidInput
from .units import frozen_array


class MotionKind(str, Enum):
    """What a motion of a plan is, and what that implies (the one table of kinds). A str, so that it reads,
    prints and serialises as its name ("weld")."""

    MOVE = "move"  # a joint-space move between process motions, s a 0..1 parameter
    APPROACH = "approach"  # the torch down to a weld's start along its normal
    WELD = "weld"  # the arc burns: the torch along the layer
    RETRACT = "retract"  # the torch up from a weld's end
    SCAN = "scan"  # the scanner along a welded layer

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    @property
    def linear(self) -> bool:
        """True for a tool path: s is the tool's arclength relative to the part (m) and the path has a speed
        relative to the part (the controller runs it as straight lines, MOVL / SMOVL)."""
        return self is not MotionKind.MOVE

    @property
    def main(self) -> bool:
        """True for the motions the process is for (weld, scan): a job is named after them."""
        return self in (MotionKind.WELD, MotionKind.SCAN)

    @property
    def tool_role(self) -> str:
        """The role of the group whose tool runs this motion's path ('scan' for scans, else 'weld')."""
        return "scan" if self is MotionKind.SCAN else "weld"

    @property
    def clearance_every(self) -> int:
        """Every how many collision-checked samples (0.5 deg apart) the clearance is measured: every 4th (2
        deg) on joint-space moves away from the part, every sample on process motions."""
        return 4 if self is MotionKind.MOVE else 1

    @property
    def collision_hint(self) -> str:
        """What a user can change when a motion of this kind collides."""
        return {MotionKind.APPROACH: "a shorter planning.approach_mm or another placement would change it",
                MotionKind.RETRACT: "a shorter planning.approach_mm or another placement would change it",
                MotionKind.SCAN: "another process.scan_standoff_mm (65-125) or placement would change it",
                }.get(self, "another placement (placement.offset_mm / yaw_deg) would change it")

    @classmethod
    def of(cls, kind, where: str = "motion") -> "MotionKind":
        """kind (a MotionKind or its name) as a MotionKind; InvalidInput naming `where` if it is none."""
        try:
            return cls(kind)
        except ValueError:
            raise InvalidInput(f"{where}: unknown kind {kind!r} (one of {', '.join(k.value for k in cls)})") from None


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """Commanded torch speed relative to the part, piecewise constant along the path.

    breaks (m+1,) m: increasing path positions, breaks[0] = 0, breaks[-1] = path length;
    speeds (m,) m/s: speed on [breaks[k], breaks[k+1]).
    """

    breaks: np.ndarray
    speeds: np.ndarray

    def __post_init__(self):
        breaks, speeds = frozen_array(self.breaks), frozen_array(self.speeds)
        if breaks.ndim != 1 or speeds.shape != (len(breaks) - 1,) or len(speeds) < 1:
            raise InvalidInput(f"speed profile: need m+1 breaks for m >= 1 speeds, got {breaks.shape} and {speeds.shape}")
        if np.any(np.diff(breaks) <= 0) or abs(breaks[0]) > 1e-12:
            raise InvalidInput("speed profile: breaks must start at 0 and increase")
        if not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
            bad = int(np.argmax(~np.isfinite(speeds) | (speeds <= 0)))
            raise InvalidInput(f"speed profile: segment {bad} has speed {speeds[bad]} (must be finite and > 0)")
        object.__setattr__(self, "breaks", breaks)
        object.__setattr__(self, "speeds", speeds)

    @classmethod
    def constant(cls, length: float, speed: float) -> "SpeedProfile":
        return cls(np.array([0.0, float(length)]), np.array([float(speed)]))

    @property
    def length(self) -> float:
        return float(self.breaks[-1])

    def at(self, s) -> np.ndarray:
        """Commanded speed (m/s) at path positions s (m)."""
        k = np.clip(np.searchsorted(self.breaks, s, side="right") - 1, 0, len(self.speeds) - 1)
        return self.speeds[k]


@dataclass(frozen=True, eq=False)
class JointPath:
    """Joint values of the whole cell along a path.

    s (n,) m: path position of each sample (arclength of the tool point relative to the part for weld and
    scan paths; a normalised 0..1 parameter for free moves); q (n, n_joints) rad: full joint vectors (the
    groups that do not move are held at their parked values); `groups`: the groups that move.
    `kind`: a MotionKind (its name is taken too). `layer`: the layer index (-1 for none).
    """

    kind: MotionKind
    layer: int
    s: np.ndarray
    q: np.ndarray
    groups: tuple[str, ...]
    speeds: Optional[SpeedProfile] = None

    def __post_init__(self):
        object.__setattr__(self, "kind", MotionKind.of(self.kind, f"joint path (layer {self.layer})"))
        s, q = frozen_array(self.s), frozen_array(self.q)
        if s.ndim != 1 or q.ndim != 2 or len(s) != len(q) or len(s) < 2:
            raise InvalidInput(f"joint path ({self.kind}, layer {self.layer}): need n >= 2 samples, got s {s.shape}, q {q.shape}")
        if np.any(np.diff(s) <= 0):
            raise InvalidInput(f"joint path ({self.kind}, layer {self.layer}): s must increase (sample {int(np.argmin(np.diff(s)))})")
        if not np.all(np.isfinite(q)):
            raise InvalidInput(f"joint path ({self.kind}, layer {self.layer}): non-finite joint value")
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "q", q)

    def reversed(self, kind: Optional[MotionKind] = None) -> "JointPath":
        """The same path travelled backwards (s measured from the other end), optionally renamed."""
        speeds = None
        if self.speeds is not None:
            L = self.speeds.length
            speeds = SpeedProfile(L - self.speeds.breaks[::-1], self.speeds.speeds[::-1])
        return JointPath(kind or self.kind, self.layer, self.s[-1] - self.s[::-1], self.q[::-1], self.groups, speeds)

    def at(self, s) -> np.ndarray:
        """Joint values at path positions s (linear between samples), shape (len(s), n_joints) or (n_joints,)."""
        s_arr = np.atleast_1d(np.asarray(s, dtype=float))
        out = np.column_stack([np.interp(s_arr, self.s, self.q[:, j]) for j in range(self.q.shape[1])])
        return out[0] if np.ndim(s) == 0 else out


@dataclass(frozen=True, eq=False)
class JointSamples:
    """Joint values q (k, n_joints) rad at times t (k,) s, linear in between (held outside): a stand-in for
    a retimed Trajectory (e.g. a recorded motion) with the same `duration` and `at(t)`."""

    t: np.ndarray
    q: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, t) -> np.ndarray:
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.column_stack([np.interp(t_arr, self.t, self.q[:, j]) for j in range(self.q.shape[1])])
        return out[0] if np.ndim(t) == 0 else out
