"""Height tracking on a biased process: every step-wise strategy x height tracking (relative: the paper's
target; absolute: the planned top) on the bundled wall, on the calibrated aluminium plant and on plants whose
deposition is about 20 % off the library model (both signs).

Run by hand:  python benchmarks/bench_tracking.py [--layers N] [--out benchmarks/results/loop_tracking.json]
Prints one row per scenario, strategy and tracking: mean layer height STD with and without edges, the last
layer's mean error to the planned top, the RMSE to the plan, and the scans refused (1.0 = every layer's
scan refused once); open loop is the baseline of the improvement column (STD with edges).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import tempfile
import time
from pathlib import Path

import yaml

from waamopt.loop import LoopSettings, simulate
from waamopt.loop.metrics import improvement
from waamopt.pipeline import plan_part
from waamopt.problem import load_problem
from waamopt.resources import data_path

SCENARIOS = {  # plant keys over problems/scenarios/aluminium.yaml
    "calibrated": {},
    "deposits_more (a x 0.9, b + 0.1)": {"a_scale": 0.9, "b_offset": 0.1},
    "deposits_less (a x 1.1, b - 0.1)": {"a_scale": 1.1, "b_offset": -0.1},
}
RUNS = [("open_loop", "relative")] + [(s, t) for s in ("inversion", "qp", "edge_learning") for t in ("relative", "absolute")]


def problem_with(plant: dict, layers: int, folder: Path):
    data = yaml.safe_load(data_path("problems", "wall_er4043.yaml").read_text())
    data["part"] = str(data_path("parts", "wall.yaml"))
    data.setdefault("planning", {})["max_layers"] = layers
    if plant:
        data.setdefault("simulation", {})["plant"] = plant
    path = folder / "problem.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_problem(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--layers", type=int, default=22, help="layers of the wall (default: all 22)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    rows, plan = [], None
    print("| scenario | strategy | tracking | STD (mm) | STD no edges | vs open loop | last layer to plan (mm) | RMSE to plan | scans refused |")
    print("|---|---|---|---|---|---|---|---|---|")
    for scenario, plant in SCENARIOS.items():
        with tempfile.TemporaryDirectory() as tmp:
            problem = problem_with(plant, args.layers, Path(tmp))
            plan = plan if plan is not None else plan_part(problem)  # the same plan: only the plant differs
            base = None
            for strategy, tracking in RUNS:
                t0 = time.perf_counter()
                result = simulate(problem, strategy, plan=plan, settings=LoopSettings(save_scans=False, tracking=tracking))
                s = result.summary()
                refused = sum("refused" in note for note in result.notes)
                base = s["height_std_mm"] if strategy == "open_loop" else base
                gain = improvement(base, s["height_std_mm"]) if strategy != "open_loop" else None
                row = dict(scenario=scenario, strategy=strategy, tracking=tracking, height_std_mm=s["height_std_mm"],
                           height_std_no_edges_mm=s["height_std_no_edges_mm"], improvement_pct=gain,
                           final_mean_deviation_mm=s["final_mean_deviation_mm"], plan_error_rmse_mm=s["plan_error_rmse_mm"],
                           scans_refused=refused, time_s=round(time.perf_counter() - t0, 2))
                rows.append(row)
                print(f"| {scenario} | {strategy} | {tracking} | {row['height_std_mm']:.3f} | {row['height_std_no_edges_mm']:.3f} | "
                      f"{'' if gain is None else f'{gain:.1f} %'} | {row['final_mean_deviation_mm']:+.3f} | "
                      f"{row['plan_error_rmse_mm']:.3f} | {refused} |", flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        meta = {"python": platform.python_version(), "layers": args.layers}
        args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
