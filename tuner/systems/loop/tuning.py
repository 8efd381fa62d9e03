"""Tuning and analysis of the loop family: the rule-based designs (AMIGO, SIMC) as starts and
baselines, the exchange solves of the NLP from them, the exact check of every end point
(rightmost roots, true peaks, margins, the objective simulated), the optimum's
verification, and the reports."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from scipy.optimize import minimize

from tuner.family import Evaluation, Evaluator
from tuner.reports import (
    after_verification,
    bound_reports,
    followed_peak_report,
    found_message,
    no_gains,
)
from tuner.solver import exchange, stability_margins
from tuner.systems.loop import frequency as fr
from tuner.systems.loop import rules
from tuner.systems.loop import simulation as sim
from tuner.systems.loop.formulation import (
    MAX_TRACKED,
    TRACK_FRACTION,
    Limits,
    LoopFormulation,
    scaled,
    variable,
)
from tuner.systems.loop.models import ControllerModel, LoopConstraints, LoopSystem
from tuner.systems.loop.plant import Controller, Plant
from tuner.systems.loop.roots import certified_roots, characteristic
from tuner.systems.loop.verification import LoopClaims, verify_loop
from tuner.vocabulary import (
    AnalyzeResult,
    ConstraintReport,
    ObjectiveValue,
    PaperResult,
    Pole,
    SolverStats,
    StepErrorObjective,
    TuneResult,
    Verification,
)

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, TuneRequest

__all__ = [
    "Design",
    "analyze",
    "default_bounds",
    "evaluate",
    "evaluator",
    "natural_sizes",
    "tune",
]

LIMIT_RTOL = 1e-6  # a design meets a limit within this (relative)
BOX = 1e2  # default bounds: this many times each gain's natural size
TF_BOX = (1e-2, 1.0)  # a tuned Tf's default bounds, in units of the plant's time unit
LEAD_LAG_T = (1e-2, 1e2)  # a lead-lag's T, in units of the plant's time unit
ALPHA_BOX = (0.05, 20.0)  # its alpha: a lead's high-frequency gain at most 20 times k (65°)
WEIGHT_BOX = (0.0, 1.0)  # tuned set-point weights
AGREE_RTOL = 1e-5
MAX_GRIDS = 3  # the objective's grid refined (and the NLP solved again) at most this often
GRID_RTOL = 1e-5  # a solve's grid is kept where the end point's own agrees this well
# ... and no NLP is built on a grid longer than this: an end point that needs more (a loop
# whose fast and slow modes lie far apart) keeps its solve, and the verification judges it
NLP_MAX_STEPS = 2**15
# the objective's grid: its step halved until the objective moves by less than this, which
# leaves it within about a fifteenth of that (the verifier's probe resolves 1e-7)
OBJECTIVE_RTOL = 1e-5
STABILISE_TF = 0.05  # the filter of the starts and of the stabilising search, in units of τ
STABILISE_EVALS = 400  # the search's evaluations of the rightmost root
STABILISED = -0.05  # ... it stops at this rightmost real part (in units of 1/τ)
# a plant pole this many times slower than the rest of the plant (its delay and other time
# constants): a set-point optimum is sought on its cancellation before the starts
LAG_DOMINANT = 20.0
HELD_SHARE = 0.5  # ... and the first solve there on such a plant spends at most this share
# once a solve has converged to gains that meet every limit, the search leaves this share of
# the budget to the answer's verification, where it has one (a stiff PID's takes seconds)
VERIFY_RESERVE = 0.25


def natural_sizes(system: LoopSystem) -> dict[str, float]:
    """The natural size of each gain: kp 1/|P(j/τ)|, ki that over τ, kd that times τ, Tf τ
    (a PID's, whatever its form); set-point weights 1; a lead-lag's k as kp, T τ, alpha 1;
    a fixed-order controller's coefficient of s^j τ^(j - deg Dc), its numerator's times
    1/|P(j/τ)|."""
    s = scaled(system.plant.plant())
    model = system.controller
    names = ("kp", "ki", "kd", "Tf", *model.weights) if model.pid else model.gains()
    return {
        n: (s.gain if model.kind(n) == "gain" else 1.0) * s.unit ** -model.time_power(n)
        for n in names
    }


def _base(system: LoopSystem) -> LoopSystem:
    """The system under the PID-family form that seeds its structure (its own, without
    set-point weights: they leave the loop alone)."""
    model = system.controller
    Tf = model.Tf if model.pid else None
    return LoopSystem(plant=system.plant, controller=ControllerModel(form=model.base_form, Tf=Tf))


def _mapped(
    system: LoopSystem, c: Controller, start: bool = False
) -> tuple[dict[str, float], bool] | None:
    """A PID-family design in the system's gains (as a start: ``from_pid``'s), and whether it
    is the same controller."""
    return system.controller.from_pid(c, system.plant.plant().time_unit, start)


def side(system: LoopSystem, deadline: float = math.inf) -> tuple[float, dict[str, float] | None]:
    """The sign of the gains and, where no rule-based design covers the plant, a stabilising
    point: the rules' sign where one covers it, else the sign (that of the plant's static
    gain, or of its velocity gain when integrating, tried first) on which a search finds
    gains that stabilise the loop (searching until ``deadline``, a ``time.monotonic()``
    instant)."""
    plant = system.plant.plant()
    for b in rules.baselines(plant, system.controller.base_form):
        if b.controller is not None and b.controller.kp:
            return math.copysign(1.0, b.controller.kp), None
    small = complex(plant.rational(1e-6 / plant.time_unit)).real
    first = math.copysign(1.0, small) if small else 1.0
    for sign in (first, -first):
        found = _stabilised(_base(system), sign, deadline)
        if found is not None:
            return sign, found
    return first, None


def _stabilised(system: LoopSystem, sign: float, deadline: float) -> dict[str, float] | None:
    """Gains of this sign that stabilise the loop, or None: Nelder–Mead on the rightmost
    root's real part over the gains' log-magnitudes, from their natural sizes (ki a tenth,
    kd a fifth: a strong derivative through a delay destabilises) and then kp three times
    larger or smaller (the abscissa has local minima); none after ``deadline``."""
    sizes = natural_sizes(system)
    magnitudes = [n for n in system.gains() if n != "Tf"]
    fixed = {"Tf": STABILISE_TF * sizes["Tf"]} if "Tf" in system.gains() else {}
    first = {"ki": math.log(0.1), "kd": math.log(0.2)}
    start = np.array([first.get(n, 0.0) for n in magnitudes])
    kp = np.array([n == "kp" for n in magnitudes], dtype=float)

    def gains_of(u: np.ndarray) -> dict[str, float]:
        return {
            n: sign * sizes[n] * math.exp(float(v)) for n, v in zip(magnitudes, u, strict=True)
        } | fixed

    def abscissa(u: np.ndarray) -> float:
        if np.max(np.abs(u)) > math.log(BOX):
            return math.inf
        return _abscissa(system, gains_of(u)) * sizes["Tf"]

    def stop(intermediate_result: Any) -> None:  # (SciPy passes the result by this name)
        if intermediate_result.fun < STABILISED or time.monotonic() >= deadline:
            raise StopIteration

    for shift in (0.0, math.log(3.0), -math.log(3.0)):
        if time.monotonic() >= deadline:
            break
        res = minimize(
            abscissa,
            start + shift * kp,
            method="Nelder-Mead",
            callback=stop,
            options={"maxfev": STABILISE_EVALS},
        )
        if res.fun < 0:
            return gains_of(res.x)
    return None


def _abscissa(system: LoopSystem, gains: dict[str, float]) -> float:
    """The loop's spectral abscissa (inf where its stability cannot be decided)."""
    P, Q, L = characteristic(system.plant.plant(), system.controller_of(gains))
    return certified_roots(P, Q, L, 1)[1]


