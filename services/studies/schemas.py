"""HTTP shapes of studies (requests are SPEC §14 study specs, ``cefsim.study.StudySpec``)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from ..campaigns.schemas import PhaseName, StatusName, UtcDatetime


class StudyCampaignRead(BaseModel):
    position: int = Field(description="the point's place in the study's product (last axis fastest)")
    axis_values: dict[str, Any]
    campaign_id: str
    status: StatusName
    phase: PhaseName
    reused: bool = Field(description="the campaign existed (same key, same spec) when the study was submitted")


class StudyProgress(BaseModel):
    campaigns: int = Field(description="distinct campaigns of the study")
    queued: int
    running: int
    succeeded: int
    failed: int
    cancelled: int
    fraction: float = Field(ge=0.0, le=1.0, description="mean progress of the distinct campaigns, 0..1")


class StudyRead(BaseModel):
    id: str
    name: str
    status: StatusName
    error: str | None = None
    progress: StudyProgress
    spec: dict[str, Any]
    estimate: dict[str, Any] = Field(description="the admitted whole-study estimate (SPEC §13), per distinct campaign and total")
    campaigns: list[StudyCampaignRead]
    files: list[str] = Field(default_factory=list, description="report files, once every campaign succeeded")
    created_at: UtcDatetime
    finished_at: UtcDatetime | None


class StudySummary(BaseModel):
    id: str
    name: str
    status: StatusName
    progress: StudyProgress
    created_at: UtcDatetime


class StudyPage(BaseModel):
    items: list[StudySummary]
    total: int
    limit: int
    offset: int
