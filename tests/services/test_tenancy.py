"""Issue 29: no request can cross a tenant (in process, eager Celery on the unit SQLite
database, unless marked integration).

- Every route that takes an id, found in the app's router (a new route is walked without
  anyone adding it here), answers 404 to another key's ids.
- A robot named inside a spec (campaign, dry run, study base or axes) is resolved
  through the caller's tenancy, never through cefsim's process-wide robot cache.
- Studies pass the same admission as campaigns: rate, active limit, stored-bytes and
  CPU-seconds quotas; the active limit holds under 20 concurrent submissions on SQLite
  and PostgreSQL (real cef-api processes).
"""

from __future__ import annotations

import copy

import pytest
from starlette.routing import compile_path

from tests.cefsim.robot_files import arm_urdf, mesh_files, zip_bytes

from .conftest import TINY_SPEC
from .test_api import spec_with


def bearer(key: str) -> dict:
    return {"Authorization": f"Bearer {key}"}


def new_key(name: str) -> tuple[int, str]:
    """A fresh key of its own (its counts start at zero)."""
    from services.auth import service as keys
    from services.database import session_scope

    with session_scope() as db_session:
        key, secret = keys.create(db_session=db_session, name=name)
        return key.id, secret


def robot_zip(width: float) -> bytes:
    """The test arm with a base box ``width`` wide: another content, another robot id."""
    urdf = arm_urdf(base_geometry=f'<box size="{width} 0.2 0.1"/>')
    return zip_bytes({"arm/arm.urdf": urdf.encode(), **{f"arm/{k}": v for k, v in mesh_files().items()}})


def upload(client, data: bytes, headers: dict | None = None) -> dict:
    response = client.post("/v1/robots", files={"file": ("arm.zip", data, "application/octet-stream")},
                           headers=headers or {})
    assert response.status_code == 201, response.text
    return response.json()


def study_of(spec: dict, name: str = "tenancy", axes: dict | None = None) -> dict:
    base = copy.deepcopy(spec)
    mode = base.pop("mode", "cef-aware")
    return {"name": name, "base": base, "axes": axes or {"mode": [mode]}}


@pytest.fixture
def nothing_runs(monkeypatch):
    """Admitted campaigns stay queued: no task is sent (the eager worker would run them
    inside the POST). Returns the ids that would have been sent."""
    from services.api.routes import campaigns, studies

    sent: list[str] = []
    monkeypatch.setattr(campaigns, "enqueue_start", sent.append)
    monkeypatch.setattr(studies, "enqueue_start", sent.append)
    return sent


def cancel_all(client, ids, headers=None) -> None:
    for campaign_id in ids:
        client.post(f"/v1/campaigns/{campaign_id}/cancel", headers=headers or {})


# --- 1. every id a route takes ---------------------------------------------------------

@pytest.fixture(scope="module")
def a_records(client, finished) -> dict[str, str]:
    """A's ids: a succeeded campaign, a succeeded study (reusing it), an uploaded robot."""
    study = client.post("/v1/studies", json=study_of(TINY_SPEC, "a-study"))
    assert study.status_code == 202, study.text
    assert client.get(f"/v1/studies/{study.json()['id']}").json()["status"] == "succeeded"
    robot = upload(client, robot_zip(0.22))
    return {"campaign_id": finished["id"], "study_id": study.json()["id"], "robot_id": robot["id"],
            "name": "report.json"}


def _depends_on_the_caller(route) -> bool:
    from services.api.deps import _caller

    def walk(dependant) -> bool:
        return any(d.call is _caller or walk(d) for d in dependant.dependencies)

    dependant = getattr(route, "dependant", None)
    return dependant is not None and walk(dependant)


def id_routes() -> list[tuple[str, str, list[str]]]:
    """``(method, path template, path parameters)`` of every route of the app with path
    parameters, from its router."""
    from services.api.main import all_routes, app

    found = []
    for route in all_routes(app):
        params = list(compile_path(route.path)[2])
        if not params:
            continue
        for method in sorted((route.methods or set()) - {"HEAD"}):
            found.append((method, route.path, params, _depends_on_the_caller(route)))
    return found