def default_bounds(
    system: LoopSystem, given: dict[str, tuple[float, float]], sign: float
) -> dict[str, tuple[float, float]]:
    """Each gain within BOX times its natural size, or times the rule-based designs' gain
    where that is larger (a lag-dominant plant's best gains lie far above its natural
    sizes), on the side of ``sign`` (0 included); a fixed-order controller's numerator
    within that on either side, its denominator's coefficients non-negative (the necessary
    condition for stable poles). A tuned Tf within TF_BOX times the plant's time unit, a
    lead-lag's T within LEAD_LAG_T of it and its alpha within ALPHA_BOX, set-point weights
    within WEIGHT_BOX."""
    model = system.controller
    sizes = dict(natural_sizes(system))
    for b in rules.baselines(system.plant.plant(), model.base_form):
        mapped = _mapped(system, b.controller) if b.controller is not None else None
        for name, value in (mapped[0] if mapped else {}).items():
            if model.kind(name) == "gain":
                sizes[name] = max(sizes[name], abs(value))
    boxes = {"Tf": TF_BOX, "T": LEAD_LAG_T, "alpha": ALPHA_BOX}
    out = {}
    for name in system.gains():
        if name in given:
            out[name] = given[name]
        elif name in boxes:
            out[name] = (boxes[name][0] * sizes[name], boxes[name][1] * sizes[name])
        elif name in ("b", "c"):
            out[name] = WEIGHT_BOX
        elif model.form == "fixed":
            low = 0.0 if name.startswith("d") else -BOX * sizes[name]
            out[name] = (low, BOX * sizes[name])
        else:
            end = sign * BOX * sizes[name]
            out[name] = (min(0.0, end), max(0.0, end))
    return out


def optimality_sizes(system: LoopSystem, gains: dict[str, float]) -> dict[str, float]:
    """The steps of the optimality check: each gain's own size, its natural size at 0."""
    natural = natural_sizes(system)
    return {n: abs(v) or natural[n] for n, v in gains.items()}


@dataclass(frozen=True)
class Design:
    """A design with its exact values (the optimiser's formulas): the objective, the
    rightmost roots, the peaks of |S|, |T|, |C·S| and |T|/|T(0)|, the margins."""

    gains: dict[str, float]
    objective: float
    roots: tuple[complex, ...]
    peaks: dict[str, tuple[float, float]]  # kind -> (value, frequency)
    margins: fr.Margins
    abscissa: float  # the rightmost root's real part or a neutral loop's chains (inf: unknown)
    converged: bool = False
    origin: str = ""

    @property
    def degree(self) -> float:
        return -self.abscissa

    @property
    def stable(self) -> bool:
        return self.abscissa < 0


def _objective_value(
    system: LoopSystem,
    gains: dict[str, float],
    objective: StepErrorObjective,
    grid: sim.Grid | None,
) -> float:
    """The objective of the loop: its simulation on the grid, or 1/ki (lim s·C(s)) for the
    IE of a load step."""
    model = system.controller
    if objective.name == "ie":
        return 1.0 / abs(float(model.integral_gain(model.fixed_values() | gains)))
    assert grid is not None
    r = sim.response_on(
        system.plant.plant(),
        system.controller_of(gains),
        _input(objective),  # type: ignore[arg-type]
        grid,
    )
    return sim.objectives(r.t, r.e, r.de)[objective.name]


def evaluate(
    system: LoopSystem,
    gains: dict[str, float],
    objective: StepErrorObjective | None,
    grid: sim.Grid | None,
    only: LoopConstraints | None = None,
) -> Design:
    """The exact values of a design (the objective inf when the loop is unstable); with
    ``only``, just the peaks and margins it limits."""
    plant = system.plant.plant()
    c = system.controller_of(gains)
    P, Q, L = characteristic(plant, c)
    roots, abscissa = certified_roots(P, Q, L, 6, time_unit=plant.time_unit)
    stable = abscissa < 0
    peaks: dict[str, tuple[float, float]] = {}
    margins = fr.Margins(math.nan, math.nan, math.nan, math.nan)
    value = math.inf
    limits = None if only is None else _limits(only)
    if stable:
        for kind in ("S", "T", "CS"):
            if limits is None or limits[kind] is not None or (kind == "T" and limits["Md"]):
                peaks[kind] = fr.peaks(plant, c, kind)[0]
        if "T" in peaks:
            at_0 = fr.closed_loop(plant, c, np.array([1e-9 / plant.time_unit]))["T"][0]
            peaks["Md"] = (peaks["T"][0] / abs(complex(at_0)), peaks["T"][1])
        if only is None or only.gain_margin_min is not None or only.phase_margin_min is not None:
            margins = fr.margins(plant, c)
        if objective is not None:
            value = _objective_value(system, gains, objective, grid)
    return Design(dict(gains), value, tuple(complex(r) for r in roots), peaks, margins, abscissa)


def _input(objective: StepErrorObjective) -> str:
    return objective.input or "load"


