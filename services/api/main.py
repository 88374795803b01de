"""The FastAPI app and ``cef-api [serve] [--host H] [--port P]``, ``cef-api migrate``,
``cef-api keys create --name NAME | list | revoke ID``."""

from __future__ import annotations

import argparse
import ipaddress
import logging
import sys
from pathlib import Path

from fastapi import APIRouter, FastAPI

from .. import migrate, observability
from ..config import get_settings, private_umask


from . import errors  # noqa: E402
from .headers import HeadAsGet, SecurityHeaders  # noqa: E402
from .limits import BodyLimit  # noqa: E402
from .routes import campaigns, catalog, dashboard, health, reports, robots, studies  # noqa: E402

API_PREFIX = "/v1"
log = logging.getLogger("cef.api")


def create_app() -> FastAPI:
    settings = get_settings()
    app = FastAPI(
        title="CEF campaign service",
        version="1",
        description="CEF-aware fault-injection campaigns (SPEC §10–§12). Clients authenticate with "
                    "`Authorization: Bearer <key>` once keys exist; `/v1/healthz` and `/v1/catalog` are open.",
        openapi_url=f"{API_PREFIX}/openapi.json",
        # Swagger UI and ReDoc load their assets from a CDN: only with CEF_API_DOCS.
        docs_url="/docs" if settings.api_docs else None,
        redoc_url="/redoc" if settings.api_docs else None,
    )
    v1 = APIRouter(prefix=API_PREFIX)
    for module in (campaigns, reports, studies, catalog, health, robots):
        v1.include_router(module.router)
    app.include_router(v1)

    @app.get("/metrics", include_in_schema=False)
    def metrics():
        """Prometheus text format (docs/operations.md lists the metrics); open like /v1/healthz."""
        return observability.api_metrics_response()

    app.include_router(dashboard.router)  # GET / and /dashboard/*: the web page, no key, not in the OpenAPI
    _link_campaign_operations(app)
    errors.install(app)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes,
                       overrides={f"{API_PREFIX}/robots": robots.MAX_REQUEST_BYTES})
    app.add_middleware(HeadAsGet)  # HEAD answered as GET without the body
    app.add_middleware(SecurityHeaders)  # outside BodyLimit: its 413s get nosniff too
    # Outermost: counts 413s too; labels are the routes' path templates (fixed at startup).
    app.add_middleware(observability.HttpMetrics, templates=lambda: [route.path for route in all_routes(app)])
    return app


def all_routes(app: FastAPI) -> list:
    """Every route of ``app`` with its full path, ``methods`` and ``endpoint``: included
    routers flattened (this FastAPI keeps them as nested ``_IncludedRouter`` entries)."""
    try:
        from fastapi.routing import iter_route_contexts
    except ImportError:  # an older FastAPI: app.routes is flat
        return [route for route in app.routes if getattr(route, "path", None)]
    return [route for route in iter_route_contexts(app.routes) if route.path]


def _link_campaign_operations(app: FastAPI) -> None:
    """OpenAPI links from a submitted campaign's ``id`` to the operations on it, so
    clients and stateful testers (schemathesis) can follow them."""
    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = generate()
        one = f"{API_PREFIX}/campaigns/{{campaign_id}}"
        targets = {"status": (one, "get"), "cancel": (f"{one}/cancel", "post"), "delete": (one, "delete"),
                   "files": (f"{one}/files", "get"), "fit": (f"{one}/fit", "get")}
        links = {
            name: {"operationRef": "#/paths/" + path.replace("~", "~0").replace("/", "~1") + f"/{method}",
                   "parameters": {"campaign_id": "$response.body#/id"}}
            for name, (path, method) in targets.items() if method in schema["paths"].get(path, {})
        }
        schema["paths"][f"{API_PREFIX}/campaigns"]["post"]["responses"]["202"]["links"] = links
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


app = create_app()


