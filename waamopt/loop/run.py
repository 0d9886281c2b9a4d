"""The closed loop on the simulated process: `simulate(problem, strategy)` -> LoopResult.

Step-wise, per layer of the plan (base layers at the nominal speed):

    command (strategy, from the last scan) -> retime the planned weld JointPath with it -> the plant deposits
    along that retimed motion -> the simulated scanner follows the planned scan motion -> HeightProfile ->
    the strategy books the layer (carry with the speeds the robot reached; learned error) -> next layer

The first two arrows are the runtime update's (`next_layer.py`, the same functions as `waamopt update`), and
with `out` the layer's INFORM jobs are written (and replayed clean, else ExportError) beside it, as a real
cell would get them. The planned joint motion is never re-solved: only the weld timing changes. Every layer
is stored as it completes (store.py) when `out` is given, and `resume=True` continues a stored run after its last complete
layer with the same result as an uninterrupted run. Continuous (helical) problems go to continuous.py.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

from ..cell import load_cell
from ..errors import InvalidInput, ScanError, ScanRefused
from ..paths import SpeedProfile
from ..plan import Plan, plan_part
from ..plan.folder import write_trajectory_csv
from ..problem import Problem, load_problem
from ..scanning import ScanSettings, height_profile, write_scan
from ..scanning.profile import PathFrame
from ..sim import DepositedLayer, PartSurface, SimulatedScanner
from ..units import MM
from .continuous import simulate_continuous
from .adaptation import ModelEstimate
from .heights import check_measurement, expected_offset, level_shares, pass_scan_settings, segment_heights, top_offset
from .metrics import LayerMetrics, deviation_metrics, truth_metrics
from .next_layer import LayerMotions, next_layer, write_layer_jobs
from .result import LoopResult, cad_distance, loop_context, run_meta, speed_caps
from .settings import LoopSettings
from .store import RunStore, update_json, write_command_csv, write_profile_csv
from .strategies import STEPWISE, Strategy, for_pass, make_strategy, require_scanner

STRATEGIES = STEPWISE
DEFAULT_STRATEGIES = ("open_loop", "adaptive_learning")  # the baseline and the recommended law (docs/loop.md)


def simulate(problem: Union[Problem, str, Path], strategy: str, seed: int = 0, out: Optional[Path] = None,
             plan: Optional[Plan] = None,
             progress: Optional[Callable[[int, int], None]] = None, *, resume: bool = False,
             replay_from: Optional[Path] = None, settings: LoopSettings = LoopSettings(),
             faults: Optional[Callable] = None) -> LoopResult:
    """Run `strategy` on the simulated process of `problem` (plant and scanner seeded with the scenario's
    seed + `seed`), planning it first unless `plan` is given. `out`: store every layer (and resume with
    `resume=True`). `progress(done, total)` after every layer (raise StopRun in it to stop). `replay_from`:
    the recorded run folder for "replay". `faults(scan, layer, attempt) -> Scan`: alters simulated scans
    (tests of bad input; in continuous mode `faults(scan, layer, chunk)` alters the scan chunks)."""
    if strategy not in STRATEGIES:
        raise InvalidInput(f"simulate: unknown strategy {strategy!r}; known: {', '.join(STRATEGIES)}")
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    require_scanner(plan.cell if plan is not None else load_cell(problem.cell_path), [strategy], "simulate")
    plan_time = 0.0
    if plan is None:
        t0 = time.perf_counter()
        plan = plan_part(problem)
        plan_time = time.perf_counter() - t0
    if any(layer.helical for layer in plan.layers):
        result = simulate_continuous(problem, plan, strategy, seed, out, progress, resume=resume,
                                     replay_from=replay_from, settings=settings, faults=faults)
    else:
        result = _Stepwise(problem, plan, strategy, seed, out, progress, resume, replay_from, settings, faults).run()
    return replace(result, plan_time_s=plan_time)


class _Stepwise:
    def __init__(self, problem: Problem, plan: Plan, strategy, seed, out, progress, resume, replay_from, settings, faults):
        self.problem, self.plan, self.name, self.seed = problem, plan, strategy, int(seed)
        self.progress, self.settings, self.faults = progress, settings, faults
        self.replay_from = None if replay_from is None else Path(replay_from)
        self.cell = plan.cell
        self.welds = {s.layer: s for s in plan.welds()}
        self.scans = {s.layer: s for s in plan.scans()}
        self.measures = plan.scanning  # a weld-only plan: open loop without measuring (nothing to scan with)
        self.layers = [plan.layers[i] for i in sorted(self.welds)]
        if not self.layers:
            raise InvalidInput(f"simulate {problem.name}: the plan has no weld")
        self.scenario, self.model, self.plant = loop_context(problem, plan, self.seed)
        self.strategies: dict[int, Strategy] = {}  # one control law per region (its own residual and learning)
        # one online model estimate per material and feed, shared by the passes that adapt
        self.estimate = ModelEstimate(self.model, settings.adaptation)
        self.shares = level_shares(self.layers)
        self.offsets: dict[int, float] = {}  # per region: m, its top's offset from the plan (measured or expected)
        self.strategy(self.layers[0])  # made now: a strategy that cannot run (replay without a run) says so first
        self.store = RunStore(out) if out is not None else None
        self.resume = resume
        self.scan_settings = ScanSettings(bin_width=settings.bin_width)

    def strategy(self, layer) -> Strategy:
        """The control law of the layer's region (each region continues its own layer below; a bead of a
        multi-bead layer has its nominal speed and the overlapped deposition model)."""
        if layer.region not in self.strategies:
            model, nominal, caps = for_pass(self.model, layer, self.plan.nominal_speed, speed_caps(self.plan, self.settings))
            self.strategies[layer.region] = make_strategy(self.name, model, nominal, caps, self.settings,
                                                          self.replay_from, estimate=self.estimate,
                                                          stepover=layer.stepover, share=self.shares[layer.region])
        return self.strategies[layer.region]

    def run(self) -> LoopResult:
        metrics, commands, notes, elapsed = [], [], [], 0.0
        seen, caps = [], []  # per layer: what the scan measured (s, deviation) and the command's caps (lo, hi)
        tops, references, start = {}, {}, 0  # per region: the last layer's measured top and true mean
        done_layers: list[int] = []
        if self.store is not None:
            meta = run_meta(self.problem, self.plan, self.name, self.seed, self.scenario, self.settings,
                            [layer.index for layer in self.layers], self.replay_from)
            done_layers = self.store.open(meta, self.resume)
        expected = [layer.index for layer in self.layers]
        if done_layers != expected[: len(done_layers)]:
            raise InvalidInput(f"{self.store.out}: stored layers {done_layers} are not a prefix of the plan's {expected}")
        if done_layers:  # resume: rebuild the plant, the strategy and the records from the stored layers
            deposited = []
            for index in done_layers:
                state = self.store.state(index)
                deposited.append(self._deposited_from(state["truth"], self.plan.layers[index]))
                metrics.append(LayerMetrics.from_json(state["metrics"]))
                commands.append(SpeedProfile(np.array(state["command"]["breaks_m"]), np.array(state["command"]["speeds_m_s"])))
                seen.append(_pair(state.get("measured"), "s_m", "deviation_m"))
                caps.append(_pair(state.get("caps"), "v_min_m_s", "v_max_m_s"))
                notes.extend(state["notes"])
                elapsed += state["elapsed_s"]
                region = self.plan.layers[index].region  # the last stored layer of each region carries it on
                self.strategy(self.plan.layers[index]).restore(state["strategy"])
                tops[region] = None if state["top_points_m"] is None else np.array(state["top_points_m"])
                self.offsets[region] = float(state.get("top_offset_m", 0.0))
                references[region] = metrics[-1].mean
            self.plant.surface = PartSurface(tuple(deposited), self.plant.surface.plate_half_size)
            start = len(done_layers)
        total = len(self.layers)
        for k in range(start, total):
            t0 = time.perf_counter()
            layer = self.layers[k]
            r = layer.region
            m, command, tops[r], layer_notes = self._layer(layer, tops.get(r), references.get(r, math.nan))
            layer_elapsed = time.perf_counter() - t0
            elapsed += layer_elapsed
            metrics.append(m)
            commands.append(command.profile)
            seen.append(measured_profile(self._last["profile"]))
            caps.append(command_caps(command))
            references[r] = m.mean
            if self.store is not None:
                self._write(layer, command, tops[r], m, layer_notes, layer_elapsed)  # (may note its jobs)
            notes.extend(layer_notes)
            if self.progress:
                self.progress(k + 1, total)
        t0 = time.perf_counter()
        cad = self._cad()
        elapsed += time.perf_counter() - t0
        shared = any(law.estimate is self.estimate for law in self.strategies.values())
        laws = {r: {k: v for k, v in law.summary().items() if not (shared and k == "model_estimate")}
                for r, law in sorted(self.strategies.items())}
        laws = {r: v for r, v in laws.items() if v}
        extra = {} if not laws else next(iter(laws.values())) if len(laws) == 1 else {"regions": laws}
        if shared:
            extra["model_estimate"] = self.estimate.summary()
        return LoopResult(self.problem.name, self.name, self.seed, "stepwise", tuple(metrics), tuple(commands),
                          self.plant.surface.layers, cad, elapsed, 0.0, None if self.store is None else self.store.out,
                          tuple(notes), extra, tuple(seen), tuple(caps))

    # ----- one layer -----------------------------------------------------------------------------------
    def _layer(self, layer, top, reference):
        strategy = self.strategy(layer)
        step = next_layer(strategy, LayerMotions.of_plan(self.plan, layer.index), top, self.cell)  # as `waamopt update`
        command, trajectory, achieved = step.command, step.weld, step.achieved
        done = self.plant.deposit(layer, trajectory)
        self._last = {"step": step, "trajectory": trajectory, "done": done, "scans": [], "profile": None,
                      "achieved": achieved}
        notes, profile = [], None
        # where the scan should find the top: on what was measured below, plus what the speeds welded lay
        expected = expected_offset(strategy.model, layer, command.segments, achieved, self.offsets.get(layer.region, 0.0))
        if strategy.scans and self.measures:
            profile, notes = self._measure(layer, expected, command.segments, top)
        notes = strategy.take_notes() + notes
        after = None if profile is None else profile.top_points[profile.valid]
        strategy.observe(layer, command, achieved, top, after)
        measured = None if after is None else top_offset(segment_heights(after, layer, command.segments), command.segments)
        self.offsets[layer.region] = expected if measured is None else measured
        m = truth_metrics(done, reference)
        if profile is not None:
            mp = deviation_metrics(layer.index, layer.base, profile.s[profile.valid], profile.deviation[profile.valid],
                                   float(done.frame.length), math.nan)
            m = replace(m, measured_std=mp.std, measured_std_core=mp.std_core, measured_mean=mp.mean)
        self._last.update(command=command, profile=profile)
        return m, command, after, notes

    def _measure(self, layer, expected: float, segments, before):
        """Scan the layer (rescanning a refused scan up to scan_attempts times), looking for its top `expected`
        (m) off its planned top, refusing a scan that cannot be the fresh top of the pass welded on `segments`
        over the top measured `before` (heights.check_measurement): (HeightProfile or None, notes)."""
        step = self.scans.get(layer.index)
        if step is None:
            return None, [f"layer {layer.index}: the plan has no scan; the next layer keeps nominal speeds"]
        notes = []
        for attempt in range(self.settings.scan_attempts):
            scanner = SimulatedScanner(self.cell, self.scenario.scanner, self.scenario.seed + 7919 * attempt)
            scan = scanner.scan(step.trajectory, self.plant.surface, layer.index)
            if self.faults is not None:
                scan = self.faults(scan, layer.index, attempt)
            try:
                settings = pass_scan_settings(self.scan_settings, layer, self.plan.part.bead_width)
                profile = height_profile(scan, self.cell, layer, settings=settings, expected=expected)
                check_measurement(layer, segments, profile.top_points[profile.valid], before, expected)
            except (ScanError, ScanRefused) as exc:
                self._last["scans"].append((f"scan_failed_{attempt}.npz", scan))
                notes.append(f"layer {layer.index}: scan attempt {attempt + 1} refused ({exc})"
                             + ("; rescanning" if attempt + 1 < self.settings.scan_attempts
                                else "; the next layer keeps nominal speeds"))
                continue
            self._last["scans"].append(("scan.npz", scan))
            return profile, notes
        return None, notes

    # ----- storage -------------------------------------------------------------------------------------
    def _write(self, layer, command, top, m, notes, elapsed):
        last, settings = self._last, self.settings
        done, trajectory, profile = last["done"], last["trajectory"], last["profile"]
        achieved = last["achieved"]
        state = {"layer": layer.index, "notes": notes, "elapsed_s": elapsed, "metrics": m.as_json(),
                 "command": {"breaks_m": command.profile.breaks.tolist(), "speeds_m_s": command.profile.speeds.tolist()},
                 "truth": {"s_m": done.s.tolist(), "deviation_m": done.deviation.tolist(),
                           "deposited_m": done.deposited.tolist(), "speed_m_s": done.speed.tolist(),
                           "width_m": done.width, "crown_m": done.crown},
                 "strategy": self.strategy(layer).state(), "top_offset_m": self.offsets[layer.region],
                 "top_points_m": None if top is None else np.asarray(top).tolist(),
                 "measured": _plain(measured_profile(profile), "s_m", "deviation_m"),
                 "caps": _plain(command_caps(command), "v_min_m_s", "v_max_m_s")}

        def write(tmp: Path):
            jobs = write_layer_jobs(last["step"], tmp / "jobs", self.cell, refuse=False)  # what a real cell would run
            (tmp / "replay.json").write_text(json.dumps(jobs.replay, indent=1) + "\n")
            if not jobs.replay["ok"]:
                problems = jobs.replay["problems"]
                notes.append(f"layer {layer.index}: its jobs do not replay clean ({len(problems)} problem(s), the first: "
                             f"{problems[0]}); `waamopt update` would refuse them")
            write_command_csv(tmp / "command.csv", command, achieved)
            (tmp / "update.json").write_text(json.dumps(update_json(command), indent=1) + "\n")
            write_trajectory_csv(tmp / "weld_trajectory.csv", trajectory, self.cell, settings.sample_period)
            if settings.save_scans:
                for name, scan in last["scans"]:
                    write_scan(scan, tmp / name)
            if profile is not None:
                write_profile_csv(tmp / "height_profile.csv", profile)
            (tmp / "state.json").write_text(json.dumps(state) + "\n")

        self.store.write_layer(layer.index, write)

    def _deposited_from(self, truth: dict, layer):
        frame = PathFrame(layer, self.plant.spec.grid_spacing_mm * MM)
        arrays = [np.array(truth[k]) for k in ("s_m", "deviation_m", "deposited_m", "speed_m_s")]
        for a in arrays:
            a.flags.writeable = False
        return DepositedLayer(layer, *arrays, float(truth["width_m"]), float(truth["crown_m"]), frame)

    def _cad(self):
        return cad_distance(self.plan, self.plant.surface, self.layers[-1])



def measured_profile(profile) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """What the loop saw of a layer: (s, deviation) m of its height profile's valid bins (None: not scanned)."""
    if profile is None:
        return None
    return np.asarray(profile.s[profile.valid]), np.asarray(profile.deviation[profile.valid])


def command_caps(command) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """(v_min, v_max) m/s per segment of the caps a command was chosen within (None: replayed)."""
    return None if command.caps is None else command.caps.bounds(command.segments.n)


def _plain(pair, a: str, b: str) -> Optional[dict]:
    return None if pair is None else {a: pair[0].tolist(), b: pair[1].tolist()}


def _pair(data: Optional[dict], a: str, b: str) -> Optional[tuple[np.ndarray, np.ndarray]]:
    return None if not data else (np.array(data[a], dtype=float), np.array(data[b], dtype=float))
