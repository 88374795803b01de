"""``cef-worker [--concurrency N] [celery worker options...]``: migrate, then consume."""

from __future__ import annotations

import argparse
import os

from .. import migrate
from ..config import get_settings


def main(argv: list[str] | None = None) -> None:
    settings = get_settings()
    parser = argparse.ArgumentParser(prog="cef-worker", description=__doc__)
    parser.add_argument("--concurrency", type=int, default=settings.worker_concurrency,
                        help="worker processes (default CEF_WORKER_CONCURRENCY or 1)")
    parser.add_argument("--loglevel", default="INFO")
    args, celery_args = parser.parse_known_args(argv)
    migrate.upgrade(settings.database_url)
    from .app import celery_app  # after migrating: importing tasks pulls in cefsim

    celery_app.worker_main([
        "worker",
        f"--loglevel={args.loglevel}",
        f"--concurrency={args.concurrency}",
        f"--queues={settings.queue}",
        f"--hostname=cef-{os.getpid()}@%h",  # unique per process, so several workers per host are fine
        # No broadcast chatter: workers coordinate through the database.
        "--without-gossip", "--without-mingle", "--without-heartbeat",
        *celery_args,
    ])


if __name__ == "__main__":
    main()
