"""Celery tasks: one task, ``cef.step(kind, id)``, runs any step of the campaign graph
(``cefsim.steps``) through ``pipeline.run`` and sends the messages it asks for; placement
maps asked for by the API have their own task.

Tasks receive ids only; everything else is in the database.
"""

from __future__ import annotations

import logging
import re
import threading

from celery.exceptions import SoftTimeLimitExceeded, WorkerLostError
from celery.worker.request import Request
from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy.exc import OperationalError as DatabaseError

from cefsim import steps as graph
from cefsim.errors import CefsimError

from .. import observability
from ..config import get_settings
from ..robots.service import install as install_robots
from . import lease, pipeline
from .app import LEGACY_START, STEP_TASK, celery_app

log = logging.getLogger(__name__)
install_robots()  # urdf-… robots are fetched from the database into the robot folder

# Worth retrying: the database or broker was briefly unreachable or locked.
TRANSIENT = (DatabaseError, BrokerError)
MAX_RETRIES = 5


# Anything that looks like a file path or a source location.
_PATH = re.compile(r"(?:[A-Za-z]:)?(?:[\\/][\w.\-+~@]+){2,}[\\/]?|[\w\-]+\.py\b|line \d+")


def user_message(exc: BaseException, step: str = "") -> str:
    """What a client sees for a failed campaign: why, never a traceback, path or SQL."""
    if isinstance(exc, (CefsimError, lease.StepFailed)):
        return _PATH.sub("<path>", str(exc))
    where = f" in {step}" if step else ""
    if isinstance(exc, TRANSIENT):
        return f"the database or broker stayed unreachable{where} after {MAX_RETRIES} retries"
    if isinstance(exc, lease.StepTimeLimit):
        return str(exc)
    if isinstance(exc, SoftTimeLimitExceeded):
        return f"{step or 'a step'} ran longer than its time limit of {get_settings().step_time_limit:g} s (CEF_STEP_TIME_LIMIT)"
    text = _PATH.sub("<path>", str(exc).splitlines()[0] if str(exc) else "")[:300]
    return f"internal error{where} ({type(exc).__name__}{': ' + text if text else ''}); the worker log has details"


def _run(task, kind: str, ident, redelivered: bool) -> None:
    """Run one step of the graph (``pipeline.run``), observed, and send what it asks for;
    decide retry, deferral or failure from what it raised."""
    name = "resume" if kind == graph.RECONCILE else graph.STEP[kind].does
    again = dict(args=(kind, ident), kwargs={"redelivered": redelivered})
    try:
        nxt = observability.run_step(task, kind, ident, pipeline.run, kind, ident, redelivered)
    except lease.StepBusy as exc:
        # Another live worker runs it: look again once its heartbeat could have gone stale.
        log.info("%s(%s) deferred: %s", kind, ident, exc)
        task.apply_async(**again, countdown=3 * get_settings().heartbeat_seconds)
        return
    except lease.StepCancelled:
        lease.release(None, counted=False)
        log.info("%s(%s) stopped: its campaigns were cancelled", kind, ident)
        return
    except TRANSIENT as exc:
        lease.release(user_message(exc, name), counted=False)
        if task.request.retries < MAX_RETRIES:
            raise task.retry(**again, exc=exc, countdown=min(30, 2**task.request.retries))
        log.exception("%s(%s) gave up after %d retries", kind, ident, MAX_RETRIES)
        pipeline.fail(kind, ident, user_message(exc, name))
        return
    except (CefsimError, lease.StepFailed) as exc:  # deterministic: another attempt would fail alike
        lease.drop()
        log.warning("%s(%s) failed: %s", kind, ident, exc)
        pipeline.fail(kind, ident, user_message(exc, name))
        return
    except Exception as exc:
        log.exception("%s(%s) failed", kind, ident)
        if lease.release(user_message(exc, name), counted=True):
            # A claimed step: try again; its claim fails the campaign once CEF_MAX_ATTEMPTS are used.
            task.apply_async(**again)
        else:
            pipeline.fail(kind, ident, user_message(exc, name))
        return
    finally:
        lease.drop()
    send(nxt)


