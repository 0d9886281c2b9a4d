"""The benchmark's outputs, built from the run records alone: results.csv (one row per run, columns in
metrics.COLUMNS), report.md (success rates under named tolerances, shifted geometric means of planning time
per planner and their ratios to the baseline, a table per problem, the failures) and plots/*.png."""

from __future__ import annotations

import csv
import io
import math
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..files import atomic_file, write_atomically
from .combinations import PLAN_ONLY, PLANNERS
from .metrics import COLUMN_NAMES, STAGES, number, shifted_geometric_mean

SGM_SHIFT_S = 1.0  # shift of the shifted geometric means of times (s)
BASELINE = "baseline"


@dataclass(frozen=True)
class Tolerance:
    """When a run counts as a success: it planned, within the time limit, and the plan meets these margins
    (None: not checked). Failed runs count in the means of planning time at the time limit."""

    name: str
    time_limit_s: float
    min_clearance_mm: Optional[float] = None
    min_joint_margin_deg: Optional[float] = None
    max_speed_shortfall_mm_s: Optional[float] = None  # the retimed weld keeps the commanded torch speed
    max_weld_step_deg: Optional[float] = None  # no joint jumps between weld samples (baseline branch flips)

    def success(self, row: dict) -> bool:
        if row.get("status") != "ok" or (number(row.get("t_plan_s")) or math.inf) > self.time_limit_s:
            return False
        checks = (("min_clearance_mm", self.min_clearance_mm, 1), ("min_joint_margin_deg", self.min_joint_margin_deg, 1),
                  ("max_speed_shortfall_mm_s", self.max_speed_shortfall_mm_s, -1), ("weld_max_step_deg", self.max_weld_step_deg, -1))
        for column, bound, sign in checks:
            value = number(row.get(column))
            if bound is not None and (value is None or sign * (value - bound) < 0):
                return False
        return True


TOLERANCES = {
    # default: a plan the cell can run (every motion inside the joint limits and collision-free, as planned)
    "default": Tolerance("default", time_limit_s=1800.0, min_clearance_mm=0.0, min_joint_margin_deg=0.0),
    # strict: room to spare for a real cell (calibration errors, path deviations) and a weld the controller runs at
    # the commanded speed without joint jumps
    "strict": Tolerance("strict", time_limit_s=600.0, min_clearance_mm=3.0, min_joint_margin_deg=5.0,
                        max_speed_shortfall_mm_s=0.1, max_weld_step_deg=5.0),
}


# ------------------------------------------------------------------------------------------- rows, CSV


def rows_of(records: Sequence[dict]) -> list[dict]:
    """One flat row per record, with every column of metrics.COLUMNS (missing values empty)."""
    rows = []
    for r in records:
        row = {name: r.get(name) for name in COLUMN_NAMES}
        row.update(r.get("metrics") or {})
        row["strategy"] = r.get("strategy") or PLAN_ONLY
        row["success"] = int(r.get("status") == "ok")
        rows.append({name: row.get(name) for name in COLUMN_NAMES})
    return sorted(rows, key=lambda row: (row["problem"] or "", _planner_order(row["planner"]), row["strategy"], row["seed"] or 0))


def _planner_order(name) -> int:
    order = list(PLANNERS)
    return order.index(name) if name in order else len(order)


