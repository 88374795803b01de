"""Studies through real cef-api and cef-worker processes (Redis + PostgreSQL): the study
report equals ``cefsim study`` byte for byte, a repeated campaign makes no new work, and
cancelling a study stops every campaign of it."""

from __future__ import annotations

import copy
import json
import time

import pytest
from sqlalchemy import create_engine, text

from cefsim.store import ArtifactStore
from cefsim.study import expand_study
from cefsim.local_executor import run_study
from services.client import CefClient
from services.client.cli import main as cef_cli
from services.launcher import LocalService

from .conftest import REDIS, SHARD_MOTIONS, TINY_SPEC

pytestmark = pytest.mark.integration

BASE = {k: v for k, v in copy.deepcopy(TINY_SPEC).items() if k not in ("accelerator", "mode")}
SMALL_STUDY = {"name": "small", "base": BASE,
               "axes": {"accelerator": ["A2", "A3_scaled"], "mode": ["exhaustive", "cef-aware"]}}


def _query(db_url: str, sql: str, **params) -> list[tuple]:
    engine = create_engine(db_url)
    try:
        with engine.connect() as conn:
            return conn.execute(text(sql), params).all()
    finally:
        engine.dispose()


def _env(pg_url, queue_name, tmp_path, **extra) -> dict:
    return {"CEF_DATABASE_URL": pg_url, "CEF_BROKER_URL": REDIS, "CEF_QUEUE": queue_name,
            "CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_DATA_DIR": str(tmp_path), **extra}


def test_study_through_the_service_equals_cefsim_study(pg_url, queue_name, tmp_path, capsys):
    expected = run_study(expand_study(SMALL_STUDY), tmp_path / "in-process", store=ArtifactStore(tmp_path / "cache"))
    spec_file = tmp_path / "study.json"
    spec_file.write_text(json.dumps(SMALL_STUDY))
    with LocalService(_env(pg_url, queue_name, tmp_path), workers=1, log_dir=tmp_path / "logs") as service:
        assert cef_cli(["--url", service.url, "study", "submit", str(spec_file), "--watch"]) == 0
        study_id = capsys.readouterr().out.split()[0]
        with CefClient(service.url) as client:
            status = client.study_status(study_id)
        assert status["status"] == "succeeded", status
        assert [c["axis_values"] for c in status["campaigns"]] == [
            c.axis_values for c in expand_study(SMALL_STUDY).campaigns]
        with CefClient(service.url) as client:
            for point, c in zip(expand_study(SMALL_STUDY).campaigns, status["campaigns"]):
                stored = client.download(c["campaign_id"], "report.json", tmp_path / "campaigns" / c["campaign_id"])
                own = tmp_path / "in-process" / "campaigns" / point.campaign_id / "report.json"
                assert stored.read_bytes() == own.read_bytes(), point.axis_values
        assert cef_cli(["--url", service.url, "study", "status", study_id]) == 0
        assert study_id in capsys.readouterr().out
        assert cef_cli(["--url", service.url, "study", "watch", study_id]) == 0  # finished: returns at once
        capsys.readouterr()
        assert cef_cli(["--url", service.url, "study", "report", study_id, "--out", str(tmp_path / "out")]) == 0
        for name, data in expected.items():
            assert (tmp_path / "out" / name).read_bytes() == data, name

        # A study repeating finished campaigns: no new Phase 1 or Phase 2 work.
        shards = _query(pg_url, "SELECT count(*) FROM shards")[0][0]
        campaigns = _query(pg_url, "SELECT count(*) FROM campaigns")[0][0]
        repeat = {**SMALL_STUDY, "name": "repeat", "axes": {"accelerator": ["A3_scaled"], "mode": ["cef-aware"]}}
        with CefClient(service.url) as client:
            again = client.study_wait(client.study_submit(repeat)["id"], timeout=60)
        assert again["status"] == "succeeded" and [c["reused"] for c in again["campaigns"]] == [True]
        assert again["campaigns"][0]["campaign_id"] == status["campaigns"][3]["campaign_id"]
        assert _query(pg_url, "SELECT count(*) FROM shards")[0][0] == shards
        assert _query(pg_url, "SELECT count(*) FROM campaigns")[0][0] == campaigns


def test_cancel_stops_every_campaign_of_the_study(pg_url, queue_name, tmp_path, capsys):
    study = copy.deepcopy(SMALL_STUDY)
    study["base"]["motion_set"]["seed"] = 21  # nothing to reuse from other tests
    env = _env(pg_url, queue_name, tmp_path, CEF_SHARD_DELAY="1")
    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service, CefClient(service.url) as client:
        submitted = client.study_submit(study)
        ids = sorted({c["campaign_id"] for c in submitted["campaigns"]})
        assert len(ids) == 4
        deadline = time.monotonic() + 120
        while client.study_status(submitted["id"])["progress"]["running"] == 0:
            assert time.monotonic() < deadline, "no campaign started"
            time.sleep(0.5)
        assert cef_cli(["--url", service.url, "study", "cancel", submitted["id"]]) == 0
        assert "cancelled" in capsys.readouterr().out
        status = client.study_status(submitted["id"])
        assert status["status"] == "cancelled"
        assert {c["status"] for c in status["campaigns"]} == {"cancelled"}
        assert client.study_status(submitted["id"])["files"] == []
        rows = lambda status: _query(pg_url, "SELECT count(*) FROM shards WHERE campaign_id = ANY(:ids) "
                                     "AND status = :s", ids=list(ids), s=status)[0][0]
        deadline = time.monotonic() + 30
        while rows("running"):  # a shard in flight at the cancel may still finish
            assert time.monotonic() < deadline, "a shard kept running after the cancel"
            time.sleep(0.1)
        settled = rows("done")
        time.sleep(3)  # three shard delays: a worker ignoring the cancel would have run more
        assert rows("done") == settled and rows("running") == 0, "work went on after the study was cancelled"
        for campaign_id in ids:
            assert client.status(campaign_id)["status"] == "cancelled"
        response = client._http.get(f"/studies/{submitted['id']}/report.json")
        assert response.status_code == 409
