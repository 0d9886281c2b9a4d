"""Closing the loop on the simulated process (scan-n-print): step-wise and continuous runs with control laws
as objects, stored per layer as they go and resumable; online model adaptation; model identification in the
loop; the runtime update step for a real cell."""

from .adaptation import AdaptationSettings, ModelEstimate
from .heights import segment_heights, segments_of
from .metrics import LayerMetrics, RunFigures, improvement
from .result import LoopResult, StopRun
from .run import DEFAULT_STRATEGIES, STRATEGIES, simulate
from .settings import LoopSettings
from .strategies import CONTINUOUS, Strategy, TickLaw, make_strategy, make_tick_law

__all__ = [
    "CONTINUOUS",
    "DEFAULT_STRATEGIES",
    "STRATEGIES",
    "AdaptationSettings",
    "LayerMetrics",
    "LoopResult",
    "LoopSettings",
    "ModelEstimate",
    "RunFigures",
    "StopRun",
    "Strategy",
    "TickLaw",
    "improvement",
    "make_strategy",
    "make_tick_law",
    "segment_heights",
    "segments_of",
    "simulate",
]
