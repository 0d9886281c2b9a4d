"""Benchmark of retiming: an 8-axis (R1 + S1) weld path with a 40-segment speed profile.

Run by hand:  python benchmarks/bench_retiming.py [--out benchmarks/results/retiming.json] [--repeats 15]
Prints JSON: median wall time of `retime` (TOPP-RA + dense sampling + verification) for 65 and 500 path
samples, split into the TOPP-RA solve and the rest, plus grid size, dense samples, trajectory duration,
attempts and the verified limit ratios. The first call (which imports toppra, ~1.4 s) is reported apart.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' meshes and example paths

import numpy as np

from common import median_time, write_results
from waamopt.cell import load_cell
from waamopt.retiming import build_retiming, relative_speed, retime
from weld_examples import example_weld_path, piecewise_speeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()

    cell = load_cell()
    results: dict[str, object] = {"python": platform.python_version(), "machine": platform.machine()}
    rng = np.random.default_rng(0)
    speeds_40 = rng.uniform(0.005, 0.015, 40)  # m/s, 5..15 mm/s

    t0 = time.perf_counter()
    first = example_weld_path(cell, 65)
    retime(first, cell, piecewise_speeds(first.s[-1], speeds_40))
    results["first_call_incl_toppra_import_s"] = time.perf_counter() - t0

    for n in (65, 500):
        path = example_weld_path(cell, n)
        speeds = piecewise_speeds(path.s[-1], speeds_40)
        problem = build_retiming(path, cell, speeds)
        trajectory = retime(path, cell, speeds)
        scale_v, scale_a = trajectory.velocity_scale, trajectory.acceleration_scale
        key = f"weld_{n}_samples"
        results[key] = {
            "retime_median_ms": 1e3 * median_time(lambda: retime(path, cell, speeds), args.repeats),
            "build_median_ms": 1e3 * median_time(lambda: build_retiming(path, cell, speeds), args.repeats),
            "toppra_solve_median_ms": 1e3 * median_time(lambda: problem.solve(scale_v, scale_a), args.repeats),
            "relative_speed_fk_median_ms": 1e3 * median_time(lambda: relative_speed(trajectory, cell), 5),
            "path_length_m": float(path.s[-1]),
            "gridpoints": int(len(trajectory.grid)),
            "dense_samples": int(len(trajectory.t)),
            "duration_s": trajectory.duration,
            "attempts": trajectory.attempts,
            "velocity_ratio": trajectory.report.velocity_ratio,
            "acceleration_ratio": trajectory.report.acceleration_ratio,
            "speed_error": trajectory.report.speed_error,
            "max_shortfall_m_per_s": float(trajectory.shortfall.max()),
        }
    print(json.dumps(results, indent=2))
    if args.out is not None:
        write_results(args.out, results)


if __name__ == "__main__":
    main()
