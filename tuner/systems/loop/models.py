"""The loop family's request models: the plant (num/den, or zeros/poles/gain, and a dead
time), the controller's form, and its own constraints (Ms, Mt, Mks, the gain and phase
margins)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import control as ct
import numpy as np
from pydantic import Field, model_validator

from tuner.systems.loop.plant import Controller, Plant
from tuner.vocabulary import (
    SPREAD,
    BaseConstraints,
    Magnitude,
    NonNegative,
    Request,
    Signed,
    check_spread,
    check_time_unit,
    gain_margin_field,
    tagged,
)

__all__ = [
    "DIGITAL_T",
    "MAX_ORDER",
    "ControllerModel",
    "LoopConstraints",
    "LoopSystem",
    "PlantModel",
]

MAX_ORDER = 8  # of the plant's denominator
DIGITAL_T = (1e-3, 1.0)  # a digital controller's period, in units of the plant's time unit
Coefficients = Annotated[list[Signed], Field(min_length=1, max_length=MAX_ORDER + 1)]
Root = Annotated[list[Signed], Field(min_length=1, max_length=2)]  # [re] or [re, im]
Roots = Annotated[list[Signed | Root], Field(max_length=MAX_ORDER)]


class PlantModel(Request):
    """N(s)/D(s)·e^{-s·delay}: ``num``/``den`` in descending powers of s, or ``zeros``,
    ``poles`` and ``gain`` (k·∏(s - z)/∏(s - p); a complex root [re, im] stands for its
    conjugate pair). Proper; open-loop unstable and integrating plants are allowed."""

    num: Coefficients | None = Field(None, description="numerator N(s), descending powers")
    den: Coefficients | None = Field(
        None,
        description="denominator D(s), descending powers; its leading coefficient nonzero; "
        f"degree at most {MAX_ORDER}",
    )
    zeros: Roots | None = Field(None, description="zeros: numbers, or [re, im] for a pair")
    poles: Roots | None = Field(None, description="poles: numbers, or [re, im] for a pair")
    gain: Signed | None = Field(None, description="k of k·∏(s - z)/∏(s - p), nonzero")
    delay: NonNegative = Field(
        0.0, description=f"input dead time L, s: 0, or {SPREAD} of the plant's time constants"
    )

    @model_validator(mode="before")
    @classmethod
    def _from_python_control(cls, data: Any) -> Any:
        """From Python, the plant may be a python-control TransferFunction or StateSpace
        (SISO, continuous), alone or as ``{"model": it, "delay": L}``: its num and den."""
        if isinstance(data, ct.LTI):
            data = {"model": data}
        if not isinstance(data, dict) or "model" not in data:
            return data
        model, rest = data["model"], {k: v for k, v in data.items() if k != "model"}
        if not isinstance(model, ct.LTI):
            raise ValueError("plant.model: a python-control TransferFunction or StateSpace")
        if model.ninputs != 1 or model.noutputs != 1 or model.dt not in (0, None):
            raise ValueError("plant.model: one input, one output, continuous time (dt = 0)")
        tf = ct.tf(model)
        num, den = (np.atleast_1d(np.asarray(c[0][0], dtype=float)) for c in (tf.num, tf.den))
        # a state-space model's numerator carries rounding-level leading coefficients
        num = num[np.argmax(np.abs(num) > 1e-14 * np.max(np.abs(num))) :]
        return {"num": num.tolist(), "den": den.tolist(), **rest}

    @model_validator(mode="after")
    def _one_proper_form(self) -> PlantModel:
        by_polynomials = self.num is not None or self.den is not None
        by_roots = self.zeros is not None or self.poles is not None or self.gain is not None
        if by_polynomials == by_roots:
            raise ValueError("plant: give num and den, or zeros, poles and gain (one form)")
        if by_polynomials and (self.num is None or self.den is None):
            raise ValueError("plant: give both num and den")
        if by_roots and self.gain is None:
            raise ValueError("plant.gain: give the gain k with the zeros and poles")
        if by_roots and self.gain == 0:
            raise ValueError("plant.gain: must be nonzero")
        if self.den is not None and self.den[0] == 0:
            raise ValueError("plant.den: the leading coefficient must be nonzero")
        num, den = self.polynomials()
        if not np.all(np.isfinite(num + den)):
            raise ValueError("plant: its coefficients overflow double precision")
        if not any(num):
            raise ValueError("plant.num: all zero (no plant)")
        if len(num) - 1 - _leading_zeros(num) > len(den) - 1:
            raise ValueError(
                "plant: improper (the numerator's degree exceeds the denominator's); "
                "no controller of this form can be realised with it"
            )
        if len(den) - 1 > MAX_ORDER:
            raise ValueError(f"plant: the denominator's degree is at most {MAX_ORDER}")
        self._check_scales()
        return self

    def polynomials(self) -> tuple[list[float], list[float]]:
        """(num, den) in descending powers, whichever form was given."""
        if self.num is not None and self.den is not None:
            return [float(c) for c in self.num], [float(c) for c in self.den]
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused by the caller
            num = np.real(self.gain * np.poly(_expand(self.zeros or [])))  # type: ignore[operator]
            den = np.real(np.poly(_expand(self.poles or [])))
        return [float(c) for c in np.atleast_1d(num)], [float(c) for c in np.atleast_1d(den)]

    def _check_scales(self) -> None:
        """The time constants of the poles and zeros, and the delay, within MAX_SPREAD of each
        other; the plant's time unit within the window of double precision."""
        plant = self.plant()
        times = [1 / abs(r) for r in (*plant.poles, *plant.zeros) if abs(r) > 0]
        if self.delay:
            times.append(self.delay)
        if not times:
            return
        check_spread(
            "plant: the slowest time constant / the fastest",
            max(times) / min(times),
            "the plant's time constants and its delay",
        )
        check_time_unit("plant: its time unit", plant.time_unit)

    def plant(self) -> Plant:
        num, den = self.polynomials()
        return Plant(tuple(num), tuple(den), float(self.delay))


