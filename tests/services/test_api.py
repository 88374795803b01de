"""The HTTP API in process, eager Celery, temporary SQLite database."""

from __future__ import annotations

import copy
import csv
import io
import json

import pytest

from .conftest import TINY_SPEC


def spec_with(path: str, value) -> dict:
    spec = copy.deepcopy(TINY_SPEC)
    *parents, leaf = path.split(".")
    node = spec
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value
    return spec


def only_error(response) -> dict:
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert len(detail) >= 1 and set(detail[0]) == {"field", "message", "allowed"}
    return detail[0]


def test_submit_answers_202_with_location(client, finished):
    assert finished["phase"] == "done"
    assert finished["created_at"].endswith(("+00:00", "Z"))
    assert finished["progress"]["fraction"] == 1.0
    p = finished["progress"]
    assert p["prepare"] == {"done": 2, "total": 2}  # the motion set swept in blocks of 64 motions
    assert p["phase1"]["total"] == 3 and p["phase1"]["done"] == 3
    # 3 shards × 2 rounds × 2 densities (the relative margin, the default, takes two rounds here)
    assert p["phase2"]["total"] == 12 and p["phase2"]["done"] == 12
    assert p["report"] == {"done": 2, "total": 2}  # a report section per density
    assert {"report.json", "report.html", "motion_set.npz", "image-A2.npz", "bits-A2.parquet",
            "environments-D1.npz", "environments-D2.npz", "checksums.json"} == set(finished["files"])


def test_report_matches_in_process_run(client, finished, in_process_report):
    response = client.get(f"/v1/campaigns/{finished['id']}/files/report.json")
    assert response.status_code == 200
    assert response.content == in_process_report


@pytest.mark.parametrize(
    ("spec", "field", "words"),
    [
        (spec_with("motion_set.grid", 33), "motion_set.grid", "power of two from 8 to 128"),
        (spec_with("bogus", 1), "bogus", "fields of SPEC §10 only"),
        (spec_with("motion_set.extra", 1), "motion_set.extra", "fields of SPEC §10 only"),
        (spec_with("robot", "r2d2"), "robot", "jaco2 | puma761 | al5d | kuka_iiwa | panda"),
        (spec_with("motion_set.motions", 2017), "motion_set.motions", "exceeds the 2016 pose pairs of 64 poses 1 to 2016"),
        (spec_with("environments.densities", [0.06]), "environments.densities", "cannot be reached by jaco2"),
        (spec_with("confidence", 1.5), "confidence", "< 1.0"),
        (spec_with("environments.densities", ["D9"]), "environments.densities", "D1, D2, D3, D4 or a percent"),
        (spec_with("environments.count", 0), "environments.count", ">= 1"),
    ],
)
def test_bad_specs_are_refused_naming_field_and_range(client, spec, field, words):
    error = only_error(client.post("/v1/campaigns", json=spec))
    assert error["field"] == field
    assert words in f"{error['message']} {error['allowed']}"


def test_malformed_json_is_a_422(client):
    error = only_error(client.post("/v1/campaigns", content=b"{nope", headers={"content-type": "application/json"}))
    assert error["field"] == "body"


def test_pagination(client, unit_env):
    from cefsim.spec import parse_spec
    from services.campaigns import service
    from services.database import session_scope

    with session_scope() as db_session:
        for seed in range(5):
            row = service.create(db_session=db_session, spec=parse_spec(spec_with("seed", 100 + seed)),
                                 owner_id=unit_env["key_id"])
            row.status = "cancelled"  # not active: stays out of the per-key limit
    total = client.get("/v1/campaigns?limit=1").json()["total"]
    assert total >= 5
    pages = [client.get(f"/v1/campaigns?limit=2&offset={o}").json() for o in range(0, total, 2)]
    ids = [c["id"] for page in pages for c in page["items"]]
    assert len(ids) == total == len(set(ids))
    assert all(page["limit"] == 2 and page["total"] == total for page in pages)
    created = [c["created_at"] for page in pages for c in page["items"]]
    assert created == sorted(created, reverse=True)
    assert only_error(client.get("/v1/campaigns?limit=0"))["field"] == "limit"
    assert only_error(client.get("/v1/campaigns?limit=100000"))["allowed"] == "<= 200"


