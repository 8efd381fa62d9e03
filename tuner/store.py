"""The embedded job store: one SQLite file (WAL; synchronous FULL but for claims) under the
data directory.

A job is its items, each one tune request with its state: queued -> running -> done or
failed (or cancelled). A worker claims an item by writing its own id ("<server pid>-<random>")
into it, and only that claim may finish it, so a worker that was given up for dead (and whose
item went back to the queue) cannot add a second result. Each claim counts as an attempt; an
item whose worker died MAX_ATTEMPTS times is failed with that reason instead of running
again. Items of workers whose server process is gone are orphans and return to the queue.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

__all__ = [
    "MAX_ATTEMPTS",
    "Claim",
    "JobStatus",
    "Store",
    "default_data_dir",
    "owner_alive",
    "release_orphans",
]

MAX_ATTEMPTS = 3
SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    idempotency_key TEXT UNIQUE,
    body_hash TEXT NOT NULL,
    size INTEGER NOT NULL,
    created REAL NOT NULL,
    cancelled INTEGER NOT NULL DEFAULT 0,
    owner TEXT  -- the digest of the API key that submitted it (NULL: open service)
);
CREATE TABLE IF NOT EXISTS items (
    job_id TEXT NOT NULL REFERENCES jobs(id),
    idx INTEGER NOT NULL,
    request TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed', 'cancelled')),
    attempts INTEGER NOT NULL DEFAULT 0,
    worker TEXT,
    result TEXT,
    error TEXT,
    started REAL,
    finished REAL,
    PRIMARY KEY (job_id, idx)
);
CREATE INDEX IF NOT EXISTS items_by_state ON items (state);  -- (state, rowid): claim order
"""


def default_data_dir() -> Path:
    """$TUNER_DATA_DIR, else $XDG_DATA_HOME/tuner, else ~/.local/share/tuner."""
    if os.environ.get("TUNER_DATA_DIR"):
        return Path(os.environ["TUNER_DATA_DIR"])
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "tuner"


@dataclass(frozen=True)
class Claim:
    job_id: str
    index: int
    request: str


@dataclass(frozen=True)
class JobStatus:
    id: str
    size: int
    created: float
    cancelled: bool
    counts: dict[str, int]
    started: float | None
    finished: float | None

    @property
    def state(self) -> str:
        c = self.counts
        if c["queued"] + c["running"] == 0:
            return "cancelled" if c["cancelled"] else "done"
        return "running" if c["running"] or c["done"] or c["failed"] else "queued"


