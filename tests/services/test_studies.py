"""Studies through the API in process (eager Celery on SQLite): refusals before anything
is stored, reuse of a finished campaign by content (no new shard rows), per-key
visibility, and the study report equal to the one built in process."""

from __future__ import annotations

import copy
import json

from sqlalchemy import func, select

from cefsim.study_report import study_bundle
from cefsim.study import allowed_axis_paths, expand_study

from .conftest import TINY_SPEC, assert_over_budget


def _counts() -> dict[str, int]:
    from services.campaigns.models import Campaign, Shard
    from services.database import session_scope
    from services.studies.models import Study, StudyCampaign

    with session_scope() as db_session:
        return {model.__tablename__: db_session.scalar(select(func.count()).select_from(model))
                for model in (Study, StudyCampaign, Campaign, Shard)}


def _repeat_study() -> dict:
    base = copy.deepcopy(TINY_SPEC)
    mode = base.pop("mode")
    return {"name": "repeat", "base": base, "axes": {"mode": [mode]}}


def test_bad_axis_path_refused_naming_it_and_the_allowed_ones(client):
    before = _counts()
    response = client.post("/v1/studies", json={"base": TINY_SPEC, "axes": {"motion_set.gird": [16, 32]}})
    assert response.status_code == 422, response.text
    detail = response.json()["detail"][0]
    assert detail["field"] == "axes.motion_set.gird"
    assert detail["allowed"].split(", ") == allowed_axis_paths()
    assert _counts() == before


def test_over_budget_refused_before_anything_is_stored(client):
    before = _counts()
    # G = 64: every campaign far over the default memory and CPU budgets, whatever the
    # cost model's coefficients (at G = 32 an A4 exhaustive campaign now fits in memory)
    huge = {"name": "huge", "base": {"motion_set": {"poses": 65_536, "motions": 131_072, "grid": 64},
                                     "environments": {"densities": ["D1", "D2", "D3", "D4"], "count": 100_000}},
            "axes": {"accelerator": ["A2", "A4"], "mode": ["exhaustive"]}}
    for campaign in expand_study(huge).campaigns:
        assert_over_budget(campaign.spec)
    response = client.post("/v1/studies", json=huge)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"][0]
    assert detail["field"] in ("cpu_seconds", "stored_bytes", "peak_bytes", "memory_bytes")
    assert "campaign at accelerator=" in detail["message"] and "budget" in detail["message"]
    assert _counts() == before


def test_unreachable_density_refused_naming_the_campaign(client):
    before = _counts()
    study = {"base": {**TINY_SPEC, "environments": {"densities": [0.06], "count": 5}}, "axes": {"robot": ["al5d"]}}
    response = client.post("/v1/studies", json=study)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"][0]
    assert detail["field"] == "environments.densities" and "robot=al5d" in detail["message"]
    assert _counts() == before


def test_study_repeating_a_finished_campaign_reuses_it(client, finished, in_process_report):
    before = _counts()
    response = client.post("/v1/studies", json=_repeat_study())
    assert response.status_code == 202, response.text
    assert response.headers["Location"] == f"/v1/studies/{response.json()['id']}"
    status = client.get(response.headers["Location"]).json()
    assert status["status"] == "succeeded", status
    assert [(c["campaign_id"], c["reused"], c["axis_values"]) for c in status["campaigns"]] == [
        (finished["id"], True, {"mode": "cef-aware"})]
    after = _counts()
    assert after["shards"] == before["shards"] and after["campaigns"] == before["campaigns"]  # no new work
    assert after["studies"] == before["studies"] + 1
    assert status["progress"]["fraction"] == 1.0 and status["files"] == ["report.json", "report.html", "table.csv"]

    # The report: built from the stored report.json, the same bytes as in process.
    plan = expand_study(_repeat_study())
    expected = study_bundle(plan, {plan.campaigns[0].campaign_id: json.loads(in_process_report)})
    for name in ("report.json", "table.csv", "report.html"):
        got = client.get(f"{response.headers['Location']}/{name}")
        assert got.status_code == 200, got.text
        assert got.content == expected[name], name
    assert client.get(f"{response.headers['Location']}/table.csv").headers["content-type"].startswith("text/csv")

    listed = client.get("/v1/studies").json()
    assert status["id"] in [s["id"] for s in listed["items"]]
    assert client.post(f"{response.headers['Location']}/cancel").status_code == 409  # already succeeded


