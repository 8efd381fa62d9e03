"""Analysis and tuning of the digital tracking system (seed 003).

The tuned gain is a single K in (0, K_cr) (with the optimised feed-forward, the filter's c1,
c2 as well, from a convex problem at each K): a scan of the admissible K range, then the best
admissible point refined — up to the exact K where a constraint (M = M_d, say) becomes active.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, cast

import numpy as np
from scipy.optimize import minimize_scalar

from tuner.family import Evaluation, Evaluator
from tuner.reports import (
    after_verification,
    constraint_reports,
    followed_peak_report,
    found_message,
    no_gains,
)
from tuner.systems.tracking import feedforward
from tuner.systems.tracking import plant as tr
from tuner.systems.tracking.models import (
    MAX_SAMPLES,
    DigitalTrackingSystem,
    PaperApproximations,
    Reference,
    TrackingAnalysis,
    TrackingAnalyzeFields,
    TrackingAnalyzeResult,
    TrackingConstraints,
    TrackingMetrics,
    TrackingObjective,
    gain_scales,
    m_d_of,
)
from tuner.systems.tracking.verification import TrackingClaims, verify_tracking
from tuner.verification import major_peaks, peak_samples
from tuner.vocabulary import (
    ConstraintReport,
    ObjectiveValue,
    PaperResult,
    Pole,
    SolverStats,
    Status,
    TuneResult,
)

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, TuneRequest

__all__ = ["analyze", "default_horizon", "plant_of", "tune"]

SCAN = 40  # K values of the scan
OPEN_EDGE = 1e-6  # the least K searched without a lower bound, relative to K_cr
STABILITY_MARGIN = 1e-6  # in units of 1/T: a stability degree below it is active
ROUNDING = 1e-12  # a relative excess over a limit that is rounding, not a violation
SERIES_POINTS = 2000
SETTLING_BAND = 0.05


def plant_of(system: DigitalTrackingSystem) -> tr.Plant:
    return tr.Plant(tuple(system.r_poly()), tuple(system.q_poly()), system.T, system.l)


def default_horizon(system: DigitalTrackingSystem) -> float:
    """100*(tau + T + q1): many times the loop's own delay and lags, but at most
    MAX_SAMPLES periods (a lag a million periods long would otherwise ask for 10^8)."""
    plant = plant_of(system)
    return min(100.0 * (plant.tau + plant.T + plant.q1), MAX_SAMPLES * plant.T)


def feedforward_filter(
    system: DigitalTrackingSystem, plant: tr.Plant, gains: dict[str, float]
) -> tuple[float, float]:
    if system.feedforward == "optimised":
        return gains["c1"], gains["c2"]
    return tr.feedforward(system.feedforward, plant, gains["K"])


def _phi_text(c: tuple[float, float]) -> str:
    if c == (0.0, 0.0):
        return "0"
    text = f"{c[0]:.6g}·(1 − z⁻¹)"
    return text if c[1] == 0.0 else text + f" + {c[1]:.6g}·(1 − z⁻¹)²"


def metrics(
    response: tr.Response, ref: Reference, tolerance: float | None, series: bool
) -> TrackingMetrics:
    """The table's metrics of one simulated reference."""
    t, y, e = response.t, response.output, response.error
    overshoot = settling = peak = None
    if ref.type == "step":
        h = ref.size
        i = int(np.argmax(y * np.sign(h)))
        overshoot, peak = max(0.0, float((y[i] - h) / h) * 100.0), float(t[i])
        outside = np.flatnonzero(np.abs(y - h) > SETTLING_BAND * abs(h))
        settling = _after(t, outside)
    j = int(np.argmax(np.abs(e)))
    below = None if tolerance is None else _after(t, np.flatnonzero(np.abs(e) >= tolerance))
    sampled = {}
    if series:
        idx = np.unique(np.linspace(0, len(t) - 1, SERIES_POINTS).astype(int))
        sampled = {
            "t": t[idx].tolist(),
            "reference": response.reference[idx].tolist(),
            "output": y[idx].tolist(),
            "error": e[idx].tolist(),
        }
    return TrackingMetrics(
        reference=ref,
        overshoot_pct=overshoot,
        settling_time=settling,
        peak_time=peak,
        max_error=float(abs(e[j])),
        max_error_time=float(t[j]),
        below_tolerance_after=below,
        final_error=float(e[-1]),
        series=sampled,
    )


