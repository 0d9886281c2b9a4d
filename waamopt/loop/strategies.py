"""Step-wise strategies: from the last layer's measured top to the next layer's torch speeds.

Every strategy sees only what a real cell sees: the HeightProfile of the scan (never the plant's truth), the
speed command it gave and the speeds the retimed motion actually reached. Heights are expressed against the
*next* layer's target: the measured top points are projected onto the next layer's weld curve and their
elevation e along its build direction is averaged per segment (samples farther than 3 mm from the layer's
median dropped, as the paper does). With `layer_height` = the next layer's interior mean thickness, the
speed update's target T = mean(e) + layer_height + carry asks every segment for D_k = T - e_k, which is the
layer's planned thickness pattern for a perfect part (exact for planar layers, and the fan's linearly varying
thickness for non-planar ones).

Caps: every segment's are the plan's caps moved to its feed-forward speed v_d,k = f^-1(planned thickness_k)
(`layer_caps`: the paper's blade caps [v_d / 1.5, min(2 v_d, 20)] with v_d varying along a fan layer; the
plan's own caps on planar layers).

- `open_loop`: the model's feed-forward for the planned thickness, v_k = f^-1(thickness_k):
  the constant nominal speed on planar layers; on fan layers the speed that lays the fan's varying
  thickness (the plan welds at one constant speed; that would leave the fan unmade). Base layers likewise.
- `inversion`: the paper's per-segment inversion (speed/direct.py).
- `qp`: the speed QP (speed/qp.py, OSQP fast path).
- `edge_learning`: the QP plus an iterative-learning feed-forward of the *repeatable* per-segment error, i.e.
  what the plant deposited minus what the model predicted at the speeds it reached, E_j, learned layer to
  layer as F_{j+1} = F_j + gamma (E_j - F_j) (gain gamma = learning_rate), as a function of the distance from
  arc on (first half of a layer) and from arc off (second half), in travel order (so alternating directions
  share one estimate): point by point within LEARN_ZONE (15 mm, twice the edges: the arc start and stop
  transients) of either end, as one mean in between (the interior error is noise that does not repeat,
  except the model's bias). The ends' departure from that mean is multiplied by the forgetting factor beta
  (`forgetting`) every layer, so what does not repeat there decays; the bias is kept.
  The QP is asked for D_k - F_k; the interior mean of F (the bias) is corrected too, so the part also keeps
  to the planned height.
- Each closed-loop law tracks heights "relative" (the paper's target, above) or "absolute" (`tracking`): the
  target is the layer's planned top (e = 0), so what a layer fails to lay (a biased model, a capped
  segment) is asked for again by the next one within the caps, until the part is on its plan; no carry.
- `replay`: the speed profiles of a recorded closed-loop run, open loop (no scanning).

State that a resumed run needs is plain data (`state()` / `restore()`); the QP is solved from a cold start
every layer so a resumed run reproduces an uninterrupted one exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InvalidInput
from ..paths import SpeedProfile
from ..process import DepositionModel
from ..scanning.profile import PathFrame
from ..slicing.layer import Layer
from ..speed import SegmentedLayer, SpeedCaps, SpeedSettings, SpeedUpdate, SpeedUpdateInput, solve_speed_update
from ..speed.targets import interior_mean
from ..units import MM

OUTLIER = 3e-3  # m: samples this far from the layer's median are dropped (the paper)
SEGMENT_LENGTH = 1.625e-3  # m: the paper's wall has 40 segments over 65 mm
LEARN_GRID = 0.5e-3  # m: resolution of the learned edge error
LEARN_ZONE = 15e-3  # m: the error is learned point by point this close to arc on / off, as one mean elsewhere

STEPWISE = ("open_loop", "inversion", "qp", "edge_learning", "replay")
SCANNING = ("open_loop", "inversion", "qp", "edge_learning")  # replay welds blind
# the laws that need the last layer's scan (a scanning robot): open_loop scans only to measure, replay not at all
CLOSED_LOOP = ("inversion", "qp", "edge_learning")
# the target of a closed-loop layer: "relative", the paper's (the measured mean of the layer below + the layer
# height + the carried residual), or "absolute" (the planned top: a drift from the plan is made up)
TRACKING = ("relative", "absolute")


def require_scanner(cell, strategies, command: str) -> None:
    """NoScanner (naming the cell file) if any of `strategies` is closed loop and the cell has no scanning
    robot: a weld-only cell runs plan-only or open loop."""
    closed = [name for name in strategies if name in CLOSED_LOOP]
    if closed and not cell.scans:
        cell.scanner_group(f"{command} with the closed-loop strateg{'ies' if len(closed) > 1 else 'y'} "
                           f"{', '.join(map(repr, closed))} (a closed-loop speed update reads every layer's scan)")


def for_pass(model: DepositionModel, layer: Layer, nominal: float, caps: SpeedCaps) -> tuple[DepositionModel, float, SpeedCaps]:
    """The deposition model, nominal speed (m/s) and caps of one weld pass: the plan's for a single bead; for
    a bead of a multi-bead layer the overlapped model (`DepositionModel.overlapped`), the speed at which it
    lays the layer and the plan's caps moved with it (within the model's identified range)."""
    if layer.stepover == 1:
        return model, nominal, caps
    speed = model.bead_speed(float(np.mean(layer.thickness)), layer.stepover)
    scale, (lo, hi) = speed / nominal, model.speed_range_mm_s
    return model.overlapped(layer.stepover), speed, SpeedCaps(max(caps.v_min * scale, lo * MM), min(caps.v_max * scale, hi * MM),
                                        caps.acceleration)


def segments_of(length: float) -> SegmentedLayer:
    """The segments of a weld path of `length` (m): equal, about SEGMENT_LENGTH long, edges 7.5 mm."""
    return SegmentedLayer.uniform(length, max(4, int(round(length / SEGMENT_LENGTH))))


def segment_heights(top_points: np.ndarray, layer: Layer, segments: SegmentedLayer) -> np.ndarray:
    """(n,) m: mean elevation of measured top points (k, 3) (part frame) along `layer`'s build direction,
    relative to its target curve, per segment of its weld path (NaN where no point falls)."""
    n = segments.n
    if len(top_points) == 0:
        return np.full(n, np.nan)
    s, _, e, _ = PathFrame(layer).coordinates(np.asarray(top_points, dtype=float))
    k = np.searchsorted(segments.breaks, s, side="right") - 1
    ok = (k >= 0) & (k < n) & np.isfinite(e)
    if not ok.any():
        return np.full(n, np.nan)
    ok &= np.abs(e - np.median(e[ok])) <= OUTLIER
    counts = np.bincount(k[ok], minlength=n)
    sums = np.bincount(k[ok], e[ok], minlength=n)
    with np.errstate(invalid="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def planned_thickness(layer: Layer, segments: SegmentedLayer) -> np.ndarray:
    """(n,) m: the layer's planned thickness at the segment centres (the weld path's length mapped onto the
    layer's)."""
    scale = layer.length / float(segments.breaks[-1])
    return np.interp(segments.centres * scale, layer.arclength, layer.thickness)


