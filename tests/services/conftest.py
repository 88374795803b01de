"""Fixtures for the service tests.

Unit tests run the FastAPI app in process with eager Celery on a temporary SQLite
database. Integration tests start real ``cef-api`` and ``cef-worker`` processes on
Redis and a fresh PostgreSQL database, or on the embedded default (SQLite, no Redis).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import secrets
import warnings
from collections.abc import Iterator

import psycopg
import pytest

# Tiny campaign: a few seconds end to end, still several shards per phase.
TINY_SPEC = {
    "robot": "jaco2",
    "accelerator": "A2",
    "motion_set": {"poses": 64, "motions": 96, "grid": 16, "seed": 1},
    "environments": {"densities": ["D1", "D2"], "count": 20, "seed": 2},
    "mode": "cef-aware",
}
SHARD_MOTIONS = "32"  # 96 motions → 3 shards per phase and density

# Ids of the unit tests' keys ("key_id", "other_key_id"), filled by ``unit_env``.
KEYS: dict[str, int] = {}

PG_ADMIN = os.environ.get("CEF_TEST_PG_ADMIN", "postgresql://postgres@127.0.0.1:5432/postgres")
REDIS = os.environ.get("CEF_TEST_REDIS", "redis://127.0.0.1:6379/13")


WATCH_LINE = re.compile(r"^(queued|running|succeeded|failed|cancelled) (\w+)( \d+/\d+)?  \d+%$")


def watch_phases(err: str) -> list[str]:
    """The phase column of ``cef watch``'s one-line-per-phase stderr. ``cef`` runs in the
    test process, whose stderr also takes what other threads print there: under xdist a
    line of one word reached it twice (source not found). Only the watch's lines count;
    the others are reported as a warning, so the suite's summary shows them."""
    lines = [line for line in err.splitlines() if line.strip()]
    foreign = [line for line in lines if not WATCH_LINE.match(line)]
    if foreign:
        warnings.warn(f"stderr beside cef watch's lines: {foreign!r}", stacklevel=2)
    return [WATCH_LINE.match(line).group(2) for line in lines if WATCH_LINE.match(line)]


def assert_over_budget(spec) -> None:
    """Fail at once if the cost model would admit ``spec`` (a dict or a parsed spec) at the
    default budgets: a test that posts it expecting a 422 would otherwise run it eagerly
    inside the POST, for hours."""
    from cefsim.cost import DEFAULT_BUDGETS, admit, estimate
    from cefsim.errors import ParameterError
    from cefsim.spec import parse_spec

    with pytest.raises(ParameterError):
        admit(estimate(parse_spec(spec) if isinstance(spec, dict) else spec), DEFAULT_BUDGETS)


# Loggers ``services.observability.configure_logging`` sets (besides the root).
CONFIGURED_LOGGERS = ("multiprocessing", "uvicorn", "uvicorn.error", "uvicorn.access", "celery", "celery.task", "celery.worker")


def _pytests(handler: logging.Handler) -> bool:
    return type(handler).__module__.startswith("_pytest")


@pytest.fixture(autouse=True)
def restore_logging() -> Iterator[None]:
    """Put the logging configuration back after each test. A test that runs ``cef-api``'s
    or ``cef-worker``'s ``main`` in process installs a root handler on the ``sys.stderr``
    of that moment, a capture stream pytest closes after the test; under xdist a later
    file in the same process then printed '--- Logging error ---' tracebacks into its
    own captured stderr."""
    loggers = [logging.getLogger(name) for name in ("", *CONFIGURED_LOGGERS)]
    saved = [(list(logger.handlers), logger.propagate, logger.level) for logger in loggers]
    capturing = logging._warnings_showwarning is not None  # what captureWarnings(True) sets
    yield
    for logger, (handlers, propagate, level) in zip(loggers, saved):
        # pytest's own capture handlers are per test phase: keep the current ones
        logger.handlers[:] = [h for h in handlers if not _pytests(h)] + [h for h in logger.handlers if _pytests(h)]
        logger.propagate, logger.level = propagate, level
    logging.captureWarnings(capturing)


