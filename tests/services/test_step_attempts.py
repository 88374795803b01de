"""Every step counts its attempts, ``start`` included (issue 29, row 4), on real processes:
cef-api and one cef-worker on the embedded SQLite database and broker. A pool process
killed by a signal mid-step (as a parser crashing on a hostile mesh would: SIGSEGV)
counts as an attempt; after CEF_MAX_ATTEMPTS the campaign fails with a message naming
the step and the signal, and the same worker then runs the next campaign."""

from __future__ import annotations

import copy
import os
import signal
import time

import pytest
from sqlalchemy import create_engine, text

from .conftest import SHARD_MOTIONS, TINY_SPEC

pytestmark = pytest.mark.integration


def _in_flight(engine, kind: str, ident: str) -> tuple[int, str | None]:
    with engine.connect() as conn:
        row = conn.execute(text("SELECT failures, worker FROM step_attempts WHERE kind = :k AND ident = :i"),
                           {"k": kind, "i": ident}).first()
    return (0, None) if row is None else (int(row[0]), row[1])


def _wait(what, timeout: float = 120.0, every: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = what()
        if value:
            return value
        time.sleep(every)
    raise TimeoutError("condition not met")


def test_start_killed_by_sigsegv_fails_after_max_attempts_and_the_worker_goes_on(tmp_path):
    from services.client import CefClient
    from services.launcher import LocalService

    data = tmp_path / "data"
    env = {"CEF_DATA_DIR": str(data), "CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_MAX_ATTEMPTS": "2",
           "CEF_STEP_DELAY": "0.6", "CEF_HEARTBEAT_SECONDS": "0.5"}
    spec = copy.deepcopy(TINY_SPEC)
    spec["environments"]["densities"] = ["D1"]
    spec["motion_set"]["seed"] = 2901
    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service, \
            CefClient(service.url, data_dir=data) as client:
        engine = create_engine(f"sqlite:///{data / 'cef.sqlite'}")
        campaign_id = client.submit(spec)["id"]
        for attempt in (0, 1):
            # The start step is in flight (its attempt counted, its pool process named) ...
            _, worker = _wait(lambda: (lambda f, w: (f, w) if f == attempt and w else None)(
                *_in_flight(engine, "start", campaign_id)))
            pid = int(worker.rsplit(":", 1)[1])
            assert pid != service.workers[0].pid  # the pool process, not the worker's parent
            os.kill(pid, signal.SIGSEGV)  # ... and dies as a crashing parser would
            _wait(lambda: _in_flight(engine, "start", campaign_id)[0] == attempt + 1)
        status = client.wait(campaign_id, timeout=120)
        assert status["status"] == "failed", status
        error = status["error"]
        assert "step start" in error and "failed 2 times" in error and "SIGSEGV" in error, error
        # The worker lives on and takes the next campaign.
        assert service.workers[0].poll() is None
        other = copy.deepcopy(spec)
        other["motion_set"]["seed"] = 2902
        second = client.wait(client.submit(other)["id"], timeout=600)
        assert second["status"] == "succeeded", second
        assert _in_flight(engine, "start", second["id"]) == (0, None)  # success forgets the attempts
        engine.dispose()


def test_attempts_in_process(unit_env):
    """lease.attempt: a raised step counts, a refusal does not, success forgets; a step at
    CEF_MAX_ATTEMPTS is refused naming the step; a failed shared row asked for again by a
    new campaign starts with fresh attempts."""
    from sqlalchemy import select

    from cefsim.errors import ParameterError
    from cefsim.spec import parse_spec
    from services.campaigns import service as campaigns
    from services.campaigns.models import Shard
    from services.config import get_settings
    from services.database import session_scope
    from services.worker import lease, pipeline
    from services.worker.models import StepAttempt

    def failures(kind, ident):
        with session_scope() as db_session:
            row = db_session.scalar(select(StepAttempt).where(StepAttempt.kind == kind, StepAttempt.ident == ident))
            return None if row is None else row.failures

    for _ in range(get_settings().max_attempts - 1):
        with pytest.raises(RuntimeError), lease.attempt("start", "c-x", "prepare"):
            raise RuntimeError("boom")
    with pytest.raises(ParameterError), lease.attempt("start", "c-x", "prepare"):
        raise ParameterError("robot", "refused")  # not a failed attempt
    assert failures("start", "c-x") == get_settings().max_attempts - 1
    with lease.attempt("start", "c-x", "prepare"):
        pass
    assert failures("start", "c-x") is None  # success forgets
    for _ in range(get_settings().max_attempts):
        with pytest.raises(RuntimeError), lease.attempt("plan", "c-y", "phase 2 planning"):
            raise RuntimeError("boom")
    with pytest.raises(lease.StepFailed, match=r"step plan \(phase 2 planning\) failed 3 times.*RuntimeError: boom"):
        with lease.attempt("plan", "c-y", "phase 2 planning"):
            pass
    # A failed shared row, asked for again: fresh attempts for its step too.
    with session_scope() as db_session:
        campaign = campaigns.create(db_session=db_session, spec=parse_spec(copy.deepcopy(TINY_SPEC)))
        shard = Shard(scope="phase1/k-test", index=0, kind="phase1", campaign_id=campaign.id, start=0, stop=8,
                      status="failed", attempts=3)
        db_session.add(shard)
        db_session.flush()
        shard_id = str(shard.id)
        db_session.add(StepAttempt(kind="phase1_shard", ident=shard_id, failures=3))
    pipeline._retry_failed("phase1/k-test")
    assert failures("phase1_shard", shard_id) is None


def test_every_step_has_a_time_limit(unit_env, monkeypatch):
    """CEF_STEP_TIME_LIMIT is the executor's: a step past it raises StepTimeLimit, a
    counted attempt whose message names the step and the limit."""
    from sqlalchemy import select

    from services.config import get_settings
    from services.database import session_scope
    from services.worker import lease
    from services.worker.models import StepAttempt
    from services.worker.tasks import user_message

    monkeypatch.setattr(get_settings(), "step_time_limit", 0.3)
    t = time.monotonic()
    with pytest.raises(lease.StepTimeLimit) as stopped, lease.attempt("start", "c-slow", "prepare"):
        time.sleep(5)
    assert time.monotonic() - t < 2
    assert user_message(stopped.value) == "prepare ran longer than its time limit of 0.3 s (CEF_STEP_TIME_LIMIT)"
    with session_scope() as db_session:
        row = db_session.scalar(select(StepAttempt).where(StepAttempt.kind == "start", StepAttempt.ident == "c-slow"))
        assert row.failures == 1 and "StepTimeLimit" in row.error
