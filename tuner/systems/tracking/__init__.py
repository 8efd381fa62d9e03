"""Seed 003: a digital tracking system with pure delay and combined (feed-forward) control:
the gain K (and, with the optimised feed-forward, the filter's c1, c2), tuned for the
tracking error of a step, ramp or parabola under the oscillation index (or the overshoot
allowance of eq. 17), a gain margin and an overshoot limit, beside the article's K of eq. 15.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

from tuner.family import Evaluator, Family, Panel
from tuner.systems.tracking import plots, tuning
from tuner.systems.tracking.models import (
    MAX_SAMPLES,
    DigitalTrackingSystem,
    TrackingAnalyzeFields,
    TrackingAnalyzeResult,
    TrackingConstraints,
    TrackingObjective,
    gain_scales,
)
from tuner.systems.tracking.verification import tracking_loop
from tuner.vocabulary import AnalyzeResult, TuneResult

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, StabilityRegionRequest, TuneRequest

__all__ = ["FAMILY", "Tracking"]


class Tracking(Family):
    type = "digital_tracking"
    system = DigitalTrackingSystem
    objectives = (TrackingObjective,)
    objective_names = '"tracking_error"'
    natural_sizes = "digital tracking: K 1/T, c1 and c2 1"
    constraints = TrackingConstraints
    analyze_fields = TrackingAnalyzeFields
    analysis_fields = TrackingAnalyzeResult

    def gains(self, system: Any) -> tuple[str, ...]:
        return ("K", "c1", "c2") if system.feedforward == "optimised" else ("K",)

    def gain_scales(self, system: Any) -> dict[str, float]:
        return gain_scales(system)

    def time_unit(self, system: Any) -> float:
        return float(system.T)

    def check_tune(self, request: TuneRequest) -> None:
        s = cast(DigitalTrackingSystem, request.system)
        _check_constraints(cast(TrackingConstraints, request.constraints))
        _check_horizon(s, cast(TrackingObjective, request.objective).horizon)
        if "K" in request.bounds and request.bounds["K"][0] < 0:
            raise ValueError("bounds: K must be >= 0")

    def check_analyze(self, request: AnalyzeRequest) -> None:
        s = cast(DigitalTrackingSystem, request.system)
        _check_constraints(cast(TrackingConstraints, request.constraints))
        if isinstance(request.objective, TrackingObjective):
            _check_horizon(s, request.objective.horizon)
        _check_horizon(s, cast(TrackingAnalyzeFields, request).horizon)

    def check_region(self, request: StabilityRegionRequest) -> None:
        raise ValueError(
            "system: the stable gains of the digital tracking system are 0 < K < K_cr; "
            "POST /v1/analyze reports K_cr"
        )

    def tune(self, request: TuneRequest) -> TuneResult:
        return tuning.tune(request)

    def evaluator(self, request: TuneRequest, near: dict[str, float]) -> Evaluator:
        return tuning.evaluator(request, near)

    def analyze(self, request: AnalyzeRequest) -> AnalyzeResult:
        return tuning.analyze(request)

    def panels(self, result: TuneResult | AnalyzeResult) -> list[Panel]:
        return plots.panels(result)

    def closed_loop(self, system: Any, gains: dict[str, float], pade_order: int | None) -> Any:
        """Φ^k(z) from the reference to the output, discrete with dt = T: the continuous part
        sampled by ZOH, the delay exactly z^-l, the feed-forward filter (1 + φ(z))."""
        tracking = cast(DigitalTrackingSystem, system)
        plant = tuning.plant_of(tracking)
        return tracking_loop(plant, gains["K"], tuning.feedforward_filter(tracking, plant, gains))

    def example(self) -> dict[str, Any]:
        return {
            "system": {
                "type": "digital_tracking",
                "T1": 0.1,
                "T2": 0.02,
                "T": 0.02,
                "l": 30,
                "feedforward": "velocity",
            },
            "objective": {
                "name": "tracking_error",
                "reference": {"type": "ramp", "rate": 30.0},
                "measure": "max",
            },
            "constraints": {"sigma_d": 0.2},
            "options": {"series": True},
        }


def _check_constraints(c: TrackingConstraints) -> None:
    """The discrete loop has no stability degree; M_d or σ_d, not both."""
    if c.eta:
        raise ValueError("constraints.eta: the discrete loop takes gain_margin_min instead")
    if c.sigma_d is not None and c.M_d is not None:
        raise ValueError("constraints: give M_d or sigma_d, not both")


def _check_horizon(system: DigitalTrackingSystem, horizon: float | None) -> None:
    if horizon is not None and horizon / system.T > MAX_SAMPLES:
        raise ValueError(
            f"horizon: {horizon:g} s is {horizon / system.T:.0f} periods; at most "
            f"{MAX_SAMPLES} are simulated"
        )


FAMILY = Tracking()