def test_the_walk_sees_every_kind_of_id():
    from services.api.tenancy import ID_PARAMS

    walked = {(m, p) for m, p, _, tenant in id_routes() if tenant}
    assert ("GET", "/v1/campaigns/{campaign_id}/files/{name}") in walked
    assert ("DELETE", "/v1/campaigns/{campaign_id}") in walked
    assert ("GET", "/v1/studies/{study_id}/report.html") in walked
    assert ("GET", "/v1/robots/{robot_id}") in walked
    assert len(walked) >= 18
    for method, path, params, tenant in id_routes():
        if not tenant:  # open routes (the dashboard's files) take no tenant's id
            assert not set(params) & {"campaign_id", "study_id", "robot_id"}, (method, path)
        else:
            unknown = set(params) - set(ID_PARAMS)
            assert not unknown, f"{method} {path}: resolve {unknown} in services/api/tenancy.py and name it in ID_PARAMS"


def test_every_route_with_an_id_is_404_for_another_key(client, a_records, unit_env):
    other = bearer(unit_env["other_key"])
    checked = 0
    for method, template, params, tenant in id_routes():
        if not tenant:
            continue
        path = template.format(**{p: a_records[p] for p in params})
        response = client.request(method, path, headers=other, params={"budget": "0.1"} if "placement" in path else None)
        assert response.status_code == 404, (method, path, response.status_code, response.text)
        detail = response.json()["detail"][0]
        assert detail["field"] in params, (method, path, detail)
        assert a_records[detail["field"]] not in (detail["allowed"] or ""), detail
        checked += 1
    assert checked >= 18
    # Nothing of A's was touched, and A still sees everything.
    for method, template, params, tenant in id_routes():
        if tenant and method == "GET":
            path = template.format(**{p: a_records[p] for p in params})
            response = client.get(path, params={"budget": "0.1"} if "placement" in path else None)
            assert response.status_code == 200, (path, response.text)


# --- 1. robots named inside a spec -------------------------------------------------------

def test_another_keys_robot_in_a_spec_is_404_even_after_its_owner_used_it(client, unit_env, nothing_runs):
    """B names the id of a robot A uploaded (and used once, which loads it into cefsim's
    process-wide cache): a campaign, a dry run and a study — base or axes — are all 404,
    like any unknown id, and nothing is stored."""
    from .test_admission import row_counts

    other = bearer(unit_env["other_key"])
    robot = upload(client, robot_zip(0.23))["id"]
    spec = {**spec_with("environments.densities", ["D1"]), "robot": robot}
    used = client.post("/v1/campaigns", params={"dry_run": "true"}, json=spec)
    assert used.status_code == 200, used.text  # A's dry run: the robot is now loaded in this process
    before = row_counts()
    for field, call in (
        ("robot", lambda: client.post("/v1/campaigns", json=spec, headers=other)),
        ("robot", lambda: client.post("/v1/campaigns", params={"dry_run": "true"}, json=spec, headers=other)),
        ("base.robot", lambda: client.post("/v1/studies", json=study_of(spec), headers=other)),
        ("axes.robot", lambda: client.post("/v1/studies", json=study_of(spec_with("environments.densities", ["D1"]),
                                                                         axes={"robot": ["jaco2", robot]}),
                                           headers=other)),
        ("robot", lambda: client.post("/v1/campaigns", json={**spec, "robot": "urdf-000000000000"})),
    ):
        response = call()
        assert response.status_code == 404, (field, response.text)
        assert response.json()["detail"][0]["field"] == field
    assert row_counts() == before and nothing_runs == []


def test_a_study_on_a_robot_just_uploaded_is_admitted(client, nothing_runs, monkeypatch):
    """A's own upload, never used in this process before: the study is admitted (it was a
    422 "unknown robot id": studies found robots only in cefsim's process-wide cache)."""
    import cefsim.robots

    from services.robots import service as robots

    # As in a fresh API process: no upload resolver installed yet, nothing cached.
    monkeypatch.setattr(cefsim.robots, "_resolvers", [])
    monkeypatch.setattr(robots, "_installed", False)
    robot = upload(client, robot_zip(0.24))["id"]
    spec = {**spec_with("environments.densities", ["D1"]), "robot": robot}
    response = client.post("/v1/studies", json=study_of(spec))
    assert response.status_code == 202, response.text
    (point,) = response.json()["campaigns"]
    assert nothing_runs == [point["campaign_id"]]
    assert client.get(f"/v1/campaigns/{point['campaign_id']}").json()["spec"]["robot"] == robot
    cancel_all(client, nothing_runs)


