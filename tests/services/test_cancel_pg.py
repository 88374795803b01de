"""Cancellation and key isolation shown on real processes: ``cef-api`` and ``cef-worker``
subprocesses on Redis and a fresh PostgreSQL database, two API keys issued with
``cef-api keys create``.

- A campaign cancelled while Phase 1 runs (shards slowed by ``CEF_SHARD_DELAY``) ends
  ``cancelled``; no shard is claimed after the cancel (rows queued then stay queued, no
  attempt is added, no new rows), nothing is stored for it, and the next campaign —
  the same spec again, reusing what the cancelled one finished — succeeds with the
  in-process report.json.
- A second key gets 404 on every endpoint of ``/v1/campaigns/{campaign_id}…`` of the
  first key's campaigns (taken from the API's own OpenAPI document), and cannot cancel
  a running one.
"""

from __future__ import annotations

import copy
import secrets
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from sqlalchemy import create_engine, text

from services.client import CefClient
from services.client.api import CefError
from services.launcher import BIN, LocalService

from .conftest import REDIS, TINY_SPEC

pytestmark = pytest.mark.integration

SHARD_DELAY = 0.4  # seconds per shard: Phase 1 of 12 shards takes ≥ 5 s on one worker


def _spec(seed: int) -> dict:
    """TINY_SPEC with a motion set and Phase 1 of its own; one density, one Phase 2 round
    (every shard is slowed: Phase 2 only has to finish)."""
    spec = copy.deepcopy(TINY_SPEC)
    spec["motion_set"]["seed"] = seed
    spec["environments"]["densities"] = ["D1"]
    return {**spec, "margin": "absolute"}


def _issue_key(env: dict, name: str) -> str:
    """``cef-api keys create`` against the service's database; the secret is on stdout."""
    out = subprocess.run([sys.executable, str(BIN / "cef-api"), "keys", "create", "--name", name],
                         env=env, capture_output=True, text=True, check=True, timeout=60)
    return out.stdout.strip().splitlines()[-1]


