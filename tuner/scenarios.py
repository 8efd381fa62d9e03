"""Robust tuning: one set of gains for a system and its scenarios.

A request's ``scenarios`` are systems of the system's family (a gain 20 % lower, a longer
delay, another operating point). Every constraint holds on every system; the objective is
aggregated over them (``objective.aggregate``): the largest ("worst", the default), the
mean, or the system's own ("nominal").

The solve is the core's, on each family's formulas (:meth:`Family.evaluator`): each system
is tuned alone first (an infeasible one proves the whole request infeasible; the optima are
the starts, the hardest first), then SLSQP solves the epigraph form (minimise t subject to
J_i <= t; the mean and the nominal take a smooth J_i directly, a t for one in pieces) in the
gains relative to their sizes, with central-difference Jacobians. A largest-of objective
(the largest error over time) enters as its pieces (``Evaluation.objective_pieces``: the
samples about each of its peaks), each bounded by t, so that the solver sees no kink where
two peaks trade places. A solution is re-evaluated with evaluators made at it (a family's
discretisation is fixed, and its peaks are found, where it is made) and solved again,
within ``RESOLVE_REACH`` of it, while the two disagree. Once a start has reached an
admissible end, a further start (which would confirm it) gets ``CONFIRM_SHARE`` of the time
that one took. The answer is verified as a tune is: each system analysed at the gains by its
family (the block-diagram verification), and the optimality check (KKT and a probe,
:mod:`tuner.optimality`) on the aggregated problem, whose objective's pieces are the
systems' peaks within ``PIECE_RTOL`` of the largest (for the mean: the means of one peak a
system).
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize

from tuner.family import Evaluation, Evaluator, Family
from tuner.models import AnalyzeRequest, TuneRequest
from tuner.optimality import Piece, Problem, check_optimality
from tuner.reports import bound_reports, found_message
from tuner.vocabulary import (
    Check,
    ConstraintReport,
    ObjectiveValue,
    ScenarioResult,
    SolverStats,
    TuneResult,
    Verification,
)

__all__ = ["rescued", "robust_tune"]

STEP = 1e-6  # central differences, relative to each gain's size
PIECE_RTOL = 1e-4  # objectives this close to the largest are its pieces (they bind)
ACTIVE_RTOL = 1e-5  # a constraint this close (relative to its scale) to its limit is active
LIMIT_RTOL = 1e-6  # a limit may be missed by this much (relative to its scale)
AGREE_RTOL = 1e-6  # two solves agree / a re-made evaluator agrees within this
MAX_REMAKES = 3  # evaluators re-made at a solution at most this often
CONFIRM_SHARE = 1.0  # a start after an admissible end: this much of its time (at least 1 s)
RESOLVE_REACH = 0.05  # a re-solve's gains within this of its start (relative to their sizes)
SLSQP_ITERATIONS = 200
ALONE_SHARE = 0.5  # of the budget, for tuning each system alone
AGREEMENT_RTOL = 1e-4  # the solve's objective against the family's analysis (its own grid)
OUT_OF_REACH = 1e3  # a value that cannot be evaluated (an unstable loop), in scaled units


class _OutOfTimeError(Exception):
    pass


@dataclass(frozen=True)
class _Limit:
    """One constraint of one system: value >= 0 where it holds, in units of ``scale``."""

    system: int
    name: str
    limit: float  # with the family's margin held beyond it
    upper: bool
    scale: float


def _limits(evaluation: Evaluation, system: int, rate: float, solved: bool = False) -> list[_Limit]:
    """The limits of the reports, or with ``solved`` of the pieces the solver holds."""
    out = []
    for r in evaluation.solved if solved else evaluation.constraints:
        upper = r.sense == "<="
        held = evaluation.held.get(r.name, 0.0)
        limit = r.limit - held if upper else r.limit + held
        out.append(_Limit(system, r.name, limit, upper, max(abs(r.limit), rate)))
    return out


def _slack(limit: _Limit, report: ConstraintReport) -> float:
    """(limit - value)/scale for a maximum, (value - limit)/scale for a minimum."""
    if report.value is None or not math.isfinite(report.value):
        return -OUT_OF_REACH
    gap = limit.limit - report.value if limit.upper else report.value - limit.limit
    return gap / limit.scale


def _agreement(solved: float, analysed: float | None) -> Check:
    """The objective the robust solve held against the family's analysis of the gains."""
    ok = analysed is not None and abs(solved - analysed) <= AGREEMENT_RTOL * abs(analysed)
    return Check(
        name="objective agrees with the analysis",
        passed=ok,
        claimed=solved,
        measured=analysed,
        tolerance=AGREEMENT_RTOL,
        detail="the family's formulas the robust solve held against its analysis of the gains",
    )


