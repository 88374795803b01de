"""Admission (SPEC §13): over-budget campaigns are refused with 422 before anything is
stored; ``dry_run=true`` answers 200 with the estimate and stores nothing."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from sqlalchemy import func, select

from .conftest import TINY_SPEC, assert_over_budget

BOUNDS = {"robot": "puma761", "accelerator": "A1", "mode": "exhaustive",
          "motion_set": {"poses": 65_536, "motions": 131_072, "grid": 128, "seed": 1},
          "environments": {"densities": ["D1", "D2", "D3", "D4", 0.5, 1.5, 2.5, 3.5], "count": 100_000, "seed": 2}}
PAPER_BASE = {"motion_set": {"poses": 16384, "motions": 32768, "grid": 32, "seed": 1},
              "environments": {"densities": ["D1", "D2", "D3", "D4"], "count": 10_000, "seed": 2}}
SETTINGS = {"cpu_seconds": "CEF_MAX_CPU_SECONDS", "stored_bytes": "CEF_MAX_STORED_BYTES", "peak_bytes": "CEF_MEMORY_BUDGET"}


def row_counts() -> dict[str, int]:
    """Rows of every table of the service's database."""
    from services.database import session_scope
    from services.models import Base

    with session_scope() as db_session:
        return {t.name: db_session.scalar(select(func.count()).select_from(t)) for t in Base.metadata.sorted_tables}


def test_default_budgets_are_the_models():
    from cefsim.cost import DEFAULT_BUDGETS
    from services.config import Settings

    assert Settings().budgets() == DEFAULT_BUDGETS


def test_artifact_cache_grows_with_the_memory_budget():
    """A quarter of the memory budget, at least 1 GiB, unless set: with the budget raised
    to admit jaco2 G = 64 × A4, its 1.07 GB image stays decoded between shards."""
    from services.config import Settings

    assert Settings().artifact_cache_bytes == 1 << 30  # the default 4 GiB budget
    assert Settings(memory_budget=12 * 2**30).artifact_cache_bytes == 3 * 2**30
    assert Settings(memory_budget=2**30).artifact_cache_bytes == 1 << 30
    assert Settings(memory_budget=12 * 2**30, artifact_cache_bytes=5).artifact_cache_bytes == 5


def test_bounds_spec_is_refused_before_anything_is_stored(client):
    assert_over_budget(BOUNDS)
    before = row_counts()
    response = client.post("/v1/campaigns", json=BOUNDS)
    assert response.status_code == 422, response.text
    (error,) = response.json()["detail"]
    assert error["field"] in SETTINGS
    assert "exceeds the budget" in error["message"] and "dominant factor" in error["message"]
    assert SETTINGS[error["field"]] in error["allowed"]
    assert row_counts() == before


@pytest.mark.parametrize("spec,admitted", [(TINY_SPEC, True), (BOUNDS, False)])
def test_dry_run_answers_200_and_stores_nothing(client, spec, admitted):
    before = row_counts()
    response = client.post("/v1/campaigns", params={"dry_run": "true"}, json=spec)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["admitted"] is admitted
    assert (body["error"] is None) is admitted
    for q in ("fault_sites", "phase1_rows", "fi_runs", "cpu_seconds", "peak_bytes", "stored_bytes", "dominant"):
        assert q in body["estimate"]
    assert body["budgets"]["memory_bytes"] == 4 * 2**30
    assert "Location" not in response.headers
    assert row_counts() == before


def test_dry_run_still_validates_the_spec(client):
    response = client.post("/v1/campaigns", params={"dry_run": "true"}, json={**TINY_SPEC, "robot": "r2d2"})
    assert response.status_code == 422
    assert response.json()["detail"][0]["field"] == "robot"


def test_every_paper_campaign_is_admitted(client):
    """The sharded data path (cefsim.cost.RUNNING_LAYOUT) holds one part and one report
    block per process: a dry run admits all 45 campaigns of the paper's evaluation, PUMA 761
    × A1 exhaustive included, within the default budgets."""
    for robot in ("jaco2", "puma761", "al5d"):
        for acc in ("A1", "A2", "A3", "A3_scaled", "A4"):
            for mode in ("exhaustive", "cef-aware", "uniform"):
                spec = {**PAPER_BASE, "robot": robot, "accelerator": acc, "mode": mode}
                body = client.post("/v1/campaigns", params={"dry_run": "true"}, json=spec).json()
                assert body["admitted"], (robot, acc, mode, body.get("error"))
                assert body["estimate"]["peak_layout"] == "sharded"


@pytest.fixture
def low_cpu_budget(client):
    from services.api.main import app
    from services.config import get_settings

    low = get_settings().model_copy(update={"max_cpu_seconds": 0.001})
    app.dependency_overrides[get_settings] = lambda: low
    yield
    app.dependency_overrides.pop(get_settings)


def test_a_lowered_budget_refuses_a_tiny_campaign(client, low_cpu_budget):
    before = row_counts()
    response = client.post("/v1/campaigns", json=TINY_SPEC)
    assert response.status_code == 422, response.text
    (error,) = response.json()["detail"]
    assert error["field"] == "cpu_seconds" and "CEF_MAX_CPU_SECONDS" in error["allowed"]
    assert row_counts() == before


_API_IMPORTS_SIMULATOR_NOTE = (
    "services/api/routes/campaigns.py imports cefsim.campaign (check_spec), routes/catalog.py "
    "cefsim.analysis.mitigation, services/campaigns/placement.py cefsim.campaign: the lead's issue-10 work"
)


def test_the_api_does_not_import_the_simulator(tmp_path):
    heavy = ("numba", "pybullet", "matplotlib", "cefsim.phase1")
    code = f"import sys, services.api.main; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path,
                         env={**os.environ, "CEF_DATA_DIR": str(tmp_path)}).stdout
    assert out.strip() == "[]", out
