"""Poison steps and live steps, on real processes (PostgreSQL, a Redis of our own):

- a Phase 1 shard whose pool process is killed every time it runs (as the kernel's OOM
  killer would) fails its campaign after ``CEF_MAX_ATTEMPTS`` with a message naming the
  step, and the next campaign still runs;
- a step that runs longer than the stall period is not run again by stall recovery
  while its heartbeat is fresh (every row once, ``attempts == 1``).
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from services.client import CefClient
from services.launcher import LocalService

from .test_faults import Db, env_for, redis, spec_for  # noqa: F401  (redis is a fixture)

pytestmark = pytest.mark.integration


def _running_row(db: Db, campaign_id: str, kind: str) -> tuple[int, int, str] | None:
    """(id, attempts, worker) of a running row of ``kind`` of the campaign, if any."""
    from sqlalchemy import text

    with db.engine.connect() as conn:
        return conn.execute(text(
            "SELECT s.id, s.attempts, s.worker FROM shards s JOIN campaigns c ON c.id = :c "
            "WHERE s.kind = :k AND s.status = 'running' AND (s.campaign_id = c.id OR s.scope = 'phase1/' || c.phase1_key) "
            "ORDER BY s.id LIMIT 1"), {"c": campaign_id, "k": kind}).first()


def _row(db: Db, row_id: int) -> tuple[str, int, str]:
    from sqlalchemy import text

    with db.engine.connect() as conn:
        return tuple(conn.execute(text("SELECT status, attempts, worker FROM shards WHERE id = :i"), {"i": row_id}).one())


def test_step_killed_max_attempts_times_fails_its_campaign(pg_url, redis, tmp_path):  # noqa: F811
    spec = spec_for(41)
    db = Db(pg_url)
    env = env_for(pg_url, redis.url, tmp_path, CEF_MAX_ATTEMPTS="2", CEF_HEARTBEAT_SECONDS="0.3", CEF_SHARD_DELAY="1.0",
                  CEF_SHARD_MOTIONS="32")
    with LocalService(env, log_dir=tmp_path / "logs") as service, CefClient(service.url) as client:
        campaign_id = client.submit(spec)["id"]
        db.wait_for(lambda: _running_row(db, campaign_id, "phase1") is not None)
        row_id = _running_row(db, campaign_id, "phase1")[0]
        for attempt in (1, 2):
            db.wait_for(lambda: _row(db, row_id)[:2] == ("running", attempt))
            pid = int(_row(db, row_id)[2].rsplit(":", 1)[1])
            assert pid != service.workers[0].pid  # the pool process, not the worker's parent
            os.kill(pid, signal.SIGKILL)  # as the OOM killer would
        status = client.wait(campaign_id, timeout=120)
        assert status["status"] == "failed", status
        assert "phase 1 shard" in status["error"] and "failed 2 times" in status["error"], status["error"]
        assert _row(db, row_id)[:2] == ("failed", 2)  # never a third run
        # The worker is still there, and the next campaign runs.
        assert service.workers[0].poll() is None
        second = client.submit(spec_for(42, margin="absolute"))["id"]  # one Phase 2 round
        assert client.wait(second, timeout=180)["status"] == "succeeded"


def test_live_step_is_not_run_twice_by_stall_recovery(pg_url, redis, tmp_path):  # noqa: F811
    """Each shard runs 1.5 s against a stall period of 1 s: without heartbeats the stall
    sweeper would resume the campaign mid-shard and run rows again."""
    spec = spec_for(43)
    db = Db(pg_url)
    env = env_for(pg_url, redis.url, tmp_path, CEF_SHARD_DELAY="1.5", CEF_STALL_SECONDS="1",
                  CEF_SWEEP_INTERVAL="0.5", CEF_HEARTBEAT_SECONDS="0.2", CEF_SHARD_MOTIONS="32")
    with LocalService(env, log_dir=tmp_path / "logs") as service, CefClient(service.url) as client:
        campaign_id = client.submit(spec)["id"]
        status = client.wait(campaign_id, timeout=180)
        assert status["status"] == "succeeded", status
    for kind in ("phase1", "phase2", "report"):
        attempts = [a for *_, a in db.shards(campaign_id, kind)]
        assert attempts and all(a == 1 for a in attempts), (kind, attempts)
