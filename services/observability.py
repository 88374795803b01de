"""Metrics (Prometheus text format) and structured logs of the API and the workers (SPEC §17).

- Logs: ``configure_logging`` installs one stderr handler; ``CEF_LOG_FORMAT=json`` makes
  every record one JSON object per line with ``time``, ``level``, ``logger``, ``message``,
  ``campaign_id``, ``step``, ``shard`` and ``seconds`` (null where they do not apply).
  A worker step sets the first three for every record logged while it runs.
- API: ``HttpMetrics`` (ASGI middleware) counts requests by route template and status
  with a latency histogram; ``api_metrics_response`` adds campaigns by status, shards by
  kind and status and the broker's queue depth, read from the database and the broker
  at scrape time.
- Worker: ``run_step`` is the one hook every Celery task goes through
  (``services.worker.tasks._run``): step runtimes by kind, fault sites, retries, peak
  RSS. Pool processes are forked children, so ``serve_worker_metrics`` puts
  prometheus_client in multiprocess mode (a private directory, 0700) before anything
  creates a metric; every child writes its own file and the main process serves the sum.

prometheus_client is imported lazily: the multiprocess switch is read when its value
module is first imported, which must happen after ``serve_worker_metrics`` set it.
"""

from __future__ import annotations

import contextvars
import io
import json
import logging
import os
import resource
import shutil
import sys
import tempfile
import time
import traceback
from datetime import datetime, timezone
from functools import lru_cache
from types import SimpleNamespace
from typing import Any

from cefsim.steps import BY_ROW

log = logging.getLogger("cef.steps")
http_log = logging.getLogger("cef.http")

# Fields every JSON line carries (null when a record has none).
LOG_FIELDS = ("campaign_id", "step", "shard", "seconds")
# Further fields that go into a JSON line when a record sets them (``extra=``).
_EXTRA_FIELDS = ("method", "path", "route", "status", "outcome", "retries", "peak_rss_bytes")

_context: contextvars.ContextVar[dict[str, Any]] = contextvars.ContextVar("cef_log_context", default={})

# Step runtimes from 10 ms to an hour (paper-scale Phase 1 shards take minutes).
STEP_BUCKETS = (0.01, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800, 3600)
HTTP_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30)


# ---------------------------------------------------------------- logs


class ContextFilter(logging.Filter):
    """Copies the running step's ``campaign_id``, ``step`` and ``shard`` onto each record."""

    def filter(self, record: logging.LogRecord) -> bool:
        for key, value in _context.get().items():
            if getattr(record, key, None) is None:
                setattr(record, key, value)
        return True


