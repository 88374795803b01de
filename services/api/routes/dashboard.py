"""The web dashboard (SPEC §17): ``GET /`` and its static files (plain HTML, CSS and ES
modules shipped as package data in ``services/api/dashboard/``; no build step).

The page and its files hold no data, so they need no key; every data call the page
makes goes to the ``/v1`` API with the key the user entered (kept in the browser's
localStorage) as ``Authorization: Bearer``. Not API operations: out of the OpenAPI."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import Response

from ..errors import ApiError

router = APIRouter(include_in_schema=False)

STATIC_DIR = Path(__file__).resolve().parent.parent / "dashboard"
STATIC_PREFIX = "/dashboard"
MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
}
# Figures are matplotlib SVGs shown as data: images (scripts in an <img> never run);
# downloads are blob: URLs; everything else comes from this origin only.
HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
                               "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}


def static_files() -> dict[str, Path]:
    """The servable files by name (flat folder: a request names a file, never a path)."""
    return {p.name: p for p in sorted(STATIC_DIR.iterdir()) if p.is_file() and p.suffix in MEDIA_TYPES}


def _serve(name: str) -> Response:
    path = static_files().get(name)
    if path is None:
        raise ApiError(404, "path", f"no dashboard file {name!r}", ", ".join(static_files()))
    return Response(path.read_bytes(), media_type=MEDIA_TYPES[path.suffix], headers=HEADERS)


@router.get("/")
def index() -> Response:
    """The dashboard page."""
    return _serve("index.html")


@router.get(STATIC_PREFIX + "/{name}")
def static(name: str) -> Response:
    """A script or style sheet of the page."""
    return _serve(name)
