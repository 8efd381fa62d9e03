"""A bounded load on loopback: concurrent clients on tune, analyze and jobs, 0 errors."""

from __future__ import annotations

from pathlib import Path

from api.app import create_app
from tests.api.load import CALLS, JOB, run_load
from tests.api.servers import serving


def test_concurrent_clients_get_no_errors(tmp_path: Path) -> None:
    with serving(create_app(tmp_path, workers=2)) as url:
        figures = run_load(url, clients=8, rounds=2)
    assert figures["calls"] == 8 * 2 * (len(CALLS) + 1)
    assert figures["errors"] == 0, figures
    assert figures["job"]["n"] == 16 and len(JOB["requests"]) == 3
