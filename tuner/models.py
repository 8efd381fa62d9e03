"""The service's vocabulary as pydantic models, shared by the library, the API and clients.

The request models gather every registered family's: the system and objective unions, the
constraints and the tune, analyze and stability-region requests with each family's own
fields, the analyze result with each family's extras, and the batch jobs. They are built
from the registry (``tuner.systems``), so a new family appears here, and in the OpenAPI
schema, by registering. The shared vocabulary (limits, options, results) is
``tuner.vocabulary``, re-exported here.

Requests reject unknown fields and non-finite numbers; a field that belongs to another
family than the request's system is refused naming it; results are frozen.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
import operator
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic.json_schema import SkipJsonSchema

from tuner import plots
from tuner.family import Family
from tuner.field_errors import InnerRequestError
from tuner.systems import FAMILIES, family_of
from tuner.vocabulary import (
    MAX_GAIN_RATIO,
    AnalyzeResult,
    ArticleCondition,
    BaseConstraints,
    Check,
    ConstraintReport,
    Gain,
    JobInfo,
    JobItem,
    JobList,
    JobResults,
    LoadStep,
    ObjectiveValue,
    Optimality,
    Options,
    PaperResult,
    Pole,
    Request,
    Result,
    Signed,
    SolverStats,
    StepMetrics,
    TuneResult,
    Verification,
    check_eta,
    check_gains,
    power_of_ten,
)

__all__ = [
    "MAX_JOB_ITEMS",
    "AnalyzeRequest",
    "AnalyzeResult",
    "ArticleCondition",
    "Check",
    "ConstraintReport",
    "Constraints",
    "JobInfo",
    "JobItem",
    "JobList",
    "JobRequest",
    "JobResults",
    "LoadStep",
    "Objective",
    "ObjectiveValue",
    "Optimality",
    "Options",
    "PaperResult",
    "Pole",
    "RegionResult",
    "SolverStats",
    "StabilityRegionRequest",
    "StepMetrics",
    "Sweep",
    "System",
    "TradeoffPoint",
    "TradeoffRequest",
    "TradeoffResult",
    "TuneRequest",
    "TuneResult",
    "Verification",
    "as_request",
]

_families = tuple(FAMILIES.values())


def _union(classes: Iterable[Any]) -> Any:
    """A | B | ...: the union of classes known only at run time (each once: families may
    share one)."""
    return functools.reduce(operator.or_, dict.fromkeys(classes))


if TYPE_CHECKING:  # unions of the families' classes, which the core cannot name statically
    System = Any
    Objective = Any
else:
    System = Annotated[_union(f.system for f in _families), Field(discriminator="type")]
    Objective = Annotated[
        _union(o for f in _families for o in f.objectives), Field(discriminator="name")
    ]

Bounds = dict[str, tuple[Gain, Gain]]
NATURAL_SIZES = "; ".join(f.natural_sizes for f in _families)
DEFAULT_BOUNDS = "".join(f"{f.bounds_doc}; " for f in _families if f.bounds_doc)


def _assembled(name: str, base: type[Any], part: str, doc: str) -> Any:
    """The model ``name``: ``base`` with every family's mixin ``part`` (its own fields)."""
    mixins = tuple(m for f in _families if (m := getattr(f, part)) is not None)
    return type(name, (*mixins, base), {"__module__": __name__, "__doc__": doc})


def _own_fields(part: str) -> dict[str, list[Family]]:
    """Each field families add to a request part, with the families that have it (two may
    share one: they then define it alike)."""
    out: dict[str, list[Family]] = {}
    for f in _families:
        mixin = getattr(f, part)
        if mixin is not None:
            shared = set(BaseConstraints.model_fields) if part == "constraints" else set()
            for field in sorted(set(mixin.model_fields) - shared):
                out.setdefault(field, []).append(f)
    return out


def _check_owners(model: Any, part: str, family: Family, where: str) -> None:
    """No field of other families' given (other than at its default: a request dumped with
    its defaults and read again is the same request)."""
    for field, owners in _own_fields(part).items():
        default = type(model).model_fields[field].get_default(call_default_factory=True)
        if family not in owners and getattr(model, field) != default:
            names = " and ".join(f"the {o.type}" for o in owners)
            raise ValueError(f"{where}{field}: only for {names} system")


def _check_objective(family: Family, objective: Any) -> None:
    if objective is not None and not isinstance(objective, family.objectives):
        raise ValueError(f"objective: a {family.type} system takes {family.objective_names}")


MAX_SCENARIOS = 32
ROBUST_MAX_WALL_TIME = 60.0  # the largest default budget of a robust request, s


class _Constraints(BaseConstraints):
    pass


if TYPE_CHECKING:
    Constraints = _Constraints
else:
    Constraints = _assembled(
        "Constraints", _Constraints, "constraints", "What must hold at the tuned gains."
    )


