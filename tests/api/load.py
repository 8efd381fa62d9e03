"""Concurrent clients on tune, analyze and jobs: the load of the suite's load test and of
the benchmark's table (bench/run.py)."""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx

from tests.examples import SMALL_DRIVE, TRACKING

DRIVE = SMALL_DRIVE["system"]
CALLS: list[tuple[str, dict[str, Any]]] = [
    ("tune", SMALL_DRIVE | {"options": {"series": False, "starts": 1}}),
    ("analyze", {"system": DRIVE, "gains": {"k": 40.0, "k1": 1.0}, "options": {"series": False}}),
    (
        "analyze",
        {
            "system": TRACKING | {"feedforward": "velocity"},
            "gains": {"K": 0.25},
            "options": {"series": False},
        },
    ),
]
JOB = {"requests": [CALLS[0][1]] * 3}


def _client_session(
    url: str, rounds: int, headers: dict[str, str]
) -> list[tuple[str, float, bool]]:
    """One client: every call of CALLS and one job (submitted, polled to the end, read back)
    per round; (kind, seconds, ok) of each."""
    out = []
    with httpx.Client(base_url=url, timeout=120, headers=headers) as http:
        for _ in range(rounds):
            for kind, body in CALLS:
                t = time.perf_counter()
                r = http.post(f"/v1/{kind}", json=body)
                ok = r.status_code == 200 and (kind != "tune" or r.json()["status"] == "optimal")
                out.append((kind, time.perf_counter() - t, ok))
            t = time.perf_counter()
            r = http.post("/v1/jobs", json=JOB)
            ok = r.status_code == 202
            while ok and (info := http.get(f"/v1/jobs/{r.json()['id']}")).json()["state"] != "done":
                ok = info.status_code == 200
                time.sleep(0.05)
            if ok:
                items = http.get(f"/v1/jobs/{r.json()['id']}/results").json()["items"]
                ok = [i["state"] for i in items] == ["done"] * len(JOB["requests"])
            out.append(("job", time.perf_counter() - t, ok))
    return out


def run_load(
    url: str, clients: int, rounds: int, headers: dict[str, str] | None = None
) -> dict[str, Any]:
    """{calls, errors, per kind: n, p50_s, p99_s} of ``clients`` concurrent sessions."""
    with ThreadPoolExecutor(clients) as pool:
        runs = pool.map(lambda _: _client_session(url, rounds, headers or {}), range(clients))
        calls = [c for run in runs for c in run]
    out: dict[str, Any] = {"clients": clients, "calls": len(calls), "errors": 0}
    out["errors"] = sum(not ok for _, _, ok in calls)
    for kind in sorted({k for k, _, _ in calls}):
        times = sorted(t for k, t, _ in calls if k == kind)
        out[kind] = {
            "n": len(times),
            "p50_s": statistics.median(times),
            "p99_s": times[min(len(times) - 1, round(0.99 * (len(times) - 1)))],
        }
    return out
