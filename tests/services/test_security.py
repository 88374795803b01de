"""Keys, ownership, limits, integrity and what leaves the server (in process, eager Celery)."""

from __future__ import annotations

import copy
import json
import stat

import pytest

from cefsim import spec as s
from cefsim.grid import MAX_GRID, MIN_GRID

from .conftest import KEYS, TINY_SPEC
from .test_api import _queued_campaign, spec_with

INTERNALS = ("Traceback", "/work", ".py", "sqlalchemy", "psycopg", 'File "')


def bearer(key: str) -> dict:
    return {"Authorization": f"Bearer {key}"}


def assert_no_internals(text: str) -> None:
    for word in INTERNALS:
        assert word not in text, (word, text)


# --- API keys ---------------------------------------------------------------------------

@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer nope"}, {"Authorization": "Basic dTpw"},
                                     {"Authorization": "Bearer "}, {"Authorization": "cef_x"}])
def test_missing_or_invalid_key_is_401(client, finished, headers):
    for method, path in (("GET", "/v1/campaigns"), ("GET", f"/v1/campaigns/{finished['id']}"),
                         ("POST", "/v1/campaigns"), ("GET", f"/v1/campaigns/{finished['id']}/files/report.json"),
                         ("POST", f"/v1/campaigns/{finished['id']}/cancel")):
        response = client.request(method, path, headers={"Authorization": "", **headers},
                                  json=TINY_SPEC if method == "POST" else None)
        assert response.status_code == 401, (path, response.text)
        error = response.json()["detail"][0]
        assert error["field"] == "authorization" and "Bearer" in error["allowed"]
        assert response.headers["www-authenticate"] == "Bearer"


def test_health_and_catalog_stay_open(client):
    assert client.get("/v1/healthz", headers={"Authorization": ""}).status_code == 200
    assert client.get("/v1/catalog", headers={"Authorization": ""}).status_code == 200


def test_revoked_key_is_401(client, unit_env):
    from services.auth import service as keys
    from services.database import session_scope

    with session_scope() as db_session:
        key, secret = keys.create(db_session=db_session, name="short-lived")
    assert client.get("/v1/campaigns", headers=bearer(secret)).status_code == 200
    with session_scope() as db_session:
        assert keys.revoke(db_session=db_session, key_id=key.id)
        assert not keys.revoke(db_session=db_session, key_id=key.id)
    response = client.get("/v1/campaigns", headers=bearer(secret))
    assert response.status_code == 401 and "revoked" in response.json()["detail"][0]["message"]


def test_keys_are_stored_hashed(unit_env):
    from sqlalchemy import select

    from services.auth.models import ApiKey
    from services.database import session_scope

    with session_scope() as db_session:
        stored = db_session.scalars(select(ApiKey.key_hash)).all()
    assert unit_env["key"] not in stored and all(len(h) == 64 for h in stored)


def test_a_key_sees_only_its_own_campaigns(client, finished, unit_env):
    other = bearer(unit_env["other_key"])
    base = f"/v1/campaigns/{finished['id']}"
    for path in (base, f"{base}/sdc", f"{base}/fit", f"{base}/sil", f"{base}/cef-groups", f"{base}/mitigation",
                 f"{base}/report.html", f"{base}/files", f"{base}/files/report.json",
                 f"{base}/placement?budget=0.1"):
        response = client.get(path, headers=other)
        assert response.status_code == 404, path
        assert response.json()["detail"][0]["field"] == "campaign_id"
        assert client.get(path).status_code == 200, path  # the owner still sees it
    assert client.post(f"{base}/cancel", headers=other).status_code == 404
    assert finished["id"] not in [c["id"] for c in client.get("/v1/campaigns?limit=200", headers=other).json()["items"]]
    theirs = _queued_campaign(spec_with("seed", 41), owner="other_key_id")
    assert client.get(f"/v1/campaigns/{theirs}").status_code == 404
    assert client.post(f"/v1/campaigns/{theirs}/cancel").status_code == 404
    assert client.get(f"/v1/campaigns/{theirs}", headers=other).json()["status"] == "queued"
    mine = client.get("/v1/campaigns?limit=200").json()
    assert theirs not in [c["id"] for c in mine["items"]] and mine["total"] == len(mine["items"])
    client.post(f"/v1/campaigns/{theirs}/cancel", headers=other)


