"""What a family of plant and controller is to the core: the one interface the service calls.

Writing a family
----------------
A family lives in one folder, ``tuner/systems/<family>/``, and its ``__init__.py`` exports
``FAMILY``, an instance of a subclass of :class:`Family`. One line in the registry
(``tuner/systems/__init__.py``) makes it part of the service: the request models, the
OpenAPI schema, ``tune``/``analyze``/``stability_region``, batch jobs, the client, the CLI,
plots and the conformance suite (``tests/test_conformance.py``) all follow from it.

The family supplies

- ``type``, ``system``: its system model (a :class:`~tuner.vocabulary.Request` with
  ``type: Literal[<type>]`` and ``model_config = tagged("type")``), and ``objectives``, the
  objective models it takes (each tagged by ``name``);
- optional request fields of its own, as mixin models of those fields only: ``constraints``
  (joins the request's ``constraints``), ``tune_fields`` (the tune request), ``analyze_fields``
  (the analyze request), ``region_fields`` (the stability-region request) and
  ``analysis_fields`` (the analyze result); a field a family owns, given for another
  family's system, is refused with a 422 naming it;
- ``gains(system)``, ``gain_scales(system)`` (the natural size of each gain: limits, reports
  and the optimality check are relative to it), ``time_unit(system)`` (its own time unit,
  s), ``natural_sizes`` (the natural sizes in words, for the schema) and ``bounds_doc``
  (its default bounds in words);
- ``check_tune``/``check_analyze``/``check_region``: the rules of its own that relate fields
  (raise ``ValueError``: the API answers 422 with the message);
- ``tune(request)`` and ``analyze(request)``: a TuneResult (``status`` "optimal" only with a
  passing verification, including the optimality check) and an AnalyzeResult (of its
  ``analysis`` subclass when it has ``analysis_fields``); ``region(request)`` and
  ``region_result`` where it has a stability region;
- ``panels(result)``: plot panels of its own beside the core's step and frequency panels;
- optional ``controller(system, gains)`` and ``closed_loop(system, gains, pade_order)``:
  python-control objects of a family whose controller is one transfer function;
- ``evaluator(request, near)``: the objective and the constraint reports as functions of
  the gains by its own formulas (the optimiser's), exact near ``near`` (a discretisation
  it needs is fixed there, so the functions are smooth): what the core's robust tuning
  over scenarios (``tuner/scenarios.py``) solves on, verified then by ``analyze``;
- ``example()``: a small tune request (JSON) that tunes to a verified optimum, for the
  conformance suite.

Everything else (the solver and exchange method, constraint reports, verification helpers,
the optimality check, step metrics) is the core's, for every family to use.
"""

from __future__ import annotations

import abc
import builtins
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from tuner.plots import Panel
from tuner.vocabulary import (
    AnalyzeResult,
    ConstraintReport,
    ObjectiveValue,
    Request,
    Result,
    TuneResult,
)

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, StabilityRegionRequest, TuneRequest

__all__ = ["Evaluation", "Evaluator", "Family", "Panel"]


@dataclass(frozen=True)
class Evaluation:
    """A design by the family's formulas: the objective (inf where it is not finite: an
    unstable loop) and the report of every limited constraint (bounds apart); ``pieces``,
    where they differ from the reports, the smooth functions the solver holds instead (a
    peak over frequency followed from where it stood at the evaluator's ``near``: the
    largest of several peaks has a kink where they cross); ``held``: how far beyond its
    limit the family's optimiser holds a constraint (the stability degree's stated
    margin), in the constraint's units; ``objective_pieces``, where the objective is a
    largest-of (the largest error over time), smooth functions whose largest it is near the
    evaluator's ``near``, a tuple for each peak there within reach of the largest: its
    samples, the largest of them the peak followed as the gains move (the solver bounds
    every sample instead of the kinked largest; the optimality check takes the peaks)."""

    objective: float
    report: ObjectiveValue | None
    constraints: list[ConstraintReport]
    held: dict[str, float] = field(default_factory=dict)
    pieces: list[ConstraintReport] | None = None
    objective_pieces: tuple[tuple[float, ...], ...] | None = None

    @property
    def solved(self) -> list[ConstraintReport]:
        """What the solver holds: the pieces, or the reports themselves."""
        return self.constraints if self.pieces is None else self.pieces

    @property
    def solved_objective(self) -> tuple[float, ...]:
        """What the solver bounds: every sample of the objective's pieces, or the objective."""
        if self.objective_pieces is None:
            return (self.objective,)
        return tuple(v for peak in self.objective_pieces for v in peak)

    @property
    def objective_peaks(self) -> tuple[float, ...]:
        """The objective's pieces as the optimality check takes them: each peak's largest
        sample, or the objective itself."""
        if self.objective_pieces is None:
            return (self.objective,)
        return tuple(max(peak) for peak in self.objective_pieces)


