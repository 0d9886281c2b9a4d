"""Control laws as objects: from what was measured to the next layer's (or tick's) torch speeds.

Every law sees only what a real cell sees: the measured top points of the scans (never the plant's truth),
the speed command it gave and the speeds the retimed motion actually reached. One small interface, shared
by the step-wise runner (run.py), the continuous runner (continuous.py) and `waamopt update` (runtime.py):
`command(...)` for the next layer (or, continuous, the torch position), `observe(...)` a measured layer (or
look-ahead samples), `state()` / `restore(state)` as plain data (a resumed run reproduces an uninterrupted one
exactly; the QP is solved from a cold start every layer). The runners build a law with `make_strategy` and
never look at its name.

Step-wise. Heights are measured against the next layer's target (heights.py). With `layer_height` = the
next layer's interior mean planned thickness, the paper's target T = mean(e) + layer_height + carry asks every
segment for D_k = T - e_k, the layer's planned thickness pattern for a perfect part. Caps: the plan's, moved to
each segment's feed-forward speed v_d,k = f^-1(planned thickness_k) (`layer_caps`: the paper's blade caps
[v_d / 1.5, min(2 v_d, 20)] with v_d varying along a fan layer).

- `open_loop`: the model's feed-forward for the planned thickness, v_k = f^-1(thickness_k) (the constant
  nominal speed on planar layers; on fan layers the speed that lays the fan's varying thickness). Base
  layers likewise, under every law.
- `inversion`: the paper's per-segment inversion (speed/direct.py).
- `qp`: the speed QP (speed/qp.py, OSQP fast path).
- `edge_learning`: the QP plus an iterative-learning feed-forward of the *repeatable* per-segment error, i.e.
  what the plant deposited minus what the model predicted at the speeds it reached, E_j, learned layer to
  layer as F_{j+1} = F_j + gamma (E_j - F_j) (gain gamma = learning_rate), as a function of the distance from
  arc on (first half of a layer) and from arc off (second half), in travel order (so alternating directions
  share one estimate): point by point within LEARN_ZONE (15 mm) of either end, as one mean in between. The
  ends' departure from that mean is multiplied by the forgetting factor beta every layer, so what does not
  repeat there decays; the bias is kept. The QP is asked for D_k - F_k.
- `adaptive`: the QP with absolute tracking on the online model estimate (adaptation.py): the model's
  a and b are re-estimated from every layer's measured deposition at the reached speeds, and inversion, caps
  and feed-forward use the estimate. `LoopSettings.adapt` gives inversion, qp and edge_learning the same
  estimate.
- Tracking (`LoopSettings.tracking`) of inversion, qp, edge_learning: "relative" (the paper's target, above,
  with the residual carried) or "absolute": the target is the layer's planned top (e = 0), so what a layer
  fails to lay is asked for again by the next one within the caps, until the part is on its plan; no carry.
- `replay`: the speed profiles of a recorded closed-loop run, open loop (no scanning).

Continuous (one helix, a command every tick of path): `open_loop` (nominal), `inversion` / `qp` (the
ContinuousSpeedController's per-position inversion of the look-ahead heights), `edge_learning` (the
controller plus a learned model bias fed into its target), `replay` (a recorded run's ticks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InvalidInput
from ..paths import SpeedProfile
from ..process import DepositionModel
from ..slicing.layer import Layer
from ..speed import (
    ContinuousSettings,
    ContinuousSpeedController,
    SegmentedLayer,
    SpeedCaps,
    SpeedUpdate,
    SpeedUpdateInput,
    solve_speed_update,
)
from ..speed.targets import interior_mean
from ..units import MM
from .adaptation import ModelEstimate
from .heights import deposited, layer_height_of, planned_thickness, segment_heights, segments_of
from .settings import LoopSettings
from .store import RunStore, recorded_command, recorded_run

LEARN_GRID = 0.5e-3  # m: resolution of the learned edge error
LEARN_ZONE = 15e-3  # m: the error is learned point by point this close to arc on / off, as one mean elsewhere
EDGE_ZONE = LEARN_ZONE  # m: a law with an edge_slowdown may go slower this close to arc on / off
CAP_SHARE, CAP_LAYERS = 0.5, 3  # a law whose speeds sit on a cap over this share of a pass this many layers says so
CAP_TOLERANCE = 0.01  # a speed this close (relative) to a cap sits on it
CAP_NOTE = "the speeds sat on the"  # the notes that say so begin with this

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


def feedforward_speeds(model: DepositionModel, layer: Layer, segments: SegmentedLayer) -> np.ndarray:
    """(n,) m/s: v_d,k = f^-1(planned thickness_k), the model's speed for the planned layer, within its range."""
    return feedforward(model, planned_thickness(layer, segments))


