"""Run a benchmark suite: every combination in its own worker process (local, by default one per core) or on
a Dask cluster, one JSON record per finished run in DIR/runs/ (written atomically), then results.csv and
report.md built from the records. A re-run skips the combinations whose record is there (same inputs)."""

from __future__ import annotations

import json
import os
import socket
import sys
import time
import traceback
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Optional, Sequence

from ..errors import InvalidInput
from ..files import write_atomically
from ..loop import simulate
from ..plan import plan_part
from ..problem import load_problem
from .combinations import Combination, combinations, with_planner
from .metrics import loop_metrics, plan_metrics
from .report import write_outputs

RUNS = "runs"
CONNECT_TIMEOUT_S = 20.0  # how long to try to reach a Dask scheduler


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def run_one(task: dict) -> dict:
    """Run one combination (Combination.task()) and return its record; never raises for a failing run: the
    error (type, message, the traceback's last frames) goes into the record. Runs in a worker process."""
    combo = Combination(**task)
    record = {**task, "key": combo.key, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    t0 = time.perf_counter()
    try:
        problem = with_planner(load_problem(combo.source), combo.planner, combo.max_layers)
        plan = plan_part(problem)
        metrics = plan_metrics(plan)
        if combo.strategy is not None:
            metrics.update(loop_metrics(simulate(problem, combo.strategy, seed=combo.seed, plan=plan).summary()))
        record.update(status="ok", metrics=metrics)
    except Exception as exc:  # a failed run is a result: recorded, the suite goes on
        record.update(status="failed", error_type=type(exc).__name__, error=str(exc),
                      traceback="".join(traceback.format_exception(exc)[-3:]), metrics={})
    record.update(run_time_s=round(time.perf_counter() - t0, 4), finished_at=_now())
    return record


def record_path(out: Path, combo: Combination) -> Path:
    return Path(out) / RUNS / f"{combo.key}.json"


def load_records(out: Path) -> list[dict]:
    """Every run record under out/runs/, sorted by key."""
    folder = Path(out) / RUNS
    records = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            records.append(json.loads(path.read_text()))
        except (OSError, ValueError) as exc:
            raise InvalidInput(f"{path}: not a readable run record ({exc}); delete it to run the combination again") from None
    return records


def finished(out: Path, combo: Combination, retry_failed: bool = False) -> bool:
    """A record of this combination with the same inputs is there (crashed runs, and failed runs when
    retry_failed, do not count)."""
    path = record_path(out, combo)
    if not path.is_file():
        return False
    try:
        record = json.loads(path.read_text())
    except ValueError:
        return False
    if record.get("fingerprint") != combo.fingerprint or record.get("status") == "crashed":
        return False
    return not (retry_failed and record.get("status") == "failed")


def _crash_record(combo: Combination, exc: BaseException) -> dict:
    return {**combo.task(), "key": combo.key, "status": "crashed", "error_type": type(exc).__name__,
            "error": str(exc) or repr(exc), "metrics": {}, "run_time_s": None, "worker": None, "finished_at": _now()}


@dataclass(frozen=True)
class BenchRun:
    """What one invocation of the runner did: counts, its wall time (s) and the runs' own times (s)."""

    out: Path
    planned: int  # combinations of the suite
    skipped: int  # finished before
    ran: int
    failed: int  # failed or crashed among those that ran
    crashed: int  # workers that died (these are run again on a re-run)
    wall_time_s: float  # from the first submission to the last record written
    run_time_s: float  # sum of the runs' own times in their workers
    workers: int
    notes: tuple[str, ...] = ()

    @property
    def overhead(self) -> float:
        """Wall time over the ideal (the runs' own times spread over the workers, no waiting), minus one."""
        ideal = self.run_time_s / max(1, min(self.workers, self.ran))
        return self.wall_time_s / ideal - 1.0 if ideal > 0 else 0.0


class _LocalPool:
    """A process pool on this machine (spawned workers: nothing inherited from the runner's process)."""

    def __init__(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, task: dict):
        return self.pool.submit(run_one, task)

    def as_completed(self, futures):
        from concurrent.futures import as_completed

        return as_completed(futures)

    def close(self, abort: bool = False):
        """Wait for the workers; abort (an interrupt, an error in the runner): stop them now, their runs have
        no record and run again on a re-run."""
        if abort:
            processes = list((getattr(self.pool, "_processes", None) or {}).values())  # no public way before 3.14
            self.pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                process.terminate()
        self.pool.shutdown(wait=True, cancel_futures=True)


class _DaskPool:
    """The workers of a Dask cluster (distributed.Client at `scheduler`, e.g. tcp://HOST:8786). Workers need
    waamopt installed and the problem files at the same paths (or bundled problem names)."""

    def __init__(self, scheduler: str):
        try:
            from distributed import Client
        except ImportError:
            raise InvalidInput("--scheduler needs Dask: pip install 'dask[distributed]'") from None
        try:
            self.client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, TimeoutError, ValueError) as exc:  # (ValueError: an address without a port)
            raise InvalidInput(f"Dask scheduler {scheduler!r}: cannot connect ({exc}; an address is "
                               "tcp://HOST:PORT)") from None
        self.workers = max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()))

    def submit(self, task: dict):
        return self.client.submit(run_one, task, pure=False, key=f"waamopt-bench-{task['problem']}-{os.urandom(6).hex()}")

    def as_completed(self, futures):
        from distributed import as_completed

        return as_completed(futures)

    def close(self, abort: bool = False):
        self.client.close()  # the futures this client holds are released (and cancelled) with it


