"""INFORM (.JBI) export for the Motoman DX200: pulses, the job as a typed value, the writer (plan ->
jobs, fitted to the controller's interpolation, split and written atomically), the reader / validator and
the replay (`export.replay`: jobs read back and interpolated as the controller would, against the plan).
INFORM units live only here."""

from .job import InformJob, Motion, Move, Position
from ..cell.pulses import from_pulses, pulse_ratios, soft_limits, to_pulses
from .reader import Issue, job_angles, parse_job, read_job, validate, validate_file
from .replay import ReplayReport, ReplaySettings, read_jobs, replay_jobs, write_replay_view
from .fitting import FitSettings
from .interpolation import FollowTolerance
from .writer import (ArcRestartWarning, ExportSettings, SpeedRoundingWarning, arc_condition, layer_jobs, plan_jobs,
                     speed_step, times_at, trajectory_jobs, write_job_files, write_jobs)

__all__ = [
    "ArcRestartWarning",
    "ExportSettings",
    "FitSettings",
    "FollowTolerance",
    "InformJob",
    "Issue",
    "Motion",
    "Move",
    "Position",
    "SpeedRoundingWarning",
    "arc_condition",
    "from_pulses",
    "job_angles",
    "layer_jobs",
    "parse_job",
    "plan_jobs",
    "pulse_ratios",
    "read_job",
    "read_jobs",
    "replay_jobs",
    "ReplayReport",
    "ReplaySettings",
    "soft_limits",
    "speed_step",
    "times_at",
    "to_pulses",
    "trajectory_jobs",
    "validate",
    "validate_file",
    "write_job_files",
    "write_jobs",
    "write_replay_view",
]
