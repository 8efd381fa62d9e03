"""GET /: the web page (static files shipped in the package, under /static). It loads nothing
from outside the service; its Content-Security-Policy says so to the browser as well."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["STATIC", "router", "static_files"]

STATIC = Path(__file__).parents[1] / "static"
# the page's own files only; its scripts are files, not inline, and it draws SVG itself
POLICY = "default-src 'self'; img-src 'self' data: blob:; frame-ancestors 'none'"
HEADERS = {"Content-Security-Policy": POLICY, "X-Content-Type-Options": "nosniff"}

router = APIRouter(include_in_schema=False)


@router.api_route("/", methods=["GET", "HEAD"])
async def page() -> FileResponse:
    return FileResponse(STATIC / "index.html", headers=HEADERS)


def static_files() -> StaticFiles:
    return StaticFiles(directory=STATIC)