# --- 2. studies pass the campaigns' admission --------------------------------------------

@pytest.fixture
def settings_with(client):
    from services.api.main import app
    from services.config import get_settings

    def override(**values):
        changed = get_settings().model_copy(update=values)
        app.dependency_overrides[get_settings] = lambda: changed
        return changed

    yield override
    app.dependency_overrides.pop(get_settings, None)


def two_point_study(seed: int) -> dict:
    return study_of(spec_with("seed", seed), f"two-{seed}", axes={"mode": ["cef-aware", "uniform"]})


def predicted_stored(client, headers, spec: dict) -> int:
    return client.post("/v1/campaigns", params={"dry_run": "true"}, json=spec, headers=headers).json()["estimate"]["stored_bytes"]


def test_a_study_over_the_stored_bytes_quota_is_403_as_its_campaigns_are(client, settings_with, nothing_runs):
    _, secret = new_key("quota")
    headers = bearer(secret)
    study = two_point_study(1201)
    from cefsim.study import expand_study

    specs = [c.spec.canonical() for c in expand_study(study).campaigns]
    first, second = (predicted_stored(client, headers, spec) for spec in specs)
    # Room for one of the two campaigns: the first alone passes, both at once do not.
    settings_with(max_stored_bytes_per_key=first + second - 1)
    response = client.post("/v1/studies", json=study, headers=headers)
    assert response.status_code == 403, response.text
    detail = response.json()["detail"][0]
    assert detail["field"] == "stored_bytes" and "CEF_MAX_STORED_BYTES_PER_KEY" in detail["allowed"]
    assert nothing_runs == [] and client.get("/v1/studies", headers=headers).json()["total"] == 0
    one = client.post("/v1/campaigns", json=specs[0], headers=headers)
    assert one.status_code == 202, one.text
    two = client.post("/v1/campaigns", json=specs[1], headers=headers)
    assert two.status_code == 403 and two.json()["detail"][0]["field"] == "stored_bytes"
    cancel_all(client, nothing_runs, headers)


def test_a_study_counts_against_the_active_campaign_limit(client, settings_with, nothing_runs):
    _, secret = new_key("active")
    headers = bearer(secret)
    settings_with(max_active_campaigns=3)
    assert client.post("/v1/campaigns", json=spec_with("seed", 1300), headers=headers).status_code == 202
    assert client.post("/v1/studies", json=two_point_study(1301), headers=headers).status_code == 202  # 3 active
    refused = client.post("/v1/studies", json=two_point_study(1302), headers=headers)
    assert refused.status_code == 429, refused.text
    detail = refused.json()["detail"][0]
    assert detail["field"] == "campaigns" and "CEF_MAX_ACTIVE_CAMPAIGNS" in detail["allowed"]
    assert refused.headers["retry-after"]
    assert client.post("/v1/campaigns", json=spec_with("seed", 1303), headers=headers).status_code == 429
    # A study needing more new campaigns than the limit can never pass: 422 saying so.
    cancel_all(client, nothing_runs, headers)
    big = study_of(spec_with("seed", 1304), "big", axes={"mode": ["cef-aware", "uniform"], "seed": [1, 2]})
    too_big = client.post("/v1/studies", json=big, headers=headers)
    assert too_big.status_code == 422 and too_big.json()["detail"][0]["field"] == "campaigns", too_big.text
    # A study reusing the key's active campaign adds nothing to the count.
    sent = len(nothing_runs)
    again = client.post("/v1/campaigns", json=spec_with("seed", 1305), headers=headers)
    assert again.status_code == 202
    settings_with(max_active_campaigns=1)
    reuse = client.post("/v1/studies", json=study_of(spec_with("seed", 1305)), headers=headers)
    assert reuse.status_code == 202, reuse.text
    assert reuse.json()["campaigns"][0]["reused"] is True and len(nothing_runs) == sent + 1
    cancel_all(client, nothing_runs, headers)


