"""POST /v1/tune."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Request

import tuner
from api.deadline import within_deadline
from api.problems import SYNC_RESPONSES
from tuner.family import Family
from tuner.models import TuneRequest, TuneResult
from tuner.systems import FAMILIES

__all__ = ["router"]

router = APIRouter()
JOBS_HINT = "submit it as a job (POST /v1/jobs), where options.max_wall_time applies in full"


def _example(family: Family) -> dict[str, Any]:
    """A family's worked example (the docs' and the web page's), with the names of its gains
    (the page's fields for analyze and bounds)."""
    request = family.example()
    return {
        "summary": " ".join((family.system.__doc__ or "").split("\n\n")[0].split()),
        "value": request,
        "x-gains": list(family.gains(family.system.model_validate(request["system"]))),
    }


EXAMPLES: dict[str, Any] = {f.type: _example(f) for f in FAMILIES.values()}


@router.post("/v1/tune", response_model=TuneResult, responses=SYNC_RESPONSES)
async def tune(
    body: Annotated[TuneRequest, Body(openapi_examples=EXAMPLES)], request: Request
) -> TuneResult:
    """Optimal gains with their independent verification.

    An impossible problem is not an error: it answers 200 with status "infeasible" and the
    reason. The search gets at most half the synchronous deadline (the rest is for the
    verification); a longer options.max_wall_time is cut to it, and a search that then runs
    out answers "timeout" pointing to the jobs API. No answer within the deadline: 504.
    """
    deadline: float = request.app.state.settings.sync_deadline
    budget = min(body.options.max_wall_time, deadline / 2)
    capped = body.model_copy(
        update={"options": body.options.model_copy(update={"max_wall_time": budget})}
    )
    result = await within_deadline(request, tuner.tune, capped, JOBS_HINT)
    if result.status == "timeout" and budget < body.options.max_wall_time:
        message = f"{result.message}; a synchronous search gets at most {budget:g} s: {JOBS_HINT}"
        result = result.model_copy(update={"message": message})
    return result
