"""Continuous mode: one arc along a helix, the scanner riding ahead of the torch, the speed updated as the torch
goes (at the scan rate, ~100 Hz).

`LookAheadBuffer` holds the measured heights keyed by the path position the torch will weld them at (the
scanner measures the surface the torch reaches later). `ContinuousSpeedController.command(s)` gives the speed
for torch position s (m):

    h      = mean of (h(x) - rise (x - s)) over the samples x in [s - w/2, s + w/2]   (the low-pass filter)
    ref    = mean of (h(x) - rise x) over the look-ahead samples x in [x0, x1] within [s, s + reference_length]
    target = ref + rise s + layer_height + carry,   rise = layer_height / turn_length (the helix climbs)
    D      = target - h;   v = f^-1(D) clipped to the speed caps and to the speeds reachable from the last
             command over the path travelled since, |v^2 - v_prev^2| <= 2 a_max ds (exact)
    residual = D - f(v);   carry = residual along [x0 - turn, x1 - turn], averaged over its length

The carry window is where the torch deposited the surface that `ref` averages, so what the caps kept back there
(and the re-referencing to the measured mean would lose) is put back exactly once, as in step-wise mode; the
base the first turn welds on has no residual.

With `ContinuousSettings(absolute=True)` the target is the helix's planned top (the heights are measured from
it: e = 0 there): offset = ref + layer_height is how far the surface the reference averages lies from its plan,
and target = ref + rise s + layer_height - offset, i.e. D = -e(s), the planned top, with no carry: what the
caps keep back shows in the next turn's look-ahead and is asked for again, so the part keeps to its plan under
a biased model (as step-wise "absolute" tracking). The correction -offset is clipped to half of the deposition
the caps leave above and below the layer height, so that far from the plan (the helix's first turn starts on
a flat base under a rising target) the per-position correction keeps the other half: the part closes the gap
over a few turns and stays flat meanwhile.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import InvalidInput
from ..process import DepositionModel
from ..units import MM
from .targets import cap_bounds
from .values import SegmentFlag, SpeedCaps

CLOSING = 0.5  # absolute tracking: the share of the caps' room a turn that may close a gap to the plan


class LookAheadBuffer:
    """Measured heights (m) keyed by path position (m), sorted, filled as scan profiles arrive.

    Samples may arrive out of order and more than once: a sample within `tolerance` (m) of a stored position
    replaces it (the newest scan wins); NaN heights (dropouts) are skipped. `discard_before(s)` drops what the
    torch has passed.
    """

    def __init__(self, tolerance: float = 1e-6):
        if not (math.isfinite(tolerance) and tolerance >= 0):
            raise InvalidInput(f"look-ahead buffer: tolerance = {tolerance} m must be finite and >= 0")
        self.tolerance = float(tolerance)
        self._s = np.zeros(0)
        self._h = np.zeros(0)

    def __len__(self) -> int:
        return len(self._s)

    @property
    def positions(self) -> np.ndarray:
        view = self._s.view()
        view.flags.writeable = False
        return view

    @property
    def heights(self) -> np.ndarray:
        view = self._h.view()
        view.flags.writeable = False
        return view

    def insert(self, positions, heights) -> None:
        """Add samples: positions (k,) m, heights (k,) m (scalars allowed)."""
        s = np.atleast_1d(np.asarray(positions, dtype=float))
        h = np.atleast_1d(np.asarray(heights, dtype=float))
        if s.ndim != 1 or s.shape != h.shape:
            raise InvalidInput(f"look-ahead buffer: positions {s.shape} and heights {h.shape} must be matching 1-d arrays")
        if not np.all(np.isfinite(s)):
            raise InvalidInput(f"look-ahead buffer: non-finite path position at index {int(np.argmax(~np.isfinite(s)))}")
        if np.isinf(h).any():
            raise InvalidInput(f"look-ahead buffer: infinite height at index {int(np.argmax(np.isinf(h)))} (NaN for no data)")
        keep = ~np.isnan(h)
        s, h = s[keep], h[keep]
        if not len(s):
            return
        if len(self._s) and s.min() <= self._s[-1] + self.tolerance:  # not simply after what is stored: merge
            s, h = np.concatenate([self._s, s]), np.concatenate([self._h, h])
            prefix = 0
        else:
            prefix = len(self._s)
        order = np.argsort(s, kind="stable")  # equal positions stay in arrival order
        s, h = s[order], h[order]
        last = np.r_[np.diff(s) > self.tolerance, True]  # keep the newest of each group of near-equal positions
        s, h = s[last], h[last]
        if prefix:
            s, h = np.concatenate([self._s, s]), np.concatenate([self._h, h])
        self._s, self._h = s, h

    def discard_before(self, position: float) -> None:
        """Drop the samples at path positions < position (m)."""
        i = int(np.searchsorted(self._s, position, side="left"))
        if i:
            self._s, self._h = self._s[i:], self._h[i:]

    def window(self, start: float, end: float) -> tuple[np.ndarray, np.ndarray]:
        """(positions, heights) of the samples in [start, end] m (views)."""
        i0 = int(np.searchsorted(self._s, start, side="left"))
        i1 = int(np.searchsorted(self._s, end, side="right"))
        return self._s[i0:i1], self._h[i0:i1]

    def mean(self, start: float, end: float) -> tuple[float, int]:
        """Mean height (m) of the samples in [start, end] m and how many there are (NaN, 0 if none)."""
        _, h = self.window(start, end)
        return (float(h.mean()) if len(h) else math.nan), len(h)

    def state(self) -> dict:
        """The stored samples as plain data (floats exact through JSON), for `restore`."""
        return {"s_m": self._s.tolist(), "h_m": self._h.tolist()}

    def restore(self, state: dict) -> None:
        """Replace the samples with those of a `state()`."""
        s, h = np.array(state["s_m"], dtype=float), np.array(state["h_m"], dtype=float)
        if s.shape != h.shape or s.ndim != 1 or np.any(np.diff(s) <= 0):
            raise InvalidInput("look-ahead buffer: a restored state needs matching, increasing positions")
        self._s, self._h = s, h


@dataclass(frozen=True)
class ContinuousSettings:
    """window m: heights averaged around the torch (the published implementation updates every 0.8 mm);
    fill_factor: with no sample in the window, look this many windows wide before keeping the nominal
    deposition; reference_length m: look-ahead averaged for the reference height (None: half a turn, where the
    scanner rides); absolute: track the helix's planned top instead of the measured reference (module
    docstring)."""

    window: float = 0.8e-3
    fill_factor: float = 4.0
    reference_length: Optional[float] = None
    absolute: bool = False

    def __post_init__(self):
        if not (math.isfinite(self.window) and self.window > 0) or not (math.isfinite(self.fill_factor) and self.fill_factor >= 1):
            raise InvalidInput(f"continuous settings: window {self.window} m must be > 0 and fill_factor {self.fill_factor} >= 1")
        if self.reference_length is not None and not (math.isfinite(self.reference_length) and self.reference_length > 0):
            raise InvalidInput(f"continuous settings: reference_length = {self.reference_length} m must be > 0")


@dataclass(frozen=True)
class SpeedCommand:
    """One tick: position m, speed m/s, desired / predicted deposition m, residual m, carry m (in the target),
    flags (SegmentFlag bits)."""

    position: float
    speed: float
    desired: float
    predicted: float
    residual: float
    carry: float
    flags: int


class ContinuousSpeedController:
    """Speed command at the torch's path position from the look-ahead heights (see the module docstring).

    model: the deposition model; caps: scalar SpeedCaps; layer_height m: dh_d per turn; turn_length m: path
    length of one turn of the helix; buffer: the LookAheadBuffer the scans fill (a new one if None);
    start_speed m/s: the speed at the first command (default: the nominal f^-1(layer_height), clipped).
    """

    def __init__(self, model: DepositionModel, caps: SpeedCaps, layer_height: float, turn_length: float,
                 buffer: Optional[LookAheadBuffer] = None, settings: ContinuousSettings = ContinuousSettings(),
                 start_speed: Optional[float] = None):
        self.model = model
        self.set_caps(caps)
        for name, value in (("layer_height", layer_height), ("turn_length", turn_length)):
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"continuous speed controller: {name} = {value} m must be finite and > 0")
        self.settings = settings
        self.layer_height, self.turn_length = float(layer_height), float(turn_length)
        self.rise = self.layer_height / self.turn_length
        self.reference_length = settings.reference_length or 0.5 * self.turn_length
        self.buffer = buffer if buffer is not None else LookAheadBuffer()
        if start_speed is None:
            start_speed = min(max(model.speed_mm_s(self.layer_height / MM, extrapolate=True) * MM, self.v_min), self.v_max)
        if not self.v_min * (1 - 1e-9) <= start_speed <= self.v_max * (1 + 1e-9):
            raise InvalidInput(f"continuous speed controller: start_speed {start_speed / MM:.6g} mm/s is outside the caps "
                               f"{self.v_min / MM:.6g}..{self.v_max / MM:.6g} mm/s")
        self.speed = float(start_speed)  # m/s, the last command
        self.position: Optional[float] = None  # m, of the last command
        self.reference: Optional[float] = None  # m, the last reference (held when the look-ahead is empty)
        self._carry_window: Optional[tuple[float, float]] = None  # m, where the reference surface was deposited
        self._history_s: list[float] = []  # residual history: positions and the running integral of residual ds
        self._history_integral: list[float] = []
        self._history_start = 0

    def state(self) -> dict:
        """What the controller has accumulated (last command, reference, residual history, the buffer) as
        plain data, floats exact through JSON: a controller built alike and `restore`d continues identically."""
        return {"speed_m_s": self.speed, "position_m": self.position, "reference_m": self.reference,
                "layer_height_m": self.layer_height,
                "carry_window_m": None if self._carry_window is None else list(self._carry_window),
                "history_s_m": list(self._history_s), "history_integral_m2": list(self._history_integral),
                "history_start": self._history_start, "buffer": self.buffer.state()}

    def restore(self, state: dict) -> None:
        """Continue from a `state()` of a controller with the same model, caps and settings."""
        self.speed, self.position, self.reference = state["speed_m_s"], state["position_m"], state["reference_m"]
        self.layer_height = state["layer_height_m"]
        window = state["carry_window_m"]
        self._carry_window = None if window is None else (float(window[0]), float(window[1]))
        self._history_s, self._history_integral = list(state["history_s_m"]), list(state["history_integral_m2"])
        self._history_start = int(state["history_start"])
        self.buffer.restore(state["buffer"])

    def set_model(self, model: DepositionModel, caps: SpeedCaps) -> None:
        """Invert `model` within `caps` from the next command on (an online estimate of the model)."""
        self.model = model
        self.set_caps(caps)

    def set_caps(self, caps: SpeedCaps) -> None:
        """Change the caps from the next command on (e.g. tighter ones for the first turns). If the last speed
        lies outside the new caps, the commands move toward them as fast as the acceleration cap allows."""
        if np.ndim(caps.v_min) or np.ndim(caps.v_max):
            raise InvalidInput("continuous speed controller: caps must be scalars (there are no segments)")
        lo, hi = cap_bounds(caps, self.model, 1)
        self.caps, self.v_min, self.v_max = caps, float(lo[0]), float(hi[0])
        self._dh_range_mm = (self.model.height_mm(self.v_max / MM), self.model.height_mm(self.v_min / MM))

    def carry_over(self, start: float, end: float) -> float:
        """Residual (m) the torch left along the path [start, end] m, averaged over its length; stretches the
        controller has no history of (before its first command) count as zero."""
        if end <= start or len(self._history_s) - self._history_start < 2:
            return 0.0
        return (self._integral_at(end) - self._integral_at(start)) / (end - start)

    def _integral_at(self, x: float) -> float:
        """Integral of residual ds from the start of the history to x (constant outside the history)."""
        s, integral, first = self._history_s, self._history_integral, self._history_start
        if x <= s[first]:
            return integral[first]
        if x >= s[-1]:
            return integral[-1]
        i = bisect_right(s, x, first)
        t = (x - s[i - 1]) / (s[i] - s[i - 1])
        return integral[i - 1] + t * (integral[i] - integral[i - 1])

    def command(self, position: float) -> SpeedCommand:
        """The speed (m/s) for the torch at path position `position` (m); positions must not decrease."""
        s = float(position)
        if not math.isfinite(s):
            raise InvalidInput(f"continuous speed controller: torch position {position} m is not finite")
        ds = 0.0 if self.position is None else s - self.position
        if ds < -1e-9:
            raise InvalidInput(f"continuous speed controller: torch position went back from {self.position} m to {s} m")
        ds = max(ds, 0.0)
        flags = 0
        half = 0.5 * self.settings.window
        self.buffer.discard_before(s - half)
        h, count = self._local_height(s, half)
        if not count:
            h, count = self._local_height(s, half * self.settings.fill_factor)
            flags |= SegmentFlag.FILLED
        x, heights = self.buffer.window(s, s + self.reference_length)
        if len(x):  # the reference and the path the torch deposited it along, one turn back
            self.reference = float(np.mean(heights - self.rise * x))
            self._carry_window = (x[0] - self.turn_length, max(x[-1], x[0] + self.settings.window) - self.turn_length)
        carry = self.carry_over(*self._carry_window) if self._carry_window and not self.settings.absolute else 0.0
        if count and self.reference is not None and self.settings.absolute:
            # the planned top: the measured reference's offset from the plan taken off, at most half of what
            # the caps leave around the layer height a turn, so the part stays flat while it closes a gap
            planned = self.rise * self.turn_length
            lo, hi = (v * MM - self.layer_height for v in self._dh_range_mm)
            correction = min(max(-(self.reference + planned), CLOSING * lo), CLOSING * hi)
            desired = self.reference + self.rise * s + self.layer_height + correction - h
        elif count and self.reference is not None:
            desired = self.reference + self.rise * s + self.layer_height + carry - h
        else:
            desired = self.layer_height + carry
            flags = (flags & ~SegmentFlag.FILLED) | SegmentFlag.NOMINAL
        wanted = self.model.speed_mm_s(min(max(desired / MM, self._dh_range_mm[0]), self._dh_range_mm[1])) * MM
        speed = min(max(wanted, self.v_min), self.v_max)
        if desired / MM > self._dh_range_mm[1] * (1 + 1e-9):
            flags |= SegmentFlag.AT_MIN
        elif desired / MM < self._dh_range_mm[0] * (1 - 1e-9):
            flags |= SegmentFlag.AT_MAX
        if math.isfinite(self.caps.acceleration):
            reach = 2.0 * self.caps.acceleration * ds
            v2 = self.speed * self.speed
            lo, hi = math.sqrt(max(v2 - reach, 0.0)), math.sqrt(v2 + reach)  # reachable from the last speed
            if not lo <= speed <= hi:  # (speed is within the caps; if the caps are out of reach, get closest)
                speed = min(max(speed, lo), hi)
                flags |= SegmentFlag.ACCELERATION
        predicted = self.model.height_mm(speed / MM) * MM
        residual = desired - predicted
        self._record(s, ds, residual)
        self.speed, self.position = speed, s
        return SpeedCommand(s, speed, desired, predicted, residual, carry, int(flags))

    def _local_height(self, s: float, half: float) -> tuple[float, int]:
        """Mean height at s (m) of the samples within +-half, the helix's rise taken out, and their count."""
        x, h = self.buffer.window(s - half, s + half)
        return (float(np.mean(h - self.rise * (x - s))) if len(x) else math.nan), len(x)

    def _record(self, s: float, ds: float, residual: float) -> None:
        hs, integral = self._history_s, self._history_integral
        if hs and s <= hs[-1]:
            return  # no path travelled: nothing deposited
        integral.append((integral[-1] if integral else 0.0) + residual * ds)
        hs.append(s)
        while self._history_start + 1 < len(hs) and hs[self._history_start + 1] < s - 1.5 * self.turn_length:
            self._history_start += 1
        if self._history_start > 4096:  # compact now and then
            del hs[: self._history_start], integral[: self._history_start]
            self._history_start = 0
