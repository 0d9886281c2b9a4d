"""Continuous mode on the simulated process: one arc along the helix, the scanner half a turn ahead.

The base layers are welded step-wise at the nominal speed (the plant's own `deposit`). Then the torch runs
along the helix; every `tick` of path (0.8 mm, the published update spacing) the controller commands the
speed for the torch position, the torch travels the next tick at it (the controller's acceleration cap is
the torch's), and the scanner's samples captured meanwhile at its rate (100 Hz) enter the LookAheadBuffer
keyed by the path position the torch will weld them at (half a turn ahead of it).

`HelixPlant` deposits the helix incrementally with the plant's physics (true model, drift per turn, arc on /
off at the helix ends, correlated noise, pool smoothing, levelling against the turn below): a cell is laid
once the torch is past its pool, on the top of the cell one turn back (the base top on the first turn). The
scanner here is a height sensor stand-in (the true top under the key plus the scanner's range noise and
dropouts; no ray casting and no registration: a profile every 10 ms through the point-cloud chain is what
the step-wise loop already exercises). The joint motion is the planned helix JointPath at the travelled
path positions (joint speeds scale with the torch speed; not retimed).

Strategies: open_loop (nominal speed), inversion and qp (both the ContinuousSpeedController: in continuous
mode the update is a per-position inversion; there is no per-layer QP), edge_learning (the controller plus a
learned model bias: the measured deposition one turn back minus the model's prediction, fed forward into the
controller's target), replay (a recorded run's commands, open loop). Per-turn metrics ("layers").
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import Optional

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..errors import InvalidInput
from ..scanning.profile import PathFrame
from ..sim import DepositedLayer, PartSurface, correlated_noise
from ..slicing.layer import Layer
from ..speed import ContinuousSettings, ContinuousSpeedController
from .metrics import LayerMetrics, deviation_metrics, truth_metrics
from .store import RunStore

MM = 1e-3
TICK = 0.8e-3  # m of path between speed commands (the published implementation)


def _raised_cosine(u: np.ndarray) -> np.ndarray:
    return np.where(u < 1.0, 0.5 * (1.0 + np.cos(np.pi * np.clip(u, 0.0, 1.0))), 0.0)


class HelixPlant:
    """The helix deposited cell by cell along its path (see the module docstring); `top` (n,) m: the true
    top's elevation along the build direction relative to the helix target, NaN until laid."""

    def __init__(self, plant, helix: Layer, turn: float):
        spec = plant.spec
        self.plant, self.helix, self.spec = plant, helix, spec
        self.grid = spec.grid_spacing_mm * MM
        self.frame = PathFrame(helix, self.grid)
        s = self.frame.s
        self.s, self.n, self.length = s, len(s), float(self.frame.length)
        self.K = max(1, int(round(turn / self.grid)))  # cells per turn
        self.turn = self.K * self.grid
        below = plant.surface.top
        points, normals = self.frame.points, self.frame.normals
        if below is None:
            self.base = -points[:, 2] / np.maximum(normals[:, 2], 1e-6)
        else:
            s_prev, _, e_rel, _ = below.frame.coordinates(points)
            self.base = below.deviation_at(s_prev) - e_rel
        rng = np.random.default_rng([plant.seed, helix.index])
        self.noise = correlated_noise(rng, self.n, self.grid, spec.noise_mm * MM, spec.noise_correlation_mm * MM)
        self.edge = spec.arc_start_mm * MM * _raised_cosine(s / (spec.arc_start_length_mm * MM))
        self.edge += spec.arc_stop_mm * MM * _raised_cosine((self.length - s) / (spec.arc_stop_length_mm * MM))
        turns = np.floor(s / self.turn)
        layers = helix.index + turns
        if spec.drift_layers is not None:
            layers = np.minimum(layers, spec.drift_layers)
        self.drift = 1.0 + spec.drift_per_layer * layers
        self.sigma = plant.width / self.grid / 2  # the pool, in cells
        self.pad = int(4 * self.sigma) + 1
        self.speed = np.full(self.n, np.nan)
        self.support = np.full(self.n, np.nan)
        self.top = np.full(self.n, np.nan)
        self.laid = 0  # cells [0, laid) are final

    def travel(self, s0: float, s1: float, speed: float) -> None:
        """The torch moved from s0 to s1 (m) at `speed` (m/s)."""
        i0, i1 = int(math.ceil(s0 / self.grid - 1e-9)), int(math.ceil(s1 / self.grid - 1e-9))
        self.speed[i0:min(i1, self.n)] = speed

    def lay(self, torch: float, final: bool = False) -> None:
        """Lay the cells the torch (at `torch` m) has left behind its pool (all if `final`)."""
        j1 = self.n if final else min(self.n, int(torch / self.grid) - self.pad)
        j0 = self.laid
        if j1 <= j0:
            return
        idx = np.arange(j0, j1)
        support = self.base[idx].copy()
        above = idx >= self.K
        if above.any():
            j, p, n = idx[above], self.frame.points, self.frame.normals
            below = p[j - self.K] + self.top[j - self.K, None] * n[j - self.K]
            support[above] = np.einsum("ij,ij->i", n[j], below - p[j])
        self.support[idx] = support
        lo, hi = max(0, j0 - self.pad), min(self.n, j1 + self.pad)
        v = np.nan_to_num(self.speed[lo:hi], nan=float(np.nanmean(self.speed[lo:hi])) if np.isfinite(self.speed[lo:hi]).any() else 1.0)
        dh = self.plant.true_height_mm(v / MM) * MM * self.drift[lo:hi]
        dh = gaussian_filter1d(dh, self.sigma, mode="nearest")[j0 - lo : j1 - lo]
        window = np.array([np.mean(self.support[max(0, j - self.K):j + 1]) for j in idx]) if self.spec.levelling else 0.0
        levelling = self.spec.levelling * (window - support)
        self.top[idx] = support + np.maximum(dh + self.edge[idx] + self.noise[idx] + levelling, 0.0)
        self.laid = j1

    def surface_under(self, key: np.ndarray) -> np.ndarray:
        """True elevation (m) of the surface the torch will weld on at path positions `key` (m), relative to
        the helix target there: the base on the first turn, else the top laid one turn back (NaN if not yet)."""
        j = np.clip(np.rint(np.asarray(key) / self.grid).astype(np.int64), 0, self.n - 1)
        out = self.base[j].copy()
        above = j >= self.K
        if above.any():
            jj, p, n = j[above], self.frame.points, self.frame.normals
            below = p[jj - self.K] + self.top[jj - self.K, None] * n[jj - self.K]
            out[above] = np.einsum("ij,ij->i", n[jj], below - p[jj])
        return out

    def deposited_layer(self, start: float = 0.0) -> DepositedLayer:
        """The helix (from path position `start` m on) as a plant DepositedLayer."""
        keep = self.s >= start - 1e-12
        arc = self.helix.arclength
        inside = arc >= start - 1e-12
        sub = Layer(self.helix.index, self.helix.points[inside], self.helix.normals[inside], self.helix.thickness[inside],
                    helical=True)
        frame = PathFrame(sub, self.grid)
        s = frame.s
        deviation = np.interp(s + (self.s[keep][0] if keep.any() else 0.0), self.s, self.top)
        deposited = np.interp(s + self.s[keep][0], self.s, self.top - self.support)
        speed = np.interp(s + self.s[keep][0], self.s, np.nan_to_num(self.speed))
        return DepositedLayer(sub, s, deviation, deposited, speed, self.plant.width, self.spec.bead_crown_mm * MM, frame)