def test_submitted_campaign_belongs_to_the_key(client, finished):
    from services.campaigns.models import Campaign
    from services.database import session_scope

    with session_scope() as db_session:
        assert db_session.get(Campaign, finished["id"]).owner_id == KEYS["key_id"]


def test_keys_cli(unit_env, capsys):
    from services.api.main import main

    assert main(["keys", "create", "--name", "cli-key"]) == 0
    secret = capsys.readouterr().out.strip()
    assert secret.startswith("cef_") and len(secret) > 40
    assert main(["keys", "list"]) == 0
    line = [ln for ln in capsys.readouterr().out.splitlines() if "\tcli-key\t" in ln][0]
    assert line.endswith("active") and secret not in line
    key_id = int(line.split("\t")[0])
    assert main(["keys", "revoke", str(key_id)]) == 0
    assert main(["keys", "revoke", str(key_id)]) == 1
    main(["keys", "list"])
    assert [ln for ln in capsys.readouterr().out.splitlines() if "\tcli-key\t" in ln][0].split("\t")[-1].startswith("revoked")


def test_local_key_file(tmp_path, unit_env, monkeypatch):
    """The embedded default's first start writes a 0600 key file; later starts reuse it;
    a revoked local key is not re-issued."""
    from sqlalchemy import create_engine
    from sqlalchemy.orm import Session

    from services import migrate
    from services.auth import service as keys
    from services.client.api import default_key

    url = f"sqlite:///{tmp_path / 'k.sqlite'}"
    migrate.upgrade(url)
    engine = create_engine(url)
    path = tmp_path / "api-key"
    with Session(engine) as db_session:
        assert keys.ensure_local_key(db_session=db_session, path=path) == "created"
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        secret = path.read_text().strip()
        assert keys.authenticate(db_session=db_session, secret=secret) is not None
        assert keys.ensure_local_key(db_session=db_session, path=path) == "exists"
        keys.revoke(db_session=db_session, key_id=keys.authenticate(db_session=db_session, secret=secret).id)
        db_session.commit()
        assert keys.ensure_local_key(db_session=db_session, path=path) == "stale"
    engine.dispose()
    monkeypatch.delenv("CEF_API_KEY", raising=False)
    monkeypatch.setenv("CEF_DATA_DIR", str(tmp_path))
    assert default_key() == secret
    monkeypatch.setenv("CEF_API_KEY", "from-env")
    assert default_key() == "from-env"


# --- limits -----------------------------------------------------------------------------

BOUNDS = [
    ("motion_set.poses", 1, ">= 2"), ("motion_set.poses", s.MAX_POSES + 1, f"<= {s.MAX_POSES}"),
    ("motion_set.motions", 0, ">= 1"), ("motion_set.motions", s.MAX_MOTIONS + 1, f"<= {s.MAX_MOTIONS}"),
    ("motion_set.grid", MIN_GRID - 1, f">= {MIN_GRID}"), ("motion_set.grid", MAX_GRID * 2, f"<= {MAX_GRID}"),
    ("motion_set.seed", -1, ">= 0"), ("motion_set.seed", s.MAX_SEED + 1, f"<= {s.MAX_SEED}"),
    ("environments.count", 0, ">= 1"), ("environments.count", s.MAX_ENVIRONMENTS + 1, f"<= {s.MAX_ENVIRONMENTS}"),
    ("environments.densities", ["D1"] * (s.MAX_DENSITIES + 1), str(s.MAX_DENSITIES)),
    ("environments.densities", [], "1"),
    ("environments.densities", [s.MAX_DENSITY_PERCENT + 1], str(s.MAX_DENSITY_PERCENT)),
    ("environments.seed", s.MAX_SEED + 1, f"<= {s.MAX_SEED}"),
    ("M", 0, ">= 1"), ("M", s.MAX_M + 1, f"<= {s.MAX_M}"),
    ("seed", -1, ">= 0"), ("seed", s.MAX_SEED + 1, f"<= {s.MAX_SEED}"),
    ("confidence", 0.5, "> 0.5"), ("confidence", 1.0, "< 1.0"),
    ("error_margin", 0.0, "> 0.0"), ("error_margin", 0.5, "< 0.5"),
    ("fit_raw", 0.0, "> 0.0"), ("fit_raw", 1e7, "<= 1000000"),
    ("reuse_n", 0, ">= 1"), ("reuse_n", 10**9 + 1, "<= 1000000000"),
    ("expected_p", 0.0, "> 0.0"), ("expected_p", 1.0, "< 1.0"),
    ("margin", "percent", "'relative' or 'absolute'"),
    ("max_rounds", 0, "1 to 100"), ("max_rounds", s.MAX_ROUNDS + 1, "1 to 100"),
    ("max_fi_runs", 0, f"1 to {s.MAX_FI_RUNS}"), ("max_fi_runs", s.MAX_FI_RUNS + 1, f"1 to {s.MAX_FI_RUNS}"),
]


