"""What a real ``cef-api`` answers while what it depends on is down: ``/v1/healthz`` 503
naming the broker (a redis-server of our own, killed) and then the database (PostgreSQL
through a TCP proxy, cut), and a campaign submitted while the broker is down refused with
503, and so is a study (their campaigns stored as failed, not left queued with no message)."""

from __future__ import annotations

import copy

import httpx
import pytest
from sqlalchemy.engine import make_url

from services.launcher import LocalService

from .conftest import TINY_SPEC
from .test_faults import OwnRedis, Proxy

pytestmark = pytest.mark.integration



def _assert_degraded(http, *, down: str, up: str) -> None:
    """/v1/healthz answers 503 "degraded", naming the dependency that is down."""
    answer = http.get("/v1/healthz")
    assert answer.status_code == 503, answer.text
    body = answer.json()
    assert body["status"] == "degraded" and body[up] == "ok"
    assert body[down].startswith("unreachable (")

def test_healthz_and_submission_while_the_broker_then_the_database_is_down(own_pg_url, tmp_path, queue_name):
    url = make_url(own_pg_url)
    proxy = Proxy((url.host, url.port or 5432))
    proxied = url.set(host="127.0.0.1", port=proxy.port).render_as_string(hide_password=False)
    redis = OwnRedis(tmp_path)
    redis.start()
    env = {"CEF_DATABASE_URL": proxied, "CEF_BROKER_URL": redis.url, "CEF_QUEUE": queue_name,
           "CEF_DATA_DIR": str(tmp_path / "data")}
    spec = copy.deepcopy(TINY_SPEC)
    spec["motion_set"]["seed"] = 31
    try:
        with LocalService(env, workers=0, log_dir=tmp_path / "logs") as service:
            http = httpx.Client(base_url=service.url, timeout=60)
            assert http.get("/v1/healthz").json() == {"status": "ok", "database": "ok", "broker": "ok"}

            redis.kill()
            _assert_degraded(http, down="broker", up="database")

            refused = http.post("/v1/campaigns", json=spec)
            assert refused.status_code == 503, refused.text
            assert refused.json()["detail"][0]["field"] == "broker"
            listed = http.get("/v1/campaigns").json()["items"]
            assert [(c["status"], c["error"]) for c in listed] == [("failed", "broker unreachable")]
            base = {k: v for k, v in copy.deepcopy(spec).items() if k != "accelerator"}
            base["motion_set"]["seed"] = 32
            study = http.post("/v1/studies", json={"name": "down", "base": base, "axes": {"accelerator": ["A2"]}})
            assert study.status_code == 503, study.text
            assert study.json()["detail"][0]["field"] == "broker"
            assert [c["error"] for c in http.get("/v1/campaigns").json()["items"]] == ["broker unreachable"] * 2

            redis.start()
            assert http.get("/v1/healthz").status_code == 200
            proxy.cut()
            _assert_degraded(http, down="database", up="broker")

            proxy.restore()
            assert http.get("/v1/healthz").status_code == 200
            http.close()
    finally:
        if redis.proc is not None and redis.proc.poll() is None:
            redis.kill()
        redis.log.close()
