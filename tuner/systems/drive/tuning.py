"""Tuning and analysis of the drive: the multi-start exchange solves, the exact check of each
end point, the diagnosis when none meets the constraints, and the report of the gains.

Flow of a tune: the formulation -> multi-start exchange solves -> the best point that meets
every constraint by an exact check -> independent verification -> TuneResult. When no start
finds such a point, two auxiliary problems decide why: the largest stability degree within
the bounds, then the least M with the required degree; either names the blocking constraint
and gives the best compromise.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, cast

import numpy as np

from tuner import family as protocol
from tuner.criteria import (
    peak_gain,
)
from tuner.reports import FEASIBILITY_RTOL, after_verification, constraint_reports
from tuner.solver import ExchangeOutcome, exchange, stability_margins
from tuner.systems.drive.formulation import DriveFormulation, Evaluation, ScanPoint
from tuner.systems.drive.loop import (
    default_bounds,
    degree_ceiling,
    efficiency,
    gain_scales,
    open_loop_error_amplitude,
    program_units,
    scaled,
    triple_pole_start,
)
from tuner.systems.drive.models import BandEfficiencyObjective, DriveSystem, EfficiencyObjective
from tuner.systems.drive.verification import Claims, verify_drive
from tuner.vocabulary import (
    AnalyzeResult,
    ConstraintReport,
    ObjectiveValue,
    Pole,
    SolverStats,
    TuneResult,
)

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, TuneRequest


AGREE_RTOL = 1e-5  # starts whose objectives differ less than this agree

# A start whose log objective on the scan is within this of an admissible end may still lie
# in a better basin (a factor 1.2 in K_E). The scan's second grid, over the cells around the
# points that pass, rates the starts closely: on 80 random drives of bench.run (seeds 1, 31)
# the default ends as well as all six starts at a factor 1.2, and one drive 0.37 % worse
# at 1.0 (its third start, rated 1.07x worse than the first end, reached the better basin).
# On the first grid alone a factor 5 was needed: the README's batch drive reached its better
# basin only from starts rated 4.6-5.8x worse.
SCAN_GAP = math.log(1.2)

# Points of the scan's grid (of 1600) that must pass its test for the starts to stop early:
# on a smaller feasible set a start from a point that fails it can find the better part
# that the grid stepped over (on the first grid alone, before the second: test_tune.py's
# case 2 and a drive of bench.drive_optimality --bounds, each with one passing point)
WIDE = 10

# IPOPT iterations a solve for a start that fails the scan's test on a thin feasible set,
# once another start has ended admissible. On 120 random drives (bench.drive_optimality's
# ranges, default and random boxes) such starts never ended more than 1e-7 better, those
# that did took 25-140 iterations, and those heading for infeasibility up to 400
CAPPED_ITERATIONS = 40


@dataclass
class _Candidate:
    outcome: ExchangeOutcome
    evaluation: Evaluation
    ab: np.ndarray  # (tau*alpha, beta) of the end point
    margin: float  # the stability degree beyond eta the NLP held, 1/s


def tune(request: TuneRequest) -> TuneResult:
    """Optimal gains for the request, verified independently.

    ``status`` is "optimal" only when the verification passed; "infeasible" names the
    blocking constraint and carries the best compromise as ``gains``.
    """
    return _DriveTuning(request, cast(DriveSystem, request.system)).run()


class _DriveTuning:
    def __init__(self, request: TuneRequest, system: DriveSystem) -> None:
        self.request = request
        self.system = system
        self.sc = scaled(self.system)
        bounds = {**default_bounds(self.system), **request.bounds}
        self.bounds = bounds
        self.lo = self.sc.gains_to_x(bounds["k"][0], bounds["k1"][0])
        self.hi = self.sc.gains_to_x(bounds["k"][1], bounds["k1"][1])
        objective = request.objective
        if isinstance(objective, BandEfficiencyObjective):
            self.kind, self.omega = "efficiency_band", (objective.omega_lo, objective.omega_hi)
        elif isinstance(objective, EfficiencyObjective):
            self.kind, self.omega = "efficiency", (objective.omega, objective.omega)
        else:  # the request validator pairs the drive with an efficiency objective
            raise TypeError(f"the drive takes an efficiency objective, not {objective.name!r}")
        self.objective = objective
        self.eta = request.constraints.eta
        self.M_d = request.constraints.seed_M_d
        self.deadline = time.monotonic() + request.options.max_wall_time
        self.rounds = 0
        self.iterations = 0
        self.timed_out = False

    def formulation(self, kind: str) -> DriveFormulation:
        return DriveFormulation(
            self.sc,
            kind,
            self.eta if kind != "degree" else 0.0,
            self.M_d,
            self.lo,
            self.hi,
            self.omega,
        )

    def solve_all(
        self,
        form: DriveFormulation,
        starts: list[ScanPoint],
        adaptive: bool = False,
        capped: bool = False,
    ) -> list[_Candidate]:
        """Local solves from the starts in turn.

        Once a start has ended at a point that meets every constraint: with ``adaptive``,
        only the points that pass the scan's test and that it rates nearly as good (within
        ``SCAN_GAP``) are solved, since one may lie in a better basin; with ``capped``, the
        points that fail the scan's test are solved with at most ``CAPPED_ITERATIONS``
        IPOPT iterations a solve.
        """
        out: list[_Candidate] = []
        best = math.inf
        for start in starts:
            if adaptive and math.isfinite(best) and start.value >= best + SCAN_GAP:
                break
            cap = capped and math.isfinite(best) and not math.isfinite(start.value)
            x0 = form.initial_x(*start.ab)
            candidate = self.solve_one(form.capped(CAPPED_ITERATIONS) if cap else form, x0)
            if candidate is None:
                return out
            out.append(candidate)
            if self.meets_constraints(candidate.evaluation):
                best = min(best, candidate.evaluation.objective)
        return out

    def solve_one(self, form: DriveFormulation, x0: np.ndarray) -> _Candidate | None:
        """The exchange solve from x0, again with a larger margin while the end misses the
        stability check by a hair; None when the time budget ran out first."""
        candidate = None
        for margin in stability_margins(form.eta_required):
            if time.monotonic() >= self.deadline:
                self.timed_out = True
                return candidate
            outcome = exchange(form.with_margin(margin), x0, self.deadline)
            self.rounds += outcome.rounds
            self.iterations += outcome.iterations
            self.timed_out |= outcome.timed_out
            candidate = _Candidate(
                outcome, form.evaluate(outcome.x), form.ab(outcome.x), margin / self.sc.tau
            )
            if not self.just_misses(candidate.evaluation):
                break
            x0 = outcome.x
        return candidate

    def just_misses(self, ev: Evaluation) -> bool:
        """Fails the exact stability check only by a numerical hair: worth a larger margin."""
        required = -self.eta * self.sc.tau
        return (
            not self.meets_constraints(ev)
            and required <= ev.max_real < required + 1e-2 * max(self.eta * self.sc.tau, 1e-2)
            and ev.M <= self.M_d * (1 + 1e-3)
        )

    def meets_constraints(self, ev: Evaluation) -> bool:
        return ev.max_real < -self.eta * self.sc.tau and ev.M <= self.M_d * (1 + FEASIBILITY_RTOL)

    def starts(self, form: DriveFormulation) -> tuple[list[ScanPoint], bool]:
        """The request's own start (options.start), then the scan's points and the
        triple-pole point, those that pass the scan's test first, best first; and whether
        the feasible set is wide on the scan (``WIDE`` grid points pass)."""
        n = self.request.options.starts
        scan, passing = form.scan_starts(n)
        triple = triple_pole_start(self.sc, self.lo, self.hi)
        points = list(scan)
        value = form.rating(*triple)
        if math.isfinite(value) or not any(math.isfinite(p.value) for p in scan):
            points = [ScanPoint(triple, value), *points[: n - 1]]
        points.sort(key=lambda p: p.value)  # stable: with no value, the triple-pole first
        given = self.request.options.start
        if given is not None:
            points = [ScanPoint(self.sc.gains_to_x(given["k"], given["k1"]), -math.inf), *points]
        return points, passing >= WIDE

    def run(self) -> TuneResult:
        t0 = time.perf_counter()
        form = self.formulation(self.kind)
        # M >= |Phi(0)| = 1 always, and the plant fixes the mean of the poles: past either
        # limit only the diagnosis is worth running
        hopeless = (
            self.M_d < 1
            or self.eta >= degree_ceiling(self.sc) / self.sc.tau
            or not form.stable_point_possible()
        )
        candidates = []
        verdict = None
        if not hopeless:
            starts, wide = self.starts(form)
            chosen = "starts" in self.request.options.model_fields_set
            if not chosen and not any(math.isfinite(p.value) for p in starts):
                # no scan point passes: most such problems are infeasible, and the diagnosis
                # proves it in less time than the starts take to fail (or finds a point
                # that meets every constraint, the best start of all)
                verdict = self.diagnose()
                if verdict.proven:
                    starts = []
                elif verdict.feasible is not None:
                    starts = [ScanPoint(tuple(verdict.feasible[:2]), -math.inf), *starts]
            # unless the request asks for a number of starts, on a wide feasible set they
            # stop once the scan rates the rest clearly worse than an admissible end, and on
            # a thin one those that fail the scan's test are cut short after an admissible end
            candidates = self.solve_all(form, starts, wide and not chosen, not wide and not chosen)
        good = [c for c in candidates if self.meets_constraints(c.evaluation)]
        if not good:
            diagnosed_first = verdict is not None  # its feasible point was a start
            verdict = verdict or self.diagnose()
            if verdict.feasible is not None and not diagnosed_first:
                # a feasible point exists: solve again from it
                feasible = ScanPoint(tuple(verdict.feasible[:2]), -math.inf)
                good = [
                    c
                    for c in self.solve_all(form, [feasible])
                    if self.meets_constraints(c.evaluation)
                ]
            if not good:
                solve_time = time.perf_counter() - t0
                return self.result(verdict.compromise, len(candidates), 0, 0, solve_time, verdict)
        solve_time = time.perf_counter() - t0
        best = min(good, key=lambda c: c.evaluation.objective)
        agreed = sum(
            abs(c.evaluation.objective - best.evaluation.objective) <= AGREE_RTOL for c in good
        )
        converged = sum(c.outcome.converged for c in candidates)
        return self.result(
            best.ab, len(candidates), converged, agreed, solve_time, None, best.margin
        )

    def diagnose(self) -> _Verdict:
        """Why no start ended at a point that meets every constraint."""
        if not self.formulation(self.kind).stable_point_possible():
            return _Verdict(
                "no gains within the bounds can be stable: every coefficient of D must be "
                "positive, so k > 0 and k1 > -s/r",
                proven=True,
            )
        degree_form = self.formulation("degree")
        by_degree = self.solve_all(degree_form, self.starts(degree_form)[0])
        if not by_degree:
            return _Verdict("no solve finished", proven=False)
        most_stable = max(by_degree, key=lambda c: -c.evaluation.max_real)
        largest = -most_stable.evaluation.max_real / self.sc.tau
        ceiling = degree_ceiling(self.sc) / self.sc.tau
        if self.eta >= ceiling:
            why = (
                f"stability degree η = {self.eta:g} 1/s is out of reach of any gains: the "
                f"plant fixes the mean of the poles at -{ceiling:.6g} 1/s"
            )
            return _Verdict(why, proven=True, compromise=self.flattest_near(most_stable, largest))
        if largest <= self.eta + stability_margins(self.eta * self.sc.tau)[0] / self.sc.tau:
            if largest <= 0:
                why = "no gains within the bounds make the closed loop stable"
            else:
                why = (
                    f"stability degree η = {self.eta:g} 1/s cannot be reached within the "
                    f"bounds: the largest is {largest:.6g} 1/s"
                )
            return _Verdict(why, proven=True, compromise=self.flattest_near(most_stable, largest))
        # the scan ranks the stable points by their M: the least-M search starts there
        form = self.formulation(self.kind)
        starts = [*(p.ab for p in form.scan_starts(4, least_M=True)[0]), tuple(most_stable.ab)]
        x, least = form.least_M(starts, enough=self.M_d)
        if least <= self.M_d * (1 + FEASIBILITY_RTOL):
            return _Verdict(
                "a point that meets every constraint exists, but no local solve from it "
                "converged; the gains are that point (the least M found with the required "
                "stability degree), not an optimum",
                proven=False,
                compromise=x,
                feasible=x,
            )
        why = (
            f"M <= M_d = {self.M_d:g} cannot hold with stability degree η = {self.eta:g} 1/s "
            f"within the bounds: the least M is {least:.6g}"
        )
        if self.M_d < 1:
            why += " (M >= |Φ(0)| = 1 for every gain)"
        return _Verdict(why, proven=True, compromise=x)

    def flattest_near(self, most_stable: _Candidate, largest: float) -> np.ndarray:
        """The compromise when the degree is out of reach: nearly the largest degree (99.9 %)
        with the least M, rather than whichever point of the degenerate optimum IPOPT hit."""
        if largest <= 0:
            return most_stable.ab
        form = DriveFormulation(
            self.sc, self.kind, 0.999 * largest, self.M_d, self.lo, self.hi, self.omega
        )
        starts = [
            tuple(most_stable.ab),
            triple_pole_start(self.sc, self.lo, self.hi),
        ]
        x, least = form.least_M(starts)
        return x if math.isfinite(least) else most_stable.ab

    def result(
        self,
        x: np.ndarray | None,
        starts: int,
        converged: int,
        agreed: int,
        solve_time: float,
        verdict: _Verdict | None,
        margin: float = 0.0,
    ) -> TuneResult:
        stats = dict(
            starts=starts,
            starts_converged=converged,
            starts_agreed=agreed,
            exchange_rounds=self.rounds,
            iterations=self.iterations,
            solve_time=solve_time,
        )
        if verdict is None:
            status = "optimal"
            message = "optimal gains found"
        elif verdict.proven:
            status, message = "infeasible", verdict.reason
            if x is not None:
                message += "; the gains are the best compromise found"
        elif self.timed_out:
            status, message = "timeout", f"the time budget ran out ({verdict.reason})"
        else:
            status, message = "failed", verdict.reason
        if x is None:
            return TuneResult(
                success=False,
                status=status,
                message=message,
                system="drive",
                gains=None,
                objective=None,
                constraints=[],
                verification=None,
                solver=SolverStats(**stats, verify_time=0.0),
            )
        gains = self.sc.x_to_gains(float(x[0]), float(x[1]))
        report = _report(
            self.system,
            gains,
            self.objective,
            self.eta,
            self.M_d,
            self.bounds,
            margin,
            optimal=status == "optimal",
        )
        t1 = time.perf_counter()
        verification = None
        if self.request.options.verify:
            verification = verify_drive(self.system, gains, report.claims, self.request.options)
        solver = SolverStats(**stats, verify_time=time.perf_counter() - t1)
        if status == "optimal":
            active = [c.name for c in report.constraints if c.active]
            if active:
                message += f"; active: {', '.join(active)}"
            if self.eta == 0 and "stability degree" in active:
                message += (
                    f" (a pole sits at the margin of {margin:.3g} 1/s that keeps the loop off "
                    "the stability edge at η = 0: consider η > 0)"
                )
            if self.timed_out:
                message += "; the time budget cut the multi-start short"
            status, message = after_verification(status, message, verification)
        return TuneResult(
            success=status == "optimal",
            status=status,
            message=message,
            system="drive",
            gains=gains,
            objective=report.objective,
            constraints=report.constraints,
            verification=verification,
            solver=solver,
        )


@dataclass(frozen=True)
class _Verdict:
    """Why there is no optimum: ``proven`` when no gains meet the constraints."""

    reason: str
    proven: bool
    compromise: np.ndarray | None = None
    feasible: np.ndarray | None = None


@dataclass(frozen=True)
class _Report:
    objective: ObjectiveValue | None
    constraints: list[ConstraintReport]
    claims: Claims
    stable: bool
    poles: list[Pole]
    degree: float
    M: float
    M_omega: float


def _report(
    system: DriveSystem,
    gains: dict[str, float],
    objective: EfficiencyObjective | BandEfficiencyObjective | None,
    eta: float,
    M_d: float,
    bounds: dict[str, tuple[float, float]] | None,
    margin: float = 0.0,
    optimal: bool = False,
) -> _Report:
    """Exact values at the gains, from the closed-loop formulas; ``optimal``: the claims
    include that the gains are the optimum within ``bounds``, with the poles held ``margin``
    1/s beyond eta."""
    k, k1 = gains["k"], gains["k1"]
    # on the dimensionless loop (time in units of tau), whose coefficients stay near 1 for a
    # drive of any time unit (in the peak's equation the physical ones span up to tau^12)
    sc = scaled(system)
    loop = sc.loop(*sc.gains_to_x(k, k1))
    roots = np.roots(np.asarray(loop.den, dtype=float)) / sc.tau
    degree = float(-np.max(roots.real))
    stable = degree > 0
    M, w_M = peak_gain(loop.num, loop.den) if stable else (math.inf, math.nan)
    w_M /= sc.tau
    value = None
    omega = None
    if objective is not None:
        if isinstance(objective, BandEfficiencyObjective):
            ke, w = peak_gain(
                loop.efficiency_num,
                loop.den,
                objective.omega_lo * sc.tau,
                objective.omega_hi * sc.tau,
            )
            omega = w / sc.tau
        else:
            omega = objective.omega
            ke = efficiency(system, k, k1, omega)
        psi0 = open_loop_error_amplitude(system, omega)
        value = ObjectiveValue(
            name=objective.name,
            value=ke,
            omega=omega,
            error_amplitude=ke * psi0,
            error_amplitude_open_loop=psi0,
            error_amplitude_program_units=program_units(system, ke * psi0),
        )
    constraints = constraint_reports(
        degree, M, eta, M_d, margin, gains, bounds or {}, gain_scales(system)
    )
    band = (
        (objective.omega_lo, objective.omega_hi)
        if isinstance(objective, BandEfficiencyObjective)
        else None
    )
    claims = Claims(
        efficiency=value.value if value else None,
        omega=omega,
        M=M,
        stability_degree=degree,
        M_d=M_d,
        eta=eta,
        optimal_within=bounds if optimal else None,
        band=band,
        margin=margin,
    )
    return _Report(
        value,
        constraints,
        claims,
        stable,
        [Pole(re=float(r.real), im=float(r.imag)) for r in roots],
        degree,
        M,
        w_M,
    )


def analyze(request: AnalyzeRequest) -> AnalyzeResult:
    """Stability, poles, M, K_E and the verification of given gains (no optimisation)."""
    system = cast(DriveSystem, request.system)
    gains = dict(request.gains)
    c = request.constraints
    objective = cast(EfficiencyObjective | BandEfficiencyObjective | None, request.objective)
    report = _report(system, gains, objective, c.eta, c.seed_M_d, None)
    verification = None
    if request.options.verify:
        # the check is that the formulas and the block diagram agree; whether the limits
        # hold is what ``constraints`` reports
        claims = replace(report.claims, M_d=None, eta=None)
        verification = verify_drive(system, gains, claims, request.options)
    return AnalyzeResult(
        system="drive",
        gains=gains,
        stable=report.stable,
        poles=report.poles,
        stability_degree=report.degree,
        M=report.M if math.isfinite(report.M) else None,
        M_frequency=report.M_omega if math.isfinite(report.M_omega) else None,
        objective=report.objective,
        constraints=report.constraints,
        verification=verification,
    )


def evaluator(request: TuneRequest, near: dict[str, float]) -> protocol.Evaluator:
    """K_E, the stability degree and M as functions of the gains, from the closed-loop
    formulas (exact everywhere: ``near`` is not needed)."""
    system = cast(DriveSystem, request.system)
    objective = cast(EfficiencyObjective | BandEfficiencyObjective, request.objective)
    eta, M_d = request.constraints.eta, request.constraints.seed_M_d
    tau = scaled(system).tau
    margin = stability_margins(eta * tau)[0] / tau

    def evaluate(gains: dict[str, float]) -> protocol.Evaluation:
        r = _report(system, gains, objective, eta, M_d, None, margin)
        value = r.objective.value if r.stable and r.objective else None
        return protocol.Evaluation(
            math.inf if value is None else value,
            r.objective,
            r.constraints,
            {"stability degree": margin},
        )

    return protocol.Evaluator({**default_bounds(system), **request.bounds}, evaluate)
