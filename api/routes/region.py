"""POST /v1/stability-region."""

from __future__ import annotations

from fastapi import APIRouter, Request

import tuner
from api.deadline import within_deadline
from api.problems import SYNC_RESPONSES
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
    responses=SYNC_RESPONSES,
)
async def stability_region(
    body: StabilityRegionRequest, request: Request
) -> StabilityRegionResult | UnstableRegionResult:
    """The boundary of the stable set: the drive's (k, k1) plane (the article's Fig. 3), or
    the unstable object's (k_nd, k_n) plane (eq. 3) with T_u.gr."""
    hint = "fewer points answer sooner"
    return await within_deadline(request, tuner.stability_region, body, hint)
