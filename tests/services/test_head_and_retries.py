"""HEAD on the routes that serve files (in process), ``GET /files`` by its literal path,
and the worker's retries metric counting a retried step."""

from __future__ import annotations

import pytest


def test_head_on_file_routes_is_the_get_without_its_body(client, finished):
    """HEAD was 405 (FastAPI routes declare GET only) while the 405s' Allow said HEAD;
    now every GET route answers HEAD with the GET's status and headers and no body. The
    bundle download's Content-Length is the file's size (the file is not read for it)."""
    cid = finished["id"]
    names = client.get(f"/v1/campaigns/{cid}/files").json()["files"]
    assert "report.json" in names and names == finished["files"]
    for path in (f"/v1/campaigns/{cid}/files/report.json", f"/v1/campaigns/{cid}/files/{names[-1]}",
                 f"/v1/campaigns/{cid}/report.html", f"/v1/campaigns/{cid}/files", "/v1/catalog", "/",
                 "/dashboard/app.js", "/metrics"):
        got, head = client.get(path), client.head(path)
        assert got.status_code == 200, (path, got.status_code)
        assert head.status_code == 200 and head.content == b"", (path, head.status_code, head.content[:80])
        assert head.headers["content-type"] == got.headers["content-type"], path
        if "/files/" in path:
            assert int(head.headers["content-length"]) == len(got.content), path
            assert head.headers["content-disposition"] == got.headers["content-disposition"]
    html = client.head(f"/v1/campaigns/{cid}/report.html").headers
    assert html["content-type"].startswith("text/html") and "sandbox" in html["content-security-policy"]
    # An error stays an error, still without a body.
    missing = client.head(f"/v1/campaigns/{cid}/files/nope.bin")
    assert missing.status_code == 404 and missing.content == b""
    assert client.head("/v1/campaigns/" + "0" * 32 + "/files/report.json").status_code == 404
    # A method a path does not have is still 405 naming what it has.
    refused = client.put(f"/v1/campaigns/{cid}/files/report.json")
    assert refused.status_code == 405 and refused.headers["allow"] == "GET, HEAD"


def test_the_retries_metric_counts_a_retried_step(client, finished, unit_env):
    """``cef_worker_retries_total{step}`` (services/observability.py) goes up by one for a
    step delivered as a retry (the message Celery's ``task.retry`` sends carries
    ``retries`` ≥ 1) and not for a first delivery: the real task, run eagerly on a
    finished campaign (a reconcile is a no-op there)."""
    from prometheus_client import REGISTRY

    from cefsim import steps as graph
    from services.worker import tasks

    def retries() -> float:
        return REGISTRY.get_sample_value("cef_worker_retries_total", {"step": graph.RECONCILE}) or 0.0

    before = retries()
    tasks.step.apply(args=(graph.RECONCILE, finished["id"])).get()
    assert retries() == before
    tasks.step.apply(args=(graph.RECONCILE, finished["id"]), retries=2).get()
    assert retries() == before + 1
    assert client.get(f"/v1/campaigns/{finished['id']}").json()["status"] == "succeeded"
    help_line = next(m for m in REGISTRY.collect() if m.name == "cef_worker_retries").documentation
    assert "transient" in help_line