def _keys(args: argparse.Namespace) -> int:
    from ..auth import service as keys
    from ..database import session_scope

    with session_scope() as db_session:
        if args.keys_command == "create":
            key, secret = keys.create(db_session=db_session, name=args.name)
            print(f"key {key.id} ({key.name}); shown once, keep it:", file=sys.stderr)
            print(secret)
        elif args.keys_command == "list":
            for key in keys.list_keys(db_session=db_session):
                state = f"revoked {key.revoked_at:%Y-%m-%d %H:%M:%S}" if key.revoked_at else "active"
                print(f"{key.id}\t{key.name}\t{key.created_at:%Y-%m-%d %H:%M:%S}\t{state}")
        elif args.keys_command == "revoke":
            if not keys.revoke(db_session=db_session, key_id=args.id):
                print(f"cef-api: no active key {args.id}", file=sys.stderr)
                return 1
            print(f"revoked key {args.id}")
    return 0


def local_key() -> None:
    """Embedded default (SQLite database): on first start issue a key into the data dir."""
    from ..auth import service as keys
    from ..database import session_scope

    settings = get_settings()
    if not settings.database_url.startswith("sqlite"):
        return
    path = settings.key_file
    with session_scope() as db_session:
        outcome = keys.ensure_local_key(db_session=db_session, path=path)
    if outcome == "created":
        log.warning("created a local API key in %s (mode 0600); cef and the demo read it from there", path)
    elif outcome == "exists":
        log.warning("local API key: %s", path)
    else:
        log.warning("keys exist but %s holds no active key; issue one with 'cef-api keys create --name NAME'", path)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a name other than localhost may resolve to anything


def open_to_network(host: str) -> str | None:
    """Why serving on ``host`` is refused: a non-loopback address while no API key was
    ever issued would let anyone on the network list, cancel and download everything."""
    from ..auth import service as keys
    from ..database import session_scope

    if is_loopback(host):
        return None
    with session_scope() as db_session:
        if keys.any_keys(db_session=db_session):
            return None
    return (f"cef-api: refusing to listen on {host} with no API key: anyone on the network could use the service.\n"
            "  Issue one first:   cef-api keys create --name NAME\n"
            "  or let migrate do it once:   cef-api migrate --first-key PATH   (writes it to PATH, mode 0600)\n"
            "  or listen on 127.0.0.1 only.")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cef-api", description="CEF campaign HTTP API")
    sub = parser.add_subparsers(dest="command")
    serve = sub.add_parser("serve", help="(default) migrate, then serve")
    migrate_parser = sub.add_parser("migrate", help="only migrate the database to head")
    migrate_parser.add_argument("--first-key", type=Path, metavar="PATH",
                                help="if no API key was ever issued, issue one into PATH (mode 0600)")
    keys_parser = sub.add_parser("keys", help="API keys")
    keys_sub = keys_parser.add_subparsers(dest="keys_command", required=True)
    keys_sub.add_parser("create", help="issue a key (printed once)").add_argument("--name", required=True)
    keys_sub.add_parser("list", help="id, name, created, state")
    keys_sub.add_parser("revoke", help="revoke a key by id").add_argument("id", type=int)
    for p, default in ((parser, lambda v: v), (serve, lambda v: argparse.SUPPRESS)):
        p.add_argument("--host", default=default("127.0.0.1"))
        p.add_argument("--port", type=int, default=default(8000))
        p.add_argument("--log-level", default=default("info"))
    args = parser.parse_args(argv)
    private_umask()
    settings = get_settings()
    observability.configure_logging(args.log_level, settings.log_format)
    migrate.upgrade(settings.database_url)
    if args.command == "migrate":
        if args.first_key is not None:
            if migrate.issue_first_key(args.first_key):
                print(f"cef-api: issued the first API key (name admin) into {args.first_key} (mode 0600); "
                      f"clients send it as Authorization: Bearer <key>", file=sys.stderr)
            else:
                print(f"cef-api: API keys exist; nothing issued (cef-api keys list)", file=sys.stderr)
        return 0
    if args.command == "keys":
        return _keys(args)
    local_key()
    refusal = open_to_network(args.host)
    if refusal:
        print(refusal, file=sys.stderr)
        return 2
    import uvicorn

    # Our logging (text or JSON) for uvicorn too; HttpMetrics logs every request, so
    # uvicorn's own access log would only repeat it.
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, log_config=None, access_log=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
