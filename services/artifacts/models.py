from __future__ import annotations

from datetime import datetime

from sqlalchemy import BigInteger, LargeBinary, String
from sqlalchemy.orm import Mapped, mapped_column

from ..database import Base, utcnow


class Artifact(Base):
    """An immutable blob (``to_bytes()`` of a cefsim object) named by its content key.

    Equal keys mean equal bytes, so a row is written once and read by any campaign. A blob
    above ``CEF_INLINE_FILE_BYTES`` (an image or motion set at paper scale: up to GBs)
    lives in the file store: ``data`` NULL, ``path`` relative to ``CEF_FILE_DIR``.
    """

    __tablename__ = "artifacts"

    key: Mapped[str] = mapped_column(String(255), primary_key=True)
    kind: Mapped[str] = mapped_column(String(40))
    size: Mapped[int] = mapped_column(BigInteger)
    data: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    path: Mapped[str | None] = mapped_column(String(500), nullable=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
