"""The ASGI application: ``api.app:app``. Routers only translate HTTP <-> tuner calls."""

from __future__ import annotations

import os
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request, Response

import tuner
from api.problems import install_handlers, problem_response
from api.routes import analyze, health, jobs, region, tune
from tuner.dask_runner import DaskDispatcher
from tuner.store import default_data_dir
from tuner.workers import Supervisor

__all__ = ["MAX_BODY_BYTES", "app", "create_app"]

MAX_BODY_BYTES = 1_000_000


def create_app(
    data_dir: Path | None = None, workers: int | None = None, dask: str | None = None
) -> FastAPI:
    """The API; the job store lives in ``data_dir`` (default: $TUNER_DATA_DIR or
    ~/.local/share/tuner) and ``workers`` local processes run its items (default:
    $TUNER_WORKERS or one per core; 0: none) — or, with the address of a Dask scheduler
    (``dask``, else $TUNER_DASK_SCHEDULER), that cluster does."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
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
        try:
            yield
        finally:
            runner.stop()

    app = FastAPI(
        title="tuner",
        version=tuner.__version__,
        description="Optimisation-based controller tuning with independent verification.",
        lifespan=lifespan,
    )
    app.state.data_dir = data_dir or default_data_dir()
    install_handlers(app)

    @app.middleware("http")
    async def limit_body(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > MAX_BODY_BYTES):
            return problem_response(
                413, "Request too large", f"the body may have at most {MAX_BODY_BYTES} bytes"
            )
        return await call_next(request)

    for module in (health, tune, analyze, region, jobs):
        app.include_router(module.router)
    return app


app = create_app()
