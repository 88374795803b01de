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
