"""A plan written out: `write_plan` puts the plan folder (`plan.folder`: summary.json, layers.csv,
trajectories) together with the controller's jobs (`export`, replayed against the plan), the plots and the
3D view (`report`), as a folder that appears whole or not at all."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from .errors import WaamError
from .export import ExportSettings, ReplaySettings, replay_jobs, write_jobs
from .files import atomic_directory
from .plan import Plan
from .plan.checks import accepted_checks, plan_checks
from .plan.folder import PlanFolder, check_sample_period, write_plan_files, write_summary
from .report import write_plots, write_view


def replay_summary(folder: PlanFolder, jobs_dir: Path, cell) -> dict:
    """The exported jobs replayed against the plan folder they were written into (`export.replay`, a few
    instants per line, collisions included: what `waamopt replay JOBS --plan DIR` finds, by the same call) as
    summary.json's "replay" figures; a replay that cannot run (a job it does not model) is recorded as
    {"error": ...} and the plan is still written."""
    try:
        summary = replay_jobs(jobs_dir, cell, folder, ReplaySettings()).summary()
    except WaamError as exc:
        return {"folder": jobs_dir.name, "error": str(exc).replace(str(jobs_dir), jobs_dir.name), "problems": []}
    summary["folder"] = jobs_dir.name
    return summary


def write_plan(plan: Plan, out: Path, force: bool = False, sample_period: float = 0.02, jobs: bool = True,
               plots: bool = True, view: bool = True, export_settings=None, on_stage=None,
               accept: Sequence[str] = ()) -> Path:
    """Write a plan, the whole folder or nothing: summary.json, layers.csv, trajectories/NNN_LLL_kind.csv
    (`plan.folder.write_plan_files`), and unless switched off jobs/*.JBI (INFORM, `waamopt.export`; replayed
    against the plan, summary.json "replay": `replay_summary`), plots/*.png and view.html (`waamopt.report`).
    summary.json "checks" says whether the plan holds (`plan.checks`: the replay clean, the torch at its
    command, the joints inside their limits by the problem's acceptance floors; `accept`: checks the user
    accepts failing, with the problem file's), "holds" whether every check held or was accepted.
    on_stage(name): called before each part is written (progress)."""
    check_sample_period(sample_period)
    accepted = accepted_checks(plan.problem.spec.acceptance, accept)
    stage = on_stage or (lambda name: None)
    with atomic_directory(out, force) as tmp:
        stage("trajectories")
        summary = write_plan_files(plan, tmp, sample_period)
        if jobs:
            stage("jobs")
            written = write_jobs(plan, tmp / "jobs", export_settings or ExportSettings())
            summary["jobs"] = [f"jobs/{path.name}" for path in written]
            stage("replay")
            summary["replay"] = replay_summary(PlanFolder(tmp, summary), tmp / "jobs", plan.cell)
        if plots:
            stage("plots")
            summary["plots"] = [f"plots/{path.name}" for path in write_plots(plan, tmp / "plots")]
        if view:
            stage("view")
            write_view(plan.scene(), tmp / "view.html")
            summary["view"] = "view.html"
        checks = plan_checks(summary, plan.problem.spec.acceptance, accepted)
        summary["checks"] = {c.name: c.as_json() for c in checks}
        summary["holds"] = not any(c.fails for c in checks)
        write_summary(tmp, summary)
    return Path(out)