@dataclass(frozen=True)
class _End:
    """Where a start's solve ended: the gains, the evaluators made there and their
    evaluations at the gains, and whether SLSQP converged."""

    x: np.ndarray
    evaluators: list[Evaluator]
    evaluations: list[Evaluation]
    converged: bool


class _Robust:
    def __init__(self, family: Family, request: TuneRequest, within_budget: bool = False) -> None:
        """``within_budget``: the answer's verification too (else only the solve)."""
        self.within_budget = within_budget
        self.family = family
        self.request = request
        self.deadline = time.monotonic() + request.options.max_wall_time
        systems = [request.system, *request.scenarios]
        self.labels = ["system", *(f"scenarios[{i}]" for i in range(len(request.scenarios)))]
        single = request.model_copy(update={"scenarios": []})
        self.requests = [single.model_copy(update={"system": s}) for s in systems]
        self.aggregate = request.objective.aggregate or "worst"
        self.names = family.gains(request.system)
        self.rate = 1.0 / family.time_unit(request.system)
        self.scales = family.gain_scales(request.system)
        # a system given twice is solved on once (its copies' rows would be degenerate)
        self.distinct = sorted({systems.index(s) for s in systems})
        self.first = [systems.index(s) for s in systems]
        self.iterations = 0
        self.caches: dict[int, tuple[Sequence[Evaluator], Callable[..., list[Evaluation]]]] = {}

    # --- the functions -------------------------------------------------------------------

    def evaluators(self, near: dict[str, float]) -> list[Evaluator]:
        """One per system, a copy's its original's."""
        made = {i: self.family.evaluator(self.requests[i], near) for i in self.distinct}
        return [made[i] for i in self.first]

    def box(self, evaluators: Sequence[Evaluator]) -> tuple[np.ndarray, np.ndarray]:
        """Every system's gain box at once: their intersection."""
        lo = np.array([max(e.bounds[n][0] for e in evaluators) for n in self.names])
        hi = np.array([min(e.bounds[n][1] for e in evaluators) for n in self.names])
        return lo, hi

    def gains(self, x: np.ndarray) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.names, x, strict=True)}

    def at(self, evaluators: Sequence[Evaluator]) -> Callable[[np.ndarray], list[Evaluation]]:
        """The evaluations at gains by these evaluators, each computed once: a solve's end
        is looked at again by the re-make, the run and the answer."""
        if id(evaluators) not in self.caches:  # (the value keeps the id from being reused)

            @functools.lru_cache(maxsize=4096)
            def evaluated(key: tuple[float, ...]) -> list[Evaluation]:
                if time.monotonic() >= self.deadline:
                    raise _OutOfTimeError
                g = self.gains(np.array(key))
                made = {i: evaluators[i].evaluate(g) for i in self.distinct}
                return [made[i] for i in self.first]

            self.caches[id(evaluators)] = (evaluators, evaluated)
        cached = self.caches[id(evaluators)][1]
        return lambda x: cached(tuple(float(v) for v in x))

    def aggregated(self, evaluations: Sequence[Evaluation], solved: bool = False) -> float:
        """The aggregate of the objectives, or with ``solved`` of what the solver bounds
        (the largest of each one's pieces)."""
        values = [max(e.solved_objective) if solved else e.objective for e in evaluations]
        if self.aggregate == "nominal":
            return values[0]
        return max(values) if self.aggregate == "worst" else float(np.mean(values))

    # --- the solve -----------------------------------------------------------------------

    def weights(self) -> dict[int, float]:
        """Each system's weight in a mean or nominal aggregate (a copy counts as often as it
        is given), by its first index."""
        counted = [0] if self.aggregate == "nominal" else self.first
        return {i: counted.count(i) / len(counted) for i in dict.fromkeys(counted)}

    def bounded(self, pieced: set[int]) -> dict[int, int]:
        """The epigraph variable that bounds each system's objective (or its pieces): one
        for the largest; for the nominal and the mean, one a system whose objective comes
        in pieces (``pieced``), the others' objectives entering the aggregate directly."""
        if self.aggregate == "worst":
            return dict.fromkeys(self.distinct, 0)
        counted = [0] if self.aggregate == "nominal" else self.distinct
        return {i: k for k, i in enumerate(i for i in counted if i in pieced)}

    def solve(
        self, start: np.ndarray, evaluators: Sequence[Evaluator], reach: float = math.inf
    ) -> tuple[np.ndarray, bool, bool]:
        """SLSQP from a start, on the epigraph form (minimise the aggregate, with variables t
        bounding every piece of the objectives they stand for: see :meth:`bounded`), within
        ``reach`` of the start (relative to each gain's size): (the end point, converged,
        stopped at that reach)."""
        at = self.at(evaluators)
        lo, hi = self.box(evaluators)
        sizes = np.array([abs(v) or self.scales[n] for n, v in zip(self.names, start, strict=True)])
        start = np.clip(start, lo, hi)
        near_lo, near_hi = start - reach * sizes, start + reach * sizes
        lo, hi = np.maximum(lo, near_lo), np.minimum(hi, near_hi)
        limits = [
            lim for i in self.distinct for lim in _limits(at(start)[i], i, self.rate, solved=True)
        ]
        reference = abs(self.aggregated(at(start)))
        if not math.isfinite(reference) or reference == 0:
            reference = 1.0
        n = len(self.names)
        pieced = {i for i in self.distinct if at(start)[i].objective_pieces is not None}
        bounded = self.bounded(pieced)
        m = len(set(bounded.values()))
        weights = self.weights()

        def x_of(z: np.ndarray) -> np.ndarray:
            return np.asarray(np.clip(z[:n] * sizes, lo, hi), dtype=float)

        def scaled(value: float) -> float:
            return value / reference if math.isfinite(value) else OUT_OF_REACH

        def constraints(z: np.ndarray) -> np.ndarray:
            evaluations = at(x_of(z))
            rows = [
                _slack(lim, evaluations[lim.system].solved[k]) for k, lim in self._indexed(limits)
            ]
            rows += [
                z[n + k] - scaled(p)
                for i, k in bounded.items()
                for p in evaluations[i].solved_objective
            ]
            return np.array(rows)

        def jacobian(f: Callable[[np.ndarray], Any]) -> Callable[[np.ndarray], np.ndarray]:
            def d(z: np.ndarray) -> np.ndarray:
                columns = []
                for i in range(len(z)):
                    step = np.zeros(len(z))
                    step[i] = STEP * max(abs(z[i]), 1.0)
                    up, down = np.asarray(f(z + step)), np.asarray(f(z - step))
                    columns.append((up - down) / (2 * step[i]))
                return np.array(columns).T

            return d

        def objective(z: np.ndarray) -> float:
            if self.aggregate == "worst":
                return float(z[n])
            evaluations = at(x_of(z))
            return sum(
                w * (z[n + bounded[i]] if i in bounded else scaled(evaluations[i].objective))
                for i, w in weights.items()
            )

        t0 = np.full(m, -math.inf)
        for i, k in bounded.items():
            t0[k] = max(t0[k], *(scaled(p) for p in at(start)[i].solved_objective))
        z0 = np.r_[start / sizes, t0]
        bounds = list(zip(lo / sizes, hi / sizes, strict=True)) + [(None, None)] * m
        out = minimize(
            objective,
            z0,
            jac=jacobian(objective),
            bounds=bounds,
            constraints=[{"type": "ineq", "fun": constraints, "jac": jacobian(constraints)}],
            method="SLSQP",
            options={"maxiter": SLSQP_ITERATIONS, "ftol": 1e-12},
        )
        self.iterations += int(out.nit)
        x = x_of(out.x)
        return x, bool(out.success), bool(np.any((x <= near_lo) | (x >= near_hi)))

    @staticmethod
    def _indexed(limits: list[_Limit]) -> list[tuple[int, _Limit]]:
        """Each limit with its index among its system's constraint reports."""
        counts: dict[int, int] = {}
        out = []
        for lim in limits:
            k = counts.get(lim.system, 0)
            counts[lim.system] = k + 1
            out.append((k, lim))
        return out

    def admissible(self, evaluations: Sequence[Evaluation]) -> bool:
        for i, e in enumerate(evaluations):
            for lim, r in zip(_limits(e, i, self.rate), e.constraints, strict=True):
                slack = _slack(lim, r)
                if slack < -LIMIT_RTOL or (not lim.upper and not r.satisfied):
                    return False
        return all(math.isfinite(e.objective) for e in evaluations)

    def refined(self, start: np.ndarray) -> _End:
        """A solve from ``start`` whose evaluators, re-made at its end (a discretisation
        fixed there, the peaks there followed), agree with it and find it admissible."""
        evaluators = self.evaluators(self.gains(start))
        x, converged, reached = self.solve(start, evaluators)
        for _ in range(MAX_REMAKES):
            remade = self.evaluators(self.gains(x))
            # (a peak the pieces did not follow shows here: the re-made ones follow it)
            before = self.aggregated(self.at(evaluators)(x), solved=True)
            after = self.at(remade)(x)
            evaluators = remade
            agree = abs(self.aggregated(after) - before) <= AGREE_RTOL * abs(before)
            if agree and not reached and self.admissible(after):
                break
            # near its end: a solve from an optimum whose rows changed can run far off (SLSQP
            # weighs a row that was inactive by nothing in its line search)
            try:
                x, converged, reached = self.solve(x, evaluators, RESOLVE_REACH)
            except _OutOfTimeError:  # the last end stands, its evaluators made at it
                return _End(x, evaluators, after, False)
        else:  # the answer's evaluators made at it (its peaks there), whatever the time
            evaluators = self.evaluators(self.gains(x))
            deadline, self.deadline = self.deadline, math.inf
            after = self.at(evaluators)(x)
            self.deadline = deadline
        return _End(x, evaluators, after, converged)

    # --- the answer ----------------------------------------------------------------------

    def run(self, alone: list[TuneResult] | None = None) -> TuneResult:
        """The robust optimum; ``alone``: the systems' own results when already known."""
        t0 = time.perf_counter()
        alone = alone or self.alone()
        for label, result in zip(self.labels, alone, strict=True):
            if result.status == "infeasible":  # (its compromise gains and reports its own)
                return result.model_copy(update={"message": f"{label} alone: {result.message}"})
        starts = self.starts(alone)
        best: tuple[float, _End] | None = None
        tried = agreed = 0
        budget_end, took = self.deadline, 0.0
        for start in starts[: self.request.options.starts]:
            tried += 1
            began = time.monotonic()
            if best is not None:  # a start that would confirm the best: as long as it took
                self.deadline = min(budget_end, began + max(CONFIRM_SHARE * took, 1.0))
            try:
                end = self.refined(start)
            except _OutOfTimeError:
                break
            finally:
                self.deadline = budget_end
            if not self.admissible(end.evaluations):
                continue
            value = self.aggregated(end.evaluations)
            if best is not None and abs(value - best[0]) <= AGREE_RTOL * abs(best[0]):
                agreed += 1
            if best is None or value < best[0] or (end.converged and not best[1].converged):
                best, took = (value, end), time.monotonic() - began
            if agreed:
                break  # two solves reached the same optimum
        ran_out = time.monotonic() >= budget_end
        if best is None:
            unsolved = "".join(
                f"; {label} alone: {r.message}"
                for label, r in zip(self.labels, alone, strict=True)
                if r.gains is None
            )
            if time.monotonic() >= self.deadline or any(r.status == "timeout" for r in alone):
                return self.without_gains(
                    "timeout",
                    f"the time budget ran out before a robust solve ended{unsolved}",
                    t0,
                    tried,
                )
            return self.without_gains(
                "failed",
                "no solve from the systems' own optima reached gains that meet every "
                f"constraint on every system (a local search: they may exist elsewhere){unsolved}",
                t0,
                tried,
            )
        if not self.within_budget:  # the budget is the solve's: the answer's few evaluations
            self.deadline = math.inf
        stats = dict(
            starts=tried,
            starts_converged=tried,
            starts_agreed=agreed + 1,
            exchange_rounds=0,
            iterations=self.iterations,
            solve_time=time.perf_counter() - t0,
        )
        return self.answer(best[1], stats, ran_out)

    def alone(self) -> list[TuneResult]:
        """Each system tuned alone (a copy is its original), unverified, in a fair share of
        ALONE_SHARE of the budget."""
        done: dict[int, TuneResult] = {}
        for k, i in enumerate(self.distinct):
            left = max(self.deadline - time.monotonic(), 1e-9)
            share = ALONE_SHARE * left / (len(self.distinct) - k)
            r = self.requests[i]
            options = r.options.model_copy(update={"verify": False, "max_wall_time": share})
            done[i] = self.family.tune(r.model_copy(update={"options": options}))
        return [done[i] for i in self.first]

    def starts(self, alone: list[TuneResult]) -> list[np.ndarray]:
        """The request's start, then the systems' own optima, the hardest first (the
        nominal's first for a nominal objective)."""
        found = [
            (r.objective.value if r.objective and r.objective.value is not None else -math.inf, i)
            for i, r in enumerate(alone)
            if r.gains is not None
        ]
        if self.aggregate == "nominal":
            found.sort(key=lambda vi: vi[1] != 0)
        else:
            found.sort(reverse=True)
        points = [np.array([alone[i].gains[n] for n in self.names]) for _, i in found]  # type: ignore[index]
        given = self.request.options.start
        if given is not None:
            points.insert(0, np.array([given[n] for n in self.names]))
        return points

    def answer(self, end: _End, stats: dict[str, Any], ran_out: bool) -> TuneResult:
        """The verified answer at a start's end; ``ran_out``: the budget ended the search
        (an end it cut short, not certified, is a "timeout")."""
        x, evaluators, evaluations, converged = (
            end.x,
            end.evaluators,
            end.evaluations,
            end.converged,
        )
        gains = self.gains(x)
        value = self.aggregated(evaluations)
        t1 = time.perf_counter()
        per_system = self.per_system(x, evaluations, evaluators)
        lo, hi = self.box(evaluators)
        box = {n: (float(a), float(b)) for n, a, b in zip(self.names, lo, hi, strict=True)}
        reports = self.tightest(evaluations) + bound_reports(gains, box, self.scales)
        verification = None
        status, message = (
            "optimal",
            found_message("robust gains" if self.request.scenarios else "gains", reports),
        )
        if self.request.options.verify:
            verification = self.verification(x, evaluators, per_system, box)
            if not verification.passed:
                failed = [c.name for c in verification.checks if not c.passed]
                status = "failed"
                message = f"the independent verification failed: {'; '.join(failed)}"
        if not converged and status == "optimal":
            if verification is None:
                status, message = "failed", "the robust solve did not converge"
            else:  # SLSQP stalls on its finite differences' noise at an optimum, too
                message += (
                    "; SLSQP stopped short of its own tolerance, and the optimality check "
                    "(first-order conditions and a local probe) certifies the point"
                )
        if status == "failed" and ran_out:  # its best end, not certified in the time
            status = "timeout"
            message = f"the time budget ran out before the robust solve ended: {message}"
        objective = evaluations[0].report
        robust = bool(self.request.scenarios)
        if robust or objective is None:
            name = objective.name if objective else "objective"
            of = f"{len(evaluations)} systems"
            objective = ObjectiveValue(name=f"{name}, {self.aggregate} of {of}", value=value)
        return TuneResult(
            success=status == "optimal",
            status=status,
            message=message,
            system=self.request.system.type,
            gains=gains,
            objective=objective,
            constraints=reports,
            paper=None,
            verification=verification,
            solver=SolverStats(**stats, verify_time=time.perf_counter() - t1),
            scenarios=per_system if robust else [],
            binding=[s.scenario for s in per_system if s.binding] if robust else [],
        )

    def binds(self, evaluations: Sequence[Evaluation]) -> list[bool]:
        largest = max(e.objective for e in evaluations)
        out = []
        for i, e in enumerate(evaluations):
            piece = (self.aggregate == "worst" and e.objective >= largest * (1 - PIECE_RTOL)) or (
                self.aggregate == "nominal" and i == 0
            )
            active = any(
                abs(_slack(lim, r)) <= ACTIVE_RTOL
                for lim, r in zip(_limits(e, i, self.rate), e.constraints, strict=True)
            )
            out.append(piece or active)
        return out

    def per_system(
        self, x: np.ndarray, evaluations: list[Evaluation], evaluators: list[Evaluator]
    ) -> list[ScenarioResult]:
        """Each system's objective and constraints at the gains, and with ``verify`` its
        family's analysis (the block-diagram verification)."""
        out = []
        for i, (label, r, e, binding) in enumerate(
            zip(self.labels, self.requests, evaluations, self.binds(evaluations), strict=True)
        ):
            verification = None
            if r.options.verify:
                analysis = self.family.analyze(
                    AnalyzeRequest(
                        system=r.system,
                        gains=self.gains(x),
                        objective=r.objective,
                        constraints=r.constraints,
                        # the system's responses for the plots
                        options=r.options.model_copy(
                            update={"series": r.options.series and i == 0}
                        ),
                    )
                )
                verification = analysis.verification
                if verification is not None and analysis.objective is not None:
                    agrees = _agreement(e.objective, analysis.objective.value)
                    verification = verification.model_copy(
                        update={
                            "checks": [*verification.checks, agrees],
                            "passed": verification.passed and agrees.passed,
                        }
                    )
            out.append(
                ScenarioResult(
                    scenario=label,
                    objective=e.report,
                    constraints=e.constraints,
                    verification=verification,
                    binding=binding,
                )
            )
        return out

    def tightest(self, evaluations: list[Evaluation]) -> list[ConstraintReport]:
        """Each constraint as it stands on the system where it is tightest."""
        best: dict[str, tuple[float, ConstraintReport, str]] = {}
        for i, e in enumerate(evaluations):
            for lim, r in zip(_limits(e, i, self.rate), e.constraints, strict=True):
                slack = _slack(lim, r)
                if r.name not in best or slack < best[r.name][0]:
                    best[r.name] = (slack, r, self.labels[i])
        return [
            r.model_copy(update={"description": f"{r.description} (tightest on {label})"})
            for _, r, label in best.values()
        ]

    def verification(
        self,
        x: np.ndarray,
        evaluators: list[Evaluator],
        per_system: list[ScenarioResult],
        box: dict[str, tuple[float, float]],
    ) -> Verification:
        """Each system's own verification, and the optimality check of the aggregate."""
        checks = []
        for s in per_system:
            v = s.verification
            passed = v is not None and v.passed
            failed = [c.name for c in v.checks if not c.passed] if v else []
            checks.append(
                Check(
                    name=f"{s.scenario}: verification",
                    passed=passed,
                    detail="its family's block-diagram verification at the gains"
                    + (f"; failed: {', '.join(failed)}" if failed else ""),
                )
            )
        names = [r.name for s in per_system for r in s.constraints]
        check, optimality = check_optimality(
            self.problem(x, evaluators, box), list(dict.fromkeys(names))
        )
        check = check.model_copy(
            update={
                "detail": "first-order conditions and a local probe of the aggregate on every "
                f"system's formulas: {optimality.detail}"
            }
        )
        checks.append(check)
        nominal = per_system[0].verification
        assert nominal is not None
        return nominal.model_copy(
            update={
                "passed": all(c.passed for c in checks),
                "checks": checks,
                "optimality": optimality,
            }
        )

    def problem(
        self, x: np.ndarray, evaluators: list[Evaluator], box: dict[str, tuple[float, float]]
    ) -> Problem:
        """The aggregated problem at the gains, in the families' formulas."""
        at = self.at(evaluators)
        evaluations = at(x)

        def aggregate(y: np.ndarray) -> float:
            return self.aggregated(at(y))

        def piece(y: np.ndarray, i: int, j: int | None) -> float:
            e = at(y)[i]
            return e.objective if j is None else e.objective_peaks[j]

        def binding(systems: Sequence[int]) -> list[tuple[int, int | None]]:
            """The objective's peaks on the systems within PIECE_RTOL of their largest (a
            system's objective itself where none of its peaks reaches it: the peaks were
            found before the last solve moved the gains)."""
            floor = max(evaluations[i].objective for i in systems) * (1 - PIECE_RTOL)
            out: list[tuple[int, int | None]] = []
            for i in systems:
                if evaluations[i].objective >= floor:
                    peaks = enumerate(evaluations[i].objective_peaks)
                    out += [(i, j) for j, v in peaks if v >= floor] or [(i, None)]
            return out

        if self.aggregate == "mean":
            # a mean of largest-ofs is the largest of the means of one piece a system (its
            # subdifferential the sum of theirs)
            weights = [self.weights()[i] for i in self.distinct]

            def mean_of(y: np.ndarray, chosen: tuple[tuple[int, int | None], ...]) -> float:
                return sum(w * piece(y, i, j) for w, (i, j) in zip(weights, chosen, strict=True))

            choices = itertools.product(*(binding([i]) for i in self.distinct))
            pieces = tuple(functools.partial(mean_of, chosen=chosen) for chosen in choices)
        else:
            systems = self.distinct if self.aggregate == "worst" else [0]
            pieces = tuple(functools.partial(piece, i=i, j=j) for i, j in binding(systems))
        constraints = []
        for i in self.distinct:
            for k, lim in enumerate(_limits(evaluations[i], i, self.rate, solved=True)):

                def value(y: np.ndarray, i: int = i, k: int = k) -> float:
                    v = at(y)[i].solved[k].value
                    return math.nan if v is None else v

                constraints.append(
                    Piece(lim.name, value, lim.limit, lim.upper, lim.scale, ACTIVE_RTOL * lim.scale)
                )

        def admissible(y: np.ndarray) -> bool:
            return self.admissible(at(y))

        return Problem(
            names=self.names,
            x=x,
            lower=np.array([box[n][0] for n in self.names]),
            upper=np.array([box[n][1] for n in self.names]),
            sizes=np.array([abs(v) or self.scales[n] for n, v in zip(self.names, x, strict=True)]),
            objective=aggregate,
            pieces=pieces,
            constraints=tuple(constraints),
            admissible=admissible,
        )

    def without_gains(self, status: Any, message: str, t0: float, starts: int) -> TuneResult:
        return TuneResult(
            success=False,
            status=status,
            message=message,
            system=self.request.system.type,
            gains=None,
            objective=None,
            constraints=[],
            verification=None,
            solver=SolverStats(
                starts=starts,
                starts_converged=0,
                starts_agreed=0,
                exchange_rounds=0,
                iterations=self.iterations,
                solve_time=time.perf_counter() - t0,
                verify_time=0.0,
            ),
        )