def _limits(c: LoopConstraints) -> dict[str, float | None]:
    return {"S": c.Ms, "T": c.Mt, "CS": c.Mks, "Md": c.M_d}


def meets(design: Design, c: LoopConstraints, bounds: dict[str, tuple[float, float]]) -> bool:
    """Whether a design meets every constraint (stability with its degree, the peaks, the
    margins, the box), by the exact values."""
    if design.degree <= c.eta:
        return False
    for kind, limit in _limits(c).items():
        if limit is not None and design.peaks[kind][0] > limit * (1 + LIMIT_RTOL):
            return False
    m = design.margins
    if c.gain_margin_min is not None and m.gain < c.gain_margin_min * (1 - LIMIT_RTOL):
        return False
    if c.phase_margin_min is not None and m.phase < c.phase_margin_min * (1 - LIMIT_RTOL):
        return False
    return all(lo <= design.gains[n] <= hi for n, (lo, hi) in bounds.items())


_NAMES = {"S": "Ms", "T": "Mt", "CS": "Mks", "Md": "oscillation index M"}
_DESCRIPTIONS = {
    "S": "max|S(jω)| = max 1/|1 + L(jω)| <= Ms, at the true peak (e^{-jωL} exact)",
    "T": "max|T(jω)| <= Mt, at the true peak",
    "CS": "max|C(jω)·S(jω)| <= Mks (the noise gain), at the true peak",
    "Md": "max|T(jω)|/|T(0)| <= M_d, at the true peak",
}


def reports(
    system: LoopSystem,
    design: Design,
    c: LoopConstraints,
    bounds: dict[str, tuple[float, float]],
    margin: float,
) -> list[ConstraintReport]:
    """Every constraint at the design: the stability degree (the rightmost root of the
    quasi-polynomial), each peak and margin that is limited, and the bounds."""
    held = f"; held >= η + {margin:.3g} 1/s" if margin else ""
    out = [
        ConstraintReport(
            name="stability degree",
            value=design.degree if math.isfinite(design.degree) else None,
            limit=c.eta,
            satisfied=design.degree > c.eta,
            active=design.degree - c.eta <= 1e-4 * c.eta + 2 * margin,
            description="-Re of the rightmost root of D·Dc + N·Nc·e^{-sL} > η" + held,
            sense=">=",
        )
    ]
    return (
        out
        + limit_reports(design, c, _DESCRIPTIONS, "")
        + bound_reports(design.gains, bounds, natural_sizes(system))
    )


def limit_reports(
    design: Any, c: LoopConstraints, descriptions: dict[str, str], where: str
) -> list[ConstraintReport]:
    """Each limited peak and margin of a design (continuous or digital: its ``peaks`` and
    ``margins``), ``where`` naming where the margins are taken (after their limit)."""
    out = []
    for kind, limit in _limits(c).items():
        if limit is None:
            continue
        value = design.peaks[kind][0] if design.peaks else math.inf
        out.append(
            ConstraintReport(
                name=_NAMES[kind],
                value=value if math.isfinite(value) else None,
                limit=limit,
                satisfied=value <= limit * (1 + LIMIT_RTOL),
                active=math.isfinite(value) and value >= limit * (1 - 1e-5),
                description=descriptions[kind],
                sense="<=",
            )
        )
    for name, value, limit, unit in (
        ("gain margin", design.margins.gain, c.gain_margin_min, ""),
        ("phase margin", design.margins.phase, c.phase_margin_min, "°"),
    ):
        if limit is None:
            continue
        out.append(
            ConstraintReport(
                name=name,
                value=value if math.isfinite(value) else None,
                limit=limit,
                satisfied=value >= limit * (1 - LIMIT_RTOL),
                active=math.isfinite(value) and value <= limit * (1 + 1e-5),
                description=f"{name} >= {limit:g}{unit}{where} (the least over its crossovers)",
                sense=">=",
            )
        )
    return out


def forms(model: ControllerModel, gains: dict[str, float]) -> dict[str, dict[str, float]]:
    """Other forms of the design: a PID's standard form K, Ti, Td and Tf of
    K·(1 + 1/(Ti·s) + Td·s/(Tf·s + 1)) (Ti inf without integral action; Tf the tuned or the
    request's fixed one; its set-point weights b and c); a lead-lag's zero and pole and its
    largest phase lead (negative: lag), degrees, at ω = 1/(T·sqrt(alpha))."""
    g = model.fixed_values() | gains
    if model.form == "leadlag":
        T, alpha = g["T"], g["alpha"]
        return {
            "lead_lag": {
                "zero": -1.0 / T,
                "pole": -1.0 / (alpha * T),
                "phase": math.degrees(math.asin((1.0 - alpha) / (1.0 + alpha))),
                "at": 1.0 / (T * math.sqrt(alpha)),
            }
        }
    if not model.pid:
        return {}
    K = g.get("kp", 0.0)
    out = {"K": K, "Ti": K / g["ki"] if g.get("ki") else math.inf}
    if "d" in model.form:
        out["Td"] = g["kd"] / K if K else math.inf
        out["Tf"] = g["Tf"]
    out |= {n: g[n] for n in model.weights}
    return {"standard": out}


def _objective_report(objective: StepErrorObjective, value: float) -> ObjectiveValue:
    name = f"{objective.name} ({_input(objective)} step)"
    return ObjectiveValue(name=name, value=value if math.isfinite(value) else None)


def _starts(
    system: LoopSystem,
    bounds: dict[str, tuple[float, float]],
    sign: float,
    stabilised: dict[str, float] | None,
    start: dict[str, float] | None,
) -> dict[str, dict[str, float]]:
    """The request's own start, the rule-based designs that cover the plant (or the search's
    stabilising point), then points of a coarse scan, clipped into the box; those that
    stabilise the loop. The designs are of the structure's PID-family form (``base_form``),
    in its gains (``ControllerModel.from_pid``)."""
    plant = system.plant.plant()
    base = _base(system)
    out: dict[str, dict[str, float]] = {}
    if start is not None:
        out["the given start (options.start)"] = _clip(dict(start), bounds)
    designs: dict[str, Controller] = {}
    for b in rules.baselines(plant, base.controller.form):
        if b.controller is not None:
            designs[b.name] = b.controller
    if stabilised is not None:
        designs["the stabilising search's point"] = cast(Controller, base.controller_of(stabilised))
    sizes = natural_sizes(base)
    for factor in (0.3, 1.0):
        for ti in (3.0, 10.0):
            g = {"kp": sign * factor * sizes["kp"], "ki": sign * factor * sizes["ki"] / ti}
            g |= {"kd": sign * factor * sizes["kd"] * 0.2, "Tf": STABILISE_TF * sizes["Tf"]}
            name = f"a point of the scan (kp {factor:g}·natural, Ti {ti:g}·τ)"
            designs[name] = cast(Controller, base.controller_of({n: g[n] for n in base.gains()}))
    for name, c in designs.items():
        mapped = _mapped(system, c, start=True)
        if mapped is not None:
            out[name] = _clip(mapped[0], bounds)
    return {name: g for name, g in out.items() if _abscissa(system, g) < 0}


