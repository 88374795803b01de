"""The same mid-size campaign in process (run_campaign), then through the service with
one worker and with two worker processes (Redis + a fresh PostgreSQL database per run,
so nothing is reused between runs). Prints wall times and ratios.

    .venv/bin/python bench/service.py [--embedded] [--motions 2048 ...]

Targets: service with one worker ≤ 1.5× in process; two workers faster than one.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path

import psycopg

from services.client import CefClient
from services.config import Settings
from services.launcher import LocalService

PG_ADMIN = "postgresql://postgres@127.0.0.1:5432/postgres"
REDIS = "redis://127.0.0.1:6379/14"

# The service delivers report.json and the SPEC §11 bundle, so in process writes it too
# (what `cefsim run SPEC --out DIR` does).
IN_PROCESS = """
import json, sys, tempfile, time
from cefsim.local_executor import run_campaign
from cefsim.spec import parse_spec
spec = parse_spec(json.loads(sys.argv[1]))
with tempfile.TemporaryDirectory() as out:
    t0 = time.perf_counter()
    run_campaign(spec, out)
    print(time.perf_counter() - t0)
"""


def spec_of(args) -> dict:
    return {
        "robot": "jaco2",
        "accelerator": args.accelerator,
        "motion_set": {"poses": args.poses, "motions": args.motions, "grid": 32, "seed": 1},
        "environments": {"densities": ["D1", "D2", "D3", "D4"], "count": args.environments, "seed": 2},
        "mode": "cef-aware",
    }


def in_process(spec: dict) -> float:
    """Wall time of run_campaign writing the bundle, in a fresh interpreter (JIT
    compilation included, as in a worker)."""
    out = subprocess.run([sys.executable, "-c", IN_PROCESS, json.dumps(spec)], check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


@contextmanager
def fresh_backend(embedded: bool, tmp: Path):
    if embedded:
        yield {"CEF_DATA_DIR": str(tmp), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "", "CEF_LOG_FORMAT": "json"}
        return
    name = f"cef_bench_{secrets.token_hex(4)}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield {"CEF_DATA_DIR": str(tmp), "CEF_BROKER_URL": REDIS, "CEF_QUEUE": f"cef-bench-{name}", "CEF_LOG_FORMAT": "json",
               "CEF_DATABASE_URL": f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"}
    finally:
        with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def step_totals(log_dir: Path) -> dict[str, list]:
    """Per step kind: ``[seconds, steps, largest peak RSS in bytes]``, summed over the
    workers' logs (the JSON step lines of ``services.observability.run_step``; the
    workers run with ``CEF_LOG_FORMAT=json``, see :func:`fresh_backend`)."""
    total: dict[str, list] = {}
    for log in sorted(log_dir.glob("worker-*.log")):
        for line in log.read_text(errors="replace").splitlines():
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if record.get("logger") != "cef.steps" or record.get("outcome") != "ok" or "seconds" not in record:
                continue
            t = total.setdefault(record["step"], [0.0, 0, 0])
            t[0] += float(record["seconds"])
            t[1] += 1
            t[2] = max(t[2], int(record.get("peak_rss_bytes") or 0))
    return total


def step_seconds(log_dir: Path) -> str:
    """Seconds spent in each step, summed over the workers' logs (with step counts)."""
    return ", ".join(f"{name} {s:.1f} s/{n}" for name, (s, n, _) in step_totals(log_dir).items())


def through_service(spec: dict, workers: int, args) -> float:
    with tempfile.TemporaryDirectory(prefix="cef-bench-") as tmp, fresh_backend(args.embedded, Path(tmp)) as env:
        if args.shards:
            env["CEF_SHARD_MOTIONS"] = str(max(1, -(-args.motions // args.shards)))
        if args.concurrency > 1:
            env["CEF_WORKER_CONCURRENCY"] = str(args.concurrency)
        if args.split_cores:
            env["CEF_NUMBA_THREADS"] = str(max(1, (os.cpu_count() or 1) // workers))
        key_dir = env["CEF_DATA_DIR"]  # the embedded default's local key lives there
        with LocalService(env, workers=workers, log_dir=Path(tmp) / "logs") as service, \
                CefClient(service.url, data_dir=key_dir) as client:
            t0 = time.perf_counter()
            # The client's default poll interval: faster polling is API and database load
            # that competes with the workers for the same two cores.
            status = client.wait(client.submit(spec)["id"], interval=0.5)
            seen = time.perf_counter() - t0
            if status["status"] != "succeeded":
                raise SystemExit(f"campaign {status['status']}: {status['error']}")
        elapsed = (datetime.fromisoformat(status["finished_at"]) - datetime.fromisoformat(status["created_at"])).total_seconds()
        print(f"  submitted → finished {elapsed:.1f} s (service clock; the client saw it {seen:.1f} s after submitting)")
        print(f"  steps (seconds/tasks): {step_seconds(Path(tmp) / 'logs')}")
        return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--poses", type=int, default=1024)
    parser.add_argument("--motions", type=int, default=2048)
    parser.add_argument("--environments", type=int, default=1000)
    parser.add_argument("--accelerator", default="A2")
    parser.add_argument("--shards", type=int, help="shards per phase and density (default: the service's, CEF_SHARD_MOTIONS)")
    parser.add_argument("--split-cores", action="store_true",
                        help="give each worker cores/workers numba threads (CEF_NUMBA_THREADS)")
    parser.add_argument("--concurrency", type=int, default=1,
                        help="pool processes per cef-worker in both service runs (CEF_WORKER_CONCURRENCY)")
    parser.add_argument("--embedded", action="store_true", help="SQLite database and broker instead of PostgreSQL + Redis")
    args = parser.parse_args()
    spec = spec_of(args)
    backend = "embedded SQLite" if args.embedded else "PostgreSQL + Redis"
    print(f"spec: {json.dumps(spec)}")
    shards = args.shards or Settings().shard_count(args.motions)
    print(f"service backend: {backend}, {shards} shards per phase and density; "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} (a shared machine makes wall times noisy)")
    t_in = in_process(spec)
    print(f"in process (run_campaign + bundle): {t_in:5.1f} s")
    t_one = through_service(spec, 1, args)
    print(f"service, 1 worker:              {t_one:8.1f} s   {t_one / t_in:5.2f}x in process (target <= 1.5x)")
    t_two = through_service(spec, 2, args)
    print(f"service, 2 worker processes:    {t_two:8.1f} s   {t_two / t_in:5.2f}x in process, "
          f"{t_one / t_two:4.2f}x faster than 1 worker (target > 1x)")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
