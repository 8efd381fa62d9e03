"""Synchronous requests answer within the deadline (TUNER_SYNC_DEADLINE), or with a 504 that
says what to do instead. The computation runs in the app's worker processes (api.compute),
so /v1/health stays quick and concurrent requests use every core."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import anyio
from fastapi import HTTPException, Request

from api.compute import Compute, WorkerCrashedError

__all__ = ["within_deadline"]

A = TypeVar("A")
R = TypeVar("R")

IN_THREADS = Compute(0)  # an app whose lifespan has not run (a bare TestClient) computes here


async def within_deadline(request: Request, compute: Callable[[A], R], arg: A, hint: str) -> R:
    """compute(arg) in a worker process; past the deadline it is left to finish (its own
    time budget bounds it) and the caller gets a 504 with the hint; a process that dies
    under it is a 503 (the pool starts again)."""
    deadline: float = request.app.state.settings.sync_deadline
    workers: Compute = getattr(request.app.state, "compute", IN_THREADS)
    try:
        with anyio.fail_after(deadline):
            return await workers.run(compute, arg)
    except TimeoutError:
        raise HTTPException(
            504, f"no answer within the synchronous deadline of {deadline:g} s; {hint}"
        ) from None
    except WorkerCrashedError as exc:
        raise HTTPException(
            503, f"{exc} (it has been replaced); retrying may succeed, or {hint}"
        ) from None
