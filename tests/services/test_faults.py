"""Faults done for real to real processes, each on a small campaign with many shards
(8 motions per shard: 2 sweep shards of the motion set, 12 shards in Phase 1, 12 per
Phase 2 round), on PostgreSQL and a Redis of our own: SIGKILL of the worker while
sweeping the motion set, then in Phase 1, in Phase 2 and in the report (four deaths in
one campaign), the broker restarted empty, the API restarted and then the database cut
off for a few seconds.

Every campaign must succeed with a report.json byte-identical to an undisturbed
in-process run of the same spec, with one done row per shard (unique (scope, index))
and the redelivery visible in ``attempts``."""

from __future__ import annotations

import copy
import functools
import json
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator

import pytest
from sqlalchemy import create_engine, text

from services.client import CefClient
from services.launcher import LocalService, free_port

from .conftest import TINY_SPEC

pytestmark = pytest.mark.integration

SHARDS = 12  # 96 motions / 8
SWEEPS = 2  # motion-set sweep shards are whole blocks of 64 motions


# --- our own broker and a cuttable database link --------------------------------------

class OwnRedis:
    """``redis-server`` on a free port without persistence: a restart loses every message."""

    def __init__(self, log_dir):
        self.port = free_port()
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.log = open(log_dir / "redis.log", "ab")
        self.proc: subprocess.Popen | None = None
        self.restarts = 0

    def start(self) -> None:
        self.proc = subprocess.Popen(["redis-server", "--port", str(self.port), "--save", "", "--appendonly", "no",
                                      "--bind", "127.0.0.1"], stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 10
        while True:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5) as sock:
                    sock.sendall(b"PING\r\n")
                    if sock.recv(16).startswith(b"+PONG"):
                        return
            except OSError:
                pass
            assert time.monotonic() < deadline, "redis-server did not start"
            time.sleep(0.05)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()

    def restart(self, down_for: float) -> None:
        self.kill()
        time.sleep(down_for)
        self.start()
        self.restarts += 1


class Proxy:
    """TCP proxy 127.0.0.1:<port> → PostgreSQL. ``cut()`` drops every connection and
    refuses new ones (the database is unreachable); ``restore()`` listens again."""

    def __init__(self, target: tuple[str, int]):
        self.target, self.port = target, free_port()
        self.lock = threading.Lock()
        self.conns: list[socket.socket] = []
        self.listener: socket.socket | None = None
        self.up = threading.Event()
        self.cuts = 0
        self.restore()

    def restore(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(64)
        listener.settimeout(0.1)
        self.listener = listener
        self.up.set()
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def _accept(self, listener: socket.socket) -> None:
        while self.up.is_set():
            try:
                client, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.target)
            except OSError:
                client.close()
                continue
            with self.lock:
                self.conns += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()
        listener.close()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for sock in (src, dst):
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def cut(self) -> None:
        self.up.clear()
        self.listener.close()
        with self.lock:
            conns, self.conns = self.conns, []
        for sock in conns:
            try:
                sock.shutdown(socket.SHUT_RDWR)
                sock.close()
            except OSError:
                pass
        self.cuts += 1
        time.sleep(0.15)  # the accept thread is gone


@pytest.fixture
def redis(tmp_path) -> Iterator[OwnRedis]:
    server = OwnRedis(tmp_path)
    server.start()
    yield server
    server.kill()


# --- helpers ----------------------------------------------------------------------------

def spec_for(motion_seed: int, **fields) -> dict:
    """TINY_SPEC on one density (Phase 2 in rounds, the relative margin) with a Phase 1
    of its own; ``fields`` replace top-level spec fields."""
    spec = copy.deepcopy(TINY_SPEC)
    spec["motion_set"]["seed"] = motion_seed
    spec["environments"]["densities"] = ["D1"]
    return {**spec, **fields}


@functools.lru_cache(maxsize=None)
def _reference(spec_json: str) -> bytes:
    from cefsim.campaign import report_json_bytes
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    report, _ = run_campaign(parse_spec(json.loads(spec_json)))
    return report_json_bytes(report)


def reference(spec: dict) -> bytes:
    """report.json of an undisturbed in-process run of ``spec``."""
    return _reference(json.dumps(spec, sort_keys=True))