def _queued_campaign(spec: dict, owner: str = "key_id") -> str:
    """A campaign row of the test key that no task has been sent for."""
    from cefsim.spec import parse_spec
    from services.campaigns import service
    from services.database import session_scope

    from .conftest import KEYS

    with session_scope() as db_session:
        return service.create(db_session=db_session, spec=parse_spec(spec), owner_id=KEYS[owner]).id


def test_cancel(client, finished):
    campaign_id = _queued_campaign(spec_with("seed", 7))
    response = client.post(f"/v1/campaigns/{campaign_id}/cancel")
    assert response.status_code == 200 and response.json()["status"] == "cancelled"
    assert client.post(f"/v1/campaigns/{campaign_id}/cancel").json()["status"] == "cancelled"
    done = client.post(f"/v1/campaigns/{finished['id']}/cancel")
    assert done.status_code == 409 and done.json()["detail"][0]["allowed"] == "queued or running campaigns"
    assert client.get(f"/v1/campaigns/{campaign_id}/sdc").status_code == 409


def test_cancelled_campaign_shards_exit_without_work(client):
    """Shards still queued when a campaign is cancelled find it cancelled and do nothing."""
    from services.campaigns.models import Shard
    from services.database import session_scope
    from services.worker import pipeline

    # Motion sets of their own, so nothing is already stored by another test.
    cancelled_early = _queued_campaign(spec_with("motion_set.seed", 8))
    nxt = pipeline.run("start", cancelled_early)
    sweeps = nxt.ids("sweep_shard")
    assert len(sweeps) == 2 and not nxt.ids("phase1_shard")  # 96 motions in blocks of 64
    client.post(f"/v1/campaigns/{cancelled_early}/cancel")
    assert pipeline.run("sweep_shard", sweeps[0]) == pipeline.Next()
    with session_scope() as db_session:
        assert db_session.get(Shard, sweeps[0]).status == "queued"

    campaign_id = _queued_campaign(spec_with("motion_set.seed", 7))
    sweeps = pipeline.run("start", campaign_id).ids("sweep_shard")
    assert len(sweeps) == 2
    assert pipeline.run("sweep_shard", sweeps[0]) == pipeline.Next()  # the other is still to do
    assert pipeline.run("sweep_shard", sweeps[1]) == pipeline.Next([("start", campaign_id)])
    phase1 = pipeline.run("start", campaign_id).ids("phase1_shard")
    assert len(phase1) == 3
    assert pipeline.run("start", campaign_id) == pipeline.Next()  # a duplicate start does not move it twice
    client.post(f"/v1/campaigns/{campaign_id}/cancel")
    assert pipeline.run("phase1_shard", phase1[0]) == pipeline.Next()
    with session_scope() as db_session:
        shard = db_session.get(Shard, phase1[0])
        assert shard.status == "queued" and shard.result is None
    assert pipeline.run("start", campaign_id) == pipeline.Next()


def test_unknown_ids_and_paths_are_404(client):
    for path in ("/v1/campaigns/nope", "/v1/campaigns/nope/sdc", "/v1/campaigns/nope/files/report.json",
                 "/v1/nothing-here"):
        response = client.get(path)
        assert response.status_code == 404, path
        assert response.json()["detail"][0]["field"] in ("campaign_id", "path")
    assert client.post("/v1/campaigns/nope/cancel").status_code == 404


@pytest.mark.parametrize("name", ["../report.json", "..%2F..%2Fetc%2Fpasswd", "%2e%2e", "report.json%00",
                                  "cef.sqlite", "/etc/passwd"])
def test_file_names_outside_the_bundle_are_refused(client, finished, name):
    response = client.get(f"/v1/campaigns/{finished['id']}/files/{name}")
    assert response.status_code == 404
    assert b"root:" not in response.content