class JsonFormatter(logging.Formatter):
    """One JSON object per line; a traceback goes into ``exception`` (escaped, one line)."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "time": datetime.fromtimestamp(record.created, timezone.utc).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        for key in LOG_FIELDS:
            out[key] = getattr(record, key, None)
        for key in _EXTRA_FIELDS:
            if getattr(record, key, None) is not None:
                out[key] = getattr(record, key)
        if record.exc_info:
            out["exception"] = "".join(traceback.format_exception(*record.exc_info)).rstrip()
        return json.dumps(out, default=str)


TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure_logging(level: str | int = "INFO", fmt: str | None = None) -> None:
    """Root logging to stderr, as text or (``fmt="json"``, default ``CEF_LOG_FORMAT``) JSON lines."""
    if fmt is None:
        from .config import get_settings

        fmt = get_settings().log_format
    handler = logging.StreamHandler(sys.stderr)
    handler.addFilter(ContextFilter())
    handler.setFormatter(JsonFormatter() if fmt == "json" else logging.Formatter(TEXT_FORMAT))
    if fmt == "json":
        logging.captureWarnings(True)  # warnings become records, not raw stderr text
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    # billiard (Celery's pool) logs to "multiprocessing" without propagating: same handler.
    pool_logger = logging.getLogger("multiprocessing")
    pool_logger.handlers = [handler]
    root.setLevel(level.upper() if isinstance(level, str) else level)
    # Loggers others configured (uvicorn, celery) hand their records to this handler.
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "celery", "celery.task", "celery.worker"):
        logger = logging.getLogger(name)
        logger.handlers.clear()
        logger.propagate = True


def import_pybullet_quietly() -> None:
    """pybullet writes its build time straight to file descriptor 2 when first imported,
    a line that is not JSON in a JSON log: import it here with descriptor 2 on /dev/null.
    Call before anything imports cefsim; later imports are silent (already loaded)."""
    if "pybullet" in sys.modules:
        return
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        try:
            import pybullet  # noqa: F401
        except ImportError:
            pass
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def divert_native_stdout() -> None:
    """Point file descriptor 1 at /dev/null while ``sys.stdout`` keeps writing to the real
    standard output through a duplicate. Celery writes its shutdown banners straight to
    descriptor 1 (``safe_say``), lines that are not JSON; the worker logs its shutdown
    itself instead (``services.worker.main``)."""
    if getattr(divert_native_stdout, "done", False):
        return
    sys.stdout.flush()
    real = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)
    sys.stdout = os.fdopen(real, "w", buffering=1, encoding=sys.stdout.encoding, errors="backslashreplace")
    divert_native_stdout.done = True  # type: ignore[attr-defined]


# ---------------------------------------------------------------- worker metrics

MULTIPROC_ENV = "PROMETHEUS_MULTIPROC_DIR"


def peak_rss_bytes() -> int:
    """Peak resident set size of this process (Linux reports KiB, macOS bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


@lru_cache
def _worker_metrics() -> SimpleNamespace:
    from prometheus_client import Counter, Gauge, Histogram

    return SimpleNamespace(
        step_seconds=Histogram("cef_worker_step_seconds", "Wall time of one pipeline step, by step kind and outcome",
                               ["step", "outcome"], buckets=STEP_BUCKETS),
        fault_sites=Counter("cef_worker_fault_sites", "Fault sites whose CEF a Phase 1 shard computed "
                                                      "(rate() of it: fault sites per second)"),
        retries=Counter("cef_worker_retries", "Steps run again after a transient database or broker error", ["step"]),
        peak_rss=Gauge("cef_worker_peak_rss_bytes", "Largest peak RSS of any worker process since the worker started",
                       multiprocess_mode="max"),
    )


def _shard_row(shard_id: int) -> tuple[str | None, str | None]:
    """(campaign id, kind) of a shard row; (None, None) when unreadable (the step reports that)."""
    from sqlalchemy import select

    from .campaigns.models import Shard
    from .database import session_scope

    try:
        with session_scope() as db_session:
            row = db_session.execute(select(Shard.campaign_id, Shard.kind).where(Shard.id == shard_id)).one_or_none()
    except Exception:
        return None, None
    return (row[0], row[1]) if row else (None, None)


def _phase1_fault_sites(shard_id: int) -> int:
    """``fault_sites`` of a finished Phase 1 shard's result (an npz member, read alone)."""
    import numpy as np

    from .campaigns.models import Shard, ShardStatus
    from .campaigns.results import stored_result

    blob = stored_result(Shard.id == shard_id, Shard.kind == "phase1", Shard.status == ShardStatus.done.value)
    if not blob:
        return 0
    with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
        return int(npz["fault_sites"]) if "fault_sites" in npz.files else 0


def run_step(task, name: str, ident, step, *args, **kw):
    """Run ``step(*args, **kw)``, a step of kind ``name`` on ``ident`` (a campaign id, or a
    row id when an int), for Celery ``task``, observed: the step's log context (campaign
    id, step, shard), its runtime, outcome, retries and peak RSS, a closing log line with
    ``seconds``, and for a Phase 1 shard the fault sites it covered. Exceptions propagate
    unchanged (the caller retries or fails the campaign)."""
    retries = int(getattr(task.request, "retries", 0) or 0)
    shard = ident if isinstance(ident, int) else None
    campaign_id, kind = (ident, None) if shard is None else _shard_row(shard)
    token = _context.set({"campaign_id": campaign_id, "step": name, "shard": shard})
    metrics = _worker_metrics()
    if retries:
        metrics.retries.labels(name).inc()
    began, outcome = time.perf_counter(), "error"
    try:
        result = step(*args, **kw)
        outcome = "ok"
        return result
    finally:
        seconds = time.perf_counter() - began
        metrics.step_seconds.labels(name, outcome).observe(seconds)
        metrics.peak_rss.set(peak_rss_bytes())
        if outcome == "ok" and kind == "phase1":
            try:
                metrics.fault_sites.inc(_phase1_fault_sites(shard))
            except Exception as exc:  # a metric must never fail a step
                log.debug("fault sites of shard %s unreadable: %s", shard, exc)
        log.info("%s %s in %.3f s", name, "done" if outcome == "ok" else "raised", seconds,
                 extra={"seconds": round(seconds, 6), "outcome": outcome, "retries": retries,
                        "peak_rss_bytes": peak_rss_bytes()})
        _context.reset(token)
        release_memory()


def release_memory() -> None:
    """Give the heap's free pages back to the OS after a step (glibc keeps them otherwise,
    and one step's freed GBs would add to the next step's resident set)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


def serve_worker_metrics(port: int, host: str = "127.0.0.1") -> str:
    """Serve the worker's metrics on ``host:port`` from this (the main) process, summed over
    its pool children; returns the private multiprocess directory (removed at exit).
    Call before anything creates a metric or forks."""
    import atexit

    directory = tempfile.mkdtemp(prefix="cef-worker-metrics-")  # 0700, ours alone
    os.environ[MULTIPROC_ENV] = directory
    atexit.register(shutil.rmtree, directory, ignore_errors=True)
    if "prometheus_client.values" in sys.modules:
        raise RuntimeError("prometheus_client was imported before multiprocess mode was set")
    from prometheus_client import CollectorRegistry, start_http_server
    from prometheus_client.multiprocess import MultiProcessCollector

    registry = CollectorRegistry()
    MultiProcessCollector(registry, path=directory)
    start_http_server(port, addr=host, registry=registry)
    _worker_metrics()  # the main process's own (the sweeper, --pool=solo) count too
    return directory


# ---------------------------------------------------------------- API metrics


@lru_cache
def _api_registry():
    from prometheus_client import CollectorRegistry, Counter, Histogram

    registry = CollectorRegistry()
    requests = Counter("cef_http_requests", "HTTP requests by method, route template and status",
                       ["method", "route", "status"], registry=registry)
    latency = Histogram("cef_http_request_duration_seconds", "HTTP request latency by method and route template",
                        ["method", "route"], buckets=HTTP_BUCKETS, registry=registry)
    registry.register(ServiceCollector())
    return SimpleNamespace(registry=registry, requests=requests, latency=latency)


def queue_depth(broker_url: str, queue: str) -> int | None:
    """Messages waiting in the broker's queue: Redis ``LLEN`` (our key prefix, every
    priority list), or the visible rows of kombu's SQL transport; None for other brokers."""
    if broker_url.startswith(("redis://", "rediss://", "unix://")):
        import redis

        client = redis.Redis.from_url(broker_url, socket_timeout=2, socket_connect_timeout=2)
        try:
            base = f"{queue}:{queue}"  # services.worker.app sets global_keyprefix "<queue>:"
            names = [base] + [f"{base}\x06\x16{p}" for p in (3, 6, 9)]  # kombu's priority lists
            return int(sum(client.llen(name) for name in names))
        finally:
            client.close()
    if broker_url.startswith("sqla+"):
        from sqlalchemy import text
        from sqlalchemy.exc import OperationalError, ProgrammingError

        from .database import engine_for

        try:
            with engine_for(broker_url.removeprefix("sqla+")).connect() as conn:
                return int(conn.execute(text(
                    "SELECT count(*) FROM kombu_message m JOIN kombu_queue q ON m.queue_id = q.id "
                    "WHERE q.name = :queue AND m.visible"), {"queue": queue}).scalar() or 0)
        except (OperationalError, ProgrammingError):
            return 0  # no message was ever sent: kombu has not created its tables yet
    return None


