"""Batch jobs over real HTTP with local worker processes: sweeps, idempotency, pages and
NDJSON, cancellation, and kill -9 of workers and of the server in the middle of a batch."""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import httpx
import pytest

from api.app import create_app
from tests.api.servers import serving, start_server
from tests.examples import SMALL_DRIVE
from tuner.store import MAX_ATTEMPTS, Store

DRIVE = SMALL_DRIVE


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Any]]:
    """(url, app) of a uvicorn server in this process with two worker processes."""
    app = create_app(data_dir=tmp_path_factory.mktemp("jobs"), workers=2)
    with serving(app) as url:
        yield url, app


def wait_done(url: str, job_id: str, timeout: float = 240.0) -> dict[str, Any]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        info: dict[str, Any] = httpx.get(f"{url}/v1/jobs/{job_id}", timeout=10).json()
        if info["state"] in ("done", "cancelled"):
            return info
        time.sleep(0.2)
    raise TimeoutError(job_id)


def all_items(url: str, job_id: str) -> list[dict[str, Any]]:
    r = httpx.get(
        f"{url}/v1/jobs/{job_id}/results",
        headers={"Accept": "application/x-ndjson"},
        timeout=30,
    )
    assert r.headers["content-type"].startswith("application/x-ndjson")
    return [json.loads(line) for line in r.text.splitlines()]


def sweep(taus: list[float], M_ds: list[float]) -> dict[str, Any]:
    return {"sweep": {"base": DRIVE, "vary": {"system.tau": taus, "constraints.M_d": M_ds}}}


def test_a_sweep_runs_in_submission_order(service: tuple[str, Any]) -> None:
    url, _ = service
    r = httpx.post(f"{url}/v1/jobs", json=sweep([0.02, 0.05, 0.1], [1.2, 1.5]))
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["size"] == 6 and job["state"] == "queued"
    info = wait_done(url, job["id"])
    assert info["counts"]["done"] == 6 and info["progress"] == 1.0
    assert info["started"] is not None and info["finished"] >= info["started"]
    items = all_items(url, job["id"])
    assert [i["index"] for i in items] == list(range(6))
    # the Cartesian product, tau slowest: item 3 is tau = 0.05, M_d = 1.5
    direct = httpx.post(
        f"{url}/v1/tune",
        json=DRIVE | {"system": DRIVE["system"] | {"tau": 0.05}, "constraints": {"M_d": 1.5}},
        timeout=60,
    ).json()
    assert items[3]["result"]["gains"] == pytest.approx(direct["gains"], rel=1e-9)
    page = httpx.get(f"{url}/v1/jobs/{job['id']}/results", params={"offset": 4, "limit": 5})
    assert [i["index"] for i in page.json()["items"]] == [4, 5]
    assert page.json()["next_offset"] is None


def test_an_item_is_tuned_as_the_same_request_alone(service: tuple[str, Any]) -> None:
    """Defaults the caller left unset stay unset in the queue: this drive's feasible set is
    wide, so its default starts stop early; with options.starts given they would all run."""
    url, _ = service
    body = {
        "system": {"type": "drive", "tau": 0.005565, "tau_m": 0.1236, "r_over_s": 7.704},
        "objective": {"name": "efficiency", "omega": 12.66},
        "constraints": {"M_d": 1.55, "eta": 0.2264},
        "options": {"series": False},
    }
    direct = httpx.post(f"{url}/v1/tune", json=body, timeout=60).json()
    job = httpx.post(f"{url}/v1/jobs", json={"requests": [body]}).json()
    wait_done(url, job["id"])
    (item,) = all_items(url, job["id"])
    assert direct["solver"]["starts"] < 6
    assert item["result"]["solver"]["starts"] == direct["solver"]["starts"]
    assert item["result"]["gains"] == pytest.approx(direct["gains"], rel=1e-12)


def test_idempotency_key(service: tuple[str, Any]) -> None:
    url, _ = service
    body = {"requests": [DRIVE]}
    first = httpx.post(f"{url}/v1/jobs", json=body, headers={"Idempotency-Key": "k-1"})
    again = httpx.post(f"{url}/v1/jobs", json=body, headers={"Idempotency-Key": "k-1"})
    assert first.status_code == 202 and again.status_code == 200
    assert first.json()["id"] == again.json()["id"]
    other = httpx.post(
        f"{url}/v1/jobs", json={"requests": [DRIVE, DRIVE]}, headers={"Idempotency-Key": "k-1"}
    )
    assert other.status_code == 409


@pytest.mark.parametrize(
    "body",
    [
        {},
        {"requests": []},
        {"requests": [DRIVE], "sweep": sweep([0.05], [1.3])["sweep"]},
        sweep([0.05, -1.0], [1.3]),  # one combination is not a valid request
        {
            "sweep": {
                "base": DRIVE,
                "vary": {
                    "system.tau": [0.01 * (i + 1) for i in range(200)],
                    "constraints.M_d": [1.1 + 0.001 * i for i in range(100)],
                },
            }
        },
    ],
    ids=["empty", "no requests", "both forms", "invalid combination", "too many"],
)
def test_bad_jobs_are_422(service: tuple[str, Any], body: dict[str, Any]) -> None:
    url, _ = service
    r = httpx.post(f"{url}/v1/jobs", json=body)
    assert r.status_code == 422, r.text