def _leading_zeros(p: list[float]) -> int:
    n = 0
    while n < len(p) - 1 and p[n] == 0:
        n += 1
    return n


def _expand(roots: list[float | list[float]]) -> list[complex]:
    """Roots as complex numbers, a pair [re, im] (im != 0) as both conjugates."""
    out: list[complex] = []
    for r in roots:
        if isinstance(r, list):
            re, im = (r[0], r[1]) if len(r) == 2 else (r[0], 0.0)
            out += [complex(re, im), complex(re, -im)] if im else [complex(re)]
        else:
            out.append(complex(r))
    return out


class ControllerModel(Request):
    """C(s) = kp + ki/s + kd·s/(Tf·s + 1) in parallel form: p, pi, pd or pid. ``Tf`` fixed when
    given; otherwise tuned with the other gains (then give a noise limit Mks or bounds on Tf,
    or take the default bounds [1e-2, 1]·the plant's time unit). With a sampling period
    ``T`` the controller is digital (tuner.systems.loop.sampled)."""

    form: Literal["p", "pi", "pd", "pid"] = Field("pid", description="which terms")
    Tf: Magnitude | None = Field(
        None,
        description="the derivative filter's time constant, s (pd and pid): fixed when given, "
        "tuned when not",
    )
    T: Magnitude | None = Field(
        None,
        description="sampling period, s: a digital controller behind a zero-order hold, "
        "discretised by backward differences, C(z) = kp + ki·T·z/(z - 1) + "
        "kd·(z - 1)/((Tf + T)·z - Tf) (the integral I_k = I_(k-1) + T·e_k, the filtered "
        "derivative D_k = (Tf·D_(k-1) + kd·(e_k - e_(k-1)))/(Tf + T)); the loop is computed "
        "exactly at the samples (the plant sampled with its hold, a delay of l whole periods "
        "as z^-l and its fraction by the modified z-transform). Fixed data, not a gain; "
        f"between {DIGITAL_T[0]:g} and {DIGITAL_T[1]:g} times the plant's time unit τ; "
        "omitted: a continuous controller",
    )

    @model_validator(mode="after")
    def _filter_fits(self) -> ControllerModel:
        if self.Tf is not None and self.form in ("p", "pi"):
            raise ValueError(f"controller.Tf: a {self.form} controller has no derivative filter")
        return self


class LoopSystem(Request):
    """Any linear plant with an input dead time under a PID-family controller, unity
    feedback; the load enters at the plant input."""

    model_config = tagged("type")

    type: Literal["loop"] = "loop"
    plant: PlantModel
    controller: ControllerModel = Field(ControllerModel(), description="the controller's form")

    @model_validator(mode="after")
    def _filter_scale(self) -> LoopSystem:
        Tf = self.controller.Tf
        if Tf is not None:
            check_spread(
                "controller.Tf / the plant's time unit",
                Tf / self.plant.plant().time_unit,
                "the filter's time constant and the plant's",
            )
        if self.controller.T is not None:
            _check_period(self.plant.plant(), self.controller.T)
        return self

    def gains(self) -> tuple[str, ...]:
        """The tuned gains of its form."""
        form = self.controller.form
        names = ["kp"] + (["ki"] if "i" in form else []) + (["kd"] if "d" in form else [])
        if "d" in form and self.controller.Tf is None:
            names.append("Tf")
        return tuple(names)

    def controller_of(self, gains: dict[str, float]) -> Controller:
        """The controller with these gains (a fixed Tf the system's own)."""
        Tf = self.controller.Tf if self.controller.Tf is not None else gains.get("Tf", 0.0)
        return Controller(
            kp=gains.get("kp", 0.0), ki=gains.get("ki", 0.0), kd=gains.get("kd", 0.0), Tf=Tf
        )


def _check_period(plant: Plant, T: float) -> None:
    """A sampling period on the plant's time scale, and a plant the sampled loop is
    defined for (strictly proper: a direct feedthrough would close an algebraic loop through
    the sampler)."""
    unit = plant.time_unit
    lo, hi = DIGITAL_T
    if not lo * unit * (1 - 1e-9) <= T <= hi * unit * (1 + 1e-9):
        raise ValueError(
            f"controller.T = {T:g} s: the sampling period must lie within [{lo:g}, {hi:g}] "
            f"times the plant's time unit τ = {unit:.4g} s (a longer period sees a plant that "
            "has settled within one period; a shorter one needs more periods than the "
            "simulation of the objective takes)"
        )
    if len(plant.num) >= len(plant.den):
        raise ValueError(
            "controller.T: a digital controller needs a strictly proper plant (a direct "
            "feedthrough closes an algebraic loop through the sampler)"
        )


class LoopConstraints(BaseConstraints):
    """The loop family's own constraints; each holds at the true peak (e^{-jωL} exact)."""

    Ms: Magnitude | None = Field(
        None, description="loop: largest |S(jω)| = 1/|1 + L(jω)| (robustness); Ms < 1 is infeasible"
    )
    Mt: Magnitude | None = Field(None, description="loop: largest |T(jω)| = |L/(1 + L)|")
    Mks: Magnitude | None = Field(
        None, description="loop: largest |C(jω)·S(jω)| (the noise gain to the control signal)"
    )
    gain_margin_min: float | None = gain_margin_field()
    phase_margin_min: float | None = Field(
        None, gt=0, lt=90, description="loop: least phase margin, degrees"
    )