def _after(t: np.ndarray, outside: np.ndarray) -> float | None:
    """The time after the last sample outside (0 if none; None if still outside at the end)."""
    if not len(outside):
        return 0.0
    return None if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1])


def _measure(response: tr.Response, measure: str) -> float:
    e = response.error
    if measure == "max":
        return max(float(e.max()), -float(e.min()))
    # the trapezoid rule on the uniform fine grid (without np.trapezoid's differences of t)
    e2 = e**2
    return float((response.t[1] - response.t[0]) * (e2.sum() - 0.5 * (e2[0] + e2[-1])))


def _step(plant: tr.Plant, K: float, c: tuple[float, float], horizon: float) -> np.ndarray:
    """The output's response to a unit step of the reference."""
    return tr.simulate(plant, K, c, "step", 1.0, horizon).output


def _overshoot(plant: tr.Plant, K: float, c: tuple[float, float], horizon: float) -> float:
    return _overshoot_of(_step(plant, K, c, horizon))


def _overshoot_of(step: np.ndarray) -> float:
    return max(0.0, float(np.max(step)) - 1.0) * 100.0


def _reports(
    system: DigitalTrackingSystem,
    plant: tr.Plant,
    K: float,
    c: tuple[float, float],
    K_cr: float,
    constraints: TrackingConstraints,
    bounds: dict[str, tuple[float, float]],
    gains: dict[str, float],
    horizon: float,
    step: np.ndarray | None = None,
) -> list[ConstraintReport]:
    """The constraints' reports; ``step``: the step response at (K, c) when known."""
    radius = float(np.max(np.abs(tr.closed_loop_poles(plant, K))))
    degree = -math.log(radius) / plant.T if radius > 0 else math.inf
    M = tr.oscillation_index(plant, K, c)[0] if radius < 1 else math.inf
    # K < K_cr (1 - 1e-9): a pole within ~1e-6/T of the unit circle counts as active
    reports = constraint_reports(
        degree,
        M,
        0.0,
        m_d_of(constraints),
        STABILITY_MARGIN / plant.T,
        gains,
        bounds,
        gain_scales(system),
    )
    reports[0] = reports[0].model_copy(
        update={"description": "-ln(max |z|)/T > 0: every pole inside the unit circle"}
    )
    if constraints.gain_margin_min is not None:
        margin = K_cr / K
        reports.append(
            ConstraintReport(
                name="gain margin ΔA",
                value=margin,
                limit=constraints.gain_margin_min,
                satisfied=margin >= constraints.gain_margin_min * (1 - 1e-9),
                active=abs(margin / constraints.gain_margin_min - 1) <= 1e-6,
                description="K_cr/K >= ΔA_min",
                sense=">=",
            )
        )
    if constraints.overshoot_max is not None:
        overshoot = math.inf
        if radius < 1:
            overshoot = _overshoot_of(_step(plant, K, c, horizon) if step is None else step)
        reports.append(
            ConstraintReport(
                name="step overshoot",
                value=overshoot if math.isfinite(overshoot) else None,
                limit=constraints.overshoot_max,
                satisfied=overshoot <= constraints.overshoot_max + 1e-6,
                active=abs(overshoot - constraints.overshoot_max) <= 1e-4,
                description="overshoot of the step response, % <= overshoot_max",
                sense="<=",
            )
        )
    return reports


def _paper(plant: tr.Plant, M_d: float, c: tuple[float, float]) -> PaperApproximations:
    values = tr.paper_values(plant, M_d)
    return PaperApproximations(
        lambda_cr=values["lambda_cr"],
        K_cr=values["K_cr"],
        M_d=M_d,
        K_max=values["K_max_eq15"],
        phi=_phi_text(c),
    )