@dataclass(frozen=True)
class Evaluator:
    """A request's functions of the gains (see :meth:`Family.evaluator`) and its gain box
    (the request's bounds, the family's defaults for the others)."""

    bounds: dict[str, tuple[float, float]]
    evaluate: Callable[[dict[str, float]], Evaluation]


class Family(abc.ABC):
    """One family of plant and controller (see the module's docstring: the guide)."""

    type: ClassVar[str]  # (so within this class, the builtin type is builtins.type)
    system: ClassVar[builtins.type[Request]]
    objectives: ClassVar[tuple[builtins.type[Request], ...]]
    objective_names: ClassVar[str]  # the objectives it takes, in words (for messages)
    natural_sizes: ClassVar[str]  # the natural sizes of its gains, in words
    bounds_doc: ClassVar[str] = ""  # its default gain bounds, in words
    region_doc: ClassVar[str] = ""  # its stability region, in words
    constraints: ClassVar[builtins.type[Request] | None] = None
    tune_fields: ClassVar[builtins.type[Request] | None] = None
    analyze_fields: ClassVar[builtins.type[Request] | None] = None
    region_fields: ClassVar[builtins.type[Request] | None] = None
    analysis_fields: ClassVar[builtins.type[Result] | None] = None
    region_result: ClassVar[builtins.type[Result] | None] = None

    @abc.abstractmethod
    def gains(self, system: Any) -> tuple[str, ...]:
        """The tunable gains of the system, in order."""

    @abc.abstractmethod
    def gain_scales(self, system: Any) -> dict[str, float]:
        """The natural size of every gain the system can have."""

    @abc.abstractmethod
    def time_unit(self, system: Any) -> float:
        """The family's own time unit, s."""

    def check_tune(self, request: TuneRequest) -> None:  # noqa: B027 - optional
        """Rules of the family's own for a tune request (raise ValueError)."""

    def check_analyze(self, request: AnalyzeRequest) -> None:  # noqa: B027 - optional
        """Rules of the family's own for an analyze request (raise ValueError)."""

    def check_region(self, request: StabilityRegionRequest) -> None:
        """Rules of the family's own for a stability-region request (raise ValueError)."""
        raise ValueError(f"system: no stability region for a {self.type} system")

    @abc.abstractmethod
    def tune(self, request: TuneRequest) -> TuneResult:
        """Optimal gains for the request, verified independently."""

    @abc.abstractmethod
    def analyze(self, request: AnalyzeRequest) -> AnalyzeResult:
        """The analysis and verification of given gains."""

    def region(self, request: StabilityRegionRequest) -> Result:
        """The stable set of the gains (families with ``region_result``)."""
        raise ValueError(f"no stability region for a {self.type} system")

    def panels(self, result: TuneResult | AnalyzeResult) -> list[Panel]:
        """Plot panels of the family's own for a result."""
        return []

    def controller(self, system: Any, gains: dict[str, float]) -> Any:
        """The controller at the gains as a ``control.TransferFunction``."""
        raise ValueError(f"a {self.type} system's controller is not one transfer function")

    def closed_loop(self, system: Any, gains: dict[str, float], pade_order: int | None) -> Any:
        """The closed loop at the gains as a python-control system."""
        raise ValueError(f"a {self.type} system's closed loop is not given as one system")

    @abc.abstractmethod
    def evaluator(self, request: TuneRequest, near: dict[str, float]) -> Evaluator:
        """The objective and the constraints of the request as functions of the gains, by
        the family's formulas, exact near the gains ``near``."""

    @abc.abstractmethod
    def example(self) -> dict[str, Any]:
        """A small tune request that tunes to a verified optimum."""
