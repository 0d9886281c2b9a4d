"""Closed-loop results on the simulated process: strategies x scenarios on the wall, the paper's cases beside
its table, and the 50-layer timing.

    python benchmarks/bench_loop.py --out benchmarks/results/loop.json [--scenarios aluminium ...] [--cases wall_er4043 ...]
                                    [--no-timing] [--update]

Scenarios: the bundled wall (22 layers, ER4043) planned once and run with every strategy of --strategies on
each scenario of problems/scenarios/ named by --scenarios (the calibrated plant, plants depositing about 20 %
more / less than the library model with edges that vary from layer to layer, varying edges alone, a
miscalibrated scanner); printed as one table (mean layer STD with / without edges, its improvement over open
loop, the last layer's mean error to the planned top, scans refused). `NAME+absolute` runs NAME tracking the
planned top (`LoopSettings.tracking`), `NAME+adapt` on the online model estimate (`LoopSettings.adapt`).
`--scenarios` with no name skips it.

Per case: plan once (the planning time is reported separately; the loop never re-solves the NLP), then every
strategy on the same plan and seed: open_loop, inversion (the paper's per-segment inversion), qp,
edge_learning (ours, beyond the paper), and replay (edge_learning's recorded speeds welded open loop on a new
part, seed + 1; the recorded run is stored without its scans). Improvements are against open loop:
100 (1 - strategy / open loop). `--update`: the cases measured replace theirs in an existing --out file, the
rest of it (other cases, the 50-layer timing unless measured) is kept.
Timing: a 50-layer wall (the paper's wall, 50 layers of 2.34 mm: 117 mm tall) closed loop with the QP, the
loop alone (planning reported beside it), every layer scanned through the full point-cloud chain.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' meshes and example paths

import yaml

from waamopt.loop import LoopSettings, simulate
from waamopt.loop.metrics import improvement
from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.resources import data_path
from common import write_results

PAPER = {  # reference/process.md: open loop -> scan-n-print, improvement %
    "wall_er4043": {"height_std_mm": (1.38, 0.47, 66), "height_std_no_edges_mm": (0.33, 0.13, 60),
                    "cad_mean_mm": (0.39, 0.34, 13), "cad_max_mm": (5.38, 1.52, 72)},
    "blade_er4043": {"height_std_mm": (0.85, 0.24, 53), "rmse_mm": (0.90, 0.49, 45),
                     "cad_mean_mm": (0.75, 0.65, 13), "cad_max_mm": (2.23, 2.11, 5)},
    "wall_er70s6": {"height_std_mm": (0.74, 0.55, 26), "height_std_no_edges_mm": (0.31, 0.28, 10)},
    "cylinder_er4043": {"note": "per-layer height STD 'significantly lower' than open loop (no numbers)"},
}
STRATEGIES = ("open_loop", "inversion", "qp", "edge_learning")
SCENARIOS = ("aluminium", "aluminium_deposits_more", "aluminium_deposits_less", "aluminium_varying_edges",
             "aluminium_miscalibrated")
MATRIX_STRATEGIES = ("open_loop", "inversion", "qp", "qp+absolute", "edge_learning", "edge_learning+absolute", "adaptive",
                     "edge_learning+adapt")
OPTIONS = {"adapt": {"adapt": True}, "absolute": {"tracking": "absolute"}}  # "NAME+option+...": LoopSettings
METRICS = ("height_std_mm", "height_std_no_edges_mm", "rmse_mm", "cad_mean_mm", "cad_max_mm")


def problem_file(name: str) -> Path:
    """The bundled problem `name` (problems/<name>.yaml)."""
    path = data_path("problems", f"{name}.yaml")
    if not path.is_file():
        raise SystemExit(f"no bundled problem {name!r}")
    return path


def tall_wall(folder: Path, layers: int = 50) -> Path:
    """The paper's wall, `layers` layers of 2.34 mm tall (ER4043, 100 ipm)."""
    from meshes import wall_mesh

    mesh = wall_mesh(height=layers * 2.34e-3)
    mesh.apply_scale(1e3)
    mesh.export(folder / "tall_wall.stl")
    part = yaml.safe_load(data_path("parts", "wall.yaml").read_text())
    part.update(name="tall_wall", mesh=str(folder / "tall_wall.stl"))
    (folder / "tall_wall_part.yaml").write_text(yaml.safe_dump(part))
    problem = yaml.safe_load(data_path("problems", "wall_er4043.yaml").read_text())
    problem.update(name="tall_wall_er4043", part=str(folder / "tall_wall_part.yaml"))
    (folder / "tall_wall.yaml").write_text(yaml.safe_dump(problem))
    return folder / "tall_wall.yaml"


