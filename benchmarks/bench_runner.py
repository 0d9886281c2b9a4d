"""Benchmark runner overhead and throughput: a small suite run three ways, each in a fresh process, end to end:

  direct   one process calls waamopt.bench.run_one for every combination in turn (the work, no runner)
  bench 1  `waamopt bench ... --workers 1` (worker process, records, results.csv, report.md, plots)
  bench 2  the same with 2 workers

Overhead = bench 1 / direct - 1 (target <= 5 %); speed-up = bench 1 / bench 2. Also the runner's own view:
its wall time against the sum of the runs' times in the workers.

Run by hand:  python benchmarks/bench_runner.py [--out benchmarks/results/bench_runner.json] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import write_results

SUITE = ["wall_er4043", "wall_er70s6", "blade_er4043", "wall_reach_limit"]
PLANNERS = ["nlp", "baseline"]
MAX_LAYERS = 2

DIRECT = """
import sys
from waamopt.bench import combinations, run_one
combos, _ = combinations({suite!r}, {planners!r}, max_layers={max_layers})
records = [run_one(c.task()) for c in combos]
bad = [r["key"] for r in records if r["status"] != "ok"]
print(sum(r["run_time_s"] for r in records), len(records), bad)
"""


def timed(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0, done.stdout


def summarise(results: dict) -> dict:
    """Best-of and per-repeat (paired, measured back to back) overhead and speed-up."""
    def best(key):
        return min(r["wall_s"] for r in results[key])

    pairs = list(zip(results["direct"], results["bench_1_worker"], results["bench_2_workers"]))
    return {
        "overhead_1_worker_vs_direct_best": round(best("bench_1_worker") / best("direct") - 1, 4),
        "overhead_1_worker_vs_direct_per_repeat": [round(b1["wall_s"] / d["wall_s"] - 1, 4) for d, b1, _ in pairs],
        "speedup_2_vs_1_workers_best": round(best("bench_1_worker") / best("bench_2_workers"), 3),
        "speedup_2_vs_1_workers_per_repeat": [round(b1["wall_s"] / b2["wall_s"], 3) for _, b1, b2 in pairs],
        "runner_fixed_cost_s_1_worker": [round(b1["wall_s"] - b1["runs_s"], 2) for _, b1, _ in pairs],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    python = sys.executable
    waamopt = [python, "-m", "waamopt.cli"]
    results = {"direct": [], "bench_1_worker": [], "bench_2_workers": []}
    load = [os.getloadavg()[0]]
    for _ in range(args.repeats):
        wall, out = timed([python, "-c", DIRECT.format(suite=SUITE, planners=PLANNERS, max_layers=MAX_LAYERS)])
        runs_s, n, bad = out.strip().split(" ", 2)
        results["direct"].append({"wall_s": round(wall, 2), "runs_s": round(float(runs_s), 2), "runs": int(n), "failed": bad})
        print("direct", results["direct"][-1], flush=True)
        for workers, key in ((1, "bench_1_worker"), (2, "bench_2_workers")):
            with tempfile.TemporaryDirectory() as tmp:
                wall, out = timed(waamopt + ["bench", *SUITE, "--out", tmp, "--planners", *PLANNERS, "--max-layers",
                                             str(MAX_LAYERS), "--workers", str(workers), "--quiet"])
                records = [json.loads(p.read_text()) for p in (Path(tmp) / "runs").glob("*.json")]
            runs_s = sum(r["run_time_s"] for r in records)
            results[key].append({"wall_s": round(wall, 2), "runs_s": round(runs_s, 2), "runs": len(records),
                                 "failed": [r["key"] for r in records if r["status"] != "ok"]})
            print(key, results[key][-1], flush=True)
        load.append(os.getloadavg()[0])

    summary = summarise(results)
    print(json.dumps(summary, indent=1))
    meta = {"suite": SUITE, "planners": PLANNERS, "max_layers": MAX_LAYERS, "repeats": args.repeats,
            "python": platform.python_version(), "cpus": os.cpu_count(), "load_average_1min": [round(v, 2) for v in load],
            "note": "each command a fresh process, end to end (imports included); per repeat the three back to back"}
    if args.out:
        write_results(args.out, {"meta": meta, "summary": summary, "results": results})


if __name__ == "__main__":
    main()
