"""The digital tracking system's request and result models: its system and objective, its own
constraint and analyze fields, and the exact analysis beside the article's approximations.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from tuner.systems.tracking.plant import m_d_from_overshoot
from tuner.vocabulary import (
    SPREAD,
    WINDOW,
    Aggregated,
    AnalyzeResult,
    BaseConstraints,
    Magnitude,
    NonNegative,
    Positive,
    Request,
    Result,
    Signed,
    check_spread,
    check_time_unit,
    gain_margin_field,
    tagged,
)

MAX_DELAY = 1000  # periods


Coefficients = Annotated[list[Signed], Field(min_length=1, max_length=6)]


class DigitalTrackingSystem(Request):
    """Seed 003: the continuous part K/(p*(T1*p + 1)*(T2*p + 1)), or K*R(p)/(p*Q(p)), behind
    a zero-order hold of period T, a pure delay of l periods, unity feedback and the
    feed-forward filter phi(z) on the reference."""

    model_config = tagged("type")

    type: Literal["digital_tracking"] = "digital_tracking"
    T: Magnitude = Field(
        description=f"sampling period T, s: any positive size, the system's time unit ({WINDOW})"
    )
    l: int = Field(ge=0, le=MAX_DELAY, description="pure delay in periods (tau = l*T)")
    T1: NonNegative | None = Field(None, description=f"time constant T1, s: 0, or {SPREAD} of T")
    T2: NonNegative | None = Field(None, description=f"time constant T2, s: 0, or {SPREAD} of T")
    R: Coefficients | None = Field(
        None,
        description="numerator R(p), descending powers, R(0) = 1 (instead of T1, T2); the "
        f"time constants of its zeros {SPREAD} of T",
    )
    Q: Coefficients | None = Field(
        None,
        description="denominator Q(p), descending powers, Q(0) = 1 (instead of T1, T2); "
        f"Hurwitz, the time constants of its roots {SPREAD} of T",
    )
    feedforward: Literal["none", "velocity", "acceleration", "optimised"] = Field(
        "none",
        description="phi(z): none; velocity (eq. 4); velocity + acceleration (eqs. 25/27); "
        "optimised: c1*(1 - z^-1) + c2*(1 - z^-1)^2 tuned with K",
    )

    @model_validator(mode="after")
    def _plant_given_once(self) -> DigitalTrackingSystem:
        by_constants = self.T1 is not None or self.T2 is not None
        if by_constants == (self.Q is not None) or (self.R is not None and self.Q is None):
            raise ValueError("give T1 (and T2), or Q (and R): one form of the continuous part")
        for name, poly in (("R", self.R), ("Q", self.Q)):
            if poly is not None and poly[-1] != 1.0:
                raise ValueError(f"{name}(0) must be 1, so that K is the velocity gain")
        Q = self.q_poly()
        if len(self.r_poly()) > len(Q):
            raise ValueError("R may not be of higher degree than Q")
        check_time_unit("T", self.T)
        for name, t in (("T1", self.T1), ("T2", self.T2)):
            if t:  # given as such: exact, where the roots of Q could be off at a wide spread
                check_spread(f"{name}/T", t / self.T, "the time constants")
        for name, poly in (("Q", self.Q), ("R", self.R)):
            roots = [complex(r) for r in np.roots(poly)] if poly and len(poly) > 1 else []
            if name == "Q" and any(r.real >= 0 for r in roots):
                raise ValueError("Q(p) must be Hurwitz: an integrator and stable lags")
            for r in roots:
                check_spread(
                    f"{name}: a time constant {1 / abs(r):.3g} s over T",
                    1 / (abs(r) * self.T),
                    "the time constants",
                )
        return self

    def q_poly(self) -> list[float]:
        """Q(p), descending: (T1*p + 1)(T2*p + 1) unless given."""
        if self.Q is not None:
            return list(self.Q)
        out = np.array([1.0])
        for t in (self.T1, self.T2):
            if t:
                out = np.polymul(out, [t, 1.0])
        return [float(c) for c in out]

    def r_poly(self) -> list[float]:
        return list(self.R) if self.R is not None else [1.0]


MAX_SAMPLES = 200_000  # periods in a simulated horizon


class Reference(Request):
    """A reference signal from rest: a step of ``height``, a ramp of ``rate`` (units/s) or a
    parabola of ``acceleration`` (units/s^2)."""

    type: Literal["step", "ramp", "parabola"]
    height: Signed | None = Field(None, description="step: height, any real (default 1)")
    rate: Signed | None = Field(None, description="ramp: rate, units/s, any real (default 1)")
    acceleration: Signed | None = Field(
        None, description="parabola: acceleration, units/s^2, any real (default 1)"
    )

    @model_validator(mode="after")
    def _size_fits(self) -> Reference:
        field = {"step": "height", "ramp": "rate", "parabola": "acceleration"}[self.type]
        for other in ("height", "rate", "acceleration"):
            if other != field and getattr(self, other) is not None:
                raise ValueError(f"{other}: not a field of a {self.type} reference")
        return self

    @property
    def size(self) -> float:
        value = {"step": self.height, "ramp": self.rate, "parabola": self.acceleration}[self.type]
        return 1.0 if value is None else value


class TrackingObjective(Aggregated):
    """Minimise the tracking error of the digital tracking system for a reference: "ise",
    the integral of the squared error over the horizon, or "max", its largest magnitude."""

    model_config = tagged("name")

    name: Literal["tracking_error"] = "tracking_error"
    reference: Reference
    measure: Literal["ise", "max"] = "ise"
    horizon: Magnitude | None = Field(
        None,
        description="s; default 100*(tau + T + q1), q1 the sum of the lags; at most "
        f"{MAX_SAMPLES} periods",
    )

    @model_validator(mode="after")
    def _not_degenerate(self) -> TrackingObjective:
        if self.reference.type == "step" and self.measure == "max":
            raise ValueError(
                "the largest error of a step is the step itself, at t = 0, whatever K: "
                'minimise its "ise", or the "max" of a ramp or a parabola'
            )
        return self


class TrackingConstraints(BaseConstraints):
    """The digital tracking system's own constraint fields."""

    sigma_d: float | None = Field(
        None,
        gt=0,
        lt=3,
        description="digital tracking: overshoot allowance σ_d (0.2 = 20 %) in place of "
        "M_d, which then is sqrt(1 + σ_d)/(2 - sqrt(1 + σ_d)) (eq. 17)",
    )
    gain_margin_min: float | None = gain_margin_field()
    overshoot_max: NonNegative | None = Field(
        None, description="digital tracking: largest overshoot of the step response, %"
    )


