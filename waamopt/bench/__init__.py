"""Batch benchmarks of planners: a suite of problem files x planners x loop strategies x seeds, run in
parallel processes or on a Dask cluster, summarised in results.csv and report.md (docs/bench.md)."""

from .combinations import PLANNERS, STRATEGIES, Combination, combinations, planner_of, with_planner
from .metrics import COLUMNS, plan_metrics, shifted_geometric_mean
from .report import TOLERANCES, Tolerance, write_outputs
from .runner import BenchRun, load_records, run_bench, run_one

__all__ = ["PLANNERS", "STRATEGIES", "Combination", "combinations", "planner_of", "with_planner", "COLUMNS",
           "plan_metrics", "shifted_geometric_mean", "TOLERANCES", "Tolerance", "write_outputs", "BenchRun",
           "load_records", "run_bench", "run_one"]