def _redelivered(task) -> bool:
    """The broker says an earlier delivery of this message was not acknowledged (its
    worker died). Redis marks restored and requeued messages; the SQLite transport does
    not, and relies on ``reconcile`` at worker start instead."""
    return bool((task.request.delivery_info or {}).get("redelivered"))


def send(nxt: pipeline.Next) -> None:
    for kind, ident in nxt.messages:
        step.delay(kind, ident)


class StepRequest(Request):
    """The request of ``cef.step`` in the worker's main process: when the pool process
    running it dies (a signal, the kernel's OOM killer) or passes the hard time limit,
    the attempt it was running is counted with the reason (``lease.record_lost``) before
    Celery requeues the message, so the next delivery knows the step and the signal."""

    def on_failure(self, exc_info, send_failed_event=True, return_ok=False):
        exc = exc_info.exception
        exc = getattr(exc, "exc", exc)  # billiard wraps it in ExceptionWithTraceback
        if isinstance(exc, WorkerLostError):
            counted = lease.record_lost(self.worker_pid, str(exc)) if self.worker_pid else 0
            log.warning("%s: pool process %s lost mid-step (%s); attempts recorded: %d", self.name, self.worker_pid,
                        exc, counted)
        return super().on_failure(exc_info, send_failed_event=send_failed_event, return_ok=return_ok)

    def on_timeout(self, soft, timeout):
        if not soft and self.worker_pid:
            lease.record_lost(self.worker_pid, f"it ran past its hard time limit of {timeout:g} s and was killed")
        return super().on_timeout(soft, timeout)


@celery_app.task(name=STEP_TASK, bind=True, Request=StepRequest)
def step(self, kind: str, ident, redelivered: bool = False) -> None:
    """The one task: a step of kind ``kind`` (``cefsim.steps``) on a campaign or row id."""
    _run(self, kind, ident, redelivered or _redelivered(self))


@celery_app.task(name=LEGACY_START, bind=True, Request=StepRequest)
def start(self, campaign_id: str) -> None:
    """A start message sent before the one task existed (still queued across an upgrade)."""
    _run(self, "start", campaign_id, False)


def resume_running() -> int:
    """Reconcile every running campaign; returns how many. (Queued ones still have their
    start message in the broker.)"""
    ids = pipeline.running_campaigns()
    for campaign_id in ids:
        step.delay(graph.RECONCILE, campaign_id)
    return len(ids)


def sweep_stalled(stall_seconds: float) -> list[str]:
    """Reconcile every active campaign that made no progress for ``stall_seconds``."""
    ids = pipeline.claim_stalled(stall_seconds)
    for campaign_id in ids:
        step.delay(graph.RECONCILE, campaign_id)
    if ids:
        log.warning("resumed %d stalled campaigns: %s", len(ids), ", ".join(ids))
    return ids


def start_sweeper(interval: float, stall_seconds: float) -> threading.Thread:
    """A daemon thread of the worker's main process that sweeps every ``interval`` s; a
    database or broker that is down only skips a round."""
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(interval):
            try:
                sweep_stalled(stall_seconds)
            except Exception as exc:  # down database or broker: try again next round
                log.warning("stalled-campaign sweep skipped: %s: %s", type(exc).__name__, str(exc).splitlines()[0][:200])

    thread = threading.Thread(target=loop, name="cef-sweeper", daemon=True)
    thread.stop = stop  # type: ignore[attr-defined]
    thread.start()
    return thread


@celery_app.task(name="cef.placement", bind=True)
def placement(self, campaign_id: str, density: str, heuristic: str, budget: float | int) -> None:
    try:
        pipeline.placement(campaign_id, density, heuristic, budget)
    except Exception:
        log.exception("placement of %s (%s, %s, %r) failed", campaign_id, density, heuristic, budget)
