"""Operating the service: API keys and job ownership, the configured limits, the synchronous
deadline and the settings from the environment."""

from __future__ import annotations

import logging
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.app import create_app
from api.settings import Settings
from tests.api.servers import serving
from tests.examples import BEARING, TRACKING
from tuner.cli import main
from tuner.client import AuthenticationError, Client
from tuner.models import TuneRequest
from tuner.store import Store
from tuner.tuning import tune

DRIVE = {
    "system": {"type": "drive", "tau": 0.05, "tau_m": 0.5, "r_over_s": 0.3},
    "objective": {"name": "efficiency", "omega": 2.0},
    "constraints": {"M_d": 1.5},
    "options": {"series": False, "starts": 1},
}
ALPHA, BETA = {"Authorization": "Bearer alpha-key"}, {"Authorization": "Bearer beta-key"}


@pytest.fixture(scope="module")
def keyed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    settings = Settings(api_keys=frozenset({"alpha-key", "beta-key"}), max_job_items=3)
    app = create_app(tmp_path_factory.mktemp("keyed"), workers=0, settings=settings)
    with serving(app) as url:
        yield url


ENDPOINTS = [
    ("POST", "/v1/tune", DRIVE),
    ("POST", "/v1/analyze", {"system": DRIVE["system"], "gains": {"k": 1.0, "k1": 0.1}}),
    ("POST", "/v1/stability-region", {"system": DRIVE["system"]}),
    ("POST", "/v1/jobs", {"requests": [DRIVE]}),
    ("GET", "/v1/jobs", None),
    ("GET", "/v1/jobs/0123", None),
    ("GET", "/v1/jobs/0123/results", None),
    ("DELETE", "/v1/jobs/0123", None),
]


@pytest.mark.parametrize(("method", "path", "body"), ENDPOINTS)
@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong"}, {"X-Key": "alpha"}])
def test_every_endpoint_but_health_needs_a_key(
    keyed: str, method: str, path: str, body: Any, headers: dict[str, str]
) -> None:
    r = httpx.request(method, keyed + path, json=body, headers=headers, timeout=60)
    assert r.status_code == 401, r.text
    assert r.headers["www-authenticate"] == "Bearer"
    assert r.headers["content-type"] == "application/problem+json"
    assert "Authorization: Bearer" in r.json()["detail"]


def test_health_is_open_and_a_key_opens_the_rest(keyed: str) -> None:
    assert httpx.get(keyed + "/v1/health").status_code == 200
    r = httpx.post(keyed + "/v1/tune", json=DRIVE, headers=ALPHA, timeout=60)
    assert r.status_code == 200 and r.json()["status"] == "optimal"


def test_a_job_is_visible_only_to_the_key_that_created_it(keyed: str) -> None:
    key = {"Idempotency-Key": "same-key"}
    job = httpx.post(keyed + "/v1/jobs", json={"requests": [DRIVE]}, headers=ALPHA | key)
    assert job.status_code == 202
    url = f"{keyed}/v1/jobs/{job.json()['id']}"
    for method, path in (("GET", ""), ("GET", "/results"), ("DELETE", "")):
        assert httpx.request(method, url + path, headers=BETA).status_code == 404
        assert httpx.request(method, url + path, headers=ALPHA).status_code == 200
    # the same Idempotency-Key from another key is that key's own, new job
    other = httpx.post(keyed + "/v1/jobs", json={"requests": [DRIVE]}, headers=BETA | key)
    assert other.status_code == 202 and other.json()["id"] != job.json()["id"]
    again = httpx.post(keyed + "/v1/jobs", json={"requests": [DRIVE]}, headers=ALPHA | key)
    assert again.status_code == 200 and again.json()["id"] == job.json()["id"]


def test_a_key_lists_its_own_jobs_newest_first(keyed: str) -> None:
    mine = [
        httpx.post(keyed + "/v1/jobs", json={"requests": [DRIVE] * n}, headers=ALPHA).json()
        for n in (1, 2)
    ]
    theirs = httpx.post(keyed + "/v1/jobs", json={"requests": [DRIVE]}, headers=BETA).json()
    listed = httpx.get(keyed + "/v1/jobs", headers=ALPHA).json()["jobs"]
    ids = [job["id"] for job in listed]
    assert ids[:2] == [mine[1]["id"], mine[0]["id"]] and theirs["id"] not in ids
    assert [job["size"] for job in listed[:2]] == [2, 1]
    assert [
        j["id"] for j in httpx.get(keyed + "/v1/jobs?limit=1", headers=ALPHA).json()["jobs"]
    ] == [mine[1]["id"]]
    for limit in ("0", "1001", "many"):
        r = httpx.get(f"{keyed}/v1/jobs?limit={limit}", headers=ALPHA)
        assert r.status_code == 422 and r.json()["errors"][0]["path"] == "query.limit"


