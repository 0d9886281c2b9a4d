"""The settings of a closed-loop run (simulated or on a cell)."""

from __future__ import annotations

from dataclasses import dataclass

from ..speed import SpeedSettings
from .adaptation import AdaptationSettings


@dataclass(frozen=True)
class LoopSettings:
    """acceleration m/s^2: the torch acceleration cap of the speed update; learning_rate: edge_learning's
    gain per layer (0..1]; forgetting: its forgetting factor per layer (0..1], step-wise (what does not
    repeat decays; 1: none); scan_attempts: scans of a layer before it is given up (the next layer then keeps
    nominal speeds); save_scans: store every scan (.npz, ~5 MB a layer); sample_period s: of the stored
    trajectory CSVs; speed: SpeedSettings of the update; bin_width m: the height profile's bins; tracking:
    the closed-loop laws' target, "relative" (the paper's) or "absolute" (the planned top; strategies.py);
    adapt: inversion, qp and edge_learning use the online model estimate (adaptation.py; the 'adaptive'
    strategy always does); adaptation: its settings."""

    acceleration: float = 0.05
    learning_rate: float = 0.4
    forgetting: float = 0.8
    scan_attempts: int = 2
    save_scans: bool = True
    sample_period: float = 0.02
    speed: SpeedSettings = SpeedSettings()
    bin_width: float = 0.5e-3
    tracking: str = "relative"
    adapt: bool = False
    adaptation: AdaptationSettings = AdaptationSettings()

    def as_json(self) -> dict:
        d = {k: getattr(self, k) for k in ("acceleration", "learning_rate", "forgetting", "scan_attempts", "bin_width",
                                           "tracking", "adapt")}
        d["speed"] = dict(self.speed.__dict__)
        d["adaptation"] = self.adaptation.as_json()
        return d
