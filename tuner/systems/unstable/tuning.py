"""Tuning and analysis of the unstable object (seed 001): the article's design beside the
optimised one, both verified on the block diagram.

The objective is the ISE (or ITAE) of the normalised step error; the constraints Hurwitz
with a stability degree, M <= M_d, the gain bounds and optionally the peak |u| <= u_max.

"""

from __future__ import annotations

import math
import time
from dataclasses import astuple, replace
from typing import TYPE_CHECKING, cast

import numpy as np

from tuner.family import Evaluation, Evaluator
from tuner.reports import (
    FEASIBILITY_RTOL,
    after_verification,
    constraint_reports,
    found_message,
    no_gains,
)
from tuner.solver import stability_margins
from tuner.systems.unstable.formulation import ExchangeTotals, optimise, optimise_itae
from tuner.systems.unstable.loops import (
    Design,
    Limits,
    Object,
    evaluate,
    gain_names,
    gain_scales,
    loop_of,
    object_of,
)
from tuner.systems.unstable.models import (
    UnstableConstraints,
    UnstableObjectSystem,
    UnstableTuneFields,
)
from tuner.systems.unstable.paper import paper_design
from tuner.systems.unstable.starts import scanned_starts, stable_starts
from tuner.systems.unstable.verification import UnstableClaims, verify_unstable
from tuner.vocabulary import (
    AnalyzeResult,
    ConstraintReport,
    ObjectiveValue,
    PaperResult,
    Pole,
    SolverStats,
    TuneResult,
    Verification,
)

if TYPE_CHECKING:
    from tuner.models import AnalyzeRequest, TuneRequest


def default_bounds(
    system: UnstableObjectSystem, given: dict[str, tuple[float, float]]
) -> dict[str, tuple[float, float]]:
    """T_nd and T_u within 1e-3..1e3 (1e4 for T_u) of the object's time unit a0^(1/3), and
    k_dif from 0 to where k_p1 is 1e3 time units; k_nd and k_n the user must give."""
    t0 = system.a0 ** (1.0 / 3.0)
    # (k_nd's natural size in place of an upper bound of 0, which no stable loop meets)
    k_max = (
        given["k_nd"][1]
        if given["k_nd"][1] > 0
        else gain_scales(system.a0, system.k_oy, system.k_oc)["k_nd"]
    )
    defaults = {
        "T_nd": (1e-3 * t0, 1e3 * t0),
        "k_dif": (0.0, 1e3 * t0 / (k_max * system.k_oy * system.k_oc)),
        "T_u": (1e-3 * t0, 1e4 * t0),
    }
    names = gain_names(system.loops)
    return {n: given.get(n) or defaults[n] for n in names}


def _claims(
    obj: Object,
    design: Design,
    limits: UnstableConstraints | None,
    optimal: tuple[str, dict[str, tuple[float, float]], float] | None = None,
) -> UnstableClaims:
    """The formulas' values; with ``limits`` the verification also checks them, and with
    ``optimal`` (the objective's name, the gain box and the margin beyond eta, 1/s) that
    the design is the optimum."""
    loop = loop_of(obj, design.gains)
    itae = design.itae if math.isfinite(design.itae) else None
    u_peak = design.u_peak if math.isfinite(design.u_peak) else None
    static = loop.num[-1] / loop.den[-1]
    return UnstableClaims(
        design.ise,
        design.M,
        design.stability_degree,
        static,
        limits.seed_M_d if limits else None,
        limits.eta if limits else None,
        itae,
        u_peak,
        limits.u_max if limits else None,
        *(optimal or ()),
    )


def _objective(name: str, design: Design) -> ObjectiveValue:
    value = design.itae if name == "itae" else design.ise
    return ObjectiveValue(name=name, value=value if math.isfinite(value) else None)


def _margin(system: UnstableObjectSystem, c: UnstableConstraints) -> float:
    """The stability degree beyond eta that the optimiser holds, 1/s."""
    t0 = float(system.a0 ** (1.0 / 3.0))
    return stability_margins(c.eta * t0)[0] / t0


