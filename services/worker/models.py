"""The executor's own bookkeeping: attempts of every step message (lease.attempt)."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from ..database import Base, utcnow


class StepAttempt(Base):
    """One step message ``(kind, ident)`` being tried: the failed attempts since it last
    succeeded (raised, or its process was killed by a signal or the kernel, or ran past its
    time limit), the delivery in flight (``worker`` host:pid, ``started_at``) and why the
    last attempt failed. Deleted when the step succeeds."""

    __tablename__ = "step_attempts"
    __table_args__ = (UniqueConstraint("kind", "ident", name="uq_step_attempts_kind_ident"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    kind: Mapped[str] = mapped_column(String(32))
    ident: Mapped[str] = mapped_column(String(64))
    failures: Mapped[int] = mapped_column(Integer, default=0)
    worker: Mapped[str | None] = mapped_column(String(200))
    started_at: Mapped[datetime | None]
    error: Mapped[str | None] = mapped_column(Text)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)
