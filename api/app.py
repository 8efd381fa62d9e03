"""The ASGI application: ``api.app:app``. Routers only translate HTTP <-> tuner calls."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

from fastapi import FastAPI, Request, Response

import tuner
from api.problems import install_handlers, problem_response
from api.routes import analyze, health, region, tune

__all__ = ["MAX_BODY_BYTES", "app", "create_app"]

MAX_BODY_BYTES = 1_000_000


def create_app() -> FastAPI:
    app = FastAPI(
        title="tuner",
        version=tuner.__version__,
        description="Optimisation-based controller tuning with independent verification.",
    )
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

    for module in (health, tune, analyze, region):
        app.include_router(module.router)
    return app


app = create_app()