def layer_height_of(layer: Layer, segments: SegmentedLayer) -> float:
    """Length-weighted interior mean (m) of the layer's planned thickness at the segment centres."""
    return interior_mean(segments, planned_thickness(layer, segments))


def feedforward_speeds(model: DepositionModel, layer: Layer, segments: SegmentedLayer) -> np.ndarray:
    """(n,) m/s: v_d,k = f^-1(planned thickness_k), the model's speed for the planned layer, within its range."""
    v = model.speed_mm_s(planned_thickness(layer, segments) / MM, extrapolate=True)
    return np.clip(v, *model.speed_range_mm_s) * MM


def update_input(segments: SegmentedLayer, heights: np.ndarray, layer: Layer, caps: SpeedCaps, carry: float,
                 tracking: str) -> SpeedUpdateInput:
    """The speed update's input for `layer` from the heights (m) measured from its planned top: the paper's
    relative target with the `carry` (m), or with absolute `tracking` the planned top itself (0) and no carry."""
    if tracking not in TRACKING:
        raise InvalidInput(f"tracking {tracking!r}: one of {', '.join(TRACKING)}")
    absolute = tracking == "absolute"
    return SpeedUpdateInput(segments, heights, layer_height_of(layer, segments), caps, 0.0 if absolute else carry,
                            target=0.0 if absolute else None)


def layer_caps(model: DepositionModel, layer: Layer, segments: SegmentedLayer, caps: SpeedCaps,
               nominal: float) -> SpeedCaps:
    """The caps of each segment: `caps` (set around the `nominal` speed, m/s) moved to the segment's
    feed-forward speed, as the paper caps its blade at [v_d / 1.5, min(2 v_d, 20)] with v_d varying along a
    fan layer; on planar layers v_d is the nominal speed and the caps are `caps`."""
    limits = tuple(v * MM for v in model.speed_range_mm_s)
    return caps.around(feedforward_speeds(model, layer, segments), nominal, limits)


