"""``alembic upgrade head`` from code, safe when the API and several workers start at once."""

from __future__ import annotations

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import text

from .config import get_settings
from .database import engine_for

# Source checkouts and the Docker image (WORKDIR holds the repo) both have these files
# next to the package directory.
ROOT = Path(__file__).resolve().parent.parent
_MIGRATE_LOCK_ID = 0x0CEF_0001  # PostgreSQL advisory lock key


def alembic_config(url: str) -> Config:
    ini = ROOT / "alembic.ini"
    if not ini.exists():
        ini = Path.cwd() / "alembic.ini"
    cfg = Config(str(ini))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


@contextmanager
def _exclusive(url: str, connection):
    """Serialize concurrent upgrades: an advisory lock on PostgreSQL, a file lock on SQLite."""
    if connection.dialect.name == "postgresql":
        connection.execute(text("SELECT pg_advisory_lock(:k)"), {"k": _MIGRATE_LOCK_ID})
        connection.commit()
        try:
            yield
        finally:
            connection.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": _MIGRATE_LOCK_ID})
            connection.commit()
    elif connection.dialect.name == "sqlite" and connection.engine.url.database not in (None, "", ":memory:"):
        lock_path = f"{connection.engine.url.database}.migrate-lock"
        with os.fdopen(os.open(lock_path, os.O_WRONLY | os.O_CREAT, 0o600), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            yield
    else:
        yield


def _migrate(step, url: str | None, revision: str) -> None:
    """Run an Alembic ``step`` (upgrade or downgrade) to ``revision`` under the migration lock."""
    url = url or get_settings().database_url
    cfg = alembic_config(url)
    with engine_for(url).connect() as connection, _exclusive(url, connection):
        cfg.attributes["connection"] = connection
        step(cfg, revision)
        connection.commit()


def upgrade(url: str | None = None, revision: str = "head") -> None:
    _migrate(command.upgrade, url, revision)


def downgrade(url: str | None = None, revision: str = "base") -> None:
    _migrate(command.downgrade, url, revision)


def issue_first_key(path: Path, name: str = "admin") -> bool:
    """When no API key was ever issued, issue one named ``name`` into ``path`` (mode 0600)
    and return True; otherwise leave everything as it is and return False. The one-shot
    ``cef-api migrate --first-key PATH`` of docker-compose.yml, so a networked API never
    starts open."""
    from .auth import service as keys
    from .database import session_scope

    with session_scope() as db_session:
        if keys.any_keys(db_session=db_session):
            return False
        _, secret = keys.create(db_session=db_session, name=name)
        keys.write_key_file(path, secret)  # before the commit: a key nobody can read is never stored
    return True
