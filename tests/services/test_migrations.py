"""Alembic migrations: empty database → head → base, on SQLite and PostgreSQL, and the
ORM models match what the migrations create."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from services import migrate
from services.models import Base

TABLES = {"api_keys", "artifacts", "campaigns", "files", "shards"}


def _roundtrip(url: str) -> None:
    migrate.upgrade(url)
    engine = create_engine(url)
    try:
        assert TABLES <= set(inspect(engine).get_table_names())
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == [], f"models and migrations differ: {diff}"
        columns = {c["name"]: c for c in inspect(engine).get_columns("campaigns")}
        assert columns["owner_id"]["nullable"]
        migrate.downgrade(url)
        assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    finally:
        engine.dispose()


def test_sqlite_upgrade_and_downgrade(tmp_path):
    _roundtrip(f"sqlite:///{tmp_path / 'm.sqlite'}")


@pytest.mark.integration
def test_postgresql_upgrade_and_downgrade(pg_url):
    _roundtrip(pg_url)