def feedforward(model: DepositionModel, thickness) -> np.ndarray:
    """m/s: f^-1(thickness) (m, array), the model's speed for it, within the model's identified range."""
    v = model.speed_mm_s(np.asarray(thickness, dtype=float) / MM, extrapolate=True)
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
               nominal: float, edge_slowdown: Optional[float] = None) -> SpeedCaps:
    """The caps of each segment: `caps` (set around the `nominal` speed, m/s) moved to the segment's
    feed-forward speed, as the paper caps its blade at [v_d / 1.5, min(2 v_d, 20)] with v_d varying along a
    fan layer; on planar layers v_d is the nominal speed and the caps are `caps`. `edge_slowdown`: within
    EDGE_ZONE of arc on and arc off the lower cap is v_d / edge_slowdown (within the model's range), room to
    fill an arc-off crater (and the one the layer below left there) as a welder's crater fill does."""
    limits = tuple(v * MM for v in model.speed_range_mm_s)
    v_d = feedforward_speeds(model, layer, segments)
    out = caps.around(v_d, nominal, limits)
    if edge_slowdown is None:
        return out
    c, length = segments.centres, float(segments.breaks[-1])
    ends = (c < EDGE_ZONE) | (c > length - EDGE_ZONE)
    lo = np.where(ends, np.maximum(np.minimum(out.v_min, v_d / edge_slowdown), limits[0]), out.v_min)
    return SpeedCaps(lo, out.v_max, out.acceleration)


def achieved_speeds(command: "Command", shortfall: np.ndarray) -> np.ndarray:
    """(n,) m/s: the speed each segment really got (the command minus the retiming's shortfall)."""
    v = command.profile.speeds
    return np.maximum(v - (shortfall if len(shortfall) == len(v) else 0.0), 1e-4)


@dataclass(frozen=True)
class Command:
    """The speeds to weld a layer with: the profile (m, m/s), the speed update behind it (None: nominal or
    replayed), what it is ('nominal', 'closed_loop', 'replay', 'nominal_no_scan'), its segments, the measured
    heights it answered (m, the layer's frame), the deposition it asked for (m; None: nominal) and its caps."""

    profile: SpeedProfile
    update: Optional[SpeedUpdate]
    kind: str
    segments: SegmentedLayer
    heights: Optional[np.ndarray] = None
    desired: Optional[np.ndarray] = None
    caps: Optional[SpeedCaps] = None  # the caps the speeds were chosen within (None: replayed)

    def __post_init__(self):
        if self.desired is None and self.update is not None:
            object.__setattr__(self, "desired", self.update.desired)


# ----------------------------------------------------------------------------------------------------------
# step-wise laws


