"""POST /v1/analyze."""

from __future__ import annotations

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

import tuner
from api.problems import PROBLEM_RESPONSES
from tuner.models import AnalyzeRequest, AnalyzeResult

__all__ = ["router"]

router = APIRouter()


@router.post("/v1/analyze", response_model=AnalyzeResult, responses=PROBLEM_RESPONSES)
async def analyze(request: AnalyzeRequest) -> AnalyzeResult:
    """Stability, poles, M, K_E and the verification of given gains (no optimisation)."""
    return await run_in_threadpool(tuner.analyze, request)
