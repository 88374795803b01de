"""Start ``cef-api`` and ``cef-worker`` processes on one machine and stop them cleanly
(used by the demo, the benchmark and the integration tests)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from .config import private_dir

BIN = Path(sys.executable).parent
# The checkout this module comes from: child processes import the same code even when
# the environment's editable install points at another checkout.
ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class LocalService:
    """``with LocalService(env, workers=2) as svc: CefClient(svc.url)...``

    ``env`` holds the ``CEF_*`` settings for every process; logs go to ``log_dir``.
    """

    def __init__(self, env: dict[str, str], *, workers: int = 1, log_dir: str | Path, port: int | None = None,
                 api_log_level: str = "warning"):
        self.env = {**os.environ, **env}
        self.env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), self.env.get("PYTHONPATH", "")) if p)
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_dir = Path(log_dir)
        self.n_workers = workers
        self.api_log_level = api_log_level
        self.api: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []

    def _spawn(self, name: str, *args: str) -> subprocess.Popen:
        private_dir(self.log_dir)  # logs name campaigns and keys' files
        log = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 (the child keeps it)
        # Own process group: stopping it also stops a worker's pool children.
        return subprocess.Popen([sys.executable, str(BIN / args[0]), *args[1:]], env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)

    def start_worker(self, timeout: float = 120.0, *args: str) -> subprocess.Popen:
        """Start one more cef-worker (with ``args``, e.g. ``--metrics-port P``) and wait
        until it consumes (its log says "ready.")."""
        log = self.log_dir / f"worker-{len(self.workers)}.log"
        offset = log.stat().st_size if log.exists() else 0
        worker = self._spawn(log.stem, "cef-worker", *args)
        self.workers.append(worker)
        deadline = time.monotonic() + timeout
        while b" ready." not in log.read_bytes()[offset:]:
            if worker.poll() is not None:
                raise RuntimeError(f"cef-worker exited with {worker.returncode}; see {log}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"cef-worker not ready after {timeout} s; see {log}")
            time.sleep(0.2)
        return worker

    def start_api(self, timeout: float = 60.0) -> subprocess.Popen:
        """Start cef-api on ``self.port`` (again, after a restart) and wait until it is healthy."""
        self.api = self._spawn("api", "cef-api", "--port", str(self.port), "--log-level", self.api_log_level)
        self.wait_healthy(timeout)
        return self.api

    def start(self, timeout: float = 60.0) -> "LocalService":
        # The API migrates the database first, so workers start against the final schema.
        self.start_api(timeout)
        for _ in range(self.n_workers):
            self.start_worker(timeout)
        return self

    def wait_healthy(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.api.poll() is not None:
                raise RuntimeError(f"cef-api exited with {self.api.returncode}; see {self.log_dir / 'api.log'}")
            try:
                if httpx.get(f"{self.url}/v1/healthz", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"cef-api not healthy after {timeout} s; see {self.log_dir / 'api.log'}")

    @staticmethod
    def stop_process(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 20.0) -> None:
        if proc.poll() is not None:
            return
        os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()

    def stop(self) -> None:
        for proc in [*self.workers, self.api]:
            if proc is not None:
                self.stop_process(proc)

    def __enter__(self) -> "LocalService":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