class Store:
    """The SQLite file of the jobs; one connection per instance (one per thread/process)."""

    def __init__(self, data_dir: Path) -> None:
        data_dir.mkdir(parents=True, exist_ok=True)
        self.path = data_dir / "tuner.sqlite3"
        self.db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        self.db.execute("PRAGMA journal_mode = WAL")
        self.db.execute("PRAGMA synchronous = FULL")
        self.db.execute("PRAGMA foreign_keys = ON")
        self.db.executescript(SCHEMA)
        columns = {row[1] for row in self.db.execute("PRAGMA table_info(jobs)")}
        if "owner" not in columns:  # a store from before API keys: its jobs have no owner
            with contextlib.suppress(sqlite3.OperationalError):  # another process was first
                self.db.execute("ALTER TABLE jobs ADD COLUMN owner TEXT")
        # a caller's job list (after the column: a store from before API keys has none)
        self.db.execute("CREATE INDEX IF NOT EXISTS jobs_by_owner ON jobs (owner, created)")

    @contextmanager
    def _transaction(self, durable: bool = True) -> Iterator[sqlite3.Connection]:
        """BEGIN IMMEDIATE ... COMMIT. A commit that is not ``durable`` is not synced to disk
        by itself: in WAL mode the next synced commit, of any connection, writes it out."""
        if not durable:
            self.db.execute("PRAGMA synchronous = NORMAL")
        try:
            self.db.execute("BEGIN IMMEDIATE")
            try:
                yield self.db
            except BaseException:
                self.db.execute("ROLLBACK")
                raise
            self.db.execute("COMMIT")
        finally:
            if not durable:
                self.db.execute("PRAGMA synchronous = FULL")

    def submit(
        self,
        requests: list[str],
        body: Any,
        idempotency_key: str | None,
        owner: str | None = None,
    ) -> tuple[str, bool]:
        """(job id, created): a repeated key with the same body gives the same job; with
        another body, KeyError. Idempotency keys are the owner's own: another owner's same
        key is another job."""
        digest = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
        if idempotency_key is not None and owner is not None:
            idempotency_key = f"{owner}/{idempotency_key}"
        with self._transaction() as db:
            if idempotency_key is not None:
                row = db.execute(
                    "SELECT id, body_hash FROM jobs WHERE idempotency_key = ?", (idempotency_key,)
                ).fetchone()
                if row is not None:
                    if row[1] != digest:
                        raise KeyError(idempotency_key)
                    return str(row[0]), False
            job_id = uuid.uuid4().hex
            db.execute(
                "INSERT INTO jobs (id, idempotency_key, body_hash, size, created, owner) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (job_id, idempotency_key, digest, len(requests), time.time(), owner),
            )
            db.executemany(
                "INSERT INTO items (job_id, idx, request, state) VALUES (?, ?, ?, 'queued')",
                [(job_id, i, r) for i, r in enumerate(requests)],
            )
        return job_id, True

    def status(self, job_id: str, owner: str | None = None) -> JobStatus | None:
        """None when there is no such job of this owner."""
        row = self.db.execute(
            "SELECT size, created, cancelled FROM jobs WHERE id = ? AND owner IS ?",
            (job_id, owner),
        ).fetchone()
        if row is None:
            return None
        counts = dict.fromkeys(("queued", "running", "done", "failed", "cancelled"), 0)
        for state, n in self.db.execute(
            "SELECT state, COUNT(*) FROM items WHERE job_id = ? GROUP BY state", (job_id,)
        ):
            counts[state] = n
        started, finished = self.db.execute(
            "SELECT MIN(started), MAX(finished) FROM items WHERE job_id = ?", (job_id,)
        ).fetchone()
        status = JobStatus(job_id, row[0], row[1], bool(row[2]), counts, started, finished)
        if status.state in ("done", "cancelled"):
            return status
        return replace(status, finished=None)  # an unfinished job has no finishing time

    def jobs(self, owner: str | None, limit: int) -> list[str]:
        """The ids of this owner's newest ``limit`` jobs, newest first."""
        rows = self.db.execute(
            "SELECT id FROM jobs WHERE owner IS ? ORDER BY created DESC LIMIT ?", (owner, limit)
        )
        return [str(row[0]) for row in rows]

    def results(self, job_id: str, offset: int, limit: int) -> list[tuple[Any, ...]]:
        """(index, state, result JSON, error) in submission order."""
        return self.db.execute(
            "SELECT idx, state, result, error FROM items WHERE job_id = ? AND idx >= ? "
            "ORDER BY idx LIMIT ?",
            (job_id, offset, limit),
        ).fetchall()

    def cancel(self, job_id: str, owner: str | None = None) -> bool:
        with self._transaction() as db:
            found = db.execute(
                "UPDATE jobs SET cancelled = 1 WHERE id = ? AND owner IS ?", (job_id, owner)
            ).rowcount
            if not found:
                return False
            db.execute(
                "UPDATE items SET state = 'cancelled', finished = ? "
                "WHERE job_id = ? AND state = 'queued'",
                (time.time(), job_id),
            )
        return True

    def claim(self, worker: str) -> Claim | None:
        """The oldest queued item, now running under this worker (None: the queue is empty).

        The claim is not synced (half of an item's cost in fsyncs): a power cut that loses it
        leaves the item queued, to run again, as it would anyway with its worker gone. Its
        result (``finish``) is synced, and with it the claim."""
        with self._transaction(durable=False) as db:
            row = db.execute(
                "SELECT job_id, idx, request FROM items WHERE state = 'queued' "
                "ORDER BY rowid LIMIT 1"
            ).fetchone()
            if row is None:
                return None
            db.execute(
                "UPDATE items SET state = 'running', worker = ?, attempts = attempts + 1, "
                "started = COALESCE(started, ?) WHERE job_id = ? AND idx = ?",
                (worker, time.time(), row[0], row[1]),
            )
        return Claim(row[0], row[1], row[2])

    def finish(self, claim: Claim, worker: str, result: str | None, error: str | None) -> bool:
        """Record the outcome of a claim; False when the claim is no longer this worker's."""
        state = "done" if error is None else "failed"
        with self._transaction() as db:
            return bool(
                db.execute(
                    "UPDATE items SET state = ?, result = ?, error = ?, finished = ? "
                    "WHERE job_id = ? AND idx = ? AND state = 'running' AND worker = ?",
                    (state, result, error, time.time(), claim.job_id, claim.index, worker),
                ).rowcount
            )

    def backup(self, target: Path) -> None:
        """A consistent copy of the store in ``target`` (SQLite's online backup: safe while
        the server and its workers write)."""
        if target.exists():
            raise FileExistsError(target)
        copy = sqlite3.connect(target)
        try:
            self.db.backup(copy)
        finally:
            copy.close()

    def running_owners(self) -> list[str]:
        """The workers that hold running items."""
        rows = self.db.execute("SELECT DISTINCT worker FROM items WHERE state = 'running'")
        return [str(r[0]) for r in rows]

    def release(self, workers: list[str], crashed: bool = True) -> int:
        """Put the running items of these workers back in the queue (those of cancelled jobs
        become cancelled). After a crash the claim counts as an attempt, and an item that
        already stopped its worker MAX_ATTEMPTS times is failed instead; after an orderly
        stop it does not count."""
        if not workers:
            return 0
        where = f"state = 'running' AND worker IN ({', '.join('?' * len(workers))})"
        now = time.time()
        with self._transaction() as db:
            if not crashed:
                db.execute(f"UPDATE items SET attempts = attempts - 1 WHERE {where}", workers)
            db.execute(
                f"UPDATE items SET state = 'cancelled', finished = ? WHERE {where} "
                "AND job_id IN (SELECT id FROM jobs WHERE cancelled = 1)",
                [now, *workers],
            )
            db.execute(
                "UPDATE items SET state = 'failed', finished = ?, error = "
                "'the item stopped its worker ' || attempts || ' times (crash or kill)' "
                f"WHERE {where} AND attempts >= ?",
                [now, *workers, MAX_ATTEMPTS],
            )
            return int(
                db.execute(
                    f"UPDATE items SET state = 'queued', worker = NULL WHERE {where}", workers
                ).rowcount
            )


def owner_alive(worker: str) -> bool:
    """Whether the server process that a worker id names ("<pid>-...") still runs."""
    try:
        os.kill(int(worker.split("-", 1)[0]), 0)
    except (ValueError, ProcessLookupError):
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


def release_orphans(store: Store) -> int:
    """Requeue the items of workers whose server is gone (a previous, killed server)."""
    return store.release([w for w in store.running_owners() if not owner_alive(w)])
