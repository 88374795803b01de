from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Boolean, ForeignKey, Integer, LargeBinary, String
from sqlalchemy.orm import Mapped, mapped_column

from ..database import Base, utcnow


class Study(Base):
    """A submitted study. Its campaigns are ordinary campaign rows (linked by
    :class:`StudyCampaign`); its status is derived from theirs except ``cancelled``.
    The report files are built once every campaign succeeded, on first request, and
    kept here."""

    __tablename__ = "studies"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    owner_id: Mapped[int | None] = mapped_column(ForeignKey("api_keys.id"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    spec_digest: Mapped[str] = mapped_column(String(64), index=True)
    n_campaigns: Mapped[int] = mapped_column(Integer)
    cancelled: Mapped[bool] = mapped_column(Boolean, default=False)
    # The admitted whole-study estimate (SPEC §13), as returned at submission.
    estimate: Mapped[dict[str, Any]] = mapped_column(JSON)
    report_json: Mapped[bytes | None] = mapped_column(LargeBinary)
    report_html: Mapped[bytes | None] = mapped_column(LargeBinary)
    table_csv: Mapped[bytes | None] = mapped_column(LargeBinary)
    created_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    finished_at: Mapped[datetime | None]


class StudyCampaign(Base):
    """Point ``position`` of a study's product: its axis values and the campaign that
    computes it (shared by content: several points, studies or direct submissions may
    name the same campaign)."""

    __tablename__ = "study_campaigns"

    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), primary_key=True)
    position: Mapped[int] = mapped_column(Integer, primary_key=True)
    campaign_id: Mapped[str] = mapped_column(ForeignKey("campaigns.id", ondelete="CASCADE"), index=True)
    axis_values: Mapped[dict[str, Any]] = mapped_column(JSON)
    # The campaign existed (finished or active) when the study was submitted.
    reused: Mapped[bool] = mapped_column(Boolean, default=False)
