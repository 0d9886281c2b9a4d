"""Benchmark of the torch speed update: latency of every method and height tracking against a simple plant.

Run by hand:  python benchmarks/bench_speed.py [--out benchmarks/results/speed.json] [--repeats 60]
Prints JSON:
- step-wise latency (median, p99 ms) at 40 and 400 segments (1.625 mm each, the paper's wall spacing) for a
  fresh build + solve (CLARABEL and fast), the DPP re-solve through cvxpy (CLARABEL, OSQP), the fast path
  (OSQP's own API, warm-started) and the paper's direct inversion, each a whole `update` (targets, solve,
  result) on a new measured profile per call;
- agreement of the fast path with the Clarabel reference (max relative speed difference);
- continuous mode: `command` latency per tick (median, p99, max) on a simulated helix at 100 Hz, and the
  scanner-side `insert`;
- every latency also as the thread's CPU time (cpu_*), which preemption on a shared machine does not inflate;
- height tracking, QP vs direct inversion (with the paper's moving-average filter, and without) vs open loop,
  on the same profiles: (a) one step: speeds from each
  method on 30 measured profiles, a plant applied, RMSE of the next layer against its target, with and without
  edges; (b) closed loop over 20 layers: mean layer height STD with / without edges and RMSE to target.

The plant is deliberately not the controller's model: its coefficients are perturbed (a x 1.05, b + 0.03),
deposition drops near both arc on/off points (-20 % at the start, -30 % at the end, fading over 7.5 mm),
each layer adds spatially correlated noise (0.06 mm) and the scan adds 0.02 mm per segment.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

from waamopt.process import deposition_model
from waamopt.speed import (
    ContinuousSpeedController,
    SegmentedLayer,
    SpeedCaps,
    SpeedSettings,
    SpeedUpdateInput,
    SpeedUpdater,
    solve_speed_update,
)
from waamopt.units import MM
from common import write_results

MODEL = deposition_model("ER4043", 100)
DH = 2.34e-3  # m: 5 mm/s at 100 ipm, the paper's wall
V_NOM = MODEL.speed_mm_s(DH / MM) * MM
CAPS = SpeedCaps(V_NOM / 1.5, min(2 * V_NOM, 0.02), 0.01)  # the paper's caps; 0.01 m/s^2 torch acceleration
SEGMENT = 1.625e-3  # m
QP_METHODS = ("fast", "CLARABEL", "OSQP", "direct")
TRACKING = {  # name: (method, settings); open loop welds at the nominal speed
    "qp_fast": ("fast", SpeedSettings()),
    "direct_inversion": ("direct", SpeedSettings()),
    "direct_inversion_unfiltered": ("direct", SpeedSettings(filter_window=1)),
    "open_loop": ("fast", SpeedSettings()),
}


def summary(seconds, cpu_seconds) -> dict:
    """Wall-clock median / p99 / max (ms) and the same for the thread's CPU time, which a shared machine's
    preemption does not inflate."""
    ms, cpu = 1e3 * np.asarray(seconds), 1e3 * np.asarray(cpu_seconds)
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "cpu_median_ms": float(np.median(cpu)), "cpu_p99_ms": float(np.percentile(cpu, 99))}


def latencies(fn, repeats: int) -> dict:
    wall, cpu = [], []
    for i in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn(i)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return summary(wall, cpu)


class Plant:
    """Deposition per segment at physical positions x (m) for speeds (m/s), with edge losses and noise."""

    def __init__(self, layer: SegmentedLayer, rng: np.random.Generator):
        self.layer, self.rng = layer, rng
        x = layer.centres
        length = layer.breaks[-1]
        self.fade_start = np.clip(1 - x / 7.5e-3, 0, 1)
        self.fade_end = np.clip(1 - (length - x) / 7.5e-3, 0, 1)

    def deposit(self, speeds_travel: np.ndarray, forward: bool, noise: bool = True) -> np.ndarray:
        """Heights added (m), in physical order, for speeds in travel order."""
        v = speeds_travel if forward else speeds_travel[::-1]
        dh = np.exp(MODEL.b + 0.03 + 1.05 * MODEL.a * np.log(v / MM)) * MM
        start, end = (self.fade_start, self.fade_end) if forward else (self.fade_end, self.fade_start)
        dh = dh * (1 - 0.2 * start - 0.3 * end)
        if noise:
            dh = dh + 0.06e-3 * gaussian_filter1d(self.rng.standard_normal(self.layer.n), 2.0) * math.sqrt(2 * math.sqrt(math.pi) * 2.0)
        return dh

    def scan(self, heights: np.ndarray) -> np.ndarray:
        return heights + 0.02e-3 * self.rng.standard_normal(len(heights))


def profiles(layer: SegmentedLayer, count: int, seed: int) -> list[np.ndarray]:
    """Measured layers as the open-loop wall gives them after a few layers (low edges, waviness, scan noise)."""
    rng = np.random.default_rng(seed)
    plant = Plant(layer, rng)
    out = []
    for _ in range(count):
        h = np.zeros(layer.n)
        for i in range(4):
            h += plant.deposit(np.full(layer.n, V_NOM), forward=i % 2 == 0)
        out.append(plant.scan(h))
    return out


def stepwise_latency(n: int, repeats: int) -> dict:
    layer = SegmentedLayer.uniform(n * SEGMENT, n)
    inputs = [SpeedUpdateInput(layer, h, DH, CAPS) for h in profiles(layer, repeats + 1, seed=n)]
    out: dict = {"segments": n, "path_length_m": n * SEGMENT}
    for method in ("CLARABEL", "fast"):
        fresh = max(5, repeats // 4)
        out[f"fresh_build_solve_{method}"] = latencies(lambda i, m=method: solve_speed_update(inputs[i], MODEL, method=m), fresh)
    for method in QP_METHODS:
        updater = SpeedUpdater(MODEL, method=method)
        updater.update(inputs[-1])  # build (and for cvxpy, compile) once
        key = "direct_inversion" if method == "direct" else f"resolve_{method}"
        out[key] = latencies(lambda i, u=updater: u.update(inputs[i]), repeats)
    fast, ref = SpeedUpdater(MODEL, method="fast"), SpeedUpdater(MODEL, method="CLARABEL")
    diff = max(float(np.max(np.abs(fast.update(x).speeds / ref.update(x).speeds - 1))) for x in inputs[:20])
    out["fast_vs_clarabel_max_rel_speed_diff"] = diff
    return out


def continuous_latency(turns: int = 3) -> dict:
    """A helix (r = 35 mm, 160 ipm, dh 1.8 mm), scans half a turn ahead, 100 Hz ticks, a plant with noise."""
    model = deposition_model("ER4043", 160)
    dh = 1.8e-3
    v_nom = model.speed_mm_s(dh / MM) * MM
    spacing = 1e-4
    turn = round(2 * math.pi * 0.035 / spacing) * spacing
    k_turn = int(round(turn / spacing))
    ctl = ContinuousSpeedController(model, SpeedCaps(v_nom / 1.5, min(2 * v_nom, 0.02), 0.05), dh, turn)
    rng = np.random.default_rng(5)
    grid = np.arange((turns + 1) * k_turn + 2) * spacing
    z = np.full(len(grid), np.nan)
    z[:k_turn] = dh * grid[:k_turn] / turn + 0.3e-3 * gaussian_filter1d(rng.standard_normal(k_turn), 40) * 10
    scanned, s, command_times, command_cpu, insert_times = 0, 0.0, [], [], []
    while s < turns * turn:
        ahead = min(int((s + turn / 2) / spacing), len(z))
        known = np.flatnonzero(~np.isnan(z[scanned:ahead])) + scanned
        t0 = time.perf_counter()
        if len(known):
            ctl.buffer.insert(grid[known], z[known] + 0.02e-3 * rng.standard_normal(len(known)))
            scanned = known[-1] + 1
        t1, c1 = time.perf_counter(), time.thread_time()
        c = ctl.command(s)
        t2, c2 = time.perf_counter(), time.thread_time()
        insert_times.append(t1 - t0)
        command_times.append(t2 - t1)
        command_cpu.append(c2 - c1)
        s_new = s + c.speed * 0.01
        for k in range(int(math.ceil(s / spacing)), int(math.ceil(s_new / spacing))):
            if k + k_turn < len(z):
                z[k + k_turn] = z[k] + model.height_mm(c.speed / MM) * MM * 1.05 + 0.02e-3 * rng.standard_normal()
        s = s_new
    dev = [z[t * k_turn:(t + 1) * k_turn] - dh * grid[t * k_turn:(t + 1) * k_turn] / turn for t in range(turns + 1)]
    ins = 1e3 * np.array(insert_times)
    return {
        "ticks": len(command_times),
        "command": summary(command_times, command_cpu),
        "insert_median_ms": float(np.median(ins)), "insert_p99_ms": float(np.percentile(ins, 99)),
        "turn_height_std_mm": [round(float(np.nanstd(d)) / MM, 4) for d in dev],
    }


def one_step_tracking(n: int = 40, count: int = 30) -> dict:
    """Speeds from each method on the same measured profiles, the plant (no noise) applied once."""
    layer = SegmentedLayer.uniform(n * SEGMENT, n)
    plant = Plant(layer, np.random.default_rng(1))
    interior = ~layer.edges
    out = {}
    for name, (method, settings) in TRACKING.items():
        updater = SpeedUpdater(MODEL, settings, method=method)
        rmse, rmse_core = [], []
        for h in profiles(layer, count, seed=99):
            update = updater.update(SpeedUpdateInput(layer, h, DH, CAPS))
            speeds = np.full(n, V_NOM) if name == "open_loop" else update.speeds
            after = h + plant.deposit(speeds, forward=True, noise=False)
            err = after - update.target_height
            rmse.append(math.sqrt(np.mean(err**2)))
            rmse_core.append(math.sqrt(np.mean(err[interior] ** 2)))
        out[name] = {"rmse_mm": float(np.mean(rmse)) / MM, "rmse_without_edges_mm": float(np.mean(rmse_core)) / MM}
    return out


def closed_loop_tracking(n: int = 40, layers: int = 20, seed: int = 3) -> dict:
    """Layer after layer (travel direction alternating), each method against the same plant and noise."""
    layer = SegmentedLayer.uniform(n * SEGMENT, n)
    interior = ~layer.edges
    out = {}
    for name, (method, settings) in TRACKING.items():
        plant = Plant(layer, np.random.default_rng(seed))
        updater = SpeedUpdater(MODEL, settings, method=method)
        h, carry = np.zeros(n), 0.0
        std, std_core, rmse = [], [], []
        for i in range(layers):
            forward = i % 2 == 0
            measured = plant.scan(h)
            travel = measured if forward else measured[::-1]
            update = updater.update(SpeedUpdateInput(layer, travel, DH, CAPS, carry=carry))
            carry = update.carry
            speeds = np.full(n, V_NOM) if name == "open_loop" else update.speeds
            h = h + plant.deposit(speeds, forward)
            std.append(float(np.std(h)))
            std_core.append(float(np.std(h[interior])))
            rmse.append(math.sqrt(np.mean((h - update.target_height) ** 2)))
        late = slice(layers // 4, None)
        out[name] = {
            "mean_layer_std_mm": float(np.mean(std[late])) / MM,
            "mean_layer_std_without_edges_mm": float(np.mean(std_core[late])) / MM,
            "mean_rmse_to_target_mm": float(np.mean(rmse[late])) / MM,
            "final_layer_std_mm": std[-1] / MM,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    parser.add_argument("--repeats", type=int, default=60)
    args = parser.parse_args()
    results: dict = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
                     "load_average_1min_before": os.getloadavg()[0],
                     "caps_mm_s": [CAPS.v_min / MM, CAPS.v_max / MM], "acceleration_m_s2": CAPS.acceleration}
    for n in (40, 400):
        results[f"stepwise_{n}_segments"] = stepwise_latency(n, args.repeats)
    results["continuous"] = continuous_latency()
    results["tracking_one_step_40_segments"] = one_step_tracking()
    results["tracking_closed_loop_40_segments_20_layers"] = closed_loop_tracking()
    results["load_average_1min_after"] = os.getloadavg()[0]  # the machine is shared: > cpus means contention
    text = json.dumps(results, indent=2)
    print(text)
    if args.out is not None:
        write_results(args.out, results)


if __name__ == "__main__":
    main()
