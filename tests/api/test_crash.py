"""kill -9, again and again: of the server (then started again on the same data directory)
and of its worker processes, at random moments of a batch. Nothing may be lost or doubled,
and every item must reach a final state."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from pathlib import Path

import httpx

from tests.api.servers import start_server
from tests.examples import SMALL_DRIVE
from tuner.store import MAX_ATTEMPTS

ITEMS = 24
REQUEST = SMALL_DRIVE | {"options": {"series": False, "starts": 2}}


def children(pid: int) -> list[int]:
    """The processes whose parent is pid (from /proc: no psutil on a fresh machine)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:  # gone meanwhile
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry.name))
    return out


class Server:
    """`tuner serve` with two workers on one data directory, to be killed and started again."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = data_dir
        self.process: subprocess.Popen[bytes] | None = None
        self.url = ""

    def start(self) -> None:
        self.process, self.url = start_server(self.data_dir)

    def kill(self) -> None:
        assert self.process is not None
        self.process.send_signal(signal.SIGKILL)
        self.process.wait()

    def kill_a_worker(self) -> bool:
        assert self.process is not None
        workers = children(self.process.pid)
        if workers:
            os.kill(random.choice(workers), signal.SIGKILL)
        return bool(workers)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            self.process.wait(timeout=30)


def test_repeated_kills_lose_and_double_nothing(tmp_path: Path) -> None:
    rng = random.Random(7)
    server = Server(tmp_path)
    server.start()
    try:
        job = httpx.post(f"{server.url}/v1/jobs", json={"requests": [REQUEST] * ITEMS}).json()
        kills = {"server": 0, "worker": 0}
        for _ in range(8):  # random moments, random victims
            time.sleep(rng.uniform(0.2, 1.2))
            if rng.random() < 0.35:
                server.kill()
                kills["server"] += 1
                server.start()
            elif server.kill_a_worker():
                kills["worker"] += 1
        deadline = time.monotonic() + 300
        while (info := httpx.get(f"{server.url}/v1/jobs/{job['id']}").json())["state"] != "done":
            assert time.monotonic() < deadline, info
            time.sleep(0.3)
        page = httpx.get(f"{server.url}/v1/jobs/{job['id']}/results", params={"limit": 1000}).json()
    finally:
        server.stop()
    assert kills["server"] >= 1 and kills["worker"] >= 1, kills
    items = page["items"]
    assert [i["index"] for i in items] == list(range(ITEMS))  # none lost, none twice
    assert info["counts"]["done"] + info["counts"]["failed"] == ITEMS
    for item in items:
        if item["state"] == "done":
            assert item["result"]["status"] == "optimal"
            assert item["result"]["verification"]["passed"]
        else:  # an item that happened to be running at MAX_ATTEMPTS kills
            assert item["state"] == "failed"
            assert f"stopped its worker {MAX_ATTEMPTS} times" in item["error"]


def test_a_killed_servers_processes_do_not_outlive_it(tmp_path: Path) -> None:
    """Its batch workers and the synchronous requests' workers exit on their own."""
    server = Server(tmp_path)
    server.start()
    assert server.process is not None
    spawned = children(server.process.pid)
    assert len(spawned) >= 3, spawned  # two batch workers and the synchronous ones
    server.kill()
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and any(Path(f"/proc/{p}").exists() for p in spawned):
        time.sleep(0.2)
    left = [p for p in spawned if Path(f"/proc/{p}").exists()]
    for p in left:  # not to leave them to the next test
        os.kill(p, signal.SIGKILL)
    assert not left, left