def simulate_continuous(problem, plan, strategy: str, seed: int, out: Optional[Path], progress, *, resume: bool = False,
                        replay_from: Optional[Path] = None, settings=None):
    """Continuous-mode run (module docstring); returns a LoopResult with one metrics entry per base layer and
    per helix turn."""
    from ..sim import SimulatedPlant  # noqa: F401 (type of plant)
    from .run import LoopResult, cad_distance, loop_context, run_meta, speed_caps

    if strategy not in ("open_loop", "inversion", "qp", "edge_learning", "replay"):
        raise InvalidInput(f"continuous mode: unknown strategy {strategy!r}")
    if strategy == "replay" and replay_from is None:
        raise InvalidInput("strategy 'replay' needs the folder of a recorded run (replay_from)")
    t_start = time.perf_counter()
    scenario, model, plant = loop_context(problem, plan, seed)
    welds = {s.layer: s for s in plan.steps if s.kind == "weld"}
    helix = next(layer for layer in plan.layers if layer.helical)
    if helix.index not in welds:
        raise InvalidInput(f"simulate {problem.name}: the plan has no weld of the helix (layer {helix.index})")
    metrics, commands_out, notes = [], [], []
    reference = math.nan
    for layer in plan.layers:
        if layer.helical or layer.index not in welds:
            continue
        done = plant.deposit(layer, welds[layer.index].trajectory)
        m = truth_metrics(done, reference)
        metrics.append(m)
        reference = m.mean
    dh = float(np.mean(helix.thickness))
    turns = max(1.0, (helix.points[-1, 2] - helix.points[0, 2]) / dh)
    turn = helix.length / turns
    hp = HelixPlant(plant, helix, turn)
    store = None
    if out is not None:
        store = RunStore(out)
        store.open(run_meta(problem, plan, strategy, seed, scenario, settings, [helix.index], replay_from), resume)
    caps = speed_caps(plan, settings)
    nominal = plan.nominal_speed
    controller = None
    if strategy in ("inversion", "qp", "edge_learning"):
        controller = ContinuousSpeedController(model, caps, dh, hp.turn, settings=ContinuousSettings(window=TICK),
                                               start_speed=nominal)
    recorded = _recorded(replay_from) if strategy == "replay" else None
    rng = np.random.default_rng([scenario.seed, helix.index, 11])
    spec = scenario.scanner
    dropout = spec.dropout_fraction + spec.profile_dropout
    rise = dh / hp.turn
    learned_bias, observed = 0.0, []
    ticks = int(math.ceil(hp.length / TICK))
    s, t, last_t_scan = 0.0, 0.0, -1.0 / spec.rate_hz
    log = []  # (t, s, v, desired, flags)
    for i in range(ticks):
        if controller is not None:
            if strategy == "edge_learning":
                controller.layer_height = dh - learned_bias
            c = controller.command(s)
            v, desired, flags = c.speed, c.desired, c.flags
        elif recorded is not None:
            v, desired, flags = float(np.interp(s, recorded[0], recorded[1])), math.nan, 0
        else:
            v, desired, flags = nominal, math.nan, 0
        s1 = min(hp.length, s + TICK)
        dt = (s1 - s) / v
        log.append((t, s, v, desired, flags))
        hp.travel(s, s1, v)
        # the scanner's samples during this tick: half a turn ahead of the torch
        t_scan = np.arange(last_t_scan + 1.0 / spec.rate_hz, t + dt, 1.0 / spec.rate_hz)
        if len(t_scan):
            last_t_scan = float(t_scan[-1])
            key = s + (t_scan - t) * v + 0.5 * hp.turn
            key = key[key < hp.length]
            h = hp.surface_under(key) + rise * key + rng.normal(0.0, spec.range_noise_mm * MM, len(key))
            h[rng.random(len(key)) < dropout] = np.nan
            if controller is not None:
                controller.buffer.insert(key, h)
            if strategy == "edge_learning" and len(key):
                observed.append((key, h))
        s, t = s1, t + dt
        hp.lay(s)
        if strategy == "edge_learning" and observed and i % 50 == 0:
            learned_bias = _bias(observed, hp, model, rise, learned_bias, settings.learning_rate)
        if progress and (i + 1) % max(1, ticks // 50) == 0:
            progress(min(len(metrics) + int(s / hp.turn), len(metrics) + int(math.ceil(turns))),
                     len(metrics) + int(math.ceil(turns)))
    hp.lay(s, final=True)
    log = np.array(log)
    commands_out = (log[:, 1], log[:, 2])
    # per-turn metrics of the truth
    n_turns = int(math.ceil(hp.length / hp.turn - 1e-6))
    for k in range(n_turns):
        sel = (hp.s >= k * hp.turn) & (hp.s < (k + 1) * hp.turn)
        s_turn = hp.s[sel] - k * hp.turn
        m = deviation_metrics(helix.index + k, False, s_turn, hp.top[sel], hp.turn, reference, edges=False)
        ends = sel & ((hp.s < 7.5e-3) | (hp.s > hp.length - 7.5e-3))
        core = sel & ~ends
        if ends.any():  # the first and last turns hold arc on / off
            from .metrics import binned

            _, e_core = binned(hp.s[core] - k * hp.turn, hp.top[core], hp.turn)
            m = LayerMetrics(m.index, False, m.std, float(e_core.std()), m.rmse, m.mean)
        metrics.append(m)
        reference = m.mean
    surface = PartSurface((hp.deposited_layer(max(0.0, hp.length - hp.turn)),), plant.surface.plate_half_size)
    cad = cad_distance(plan, surface, helix)
    elapsed = time.perf_counter() - t_start
    extra = {"controller": "ContinuousSpeedController" if controller is not None else strategy,
             "turn_length_mm": round(hp.turn / MM, 3), "turns": n_turns, "speed_updates": int(len(log))}
    if strategy == "qp":
        notes.append("continuous mode: 'qp' runs the continuous look-ahead controller (same as 'inversion')")
    if strategy == "edge_learning":
        extra["learned_bias_mm"] = round(learned_bias / MM, 4)
    if store is not None:
        _store(store, log, hp, metrics)
    from ..paths import SpeedProfile

    profile = SpeedProfile(np.append(log[:, 1], hp.length), log[:, 2])
    return LoopResult(problem.name, strategy, int(seed), "continuous", tuple(metrics), (profile,),
                      (hp.deposited_layer(),), cad, elapsed, 0.0, None if out is None else Path(out), tuple(notes), extra)


def _bias(observed, hp: HelixPlant, model, rise, current: float, gamma: float) -> float:
    """The model's bias (m): measured deposition (the surface one turn after minus the one under the torch
    there) minus the model at the speed travelled, over the cells measured on both, blended into `current`."""
    keys = np.concatenate([k for k, _ in observed])
    heights = np.concatenate([h for _, h in observed])
    ok = np.isfinite(heights)
    keys, heights = keys[ok], heights[ok]
    if len(keys) < 100:
        return current
    order = np.argsort(keys)
    keys, heights = keys[order], heights[order]
    later = keys[keys >= keys[0] + hp.turn]
    if len(later) < 50:
        return current
    later = later[-min(len(later), 2000):]
    after = np.interp(later, keys, heights) - rise * later
    before = np.interp(later - hp.turn, keys, heights) - rise * (later - hp.turn)
    cells = np.clip(np.rint((later - hp.turn) / hp.grid).astype(np.int64), 0, hp.n - 1)
    v = hp.speed[cells]
    ok = np.isfinite(v)
    if ok.sum() < 50:
        return current
    predicted = model.height_mm(np.clip(v[ok] / MM, *model.speed_range_mm_s)) * MM
    error = float(np.mean((after - before)[ok] + hp.turn * rise - predicted))
    return current + gamma * (error - current)


def _recorded(folder: Optional[Path]):
    path = Path(folder) / "continuous" / "commands.json"
    if not path.is_file():
        raise InvalidInput(f"replay: {path} does not exist (not a recorded continuous run)")
    data = json.loads(path.read_text())
    return np.array(data["s_m"]), np.array(data["speed_m_s"])


def _store(store: RunStore, log, hp, metrics):
    """Continuous runs are stored whole at the end (commands at full precision, per-turn metrics and CSVs);
    a continuous `resume` simply recomputes: the run is deterministic and takes seconds."""
    folder = store.out / "continuous"
    from ..files import atomic_directory

    with atomic_directory(folder, force=True) as tmp:
        (tmp / "commands.json").write_text(json.dumps({"s_m": log[:, 1].tolist(), "speed_m_s": log[:, 2].tolist()}))
        with (tmp / "commands.csv").open("w", newline="") as handle:
            w = csv.writer(handle)
            w.writerow(["t_s", "s_mm", "speed_mm_s", "desired_mm", "flags"])
            for row in log:
                w.writerow([f"{row[0]:.4f}", f"{row[1] / MM:.4f}", f"{row[2] / MM:.5f}",
                            "" if not np.isfinite(row[3]) else f"{row[3] / MM:.5f}", int(row[4])])
        with (tmp / "helix_truth.csv").open("w", newline="") as handle:
            w = csv.writer(handle)
            w.writerow(["s_mm", "deviation_mm", "support_mm", "speed_mm_s"])
            for s, e, b, v in zip(hp.s, hp.top, hp.support, hp.speed):
                w.writerow([f"{s / MM:.3f}", f"{e / MM:.5f}", f"{b / MM:.5f}", f"{v / MM:.5f}"])
        (tmp / "metrics.json").write_text(json.dumps([m.as_json() for m in metrics], indent=1) + "\n")
