"""Calibrate the bundled simulation scenarios against the published open-loop wall statistics.

For each material: the open-loop wall (constant nominal speed, the wall's layer count, travel direction
alternating) on the simulated plant without the robots; the arc start / stop amplitudes and the noise STD
are scaled until the mean per-layer height STD with and without edges (averaged over 8 seeds) hits the
published value; then the scenario's seed is the candidate closest to both. See docs/simulation.md.

Run by hand:  python benchmarks/calibrate_sim.py [--write] [--out benchmarks/results/calibration.json]
--write puts the calibrated arc_start_mm, arc_stop_mm, noise_mm and seed into problems/scenarios/*.yaml
(only those numbers change; comments stay).
"""

import argparse
import json
import re
import time
from pathlib import Path

from waamopt.process import deposition_model
from waamopt.resources import data_path
from waamopt.sim import load_scenario
from waamopt.sim.calibrate import calibrate
from waamopt.units import MM

WALL_HEIGHT_MM = 52.0
CASES = [  # scenario, material, feed (ipm), speed (mm/s), layer height (mm), targets with / without edges (mm)
    ("aluminium", "ER4043", 100, 5.0, 2.34, (1.38, 0.33)),
    ("steel", "ER70S-6", 200, 7.0, 1.35, (0.74, 0.31)),
]


def write_values(path: Path, values: dict) -> None:
    text = path.read_text()
    for key, value in values.items():
        text, n = re.subn(rf"^(\s*{key}: )[-+0-9.eE]+", lambda m, v=value: f"{m.group(1)}{v}", text, count=1,
                          flags=re.M)
        if n != 1:
            raise SystemExit(f"{path}: key {key} not found")
    path.write_text(text)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--out", default="benchmarks/results/calibration.json")
    args = ap.parse_args()
    results = {}
    for name, material, feed, speed, height, (std, core) in CASES:
        t0 = time.perf_counter()
        layers = round(WALL_HEIGHT_MM / height)
        scenario, report = calibrate(load_scenario(name), deposition_model(material, feed), speed * MM, layers,
                                     height * MM, std * MM, core * MM)
        report["calibration_s"] = round(time.perf_counter() - t0, 2)
        results[name] = report
        print(name, json.dumps(report))
        if args.write:
            p = scenario.plant
            write_values(data_path("problems", "scenarios", f"{name}.yaml"),
                         {"seed": scenario.seed, "arc_start_mm": p.arc_start_mm, "arc_stop_mm": p.arc_stop_mm,
                          "noise_mm": p.noise_mm})
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
