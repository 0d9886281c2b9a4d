"""The reach pre-check (issue 15, item 6): how soon a part the cell cannot reach fails, and what the check costs
a part that plans. Each case runs with `planning.reach_check` on and off, one after the other in one process.

    python benchmarks/bench_reach_check.py --out benchmarks/results/reach_check.json [--cases wall_800mm ...]

Cases: `wall_800mm` (the paper's wall section, 800 mm tall: 342 layers, every placement candidate tried),
`tube_540mm` (the cylinder's section, 300 layers of 1.8 mm, continuous on the multi-turn cell, yaw 0 only:
with the check off it solves the helix turn by turn before it fails), and the bundled `wall_er4043`,
`blade_er4043`, `cylinder_er4043` (they plan: the check's cost). Per run: wall time (s) of `plan_part`,
the outcome (planned, or the error's type and message), the layers reported done before a failure, and the
check's own time (`reach_check_s`, from the plan's stats where it planned).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from planning import short_tube_problem, tall_wall_problem  # noqa: E402  (the tests' problem writers)

from waamopt.errors import WaamError  # noqa: E402
from waamopt.plan import plan_part  # noqa: E402
from waamopt.problem import load_problem  # noqa: E402
from waamopt.resources import data_path  # noqa: E402
from common import write_results  # noqa: E402

CASES = ("wall_800mm", "tube_540mm", "wall_er4043", "blade_er4043", "cylinder_er4043")


def problem_file(case: str, folder: Path, reach_check: bool) -> Path:
    """The case's problem file (written into folder) with planning.reach_check set."""
    if case == "wall_800mm":
        path = tall_wall_problem(folder, 800.0)
    elif case == "tube_540mm":
        path = short_tube_problem(folder, 300)
    else:
        path = folder / f"{case}.yaml"
        data = yaml.safe_load(data_path("problems", f"{case}.yaml").read_text())
        data["part"] = str(data_path("parts", Path(data["part"]).name))
        path.write_text(yaml.safe_dump(data))
    data = yaml.safe_load(path.read_text())
    data.setdefault("planning", {})["reach_check"] = reach_check
    if case == "tube_540mm":
        data["placement"] = {"yaw_deg": 0.0}
    path.write_text(yaml.safe_dump(data))
    return path


def run(case: str, reach_check: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        problem = load_problem(problem_file(case, Path(tmp), reach_check))
        done = []
        t0 = time.perf_counter()
        try:
            plan = plan_part(problem, progress=lambda layers, _total: done.append(layers))
            outcome = {"outcome": "planned", "reach_check_s": plan.solver_stats.get("reach_check_s"),
                       "cycle_time_s": round(sum(s.trajectory.duration for s in plan.steps), 1)}
        except WaamError as exc:
            outcome = {"outcome": type(exc).__name__, "message": str(exc)[:400]}
        seconds = time.perf_counter() - t0
    return {"seconds": round(seconds, 1), "layers_done_max": max(done, default=0), **outcome}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    args = parser.parse_args()
    results: dict = {"python": platform.python_version(), "machine": platform.machine(), "cases": {}}
    for case in args.cases:
        entry = {label: run(case, on) for label, on in (("check_on", True), ("check_off", False))}
        entry["ratio_off_over_on"] = round(entry["check_off"]["seconds"] / entry["check_on"]["seconds"], 2)
        results["cases"][case] = entry
        print(json.dumps({case: entry}, indent=1), flush=True)
    if args.out:
        write_results(args.out, results)


if __name__ == "__main__":
    main()
