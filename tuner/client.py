"""Python client of the tuner service: ``Client`` and ``AsyncClient`` with the same methods.

    from tuner.client import Client
    with Client("http://127.0.0.1:8000") as c:
        result = c.tune({"system": {...}, "objective": {...}})
        job = c.submit(sweep={"base": {...}, "vary": {"system.tau": [0.02, 0.05]}})
        job.wait(progress=True)
        items = job.results()

The API key (for a service that has keys) is ``api_key=`` or $TUNER_API_KEY. Results are the
server's own models (``tuner.models``). Problem-details errors become typed
exceptions. Calls are retried with capped exponential backoff (or the server's
Retry-After) on connection errors, 429 and 503, but not on timeouts (the server may still be
solving). Every call is safe to repeat: tune and analyze are pure, and a submission carries
an Idempotency-Key generated here.
"""

from __future__ import annotations

import asyncio
import os
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel
from tqdm.auto import tqdm

from tuner.models import (
    AnalyzeRequest,
    AnalyzeResult,
    JobInfo,
    JobItem,
    JobList,
    JobResults,
    TradeoffRequest,
    TradeoffResult,
    TuneRequest,
    TuneResult,
    as_request,
)
from tuner.systems import family_of

__all__ = [
    "AsyncClient",
    "AsyncJob",
    "AuthenticationError",
    "BadRequestError",
    "Client",
    "ConflictError",
    "Job",
    "NotFoundError",
    "Progress",
    "ServerError",
    "TunerError",
    "UnavailableError",
]

Model = TypeVar("Model", bound=BaseModel)
Answer = TypeVar("Answer", TuneResult, AnalyzeResult)
RETRY_STATUS = (429, 503)
PAGE = 1000


class TunerError(Exception):
    """An error answer of the service, with its problem details."""

    def __init__(self, status: int, problem: dict[str, Any]) -> None:
        self.status, self.problem = status, problem
        errors = problem.get("errors") or []
        where = "; ".join(f"{e['path']}: {e['message']}" for e in errors)
        super().__init__(
            f"{status} {problem.get('title', '')}: {problem.get('detail', '')}"
            + (f" ({where})" if where else "")
        )


class BadRequestError(TunerError):
    """422 (or another 4xx): the request is invalid; ``problem['errors']`` says where."""


class AuthenticationError(TunerError):
    """401: the service has API keys and this client sent none or another one."""


class NotFoundError(TunerError):
    """404: no such job (of this API key)."""


class ConflictError(TunerError):
    """409: the Idempotency-Key was used with another body."""


class ServerError(TunerError):
    """5xx."""


class UnavailableError(TunerError):
    """429 or 503 after every retry."""


def _raise_for(response: httpx.Response) -> None:
    if response.status_code < 400:
        return
    try:
        problem = response.json()
    except ValueError:
        problem = {"title": response.reason_phrase, "detail": response.text[:500]}
    kinds = {401: AuthenticationError, 404: NotFoundError, 409: ConflictError}
    kind: type[TunerError] = kinds.get(response.status_code, BadRequestError)
    if response.status_code in RETRY_STATUS:
        kind = UnavailableError
    elif response.status_code >= 500:
        kind = ServerError
    raise kind(response.status_code, problem)


def _auth(api_key: str | None) -> dict[str, str]:
    """The Authorization header of the key given, else of $TUNER_API_KEY (none if unset)."""
    key = api_key or os.environ.get("TUNER_API_KEY")
    return {"Authorization": f"Bearer {key}"} if key else {}


@dataclass(frozen=True)
class _Call:
    """One HTTP call and how to read its answer."""

    method: str
    path: str
    json: Any = None
    params: dict[str, Any] | None = None
    headers: dict[str, str] | None = None


def _body(request: BaseModel | dict[str, Any], model: type[BaseModel]) -> Any:
    """The request as JSON, validated locally first: a typo fails before the network."""
    return as_request(model, request).model_dump(mode="json", exclude_unset=True)


def _knowing(result: Answer, request: TuneRequest | AnalyzeRequest) -> Answer:
    """The result with its system, for its controller() and closed_loop()."""
    result._made_by = (family_of(request.system), request.system)
    return result


def _submission(
    requests: list[TuneRequest | dict[str, Any]] | None,
    sweep: dict[str, Any] | None,
    idempotency_key: str | None,
) -> _Call:
    body: dict[str, Any] = (
        {"requests": [_body(r, TuneRequest) for r in requests]}
        if requests is not None
        else {"sweep": sweep}
    )
    key = idempotency_key or uuid.uuid4().hex
    return _Call("POST", "/v1/jobs", json=body, headers={"Idempotency-Key": key})


class _Retry:
    """Capped exponential backoff."""

    def __init__(self, retries: int, backoff: float, max_backoff: float) -> None:
        self.retries, self.backoff, self.max_backoff = retries, backoff, max_backoff

    def delays(self) -> list[float]:
        return [min(self.backoff * 2**i, self.max_backoff) for i in range(self.retries)]

    def after(self, response: httpx.Response, delay: float) -> float:
        """The delay, or the server's Retry-After (seconds) when longer, both capped."""
        try:
            asked = float(response.headers.get("retry-after", 0.0))
        except ValueError:
            asked = 0.0
        return min(max(delay, asked), self.max_backoff)


