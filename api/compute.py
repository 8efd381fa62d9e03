"""Where the synchronous requests compute: worker processes of their own (one per core by
default), so that concurrent requests use every core (MUMPS, under IPOPT, is not
thread-safe: threads of one process would take turns), the event loop stays free, each
process keeps its solver cache warm between requests, and a solve that crashes its process
takes only that request down. With no processes (0) they run in threads of the server."""

from __future__ import annotations

import asyncio
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TypeVar

import anyio

__all__ = ["Compute", "WorkerCrashedError"]

A = TypeVar("A")
R = TypeVar("R")


class WorkerCrashedError(RuntimeError):
    """The process computing a request died (the pool is started again)."""


PARENT_CHECK = 1.0  # s between a worker's looks at its server


def _exit_with_parent(parent: int) -> None:
    """A worker whose server is gone (a kill -9 leaves no one to shut the pool down) exits
    instead of waiting on its queue forever."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_CHECK)
        os._exit(0)

    threading.Thread(target=watch, name="tuner-parent-watch", daemon=True).start()


def _warm() -> None:
    """Import the library in a new process before the first request needs it."""
    import tuner  # noqa: F401


class Compute:
    """``processes`` worker processes (0: threads of this process)."""

    def __init__(self, processes: int) -> None:
        self.processes = processes
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        """Start the processes and wait until each has imported the library: the service
        is ready when they are (a first request would otherwise pay for it, seconds that
        count against its deadline)."""
        if self.processes:
            pool = self._executor()
            for warming in [pool.submit(_warm) for _ in range(self.processes)]:
                warming.result()

    def _executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    self.processes,
                    mp_context=mp.get_context("spawn"),
                    initializer=_exit_with_parent,
                    initargs=(os.getpid(),),
                )
            return self._pool

    def _restart(self, broken: ProcessPoolExecutor) -> None:
        with self._lock:
            if self._pool is broken:
                self._pool = None
        broken.shutdown(wait=False, cancel_futures=True)

    async def run(self, compute: Callable[[A], R], arg: A) -> R:
        """compute(arg) in a worker process (or thread); cancelling the wait leaves it to
        finish (its own time budget bounds it)."""
        if not self.processes:
            return await anyio.to_thread.run_sync(compute, arg, abandon_on_cancel=True)
        pool = self._executor()
        try:
            return await asyncio.wrap_future(pool.submit(compute, arg))
        except BrokenProcessPool:
            self._restart(pool)
            raise WorkerCrashedError("the process computing the request died") from None

    def stop(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