def analyze(request: AnalyzeRequest) -> TrackingAnalyzeResult:
    """The exact discrete analysis of given gains, the article's approximations beside it,
    and the simulated references."""
    system = cast(DigitalTrackingSystem, request.system)
    fields = cast(TrackingAnalyzeFields, request)
    plant = plant_of(system)
    gains = dict(request.gains)
    K = gains["K"]
    c = feedforward_filter(system, plant, gains)
    K_cr, w_cr = tr.critical_gain(plant)
    poles = tr.closed_loop_poles(plant, K)
    radius = float(np.max(np.abs(poles)))
    stable = radius < 1.0
    M, w_M = tr.oscillation_index(plant, K, c) if stable else (math.inf, math.nan)
    horizon = fields.horizon or default_horizon(system)
    responses = []
    if stable:
        for ref in fields.references:
            response = tr.simulate(plant, K, c, ref.type, ref.size, horizon)
            responses.append(metrics(response, ref, fields.tolerance, request.options.series))
    objective = None
    if isinstance(request.objective, TrackingObjective):
        o = request.objective
        value = None
        if stable:
            response = tr.simulate(
                plant, K, c, o.reference.type, o.reference.size, o.horizon or horizon
            )
            value = _measure(response, o.measure)
        objective = ObjectiveValue(name=f"tracking_error ({o.measure})", value=value)
    verification = None
    if request.options.verify and stable:
        verification = verify_tracking(
            plant, K, c, TrackingClaims(K_cr=K_cr, M=M), horizon, request.options
        )
    c_ = cast(TrackingConstraints, request.constraints)
    return TrackingAnalyzeResult(
        system=system.type,
        gains=gains,
        stable=stable,
        poles=[Pole(re=float(p.real), im=float(p.imag)) for p in poles],
        stability_degree=-math.log(radius) / plant.T if radius > 0 else math.inf,
        M=M if stable else None,
        M_frequency=w_M if stable else None,
        objective=objective,
        constraints=_reports(system, plant, K, c, K_cr, c_, {}, gains, horizon),
        verification=verification,
        tracking=TrackingAnalysis(
            K_cr=K_cr,
            omega_cr=w_cr,
            gain_margin=K_cr / K if K > 0 else math.inf,
            c1=c[0],
            c2=c[1],
            paper=_paper(plant, m_d_of(c_), c),
            responses=responses,
        ),
    )


class _OutOfTimeError(Exception):
    """options.max_wall_time ran out during the search."""


class _Search:
    """The objective and the worst relative constraint violation as functions of K, each
    computed only when asked for (an inadmissible K needs no simulation of its objective)."""

    def __init__(self, request: TuneRequest, system: DigitalTrackingSystem, plant: tr.Plant):
        self.request, self.system, self.plant = request, system, plant
        o = request.objective
        assert isinstance(o, TrackingObjective)
        self.objective_spec = o
        self.horizon = o.horizon or default_horizon(system)
        self.constraints = cast(TrackingConstraints, request.constraints)
        self.M_d = m_d_of(self.constraints)
        self.filters: dict[float, tuple[float, float] | None] = {}  # every K tried
        self.objectives: dict[float, float] = {}
        self.warm: dict[float, feedforward.Warm] = {}  # where the optimised filter ended
        self.M: dict[float, float] = {}  # the optimised filter's M, checked at its peak
        self.violations: dict[float, float] = {}
        self.least_M = math.inf  # over every K tried, for the infeasibility message
        self.least_overshoot = math.inf
        self.deadline = time.monotonic() + request.options.max_wall_time

    def _in_time(self) -> None:
        if time.monotonic() >= self.deadline:
            raise _OutOfTimeError

    def filter(self, K: float) -> tuple[float, float] | None:
        """The article's filter at K, or the optimal one (None if no filter meets the
        constraints)."""
        if K not in self.filters:
            self._in_time()
            if self.system.feedforward != "optimised":
                self.filters[K] = tr.feedforward(self.system.feedforward, self.plant, K)
            else:
                o, c = self.objective_spec, self.constraints
                problem = feedforward.build_problem(
                    self.plant,
                    K,
                    o.reference.type,
                    o.reference.size,
                    self.horizon,
                    o.measure,
                    self.M_d,
                    c.overshoot_max,
                )
                found = feedforward.optimal_filter(problem, self._warm(K))
                self.filters[K], self.objectives[K] = found.c, found.value
                if found.c is not None:
                    self.warm[K], self.M[K] = found.warm, found.M
        return self.filters[K]

    def _warm(self, K: float) -> feedforward.Warm:
        """The end of the exchange at the nearest K solved (in ratio), else the article's
        velocity filter."""
        if not self.warm:
            return feedforward.Warm()
        return self.warm[min(self.warm, key=lambda k: abs(math.log(k / K)))]

    def objective(self, K: float) -> float:
        c = self.filter(K)
        if c is None:
            return math.inf
        if K not in self.objectives:
            self._in_time()
            o = self.objective_spec
            response = tr.simulate(
                self.plant, K, c, o.reference.type, o.reference.size, self.horizon
            )
            self.objectives[K] = _measure(response, o.measure)
        return self.objectives[K]

    def violation(self, K: float) -> float:
        """max(M/M_d - 1, relative overshoot excess) beyond ROUNDING: <= 0 where every
        constraint holds. The optimised filter exists only where its exchange has held
        M <= M_d (to its tolerance) and the overshoot limit: there it is -1, since at M = M_d
        rounding alone would decide the sign (and a boundary search would chase it)."""
        if K not in self.violations:
            c = self.filter(K)
            if c is None:
                self.violations[K] = math.inf
            else:
                if K in self.M:  # the optimised filter's exchange has held M <= M_d
                    M, violation = self.M[K], -1.0
                else:
                    M = tr.oscillation_index(self.plant, K, c)[0]
                    violation = M / self.M_d - 1.0
                self.least_M = min(self.least_M, M)
                limit = self.constraints.overshoot_max
                if limit is not None and self.system.feedforward != "optimised":
                    over = _overshoot(self.plant, K, c, self.horizon)
                    self.least_overshoot = min(self.least_overshoot, over)
                    violation = max(violation, (over - limit) / max(limit, 1.0))
                self.violations[K] = violation - ROUNDING
        return self.violations[K]