@dataclass(frozen=True)
class Command:
    """The speeds to weld a layer with: the profile (m, m/s), the speed update behind it (None: nominal or
    replayed), and what it is ('nominal', 'closed_loop', 'replay', 'nominal_no_scan')."""

    profile: SpeedProfile
    update: Optional[SpeedUpdate]
    kind: str
    segments: SegmentedLayer
    heights: Optional[np.ndarray] = None  # m, the measured heights of the segments (next layer's frame)


class Strategy:
    """One named strategy's control law with its state (see the module docstring)."""

    def __init__(self, name: str, model: DepositionModel, nominal: float, caps: SpeedCaps,
                 settings: SpeedSettings = SpeedSettings(), learning_rate: float = 0.4, forgetting: float = 0.8,
                 replay_from: Optional[Path] = None, tracking: str = "relative"):
        if name not in STEPWISE:
            raise InvalidInput(f"strategy {name!r}: unknown; known: {', '.join(STEPWISE)}")
        if name == "replay" and replay_from is None:
            raise InvalidInput("strategy 'replay' needs the folder of a recorded closed-loop run (replay_from)")
        if not 0 < learning_rate <= 1:
            raise InvalidInput(f"strategy {name!r}: learning_rate = {learning_rate} must lie in (0, 1]")
        if not 0 < forgetting <= 1:
            raise InvalidInput(f"strategy {name!r}: forgetting = {forgetting} must lie in (0, 1]")
        if tracking not in TRACKING:
            raise InvalidInput(f"strategy {name!r}: tracking {tracking!r}: one of {', '.join(TRACKING)}")
        self.tracking = tracking
        self.name, self.model, self.nominal, self.caps, self.settings = name, model, nominal, caps, settings
        self.learning_rate, self.forgetting = learning_rate, forgetting
        self.replay_from = None if replay_from is None else Path(replay_from)
        self.carry = 0.0
        self.learned_start = np.zeros(0)  # m, E at distances 0, LEARN_GRID, ... from arc on (travel order)
        self.learned_end = np.zeros(0)  # m, from arc off
        self.learned_layers = 0

    @property
    def scans(self) -> bool:
        return self.name in SCANNING

    @property
    def closed(self) -> bool:
        return self.name in CLOSED_LOOP

    # ----- commands -------------------------------------------------------------------------------------
    def nominal_command(self, layer: Layer, length: float, kind: str = "nominal") -> Command:
        """The feed-forward speeds of the planned thickness (exactly the nominal speed where that is constant)."""
        segments = segments_of(length)
        speeds = feedforward_speeds(self.model, layer, segments)
        if np.allclose(speeds, self.nominal, rtol=1e-6, atol=0):
            speeds = np.full(segments.n, self.nominal)
        return Command(SpeedProfile(segments.breaks, speeds), None, kind, segments)

    def command(self, layer: Layer, length: float, top_points: Optional[np.ndarray], recorded=None) -> Command:
        """The speeds for `layer` (weld path `length` m) from the top points of the layer below (None: no
        usable scan), or from the `recorded` SpeedProfile (replay)."""
        if self.name == "replay":
            if recorded is None:
                raise InvalidInput(f"replay: the recorded run {self.replay_from} has no command for layer {layer.index}")
            if abs(recorded.length - length) > 1e-6 * length:
                raise InvalidInput(f"replay: layer {layer.index}: the recorded profile is {recorded.length / MM:.4f} mm "
                                   f"long, the weld path {length / MM:.4f} mm (a run of another plan?)")
            segments = SegmentedLayer.from_breaks(recorded.breaks)
            return Command(recorded, None, "replay", segments)
        if not self.closed or layer.base:
            return self.nominal_command(layer, length)
        if top_points is None:
            return self.nominal_command(layer, length, "nominal_no_scan")
        segments = segments_of(length)
        heights = segment_heights(top_points, layer, segments)
        caps = layer_caps(self.model, layer, segments, self.caps, self.nominal)
        inp = update_input(segments, heights, layer, caps, self.carry, self.tracking)
        if self.name == "edge_learning" and self.learned_layers:
            learned = self.learned(segments)
            inp = update_input(segments, heights + learned, layer, caps,
                               self.carry - interior_mean(segments, learned), self.tracking)
        method = "direct" if self.name == "inversion" else "fast"
        update = solve_speed_update(inp, self.model, self.settings, method)
        return Command(update.to_speed_profile(), update, "closed_loop", segments, heights)

    # ----- after the weld -------------------------------------------------------------------------------
    def achieved(self, command: Command, shortfall: np.ndarray) -> np.ndarray:
        """(n,) m/s: the speed each segment really got (command minus the retiming's shortfall)."""
        v = command.profile.speeds
        return np.maximum(v - (shortfall if len(shortfall) == len(v) else 0.0), 1e-4)

    def observe(self, layer: Layer, command: Command, shortfall: np.ndarray, before: Optional[np.ndarray],
                after: Optional[np.ndarray]) -> None:
        """Book the layer just welded: the carry (what the update's target still owes, with the deposition the
        reached speeds predict rather than the commanded ones), and for edge_learning the error between the
        measured deposition (top points `after` minus `before`, both on this layer's segments) and the model
        at the reached speeds."""
        speeds = self.achieved(command, shortfall)
        predicted = self.model.height_mm(np.clip(speeds / MM, *self.model.speed_range_mm_s)) * MM
        if self.tracking == "absolute":
            self.carry = 0.0  # what is owed shows in the next scan, measured from the plan
        elif command.update is not None:
            self.carry = interior_mean(command.segments, command.update.desired - predicted)
        elif command.kind == "nominal_no_scan":
            pass  # nothing measured, nothing new to owe: keep the carry
        else:
            self.carry = 0.0
        if self.name != "edge_learning" or before is None or after is None:
            return
        h_before = segment_heights(before, layer, command.segments)
        h_after = segment_heights(after, layer, command.segments)
        error = h_after - h_before - predicted
        ok = np.isfinite(error)
        if ok.sum() < 2:
            return
        self._learn(command.segments, error, ok)

    def _learn(self, segments: SegmentedLayer, error: np.ndarray, ok: np.ndarray) -> None:
        c, L = segments.centres, float(segments.breaks[-1])
        half = int(math.ceil(L / 2 / LEARN_GRID)) + 1
        u = np.arange(half) * LEARN_GRID
        middle = ok & (c >= LEARN_ZONE) & (c <= L - LEARN_ZONE)
        bias = float(np.mean(error[middle])) if middle.any() else float(np.mean(error[ok]))
        start = np.where(u < LEARN_ZONE, np.interp(u, c[ok], error[ok]), bias)
        end = np.where(u < LEARN_ZONE, np.interp(L - u, c[ok], error[ok]), bias)
        gamma = self.learning_rate if self.learned_layers else 1.0
        start, end = _blend(self.learned_start, start, gamma), _blend(self.learned_end, end, gamma)
        bias = start[-1]  # beyond LEARN_ZONE: the interior mean (the model's bias persists: not forgotten)
        self.learned_start = bias + self.forgetting * (start - bias)
        self.learned_end = bias + self.forgetting * (end - bias)
        self.learned_layers += 1

    def learned(self, segments: SegmentedLayer) -> np.ndarray:
        """(n,) m: the learned repeatable error at the segments (start half from arc on, end half from arc off)."""
        c, L = segments.centres, float(segments.breaks[-1])
        u = np.arange(len(self.learned_start)) * LEARN_GRID
        from_start = np.interp(c, u, self.learned_start)
        from_end = np.interp(L - c, u, self.learned_end)
        return np.where(c < L / 2, from_start, from_end)

    # ----- state ----------------------------------------------------------------------------------------
    def state(self) -> dict:
        return {"carry_m": self.carry, "learned_layers": self.learned_layers,
                "learned_start_m": self.learned_start.tolist(), "learned_end_m": self.learned_end.tolist(),
                "learned_grid_m": LEARN_GRID}

    def restore(self, state: dict) -> None:
        self.carry = float(state["carry_m"])
        self.learned_layers = int(state["learned_layers"])
        self.learned_start = np.array(state["learned_start_m"], dtype=float)
        self.learned_end = np.array(state["learned_end_m"], dtype=float)


def _blend(old: np.ndarray, new: np.ndarray, gamma: float) -> np.ndarray:
    """old + gamma (new - old), over the longer of the two (a missing end of old counts as new)."""
    if len(old) < len(new):
        old = np.concatenate([old, new[len(old):]])
    out = old.copy()
    out[: len(new)] += gamma * (new - old[: len(new)])
    return out