def _agree(end: Design, other: Design) -> bool:
    """The two end points' objectives within AGREE_RTOL (of the other's)."""
    return abs(end.objective - other.objective) <= AGREE_RTOL * abs(other.objective)


def _clip(g: dict[str, float], bounds: dict[str, tuple[float, float]]) -> dict[str, float]:
    return {n: float(np.clip(v, *bounds[n])) for n, v in g.items()}


def _infeasibility(system: LoopSystem, c: LoopConstraints) -> str:
    """An exact reason no gains can meet the limits, when there is one."""
    plant = system.plant.plant()
    strictly_proper = len(plant.num) < len(plant.den)
    integral = system.controller.integral_action
    if c.Ms is not None and c.Ms < 1 and strictly_proper:
        return "Ms < 1 can never hold: |S(jω)| -> 1 as ω -> ∞ for a strictly proper loop"
    if c.Mt is not None and c.Mt < 1 and (integral or plant.integrators):
        return "Mt < 1 can never hold: |T(0)| = 1 with integral action"
    if c.M_d is not None and c.M_d < 1:
        return "M_d < 1 can never hold: M >= |T(0)|/|T(0)| = 1"
    return _interpolation(plant, c, integral or bool(plant.integrators))


def _interpolation(plant: Plant, c: LoopConstraints, unit_dc: bool) -> str:
    """The bounds every stabilising controller obeys (S = 0 at a right-half-plane pole p of
    the plant, T = 0 at a right-half-plane zero z): Ms >= ∏|z + p̄|/|z - p| over the poles,
    for each zero, and Mt >= |e^{pL}|·∏|p + z̄|/|p - z| over the zeros, for each pole
    (Skogestad & Postlethwaite, Multivariable Feedback Control, §5.9)."""
    poles = [p for p in plant.poles if p.real > 0]
    zeros = [z for z in plant.zeros if z.real > 0]

    def apart(a: complex, b: complex) -> float:
        return max(abs(a - b), 1e-300)  # a zero on a pole: an unstable mode hidden, no bound

    ms = max(
        (math.prod(abs(z + p.conjugate()) / apart(z, p) for p in poles) for z in zeros),
        default=1.0,
    )
    mt = max(
        (
            math.exp(p.real * plant.delay)
            * math.prod(abs(p + z.conjugate()) / apart(p, z) for z in zeros)
            for p in poles
        ),
        default=0.0,
    )
    if c.Ms is not None and c.Ms < ms:
        return (
            f"Ms < {ms:.6g} can never hold: the plant's right-half-plane zeros and poles bound "
            "max|S| from below (interpolation: S = 1 at a zero)"
        )
    if c.Mt is not None and c.Mt < mt:
        return (
            f"Mt < {mt:.6g} can never hold: the plant's right-half-plane poles (with its delay "
            "and zeros) bound max|T| from below (interpolation: T = 1 at a pole)"
        )
    if c.M_d is not None and unit_dc and c.M_d < mt:
        return (
            f"M_d < {mt:.6g} can never hold: with |T(0)| = 1 the oscillation index is at least "
            "max|T|, which the plant's right-half-plane poles bound from below"
        )
    return ""


def _violations(design: Design, c: LoopConstraints) -> dict[str, tuple[float, float]]:
    """The limits a stable design misses: name -> (value, limit)."""
    out = {}
    if design.degree <= c.eta:
        out["stability degree"] = (design.degree, c.eta)
    for kind, limit in _limits(c).items():
        if limit is not None and design.peaks[kind][0] > limit * (1 + LIMIT_RTOL):
            out[_NAMES[kind]] = (design.peaks[kind][0], limit)
    m = design.margins
    if c.gain_margin_min is not None and m.gain < c.gain_margin_min * (1 - LIMIT_RTOL):
        out["gain margin"] = (m.gain, c.gain_margin_min)
    if c.phase_margin_min is not None and m.phase < c.phase_margin_min * (1 - LIMIT_RTOL):
        out["phase margin"] = (m.phase, c.phase_margin_min)
    return out


def _short_of(reached: list[Design], c: LoopConstraints, started: bool) -> str:
    """Why no gains were found: no stabilising start, or how far the nearest point reached
    stays from the limits (not a proof that none meets them)."""
    if not started:
        return (
            "no stabilising gains were found to start from (the rules do not cover the plant "
            "and the search for a stabilising point failed; a richer controller form may "
            "stabilise it)"
        )
    stable = [d for d in reached if d.stable]
    if not stable:
        return "no start reached a stable point that meets every constraint"

    def shortfall(d: Design) -> float:
        return max((abs(v / lim - 1) for v, lim in _violations(d, c).values()), default=0.0)

    nearest = _violations(min(stable, key=shortfall), c)
    said = ", ".join(f"{n} {v:.4g} (limit {lim:g})" for n, (v, lim) in nearest.items())
    return (
        "no start reached a point that meets every constraint; the nearest point reached has "
        f"{said} (a local search: the limits may still be met elsewhere)"
    )


