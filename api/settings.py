"""The service's limits and API keys, from the environment (the README's "Operating the
service" lists them)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from tuner.models import MAX_JOB_ITEMS

__all__ = ["Settings"]


@dataclass(frozen=True)
class Settings:
    max_body_bytes: int = 1_000_000  # a larger request body is a 413
    max_job_items: int = MAX_JOB_ITEMS  # items of one job (a list or a sweep's product)
    sync_deadline: float = 30.0  # s: the longest search of a synchronous POST /v1/tune
    sync_workers: int | None = None  # processes of the synchronous requests (None: a core each)
    api_keys: frozenset[str] = frozenset()  # empty: open, for loopback use

    @classmethod
    def from_env(cls, environ: Mapping[str, str] = os.environ) -> Settings:
        """TUNER_MAX_BODY_BYTES, TUNER_MAX_JOB_ITEMS, TUNER_SYNC_DEADLINE, TUNER_SYNC_WORKERS
        (0: threads of the server's process); the keys from
        TUNER_API_KEYS (comma-separated) and TUNER_API_KEYS_FILE (one a line, # comments).
        A malformed value stops the start with a ValueError naming it."""
        default = cls()

        def number(name: str, fallback: float, ceiling: float) -> float:
            raw = environ.get(name, "").strip()
            if not raw:
                return fallback
            try:
                value = float(raw)
            except ValueError:
                raise ValueError(f"{name}={raw!r} is not a number") from None
            if not 0 < value <= ceiling:
                raise ValueError(f"{name}={raw!r} must be in (0, {ceiling:g}]")
            return value

        keys = {k.strip() for k in environ.get("TUNER_API_KEYS", "").split(",")}
        if environ.get("TUNER_API_KEYS_FILE"):
            path = Path(environ["TUNER_API_KEYS_FILE"])
            try:
                lines = path.read_text(encoding="utf-8").splitlines()
            except OSError as exc:
                raise ValueError(f"TUNER_API_KEYS_FILE: cannot read {path}: {exc}") from None
            keys |= {line.split("#", 1)[0].strip() for line in lines}
        return cls(
            max_body_bytes=int(number("TUNER_MAX_BODY_BYTES", default.max_body_bytes, 1e9)),
            max_job_items=int(number("TUNER_MAX_JOB_ITEMS", default.max_job_items, MAX_JOB_ITEMS)),
            sync_deadline=number("TUNER_SYNC_DEADLINE", default.sync_deadline, 3600.0),
            sync_workers=_count(environ, "TUNER_SYNC_WORKERS"),
            api_keys=frozenset(k for k in keys if k),
        )


def _count(environ: Mapping[str, str], name: str) -> int | None:
    raw = environ.get(name, "").strip()
    if not raw:
        return None
    if not raw.isdigit() or int(raw) > 256:
        raise ValueError(f"{name}={raw!r} must be a whole number from 0 to 256")
    return int(raw)