class Strategy:
    """A step-wise control law (module docstring); this base is the open loop. `model`: the pass's deposition
    model, `nominal` m/s its speed, `caps` the plan's caps, `settings` the run's, `replay_from` the recorded
    run folder (replay). `estimate`: the online model estimate this law shares with the other passes of its
    material and feed (a ModelEstimate of the single-bead model; None: a law that adapts makes its own, of
    `model`); `stepover`: the pass's bead spacing in bead widths (the pass deposits the shared model's height
    / stepover, `DepositionModel.overlapped`); `share` (0, 1]: the pass's share of its level's length, the
    weight of its observations in the shared estimate (a level of several passes counts as one layer)."""

    name = "open_loop"
    scans = True  # scans every layer (open_loop to measure; the closed laws to close the loop)
    closed = False  # needs the last layer's scan for its command
    adapting = False  # uses the online model estimate whatever the settings say
    edge_slowdown: Optional[float] = None  # the lower cap near arc on / off is v_d / this (layer_caps); None: the plan's

    def __init__(self, model: DepositionModel, nominal: float, caps: SpeedCaps, settings: LoopSettings = LoopSettings(),
                 replay_from: Optional[Path] = None, *, estimate: Optional[ModelEstimate] = None, stepover: float = 1.0,
                 share: float = 1.0):
        if not 0 < settings.learning_rate <= 1:
            raise InvalidInput(f"strategy {self.name!r}: learning_rate = {settings.learning_rate} must lie in (0, 1]")
        if not 0 < settings.forgetting <= 1:
            raise InvalidInput(f"strategy {self.name!r}: forgetting = {settings.forgetting} must lie in (0, 1]")
        if settings.tracking not in TRACKING:
            raise InvalidInput(f"strategy {self.name!r}: tracking {settings.tracking!r}: one of {', '.join(TRACKING)}")
        self.prior, self.nominal, self.caps, self.settings = model, nominal, caps, settings
        self.replay_from = None if replay_from is None else Path(replay_from)
        adapt = self.adapting or (settings.adapt and self.closed)
        self.stepover, self.share = (float(stepover), float(share)) if adapt and estimate is not None else (1.0, 1.0)
        if not adapt:
            estimate = None
        elif estimate is None:
            estimate = ModelEstimate(model, settings.adaptation)  # its own, of this pass's model
        self.estimate = estimate
        self.carry = 0.0
        self.capped: list[tuple[int, str]] = []  # the current streak on a cap: (layer index, "lower" / "upper")
        self.pending: list[str] = []  # notes not yet taken

    @property
    def model(self) -> DepositionModel:
        """The deposition model the law inverts: the online estimate (for this pass's stepover) when it
        adapts, else the prior."""
        if self.estimate is None:
            return self.prior
        return self.estimate.model.overlapped(self.stepover) if self.stepover != 1 else self.estimate.model

    @property
    def tracking(self) -> str:
        """The target: the settings' ("relative" or "absolute"); the adaptive law always tracks the plan."""
        return "absolute" if self.adapting else self.settings.tracking

    # ----- commands -------------------------------------------------------------------------------------
    def nominal_command(self, layer: Layer, length: float, kind: str = "nominal") -> Command:
        """The feed-forward speeds of the planned thickness (exactly the nominal speed where that is constant)."""
        segments = segments_of(length)
        speeds = feedforward_speeds(self.model, layer, segments)
        if np.allclose(speeds, self.nominal, rtol=1e-6, atol=0):
            speeds = np.full(segments.n, self.nominal)
        return Command(SpeedProfile(segments.breaks, speeds), None, kind, segments,
                       caps=layer_caps(self.model, layer, segments, self.caps, self.nominal))

    def command(self, layer: Layer, length: float, top_points: Optional[np.ndarray]) -> Command:
        """The speeds for `layer` (weld path `length` m) from the measured top points (k, 3) m of the layer
        below (None: no usable scan)."""
        if not self.closed or layer.base:
            return self.nominal_command(layer, length)
        if top_points is None:
            return self.nominal_command(layer, length, "nominal_no_scan")
        segments = segments_of(length)
        heights = segment_heights(top_points, layer, segments)
        caps = layer_caps(self.model, layer, segments, self.caps, self.nominal, self.edge_slowdown)
        command = replace(self.speed_update(layer, segments, heights, caps), caps=caps)
        self._book_caps(layer, command, caps)
        return command

    def _book_caps(self, layer: Layer, command: Command, caps: SpeedCaps) -> None:
        """Follow how much of each closed-loop command sits on a cap: where over CAP_SHARE of the interior
        segments are welded within 1 % of the same cap for CAP_LAYERS layers in a row, say so (`take_notes`)."""
        v = command.profile.speeds
        lo, hi = caps.bounds(len(v))
        interior = ~command.segments.edges if (~command.segments.edges).any() else np.ones(len(v), dtype=bool)
        side = None
        for name, on in (("lower", v <= lo * (1 + CAP_TOLERANCE)), ("upper", v >= hi * (1 - CAP_TOLERANCE))):
            if np.mean(on[interior]) >= CAP_SHARE:
                side = name
        if side is None or (self.capped and self.capped[-1][1] != side):
            self.capped = []
        if side is not None:
            self.capped.append((layer.index, side))
        if len(self.capped) == CAP_LAYERS:
            more = "less" if side == "lower" else "more"
            self.pending.append(f"layer {layer.index}: {CAP_NOTE} {side} speed cap on over {100 * CAP_SHARE:.0f} % of the pass for "
                                f"{CAP_LAYERS} layers in a row (layers {', '.join(str(i) for i, _ in self.capped)}, "
                                f"region {layer.region}): the plant deposits {more} than the law's model can make up "
                                "within the caps")

    def take_notes(self) -> list[str]:
        """What the law has to say since it was last asked (a streak on a cap), once."""
        out, self.pending = self.pending, []
        return out

    def speed_update(self, layer: Layer, segments: SegmentedLayer, heights: np.ndarray, caps: SpeedCaps) -> Command:
        """The closed-loop command from measured segment heights (m, from the layer's planned top)."""
        raise NotImplementedError  # pragma: no cover - the open loop never asks

    # ----- after the weld -------------------------------------------------------------------------------
    def observe(self, layer: Layer, command: Command, achieved: np.ndarray, before: Optional[np.ndarray],
                after: Optional[np.ndarray]) -> None:
        """Book the layer just welded with `command` at the `achieved` segment speeds (m/s): the carry (what
        the update's target still owes, with the deposition the reached speeds predict), and, from its
        measured deposition (top points `after` minus `before`, both on this layer's segments; None: not
        measured), the model estimate and what the law learns."""
        predicted = deposited(self.model, achieved)
        if self.tracking == "absolute":
            self.carry = 0.0  # what is owed shows in the next scan, measured from the plan
        elif command.desired is not None:
            self.carry = interior_mean(command.segments, command.desired - predicted)
        elif command.kind != "nominal_no_scan":  # nothing measured, nothing new to owe: keep the carry
            self.carry = 0.0
        if before is None or after is None:
            return
        measured = segment_heights(after, layer, command.segments) - segment_heights(before, layer, command.segments)
        self.learn(command.segments, measured - predicted)
        if self.estimate is not None and not layer.base:  # the shared estimate is of the single bead
            self.estimate.update(achieved, measured * self.stepover, command.segments.centres,
                                 float(command.segments.breaks[-1]), self.share)

    def learn(self, segments: SegmentedLayer, error: np.ndarray) -> None:
        """Learn from the error (m, NaN: not measured) between the measured and the predicted deposition."""

    # ----- state ----------------------------------------------------------------------------------------
    def state(self) -> dict:
        out = {"carry_m": self.carry}
        if self.capped:
            out["capped"] = [list(c) for c in self.capped]
        if self.estimate is not None:
            out["model_estimate"] = self.estimate.state()
        return out

    def restore(self, state: dict) -> None:
        self.carry = float(state["carry_m"])
        self.capped = [(int(i), str(side)) for i, side in state.get("capped", [])]
        if self.estimate is not None:
            self.estimate.restore(state.get("model_estimate"))

    def summary(self) -> dict:
        """What the run's summary.json reports of the law (the model estimate when it adapts)."""
        return {} if self.estimate is None else {"model_estimate": self.estimate.summary()}


