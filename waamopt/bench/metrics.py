"""What a benchmark run measures: the columns of results.csv (name, unit, meaning) and the functions that
read them off a Plan and a closed-loop result. Units are in the column names (_s, _mm, _deg)."""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from ..plan import Plan

STAGES = ("load", "build", "place", "slice", "resolve", "geometry", "retime", "collision")

# (column, meaning); one row per run in results.csv, in this order
COLUMNS: tuple[tuple[str, str], ...] = (
    ("key", "the run's identifier: problem.planner.strategy.sSEED[.LMAX_LAYERS]"),
    ("problem", "problem name (its file's `name`)"),
    ("source", "the problem file, or bundled problem name, given to the runner"),
    ("planner", "planner: nlp, nlp_optimised or baseline"),
    ("strategy", "closed-loop speed update (open_loop, inversion, qp, edge_learning), or 'plan' for planning only"),
    ("seed", "seed of the simulated loop (plan-only runs: the repetition)"),
    ("max_layers", "planning.max_layers override of the suite (empty: every layer)"),
    ("status", "ok, failed (the run raised: see error), or crashed (the worker died; run again on a re-run)"),
    ("success", "1 if status is ok, else 0"),
    ("error_type", "exception class of a failed run"),
    ("error", "its message (names the layer, motion, point or pair)"),
    ("run_time_s", "wall time of the whole run in its worker (plan, metrics and loop)"),
    ("worker", "host:pid of the worker process"),
    ("finished_at", "UTC time the run finished (ISO 8601)"),
    ("layers_total", "layers of the sliced part"),
    ("layers_planned", "layers planned (all, or planning.max_layers)"),
    ("t_plan_s", "planning time: plan_part's total over its stages"),
    *((f"t_{stage}_s", f"planning time in stage '{stage}' (pipeline stage clock)") for stage in STAGES),
    ("t_weld_resolve_s", "redundancy resolution of the weld paths alone (sum of their solve times)"),
    ("cycle_time_s", "duration of every motion of the plan (weld, scan, moves)"),
    ("weld_time_s", "duration of the welds (arc on)"),
    ("min_joint_margin_deg", "smallest distance of any joint from its limit over every motion"),
    ("min_clearance_mm", "smallest signed distance between collision shapes over every motion (part included)"),
    ("closest_pair", "the pair at that distance"),
    ("weld_max_step_deg", "largest joint change (R1 + S1) between neighbouring weld path samples"),
    ("weld_rms_second_difference_deg", "RMS second difference of the weld joint paths per sample (R1 + S1), smoothness"),
    ("weld_travel_deg_per_layer", "joint travel of R1 + S1 per weld, mean over the layers"),
    ("max_speed_shortfall_mm_s", "largest amount the retimed torch speed falls short of the command"),
    ("placement_yaw_deg", "yaw of the placement that planned"),
    ("loop_layers", "layers printed in the simulated closed loop"),
    ("height_std_mm", "mean over layers of the layer height STD, with the edges (simulated loop)"),
    ("height_std_no_edges_mm", "the same without the arc on / off edges"),
    ("rmse_mm", "height tracking RMSE against the target (simulated loop)"),
    ("cad_mean_mm", "mean distance of the printed surface to the CAD after ICP"),
    ("cad_max_mm", "largest distance of the printed surface to the CAD after ICP"),
    ("t_loop_s", "time of the simulated closed loop (LoopResult time_s)"),
)
COLUMN_NAMES = tuple(name for name, _ in COLUMNS)
LOOP_KEYS = {"layers": "loop_layers", "height_std_mm": "height_std_mm", "height_std_no_edges_mm": "height_std_no_edges_mm",
             "rmse_mm": "rmse_mm", "cad_mean_mm": "cad_mean_mm", "cad_max_mm": "cad_max_mm", "time_s": "t_loop_s"}


def _weld_smoothness(plan: Plan) -> dict:
    joints = [i for g in plan.cell.groups if g.role in ("weld", "positioner") for i in g.indices]
    welds = [s.path.q[:, joints] for s in plan.welds()]
    if not welds:
        return {}
    steps = np.concatenate([np.abs(np.diff(q, axis=0)).ravel() for q in welds])
    second = np.concatenate([(np.diff(q, 2, axis=0) ** 2).sum(axis=1) for q in welds if len(q) > 2] or [np.zeros(1)])
    travel = [float(np.abs(np.diff(q, axis=0)).sum()) for q in welds]
    return {"weld_max_step_deg": round(math.degrees(float(steps.max())), 4),
            "weld_rms_second_difference_deg": round(math.degrees(float(np.sqrt(second.mean()))), 5),
            "weld_travel_deg_per_layer": round(math.degrees(float(np.mean(travel))), 3)}


def plan_metrics(plan: Plan) -> dict:
    """The plan columns of a Plan (plan.plan_part)."""
    s = plan.summary()
    timings = s["timings_s"]
    out = {"layers_total": s["layers"],
           "layers_planned": len(plan.planned_layers()),
           "t_plan_s": timings["total"],
           **{f"t_{stage}_s": timings.get(stage, 0.0) for stage in STAGES},
           "t_weld_resolve_s": round(sum(step.solve_time for step in plan.welds()), 4),
           "cycle_time_s": s["cycle_time_s"], "weld_time_s": s["weld_time_s"],
           "min_joint_margin_deg": s["min_joint_limit_margin_deg"], "min_clearance_mm": s["min_collision_distance_mm"],
           "closest_pair": s["closest_pair"], "max_speed_shortfall_mm_s": s["max_speed_shortfall_mm_s"],
           "placement_yaw_deg": s["placement_yaw_deg"]}
    out.update(_weld_smoothness(plan))
    return out


def loop_metrics(summary: dict) -> dict:
    """The loop columns of `LoopResult.summary()` (waamopt.loop); keys it lacks stay empty."""
    return {column: summary[key] for key, column in LOOP_KEYS.items() if summary.get(key) is not None}


def shifted_geometric_mean(values, shift: float) -> float:
    """exp(mean(ln(v + shift))) - shift: a mean of run times that ratios dominate, not the longest runs, while
    the shift (same unit as v) keeps the shortest from dominating in turn (qpbenchmark's summary)."""
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return math.nan
    if np.any(v < 0) or not np.all(np.isfinite(v)) or shift <= 0:
        raise ValueError("shifted_geometric_mean: needs finite values >= 0 and a shift > 0")
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def number(value) -> Optional[float]:
    """A CSV cell as a float (None if empty or not a number)."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None