def test_a_bad_combination_is_named_at_its_field(service: tuple[str, Any]) -> None:
    url, _ = service
    (error,) = httpx.post(f"{url}/v1/jobs", json=sweep([0.05, -1.0], [1.3])).json()["errors"]
    assert error["path"] == "body.sweep.base.system.tau"
    assert error["message"] == (
        "Input should be greater than 0 (at {'system.tau': -1.0, 'constraints.M_d': 1.3})"
    )
    body = {"base": DRIVE, "path": "constraints.Mx", "values": [1.2, 1.3]}
    (error,) = httpx.post(f"{url}/v1/tradeoff", json=body).json()["errors"]
    assert error["path"] == "body.base.constraints.Mx" and error["type"] == "value_error"


def test_cancel_keeps_finished_items(service: tuple[str, Any]) -> None:
    url, _ = service
    job = httpx.post(f"{url}/v1/jobs", json={"requests": [DRIVE] * 40}).json()
    deadline = time.monotonic() + 60
    while httpx.get(f"{url}/v1/jobs/{job['id']}").json()["counts"]["done"] < 1:
        assert time.monotonic() < deadline
        time.sleep(0.1)
    cancelled = httpx.delete(f"{url}/v1/jobs/{job['id']}").json()
    info = wait_done(url, job["id"])
    assert info["state"] == "cancelled" and info["counts"]["cancelled"] > 0
    items = all_items(url, job["id"])
    assert sum(i["state"] == "done" for i in items) == info["counts"]["done"] >= 1
    assert all(i["result"] is None for i in items if i["state"] == "cancelled")
    assert cancelled["counts"]["queued"] == 0
    assert httpx.get(f"{url}/v1/jobs/unknown").status_code == 404


def test_killed_workers_lose_nothing(service: tuple[str, Any]) -> None:
    url, app = service
    job = httpx.post(f"{url}/v1/jobs", json=sweep([0.02, 0.04, 0.06, 0.08], [1.2, 1.4, 1.6])).json()
    supervisor = app.state.supervisor
    for _ in range(3):  # kill -9 a busy worker, three times, at moments of the batch
        time.sleep(0.7)
        os.kill(supervisor.pids()[0], signal.SIGKILL)
    info = wait_done(url, job["id"])
    items = all_items(url, job["id"])
    assert len(items) == 12 and [i["index"] for i in items] == list(range(12))
    assert all(i["state"] == "done" and i["result"]["status"] == "optimal" for i in items)
    assert info["counts"]["done"] == 12


def test_an_item_that_keeps_killing_its_worker_fails(tmp_path: Path) -> None:
    store = Store(tmp_path)
    job_id, _ = store.submit(['{"not": "used"}'], {}, None)
    for attempt in range(MAX_ATTEMPTS):
        claim = store.claim(f"w{attempt}")
        assert claim is not None
        store.release([f"w{attempt}"])  # the worker died with it
    status = store.status(job_id)
    assert status is not None and status.counts["failed"] == 1
    ((_, state, result, error),) = store.results(job_id, 0, 10)
    assert state == "failed" and result is None and "stopped its worker 3 times" in error
    assert store.claim("late") is None


def test_a_killed_server_finishes_the_job_after_a_restart(tmp_path: Path) -> None:
    """kill -9 of the server (its workers notice and stop) mid-batch, restart, check."""
    from tuner.client import Client

    server, url = start_server(tmp_path)
    with Client(url) as c:  # submitted with the client
        job = c.submit(sweep=sweep([0.02, 0.04, 0.06, 0.08], [1.2, 1.5])["sweep"])
        deadline = time.monotonic() + 60
        while job.status().counts["done"] < 2:
            assert time.monotonic() < deadline
            time.sleep(0.1)
    server.send_signal(signal.SIGKILL)
    server.wait()
    server, url = start_server(tmp_path)
    try:
        with Client(url) as c:
            info = c.job(job.id).wait(poll=0.2, timeout=240)
            items = c.job(job.id).results()
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=30)
    assert info.counts["done"] == 8
    assert [i.index for i in items] == list(range(8))
    # exactly one result per item, each verified
    assert all(i.result is not None and i.result.status == "optimal" for i in items)
    assert all(i.result.verification.passed for i in items if i.result and i.result.verification)


