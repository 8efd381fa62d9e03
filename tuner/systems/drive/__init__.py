"""Seed 000: the program-controlled DC drive with PD feedback on the errors (gains k, k1),
tuned for the efficiency coefficient K_E at a program frequency or over a band, under a
stability degree and the oscillation index; its stability region is the article's Fig. 3."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import control as ct

from tuner.family import Evaluator, Family, Panel
from tuner.systems.drive import loop, plots, region, tuning
from tuner.systems.drive.models import (
    BandEfficiencyObjective,
    DriveRegionFields,
    DriveSystem,
    EfficiencyObjective,
    StabilityRegionResult,
)
from tuner.systems.drive.verification import drive_loop
from tuner.vocabulary import (
    AnalyzeResult,
    Result,
    TuneResult,
    check_eta,
    check_gains,
    check_spread,
)

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, StabilityRegionRequest, TuneRequest

__all__ = ["FAMILY", "Drive"]


class Drive(Family):
    type = "drive"
    system = DriveSystem
    objectives = (EfficiencyObjective, BandEfficiencyObjective)
    objective_names = '"efficiency" or "efficiency_band"'
    natural_sizes = "the drive: k (s/r)/τ, k1 s/r"
    bounds_doc = "drive defaults: k in [0, 1e4·(s/r)/τ], k1 in [-s/r, 1e4·(s/r)]"
    region_doc = (
        "The drive: the (k, k1) plane (the article's Fig. 3), and the region with stability "
        "degree eta."
    )
    region_fields = DriveRegionFields
    region_result = StabilityRegionResult

    def gains(self, system: Any) -> tuple[str, ...]:
        return loop.GAINS

    def gain_scales(self, system: Any) -> dict[str, float]:
        return loop.gain_scales(system)

    def time_unit(self, system: Any) -> float:
        return float(system.tau)

    def check_tune(self, request: TuneRequest) -> None:
        _check_frequencies(request.system, request.objective)

    def check_analyze(self, request: AnalyzeRequest) -> None:
        _check_frequencies(request.system, request.objective)

    def check_region(self, request: StabilityRegionRequest) -> None:
        fields = cast(DriveRegionFields, request)
        check_eta("eta", fields.eta, self.time_unit(request.system))
        scales = self.gain_scales(request.system)
        if fields.gains is not None:
            unknown = sorted(set(fields.gains) - {"k", "k1"})
            if unknown:
                raise ValueError(f"gains: unknown gain {unknown[0]!r}; the gains are k, k1")
            check_gains(scales, "gains", {n: (v,) for n, v in fields.gains.items()})
        for field, gain in (("k_range", "k"), ("k1_range", "k1")):
            window = getattr(fields, field)
            if window is not None:
                check_gains(scales, field, {gain: tuple(window)})

    def tune(self, request: TuneRequest) -> TuneResult:
        return tuning.tune(request)

    def evaluator(self, request: TuneRequest, near: dict[str, float]) -> Evaluator:
        return tuning.evaluator(request, near)

    def analyze(self, request: AnalyzeRequest) -> AnalyzeResult:
        return tuning.analyze(request)

    def region(self, request: StabilityRegionRequest) -> Result:
        return region.stability_region(request)

    def panels(self, result: TuneResult | AnalyzeResult) -> list[Panel]:
        return plots.panels(result)

    def controller(self, system: Any, gains: dict[str, float]) -> Any:
        """The PD regulator on the error ψ, k + k1·s (the loop feeds back e = -(k + k1·s)·ψ)."""
        return ct.tf([gains["k1"], gains["k"]], [1.0])

    def closed_loop(self, system: Any, gains: dict[str, float], pade_order: int | None) -> Any:
        """The verification's block diagram: from the program (q_P, q_P') to (q, q', ψ)."""
        return drive_loop(cast(DriveSystem, system), gains["k"], gains["k1"])

    def example(self) -> dict[str, Any]:
        return {
            "system": {"type": "drive", "tau": 0.05, "tau_m": 0.2, "r_over_s": 1.0},
            "objective": {"name": "efficiency", "omega": 10.0},
            "constraints": {"M_d": 1.3, "eta": 1.0},
            "options": {"series": True},
        }


def _check_frequencies(system: DriveSystem, objective: Any) -> None:
    """Program frequencies within MAX_SPREAD of 1/tau."""
    if isinstance(objective, EfficiencyObjective):
        ends: tuple[float, ...] = (objective.omega,)
    elif isinstance(objective, BandEfficiencyObjective):
        ends = (objective.omega_lo, objective.omega_hi)
    else:
        return
    for w in ends:
        check_spread("objective: omega*tau", w * system.tau, "the frequency and 1/tau")


FAMILY = Drive()
