"""The robot cell: data (cell/*.yaml) -> immutable `Cell` with kinematics, pulses, and Drake collision checking."""

from .loader import load_cell
from .model import Cell, Frame, Group, Joint, JobIO, Shape

__all__ = ["Cell", "Frame", "Group", "JobIO", "Joint", "Shape", "load_cell"]
