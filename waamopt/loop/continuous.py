"""Continuous mode on the simulated process: one arc along the helix, the scanner half a turn ahead.

The base layers are welded step-wise at the nominal speed (the plant's own `deposit`). Then the torch runs
along the helix; every `tick` of path (0.8 mm, the published update spacing) the controller commands the
speed for the torch position and the torch travels the next tick at it (the controller's acceleration cap is
the torch's). The joint motion is the plan's helix JointPath (R1 + S1 welding, R2 riding half a perimeter
ahead on the same positioner motion) at the travelled path positions, linear in time over each tick (not
retimed).

The scanner goes through the real chain. Every CHUNK_TICKS ticks (6.4 mm of path, about half a second) close
a chunk: `SimulatedScanner` ray-casts its profiles (100 Hz, standoff window, fan, occlusion, range noise,
spatter, dropouts) from R2 + S1 at the capture times and logs R2 / S1 with timing error, as a `Scan` of the
helix layer (the on-disk scan format) on the run's clock. The surface it sees is meshed around the stretch the
chunk looks at: the helix laid one turn below it (HelixPlant's top, crowned bead, sides to the plate) and,
in the first turn, the base's top - all of it final by then (half a turn behind the torch). Once the joint
log covers the chunk (its margin after the window), `scanning.chunk_heights` registers it through the
kinematics and cleans and bins it along the helix at the path positions the torch will weld at; the valid
bins enter the LookAheadBuffer (a refused chunk - empty, all NaN, outside the window - is a noted gap: the
controller fills from neighbours or keeps the nominal speed; never a NaN speed).

`sim.HelixPlant` deposits the helix incrementally with the plant's physics (true model, drift per turn, arc on /
off at the helix ends, correlated noise, pool smoothing, levelling against the turn below): a cell is laid
once the torch is past its pool, on the top of the cell one turn back (the base top on the first turn).

Strategies are the continuous laws of strategies.py (`make_tick_law`: a command per tick, the look-ahead
samples observed, state / restore): open_loop (nominal speed; scanned and stored, not used), inversion and qp
(both the ContinuousSpeedController: a per-position inversion; there is no per-layer QP), edge_learning (the
controller plus a learned model bias), replay (a recorded run's ticks, open loop, no scanning). Per-turn metrics ("layers") from the plant's truth, with the scanned STD beside them.

Storage (`out`): the base layers as layers/L###/state.json (their truth), then one folder per helix turn,
turns/T###/, renamed into place whole when the torch passes the turn's end (the last at the helix end):
commands.csv, heights.csv (the samples the chunks gave), scans/C#####.npz (the chunks processed during the
turn, LoopSettings.save_scans), state.json (what the turn added to the plant, the tick log, the samples, and
everything the next tick needs: the controller and its look-ahead buffer, the learned bias, the tick and chunk
counters; floats exact, no pickle). `resume=True` rebuilds from the stored turns and continues after the
last complete one, bit for bit the uninterrupted run (the plant's noise and every chunk's scanner draws are
seeded by (seed, layer[, chunk]), no generator state is carried). At the end: continuous/ (commands.csv,
helix_truth.csv, metrics.json).

Measured (benchmarks/bench_loop.py --cases cylinder_er4043, seed 0; 2 base layers + 26 turns; 2026-12-18):
per-turn STD 0.442 mm open loop, 0.153 mm inversion (65 %), 0.152 mm edge_learning (66 %; RMSE 0.189 vs
0.208 mm); 24-25 s a run at load 1.1.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..errors import InvalidInput
from ..files import atomic_directory
from ..paths import SpeedProfile
from ..plan import Plan
from ..problem import Problem
from ..scanning import chunk_heights, write_scan
from ..scanning.stream import STREAM_SETTINGS
from ..sim import HelixPlant, JointSamples, LocalSurface, PartSurface, SimulatedScanner
from ..units import MM
from .metrics import LayerMetrics, binned, deviation_metrics, truth_metrics
from .result import LoopResult, cad_distance, loop_context, run_meta, speed_caps
from .settings import LoopSettings
from .store import RunStore, optional
from .strategies import make_tick_law, tick_law

TICK = 0.8e-3  # m of path between speed commands (the published implementation)
CHUNK_TICKS = 8  # ticks per scan chunk
STRIP_MARGIN = 5e-3  # m of surface meshed beyond the stretch a chunk looks at
CREST = 0.3  # the chunks' top is taken within +-CREST bead widths of the path (the crest; see stream.py)


def simulate_continuous(problem, plan: Plan, strategy: str, seed: int, out: Optional[Path], progress, *, resume: bool = False,
                        replay_from: Optional[Path] = None, settings=None, faults: Optional[Callable] = None):
    """Continuous-mode run (module docstring); returns a LoopResult with one metrics entry per base layer and
    per helix turn. `faults(scan, layer, chunk) -> Scan` alters simulated scan chunks (tests of bad input);
    `progress(done, total)` after every base layer and helix turn (raise StopRun in it to stop)."""
    return _Continuous(problem, plan, strategy, int(seed), out, progress, resume, replay_from,
                       settings if settings is not None else LoopSettings(), faults).run()


class _Continuous:
    def __init__(self, problem: Problem, plan: Plan, strategy, seed, out, progress, resume, replay_from, settings, faults):
        law = tick_law(strategy)  # an unknown name is refused before anything is built
        self.problem, self.plan, self.name, self.seed = problem, plan, strategy, seed
        self.progress, self.resume, self.settings, self.faults = progress, resume, settings, faults
        self.replay_from = None if replay_from is None else Path(replay_from)
        self.scenario, self.model, self.plant = loop_context(problem, plan, seed)
        self.welds = {s.layer: s for s in plan.welds()}
        self.helix = next((layer for layer in plan.layers if layer.helical), None)
        if self.helix is None or self.helix.index not in self.welds:
            raise InvalidInput(f"simulate {problem.name}: the plan has no weld of a helix")
        self.path = self.welds[self.helix.index].path
        self.scans = law.scans and plan.scanning  # a weld-only plan welds blind (open loop)
        self.base_layers = [layer for layer in plan.layers if not layer.helical and layer.index in self.welds]
        self.dh = float(np.mean(self.helix.thickness))
        self.turns = max(1.0, (self.helix.points[-1, 2] - self.helix.points[0, 2]) / self.dh)
        self.perimeter = self.helix.length / self.turns  # the plan's: its scanner looks half of it ahead
        grid = self.plant.spec.grid_spacing_mm * MM  # HelixPlant's turn (whole cells) and turn count
        self.n_turns = math.ceil(self.helix.length / (max(1, round(self.perimeter / grid)) * grid) - 1e-6)
        self.caps = speed_caps(plan, settings)
        self.store = RunStore(out) if out is not None else None
        self.scan_settings = dataclasses.replace(STREAM_SETTINGS, bin_width=settings.bin_width,
                                                 cross_window=CREST * self.plant.width)

    # ----- the run ---------------------------------------------------------------------------------------
    def run(self) -> LoopResult:
        t_start = time.perf_counter()
        helix = self.helix
        done_layers: list[int] = []
        if self.store is not None:
            meta = run_meta(self.problem, self.plan, self.name, self.seed, self.scenario, self.settings,
                            [layer.index for layer in self.base_layers] + [helix.index], self.replay_from)
            done_layers = self.store.open(meta, self.resume)
        metrics, reference = [], math.nan
        total = len(self.base_layers) + self.n_turns
        for k, layer in enumerate(self.base_layers):  # deterministic and fast: recomputed on a resume
            done = self.plant.deposit(layer, self.welds[layer.index].trajectory)
            m = truth_metrics(done, reference)
            metrics.append(m)
            reference = m.mean
            if self.store is not None and layer.index not in done_layers:
                self._write_base(done, m)
            if self.progress and layer.index not in done_layers:
                self.progress(k + 1, total)
        self._start_helix()
        self._mark()
        turns_done = self._restore() if self.store is not None else 0
        if turns_done < self.n_turns:
            self._loop(turns_done, total)
        hp = self.hp
        metrics.extend(self._turn_metrics(reference))
        surface = PartSurface((hp.deposited_layer(max(0.0, hp.length - hp.turn)),), self.plant.surface.plate_half_size)
        cad = cad_distance(self.plan, surface, helix)
        elapsed = self.elapsed + (time.perf_counter() - t_start)  # the stored turns' and this session's
        log = np.array(self.rows)
        extra = dict(self.law.summary(), turn_length_mm=round(hp.turn / MM, 3), turns=self.n_turns,
                     speed_updates=int(len(log)), scan_chunks=self.processed, scan_gaps=self.gaps)
        notes = list(self.notes) + self.law.notes()
        if self.store is not None:
            self._write_summary(log, metrics)
        profile = SpeedProfile(np.append(log[:, 1], hp.length), log[:, 2])
        caps = np.array(self.tick_caps).T
        return LoopResult(self.problem.name, self.name, self.seed, "continuous", tuple(metrics), (profile,),
                          (hp.deposited_layer(),), cad, elapsed, 0.0, None if self.store is None else self.store.out,
                          tuple(notes), extra, tuple(self.seen), ((caps[0], caps[1]),))

    def _start_helix(self) -> None:
        """The helix plant on the base as deposited, the controller, the scanner and the run's state at the
        helix start (a resume then fills the state from the stored turns)."""
        hp = self.hp = HelixPlant(self.plant, self.helix, self.perimeter)
        if self.n_turns != math.ceil(hp.length / hp.turn - 1e-6):  # pragma: no cover - a helix of a few cells
            raise InvalidInput(f"simulate {self.problem.name}: the helix is too short for its turns")
        self.ticks = int(math.ceil(hp.length / TICK))
        self.rise = self.dh / hp.turn
        self.law = make_tick_law(self.name, self.model, self.plan.nominal_speed, self.caps, self.dh, hp.turn, TICK,
                                 self.settings, self.replay_from)
        if self.scans:
            self.scanner = SimulatedScanner(self.plan.cell, self.scenario.scanner, self.scenario.seed)
            base = self.plant.surface.top
            self.base_mesh = PartSurface((base,) if base is not None else (), self.plant.surface.plate_half_size).mesh()
        # the run's state: the tick log (t, s, speed, desired, flags), the tick boundaries, the chunks
        self.rows: list[tuple] = []
        self.tick_caps: list[tuple[float, float]] = []  # per tick: the caps (v_min, v_max) m/s it was chosen within
        self.T, self.S = [0.0], [0.0]
        self.processed = 0
        self.chunk_s: list[np.ndarray] = []  # per processed chunk: bin positions, measured deviation, counts
        self.chunk_e: list[np.ndarray] = []
        self.chunk_n: list[np.ndarray] = []
        self.chunk_ids: list[int] = []
        self.notes: list[str] = []
        self.gaps = 0
        self.expected = 0.0  # m: where the next chunk should find the top, from the helix target (the last chunk's)
        self.pending_scans: list[tuple[int, object]] = []
        self.elapsed = 0.0

    def _loop(self, turn: int, total: int) -> None:
        hp, law = self.hp, self.law
        s, t = self.S[-1], self.T[-1]
        t_turn = time.perf_counter()
        for i in range(len(self.rows), self.ticks):
            v, desired, flags = law.command(s)
            s1 = min(hp.length, s + TICK)
            dt = (s1 - s) / v
            self.rows.append((t, s, v, desired, flags))
            self.tick_caps.append(law.caps_now())
            hp.travel(s, s1, v)
            s, t = s1, t + dt
            self.T.append(t)
            self.S.append(s)
            hp.lay(s)
            if self.scans:
                self._scan_chunks(final=False)
            law.learn(i, hp)
            if turn < self.n_turns - 1 and s >= (turn + 1) * hp.turn - 1e-12:
                now = time.perf_counter()
                self._checkpoint(turn, now - t_turn)
                t_turn = now
                turn += 1
                if self.progress:
                    self.progress(len(self.base_layers) + turn, total)
        hp.lay(s, final=True)
        if self.scans:
            self._scan_chunks(final=True)
        self._checkpoint(turn, time.perf_counter() - t_turn, final=True)
        if self.progress:
            self.progress(total, total)

    # ----- the scanner and the chain ---------------------------------------------------------------------
    def _scan_chunks(self, final: bool) -> None:
        """Scan and process every closed chunk whose joint log the motion so far covers (all if `final`)."""
        done_ticks = len(self.rows)
        closed = done_ticks // CHUNK_TICKS + (1 if final and done_ticks % CHUNK_TICKS else 0)
        margin = self.scenario.scanner.margin_s
        while self.processed < closed:
            c = self.processed
            a, b = c * CHUNK_TICKS, min((c + 1) * CHUNK_TICKS, done_ticks)
            if not final and self.T[-1] < self.T[b] + margin:
                return
            self._chunk(c, a, b)
            self.processed += 1

    def _chunk(self, c: int, a: int, b: int) -> None:
        hp, T, S = self.hp, self.T, self.S
        t0, t1 = T[a], T[b]
        lo, hi = S[a] + 0.5 * self.perimeter, min(S[b] + 0.5 * self.perimeter, hp.length)
        width = self.scan_settings.bin_width
        j0, j1 = int(math.ceil(lo / width - 0.5)), int(math.ceil(hi / width - 0.5))
        positions = (np.arange(j0, j1) + 0.5) * width
        positions = positions[positions <= hp.length]
        if not len(positions):
            return  # the look-ahead has passed the helix end: nothing left to measure
        margin = self.scenario.scanner.margin_s
        ia = max(0, int(np.searchsorted(T, t0 - margin, side="right")) - 1)
        ib = min(len(T), int(np.searchsorted(T, t1 + margin, side="left")) + 1)
        motion = JointSamples(np.array(T[ia:ib]), self.path.at(np.array(S[ia:ib])))
        scan = self.scanner.scan(motion, self._surface(lo, hi), self.helix.index, window=(t0, t1), chunk=c,
                                 metadata={"chunk": c, "window_s": [t0, t1], "torch_s_m": [S[a], S[b]],
                                           "looks_at_s_m": [lo, hi]})
        if self.faults is not None:
            scan = self.faults(scan, self.helix.index, c)
        samples = chunk_heights(scan, self.plan.cell, hp.frame, positions, self.helix.index, self.scan_settings,
                                expected=self.expected)
        if samples.gap is None and np.isfinite(samples.deviation).any():  # the next chunk looks on from here
            self.expected = float(np.nanmedian(samples.deviation))
        if samples.gap is not None:
            self.gaps += 1
            self.notes.append(f"helix chunk {c} (looking at {lo / MM:.1f}-{hi / MM:.1f} mm): a gap ({samples.gap}); "
                              "the controller fills it from its neighbours or keeps the nominal speed")
        self._take(c, samples.s, samples.deviation, samples.counts)
        if self.settings.save_scans and self.store is not None:
            self.pending_scans.append((c, scan))

    def _take(self, c: int, s: np.ndarray, e: np.ndarray, counts: np.ndarray) -> None:
        """Book a chunk's samples (bin positions s, deviations e with NaN gaps, m): the look-ahead buffer
        (heights with the helix's rise, the controller's convention) and the learning's observations."""
        self.chunk_ids.append(c)
        self.chunk_s.append(s)
        self.chunk_e.append(e)
        self.chunk_n.append(counts)
        ok = np.isfinite(e)
        self.law.observe(s[ok], e[ok] + self.rise * s[ok])

    def _surface(self, lo: float, hi: float) -> LocalSurface:
        """The surface around the stretch [lo, hi] m a chunk looks at: the helix one turn below it (laid
        half a turn behind the torch), and the base while that reaches below the helix start."""
        start, end = lo - self.hp.turn - STRIP_MARGIN, hi - self.hp.turn + STRIP_MARGIN
        strip = self.hp.strip(start, end) if end > 0 else None
        base = self.base_mesh if start < STRIP_MARGIN else None
        return LocalSurface(() if strip is None else (strip,), self.plant.surface.plate_half_size, base)

    # ----- per-turn metrics ------------------------------------------------------------------------------
    def _turn_metrics(self, reference: float) -> list[LayerMetrics]:
        hp = self.hp
        s_meas = np.concatenate(self.chunk_s) if self.chunk_s else np.zeros(0)
        e_meas = np.concatenate(self.chunk_e) if self.chunk_e else np.zeros(0)
        ok = np.isfinite(e_meas)
        s_meas, e_meas = s_meas[ok], e_meas[ok]
        out = []
        self.seen = [None] * len(self.base_layers)  # what the loop measured of each entry (the base: not scanned)
        for k in range(self.n_turns):
            sel = (hp.s >= k * hp.turn) & (hp.s < (k + 1) * hp.turn)
            s_turn = hp.s[sel] - k * hp.turn
            m = deviation_metrics(self.helix.index + k, False, s_turn, hp.top[sel], hp.turn, reference, edges=False)
            ends = sel & ((hp.s < 7.5e-3) | (hp.s > hp.length - 7.5e-3))
            core = sel & ~ends
            if ends.any():  # the first and last turns hold arc on / off
                _, e_core = binned(hp.s[core] - k * hp.turn, hp.top[core], hp.turn)
                m = dataclasses.replace(m, std_core=float(e_core.std()))
            # turn k's top was scanned from the positions one turn above it (a helix with a constant rise)
            seen = (s_meas >= (k + 1) * hp.turn) & (s_meas < (k + 2) * hp.turn)
            if seen.sum() > 0.5 * hp.turn / self.scan_settings.bin_width:
                below = s_meas[seen] - hp.turn  # where the scanned cells lie
                centres, e = binned(below - k * hp.turn, e_meas[seen], hp.turn)
                inner = (below >= 7.5e-3) & (below <= hp.length - 7.5e-3)
                _, e_core = binned(below[inner] - k * hp.turn, e_meas[seen][inner], hp.turn) if inner.any() else (0, e)
                m = dataclasses.replace(m, measured_std=float(e.std()), measured_std_core=float(e_core.std()),
                                        measured_mean=float(e_core.mean()) + self.rise * hp.turn)
                self.seen.append((centres, e + self.rise * hp.turn))  # from the turn's target (one rise below)
            else:
                self.seen.append(None)
            out.append(m)
            reference = m.mean
        return out

    # ----- storage and resume ----------------------------------------------------------------------------
    def _mark(self) -> None:
        """Remember where the current turn's records start (what its checkpoint adds)."""
        hp = getattr(self, "hp", None)
        self.marks = {"rows": len(self.rows), "chunks": len(self.chunk_ids), "notes": len(self.notes),
                      "laid": 0 if hp is None else hp.laid, "travelled": 0 if hp is None else hp.travelled}

    def _checkpoint(self, turn: int, elapsed: float, final: bool = False) -> None:
        if self.store is None:
            self._mark()
            return
        hp, marks = self.hp, self.marks
        rows = self.rows[marks["rows"]:]
        c0 = marks["chunks"]
        state = {"turn": turn, "final": final, "elapsed_s": elapsed, "tick": len(self.rows), "processed": self.processed,
                 "gaps": self.gaps, "notes": self.notes[marks["notes"]:],
                 "end": {"t_s": self.T[-1], "s_m": self.S[-1]},
                 "commands": {"t_s": [r[0] for r in rows], "s_m": [r[1] for r in rows], "speed_m_s": [r[2] for r in rows],
                              "desired_m": [optional(r[3]) for r in rows], "flags": [int(r[4]) for r in rows],
                              "caps_m_s": [list(c) for c in self.tick_caps[marks["rows"]:]]},
                 "plant": {"laid": [marks["laid"], hp.laid], "top_m": hp.top[marks["laid"]:hp.laid].tolist(),
                           "support_m": hp.support[marks["laid"]:hp.laid].tolist(),
                           "travelled": [marks["travelled"], hp.travelled],
                           "speed_m_s": hp.speed[marks["travelled"]:hp.travelled].tolist()},
                 "samples": {"chunk": self.chunk_ids[c0:], "s_m": [a.tolist() for a in self.chunk_s[c0:]],
                             "deviation_m": [[optional(v) for v in a] for a in self.chunk_e[c0:]],
                             "counts": [a.tolist() for a in self.chunk_n[c0:]]},
                 **self.law.state()}
        scans, self.pending_scans = self.pending_scans, []

        def write(tmp: Path):
            _write_commands_csv(tmp / "commands.csv", rows)
            with (tmp / "heights.csv").open("w", newline="") as handle:
                w = csv.writer(handle)
                w.writerow(["chunk", "s_mm", "deviation_mm", "points"])
                for c, s, e, n in zip(self.chunk_ids[c0:], self.chunk_s[c0:], self.chunk_e[c0:], self.chunk_n[c0:]):
                    for si, ei, ni in zip(s, e, n):
                        w.writerow([c, f"{si / MM:.4f}", "" if not np.isfinite(ei) else f"{ei / MM:.5f}", int(ni)])
            if scans:
                (tmp / "scans").mkdir()
                for c, scan in scans:
                    write_scan(scan, tmp / "scans" / f"C{c:05d}.npz")
            (tmp / "state.json").write_text(json.dumps(state, allow_nan=False) + "\n")

        self.store.write_turn(turn, write)
        self._mark()

    def _restore(self) -> int:
        """Rebuild the run from its stored turns (a prefix); returns how many there are."""
        turns = self.store.complete_turns()
        if turns != list(range(len(turns))):
            raise InvalidInput(f"{self.store.out}: stored helix turns {turns} are not 0, 1, 2, ...")
        hp = self.hp
        state, history = None, []
        for k in turns:
            state = self.store.turn_state(k)
            cmd = state["commands"]
            self.tick_caps.extend(tuple(c) for c in cmd.get("caps_m_s", [self.law.caps_now()] * len(cmd["t_s"])))
            self.rows.extend(zip(cmd["t_s"], cmd["s_m"], cmd["speed_m_s"],
                                 [math.nan if d is None else d for d in cmd["desired_m"]], cmd["flags"]))
            p = state["plant"]
            if p["laid"][0] != hp.laid or p["travelled"][0] != hp.travelled:
                raise InvalidInput(f"{self.store.out}: helix turn {k} does not continue the turn before it")
            hp.top[p["laid"][0]:p["laid"][1]] = p["top_m"]
            hp.support[p["laid"][0]:p["laid"][1]] = p["support_m"]
            hp.speed[p["travelled"][0]:p["travelled"][1]] = p["speed_m_s"]
            hp.laid, hp.travelled = p["laid"][1], p["travelled"][1]
            sm = state["samples"]
            for c, s, e, n in zip(sm["chunk"], sm["s_m"], sm["deviation_m"], sm["counts"]):
                s, e = np.array(s, dtype=float), np.array([math.nan if v is None else v for v in e], dtype=float)
                self.chunk_ids.append(c)
                self.chunk_s.append(s)
                self.chunk_e.append(e)
                self.chunk_n.append(np.array(n, dtype=np.int64))
                ok = np.isfinite(e)
                history.append((s[ok], e[ok] + self.rise * s[ok]))
                if ok.any():  # as the run went: the next chunk's window on the last chunk that saw the top
                    self.expected = float(np.nanmedian(e))
            self.notes.extend(state["notes"])
            self.elapsed += state["elapsed_s"]
        if state is None:
            return 0
        if len(self.rows) != state["tick"]:
            raise InvalidInput(f"{self.store.out}: the stored helix turns hold {len(self.rows)} ticks, not {state['tick']}")
        self.T = [r[0] for r in self.rows] + [state["end"]["t_s"]]
        self.S = [r[1] for r in self.rows] + [state["end"]["s_m"]]
        self.processed, self.gaps = state["processed"], state["gaps"]
        self.law.restore(state, history)
        self._mark()
        return self.n_turns if state["final"] else len(turns)

    def _write_base(self, done, m: LayerMetrics) -> None:
        state = {"layer": done.index, "kind": "base (nominal speed; recomputed on a resume)", "metrics": m.as_json(),
                 "truth": {"s_m": done.s.tolist(), "deviation_m": done.deviation.tolist(),
                           "deposited_m": done.deposited.tolist(), "speed_m_s": done.speed.tolist(),
                           "width_m": done.width, "crown_m": done.crown}}
        self.store.write_layer(done.index, lambda tmp: (tmp / "state.json").write_text(json.dumps(state) + "\n"))

    def _write_summary(self, log, metrics) -> None:
        """The whole run at the end: continuous/ (commands.csv, helix_truth.csv, metrics.json)."""
        hp = self.hp
        with atomic_directory(self.store.out / "continuous", force=True) as tmp:
            _write_commands_csv(tmp / "commands.csv", self.rows)
            with (tmp / "helix_truth.csv").open("w", newline="") as handle:
                w = csv.writer(handle)
                w.writerow(["s_mm", "deviation_mm", "support_mm", "speed_mm_s"])
                for s, e, b, v in zip(hp.s, hp.top, hp.support, hp.speed):
                    w.writerow([f"{s / MM:.3f}", f"{e / MM:.5f}", f"{b / MM:.5f}", f"{v / MM:.5f}"])
            (tmp / "metrics.json").write_text(json.dumps([m.as_json() for m in metrics], indent=1) + "\n")


def _write_commands_csv(path: Path, rows) -> None:
    with path.open("w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(["t_s", "s_mm", "speed_mm_s", "desired_mm", "flags"])
        for t, s, v, d, f in rows:
            w.writerow([f"{t:.4f}", f"{s / MM:.4f}", f"{v / MM:.5f}", "" if not np.isfinite(d) else f"{d / MM:.5f}", int(f)])
