"""The ``tuner`` command: serve the API, tune or analyse from a file, write the OpenAPI schema."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main"]


def _openapi() -> str:
    from api.app import app

    return json.dumps(app.openapi(), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tuner", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    serve = sub.add_parser("serve", help="run the HTTP API with uvicorn")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    openapi = sub.add_parser("openapi", help="print the OpenAPI schema (or write it with --out)")
    openapi.add_argument("--out", type=Path)
    for name in ("tune", "analyze"):
        cmd = sub.add_parser(name, help=f"{name} the request in a JSON file ('-' for stdin)")
        cmd.add_argument("file")
    args = parser.parse_args(argv)

    if args.command == "serve":
        import uvicorn

        uvicorn.run("api.app:app", host=args.host, port=args.port)
        return 0
    if args.command == "openapi":
        text = _openapi()
        if args.out:
            args.out.write_text(text, encoding="utf-8")
        else:
            sys.stdout.write(text)
        return 0

    import pydantic

    import tuner

    raw = sys.stdin.read() if args.file == "-" else Path(args.file).read_text(encoding="utf-8")
    try:
        if args.command == "tune":
            result: pydantic.BaseModel = tuner.tune(tuner.TuneRequest.model_validate_json(raw))
        else:
            result = tuner.analyze(tuner.AnalyzeRequest.model_validate_json(raw))
    except pydantic.ValidationError as exc:
        sys.stderr.write(f"invalid request:\n{exc}\n")
        return 2
    sys.stdout.write(result.model_dump_json(indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