class Progress:
    """A tqdm bar over a job's items (``tqdm.auto``: a widget in a notebook, text in a
    terminal), on stderr."""

    def __init__(self, size: int, out: Any = None) -> None:
        self.bar = tqdm(total=size, unit="item", file=out or sys.stderr, leave=True)

    def show(self, info: JobInfo) -> None:
        done, failed = info.counts.get("done", 0), info.counts.get("failed", 0)
        self.bar.n = done + failed + info.counts.get("cancelled", 0)
        self.bar.set_postfix_str(f"{done} done, {failed} failed ({info.state})", refresh=False)
        self.bar.refresh()
        if info.state in ("done", "cancelled"):
            self.bar.close()


class Client:
    """Synchronous client."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        *,
        timeout: float = 120.0,
        retries: int = 4,
        backoff: float = 0.25,
        max_backoff: float = 5.0,
        api_key: str | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.http = httpx.Client(
            base_url=base_url, timeout=timeout, transport=transport, headers=_auth(api_key)
        )
        self.retry = _Retry(retries, backoff, max_backoff)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    def _send(self, call: _Call) -> httpx.Response:
        for delay in [*self.retry.delays(), None]:
            try:
                response = self.http.request(
                    call.method, call.path, json=call.json, params=call.params, headers=call.headers
                )
            except httpx.TimeoutException:
                raise  # the server may still be solving: repeating would only add work
            except httpx.TransportError:
                if delay is None:
                    raise
            else:
                if response.status_code not in RETRY_STATUS or delay is None:
                    _raise_for(response)
                    return response
                delay = self.retry.after(response, delay)
            time.sleep(delay)
        raise AssertionError("unreachable")

    def _model(self, call: _Call, model: type[Model]) -> Model:
        return model.model_validate_json(self._send(call).content)

    def tune(
        self, request: TuneRequest | dict[str, Any] | None = None, /, **fields: Any
    ) -> TuneResult:
        """As :func:`tuner.tune`: a request, a dict or its fields as keywords."""
        checked = as_request(TuneRequest, request, **fields)
        call = _Call("POST", "/v1/tune", json=_body(checked, TuneRequest))
        return _knowing(self._model(call, TuneResult), checked)

    def analyze(
        self, request: AnalyzeRequest | dict[str, Any] | None = None, /, **fields: Any
    ) -> AnalyzeResult:
        """As :func:`tuner.analyze`: a request, a dict or its fields as keywords."""
        checked = as_request(AnalyzeRequest, request, **fields)
        call = _Call("POST", "/v1/analyze", json=_body(checked, AnalyzeRequest))
        return _knowing(self._model(call, AnalyzeResult), checked)

    def tradeoff(
        self, request: TradeoffRequest | dict[str, Any] | None = None, /, **fields: Any
    ) -> TradeoffResult:
        """The optimum along one field: {"base": ..., "path": ..., "values": [...]}."""
        checked = as_request(TradeoffRequest, request, **fields)
        call = _Call("POST", "/v1/tradeoff", json=_body(checked, TradeoffRequest))
        return self._model(call, TradeoffResult)

    def submit(
        self,
        requests: list[TuneRequest | dict[str, Any]] | None = None,
        *,
        sweep: dict[str, Any] | None = None,
        idempotency_key: str | None = None,
    ) -> Job:
        """A batch job: a list of tune requests, or a sweep {"base": ..., "vary": {...}}."""
        info = self._model(_submission(requests, sweep, idempotency_key), JobInfo)
        return Job(self, info.id, info.size)

    def job(self, job_id: str) -> Job:
        info = self._model(_Call("GET", f"/v1/jobs/{job_id}"), JobInfo)
        return Job(self, info.id, info.size)

    def jobs(self, limit: int = 50) -> list[JobInfo]:
        """This key's newest jobs, newest first."""
        return self._model(_Call("GET", "/v1/jobs", params={"limit": limit}), JobList).jobs


@dataclass
class Job:
    """A submitted batch."""

    client: Client
    id: str
    size: int

    def status(self) -> JobInfo:
        return self.client._model(_Call("GET", f"/v1/jobs/{self.id}"), JobInfo)

    def wait(
        self, progress: bool = False, poll: float = 0.5, timeout: float | None = None
    ) -> JobInfo:
        """Until done or cancelled; with ``progress`` a tqdm bar."""
        end = None if timeout is None else time.monotonic() + timeout
        bar = Progress(self.size) if progress else None
        while True:
            info = self.status()
            if bar is not None:
                bar.show(info)
            if info.state in ("done", "cancelled"):
                return info
            if end is not None and time.monotonic() > end:
                raise TimeoutError(f"job {self.id} is still {info.state}")
            time.sleep(poll)

    def results(self) -> list[JobItem]:
        """Every item in submission order (finished or not)."""
        return _collect(lambda offset: self.client._model(_page(self.id, offset), JobResults))

    def cancel(self) -> JobInfo:
        return self.client._model(_Call("DELETE", f"/v1/jobs/{self.id}"), JobInfo)