def test_the_client_sends_its_key(keyed: str, monkeypatch: pytest.MonkeyPatch) -> None:
    with Client(keyed, api_key="beta-key") as c:
        assert c.tune(DRIVE).status == "optimal"
    monkeypatch.setenv("TUNER_API_KEY", "alpha-key")
    with Client(keyed) as c:
        assert c.tune(DRIVE).status == "optimal"
    monkeypatch.delenv("TUNER_API_KEY")
    with Client(keyed, retries=0) as c, pytest.raises(AuthenticationError):
        c.tune(DRIVE)


def test_the_configured_job_size_is_a_422_naming_the_limit(keyed: str) -> None:
    r = httpx.post(keyed + "/v1/jobs", json={"requests": [DRIVE] * 4}, headers=ALPHA)
    assert r.status_code == 422
    assert "at most 3" in r.json()["detail"]
    assert r.json()["errors"][0]["path"] == "body.requests"
    sweep = {"base": DRIVE, "vary": {"system.tau": [0.02, 0.03], "constraints.M_d": [1.2, 1.5]}}
    r = httpx.post(keyed + "/v1/jobs", json={"sweep": sweep}, headers=ALPHA)
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "body.sweep"


def test_a_streamed_body_over_the_limit_is_413(tmp_path: Path) -> None:
    app = create_app(tmp_path, workers=0, settings=Settings(max_body_bytes=10_000))

    def chunks() -> Iterator[bytes]:  # no Content-Length: chunked transfer encoding
        yield b'{"system": {"type": "drive", "tau": 0.05, "pad": "'
        for _ in range(100):
            yield b"x" * 1000
        yield b'"}}'

    with serving(app) as url:
        r = httpx.post(url + "/v1/tune", content=chunks(), timeout=60)
        assert r.status_code == 413 and "at most 10000 bytes" in r.json()["detail"]
        small = httpx.post(url + "/v1/tune", content=iter([b"{}"]), timeout=60)
        assert small.status_code == 422  # a small chunked body is read as usual


def test_the_synchronous_deadline(tmp_path: Path) -> None:
    """Half the deadline for the search (then "timeout", pointing to the jobs API); no
    answer at all within the deadline: 504, with what to do instead."""
    slow = {  # the optimised filter under an overshoot limit, l = 300: a search of ~3 s
        "system": TRACKING | {"feedforward": "optimised", "l": 300},
        "objective": {
            "name": "tracking_error",
            "reference": {"type": "parabola", "acceleration": 30},
            "measure": "max",
        },
        "constraints": {"sigma_d": 0.2, "overshoot_max": 20.0},
        "options": {"max_wall_time": 60, "series": False},
    }
    # (a deadline of 2 s: the search's 1 s leaves the verification of its end 1 s, which a
    # loaded machine needed; with 1 s, CI beside other work answered 504)
    with serving(create_app(tmp_path, workers=0, settings=Settings(sync_deadline=2.0))) as url:
        r = httpx.post(url + "/v1/tune", json=slow, timeout=60)
        assert r.status_code == 200, r.text
        assert r.json()["status"] == "timeout" and "POST /v1/jobs" in r.json()["message"]
        assert "at most 1 s" in r.json()["message"]
    # (an analysis of ~0.3 s warm on this project's machine, 6x the deadline: at 0.5 s a
    # faster machine answered in time)
    with serving(create_app(tmp_path, workers=0, settings=Settings(sync_deadline=0.05))) as url:
        long_delay = TRACKING | {"l": 1000, "feedforward": "velocity"}  # roots of degree 1003
        analysis = {"system": long_delay, "gains": {"K": 0.01}, "horizon": 3000.0}
        r = httpx.post(url + "/v1/analyze", json=analysis, timeout=60)
        assert r.status_code == 504, r.text
        assert "deadline of 0.05 s" in r.json()["detail"]
        assert httpx.get(url + "/v1/health").status_code == 200


