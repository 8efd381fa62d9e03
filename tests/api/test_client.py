"""The Python client against the app in-process (httpx ASGITransport) and against a real
uvicorn server with worker processes (the jobs service of test_jobs)."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.app import create_app
from tests.api.test_jobs import DRIVE, service  # noqa: F401 - the server fixture
from tuner.client import (
    AsyncClient,
    BadRequestError,
    Client,
    ConflictError,
    NotFoundError,
    UnavailableError,
)
from tuner.models import AnalyzeResult, TuneResult


def test_in_process_tune_analyze_and_errors(tmp_path: Path) -> None:
    app = create_app(data_dir=tmp_path, workers=0)
    transport = httpx.ASGITransport(app=app)

    async def run() -> None:
        async with AsyncClient("http://tuner", transport=transport) as c:
            result = await c.tune(DRIVE)
            assert isinstance(result, TuneResult) and result.status == "optimal"
            analysis = await c.analyze(
                {"system": DRIVE["system"], "gains": result.gains, "options": {"verify": False}}
            )
            assert isinstance(analysis, AnalyzeResult) and analysis.stable
            with pytest.raises(NotFoundError):
                await c.job("no-such-job")
            # a bad request is caught before the network, with the server's own models
            with pytest.raises(ValueError):
                await c.tune({"system": {"type": "drive", "tau": -1}})

    asyncio.run(run())


def test_errors_are_typed_and_retries_capped() -> None:
    """Retries that give up on 503, a 429 retried into a 422 with its field paths."""
    calls = {"n": 0}

    def always_503(request: httpx.Request) -> httpx.Response:
        calls["n"] += 1
        return httpx.Response(503, json={"title": "busy", "status": 503, "detail": "later"})

    mock = httpx.MockTransport(always_503)
    with (
        Client("http://tuner", transport=mock, retries=2, backoff=0.01) as c,
        pytest.raises(UnavailableError),
    ):
        c.tune(DRIVE)
    assert calls["n"] == 3  # the first try and two retries

    def flaky(request: httpx.Request) -> httpx.Response:
        calls["n"] += 1
        if calls["n"] % 2:
            return httpx.Response(429, json={"title": "slow down", "status": 429, "detail": ""})
        return httpx.Response(
            422,
            json={
                "title": "bad",
                "status": 422,
                "detail": "x",
                "errors": [{"path": "body.x", "message": "m", "type": "t"}],
            },
        )

    mock = httpx.MockTransport(flaky)
    with (
        Client("http://tuner", transport=mock, backoff=0.01) as c,
        pytest.raises(BadRequestError, match=r"body\.x"),
    ):
        c.tune(DRIVE)


def test_jobs_through_the_client_against_uvicorn(service: tuple[str, Any]) -> None:  # noqa: F811
    url, _ = service
    with Client(url) as c:
        job = c.submit(sweep={"base": DRIVE, "vary": {"constraints.M_d": [1.2, 1.4, 1.6]}})
        info = job.wait(progress=True, poll=0.2, timeout=240)
        assert info.state == "done" and info.counts["done"] == 3
        items = job.results()
        assert [i.index for i in items] == [0, 1, 2]
        assert all(i.result is not None and i.result.status == "optimal" for i in items)
        # the same key and body: the same job; another body: 409
        a = c.submit([DRIVE], idempotency_key="client-key")
        assert c.submit([DRIVE], idempotency_key="client-key").id == a.id
        with pytest.raises(ConflictError):
            c.submit([DRIVE, DRIVE], idempotency_key="client-key")
        assert [j.id for j in c.jobs(limit=2)] == [a.id, job.id]  # newest first

    async def run() -> None:
        async with AsyncClient(url) as c:
            job = await c.submit([DRIVE])
            await job.wait(poll=0.2, timeout=240)
            (item,) = await job.results()
            assert item.result is not None and item.result.status == "optimal"
            assert (await c.jobs(limit=1))[0].id == job.id

    asyncio.run(run())


def test_cli_batch_locally_and_through_the_server(
    service: tuple[str, Any],  # noqa: F811
    tmp_path: Path,
) -> None:
    import json

    from tuner.cli import main

    requests = [DRIVE | {"constraints": {"M_d": m}} for m in (1.2, 1.5)]
    requests.append({"system": {"type": "drive", "tau": -1.0}})  # invalid: reported, not lost
    source = tmp_path / "batch.jsonl"
    source.write_text("".join(json.dumps(r) + "\n" for r in requests))
    url, _ = service
    outputs = {}
    for where, extra in (("local", ["--processes", "2"]), ("server", ["--server", url])):
        out = tmp_path / f"{where}.jsonl"
        assert main(["batch", str(source), "--out", str(out), *extra]) == 1  # one failed
        outputs[where] = [json.loads(line) for line in out.read_text().splitlines()]
    for rows in outputs.values():
        assert [r["index"] for r in rows] == [0, 1, 2]
        assert rows[2]["result"] is None
        # as the API says it: the fields as written, no union branch names or doc links
        assert rows[2]["error"].startswith("invalid request, 4 field(s): system.tau: ")
        assert "system.drive" not in rows[2]["error"] and "pydantic.dev" not in rows[2]["error"]
    local, remote = outputs["local"], outputs["server"]
    for a, b in zip(local[:2], remote[:2], strict=True):
        assert a["result"]["gains"] == pytest.approx(b["result"]["gains"], rel=1e-9)