def _page(job_id: str, offset: int) -> _Call:
    return _Call("GET", f"/v1/jobs/{job_id}/results", params={"offset": offset, "limit": PAGE})


def _collect(fetch: Callable[[int], JobResults]) -> list[JobItem]:
    items: list[JobItem] = []
    offset: int | None = 0
    while offset is not None:
        page = fetch(offset)
        items += page.items
        offset = page.next_offset
    return items


class AsyncClient:
    """Asynchronous client with the same methods as ``Client``."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        *,
        timeout: float = 120.0,
        retries: int = 4,
        backoff: float = 0.25,
        max_backoff: float = 5.0,
        api_key: str | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.http = httpx.AsyncClient(
            base_url=base_url, timeout=timeout, transport=transport, headers=_auth(api_key)
        )
        self.retry = _Retry(retries, backoff, max_backoff)

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *_: object) -> None:
        await self.close()

    async def close(self) -> None:
        await self.http.aclose()

    async def _send(self, call: _Call) -> httpx.Response:
        for delay in [*self.retry.delays(), None]:
            try:
                response = await self.http.request(
                    call.method, call.path, json=call.json, params=call.params, headers=call.headers
                )
            except httpx.TimeoutException:
                raise  # the server may still be solving: repeating would only add work
            except httpx.TransportError:
                if delay is None:
                    raise
            else:
                if response.status_code not in RETRY_STATUS or delay is None:
                    _raise_for(response)
                    return response
                delay = self.retry.after(response, delay)
            await asyncio.sleep(delay)
        raise AssertionError("unreachable")

    async def _model(self, call: _Call, model: type[Model]) -> Model:
        return model.model_validate_json((await self._send(call)).content)

    async def tune(
        self, request: TuneRequest | dict[str, Any] | None = None, /, **fields: Any
    ) -> TuneResult:
        checked = as_request(TuneRequest, request, **fields)
        call = _Call("POST", "/v1/tune", json=_body(checked, TuneRequest))
        return _knowing(await self._model(call, TuneResult), checked)

    async def analyze(
        self, request: AnalyzeRequest | dict[str, Any] | None = None, /, **fields: Any
    ) -> AnalyzeResult:
        checked = as_request(AnalyzeRequest, request, **fields)
        call = _Call("POST", "/v1/analyze", json=_body(checked, AnalyzeRequest))
        return _knowing(await self._model(call, AnalyzeResult), checked)

    async def tradeoff(
        self, request: TradeoffRequest | dict[str, Any] | None = None, /, **fields: Any
    ) -> TradeoffResult:
        checked = as_request(TradeoffRequest, request, **fields)
        call = _Call("POST", "/v1/tradeoff", json=_body(checked, TradeoffRequest))
        return await self._model(call, TradeoffResult)

    async def submit(
        self,
        requests: list[TuneRequest | dict[str, Any]] | None = None,
        *,
        sweep: dict[str, Any] | None = None,
        idempotency_key: str | None = None,
    ) -> AsyncJob:
        info = await self._model(_submission(requests, sweep, idempotency_key), JobInfo)
        return AsyncJob(self, info.id, info.size)

    async def job(self, job_id: str) -> AsyncJob:
        info = await self._model(_Call("GET", f"/v1/jobs/{job_id}"), JobInfo)
        return AsyncJob(self, info.id, info.size)

    async def jobs(self, limit: int = 50) -> list[JobInfo]:
        return (await self._model(_Call("GET", "/v1/jobs", params={"limit": limit}), JobList)).jobs


@dataclass
class AsyncJob:
    """A submitted batch (asynchronous)."""

    client: AsyncClient
    id: str
    size: int

    async def status(self) -> JobInfo:
        return await self.client._model(_Call("GET", f"/v1/jobs/{self.id}"), JobInfo)

    async def wait(
        self, progress: bool = False, poll: float = 0.5, timeout: float | None = None
    ) -> JobInfo:
        end = None if timeout is None else time.monotonic() + timeout
        bar = Progress(self.size) if progress else None
        while True:
            info = await self.status()
            if bar is not None:
                bar.show(info)
            if info.state in ("done", "cancelled"):
                return info
            if end is not None and time.monotonic() > end:
                raise TimeoutError(f"job {self.id} is still {info.state}")
            await asyncio.sleep(poll)

    async def results(self) -> list[JobItem]:
        items: list[JobItem] = []
        offset: int | None = 0
        while offset is not None:
            page = await self.client._model(_page(self.id, offset), JobResults)
            items += page.items
            offset = page.next_offset
        return items

    async def cancel(self) -> JobInfo:
        return await self.client._model(_Call("DELETE", f"/v1/jobs/{self.id}"), JobInfo)