def tune(request: TuneRequest) -> TuneResult:
    """The K (and the optimised filter) of least tracking error within the constraints."""
    t_start = time.perf_counter()
    system = cast(DigitalTrackingSystem, request.system)
    plant = plant_of(system)
    c = cast(TrackingConstraints, request.constraints)
    K_cr, _ = tr.critical_gain(plant)
    lo, hi = request.bounds.get("K", (0.0, K_cr))
    K_hi = min(hi, K_cr * (1 - 1e-9), K_cr / (c.gain_margin_min or 1.0))
    # K > 0 is an open edge: without a lower bound the search stops at a margin above it
    K_lo = lo if lo > 0 else OPEN_EDGE * K_cr
    search = _Search(request, system, plant)
    bounds = {"K": (float(lo), float(hi))}
    reason = ""
    if K_lo >= K_hi:
        reason = f"no K in the bounds [{lo:g}, {hi:g}] is below K_cr = {K_cr:.6g}" + (
            f"/ΔA_min = {K_cr / c.gain_margin_min:.6g}" if c.gain_margin_min else ""
        )
    best = None
    verdict: Status = "infeasible"  # of a search that finds no K
    if not reason:
        try:
            best = _best_K(search, K_lo, K_hi)
        except _OutOfTimeError:
            verdict = "timeout"
            reason = (
                f"the time budget of {request.options.max_wall_time:g} s ran out after "
                f"{len(search.filters)} values of K"
            )
        if best is None and verdict != "timeout":
            span = f"for every K in [{K_lo:.6g}, {K_hi:.6g}]"
            M_d = m_d_of(c)
            if math.isfinite(search.least_M) and search.least_M > M_d:
                reason = f"M >= {search.least_M:.4g} > M_d = {M_d:.4g} {span}"
            elif math.isfinite(search.least_overshoot):
                reason = (
                    f"the step overshoot is >= {search.least_overshoot:.4g} % > "
                    f"{c.overshoot_max:g} % {span} (or never together with M <= M_d)"
                )
            else:  # the optimised filter: at no K a (c1, c2) of M <= M_d (M is c's)
                overshoot = c.overshoot_max
                reason = (
                    f"no filter (c1, c2) meets M <= M_d = {M_d:.4g}"
                    + (f" and the step overshoot <= {overshoot:g} %" if overshoot else "")
                    + f" {span}"
                )
    search.deadline = math.inf  # the budget is the search's: the article's design and the
    # reports after it are a few evaluations, always computed
    M_d = m_d_of(c)
    paper_K = tr.paper_values(plant, M_d)["K_max_eq15"]
    paper = (
        None
        if verdict == "timeout"
        else _paper_result(request, system, plant, search, paper_K, bounds, K_cr)
    )
    stats = dict(  # a "start" here is one K evaluated, scan and refinement together
        starts=len(search.filters),
        starts_converged=len(search.filters),
        starts_agreed=0,
        exchange_rounds=0,
        iterations=0,
        solve_time=time.perf_counter() - t_start,
    )
    if best is None:
        return no_gains(system.type, verdict, reason, paper, stats)
    K = best
    value, filt = search.objective(K), search.filter(K)
    assert filt is not None
    gains = {"K": K} | ({"c1": filt[0], "c2": filt[1]} if system.feedforward == "optimised" else {})
    reports = _reports(system, plant, K, filt, K_cr, c, bounds, {"K": K}, search.horizon)
    t_verify = time.perf_counter()
    verification = None
    if request.options.verify:
        M = tr.oscillation_index(plant, K, filt)[0]
        claims = TrackingClaims(
            K_cr=K_cr,
            M=M,
            M_d=M_d,
            objective=value,
            reference=search.objective_spec.reference,
            measure=search.objective_spec.measure,
            overshoot_max=c.overshoot_max,
            feedforward=system.feedforward,
            gain_margin_min=c.gain_margin_min,
            optimal_within={"K": (K_lo, hi)},  # a minimum at the margin is one there
        )
        verification = verify_tracking(plant, K, filt, claims, search.horizon, request.options)
    verify_time = time.perf_counter() - t_verify
    status, message = "optimal", found_message("K", reports)
    if K <= K_lo * (1 + BOUNDARY_RTOL) and lo <= 0:
        message += (
            f"; the error falls towards the open edge K → 0: answered at the margin "
            f"K = {OPEN_EDGE:g}·K_cr"
        )
    status, message = after_verification(status, message, verification)
    return TuneResult(
        success=status == "optimal",
        status=status,
        message=message,
        system=system.type,
        gains=gains,
        objective=ObjectiveValue(
            name=f"tracking_error ({search.objective_spec.measure})", value=value
        ),
        constraints=reports,
        paper=paper,
        verification=verification,
        solver=SolverStats(**stats, verify_time=verify_time),
    )