class OpenLoop(Strategy):
    """The model's feed-forward speeds, scanned to measure only."""


class Inversion(Strategy):
    """The paper's per-segment inversion of the measured heights."""

    name, closed, method = "inversion", True, "direct"

    def speed_update(self, layer, segments, heights, caps):
        inp = update_input(segments, heights, layer, caps, self.carry, self.tracking)
        return self._solved(inp, heights)

    def _solved(self, inp: SpeedUpdateInput, heights: np.ndarray) -> Command:
        update = solve_speed_update(inp, self.model, self.settings.speed, self.method)
        return Command(update.to_speed_profile(), update, "closed_loop", inp.layer, heights)


class QP(Inversion):
    """The constrained smoothing QP (OSQP)."""

    name, method = "qp", "fast"


class Adaptive(QP):
    """The QP, tracking the planned top, on the online model estimate."""

    name, adapting = "adaptive", True


class EdgeLearning(QP):
    """The QP plus the learned repeatable error of the edges (and the bias), fed forward."""

    name = "edge_learning"
    learns_bias = True  # the interior mean of the error is learned too (the library model's bias)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.learned_start = np.zeros(0)  # m, E at distances 0, LEARN_GRID, ... from arc on (travel order)
        self.learned_end = np.zeros(0)  # m, from arc off
        self.learned_layers = 0

    def speed_update(self, layer, segments, heights, caps):
        if not self.learned_layers:
            return super().speed_update(layer, segments, heights, caps)
        learned = self.learned(segments)
        inp = update_input(segments, heights + learned, layer, caps, self.carry - interior_mean(segments, learned),
                           self.tracking)
        return self._solved(inp, heights)

    def learn(self, segments: SegmentedLayer, error: np.ndarray) -> None:
        ok = np.isfinite(error)
        if ok.sum() < 2:
            return
        c, L = segments.centres, float(segments.breaks[-1])
        half = int(math.ceil(L / 2 / LEARN_GRID)) + 1
        u = np.arange(half) * LEARN_GRID
        middle = ok & (c >= LEARN_ZONE) & (c <= L - LEARN_ZONE)
        bias = float(np.mean(error[middle])) if middle.any() else float(np.mean(error[ok]))
        start = np.where(u < LEARN_ZONE, np.interp(u, c[ok], error[ok]), bias)
        end = np.where(u < LEARN_ZONE, np.interp(L - u, c[ok], error[ok]), bias)
        gamma = self.settings.learning_rate if self.learned_layers else 1.0
        start, end = _blend(self.learned_start, start, gamma), _blend(self.learned_end, end, gamma)
        bias = start[-1]  # beyond LEARN_ZONE: the interior mean (the model's bias persists: not forgotten)
        beta = self.settings.forgetting
        keep = bias if self.learns_bias else 0.0  # on the online estimate the bias is the estimate's to carry
        self.learned_start = keep + beta * (start - bias)
        self.learned_end = keep + beta * (end - bias)
        self.learned_layers += 1

    def learned(self, segments: SegmentedLayer) -> np.ndarray:
        """(n,) m: the learned repeatable error at the segments (start half from arc on, end half from arc off)."""
        c, L = segments.centres, float(segments.breaks[-1])
        u = np.arange(len(self.learned_start)) * LEARN_GRID
        from_start = np.interp(c, u, self.learned_start)
        from_end = np.interp(L - c, u, self.learned_end)
        return np.where(c < L / 2, from_start, from_end)

    def state(self) -> dict:
        return dict(super().state(), learned_layers=self.learned_layers, learned_start_m=self.learned_start.tolist(),
                    learned_end_m=self.learned_end.tolist(), learned_grid_m=LEARN_GRID)

    def restore(self, state: dict) -> None:
        super().restore(state)
        self.learned_layers = int(state["learned_layers"])
        self.learned_start = np.array(state["learned_start_m"], dtype=float)
        self.learned_end = np.array(state["learned_end_m"], dtype=float)


