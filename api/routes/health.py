"""GET /v1/health."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

import tuner

__all__ = ["router"]

router = APIRouter()


class Health(BaseModel):
    status: str
    version: str


@router.get("/v1/health", response_model=Health)
async def health() -> Health:
    """Liveness: answers without touching the solver."""
    return Health(status="ok", version=tuner.__version__)
