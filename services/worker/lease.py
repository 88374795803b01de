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

import logging
import os
import re
import signal
import socket
import threading
from collections.abc import Callable
from datetime import datetime, timedelta, timezone

from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.exc import OperationalError as DatabaseError

from cefsim.errors import CefsimError

from ..campaigns.models import Campaign, Shard, ShardStatus
from ..config import get_settings
from ..database import session_scope, utcnow
from .models import StepAttempt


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


# --- attempts of every step message (the executor's, so no step runs without them) ---

class StepTimeLimit(Exception):
    """The step ran past ``CEF_STEP_TIME_LIMIT`` (raised in it by the executor's timer)."""


def _transient() -> tuple[type[BaseException], ...]:
    return DatabaseError, BrokerError


def _not_counted() -> tuple[type[BaseException], ...]:
    """Outcomes that are not a failed attempt: a live duplicate elsewhere, a cancellation,
    a brief outage; and refusals (the campaign fails at once, nothing to try again)."""
    return (StepBusy, StepCancelled, StepFailed, CefsimError, *_transient())


def _pid_gone(worker: str) -> bool:
    """Whether ``host:pid`` names a process of this host that no longer exists."""
    host, _, pid = worker.rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def _lost(row) -> bool:
    """A delivery in flight whose process is gone: dead on this host, or older than the
    hard time limit (any host: it cannot still be running)."""
    if row.worker is None or row.worker == worker_id():
        return False
    if _pid_gone(row.worker):
        return True
    hard = get_settings().step_time_limit + 120
    return row.started_at is not None and _aware(row.started_at) < utcnow() - timedelta(seconds=hard)


def _short(exc: BaseException) -> str:
    text = str(exc).splitlines()[0][:200] if str(exc) else ""
    return f"{type(exc).__name__}{': ' + text if text else ''}"


def _begin(kind: str, ident: str, what: str) -> None:
    limit = get_settings().max_attempts
    for _ in range(2):  # a concurrent first delivery may insert the row between our select and insert
        try:
            with session_scope() as db_session:
                row = db_session.scalars(select(StepAttempt).where(
                    StepAttempt.kind == kind, StepAttempt.ident == ident).with_for_update()).one_or_none()
                if row is None:
                    row = StepAttempt(kind=kind, ident=ident, failures=0)
                    db_session.add(row)
                    db_session.flush()
                if _lost(row):  # its process died and nobody recorded how: an attempt that counts
                    row.failures += 1
                    row.error = _lost_text(row.worker)
                    row.worker = None
                failures, error = row.failures, row.error
                if failures < limit:
                    row.worker, row.started_at = worker_id(), utcnow()
            break
        except IntegrityError:
            continue
    else:
        failures, error = 0, None
    if failures >= limit:
        raise StepFailed(f"step {kind} ({what}) failed {failures} times (CEF_MAX_ATTEMPTS); last attempt: "
                         f"{error or 'its worker was killed'}")


def _end(kind: str, ident: str, error: str | None, *, counted: bool, success: bool) -> None:
    try:
        with session_scope() as db_session:
            where = (StepAttempt.kind == kind, StepAttempt.ident == ident)
            if success:
                db_session.execute(delete(StepAttempt).where(*where))
                return
            values: dict = {"worker": None}
            if counted:
                values.update(failures=StepAttempt.failures + 1, error=error)
            db_session.execute(update(StepAttempt).where(*where, StepAttempt.worker == worker_id()).values(**values))
    except Exception:  # the database is away: the original outcome matters more
        pass


def record_lost(pid: int, reason: str) -> int:
    """Called in the worker's main process when pool process ``pid`` died mid-step (a
    signal, the kernel's OOM killer, the hard time limit): count the attempt it was
    running, with the reason (``Worker exited prematurely: signal 11 (SIGSEGV)``).
    Returns the rows updated."""
    match = re.search(r"signal (\d+) \((\w+)\)", reason)
    if match:
        why = f"its worker process was killed by signal {match.group(1)} ({match.group(2)})"
    elif "exitcode" in reason:
        why = f"its worker process exited ({reason.split(':', 1)[-1].strip().rstrip('.')})"
    else:
        why = reason
    worker = f"{socket.gethostname()}:{pid}"
    try:
        with session_scope() as db_session:
            counted = db_session.execute(update(StepAttempt).where(StepAttempt.worker == worker).values(
                failures=StepAttempt.failures + 1, error=why, worker=None)).rowcount
            # A delivery that started since found the process gone and counted it already:
            # name the reason there.
            named = db_session.execute(update(StepAttempt).where(StepAttempt.error == _lost_text(worker)).values(
                error=why)).rowcount
        return counted + named
    except Exception as exc:
        logging.getLogger(__name__).warning("could not record the lost step of %s: %s", worker, _short(exc))
        return 0


def _lost_text(worker: str) -> str:
    return f"its worker process ({worker}) was lost: killed, e.g. by the kernel"


class _Timer:
    """``CEF_STEP_TIME_LIMIT`` as SIGALRM in the step's (main) thread, raising
    :class:`StepTimeLimit` when the step next runs Python; armed only when no outer
    step's timer runs (eager, nested steps keep the outermost)."""

    def __init__(self, seconds: float, what: str):
        self.armed = False
        if threading.current_thread() is not threading.main_thread() or signal.getitimer(signal.ITIMER_REAL)[0] > 0:
            return

        def expired(_signum, _frame):
            raise StepTimeLimit(f"{what} ran longer than its time limit of {seconds:g} s (CEF_STEP_TIME_LIMIT)")

        self._previous = signal.signal(signal.SIGALRM, expired)
        signal.setitimer(signal.ITIMER_REAL, seconds)
        self.armed = True

    def disarm(self) -> None:
        if self.armed:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self._previous)
            self.armed = False


class attempt:
    """``with attempt(kind, ident, what):`` around one step message (``pipeline.run``):
    refuses with :class:`StepFailed` a step that failed ``CEF_MAX_ATTEMPTS`` times; counts
    this attempt as in flight (a process killed meanwhile leaves it counted:
    :func:`record_lost`, or the next delivery finds its process gone); stops it after
    ``CEF_STEP_TIME_LIMIT``; on success forgets the step's failures; an exception not in
    :func:`_not_counted` counts as a failed attempt."""

    def __init__(self, kind: str, ident, what: str):
        self.kind, self.ident, self.what = kind, str(ident), what

    def __enter__(self) -> "attempt":
        _begin(self.kind, self.ident, self.what)
        self._timer = _Timer(get_settings().step_time_limit, self.what)
        return self

    def __exit__(self, kind, exc, _tb) -> bool:
        self._timer.disarm()
        if exc is None:
            _end(self.kind, self.ident, None, counted=False, success=True)
        else:
            _end(self.kind, self.ident, _short(exc), counted=not isinstance(exc, _not_counted()), success=False)
        return False
