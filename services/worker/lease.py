"""Leases on the rows a worker runs (SPEC §13): attempts, heartbeats, cancellation.

A step claims its row (a shard, a plan or a report section) before computing and
holds a :class:`Lease` until it writes the result or gives the row back:

- the claim counts an attempt; a row claimed ``CEF_MAX_ATTEMPTS`` times without being
  done (its step raised, or its worker was killed, e.g. for memory) fails its
  campaigns with a message naming the step (:class:`StepFailed`);
- while the lease is held a thread refreshes the row's heartbeat every
  ``CEF_HEARTBEAT_SECONDS``; a row whose heartbeat is fresh is live, so a duplicate
  message (a redelivery, a resume) waits (:class:`StepBusy`) instead of running it a
  second time, and the stall sweeper leaves its campaign alone;
- the same thread watches whether anyone still needs the row; when every campaign
  that waits for it was cancelled or failed, :func:`check_cancelled` (called from the
  simulator's progress callbacks) stops the step at its next boundary (:class:`StepCancelled`).

One task runs at a time per worker process, so the current lease is process state.
"""

from __future__ import annotations

import os
import socket
import threading
from collections.abc import Callable
from datetime import datetime, timedelta, timezone

from sqlalchemy import update

from ..campaigns.models import Shard, ShardStatus
from ..config import get_settings
from ..database import session_scope, utcnow


class StepBusy(Exception):
    """Another live worker holds the row; send the message again later."""

    def __init__(self, shard_id: int, worker: str | None):
        super().__init__(f"row {shard_id} is running on {worker or 'another worker'}")


class StepCancelled(Exception):
    """Nobody waits for the row any more (its campaigns were cancelled or failed)."""


class StepFailed(Exception):
    """A step that must not be tried again; the message is for the campaign's user."""


def worker_id() -> str:
    """``host:pid`` of this process (a pool child, not the parent it was forked from)."""
    return f"{socket.gethostname()}:{os.getpid()}"


def _aware(value: datetime) -> datetime:
    return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value


def heartbeat_fresh(heartbeat_at: datetime | None) -> bool:
    """A heartbeat younger than three periods: its worker is alive."""
    if heartbeat_at is None:
        return False
    return _aware(heartbeat_at) > utcnow() - timedelta(seconds=3 * get_settings().heartbeat_seconds)


def describe(shard: Shard) -> str:
    """The row in words, for users: ``phase 1 shard 3 (motions 96–128)``."""
    names = {"sweep": "motion-set shard", "phase1": "phase 1 shard", "plan": "phase 2 plan",
             "phase2": "phase 2 shard", "report": "report section"}
    what = f"{names.get(shard.kind, shard.kind)} {shard.index}"
    if shard.kind in ("sweep", "phase1", "phase2"):
        what += f" (motions {shard.start}–{shard.stop})"
    if shard.density:
        what += f" of density {shard.density}"
    return what


class Lease:
    """The claim on one row (``shard_id``) or on a campaign-level step (``campaign_id``)
    while its step runs (see the module docstring)."""

    def __init__(self, wanted: Callable[[], bool], *, shard_id: int | None = None, campaign_id: str | None = None):
        self.shard_id, self.campaign_id = shard_id, campaign_id
        self._wanted = wanted
        self._stop = threading.Event()
        self.cancelled = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="cef-heartbeat", daemon=True)

    def _touch(self) -> None:
        from ..campaigns.models import Campaign

        with session_scope() as db_session:
            if self.shard_id is not None:
                db_session.execute(update(Shard).where(
                    Shard.id == self.shard_id, Shard.status == ShardStatus.running.value,
                ).values(heartbeat_at=utcnow()))
            else:  # campaign-level steps: a fresh updated_at keeps stall recovery away
                db_session.execute(update(Campaign).where(Campaign.id == self.campaign_id).values(updated_at=utcnow()))

    def _beat(self) -> None:
        period = get_settings().heartbeat_seconds
        while not self._stop.wait(period):
            try:
                self._touch()
                if not self._wanted():
                    self.cancelled.set()
            except Exception:  # database away: the next beat tries again
                pass

    def start(self) -> "Lease":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)


_current: Lease | None = None


def hold(lease: Lease) -> None:
    global _current
    drop()
    _current = lease.start()


def drop() -> Lease | None:
    """Stop the current lease's heartbeat; returns it (None if none was held)."""
    global _current
    lease, _current = _current, None
    if lease is not None:
        lease.stop()
    return lease


def check_cancelled(*_progress) -> None:
    """Raise :class:`StepCancelled` if the current row is no longer wanted. Has the
    signature of a progress callback, so the simulator calls it between its batches."""
    if _current is not None and _current.cancelled.is_set():
        raise StepCancelled("no active campaign waits for this step any more")


def release(error: str | None, *, counted: bool) -> bool:
    """Give the current claim back after its step raised; False if none was held. A row
    is queued again (so the next claim can take it at once) with the reason; an attempt
    that did not count (a transient outage, a cancellation) is taken back."""
    lease = drop()
    if lease is None:
        return False
    if lease.shard_id is not None:
        values = dict(status=ShardStatus.queued.value, heartbeat_at=None, error=error)
        if not counted:
            values["attempts"] = Shard.attempts - 1
        with session_scope() as db_session:
            db_session.execute(update(Shard).where(
                Shard.id == lease.shard_id, Shard.status == ShardStatus.running.value, Shard.worker == worker_id(),
            ).values(**values))
    return True
