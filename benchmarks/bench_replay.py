"""Benchmark of the point fitting and the job replay on the bundled plans (issue 14, requirements 1 and 3).

Run by hand:  python benchmarks/bench_replay.py [--problems wall_er4043 blade_er4043 cylinder_er4043]
              [--out benchmarks/results/replay.json]
Per problem: plans it once, exports its jobs with every path sample (the export before the fitting) and
fitted (the default), and for each: motion lines per job (total, largest job, the weld jobs), the arc
restarts (ARCON beyond one per weld), export time (s); then replays both against the plan, with the
written speeds and with the plan's line times (the interpolation alone, without the rounding of V / VJ),
and reports per kind the largest path deviation (mm), speed error over 5 mm and per line, line time error,
the problems found, the cycle time against the plan, and the replay's time (s, collisions included).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
import warnings
from pathlib import Path

from waamopt.export import ExportSettings, plan_jobs, replay_jobs, write_jobs
from waamopt.export.replay import ReplaySettings
from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.resources import data_path
from common import write_results

PROBLEMS = ("wall_er4043", "blade_er4043", "cylinder_er4043")
KINDS = ("weld", "scan", "approach", "retract")


def export_figures(plan, settings: ExportSettings) -> dict:
    """Lines per job and arc restarts of a plan's jobs, and the export time (s)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        jobs = plan_jobs(plan, settings)[1:]
        seconds = time.perf_counter() - t0
    lines = {job.name: len(job.motions) for job in jobs}
    welds = {name: n for name, n in lines.items() if "_WELD" in name}
    arcs = sum(job.text().count("ARCON") for job in jobs)
    weld_steps = sum(1 for step in plan.steps if step.kind == "weld")
    return {"export_s": round(seconds, 3), "jobs": len(jobs), "lines": sum(lines.values()),
            "largest_job": max(lines.values()), "weld_job_lines": welds, "arc_restarts": arcs - weld_steps,
            "warnings": sorted({type(w.message).__name__ for w in caught})}


def replay_figures(plan, folder: Path, timing: str) -> dict:
    report = replay_jobs(folder, plan.cell, plan, ReplaySettings(timing=timing))
    s = report.summary()
    by_kind = {k: {key: v for key, v in s["by_kind"][k].items() if not key.startswith("worst_")}
               for k in KINDS if k in s["by_kind"]}
    return {"ok": s["ok"], "problems": len(s["problems"]), "first_problems": s["problems"][:3],
            "cycle_time_s": s["cycle_time_s"], "planned_cycle_time_s": s["planned_cycle_time_s"],
            "min_clearance_mm": s["min_clearance_mm"], "by_kind": by_kind, "replay_s": s["replay_time_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", nargs="+", default=list(PROBLEMS))
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    args = parser.parse_args()
    results: dict = {"python": platform.python_version(), "machine": platform.machine(), "problems": {}}
    for name in args.problems:
        t0 = time.perf_counter()
        plan = plan_part(load_problem(data_path("problems", f"{name}.yaml")))
        entry: dict = {"plan_s": round(time.perf_counter() - t0, 2)}
        for label, settings in (("every_sample", ExportSettings(fitting=None)), ("fitted", ExportSettings())):
            figures = export_figures(plan, settings)
            with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
                warnings.simplefilter("ignore")
                folder = Path(tmp) / "jobs"
                write_jobs(plan, folder, settings)
                figures["replay"] = {timing: replay_figures(plan, folder, timing) for timing in ("written", "planned")}
            entry[label] = figures
        results["problems"][name] = entry
        print(json.dumps({name: entry}, indent=1), flush=True)
    if args.out:
        write_results(args.out, results)


if __name__ == "__main__":
    main()