class _TuneRequest(Request):
    system: System
    scenarios: list[System] = Field(
        default_factory=list,
        max_length=MAX_SCENARIOS,
        description="robust tuning: other systems of the same type and gains (a gain ±20 %, "
        "a longer delay, another operating point); the constraints hold on the system and "
        "on each, the objective is aggregated over all (objective.aggregate)",
    )
    objective: Objective
    constraints: Constraints = Constraints()
    bounds: Bounds = Field(
        default_factory=dict,
        description=f"gain -> [lo, hi]; {DEFAULT_BOUNDS}each end at most "
        f"{power_of_ten(MAX_GAIN_RATIO)} times the gain's natural size ({NATURAL_SIZES})",
    )
    options: Options = Options()

    @model_validator(mode="before")
    @classmethod
    def _robust_budget(cls, data: Any) -> Any:
        """A robust request's default budget: the default for each of its systems."""
        if not isinstance(data, dict) or not isinstance(data.get("scenarios"), list):
            return data
        options = data.get("options", {})  # null stays null: the model refuses it
        if not isinstance(options, dict) or "max_wall_time" in options:
            return data
        per_system = Options.model_fields["max_wall_time"].default
        budget = min(per_system * (1 + len(data["scenarios"])), ROBUST_MAX_WALL_TIME)
        return {**data, "options": {**options, "max_wall_time": budget}}

    @model_validator(mode="after")
    def _fits(self) -> _TuneRequest:
        family = family_of(self.system)
        _check_objective(family, self.objective)
        _check_owners(self.constraints, "constraints", family, "constraints.")
        _check_owners(self, "tune_fields", family, "")
        check_eta("constraints.eta", self.constraints.eta, family.time_unit(self.system))
        names = family.gains(self.system)
        for gain, (lo, hi) in self.bounds.items():
            if gain not in names:
                raise ValueError(f"bounds: unknown gain {gain!r}; the gains are {list(names)}")
            if lo > hi:
                raise ValueError(f"bounds: {gain} range [{lo}, {hi}] is empty")
        check_gains(family.gain_scales(self.system), "bounds", dict(self.bounds))
        start = self.options.start
        if start is not None:
            if set(start) != set(names):
                raise ValueError(f"options.start: give every gain, {list(names)}, and no other")
            check_gains(
                family.gain_scales(self.system),
                "options.start",
                {g: (v,) for g, v in start.items()},
            )
        family.check_tune(self)
        for i, scenario in enumerate(self.scenarios):
            where = f"scenarios[{i}]"
            if family_of(scenario) is not family:
                raise ValueError(f"{where}: a {scenario.type} system; give {family.type} systems")
            if family.gains(scenario) != names:
                raise ValueError(
                    f"{where}: its gains {list(family.gains(scenario))} are not the system's "
                    f"{list(names)} (the same controller for every system)"
                )
            check_eta(f"{where}: constraints.eta", self.constraints.eta, family.time_unit(scenario))
            family.check_tune(self.model_copy(update={"system": scenario, "scenarios": []}))
        return self


class _AnalyzeRequest(Request):
    system: System
    gains: dict[str, Gain] = Field(
        description=f"gain -> value, each at most {power_of_ten(MAX_GAIN_RATIO)} times its "
        f"natural size ({NATURAL_SIZES})"
    )
    objective: Objective | None = None
    constraints: Constraints = Constraints()
    options: Options = Options()

    @model_validator(mode="after")
    def _fits(self) -> _AnalyzeRequest:
        family = family_of(self.system)
        _check_objective(family, self.objective)
        _check_owners(self.constraints, "constraints", family, "constraints.")
        _check_owners(self, "analyze_fields", family, "")
        check_eta("constraints.eta", self.constraints.eta, family.time_unit(self.system))
        names = set(family.gains(self.system))
        if set(self.gains) != names:
            raise ValueError(f"gains: give exactly {sorted(names)}, got {sorted(self.gains)}")
        check_gains(
            family.gain_scales(self.system), "gains", {n: (v,) for n, v in self.gains.items()}
        )
        family.check_analyze(self)
        return self


class _StabilityRegionRequest(Request):
    system: System
    points: int = Field(200, ge=10, le=5000, description="samples per boundary curve")

    @model_validator(mode="after")
    def _fits(self) -> _StabilityRegionRequest:
        family = family_of(self.system)
        for name in _own_fields("region_fields"):
            window = getattr(self, name, None)
            if isinstance(window, tuple) and not window[0] < window[1]:
                raise ValueError(f"{name} [{window[0]}, {window[1]}] is empty")
        _check_owners(self, "region_fields", family, "")
        family.check_region(self)
        return self


if TYPE_CHECKING:
    TuneRequest = _TuneRequest
    AnalyzeRequest = _AnalyzeRequest
    StabilityRegionRequest = _StabilityRegionRequest
