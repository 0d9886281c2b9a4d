"""Closing the loop on the simulated process (scan-n-print): step-wise and continuous runs with named
strategies, stored per layer as they go and resumable; model identification in the loop; the runtime
update step for a real cell."""

from .metrics import LayerMetrics, RunFigures, improvement
from .run import DEFAULT_STRATEGIES, STRATEGIES, LoopResult, LoopSettings, StopRun, simulate
from .strategies import Strategy, segment_heights, segments_of

__all__ = [
    "DEFAULT_STRATEGIES",
    "STRATEGIES",
    "LayerMetrics",
    "LoopResult",
    "LoopSettings",
    "RunFigures",
    "StopRun",
    "Strategy",
    "improvement",
    "segment_heights",
    "segments_of",
    "simulate",
]