def _best_K(search: _Search, K_lo: float, K_hi: float) -> float | None:
    """The admissible K of least objective: a geometric scan, then the best point refined
    within its admissible neighbourhood (whose ends are found exactly, on the side where
    every constraint holds)."""
    grid = np.geomspace(K_lo, K_hi, SCAN)
    violations = [search.violation(float(K)) for K in grid]
    objectives = [
        search.objective(float(K)) if v <= 0 else math.inf
        for K, v in zip(grid, violations, strict=True)
    ]
    admissible = [i for i, value in enumerate(objectives) if math.isfinite(value)]
    if not admissible:
        return None
    i = min(admissible, key=lambda j: objectives[j])
    ends = []
    for j in (i - 1, i + 1):
        if not 0 <= j < len(grid):
            ends.append(float(grid[i]))
        elif violations[j] <= 0:
            ends.append(float(grid[j]))
        else:  # the admissible range ends between: where the violation crosses zero
            ends.append(_admissible_end(search.violation, float(grid[i]), float(grid[j])))
    a, b = sorted(ends)
    candidates = [a, b, float(grid[i])]
    if b > a and not _minimum_at_an_end(search, a, b, float(grid[i])):
        worst = max(objectives[j] for j in admissible)
        res = minimize_scalar(  # an inadmissible K scores worse than any admissible one
            lambda K: search.objective(K) if search.violation(K) <= 0 else 2.0 * worst + 1.0,
            bounds=(a, b),
            method="bounded",
            options={"xatol": 1e-10 * b},
        )
        candidates.append(float(res.x))
    # the same test as the scan's: grid[i] passes it, so some candidate always does
    return min((K for K in candidates if search.violation(K) <= 0), key=search.objective)


