"""Export timing: does every written motion line run in its planned time?

Run by hand:  python benchmarks/bench_export_timing.py [--problems wall_er4043 blade_er4043 cylinder_er4043]
                  [--tolerance 0.01] [--out benchmarks/results/export_timing.json]

For each bundled problem: plan it, write its jobs (`write_jobs`), read them back in the order the parent job
calls them (`reader.parse_job`), recompute the time of every motion line from its written pulses and V / VJ
(`export.timing.job_line_times`, the writer's line-time model) and compare it with the planned time between
the line's end points: each written point is matched to the plan sample it was written from (the first
later sample with the same pulse counts on every unit of the job), whose time the plan's parametrization
gives (`times_at`). A job's positioning line (a no-op when the jobs run in sequence) is not counted.
Prints per problem and kind: lines, lines off by more than the tolerance, the worst line with its job,
file line, planned and written time.

The jobs are written at every path sample (`ExportSettings(fitting=None)`), where a written point is a plan
sample and the rounding weighs most (2 mm lines). The fitted jobs `waamopt plan` writes by default put some
points between samples; their line times against the plan are measured by benchmarks/bench_replay.py.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from waamopt.export import ExportSettings, parse_job, times_at, to_pulses, write_jobs
from waamopt.export.job import ARC_CONTINUED, Motion, cell_group_name
from waamopt.export.timing import job_line_times, job_rows
from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.resources import data_path
from common import write_results

PROBLEMS = ("wall_er4043", "blade_er4043", "cylinder_er4043")
KINDS = ("weld", "scan", "approach", "retract", "move")


def plan_samples(plan) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Every path sample of the plan in execution order (a motion's first sample, the previous one's last,
    only once): the kind of the motion that ends there, the time (s) from the plan's start, q (N, n_joints)."""
    kinds, times, qs, start = [], [], [], 0.0
    for i, step in enumerate(plan.steps):
        trajectory = step.trajectory
        t = start + times_at(trajectory, trajectory.path.s)
        first = 0 if i == 0 else 1
        kinds += [step.kind] * (len(t) - first)
        times.append(t[first:])
        qs.append(trajectory.path.q[first:])
        start += trajectory.duration
    return kinds, np.concatenate(times), np.vstack(qs)


def called_jobs(folder: Path, cell) -> list:
    """The layer jobs in the order the parent calls them, parsed by the reader: [(ReadJob, file name)]."""
    parent = next(p for p in folder.iterdir() if p.stem.endswith("_MAIN"))
    main_job, issues = parse_job(parent.read_bytes(), cell)
    if issues:
        raise SystemExit(f"{parent}: " + "; ".join(map(str, issues)))
    out = []
    for line in main_job.job.instructions:
        if isinstance(line, str) and line.startswith("CALL JOB:"):
            path = folder / f"{line[9:]}.JBI"
            read, issues = parse_job(path.read_bytes(), cell)
            if issues:
                raise SystemExit(f"{path}: " + "; ".join(map(str, issues)))
            out.append((read, path.name))
    return out


def line_errors(plan, folder: Path, coordinated: bool = False) -> list[dict]:
    """One record per written motion line (positioning lines left out): kind, job file, file line, planned
    and written time (s)."""
    cell = plan.cell
    kinds, t_plan, q_plan = plan_samples(plan)
    plan_pulses = {g.name: to_pulses(cell, g.name, q_plan[:, g.start:g.stop]) for g in cell.groups}
    pointer, q_end, records = 0, np.array(plan.steps[0].trajectory.path.q[0], dtype=float), []
    for read, file_name in called_jobs(folder, cell):
        job = read.job
        rows = job_rows(job, cell, q_end)
        times = job_line_times(job, cell, q_end, coordinated=coordinated)
        groups = [cell_group_name(u) for units in job.groups for u in units]
        motion_lines = [n for i, n in zip(job.instructions, read.instruction_lines) if isinstance(i, Motion)]
        positioning = job.instructions[0] != ARC_CONTINUED
        for k, row in enumerate(rows):
            if k == 0 and positioning:
                continue
            written = {g: to_pulses(cell, g, row[cell.group(g).start:cell.group(g).stop]) for g in groups}
            same = np.ones(len(t_plan) - pointer - 1, dtype=bool)
            for g in groups:
                same &= np.all(plan_pulses[g][pointer + 1:] == written[g], axis=1)
            hits = np.flatnonzero(same)
            if not len(hits):
                raise SystemExit(f"{file_name}:{motion_lines[k]}: the written point is no later sample of the plan")
            match = pointer + 1 + int(hits[0])
            records.append({"kind": kinds[match], "job": file_name, "line": motion_lines[k],
                            "planned_s": float(t_plan[match] - t_plan[pointer]), "written_s": float(times[k])})
            pointer = match
        q_end = rows[-1]
    return records


def summary(records: list[dict], tolerance: float) -> dict:
    out = {}
    for kind in KINDS:
        rows = [r for r in records if r["kind"] == kind]
        if not rows:
            continue
        error = np.array([r["written_s"] / r["planned_s"] - 1.0 for r in rows])
        worst = rows[int(np.argmax(np.abs(error)))]
        out[kind] = {"lines": len(rows), "off": int(np.sum(np.abs(error) > tolerance)),
                     "worst": {**worst, "error": float(worst["written_s"] / worst["planned_s"] - 1.0)}}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", nargs="+", default=list(PROBLEMS))
    parser.add_argument("--tolerance", type=float, default=0.01, help="relative time error counted as off")
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    args = parser.parse_args()
    results: dict[str, object] = {"python": platform.python_version(), "tolerance": args.tolerance, "problems": {}}
    print(f"{'problem':<18} {'kind':<9} {'lines':>6} {'> tol':>6}  worst line (job:line, planned -> written)")
    for name in args.problems:
        t0 = time.perf_counter()
        plan = plan_part(load_problem(data_path("problems", f"{name}.yaml")))
        t_plan = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            write_jobs(plan, Path(tmp) / "jobs", ExportSettings(fitting=None))  # every sample: see the docstring
            t_export = time.perf_counter() - t0
            records = line_errors(plan, Path(tmp) / "jobs")
        table = summary(records, args.tolerance)
        results["problems"][name] = {"plan_s": t_plan, "export_s": t_export, "kinds": table}
        for kind, row in table.items():
            w = row["worst"]
            print(f"{name:<18} {kind:<9} {row['lines']:>6} {row['off']:>6}  {w['job']}:{w['line']}, "
                  f"{w['planned_s']:.4f} s -> {w['written_s']:.4f} s ({w['error']:+.2%})")
    if args.out:
        write_results(args.out, results)


if __name__ == "__main__":
    main()
