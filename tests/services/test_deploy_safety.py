"""Deployment safety (issue 15): no open API on the network, private files whatever the
umask, the active-campaign limit under concurrent POSTs on SQLite, DELETE of a finished
campaign keeping what others share, and the per-key stored-bytes quota."""

from __future__ import annotations

import copy
import os
import secrets
import stat
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import psycopg
import pytest

from services.launcher import BIN, ROOT, LocalService, free_port

from .conftest import PG_ADMIN, REDIS, TINY_SPEC


@pytest.fixture
def fresh_pg_url():
    """A PostgreSQL database of this test alone (the session's one must stay keyless)."""
    name = f"cef_test_{secrets.token_hex(4)}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    base = PG_ADMIN.rsplit("/", 1)[0].replace("postgresql://", "postgresql+psycopg://", 1)
    yield f"{base}/{name}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def _env(**settings: str) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)}
    env.pop("CEF_API_KEY", None)
    env.update(settings)
    return env


def _cef_api(env: dict, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BIN / "cef-api"), *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.integration
def test_networked_api_without_a_key_refuses_to_start(fresh_pg_url, queue_name, tmp_path):
    env = _env(CEF_DATABASE_URL=fresh_pg_url, CEF_BROKER_URL=REDIS, CEF_QUEUE=queue_name, CEF_DATA_DIR=str(tmp_path))
    port = str(free_port())
    refused = _cef_api(env, "--host", "0.0.0.0", "--port", port)
    assert refused.returncode == 2, refused.stderr
    assert "refusing to listen on 0.0.0.0 with no API key" in refused.stderr
    assert "cef-api keys create" in refused.stderr and "--first-key" in refused.stderr

    # The one-shot migrate of docker-compose.yml issues the first key, once.
    key_file = tmp_path / "keys" / "api-key"
    issued = _cef_api(env, "migrate", "--first-key", str(key_file))
    assert issued.returncode == 0 and f"issued the first API key (name admin) into {key_file}" in issued.stderr
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    secret = key_file.read_text().strip()
    again = _cef_api(env, "migrate", "--first-key", str(key_file))
    assert again.returncode == 0 and "nothing issued" in again.stderr and key_file.read_text().strip() == secret

    api = subprocess.Popen([sys.executable, str(BIN / "cef-api"), "--host", "0.0.0.0", "--port", port,
                            "--log-level", "warning"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           start_new_session=True)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while True:
            assert api.poll() is None, api.stderr.read().decode()
            try:
                if httpx.get(f"{url}/v1/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline
            time.sleep(0.2)
        assert httpx.get(f"{url}/v1/campaigns").status_code == 401
        assert httpx.get(f"{url}/v1/campaigns", headers={"Authorization": f"Bearer {secret}"}).status_code == 200
    finally:
        LocalService.stop_process(api)


@pytest.mark.integration
def test_files_are_private_whatever_the_umask(tmp_path):
    """With umask 000 the embedded default's data dir is 0700 and every file in it 0600:
    database (and its WAL files), broker database (after a message), migration lock, key."""
    data = tmp_path / "data"
    script = (
        "import os; os.umask(0)\n"
        "from services.api.main import main, local_key\n"
        "assert main(['migrate']) == 0\n"
        "local_key()\n"
        "from services.worker.app import enqueue_start\n"
        "enqueue_start('0' * 32)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], env=_env(CEF_DATA_DIR=str(data), CEF_DATABASE_URL="",
                                                                   CEF_BROKER_URL=""),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert stat.S_IMODE(data.stat().st_mode) == 0o700
    names = sorted(p.name for p in data.iterdir())
    assert {"cef.sqlite", "broker.sqlite", "api-key", "cef.sqlite.migrate-lock"} <= set(names), names
    assert {"cef.sqlite-wal", "broker.sqlite-wal"} & set(names), names  # WAL files exist and are checked too
    modes = {name: stat.S_IMODE((data / name).stat().st_mode) for name in names}
    assert set(modes.values()) == {0o600}, modes

    # An existing data dir of ours left world-readable by an older version is tightened.
    os.chmod(data, 0o755)
    os.chmod(data / "cef.sqlite", 0o644)
    again = subprocess.run([sys.executable, "-c", "from services.api.main import main; main(['migrate'])"],
                           env=_env(CEF_DATA_DIR=str(data), CEF_DATABASE_URL="", CEF_BROKER_URL=""),
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    assert stat.S_IMODE(data.stat().st_mode) == 0o700
    assert stat.S_IMODE((data / "cef.sqlite").stat().st_mode) == 0o600


@pytest.mark.integration
def test_active_limit_holds_under_concurrent_posts_on_sqlite(tmp_path, monkeypatch):
    """Twelve POSTs at once against a real cef-api on the embedded default (no worker, so
    everything stays queued): exactly CEF_MAX_ACTIVE_CAMPAIGNS=4 are accepted."""
    monkeypatch.setenv("CEF_DATA_DIR", str(tmp_path))
    env = {"CEF_DATA_DIR": str(tmp_path), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "", "CEF_MAX_ACTIVE_CAMPAIGNS": "4"}
    with LocalService(env, workers=0, log_dir=tmp_path / "logs") as service:
        key = (tmp_path / "api-key").read_text().strip()
        specs = []
        for i in range(12):
            spec = copy.deepcopy(TINY_SPEC)
            spec["motion_set"]["seed"] = 100 + i
            specs.append(spec)
        with httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {key}"}, timeout=120) as http, \
                ThreadPoolExecutor(12) as pool:
            codes = sorted(pool.map(lambda spec: http.post("/v1/campaigns", json=spec).status_code, specs))
            listed = http.get("/v1/campaigns").json()
    assert codes == [202] * 4 + [429] * 8, codes
    assert listed["total"] == 4 and {c["status"] for c in listed["items"]} == {"queued"}


def _artifact_keys() -> set[str]:
    from sqlalchemy import select

    from services.artifacts.models import Artifact
    from services.database import session_scope

    with session_scope() as db_session:
        return set(db_session.scalars(select(Artifact.key)))


def _shard_owners(scope_prefix: str) -> set[str]:
    from sqlalchemy import select

    from services.campaigns.models import Shard
    from services.database import session_scope

    with session_scope() as db_session:
        return set(db_session.scalars(select(Shard.campaign_id).where(Shard.scope.startswith(scope_prefix))))


def test_delete_removes_only_what_no_other_campaign_uses(client, finished, unit_env):
    """Two campaigns share a motion set and Phase 1 (the second reuses them); deleting the
    first keeps them (its shared shard rows pass to the second) and removes its own Phase 2
    plans and counts; deleting the second then removes the motion set and Phase 1 too.
    Environments TINY_SPEC's finished campaign also uses stay throughout."""
    from cefsim.spec import parse_spec
    from cefsim.store import environments_key
    from services.artifacts import keys
    from services.campaigns import service as campaigns
    from services.database import session_scope

    first_spec = copy.deepcopy(TINY_SPEC)
    first_spec["motion_set"]["seed"] = 21  # nothing stored yet
    second_spec = copy.deepcopy(first_spec)
    second_spec["environments"] = {"densities": ["D3"], "count": 15, "seed": 5}
    first = client.post("/v1/campaigns", json=first_spec).json()
    second = client.post("/v1/campaigns", json=second_spec).json()
    assert first["status"] == second["status"] == "succeeded"
    assert second["progress"]["phase1"]["reused"] is True
    parsed = parse_spec(first_spec)
    ms = keys.motion_set_key(parsed)
    shared = {ms, keys.roadmap_key(ms), keys.image_key(parsed, ms), keys.phase1_key(parsed, ms)}
    first_only = {keys.plan_key(parsed, d) for d in ("D1", "D2")}  # its counts stay in its Phase 2 shard rows
    tiny_envs = (campaigns.artifact_keys(parse_spec(TINY_SPEC).canonical(), "tiny")
                 & campaigns.artifact_keys(parsed.canonical(), parsed.digest()))
    assert tiny_envs == {environments_key("jaco2", 16, d, 20, 2) for d in ("D1", "D2")}
    stored = _artifact_keys()
    assert shared | first_only | tiny_envs <= stored
    with session_scope() as db_session:
        owner_bytes = campaigns.stored_bytes(db_session=db_session, owner_id=unit_env["key_id"])

    response = client.delete(f"/v1/campaigns/{first['id']}")
    assert response.status_code == 204, response.text
    assert client.get(f"/v1/campaigns/{first['id']}").status_code == 404
    assert client.delete(f"/v1/campaigns/{first['id']}").status_code == 404
    left = _artifact_keys()
    assert shared | tiny_envs <= left and not first_only & left
    assert _shard_owners(campaigns.phase1_scope(keys.phase1_key(parsed, ms))) == {second["id"]}
    assert _shard_owners(campaigns.sweep_scope(ms)) == {second["id"]}
    # The survivor still serves its results; the owner's stored bytes went down.
    assert client.get(f"/v1/campaigns/{second['id']}/files/report.json").status_code == 200
    with session_scope() as db_session:
        assert campaigns.stored_bytes(db_session=db_session, owner_id=unit_env["key_id"]) < owner_bytes

    assert client.delete(f"/v1/campaigns/{second['id']}").status_code == 204
    left = _artifact_keys()
    assert not shared & left and tiny_envs <= left
    assert _shard_owners(campaigns.phase1_scope(keys.phase1_key(parsed, ms))) == set()
    assert client.get(f"/v1/campaigns/{finished['id']}/files/report.json").status_code == 200


def test_delete_refuses_an_active_campaign(client, unit_env):
    """409 for a queued campaign (eager Celery off: the POST only queues it); cancelled, it goes."""
    from services.auth import service as keys
    from services.database import session_scope
    from services.worker.app import celery_app

    with session_scope() as db_session:
        secret = keys.create(db_session=db_session, name="delete-active")[1]
    headers = {"Authorization": f"Bearer {secret}"}
    celery_app.conf.task_always_eager = False
    try:
        queued = client.post("/v1/campaigns", json=TINY_SPEC, headers=headers).json()
    finally:
        celery_app.conf.task_always_eager = True
    assert queued["status"] == "queued"
    refused = client.delete(f"/v1/campaigns/{queued['id']}", headers=headers)
    assert refused.status_code == 409
    assert refused.json()["detail"][0]["field"] == "campaign_id" and "queued" in refused.json()["detail"][0]["message"]
    assert client.post(f"/v1/campaigns/{queued['id']}/cancel", headers=headers).status_code == 200
    assert client.delete(f"/v1/campaigns/{queued['id']}", headers=headers).status_code == 204
    # Another key cannot delete (or see) this key's campaigns.
    assert client.delete(f"/v1/campaigns/{queued['id']}").status_code == 404


def test_stored_bytes_quota_refuses_new_campaigns(client, finished, unit_env):
    """The unit key stores the finished campaign's files and shards; a quota at that size
    refuses a new campaign with 403 naming the setting; a quota with room for what is
    stored, what its queued and running campaigns are predicted to store and the new
    campaign's prediction admits it (services/api/admission.py)."""
    from sqlalchemy import text

    from services.api.main import app
    from services.config import get_settings
    from services.database import session_scope

    with session_scope() as db_session:
        files = db_session.execute(text(
            "SELECT coalesce(sum(f.size), 0) FROM files f JOIN campaigns c ON c.id = f.campaign_id "
            "WHERE c.owner_id = :k"), {"k": unit_env["key_id"]}).scalar()
        shards = db_session.execute(text(
            "SELECT coalesce(sum(length(s.result)), 0) FROM shards s JOIN campaigns c ON c.id = s.campaign_id "
            "WHERE c.owner_id = :k"), {"k": unit_env["key_id"]}).scalar()
    stored = int(files) + int(shards)
    assert files > 0 and stored > 0

    def quota(limit: int):
        return lambda: get_settings().model_copy(update={"max_stored_bytes_per_key": limit})

    spec = copy.deepcopy(TINY_SPEC)
    spec["environments"]["count"] = 21  # not submitted before
    total = client.get("/v1/campaigns").json()["total"]
    try:
        app.dependency_overrides[get_settings] = quota(stored)
        refused = client.post("/v1/campaigns", json=spec)
        assert refused.status_code == 403, refused.text
        detail = refused.json()["detail"][0]
        assert detail["field"] == "stored_bytes" and f"{stored:,} bytes" in detail["message"]
        assert "CEF_MAX_STORED_BYTES_PER_KEY" in detail["allowed"] and "cef delete" in detail["allowed"]
        assert client.get("/v1/campaigns").json()["total"] == total  # nothing was created
        app.dependency_overrides[get_settings] = quota(stored + 2**40)
        admitted = client.post("/v1/campaigns", json=spec)
        assert admitted.status_code == 202, admitted.text
    finally:
        app.dependency_overrides.pop(get_settings, None)
    # Clean up: the next tests count this key's campaigns and bytes.
    assert client.delete(f"/v1/campaigns/{admitted.json()['id']}").status_code == 204


def test_compose_issues_the_first_key_and_binds_the_network():
    """docker-compose.yml: the one-shot migrate issues the first key; the API listens on 0.0.0.0."""
    compose = (Path(ROOT) / "docker-compose.yml").read_text()
    assert '"cef-api", "migrate", "--first-key", "/keys/api-key"' in compose
    assert '"cef-api", "--host", "0.0.0.0"' in compose
