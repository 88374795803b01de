from __future__ import annotations

from datetime import datetime

from sqlalchemy import BigInteger, LargeBinary, String
from sqlalchemy.orm import Mapped, mapped_column

from ..database import Base, utcnow


class Artifact(Base):
    """An immutable blob (``to_bytes()`` of a cefsim object) named by its content key.

    Equal keys mean equal bytes, so a row is written once and read by any campaign.
    """

    __tablename__ = "artifacts"

    key: Mapped[str] = mapped_column(String(255), primary_key=True)
    kind: Mapped[str] = mapped_column(String(40))
    size: Mapped[int] = mapped_column(BigInteger)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