@pytest.mark.parametrize(("path", "value", "bound"), BOUNDS, ids=[f"{p}={str(v)[:12]}" for p, v, _ in BOUNDS])
def test_every_spec_bound_is_a_422_naming_field_and_range(client, path, value, bound):
    response = client.post("/v1/campaigns", json=spec_with(path, value))
    assert response.status_code == 422, response.text
    error = response.json()["detail"][0]
    assert error["field"] == path
    assert bound in f"{error['message']} {error['allowed']}", error


def test_body_over_the_limit_is_413_without_reading_it(client):
    from services.config import get_settings

    limit = get_settings().max_body_bytes
    big = json.dumps({**TINY_SPEC, "pad": "x" * limit}).encode()
    response = client.post("/v1/campaigns", content=big, headers={"content-type": "application/json"})
    assert response.status_code == 413
    error = response.json()["detail"][0]
    assert error["field"] == "body" and str(limit) in error["allowed"] and "CEF_MAX_BODY_BYTES" in error["allowed"]

    def chunked():  # no Content-Length: read only up to the limit
        for _ in range(limit // 1024 + 2):
            yield b" " * 1024

    response = client.post("/v1/campaigns", content=chunked(), headers={"content-type": "application/json"})
    assert response.status_code == 413
    # Just under the limit still reaches validation.
    ok = json.dumps(TINY_SPEC).encode().ljust(limit - 1)
    assert client.post("/v1/campaigns", content=ok, headers={"content-type": "application/json"}).status_code != 413


def test_body_limit_middleware_reads_at_most_the_limit():
    """Pure ASGI: a chunked body is consumed only to limit + 1 bytes."""
    import asyncio

    from services.api.limits import BodyLimit

    read, sent = [], []

    async def app(scope, receive, send):  # pragma: no cover - must not be reached
        raise AssertionError("app reached")

    async def receive():
        read.append(1000)
        return {"type": "http.request", "body": b"x" * 1000, "more_body": True}  # endless body

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "method": "POST", "headers": [(b"transfer-encoding", b"chunked")]}
    asyncio.run(BodyLimit(app, 4096)(scope, receive, send))
    assert sum(read) <= 5000 and sent[0]["status"] == 413


def test_active_campaigns_per_key_are_limited_429(client, unit_env):
    from services.config import get_settings

    limit = get_settings().max_active_campaigns
    from services.campaigns import service
    from services.database import session_scope

    with session_scope() as db_session:
        active = service.count_active(db_session=db_session, owner_id=KEYS["key_id"])
    ids = [_queued_campaign(spec_with("seed", 500 + i)) for i in range(limit - active)]
    try:
        response = client.post("/v1/campaigns", json=spec_with("seed", 600))
        assert response.status_code == 429, response.text
        error = response.json()["detail"][0]
        assert error["field"] == "campaigns" and f"at most {limit}" in error["allowed"]
        assert "CEF_MAX_ACTIVE_CAMPAIGNS" in error["allowed"]
        # Another key is not affected.
        other = client.post("/v1/campaigns", json=spec_with("seed", 601), headers=bearer(unit_env["other_key"]))
        assert other.status_code == 202, other.text
    finally:
        for campaign_id in ids:
            client.post(f"/v1/campaigns/{campaign_id}/cancel")
    assert client.post("/v1/campaigns", json=spec_with("seed", 600)).status_code == 202


# --- integrity --------------------------------------------------------------------------