def test_file_download(client, finished):
    response = client.get(f"/v1/campaigns/{finished['id']}/files/motion_set.npz")
    assert response.status_code == 200
    assert response.headers["content-type"] == "application/octet-stream"
    assert int(response.headers["content-length"]) == len(response.content)
    assert response.content[:2] == b"PK"  # an npz is a zip archive
    error = client.get(f"/v1/campaigns/{finished['id']}/files/missing.npz").json()["detail"][0]
    assert error["field"] == "name" and "motion_set.npz" in error["allowed"]


def test_report_slices(client, finished):
    report = client.get(f"/v1/campaigns/{finished['id']}/files/report.json").json()
    base = f"/v1/campaigns/{finished['id']}"
    groups = client.get(f"{base}/cef-groups").json()["densities"]
    assert groups == {d: e["cef_groups"] for d, e in report["densities"].items()}
    assert client.get(f"{base}/fit").json()["densities"]["D1"] == report["densities"]["D1"]["fit"]
    assert client.get(f"{base}/sil").json()["densities"] == {d: e["sil"] for d, e in report["densities"].items()}
    assert client.get(f"{base}/sdc").json()["densities"]["D2"]["p_sdc"] == report["densities"]["D2"]["p_sdc"]
    assert client.get(f"{base}/mitigation").json()["densities"]["D2"] == report["densities"]["D2"]["mitigation"]
    html = client.get(f"{base}/report.html")
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")


def test_placement_json_and_csv(client, finished):
    base = f"/v1/campaigns/{finished['id']}/placement"
    report = client.get(f"/v1/campaigns/{finished['id']}/files/report.json").json()
    as_json = client.get(base, params={"budget": 0.1, "heuristic": "cef"}).json()
    assert as_json["density"] == "D1" and as_json["heuristic"] == "cef" and as_json["rows"]
    # Same FIT left as the report's curve at that fraction.
    curve = report["densities"]["D1"]["mitigation"]["curves"]["cef"]
    at = curve["protected_bits"].index(as_json["protected_bits"])
    assert as_json["fit_left"] == pytest.approx(curve["fit_left"][at])
    as_csv = client.get(base, params={"budget": 0.1, "heuristic": "cef", "format": "csv"})
    assert as_csv.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(as_csv.text)))
    assert [(int(r["motion"]), int(r["address"])) for r in rows] == [(r["motion"], r["address"]) for r in as_json["rows"]]
    by_accept = client.get(base, params={"budget": 0.1}, headers={"Accept": "text/csv"})
    assert by_accept.text == as_csv.text
    bits = client.get(base, params={"budget": 480, "heuristic": "uniform", "density": "D2"}).json()
    assert bits["protected_bits"] <= 480 and bits["density"] == "D2"


@pytest.mark.parametrize(
    ("params", "field"),
    [({"budget": 0.1, "heuristic": "astrology"}, "heuristic"), ({"budget": 1.5}, "budget"),
     ({"budget": -1}, "budget"), ({"budget": 0.1, "density": "D7"}, "density"), ({}, "budget"),
     ({"budget": 0.1, "format": "xml"}, "format")],
)
def test_bad_placement_queries(client, finished, params, field):
    error = only_error(client.get(f"/v1/campaigns/{finished['id']}/placement", params=params))
    assert error["field"] == field


def test_failed_campaign_records_why(client):
    """A step that raises fails the campaign with the message. The API refuses this spec
    (unreachable density), so the row is written directly, as an older client could have."""
    from services.worker.app import enqueue_start

    campaign_id = _queued_campaign(spec_with("environments.densities", [0.06]))
    enqueue_start(campaign_id)
    status = client.get(f"/v1/campaigns/{campaign_id}").json()
    assert status["status"] == "failed" and status["phase"] == "phase2"
    assert status["error"].startswith("density: 0.06 % is not reachable for jaco2")
    assert "Traceback" not in status["error"]


def test_unexpected_errors_are_500_without_internals():
    from fastapi.testclient import TestClient

    from services.api.main import create_app

    app = create_app()

    @app.get("/boom")
    def boom():
        raise RuntimeError("/secret/path/to/file.py exploded")

    response = TestClient(app, raise_server_exceptions=False).get("/boom")
    assert response.status_code == 500
    assert "secret" not in response.text and "Traceback" not in response.text
    assert response.json()["detail"][0]["field"] == "server"


