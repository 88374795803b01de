"""Request body size limit as pure ASGI middleware: a declared ``Content-Length`` over
the limit is refused before reading anything; a body without one (chunked) is read
only up to the limit + 1 byte, then refused or replayed to the app."""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send


class BodyLimit:
    def __init__(self, app: ASGIApp, max_bytes: int, overrides: dict[str, int] | None = None):
        self.app, self.max_bytes = app, max_bytes
        self.overrides = overrides or {}  # exact path → its own limit (robot uploads)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        limit = self.overrides.get(scope.get("path", "")) if scope["type"] == "http" else None
        if limit is not None:
            await BodyLimit(self.app, limit)(scope, receive, send)
            return
        await self._limit(scope, receive, send)

    async def _refuse(self, send: Send) -> None:
        body = json.dumps({"detail": [{
            "field": "body",
            "message": f"request body larger than {self.max_bytes} bytes",
            "allowed": f"at most {self.max_bytes} bytes (CEF_MAX_BODY_BYTES)",
        }]}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})

    async def _limit(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        if declared is not None:
            try:
                too_big = int(declared) > self.max_bytes
            except ValueError:
                too_big = True  # not a number: refuse rather than guess
            if too_big:
                await self._refuse(send)
                return
            # The server (h11/httptools) holds the body to the declared length.
            await self.app(scope, receive, send)
            return
        if scope.get("method") in ("GET", "HEAD", "OPTIONS", "DELETE") and b"transfer-encoding" not in headers:
            await self.app(scope, receive, send)
            return
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._refuse(send)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)
