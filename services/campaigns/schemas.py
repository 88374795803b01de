"""HTTP shapes of campaigns (requests are ``cefsim.spec.CampaignSpec`` itself)."""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, Field


def _utc(value: datetime | None) -> datetime | None:
    """SQLite hands back naive datetimes; every stored time is UTC."""
    return value.replace(tzinfo=timezone.utc) if value is not None and value.tzinfo is None else value


UtcDatetime = Annotated[datetime, AfterValidator(_utc)]

StatusName = Literal["queued", "running", "succeeded", "failed", "cancelled"]
PhaseName = Literal["queued", "prepare", "phase1", "phase2", "report", "done"]


class ShardProgress(BaseModel):
    done: int
    total: int


class Phase1Progress(ShardProgress):
    reused: bool = Field(description="Phase 1 came from an earlier campaign with the same motion set and accelerator")


class Progress(BaseModel):
    prepare: ShardProgress = Field(description="motion-set sweep shards (shared by campaigns with the same motion set)")
    phase1: Phase1Progress
    phase2: ShardProgress
    report: ShardProgress = Field(description="density report sections done, one per density")
    fraction: float = Field(ge=0.0, le=1.0, description="whole campaign, 0..1")


class CampaignRead(BaseModel):
    id: str
    status: StatusName
    phase: PhaseName
    progress: Progress
    error: str | None = Field(None, description="why the campaign failed")
    spec: dict[str, Any]
    created_at: UtcDatetime
    started_at: UtcDatetime | None
    finished_at: UtcDatetime | None
    checksum: str | None = Field(None, description="SHA-256 over the bundle files' SHA-256s (report.json among them), "
                                                   "once succeeded: the bytes of this build (same spec, seeds and "
                                                   "install, same checksum); checksums.json has each file's "
                                                   "content_sha256 for comparing across builds (SPEC §11)")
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