def test_catalog_health_and_openapi(client):
    from cefsim.analysis.mitigation import HEURISTICS

    catalog = client.get("/v1/catalog").json()
    assert catalog["robots"] == ["jaco2", "puma761", "al5d", "kuka_iiwa", "panda"]
    assert tuple(catalog["heuristics"]) == HEURISTICS
    assert catalog["limits"]["grid"]["max"] == 128
    assert client.get("/v1/healthz").json() == {"status": "ok", "database": "ok", "broker": "ok"}
    paths = client.get("/v1/openapi.json").json()["paths"]
    for path in ("/v1/campaigns", "/v1/campaigns/{campaign_id}", "/v1/campaigns/{campaign_id}/cancel",
                 "/v1/campaigns/{campaign_id}/placement", "/v1/campaigns/{campaign_id}/files/{name}",
                 "/v1/catalog", "/v1/healthz"):
        assert path in paths
    body = paths["/v1/campaigns"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert "CampaignSpec" in json.dumps(body)


def _drive(first: tuple[str, object], until=lambda step: False) -> list[tuple[str, object]]:
    """Run pipeline steps in process, first in first out, as workers would; stop before a
    step for which ``until(step)`` holds and return what is left."""
    from services.worker import pipeline

    queue = [first]
    while queue and not until(queue[0]):
        queue += pipeline.run(*queue.pop(0)).messages
    return queue


def test_campaigns_in_flight_across_the_upgrade_finish(client, in_process_bundle):
    """A campaign that was in Phase 2 (no plan rows) or in the report phase (no report
    sections) when workers were upgraded to per-density rows still finishes, with the
    same report."""
    from sqlalchemy import delete

    from services.artifacts.models import Artifact
    from services.campaigns.models import Shard
    from services.database import session_scope
    from services.worker import pipeline

    in_phase2 = _queued_campaign(TINY_SPEC)
    left = _drive(("start", in_phase2), until=lambda step: step[0] == "plan_density")
    assert left and all(kind == "plan_density" for kind, _ in left)
    with session_scope() as db_session:  # as the old pipeline left it: Phase 2 rows only
        db_session.execute(delete(Shard).where(Shard.campaign_id == in_phase2, Shard.kind == "plan"))
    assert _drive(("reconcile", in_phase2)) == []  # reconcile sends ("plan", id) in Phase 2

    in_report = _queued_campaign(TINY_SPEC)
    assert _drive(("start", in_report), until=lambda step: step[0] == "finalize") == [("finalize", in_report)]
    with session_scope() as db_session:
        db_session.execute(delete(Shard).where(Shard.campaign_id == in_report, Shard.kind == "report"))
        db_session.execute(delete(Artifact).where(Artifact.key.like("counts/%")))
    pipeline.artifacts._cache.clear()
    assert pipeline.run("finalize", in_report) == pipeline.Next()

    for campaign_id in (in_phase2, in_report):
        status = client.get(f"/v1/campaigns/{campaign_id}").json()
        assert status["status"] == "succeeded", status
        response = client.get(f"/v1/campaigns/{campaign_id}/files/report.json")
        assert response.content == in_process_bundle["report.json"]


def test_phase2_rounds_once_despite_duplicates(client):
    """Relative margin (SPEC §6): a density's Phase 2 runs in rounds, each decided when the
    round's shards are done. Every Phase 2 message delivered twice (the second as a
    redelivery) and every density's landing replayed still creates each round once, and
    the report is the in-process one, for a cef-aware and a uniform campaign."""
    from sqlalchemy import select

    from cefsim.campaign import report_json_bytes
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec
    from services.campaigns.models import Shard
    from services.campaigns.service import ROUND_STRIDE
    from services.database import session_scope
    from services.worker import pipeline

    uniform = {**TINY_SPEC, "accelerator": "A3", "mode": "uniform", "max_rounds": 3,
               "environments": {"densities": ["D1"], "count": 10, "seed": 4}}
    for spec in ({**TINY_SPEC, "margin": "relative"}, uniform):
        report, results = run_campaign(parse_spec(spec))
        assert max(results.rounds.values()) > 1, results.rounds
        campaign_id = _queued_campaign(spec)
        queue = [("start", campaign_id)]
        while queue:
            kind, arg = queue.pop(0)
            nxt = pipeline.run(kind, arg)
            if kind == "phase2_shard":
                nxt += pipeline.run(kind, arg, redelivered=True)  # a duplicate, after the first
                for label in spec["environments"]["densities"]:
                    pipeline._density_landed(campaign_id, label, resend=True)
            queue += nxt.messages
        status = client.get(f"/v1/campaigns/{campaign_id}").json()
        assert status["status"] == "succeeded", status
        assert client.get(f"/v1/campaigns/{campaign_id}/files/report.json").content == report_json_bytes(report)
        with session_scope() as db_session:
            rows = db_session.execute(select(Shard.density, Shard.index, Shard.status, Shard.attempts).where(
                Shard.campaign_id == campaign_id, Shard.kind == "phase2")).all()
        for label, n_rounds in results.rounds.items():
            mine = [r for r in rows if r.density == label]
            assert sorted({r.index // ROUND_STRIDE for r in mine}) == list(range(n_rounds))
            assert all((r.status, r.attempts) == ("done", 1) for r in mine)


def test_executor_handles_exactly_the_declared_steps_and_refuses_undeclared_transitions(monkeypatch):
    """``pipeline.run`` is the graph's executor: one handler per kind of cefsim.steps, and a
    handler sending a kind its step does not declare is a bug that raises, naming both."""
    from cefsim import steps
    from services.worker import pipeline

    assert set(pipeline.HANDLERS) == set(steps.STEP)
    monkeypatch.setitem(pipeline.HANDLERS, "plan_density", lambda row_id: pipeline.Next([("finalize", "c0ffee")]))
    with pytest.raises(RuntimeError, match="step plan_density sent \\['finalize'\\]"):
        pipeline.run("plan_density", 1)
    monkeypatch.setitem(pipeline.HANDLERS, "plan_density", lambda row_id: pipeline.Next([("phase2_shard", 7)]))
    assert pipeline.run("plan_density", 1).ids("phase2_shard") == [7]


def test_a_round_is_sent_once_when_its_last_shards_land_together(client, monkeypatch):
    """Two last shards of a round landing at once both decide the next round (the same
    one); only the step that created its rows sends them, so no Phase 2 row is delivered
    twice (a worker with --concurrency 2 did: 15 step runs for 12 rows). The campaign is
    the in-process one."""
    from cefsim.campaign import report_json_bytes
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec
    from services.worker import pipeline

    spec = {**TINY_SPEC, "margin": "relative", "motion_set": {**TINY_SPEC["motion_set"], "seed": 64}}
    report, results = run_campaign(parse_spec(spec))
    assert max(results.rounds.values()) > 1, results.rounds
    real, decided = pipeline._next_round, []

    def landed_together(campaign_id, density):
        first, second = real(campaign_id, density), real(campaign_id, density)
        decided.append((first, second))
        return first

    monkeypatch.setattr(pipeline, "_next_round", landed_together)
    campaign_id = _queued_campaign(spec)
    queue, sent = [("start", campaign_id)], []
    while queue:
        kind, arg = queue.pop(0)
        nxt = pipeline.run(kind, arg)
        sent += [a for k, a in nxt.messages if k == "phase2_shard"]
        queue += nxt.messages
    assert client.get(f"/v1/campaigns/{campaign_id}/files/report.json").content == report_json_bytes(report)
    new_rounds = [(first, second) for first, second in decided if first is not None and first.ids("phase2_shard")]
    assert len(new_rounds) == sum(n - 1 for n in results.rounds.values())
    assert all(second is not None and not second.messages for _, second in new_rounds)
    assert len(sent) == len(set(sent))  # every Phase 2 row sent once