def _reports(
    system: UnstableObjectSystem,
    design: Design,
    c: UnstableConstraints,
    bounds: dict[str, tuple[float, float]],
    margin: float = 0.0,
) -> list[ConstraintReport]:
    scales = gain_scales(system.a0, system.k_oy, system.k_oc)
    reports = constraint_reports(
        design.stability_degree, design.M, c.eta, c.seed_M_d, margin, design.gains, bounds, scales
    )
    if c.u_max is not None:
        peak = design.u_peak
        reports.insert(
            2,
            ConstraintReport(
                name="control effort |u|",
                value=peak if math.isfinite(peak) else None,
                limit=c.u_max,
                satisfied=peak <= c.u_max * (1 + FEASIBILITY_RTOL),
                active=peak >= c.u_max * (1 - 1e-5),
                description="peak |u(t)| of the PD regulator's output for a unit set-point "
                "step <= u_max",
                sense="<=",
            ),
        )
    return reports


def _verified(
    obj: Object,
    design: Design,
    request: TuneRequest,
    limits: bool,
    optimal: tuple[str, dict[str, tuple[float, float]], float] | None = None,
) -> tuple[Verification | None, float]:
    """The verification of a design; with ``limits`` it also checks M_d and eta, with
    ``optimal`` (see _claims) its optimality."""
    if not request.options.verify or not math.isfinite(design.ise):
        return None, 0.0
    t = time.perf_counter()
    claims = _claims(
        obj, design, cast(UnstableConstraints, request.constraints) if limits else None, optimal
    )
    v = verify_unstable(obj, design.gains, claims, request.options)
    return v, time.perf_counter() - t


def _paper(
    obj: Object,
    system: UnstableObjectSystem,
    request: TuneRequest,
    bounds: dict[str, tuple[float, float]],
) -> tuple[PaperResult, dict[str, float]]:
    """The article's design with its verification, and its gains."""
    hi = {n: b[1] for n, b in bounds.items()}
    options = cast(UnstableTuneFields, request).paper
    k = options.k or min(hi["k_nd"], hi["k_n"])
    d = paper_design(obj, k, options.xi, system.loops, options.t_u_factor)
    gains = {"k_nd": d.k_nd, "k_n": d.k_n, "T_nd": d.T_nd, "k_dif": d.k_dif}
    if d.T_u is not None:
        gains["T_u"] = d.T_u
    design = evaluate(
        obj, gains, with_itae=request.objective.name == "itae", with_effort=_proper(system)
    )
    # the paper's design is reported whether or not it meets the limits: its verification
    # checks the formulas, its constraint report the limits
    verification, _ = _verified(obj, design, request, limits=False)
    notes = [
        "eq. 7 at the smallest relative error (Δ = 0): T_nd = -1/p of a stable pole of the "
        "object, whose zero then cancels it",
        "eq. 9 takes k_p2 - 1 ≈ k_p2: the exact damping of eq. 8 is "
        f"ξ·sqrt(k_p2/(k_p2 - 1)) = {d.xi_eq8:.6g}",
    ]
    if system.T_f:
        notes.append("the article's formulas are for the ideal PD: they ignore T_f")
    paper = PaperResult(
        gains=gains,
        objective=_objective(request.objective.name, design),
        constraints=_reports(
            system, design, cast(UnstableConstraints, request.constraints), bounds
        ),
        verification=verification,
        notes=notes,
    )
    return paper, gains


def _proper(system: UnstableObjectSystem) -> bool:
    """Whether u/x_set is proper (a finite peak |u|): not with an ideal PD in two loops."""
    return system.loops == 3 or system.T_f > 0