def test_a_dask_cluster_gives_the_same_results(service: tuple[str, Any], tmp_path: Path) -> None:
    """The same sweep on a distributed.LocalCluster and on the local workers."""
    from distributed import LocalCluster

    body = sweep([0.02, 0.05, 0.1], [1.2, 1.5])
    local_url, _ = service
    local_job = httpx.post(f"{local_url}/v1/jobs", json=body).json()
    # (the nanny writes its workers' variables, MALLOC_TRIM_THRESHOLD_ among them, into this
    # process's environment, which later tests' worker processes would inherit)
    with (
        mock.patch.dict(os.environ),
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cluster,
    ):
        app = create_app(data_dir=tmp_path, dask=cluster.scheduler_address)
        with serving(app) as url:
            job = httpx.post(f"{url}/v1/jobs", json=body).json()
            assert wait_done(url, job["id"])["counts"]["done"] == 6
            on_dask = all_items(url, job["id"])
    wait_done(local_url, local_job["id"])
    local = all_items(local_url, local_job["id"])
    for a, b in zip(local, on_dask, strict=True):
        assert a["index"] == b["index"] and b["result"]["status"] == "optimal"
        assert a["result"]["gains"] == pytest.approx(b["result"]["gains"], rel=1e-9)


def test_a_sweep_of_a_thousand_problems_completes(service: tuple[str, Any]) -> None:
    """1 000 small drive problems (one start, no verification) through the local workers."""
    url, _ = service
    small = DRIVE | {"options": {"series": False, "verify": False, "starts": 1}}
    taus = [0.01 + 0.002 * i for i in range(40)]
    omegas = [1.0 + 0.5 * i for i in range(25)]
    body = {"sweep": {"base": small, "vary": {"system.tau": taus, "objective.omega": omegas}}}
    job = httpx.post(f"{url}/v1/jobs", json=body, timeout=60).json()
    assert job["size"] == 1000
    info = wait_done(url, job["id"], timeout=900)
    items = all_items(url, job["id"])
    assert info["counts"]["done"] == 1000 and len(items) == 1000
    assert [i["index"] for i in items] == list(range(1000))
    statuses = {i["result"]["status"] for i in items}
    assert statuses <= {"optimal", "infeasible"}, statuses


def test_health_and_tune_answer_while_the_workers_are_busy(service: tuple[str, Any]) -> None:
    url, _ = service
    job = httpx.post(f"{url}/v1/jobs", json={"requests": [DRIVE] * 12}).json()
    busy = tuned = 0
    while (info := httpx.get(f"{url}/v1/jobs/{job['id']}").json())["state"] != "done":
        if info["counts"]["running"]:
            busy += 1
            assert httpx.get(f"{url}/v1/health", timeout=5.0).status_code == 200
            if not tuned:  # the synchronous endpoint runs beside the saturated workers
                r = httpx.post(f"{url}/v1/tune", json=DRIVE, timeout=60)
                tuned = r.json()["status"] == "optimal"
        time.sleep(0.1)
    assert busy and tuned


def test_released_items_of_a_cancelled_job_stay_cancelled(tmp_path: Path) -> None:
    store = Store(tmp_path)
    job_id, _ = store.submit(["a", "b"], {}, None)
    claim = store.claim("w")
    assert claim is not None
    store.cancel(job_id)  # "b" is cancelled at once, "a" is running
    store.release(["w"])  # its worker dies
    status = store.status(job_id)
    assert status is not None and status.counts["cancelled"] == 2 and status.state == "cancelled"
    assert store.claim("next") is None


def test_an_orderly_stop_costs_no_attempt(tmp_path: Path) -> None:
    store = Store(tmp_path)
    job_id, _ = store.submit(["a"], {}, None)
    for _ in range(MAX_ATTEMPTS + 2):  # more stops than attempts: the item still queues
        assert store.claim("w") is not None
        store.release(["w"], crashed=False)
    status = store.status(job_id)
    assert status is not None and status.counts["queued"] == 1


def test_a_sweep_of_robust_requests_reports_every_system(service: tuple[str, Any]) -> None:
    url, _ = service
    base = {
        "system": {"type": "loop", "plant": {"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}},
        "scenarios": [{"type": "loop", "plant": {"num": [0.8], "den": [1.0, 1.0], "delay": 1.2}}],
        "objective": {"name": "iae", "input": "load"},
        "constraints": {"Ms": 1.4},
        "options": {"series": False},
    }
    for system in (base["system"], *base["scenarios"]):
        system["controller"] = {"form": "pi"}
    r = httpx.post(
        f"{url}/v1/jobs", json={"sweep": {"base": base, "vary": {"constraints.Ms": [1.4, 1.6]}}}
    )
    assert r.status_code == 202, r.text
    assert wait_done(url, r.json()["id"])["state"] == "done"
    items = all_items(url, r.json()["id"])
    assert [i["result"]["status"] for i in items] == ["optimal", "optimal"]
    for item in items:
        assert [s["scenario"] for s in item["result"]["scenarios"]] == ["system", "scenarios[0]"]
    assert items[1]["result"]["objective"]["value"] < items[0]["result"]["objective"]["value"]