def test_checksum_reproduces_with_same_spec_and_changes_with_seed(client, finished):
    from services.campaigns.service import results_checksum

    assert len(finished["checksum"]) == 64
    again = client.get(client.post("/v1/campaigns", json=TINY_SPEC).headers["Location"]).json()
    assert again["status"] == "succeeded" and again["id"] != finished["id"]
    assert again["checksum"] == finished["checksum"]
    files = {name: client.get(f"/v1/campaigns/{finished['id']}/files/{name}").content for name in finished["files"]}
    assert results_checksum(files) == finished["checksum"]
    reseeded = client.get(client.post("/v1/campaigns", json=spec_with("seed", 4)).headers["Location"]).json()
    assert reseeded["status"] == "succeeded" and reseeded["checksum"] != finished["checksum"]
    assert client.get(f"/v1/campaigns/{client.post('/v1/campaigns', json=spec_with('seed', 7)).json()['id']}").json()["checksum"]


# --- what leaves the server -------------------------------------------------------------

def test_corrupted_artifact_is_a_500_without_internals(client, unit_env):
    """A finished campaign whose stored Phase 1 artifact is garbage: placement must fail
    cleanly (500, no traceback, no paths)."""
    from sqlalchemy import update

    from services.artifacts.keys import motion_set_key, phase1_key
    from services.artifacts.models import Artifact
    from services.artifacts import service as artifacts
    from services.database import session_scope
    from cefsim.spec import parse_spec

    spec = spec_with("motion_set.seed", 23)
    campaign = client.get(client.post("/v1/campaigns", json=spec).headers["Location"]).json()
    assert campaign["status"] == "succeeded"
    key = phase1_key(parse_spec(spec), motion_set_key(parse_spec(spec)))
    with session_scope() as db_session:
        db_session.execute(update(Artifact).where(Artifact.key == key).values(data=b"not an npz /work/x.py"))
    artifacts._cache.clear()
    response = client.get(f"/v1/campaigns/{campaign['id']}/placement", params={"budget": 0.1})
    assert response.status_code == 500
    assert response.json()["detail"][0]["field"] == "server"
    assert_no_internals(response.text)


def test_failing_database_call_is_a_500_without_internals(client, monkeypatch):
    from sqlalchemy.exc import OperationalError

    from services.campaigns import service

    def broken(**_kw):
        raise OperationalError("SELECT secret FROM /work/main/db.py", {}, Exception("connection refused"))

    monkeypatch.setattr(service, "page", broken)
    response = client.get("/v1/campaigns")
    assert response.status_code == 500
    assert_no_internals(response.text)


def test_failed_campaign_error_has_no_internals(client, unit_env):
    """A step that hits corrupted input fails its campaign with why, not where."""
    from sqlalchemy import update

    from cefsim.spec import parse_spec
    from services.artifacts import service as artifacts
    from services.artifacts.keys import motion_set_key
    from services.artifacts.models import Artifact
    from services.database import session_scope

    spec = spec_with("motion_set.seed", 29)
    first = client.get(client.post("/v1/campaigns", json=spec).headers["Location"]).json()
    assert first["status"] == "succeeded"
    with session_scope() as db_session:
        db_session.execute(update(Artifact).where(Artifact.key == motion_set_key(parse_spec(spec)))
                           .values(data=b"garbage at /work/main/services/x.py line 3"))
    artifacts._cache.clear()
    status = client.get(client.post("/v1/campaigns", json=spec_with("motion_set.seed", 29) | {"seed": 9}).headers["Location"]).json()
    assert status["status"] == "failed", status
    assert status["error"].startswith("internal error in ") and "worker log" in status["error"]
    assert_no_internals(status["error"])


@pytest.mark.parametrize("name", ["../../etc/passwd", "..%2F..%2Fetc%2Fpasswd", "%2e%2e%2f%2e%2e%2fetc%2fpasswd",
                                  "%2Fetc%2Fpasswd", "/etc/passwd", "..\\..\\cef.sqlite", "%00", "....//....//etc/passwd",
                                  "report.json%2F..", ".%2Freport.json"])