BOUNDARY_RTOL = 1e-11  # the constraint boundary in K, relative


def _admissible_end(violation: Callable[[float], float], inside: float, outside: float) -> float:
    """The end of the admissible range between ``inside`` (violation <= 0) and ``outside``
    (> 0): the last K where every constraint holds, to BOUNDARY_RTOL. A bracketing regula
    falsi (Illinois), bisecting where a violation is infinite; it always returns the
    admissible side of the bracket, never a root that may sit a rounding error outside."""
    f_in, f_out = violation(inside), violation(outside)
    last = 0  # which end moved last: +1 inside, -1 outside
    for _ in range(200):
        if abs(outside - inside) <= BOUNDARY_RTOL * max(abs(inside), abs(outside)):
            break
        K = 0.5 * (inside + outside)
        if math.isfinite(f_in) and math.isfinite(f_out) and f_out > f_in:
            secant = inside - f_in * (outside - inside) / (f_out - f_in)
            if min(inside, outside) < secant < max(inside, outside):
                K = secant
        f = violation(K)
        if f <= 0:
            inside, f_in = K, f
            if last == 1:
                f_out /= 2.0
            last = 1
        else:
            outside, f_out = K, f
            if last == -1:
                f_in /= 2.0
            last = -1
    return inside


def _minimum_at_an_end(search: _Search, a: float, b: float, centre: float) -> bool:
    """Whether the best of the ends a, b and the scan point between is an end from which the
    objective rises inwards (a local search would only creep towards that end)."""
    best = min((a, b, centre), key=search.objective)
    if best == centre:
        return False
    inside = best + (1e-6 if best == a else -1e-6) * (b - a)
    return search.violation(inside) <= 0 and search.objective(inside) >= search.objective(best)


def _paper_result(
    request: TuneRequest,
    system: DigitalTrackingSystem,
    plant: tr.Plant,
    search: _Search,
    K: float,
    bounds: dict[str, tuple[float, float]],
    K_cr: float,
) -> PaperResult | None:
    """The article's design: K of eq. 15 with the article's filter (none for "optimised")."""
    if system.feedforward == "optimised" or not 0 < K < K_cr:
        return None
    value, c = search.objective(K), search.filter(K)
    notes = [
        "K of eq. 15, K <= λ_c(M - 1)/M with λ_c = 1/τ (the equivalent open loop for "
        "velocity compensation and τ >> T1, T2)",
        f"approximate K_cr = {tr.paper_values(plant, m_d_of(search.constraints))['K_cr']:.6g} "
        f"against the exact {K_cr:.6g}",
    ]
    assert c is not None
    return PaperResult(
        gains={"K": K},
        objective=ObjectiveValue(
            name=f"tracking_error ({search.objective_spec.measure})", value=value
        ),
        constraints=_reports(
            system, plant, K, c, K_cr, search.constraints, bounds, {"K": K}, search.horizon
        ),
        verification=None,
        notes=notes,
    )


# the evaluator follows the peaks of a largest error (and of the step's overshoot) at least
# this of the largest, each the largest within PEAK_SPACING samples (two periods: the error
# ripples between the sampling instants); a peak below it that rises past the largest after
# a solve shows when the core re-makes the evaluator there, which then follows it
ERROR_FRACTION = 0.5
PEAK_SPACING = 2 * tr.SUBSTEPS
FOLLOWED_FRACTION = 0.9  # the evaluator follows the peaks of |Φ^k| at least this of M_d


