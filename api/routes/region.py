"""POST /v1/stability-region."""

from __future__ import annotations

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

import tuner
from api.problems import PROBLEM_RESPONSES
from tuner.models import (
    StabilityRegionRequest,
    StabilityRegionResult,
    UnstableRegionResult,
)

__all__ = ["router"]

router = APIRouter()


@router.post(
    "/v1/stability-region",
    response_model=StabilityRegionResult | UnstableRegionResult,
    responses=PROBLEM_RESPONSES,
)
async def stability_region(
    request: StabilityRegionRequest,
) -> StabilityRegionResult | UnstableRegionResult:
    """The boundary of the stable set: the drive's (k, k1) plane (the article's Fig. 3), or
    the unstable object's (k_nd, k_n) plane (eq. 3) with T_u.gr."""
    return await run_in_threadpool(tuner.stability_region, request)
