"""The constraint report of a result: each constraint's value, limit and whether it is active."""

from __future__ import annotations

import math
from typing import Any

from tuner.vocabulary import ConstraintReport, PaperResult, SolverStats, TuneResult, Verification

__all__ = [
    "FEASIBILITY_RTOL",
    "after_verification",
    "bound_reports",
    "constraint_reports",
    "followed_peak_report",
    "found_message",
    "no_gains",
    "priced",
]

FEASIBILITY_RTOL = 1e-6  # M may exceed M_d by this much at a returned point


def constraint_reports(
    degree: float,
    M: float,
    eta: float,
    M_d: float,
    margin: float,
    gains: dict[str, float],
    bounds: dict[str, tuple[float, float]],
    scales: dict[str, float],
) -> list[ConstraintReport]:
    """The constraints at the gains: stability degree, M and each bound, with activity.

    ``margin`` (1/s) is how far beyond η the optimiser held the poles (the stated margin);
    a degree within twice that, or 1e-4 of η, of η is active. ``scales`` (a natural size of
    each gain) set when a bound counts as active.
    """
    held = f"; held >= η + {margin:.3g} 1/s" if margin else ""
    reports = [
        ConstraintReport(
            name="stability degree",
            value=degree,
            limit=eta,
            satisfied=degree > eta,
            active=degree - eta <= 1e-4 * eta + 2 * margin,
            description=f"-max Re(pole) > η (Hurwitz with the stability-degree shift){held}",
            sense=">=",
        ),
        ConstraintReport(
            name="oscillation index M",
            value=M if math.isfinite(M) else None,
            limit=M_d,
            satisfied=M <= M_d * (1 + FEASIBILITY_RTOL),
            active=math.isfinite(M) and M >= M_d * (1 - 1e-5),
            description="max|Φ(jω)|/|Φ(0)| <= M_d, at the exact peak",
            sense="<=",
        ),
    ]
    return reports + bound_reports(gains, bounds, scales)


def bound_reports(
    gains: dict[str, float],
    bounds: dict[str, tuple[float, float]],
    scales: dict[str, float],
) -> list[ConstraintReport]:
    """Each bound of each gain, active within 1e-7 of the limit's size or the gain's natural
    size (``scales``)."""
    reports = []
    for name, (lo, hi) in bounds.items():
        v = gains[name]
        for side, limit in (("lower", lo), ("upper", hi)):
            gap = v - limit if side == "lower" else limit - v
            reports.append(
                ConstraintReport(
                    name=f"{name} {side} bound",
                    value=v,
                    limit=limit,
                    satisfied=gap >= -1e-9 * (abs(limit) + scales[name]),
                    # an infinite bound (a free gain's) is never active: inf <= inf
                    active=math.isfinite(limit) and abs(gap) <= 1e-7 * (abs(limit) + scales[name]),
                    description=f"{name} {'>=' if side == 'lower' else '<='} {limit:g}",
                    sense=">=" if side == "lower" else "<=",
                )
            )
    return reports


def followed_peak_report(name: str, value: float, limit: float, near: str) -> ConstraintReport:
    """A peak limit as one piece: the peak followed from ``near`` (where it lay), inf where
    the loop is unstable."""
    return ConstraintReport(
        name=name,
        value=value if math.isfinite(value) else None,
        limit=limit,
        satisfied=value <= limit * (1 + FEASIBILITY_RTOL),
        active=value >= limit * (1 - 1e-5),
        description=f"the peak {near}, followed",
        sense="<=",
    )


def found_message(what: str, reports: list[ConstraintReport]) -> str:
    """'optimal ... found', with the active constraints."""
    active = [r.name for r in reports if r.active]
    return f"optimal {what} found" + (f"; active: {', '.join(active)}" if active else "")


def after_verification(
    status: str, message: str, verification: Verification | None
) -> tuple[str, str]:
    """(status, message), or "failed" with the failed checks when the verification failed
    (the optimality check with what it found)."""
    if verification is None or verification.passed:
        return status, message
    failed = [
        f"{c.name} ({c.detail})" if c.name == "optimality" else c.name
        for c in verification.checks
        if not c.passed
    ]
    return "failed", f"the independent verification failed: {'; '.join(failed)}"


def no_gains(
    system: str, status: Any, message: str, paper: PaperResult | None, stats: dict[str, Any]
) -> TuneResult:
    """A result without gains (infeasible, failed, timeout), the paper's design beside it."""
    return TuneResult(
        success=False,
        status=status,
        message=message,
        system=system,
        gains=None,
        objective=None,
        constraints=[],
        paper=paper,
        verification=None,
        solver=SolverStats(**stats, verify_time=0.0),
    )


def priced(result: TuneResult) -> TuneResult:
    """A verified optimum with each constraint's shadow price d(J*)/d(limit): the optimality
    check's multiplier (objective units per unit of the limit, >= 0) with the sign of the
    constraint's sense — loosening a maximum (raising it) lowers the optimum, raising a
    minimum costs — and 0 for an inactive constraint. Any other result is as it was."""
    optimality = result.verification.optimality if result.verification else None
    if result.status != "optimal" or optimality is None or not optimality.passed:
        return result
    reports = []
    for r in result.constraints:
        price = None
        if r.sense is not None:
            multiplier = optimality.multipliers.get(r.name, 0.0) if r.active else 0.0
            price = 0.0 if not multiplier else -multiplier if r.sense == "<=" else multiplier
        reports.append(r.model_copy(update={"shadow_price": price}))
    return result.model_copy(update={"constraints": reports})
