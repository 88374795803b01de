"""Security headers (SPEC §17) as pure ASGI middleware: every HTML response carries a
``Content-Security-Policy``, ``X-Content-Type-Options: nosniff`` and a
``Referrer-Policy``; every other response ``nosniff``.

A route may set its own policy (the dashboard: ``routes/dashboard.py``); any other HTML
gets :data:`REPORT_CSP`, what a report.html needs — its inline ``<style>`` and the
matplotlib SVG figures inline in it (``style`` attributes; an embedded raster would be
a ``data:`` image) — and nothing else: no script, no connection, no form, not framed,
and ``sandbox`` (an opaque origin, so an HTML file can never act as the API's origin).
``/docs`` and ``/redoc`` (off unless ``CEF_API_DOCS``) get :data:`DOCS_CSP`: their
scripts and styles come from the CDN FastAPI names.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

REPORT_CSP = ("default-src 'none'; style-src 'unsafe-inline'; img-src data:; base-uri 'none'; "
              "form-action 'none'; frame-ancestors 'none'; sandbox")
DOCS_CSP = ("default-src 'none'; script-src 'unsafe-inline' https://cdn.jsdelivr.net; "
            "style-src 'unsafe-inline' https://cdn.jsdelivr.net https://fonts.googleapis.com; "
            "font-src https://fonts.gstatic.com; img-src 'self' data: https://fastapi.tiangolo.com https://cdn.redoc.ly; "
            "connect-src 'self'; worker-src blob:; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
DOCS_PATHS = ("/docs", "/docs/oauth2-redirect", "/redoc")
NOSNIFF = (b"x-content-type-options", b"nosniff")
REFERRER = (b"referrer-policy", b"no-referrer")


class SecurityHeaders:
    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        csp = DOCS_CSP if scope.get("path") in DOCS_PATHS else REPORT_CSP

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers") or [])
                names = {name.lower() for name, _ in headers}
                content_type = next((value for name, value in headers if name.lower() == b"content-type"), b"")
                if NOSNIFF[0] not in names:
                    headers.append(NOSNIFF)
                if content_type.lower().startswith(b"text/html"):
                    if b"content-security-policy" not in names:
                        headers.append((b"content-security-policy", csp.encode()))
                    if REFERRER[0] not in names:
                        headers.append(REFERRER)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, with_headers)


HEAD_SCOPE_KEY = "cef.head"  # set on a HEAD request's scope (answered as a GET without its body)


class HeadAsGet:
    """HEAD on any GET route (RFC 9110 §9.3.2): routed as the GET, answered with the GET's
    status and headers (Content-Length, Content-Type, ...) and no body. FastAPI routes
    declare GET only, so HEAD was 405 while the 405s' ``Allow`` (``errors._allowed_methods``)
    named it. The scope keeps ``cef.head`` so a route may skip producing the body (the
    bundle file download does)."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("method") != "HEAD":
            await self.app(scope, receive, send)
            return
        ended = False

        async def headers_only(message: Message) -> None:
            nonlocal ended
            if message["type"] == "http.response.body":
                if ended:
                    return
                ended = True
                message = {"type": "http.response.body", "body": b"", "more_body": False}
            await send(message)

        await self.app({**scope, "method": "GET", HEAD_SCOPE_KEY: True}, receive, headers_only)
