"""The FastAPI app and ``cef-api [--host H] [--port P]`` / ``cef-api migrate``."""

from __future__ import annotations

import argparse
import logging

from fastapi import APIRouter, FastAPI

from .. import migrate
from ..config import get_settings
from . import errors
from .routes import campaigns, catalog, health, reports

API_PREFIX = "/v1"


def create_app() -> FastAPI:
    app = FastAPI(
        title="CEF campaign service",
        version="1",
        description="CEF-aware fault-injection campaigns (SPEC §10–§12).",
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url="/docs",
    )
    v1 = APIRouter(prefix=API_PREFIX)
    for module in (campaigns, reports, catalog, health):
        v1.include_router(module.router)
    app.include_router(v1)
    errors.install(app)
    return app


app = create_app()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="cef-api", description="CEF campaign HTTP API")
    parser.add_argument("command", nargs="?", choices=["serve", "migrate"], default="serve",
                        help="serve (default; migrates first) or only migrate the database to head")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    migrate.upgrade(get_settings().database_url)
    if args.command == "migrate":
        return
    import uvicorn

    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level)


if __name__ == "__main__":
    main()
