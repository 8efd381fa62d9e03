"""The ASGI application: ``api.app:app``. Routers only translate HTTP <-> tuner calls."""

from __future__ import annotations

import logging
import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import Depends, FastAPI, HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

import tuner
from api.auth import owner
from api.compute import Compute
from api.problems import install_handlers, problem_response
from api.routes import analyze, docs, health, jobs, page, region, tradeoff, tune
from api.settings import Settings
from tuner.dask_runner import DaskDispatcher
from tuner.store import default_data_dir
from tuner.workers import Supervisor

__all__ = ["app", "create_app"]

log = logging.getLogger("tuner.api")


class _BodyLimit:
    """413 for a body over the limit, declared (Content-Length) or streamed (chunked)."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        detail = f"the body may have at most {self.limit} bytes"
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.limit):
            await problem_response(413, "Request too large", detail)(scope, receive, send)
            return
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:  # read by the route: its handlers answer the problem
                raise HTTPException(413, detail)
            return message

        await self.app(scope, counted, send)


def create_app(
    data_dir: Path | None = None,
    workers: int | None = None,
    dask: str | None = None,
    settings: Settings | None = None,
) -> FastAPI:
    """The API; the job store lives in ``data_dir`` (default: $TUNER_DATA_DIR or
    ~/.local/share/tuner) and ``workers`` local processes run its items (default:
    $TUNER_WORKERS or one per core; 0: none) — or, with the address of a Dask scheduler
    (``dask``, else $TUNER_DASK_SCHEDULER), that cluster does. Limits and API keys:
    ``settings`` (default: from the environment, see api.settings)."""
    settings = settings or Settings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if not settings.api_keys:
            log.warning(
                "no API keys configured (TUNER_API_KEYS, TUNER_API_KEYS_FILE): the service "
                "is open to anyone who can reach it; serve it on loopback only"
            )
        count = (
            workers
            if workers is not None
            else int(os.environ.get("TUNER_WORKERS") or os.cpu_count() or 1)
        )
        address = dask or os.environ.get("TUNER_DASK_SCHEDULER")
        runner: Supervisor | DaskDispatcher
        if address:
            runner = DaskDispatcher(app.state.data_dir, address)
        else:
            runner = Supervisor(app.state.data_dir, count)
        app.state.supervisor = runner
        if address or count:
            runner.start()
        processes = settings.sync_workers
        app.state.compute = Compute((os.cpu_count() or 1) if processes is None else processes)
        app.state.compute.start()
        try:
            yield
        finally:
            app.state.compute.stop()
            runner.stop()

    app = FastAPI(
        title="tuner",
        version=tuner.__version__,
        description="Optimisation-based controller tuning with independent verification.",
        lifespan=lifespan,
        docs_url=None,  # api.routes.docs: Swagger UI from the package, not a CDN
        redoc_url=None,
    )
    app.state.data_dir = data_dir or default_data_dir()
    app.state.settings = settings
    install_handlers(app)
    app.add_middleware(_BodyLimit, limit=settings.max_body_bytes)
    app.include_router(health.router)  # open: a liveness probe needs no key
    app.include_router(page.router)  # open: the page asks for the key and sends it itself
    app.include_router(docs.router)
    app.mount("/static", page.static_files(), name="static")
    for module in (tune, analyze, region, tradeoff, jobs):
        app.include_router(module.router, dependencies=[Depends(owner)])
    return app


app = create_app()
