"""Every error leaves as JSON ``{"detail": [{"field", "message", "allowed"}]}``: 422 for
bad input (naming the field and the allowed range), 4xx for refusals, and 500 without a
traceback or path for anything unexpected (logged server-side)."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from cefsim.errors import ParameterError
from cefsim.spec import parse_spec

log = logging.getLogger(__name__)


class ApiError(Exception):
    """A refusal with an HTTP status, in the same field/message/allowed words."""

    def __init__(self, status: int, field: str, message: str, allowed: str | None = None,
                 headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.field, self.message, self.allowed = status, field, message, allowed
        self.headers = headers


def _body(status: int, field: str, message: str, allowed: str | None, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"detail": [{"field": field, "message": message, "allowed": allowed}]}, status_code=status,
                        headers=headers)


def _bounds(ctx: dict) -> str | None:
    words = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
    parts = [f"{words[k]} {ctx[k]}" for k in words if k in ctx]
    return " and ".join(parts) or ctx.get("expected")


def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = exc.errors()
    first = errors[0]
    loc = tuple(first.get("loc", ()))
    if loc[:1] == ("body",) and first.get("type") != "json_invalid" and isinstance(exc.body, dict):
        # The body is a CampaignSpec: parse_spec words the refusal exactly as the CLI does.
        try:
            parse_spec(exc.body)
        except ParameterError as err:
            return _body(422, err.field, err.message, err.allowed)
    if first.get("type") == "json_invalid":
        return _body(422, "body", "is not valid JSON", "a JSON object (SPEC §10)")
    detail = [
        {
            "field": ".".join(str(p) for p in e.get("loc", ())[1:]) or "body",
            "message": e.get("msg", "invalid"),
            "allowed": _bounds(e.get("ctx") or {}),
        }
        for e in errors
    ]
    return JSONResponse({"detail": detail}, status_code=422)


def _allowed_methods(request: Request) -> str:
    """The methods the OpenAPI declares for the request's path (GET implies HEAD)."""
    from starlette.routing import compile_path

    methods: set[str] = set()
    for template, item in request.app.openapi()["paths"].items():
        if compile_path(template)[0].match(request.url.path):
            methods |= {m.upper() for m in item if m in ("get", "put", "post", "delete", "patch", "head", "options")}
    if "GET" in methods:
        methods.add("HEAD")
    return ", ".join(sorted(methods))


def install(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return _validation(request, exc)

    @app.exception_handler(ParameterError)
    async def parameter(request: Request, exc: ParameterError) -> JSONResponse:
        return _body(422, exc.field, exc.message, exc.allowed)

    @app.exception_handler(ApiError)
    async def api_error(request: Request, exc: ApiError) -> JSONResponse:
        return _body(exc.status, exc.field, exc.message, exc.allowed, exc.headers)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400:
            # FastAPI's "error parsing the body" (a body that is not even text): the same
            # 422 as any other unreadable body, which every operation declares.
            return _body(422, "body", "could not be parsed", "a JSON object (SPEC §10)")
        headers = dict(exc.headers) if exc.headers else None
        if exc.status_code == 405:
            # RFC 9110 §15.5.6: every method of the path (the router names only the route it tried).
            headers = {**(headers or {}), "Allow": _allowed_methods(request) or (headers or {}).get("Allow", "")}
        return _body(exc.status_code, "path" if exc.status_code in (404, 405) else "request", str(exc.detail), None,
                     headers)

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return _body(500, "server", "internal error; the server log has details", None)
