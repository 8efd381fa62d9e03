"""Batch items on an existing Dask cluster (``tuner serve --dask ADDRESS``).

A dispatcher thread in the server claims items from the store in chunks — one Dask task
tunes CHUNK items, so the scheduler's per-task overhead (milliseconds) stays small beside
the solves — keeps about two chunks per cluster thread in flight, and writes each outcome
back. The store stays the source of truth: a chunk's claims carry the dispatcher's id for
that chunk, so a lost task or a restarted server simply puts its items back in the queue.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from tuner.store import Claim, Store, release_orphans
from tuner.workers import run_item

__all__ = ["CHUNK", "DaskDispatcher", "run_chunk"]

CHUNK = 8
IDLE_SLEEP = 0.05
RETRY_AFTER = 5.0  # s before reconnecting to a lost scheduler
log = logging.getLogger("tuner.dask")


def run_chunk(requests: list[str]) -> list[tuple[str | None, str | None]]:
    """Tune a chunk of requests on a Dask worker."""
    return [run_item(r) for r in requests]


class DaskDispatcher:
    """Feeds the store's queue to the Dask scheduler at ``address``."""

    def __init__(self, data_dir: Path, address: str, chunk: int = CHUNK) -> None:
        self.data_dir, self.address, self.chunk = data_dir, address, chunk
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self._loop, name="tuner-dask", daemon=True)

    def start(self) -> None:
        released = release_orphans(Store(self.data_dir))  # a killed server's chunks return
        if released:
            log.warning("requeued %d items left running by a previous server", released)
        self.thread.start()

    def stop(self) -> None:
        self.stopping.set()
        self.thread.join(timeout=10)

    def _loop(self) -> None:
        """Dispatch until stopped; a lost scheduler is logged and retried."""
        store = Store(self.data_dir)
        while not self.stopping.is_set():
            in_flight: dict[Any, tuple[str, list[Claim]]] = {}  # future -> (owner, claims)
            try:
                self._dispatch(store, in_flight)
            except Exception:
                log.exception("the Dask dispatcher failed; retrying in %g s", RETRY_AFTER)
                self.stopping.wait(RETRY_AFTER)
            # stopped or failed: what is still out returns to the queue, uncounted
            store.release([owner for owner, _ in in_flight.values()], crashed=False)

    def _dispatch(self, store: Store, in_flight: dict[Any, tuple[str, list[Claim]]]) -> None:
        from distributed import Client

        with Client(self.address, set_as_default=False) as client:  # type: ignore[no-untyped-call]
            capacity = 2 * max(sum(client.nthreads().values()), 1)
            while not self.stopping.is_set():
                while len(in_flight) < capacity:
                    owner = f"{os.getpid()}-dask-{uuid.uuid4().hex[:12]}"
                    claims: list[Claim] = []
                    while len(claims) < self.chunk and (c := store.claim(owner)) is not None:
                        claims.append(c)
                    if not claims:
                        break
                    future = client.submit(run_chunk, [c.request for c in claims], pure=False)
                    in_flight[future] = (owner, claims)
                done = [f for f in in_flight if f.done()]
                if not done:
                    time.sleep(IDLE_SLEEP)
                    continue
                for future in done:
                    owner, claims = in_flight.pop(future)
                    try:
                        outcomes = future.result()
                    except Exception:  # a lost worker or task: the items go back
                        log.exception("a Dask task failed; its items return to the queue")
                        store.release([owner])
                        continue
                    for claim, (result, error) in zip(claims, outcomes, strict=True):
                        store.finish(claim, owner, result, error)
            for future in in_flight:
                future.cancel()
