"""The loop family's request models: the plant (num/den, or zeros/poles/gain, and a dead
time), the controller's form, and its own constraints (Ms, Mt, Mks, the gain and phase
margins)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import control as ct
import numpy as np
from pydantic import Field, model_validator

from tuner.criteria import poly_add, poly_mul
from tuner.systems.loop.plant import AnyController, Controller, Plant, Rational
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
    "MAX_CONTROLLER_ORDER",
    "MAX_ORDER",
    "ControllerModel",
    "LoopConstraints",
    "LoopSystem",
    "PlantModel",
]

MAX_ORDER = 8  # of the plant's denominator
DIGITAL_T = (1e-3, 1.0)  # a digital controller's period, in units of the plant's time unit
MAX_CONTROLLER_ORDER = 4  # of a fixed-order controller's denominator
Degree = Annotated[int, Field(ge=0, le=MAX_CONTROLLER_ORDER)]
Weight = Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)]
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
    """The controller's structure, acting on the error e = r - y unless weighted:

    - ``p``, ``pi``, ``pd``, ``pid``: kp + ki/s + kd·s/(Tf·s + 1) in parallel form. ``Tf``
      fixed when given; otherwise tuned with the other gains (then give a noise limit Mks or
      bounds on Tf, or take the default bounds [1e-2, 1]·the plant's time unit). Set-point
      weights ``b`` (proportional; pi, pid) and ``c`` (derivative; pid) make it a 2-DOF PID,
      u = kp·(b·r - y) + ki/s·(r - y) + kd·s/(Tf·s + 1)·(c·r - y): each fixed (a number) or
      ``"tuned"`` (a gain, default bounds [0, 1]); absent, 1. They change only the response
      to the set point, never the feedback loop (its roots, Ms, Mt, margins, load response).
    - ``leadlag``: k·(T·s + 1)/(alpha·T·s + 1) (alpha < 1 a lead, > 1 a lag), with
      ``integral`` an integral term ki/s added in parallel (as in the PID: a load step's IE
      is 1/ki). Gains k, T, alpha (and ki).
    - ``fixed``: Nc(s)/Dc(s) of the given ``degrees`` [deg Nc, deg Dc] (proper: deg Nc <=
      deg Dc), Dc monic; its coefficients the gains: n0 ... n_m (Nc's, of s^0 ... s^m) and
      d0 ... d_(n-1) (Dc's below its leading 1). With ``integral``, Dc = s·(...): d0 = 0.

    With a sampling period ``T`` a p, pi, pd or pid controller is digital
    (tuner.systems.loop.sampled).
    """

    form: Literal["p", "pi", "pd", "pid", "leadlag", "fixed"] = Field(
        "pid", description="the structure: p, pi, pd, pid (parallel form), leadlag or fixed"
    )
    Tf: Magnitude | None = Field(
        None,
        description="the derivative filter's time constant, s (pd and pid): fixed when given, "
        "tuned when not",
    )
    b: Weight | Literal["tuned"] | None = Field(
        None,
        description="set-point weight of the proportional term (pi, pid): a number "
        '(fixed) or "tuned"; absent, 1 (the error)',
    )
    c: Weight | Literal["tuned"] | None = Field(
        None,
        description="set-point weight of the derivative term (pid): a number (fixed) or "
        '"tuned"; absent, 1 (the error)',
    )
    integral: bool | None = Field(
        None, description="leadlag and fixed: with integral action (a pole at s = 0); default false"
    )
    degrees: tuple[Degree, Degree] | None = Field(
        None,
        description="fixed: [deg Nc, deg Dc], deg Nc <= deg Dc, 1 <= deg Dc <= "
        f"{MAX_CONTROLLER_ORDER}",
    )
    T: Magnitude | None = Field(
        None,
        description="sampling period, s: a digital controller behind a zero-order hold, "
        "discretised by backward differences, C(z) = kp + ki·T·z/(z - 1) + "
        "kd·(z - 1)/((Tf + T)·z - Tf) (the integral I_k = I_(k-1) + T·e_k, the filtered "
        "derivative D_k = (Tf·D_(k-1) + kd·(e_k - e_(k-1)))/(Tf + T)); the loop is computed "
        "exactly at the samples (the plant sampled with its hold, a delay of l whole periods "
        "as z^-l and its fraction by the modified z-transform). p, pi, pd and pid without "
        "set-point weights. Fixed data, not a gain (a lead-lag's gain T is another thing); "
        f"between {DIGITAL_T[0]:g} and {DIGITAL_T[1]:g} times the plant's time unit τ; "
        "omitted: a continuous controller",
    )

    @model_validator(mode="after")
    def _fields_fit(self) -> ControllerModel:
        form = self.form
        if self.Tf is not None and form not in ("pd", "pid"):
            raise ValueError(f"controller.Tf: a {form} controller has no derivative filter")
        if self.b is not None and form not in ("pi", "pid"):
            raise ValueError(
                "controller.b: set-point weights are for pi and pid controllers (without "
                f"integral action a weight b != 1 leaves a set-point offset); not for {form}"
            )
        if self.c is not None and form != "pid":
            raise ValueError(
                f"controller.c: weights the derivative term; a {form} controller has none"
            )
        if self.integral is not None and self.pid:
            raise ValueError(
                f'controller.integral: of "leadlag" and "fixed"; a {form} controller has '
                "integral action by its form (pi, pid)"
            )
        if self.T is not None and (not self.pid or self.weights):
            raise ValueError(
                "controller.T: a digital controller is of the PID family (p, pi, pd, pid) "
                f"without set-point weights; not {form}"
                + (" with weights" if self.pid else "")
                + " (the lead-lag's time constant is the gain T in bounds or gains)"
            )
        if (self.degrees is not None) != (form == "fixed"):
            raise ValueError(
                'controller.degrees: give [deg Nc, deg Dc] with form "fixed" (and only then)'
            )
        if self.degrees is not None:
            m, n = self.degrees
            if not 1 <= n <= MAX_CONTROLLER_ORDER:
                raise ValueError(
                    f"controller.degrees: deg Dc = {n} is not within 1 ... {MAX_CONTROLLER_ORDER}"
                )
            if m > n:
                raise ValueError(
                    f"controller.degrees: deg Nc = {m} > deg Dc = {n} is improper (no "
                    "controller can realise it)"
                )
        return self

    # --- the structure's gains ---------------------------------------------------------

    @property
    def pid(self) -> bool:
        """Of the PID family (p, pi, pd, pid, weighted or not)."""
        return self.form in ("p", "pi", "pd", "pid")

    @property
    def integral_action(self) -> bool:
        """Whether C(s) has a pole at s = 0."""
        return "i" in self.form if self.pid else bool(self.integral)

    @property
    def weights(self) -> tuple[str, ...]:
        """The set-point weights of a 2-DOF PID (fixed or tuned)."""
        return tuple(n for n in ("b", "c") if getattr(self, n) is not None)

    def gains(self) -> tuple[str, ...]:
        """The tuned gains, in order."""
        form = self.form
        if form == "leadlag":
            return ("k", "T", "alpha", *(("ki",) if self.integral else ()))
        if form == "fixed":
            m, n = self.degrees or (0, 0)
            first = 1 if self.integral else 0
            return (*(f"n{j}" for j in range(m + 1)), *(f"d{j}" for j in range(first, n)))
        names = ["kp"] + (["ki"] if "i" in form else []) + (["kd"] if "d" in form else [])
        if "d" in form and self.Tf is None:
            names.append("Tf")
        return (*names, *(n for n in self.weights if getattr(self, n) == "tuned"))

    def time_power(self, name: str) -> int:
        """p of a gain's value in the plant's time unit τ: its scaled value is physical·τ^p
        (a coefficient of s^j of a fixed-order controller of deg Dc = n: n - j)."""
        if name[0] in "nd" and name[1:].isdigit():
            return (self.degrees or (0, 0))[1] - int(name[1:])
        return {"ki": 1, "kd": -1, "Tf": -1, "T": -1}.get(name, 0)

    def kind(self, name: str) -> Literal["gain", "log", "plain"]:
        """How the optimiser holds a gain: over the loop's natural gain ("gain": kp, ki, kd,
        k, a numerator's coefficients), by its logarithm ("log": the time constants and
        alpha, positive) or as it is ("plain": weights, a denominator's coefficients)."""
        if name in ("Tf", "T", "alpha"):
            return "log"
        if name in ("b", "c") or (name[0] == "d" and name[1:].isdigit()):
            return "plain"
        return "gain"

    def fixed_values(self, unit: float = 1.0) -> dict[str, float]:
        """The values the structure fixes that are not gains (a fixed Tf in units of
        ``unit``, fixed weights, and 1 for absent ones)."""
        out: dict[str, float] = {}
        if self.pid:
            for n in ("b", "c"):
                w = getattr(self, n)
                if w != "tuned":
                    out[n] = 1.0 if w is None else float(w)
            if self.Tf is not None:
                out["Tf"] = self.Tf / unit
        return out

    def polynomials(self, g: dict[str, Any]) -> tuple[list[Any], list[Any]]:
        """(Nc, Dc) of the feedback C(s) in the gains ``g`` (with the fixed values; generic:
        floats or CasADi expressions), descending powers."""
        if self.form == "leadlag":
            lead_T = g["alpha"] * g["T"]
            num: list[Any] = [g["k"] * g["T"], g["k"]]
            den: list[Any] = [lead_T, 1.0]
            if self.integral:
                num = poly_add(poly_mul(num, [1.0, 0.0]), poly_mul([g["ki"]], den))
                den = poly_mul(den, [1.0, 0.0])
            return num, den
        if self.form == "fixed":
            m, n = self.degrees or (0, 0)
            num = [g[f"n{j}"] for j in range(m, -1, -1)]
            den = [1.0, *(g.get(f"d{j}", 0.0) for j in range(n - 1, -1, -1))]
            return num, den
        form = self.form
        lag: list[Any] = [g["Tf"], 1.0] if "d" in form else [1.0]
        num = poly_mul([g["kp"]], lag)
        den = list(lag)
        if "i" in form:
            num = poly_add(poly_mul(num, [1.0, 0.0]), poly_mul([g["ki"]], lag))
            den = poly_mul(den, [1.0, 0.0])
        if "d" in form:
            num = poly_add(num, [g["kd"], 0.0, 0.0] if "i" in form else [g["kd"], 0.0])
        return num, den

    def integral_gain(self, g: dict[str, Any]) -> Any:
        """lim s·C(s) as s -> 0 (with integral action): a load step's IE is its inverse."""
        if "ki" in g:
            return g["ki"]
        num, den = self.polynomials(g)
        return num[-1] / den[-2]

    def controller(self, g: dict[str, float]) -> AnyController:
        """The controller at the gains ``g`` (with the fixed values)."""
        if self.pid:
            return Controller(
                kp=g.get("kp", 0.0),
                ki=g.get("ki", 0.0),
                kd=g.get("kd", 0.0),
                Tf=g.get("Tf", 0.0),
                b=g.get("b", 1.0),
                c=g.get("c", 1.0),
            )
        num, den = self.polynomials(g)
        return Rational(tuple(float(v) for v in num), tuple(float(v) for v in den))

    @property
    def base_form(self) -> str:
        """The PID-family form whose rule-based designs and stabilising search seed this
        structure: its own; a lead-lag's P or PI; a fixed-order controller's richest PID
        form that fits its degrees."""
        if self.pid:
            return self.form
        if self.form == "leadlag":
            return "pi" if self.integral else "p"
        m, n = self.degrees or (0, 0)
        if self.integral:
            return "pid" if m >= 2 and n >= 2 else "pi"
        return "pd" if m >= 1 else "p"

    def from_pid(
        self, c: Controller, unit: float, start: bool = False
    ) -> tuple[dict[str, float], bool] | None:
        """A PID-family design of ``base_form`` in this structure's gains, and whether it is
        the same controller (a lead-lag with alpha = 1 is k, plus ki/s; a fixed-order
        controller whose degrees exceed the design's takes extra poles at -20/τ, τ =
        ``unit``); None where the degrees cannot hold it. As a ``start``, a lead-lag is a
        lead, alpha = 0.5 and T = τ/2: at alpha = 1 its T has no effect, a flat direction
        that leaves the optimiser adrift."""
        if self.pid:
            values = {"kp": c.kp, "ki": c.ki, "kd": c.kd, "Tf": c.Tf, "b": 1.0, "c": 1.0}
            return {n: values[n] for n in self.gains()}, True
        if self.form == "leadlag":
            g = {"k": c.kp, "T": unit, "alpha": 1.0, "ki": c.ki}
            if start:
                g |= {"T": unit / 2, "alpha": 0.5}
            return {n: g[n] for n in self.gains()}, not start
        m, n = self.degrees or (0, 0)
        num, den = np.array(c.num, dtype=float), np.array(c.den, dtype=float)
        if len(num) - 1 > m or len(den) - 1 > n:
            return None
        exact = len(den) - 1 == n
        while len(den) - 1 < n:  # fast extra poles: nearly the same loop
            den = np.polymul(den, [0.05 * unit, 1.0])
        num, den = num / den[0], den / den[0]
        g = {f"n{j}": float(v) for j, v in enumerate(num[::-1])}
        g |= {f"n{j}": 0.0 for j in range(len(num), m + 1)}
        g |= {f"d{j}": float(v) for j, v in enumerate(den[::-1][:-1])}
        return {k: g[k] for k in self.gains()}, exact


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
        """The tuned gains of its controller's structure."""
        return self.controller.gains()

    def controller_of(self, gains: dict[str, float]) -> AnyController:
        """The controller with these gains (a fixed Tf and fixed weights the system's own)."""
        return self.controller.controller(self.controller.fixed_values() | gains)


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
