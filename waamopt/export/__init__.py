"""INFORM (.JBI) export for the Motoman DX200: pulses, the job as a typed value, the writer (plan ->
jobs, split and written atomically) and the reader / validator. INFORM units live only here."""

from .job import InformJob, Motion, Move, Position
from .pulses import from_pulses, pulse_ratios, soft_limits, to_pulses
from .reader import Issue, job_angles, parse_job, read_job, validate, validate_file
from .writer import (ExportSettings, SpeedRoundingWarning, arc_condition, plan_jobs, times_at, trajectory_jobs,
                     write_jobs)

__all__ = [
    "ExportSettings",
    "InformJob",
    "Issue",
    "Motion",
    "Move",
    "Position",
    "SpeedRoundingWarning",
    "arc_condition",
    "from_pulses",
    "job_angles",
    "parse_job",
    "plan_jobs",
    "pulse_ratios",
    "read_job",
    "soft_limits",
    "times_at",
    "to_pulses",
    "trajectory_jobs",
    "validate",
    "validate_file",
    "write_jobs",
]
