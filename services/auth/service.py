"""API keys: issued and revoked from the CLI (``cef-api keys ...``), stored as SHA-256.

A key is ``cef_`` + 32 random bytes (URL-safe base64), so a plain SHA-256 is enough (no
salt or slow hash needed for a high-entropy secret). A request's key is found by the
hash of what it presents: a unique-index lookup, no string comparison of secrets.
"""

from __future__ import annotations

import hashlib
import os
import secrets
from collections.abc import Sequence
from pathlib import Path

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from ..database import utcnow
from .models import ApiKey

PREFIX = "cef_"


def hash_key(secret: str) -> str:
    return hashlib.sha256(secret.encode("utf-8", "surrogatepass")).hexdigest()


def new_secret() -> str:
    return PREFIX + secrets.token_urlsafe(32)


def create(*, db_session: Session, name: str) -> tuple[ApiKey, str]:
    """A new key; the secret is returned once and never stored."""
    secret = new_secret()
    key = ApiKey(name=name, key_hash=hash_key(secret))
    db_session.add(key)
    db_session.flush()
    return key, secret


def list_keys(*, db_session: Session) -> Sequence[ApiKey]:
    return db_session.scalars(select(ApiKey).order_by(ApiKey.id)).all()


def revoke(*, db_session: Session, key_id: int) -> bool:
    result = db_session.execute(
        update(ApiKey).where(ApiKey.id == key_id, ApiKey.revoked_at.is_(None)).values(revoked_at=utcnow())
    )
    return result.rowcount == 1


def any_keys(*, db_session: Session) -> bool:
    """Authentication is on once any key was ever issued (revoking all keys does not open the service)."""
    return bool(db_session.scalar(select(func.count()).select_from(ApiKey)))


def authenticate(*, db_session: Session, secret: str) -> ApiKey | None:
    """The active key with this secret, or None (unknown or revoked)."""
    key = db_session.scalar(select(ApiKey).where(ApiKey.key_hash == hash_key(secret)))
    return key if key is not None and key.revoked_at is None else None


def write_key_file(path: Path, secret: str) -> None:
    """Write ``secret`` to ``path`` readable by the owner only (0600), replacing any old file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(secret + "\n")
    os.replace(tmp, path)


def ensure_local_key(*, db_session: Session, path: Path) -> str:
    """Embedded default, first start: issue a key named ``local`` and write it to ``path``.

    Returns "exists" (the file holds an active key), "created", or "stale" (keys exist
    but the file's key is missing or revoked: nothing is issued, so revoking the local
    key is not undone by a restart)."""
    if path.exists():
        secret = path.read_text().strip()
        if secret and authenticate(db_session=db_session, secret=secret) is not None:
            return "exists"
    if any_keys(db_session=db_session):
        return "stale"
    _, secret = create(db_session=db_session, name="local")
    db_session.commit()
    write_key_file(path, secret)
    return "created"
