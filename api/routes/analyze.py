"""POST /v1/analyze."""

from __future__ import annotations

from fastapi import APIRouter, Request

import tuner
from api.deadline import within_deadline
from api.problems import SYNC_RESPONSES
from tuner.models import AnalyzeRequest, AnalyzeResult

__all__ = ["router"]

router = APIRouter()


@router.post("/v1/analyze", response_model=AnalyzeResult, responses=SYNC_RESPONSES)
async def analyze(body: AnalyzeRequest, request: Request) -> AnalyzeResult:
    """Stability, poles, M, K_E and the verification of given gains (no optimisation).
    No answer within the synchronous deadline: 504."""
    hint = "a shorter horizon or fewer references answer sooner"
    return await within_deadline(request, tuner.analyze, body, hint)
