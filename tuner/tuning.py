"""The library's entry points: tune, analyze and stability_region, each dispatched through
the registry to the request's family."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from tuner.models import (
    AnalyzeRequest,
    AnalyzeResult,
    StabilityRegionRequest,
    TradeoffPoint,
    TradeoffRequest,
    TradeoffResult,
    TuneRequest,
    as_request,
)
from tuner.reports import priced
from tuner.scenarios import rescued, robust_tune
from tuner.systems import family_of
from tuner.vocabulary import Result, TuneResult

__all__ = ["analyze", "stability_region", "tradeoff", "tune"]


def tune(request: TuneRequest | Mapping[str, Any] | None = None, /, **fields: Any) -> TuneResult:
    """Optimal gains for the request, verified independently.

    Parameters
    ----------
    request : TuneRequest or dict, optional
        The system, objective, constraints, bounds and options: a TuneRequest, a dict of the
        JSON's shape, or (without it) the same as keywords, e.g.
        ``tune(system={...}, objective={...}, constraints={"Ms": 1.4})``.

    Returns
    -------
    TuneResult
        ``status`` is "optimal" only when the verification passed (its optimality check
        included); "infeasible" names the blocking constraint and carries the best
        compromise as ``gains``.
    """
    checked = as_request(TuneRequest, request, **fields)
    family = family_of(checked.system)
    t0 = time.monotonic()
    if checked.scenarios:
        result = robust_tune(family, checked)
    else:
        result = family.tune(checked)
        left = checked.options.max_wall_time - (time.monotonic() - t0)
        result = rescued(family, checked, result, left)
    result = priced(result)
    result._made_by = (family, checked.system)
    return result


def analyze(
    request: AnalyzeRequest | Mapping[str, Any] | None = None, /, **fields: Any
) -> AnalyzeResult:
    """Stability, poles, M, the objective and the verification of given gains (no
    optimisation); the request as for :func:`tune`."""
    checked = as_request(AnalyzeRequest, request, **fields)
    family = family_of(checked.system)
    result = family.analyze(checked)
    result._made_by = (family, checked.system)
    return result


def stability_region(
    request: StabilityRegionRequest | Mapping[str, Any] | None = None, /, **fields: Any
) -> Result:
    """The boundary of the stable set of the gains, for a family that has one; the request
    as for :func:`tune`."""
    checked = as_request(StabilityRegionRequest, request, **fields)
    return family_of(checked.system).region(checked)


def tradeoff(
    request: TradeoffRequest | Mapping[str, Any] | None = None, /, **fields: Any
) -> TradeoffResult:
    """The optimum at each value of one field (a limit, or a field of the system): solved in
    the order of ``values``, each from its predecessor's optimal gains (continuation:
    ``options.start``), each verified as a tune is. The request as for :func:`tune`."""
    checked = as_request(TradeoffRequest, request, **fields)
    points: list[TradeoffPoint] = []
    start: dict[str, float] | None = None
    for value, one in zip(checked.values, checked.requests(), strict=True):
        if start is not None:
            one = one.model_copy(
                update={"options": one.options.model_copy(update={"start": start})}
            )
        result = tune(one)
        points.append(TradeoffPoint(**dict(result), value=value))
        start = dict(result.gains) if result.status == "optimal" and result.gains else start
    return TradeoffResult(path=checked.path, points=points)
