"""Benchmark of the cell: batched FK throughput, single-configuration collision latency, trajectory check.

Run by hand:  python benchmarks/bench_cell.py [--out benchmarks/results/cell.json]
Targets (issue 2): >= 1e5 six-axis FK/s batched in numpy; one 14-axis collision check <= 50 us median;
a 1000-sample trajectory check <= 50 ms.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

from common import median_time, write_results
from waamopt.cell import load_cell
from waamopt.cell.collision import CollisionChecker


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    args = parser.parse_args()

    cell = load_cell()
    rng = np.random.default_rng(0)
    results: dict[str, float] = {}

    for n in (1_000, 10_000, 100_000):
        configs = rng.uniform(cell.lower, cell.upper, size=(n, cell.n_joints))
        t = median_time(lambda: cell.pose(configs, "R1.torch"), 7)
        results[f"fk_numpy_batched_{n}_per_s"] = n / t
    configs = rng.uniform(cell.lower, cell.upper, size=(10_000, cell.n_joints))
    t = median_time(lambda: cell.jacobian(configs, "R1.torch"), 7)
    results["jacobian_numpy_batched_10000_per_s"] = 10_000 / t
    q = configs[0]
    results["fk_numpy_single_us"] = median_time(lambda: cell.pose(q, "R1.torch"), 2000) * 1e6
    f = cell.casadi_pose("R1.torch")
    results["fk_casadi_single_us"] = median_time(lambda: f(q), 2000) * 1e6

    checker = CollisionChecker(cell, max_distance=0.1)
    home = cell.home
    near = home.copy()
    near[:6] = np.radians([-20.8, 50.5, 28.7, 23.8, -67.7, -63.1])  # torch low over the positioner
    for label, q in (("home", home), ("near_positioner", near)):
        results[f"collides_{label}_us"] = median_time(lambda: checker.collides(q), 5000) * 1e6
        results[f"check_distances_{label}_us"] = median_time(lambda: checker.check(q), 2000) * 1e6

    # A 1000-sample trajectory of all 14 axes: R1 and S1 move, R2 scans; checked as given (no densifying).
    s = np.linspace(0, 1, 1000)[:, None]
    start, stop = near.copy(), near.copy()
    start[0] -= np.radians(40)
    stop[0] -= np.radians(10)
    stop[6:12] += np.radians([10, 5, -5, 0, 10, 0])
    stop[13] += np.radians(90)
    trajectory = start + s * (stop - start)
    results["trajectory_1000_samples_ms"] = median_time(
        lambda: checker.check_trajectory(trajectory, max_step=None), 15
    ) * 1e3
    results["trajectory_1000_samples_collides"] = float(checker.check_trajectory(trajectory, max_step=None).collides)

    results = {k: round(v, 3) for k, v in results.items()}
    meta = {"python": platform.python_version(), "machine": platform.machine(), "cpus": __import__("os").cpu_count()}
    print(json.dumps({"meta": meta, "results": results}, indent=2))
    if args.out:
        write_results(args.out, {"meta": meta, "results": results})


if __name__ == "__main__":
    main()