def degree_ceiling(system: UnstableObjectSystem, limits: Limits) -> float:
    """An upper bound on the stability degree within the gain bounds, 1/s: the product of
    the poles' moduli is the characteristic polynomial's constant over its leading
    coefficient, (k_p2 - 1)/a0 (two loops) or k_p2/(a0·T_u) (three), over T_f as well with
    the filter, so every pole left of -eta needs eta^n below it."""
    hi = limits.hi
    k_p2 = hi["k_nd"] * hi["k_n"] * system.k_oy * system.k_oc
    product = (k_p2 - 1 if system.loops == 2 else k_p2 / limits.lo["T_u"]) / system.a0
    order = system.loops + 1
    if system.T_f:
        product, order = product / system.T_f, order + 1
    return float(max(product, 0.0) ** (1.0 / order))


def _infeasibility(system: UnstableObjectSystem, c: UnstableConstraints, limits: Limits) -> str:
    """The reason no gains within the bounds can meet the limits, when one is exact."""
    ko = system.k_oy * system.k_oc
    hi = limits.hi
    k_p2_max = hi["k_nd"] * hi["k_n"] * ko
    if c.seed_M_d < 1:
        return "M >= 1 for every gain (M is normalised by |W(0)|), so M_d < 1 cannot hold"
    if k_p2_max <= 1:
        return (
            f"k_p2 = k_n·k_nd·k_oy·k_oc <= {k_p2_max:.6g} within the bounds, but stability "
            "needs k_p2 > 1 (eq. 3)"
        )
    ceiling = degree_ceiling(system, limits)
    if ceiling <= c.eta:
        product = "(k_p2 - 1)/a0" if system.loops == 2 else "k_p2/(a0·T_u)"
        return (
            f"stability degree η = {c.eta:g} 1/s cannot be reached within the bounds: the "
            f"product of the poles' moduli is {product}{'/T_f' if system.T_f else ''}, so "
            f"the degree is at most {ceiling:.6g} 1/s"
        )
    if c.u_max is not None:
        # holding x(inf) against the unstable object takes u(inf) = -x(inf)/k_oy, and
        # x(inf) = k_p2/(k_oc*(k_p2 - 1)) in two loops, 1/k_oc in three
        hold = 1.0 / ko if system.loops == 3 else k_p2_max / ((k_p2_max - 1) * ko)
        if c.u_max < hold * (1 - 1e-12):
            return (
                f"holding the set point takes |u(∞)| >= {hold:.6g} within the bounds "
                f"(|u(∞)| = x(∞)/k_oy), above u_max = {c.u_max:g}"
            )
    return ""


ITAE_SEED_DEGREES = (0.01, 0.03, 0.1)  # in 1/a0^(1/3)


def _itae_seeds(
    obj: Object, limits: Limits, candidates: dict[str, dict[str, float]]
) -> list[Design]:
    """The candidates that meet the limits, least exact ITAE first.

    The ISE optimum is a poor first seed at eta = 0: its PD zero nearly cancels a slow pole
    (T_nd at its bound of 1e3 time units), whose tail weighs little in the ISE and much in
    the ITAE and rings through more sign changes of e than the ITAE NLP follows, so rounds
    of seconds each were rejected until the budget ran out (on bench.unstable_properties'
    three-loop ITAE objects the stable starts' ITAE was 2-4 times lower)."""
    effort = limits.u_max is not None
    seeds = []
    for name, gains in candidates.items():
        design = evaluate(obj, gains, with_effort=effort)
        if limits.met_by(design):
            design = evaluate(obj, gains, with_itae=True, with_effort=effort)
            if math.isfinite(design.itae):
                seeds.append(replace(design, origin=name))
    return sorted(seeds, key=lambda d: d.itae)