class AdaptiveLearning(EdgeLearning):
    """Edge learning on the online model estimate, tracking the planned top: the estimate carries the model's
    bias (shared by the passes of a material and feed), the learned error only the repeatable edges of each
    pass (their departure from the interior: learning the bias too would count it twice, the estimate's and
    the learned one, and the learned one stays while the estimate converges); near arc on / off the torch may
    slow to v_d / 2.5 (within the model's range) to fill the craters it anticipates."""

    name, adapting, edge_slowdown, learns_bias = "adaptive_learning", True, 2.5, False


class Replay(Strategy):
    """The speed profiles a recorded closed-loop run welded, open loop, without scanning."""

    name, scans = "replay", False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _require_recording(self.replay_from)

    def command(self, layer, length, top_points):
        recorded = recorded_command(self.replay_from, layer.index)
        if abs(recorded.length - length) > 1e-6 * length:
            raise InvalidInput(f"replay: layer {layer.index}: the recorded profile is {recorded.length / MM:.4f} mm "
                               f"long, the weld path {length / MM:.4f} mm (a run of another plan?)")
        return Command(recorded, None, "replay", SegmentedLayer.from_breaks(recorded.breaks))


def _require_recording(folder: Optional[Path]) -> None:
    if folder is None:
        raise InvalidInput("strategy 'replay' needs the folder of a recorded closed-loop run (replay_from)")
    recorded_run(folder)