def m_d_of(c: Any) -> float:
    """M_d, or the M_d of σ_d by eq. 17 (``c``: the request's constraints)."""
    return float(c.seed_M_d if c.sigma_d is None else m_d_from_overshoot(c.sigma_d))


class TrackingAnalyzeFields(Request):
    """The digital tracking system's own fields of an analyze request."""

    references: list[Reference] = Field(
        default_factory=list,
        max_length=8,
        description="digital tracking: references to simulate, each with its metrics",
    )
    tolerance: Positive | None = Field(
        None, description="digital tracking: error tolerance of below_tolerance_after"
    )
    horizon: Magnitude | None = Field(
        None,
        description="digital tracking: simulated time, s (default as for the objective); at "
        f"most {MAX_SAMPLES} periods",
    )


class TrackingMetrics(Result):
    """Metrics of one simulated reference (times in s, errors in the reference's units)."""

    reference: Reference
    overshoot_pct: float | None = Field(description="step: overshoot over the height, %")
    settling_time: float | None = Field(description="step: last exit from the ±5 % band")
    peak_time: float | None = Field(description="step: time of the largest output")
    max_error: float
    max_error_time: float
    below_tolerance_after: float | None = Field(
        description="the time after which |error| stays below the tolerance (null: never)"
    )
    final_error: float = Field(description="the error at the end of the horizon")
    series: dict[str, list[float]] = Field(default_factory=dict)


class PaperApproximations(Result):
    """The article's approximate formulas (for Q = (T1 p + 1)(T2 p + 1))."""

    lambda_cr: float = Field(description="π/(2(τ + T1 + T2 + T/2)), 1/s")
    K_cr: float = Field(description="the approximate critical gain, 1/s")
    M_d: float = Field(description="the M_d in use (from σ_d by eq. 17 when given)")
    K_max: float = Field(description="eq. 15: λ_c(M_d - 1)/M_d with λ_c = 1/τ, 1/s")
    phi: str = Field(description="the feed-forward filter at the gains")


class TrackingAnalysis(Result):
    """Exact values of the discrete loop beside the article's approximations."""

    K_cr: float = Field(description="critical gain: a pole on the unit circle, exact, 1/s")
    omega_cr: float = Field(description="its frequency, rad/s")
    gain_margin: float = Field(description="ΔA = K_cr/K")
    c1: float
    c2: float
    paper: PaperApproximations
    responses: list[TrackingMetrics]


class TrackingAnalyzeResult(AnalyzeResult):
    """The analysis of the digital tracking system: the core's, with its own exact values."""

    tracking: TrackingAnalysis | None = Field(None, description="digital tracking system")


def gain_scales(system: DigitalTrackingSystem) -> dict[str, float]:
    """K is a velocity gain (1/s): K*T is the loop gain a period; the filter's c1, c2 are
    dimensionless already."""
    return {"K": 1.0 / system.T, "c1": 1.0, "c2": 1.0}
