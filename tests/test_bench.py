"""The batch benchmark (waamopt.bench): combinations by name, metrics and the shifted geometric mean, the
report built from run records, and the runner end to end (local processes and a Dask cluster on loopback:
real plans of one wall layer, a failing problem recorded without stopping the others, re-runs that skip)."""

import csv
import json
import math
import os
import re
from pathlib import Path

import pytest
import yaml

from waamopt.bench import (COLUMNS, PLANNERS, STRATEGIES, TOLERANCES, combinations, load_records, planner_of, run_bench,
                           shifted_geometric_mean, with_planner)
from waamopt.bench.metrics import COLUMN_NAMES
from waamopt.bench.report import planner_summary, report_markdown, results_csv, rows_of
from waamopt.cli import main
from waamopt.errors import InvalidInput
from waamopt.problem import load_problem
from waamopt.resources import data_path

DOCS = Path(__file__).resolve().parents[1] / "docs" / "bench.md"


@pytest.fixture
def broken(tmp_path):
    """A problem that loads but fails in planning at once: its torch speed is outside the speed caps."""
    spec = yaml.safe_load(data_path("problems", "wall_er4043.yaml").read_text())
    spec.update(name="wall_too_fast", part=str(data_path("parts", "wall.yaml")), process={"torch_speed_mm_s": 50})
    path = tmp_path / "wall_too_fast.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


# ------------------------------------------------------------------------------------------ combinations


def test_combinations_are_the_product_of_problems_planners_strategies_and_seeds():
    combos, notes = combinations(["wall_er4043", "blade_er4043"], ["nlp", "baseline"], [None, "qp"], seeds=3)
    assert len(combos) == 2 * 2 * 2 * 3 and not notes
    assert len({c.key for c in combos}) == len(combos)
    assert {(c.problem, c.planner, c.strategy, c.seed) for c in combos} == {
        (p, pl, s, k) for p in ("wall_er4043", "blade_er4043") for pl in ("nlp", "baseline") for s in (None, "qp") for k in range(3)}
    assert "wall_er4043.baseline.qp.s2" in {c.key for c in combos}


def test_default_planner_is_the_problems_own_and_the_baseline_skips_continuous_parts(tmp_path):
    spec = yaml.safe_load(data_path("problems", "wall_er4043.yaml").read_text())
    spec.update(name="wall_baseline", part=str(data_path("parts", "wall.yaml")), planning={"resolver": "baseline"})
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(spec))
    combos, _ = combinations([str(tmp_path / "p.yaml"), "wall_er4043"])
    assert [(c.problem, c.planner, c.strategy) for c in combos] == [("wall_baseline", "baseline", None), ("wall_er4043", "nlp", None)]
    combos, notes = combinations(["cylinder_er4043"], ["nlp", "baseline"])
    assert [c.planner for c in combos] == ["nlp"]
    assert notes and "baseline" in notes[0] and "cylinder_er4043" in notes[0]


def test_planner_names_set_the_planning_keys():
    problem = load_problem("wall_er4043")
    for name in PLANNERS:
        planned = with_planner(problem, name, max_layers=2)
        assert planner_of(planned.spec.planning) == name
        assert planned.spec.planning.max_layers == 2
        assert planned.spec.planning.path_spacing_mm == problem.spec.planning.path_spacing_mm  # the rest is kept
    assert with_planner(problem, "nlp_optimised").resolution_settings.positioner_mode == "optimised"


@pytest.mark.parametrize("kwargs, words", [
    ({"planners": ["nlp", "ipopt"]}, ["'ipopt'", "nlp_optimised", "baseline"]),
    ({"strategies": ["qp", "pid"]}, ["'pid'", *STRATEGIES]),
    ({"seeds": 0}, ["seeds"]),
    ({"max_layers": 0}, ["max_layers"]),
])
def test_bad_suites_are_refused_with_the_known_names(kwargs, words):
    with pytest.raises(InvalidInput) as err:
        combinations(["wall_er4043"], **kwargs)
    assert all(w in str(err.value) for w in words)


def test_two_files_with_one_problem_name_are_refused(tmp_path):
    (tmp_path / "copy.yaml").write_text(data_path("problems", "wall_er4043.yaml").read_text()
                                        .replace("../parts/wall.yaml", str(data_path("parts", "wall.yaml"))))
    with pytest.raises(InvalidInput, match="also the name of"):
        combinations(["wall_er4043", str(tmp_path / "copy.yaml")])


