"""Batch jobs: POST /v1/jobs, GET /v1/jobs (the caller's), GET /v1/jobs/{id},
GET /v1/jobs/{id}/results, DELETE /v1/jobs/{id}."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, Response
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from api.auth import owner
from api.problems import JOB_RESPONSES, PROBLEM_RESPONSES, FieldError, problem_doc, problem_response
from tuner.models import JobInfo, JobItem, JobList, JobRequest, JobResults
from tuner.store import Store

__all__ = ["router"]

router = APIRouter()
NDJSON = "application/x-ndjson"
PAGE_MAX = 1000


def _store(request: Request) -> Store:
    """The app's store connection, opened on first use on the event loop's thread (SQLite
    connections stay on their thread)."""
    state = request.app.state
    if not hasattr(state, "store"):
        state.store = Store(state.data_dir)
    store: Store = state.store
    return store


def _info(store: Store, job_id: str, who: str | None) -> JobInfo:
    """The job of this owner (another owner's job is as absent as a missing one)."""
    status = store.status(job_id, who)
    if status is None:
        raise HTTPException(404, f"no job {job_id}")
    finished = status.counts["done"] + status.counts["failed"] + status.counts["cancelled"]
    return JobInfo(
        id=status.id,
        size=status.size,
        state=status.state,
        counts=status.counts,
        progress=finished / status.size,
        created=status.created,
        started=status.started,
        finished=status.finished,
    )


@router.post(
    "/v1/jobs",
    status_code=202,
    response_model=JobInfo,
    responses={**PROBLEM_RESPONSES, 409: problem_doc("Idempotency-Key reused with another body")},
)
async def submit(
    body: JobRequest,
    request: Request,
    response: Response,
    idempotency_key: str | None = Header(None, max_length=200),
    who: str | None = Depends(owner),
) -> JobInfo | JSONResponse:
    """Queue a list of tune requests, or the Cartesian product of a sweep. With an
    Idempotency-Key, the same submission again returns the same job (200)."""
    store = _store(request)
    requests = body.expand()
    limit: int = request.app.state.settings.max_job_items
    if len(requests) > limit:
        where = "body.requests" if body.requests is not None else "body.sweep"
        detail = f"the job has {len(requests)} items; this service takes at most {limit}"
        return problem_response(
            422, "Invalid request", detail, [FieldError(path=where, message=detail, type="limit")]
        )
    # only the fields the caller set: a default left unset stays a default (the drive solves
    # its starts adaptively unless `options.starts` is given)
    items = [r.model_dump_json(exclude_unset=True) for r in requests]
    try:
        job_id, created = store.submit(
            items, body.model_dump(mode="json"), idempotency_key, owner=who
        )
    except KeyError:
        raise HTTPException(409, "this Idempotency-Key was used with a different body") from None
    if not created:
        response.status_code = 200
    return _info(store, job_id, who)


class ListQuery(BaseModel):
    model_config = ConfigDict(extra="forbid")  # a misspelt parameter is a 422, not ignored

    limit: int = Field(50, ge=1, le=PAGE_MAX, description="at most this many jobs")


@router.get("/v1/jobs", response_model=JobList, responses=PROBLEM_RESPONSES)
async def list_jobs(
    request: Request,
    query: Annotated[ListQuery, Query()],
    who: str | None = Depends(owner),
) -> JobList:
    """The caller's newest jobs (those of its API key), newest first."""
    store = _store(request)
    return JobList(jobs=[_info(store, job_id, who) for job_id in store.jobs(who, query.limit)])


@router.get("/v1/jobs/{job_id}", response_model=JobInfo, responses=JOB_RESPONSES)
async def status(job_id: str, request: Request, who: str | None = Depends(owner)) -> JobInfo:
    return _info(_store(request), job_id, who)


def _items(store: Store, job_id: str, offset: int, limit: int) -> list[JobItem]:
    return [
        JobItem(
            index=index,
            state=state,
            result=json.loads(result) if result is not None else None,
            error=error,
        )
        for index, state, result, error in store.results(job_id, offset, limit)
    ]


@router.get(
    "/v1/jobs/{job_id}/results",
    response_model=JobResults,
    responses={**JOB_RESPONSES, 200: {"content": {NDJSON: {}}}},
)
async def results(
    job_id: str,
    request: Request,
    offset: int = Query(0, ge=0),
    limit: int = Query(100, ge=1, le=PAGE_MAX),
    who: str | None = Depends(owner),
) -> JobResults | StreamingResponse:
    """The items in submission order, a page at a time; with ``Accept: application/x-ndjson``
    every item from ``offset`` on, one JSON object a line."""
    store = _store(request)
    info = _info(store, job_id, who)
    if NDJSON in request.headers.get("accept", ""):

        async def lines() -> AsyncIterator[str]:
            # a page at a time on the event loop's thread, which owns the connection
            start = offset
            while start < info.size:
                for item in _items(store, job_id, start, PAGE_MAX):
                    yield item.model_dump_json() + "\n"
                start += PAGE_MAX
                await asyncio.sleep(0)

        return StreamingResponse(lines(), media_type=NDJSON)
    page = _items(store, job_id, offset, limit)
    end = offset + len(page)
    return JobResults(items=page, next_offset=end if end < info.size else None)


@router.delete("/v1/jobs/{job_id}", response_model=JobInfo, responses=JOB_RESPONSES)
async def cancel(job_id: str, request: Request, who: str | None = Depends(owner)) -> JobInfo:
    """Cancel: queued items are not run; finished ones stay."""
    store = _store(request)
    if not store.cancel(job_id, who):
        raise HTTPException(404, f"no job {job_id}")
    return _info(store, job_id, who)
