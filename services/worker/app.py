"""The Celery app. Campaign state lives in the service tables, so there is no result
backend: tasks return nothing and nobody waits on an AsyncResult."""

from __future__ import annotations

from celery import Celery

from ..config import Settings, get_settings

STEP_TASK = "cef.step"  # the one task of the campaign graph: (kind, id)
LEGACY_START = "cef.start"  # its start messages before the one task


def create_celery(settings: Settings) -> Celery:
    app = Celery("cef", broker=settings.broker_url, include=["services.worker.tasks"])
    transport_options: dict = {}
    if settings.broker_url.startswith("redis"):
        transport_options.update(
            visibility_timeout=settings.visibility_timeout,
            # Sweep for messages of vanished workers every few seconds (kombu's default
            # is about 100 s), one cheap sorted-set query per worker.
            unacked_restore_interval=min(10, settings.visibility_timeout),
            unacked_restore_throttle=1,
            # Our keys (queue, unacked index and its mutex) apart from anyone else's on
            # the same Redis database.
            global_keyprefix=f"{settings.queue}:",
        )
    elif settings.broker_url.startswith("sqla+"):
        from kombu.transport import sqlalchemy as sqla

        if settings.broker_url.startswith("sqla+sqlite"):
            transport_options["connect_args"] = {"timeout": 60}  # passed to create_engine
        # Idle consumers poll the table; kombu's 1 s default would add up to a second
        # per step. (The option cannot go through transport_options: this transport
        # hands those to create_engine.)
        sqla.Transport.polling_interval = settings.broker_poll_interval
    app.conf.update(
        # A message is acknowledged only after its step committed; a pool process that
        # dies mid-shard gets its message requeued, and the step is idempotent.
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        # A step past its time limit raises SoftTimeLimitExceeded (an attempt that counts);
        # one that does not return to Python soon after is killed (its worker is lost).
        task_soft_time_limit=settings.step_time_limit,
        task_time_limit=settings.step_time_limit + 60,
        task_ignore_result=True,
        result_backend=None,
        task_default_queue=settings.queue,
        task_serializer="json",
        accept_content=["json"],
        broker_transport_options=transport_options,
        broker_connection_retry_on_startup=True,
        worker_hijack_root_logger=False,
    )
    return app


celery_app = create_celery(get_settings())


def enqueue_start(campaign_id: str) -> None:
    """Send the first step by name, so the API process need not import cefsim."""
    celery_app.signature(STEP_TASK, args=("start", campaign_id)).apply_async()


def enqueue_placement(campaign_id: str, density: str, heuristic: str, budget: float | int) -> None:
    """Ask a worker for a placement map (``cef.placement``), by name as above."""
    celery_app.signature("cef.placement", args=(campaign_id, density, heuristic, budget)).apply_async()
