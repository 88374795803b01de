from __future__ import annotations

from datetime import datetime

from sqlalchemy import JSON, BigInteger, ForeignKey, Integer, LargeBinary, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from ..database import Base, utcnow


class UploadedRobot(Base):
    """A robot a key uploaded: the upload's bytes (a URDF or a .zip) and its summary.

    The same content uploaded by two keys is two rows with one ``robot_id`` (ids are
    content hashes); each key sees only its own rows.
    """

    __tablename__ = "robots"
    __table_args__ = (UniqueConstraint("robot_id", "owner_id", name="uq_robots_robot_owner"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    robot_id: Mapped[str] = mapped_column(String(32), index=True)
    owner_id: Mapped[int | None] = mapped_column(ForeignKey("api_keys.id"), nullable=True, index=True)
    filename: Mapped[str] = mapped_column(String(255))
    end_link: Mapped[str | None] = mapped_column(String(255), nullable=True)
    size: Mapped[int] = mapped_column(BigInteger)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    summary: Mapped[dict] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