def test_an_open_service_says_so_at_start(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="tuner.api"):
        with serving(create_app(tmp_path, workers=0, settings=Settings())):
            pass
        assert "no API keys configured" in caplog.text
        caplog.clear()
        keyed = Settings(api_keys=frozenset({"k"}))
        with serving(create_app(tmp_path, workers=0, settings=keyed)):
            pass
        assert "no API keys" not in caplog.text


def test_settings_from_the_environment(tmp_path: Path) -> None:
    keys = tmp_path / "keys"
    keys.write_text("# one key a line\nfile-key\n\n  other-key  # the ops team\n")
    s = Settings.from_env(
        {
            "TUNER_API_KEYS": "a, b,,",
            "TUNER_API_KEYS_FILE": str(keys),
            "TUNER_MAX_BODY_BYTES": "5000",
            "TUNER_MAX_JOB_ITEMS": "50",
            "TUNER_SYNC_DEADLINE": "2.5",
        }
    )
    assert s.api_keys == {"a", "b", "file-key", "other-key"}
    assert (s.max_body_bytes, s.max_job_items, s.sync_deadline) == (5000, 50, 2.5)
    assert Settings.from_env({}) == Settings()
    for name, value, says in [
        ("TUNER_SYNC_DEADLINE", "soon", "is not a number"),
        ("TUNER_MAX_JOB_ITEMS", "20000", "must be in (0, 10000]"),
        ("TUNER_MAX_BODY_BYTES", "-1", "must be in"),
        ("TUNER_API_KEYS_FILE", str(tmp_path / "missing"), "cannot read"),
    ]:
        with pytest.raises(ValueError, match=name) as err:
            Settings.from_env({name: value})
        assert says in str(err.value)


def test_a_backup_of_the_store_while_it_is_in_use(tmp_path: Path) -> None:
    store = Store(tmp_path / "live")
    job_id, _ = store.submit(["a", "b", "c"], {"n": 3}, "key-1", owner="someone")
    claim = store.claim("w1")
    assert claim is not None
    store.finish(claim, "w1", '{"status": "optimal"}', None)
    assert (
        main(["backup", str(tmp_path / "copy.sqlite3"), "--data-dir", str(tmp_path / "live")]) == 0
    )
    (tmp_path / "restored").mkdir()
    (tmp_path / "copy.sqlite3").rename(tmp_path / "restored" / "tuner.sqlite3")
    restored = Store(tmp_path / "restored")
    status = restored.status(job_id, "someone")
    assert status is not None and status.counts["done"] == 1 and status.counts["queued"] == 2
    assert restored.results(job_id, 0, 10)[0][2] == '{"status": "optimal"}'
    again = ["backup", str(tmp_path / "restored" / "tuner.sqlite3"), "--data-dir", str(tmp_path)]
    assert main(again) == 2  # never over an existing file (nor from a missing store)


def test_a_store_from_before_api_keys_opens_with_its_jobs_ownerless(tmp_path: Path) -> None:
    old = sqlite3.connect(tmp_path / "tuner.sqlite3")
    old.executescript(  # the jobs table as it was
        "CREATE TABLE jobs (id TEXT PRIMARY KEY, idempotency_key TEXT UNIQUE, body_hash TEXT "
        "NOT NULL, size INTEGER NOT NULL, created REAL NOT NULL, cancelled INTEGER NOT NULL "
        "DEFAULT 0); INSERT INTO jobs (id, body_hash, size, created) VALUES ('j1', 'h', 0, 0);"
    )
    old.commit()
    old.close()
    store = Store(tmp_path)
    assert store.status("j1") is not None  # open service: ownerless jobs stay visible
    assert store.status("j1", owner="someone") is None


@pytest.mark.parametrize(
    "body",
    [
        DRIVE,
        {
            "system": BEARING | {"loops": 3},
            "objective": {"name": "itae"},
            "bounds": {"k_nd": [1, 32], "k_n": [1, 32]},
        },
        {
            "system": TRACKING | {"l": 300, "feedforward": "velocity"},
            "objective": {"name": "tracking_error", "reference": {"type": "ramp"}},
        },
    ],
    ids=["drive", "unstable_object", "digital_tracking"],
)
def test_a_spent_time_budget_is_status_timeout(body: dict[str, Any]) -> None:
    request = TuneRequest.model_validate(body | {"options": {"max_wall_time": 0.001}})
    r = tune(request)
    assert r.status == "timeout" and not r.success and "time budget" in r.message