class _Tuning:
    def __init__(self, request: TuneRequest) -> None:
        self.deadline = time.monotonic() + request.options.max_wall_time
        self.request = request
        self.system = cast(LoopSystem, request.system)
        self.c = cast(LoopConstraints, request.constraints)
        self.objective = cast(StepErrorObjective, request.objective)
        self.plant = self.system.plant.plant()
        self.loop = scaled(self.plant)
        self.sign, self.stabilised = side(self.system, self.deadline)
        self.bounds = default_bounds(self.system, dict(request.bounds), self.sign)
        self.margin_scaled = stability_margins(self.c.eta * self.loop.unit)[0]
        self.margin = self.margin_scaled / self.loop.unit  # the same in the plant's time
        self.rounds = self.iterations = 0
        self.grid: sim.Grid | None = None  # the objective's grid of the last end point
        self.grids: dict[tuple[Any, ...], sim.Grid] = {}

    def formulation(
        self, start: dict[str, float], grid: sim.Grid | None, zero_on: float | None = None
    ) -> LoopFormulation:
        s, sys = self.loop, self.system
        tuned = sys.gains()
        lo = [self._x(n, self.bounds[n][0]) for n in tuned]
        hi = [self._x(n, self.bounds[n][1]) for n in tuned]
        limits = Limits(
            degree=self.c.eta * s.unit + self.margin_scaled,
            Ms=self.c.Ms,
            Mt=self.c.Mt,
            Mks=None if self.c.Mks is None else self.c.Mks / s.gain,
            M_d=self.c.M_d,
            gain_margin=self.c.gain_margin_min,
            phase_margin=self.c.phase_margin_min,
        )
        scaled_grid = None if grid is None else replace(grid, step=grid.step / s.unit)
        form = LoopFormulation(
            s,
            sys.controller,
            tuned,
            sys.controller.fixed_values(s.unit),
            self.objective.name,
            _input(self.objective),
            limits,
            np.array(lo),
            np.array(hi),
            scaled_grid,
            zero_on=None if zero_on is None else zero_on * s.unit,
        )
        if grid is not None:
            value = _objective_value(sys, start, self.objective, grid)
            form.J0 = value / self._objective_unit()
        return form

    def _objective_unit(self) -> float:
        """The objective of the scaled loop times this is the physical one (each integral
        over time: one factor of τ, ITAE's t·dt two)."""
        tau = self.loop.unit
        return tau**2 if self.objective.name == "itae" else tau

    def _x(self, name: str, value: float) -> float:
        model = self.system.controller
        return variable(model, self.loop, name, self.loop.gains_of({name: value}, model)[name])

    def gains_of(self, form: LoopFormulation, x: np.ndarray) -> dict[str, float]:
        g = {n: float(v) for n, v in form.gains_of_x(x).items() if n in self.system.gains()}
        return self.loop.physical(g, self.system.controller)

    def grid_for(
        self, gains: dict[str, float], deadline: float = math.inf, cancelled: float | None = None
    ) -> sim.Grid | None:
        """The objective's grid at the gains (once per gains: a rule's design is also a
        start), its search stopped at ``deadline`` (sim.OutOfTimeError). With the
        controller's zero held on the plant's pole ``cancelled``, the search for the
        horizon starts from the rest of the plant's time unit: the pole's mode is absent,
        and on a lag-dominant plant the horizon of its decay is a hundred times the loop's."""
        if self.objective.name == "ie":
            return None
        rest = None if cancelled is None else self.plant.time_unit - 1 / abs(cancelled)
        unit = rest if rest is not None and rest > 0 else None
        key = (*sorted(gains.items()), unit)
        if key not in self.grids:
            self.grids[key] = sim.grid(
                self.plant,
                self.system.controller_of(gains),
                _input(self.objective),  # type: ignore[arg-type]
                self.objective.horizon,
                rtol=OBJECTIVE_RTOL,
                accurate=(self.objective.name,),
                deadline=deadline,
                unit=unit,
            )
        return self.grids[key]

    def objective_on(self, gains: dict[str, float], grid: sim.Grid | None) -> float:
        return _objective_value(self.system, gains, self.objective, grid)

    def solve_from(
        self,
        name: str,
        start: dict[str, float],
        zero_on: float | None = None,
        deadline: float | None = None,
        grids: int = MAX_GRIDS,
    ) -> Design | None:
        """One exchange run from a start, on the grid of the previous end point (the first:
        the start's own). The end point's own grid then gives its objective; where that
        differs from the solve's by more than GRID_RTOL, or where the solve stopped short of
        convergence, the NLP is solved again on it from there (at most ``grids`` solves).
        Past the deadline, the end point's objective is the one on the solve's grid (its own
        grid's search, dozens of simulations of a stiff loop, would overrun the budget); the
        deadline is the tune's unless ``deadline`` is given."""
        until = self.deadline if deadline is None else deadline
        if self.objective.name == "ie":
            grid = None
        else:
            try:
                if zero_on is None:
                    grid = self.grid or self.grid_for(start, until)
                else:
                    grid = self.grid_for(start, until, zero_on)
            except (ValueError, sim.OutOfTimeError):
                return None  # the start's error does not settle, or no time is left
        design = None
        for _ in range(grids):
            form = self.formulation(start, grid, zero_on)
            if not math.isfinite(form.J0):
                return design
            x0 = form.x_of_gains(self.loop.gains_of(start, self.system.controller))
            out = exchange(form, x0, until)
            self.rounds += out.rounds
            self.iterations += out.iterations
            gains = self.gains_of(form, out.x)
            try:
                end_grid, spent = self.grid_for(gains, until, zero_on), False
            except sim.OutOfTimeError:
                end_grid, spent = grid, True
            except ValueError:
                return design  # the end point is unstable or does not settle
            previous = design
            design = evaluate(self.system, gains, self.objective, end_grid)
            design = replace(design, converged=out.converged, origin=name)
            if grid is None or end_grid is None or out.timed_out or spent:
                return design
            if not out.converged and gains == start:  # the solve got nowhere
                return design
            if (
                not out.converged
                and previous is not None
                and design.objective >= previous.objective * (1 - GRID_RTOL)
            ):  # nor did another round: a kink of the objective holds the solves
                return min(previous, design, key=lambda d: d.objective)
            if end_grid.count > NLP_MAX_STEPS:  # the solve's own grid stands
                return design
            if out.converged:
                on_grid = self.objective_on(gains, grid)
                if abs(on_grid - design.objective) <= GRID_RTOL * design.objective:
                    if zero_on is None:  # (a free start's own grid must show the pole)
                        self.grid = grid
                    return design
            # a solve that stopped short (its iterations spent far from the start, whose grid
            # need not resolve the loop there) goes on from its end point on that point's
            # grid, as a converged one whose grid was too coarse does
            grid, start = end_grid, gains
        return design

    def run(self) -> TuneResult:
        t0 = time.perf_counter()
        paper: PaperResult | None = None
        reason = _infeasibility(self.system, self.c)
        baselines, designs = self.baselines()
        # a rule-based design that meets every limit is a candidate as it is
        candidates = [d for d in designs if meets(d, self.c, self.bounds)]
        starts = (
            {}
            if reason
            else _starts(
                self.system, self.bounds, self.sign, self.stabilised, self.request.options.start
            )
        )
        tried = 0
        reached = list(designs)
        ends: list[Design] = []  # the local solves' end points that meet every limit
        pole = self.pole_to_hold()
        held: Design | None = None  # the solve with the controller's zero on that pole
        held_check: Verification | None = None  # its verification as an optimum
        held_seconds = 0.0  # (its time is the verification's)
        first = next(iter(starts.items()), None)
        if pole is not None and first is not None and self.lag_dominant(pole):
            # a lag-dominant plant's set-point optimum most often cancels its pole; the
            # solve there gets a share of the budget, so that a start is still tried where
            # that solve ends away from the limits
            share = HELD_SHARE * max(self.deadline - time.monotonic(), 0.0)
            held, held_check, held_seconds = self.held_solve(
                f"{first[0]}'s start", first[1], pole, math.inf, time.monotonic() + share
            )
        hold_left = held is None  # one solve on the cancellation that reaches it, at most
        if held is not None:
            reached.append(held)
            candidates.append(held)
        options = self.request.options
        reserve = VERIFY_RESERVE * options.max_wall_time if options.verify else 0.0
        until = self.deadline  # the search's end: the deadline less the reserve, once needed
        for name, start in starts.items():
            if any(d.converged and d is not held for d in candidates):  # (held: verified)
                until = self.deadline - reserve
            if time.monotonic() >= until or tried >= options.starts:
                break
            tried += 1
            known = held if held is not None and held.converged else None  # verified there
            if known is not None:
                # with an optimum on the cancellation verified, a start gets one solve: where
                # it stops short there and is no better, the solve on the cancellation from
                # its end (below) goes on from there; where it is better, it goes on itself
                end = self.solve_from(name, start, deadline=until, grids=1)
                if end is not None and end.objective < known.objective * (1 - AGREE_RTOL):
                    more = self.solve_from(name, end.gains, deadline=until, grids=MAX_GRIDS - 1)
                    end = more or end
            else:
                end = self.solve_from(name, start, deadline=until)
            if end is not None:
                reached.append(end)
                if meets(end, self.c, self.bounds):
                    candidates.append(end)
                    ends.append(end)
            if len(self._agreeing(candidates)) >= 2 or len(self._agreeing(ends, False)) >= 2:
                break  # two local solves reached the same optimum, or stopped at one point
            if known is not None and end in ends and _agree(end, known):
                break  # a start stopped short at the verified optimum on the cancellation
            if end is None or pole is None or not (hold_left or known is not None):
                continue
            if end.converged and (known is None or end.objective <= known.objective):
                continue
            # a start that stopped short near a set-point optimum: there the zero often
            # cancels the plant's slow pole, a kink of the objective no smooth solve
            # settles on; on the cancellation the problem is smooth again. Once an end
            # there is verified, the solve there from each start that stopped short, or
            # converged to a worse local optimum, is the second local solve that agrees
            # with it, or is verified where it is better
            hold_left = False
            if known is not None:
                bar = known.objective * (1 - AGREE_RTOL)
            else:
                bar = min((e.objective for e in ends), default=math.inf) * (1 + GRID_RTOL)
            again, check, seconds = self.held_solve(
                f"{end.origin}'s end", end.gains, pole, bar, until
            )
            if again is None:
                continue
            reached.append(again)
            candidates.append(again)  # (a local optimum: the starts go on until two agree)
            if known is not None and _agree(again, known):
                break
            if known is None or again.converged:
                held, held_check, held_seconds = again, check, seconds
        # the budget ran out before two converged solves agreed: whatever the best point
        # found turns out to be, more time would have tried more starts
        short_of_time = time.monotonic() >= until and len(self._agreeing(candidates)) < 2
        stats = dict(
            starts=tried,
            starts_converged=sum(d.converged for d in candidates),
            starts_agreed=0,
            exchange_rounds=self.rounds,
            iterations=self.iterations,
            solve_time=time.perf_counter() - t0,
        )
        if not candidates:
            if reason:
                status, message = "infeasible", reason
            elif time.monotonic() >= self.deadline:
                status, message = (
                    "timeout",
                    "the time budget ran out before a start met the constraints",
                )
            else:
                status, message = "failed", _short_of(reached, self.c, bool(starts))
            result = no_gains(self.system.type, status, message, paper, stats)
            return result.model_copy(update={"baselines": baselines})
        best = min(candidates, key=lambda d: d.objective)
        converged = [d for d in candidates if d.converged]
        if converged:  # a point no solve certified wins only by more than the grids' accuracy
            best_converged = min(converged, key=lambda d: d.objective)
            if best_converged.objective <= best.objective * (1 + GRID_RTOL):
                best = best_converged
        # IPOPT cannot meet its tolerance at a kink of the objective (a near pole-zero
        # cancellation leaves a slow mode of tiny residue, whose sign flips the error's
        # tail): starts that stop there together are claimed optimal, and the verifier's
        # first-order condition (Goldstein's, at a kink) decides
        stalled = self._agreeing(ends, False)
        kink = not best.converged and len(stalled) >= 2 and best in stalled
        stats["starts_agreed"] = len(stalled) if kink else len(self._agreeing(candidates))
        constraint_reports = reports(self.system, best, self.c, self.bounds, self.margin)
        t1 = time.perf_counter()
        verification = None
        if best is held and held.converged:
            verification = held_check
        elif options.verify:
            claims = self.claims(best, optimal=best.converged or kink, margin=self.margin)
            verification = verify_loop(self.system, best.gains, claims, options)
        stats["solve_time"] = t1 - t0 - held_seconds
        status, message = "optimal", found_message("gains", constraint_reports)
        if kink and verification is not None and verification.passed:
            message += (
                f"; {len(stalled)} local solves stopped short of IPOPT's tolerance at these "
                "gains, a kink of the objective, where the verifier's first-order test holds"
            )
        elif best is held and held.converged:
            message += (
                f"; the controller's zero cancels the plant's pole at {pole:.6g}, a kink of "
                "the objective: optimal on the cancellation and, by the verifier's "
                "first-order test, beside it"
            )
        elif not best.converged:
            status = "timeout" if time.monotonic() >= until else "failed"
            message = (
                f"no local solve converged to a certified optimum; the gains are {best.origin}: "
                "the best point found that meets every constraint"
            )
        status, message = after_verification(status, message, verification)
        if status == "failed" and short_of_time:
            status = "timeout"
            message = f"the time budget ran out before two converged solves agreed: {message}"
        return TuneResult(
            success=status == "optimal",
            status=status,
            message=message,
            system=self.system.type,
            gains=best.gains,
            objective=_objective_report(self.objective, best.objective),
            constraints=constraint_reports,
            paper=None,
            verification=verification,
            solver=SolverStats(**stats, verify_time=time.perf_counter() - t1 + held_seconds),
            baselines=baselines,
            forms=forms(self.system.controller, best.gains),
        )

    def held_solve(
        self,
        origin: str,
        gains: dict[str, float],
        pole: float,
        bar: float,
        deadline: float,
    ) -> tuple[Design | None, Verification | None, float]:
        """The solve from the gains moved onto the pole with the controller's zero held
        there (smooth, where a set-point objective has a kink), stopped at ``deadline``,
        verified as an optimum where it converged no worse than
        ``bar``: (its end, or None where it has none that meets every limit; the
        verification; its seconds). Unverified, or failing, the end is an admissible point
        and no more (not converged)."""
        on_pole = self.on_pole(gains, pole)
        if on_pole is None or time.monotonic() >= deadline:
            return None, None, 0.0
        origin += f" with the zero held on the plant's pole at {pole:.6g}"
        held = self.solve_from(origin, on_pole, zero_on=pole, deadline=deadline)
        if held is None or not meets(held, self.c, self.bounds):
            return None, None, 0.0
        check, seconds = None, 0.0
        if (
            held.converged and self.request.options.verify and held.objective <= bar
        ):  # optimal on the cancellation: whether beside it too, the verifier decides
            clock = time.perf_counter()
            claims = self.claims(held, optimal=True, margin=self.margin)
            check = verify_loop(self.system, held.gains, claims, self.request.options)
            seconds = time.perf_counter() - clock
        if check is None or not check.passed:
            held = replace(held, converged=False)
        return held, check, seconds

    def lag_dominant(self, pole: float) -> bool:
        """The pole's time constant at least LAG_DOMINANT times the rest of the plant's."""
        own = 1.0 / abs(pole)
        return own >= LAG_DOMINANT * (self.plant.time_unit - own)

    def pole_to_hold(self) -> float | None:
        """The plant's slowest real stable pole, where a PID's zero may sit at the optimum
        of a set-point IAE or ITAE, at a kink of |e| (None: no such pole, no integral gain
        to move, or a smooth objective: the ISE's e² has no kink there)."""
        model = self.system.controller
        if (
            _input(self.objective) != "setpoint"
            or self.objective.name not in ("iae", "itae")
            or not model.pid
            or "ki" not in model.gains()
        ):
            return None
        poles = self.plant.poles
        real = [float(p.real) for p in poles if abs(p.imag) <= 1e-9 * abs(p) and p.real < 0]
        return max(real, default=None)

    def on_pole(self, gains: dict[str, float], pole: float) -> dict[str, float] | None:
        """The gains with ki moved to put a zero of the controller on the pole (the
        numerator is affine in a nonzero ki), or None where that ki leaves the box."""
        ki = gains["ki"]
        if ki <= 0:
            return None

        def numerator(value: float) -> float:
            controller = self.system.controller_of(gains | {"ki": value})
            return float(np.polyval(controller.num, pole))

        slope = (numerator(2 * ki) - numerator(ki)) / ki  # per unit of ki
        if slope == 0:
            return None
        on_pole = ki - numerator(ki) / slope
        lo, hi = self.bounds["ki"]
        return gains | {"ki": on_pole} if lo < on_pole <= hi else None

    @staticmethod
    def _agreeing(candidates: list[Design], converged: bool = True) -> list[Design]:
        """The converged end points (or those that stopped short) within AGREE_RTOL of the
        best of them."""
        pool = [d for d in candidates if d.converged == converged]
        if not pool:
            return []
        best = min(d.objective for d in pool)
        return [d for d in pool if d.objective - best <= AGREE_RTOL * abs(best)]

    def claims(self, design: Design, optimal: bool, margin: float) -> LoopClaims:
        return LoopClaims(
            objective=self.objective,
            value=design.objective,
            roots=design.roots,
            peaks=design.peaks,
            margins=design.margins,
            constraints=self.c,
            optimal_within=self.bounds if optimal else None,
            sizes=optimality_sizes(self.system, design.gains),
            margin=margin,
        )

    def baselines(self) -> tuple[list[PaperResult], list[Design]]:
        """AMIGO and SIMC, each evaluated, reported and verified like the optimum (or why the
        rule does not cover the plant), and the designs of those whose objective settles. A
        structure outside the PID family takes the rule's design of its ``base_form`` where
        it is the same controller (a lead-lag with alpha = 1; a fixed-order controller of
        the design's degrees)."""
        out = []
        designs = []
        model = self.system.controller
        for b in rules.baselines(self.plant, model.base_form):
            notes = [*b.notes, *([b.model.description] if b.model else [])]
            mapped = _mapped(self.system, b.controller) if b.controller is not None else None
            if mapped is None or not mapped[1]:
                reason = (
                    b.reason
                    if b.controller is None
                    else f"the rule's {model.base_form} is not of this structure's degrees"
                )
                notes.append(f"not covered: {reason}")
                out.append(
                    PaperResult(
                        name=b.name,
                        gains={},
                        objective=ObjectiveValue(name=self.objective.name, value=None),
                        constraints=[],
                        verification=None,
                        notes=notes,
                    )
                )
                continue
            gains = mapped[0]
            if not model.pid:
                notes.append(f"the rule's {model.base_form} as this structure's gains")
            notes += [
                f"with the request's fixed weight {n} = {getattr(model, n):g}"
                for n in model.weights
                if getattr(model, n) != "tuned"
            ]
            if self.system.controller.Tf is not None and "kd" in gains:
                notes.append(f"with the request's fixed Tf = {self.system.controller.Tf:g}")
            try:
                grid = self.grid_for(gains, self.deadline)
                design = replace(
                    evaluate(self.system, gains, self.objective, grid), origin=f"{b.name}'s design"
                )
                designs.append(design)
            except ValueError as exc:  # an unstable design has no settled objective
                design = evaluate(self.system, gains, None, None)
                notes.append(f"its loop: {exc}")
            except sim.OutOfTimeError:
                design = evaluate(self.system, gains, None, None)
                notes.append("its objective not simulated: the time budget had run out")
            verification = None
            if self.request.options.verify and design.stable:
                if time.monotonic() >= self.deadline:  # the budget is the tune's
                    notes.append("not verified: the time budget had run out")
                else:  # the rule's claims checked; whether it meets the limits its reports say
                    claims = replace(self.claims(design, False, 0.0), constraints=None)
                    verification = verify_loop(self.system, gains, claims, self.request.options)
            out.append(
                PaperResult(
                    name=b.name,
                    gains=gains,
                    objective=_objective_report(self.objective, design.objective),
                    constraints=reports(self.system, design, self.c, {}, 0.0),
                    verification=verification,
                    notes=notes,
                )
            )
        return out, designs


