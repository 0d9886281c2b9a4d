"""Planning benchmark: time per stage for the bundled wall, blade, cylinder (continuous and step-wise) and
funnel problems, and our CasADi redundancy resolution side by side with the baseline (Drake IK point by
point, fixed torch orientation, closed-form positioner) on the same weld paths.

Run by hand:  python benchmarks/bench_planning.py [--out benchmarks/results/planning.json] [--problems ...]
              [--max-layers N]
Targets on this 2-core machine: issue 3, whole wall <= 10 s, blade <= 30 s, ours faster per waypoint and
smoother than the baseline; issue 12 (scale), every bundled problem <= 60 s (the step-wise cylinder
included), the 30 mm funnel with a 30 deg overhang <= 60 s, the continuous cylinder <= 30 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

import numpy as np

from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.resources import data_path
from common import write_results


def smoothness(q: np.ndarray) -> dict:
    """Of a joint path sampled at equal path spacing (R1 + S1 columns): total joint travel (deg) and the RMS
    second difference per sample (deg), lower is smoother."""
    dq = np.diff(q, axis=0)
    ddq = np.diff(q, 2, axis=0)
    return {"travel_deg": float(np.degrees(np.abs(dq).sum())),
            "rms_second_difference_deg": float(np.degrees(np.sqrt((ddq ** 2).sum(axis=1).mean()))),
            "max_step_deg": float(np.degrees(np.abs(dq).max()))}


def limit_margin(cell, q: np.ndarray, joints) -> float:
    return float(np.degrees(np.minimum(q[:, joints] - cell.lower[joints], cell.upper[joints] - q[:, joints]).min()))


def compare_resolvers(plan) -> dict:
    """Our weld resolutions as planned (their IPOPT solve time, warm-started layer to layer) side by side
    with the baseline on the same weld path points (each point seeded from the previous one, each layer
    from the last layer's end)."""
    from waamopt.errors import Unreachable
    from waamopt.redundancy.baseline import resolve_weld_baseline
    from waamopt.slicing.layer import Layer
    from waamopt.toolpaths import weld_path

    cell = plan.cell
    joints = list(cell.group("R1").indices) + list(cell.group("S1").indices)
    rows = {"ours": [], "baseline": []}
    failures = 0
    q_base = None
    for step in (s for s in plan.steps if s.kind == "weld"):
        layer = plan.layers[step.layer]
        n = len(step.path.s)
        tool = weld_path(layer, plan.nominal_speed, n)
        same = Layer(layer.index, tool.points, tool.normals, np.full(n, float(np.mean(layer.thickness))))
        t0 = time.perf_counter()
        try:
            b = resolve_weld_baseline(same, cell, step.path.q[0] if q_base is None else q_base)
        except Unreachable:
            failures += 1
            continue
        t_base = time.perf_counter() - t0
        q_base = b.q[-1]
        for name, q, t in (("ours", step.path.q, step.solve_time), ("baseline", b.q, t_base)):
            rows[name].append({"ms_per_waypoint": 1e3 * t / n, **smoothness(q[:, joints]),
                               "limit_margin_deg": limit_margin(cell, q, joints)})
    summary = {}
    for name, layer_rows in rows.items():
        summary[name] = {
            "median_ms_per_waypoint": float(np.median([r["ms_per_waypoint"] for r in layer_rows])),
            "mean_travel_deg_per_layer": float(np.mean([r["travel_deg"] for r in layer_rows])),
            "mean_rms_second_difference_deg": float(np.mean([r["rms_second_difference_deg"] for r in layer_rows])),
            "max_step_deg": float(max(r["max_step_deg"] for r in layer_rows)),
            "min_limit_margin_deg": float(min(r["limit_margin_deg"] for r in layer_rows)),
        }
    summary["waypoints_per_layer"] = n
    summary["baseline_layers_failed"] = failures
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", nargs="+", default=sorted(p.stem for p in data_path("problems").glob("*.yaml")),
                        help="problem names or files (default: every bundled problem)")
    parser.add_argument("--max-layers", type=int, default=None, help="plan only the first N layers of each")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    results = {}
    for name in args.problems:
        problem = load_problem(name)
        if args.max_layers:
            planning = problem.spec.planning.model_copy(update={"max_layers": args.max_layers})
            problem = dataclasses.replace(problem, spec=problem.spec.model_copy(update={"planning": planning}))
        t0 = time.perf_counter()
        plan = plan_part(problem)
        wall_clock = time.perf_counter() - t0
        s = plan.summary()
        entry = {"layers": s["layers"], "passes": s["passes"], "passes_planned": len({step.layer for step in plan.steps}),
                 "plan_wall_clock_s": round(wall_clock, 3), "timings_s": s["timings_s"],
                 "cycle_time_s": s["cycle_time_s"], "solver": s["solver"],
                 "min_collision_distance_mm": s["min_collision_distance_mm"],
                 "min_joint_limit_margin_deg": s["min_joint_limit_margin_deg"],
                 "torch_slowdowns": len(s["torch_slowdowns"])}
        if plan.part.mode == "stepwise" and not any(layer.closed for layer in plan.layers):
            entry["resolvers"] = compare_resolvers(plan)  # (closed loops turn the positioner: no baseline there)
        results[name] = entry
        print(name, json.dumps(entry, indent=1), flush=True)
    meta = {"python": platform.python_version(), "machine": platform.machine(), "cpus": __import__("os").cpu_count()}
    if args.out:
        write_results(args.out, {"meta": meta, "results": results})


if __name__ == "__main__":
    main()
