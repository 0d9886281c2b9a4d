"""The `waamopt` command. Exit codes: 0 ok, 1 a check failed (e.g. a collision), 2 bad input."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .errors import InvalidInput, WaamError
from .units import MM

# the control laws' names (waamopt.loop.strategies builds them; kept here so that --help imports nothing heavy;
# tests/test_loop.py checks the two agree)
STRATEGY_NAMES = ("open_loop", "inversion", "qp", "edge_learning", "adaptive", "adaptive_learning", "replay")
CLOSED_LOOP_NAMES = ("inversion", "qp", "edge_learning", "adaptive", "adaptive_learning")
RECOMMENDED_STRATEGY = "adaptive_learning"  # what `simulate` runs beside open_loop by default (loop.DEFAULT_STRATEGIES)

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT = 0, 1, 2
# interrupted: 128 + the signal, as a shell reports it (Ctrl-C: 130, SIGTERM: 143)
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports a command whose reader went away (`... | head`)


def cell_summary(cell, report) -> dict:
    """Groups, axes with limits, frames, home pose and its collision check, as plain data."""
    groups = []
    for g in cell.groups:
        axes = [
            {
                "name": j.name,
                "index": j.index,
                "lower_deg": round(float(np.degrees(j.lower)), 6),
                "upper_deg": round(float(np.degrees(j.upper)), 6),
                "max_vel_deg_s": round(float(np.degrees(j.max_velocity)), 6),
                "max_acc_rad_s2": j.max_acceleration,
                "pulses_per_deg": j.pulses_per_deg,
            }
            for j in cell.joints[g.start : g.stop]
        ]
        groups.append({"name": g.name, "model": g.model, "role": g.role, "axes": axes,
                       "home_deg": np.degrees(g.home).round(6).tolist()})
    tools = {
        name: {
            "tool_number": spec.tool_number,
            "home_position_mm": (cell.pose(cell.home, name)[:3, 3] / MM).round(3).tolist(),
            "home_z_axis": cell.pose(cell.home, name)[:3, 2].round(6).tolist(),
        }
        for name, spec in cell.frame_specs.items()
        if spec.tool_number is not None
    }

    def pair(p):
        return {"a": p.a, "b": p.b, "distance_mm": round(p.distance / MM, 3)}

    return {
        "name": cell.name,
        "source": cell.source,
        "n_joints": cell.n_joints,
        "groups": groups,
        "frames": list(cell.frames),
        "tools": tools,
        "home_check": {
            "collides": report.collides,
            "min_distance_mm": round(report.min_distance / MM, 3),
            "closest": pair(report.closest) if report.closest else None,
            "collisions": [pair(p) for p in report.collisions],
        },
    }


def format_cell_summary(s: dict) -> str:
    lines = [f"cell {s['name']}  ({s['source']})", f"{s['n_joints']} axes in groups:"]
    for g in s["groups"]:
        first, last = g["axes"][0]["index"], g["axes"][-1]["index"]
        lines.append(f"  {g['name']:<3} {g['model']} [{g['role']}], axes {first}-{last}, home {g['home_deg']} deg")
        for a in g["axes"]:
            lines.append(
                f"      {a['name']:<7} [{a['lower_deg']:8.1f}, {a['upper_deg']:7.1f}] deg  "
                f"{a['max_vel_deg_s']:6.1f} deg/s  {a['max_acc_rad_s2']:6.2f} rad/s^2  {a['pulses_per_deg']:.6f} pulses/deg"
            )
    lines.append("frames: " + ", ".join(s["frames"]))
    for name, t in s["tools"].items():
        lines.append(f"  tool {name} (#{t['tool_number']}) at home: {t['home_position_mm']} mm, z axis {t['home_z_axis']}")
    check = s["home_check"]
    if check["collides"]:
        pairs = "; ".join(f"{p['a']} vs {p['b']} ({p['distance_mm']:+.1f} mm)" for p in check["collisions"])
        lines.append(f"home pose: COLLISION: {pairs}")
    elif check["closest"]:
        c = check["closest"]
        lines.append(f"home pose: collision-free; closest {c['a']} vs {c['b']} at {c['distance_mm']:.1f} mm")
    else:
        lines.append(f"home pose: collision-free; nothing within {check['min_distance_mm']:.0f} mm")
    return "\n".join(lines)


def cmd_cell(args) -> int:
    from .cell import load_cell
    from .cell.collision import CollisionChecker

    cell = load_cell(args.cell_file)
    report = CollisionChecker(cell, max_distance=1.0).check(cell.home)
    summary = cell_summary(cell, report)
    print(json.dumps(summary, indent=2) if args.json else format_cell_summary(summary))
    return EXIT_CHECK_FAILED if report.collides else EXIT_OK


def _signed(mm: Optional[float]) -> str:
    return "n/a" if mm is None else f"{mm:+.3f}"


def _value(mm: Optional[float]) -> str:
    return "n/a" if mm is None else f"{mm:.3f}"


def cmd_plan(args) -> int:
    from .files import check_output_folder
    from .output import write_plan
    from .plan import plan_part
    from .plan.checks import Check, failures_text, slowdown_text
    from .plan.folder import check_sample_period
    from .plan.model import clearances_text
    from .problem import load_problem

    check_output_folder(args.out, force=args.force)  # before any planning
    check_sample_period(args.sample_period)
    problem = load_problem(args.problem)
    bar = _Progress("planning layers", args.quiet)
    plan = plan_part(problem, progress=bar.update_to)
    bar.close()
    parts = [name for name, wanted in (("jobs", not args.no_jobs), ("plots", not args.no_plots),
                                       ("view", not args.no_view)) if wanted]
    writing = _Progress("writing", args.quiet)
    stages = ["trajectories"] + [p for part in parts for p in ([part, "replay"] if part == "jobs" else [part])]

    def on_stage(name: str) -> None:
        writing.update_to(stages.index(name), len(stages), unit="part", postfix=name)

    write_plan(plan, args.out, force=args.force, sample_period=args.sample_period, jobs="jobs" in parts,
               plots="plots" in parts, view="view" in parts, on_stage=on_stage, accept=args.accept)
    writing.update_to(len(stages), len(stages), unit="part", postfix="done")
    writing.close()
    s = json.loads((Path(args.out) / "summary.json").read_text())  # what was written, checks included
    passes = f" ({s['passes']} passes)" if s["passes"] != s["layers"] else ""
    replayed = s.get("replay")
    if args.json:  # the summary on stdout, for a script; warnings stay on stderr
        print(json.dumps(dict(s, out=str(args.out))))
    else:
        print(f"planned {s['layers']} layers{passes} of {s['part']} ({s['mode']}) in {s['timings_s']['total']:.1f} s: "
              f"cycle {s['cycle_time_s']:.0f} s, min joint margin {s['min_joint_limit_margin_deg']:.1f} deg -> {args.out}")
        print(f"clearances: {clearances_text(s['clearances'], s['clearance_window_mm'])}")
        if replayed and "error" not in replayed:
            print(f"replayed the jobs: {_replay_line(replayed)}")
    for problem in (replayed or {}).get("problems", [])[:10]:
        print(f"warning: replay: {problem}", file=sys.stderr)
    if replayed and len(replayed.get("problems", [])) > 10:
        print(f"warning: replay: and {len(replayed['problems']) - 10} more (summary.json \"replay\")", file=sys.stderr)
    for slow in s["torch_slowdowns"]:
        print(f"warning: {slowdown_text(slow)}", file=sys.stderr)
    failed = failures_text([Check(name, c["held"], c["accepted"], c["found"]) for name, c in s["checks"].items()])
    for line in failed:
        print(f"error: the plan does not hold: {line}", file=sys.stderr)
    for name, c in s["checks"].items():
        if c["held"] is False and c["accepted"]:
            print(f"warning: accepted: {name}: {c['found']}", file=sys.stderr)
    return EXIT_CHECK_FAILED if failed else EXIT_OK


def cmd_check(args) -> int:
    """The checks before work on a problem or a part (seconds, no planning); 0 all hold, 1 one failed, 2 bad input."""
    from .plan.preflight import preflight, preflight_text
    from .problem import load_problem_or_part

    summary = preflight(load_problem_or_part(args.target)).summary()
    print(json.dumps(summary, indent=2) if args.json else preflight_text(summary))
    return EXIT_OK if summary["holds"] else EXIT_CHECK_FAILED


def cmd_bench(args) -> int:
    """Run a benchmark suite; 0 when every combination ran (failed plans are results), 1 if a worker crashed."""
    from .bench.runner import progress_bar, run_bench

    update, close = progress_bar(args.quiet)
    try:
        run = run_bench(args.problems, args.out, planners=args.planners, strategies=args.strategies, seeds=args.seeds,
                        workers=args.workers, scheduler=args.scheduler, max_layers=args.max_layers,
                        retry_failed=args.retry_failed, progress=update)
    finally:
        close()
    for note in run.notes:
        print(f"note: {note}")
    print(f"{run.ran} runs ({run.failed} failed, {run.skipped} finished before) of {run.planned} in {run.wall_time_s:.1f} s "
          f"on {run.workers} workers (runs' own time {run.run_time_s:.1f} s) -> {args.out}/results.csv, {args.out}/report.md")
    return EXIT_CHECK_FAILED if run.crashed else EXIT_OK


def cmd_validate(args) -> int:
    """Check INFORM job files (a folder: every *.JBI in it): print FILE:LINE: message per problem and a total;
    0 all valid, 1 problems, 2 unreadable."""
    from .export import validate_file
    from .export.reader import job_files

    cell = None
    if not args.structure_only:
        from .cell import load_cell

        cell = load_cell(args.cell)  # (None: the bundled reference cell)
    files = [path for name in args.files for path in (job_files(name) if Path(name).is_dir() else [name])]
    results = []
    for name in files:
        try:
            issues = validate_file(name, cell)
        except InvalidInput as exc:
            print(f"waamopt: error: {exc}", file=sys.stderr)
            results.append({"file": str(name), "ok": False, "error": str(exc), "issues": []})
            continue
        results.append({"file": str(name), "ok": not issues,
                        "issues": [{"line": issue.line, "message": issue.message} for issue in issues]})
        if args.json:
            continue
        for issue in issues:
            print(f"{name}:{issue.line}: {issue.message}")
        if not issues:
            print(f"{name}: ok" + (f" (limits of cell {cell.name})" if cell is not None else
                                   " (structure only: axes, tools and limits not checked)"))
    ok = sum(r["ok"] for r in results)
    unreadable = sum("error" in r for r in results)
    total = {"jobs": len(results), "ok": ok, "with_problems": len(results) - ok - unreadable, "unreadable": unreadable,
             "cell": None if cell is None else cell.name}
    if args.json:
        print(json.dumps(dict(total, files=results)))
    else:
        print(f"{len(results)} jobs: {ok} ok, {total['with_problems']} with problems"
              + (f", {unreadable} unreadable" if unreadable else ""))
    return EXIT_BAD_INPUT if unreadable else EXIT_CHECK_FAILED if ok < len(results) else EXIT_OK


def _replay_line(s: dict) -> str:
    """One line of replay figures: the cycle and, per weld and scan, path deviation and speed error."""
    planned = "" if s["planned_cycle_time_s"] is None else f" (planned {s['planned_cycle_time_s']:.1f} s)"
    parts = [f"{s['jobs']} jobs, {s['lines']} lines, cycle {s['cycle_time_s']:.1f} s{planned}"]
    for kind in ("weld", "scan"):
        k = s["by_kind"].get(kind)
        if k and k["max_path_deviation_mm"] is not None:
            speed = "n/a" if k["max_speed_error"] is None else f"{100 * k['max_speed_error']:.2f} %"
            parts.append(f"{kind} within {k['max_path_deviation_mm']:.3f} mm and {speed} of the plan")
    parts.append(f"{len(s['problems'])} problem(s)")
    return ", ".join(parts)


def format_replay(s: dict) -> str:
    """The replay report as text: totals, one line per kind of motion and per job, the problems."""
    lines = [f"replay of {s['folder']}: {_replay_line(s)}"]
    tol = s["tolerances"]
    if s["compared_with_plan"]:
        lines.append(f"  tolerances: path {tol['path_mm']:g} mm, speed {100 * tol['speed']:g} % over "
                     f"{tol['speed_window_mm']:g} mm, weld/scan line time {100 * tol['line_time']:g} %")
    for kind, k in s["by_kind"].items():
        figures = [f"{k['lines']:5d} lines"]
        for key, label, scale, unit in (("max_path_deviation_mm", "path", 1, " mm"), ("max_speed_error", "speed", 100, " %"),
                                        ("max_line_speed_error", "per line", 100, " %"),
                                        ("max_line_time_error", "line time", 100, " %")):
            if k.get(key) is not None:
                figures.append(f"{label} {scale * k[key]:.3f}{unit} ({k[key.replace('max_', 'worst_')]})")
        lines.append(f"  {kind:>8}: " + ", ".join(figures))
    clearance = ("not checked" if s["min_clearance_mm"] is None else f"{s['min_clearance_mm']:.1f} mm ({s['closest_pair']})"
                 if s["closest_pair"] else f"nothing that matters within {s['min_clearance_mm']:.0f} mm")
    lines.append(f"  joints {s['min_joint_limit_margin_deg']:.1f} deg inside their limits; clearance {clearance}")
    if s["dwell_s"] or s["waits_for_input"]:
        lines.append(f"  waits: {s['dwell_s']:.1f} s of TIMER, {s['waits_for_input']} WAIT for an input (not timed)")
    for job in s["per_job"]:
        planned = "" if job["planned_time_s"] is None else f" (planned {job['planned_time_s']:.2f} s)"
        weld = "" if job["weld_path_deviation_mm"] is None else f", weld within {job['weld_path_deviation_mm']:.3f} mm"
        if job["weld_speed_error"] is not None:
            weld += f" and {100 * job['weld_speed_error']:+.2f} %"
        lines.append(f"  {job['job']:<32} {job['lines']:5d} lines {job['time_s']:9.2f} s{planned}{weld}")
    lines += s["problems"]
    return "\n".join(lines)


def cmd_replay(args) -> int:
    """Replay INFORM jobs as the controller interpolates them; 0 within tolerances, 1 problems, 2 bad input."""
    from .cell import load_cell
    from .export.replay import ReplaySettings, replay_jobs, write_replay_view
    from .files import check_output_file
    from .plan.folder import PlanFolder

    if args.cell is None and args.plan is None:
        raise InvalidInput("replay: give the cell the jobs are for (--cell CELL) or the plan they were exported from "
                           "(--plan PLAN_DIR: its cell)")
    settings = ReplaySettings(samples_per_line=args.samples, collisions=not args.no_collisions, timing=args.timing)
    if args.view is not None:
        check_output_file(args.view)  # before the replay
    plan = None if args.plan is None else PlanFolder.open(args.plan)
    cell = load_cell(args.cell) if plan is None else plan.cell(args.cell)
    report = replay_jobs(args.jobs_dir, cell, plan, settings)
    if args.view is not None:
        write_replay_view(report, cell, args.view, plan)
    summary = report.summary()
    print(json.dumps(summary, indent=2) if args.json else format_replay(summary))
    return EXIT_OK if report.ok else EXIT_CHECK_FAILED


def cmd_simulate(args) -> int:
    """Closed loop on the simulated process: plan once, run every strategy (one subfolder each), plots and
    OUT/summary.json {"strategies": {name: {height_std_mm, height_std_no_edges_mm, rmse_mm, ...}}}."""
    from .cell import load_cell
    from .files import check_output_folder, write_atomically
    from .loop import DEFAULT_STRATEGIES, LoopSettings, simulate
    from .loop.metrics import improvement
    from .loop.plots import write_loop_plots
    from .loop.strategies import CLOSED_LOOP, require_scanner
    from .plan import plan_part
    from .problem import load_problem

    problem = load_problem(args.problem)
    names = list(dict.fromkeys(args.strategy or DEFAULT_STRATEGIES))
    require_scanner(load_cell(problem.cell_path), names, "`waamopt simulate`")  # before any planning
    if "replay" in names and not any(n in names for n in CLOSED_LOOP) and args.replay_from is None:
        raise InvalidInput("--strategy replay needs a closed-loop strategy in the same run or --replay-from FOLDER")
    out = Path(args.out)
    if out.is_dir() and any(out.iterdir()) and not args.resume:
        raise InvalidInput(f"{out}: folder exists and is not empty (use --resume to continue its runs)")
    check_output_folder(out, keep=args.resume)
    if args.replay_from is not None:
        from .loop.store import recorded_run

        recorded_run(args.replay_from)  # before any planning
    if args.resume and (out / "summary.json").is_file() and not _is_simulation(out / "summary.json"):
        raise InvalidInput(f"{out}: not the folder of a `waamopt simulate` run (its summary.json has no strategies: a "
                           "plan folder?); --resume continues only simulate output")
    bar = _Progress("planning layers", args.quiet)
    plan = plan_part(problem, progress=bar.update_to)
    bar.close()
    results = {}
    order = [n for n in names if n != "replay"] + (["replay"] if "replay" in names else [])
    for name in order:
        replay_from = None
        if name == "replay":
            source = args.replay_from or next(n for n in reversed(results) if n in CLOSED_LOOP)
            replay_from = Path(source) if args.replay_from else out / source
        bar = _Progress(name, args.quiet)
        results[name] = simulate(problem, name, seed=args.seed + (1 if name == "replay" else 0), out=out / name,
                                 plan=plan, progress=bar.update_to, resume=args.resume, replay_from=replay_from,
                                 settings=LoopSettings(tracking=args.tracking, adapt=args.adapt))
        bar.close()
    plots = write_loop_plots(results, out / "plots")
    base = results.get("open_loop")
    summary = {"problem": problem.name, "seed": args.seed, "plots": [f"plots/{p.name}" for p in plots], "strategies": {}}
    for name, result in results.items():
        entry = result.summary()
        if base is not None and name != "open_loop":
            b = base.summary()
            entry["improvement_pct"] = {k: improvement(b[k], entry[k]) for k in
                                        ("height_std_mm", "height_std_no_edges_mm", "rmse_mm")
                                        if b[k] is not None and entry[k] is not None}
        summary["strategies"][name] = entry
    write_atomically(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    for name, entry in summary["strategies"].items():
        if args.json:
            break
        print(f"{name:>14}: height STD {entry['height_std_mm']:.3f} mm (without edges {entry['height_std_no_edges_mm']:.3f}), "
              f"RMSE {entry['rmse_mm']:.3f} mm over {entry['layers']} layers in {entry['time_s']:.1f} s; against "
              f"the plan: last layer {_signed(entry['final_mean_deviation_mm'])} mm, RMSE {_value(entry['plan_error_rmse_mm'])} mm")
    warned = False
    for name, entry in summary["strategies"].items():
        for warning in entry["warnings"]:
            warned = True
            print(f"warning: {name}: {warning}", file=sys.stderr)
    print(json.dumps(dict(summary, out=str(out))) if args.json else f"-> {out}")
    return 1 if warned and args.strict else EXIT_OK


def _is_simulation(summary: Path) -> bool:
    try:
        return "strategies" in json.loads(summary.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False


def cmd_update(args) -> int:
    """The step-wise runtime step: the last layer's scan -> the next layer's speeds, re-timed weld and jobs."""
    from .loop.runtime import update_from_scan
    from .plan.folder import PlanFolder

    done = update_from_scan(args.scan_file, args.plan, cell=PlanFolder.open(args.plan).cell(args.cell),
                            tracking=args.tracking, strategy=args.strategy, adapt=args.adapt, redo=args.redo)
    record = done.record
    if args.json:  # the update's figures, the jobs to load and their replay on stdout, for a script
        print(json.dumps(dict(record, out=str(done.folder), jobs=[str(p) for p in done.jobs], replay=done.replay)))
        return EXIT_OK
    speeds = record["speeds_mm_s"]
    measured = f"layer {done.scanned_layer} measured {_signed(record['measured_offset_mm'])} mm from its planned top"
    if "carry_mm" not in record:  # a nominal command (a base layer)
        law = f"{record['kind']}, {measured}"
    else:
        estimate = record.get("model_estimate")
        law = (f"{record['strategy']}, {record['tracking']}; carry {record['carry_mm']:+.3f} mm; {measured}"
               + ("" if estimate is None else f"; model a {estimate['a']:.4f} +- {estimate['std_a']:.4f}, "
                  f"b {estimate['b']:.4f} +- {estimate['std_b']:.4f} over {estimate['layers']} layers"))
    print(f"layer {done.layer}: {len(speeds)} segments, {min(speeds):.2f}..{max(speeds):.2f} mm/s ({law}) -> {done.folder}")
    for note in record["notes"]:
        print(f"note: {note}")
    print(f"replayed the jobs: {_replay_line(done.replay)}")
    print(f"load on the controller, then start {done.jobs[0].stem}:")
    for path in done.jobs:
        print(f"  {path}")
    return EXIT_OK


def cmd_scan(args) -> int:
    """`waamopt scan import`: what a scanner and a controller recorded -> a waamopt-scan file; `waamopt scan
    export`: a scan file -> the CSV files the import reads."""
    from .cell import load_cell
    from .scanning import LaserSensor, read_scan, write_scan
    from .scanning.exporter import export_scan
    from .scanning.importer import import_csv, import_published
    from .units import MM

    cell = load_cell(args.cell)
    if args.scan_command == "export":
        scan = read_scan(args.scan_file)
        files = export_scan(scan, cell, args.out, layout=args.layout, units=args.units or "deg", force=args.force)
        print(f"wrote {scan.n_profiles} profiles of layer {scan.layer} (one row per {args.layout[:-1]}, mm) and the joint "
              f"feedback of {', '.join(log.group for log in scan.joint_logs)} ({args.units or 'deg'}) -> "
              f"{', '.join(str(f) for f in files)}")
        print(f"import back with: waamopt scan import --profiles {files[0]} --joints {' '.join(str(f) for f in files[1:])} "
              f"--layer {scan.layer} --latency-ms {scan.latency / MM:g} --out SCAN.npz")
        return EXIT_OK
    out = Path(args.out)
    if out.suffix.lower() != ".npz":
        raise InvalidInput(f"--out {out}: a waamopt-scan file ends in .npz")
    if out.exists() and not args.force:
        raise InvalidInput(f"{out}: exists (use --force to replace it)")
    latency = args.latency_ms * MM
    if args.published is not None:
        if args.joints:
            raise InvalidInput(f"--published reads the joints from {args.published}/scan_js_exe.csv: give --joints "
                               "only without --published")
        imported = import_published(args.published, cell, args.layer, latency, profiles=args.profiles,
                                    units=args.units or "rad")
    elif args.profiles is None or not args.joints:
        raise InvalidInput("give --profiles FILE and --joints FILE (or --published DIR): see `waamopt scan import --help`")
    else:
        imported = import_csv(args.profiles, args.joints, cell, args.layer, latency, units=args.units)
    write_scan(imported.scan, out)
    s = imported.scan
    inside = float(np.mean(LaserSensor().in_window(s.x, s.z)))
    print(f"imported layer {s.layer}: {s.n_profiles} profiles ({s.n_samples} samples, {100 * inside:.0f} % inside the "
          f"sensor's window) stamped {s.t[0]:.3f}..{s.t[-1]:.3f} s, joint feedback of "
          f"{', '.join(f'{log.group} ({len(log.t)} samples)' for log in s.joint_logs)} read in {imported.joint_unit}, "
          f"latency {s.latency / MM:g} ms, cell {s.cell} -> {out}")
    for note in imported.notes:
        print(f"note: {note}")
    return EXIT_OK


class _Progress:
    """A tqdm bar on stderr fed by plan_part's (done, total) callback, only on a terminal; (0, 0) restarts it."""

    def __init__(self, label: str, quiet: bool):
        self.label, self.quiet, self.bar = label, quiet, None

    def update_to(self, done: int, total: int, unit: str = "layer", postfix: Optional[str] = None):
        if self.quiet:
            return
        from tqdm import tqdm

        if self.bar is None or total == 0:
            self.close()
            if total == 0:
                return
            self.bar = tqdm(total=total, desc=self.label, unit=unit, file=sys.stderr, disable=None)  # (None: a terminal only)
        self.bar.n = done
        if postfix:
            self.bar.set_postfix_str(postfix, refresh=False)
        self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="waamopt",
        description="Plan robotic wire-arc additive manufacturing (scan-n-print) on a multi-robot cell.",
        epilog="Exit codes: 0 ok, 1 a check failed (e.g. a collision), 2 bad input.",
    )
    parser.add_argument("--version", action="version", version=f"waamopt {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="say what is being done on stderr (-v: stages and layers, -vv: every timing)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    cell = sub.add_parser("cell", help="summarise a cell file and collision-check its home pose",
                          description="Summarise a cell (groups, axes, limits, frames, tools) and check its home pose for collisions.")
    cell.add_argument("cell_file", nargs="?", default=None,
                      help="cell YAML file, or the name of a bundled cell (default: the bundled reference cell)")
    cell.add_argument("--json", action="store_true", help="print the summary as JSON")
    cell.set_defaults(run=cmd_cell)

    plan = sub.add_parser("plan", help="plan a problem: slice, resolve, collision-check and retime every layer",
                          description="Plan a problem file (or a bundled problem by name, e.g. wall_er4043): slice, "
                                      "resolve, collision-check, retime and export. Writes summary.json, layers.csv, "
                                      "trajectories/*.csv, jobs/*.JBI (INFORM), plots/*.png and view.html to OUT.")
    plan.add_argument("problem", help="problem YAML file, or the name of a bundled problem")
    plan.add_argument("--out", required=True, type=Path, help="output folder (created; refused if not empty)")
    plan.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    plan.add_argument("--sample-period", type=float, default=0.02, help="trajectory CSV sample period, s (default 0.02)")
    plan.add_argument("--json", action="store_true", help="print the plan's summary (summary.json's figures) as JSON on stdout")
    plan.add_argument("--no-jobs", action="store_true", help="do not write the INFORM jobs (jobs/*.JBI)")
    plan.add_argument("--no-plots", action="store_true", help="do not write the plots (plots/*.png)")
    plan.add_argument("--no-view", action="store_true", help="do not write the 3D web view (view.html)")
    plan.add_argument("--quiet", action="store_true", help="no progress bar (there is none unless stderr is a terminal)")
    plan.add_argument("--accept", action="append", default=[], metavar="CHECK", choices=("replay", "torch_slowdown", "joint_margin"),
                      help="accept a plan that fails this check (replay: its jobs do not replay clean; torch_slowdown: "
                           "the torch slows below its command; joint_margin: an axis comes closer to its limit than "
                           "acceptance.min_joint_margin_deg); repeatable. Without it such a plan is written and exits 1")
    plan.set_defaults(run=cmd_plan)

    check = sub.add_parser("check", help="check a problem or a part before planning it (seconds): speeds, layers, "
                                         "corners, deposition model, reach",
                           description="Check a problem file, or a part spec on its own (the reference cell, default "
                                       "settings), without planning it: the deposition model of its material and wire "
                                       "feed, the nominal torch speed, the speed caps and the layer thickness they allow, "
                                       "the placement, the layers and the corners of the section with their turn and how "
                                       "each is welded (blended or stop-turn-go), and the reach pre-check (the top layer "
                                       "of each region planned alone). Exit 0 all checks hold, 1 one failed, 2 bad input.")
    check.add_argument("target", metavar="PROBLEM|PART", help="problem or part YAML file, or a bundled name")
    check.add_argument("--json", action="store_true", help="print what was checked and found as JSON")
    check.set_defaults(run=cmd_check)

    simulate = sub.add_parser("simulate", help="closed loop (scan-n-print) on the simulated process, per strategy",
                              description="Plan a problem once, then weld, scan and update it layer by layer on the "
                                          "simulated plant and scanner for each strategy (default: open_loop and the "
                                          f"recommended {RECOMMENDED_STRATEGY}; replay replays a closed-loop run's speeds "
                                          "open loop; docs/loop.md says which law to use when). Writes "
                                          "OUT/<strategy>/ (per layer, resumable), OUT/plots/*.png, OUT/summary.json.")
    simulate.add_argument("problem", help="problem YAML file, or the name of a bundled problem")
    simulate.add_argument("--out", required=True, type=Path, help="output folder")
    simulate.add_argument("--strategy", action="append", choices=STRATEGY_NAMES,
                          help=f"a strategy to run (repeatable; default open_loop and {RECOMMENDED_STRATEGY}: edge learning "
                               "on the online model estimate, tracking the planned top; adaptive: the QP so; inversion: "
                               "the paper's law; qp, edge_learning: on the library model)")
    simulate.add_argument("--seed", type=int, default=0, help="added to the scenario's seed (default 0)")
    simulate.add_argument("--resume", action="store_true", help="continue the runs stored in OUT after their last complete layer")
    simulate.add_argument("--replay-from", default=None, help="recorded run folder for --strategy replay (default: this run's closed loop)")
    simulate.add_argument("--tracking", choices=("relative", "absolute"), default="relative",
                          help="closed-loop target: relative (the paper's: the measured layer below + the layer "
                               "height) or absolute (the planned top: a drift from the plan is made up)")
    simulate.add_argument("--adapt", action="store_true",
                          help="inversion, qp and edge_learning use the online estimate of the deposition model "
                               "(re-fitted from every layer's measured deposition; adaptive always does)")
    simulate.add_argument("--strict", action="store_true",
                          help="exit 1 if a run refused a scan, welded a layer without feedback, wrote a layer's "
                               "jobs that do not replay clean, sat on a speed cap for several layers or drifted more "
                               "than 1 mm from the plan (the warnings on stderr and in summary.json say which)")
    simulate.add_argument("--json", action="store_true", help="print the run's summary (summary.json's figures) as JSON on stdout")
    simulate.add_argument("--quiet", action="store_true", help="no progress bars (there are none unless stderr is a terminal)")
    simulate.set_defaults(run=cmd_simulate)

    update = sub.add_parser("update", help="runtime step: last layer's scan -> next layer's speeds, re-timed weld and jobs",
                            description="Step-wise scan-n-print on a real cell (docs/runbook.md): read the scan of the "
                                        "last layer (waamopt-scan .npz) and the plan folder DIR written by `waamopt "
                                        "plan`, compute the next layer's torch speeds (a closed-loop law) and write "
                                        "them with the re-timed weld and the layer's INFORM jobs (replayed; exit 1 and "
                                        "nothing written if the replay is not clean) to DIR/updates/L###/. One update "
                                        "at a time per plan folder; a layer updated already, an older layer and "
                                        "another plan's or a damaged state are refused (exit 2).")
    update.add_argument("scan_file", type=Path, help="the last layer's scan (.npz)")
    update.add_argument("--plan", required=True, type=Path, help="plan folder written by `waamopt plan`")
    update.add_argument("--cell", default=None, help="cell YAML file or bundled cell name (default: the plan's cell, else the "
                                                     "bundled one)")
    update.add_argument("--tracking", choices=("relative", "absolute"), default="relative",
                        help="target: relative (the paper's) or absolute (the planned top)")
    update.add_argument("--strategy", choices=CLOSED_LOOP_NAMES, default="qp",
                        help="the control law (default qp; adaptive: the QP tracking the planned top on the online "
                             "model estimate, kept with the plan's updates)")
    update.add_argument("--adapt", action="store_true", help="the law uses the online model estimate")
    update.add_argument("--json", action="store_true", help="print the update (update.json's figures) as JSON on stdout")
    update.add_argument("--redo", action="store_true",
                        help="compute a layer that was updated already again, from the state before it (e.g. from a "
                             "new scan of the layer below); refused without it")
    update.set_defaults(run=cmd_update)

    scan = sub.add_parser("scan", help="convert recorded scans: import a scanner's and a controller's logs, export CSV",
                          description="Convert between what a real cell records and the waamopt-scan format "
                                      "(docs/scan_format.md, \"Importing a recorded scan\").")
    scan_actions = scan.add_subparsers(dest="scan_command", required=True, metavar="ACTION")
    scan_import = scan_actions.add_parser(
        "import", help="laser profiles + joint feedback (CSV, or the published cell's folder) -> a scan file (.npz)",
        description="Make a waamopt-scan file (what `waamopt update` reads) from a laser line scanner's profiles and "
                    "the controller's joint feedback, on one clock: --profiles CSV (t_s,x_mm,z_mm: one row per sample; "
                    "or t_s,x0_mm..,z0_mm..: one row per profile) with --joints CSV (t_s and the cell's axes, e.g. "
                    "R2.S .. S1.rotate, optionally suffixed _deg, _rad or _pulses); or --published DIR, the folder the "
                    "published cell saves (scan_js_exe.csv, scan_robot_stamps.csv and the profiles as .npy / .npz; a "
                    "pickle is never loaded). Rows are sorted, exact repeats dropped, joint samples sharing a stamp "
                    "merged; a gap of the joint feedback over 50 ms where a profile was captured, or a malformed row, "
                    "is refused naming the file and the line or time (exit 2), and nothing is written.")
    scan_import.add_argument("--profiles", type=Path, default=None, metavar="FILE",
                             help="the profiles: CSV; with --published, the .npy / .npz file (default: the one in DIR)")
    scan_import.add_argument("--joints", type=Path, nargs="+", default=None, metavar="FILE",
                             help="the joint feedback: CSV, one file or one per group")
    scan_import.add_argument("--published", type=Path, default=None, metavar="DIR",
                             help="the published cell's scan folder instead of --joints")
    scan_import.add_argument("--layer", type=int, required=True, metavar="N", help="the index of the layer scanned (the plan's)")
    scan_import.add_argument("--latency-ms", type=float, default=0.0, metavar="MS",
                             help="how much the profile stamps lag the moment of capture, ms (default 0)")
    scan_import.add_argument("--units", choices=("deg", "rad", "pulses"), default=None,
                             help="the joint values' unit where the columns do not say (default deg; --published: rad); "
                                  "pulses are converted with the cell's pulses per degree")
    scan_import.add_argument("--cell", default=None, help="cell YAML file (default: the bundled reference cell)")
    scan_import.add_argument("--out", required=True, type=Path, metavar="SCAN.npz", help="the scan file to write")
    scan_import.add_argument("--force", action="store_true", help="replace an existing scan file")
    scan_export = scan_actions.add_parser(
        "export", help="a scan file (.npz) -> the CSV files `waamopt scan import` reads",
        description="Write a waamopt-scan file as DIR/profiles.csv (mm) and DIR/joints.csv (or joints_<G>.csv per "
                    "group when their stamps differ), as recorded; `waamopt scan import` reads them back.")
    scan_export.add_argument("scan_file", type=Path, metavar="SCAN.npz", help="the scan file")
    scan_export.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder (refused if not empty)")
    scan_export.add_argument("--layout", choices=("samples", "profiles"), default="samples",
                             help="one row per sample (default) or one per profile (profiles of one width only)")
    scan_export.add_argument("--units", choices=("deg", "rad", "pulses"), default=None, help="the joint values' unit (default deg)")
    scan_export.add_argument("--cell", default=None, help="cell YAML file (default: the bundled reference cell)")
    scan_export.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    scan.set_defaults(run=cmd_scan)

    bench = sub.add_parser("bench", help="benchmark planners and loop strategies on a suite of problems",
                           description="Run every combination of problems x planners x strategies x seeds in parallel "
                                       "(local processes, or a Dask cluster with --scheduler); one record per run in "
                                       "OUT/runs/ (a re-run skips finished ones), then OUT/results.csv and OUT/report.md.")
    bench.add_argument("problems", nargs="+", metavar="PROBLEM", help="problem files, bundled names or folders of them")
    bench.add_argument("--out", required=True, type=Path, help="output folder (kept between runs)")
    bench.add_argument("--planners", nargs="+", default=None, metavar="NAME",
                       help="nlp, nlp_optimised, baseline (default: each problem's own planning keys)")
    bench.add_argument("--strategies", nargs="+", default=["plan"], metavar="NAME",
                       help=f"loop strategies (the speed update): {', '.join(n for n in STRATEGY_NAMES if n != 'replay')}"
                            f" (docs/loop.md says which to use when; {RECOMMENDED_STRATEGY} is recommended); 'plan' = "
                            "planning only (default)")
    bench.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 per combination (default 1)")
    bench.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core)")
    bench.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="run on this Dask scheduler's workers")
    bench.add_argument("--max-layers", type=int, default=None, help="plan only the first N layers (fast suites)")
    bench.add_argument("--retry-failed", action="store_true", help="run failed combinations again")
    bench.add_argument("--quiet", action="store_true", help="no progress bar (there is none unless stderr is a terminal)")
    bench.set_defaults(run=cmd_bench)

    check = sub.add_parser("validate", help="check INFORM job files (.JBI): structure, counts, line endings, limits",
                           description="Check Motoman INFORM job files: CRLF line endings, ASCII, sections, NPOS "
                                       "counts, position use, instruction syntax and ranges, arc on/off balance; "
                                       "and the cell's axes, tool numbers and soft limits in pulses (--cell, by "
                                       "default the bundled reference cell). Prints FILE:LINE: message for each "
                                       "problem and a total line; exit 0 valid, 1 problems, 2 unreadable.")
    check.add_argument("files", nargs="+", metavar="FILE.JBI", help="job files, or folders (every *.JBI in them)")
    check.add_argument("--cell", default=None, help="cell YAML file or bundled cell name whose limits and tools the jobs "
                                                    "must respect (default: the bundled reference cell)")
    check.add_argument("--json", action="store_true", help="print the results (per file and in total) as JSON")
    check.add_argument("--structure-only", action="store_true",
                       help="check the file's structure only, against no cell (no axes, tools or limits)")
    check.set_defaults(run=cmd_validate)

    replay = sub.add_parser("replay", help="replay INFORM jobs as the controller interpolates them, against the plan",
                            description="Read the jobs of JOBS_DIR back (in the order the parent job calls them), "
                                        "reconstruct the motion the controller interpolates between their points "
                                        "(MOVJ joint-linear, MOVL straight in the robot's base frame, timing from the "
                                        "written pulses and speeds; PL ignored) and report joint limits, collisions and "
                                        "cycle time; with --plan also the tool's distance from the planned path and its "
                                        "speed relative to the part. Exit 0 within tolerances, 1 problems, 2 bad input.")
    replay.add_argument("jobs_dir", type=Path, metavar="JOBS_DIR", help="folder of .JBI files (a plan's jobs/)")
    replay.add_argument("--cell", default=None, help="cell YAML file or bundled cell name the jobs are for (default "
                                                     "with --plan: the plan's cell)")
    replay.add_argument("--plan", type=Path, default=None, metavar="PLAN_DIR", help="plan folder written by `waamopt plan` to compare with")
    replay.add_argument("--view", type=Path, default=None, metavar="FILE", help="write the replayed motion as the 3D web view (HTML)")
    replay.add_argument("--samples", type=int, default=4, help="instants reconstructed per motion line, 1 to "
                                                               "100 (default 4)")
    replay.add_argument("--timing", choices=("written", "planned"), default="written",
                        help="line times from the written speeds (default) or from the plan (the interpolation alone)")
    replay.add_argument("--no-collisions", action="store_true", help="do not check collisions (faster)")
    replay.add_argument("--json", action="store_true", help="print the report as JSON")
    replay.set_defaults(run=cmd_replay)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    import signal
    import threading

    from .errors import interrupt_signal, interrupted, on_interrupt

    import logging

    root, handler = logging.getLogger(), None
    level = root.level
    if args.verbose:  # what is being done, on stderr, for this command only (not into a later caller's stream)
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("waamopt: %(name)s: %(message)s"))
        root.addHandler(handler)
        root.setLevel(logging.INFO if args.verbose == 1 else logging.DEBUG)
    main_thread = threading.current_thread() is threading.main_thread()
    handled = (signal.SIGINT, signal.SIGTERM)  # Ctrl-C, and what `kill`, CI and systemd send: handled alike
    previous = {s: signal.signal(s, on_interrupt) for s in handled} if main_thread else {}

    def stopped() -> int:
        number = interrupt_signal() or signal.SIGINT
        print(f"waamopt: interrupted by {signal.Signals(number).name} (nothing half-written is left)", file=sys.stderr)
        return 128 + number

    try:
        status = args.run(args)
        sys.stdout.flush()  # here, so that a closed pipe is seen below and not at exit
        return status
    except BrokenPipeError:  # stdout closed early (`waamopt cell --json | head`): stop quietly, as Python's
        _silence_stdout()  # documentation recommends for SIGPIPE (the signal module's note)
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        return stopped()
    except InvalidInput as exc:
        print(f"waamopt: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except WaamError as exc:
        print(f"waamopt: {exc}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    except Exception:
        if interrupted():  # a Ctrl-C that surfaced as another error (e.g. an import cut short: ImportError)
            return stopped()
        raise
    finally:
        if handler is not None:
            root.removeHandler(handler)
            root.setLevel(level)
        for number, restored in previous.items():
            signal.signal(number, restored)


def _silence_stdout() -> None:
    """Point stdout at devnull, so that the interpreter's last flush at exit does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (AttributeError, OSError, ValueError):  # (a stdout without a file descriptor: a test's capture)
        pass


if __name__ == "__main__":
    sys.exit(main())
