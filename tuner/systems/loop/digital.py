"""Tuning and analysis of the loop under a digital controller (``controller.T`` given).

The optimiser works on the exact sampled loop of tuner.systems.loop.sampled: the objective
between the samples, the peaks on the unit circle and the margins there, and the stability
degree -ln(max|z|)/T of the closed-loop poles. SLSQP solves it in the gains' natural sizes
with central-difference gradients, the peak limits by the exchange method (each holds at a
set of frequencies that grows by the true peak's wherever that exceeds its limit, then a
polish that follows the peaks at their limits), from the AMIGO and SIMC designs (their
continuous gains in the digital controller) and a scan, like the continuous loop; two
starts that agree end the search. SLSQP rather than IPOPT: the objective is a numpy
simulation, not a CasADi expression, and the problem has two to four variables. The
optimum is returned as "optimal" only when the independent verification
(tuner.systems.loop.digital_verification) passes, its optimality check included.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, cast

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
from tuner.solver import stability_margins
from tuner.systems.loop import rules
from tuner.systems.loop import tuning as continuous
from tuner.systems.loop.frequency import Margins
from tuner.systems.loop.models import LoopConstraints, LoopSystem
from tuner.systems.loop.plant import Controller
from tuner.systems.loop.sampled import DigitalController, SampledLoop, sampled_plant
from tuner.vocabulary import (
    AnalyzeResult,
    ConstraintReport,
    ObjectiveValue,
    PaperResult,
    Pole,
    SolverStats,
    StepErrorObjective,
    TuneResult,
)

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, TuneRequest

__all__ = [
    "DigitalDesign",
    "analyze",
    "controller_of",
    "evaluate",
    "evaluator",
    "loop_of",
    "tune",
]

LIMIT_RTOL = continuous.LIMIT_RTOL
AGREE_RTOL = 1e-5
FD_STEP = 1e-6  # central differences in the scaled gains
SLSQP_FTOL = 1e-12
SLSQP_ITER = 200
DEGREE_CAP = 1e3  # a deadbeat loop's infinite degree, in units of 1/τ, for the solver
UNSTABLE = 1e3  # the solver's objective (log J/J0) at an unstable point
INITIAL_POINTS = 40  # each limit's first frequencies: log-spaced up to π/T, ...
FOLLOW_RATIO = 2.0  # ... and the start's peaks within this ratio of its largest
COARSE_RTOL = 1e-6  # a true peak this far above its limit joins the set: solve again; ...
EXCHANGE_RTOL = 1e-10  # ... this far, once the polish follows the peaks at their limits
POLISH_NEAR = 1e-3  # the polish follows the true peaks this close to their limits, ...
POLISH_WINDOW = 1.02  # ... each as the local maximum within this ratio of its frequency
MAX_ROUNDS = 20  # exchange rounds of one start
KINDS = ("S", "T", "CS", "Md")
NAMES = {"S": "Ms", "T": "Mt", "CS": "Mks", "Md": "oscillation index M"}
DESCRIPTIONS = {
    "S": "max|S(e^{jωT})| = max 1/|1 + L| <= Ms on the unit circle up to π/T, at the true peak",
    "T": "max|T(e^{jωT})| <= Mt on the unit circle, at the true peak",
    "CS": "max|C·S(e^{jωT})| <= Mks (the noise gain), on the unit circle, at the true peak",
    "Md": "max|T(e^{jωT})|/|T(1)| <= M_d on the unit circle, at the true peak",
}


def controller_of(system: LoopSystem, gains: dict[str, float]) -> DigitalController:
    c = system.controller_of(gains)
    assert system.controller.T is not None and isinstance(c, Controller)
    return DigitalController(c.kp, c.ki, c.kd, c.Tf, system.controller.T)


def loop_of(system: LoopSystem, gains: dict[str, float]) -> SampledLoop:
    assert system.controller.T is not None
    plant = sampled_plant(system.plant.plant(), system.controller.T)
    return SampledLoop(plant, controller_of(system, gains))


@dataclass(frozen=True)
class DigitalDesign:
    """A design with its exact values: the objective (inf: unstable) over ``horizon``, the
    closed-loop poles in z, the stability degree, the peaks (kind -> (value, ω)) and the
    margins."""

    gains: dict[str, float]
    objective: float
    horizon: float
    poles: tuple[complex, ...]
    degree: float
    peaks: dict[str, tuple[float, float]]
    margins: Margins
    converged: bool = False
    origin: str = ""

    @property
    def stable(self) -> bool:
        return self.degree > 0


def _input(objective: StepErrorObjective) -> str:
    return objective.input or "load"


def evaluate(
    system: LoopSystem,
    gains: dict[str, float],
    objective: StepErrorObjective | None,
    horizon: float | None = None,
    kinds: tuple[str, ...] = KINDS,
) -> DigitalDesign:
    """The exact values of a design; the horizon its own unless given."""
    loop = loop_of(system, gains)
    degree = loop.degree
    stable = degree > 0
    peaks: dict[str, tuple[float, float]] = {}
    margins = Margins(math.nan, math.nan, math.nan, math.nan)
    value, H = math.inf, math.nan
    if stable:
        for kind in kinds:
            peaks[kind] = loop.peaks(kind)[0]
        margins = loop.margins()
        H = loop.horizon(objective.horizon if objective else None) if horizon is None else horizon
        if objective is not None:
            value = _objective(loop, objective, H)
    return DigitalDesign(
        dict(gains), value, H, tuple(complex(p) for p in loop.poles[:8]), degree, peaks, margins
    )


def _objective(loop: SampledLoop, objective: StepErrorObjective, horizon: float) -> float:
    if objective.name == "ie":  # |T·Σ e_k| of a load step, at the samples: 1/ki exactly
        return 1.0 / abs(loop.c.ki)
    return loop.objective(objective.name, _input(objective), horizon)


def _limits(c: LoopConstraints) -> dict[str, float | None]:
    return {"S": c.Ms, "T": c.Mt, "CS": c.Mks, "Md": c.M_d}


def violations(d: DigitalDesign, c: LoopConstraints) -> dict[str, tuple[float, float]]:
    """The limits a design misses: name -> (value, limit)."""
    out = {}
    if d.degree <= c.eta:
        out["stability degree"] = (d.degree, c.eta)
    for kind, limit in _limits(c).items():
        if limit is not None and d.peaks.get(kind, (math.inf,))[0] > limit * (1 + LIMIT_RTOL):
            out[NAMES[kind]] = (d.peaks.get(kind, (math.inf,))[0], limit)
    m = d.margins
    if c.gain_margin_min is not None and not m.gain >= c.gain_margin_min * (1 - LIMIT_RTOL):
        out["gain margin"] = (m.gain, c.gain_margin_min)
    if c.phase_margin_min is not None and not m.phase >= c.phase_margin_min * (1 - LIMIT_RTOL):
        out["phase margin"] = (m.phase, c.phase_margin_min)
    return out


def meets(d: DigitalDesign, c: LoopConstraints, bounds: dict[str, tuple[float, float]]) -> bool:
    if not d.stable or violations(d, c):
        return False
    return all(lo <= d.gains[n] <= hi for n, (lo, hi) in bounds.items())


def reports(
    system: LoopSystem,
    d: DigitalDesign,
    c: LoopConstraints,
    bounds: dict[str, tuple[float, float]],
    margin: float,
) -> list[ConstraintReport]:
    """Every constraint at the design (the stability degree of the poles in z, each limited
    peak and margin on the unit circle) and the bounds."""
    held = f"; held >= η + {margin:.3g} 1/s" if margin else ""
    out = [
        ConstraintReport(
            name="stability degree",
            value=d.degree if math.isfinite(d.degree) else None,
            limit=c.eta,
            satisfied=d.degree > c.eta,
            active=d.degree - c.eta <= 1e-4 * c.eta + 2 * margin,
            description="-ln(max|z|)/T over the roots z of the closed-loop characteristic "
            "polynomial > η (every root inside the circle of radius e^{-ηT})" + held,
            sense=">=",
        )
    ]
    return (
        out
        + continuous.limit_reports(d, c, DESCRIPTIONS, " on the unit circle")
        + bound_reports(d.gains, bounds, continuous.natural_sizes(system))
    )


def _objective_report(objective: StepErrorObjective, value: float) -> ObjectiveValue:
    name = f"{objective.name} ({_input(objective)} step, between the samples)"
    return ObjectiveValue(name=name, value=value if math.isfinite(value) else None)


def _infeasibility(system: LoopSystem, c: LoopConstraints) -> str:
    """An exact reason no gains can meet the limits: the discrete Bode integral (a strictly
    proper sampled loop has mean ln|S| >= 0 over the circle, so max|S| >= 1), |T(1)| = 1
    with integral action, M >= 1."""
    integral = "i" in system.controller.form or system.plant.plant().integrators
    if c.Ms is not None and c.Ms < 1:
        return (
            "Ms < 1 can never hold: the sampled loop is strictly proper, so the mean of "
            "ln|S(e^{jθ})| over the unit circle is >= 0 (Bode's integral) and max|S| >= 1"
        )
    if c.Mt is not None and c.Mt < 1 and integral:
        return "Mt < 1 can never hold: |T(1)| = 1 with integral action"
    if c.M_d is not None and c.M_d < 1:
        return "M_d < 1 can never hold: M >= |T(1)|/|T(1)| = 1"
    return ""


class _Solve:
    """SLSQP on the scaled gains of one request, with the exchange method for the peaks.

    Each peak limit holds at a finite set of frequencies, one smooth constraint row each
    (the largest of several peaks is not smooth in the gains, and a followed local maximum
    that flattens out is not either). After each solve the true peaks (dense grid,
    refined) are found; where one exceeds its limit its frequency joins the set and SLSQP
    runs again from there, until every true peak holds (within EXCHANGE_RTOL)."""

    def __init__(self, tuning: _Tuning, horizon: float) -> None:
        self.t = tuning
        self.horizon = horizon
        self.kinds = tuple(k for k, v in _limits(tuning.c).items() if v is not None)
        self.J0 = 1.0
        self.sets: dict[str, np.ndarray] = {}
        self.followed: list[tuple[str, float]] = []  # the polish's peaks (kind, ω)
        self.degree_row = True
        self.cache: dict[tuple[float, ...], tuple[float, tuple[float, ...]]] = {}

    def gains_of(self, x: np.ndarray) -> dict[str, float]:
        t = self.t
        out = {}
        for name, v in zip(t.names, x, strict=True):
            out[name] = t.unit * math.exp(float(v)) if name == "Tf" else float(v) * t.sizes[name]
        return out

    def x_of(self, gains: dict[str, float]) -> np.ndarray:
        t = self.t
        return np.array(
            [math.log(gains[n] / t.unit) if n == "Tf" else gains[n] / t.sizes[n] for n in t.names]
        )

    def values(self, key: tuple[float, ...]) -> tuple[float, tuple[float, ...]]:
        """(log J/J0, the constraints >= 0) at the scaled gains."""
        if key in self.cache:
            return self.cache[key]
        t = self.t
        t.evaluations += 1
        loop = loop_of(t.system, self.gains_of(np.array(key)))
        tau = t.unit
        rows = []
        limits = _limits(t.c)
        # the poles (an eigenvalue problem of the order of the delay in periods) only where
        # the degree's row is needed; else an unstable point shows in its objective
        unstable = False
        if self.degree_row:
            rows.append((min(loop.degree, DEGREE_CAP / tau) - t.target) * tau)
            unstable = loop.degree <= 0
        value = math.inf if unstable else _objective(loop, t.objective, self.horizon)
        if not (math.isfinite(value) and value > 0):
            count = sum(len(w) for w in self.sets.values()) + len(self.followed) + t.n_margins
            out = UNSTABLE, tuple(rows + [-UNSTABLE] * count)
            self.cache[key] = out
            return out
        for kind, w in self.sets.items():
            limit = limits[kind]
            assert limit is not None
            rows += list(math.log(limit) - np.log(loop.magnitude(kind)[1](w)))
        for kind, at in self.followed:
            limit = limits[kind]
            assert limit is not None
            rows.append(math.log(limit) - math.log(loop.local_peak(kind, at, POLISH_WINDOW)[0]))
        if t.n_margins:
            m = loop.margins()
            if t.c.gain_margin_min is not None:
                rows.append(math.log(min(m.gain, 1e6)) - math.log(t.c.gain_margin_min))
            if t.c.phase_margin_min is not None:
                rows.append((min(m.phase, 180.0) - t.c.phase_margin_min) / t.c.phase_margin_min)
        f = math.log(value / self.J0) if math.isfinite(value) and value > 0 else UNSTABLE
        self.cache[key] = f, tuple(rows)
        return self.cache[key]

    def at(self, x: np.ndarray) -> tuple[float, tuple[float, ...]]:
        return self.values(tuple(float(v) for v in x))

    def gradients(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(x)
        f0, g0 = self.at(x)
        df, dg = np.zeros(n), np.zeros((len(g0), n))
        for i in range(n):
            step = np.zeros(n)
            step[i] = FD_STEP
            up_x, down_x = x + step, x - step
            lo, hi = self.t.lo[i], self.t.hi[i]
            fu, gu = self.at(up_x) if up_x[i] <= hi else (f0, g0)
            fd, gd = self.at(down_x) if down_x[i] >= lo else (f0, g0)
            width = (FD_STEP if up_x[i] <= hi else 0.0) + (FD_STEP if down_x[i] >= lo else 0.0)
            df[i] = (fu - fd) / width
            dg[:, i] = (np.array(gu) - np.array(gd)) / width
        return df, dg

    def _exchange(self, loop: SampledLoop, rtol: float = 0.0) -> bool:
        """Add the frequencies of the true peaks that exceed their limits (at the start:
        of every peak within FOLLOW_RATIO of the largest, beside a log-spaced set); True
        when one was added (solve again)."""
        limits = _limits(self.t.c)
        added = False
        for kind in self.kinds:
            limit = limits[kind]
            assert limit is not None
            if kind not in self.sets:
                found = loop.peaks(kind, ratio=FOLLOW_RATIO)
                lo, hi = loop.grid()[0], math.pi / loop.plant.T
                start = np.logspace(math.log10(lo), math.log10(hi), INITIAL_POINTS)
                self.sets[kind] = np.unique(np.r_[start, [w for _, w in found]])
                continue
            new = [w for v, w in loop.peaks(kind) if v > limit * (1 + rtol)]
            if new:
                self.sets[kind] = np.unique(np.r_[self.sets[kind], new])
                added = True
        self.cache = {}
        return added

    def _near_limits(self, loop: SampledLoop) -> list[tuple[str, float]]:
        """The true peaks within POLISH_NEAR of their limits."""
        limits = _limits(self.t.c)
        out = []
        for kind in self.kinds:
            limit = limits[kind]
            assert limit is not None
            out += [(kind, w) for v, w in loop.peaks(kind) if v >= limit * (1 - POLISH_NEAR)]
        return out

    def run(self, start: dict[str, float]) -> tuple[dict[str, float], bool, int]:
        x = np.clip(self.x_of(start), self.t.lo, self.t.hi)
        loop = loop_of(self.t.system, self.gains_of(x))
        if loop.degree <= 0:
            return self.gains_of(x), False, 0
        J0 = _objective(loop, self.t.objective, self.horizon)
        if not (math.isfinite(J0) and J0 > 0):
            return self.gains_of(x), False, 0
        self.J0 = J0
        self._exchange(loop)
        self.degree_row = bool(self.t.c.eta) or (loop.degree - self.t.target) * self.t.unit < 0.5
        iterations, success = 0, False
        rtol, polished = COARSE_RTOL, False
        for _ in range(MAX_ROUNDS):
            res = minimize(
                lambda x: self.at(x)[0],
                x,
                jac=lambda x: self.gradients(x)[0],
                method="SLSQP",
                bounds=list(zip(self.t.lo, self.t.hi, strict=True)),
                constraints=[
                    {
                        "type": "ineq",
                        "fun": lambda x: np.array(self.at(x)[1]),
                        "jac": lambda x: self.gradients(x)[1],
                    }
                ],
                options={"ftol": SLSQP_FTOL, "maxiter": SLSQP_ITER},
            )
            iterations += int(res.nit)
            self.t.solves += 1
            x = np.clip(res.x, self.t.lo, self.t.hi)
            success = bool(res.success)
            loop = loop_of(self.t.system, self.gains_of(x))
            if loop.degree <= 0:
                break
            added = self._exchange(loop, rtol)
            if not self.degree_row and loop.degree <= self.t.target * (1 + 1e-9):
                self.degree_row = added = True  # the degree holds in the NLP from now on
            if not added and not polished:
                # the fixed sets leave the true peaks up to COARSE_RTOL above their limits:
                # one more solve follows those at their limits as local maxima (smooth near
                # a solution, where the peaks are distinct), then the exchange goes on at
                # EXCHANGE_RTOL
                polished, rtol, added = True, EXCHANGE_RTOL, True
                self.followed = self._near_limits(loop)
                self.cache = {}
            if not added:
                break
            if time.monotonic() >= self.t.deadline:
                success = False
                break
        return self.gains_of(x), success, iterations


class _Tuning:
    def __init__(self, request: TuneRequest) -> None:
        self.deadline = time.monotonic() + request.options.max_wall_time
        self.request = request
        self.system = cast(LoopSystem, request.system)
        self.c = cast(LoopConstraints, request.constraints)
        self.objective = cast(StepErrorObjective, request.objective)
        self.plant = self.system.plant.plant()
        self.unit = self.plant.time_unit
        self.names = self.system.gains()
        self.sizes = continuous.natural_sizes(self.system)
        self.sign, _ = continuous.side(self.system, self.deadline)
        self.bounds = continuous.default_bounds(self.system, dict(request.bounds), self.sign)
        self.lo = np.array([self._x(n, self.bounds[n][0]) for n in self.names])
        self.hi = np.array([self._x(n, self.bounds[n][1]) for n in self.names])
        self.margin = stability_margins(self.c.eta * self.unit)[0] / self.unit
        self.target = self.c.eta + self.margin
        limited = (self.c.gain_margin_min, self.c.phase_margin_min)
        self.n_margins = sum(v is not None for v in limited)
        self.evaluations = self.solves = self.iterations = 0

    def _x(self, name: str, value: float) -> float:
        if name == "Tf":
            return math.log(max(value, 1e-300) / self.unit)
        return value / self.sizes[name]

    def starts(self) -> dict[str, dict[str, float]]:
        """The request's start, the rules' designs (their continuous gains), a scan; each
        shrunk towards 0 (at most five halvings) until the digital loop is stable."""
        out: dict[str, dict[str, float]] = {}
        given = self.request.options.start
        if given is not None:
            out["the given start (options.start)"] = dict(given)
        for b in rules.baselines(self.plant, self.system.controller.form):
            if b.controller is not None:
                out[b.name] = _rule_gains(self.system, b.controller)
        for factor in (0.3, 1.0):
            for ti in (3.0, 10.0):
                g = {
                    "kp": self.sign * factor * self.sizes["kp"],
                    "ki": self.sign * factor * self.sizes["ki"] / ti,
                    "kd": self.sign * factor * self.sizes["kd"] * 0.2,
                    "Tf": continuous.STABILISE_TF * self.sizes["Tf"],
                }
                name = f"a point of the scan (kp {factor:g}·natural, Ti {ti:g}·τ)"
                out[name] = {n: g[n] for n in self.names}
        stable = {}
        for name, g in out.items():
            g = continuous._clip(g, self.bounds)
            for _ in range(6):
                if loop_of(self.system, g).degree > self.target:
                    stable[name] = g
                    break
                g = {n: v if n == "Tf" else 0.5 * v for n, v in g.items()}
        return stable

    def solve_from(self, name: str, start: dict[str, float]) -> DigitalDesign | None:
        """SLSQP from a start on the start's horizon; again on the end point's where that
        is longer (its slowest pole decays later)."""
        given = self.objective.horizon
        horizon = loop_of(self.system, start).horizon(given)
        design = None
        for _ in range(3):
            solve = _Solve(self, horizon)
            gains, converged, nit = solve.run(start)
            self.iterations += nit
            design = evaluate(self.system, gains, self.objective, horizon)
            design = replace(design, converged=converged, origin=name)
            if not design.stable:
                return design
            own = loop_of(self.system, gains).horizon(given)
            if own <= horizon * (1 + 1e-9):
                return design
            horizon, start = own, gains
        return design

    def run(self) -> TuneResult:
        t0 = time.perf_counter()
        reason = _infeasibility(self.system, self.c)
        baselines, designs = self.baselines()
        candidates = [d for d in designs if meets(d, self.c, self.bounds)]
        starts = {} if reason else self.starts()
        tried = 0
        reached = list(designs)
        for name, start in starts.items():
            if time.monotonic() >= self.deadline or tried >= self.request.options.starts:
                break
            tried += 1
            end = self.solve_from(name, start)
            if end is not None:
                reached.append(end)
                if meets(end, self.c, self.bounds):
                    candidates.append(end)
            if len(_agreeing(candidates)) >= 2:
                break
        stats = dict(
            starts=tried,
            starts_converged=sum(d.converged for d in candidates),
            starts_agreed=0,
            exchange_rounds=self.solves,
            iterations=self.iterations,
            solve_time=time.perf_counter() - t0,
        )
        if not candidates:
            if reason:
                status, message = "infeasible", reason
            elif time.monotonic() >= self.deadline:
                status = "timeout"
                message = "the time budget ran out before a start met the constraints"
            elif not starts:
                status = "failed"
                message = "no start stabilises the digital loop (even shrunk towards 0)"
            else:
                status, message = "failed", _short_of(reached, self.c)
            result = no_gains(self.system.type, status, message, None, stats)
            return result.model_copy(update={"baselines": baselines})
        best = min(candidates, key=lambda d: d.objective)
        converged = [d for d in candidates if d.converged]
        if converged:
            best_converged = min(converged, key=lambda d: d.objective)
            if best_converged.objective <= best.objective * (1 + AGREE_RTOL):
                best = best_converged
        stats["starts_agreed"] = len(_agreeing(candidates))
        constraint_reports = reports(self.system, best, self.c, self.bounds, self.margin)
        t1 = time.perf_counter()
        verification = None
        if self.request.options.verify:
            from tuner.systems.loop.digital_verification import DigitalClaims, verify_digital

            claims = DigitalClaims.of(
                best, self.objective, self.c, self.bounds if best.converged else None, self.margin
            )
            verification = verify_digital(self.system, best.gains, claims, self.request.options)
        stats["solve_time"] = t1 - t0
        status, message = "optimal", found_message("gains", constraint_reports)
        if not best.converged:
            status = "timeout" if time.monotonic() >= self.deadline else "failed"
            message = (
                f"no local solve converged to a certified optimum; the gains are {best.origin}: "
                "the best point found that meets every constraint"
            )
        status, message = after_verification(status, message, verification)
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
            solver=SolverStats(**stats, verify_time=time.perf_counter() - t1),
            baselines=baselines,
            forms=continuous.forms(self.system.controller, best.gains),
        )

    def baselines(self) -> tuple[list[PaperResult], list[DigitalDesign]]:
        """AMIGO and SIMC: their continuous gains in the digital controller, evaluated on the
        sampled loop and verified like the optimum."""
        from tuner.systems.loop.digital_verification import DigitalClaims, verify_digital

        out, designs = [], []
        for b in rules.baselines(self.plant, self.system.controller.form):
            notes = [*b.notes, *([b.model.description] if b.model else [])]
            if b.controller is None:
                notes.append(f"not covered: {b.reason}")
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
            notes.append(
                "the rule's continuous gains in the digital controller (backward differences "
                f"at T = {self.system.controller.T:g} s)"
            )
            gains = _rule_gains(self.system, b.controller)
            design = replace(
                evaluate(self.system, gains, self.objective), origin=f"{b.name}'s design"
            )
            verification = None
            if design.stable:
                designs.append(design)
                if self.request.options.verify:
                    claims = DigitalClaims.of(design, self.objective, None, None, 0.0)
                    verification = verify_digital(self.system, gains, claims, self.request.options)
            else:
                notes.append("its digital loop is unstable")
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


def _rule_gains(system: LoopSystem, c: Controller) -> dict[str, float]:
    """A rule's PID gains as the system's (a fixed Tf the request's)."""
    values = {"kp": c.kp, "ki": c.ki, "kd": c.kd, "Tf": c.Tf}
    return {n: values[n] for n in system.gains()}


def _agreeing(candidates: list[DigitalDesign]) -> list[DigitalDesign]:
    converged = [d for d in candidates if d.converged]
    if not converged:
        return []
    best = min(d.objective for d in converged)
    return [d for d in converged if d.objective - best <= AGREE_RTOL * abs(best)]


def _short_of(reached: list[DigitalDesign], c: LoopConstraints) -> str:
    stable = [d for d in reached if d.stable]
    if not stable:
        return "no start reached a stable point that meets every constraint"

    def shortfall(d: DigitalDesign) -> float:
        return max((abs(v / lim - 1) for v, lim in violations(d, c).values()), default=0.0)

    nearest = violations(min(stable, key=shortfall), c)
    said = ", ".join(f"{n} {v:.4g} (limit {lim:g})" for n, (v, lim) in nearest.items())
    return (
        "no start reached a point that meets every constraint; the nearest point reached has "
        f"{said} (a local search: the limits may still be met elsewhere)"
    )


FOLLOWED_FRACTION = 0.9  # the evaluator follows the peaks at least this fraction of the limit
FOLLOWED_WINDOW = 1.05  # ... each as the local maximum within this ratio of where it was


def evaluator(request: TuneRequest, near: dict[str, float]) -> Evaluator:
    """The design's exact values as functions of the gains (for the core's robust solve and
    rescue): the objective on the horizon of ``near`` (fixed: a smooth function), the
    reports, and each limited peak also as pieces, the peaks at ``near`` near their limits
    (the largest always) followed in frequency."""
    t = _Tuning(request)
    system, c, objective = t.system, t.c, t.objective
    kinds = tuple(k for k, v in _limits(c).items() if v is not None)
    start = loop_of(system, near)
    stable = start.degree > 0
    horizon = start.horizon(objective.horizon) if stable else None
    tracked: list[tuple[str, float, float]] = []
    if stable:
        for kind in kinds:
            limit = _limits(c)[kind]
            assert limit is not None
            found = start.peaks(kind, ratio=1.0 / FOLLOWED_FRACTION)
            kept = [w for v, w in found if v >= FOLLOWED_FRACTION * limit] or [found[0][1]]
            tracked += [(kind, limit, w) for w in kept]

    def evaluate_at(gains: dict[str, float]) -> Evaluation:
        design = evaluate(system, gains, objective if stable else None, horizon, kinds)
        if not stable:
            design = replace(design, objective=math.inf)
        constraints = reports(system, design, c, {}, t.margin)
        pieces = None
        if tracked:
            loop = loop_of(system, gains)
            pieces = [r for r in constraints if r.name not in {NAMES[k] for k, _, _ in tracked}]
            for kind, limit, where in tracked:
                value = (
                    loop.local_peak(kind, where, FOLLOWED_WINDOW)[0] if design.stable else math.inf
                )
                pieces.append(
                    followed_peak_report(NAMES[kind], value, limit, f"near ω = {where:.6g} rad/s")
                )
        return Evaluation(
            design.objective,
            _objective_report(objective, design.objective),
            constraints,
            {"stability degree": t.margin},
            pieces,
        )

    return Evaluator(t.bounds, evaluate_at)


def tune(request: TuneRequest) -> TuneResult:
    """The least IAE/ISE/ITAE/IE gains of the digital controller within the limits."""
    return _Tuning(request).run()


def analyze(request: AnalyzeRequest) -> AnalyzeResult:
    """The poles, peaks, margins, objective and verification of given digital gains."""
    from tuner.systems.loop.digital_verification import DigitalClaims, verify_digital

    system = cast(LoopSystem, request.system)
    c = cast(LoopConstraints, request.constraints)
    gains = dict(request.gains)
    objective = cast(StepErrorObjective | None, request.objective)
    design = evaluate(system, gains, objective)
    verification = None
    if request.options.verify and design.stable:
        claims = DigitalClaims.of(design, objective, None, None, 0.0)
        verification = verify_digital(system, gains, claims, request.options)
    T = system.controller.T
    assert T is not None
    return AnalyzeResult(
        system=system.type,
        gains=gains,
        stable=design.stable,
        poles=[Pole(re=float(p.real), im=float(p.imag)) for p in design.poles],
        stability_degree=design.degree,
        M=design.peaks["Md"][0] if design.stable else None,
        M_frequency=design.peaks["Md"][1] if design.stable else None,
        objective=_objective_report(objective, design.objective) if objective else None,
        constraints=reports(system, design, c, {}, 0.0),
        verification=verification,
    )
