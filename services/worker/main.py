"""``cef-worker [--concurrency N] [--metrics-port P] [--resume | --no-resume] [celery worker options...]``:
migrate the database, then consume campaign steps."""

from __future__ import annotations

import argparse
import logging
import os

from .. import migrate, observability
from ..config import get_settings, private_umask
from .app import celery_app

log = logging.getLogger("cef.worker")


def _fork_safe_database() -> None:
    """Pool children must not share the parent's pooled connections (the parent's sweeper
    uses its own): drop them in the parent before forking, and in each child at start."""
    from celery.signals import worker_process_init

    from ..database import get_engine

    get_engine().dispose()

    @worker_process_init.connect(weak=False)
    def _fresh_pool(**_kw) -> None:
        get_engine().dispose(close=False)


def numba_threads(configured: int | None, concurrency: int, cores: int) -> int | None:
    """Numba threads per pool process: ``CEF_NUMBA_THREADS`` if set, else the cores split
    among ``--concurrency`` processes; None (numba's default, every core) for one process."""
    if configured is not None:
        return configured
    return max(1, cores // concurrency) if concurrency > 1 else None


def main(argv: list[str] | None = None) -> None:
    private_umask()
    settings = get_settings()
    parser = argparse.ArgumentParser(prog="cef-worker", description=__doc__)
    parser.add_argument("--concurrency", type=int, default=settings.worker_concurrency,
                        help="worker processes (default CEF_WORKER_CONCURRENCY, 1)")
    parser.add_argument("--loglevel", default="INFO")
    parser.add_argument("--resume", action=argparse.BooleanOptionalAction, default=None,
                        help="re-send the steps running campaigns wait for (default: on for the SQLite "
                             "broker, which loses the message of a worker that died; Redis redelivers it)")
    parser.add_argument("--metrics-port", type=int, default=settings.worker_metrics_port,
                        help="serve Prometheus metrics of this worker and its pool processes on this port "
                             "(default CEF_WORKER_METRICS_PORT; off)")
    parser.add_argument("--metrics-host", default=settings.metrics_host,
                        help="address of the metrics server (default CEF_METRICS_HOST, 127.0.0.1)")
    args, celery_args = parser.parse_known_args(argv)
    if args.metrics_port:  # first: pool children must inherit multiprocess mode
        observability.serve_worker_metrics(args.metrics_port, args.metrics_host)
    observability.configure_logging(args.loglevel, settings.log_format)
    observability.import_pybullet_quietly()  # before the tasks import cefsim
    if settings.log_format == "json":
        from celery.signals import setup_logging, worker_shutting_down

        observability.divert_native_stdout()

        @worker_shutting_down.connect(weak=False)
        def _shutting_down(sig=None, how=None, **_kw) -> None:
            log.warning("worker: %s shutdown (signal %s)", how, sig)


        # Connected, this signal stops Celery from installing its own text handlers.
        setup_logging.connect(lambda **_kw: observability.configure_logging(args.loglevel, "json"), weak=False)
    threads = numba_threads(settings.numba_threads, args.concurrency, os.cpu_count() or 1)
    if threads:  # before the tasks import numba
        os.environ["NUMBA_NUM_THREADS"] = str(threads)
    # Idle OpenMP threads sleep instead of spinning: workers share cores with each other
    # and the database (two workers on two cores: 1.12x → 1.34x faster than one, bench/service.py).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    migrate.upgrade(settings.database_url)
    if args.resume if args.resume is not None else settings.broker_url.startswith("sqla+"):
        from .tasks import resume_running

        log.info("resumed %d running campaigns", resume_running())
    _fork_safe_database()
    from celery.signals import worker_ready

    @worker_ready.connect(weak=False)
    def _sweep(**_kw) -> None:
        from .tasks import start_sweeper

        start_sweeper(settings.sweep_interval, settings.stall_seconds)

    celery_app.worker_main([
        *(["--quiet"] if settings.log_format == "json" else []),  # no banner: every line is JSON
        "worker",
        f"--loglevel={args.loglevel}",
        f"--concurrency={args.concurrency}",
        f"--queues={settings.queue}",
        f"--hostname=cef-{os.getpid()}@%h",  # unique per process: several workers per host are fine
        # No broadcast chatter: workers coordinate through the database.
        "--without-gossip", "--without-mingle", "--without-heartbeat",
        *celery_args,
    ])


if __name__ == "__main__":
    main()
