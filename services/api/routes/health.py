"""Liveness of the two things the service depends on."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy import text

from ...worker.app import celery_app
from ..deps import SessionDep

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: str
    database: str
    broker: str


@router.get("/healthz", response_model=Health, responses={503: {"model": Health, "description": "a dependency is down"}})
def healthz(db_session: SessionDep) -> JSONResponse:
    """200 when the database and the broker answer, 503 naming the one that does not."""
    checks = {}
    try:
        db_session.execute(text("SELECT 1"))
        checks["database"] = "ok"
    except Exception as exc:  # any failure means "not healthy"; the type is enough
        checks["database"] = f"unreachable ({type(exc).__name__})"
    try:
        with celery_app.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=3)
        checks["broker"] = "ok"
    except Exception as exc:
        checks["broker"] = f"unreachable ({type(exc).__name__})"
    healthy = all(v == "ok" for v in checks.values())
    return JSONResponse({"status": "ok" if healthy else "degraded", **checks}, status_code=200 if healthy else 503)
