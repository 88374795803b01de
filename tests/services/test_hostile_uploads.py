"""Hostile uploads (issue 29, rows 3, 4, 5, 8–10) in process: every one a 422 naming the
element and the rule, checked in a child process; facts stored at upload decide the
densities a dry run refuses, without computing anything in the API."""

from __future__ import annotations

import copy

import pytest

from tests.cefsim.hostile_files import HOSTILE, filling_base

from .conftest import TINY_SPEC
from .test_robots_api import stored_robot_count, upload


@pytest.mark.parametrize(("what", "data", "name", "field", "words"), HOSTILE, ids=[h[0] for h in HOSTILE])
def test_hostile_upload_is_422_naming_the_rule(client, what, data, name, field, words):
    before = stored_robot_count()
    response = upload(client, data, name)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"][0]
    assert detail["field"] == field and words in detail["message"], detail
    assert stored_robot_count() == before


def test_facts_are_stored_and_a_dry_run_reads_them(client, monkeypatch):
    response = upload(client, filling_base(1.2))
    assert response.status_code == 201, response.text
    robot = response.json()
    facts = robot["facts"]
    assert facts["links"] == len(robot["links"]) and facts["faces"] > 0 and facts["reach_m"] == robot["reach_m"]
    assert facts["base_fill_percent"] > 90 and set(facts["grids"]) == {"8", "16", "32", "64", "128"}
    # Admission reads the stored facts: nothing about the robot is computed in this process.
    import cefsim.environments as environments
    import cefsim.robots as robots

    def forbidden(*_a, **_k):
        raise AssertionError("the API computed a robot's geometry")

    monkeypatch.setattr(environments, "density_facts", forbidden)
    monkeypatch.setattr(robots, "load_robot", forbidden)
    spec = copy.deepcopy(TINY_SPEC) | {"robot": robot["id"]}
    spec["motion_set"]["grid"] = 32
    spec["environments"]["densities"] = ["D4"]
    refused = client.post("/v1/campaigns?dry_run=true", json=spec)
    assert refused.status_code == 422, refused.text
    detail = refused.json()["detail"][0]
    assert detail["field"] == "environments.densities"
    assert "its base fills 97 % of the grid and D4 needs 4 %" in detail["message"], detail
    spec["environments"]["densities"] = ["D1"]
    assert client.post("/v1/campaigns?dry_run=true", json=spec).status_code == 200


def test_a_check_over_its_limits_is_422_naming_the_limit(client, monkeypatch):
    from services.config import get_settings

    monkeypatch.setattr(get_settings(), "upload_wall_seconds", 0.05)
    response = upload(client, filling_base(1.2))
    assert response.status_code == 422
    detail = response.json()["detail"][0]
    assert "took longer than 0.05 s" in detail["message"] and "CEF_UPLOAD_WALL_SECONDS" in detail["allowed"]


def test_checks_at_once_are_bounded(client, monkeypatch):
    """CEF_UPLOAD_CONCURRENCY children at most: with every slot taken, an upload waits up
    to the wall limit, then gets 503 with Retry-After (not the upload's fault)."""
    import threading

    from services.config import get_settings
    from services.robots import sandbox

    monkeypatch.setattr(get_settings(), "upload_wall_seconds", 0.2)
    monkeypatch.setattr(sandbox, "_slots", threading.BoundedSemaphore(1))
    sandbox._slots.acquire()
    try:
        response = upload(client, filling_base(1.2))
    finally:
        sandbox._slots.release()
    assert response.status_code == 503 and response.headers["Retry-After"] == "10", response.text
    assert "CEF_UPLOAD_CONCURRENCY" in response.json()["detail"][0]["message"]


def test_deleting_a_campaign_of_an_upload_does_not_parse_it(client, monkeypatch):
    """The artifact keys of a campaign being deleted name its robot's content hash, read
    from the facts stored at upload: the API never parses the upload to delete."""
    from cefsim.spec import parse_spec
    from services.campaigns import service as campaigns
    from services.database import session_scope

    from .conftest import KEYS

    robot = upload(client, filling_base(1.3)).json()
    spec = copy.deepcopy(TINY_SPEC) | {"robot": robot["id"]}
    spec["environments"]["densities"] = ["D1"]
    spec["motion_set"]["grid"] = 32
    with session_scope() as db_session:
        campaign = campaigns.create(db_session=db_session, spec=parse_spec(spec), owner_id=KEYS["key_id"])
        campaign.status = "failed"
        campaign_id = campaign.id
    import cefsim.robots as robots

    def forbidden(*_a, **_k):
        raise AssertionError("the API parsed an upload")

    monkeypatch.setattr(robots, "load_robot", forbidden)
    response = client.delete(f"/v1/campaigns/{campaign_id}")
    assert response.status_code == 204, response.text
