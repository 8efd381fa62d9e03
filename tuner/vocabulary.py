"""The vocabulary every family and the core share: the limits of a request, the base models,
the options, and the results (constraint reports, checks, verification, tune and analyze
results, jobs).

Requests reject unknown fields and non-finite numbers; results are frozen. A family's own
request models (its system, objectives and constraint fields) live in its folder; the
request models that gather every family's are built from the registry in ``tuner.models``.

The limits of a request are scale-free. Every family works in its own time unit (the drive's
τ, the unstable object's a0^(1/3), the tracking system's period T), so what a computation
needs is a limited spread: between a family's time constants and frequencies (MAX_SPREAD),
and between a gain and its natural size, the one that makes the loop gain 1 (MAX_GAIN_RATIO).
The only absolute limits keep double precision safe: every number within 1e±100 and the
time unit within TIME_UNIT.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, PrivateAttr

from tuner import plots

__all__ = [
    "AGGREGATES",
    "ANY_SIZE",
    "LARGEST",
    "MAX_GAIN_RATIO",
    "MAX_SPREAD",
    "RELATIVE",
    "SPREAD",
    "TIME_UNIT",
    "WINDOW",
    "Aggregated",
    "AnalyzeResult",
    "ArticleCondition",
    "BaseConstraints",
    "Check",
    "ConstraintReport",
    "Gain",
    "JobInfo",
    "JobItem",
    "JobList",
    "JobResults",
    "LoadStep",
    "Magnitude",
    "NonNegative",
    "ObjectiveValue",
    "Optimality",
    "Options",
    "PaperResult",
    "Pole",
    "Positive",
    "Request",
    "Result",
    "ScenarioResult",
    "Signed",
    "SolverStats",
    "Status",
    "StepErrorObjective",
    "StepMetrics",
    "TuneResult",
    "Verification",
    "check_eta",
    "check_gains",
    "check_spread",
    "check_time_unit",
    "power_of_ten",
    "tagged",
]


# The limits (requests beyond them are rejected with a 422 naming the field, not attempted).
# Ratios: the spread of a family's time constants (and of omega*tau from 1), and the ratio
# of a gain to its natural size. 1e12 times the natural size is far beyond any design worth
# having (the drive's default bounds stop at 1e4), yet the closed-loop polynomials stay
# well inside double precision: their roots move only as a low power of the gains.
MAX_SPREAD = 1e6
MAX_GAIN_RATIO = 1e12
# Absolute, for double precision alone: every number within 1e±100, so that the
# validators' ratios and products of three numbers (a program amplitude from three sizes, a
# loop gain from three gains) stay inside 1e±308.
LARGEST = 1e100
# And the family's time unit within 1e±20 s. The analysis scales time away, but the
# verification rebuilds the loop in seconds (python-control's state-space models, entries
# up to unit^-3). Measured with the spreads at their limits, every family verifies at
# 1e±20 s (tests/test_scale_free.py); by 1e±25 s the stiffest loops begin to miss the
# verification's 1e-6 on the stability degree or its simulated ISE.
TIME_UNIT = (1e-20, 1e20)


def _not_tiny(value: float) -> float:
    """A positive size at least 1/LARGEST (said here: pydantic would print 100 digits)."""
    if value < 1 / LARGEST:
        raise ValueError(f"{value:g} is below 1e-100, the least size (double precision)")
    return value


Magnitude = Annotated[
    float,
    Field(gt=0, le=LARGEST, allow_inf_nan=False, json_schema_extra={"minimum": 1 / LARGEST}),
    AfterValidator(_not_tiny),
]
NonNegative = Annotated[float, Field(ge=0, le=LARGEST, allow_inf_nan=False)]
Signed = Annotated[float, Field(ge=-LARGEST, le=LARGEST, allow_inf_nan=False)]
Gain = Signed  # its ratio to the natural size is checked with the system (tuner.models)
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Status = Literal["optimal", "infeasible", "failed", "timeout"]


def power_of_ten(value: float) -> str:
    """1e6, not 1e+06."""
    return f"1e{round(math.log10(value))}"


ANY_SIZE = "any positive size"
SPREAD = f"within a factor {power_of_ten(MAX_SPREAD)}"
WINDOW = f"within [{power_of_ten(TIME_UNIT[0])}, {power_of_ten(TIME_UNIT[1])}] s"
RELATIVE = f"at most {power_of_ten(MAX_GAIN_RATIO)} times the gain's natural size"


SEED_M_D = 1.3  # the M_d of the articles' families when a request gives none


def check_time_unit(name: str, unit: float) -> None:
    lo, hi = TIME_UNIT
    if not lo <= unit <= hi:
        raise ValueError(
            f"{name} = {unit:.3g} s: the system's time unit must lie {WINDOW} "
            "(double precision in the verification's simulations)"
        )


def check_spread(name: str, ratio: float, what: str) -> None:
    """A ratio of two sizes within MAX_SPREAD of 1."""
    limit = MAX_SPREAD * (1 + 1e-9)  # a ratio given as exactly 1e6 may arrive rounded
    if not 1 / limit <= ratio <= limit:
        raise ValueError(
            f"{name} = {ratio:.3g}: {what} may differ by at most a factor "
            f"{power_of_ten(MAX_SPREAD)}"
        )


class Request(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def tagged(tag: str) -> ConfigDict:
    """The config of a member of a discriminated union: its tag (which has a default for
    Python callers) is required in JSON, where the union needs it to choose."""

    def require_tag(schema: dict[str, Any]) -> None:
        schema["required"] = [tag, *schema.get("required", [])]

    return ConfigDict(extra="forbid", frozen=True, json_schema_extra=require_tag)


class Result(BaseModel):
    # JSON has no infinity or NaN: such a value (an unbounded M, say) is written as null
    model_config = ConfigDict(frozen=True, ser_json_inf_nan="null")


class _AtGains(Result):
    """A result at gains of a system: its controller and closed loop as python-control
    objects, from the family that made it (tune or analyze in this process; a result read
    back from JSON does not know its system)."""

    _made_by: Any = PrivateAttr(default=None)  # (family, system), set by tuner.tune/analyze

    def __eq__(self, other: object) -> bool:
        """Equal fields (what JSON carries); where a result came from is not compared."""
        return type(other) is type(self) and self.__dict__ == other.__dict__

    def controller(self) -> Any:
        """The controller at the gains, a ``control.TransferFunction``."""
        family, system = self._origin()
        return family.controller(system, self._gains())

    def closed_loop(self, pade_order: int | None = None) -> Any:
        """The closed loop at the gains, a python-control system with the inputs and outputs
        its family states (the loop family's: set point to output); a continuous dead time
        has no exact rational form, so it needs ``pade_order`` (the Padé approximation is
        then the caller's choice, never the tuner's)."""
        family, system = self._origin()
        return family.closed_loop(system, self._gains(), pade_order)

    def _origin(self) -> tuple[Any, Any]:
        if self._made_by is None:
            raise ValueError(
                "this result does not know its system (read back from JSON?): tune or "
                "analyze in this process, or build the controller from the gains"
            )
        return self._made_by  # type: ignore[no-any-return]

    def _gains(self) -> dict[str, float]:
        gains = getattr(self, "gains", None)
        if gains is None:
            raise ValueError(f"no gains: the result is {getattr(self, 'status', '')}")
        return dict(gains)


def gain_margin_field() -> Any:
    """The gain-margin limit two families share (defined once, so that it is alike)."""
    return Field(
        None,
        ge=1,
        le=1e6,
        description="least gain margin: the loop's 1/|L(jω)| where its phase crosses -180°; "
        "the digital tracking system's ΔA = K_cr/K",
    )


class BaseConstraints(Request):
    """What must hold at the tuned gains: the fields every family has (a family's own join
    them in ``tuner.models.Constraints``)."""

    M_d: Positive | None = Field(
        None,
        le=1000.0,
        description="largest allowed oscillation index M = max|Φ(jω)|/|Φ(0)| "
        "(closed-loop resonant peak); M >= 1 always, so M_d < 1 is infeasible. Default: "
        f"{SEED_M_D} for the articles' systems, no limit for the loop family",
    )
    eta: NonNegative = Field(
        0.0,
        description="stability degree η, 1/s: every closed-loop pole has Re <= -η; η times "
        f"the system's time unit (τ, a0^(1/3)) at most {power_of_ten(MAX_SPREAD)}",
    )

    @property
    def seed_M_d(self) -> float:
        """M_d, or the articles' default when none is given."""
        return SEED_M_D if self.M_d is None else self.M_d


AGGREGATES = ("worst", "mean", "nominal")


class Aggregated(Request):
    """The objective of a robust request (one with ``scenarios``), over the systems."""

    aggregate: Literal["worst", "mean", "nominal"] | None = Field(
        None,
        description="with scenarios: minimise the largest objective over the system and its "
        "scenarios (worst, the default), their mean, or the system's own (nominal); the "
        "constraints hold on every one",
    )


class StepErrorObjective(Aggregated):
    """Minimise an integral of the error after a unit step: "ise" (of e^2), "itae" (of
    t*|e|), "iae" (of |e|) or "ie" (|∫e|, of a load step), of the step at ``input``.

    Which names, inputs and horizons a system takes is its family's: the unstable object's
    ISE or ITAE of the normalised set-point error 1 - x(t)/x(inf) over all time; the loop's
    IAE, ISE, ITAE or IE of a load step at the plant input (the default) or of a set-point
    step.
    """

    model_config = tagged("name")

    name: Literal["ise", "itae", "iae", "ie"] = "ise"
    input: Literal["load", "setpoint"] | None = Field(
        None,
        description="the step: at the plant input (load) or the set point (the family's default)",
    )
    horizon: Magnitude | None = Field(
        None,
        description="the integrals' horizon, s (the family's default: until the error has decayed)",
    )


class Options(Request):
    """How to solve."""

    starts: int = Field(
        6,
        ge=1,
        le=16,
        description="multi-start points (deterministic); given, every one is solved; by "
        "default a family may stop early where its scan shows the rest cannot win (the drive "
        "on a wide feasible set)",
    )
    max_wall_time: Positive = Field(
        10.0,
        le=60.0,
        description="wall-time budget of the whole solve, s (unless given, a robust request "
        "gets this for each of its systems, at most 60)",
    )
    verify: bool = Field(True, description="run the independent verification")
    settling_band: float = Field(
        0.05, gt=0, lt=1, description="settling band of the step metrics, as a fraction"
    )
    series: bool = Field(True, description="include the sampled responses for plotting")
    start: dict[str, Gain] | None = Field(
        None,
        description="gain -> value to start the search from, tried before the family's own "
        "starts (a neighbouring solution: continuation, as a trade-off curve does); the "
        "tracking system's search over K scans its whole range and needs none",
    )


# --- results -----------------------------------------------------------------------------


class Pole(Result):
    re: float
    im: float


class ObjectiveValue(Result):
    name: str
    value: float | None = Field(description="the objective at the returned gains")
    omega: float | None = Field(None, description="frequency where it is attained, rad/s")
    error_amplitude: float | None = Field(
        None, description="steady-state error amplitude Ψ1 of the rotor, rad (eq. 13)"
    )
    error_amplitude_open_loop: float | None = Field(
        None, description="the same without feedback, Ψ1⁰ (eq. 14)"
    )
    error_amplitude_program_units: float | None = Field(
        None, description="Ψ1 in the program's units (rack displacement), when a, i12, R3 given"
    )


class ConstraintReport(Result):
    name: str
    value: float | None = Field(description="the value at the gains (null: unbounded)")
    limit: float
    satisfied: bool
    active: bool
    description: str
    sense: Literal["<=", ">="] | None = Field(
        None, description="the value must be at most (<=) or at least (>=) the limit"
    )
    shadow_price: float | None = Field(
        None,
        description="d(optimal objective)/d(limit), in objective units per unit of the "
        "limit: what loosening or tightening the limit gains or costs, 0 when inactive; "
        "from the multipliers of the verification's optimality check (null unless the "
        "result is a verified optimum)",
    )


class Check(Result):
    name: str
    passed: bool
    claimed: float | None = None
    measured: float | None = None
    tolerance: float | None = None
    detail: str = ""


class StepMetrics(Result):
    overshoot_pct: float
    settling_time: float | None
    settling_band: float
    peak_time: float


class LoadStep(Result):
    """A unit load step at the plant input (r = 0): the largest deviation of the output, when
    it comes, and when it stays within the band (a fraction of that deviation)."""

    peak_error: float
    peak_time: float
    settling_time: float | None
    settling_band: float
    control_peak: float = Field(description="largest |u| of the controller's output")


class ArticleCondition(Result):
    name: str
    holds: bool
    value: float
    required: str


class Optimality(Result):
    """Evidence that tuned gains are the optimum, from the verifier's own functions: the
    first-order (KKT) conditions by finite differences and, for up to three gains, a probe of
    nearby points that meet every constraint."""

    passed: bool
    kkt_residual: float | None = Field(
        description="|∇f + Σ λ∇g| in relative units (objective and gains relative to their size)"
    )
    tolerance: float = Field(description="largest residual that passes")
    active: list[str] = Field(description="the constraints and bounds active at the gains")
    multipliers: dict[str, float] = Field(
        description="λ >= 0 of each constraint, in objective units per unit of its limit "
        "(0 when inactive): how much the optimum would gain per unit the limit is loosened"
    )
    probe_points: int = Field(description="admissible probe points evaluated")
    probe_improvement: float | None = Field(
        description="the largest relative improvement of the objective among them (negative: "
        "every one is worse; null: no probe)"
    )
    probe_tolerance: float
    detail: str


class Verification(Result):
    """The independent check: the loop rebuilt from its blocks with python-control."""

    passed: bool
    checks: list[Check]
    poles: list[Pole]
    stability_degree: float
    M: float | None = Field(description="measured oscillation index (null when unstable)")
    M_frequency: float | None
    efficiency: float | None = Field(None, description="K_E measured from the simulations")
    control_peak: float | None = Field(
        None,
        description="unstable object: simulated peak |u| of the regulator output for a unit "
        "set-point step (null with an ideal PD in two loops: u is then an impulse)",
    )
    step: StepMetrics | None = None
    load: LoadStep | None = Field(None, description="loop: the metrics of the load step")
    optimality: Optimality | None = Field(
        None, description="of a tuned optimum: the evidence that it is one"
    )
    article_conditions: list[ArticleCondition] = []
    series: dict[str, dict[str, list[float]]] = Field(
        default_factory=dict, description="sampled responses for plotting"
    )


class SolverStats(Result):
    starts: int = Field(description="multi-start points solved")
    starts_converged: int = Field(description="starts whose IPOPT solves and exchange converged")
    starts_agreed: int = Field(description="starts that reached the returned objective (1e-5)")
    exchange_rounds: int = Field(description="IPOPT solves, all starts and rounds together")
    iterations: int = Field(description="IPOPT iterations, all solves together")
    solve_time: float = Field(description="optimisation wall time, s")
    verify_time: float = Field(description="verification wall time, s")


class PaperResult(Result):
    """A reference design — the article's closed-form one, or a tuning rule's — evaluated
    and verified like the optimum."""

    name: str = Field("the article's design", description="whose design it is")
    gains: dict[str, float]
    objective: ObjectiveValue
    constraints: list[ConstraintReport]
    verification: Verification | None
    notes: list[str] = Field(
        default_factory=list, description="where the article's formulas are approximate"
    )


class ScenarioResult(Result):
    """One system of a robust request at the tuned gains."""

    scenario: str = Field(description='"system" or "scenarios[i]"')
    objective: ObjectiveValue | None
    constraints: list[ConstraintReport]
    verification: Verification | None
    binding: bool = Field(description="its objective or one of its constraints binds")


class TuneResult(_AtGains):
    """The outcome of a tuning request (scipy-like: success, status, message)."""

    success: bool
    status: Status
    message: str
    system: str
    gains: dict[str, float] | None
    objective: ObjectiveValue | None
    constraints: list[ConstraintReport]
    paper: PaperResult | None = Field(
        None, description="the article's own design and its verification, where it has one"
    )
    verification: Verification | None
    solver: SolverStats
    baselines: list[PaperResult] = Field(
        default_factory=list,
        description="rule-based designs beside the optimum (the loop family's AMIGO and "
        "SIMC), each evaluated and verified like it",
    )
    forms: dict[str, dict[str, float]] = Field(
        default_factory=dict,
        description="the tuned controller in other parametrisations (the loop family's "
        "standard form K, Ti, Td)",
    )
    scenarios: list[ScenarioResult] = Field(
        default_factory=list,
        description="a robust request's systems (the system, then each scenario) at the "
        "gains: each one's objective, constraints and verification",
    )
    binding: list[str] = Field(
        default_factory=list,
        description="the systems that bind the robust optimum: whose objective is the "
        "largest (worst) or that hold a constraint at its limit",
    )

    def plot(self, path: str | None = None) -> Any:
        """The verification as a matplotlib figure (saved to ``path``); needs tuner[plot]."""
        return plots.plot_result(self, path)


class JobInfo(Result):
    """A batch job: its state, counts per item state, progress and times (unix seconds)."""

    id: str
    size: int
    state: Literal["queued", "running", "done", "cancelled"]
    counts: dict[str, int] = Field(description="items per state")
    progress: float = Field(description="finished items / size")
    created: float
    started: float | None
    finished: float | None


class JobItem(Result):
    index: int
    state: Literal["queued", "running", "done", "failed", "cancelled"]
    result: TuneResult | None = None
    error: str | None = None


class JobResults(Result):
    items: list[JobItem]
    next_offset: int | None = Field(description="where the next page starts (null: the end)")


class JobList(Result):
    """The caller's jobs, newest first."""

    jobs: list[JobInfo]


class AnalyzeResult(_AtGains):
    system: str
    gains: dict[str, float]
    stable: bool
    poles: list[Pole]
    stability_degree: float
    M: float | None = Field(description="oscillation index (null when unstable)")
    M_frequency: float | None
    objective: ObjectiveValue | None
    constraints: list[ConstraintReport]
    verification: Verification | None

    def plot(self, path: str | None = None) -> Any:
        """The verification and the family's own panels (saved to ``path``)."""
        return plots.plot_result(self, path)


def check_gains(scales: dict[str, float], where: str, values: dict[str, tuple[float, ...]]) -> None:
    """Gains (or their bounds) at most MAX_GAIN_RATIO times their natural sizes."""
    for name, vs in values.items():
        for v in vs:
            if abs(v) > MAX_GAIN_RATIO * scales[name]:
                raise ValueError(
                    f"{where}: {name} = {v:g} is {abs(v) / scales[name]:.3g} times its natural "
                    f"size {scales[name]:.3g}; at most {power_of_ten(MAX_GAIN_RATIO)}"
                )


def check_eta(name: str, eta: float, time_unit: float) -> None:
    """A stability degree at most MAX_SPREAD times the system's own rate."""
    if eta * time_unit > MAX_SPREAD:
        raise ValueError(
            f"{name}: η times the time unit is {eta * time_unit:.3g}; at most "
            f"{power_of_ten(MAX_SPREAD)}"
        )