def tune(request: TuneRequest) -> TuneResult:
    """The least IAE/ISE/ITAE/IE gains within the limits, AMIGO and SIMC beside them."""
    return _Tuning(request).run()


def analyze(request: AnalyzeRequest) -> AnalyzeResult:
    """The rightmost roots, peaks, margins, objective and verification of given gains."""
    system = cast(LoopSystem, request.system)
    c = cast(LoopConstraints, request.constraints)
    gains = dict(request.gains)
    objective = cast(StepErrorObjective | None, request.objective)
    plant = system.plant.plant()
    controller = system.controller_of(gains)
    P, Q, L = characteristic(plant, controller)
    roots, abscissa = certified_roots(P, Q, L, 6, time_unit=plant.time_unit)
    if not math.isfinite(abscissa):
        raise ValueError(
            "the loop is not known to be stable: its roots cannot be certified (root chains "
            "of a neutral loop at Re s >= 0, or a loop too near neutral)"
        )
    stable = abscissa < 0
    grid = None
    if stable and objective is not None and objective.name != "ie":
        grid = sim.grid(
            plant,
            controller,
            _input(objective),  # type: ignore[arg-type]
            objective.horizon,
            rtol=OBJECTIVE_RTOL,
            accurate=(objective.name,),
        )
    design = evaluate(system, gains, objective if stable else None, grid)
    verification = None
    if request.options.verify and stable:
        claims = LoopClaims(
            objective=objective,
            value=design.objective,
            roots=design.roots,
            peaks=design.peaks,
            margins=design.margins,
            constraints=None,
            optimal_within=None,
            sizes={},
            margin=0.0,
        )
        verification = verify_loop(system, gains, claims, request.options)
    return AnalyzeResult(
        system=system.type,
        gains=gains,
        stable=stable,
        poles=[Pole(re=float(r.real), im=float(r.imag)) for r in roots],
        stability_degree=design.degree,
        M=design.peaks["Md"][0] if stable else None,
        M_frequency=design.peaks["Md"][1] if stable else None,
        objective=_objective_report(objective, design.objective) if objective else None,
        constraints=reports(system, design, c, {}, 0.0),
        verification=verification,
    )


