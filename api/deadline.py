"""Synchronous requests answer within the deadline (TUNER_SYNC_DEADLINE), or with a 504 that
says what to do instead. The computation runs off the event loop, so /v1/health stays quick."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import anyio
from fastapi import HTTPException, Request

__all__ = ["within_deadline"]

A = TypeVar("A")
R = TypeVar("R")


async def within_deadline(request: Request, compute: Callable[[A], R], arg: A, hint: str) -> R:
    """compute(arg) in a worker thread; past the deadline the thread is left to finish (its
    own time budget bounds it) and the caller gets a 504 with the hint."""
    deadline: float = request.app.state.settings.sync_deadline
    try:
        with anyio.fail_after(deadline):
            return await anyio.to_thread.run_sync(compute, arg, abandon_on_cancel=True)
    except TimeoutError:
        raise HTTPException(
            504, f"no answer within the synchronous deadline of {deadline:g} s; {hint}"
        ) from None
