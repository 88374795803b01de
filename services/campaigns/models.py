from __future__ import annotations

import enum
from datetime import datetime
from typing import Any

from sqlalchemy import JSON, BigInteger, ForeignKey, Integer, LargeBinary, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from ..database import Base, utcnow


class Status(str, enum.Enum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


ACTIVE = (Status.queued.value, Status.running.value)


class Phase(str, enum.Enum):
    """Where a campaign is; only forward moves, each by one conditional UPDATE."""

    queued = "queued"
    prepare = "prepare"  # motion set and image
    phase1 = "phase1"  # CEF of every bit (maybe reused from an earlier campaign)
    phase2 = "phase2"  # SDC-C counts per density
    report = "report"  # report.json and the bundle
    done = "done"


class ShardStatus(str, enum.Enum):
    queued = "queued"
    running = "running"
    done = "done"
    failed = "failed"


class Campaign(Base):
    __tablename__ = "campaigns"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    owner_id: Mapped[int | None] = mapped_column(ForeignKey("api_keys.id"), index=True)
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    spec_digest: Mapped[str] = mapped_column(String(64), index=True)
    status: Mapped[str] = mapped_column(String(16), default=Status.queued.value, index=True)
    phase: Mapped[str] = mapped_column(String(16), default=Phase.queued.value)
    error: Mapped[str | None] = mapped_column(Text)
    motion_set_key: Mapped[str | None] = mapped_column(String(255))
    # Content key of the Phase 1 result this campaign uses (shared across campaigns).
    phase1_key: Mapped[str | None] = mapped_column(String(255), index=True)
    phase1_reused: Mapped[bool] = mapped_column(default=False)
    # SHA-256 over the bundle files' SHA-256s (``service.results_checksum``), once succeeded.
    checksum: Mapped[str | None] = mapped_column(String(64))
    # Starts of the current phase's campaign-level step (prepare, report); reset when
    # the phase moves on. CEF_MAX_ATTEMPTS of them fail the campaign.
    attempts: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    created_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]


class Shard(Base):
    """One unit of campaign work, by ``kind``: a motion range of Phase 1 (scope
    ``phase1/<phase1 key>``) or of one density's Phase 2 (``phase2/<campaign>/<density>``),
    with the part's ``to_bytes()`` as ``result`` (or in the file store, ``result_path``;
    read it with ``files.shard_result``); or one density's Phase 2 plan
    (``plan/<campaign>``, no result) or report section (``report/<campaign>``, its JSON
    section and SVG figure as ``result``), indexed by the density's position."""

    __tablename__ = "shards"
    __table_args__ = (UniqueConstraint("scope", "index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    scope: Mapped[str] = mapped_column(String(320))
    index: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(8))
    # The campaign that created the shard (for Phase 1, later campaigns share it).
    campaign_id: Mapped[str] = mapped_column(ForeignKey("campaigns.id", ondelete="CASCADE"), index=True)
    density: Mapped[str | None] = mapped_column(String(32))
    start: Mapped[int] = mapped_column(Integer)
    stop: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(8), default=ShardStatus.queued.value)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    result: Mapped[bytes | None] = mapped_column(LargeBinary)
    # A result above CEF_INLINE_FILE_BYTES (a paper-scale Phase-1 part: ~140 MB) lives in
    # the file store at ``result_path`` (``result`` NULL), ``result_size`` bytes long.
    result_path: Mapped[str | None] = mapped_column(String(500))
    result_size: Mapped[int | None] = mapped_column(BigInteger)
    # Refreshed every CEF_HEARTBEAT_SECONDS while a worker runs the row: a fresh one
    # means the row is live (not redone by a duplicate message nor by stall recovery).
    heartbeat_at: Mapped[datetime | None]
    worker: Mapped[str | None] = mapped_column(String(200))  # host:pid of the last claim
    error: Mapped[str | None] = mapped_column(Text)  # why the last attempt failed
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)


class CampaignFile(Base):
    """A SPEC §11 bundle file of a finished campaign."""

    __tablename__ = "files"

    campaign_id: Mapped[str] = mapped_column(ForeignKey("campaigns.id", ondelete="CASCADE"), primary_key=True)
    name: Mapped[str] = mapped_column(String(200), primary_key=True)
    media_type: Mapped[str] = mapped_column(String(100))
    size: Mapped[int] = mapped_column(BigInteger)
    # Small files in the row; large ones (the bits export: GBs at paper scale) in the
    # file store, at ``path`` under Settings.files_root (services/campaigns/files.py).
    data: Mapped[bytes | None] = mapped_column(LargeBinary)
    path: Mapped[str | None] = mapped_column(String(500))
