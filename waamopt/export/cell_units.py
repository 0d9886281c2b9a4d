"""The cell as the controller sees it: its control groups' tool frames and tool numbers, the part frame, the
speed unit, and the controller's interpolation model on it; shared by the writer, the fitting and the replay."""

from __future__ import annotations

from typing import Sequence

from ..cell import Cell
from ..errors import ExportError, InvalidInput
from .interpolation import Controller
from .job import controller_unit, position_kind
from .timing import speed_unit


class CellUnits:
    """Tool frames, tool numbers, base and part frames, speed unit of one cell (ExportError when missing)."""

    def __init__(self, cell: Cell, tool_frames: Sequence[str] = ()):
        """tool_frames: the tool frame of a robot group (e.g. "R1.torch"), by default its last frame with a
        tool_number (ExportSettings.tool_frames)."""
        self.cell = cell
        self.speed_unit, self.speed_scale = speed_unit(cell)
        positioner, scanner = cell.role_group("positioner"), cell.role_group("scan")
        self.positioner = positioner.name if positioner is not None else None
        self.part_frame = cell.part_frame
        self.scan_robot = scanner.name if scanner is not None else None
        self.tool_frames = {}
        for frame in tool_frames:
            spec = cell.frame_specs.get(frame)
            if spec is None or spec.tool_number is None:
                raise ExportError(f"unknown tool {frame!r}: not a tool frame (with a tool_number) of cell {cell.name!r}")
            self.tool_frames[frame.split(".", 1)[0]] = frame

    def group(self, name: str):
        try:
            return self.cell.group(name)
        except InvalidInput as exc:
            raise ExportError(str(exc)) from None

    def tool_frame(self, group: str) -> str:
        if group not in self.tool_frames:
            frames = [n for n, f in self.cell.frame_specs.items() if n.startswith(group + ".") and f.tool_number is not None]
            if not frames:
                raise ExportError(f"unknown tool: group {group} of cell {self.cell.name!r} has no tool frame with a "
                                  "tool_number (needed for its ///TOOL)")
            self.tool_frames[group] = frames[-1]
        return self.tool_frames[group]

    def tool_number(self, group: str) -> int:
        return self.cell.frame_specs[self.tool_frame(group)].tool_number

    def is_robot(self, group: str) -> bool:
        return self.group(group).role != "positioner" and position_kind(controller_unit(group)) == "C"

    def linear_robot(self, path) -> str:
        """The robot whose tool a linear motion moves: the only robot of the path, else the one whose role
        fits the motion (scan robot for scans, weld robot otherwise)."""
        robots = [g for g in path.groups if self.is_robot(g)]
        fitting = [g for g in robots if self.group(g).role == path.kind.tool_role]
        if len(robots) == 1:
            return robots[0]
        if fitting:
            return fitting[0]
        raise ExportError(f"{path.kind} path (layer {path.layer}): no robot moves its tool along it "
                          f"(groups {path.groups})")

    def controller(self) -> Controller:
        """The controller's interpolation model on this cell (`interpolation.Controller`)."""
        return Controller(self.cell, self.part_frame, self.speed_scale)