def test_a_folder_means_every_problem_file_in_it():
    combos, _ = combinations([str(data_path("problems"))], ["nlp"])
    assert {c.problem for c in combos} == {load_problem(p).name for p in data_path("problems").glob("*.yaml")}


# ------------------------------------------------------------------------------------------ metrics, report


def test_shifted_geometric_mean():
    assert shifted_geometric_mean([1.0, 4.0], 1e-12) == pytest.approx(2.0)
    assert shifted_geometric_mean([1.0, 4.0], 1.0) == pytest.approx(math.sqrt(10.0) - 1.0)
    assert shifted_geometric_mean([3.0, 3.0, 3.0], 1.0) == pytest.approx(3.0)
    # one slow outlier moves it far less than the arithmetic mean
    assert shifted_geometric_mean([1.0, 1.0, 1.0, 100.0], 1.0) < 5.0  # arithmetic mean 25.75
    with pytest.raises(ValueError):
        shifted_geometric_mean([-1.0], 1.0)


def record(problem, planner, status="ok", t=10.0, weld=1.0, strategy=None, seed=0, **metrics):
    base = {"layers_total": 22, "layers_planned": 22, "t_plan_s": t, "t_weld_resolve_s": weld, "cycle_time_s": 600.0,
            "min_joint_margin_deg": 60.0, "min_clearance_mm": 4.0, "weld_max_step_deg": 0.2, "max_speed_shortfall_mm_s": 0.0}
    key = f"{problem}.{planner}.{strategy or 'plan'}.s{seed}"
    out = {"key": key, "problem": problem, "source": problem, "planner": planner, "strategy": strategy, "seed": seed,
           "max_layers": None, "status": status, "run_time_s": t + 0.1, "worker": "host:1", "finished_at": "2026-01-01T00:00:00+00:00",
           "metrics": {**base, **metrics} if status == "ok" else {}}
    if status != "ok":
        out.update(error_type="Unreachable", error="layer 3: weld point 7 of 34: no IK\nmore detail")
    return out


def test_planner_summary_counts_failures_at_the_time_limit_and_compares_with_the_baseline():
    records = [record("wall", "nlp", t=4.0, weld=0.5), record("blade", "nlp", t=9.0, weld=1.0),
               record("wall", "baseline", t=8.0, weld=2.0), record("blade", "baseline", status="failed"),
               record("wall", "nlp", t=50.0, strategy="qp")]  # loop runs plan again: not in the planner summary
    summary = planner_summary(rows_of(records))
    nlp, base = summary["planners"]["nlp"], summary["planners"]["baseline"]
    limit = TOLERANCES["default"].time_limit_s
    assert summary["problems"] == ["blade", "wall"]
    assert nlp["sgm_t_plan_s"] == pytest.approx(shifted_geometric_mean([4.0, 9.0], 1.0))
    assert base["sgm_t_plan_s"] == pytest.approx(shifted_geometric_mean([8.0, limit], 1.0))
    assert base["sgm_t_weld_resolve_s"] == pytest.approx(2.0)  # the runs that planned
    assert nlp["ratio_t_plan_s"] == pytest.approx(nlp["sgm_t_plan_s"] / base["sgm_t_plan_s"])
    assert base["ratio_t_plan_s"] == pytest.approx(1.0)
    assert (nlp["success_default"], base["success_default"]) == (1.0, 0.5)


def test_strict_tolerance_refuses_joint_jumps_and_thin_clearances():
    rows = rows_of([record("blade", "baseline", weld_max_step_deg=135.0), record("blade", "nlp"),
                    record("wall", "nlp", min_clearance_mm=1.0), record("wall", "baseline", t=5000.0),
                    record("cube", "baseline", min_joint_margin_deg=-14.4)])
    strict, default = TOLERANCES["strict"], TOLERANCES["default"]
    assert {r["key"]: strict.success(r) for r in rows} == {"blade.baseline.plan.s0": False, "blade.nlp.plan.s0": True,
                                                          "wall.nlp.plan.s0": False, "wall.baseline.plan.s0": False,
                                                          "cube.baseline.plan.s0": False}
    assert {r["key"]: default.success(r) for r in rows} == {"blade.baseline.plan.s0": True, "blade.nlp.plan.s0": True,
                                                           "wall.nlp.plan.s0": True,
                                                           "wall.baseline.plan.s0": False,  # 5000 s: beyond the limit
                                                           "cube.baseline.plan.s0": False}  # beyond a joint limit