def test_the_cpu_seconds_quota_counts_campaigns_in_flight(client, settings_with, nothing_runs):
    _, secret = new_key("cpu")
    headers = bearer(secret)
    spec = spec_with("seed", 1400)
    cpu = client.post("/v1/campaigns", params={"dry_run": "true"}, json=spec, headers=headers).json()["estimate"]["cpu_seconds"]
    settings_with(max_cpu_seconds_per_key=cpu * 1.5)
    assert client.post("/v1/campaigns", json=spec, headers=headers).status_code == 202
    for call in (lambda: client.post("/v1/campaigns", json=spec_with("seed", 1401), headers=headers),
                 lambda: client.post("/v1/studies", json=study_of(spec_with("seed", 1402)), headers=headers)):
        refused = call()
        assert refused.status_code == 403, refused.text
        detail = refused.json()["detail"][0]
        assert detail["field"] == "cpu_seconds_per_key" and "CEF_MAX_CPU_SECONDS_PER_KEY" in detail["allowed"]
    cancel_all(client, nothing_runs, headers)  # cancelled campaigns no longer count
    assert client.post("/v1/campaigns", json=spec_with("seed", 1403), headers=headers).status_code == 202
    cancel_all(client, nothing_runs, headers)


def test_submissions_per_minute_are_limited_for_campaigns_and_studies(client, settings_with, nothing_runs):
    _, secret = new_key("rate")
    headers = bearer(secret)
    settings_with(max_submissions_per_minute=3, max_active_campaigns=10)
    assert client.post("/v1/campaigns", json=spec_with("seed", 1500), headers=headers).status_code == 202
    assert client.post("/v1/studies", json=two_point_study(1501), headers=headers).status_code == 202  # one submission
    assert client.post("/v1/campaigns", json=spec_with("seed", 1502), headers=headers).status_code == 202
    for call in (lambda: client.post("/v1/campaigns", json=spec_with("seed", 1503), headers=headers),
                 lambda: client.post("/v1/studies", json=two_point_study(1504), headers=headers)):
        refused = call()
        assert refused.status_code == 429, refused.text
        detail = refused.json()["detail"][0]
        assert detail["field"] == "submissions" and "CEF_MAX_SUBMISSIONS_PER_MINUTE" in detail["allowed"]
        assert refused.headers["retry-after"] == "60"
    cancel_all(client, nothing_runs, headers)


# --- 2. the active limit under concurrency -----------------------------------------------