else:
    TuneRequest = _assembled(
        "TuneRequest",
        _TuneRequest,
        "tune_fields",
        "Find the gains that minimise the objective subject to the constraints.",
    )
    AnalyzeRequest = _assembled(
        "AnalyzeRequest",
        _AnalyzeRequest,
        "analyze_fields",
        "Analyse and verify given gains, without optimisation.",
    )
    StabilityRegionRequest = _assembled(
        "StabilityRegionRequest",
        _StabilityRegionRequest,
        "region_fields",
        "The boundary of the stable set.\n\n"
        + " ".join(f.region_doc for f in _families if f.region_doc),
    )
    # the analyze result with every family's extra fields: what the API answers
    AnalyzeResult = _assembled(
        "AnalyzeResult", AnalyzeResult, "analysis_fields", AnalyzeResult.__doc__
    )

if TYPE_CHECKING:
    RegionResult = Result
else:
    RegionResult = _union(f.region_result for f in _families if f.region_result)


# --- batch jobs ------------------------------------------------------------------------------

MAX_JOB_ITEMS = 10_000


class Sweep(Request):
    """A base request and, for chosen fields (dotted paths such as "system.tau" or
    "constraints.M_d"), lists of values: one request per combination (Cartesian product)."""

    base: dict[str, Any] = Field(description="a tune request (as JSON)")
    vary: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(
        min_length=1, description="field path -> values"
    )

    def expand(self, at: tuple[str, ...] = ("base",)) -> list[TuneRequest]:
        """Every combination's request; ``at``: where ``base`` sits in the request that
        holds this sweep (its errors are named there)."""
        paths = list(self.vary)
        size = math.prod(len(v) for v in self.vary.values())
        if size > MAX_JOB_ITEMS:
            raise ValueError(f"the sweep has {size} combinations; at most {MAX_JOB_ITEMS}")
        out = []
        for values in itertools.product(*(self.vary[p] for p in paths)):
            body = json.loads(json.dumps(self.base))
            for path, value in zip(paths, values, strict=True):
                *parents, leaf = path.split(".")
                node = body
                for key in parents:
                    node = node.setdefault(key, {})
                    if not isinstance(node, dict):
                        raise ValueError(f"vary: {path} does not lead into the request")
                node[leaf] = value
            try:
                out.append(TuneRequest.model_validate(body))
            except ValidationError as exc:
                combination = dict(zip(paths, values, strict=True))
                raise InnerRequestError(combination, exc.errors(), at) from None
        return out


class JobRequest(Request):
    """A batch: a list of tune requests, or a sweep."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        json_schema_extra={"oneOf": [{"required": ["requests"]}, {"required": ["sweep"]}]},
    )

    requests: (
        Annotated[list[TuneRequest], Field(min_length=1, max_length=MAX_JOB_ITEMS)]
        | SkipJsonSchema[None]
    ) = None
    sweep: Sweep | SkipJsonSchema[None] = None

    @model_validator(mode="after")
    def _one_form(self) -> JobRequest:
        if (self.requests is None) == (self.sweep is None):
            raise ValueError("give requests or sweep, not both")
        if self.sweep is not None:
            self.sweep.expand(at=("sweep", "base"))  # every combination must be valid
        return self

    def expand(self) -> list[TuneRequest]:
        return list(self.requests) if self.requests is not None else self.sweep.expand()  # type: ignore[union-attr]


# --- requests as the library takes them --------------------------------------------------

Model = TypeVar("Model", bound=BaseModel)


def as_request(
    model: type[Model], request: Model | Mapping[str, Any] | None, **fields: Any
) -> Model:
    """The request as given, or validated from a dict of the JSON's shape or from keywords
    (a pydantic ValidationError names the bad fields)."""
    if request is not None and fields:
        raise TypeError("give a request or its fields as keywords, not both")
    if isinstance(request, model):
        return request
    return model.model_validate(fields if request is None else dict(request))


# --- trade-off curves --------------------------------------------------------------------

MAX_TRADEOFF_POINTS = 50


class TradeoffRequest(Request):
    """A tune request and one numeric field of it (a limit such as "constraints.Ms", or a
    system field) taking each of ``values`` in turn: the curve of the optimum against it."""

    base: dict[str, Any] = Field(description="a tune request (as JSON)")
    path: str = Field(description='the field moved, a dotted path such as "constraints.Ms"')
    values: list[Signed] = Field(
        min_length=2,
        max_length=MAX_TRADEOFF_POINTS,
        description="its values, solved in this order, each from its predecessor's optimum",
    )

    @model_validator(mode="after")
    def _valid(self) -> TradeoffRequest:
        self.requests()  # every point must be a valid request
        return self

    def requests(self) -> list[TuneRequest]:
        return Sweep(base=self.base, vary={self.path: list(self.values)}).expand()


class TradeoffPoint(TuneResult):
    value: float = Field(description="the moved field's value")


class TradeoffResult(Result):
    path: str
    points: list[TradeoffPoint]

    def plot(self, path: str | None = None) -> Any:
        """The optimal objective against the moved field, the shadow prices as its slopes
        (saved to ``path``); needs tuner[plot]."""
        return plots.plot_tradeoff(self, path)
