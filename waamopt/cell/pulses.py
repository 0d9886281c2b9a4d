"""Joint angles <-> controller pulse counts, and the soft limits in pulses (INFORM units live only in export/).

pulse = round(q_deg * pulses_per_deg) per axis, no offset, no cross-axis coupling; angles in the cell's
pulse-sign convention (reference: shared/reference/inform.md).
"""

from __future__ import annotations

import math

import numpy as np

from .model import Cell
from ..errors import InvalidInput

LIMIT_EPS = 1e-6  # pulses: float noise allowed when a limit times its ratio is a whole number


def pulse_ratios(cell: Cell, group: str) -> np.ndarray:
    """Pulses per degree of each axis of one group."""
    g = cell.group(group)
    return np.array([cell.joints[i].pulses_per_deg for i in g.indices])


def _group_values(cell: Cell, group: str, values) -> tuple[np.ndarray, np.ndarray]:
    ratios = pulse_ratios(cell, group)
    values = np.asarray(values, dtype=float)
    if values.shape[-1:] != ratios.shape:
        raise InvalidInput(f"group {group} has {len(ratios)} axes; got values of shape {values.shape}")
    return values, ratios


def to_pulses(cell: Cell, group: str, q_group) -> np.ndarray:
    """Joint angles (rad) of one group, shape (dof,) or (N, dof) -> controller pulse counts (int64), rounded
    to the nearest pulse."""
    q, ratios = _group_values(cell, group, q_group)
    if not np.all(np.isfinite(q)):
        raise InvalidInput(f"group {group}: joint angles must be finite, got {q}")
    return np.rint(np.degrees(q) * ratios).astype(np.int64)


def from_pulses(cell: Cell, group: str, pulses) -> np.ndarray:
    """Controller pulse counts of one group -> joint angles (rad)."""
    p, ratios = _group_values(cell, group, pulses)
    return np.radians(p / ratios)


def soft_limits(cell: Cell, group: str) -> tuple[np.ndarray, np.ndarray]:
    """The joint limits of one group in pulses (lower, upper), int64, rounded inwards: a pulse count p is
    inside when lower_deg <= p / pulses_per_deg <= upper_deg."""
    g = cell.group(group)
    lower, upper = [], []
    for i in g.indices:
        joint = cell.joints[i]
        lower.append(math.ceil(math.degrees(joint.lower) * joint.pulses_per_deg - LIMIT_EPS))
        upper.append(math.floor(math.degrees(joint.upper) * joint.pulses_per_deg + LIMIT_EPS))
    return np.array(lower, dtype=np.int64), np.array(upper, dtype=np.int64)