def evaluator(request: TuneRequest, near: dict[str, float]) -> Evaluator:
    """The tracking error and the constraints as functions of the gains, simulated as the
    tuning does; the feed-forward filter the system's own (the article's formula for its
    plant, or c1 and c2 among the gains when optimised). M also as pieces: the peaks of
    |Φ^k| at ``near`` within FOLLOWED_FRACTION of M_d (the largest always), each followed
    in frequency (the largest of two has a kink where they cross); a largest error and the
    step's overshoot as pieces too: the samples near their peaks at ``near`` within
    ERROR_FRACTION of the largest, so that each peak is followed in time."""
    system = cast(DigitalTrackingSystem, request.system)
    plant = plant_of(system)
    c = cast(TrackingConstraints, request.constraints)
    spec = cast(TrackingObjective, request.objective)
    horizon = spec.horizon or default_horizon(system)
    K_cr, _ = tr.critical_gain(plant)
    free = {"c1": (-math.inf, math.inf), "c2": (-math.inf, math.inf)}  # the optimised filter's
    bounds = {"K": (0.0, K_cr), **(free if system.feedforward == "optimised" else {})}
    bounds |= request.bounds
    name = f"tracking_error ({spec.measure})"
    M_d = m_d_of(c)
    resonances: list[float] = []  # the peaks of |Φ^k| followed
    error_peaks: list[np.ndarray] = []  # of a largest error: the samples near each peak
    step_peaks: list[np.ndarray] = []  # of the step's overshoot: the samples near each peak
    if 0 < near["K"] < K_cr:
        filt = feedforward_filter(system, plant, near)
        found = tr.peaks(plant, near["K"], filt)
        grid = tr.unit_circle(plant)
        # one piece a peak (the same row twice degenerates the solver's subproblems): two
        # of the grid's rivals zoom in on the same peak, and |Φ^k(1)| = 1 never binds, but
        # its window can reach a narrow resonance that another piece follows
        for v, w in found:
            apart = all(abs(w - u) > grid[1] - grid[0] for u in resonances)
            if v >= FOLLOWED_FRACTION * M_d and w > grid[0] and apart:
                resonances.append(w)
        resonances = resonances or [found[0][1]]
        if spec.measure == "max":
            e = tr.simulate(
                plant, near["K"], filt, spec.reference.type, spec.reference.size, horizon
            ).error
            peaks = major_peaks(np.abs(e), 1 - ERROR_FRACTION, PEAK_SPACING)
            error_peaks = peak_samples(peaks, len(e))
        if c.overshoot_max is not None:
            over = _step(plant, near["K"], filt, horizon) - 1.0
            peaks = major_peaks(over, 1 - ERROR_FRACTION, PEAK_SPACING) if over.max() > 0 else []
            step_peaks = peak_samples(peaks or [int(np.argmax(over))], len(over))

    def evaluate_at(gains: dict[str, float]) -> Evaluation:
        K = gains["K"]
        filt = feedforward_filter(system, plant, gains)
        stable = float(np.max(np.abs(tr.closed_loop_poles(plant, K)))) < 1
        value = math.inf
        objective_pieces = tuple((math.inf,) * len(peak) for peak in error_peaks)
        if stable:
            response = tr.simulate(
                plant, K, filt, spec.reference.type, spec.reference.size, horizon
            )
            value = _measure(response, spec.measure)
            error = np.abs(response.error)
            objective_pieces = tuple(tuple(error[peak].tolist()) for peak in error_peaks)
        step = _step(plant, K, filt, horizon) if step_peaks and stable else None
        reports = _reports(system, plant, K, filt, K_cr, c, {}, gains, horizon, step)
        followed = {"oscillation index M"} | ({"step overshoot"} if step_peaks else set())
        pieces = [r for r in reports if r.name not in followed]
        if step_peaks:  # the overshoot as its samples (the largest of them has kinks)
            overshoot = next(r for r in reports if r.name == "step overshoot")
            for j in np.concatenate(step_peaks):
                at_j = None if step is None else 100.0 * (float(step[j]) - 1.0)
                pieces.append(
                    overshoot.model_copy(
                        update={"value": at_j, "description": "of the step at one sample"}
                    )
                )
        for theta in resonances:
            M = tr.local_peak(plant, K, filt, theta) if stable else math.inf
            pieces.append(
                followed_peak_report(
                    "oscillation index M", M, M_d, f"of |Φ^k| near ωT = {theta:.6g}"
                )
            )
        return Evaluation(
            value,
            ObjectiveValue(name=name, value=value if math.isfinite(value) else None),
            reports,
            {"stability degree": STABILITY_MARGIN / plant.T},
            pieces if resonances or step_peaks else None,
            objective_pieces or None,
        )

    return Evaluator(bounds, evaluate_at)