def run_bench(problems: Sequence[str], out, planners: Optional[Sequence[str]] = None,
              strategies: Sequence[Optional[str]] = (None,), seeds: int = 1, workers: Optional[int] = None,
              scheduler: Optional[str] = None, max_layers: Optional[int] = None, retry_failed: bool = False,
              progress: Optional[Callable[[int, int, dict], None]] = None, report: bool = True) -> BenchRun:
    """Run every combination of the suite not finished before, in parallel; write out/runs/<key>.json per run,
    then out/results.csv and out/report.md (report=True). progress(done, total, record) before the first run
    (record None) and after each.

    problems: files, bundled names or folders; planners None: each problem's own; strategies: loop strategies
    (None = plan only); seeds: 0..seeds-1; workers: local processes (default: one per core); scheduler: a Dask
    scheduler address instead of local processes; max_layers: plan only the first N layers (fast suites)."""
    out = Path(out)
    if workers is not None and workers < 1:
        raise InvalidInput(f"workers must be >= 1, got {workers}")
    combos, notes = combinations(problems, planners, strategies, seeds, max_layers)
    todo = [c for c in combos if not finished(out, c, retry_failed)]
    t0 = time.perf_counter()
    ran = failed = crashed = 0
    run_time = 0.0
    pool = None
    if todo:  # the pool first: a scheduler that cannot be reached leaves no output folder behind
        pool = _DaskPool(scheduler) if scheduler else _LocalPool(min(len(todo), workers or os.cpu_count() or 1))
    (out / RUNS).mkdir(parents=True, exist_ok=True)
    if todo:
        if progress:
            progress(0, len(todo), None)
        try:
            futures = {pool.submit(c.task()): c for c in todo}
            for future in pool.as_completed(list(futures)):
                combo = futures[future]
                try:
                    record = future.result()
                except Exception as exc:  # the worker died (BrokenProcessPool, KilledWorker, ...)
                    record = _crash_record(combo, exc)
                write_atomically(record_path(out, combo), json.dumps(record, indent=1, default=str) + "\n")
                ran += 1
                failed += record["status"] != "ok"
                crashed += record["status"] == "crashed"
                run_time += record.get("run_time_s") or 0.0
                if progress:
                    progress(ran, len(todo), record)
        except BaseException:
            pool.close(abort=True)
            raise
        pool.close()
    wall = time.perf_counter() - t0
    if report:
        write_outputs(out, load_records(out), notes)
    return BenchRun(out, len(combos), len(combos) - len(todo), ran, failed, crashed, round(wall, 4), round(run_time, 4),
                    pool.workers if pool else (workers or os.cpu_count() or 1), tuple(notes))


def progress_bar(quiet: bool = False):
    """A tqdm progress callback for run_bench (stderr, only on a terminal), and a function that closes the bar."""
    state = {}

    def update(done: int, total: int, record: Optional[dict]):
        if quiet:
            return
        from tqdm import tqdm

        bar = state.get("bar")
        if bar is None:
            bar = state["bar"] = tqdm(total=total, desc="benchmark runs", unit="run", file=sys.stderr,
                                      disable=None)  # (None: on a terminal only)
        if record is None:
            return
        state["failed"] = state.get("failed", 0) + (record["status"] != "ok")
        bar.set_postfix_str(f"{record['key']} {record['status']}, {state['failed']} failed", refresh=False)
        bar.update(done - bar.n)

    def close():
        if state.get("bar") is not None:
            state["bar"].close()

    return update, close