def _blend(old: np.ndarray, new: np.ndarray, gamma: float) -> np.ndarray:
    """old + gamma (new - old), over the longer of the two (a missing end of old counts as new)."""
    if len(old) < len(new):
        old = np.concatenate([old, new[len(old):]])
    out = old.copy()
    out[: len(new)] += gamma * (new - old[: len(new)])
    return out


LAWS = {law.name: law for law in (OpenLoop, Inversion, QP, EdgeLearning, Adaptive, AdaptiveLearning, Replay)}
STEPWISE = tuple(LAWS)
SCANNING = tuple(name for name, law in LAWS.items() if law.scans)
CLOSED_LOOP = tuple(name for name, law in LAWS.items() if law.closed)  # need the last layer's scan


def make_strategy(name: str, model: DepositionModel, nominal: float, caps: SpeedCaps,
                  settings: LoopSettings = LoopSettings(), replay_from: Optional[Path] = None, *,
                  estimate: Optional[ModelEstimate] = None, stepover: float = 1.0, share: float = 1.0) -> Strategy:
    """The step-wise law `name` (STEPWISE) for one pass / region (`estimate`, `stepover`, `share`: Strategy)."""
    if name not in LAWS:
        raise InvalidInput(f"strategy {name!r}: unknown; known: {', '.join(STEPWISE)}")
    return LAWS[name](model, nominal, caps, settings, replay_from, estimate=estimate, stepover=stepover, share=share)


# ----------------------------------------------------------------------------------------------------------
# continuous laws: a command every tick of the helix


class TickLaw:
    """A continuous-mode control law; this base is the open loop (the nominal speed; the look-ahead is
    scanned and stored, not used). `model`, `nominal` m/s, `caps`: the plan's; `layer_height` m: the
    helix's rise per turn; `turn` m: the turn length; `tick` m: path between commands."""

    name = "open_loop"
    scans = True
    closed = False
    adapting = False  # uses the online model estimate whatever the settings say

    def __init__(self, model: DepositionModel, nominal: float, caps: SpeedCaps, layer_height: float, turn: float,
                 tick: float, settings: LoopSettings = LoopSettings(), replay_from: Optional[Path] = None):
        if settings.tracking not in TRACKING:
            raise InvalidInput(f"strategy {self.name!r}: tracking {settings.tracking!r}: one of {', '.join(TRACKING)}")
        self.prior, self.nominal, self.caps, self.settings = model, nominal, caps, settings
        self.layer_height, self.turn, self.tick = layer_height, turn, tick
        self.rise = layer_height / turn
        self.replay_from = None if replay_from is None else Path(replay_from)
        adapt = self.adapting or (settings.adapt and self.closed)
        self.estimate = ModelEstimate(model, settings.adaptation) if adapt else None

    @property
    def model(self) -> DepositionModel:
        """The deposition model the law inverts: the online estimate when it adapts, else the prior."""
        return self.estimate.model if self.estimate is not None else self.prior

    @property
    def tracking(self) -> str:
        """The target: the settings' ("relative" or "absolute"); the adaptive laws always track the plan."""
        return "absolute" if self.adapting else self.settings.tracking

    def command(self, s: float) -> tuple[float, float, int]:
        """(speed m/s, desired deposition m (NaN: none), flags) for the torch at path position `s` (m)."""
        return self.nominal, math.nan, 0

    def observe(self, key: np.ndarray, heights: np.ndarray) -> None:
        """Measured look-ahead samples: heights (m, with the helix's rise) at path positions `key` (m)."""

    def learn(self, tick: int, travelled) -> None:
        """After tick `tick`; `travelled`: the helix plant's record of the speeds the torch travelled."""

    def caps_now(self) -> tuple[float, float]:
        """(v_min, v_max) m/s: the caps of the last command (the plan's)."""
        return float(self.caps.v_min), float(self.caps.v_max)

    def state(self) -> dict:
        return {}

    def restore(self, state: dict, history: list) -> None:
        """From a checkpoint's state; `history`: the (key, heights) samples observed up to it."""

    def summary(self) -> dict:
        return {"controller": self.name}

    def notes(self) -> list[str]:
        return []


