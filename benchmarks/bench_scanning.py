"""Scan processing benchmark: a ~1M-sample layer scan from the simulated scanner (the bundled wall, layer 2,
planned through the real pipeline), processed by our chain and by the published cleaning chain on the same
cloud: time and height error against the simulator's ground truth.

Ours: `height_profile` (registration + crop + levelling + voxel/statistical/DBSCAN on the crop + quantile
top + smoothing). Published: the same registration, then voxel 0.1 mm, statistical 40 / 1.5 and DBSCAN
eps 1 mm (min points 100) on the whole cloud, RANSAC plate levelling, the highest point per 1 mm bin.

Run by hand:  python benchmarks/bench_scanning.py [--out benchmarks/results/scanning.json] [--points 1200]
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import yaml

from waamopt.plan import plan_part
from waamopt.problem import load_problem
from waamopt.process import deposition_model
from waamopt.resources import data_path
from waamopt.scanning import ScanSettings, height_profile, profile_from_points, published_chain, register
from waamopt.sim import SimulatedPlant, SimulatedScanner, load_scenario
from waamopt.units import MM


def errors(profile, truth) -> dict:
    err = profile.height - truth.height_at(profile.s)
    core = ~profile.edge
    return {"rmse_mm": round(float(np.sqrt(np.mean(err**2))) / MM, 4), "max_mm": round(float(np.abs(err).max()) / MM, 4),
            "rmse_core_mm": round(float(np.sqrt(np.mean(err[core] ** 2))) / MM, 4),
            "valid_bins": int(profile.valid.sum()), "bins": len(profile.s)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/results/scanning.json")
    ap.add_argument("--points", type=int, default=1200, help="samples per profile (1200: ~1M samples per scan)")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()

    data = yaml.safe_load(data_path("problems", "wall_er4043.yaml").read_text())
    data["part"] = str(data_path("parts", "wall.yaml"))
    data.setdefault("planning", {})["max_layers"] = 3
    path = Path("/tmp/bench_scanning_wall.yaml")
    path.write_text(yaml.safe_dump(data))
    plan = plan_part(load_problem(path))
    scenario = load_scenario({"scenario": "aluminium", "scanner": {"points_per_profile": args.points}})
    plant = SimulatedPlant.from_scenario(scenario, deposition_model("ER4043", 100), plan.part.bead_width)
    scanner = SimulatedScanner(plan.cell, scenario.scanner, scenario.seed)
    for step in plan.steps:
        if step.kind == "weld":
            truth = plant.deposit(plan.layers[step.layer], step.trajectory)
    layer = plan.layers[2]
    scan_traj = next(s for s in plan.steps if s.kind == "scan" and s.layer == 2).trajectory
    t0 = time.perf_counter()
    scan = scanner.scan(scan_traj, plant.surface, 2)
    scan_time = time.perf_counter() - t0

    ours_times, ours_cpu, ours = [], [], None
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        ours = height_profile(scan, plan.cell, layer)
        ours_times.append(time.perf_counter() - t0)
        ours_cpu.append(time.process_time() - c0)

    t0 = time.perf_counter()
    cloud = register(scan, plan.cell)
    t_register = time.perf_counter() - t0
    cleaned = published_chain(cloud.points)
    t_chain = time.perf_counter() - t0
    published = profile_from_points(cleaned, layer, settings=ScanSettings(cleaning=None, top="max", smoothing=0.0,
                                                                          max_offset=0.02))
    t_published = time.perf_counter() - t0

    result = {
        "machine": platform.machine(), "python": platform.python_version(),
        "scan": {"profiles": scan.n_profiles, "samples": scan.n_samples, "registered_points": len(cloud.points),
                 "simulation_s": round(scan_time, 3)},
        "load_average_1min": round(os.getloadavg()[0], 2),
        "ours": {"time_s_median": round(float(np.median(ours_times)), 4), "times_s": [round(t, 4) for t in ours_times],
                 "cpu_s_median": round(float(np.median(ours_cpu)), 4),
                 **errors(ours, truth), "info": dict(ours.info)},
        "published": {"time_s": round(t_published, 3), "registration_s": round(t_register, 3),
                      "cleaning_s": round(t_chain - t_register, 3), "points_after_cleaning": len(cleaned),
                      **errors(published, truth)},
        "target": "ours <= 0.5 s for a 1M-point layer scan",
    }
    print(json.dumps(result, indent=2))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