def test_report_has_a_table_per_problem_the_failures_and_loop_columns_only_with_loop_runs():
    records = [record("wall", "nlp"), record("wall", "baseline", t=6.0), record("blade", "nlp", status="failed"),
               record("blade", "nlp", strategy="qp", height_std_mm=0.4, height_std_no_edges_mm=0.2, rmse_mm=0.3,
                      cad_mean_mm=0.5, cad_max_mm=2.0, loop_layers=21, t_loop_s=30.0)]
    text = report_markdown(rows_of(records), notes=["cylinder: baseline left out"], plots=["plots/planning_time.png"])
    assert "## wall" in text and "## blade" in text and "## Summary" in text
    wall = text.split("## wall")[1].split("##")[0]
    blade = text.split("## blade")[1].split("##")[0]
    assert "height STD" not in wall and "height STD (mm)" in blade and "| qp |" in blade
    assert "`blade.nlp.plan.s0` (failed): Unreachable: layer 3: weld point 7 of 34: no IK" in text
    assert "more detail" not in text  # first line of the message only
    assert "cylinder: baseline left out" in text and "![planning_time](plots/planning_time.png)" in text
    assert re.search(r"\| nlp \| 2 \| 50 % \|", text)  # plan-only runs: 1 of 2 planned (the qp run is a loop run)


def test_results_csv_has_every_documented_column_and_one_row_per_run():
    rows = rows_of([record("wall", "nlp"), record("wall", "baseline", status="failed")])
    table = list(csv.DictReader(results_csv(rows).splitlines()))
    assert list(table[0]) == list(COLUMN_NAMES) and len(table) == 2
    assert {(r["planner"], r["success"], r["strategy"]) for r in table} == {("nlp", "1", "plan"), ("baseline", "0", "plan")}
    documented = DOCS.read_text()
    assert all(f"`{name}`" in documented for name, _ in COLUMNS), "docs/bench.md documents every column"


# ------------------------------------------------------------------------------------------ the runner


