"""Structured logs (SPEC §17): with CEF_LOG_FORMAT=json every line the API and the worker
write is one JSON object; worker steps carry campaign_id, step, shard and seconds."""

from __future__ import annotations

import json
import logging

import pytest

from services import observability
from services.client import CefClient
from services.launcher import LocalService

SMALL_SPEC = {
    "robot": "jaco2",
    "accelerator": "A2",
    "motion_set": {"poses": 32, "motions": 48, "grid": 16, "seed": 3},
    "environments": {"densities": ["D1"], "count": 10, "seed": 2},
    "mode": "cef-aware",
}


def json_lines(text: str) -> list[dict]:
    lines = [line for line in text.splitlines() if line.strip()]
    assert lines
    parsed = []
    for line in lines:
        try:
            parsed.append(json.loads(line))
        except ValueError:
            pytest.fail(f"not a JSON line: {line[:200]!r}")
    return parsed


def test_a_step_logs_its_context_and_seconds(capsys):
    """Records logged inside a step carry its campaign and step; the closing line its seconds.
    ``tasks.step`` is the real Celery task object (request.retries 0 outside a worker)."""
    from services.worker import tasks

    observability.configure_logging("INFO", "json")
    try:
        def step(campaign_id):
            logging.getLogger("cef.pipeline").warning("working on %s", campaign_id)
            return "next"

        assert observability.run_step(tasks.step, "start", "c0ffee", step, "c0ffee") == "next"
        with pytest.raises(ZeroDivisionError):
            observability.run_step(tasks.step, "start", "c0ffee", lambda _: 1 / 0, "c0ffee")
        logging.getLogger("cef.other").error("outside", exc_info=(ValueError, ValueError("x"), None))
    finally:
        logging.getLogger().handlers.clear()
    inside, done, raised, outside = json_lines(capsys.readouterr().err)
    assert inside["message"] == "working on c0ffee" and inside["level"] == "WARNING"
    assert (inside["campaign_id"], inside["step"], inside["shard"], inside["seconds"]) == ("c0ffee", "start", None, None)
    assert done["campaign_id"] == "c0ffee" and done["step"] == "start" and done["outcome"] == "ok"
    assert isinstance(done["seconds"], float) and 0 <= done["seconds"] < 5
    assert 2**20 < done["peak_rss_bytes"] < 2**40  # the process's peak so far, in bytes
    assert raised["outcome"] == "error"
    assert outside["campaign_id"] is None and outside["step"] is None  # the context ended with the step
    assert outside["exception"].startswith("ValueError")
    assert {"time", "level", "logger", "message"} <= set(outside)


@pytest.mark.integration
def test_api_and_worker_write_json_lines(tmp_path, monkeypatch):
    """Real cef-api and cef-worker (embedded default): every line of both logs parses;
    the worker's step lines name the campaign, the step, the shard and the seconds; the
    API's request lines name the campaign of the path."""
    monkeypatch.setenv("CEF_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("CEF_API_KEY", raising=False)
    env = {"CEF_DATA_DIR": str(tmp_path), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "", "CEF_LOG_FORMAT": "json",
           "CEF_SHARD_MOTIONS": "16", "CEF_BROKER_POLL_INTERVAL": "0.1", "CEF_NUMBA_THREADS": "1"}
    with LocalService(env, workers=1, log_dir=tmp_path / "logs", api_log_level="info") as service, \
            CefClient(service.url, data_dir=tmp_path) as client:
        campaign_id = client.submit(SMALL_SPEC)["id"]
        assert client.wait(campaign_id, timeout=240)["status"] == "succeeded"
    worker = json_lines((tmp_path / "logs" / "worker-0.log").read_text())
    api = json_lines((tmp_path / "logs" / "api.log").read_text())

    steps = [r for r in worker if r["logger"] == "cef.steps"]
    assert all(r["campaign_id"] == campaign_id for r in steps), steps
    assert all(isinstance(r["seconds"], float) for r in steps)
    kinds = {r["step"] for r in steps}
    assert {"start", "sweep_shard", "phase1_shard", "plan", "plan_density", "phase2_shard", "report_density",
            "finalize"} <= kinds, kinds
    shard_steps = [r for r in steps if r["step"].endswith("_shard")]
    assert shard_steps and all(isinstance(r["shard"], int) for r in shard_steps)
    assert all(r["shard"] is None for r in steps if r["step"] in ("start", "plan", "finalize"))
    # Celery's own lines are JSON too (the "ready." the launcher waits for among them).
    assert any(r["message"].endswith(" ready.") for r in worker)

    polls = [r for r in api if r["logger"] == "cef.http" and r.get("route") == "/v1/campaigns/{campaign_id}"]
    assert polls and all(r["campaign_id"] == campaign_id and r["status"] == 200 for r in polls)
    assert all(isinstance(r["seconds"], float) for r in polls)


_ROOT_BEFORE: list = []


def test_a_cli_main_in_process_configures_logging(capsys):
    """``cef-api keys list`` run in process installs its stderr handler on the root (first
    half of the pair: the next test checks it is gone)."""
    from services.api.main import main

    _ROOT_BEFORE[:] = [h for h in logging.getLogger().handlers if not type(h).__module__.startswith("_pytest")]
    main(["keys", "list"])
    added = [h for h in logging.getLogger().handlers if h not in _ROOT_BEFORE and not type(h).__module__.startswith("_pytest")]
    assert added and all(isinstance(h, logging.StreamHandler) for h in added)


def test_the_next_test_does_not_inherit_that_handler(capsys):
    """The handler wrote to the previous test's closed capture stream: under xdist a later
    file logged '--- Logging error ---' into its own stderr (tests/services/conftest.py::
    restore_logging). Records logged now reach no closed stream."""
    now = [h for h in logging.getLogger().handlers if not type(h).__module__.startswith("_pytest")]
    assert now == _ROOT_BEFORE
    logging.getLogger("cef.test").warning("after restore")
    assert "Logging error" not in capsys.readouterr().err