def test_other_keys_never_see_or_share(client, unit_env, finished):
    other = {"Authorization": f"Bearer {unit_env['other_key']}"}
    mine = client.post("/v1/studies", json=_repeat_study()).json()
    assert client.get(f"/v1/studies/{mine['id']}", headers=other).status_code == 404
    assert client.get(f"/v1/studies/{mine['id']}/report.json", headers=other).status_code == 404
    assert client.post(f"/v1/studies/{mine['id']}/cancel", headers=other).status_code == 404
    assert mine["id"] not in [s["id"] for s in client.get("/v1/studies", headers=other).json()["items"]]
    before = _counts()
    theirs = client.post("/v1/studies", json=_repeat_study(), headers=other).json()
    # Same spec, other key: a campaign of its own, run afresh.
    assert theirs["campaigns"][0]["reused"] is False and theirs["campaigns"][0]["campaign_id"] != finished["id"]
    assert _counts()["campaigns"] == before["campaigns"] + 1


def test_unknown_study_and_bad_body(client):
    assert client.get("/v1/studies/nope").status_code == 404
    response = client.post("/v1/studies", json={"name": "x", "axes": {"mode": ["uniform"]}, "extra": 1})
    assert response.status_code == 422 and response.json()["detail"][0]["field"] == "extra"


def test_studies_need_a_key(client):
    for method, path in (("GET", "/v1/studies"), ("POST", "/v1/studies"), ("GET", "/v1/studies/x"),
                         ("POST", "/v1/studies/x/cancel"), ("GET", "/v1/studies/x/table.csv")):
        response = client.request(method, path, headers={"Authorization": ""},
                                  json=_repeat_study() if method == "POST" else None)
        assert response.status_code == 401, (path, response.text)
        assert response.json()["detail"][0]["field"] == "authorization"


def test_cancel_spares_a_campaign_another_active_study_uses(unit_env):
    """Service level, nothing queued: study A and B share one campaign; cancelling A
    cancels A's own campaign and leaves the shared one to B."""
    from services.campaigns.models import Campaign
    from services.database import session_scope
    from services.studies import service as studies

    base = {k: v for k, v in copy.deepcopy(TINY_SPEC).items() if k != "mode"}
    base["seed"] = 901
    plan_a = expand_study({"name": "a", "base": base, "axes": {"mode": ["uniform", "cef-aware"]}})
    plan_b = expand_study({"name": "b", "base": base, "axes": {"mode": ["cef-aware"]}})
    with session_scope() as db_session:
        a, new_a = studies.create(db_session=db_session, plan=plan_a, estimate={}, owner_id=unit_env["key_id"])
        b, new_b = studies.create(db_session=db_session, plan=plan_b, estimate={}, owner_id=unit_env["key_id"])
        assert len(new_a) == 2 and new_b == []  # B links A's queued cef-aware campaign
        shared = new_a[1]
        assert [c.id for _, c in studies.members(db_session=db_session, study=b)] == [shared]
        assert studies.cancel(db_session=db_session, study=a) == [new_a[0]]
        status = {cid: db_session.get(Campaign, cid).status for cid in new_a}
        assert status == {new_a[0]: "cancelled", shared: "queued"}
        assert studies.status_of(a, studies.members(db_session=db_session, study=a))[0] == "cancelled"
        assert studies.cancel(db_session=db_session, study=b) == [shared]
        assert db_session.get(Campaign, shared).status == "cancelled"