@pytest.mark.slow
def test_local_runner_records_every_run_survives_a_failure_and_skips_finished_runs(tmp_path, broken):
    out = tmp_path / "bench"
    seen = []
    run = run_bench(["wall_er4043", str(broken)], out, planners=["nlp", "baseline"], max_layers=1, workers=2,
                    progress=lambda done, total, rec: seen.append((done, total, rec and rec["key"])))
    assert (run.planned, run.ran, run.skipped, run.failed, run.crashed) == (4, 4, 0, 2, 0)
    assert seen[0] == (0, 4, None) and [d for d, _, _ in seen[1:]] == [1, 2, 3, 4]
    records = {r["key"]: r for r in load_records(out)}
    assert set(records) == {f"{p}.{pl}.plan.s0.L1" for p in ("wall_er4043", "wall_too_fast") for pl in ("nlp", "baseline")}
    for planner in ("nlp", "baseline"):
        ok = records[f"wall_er4043.{planner}.plan.s0.L1"]
        assert ok["status"] == "ok" and ok["metrics"]["layers_planned"] == 1 and ok["metrics"]["layers_total"] == 22
        m = ok["metrics"]
        assert 0 < m["t_weld_resolve_s"] <= m["t_resolve_s"] <= m["t_plan_s"] <= ok["run_time_s"]
        assert m["min_clearance_mm"] > 0 and m["min_joint_margin_deg"] > 0 and m["cycle_time_s"] > 0
        bad = records[f"wall_too_fast.{planner}.plan.s0.L1"]
        assert bad["status"] == "failed" and bad["error_type"] == "InvalidInput" and "speed caps [33.3, 20] mm/s" in bad["error"]
    # the outputs are built from the records
    table = list(csv.DictReader((out / "results.csv").read_text().splitlines()))
    assert len(table) == 4 and sorted(r["success"] for r in table) == ["0", "0", "1", "1"]
    report = (out / "report.md").read_text()
    assert "## wall_er4043" in report and "## Failures" in report and (out / "plots" / "planning_time.png").stat().st_size > 1000
    assert not list(out.rglob(".*"))  # no temporary files left
    # a re-run skips what is finished, failures included (unless asked to retry them)
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    again = run_bench(["wall_er4043", str(broken)], out, planners=["nlp", "baseline"], max_layers=1, workers=2)
    assert (again.ran, again.skipped) == (0, 4)
    assert stamps == {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    # a changed problem file is run again; a different max_layers is another combination
    broken.write_text(broken.read_text().replace("torch_speed_mm_s: 50", "torch_speed_mm_s: 60"))
    changed = run_bench([str(broken)], out, planners=["nlp"], max_layers=1, workers=1)
    assert (changed.ran, changed.skipped) == (1, 0)
    assert "speed caps [40, 20] mm/s" in json.loads((out / "runs" / "wall_too_fast.nlp.plan.s0.L1.json").read_text())["error"]
    retried = run_bench([str(broken)], out, planners=["baseline"], max_layers=1, workers=1, retry_failed=True)
    assert retried.ran == 1


def test_an_interrupted_suite_keeps_its_finished_runs_and_resumes(tmp_path, broken):
    out = tmp_path / "interrupted"

    def interrupt(done, total, record):
        if record is not None:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_bench([str(broken)], out, planners=["nlp", "baseline"], workers=1, progress=interrupt, report=False)
    assert len(load_records(out)) == 1
    resumed = run_bench([str(broken)], out, planners=["nlp", "baseline"], workers=1)
    assert (resumed.ran, resumed.skipped) == (1, 1) and len(load_records(out)) == 2


@pytest.mark.slow
def test_dask_cluster_on_loopback_runs_the_suite(tmp_path, broken, monkeypatch):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        out = tmp_path / "dask"
        run = run_bench(["wall_er4043", str(broken)], out, planners=["baseline"], max_layers=1,
                        scheduler=cluster.scheduler_address)
        assert (run.ran, run.failed, run.workers) == (2, 1, 2)
        records = {r["key"]: r for r in load_records(out)}
        assert records["wall_er4043.baseline.plan.s0.L1"]["status"] == "ok"
        assert records["wall_too_fast.baseline.plan.s0.L1"]["status"] == "failed"
        ran_on = {int(r["worker"].split(":")[1]) for r in records.values()}
        assert os.getpid() not in ran_on and len(ran_on) <= 2  # in the cluster's worker processes
        assert (out / "report.md").is_file()
    monkeypatch.setattr("waamopt.bench.runner.CONNECT_TIMEOUT_S", 2.0)
    with pytest.raises(InvalidInput, match="cannot connect"):
        run_bench(["wall_er4043"], tmp_path / "none", scheduler="tcp://127.0.0.1:9")


def test_cli_bench_runs_skips_and_reports(tmp_path, broken, capsys):
    out = tmp_path / "cli"
    assert main(["bench", str(broken), "--out", str(out), "--planners", "nlp", "--workers", "1", "--quiet"]) == 0
    assert "1 runs (1 failed, 0 finished before) of 1" in capsys.readouterr().out
    assert main(["bench", str(broken), "--out", str(out), "--planners", "nlp", "--quiet"]) == 0
    assert "0 runs (0 failed, 1 finished before) of 1" in capsys.readouterr().out
    assert main(["bench", "wall_er4043", "--out", str(out), "--planners", "fast"]) == 2
    assert "unknown planner(s) 'fast'" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ the loop


@pytest.mark.slow
def test_strategy_combinations_run_the_closed_loop(tmp_path):
    out = tmp_path / "loop"
    run = run_bench(["wall_er4043"], out, planners=["nlp"], strategies=["plan", "qp"], max_layers=3, workers=2)
    records = {r["key"]: r for r in load_records(out)}
    assert run.ran == 2 and all(r["status"] == "ok" for r in records.values()), [r.get("error") for r in records.values()]
    loop = records["wall_er4043.nlp.qp.s0.L3"]["metrics"]
    for column in ("height_std_mm", "height_std_no_edges_mm", "rmse_mm", "cad_mean_mm", "cad_max_mm", "loop_layers", "t_loop_s"):
        assert column in loop and loop[column] is not None
    assert "height_std_mm" not in records["wall_er4043.nlp.plan.s0.L3"]["metrics"]
    assert "height STD (mm)" in (out / "report.md").read_text()