def tune(request: TuneRequest) -> TuneResult:
    """The least-ISE (or ITAE) gains within the limits, beside the article's design."""
    system = cast(UnstableObjectSystem, request.system)
    t_start = time.perf_counter()
    deadline = time.monotonic() + request.options.max_wall_time
    obj = object_of(system)
    c = cast(UnstableConstraints, request.constraints)
    bounds = default_bounds(system, dict(request.bounds))
    limits = Limits(
        lo={n: b[0] for n, b in bounds.items()},
        hi={n: b[1] for n, b in bounds.items()},
        M_d=c.seed_M_d,
        eta=c.eta,
        u_max=c.u_max,
    )
    paper = None
    try:
        paper, pg = _paper(obj, system, request, bounds)
        starts = {
            "the article's design": pg,
            "the article's design with k_dif doubled": pg | {"k_dif": 2 * pg["k_dif"]},
            "the article's design with k_dif halved": pg | {"k_dif": pg["k_dif"] / 2},
            "the article's design with T_nd × 1.5": pg | {"T_nd": 1.5 * pg["T_nd"]},
        }
    except (ValueError, ArithmeticError):  # the article's synthesis does not apply
        middle = {
            n: math.sqrt(max(limits.lo[n], 1e-12 * limits.hi[n]) * limits.hi[n]) for n in bounds
        }
        starts = {
            **stable_starts(obj, system.loops, limits),
            "the geometric middle of the gain box": middle,
        }
    if request.options.start is not None:
        starts = {"the given start (options.start)": dict(request.options.start), **starts}
    reason = _infeasibility(system, c, limits)
    best, totals = None, ExchangeTotals(0, 0, 0, 0, 0)
    if not reason:
        best, totals = optimise(obj, system.loops, limits, starts, deadline)

    def more_starts(more: dict[str, dict[str, float]]) -> None:
        """Solves from more starts, their best end kept where it is better."""
        nonlocal best, totals
        again, extra = optimise(obj, system.loops, limits, more, deadline)
        starts.update(more)
        totals = ExchangeTotals(*map(sum, zip(astuple(totals), astuple(extra), strict=True)))
        if again is not None and (
            best is None or (again.converged, -again.ise) > (best.converged, -best.ise)
        ):
            best = again

    if not reason and paper is not None and (best is None or not best.converged):
        more_starts(stable_starts(obj, system.loops, limits))  # the article's design led nowhere
    least_M = None  # the scan's design of least M, for the message of a failure
    if not reason and best is None:  # the last resort
        scanned, least_M = scanned_starts(obj, system.loops, limits)
        more_starts(scanned)
    iterations = totals.iterations
    if best is not None and request.objective.name == "itae":
        candidates = {f"the ISE optimum ({best.origin})": best.gains, **starts}
        # continuation in eta, slow poles kept off: the first step from the ISE optimum
        # and the starts, each next one from the last one's end only, until one fails (a
        # larger eta lies further out of reach: the starts' failing solves at each eta had
        # taken problem 48 of bench.unstable_properties' 60 past the budget)
        previous, last_eta = {"": best.gains} | starts, -math.inf
        for degree in ITAE_SEED_DEGREES:
            eta = max(c.eta, degree / obj.time_scale)
            if eta == last_eta:  # (the request's eta above this degree: the same search)
                continue
            last_eta = eta
            faster, more = optimise(obj, system.loops, replace(limits, eta=eta), previous, deadline)
            iterations += more.iterations
            if faster is None or not faster.converged:
                break
            candidates[f"the ISE optimum at eta = {eta:.3g}"] = faster.gains
            previous = {"": faster.gains}
        if paper is not None:
            candidates["the article's design"] = pg
        # a descent from the least-ITAE seed, and when it does not converge one from the
        # ISE optimum (the previous first seed, which found a lower ITAE where it cancels
        # the object's own slow pole, a2 = -1 in seconds)
        seeds = _itae_seeds(obj, limits, candidates)
        ise_optimum = [d for d in seeds[1:] if d.gains == best.gains]
        descents = [best]  # (no seed when every candidate's error rings past sampling)
        for seed in seeds[:1] + ise_optimum:
            descent, n = optimise_itae(obj, system.loops, limits, seed, deadline)
            descents.append(descent)
            iterations += n
            if descent.converged:
                break
        best = min(descents[1:] or descents, key=lambda d: d.itae)
    stats = dict(
        starts=totals.solved,
        starts_converged=totals.converged,
        starts_agreed=totals.agreed,
        exchange_rounds=totals.rounds,
        iterations=iterations,
        solve_time=time.perf_counter() - t_start,
    )
    if best is None:
        if reason:
            status, message = "infeasible", reason
        elif time.monotonic() >= deadline:
            status, message = "timeout", "the time budget ran out"
        else:
            message = (
                "no start reached a point that meets every constraint, nor did a scan of the "
                "gain box find one"
            )
            if least_M is not None:
                at = ", ".join(f"{n} = {v:.6g}" for n, v in least_M.gains.items())
                message += (
                    f"; the least M among its points beyond the stability degree is "
                    f"{least_M.M:.6g} (M_d = {c.seed_M_d:g}), at {at}"
                )
            status = "failed"
        return no_gains(system.type, status, message, paper, stats)
    if math.isnan(best.u_peak) and _proper(system):
        best = replace(best, u_peak=evaluate(obj, best.gains, with_effort=True).u_peak)
    margin = _margin(system, c)
    optimal = (request.objective.name, bounds, margin) if best.converged else None
    verification, verify_time = _verified(obj, best, request, limits=True, optimal=optimal)
    reports = _reports(system, best, c, bounds, margin)
    status, message = "optimal", found_message("gains", reports)
    if best.note:
        message += f" ({best.note})"
    if not best.converged:
        timed_out = time.monotonic() >= deadline
        status = "timeout" if timed_out else "failed"
        why = "no local solve converged to a certified optimum"
        if timed_out:
            why = "the time budget ran out before a local solve converged to a certified optimum"
        message = (
            f"{why}; the gains are {best.origin}: the best point found that meets every constraint"
        )
    status, message = after_verification(status, message, verification)
    return TuneResult(
        success=status == "optimal",
        status=status,
        message=message,
        system=system.type,
        gains=best.gains,
        objective=_objective(request.objective.name, best),
        constraints=reports,
        paper=paper,
        verification=verification,
        solver=SolverStats(**stats, verify_time=verify_time),
    )


