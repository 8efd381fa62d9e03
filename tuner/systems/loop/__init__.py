"""The general loop: any proper linear plant with an input dead time (stable, integrating or
unstable) under a P, PI, PD or PID controller in parallel form (a 2-DOF PID with set-point
weights), a lead-lag or a fixed-order controller, tuned for the IAE, ISE, ITAE or IE of a
load or set-point step under the robustness limits engineers use (Ms, Mt, Mks, the
oscillation index, gain and phase margins, a stability degree), beside the AMIGO and SIMC
rules."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import control as ct

from tuner.family import Evaluator, Family, Panel
from tuner.systems.loop import blocks, digital, plots, tuning
from tuner.systems.loop.models import LoopConstraints, LoopSystem
from tuner.vocabulary import AnalyzeResult, StepErrorObjective, TuneResult

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, TuneRequest

__all__ = ["FAMILY", "Loop"]


class Loop(Family):
    type = "loop"
    system = LoopSystem
    objectives = (StepErrorObjective,)
    objective_names = '"iae", "ise", "itae" (of a load or set-point step) or "ie" (load)'
    natural_sizes = (
        "the loop: kp 1/|P(j/τ)| (τ the plant's time unit: its delay plus the time constants "
        "of its poles and zeros), ki that over τ, kd that times τ, Tf τ; set-point weights 1; "
        "a lead-lag's k as kp, T τ, alpha 1; a fixed-order controller's coefficient of s^j "
        "τ^(j - deg Dc), its numerator's times 1/|P(j/τ)|"
    )
    bounds_doc = (
        "the loop: kp, ki, kd (a lead-lag's k, ki) within 100 times their natural sizes (or "
        "the AMIGO/SIMC gains where larger) on the sign of those designs (0 included), a "
        "tuned Tf within [1e-2, 1]·τ, tuned set-point weights within [0, 1], a lead-lag's T "
        "within [1e-2, 1e2]·τ and alpha within [0.05, 20], a fixed-order controller's "
        "numerator within ±100 times its natural sizes and its denominator within [0, 100] "
        "times them"
    )
    constraints = LoopConstraints

    def gains(self, system: Any) -> tuple[str, ...]:
        return cast(LoopSystem, system).gains()

    def gain_scales(self, system: Any) -> dict[str, float]:
        return tuning.natural_sizes(cast(LoopSystem, system))

    def time_unit(self, system: Any) -> float:
        return cast(LoopSystem, system).plant.plant().time_unit

    def check_tune(self, request: TuneRequest) -> None:
        system = cast(LoopSystem, request.system)
        _check_objective(system, request.objective, tuned=True)
        _check_positive(system, {n: lo for n, (lo, _) in request.bounds.items()}, "bounds")

    def check_analyze(self, request: AnalyzeRequest) -> None:
        system = cast(LoopSystem, request.system)
        if request.objective is not None:
            _check_objective(system, request.objective, tuned=False)
        _check_positive(system, dict(request.gains), "gains")

    def tune(self, request: TuneRequest) -> TuneResult:
        if cast(LoopSystem, request.system).controller.T is not None:
            return digital.tune(request)
        return tuning.tune(request)

    def analyze(self, request: AnalyzeRequest) -> AnalyzeResult:
        if cast(LoopSystem, request.system).controller.T is not None:
            return digital.analyze(request)
        return tuning.analyze(request)

    def evaluator(self, request: TuneRequest, near: dict[str, float]) -> Evaluator:
        if cast(LoopSystem, request.system).controller.T is not None:
            return digital.evaluator(request, near)
        return tuning.evaluator(request, near)

    def panels(self, result: TuneResult | AnalyzeResult) -> list[Panel]:
        return plots.panels(result)

    def controller(self, system: Any, gains: dict[str, float]) -> Any:
        """The feedback C(s) (a 2-DOF PID's from the output; set-point weights aside), or
        for a digital controller C(z) with its period as dt."""
        loop = cast(LoopSystem, system)
        if loop.controller.T is not None:
            d = digital.controller_of(loop, gains)
            return ct.tf(list(d.num), list(d.den), dt=d.T)
        c = loop.controller_of(gains)
        return ct.tf(list(c.num), list(c.den))

    def closed_loop(self, system: Any, gains: dict[str, float], pade_order: int | None) -> Any:
        """T = C·P/(1 + C·P) from the set point to the output (a 2-DOF PID's
        C_r·P/(1 + C·P)); with a dead time only on request, through a Padé approximation of
        ``pade_order``. With a digital controller, the sampled loop at its period, exact
        (ZOH, the delay as z^-l and its fraction by the modified z-transform; ``pade_order``
        unused)."""
        loop = cast(LoopSystem, system)
        if loop.controller.T is not None:
            from tuner.systems.loop.digital_verification import digital_blocks

            return digital_blocks(loop, gains).closed()
        plant = loop.plant.plant()
        P = ct.tf(list(plant.num), list(plant.den))
        if plant.delay:
            if pade_order is None:
                raise ValueError(
                    f"the plant's dead time {plant.delay:g} has no exact rational form: give "
                    "pade_order for a Padé approximation of it"
                )
            P = P * ct.tf(*ct.pade(plant.delay, pade_order))
        C = self.controller(system, gains)
        setpoint = blocks.blocks(plant, loop.controller_of(gains)).setpoint
        if setpoint is None:
            return ct.feedback(C * P, 1)
        return ct.feedback(P, C) * (C + setpoint)

    def example(self) -> dict[str, Any]:
        return {
            "system": {
                "type": "loop",
                "plant": {"num": [1.0], "den": [1.0, 1.0], "delay": 1.0},
                "controller": {"form": "pid", "Tf": 0.05},
            },
            "objective": {"name": "iae", "input": "load"},
            "constraints": {"Ms": 1.4},
            "bounds": {"kp": [0, 5], "ki": [0, 5], "kd": [0, 2]},
        }


def _check_positive(system: LoopSystem, values: dict[str, float], field: str) -> None:
    """The time constants (Tf, a lead-lag's T) and alpha are positive: at 0 the controller
    is improper, below it unstable."""
    model = system.controller
    for name, value in values.items():
        if model.kind(name) == "log" and not value > 0:
            raise ValueError(
                f"{field}.{name}: must be > 0, not {value:g} (a time constant or ratio)"
            )


def _check_objective(system: LoopSystem, objective: Any, tuned: bool) -> None:
    """An integral of an error that vanishes: the IE of a load step needs integral action;
    without it the error of a step must still settle at 0. Tuned set-point weights need a
    set-point objective (nothing else depends on them)."""
    o = cast(StepErrorObjective, objective)
    model = system.controller
    form = model.form
    plant = system.plant.plant()
    step = o.input or "load"
    weights = [n for n in model.weights if getattr(model, n) == "tuned"]
    if tuned and weights and step != "setpoint":
        raise ValueError(
            f"controller.{weights[0]}: a tuned set-point weight changes only the set-point "
            f'response; tune it for a set-point objective (objective.input "setpoint") or fix it'
        )
    if o.name == "ie":
        if step != "load":
            raise ValueError('objective: "ie" is of the load step (input "load")')
        if not model.integral_action:
            raise ValueError(
                f'objective: "ie" is 1/ki of the load step; a {form} controller without '
                "integral action has no ki"
                + ("" if model.pid else " (give controller.integral: true)")
            )
        return
    if model.integral_action:
        return
    # e(∞) = -P(0)/(1 + C(0)·P(0)) of a load step, 1/(1 + C(0)·P(0)) of a set-point step
    differentiating = plant.num[-1] == 0.0
    settles = differentiating if step == "load" else bool(plant.integrators)
    if not settles:
        raise ValueError(
            f"objective: without integral action the error of a {step} step settles at a "
            f"nonzero offset, so its {o.name.upper()} grows without bound; "
            + (
                "choose a pi or pid controller"
                if model.pid
                else "give controller.integral: true (integral action)"
            )
        )


FAMILY = Loop()