def env_for(db_url: str, broker_url: str, tmp_path, **extra) -> dict:
    return {"CEF_DATABASE_URL": db_url, "CEF_BROKER_URL": broker_url, "CEF_QUEUE": "cef-faults",
            "CEF_SHARD_MOTIONS": "8", "CEF_VISIBILITY_TIMEOUT": "2", "CEF_STALL_SECONDS": "3",
            "CEF_SWEEP_INTERVAL": "1", "CEF_SHARD_DELAY": "0.1", "CEF_HEARTBEAT_SECONDS": "0.5",
            "CEF_DATA_DIR": str(tmp_path), **extra}


class Db:
    def __init__(self, url: str):
        self.engine = create_engine(url, pool_pre_ping=True)

    def campaign(self, campaign_id: str) -> tuple[str, str]:
        with self.engine.connect() as conn:
            return tuple(conn.execute(text("SELECT status, phase FROM campaigns WHERE id = :c"), {"c": campaign_id}).one())

    def shards(self, campaign_id: str, kind: str) -> list[tuple]:
        """(scope, index, status, attempts) of a campaign's shards of one kind; Phase 1
        shards by the campaign's Phase 1 scope."""
        with self.engine.connect() as conn:
            return conn.execute(text(
                "SELECT s.scope, s.index, s.status, s.attempts FROM shards s JOIN campaigns c ON c.id = :c "
                "WHERE s.kind = :k AND (s.campaign_id = c.id OR s.scope = 'phase1/' || c.phase1_key) "
                "ORDER BY s.scope, s.index"), {"c": campaign_id, "k": kind}).all()

    def wait_for(self, what: Callable[[], bool], timeout: float = 120) -> None:
        deadline = time.monotonic() + timeout
        while not what():
            assert time.monotonic() < deadline, "timed out"
            time.sleep(0.02)

    def in_flight(self, campaign_id: str, kind: str, phase: str | None = None) -> bool:
        """The campaign is in ``phase`` (default: ``kind``) with a row of ``kind`` running
        and, where the step has several rows, some of them done (mid-step)."""
        if self.campaign(campaign_id)[1] != (phase or kind):
            return False
        states = [s for _, _, s, _ in self.shards(campaign_id, kind)]
        return "running" in states and ("done" in states or len(states) == 1)


def check_outcome(client: CefClient, db: Db, campaign_id: str, spec: dict, tmp_path) -> dict:
    status = client.wait(campaign_id, timeout=180)
    assert status["status"] == "succeeded", status
    assert client.download(campaign_id, "report.json", tmp_path / "out").read_bytes() == reference(spec)
    # Phase 2 in rounds (the relative margin, the default): SHARDS rows per density and round
    rounds = sum(d.get("margin", {}).get("rounds", 1) for d in json.loads(reference(spec))["densities"].values())
    densities = len(spec["environments"]["densities"])
    counts = {"sweep": SWEEPS, "phase1": SHARDS, "plan": densities, "phase2": rounds * SHARDS, "report": densities}
    rows = {kind: db.shards(campaign_id, kind) for kind in counts}
    for kind, n in counts.items():
        assert len(rows[kind]) == n and len({(scope, i) for scope, i, _, _ in rows[kind]}) == n  # each row once
        assert all(s == "done" for _, _, s, _ in rows[kind])
    assert status["progress"]["prepare"] == {"done": SWEEPS, "total": SWEEPS}
    assert status["progress"]["phase1"] == {"done": SHARDS, "total": SHARDS, "reused": False}
    assert status["progress"]["phase2"] == {"done": rounds * SHARDS, "total": rounds * SHARDS}
    assert status["progress"]["report"] == {"done": densities, "total": densities}
    return {kind: [a for *_, a in r] for kind, r in rows.items()}


# --- the faults -------------------------------------------------------------------------

KILLS = (("sweep", "prepare"), ("phase1", "phase1"), ("phase2", "phase2"), ("report", "phase2"))