class LookAhead(TickLaw):
    """The ContinuousSpeedController: a per-position inversion of the look-ahead heights (tracking the measured
    reference, or the helix's planned top). When it adapts, every LEARN_TICKS ticks the deposition measured
    since (the surface one turn after minus the one under the torch there, at the speed travelled) is booked
    into the online model estimate (`ModelEstimate`, the step-wise laws' own; a turn counts as a layer), and
    the controller inverts the estimate within caps moved with its feed-forward speed."""

    name, closed = "inversion", True
    LEARN_TICKS = 50

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        settings = ContinuousSettings(window=self.tick, absolute=self.tracking == "absolute")
        self.controller = ContinuousSpeedController(self.model, self.caps, self.layer_height, self.turn,
                                                    settings=settings, start_speed=self.nominal)
        self.observed: list[tuple[np.ndarray, np.ndarray]] = []
        self.booked = -math.inf  # m: the look-ahead position up to which the deposition went into the estimate

    def command(self, s):
        c = self.controller.command(s)
        return c.speed, c.desired, c.flags

    def caps_now(self):
        return self.controller.v_min, self.controller.v_max

    def observe(self, key, heights):
        self.controller.buffer.insert(key, heights)
        if len(key):
            self.observed.append((key, heights))

    def learn(self, tick, travelled):
        if self.estimate is None or not self.observed or tick % self.LEARN_TICKS:
            return
        x, v, dh = helix_deposition(self.observed, travelled, self.rise)
        new = x + travelled.turn > self.booked
        if new.sum() < 50:
            return
        span = float(x[new].max() - max(x[new].min(), self.booked - travelled.turn))
        if self.estimate.update(v[new], dh[new], x[new], travelled.length, min(1.0, max(span, 1e-3) / travelled.turn)):
            self.booked = float(x[new].max() + travelled.turn)
            self._follow_estimate()

    def _follow_estimate(self) -> None:
        """The controller on the current estimate, its caps around the estimate's feed-forward speed."""
        model = self.model
        limits = tuple(v * MM for v in model.speed_range_mm_s)
        caps = self.caps.around(feedforward(model, [self.layer_height]), self.nominal, limits)
        self.controller.set_model(model, SpeedCaps(float(caps.v_min[0]), float(caps.v_max[0]), caps.acceleration))

    def state(self):
        out = {"controller": self.controller.state()}
        if self.estimate is not None:
            out.update(model_estimate=self.estimate.state(), booked_m=None if not math.isfinite(self.booked) else self.booked)
        return out

    def restore(self, state, history):
        if self.estimate is not None:
            self.estimate.restore(state.get("model_estimate"))
            self.booked = -math.inf if state.get("booked_m") is None else float(state["booked_m"])
            if self.estimate.updates:
                self._follow_estimate()
        self.controller.restore(state["controller"])
        self.observed = [(k, h) for k, h in history if len(k)]

    def summary(self):
        out = {"controller": "ContinuousSpeedController", "tracking": self.tracking}
        if self.estimate is not None:
            out["model_estimate"] = self.estimate.summary()
        return out


class LookAheadQP(LookAhead):
    name = "qp"

    def notes(self):
        return ["continuous mode: 'qp' runs the continuous look-ahead controller (same as 'inversion')"]


class LookAheadAdaptive(LookAhead):
    """The look-ahead controller tracking the helix's planned top on the online model estimate."""

    name, adapting = "adaptive", True


class LookAheadAdaptiveLearning(LookAheadAdaptive):
    name = "adaptive_learning"

    def notes(self):
        return ["continuous mode: the helix has no arc on / off inside the build to learn; 'adaptive_learning' "
                "runs 'adaptive' (the look-ahead controller on the online estimate, tracking the planned top)"]


class LookAheadLearning(LookAhead):
    """The controller plus the learned model bias: the measured deposition one turn back minus the model's
    prediction, blended in every LEARN_TICKS ticks and taken off the controller's target."""

    name = "edge_learning"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.learned_bias = 0.0

    def command(self, s):
        self.controller.layer_height = self.layer_height - self.learned_bias
        return super().command(s)

    def learn(self, tick, travelled):
        super().learn(tick, travelled)
        if self.observed and tick % self.LEARN_TICKS == 0:
            self.learned_bias = _bias(self.observed, travelled, self.model, self.rise, self.learned_bias,
                                      self.settings.learning_rate)

    def state(self):
        return dict(super().state(), learned_bias_m=self.learned_bias)

    def restore(self, state, history):
        super().restore(state, history)
        self.learned_bias = state["learned_bias_m"]

    def summary(self):
        return dict(super().summary(), learned_bias_mm=round(self.learned_bias / MM, 4))


