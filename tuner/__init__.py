"""tuner: optimisation-based controller tuning with independent verification."""

import os

# The matrices here are small (at most ~1000 square): OpenBLAS's thread pool costs more than
# it gives (a tracking tune at l = 300 is ~20 % faster on one thread), and the service runs a
# process per core. Set before numpy loads; an explicit setting wins, and a numpy imported
# before tuner keeps its own.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


from tuner.heap import keep_freed_memory
from tuner.models import (
    AnalyzeRequest,
    AnalyzeResult,
    RegionResult,
    StabilityRegionRequest,
    TradeoffRequest,
    TradeoffResult,
    TuneRequest,
    TuneResult,
)
from tuner.tuning import analyze, stability_region, tradeoff, tune

__all__ = [
    "AnalyzeRequest",
    "AnalyzeResult",
    "RegionResult",
    "StabilityRegionRequest",
    "TradeoffRequest",
    "TradeoffResult",
    "TuneRequest",
    "TuneResult",
    "__version__",
    "analyze",
    "stability_region",
    "tradeoff",
    "tune",
]

__version__ = "0.1.0"

keep_freed_memory()