def test_worker_sigkill_in_every_step(pg_url, redis, tmp_path):
    """kill -9 of the worker's process group while a row of each kind is running in turn
    (a motion range of the motion set's sweep, of Phase 1, of Phase 2, the density's
    report section); a new worker is started after each death. Shard results above 2 KB
    live in the file store here (``CEF_INLINE_FILE_BYTES``), so a death mid-write and
    every read of a part go through it."""
    spec = spec_for(31)
    db = Db(pg_url)
    env = env_for(pg_url, redis.url, tmp_path, CEF_INLINE_FILE_BYTES="2048")
    with LocalService(env, log_dir=tmp_path / "logs") as service, \
            CefClient(service.url) as client:
        campaign_id = client.submit(spec)["id"]
        for kind, phase in KILLS:
            db.wait_for(lambda: db.in_flight(campaign_id, kind, phase))
            LocalService.stop_process(service.workers[-1], signal.SIGKILL)
            assert db.campaign(campaign_id) == ("running", phase)
            time.sleep(2.5)  # past the visibility timeout: the new worker restores the message at start
            service.start_worker()
        attempts = check_outcome(client, db, campaign_id, spec, tmp_path)
    with db.engine.connect() as conn:
        in_store = conn.execute(text("SELECT kind, count(*) FROM shards WHERE result_path IS NOT NULL "
                                     "AND result IS NULL GROUP BY kind")).all()
    assert {kind for kind, n in in_store if n} >= {"sweep", "phase1"}, in_store
    for kind, _ in KILLS:  # the row that was running when the worker died ran again
        assert max(attempts[kind]) >= 2, (kind, attempts[kind])


def test_broker_restarted_empty(pg_url, redis, tmp_path):
    """The broker dies mid Phase 2 and comes back without its messages: the worker
    reconnects and the stalled-campaign sweep re-sends what the campaign waits for."""
    spec = spec_for(33)
    db = Db(pg_url)
    with LocalService(env_for(pg_url, redis.url, tmp_path), log_dir=tmp_path / "logs") as service, \
            CefClient(service.url) as client:
        campaign_id = client.submit(spec)["id"]
        db.wait_for(lambda: db.in_flight(campaign_id, "phase2"))
        redis.restart(down_for=1.0)
        assert db.campaign(campaign_id)[0] == "running"
        check_outcome(client, db, campaign_id, spec, tmp_path)
        assert service.workers[0].poll() is None  # the same worker, reconnected
        # Later work goes through the restarted broker too.
        second = client.submit(spec_for(34))["id"]
        check_outcome(client, db, second, spec_for(34), tmp_path)
    assert redis.restarts == 1


def test_api_restarted_then_database_briefly_unreachable(pg_url, redis, tmp_path):
    """Every process reaches PostgreSQL through a proxy. The API is killed mid Phase 1 and
    started again: the campaign goes on and the new API serves it. Then the proxy is cut
    for 4 s mid Phase 2: the worker's steps retry with back-off and the campaign completes."""
    from sqlalchemy.engine import make_url

    url = make_url(pg_url)
    proxy = Proxy((url.host, url.port or 5432))
    proxied = url.set(host="127.0.0.1", port=proxy.port).render_as_string(hide_password=False)
    spec = spec_for(35)
    db = Db(pg_url)  # the test itself looks directly
    with LocalService(env_for(proxied, redis.url, tmp_path), log_dir=tmp_path / "logs") as service, \
            CefClient(service.url) as client:
        campaign_id = client.submit(spec)["id"]
        db.wait_for(lambda: db.in_flight(campaign_id, "phase1"))
        LocalService.stop_process(service.api, signal.SIGKILL)
        with pytest.raises(Exception):
            client.status(campaign_id)
        service.start_api()
        assert client.status(campaign_id)["status"] in ("running", "succeeded")
        db.wait_for(lambda: db.in_flight(campaign_id, "phase2"))
        proxy.cut()
        time.sleep(4)
        assert db.campaign(campaign_id)[0] == "running"  # not failed while the database was away
        proxy.restore()
        attempts = check_outcome(client, db, campaign_id, spec, tmp_path)
        log = (tmp_path / "logs" / "worker-0.log").read_text()
    assert attempts["phase1"] == [1] * SHARDS  # the API's death made nothing be redone
    assert proxy.cuts == 1
    assert "Retry in" in log  # the worker did hit the outage and retried
