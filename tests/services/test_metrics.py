"""Prometheus metrics on real processes (SPEC §17): cef-api's /metrics and cef-worker
--metrics-port, on PostgreSQL + Redis, while a campaign runs."""

from __future__ import annotations

import time

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from services.client import CefClient
from services.launcher import LocalService, free_port

from .conftest import REDIS, SHARD_MOTIONS, TINY_SPEC

pytestmark = pytest.mark.integration


def scrape(url: str) -> dict[tuple[str, tuple], float]:
    """``{(sample name, sorted labels): value}`` of a Prometheus text page."""
    response = httpx.get(url, timeout=10)
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/plain")
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for family in text_string_to_metric_families(response.text) for s in family.samples}


def value(samples: dict, name: str, **labels) -> float:
    """Sum of the samples of ``name`` whose labels include ``labels``."""
    want = set(labels.items())
    return sum(v for (n, ls), v in samples.items() if n == name and want <= set(ls))


def test_metrics_move_as_a_campaign_runs(own_pg_url, queue_name, tmp_path):
    pg_url = own_pg_url  # every campaign and shard counted below is this test's
    env = {"CEF_DATABASE_URL": pg_url, "CEF_BROKER_URL": REDIS, "CEF_QUEUE": queue_name,
           "CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_DATA_DIR": str(tmp_path), "CEF_NUMBA_THREADS": "1"}
    service = LocalService(env, workers=0, log_dir=tmp_path / "logs")
    worker_port = free_port()
    with service, CefClient(service.url) as client:
        api_metrics = f"{service.url}/metrics"
        before = scrape(api_metrics)
        assert value(before, "cef_campaigns", status="queued") == 0
        assert value(before, "cef_queue_depth", queue=queue_name) == 0

        # No worker yet: the start message waits in Redis.
        campaign_id = client.submit(TINY_SPEC)["id"]
        queued = scrape(api_metrics)
        assert value(queued, "cef_campaigns", status="queued") == 1
        assert value(queued, "cef_queue_depth", queue=queue_name) == 1
        assert value(queued, "cef_http_requests_total", method="POST", route="/v1/campaigns", status="202") == 1
        assert value(queued, "cef_http_request_duration_seconds_count", method="POST", route="/v1/campaigns") == 1

        # --concurrency 2: the steps run in two forked pool processes, whose metrics
        # must reach the main process's port.
        service.start_worker(120.0, "--metrics-port", str(worker_port), "--concurrency", "2")
        worker_metrics = f"http://127.0.0.1:{worker_port}/metrics"
        seen_running = False
        deadline = time.monotonic() + 240
        while (status := client.status(campaign_id))["status"] not in ("succeeded", "failed", "cancelled"):
            assert time.monotonic() < deadline, status
            seen_running |= value(scrape(api_metrics), "cef_campaigns", status="running") == 1
            time.sleep(0.3)
        assert status["status"] == "succeeded", status
        after = scrape(api_metrics)
        work = scrape(worker_metrics)

    assert seen_running
    assert value(after, "cef_campaigns", status="succeeded") == 1
    assert value(after, "cef_campaigns", status="queued") + value(after, "cef_campaigns", status="running") == 0
    assert value(after, "cef_queue_depth", queue=queue_name) == 0
    # 96 motions in shards of 32, two densities: 3 Phase 1 rows, 3 Phase 2 rows per
    # density and round (TINY_SPEC's relative margin takes two rounds), a plan and a
    # report row per density; all done.
    rows = shard_rows(pg_url)
    assert {k: rows[k] for k in ("phase1", "plan", "phase2", "report")} == {"phase1": 3, "plan": 2, "phase2": 12, "report": 2}
    for kind, count in rows.items():
        assert value(after, "cef_shards", kind=kind, status="done") == count, kind
        for pending in ("queued", "running", "failed"):
            assert value(after, "cef_shards", kind=kind, status=pending) == 0, kind
    # A status poll per loop round, each counted under the route template (not the id).
    assert value(after, "cef_http_requests_total", route="/v1/campaigns/{campaign_id}", status="200") >= 2
    assert not any(campaign_id in dict(labels).get("route", "") for _, labels in after)

    # The worker: every step kind ran, timed; Phase 1 covered the image's fault sites.
    steps = {dict(ls)["step"]: v for (n, ls), v in work.items()
             if n == "cef_worker_step_seconds_count" and dict(ls)["outcome"] == "ok"}
    assert (steps["sweep_shard"], steps["phase1_shard"], steps["phase2_shard"]) == (rows["sweep"], 3, rows["phase2"]), steps
    assert {"start", "plan", "plan_density", "report_density", "finalize"} <= set(steps), steps
    assert value(work, "cef_worker_step_seconds_sum", step="phase1_shard") > 0
    fault_sites = client_report_fault_sites(tmp_path, pg_url, campaign_id)
    assert value(work, "cef_worker_fault_sites_total") == fault_sites
    assert value(work, "cef_worker_retries_total") == 0
    assert 50 * 2**20 < value(work, "cef_worker_peak_rss_bytes") < 4 * 2**30


def shard_rows(pg_url: str) -> dict[str, int]:
    """Shard rows per kind, straight from the database."""
    from sqlalchemy import create_engine, text

    engine = create_engine(pg_url)
    try:
        with engine.connect() as conn:
            return dict(conn.execute(text("SELECT kind, count(*) FROM shards GROUP BY kind")).all())
    finally:
        engine.dispose()


def client_report_fault_sites(tmp_path, pg_url: str, campaign_id: str) -> int:
    """``fault_sites`` of the finished campaign's report.json, from the database."""
    import json

    from sqlalchemy import create_engine, text

    engine = create_engine(pg_url)
    try:
        with engine.connect() as conn:
            data = conn.execute(text("SELECT data FROM files WHERE campaign_id = :c AND name = 'report.json'"),
                                {"c": campaign_id}).scalar_one()
    finally:
        engine.dispose()
    return int(json.loads(data)["fault_sites"])
