"""The synchronous requests' worker processes: a request computes in another process, a
process that dies under a request is a 503 for that request only and the next one is served,
and a served app answers /v1/tune through them."""

from __future__ import annotations

import asyncio
import os
from typing import Any

import httpx
import pytest

from api.app import create_app
from api.compute import Compute, WorkerCrashedError
from api.settings import Settings
from tests.api.servers import serving
from tests.examples import SMALL_DRIVE


def _pid(_: Any) -> int:
    return os.getpid()


def _die(_: Any) -> None:
    os._exit(3)


def test_a_request_computes_in_a_worker_process_that_a_crash_does_not_take_down() -> None:
    compute = Compute(1)
    try:
        pid = asyncio.run(compute.run(_pid, None))
        assert pid != os.getpid()
        with pytest.raises(WorkerCrashedError):
            asyncio.run(compute.run(_die, None))
        assert asyncio.run(compute.run(_pid, None)) not in (os.getpid(), pid)
    finally:
        compute.stop()


def test_without_processes_it_computes_in_a_thread() -> None:
    assert asyncio.run(Compute(0).run(_pid, None)) == os.getpid()


def test_a_served_app_tunes_through_its_processes(tmp_path: Any) -> None:
    app = create_app(tmp_path, workers=0, settings=Settings(sync_workers=2))
    with serving(app) as url:
        responses = [httpx.post(f"{url}/v1/tune", json=SMALL_DRIVE, timeout=120) for _ in range(2)]
        assert app.state.compute.processes == 2
    assert [r.json()["status"] for r in responses] == ["optimal", "optimal"]


def test_the_worker_count_comes_from_the_environment() -> None:
    assert Settings.from_env({"TUNER_SYNC_WORKERS": "3"}).sync_workers == 3
    assert Settings.from_env({}).sync_workers is None
    with pytest.raises(ValueError, match="TUNER_SYNC_WORKERS"):
        Settings.from_env({"TUNER_SYNC_WORKERS": "-1"})
