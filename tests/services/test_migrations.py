"""Alembic migrations: empty database → head → base, on SQLite and PostgreSQL, and the
ORM models match what the migrations create."""

from __future__ import annotations

import contextlib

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


def _insert_campaign(conn, campaign_id: str = "c1") -> None:
    """A finished campaign row with the columns every revision has."""
    from sqlalchemy import text

    conn.execute(text(
        "INSERT INTO campaigns (id, spec, spec_digest, status, phase, phase1_reused, created_at, updated_at) "
        "VALUES (:c, '{}', 'd', 'succeeded', 'done', 0, '2026-01-01', '2026-01-01')"), {"c": campaign_id})


@contextlib.contextmanager
def _at_head(tmp_path, name: str):
    """``(url, engine)`` of a SQLite database upgraded to head."""
    url = f"sqlite:///{tmp_path / name}"
    migrate.upgrade(url)
    engine = create_engine(url)
    try:
        yield url, engine
    finally:
        engine.dispose()


def test_sqlite_upgrade_and_downgrade(tmp_path):
    _roundtrip(f"sqlite:///{tmp_path / 'm.sqlite'}")


@pytest.mark.integration
def test_postgresql_upgrade_and_downgrade():
    from .conftest import fresh_database

    with fresh_database("cef_test_migrate") as url:  # no other test's rows
        _roundtrip(url)


def test_downgrade_below_the_file_store_refuses_while_files_live_there(tmp_path):
    """A bundle file in the file store (files.data NULL) would be lost below 0008: the
    downgrade stops, naming it, and leaves the schema as it was."""
    from sqlalchemy import text

    with _at_head(tmp_path, "m3.sqlite") as (url, engine):
        with engine.begin() as conn:
            _insert_campaign(conn)
            conn.execute(text("INSERT INTO files (campaign_id, name, media_type, size, path) "
                              "VALUES ('c1', 'bits-A2.parquet', 'application/octet-stream', 3, 'c1/bits-A2.parquet')"))
        with pytest.raises(RuntimeError, match="1 bundle file.*c1/bits-A2.parquet"):
            migrate.downgrade(url, "0007_studies")
        with engine.connect() as conn:
            assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == "0008_file_store"
            assert conn.execute(text("SELECT path FROM files")).scalar() == "c1/bits-A2.parquet"


def test_downgrade_below_the_shard_file_store_refuses_while_results_live_there(tmp_path):
    """A shard result in the file store (shards.result NULL, result_path set) would be lost
    below 0009: the downgrade stops, naming the row, and leaves the schema as it was."""
    from sqlalchemy import text

    with _at_head(tmp_path, "m4.sqlite") as (url, engine):
        with engine.begin() as conn:
            _insert_campaign(conn)
            conn.execute(text(
                "INSERT INTO shards (scope, \"index\", kind, campaign_id, start, stop, status, attempts, result_path, "
                "result_size, updated_at) VALUES ('phase1/k', 3, 'phase1', 'c1', 0, 9, 'done', 1, 'shards/7.bin', 5, "
                "'2026-01-01')"))
        with pytest.raises(RuntimeError, match=r"1 shard result.*c1 phase1/k#3"):
            migrate.downgrade(url, "0008_file_store")
        with engine.connect() as conn:
            assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == "0009_shard_file_store"
            assert conn.execute(text("SELECT result_path FROM shards")).scalar() == "shards/7.bin"


def _compression(engine) -> dict[str, str]:
    from sqlalchemy import text

    with engine.connect() as conn:
        return dict(conn.execute(text(
            "SELECT attrelid::regclass::text || '.' || attname, attcompression FROM pg_attribute "
            "WHERE attrelid::regclass::text IN ('artifacts', 'shards', 'files') AND atttypid = 'bytea'::regtype")).all())


@pytest.mark.integration
def test_0003_postgresql_blobs_compress_with_lz4(tmp_path):
    """Head stores large binaries lz4-compressed (pglz is 7x slower on insert); 0002 is the default."""
    import secrets

    import psycopg

    name = f"cef_mig_{secrets.token_hex(4)}"
    admin = "postgresql://postgres@127.0.0.1:5432/postgres"
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    url = f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    engine = create_engine(url)
    try:
        migrate.upgrade(url)
        assert _compression(engine) == {"artifacts.data": "l", "shards.result": "l", "files.data": "l"}
        migrate.downgrade(url, "0002")
        assert set(_compression(engine).values()) == {""}
    finally:
        engine.dispose()
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def test_0002_keeps_rows_across_upgrade_and_downgrade(tmp_path):
    """0001 → head adds campaigns.checksum (null for old rows) without losing data; back
    to 0001 drops it (SQLite batch mode: the table is copied)."""
    from sqlalchemy import text

    url = f"sqlite:///{tmp_path / 'm2.sqlite'}"
    migrate.upgrade(url, "0001")
    engine = create_engine(url)
    try:
        with engine.begin() as conn:
            _insert_campaign(conn)
        migrate.upgrade(url)
        with engine.connect() as conn:
            assert conn.execute(text("SELECT id, checksum FROM campaigns")).all() == [("c1", None)]
        migrate.downgrade(url, "0001")
        assert "checksum" not in {c["name"] for c in inspect(engine).get_columns("campaigns")}
        with engine.connect() as conn:
            assert conn.execute(text("SELECT id FROM campaigns")).all() == [("c1",)]
    finally:
        engine.dispose()
