"""Seed 001: two- and three-loop control of an unstable third-order object (a magnetic
bearing): gains k_nd, k_n, T_nd, k_dif (and T_u), tuned for the ISE or ITAE of the step
error under a stability degree, the oscillation index and a control-effort limit, beside
the article's closed-form design; its stability region is that of eq. 3."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

from tuner.family import Evaluator, Family
from tuner.systems.unstable import loops, region, tuning
from tuner.systems.unstable.models import (
    UnstableConstraints,
    UnstableObjectSystem,
    UnstableRegionFields,
    UnstableRegionResult,
    UnstableTuneFields,
)
from tuner.systems.unstable.verification import unstable_loops
from tuner.vocabulary import (
    MAX_GAIN_RATIO,
    AnalyzeResult,
    Result,
    StepErrorObjective,
    TuneResult,
    check_gains,
    power_of_ten,
)

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, StabilityRegionRequest, TuneRequest

__all__ = ["FAMILY", "Unstable"]


class Unstable(Family):
    type = "unstable_object"
    system = UnstableObjectSystem
    objectives = (StepErrorObjective,)
    objective_names = '"ise" or "itae" (of the set-point step)'
    natural_sizes = (
        "the unstable object: k_nd and k_n 1/sqrt(k_oy·k_oc), k_dif a0^(1/3)/sqrt(k_oy·k_oc), "
        "T_nd and T_u a0^(1/3)"
    )
    constraints = UnstableConstraints
    tune_fields = UnstableTuneFields
    region_doc = (
        "The unstable object: the two-loop system's (k_nd, k_n) plane for given T_nd and "
        "k_dif (eq. 3), and T_u.gr of eq. 12 at a point (k_nd, k_n) when one is given."
    )
    region_fields = UnstableRegionFields
    region_result = UnstableRegionResult

    def gains(self, system: Any) -> tuple[str, ...]:
        return loops.gain_names(system.loops)

    def gain_scales(self, system: Any) -> dict[str, float]:
        return loops.gain_scales(system.a0, system.k_oy, system.k_oc)

    def time_unit(self, system: Any) -> float:
        return float(system.a0 ** (1.0 / 3.0))

    def check_tune(self, request: TuneRequest) -> None:
        s = cast(UnstableObjectSystem, request.system)
        _check_objective(request.objective)
        self._check_u_max(s, cast(UnstableConstraints, request.constraints))
        paper = cast(UnstableTuneFields, request).paper
        if paper.k is not None:
            check_gains(self.gain_scales(s), "paper.k", {"k_nd": (paper.k,)})
        for gain in self.gains(s):
            if gain in request.bounds and request.bounds[gain][0] < 0:
                raise ValueError(f"bounds: {gain} must be >= 0")
        if cast(UnstableConstraints, request.constraints).u_max is not None and (
            s.loops == 2 and s.T_f == 0
        ):
            raise ValueError(
                "constraints.u_max: with two loops and an ideal PD regulator (T_f = 0) a "
                "set-point step makes u an impulse k_nd·k_n·T_nd·δ(t), so no peak limit "
                "can hold; give the derivative filter T_f > 0"
            )
        if not {"k_nd", "k_n"} <= set(request.bounds):
            raise ValueError(
                "bounds: give k_nd and k_n for the unstable object: its continuous model "
                "sets no upper limit on them"
            )

    def check_analyze(self, request: AnalyzeRequest) -> None:
        s = cast(UnstableObjectSystem, request.system)
        if request.objective is not None:
            _check_objective(request.objective)
        self._check_u_max(s, cast(UnstableConstraints, request.constraints))

    @staticmethod
    def _check_u_max(system: UnstableObjectSystem, c: UnstableConstraints) -> None:
        """u_max within MAX_GAIN_RATIO of the natural control size 1/(k_oy*k_oc)."""
        if c.u_max is None:
            return
        natural = 1.0 / (system.k_oy * system.k_oc)
        ratio = c.u_max / natural
        if not 1 / MAX_GAIN_RATIO <= ratio <= MAX_GAIN_RATIO:
            raise ValueError(
                f"constraints.u_max is {ratio:.3g} times the natural control size "
                f"1/(k_oy·k_oc) = {natural:.3g}; it may differ by at most a factor "
                f"{power_of_ten(MAX_GAIN_RATIO)}"
            )

    def check_region(self, request: StabilityRegionRequest) -> None:
        fields = cast(UnstableRegionFields, request)
        s = cast(UnstableObjectSystem, request.system)
        if fields.T_nd is None or fields.k_dif is None:
            raise ValueError("give T_nd and k_dif: the region is drawn for fixed values")
        if (fields.k_nd is None) != (fields.k_n is None):
            raise ValueError("give both k_nd and k_n to locate a point, or neither")
        if s.T_f:
            raise ValueError(
                "system.T_f: the region of eq. 3 and T_u.gr are for the ideal PD regulator "
                "(T_f = 0)"
            )
        scales = self.gain_scales(s)
        named = {
            "k_nd_range": "k_nd",
            "k_n_range": "k_n",
            "k_nd": "k_nd",
            "k_n": "k_n",
            "T_nd": "T_nd",
            "k_dif": "k_dif",
        }
        for field, gain in named.items():
            value = getattr(fields, field)
            if value is not None:
                values = tuple(value) if isinstance(value, tuple) else (value,)
                check_gains(scales, field, {gain: values})

    def tune(self, request: TuneRequest) -> TuneResult:
        return tuning.tune(request)

    def evaluator(self, request: TuneRequest, near: dict[str, float]) -> Evaluator:
        return tuning.evaluator(request, near)

    def analyze(self, request: AnalyzeRequest) -> AnalyzeResult:
        return tuning.analyze(request)

    def region(self, request: StabilityRegionRequest) -> Result:
        return region.stability_region(request)

    def closed_loop(self, system: Any, gains: dict[str, float], pade_order: int | None) -> Any:
        """The verification's Fig. 1 (Fig. 2 with T_u) from its blocks: inputs x_set (and,
        with two loops, x_set'), outputs x and the regulator's u."""
        return unstable_loops(loops.object_of(cast(UnstableObjectSystem, system)), gains)

    def example(self) -> dict[str, Any]:
        bearing = {"a0": 5e-8, "a1": 1e-5, "a2": -0.005, "k_oy": 5e-6, "k_oc": 1e4, "loops": 2}
        return {
            "system": {"type": "unstable_object", **bearing},
            "objective": {"name": "ise"},
            "constraints": {"M_d": 1.2, "eta": 100.0},
            "bounds": {"k_nd": [0.0, 32.0], "k_n": [0.0, 32.0]},
            "options": {"series": True},
        }


def _check_objective(objective: StepErrorObjective) -> None:
    """The ISE or ITAE of the normalised set-point error over all time."""
    if objective.name not in ("ise", "itae"):
        raise ValueError(
            f'objective: the unstable object takes "ise" or "itae", not {objective.name!r}'
        )
    if objective.input not in (None, "setpoint"):
        raise ValueError("objective.input: the unstable object's objective is of a set-point step")
    if objective.horizon is not None:
        raise ValueError(
            "objective.horizon: the unstable object's integrals are over all time (exact)"
        )


FAMILY = Unstable()
