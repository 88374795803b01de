"""Multi-cell upset campaigns (SPEC §15) through the service: bad fault models are a 422
naming the field; a real cef-worker gives the bundle of ``cefsim run``, byte for byte."""

from __future__ import annotations

import copy

import pytest

from services.client import CefClient
from services.launcher import LocalService

from .conftest import SHARD_MOTIONS, TINY_SPEC
from .test_api import only_error

MCU_SPEC = {**copy.deepcopy(TINY_SPEC), "environments": {"densities": ["D1"], "count": 20, "seed": 2},
            "fault_model": {"kind": "mcu", "sizes": {"1": 0.9, "2": 0.08, "3": 0.02}, "interleave": 2}}

# a whole-suite run waits for cefsim.warm's A2 event kernels instead of compiling them twice
pytestmark = pytest.mark.usefixtures("a2_event_kernels")


@pytest.mark.parametrize(
    ("fault_model", "field", "words"),
    [
        ({"kind": "mcu", "sizes": {"1": 0.5, "2": 0.4}}, "fault_model.sizes", "sum to 0.9, not 1"),
        ({"kind": "mcu", "sizes": {"9": 1.0}}, "fault_model.sizes", "outside 1-8"),
        ({"kind": "mcu", "sizes": {"1": 1.0}, "interleave": 3}, "fault_model.interleave", "1, 2, 4, 8 or 16"),
        ({"kind": "mcu", "sizes": {"1": 1.0}, "interleave": 32}, "fault_model.interleave", "1, 2, 4, 8 or 16"),
        ({"kind": "single", "interleave": 2}, "fault_model", "need kind 'mcu'"),
    ],
)

def test_bad_fault_models_are_a_422_naming_the_field(client, fault_model, field, words):
    error = only_error(client.post("/v1/campaigns", json={**TINY_SPEC, "fault_model": fault_model}))
    assert error["field"] == field
    assert words in f"{error['message']} {error['allowed']}"


@pytest.mark.integration
def test_mcu_campaign_through_a_real_worker_is_the_in_process_bundle(tmp_path, monkeypatch):
    from cefsim.campaign import bundle_files, placement
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    report, results = run_campaign(parse_spec(MCU_SPEC))
    expected = bundle_files(results, report)
    assert "events-A2.parquet" in expected and "mcu" in report["densities"]["D1"]
    monkeypatch.setenv("CEF_DATA_DIR", str(tmp_path))  # the client reads the key the API issues there
    monkeypatch.delenv("CEF_API_KEY", raising=False)
    env = {"CEF_DATA_DIR": str(tmp_path), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "",
           "CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_BROKER_POLL_INTERVAL": "0.1"}
    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service, CefClient(service.url) as client:
        status = client.wait(client.submit(MCU_SPEC)["id"], timeout=300)
        assert status["status"] == "succeeded", status
        assert set(status["files"]) == set(expected)
        for name, data in expected.items():
            assert client.download(status["id"], name, tmp_path / "out").read_bytes() == data, name
        # placement on the event-aware model, as in process
        served = client.placement(status["id"], 0.1, "cef", density="D1")
        m = results.mcu
        mine = placement(results.spec, results.image, results.motion_set, results.phase1, results.plans["D1"],
                         results.counts["D1"], "cef", 0.1, results.environments["D1"],
                         mcu=(m.parts, m.plans["D1"], m.counts["D1"]))
        assert served["rows"] == mine["rows"] and served["fit_left"] == mine["fit_left"]


def test_deleting_an_mcu_campaign_removes_its_event_artifacts(client):
    """Event Phase 1 parts and summaries, event plans and counts (``events.v<N>/…`` under
    the campaign's Phase 1 and plan keys) go with the campaign that alone used them, and
    no other campaign's event artifacts do."""
    from sqlalchemy import select

    from services.artifacts.models import Artifact
    from services.database import session_scope

    def events() -> set[str]:
        with session_scope() as db_session:
            return set(db_session.scalars(select(Artifact.key).where(Artifact.key.startswith("events."))))

    spec = copy.deepcopy(MCU_SPEC)
    spec["motion_set"]["seed"] = 31  # a Phase 1 of its own
    others = events()
    done = client.post("/v1/campaigns", json=spec).json()
    assert done["status"] == "succeeded", done
    mine = events() - others
    assert any(k.endswith("/plan") for k in mine) and any("/counts/" in k for k in mine)
    assert any(k.endswith("/summary") for k in mine)  # the event Phase 1 parts' summaries
    assert client.delete(f"/v1/campaigns/{done['id']}").status_code == 204
    assert events() == others
