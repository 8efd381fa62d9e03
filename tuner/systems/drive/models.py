"""The drive's request and result models: its system, its objectives, its fields of the
stability-region request and the region's result (the article's Fig. 3).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from tuner.systems.drive import plots
from tuner.vocabulary import (
    ANY_SIZE,
    MAX_SPREAD,
    RELATIVE,
    SPREAD,
    WINDOW,
    Aggregated,
    Gain,
    Magnitude,
    NonNegative,
    Request,
    Result,
    check_spread,
    check_time_unit,
    power_of_ten,
    tagged,
)


class DriveSystem(Request):
    """Seed 000: DC motor + gear/rack mechanism under program control with PD error feedback.

    Plant: tau*tau_m*q''' + tau_m*q'' + q' = (r/s)*u; regulator lag tau_p of eq. 22.
    The optional program amplitude (a, i12, R3) gives q_P0 = a*i12/R3 so that the error
    amplitudes are also reported in the program's units.
    """

    model_config = tagged("type")

    type: Literal["drive"] = "drive"
    tau: Magnitude = Field(
        description="motor electromagnetic time constant τ, s: any positive size, the drive's "
        f"time unit ({WINDOW})"
    )
    tau_m: Magnitude = Field(description=f"mechanical time constant τ_M = J/s, s: {SPREAD} of τ")
    r_over_s: Magnitude = Field(description=f"motor gain r/s: {ANY_SIZE}")
    tau_p: NonNegative = Field(
        0.0, description=f"regulator lag τ_p of eq. 22, s: 0, or {SPREAD} of τ"
    )
    a: Magnitude | None = Field(
        None, description=f"program amplitude of the rack, x_P = a·sin ωt: {ANY_SIZE}"
    )
    i12: Magnitude | None = Field(None, description=f"gear ratio i12: {ANY_SIZE}")
    R3: Magnitude | None = Field(None, description=f"pitch radius R3 of gear 3: {ANY_SIZE}")

    @model_validator(mode="after")
    def _consistent(self) -> DriveSystem:
        given = [v is not None for v in (self.a, self.i12, self.R3)]
        if any(given) and not all(given):
            raise ValueError("give all of a, i12 and R3 (the program amplitude), or none")
        check_time_unit("tau", self.tau)
        for name, other in (("tau_m", self.tau_m), ("tau_p", self.tau_p)):
            if other:
                check_spread(f"{name}/tau", other / self.tau, "the time constants")
        return self

    @property
    def q_p0(self) -> float:
        """Rotor program amplitude q_P0 = a*i12/R3 (1 when the program is not given)."""
        if self.a is None or self.i12 is None or self.R3 is None:
            return 1.0
        return self.a * self.i12 / self.R3


class EfficiencyObjective(Aggregated):
    """Minimise the efficiency coefficient K_E at one program frequency ω (eq. 15)."""

    model_config = tagged("name")

    name: Literal["efficiency"] = "efficiency"
    omega: Magnitude = Field(description=f"program frequency ω, rad/s: ω·τ {SPREAD} of 1")


class BandEfficiencyObjective(Aggregated):
    """Minimise the largest K_E over the band [omega_lo, omega_hi]."""

    model_config = tagged("name")

    name: Literal["efficiency_band"] = "efficiency_band"
    omega_lo: Magnitude = Field(description=f"lower end of the band, rad/s: ω·τ {SPREAD} of 1")
    omega_hi: Magnitude = Field(description=f"upper end of the band, rad/s: ω·τ {SPREAD} of 1")

    @model_validator(mode="after")
    def _band_not_empty(self) -> BandEfficiencyObjective:
        if not self.omega_lo < self.omega_hi:
            raise ValueError("omega_lo must be smaller than omega_hi")
        return self


class DriveRegionFields(Request):
    """The drive's fields of a stability-region request."""

    eta: NonNegative = Field(
        0.0,
        description="drive: also the region with this degree; η·τ at most "
        f"{power_of_ten(MAX_SPREAD)}",
    )
    k_range: tuple[Gain, Gain] | None = Field(None, description=f"drive: window in k; {RELATIVE}")
    k1_range: tuple[Gain, Gain] | None = Field(None, description=f"drive: window in k1; {RELATIVE}")
    gains: dict[str, Gain] | None = Field(
        None, description=f"drive: a point to locate (k, k1); {RELATIVE}"
    )


class RegionCurve(Result):
    kind: Literal["real", "complex"] = Field(
        description="real: a real pole at -η; complex: a pair -η ± jω crosses"
    )
    k: list[float]
    k1: list[float]
    alpha: list[float]
    beta: list[float]
    omega: list[float] | None = None


class StabilityRegion(Result):
    eta: float
    curves: list[RegionCurve]
    bounded: bool
    description: str


class StabilityRegionResult(Result):
    system: str
    k_range: tuple[float, float]
    k1_range: tuple[float, float]
    regions: list[StabilityRegion]
    point: dict[str, float | bool] | None = None

    def plot(self, path: str | None = None) -> Any:
        """The stable set with the located point (saved to ``path``)."""
        return plots.plot_region(self, path)