def test_downloads_cannot_leave_the_campaign(client, finished, name):
    response = client.get(f"/v1/campaigns/{finished['id']}/files/{name}")
    assert response.status_code == 404, (name, response.status_code)
    assert b"root:" not in response.content and b"SQLite" not in response.content
    assert_no_internals(response.text)


# --- real processes on PostgreSQL -------------------------------------------------------

@pytest.mark.integration
def test_keys_cli_and_concurrent_submissions_on_postgres(tmp_path, queue_name):
    """A fresh PostgreSQL deployment is open until `cef-api keys create`; then keys are
    required, and 8 concurrent submissions of one key get exactly CEF_MAX_ACTIVE_CAMPAIGNS
    accepted (the key's row lock), the rest 429. No worker: the campaigns stay queued."""
    import secrets
    import subprocess
    import sys
    from concurrent.futures import ThreadPoolExecutor

    import httpx
    import psycopg

    from services.launcher import BIN, LocalService

    from .conftest import PG_ADMIN, REDIS

    name = f"cef_test_keys_{secrets.token_hex(4)}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    base = PG_ADMIN.rsplit("/", 1)[0].replace("postgresql://", "postgresql+psycopg://", 1)
    env = {"CEF_DATABASE_URL": f"{base}/{name}", "CEF_BROKER_URL": REDIS, "CEF_QUEUE": queue_name,
           "CEF_DATA_DIR": str(tmp_path), "CEF_MAX_ACTIVE_CAMPAIGNS": "3"}
    try:
        service = LocalService(env, workers=0, log_dir=tmp_path / "logs")
        with service:
            url = f"{service.url}/v1"
            assert httpx.get(f"{url}/campaigns").status_code == 200  # no key yet: open
            assert not (tmp_path / "api-key").exists()  # only the embedded default issues one
            cli = [sys.executable, str(BIN / "cef-api"), "keys"]
            made = subprocess.run([*cli, "create", "--name", "alice"], env=service.env, capture_output=True,
                                  text=True, check=True)
            alice = made.stdout.strip()
            assert "shown once" in made.stderr and alice.startswith("cef_")
            assert httpx.get(f"{url}/campaigns").status_code == 401
            headers = bearer(alice)

            def submit(seed: int) -> int:
                return httpx.post(f"{url}/campaigns", json=spec_with("seed", seed), headers=headers,
                                  timeout=60).status_code

            with ThreadPoolExecutor(8) as pool:
                codes = sorted(pool.map(submit, range(8)))
            assert codes == [202] * 3 + [429] * 5, codes
            listed = subprocess.run([*cli, "list"], env=service.env, capture_output=True, text=True, check=True)
            key_id = listed.stdout.split("\t")[0]
            subprocess.run([*cli, "revoke", key_id], env=service.env, check=True, capture_output=True)
            assert httpx.get(f"{url}/campaigns", headers=headers).status_code == 401
    finally:
        with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def test_cancelled_campaign_holds_its_slot_while_its_step_runs(client):
    """Cancel stops a running step at its next boundary; until then (a live heartbeat on
    one of its rows) the campaign still counts against CEF_MAX_ACTIVE_CAMPAIGNS."""
    from datetime import timedelta

    from sqlalchemy import update

    from services.campaigns import service
    from services.campaigns.models import Shard
    from services.database import session_scope, utcnow

    from .test_api import _queued_campaign

    with session_scope() as db_session:
        before = service.count_active(db_session=db_session, owner_id=KEYS["key_id"])
    campaign_id = _queued_campaign(spec_with("seed", 700))
    with session_scope() as db_session:
        db_session.add(Shard(scope=f"phase2/{campaign_id}/D1", index=0, kind="phase2", campaign_id=campaign_id,
                             density="D1", start=0, stop=8, status="running", attempts=1, heartbeat_at=utcnow()))
    assert client.post(f"/v1/campaigns/{campaign_id}/cancel").status_code == 200

    def active() -> int:
        with session_scope() as db_session:
            return service.count_active(db_session=db_session, owner_id=KEYS["key_id"])

    assert active() == before + 1  # cancelled, but its step is still running
    with session_scope() as db_session:  # the heartbeat stops (the step ended or its worker died)
        db_session.execute(update(Shard).where(Shard.campaign_id == campaign_id)
                           .values(heartbeat_at=utcnow() - timedelta(hours=1)))
    assert active() == before