class ServiceCollector:
    """Campaigns by status, shards by kind and status, queue depth: read at scrape time."""

    def describe(self):
        return []

    def collect(self):
        from prometheus_client.core import GaugeMetricFamily
        from sqlalchemy import func, select

        from .campaigns.models import Campaign, Shard, ShardStatus, Status
        from .config import get_settings
        from .database import session_scope

        settings = get_settings()
        try:
            with session_scope() as db_session:
                by_status = dict(db_session.execute(select(Campaign.status, func.count()).group_by(Campaign.status)).all())
                shards = db_session.execute(select(Shard.kind, Shard.status, func.count()).group_by(Shard.kind, Shard.status)).all()
        except Exception as exc:
            http_log.warning("metrics: database unreadable: %s", type(exc).__name__)
        else:
            campaigns = GaugeMetricFamily("cef_campaigns", "Campaigns by status", labels=["status"])
            for status in Status:
                campaigns.add_metric([status.value], by_status.get(status.value, 0))
            yield campaigns
            family = GaugeMetricFamily("cef_shards", "Shard rows by kind and status", labels=["kind", "status"])
            counts = {(kind, status): n for kind, status, n in shards}
            for kind in sorted({k for k, _ in counts} | set(BY_ROW)):
                for status in ShardStatus:
                    family.add_metric([kind, status.value], counts.get((kind, status.value), 0))
            yield family
        try:
            depth = queue_depth(settings.broker_url, settings.queue)
        except Exception as exc:
            http_log.warning("metrics: broker unreadable: %s", type(exc).__name__)
            depth = None
        if depth is not None:
            family = GaugeMetricFamily("cef_queue_depth", "Messages waiting in the broker queue", labels=["queue"])
            family.add_metric([settings.queue], depth)
            yield family