def evaluator(request: TuneRequest, near: dict[str, float]) -> Evaluator:
    """The design's exact values as functions of the gains, the objective simulated on the
    grid of ``near`` (one grid for all: a smooth function of the gains), each limited peak
    also as pieces: the peaks at ``near`` (those above TRACK_FRACTION of the limit, the
    largest always) followed in frequency."""
    tuning = _Tuning(request)
    system, c = tuning.system, tuning.c
    try:
        grid = tuning.grid_for(near)
    except ValueError:  # unstable there: no objective until a stable point is given
        grid = None
    margin = tuning.margin
    unknown = grid is None and tuning.objective.name != "ie"
    tracked = [] if unknown else _tracked_peaks(system, c, near)

    def evaluate_at(gains: dict[str, float]) -> Evaluation:
        objective = None if unknown else tuning.objective
        design = evaluate(system, gains, objective, grid, only=c)
        constraints = reports(system, design, c, {}, margin)
        pieces = None
        if tracked:
            followed = _followed_peaks(system, gains, tracked) if design.stable else None
            pieces = [r for r in constraints if r.name not in {t[0] for t in tracked}]
            for (name, limit, where), value in zip(
                tracked, followed or [math.inf] * len(tracked), strict=True
            ):
                pieces.append(
                    followed_peak_report(name, value, limit, f"near ω = {where:.6g} rad/s")
                )
        return Evaluation(
            design.objective,
            _objective_report(tuning.objective, design.objective),
            constraints,
            {"stability degree": margin},
            pieces,
        )

    return Evaluator(tuning.bounds, evaluate_at)