def results_csv(rows: Sequence[dict]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMN_NAMES, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    return buffer.getvalue()


# ------------------------------------------------------------------------------------------- summaries


def _groups(rows, *keys):
    out: dict[tuple, list[dict]] = {}
    for row in rows:
        out.setdefault(tuple(row[k] for k in keys), []).append(row)
    return out


def _median(rows, column) -> Optional[float]:
    values = [v for v in (number(r.get(column)) for r in rows if r["status"] == "ok") if v is not None]
    return float(np.median(values)) if values else None


def planner_summary(rows: Sequence[dict], tolerance: Tolerance = TOLERANCES["default"]) -> dict:
    """Per planner: runs, success rates, the shifted geometric mean of the planning time over the problems every
    planner ran (runs failing `tolerance` at its time limit) and of the weld resolution time (over the runs
    that planned), with ratios to the baseline's. The plan-only runs when there are any (loop runs plan the
    same again). Returns {"problems": [...], "planners": {name: {...}}}."""
    rows = [r for r in rows if r["strategy"] == PLAN_ONLY] or list(rows)
    by_planner = _groups(rows, "planner")
    problem_sets = [{r["problem"] for r in group} for group in by_planner.values()]
    common = sorted(set.intersection(*problem_sets)) if problem_sets else []
    out = {}
    for (planner,), group in sorted(by_planner.items(), key=lambda item: _planner_order(item[0][0])):
        entry = {"runs": len(group), "ok": sum(r["status"] == "ok" for r in group)}
        for name, tol in TOLERANCES.items():
            entry[f"success_{name}"] = sum(tol.success(r) for r in group) / len(group)
        on_common = [r for r in group if r["problem"] in common]
        times = [number(r["t_plan_s"]) if tolerance.success(r) else tolerance.time_limit_s for r in on_common]
        entry["sgm_t_plan_s"] = shifted_geometric_mean(times, SGM_SHIFT_S) if times else math.nan
        welds = [number(r["t_weld_resolve_s"]) for r in on_common
                 if r["status"] == "ok" and number(r["t_weld_resolve_s"]) is not None]
        entry["sgm_t_weld_resolve_s"] = shifted_geometric_mean(welds, SGM_SHIFT_S) if welds else math.nan
        out[planner] = entry
    base = out.get(BASELINE)
    for entry in out.values():
        for column in ("t_plan_s", "t_weld_resolve_s"):
            ref = base[f"sgm_{column}"] if base else math.nan
            entry[f"ratio_{column}"] = entry[f"sgm_{column}"] / ref if ref and not math.isnan(ref) else math.nan
    return {"problems": common, "planners": out}


# ------------------------------------------------------------------------------------------- markdown


def _fmt(value, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _table(header: Sequence[str], body: Sequence[Sequence]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in body]
    return lines


PROBLEM_COLUMNS = (  # (column, header, digits)
    ("t_plan_s", "planning time (s)", 2), ("t_weld_resolve_s", "weld resolution (s)", 2),
    ("cycle_time_s", "cycle time (s)", 0), ("min_joint_margin_deg", "min joint margin (deg)", 1),
    ("min_clearance_mm", "min clearance (mm)", 1), ("weld_max_step_deg", "largest weld step (deg)", 2),
    ("max_speed_shortfall_mm_s", "speed shortfall (mm/s)", 2),
)
LOOP_COLUMNS = (
    ("height_std_mm", "height STD (mm)", 2), ("height_std_no_edges_mm", "STD w/o edges (mm)", 2),
    ("rmse_mm", "tracking RMSE (mm)", 2), ("cad_mean_mm", "CAD mean (mm)", 2), ("cad_max_mm", "CAD max (mm)", 2),
)


def headline_table(rows: Sequence[dict]) -> list[str]:
    """The summary table: per planner, success rates under each tolerance and the shifted geometric means of
    planning and weld resolution time with their ratios to the baseline."""
    summary = planner_summary(rows)
    header = ["planner", "runs", *(f"success ({name})" for name in TOLERANCES),
              "planning time, SGM (s)", "ratio to baseline", "weld resolution, SGM of planned runs (s)", "ratio to baseline"]
    body = [[planner, e["runs"], *(f"{100 * e[f'success_{n}']:.0f} %" for n in TOLERANCES),
             _fmt(e["sgm_t_plan_s"]), _fmt(e["ratio_t_plan_s"]), _fmt(e["sgm_t_weld_resolve_s"]),
             _fmt(e["ratio_t_weld_resolve_s"])]
            for planner, e in summary["planners"].items()]
    return _table(header, body)


def report_markdown(rows: Sequence[dict], notes: Sequence[str] = (), plots: Sequence[str] = ()) -> str:
    summary = planner_summary(rows)
    finished = sorted(r["finished_at"] for r in rows if r.get("finished_at"))
    problems = sorted({r["problem"] for r in rows})
    strategies = sorted({r["strategy"] for r in rows})
    seeds = sorted({r["seed"] for r in rows if r["seed"] is not None})
    hosts = sorted({str(r["worker"]).split(":")[0] for r in rows if r.get("worker")})
    lines = ["# Benchmark of planners", "",
             f"{len(rows)} runs ({sum(r['status'] == 'ok' for r in rows)} planned) of {len(problems)} problems "
             f"({', '.join(problems)}); planners {', '.join(summary['planners'])}; strategies {', '.join(strategies)}; "
             f"seeds {', '.join(map(str, seeds))}"
             + (f"; finished {finished[0]} to {finished[-1]}" if finished else "")
             + (f"; workers on {', '.join(hosts)}" if hosts else "") + f" (report built on {platform.node()}).",
             "",
             f"Times are wall-clock seconds inside the worker (pipeline stage clocks). SGM: shifted geometric mean "
             f"(shift {SGM_SHIFT_S:g} s) over the plan-only runs (if any) of the problems every planner ran "
             f"({', '.join(summary['problems']) or 'none'}); for planning time a run that fails the default "
             f"tolerance counts at its time limit, weld resolution counts the runs that planned. Ratios are to the "
             f"baseline's SGM (below 1: faster).", "",
             "Tolerances: " + "; ".join(_describe(t) for t in TOLERANCES.values()) + ".", "",
             "## Summary", "", *headline_table(rows), ""]
    if notes:
        lines += [*(f"- {note}" for note in notes), ""]
    for problem in problems:
        group = [r for r in rows if r["problem"] == problem]
        loop = [c for c in LOOP_COLUMNS if any(number(r.get(c[0])) is not None for r in group)]
        header = ["planner", "strategy", "runs", "success", *(h for _, h, _ in PROBLEM_COLUMNS + tuple(loop))]
        body = []
        for (planner, strategy), runs in sorted(_groups(group, "planner", "strategy").items(),
                                                key=lambda item: (_planner_order(item[0][0]), item[0][1])):
            body.append([planner, strategy, len(runs), f"{sum(r['status'] == 'ok' for r in runs)}/{len(runs)}",
                         *(_fmt(_median(runs, c), d) for c, _, d in PROBLEM_COLUMNS + tuple(loop))])
        layers = sorted({f"{r['layers_planned']} of {r['layers_total']}" for r in group if r["status"] == "ok"})
        lines += [f"## {problem}", "", f"Layers planned: {', '.join(layers) or '-'}. Medians over the runs that planned.", "",
                  *_table(header, body), ""]
    failures = [r for r in rows if r["status"] != "ok"]
    if failures:
        lines += ["## Failures", ""]
        lines += [f"- `{r['key']}` ({r['status']}): {r['error_type']}: {str(r['error']).splitlines()[0][:400]}"
                  for r in failures]
        lines.append("")
    if plots:
        lines += ["## Plots", ""] + [f"![{Path(p).stem}]({p})" for p in plots] + [""]
    lines += ["Columns of results.csv: docs/bench.md.", ""]
    return "\n".join(lines)


def _describe(t: Tolerance) -> str:
    parts = [f"planned within {t.time_limit_s:g} s"]
    for label, value, unit in (("clearance >=", t.min_clearance_mm, "mm"), ("joint margin >=", t.min_joint_margin_deg, "deg"),
                               ("speed shortfall <=", t.max_speed_shortfall_mm_s, "mm/s"),
                               ("weld joint step <=", t.max_weld_step_deg, "deg")):
        if value is not None:
            parts.append(f"{label} {value:g} {unit}")
    return f"**{t.name}**: " + ", ".join(parts)


# ------------------------------------------------------------------------------------------- plots


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def write_plots(rows: Sequence[dict], folder: Path) -> list[Path]:
    """Planning time per problem and planner (log scale, failures marked), the stages of it, and the loop's
    height STD per strategy when there are loop runs. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    written = []
    problems = sorted({r["problem"] for r in rows})
    planners = sorted({r["planner"] for r in rows}, key=_planner_order)
    if not problems:
        return written
    x = np.arange(len(problems))
    width = 0.8 / max(1, len(planners))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(problems)), 4.0))
    for k, planner in enumerate(planners):
        heights, failed = [], []
        for problem in problems:
            group = [r for r in rows if r["problem"] == problem and r["planner"] == planner]
            heights.append(_median(group, "t_plan_s") or 0.0)
            failed.append(bool(group) and all(r["status"] != "ok" for r in group))
        bars = ax.bar(x + (k - (len(planners) - 1) / 2) * width, heights, width, label=planner)
        for bar, bad in zip(bars, failed):
            if bad:
                ax.annotate("failed", (bar.get_x() + bar.get_width() / 2, 0.03), xycoords=("data", "axes fraction"),
                            ha="center", va="bottom", rotation=90, fontsize=8, color=bar.get_facecolor())
    if any(r["status"] == "ok" for r in rows):
        ax.set_yscale("log")
    ax.set_xticks(x, problems, rotation=25, ha="right")
    ax.set_ylabel("planning time, median (s)")
    ax.legend()
    ax.grid(axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    written.append(folder / "planning_time.png")
    _save(fig, written[-1])

    labels, stacks = [], []
    for problem in problems:
        for planner in planners:
            group = [r for r in rows if r["problem"] == problem and r["planner"] == planner and r["status"] == "ok"]
            if group:
                labels.append(f"{problem}\n{planner}")
                stacks.append([_median(group, f"t_{stage}_s") or 0.0 for stage in STAGES])
    if stacks:
        stacks = np.array(stacks)
        fig, ax = plt.subplots(figsize=(max(6.0, 0.75 * len(labels)), 4.5))
        bottom = np.zeros(len(labels))
        for j, stage in enumerate(STAGES):
            ax.bar(np.arange(len(labels)), stacks[:, j], 0.7, bottom=bottom, label=stage)
            bottom += stacks[:, j]
        ax.set_xticks(np.arange(len(labels)), labels, rotation=60, ha="right", fontsize=7)
        ax.set_ylabel("planning time by stage, median (s)")
        ax.legend(fontsize=7, ncol=4)
        fig.tight_layout()
        written.append(folder / "stages.png")
        _save(fig, written[-1])

    loop_rows = [r for r in rows if r["strategy"] != PLAN_ONLY and number(r.get("height_std_mm")) is not None]
    if loop_rows:
        keys = sorted({(r["problem"], r["planner"], r["strategy"]) for r in loop_rows})
        fig, ax = plt.subplots(figsize=(max(6.0, 0.8 * len(keys)), 4.0))
        pos = np.arange(len(keys))
        for offset, column, label in ((-0.2, "height_std_mm", "with edges"), (0.2, "height_std_no_edges_mm", "without edges")):
            values = [_median([r for r in loop_rows if (r["problem"], r["planner"], r["strategy"]) == key], column) or 0.0
                      for key in keys]
            ax.bar(pos + offset, values, 0.4, label=label)
        ax.set_xticks(pos, [f"{p}\n{pl} {s}" for p, pl, s in keys], rotation=60, ha="right", fontsize=7)
        ax.set_ylabel("mean layer height STD (mm)")
        ax.legend()
        fig.tight_layout()
        written.append(folder / "loop_height_std.png")
        _save(fig, written[-1])
    return written


def write_outputs(out, records: Sequence[dict], notes: Sequence[str] = ()) -> tuple[Path, Path]:
    """results.csv, plots/ and report.md in `out`, from the run records. Returns (csv path, report path)."""
    out = Path(out)
    rows = rows_of(records)
    csv_path = write_atomically(out / "results.csv", results_csv(rows))
    plots = write_plots(rows, out / "plots")
    report = write_atomically(out / "report.md", report_markdown(rows, notes, [str(p.relative_to(out)) for p in plots]))
    return csv_path, report
