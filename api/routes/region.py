"""POST /v1/stability-region."""

from __future__ import annotations

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

import tuner
from api.problems import PROBLEM_RESPONSES
from tuner.models import StabilityRegionRequest, StabilityRegionResult

__all__ = ["router"]

router = APIRouter()


@router.post(
    "/v1/stability-region", response_model=StabilityRegionResult, responses=PROBLEM_RESPONSES
)
async def stability_region(request: StabilityRegionRequest) -> StabilityRegionResult:
    """The boundary of the stable set in the (k, k1) plane (the article's Fig. 3)."""
    return await run_in_threadpool(tuner.stability_region, request)