class Rows:
    def __init__(self, url: str):
        self.engine = create_engine(url, pool_pre_ping=True)

    def campaign(self, campaign_id: str) -> tuple:
        with self.engine.connect() as conn:
            return tuple(conn.execute(text("SELECT status, phase, checksum FROM campaigns WHERE id = :c"),
                                      {"c": campaign_id}).one())

    def shards(self, campaign_id: str) -> dict[int, tuple]:
        """id → (kind, status, attempts) of every shard the campaign could run: its own and
        those of its Phase 1 scope."""
        with self.engine.connect() as conn:
            rows = conn.execute(text(
                "SELECT s.id, s.kind, s.status, s.attempts FROM shards s JOIN campaigns c ON c.id = :c "
                "WHERE s.campaign_id = c.id OR s.scope = 'phase1/' || c.phase1_key"), {"c": campaign_id}).all()
        return {r[0]: tuple(r[1:]) for r in rows}

    def files(self, campaign_id: str) -> int:
        with self.engine.connect() as conn:
            return conn.execute(text("SELECT count(*) FROM files WHERE campaign_id = :c"), {"c": campaign_id}).scalar()

    def wait_for(self, what, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while not what():
            assert time.monotonic() < deadline, "timed out"
            time.sleep(0.02)

    def dispose(self) -> None:
        self.engine.dispose()


@pytest.fixture(scope="module")
def service(own_pg_url, tmp_path_factory):
    """One cef-api and one cef-worker for the module, with two keys."""
    pg_url = own_pg_url
    tmp_path = tmp_path_factory.mktemp("cancel-pg")
    env = {"CEF_DATABASE_URL": pg_url, "CEF_BROKER_URL": REDIS, "CEF_QUEUE": f"cef-test-{secrets.token_hex(4)}",
           "CEF_SHARD_MOTIONS": "8", "CEF_SHARD_DELAY": str(SHARD_DELAY), "CEF_DATA_DIR": str(tmp_path)}
    rows = Rows(pg_url)
    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as svc:
        first, second = _issue_key(svc.env, "first"), _issue_key(svc.env, "second")
        with CefClient(svc.url, key=first) as mine, CefClient(svc.url, key=second) as theirs:
            yield svc, rows, mine, theirs
    rows.dispose()


def _phase1_mid_run(rows: Rows, campaign_id: str) -> bool:
    status, phase, _ = rows.campaign(campaign_id)
    states = [s for kind, s, _ in rows.shards(campaign_id).values() if kind == "phase1"]
    return phase == "phase1" and "done" in states and "running" in states and "queued" in states


def _endpoints(client: CefClient) -> list[tuple[str, str]]:
    """(method, path template) of every operation under /v1/campaigns/{campaign_id}."""
    paths = client._http.get("/openapi.json").json()["paths"]
    ops = [(method.upper(), path) for path, item in paths.items() if path.startswith("/v1/campaigns/{campaign_id}")
           for method in item if method in ("get", "post", "put", "patch", "delete")]
    assert {("POST", "/v1/campaigns/{campaign_id}/cancel"), ("GET", "/v1/campaigns/{campaign_id}/placement"),
            ("GET", "/v1/campaigns/{campaign_id}/files/{name}")} <= set(ops) and len(ops) >= 11, ops
    return ops


def _call(client: CefClient, method: str, template: str, campaign_id: str):
    path = template.removeprefix("/v1").replace("{campaign_id}", campaign_id).replace("{name}", "report.json")
    params = {"budget": 0.1} if path.endswith("/placement") else None
    return client._http.request(method, path, params=params)


def test_cancel_running_campaign_then_next_campaign_succeeds(service, tmp_path):
    from cefsim.campaign import report_json_bytes
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    svc, rows, mine, theirs = service
    spec = _spec(51)
    campaign_id = mine.submit(spec)["id"]
    rows.wait_for(lambda: _phase1_mid_run(rows, campaign_id))

    # Another key can neither cancel nor see the running campaign.
    with pytest.raises(CefError) as refused:
        theirs.cancel(campaign_id)
    assert refused.value.status == 404
    assert rows.campaign(campaign_id)[0] == "running"

    assert mine.cancel(campaign_id)["status"] == "cancelled"
    # A worker that checked the campaign just before the cancel claims its shard within
    # milliseconds; from here on every claim would have seen the cancel.
    time.sleep(0.3)
    seen = rows.shards(campaign_id)
    assert any(s == "queued" for _, s, _ in seen.values()), "the cancel did not land mid-run"
    # Long enough for the worker to run several more shards if it ignored the cancel.
    time.sleep(8 * SHARD_DELAY)
    rows.wait_for(lambda: all(s != "running" for _, s, _ in rows.shards(campaign_id).values()), timeout=30)
    after = rows.shards(campaign_id)
    assert after.keys() == seen.keys(), "rows were created after the cancel"
    for shard_id, (kind, status, attempts) in seen.items():
        now = after[shard_id]
        assert now[2] == attempts, (shard_id, kind, "claimed again after the cancel")
        if status == "queued":
            assert now[1] == "queued", (shard_id, kind, "ran after the cancel")
        elif status == "done":
            assert now[1] == "done"
    status = mine.status(campaign_id)
    assert status["status"] == "cancelled" and status["phase"] == "phase1"
    assert rows.campaign(campaign_id)[2] is None and rows.files(campaign_id) == 0  # nothing stored
    assert mine._http.get(f"/campaigns/{campaign_id}/files").json() == {"files": []}
    assert _call(mine, "GET", "/v1/campaigns/{campaign_id}/files/{name}", campaign_id).status_code == 409

    # The same spec again: a new campaign that runs to success, byte for byte the
    # in-process report, finishing the Phase 1 rows the cancelled one left queued.
    again = mine.wait(mine.submit(spec)["id"], timeout=240)
    assert again["status"] == "succeeded", again
    report, _ = run_campaign(parse_spec(spec))
    assert mine.download(again["id"], "report.json", tmp_path / "out").read_bytes() == report_json_bytes(report)
    assert rows.campaign(campaign_id)[0] == "cancelled" and rows.files(campaign_id) == 0


def test_a_second_key_gets_404_on_every_campaign_endpoint(service):
    svc, rows, mine, theirs = service
    finished = mine.wait(mine.submit(_spec(51))["id"], timeout=240)  # after the test above: Phase 1 reused
    assert finished["status"] == "succeeded", finished
    campaign_id = finished["id"]
    ops = _endpoints(mine)
    for method, template in ops:
        if method == "GET":
            assert _call(mine, method, template, campaign_id).status_code == 200, template  # the owner sees it
        response = _call(theirs, method, template, campaign_id)
        assert response.status_code == 404, (method, template, response.status_code)
        assert response.json()["detail"][0]["field"] == "campaign_id", (method, template)
    assert campaign_id not in [c["id"] for c in theirs.list(limit=200)["items"]]
    assert theirs.list(limit=200)["total"] == 0
    assert mine.status(campaign_id)["status"] == "succeeded"  # the other key's cancel did nothing
    # and the other way round: the second key's campaign is its own
    other = theirs.submit(_spec(53))["id"]
    for method, template in ops:
        assert _call(mine, method, template, other).status_code == 404, (method, template)
    assert theirs.cancel(other)["status"] == "cancelled"
