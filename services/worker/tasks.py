"""Celery tasks: thin wrappers that run one pipeline step and send the messages it asks for.

Tasks receive ids only; everything else is in the database.
"""

from __future__ import annotations

import logging
import re
import threading
from collections.abc import Callable

from celery.exceptions import SoftTimeLimitExceeded
from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy.exc import OperationalError as DatabaseError

from cefsim.errors import CefsimError

from .. import observability
from ..config import get_settings
from ..robots.service import install as install_robots
from . import lease, pipeline
from .app import START, celery_app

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
    if isinstance(exc, SoftTimeLimitExceeded):
        return f"{step or 'a step'} ran longer than its time limit of {get_settings().step_time_limit:g} s (CEF_STEP_TIME_LIMIT)"
    text = _PATH.sub("<path>", str(exc).splitlines()[0] if str(exc) else "")[:300]
    return f"internal error{where} ({type(exc).__name__}{': ' + text if text else ''}); the worker log has details"


_STEP = {"cef.start": "prepare", "cef.sweep_shard": "a motion-set shard", "cef.phase1_shard": "a phase 1 shard", "cef.plan": "phase 2 planning",
         "cef.plan_density": "phase 2 planning", "cef.phase2_shard": "a phase 2 shard",
         "cef.report_density": "the report", "cef.finalize": "the report", "cef.resume": "resume"}


def _run(task, step: Callable[..., pipeline.Next], arg, on_error: Callable[[object, str], None], **kw) -> None:
    name = _STEP.get(task.name, "")
    try:
        nxt = observability.run_step(task, step, arg, **kw)  # metrics and log context of every step
    except lease.StepBusy as exc:
        # Another live worker runs it: look again once its heartbeat could have gone stale.
        log.info("%s(%s) deferred: %s", task.name, arg, exc)
        task.apply_async(args=(arg,), kwargs=kw, countdown=3 * get_settings().heartbeat_seconds)
        return
    except lease.StepCancelled:
        lease.release(None, counted=False)
        log.info("%s(%s) stopped: its campaigns were cancelled", task.name, arg)
        return
    except TRANSIENT as exc:
        lease.release(user_message(exc, name), counted=False)
        if task.request.retries < MAX_RETRIES:
            raise task.retry(exc=exc, countdown=min(30, 2**task.request.retries))
        log.exception("%s(%s) gave up after %d retries", task.name, arg, MAX_RETRIES)
        on_error(arg, user_message(exc, name))
        return
    except (CefsimError, lease.StepFailed) as exc:  # deterministic: another attempt would fail alike
        lease.drop()
        log.warning("%s(%s) failed: %s", task.name, arg, exc)
        on_error(arg, user_message(exc, name))
        return
    except Exception as exc:
        log.exception("%s(%s) failed", task.name, arg)
        if lease.release(user_message(exc, name), counted=True):
            # A claimed step: try again; its claim fails the campaign once CEF_MAX_ATTEMPTS are used.
            task.apply_async(args=(arg,), kwargs=kw)
        else:
            on_error(arg, user_message(exc, name))
        return
    finally:
        lease.drop()
    _send(nxt)


def _redelivered(task) -> bool:
    """The broker says an earlier delivery of this message was not acknowledged (its
    worker died). Redis marks restored and requeued messages; the SQLite transport does
    not, and relies on ``resume`` at worker start instead."""
    return bool((task.request.delivery_info or {}).get("redelivered"))


def _send(nxt: pipeline.Next) -> None:
    for campaign_id in nxt.prepare:
        start.delay(campaign_id)
    for shard_id in nxt.sweep_shards:
        sweep_shard.delay(shard_id)
    for shard_id in nxt.phase1_shards:
        phase1_shard.delay(shard_id)
    for campaign_id in nxt.plan:
        plan.delay(campaign_id)
    for row_id in nxt.density_plans:
        plan_density.delay(row_id)
    for shard_id in nxt.phase2_shards:
        phase2_shard.delay(shard_id)
    for row_id in nxt.density_reports:
        report_density.delay(row_id)
    for campaign_id in nxt.finalize:
        finalize.delay(campaign_id)


@celery_app.task(name=START, bind=True)
def start(self, campaign_id: str) -> None:
    _run(self, pipeline.start, campaign_id, pipeline.fail_campaign)


@celery_app.task(name="cef.sweep_shard", bind=True)
def sweep_shard(self, shard_id: int, redelivered: bool = False) -> None:
    _run(self, pipeline.sweep_shard, shard_id, pipeline.fail_shard, redelivered=redelivered or _redelivered(self))


@celery_app.task(name="cef.phase1_shard", bind=True)
def phase1_shard(self, shard_id: int, redelivered: bool = False) -> None:
    _run(self, pipeline.phase1_shard, shard_id, pipeline.fail_shard, redelivered=redelivered or _redelivered(self))


@celery_app.task(name="cef.plan", bind=True)
def plan(self, campaign_id: str) -> None:
    _run(self, pipeline.plan, campaign_id, pipeline.fail_campaign)


@celery_app.task(name="cef.plan_density", bind=True)
def plan_density(self, row_id: int, redelivered: bool = False) -> None:
    _run(self, pipeline.plan_density, row_id, pipeline.fail_shard, redelivered=redelivered or _redelivered(self))


@celery_app.task(name="cef.phase2_shard", bind=True)
def phase2_shard(self, shard_id: int, redelivered: bool = False) -> None:
    _run(self, pipeline.phase2_shard, shard_id, pipeline.fail_shard, redelivered=redelivered or _redelivered(self))


@celery_app.task(name="cef.resume", bind=True)
def resume(self, campaign_id: str) -> None:
    _run(self, pipeline.resume, campaign_id, pipeline.fail_campaign)


def resume_running() -> int:
    """Send ``resume`` for every running campaign; returns how many. (Queued ones still
    have their start message in the broker.)"""
    ids = pipeline.running_campaigns()
    for campaign_id in ids:
        resume.delay(campaign_id)
    return len(ids)


def sweep_stalled(stall_seconds: float) -> list[str]:
    """Send ``resume`` for every active campaign that made no progress for ``stall_seconds``."""
    ids = pipeline.claim_stalled(stall_seconds)
    for campaign_id in ids:
        resume.delay(campaign_id)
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


@celery_app.task(name="cef.report_density", bind=True)
def report_density(self, row_id: int, redelivered: bool = False) -> None:
    _run(self, pipeline.report_density, row_id, pipeline.fail_shard, redelivered=redelivered or _redelivered(self))


@celery_app.task(name="cef.finalize", bind=True)
def finalize(self, campaign_id: str) -> None:
    _run(self, pipeline.finalize, campaign_id, pipeline.fail_campaign)


@celery_app.task(name="cef.placement", bind=True)
def placement(self, campaign_id: str, density: str, heuristic: str, budget: float | int) -> None:
    try:
        pipeline.placement(campaign_id, density, heuristic, budget)
    except Exception:
        log.exception("placement of %s (%s, %s, %r) failed", campaign_id, density, heuristic, budget)