class TickReplay(TickLaw):
    """The ticks of a recorded continuous run, open loop, without scanning."""

    name, scans = "replay", False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _require_recording(self.replay_from)

        store = RunStore(self.replay_from)
        turns = store.complete_turns()
        if not turns or turns != list(range(len(turns))) or not store.turn_state(turns[-1])["final"]:
            raise InvalidInput(f"replay: {store.turns_dir} does not hold a complete continuous run (turns {turns})")
        s, v = [], []
        for k in turns:
            cmd = store.turn_state(k)["commands"]
            s.extend(cmd["s_m"])
            v.extend(cmd["speed_m_s"])
        self.recorded = (np.array(s), np.array(v))

    def command(self, s):
        return float(np.interp(s, *self.recorded)), math.nan, 0

    def summary(self):
        return {"controller": "replay"}


def helix_deposition(observed, travelled, rise) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the helix laid, from the look-ahead samples `observed` ((key, heights) chunks, m): at each sample
    position x measured on both turns (x and x - turn), the deposition of the cell the torch laid at x - turn
    (the surface one turn after minus the one under it, e(x) - e(x - turn) + the rise of a turn) and the
    speed travelled there (`travelled.speed` per cell of `travelled.grid` m, a turn `travelled.turn` m):
    (positions x - turn, speeds m/s, depositions m), over the samples after the first turn measured."""
    empty = (np.zeros(0), np.zeros(0), np.zeros(0))
    keys = np.concatenate([k for k, _ in observed])
    heights = np.concatenate([h for _, h in observed])
    if len(keys) < 100:
        return empty
    order = np.argsort(keys, kind="stable")
    keys, heights = keys[order], heights[order]
    turn = travelled.turn
    later = keys[keys >= keys[0] + turn]
    if not len(later):
        return empty
    after = np.interp(later, keys, heights) - rise * later
    before = np.interp(later - turn, keys, heights) - rise * (later - turn)
    cells = np.clip(np.rint((later - turn) / travelled.grid).astype(np.int64), 0, travelled.n - 1)
    v = travelled.speed[cells]
    ok = np.isfinite(v)
    return later[ok] - turn, v[ok], (after - before)[ok] + turn * rise


def _bias(observed, travelled, model, rise, current: float, gamma: float) -> float:
    """The model's bias (m): measured deposition (`helix_deposition`) minus the model at the speed travelled,
    over the last turn of cells measured on both, blended into `current`."""
    x, v, dh = helix_deposition(observed, travelled, rise)
    if len(x) < 50:
        return current
    last = x >= x[-1] - travelled.turn
    if last.sum() < 50:
        return current
    error = float(np.mean(dh[last] - deposited(model, v[last])))
    return current + gamma * (error - current)


TICK_LAWS = {law.name: law for law in (TickLaw, LookAhead, LookAheadQP, LookAheadLearning, LookAheadAdaptive,
                                          LookAheadAdaptiveLearning, TickReplay)}
CONTINUOUS = tuple(TICK_LAWS)


def tick_law(name: str) -> type:
    """The class of the continuous law `name`, or InvalidInput naming the known ones."""
    if name not in TICK_LAWS:
        step_only = f" ({name!r} is step-wise only)" if name in LAWS else ""
        raise InvalidInput(f"continuous mode: unknown strategy {name!r}{step_only}; known: {', '.join(CONTINUOUS)}")
    return TICK_LAWS[name]


def make_tick_law(name: str, model: DepositionModel, nominal: float, caps: SpeedCaps, layer_height: float,
                  turn: float, tick: float, settings: LoopSettings = LoopSettings(),
                  replay_from: Optional[Path] = None) -> TickLaw:
    """The continuous law `name` (CONTINUOUS)."""
    return tick_law(name)(model, nominal, caps, layer_height, turn, tick, settings, replay_from)
