"""Closed-loop results on the simulated process: every law on parts x scenarios (the issue-22 table), strategies
x scenarios on the wall, the paper's cases beside its table, and the 50-layer timing.

    python benchmarks/bench_loop.py --out benchmarks/results/loop.json [--parts wall ...] [--part-scenarios ...]
                                    [--scenarios aluminium ...] [--cases wall_er4043 ...] [--no-timing] [--update]

Parts x scenarios (`--parts`, `--part-scenarios`, `--part-strategies`; `--parts` with no name skips it): the
bundled wall, square tube, two walls, thick wall (two beads a layer) and cylinder (continuous), the issue's
40 x 30 mm rectangular tube of 3 mm beads welded stop-turn-go (`stop_turn_deg: 80`), and shapes the project
does not bundle (a T-shaped wall, a wall of revolution swelling like a vase, a block three beads wide, a hexagonal
tube welded stop-turn-go), each planned once and run with every law on the calibrated aluminium plant and on
plants about 20 % above and below the model (aluminium_deposits_more / _less: varying edges) with arc-start
and arc-stop transients 1.5x as long (12 / 15 mm); printed as one table per part (mean layer STD with / without
edges, its improvement over open loop, the last layer's mean to the plan, scans refused, warnings) and a check
of the recommended law against the issue's bar (no scan refused, within 1 mm of the plan, >= 50 % flatter).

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


# ----- parts x scenarios ---------------------------------------------------------------------------------

LONG_TRANSIENTS = {"arc_start_length_mm": 12.0, "arc_stop_length_mm": 15.0}  # 1.5x the calibrated 8 / 10 mm
PART_SCENARIOS = {"calibrated": {"scenario": "aluminium"},
                  "above": {"scenario": "aluminium_deposits_more", "plant": LONG_TRANSIENTS},
                  "below": {"scenario": "aluminium_deposits_less", "plant": LONG_TRANSIENTS}}
PART_STRATEGIES = ("open_loop", "inversion", "qp", "edge_learning", "adaptive", "adaptive_learning")
RECOMMENDED = "adaptive_learning"
BUNDLED_PARTS = {"wall": "wall_er4043", "square_tube": "square_tube_er4043", "two_walls": "two_walls_er4043",
                 "thick_wall": "thick_wall_er4043", "cylinder": "cylinder_er4043"}
OWN_PARTS = ("stop_turn_tube", "t_wall", "vase", "block3", "hex_stop_turn")  # shapes not bundled


def own_part(name: str, folder: Path) -> Path:
    """The problem file of a shape the project does not bundle (tests/meshes.py, tests/planning.py)."""
    import meshes
    from planning import mesh_problem

    tube = {"base_layers": 1, "corner_deviation_ratio": 0.25}
    shapes = {  # mesh, part keys (over parts/wall.yaml)
        "stop_turn_tube": (meshes.rect_tube_mesh(0.040, 0.030, 0.003, 0.014), dict(tube, bead_width_mm=3.0, stop_turn_deg=80)),
        "t_wall": (meshes.branched_wall_mesh(), {"base_layers": 1}),
        "vase": (meshes.vase_mesh(), {"base_layers": 1}),
        "block3": (meshes.wall_mesh(length=0.050, thickness=0.015, height=0.012), {"base_layers": 1, "stepover_ratio": 0.7}),
        "hex_stop_turn": (meshes.polygon_tube_mesh(6, width=0.050, wall=0.004, height=0.012), dict(tube, stop_turn_deg=50)),
    }
    mesh, keys = shapes[name]
    (folder / name).mkdir(parents=True, exist_ok=True)
    return mesh_problem(folder / name, mesh, name, part_keys=keys)


def part_problem(part: str, scenario: str, folder: Path) -> Path:
    """`part` (bundled or own) on the benchmark's `scenario`, as a problem file in `folder`."""
    source = problem_file(BUNDLED_PARTS[part]) if part in BUNDLED_PARTS else own_part(part, folder)
    data = yaml.safe_load(source.read_text())
    for key in ("part", "cell"):
        if key in data and not Path(data[key]).is_absolute():
            data[key] = str((source.parent / data[key]).resolve())
    data["simulation"] = PART_SCENARIOS[scenario]
    path = folder / f"{part}_{scenario}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def part_matrix(parts, scenarios, strategies, folder: Path, seed: int) -> dict:
    """Every law on every part and scenario (one plan a part); prints a table per part as it goes."""
    out = {}
    for part in parts:
        plan, rows = None, {}
        print(f"\n| part | scenario | strategy | STD (mm) | STD no edges (mm) | vs open loop | last layer to plan (mm) "
              "| scans refused | on a cap | warnings |\n|---|---|---|---|---|---|---|---|---|---|", flush=True)
        for scenario in scenarios:
            problem = load_problem(part_problem(part, scenario, folder))
            if plan is None:
                t0 = time.perf_counter()
                plan = plan_part(problem)
                out[part] = {"plan_time_s": round(time.perf_counter() - t0, 2), "passes": len(plan.layers)}
            base, entries = None, {}
            for strategy in strategies:
                s = simulate(problem, strategy, seed=seed, plan=plan, settings=LoopSettings(save_scans=False)).summary()
                base = base or s
                row = {k: s.get(k) for k in ("height_std_mm", "height_std_no_edges_mm", "final_mean_deviation_mm",
                                             "plan_error_rmse_mm", "scans_refused", "layers_without_feedback",
                                             "speeds_on_cap", "layers", "time_s")}
                row["improvement_pct"] = improvement(base["height_std_mm"], s["height_std_mm"])
                row["warnings"] = s["warnings"]
                if "model_estimate" in s:
                    row["model_estimate"] = s["model_estimate"]
                entries[strategy] = row
                print(f"| {part} | {scenario} | {strategy} | {row['height_std_mm']:.3f} | {row['height_std_no_edges_mm']:.3f} "
                      f"| {row['improvement_pct']:.0f} % | {row['final_mean_deviation_mm']:+.2f} | {row['scans_refused']} "
                      f"| {row['speeds_on_cap']} | {len(row['warnings'])} |", flush=True)
            rows[scenario] = entries
        out[part]["scenarios"] = rows
    return out


