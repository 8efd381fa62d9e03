"""POST /v1/tune."""

from __future__ import annotations

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

import tuner
from api.problems import PROBLEM_RESPONSES
from tuner.models import TuneRequest, TuneResult

__all__ = ["router"]

router = APIRouter()


@router.post("/v1/tune", response_model=TuneResult, responses=PROBLEM_RESPONSES)
async def tune(request: TuneRequest) -> TuneResult:
    """Optimal gains with their independent verification.

    An impossible problem is not an error: it answers 200 with status "infeasible" and the
    reason. The solve runs off the event loop, so /v1/health stays responsive.
    """
    return await run_in_threadpool(tuner.tune, request)