def run_case(name: str, folder: Path, seed: int) -> dict:
    problem = load_problem(problem_file(name))
    t0 = time.perf_counter()
    plan = plan_part(problem)
    plan_time = time.perf_counter() - t0
    results = {}
    for strategy in STRATEGIES:
        out = folder / f"{name}_{strategy}" if strategy == "edge_learning" else None
        settings = LoopSettings(save_scans=False) if out is not None else LoopSettings()
        results[strategy] = simulate(problem, strategy, seed=seed, plan=plan, out=out, settings=settings).summary()
        print(f"{name:>16} {strategy:>14}: " + ", ".join(f"{k} {results[strategy][k]}" for k in METRICS[:3])
              + f" ({results[strategy]['time_s']} s)", flush=True)
    results["replay"] = simulate(problem, "replay", seed=seed + 1, plan=plan,
                                 replay_from=folder / f"{name}_edge_learning").summary()
    base = results["open_loop"]
    for strategy, entry in results.items():
        if entry is None or strategy == "open_loop":
            continue
        entry["improvement_pct"] = {k: improvement(base[k], entry[k]) for k in METRICS
                                    if base.get(k) is not None and entry.get(k) is not None}
    return {"plan_time_s": round(plan_time, 2), "layers": results["open_loop"]["layers"], "strategies": results,
            "paper": PAPER.get(name)}


def wall_with(scenario: str, folder: Path) -> Path:
    """The bundled wall problem on the bundled `scenario` (problems/scenarios/<scenario>.yaml)."""
    data = yaml.safe_load(data_path("problems", "wall_er4043.yaml").read_text())
    data["part"] = str(data_path("parts", "wall.yaml"))
    data["simulation"] = {"scenario": scenario}
    path = folder / f"wall_{scenario}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def scenario_matrix(scenarios, strategies, folder: Path, seed: int) -> dict:
    """Every strategy on the wall on every scenario (one plan); prints the table as it goes."""
    plan, out = None, {}
    print("| scenario | strategy | STD (mm) | STD no edges (mm) | STD vs open loop | last layer to plan (mm) | scans refused |")
    print("|---|---|---|---|---|---|---|")
    for scenario in scenarios:
        problem = load_problem(wall_with(scenario, folder))
        plan = plan if plan is not None else plan_part(problem)  # only the simulated process differs
        rows = {}
        for strategy in strategies:
            name, *options = strategy.split("+")
            if any(o not in OPTIONS for o in options):
                raise SystemExit(f"{strategy}: options are {', '.join(OPTIONS)}")
            settings = LoopSettings(save_scans=False, **{k: v for o in options for k, v in OPTIONS[o].items()})
            s = simulate(problem, name, seed=seed, plan=plan, settings=settings).summary()
            base = rows.get("open_loop")
            row = {k: s[k] for k in ("height_std_mm", "height_std_no_edges_mm", "final_mean_deviation_mm",
                                     "plan_error_rmse_mm", "scans_refused", "layers_without_feedback", "time_s")}
            row["improvement_pct"] = None if base is None else improvement(base["height_std_mm"], s["height_std_mm"])
            if "model_estimate" in s:
                row["model_estimate"] = s["model_estimate"]
            rows[strategy] = row
            gain = "" if row["improvement_pct"] is None else f"{row['improvement_pct']:.0f} %"
            print(f"| {scenario} | {strategy} | {row['height_std_mm']:.3f} | {row['height_std_no_edges_mm']:.3f} | {gain} | "
                  f"{row['final_mean_deviation_mm']:+.2f} | {row['scans_refused']} |", flush=True)
        out[scenario] = rows
    return out


def timing(folder: Path, seed: int) -> dict:
    problem = load_problem(tall_wall(folder))
    t0 = time.perf_counter()
    plan = plan_part(problem)
    plan_time = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = simulate(problem, "qp", seed=seed, plan=plan)
    loop = time.perf_counter() - t0
    s = result.summary()
    return {"layers": s["layers"], "loop_s": round(loop, 2), "loop_per_layer_s": round(loop / s["layers"], 3),
            "plan_s": round(plan_time, 2), "target_s": 60, "storage": "none (out=None)",
            "height_std_mm": s["height_std_mm"], "height_std_no_edges_mm": s["height_std_no_edges_mm"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/loop.json"))
    parser.add_argument("--scenarios", nargs="*", default=list(SCENARIOS), help="bundled scenarios of the matrix")
    parser.add_argument("--strategies", nargs="*", default=list(MATRIX_STRATEGIES), help="strategies of the matrix")
    parser.add_argument("--cases", nargs="*", default=["wall_er4043", "wall_er70s6", "blade_er4043", "cylinder_er4043"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-timing", action="store_true")
    parser.add_argument("--update", action="store_true", help="replace only the cases measured in an existing --out")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench_loop_"))
    try:
        report = {"cases": {}}
        if args.update and args.out.is_file():
            report = json.loads(args.out.read_text())
        if args.scenarios:
            report["scenarios"] = scenario_matrix(args.scenarios, args.strategies, folder, args.seed)
            report["scenarios_load_average"] = [round(v, 2) for v in os.getloadavg()]
        for name in args.cases:
            report["cases"][name] = run_case(name, folder, args.seed)
            report["cases"][name]["load_average"] = [round(v, 2) for v in os.getloadavg()]
        if not args.no_timing:
            report["timing_50_layers"] = timing(folder, args.seed)
            print("50-layer wall:", report["timing_50_layers"], flush=True)
        if not args.update:  # (an update keeps the full run's; each case has its own)
            report["load_average"] = [round(v, 2) for v in os.getloadavg()]
        write_results(args.out, report)
        print(f"-> {args.out}")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
