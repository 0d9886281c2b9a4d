"""Shared by the benchmark scripts."""

import time

import numpy as np


def median_time(fn, repeats: int) -> float:
    """Median wall time (s) of `repeats` calls of fn()."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def write_results(path, results: dict) -> None:
    """Write a benchmark's numbers as indented JSON to path (its folder made; nothing half-written)."""
    import json
    from pathlib import Path

    from waamopt.files import write_atomically

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, json.dumps(results, indent=2) + "\n")
