"""tuner: optimisation-based controller tuning with independent verification."""

from tuner.models import (
    AnalyzeRequest,
    AnalyzeResult,
    StabilityRegionRequest,
    StabilityRegionResult,
    TuneRequest,
    TuneResult,
)
from tuner.tuning import analyze, stability_region, tune

__all__ = [
    "AnalyzeRequest",
    "AnalyzeResult",
    "StabilityRegionRequest",
    "StabilityRegionResult",
    "TuneRequest",
    "TuneResult",
    "__version__",
    "analyze",
    "stability_region",
    "tune",
]

__version__ = "0.1.0"