def _race(service_env: dict, tmp_path, key_for) -> list[int]:
    """20 concurrent submissions of one key (10 campaigns, 10 one-campaign studies) to a
    real cef-api with CEF_MAX_ACTIVE_CAMPAIGNS=4; their status codes."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    import httpx

    from services.launcher import LocalService

    env = {**service_env, "CEF_MAX_ACTIVE_CAMPAIGNS": "4", "CEF_DATA_DIR": str(tmp_path / "data")}
    with LocalService(env, workers=0, log_dir=tmp_path / "logs") as service:
        headers = bearer(key_for(service))
        barrier = threading.Barrier(20)

        def submit(i: int) -> int:
            if i % 2:
                path, body = "/v1/studies", study_of(spec_with("seed", 2000 + i), f"race-{i}")
            else:
                path, body = "/v1/campaigns", spec_with("seed", 2000 + i)
            with httpx.Client(base_url=service.url, headers=headers, timeout=120) as http:
                barrier.wait()
                return http.post(path, json=body).status_code

        with ThreadPoolExecutor(20) as pool:
            codes = sorted(pool.map(submit, range(20)))
        with httpx.Client(base_url=service.url, headers=headers, timeout=60) as http:
            listed = http.get("/v1/campaigns", params={"limit": 200}).json()
        assert listed["total"] == 4, listed["total"]
    return codes


@pytest.mark.integration
def test_twenty_concurrent_submissions_admit_exactly_four_on_sqlite(tmp_path):
    """The embedded default (SQLite file, SQLite broker, its local key)."""
    codes = _race({}, tmp_path, lambda service: (tmp_path / "data" / "api-key").read_text().strip())
    assert codes == [202] * 4 + [429] * 16, codes


@pytest.mark.integration
def test_twenty_concurrent_submissions_admit_exactly_four_on_postgres(tmp_path, own_pg_url, queue_name):
    import subprocess
    import sys

    from services.launcher import BIN

    from .conftest import REDIS

    def key_for(service) -> str:
        made = subprocess.run([sys.executable, str(BIN / "cef-api"), "keys", "create", "--name", "race"],
                              env=service.env, capture_output=True, text=True, check=True)
        return made.stdout.strip()

    env = {"CEF_DATABASE_URL": own_pg_url, "CEF_BROKER_URL": REDIS, "CEF_QUEUE": queue_name}
    codes = _race(env, tmp_path, key_for)
    assert codes == [202] * 4 + [429] * 16, codes


# --- 3. metrics labels are a fixed set ---------------------------------------------------

def _series(client) -> set[tuple[str, tuple]]:
    from prometheus_client.parser import text_string_to_metric_families

    text = client.get("/metrics").text
    return {(s.name, tuple(sorted(s.labels.items()))) for f in text_string_to_metric_families(text) for s in f.samples
            if s.name.startswith("cef_http_")}


HTTP_METHODS = {"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"}


def test_made_up_methods_and_raw_paths_add_no_metric_series(client, finished):
    for method in ("PROBE", "XYZ1", "PROBE"):
        assert client.request(method, "/v1/campaigns").status_code < 500
    for path in (f"/v1/campaigns/{finished['id']}", "/v1/campaigns/not-an-id", "/v1/campaigns/x/files/../../etc",
                 "/no/such/path/abc123", "/dashboard/nope.js"):
        client.get(path)
    _series(client)  # the scrape's own series
    before = _series(client)
    for method in ("PROBE", "XYZ2", "FOO", "BREW"):
        client.request(method, "/v1/campaigns")
    for i in range(5):
        client.get(f"/v1/campaigns/{finished['id']}x{i}")
        client.get(f"/random/{i}")
        client.get(f"/dashboard/nope{i}.js")
    after = _series(client)
    assert after == before, after - before  # same series, only their values moved
    methods = {dict(labels)["method"] for _, labels in after}
    routes = {dict(labels)["route"] for _, labels in after}
    assert "other" in methods and methods <= HTTP_METHODS | {"other"}, methods
    from fastapi.routing import iter_route_contexts

    from services.api.main import app

    # (The registry is the process's: other tests' throwaway apps add their own templates.)
    templates = {r.path for r in iter_route_contexts(app.routes)} | {"unmatched"}
    assert {"/v1/campaigns", "/v1/campaigns/{campaign_id}", "/dashboard/{name}", "unmatched"} <= routes & templates
    assert not any("/random/" in route or "/no/such" in route or "nope" in route for route in routes), routes
    assert "/v1/campaigns/{campaign_id}" in routes and "/dashboard/{name}" in routes
    assert not any(finished["id"] in route or "abc123" in route for route in routes)
    from services.observability import HTTP_METHODS as label_methods

    assert label_methods == HTTP_METHODS


# --- 4. headers, docs, file modes --------------------------------------------------------

HTML_HEADERS = ("content-security-policy", "x-content-type-options", "referrer-policy")


def assert_html_headers(response) -> str:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/html")
    for name in HTML_HEADERS:
        assert response.headers.get(name), (name, dict(response.headers))
    assert response.headers["x-content-type-options"] == "nosniff"
    return response.headers["content-security-policy"]


def test_every_html_response_has_the_security_headers(client, finished, a_records):
    csp = assert_html_headers(client.get(f"/v1/campaigns/{finished['id']}/report.html"))
    from services.api.headers import REPORT_CSP

    assert csp == REPORT_CSP
    assert "script-src" not in csp and "default-src 'none'" in csp and "sandbox" in csp
    # What the report needs is allowed: its inline <style> and the figures' style attributes.
    html = client.get(f"/v1/campaigns/{finished['id']}/report.html").text
    assert "<style>" in html and "<svg" in html and "<script" not in html
    assert "style-src 'unsafe-inline'" in csp
    assert assert_html_headers(client.get(f"/v1/studies/{a_records['study_id']}/report.html")) == REPORT_CSP
    dashboard = assert_html_headers(client.get("/"))
    assert "script-src 'self'" in dashboard  # the page's own policy is kept
    # JSON, CSV and downloads: nosniff too.
    for path in ("/v1/campaigns", f"/v1/campaigns/{finished['id']}/files/report.json", "/v1/nothing"):
        assert client.get(path).headers["x-content-type-options"] == "nosniff", path


def test_api_docs_are_off_unless_asked_for(client, monkeypatch):
    for path in ("/docs", "/redoc", "/docs/oauth2-redirect"):
        assert client.get(path).status_code == 404, path
    assert client.get("/v1/openapi.json").status_code == 200

    from fastapi.testclient import TestClient

    from services.api import main
    from services.api.headers import DOCS_CSP
    from services.config import get_settings

    docs_on = get_settings().model_copy(update={"api_docs": True})
    monkeypatch.setattr(main, "get_settings", lambda: docs_on)
    with TestClient(main.create_app()) as docs_client:
        for path in ("/docs", "/redoc"):
            assert assert_html_headers(docs_client.get(path)) == DOCS_CSP


def test_the_file_store_is_private_whatever_the_umask(unit_env, tmp_path, monkeypatch):
    import os
    import stat

    import numpy as np

    from services.artifacts import service as artifacts
    from services.campaigns import files
    from services.config import get_settings
    from services.robots import service as robots
    from services.worker import pipeline

    root = tmp_path / "store"
    settings = get_settings().model_copy(update={"file_dir": root, "inline_file_bytes": 0})
    for module in (files, artifacts, pipeline):
        monkeypatch.setattr(module, "get_settings", lambda: settings)
    monkeypatch.setenv("CEFSIM_ROBOT_DIR", str(tmp_path / "robots"))
    old = os.umask(0o022)
    try:
        files.store_shard_result(7, b"part")
        pipeline._stored_file("c" * 32, "report.html", lambda f: f.write(b"x" * 10), {}, {})

        class Blob:
            def to_bytes(self):
                return np.arange(4).tobytes()

        artifacts._blob("some/key", Blob(), to_file=True)

        class Row:
            robot_id, end_link, data = "urdf-abcdefabcdef", "hand", b"PK\x03\x04zip"

        monkeypatch.setattr(robots, "get", lambda **_kw: Row)
        assert robots.materialize(db_session=None, robot_id=Row.robot_id)
    finally:
        os.umask(old)
    seen = 0
    for top in (root, tmp_path / "robots"):
        for path in top.rglob("*"):
            mode = stat.S_IMODE(path.stat().st_mode)
            assert mode == (0o700 if path.is_dir() else 0o600), (path, oct(mode))
            seen += 1
    assert seen >= 9  # shards/, a campaign's folder, artifacts/, a robot's folder and their files


def test_service_processes_run_with_a_private_umask(monkeypatch):
    import os

    from services.config import SERVICE_UMASK, private_umask

    old = os.umask(0o022)
    try:
        private_umask()
        assert os.umask(0o022) == SERVICE_UMASK == 0o077
    finally:
        os.umask(old)


@pytest.mark.integration
def test_a_real_api_keeps_what_it_writes_private(tmp_path):
    """cef-api and cef-worker under umask 000: an upload's materialized and unpacked files
    (written by cefsim too, in the worker: the API no longer materializes uploads, it
    reads their stored facts) and the bundle files are 0600 in 0700 folders, like the data
    dir's databases."""
    import os
    import stat
    import time

    import httpx

    from services.launcher import LocalService

    data = tmp_path / "data"
    old = os.umask(0)
    try:
        env = {"CEF_DATA_DIR": str(data), "CEFSIM_ROBOT_DIR": str(data / "robots")}
        with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service:
            headers = bearer((data / "api-key").read_text().strip())
            response = httpx.post(f"{service.url}/v1/robots", headers=headers, timeout=120,
                                  files={"file": ("arm.zip", robot_zip(0.25), "application/octet-stream")})
            assert response.status_code == 201, response.text
            robot = response.json()["id"]
            spec = {**spec_with("environments.densities", ["D1"]), "robot": robot}
            submitted = httpx.post(f"{service.url}/v1/campaigns", json=spec, headers=headers, timeout=120)
            assert submitted.status_code == 202, submitted.text
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:  # the worker materializes the upload and runs it
                status = httpx.get(f"{service.url}/v1/campaigns/{submitted.json()['id']}", headers=headers).json()
                if status["status"] in ("succeeded", "failed", "cancelled"):
                    break
                time.sleep(1)
            assert status["status"] == "succeeded", status
    finally:
        os.umask(old)
    written = [p for p in (data / "robots").rglob("*")]
    assert any(p.name == "robot.urdf" for p in written) and any(p.name.startswith("source.") for p in written)
    for path in [data / "robots", *written]:
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == (0o700 if path.is_dir() else 0o600), (path, oct(mode))