def robust_tune(family: Family, request: TuneRequest) -> TuneResult:
    """The gains that minimise the aggregated objective over the request's system and
    scenarios with every constraint on each, verified (see the module's docstring)."""
    return _Robust(family, request).run()


def rescued(family: Family, request: TuneRequest, result: TuneResult, left: float) -> TuneResult:
    """A family's result that stopped short of a verified optimum ("failed", or "timeout"
    with time left) with gains that meet its constraints, solved again from them by the
    robust solve on the family's formulas and verified the same way, both within ``left``
    seconds: the verified optimum, with the family's article design and baselines beside
    it, or the family's result as it was (where the budget ran out before that solve
    ended, a "failed" one becomes a "timeout": more time might have certified it)."""
    if result.status not in ("failed", "timeout") or not result.gains:
        return result
    if left <= 0:
        return _out_of_time(result)
    options = request.options.model_copy(update={"max_wall_time": left})
    solve = _Robust(family, request.model_copy(update={"options": options}), within_budget=True)
    try:
        polished = solve.run(alone=[result])
    except _OutOfTimeError:  # the verification of its answer ran out
        return _out_of_time(result)
    if polished.status == "timeout":
        return _out_of_time(result)
    if polished.status != "optimal":
        return result
    message = (
        f"{polished.message} (the family's solver stopped short: {result.message}; solved "
        "again from its gains on the family's formulas)"
    )
    return polished.model_copy(
        update={"message": message, "paper": result.paper, "baselines": result.baselines}
    )


def _out_of_time(result: TuneResult) -> TuneResult:
    """A family's result whose solve again from its gains the budget cut short."""
    if result.status != "failed":
        return result
    message = (
        "the time budget ran out before the family's gains were solved again from them and "
        f"verified: {result.message}"
    )
    return result.model_copy(update={"status": "timeout", "message": message})