FOLLOWED_RATIO = 4.0  # a followed peak is among the local maxima within this of the largest


def _tracked_peaks(
    system: LoopSystem, c: LoopConstraints, gains: dict[str, float]
) -> list[tuple[str, float, float]]:
    """(name, limit, ω) of the peaks worth following from the gains."""
    design = evaluate(system, gains, None, None, only=c)
    if not design.stable:
        return []
    plant, controller = system.plant.plant(), system.controller_of(gains)
    out = []
    for kind, limit in _limits(c).items():
        if limit is None:
            continue
        base = "T" if kind == "Md" else kind
        scale = design.peaks["T"][0] / design.peaks["Md"][0] if kind == "Md" else 1.0
        found = fr.peaks(plant, controller, base, ratio=1.0 / TRACK_FRACTION)
        kept = [w for v, w in found if v / scale >= TRACK_FRACTION * limit][:MAX_TRACKED]
        out += [(_NAMES[kind], limit, w) for w in kept or [found[0][1]]]
    return out


def _followed_peaks(
    system: LoopSystem, gains: dict[str, float], tracked: list[tuple[str, float, float]]
) -> list[float]:
    """Each tracked peak at the gains: the local maximum of its kind nearest (in log ω) to
    where it was tracked from (a peak moves as the gains do; a bracket about its old
    frequency would lose it)."""
    plant, controller = system.plant.plant(), system.controller_of(gains)
    kinds = {v: k for k, v in _NAMES.items()}
    found: dict[str, list[tuple[float, float]]] = {}
    out = []
    for name, _, where in tracked:
        kind = kinds[name]
        base = "T" if kind == "Md" else kind
        if base not in found:
            found[base] = fr.peaks(plant, controller, base, ratio=FOLLOWED_RATIO)
        value, _ = min(found[base], key=lambda vw: abs(math.log(vw[1] / where)))
        if kind == "Md":
            at_0 = fr.closed_loop(plant, controller, np.array([1e-9 / plant.time_unit]))["T"][0]
            value /= abs(complex(at_0))
        out.append(value)
    return out
