"""PostgreSQL: compress the large binary columns with lz4 instead of pglz.

Artifacts, shard results and bundle files are tens of MB per campaign; pglz spends
about 0.8 s per 20 MB on insert, lz4 0.12 s (measured on PostgreSQL 15, the numbers
are in docs/DECISIONS.md). Only values written afterwards are affected. SQLite has no
such setting, and a server without lz4 (before 14, or built without it) keeps pglz.

Revision ID: 0003
Revises: 0002
"""

from alembic import op
import sqlalchemy as sa


revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None

BLOBS = (("artifacts", "data"), ("shards", "result"), ("files", "data"))


def _set_compression(method: str) -> None:
    bind = op.get_bind()
    if bind.dialect.name != "postgresql" or bind.dialect.server_version_info < (14,):
        return
    if method == "lz4" and not bind.execute(sa.text(
            "SELECT count(*) FROM pg_settings WHERE name = 'default_toast_compression' "
            "AND 'lz4' = ANY(enumvals)")).scalar():
        return  # server built without lz4
    for table, column in BLOBS:
        op.execute(f'ALTER TABLE {table} ALTER COLUMN {column} SET COMPRESSION {method}')


def upgrade() -> None:
    _set_compression("lz4")


def downgrade() -> None:
    _set_compression("default")
