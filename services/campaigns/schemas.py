"""HTTP shapes of campaigns (requests are ``cefsim.spec.CampaignSpec`` itself)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

StatusName = Literal["queued", "running", "succeeded", "failed", "cancelled"]
PhaseName = Literal["queued", "prepare", "phase1", "phase2", "report", "done"]


class ShardProgress(BaseModel):
    done: int
    total: int


class Phase1Progress(ShardProgress):
    reused: bool = Field(description="Phase 1 came from an earlier campaign with the same motion set and accelerator")


class Progress(BaseModel):
    phase1: Phase1Progress
    phase2: ShardProgress
    fraction: float = Field(ge=0.0, le=1.0, description="whole campaign, 0..1")


class CampaignRead(BaseModel):
    id: str
    status: StatusName
    phase: PhaseName
    progress: Progress
    error: str | None = Field(None, description="why the campaign failed")
    spec: dict[str, Any]
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    files: list[str] = Field(default_factory=list, description="bundle files, once succeeded")


class CampaignPage(BaseModel):
    items: list[CampaignRead]
    total: int
    limit: int
    offset: int


class FieldError(BaseModel):
    field: str
    message: str
    allowed: str | None = None


class ErrorBody(BaseModel):
    detail: list[FieldError]