def recommended_check(matrix: dict, law: str = RECOMMENDED) -> list[dict]:
    """The issue's bar for `law` on the biased plants: no scan refused, the last layer within 1 mm of its
    plan, at least 50 % flatter than open loop (mean layer STD with edges)."""
    out = []
    for part, entry in matrix.items():
        for scenario in ("above", "below"):
            row = entry.get("scenarios", {}).get(scenario, {}).get(law)
            if row is None:
                continue
            ok = (row["scans_refused"] == 0 and abs(row["final_mean_deviation_mm"]) <= 1.0
                  and row["improvement_pct"] >= 50.0)
            out.append({"part": part, "scenario": scenario, "improvement_pct": row["improvement_pct"],
                        "final_mean_deviation_mm": row["final_mean_deviation_mm"],
                        "scans_refused": row["scans_refused"], "meets_the_bar": ok})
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
    parser.add_argument("--parts", nargs="*", default=[*BUNDLED_PARTS, *OWN_PARTS],
                        help="parts of the parts x scenarios table (bundled: " + ", ".join(BUNDLED_PARTS)
                             + "; own: " + ", ".join(OWN_PARTS) + ")")
    parser.add_argument("--part-scenarios", nargs="*", default=list(PART_SCENARIOS), choices=list(PART_SCENARIOS))
    parser.add_argument("--part-strategies", nargs="*", default=list(PART_STRATEGIES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-timing", action="store_true")
    parser.add_argument("--update", action="store_true", help="replace only the cases measured in an existing --out")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench_loop_"))
    try:
        report = {"cases": {}}
        if args.update and args.out.is_file():
            report = json.loads(args.out.read_text())
        if args.parts:
            unknown = [p for p in args.parts if p not in BUNDLED_PARTS and p not in OWN_PARTS]
            if unknown:
                raise SystemExit(f"unknown parts {unknown}; known: {', '.join([*BUNDLED_PARTS, *OWN_PARTS])}")
            parts = part_matrix(args.parts, args.part_scenarios, args.part_strategies, folder, args.seed)
            report["parts"] = dict(report.get("parts", {}), **parts) if args.update else parts
            report["parts_load_average"] = [round(v, 2) for v in os.getloadavg()]
            report["recommended_check"] = recommended_check(report["parts"])
            print("\n" + RECOMMENDED + ": " + ", ".join(f"{c['part']} {c['scenario']} {c['improvement_pct']:.0f} % "
                                                      f"{c['final_mean_deviation_mm']:+.2f} mm "
                                                      f"{'ok' if c['meets_the_bar'] else 'NOT MET'}"
                                                      for c in report["recommended_check"]), flush=True)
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