def analyze(request: AnalyzeRequest) -> AnalyzeResult:
    """Poles, M, ISE and the verification of given gains."""
    system = cast(UnstableObjectSystem, request.system)
    obj = object_of(system)
    gains = dict(request.gains)
    name = request.objective.name if request.objective is not None else "ise"
    design = evaluate(obj, gains, with_itae=name == "itae", with_effort=_proper(system))
    # the poles in the object's time scale, where the coefficients stay near 1 (see evaluate)
    loop = loop_of(obj.in_time_scale(), obj.gains_in_time_scale(gains))
    roots = np.roots(np.asarray(loop.den, dtype=float)) / obj.time_scale
    c = cast(UnstableConstraints, request.constraints)
    verification = None
    if request.options.verify:
        claims = _claims(obj, design, None)
        verification = verify_unstable(obj, gains, claims, request.options)
    stable = design.stability_degree > 0
    return AnalyzeResult(
        system=system.type,
        gains=gains,
        stable=stable,
        poles=[Pole(re=float(r.real), im=float(r.imag)) for r in roots],
        stability_degree=design.stability_degree,
        M=design.M if stable else None,
        M_frequency=None,
        objective=_objective(name, design) if stable else ObjectiveValue(name=name, value=None),
        constraints=_reports(system, design, c, {}),
        verification=verification,
    )


def evaluator(request: TuneRequest, near: dict[str, float]) -> Evaluator:
    """ISE (or ITAE), the stability degree, M and the peak |u| as functions of the gains,
    from the closed-loop formulas (exact everywhere: ``near`` is not needed)."""
    system = cast(UnstableObjectSystem, request.system)
    c = cast(UnstableConstraints, request.constraints)
    obj = object_of(system)
    name = request.objective.name
    margin = _margin(system, c)

    def evaluate_at(gains: dict[str, float]) -> Evaluation:
        design = evaluate(obj, gains, with_itae=name == "itae", with_effort=c.u_max is not None)
        report = _objective(name, design)
        return Evaluation(
            math.inf if report.value is None else report.value,
            report,
            _reports(system, design, c, {}, margin),
            {"stability degree": margin},
        )

    return Evaluator(default_bounds(system, dict(request.bounds)), evaluate_at)