def api_metrics_response():
    from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
    from starlette.responses import Response

    return Response(generate_latest(_api_registry().registry), media_type=CONTENT_TYPE_LATEST)


# The method label's values (SPEC §17: labels from fixed sets); any other method is "other".
HTTP_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})


def method_label(method: str) -> str:
    return method if method in HTTP_METHODS else "other"


class HttpMetrics:
    """ASGI middleware: request counts and latency by method and route template (bounded
    labels: a method outside :data:`HTTP_METHODS` counts as ``other``, a path no route
    template matches as ``unmatched``; never the raw path), and one log line per request."""

    def __init__(self, app, templates=None):
        """``templates()``: the app's path templates (its OpenAPI paths), read on first use."""
        self.app, self._templates, self._compiled = app, templates, None

    def route_of(self, scope) -> str:
        if self._compiled is None:
            from starlette.routing import compile_path

            self._compiled = [(compile_path(t)[0], t) for t in (self._templates() if self._templates else [])]
        path = scope.get("path", "")
        for regex, template in self._compiled:
            if regex.match(path):
                return template
        return "unmatched"

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        metrics = _api_registry()
        status = 500
        began = time.perf_counter()

        async def send_status(message):
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            seconds = time.perf_counter() - began
            route = self.route_of(scope)
            method = method_label(scope.get("method", ""))
            metrics.requests.labels(method, route, str(status)).inc()
            metrics.latency.labels(method, route).observe(seconds)
            campaign_id = (scope.get("path_params") or {}).get("campaign_id")
            http_log.info("%s %s %d %.3f s", method, scope.get("path", ""), status, seconds,
                          extra={"method": method, "path": scope.get("path", ""), "route": route, "status": status,
                                 "seconds": round(seconds, 6), "campaign_id": campaign_id})
