"""Benchmark of the plan reports: time to write the plots and the 3D view, and the view's size, for the
bundled problems (the wall also cut to its first 2 layers, as the tests plan it).

Run by hand:  python benchmarks/bench_report.py [--out benchmarks/results/report.json] [--keep DIR] [--problems ...]
Targets (issue 4): plots of the 2-layer wall in a few seconds; its view a few MB.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import yaml

from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.report import write_plots, write_view
from waamopt.resources import data_path


def problem_file(name: str, folder: Path, max_layers: int | None) -> Path:
    data = yaml.safe_load(data_path("problems", f"{name}.yaml").read_text())
    data["part"] = str(data_path("parts", Path(data["part"]).name))
    if max_layers:
        data.setdefault("planning", {})["max_layers"] = max_layers
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    parser.add_argument("--keep", type=Path, default=None, help="write the plots and views under this folder")
    parser.add_argument("--problems", nargs="*", default=["wall_er4043:2", "wall_er4043", "blade_er4043"],
                        help="problem names, optionally :max_layers")
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as scratch:
        tmp = args.keep or Path(scratch)
        tmp.mkdir(parents=True, exist_ok=True)
        for spec in args.problems:
            name, _, layers = spec.partition(":")
            plan = plan_part(load_problem(problem_file(name, tmp, int(layers) if layers else None)))
            t0 = time.perf_counter()
            write_plots(plan, tmp / spec / "plots")
            plots_s = time.perf_counter() - t0
            info = write_view(plan.scene(), tmp / spec / "view.html")
            results[spec] = {"layers_planned": len({s.layer for s in plan.steps if s.kind == "weld"}),
                             "cycle_time_s": round(plan.cycle_time, 1), "plots_s": round(plots_s, 2),
                             "view_s": round(info.seconds, 2), "view_mb": round(info.size / 1e6, 2),
                             "view_frames": info.frames}
            print(spec, results[spec], flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"machine": platform.node(), "python": platform.python_version(),
                                        "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