@pytest.fixture(scope="session")
def unit_env(tmp_path_factory) -> Iterator[dict]:
    """Settings for in-process tests: a temporary data dir, eager Celery."""
    data = tmp_path_factory.mktemp("cef-unit")
    mp = pytest.MonkeyPatch()
    for name in ("CEF_DATABASE_URL", "CEF_BROKER_URL"):
        mp.delenv(name, raising=False)
    mp.setenv("CEF_DATA_DIR", str(data))
    mp.setenv("CEF_SHARD_MOTIONS", SHARD_MOTIONS)
    # The unit key submits from every test file of a process (the fuzz run alone makes
    # dozens a minute); the rate limit has its own test (test_tenancy.py).
    mp.setenv("CEF_MAX_SUBMISSIONS_PER_MINUTE", "0")
    from services.config import get_settings

    get_settings.cache_clear()
    from services import migrate
    from services.worker import tasks  # registers the tasks so apply_async runs them eagerly
    from services.worker.app import celery_app

    migrate.upgrade()
    from services.auth import service as keys
    from services.database import session_scope

    with session_scope() as db_session:
        key, secret = keys.create(db_session=db_session, name="unit")
        other, other_secret = keys.create(db_session=db_session, name="other")
    KEYS.update(key_id=key.id, other_key_id=other.id)
    celery_app.conf.task_always_eager = True
    yield {"data_dir": data, "tasks": tasks, "key": secret, "key_id": key.id,
           "other_key": other_secret, "other_key_id": other.id}
    celery_app.conf.task_always_eager = False
    mp.undo()
    get_settings.cache_clear()


@pytest.fixture(scope="session")
def client(unit_env):
    from fastapi.testclient import TestClient

    from services.api.main import app

    with TestClient(app, raise_server_exceptions=False,
                    headers={"Authorization": f"Bearer {unit_env['key']}"}) as test_client:
        yield test_client


@pytest.fixture(scope="session")
def finished(client) -> dict:
    """One tiny campaign run to completion (eagerly, inside the POST)."""
    response = client.post("/v1/campaigns", json=TINY_SPEC)
    assert response.status_code == 202, response.text
    status = client.get(response.headers["Location"]).json()
    assert status["status"] == "succeeded", status
    return status


@pytest.fixture(scope="session")
def in_process_bundle() -> dict[str, bytes]:
    """The SPEC §11 bundle of TINY_SPEC computed in process, the reference for the service."""
    from cefsim.campaign import bundle_files
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    report, results = run_campaign(parse_spec(TINY_SPEC))
    return bundle_files(results, report)


@pytest.fixture(scope="session")
def in_process_report(in_process_bundle) -> bytes:
    """report.json of TINY_SPEC computed in process."""
    return in_process_bundle["report.json"]


@contextlib.contextmanager
def fresh_database(prefix: str = "cef_test") -> Iterator[str]:
    """A new PostgreSQL database (SQLAlchemy URL), dropped afterwards."""
    name = f"{prefix}_{secrets.token_hex(4)}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    url = PG_ADMIN.rsplit("/", 1)[0].replace("postgresql://", "postgresql+psycopg://", 1) + f"/{name}"
    try:
        yield url
    finally:
        from services.database import engine_for

        engine_for(url).dispose()
        with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    """A fresh PostgreSQL database for this test session, dropped afterwards."""
    with fresh_database() as url:
        yield url


@pytest.fixture(scope="module")
def own_pg_url() -> Iterator[str]:
    """A fresh PostgreSQL database of the module's own: for tests that count every row of
    a table, or that create keys (a deployment with keys refuses keyless clients)."""
    with fresh_database("cef_test_own") as url:
        yield url


@pytest.fixture
def queue_name() -> str:
    """A queue of our own on the shared Redis, so nothing else consumes our messages."""
    return f"cef-test-{secrets.token_hex(4)}"
