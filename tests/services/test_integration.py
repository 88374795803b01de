"""Real processes: cef-api and cef-worker started as subprocesses, on Redis + PostgreSQL
(one worker, then two sharing one campaign) and on the embedded default (SQLite
database, SQLite broker, no Redis)."""

from __future__ import annotations

import copy
import json

import pytest
from sqlalchemy import create_engine, text

from services.client import CefClient
from services.client.cli import main as cef_cli
from services.launcher import LocalService

from .conftest import REDIS, SHARD_MOTIONS, TINY_SPEC, watch_phases

pytestmark = pytest.mark.integration


def _shards(db_url: str, campaign_id: str, kind: str) -> list[tuple]:
    engine = create_engine(db_url)
    try:
        with engine.connect() as conn:
            return conn.execute(
                text("SELECT status, attempts FROM shards WHERE campaign_id = :c AND kind = :k ORDER BY id"),
                {"c": campaign_id, "k": kind},
            ).all()
    finally:
        engine.dispose()


def _other_environments(spec: dict) -> dict:
    spec = copy.deepcopy(spec)
    spec["environments"] = {"densities": ["D3"], "count": 15, "seed": 5}
    return spec


def test_redis_postgres_real_worker(pg_url, queue_name, tmp_path, in_process_bundle):
    env = {"CEF_DATABASE_URL": pg_url, "CEF_BROKER_URL": REDIS, "CEF_QUEUE": queue_name,
           "CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_DATA_DIR": str(tmp_path)}
    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service, CefClient(service.url) as client:
        first = client.submit(TINY_SPEC)
        status = client.wait(first["id"], timeout=240)
        assert status["status"] == "succeeded", status
        for name, data in in_process_bundle.items():  # report.html too: its figures drawn per density
            assert client.download(first["id"], name, tmp_path / "out").read_bytes() == data, name
        assert status["progress"]["report"] == {"done": 2, "total": 2}

        # Same motion set and accelerator, other environments: Phase 1 is reused.
        second = client.wait(client.submit(_other_environments(TINY_SPEC))["id"], timeout=240)
        assert second["status"] == "succeeded", second
        assert second["progress"]["phase1"]["reused"] is True
        assert _shards(pg_url, second["id"], "phase1") == []
        # relative margin (the default): Phase 2 in two rounds of 3 shards each
        assert len(_shards(pg_url, second["id"], "phase2")) == 3 * 2


def test_two_workers_share_one_campaign(pg_url, queue_name, tmp_path):
    """Two cef-worker processes carry one campaign between them (motion-set sweep, Phase 1,
    the plan, Phase 2 in two rounds and the report section): both do work, every row runs once,
    and the bundle is the in-process one, byte for byte. Every bundle file (the bits export,
    the image, the motion set...) is streamed to the file store (``CEF_INLINE_FILE_BYTES=0``),
    served from there and deleted with the campaign."""
    from cefsim.campaign import bundle_files
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    spec = copy.deepcopy(TINY_SPEC)
    spec["motion_set"]["seed"] = 11  # nothing stored yet
    spec["environments"]["densities"] = ["D1"]
    spec["margin"] = "relative"  # the default, said: Phase 2 in rounds (SPEC §6)
    report, results = run_campaign(parse_spec(spec))
    expected = bundle_files(results, report)
    rounds = {label: d["margin"]["rounds"] for label, d in report["densities"].items()}
    assert rounds == {"D1": 2} and all(d["margin"]["met"] for d in report["densities"].values())
    env = {"CEF_DATABASE_URL": pg_url, "CEF_BROKER_URL": REDIS, "CEF_QUEUE": queue_name,
           "CEF_SHARD_MOTIONS": "8", "CEF_DATA_DIR": str(tmp_path), "CEF_NUMBA_THREADS": "1",
           "CEF_INLINE_FILE_BYTES": "0"}
    bits = f"bits-{spec['accelerator']}.parquet"
    with LocalService(env, workers=2, log_dir=tmp_path / "logs") as service, CefClient(service.url) as client:
        status = client.wait(client.submit(spec)["id"], timeout=240)
        assert status["status"] == "succeeded", status
        for name, data in expected.items():
            assert client.download(status["id"], name, tmp_path / "out").read_bytes() == data, name
        stored = tmp_path / "files" / status["id"] / bits
        assert stored.read_bytes() == expected[bits]
        engine = create_engine(pg_url)
        with engine.connect() as conn:
            rows = conn.execute(text("SELECT name, data IS NULL, path, size FROM files WHERE campaign_id = :c"),
                                {"c": status["id"]}).all()
        engine.dispose()
        # every bundle file was streamed to the file store, the image and motion set too
        assert sorted(rows) == sorted((name, True, f"{status['id']}/{name}", len(data)) for name, data in expected.items())
        rows = {kind: _shards(pg_url, status["id"], kind) for kind in ("sweep", "phase1", "plan", "phase2", "report")}
        client.delete(status["id"])
        assert not stored.parent.exists()
    for log in ("worker-0.log", "worker-1.log"):
        assert "succeeded in" in (tmp_path / "logs" / log).read_text(), f"{log}: this worker did nothing"
    # 12 Phase 2 shards per round: the service ran each density's rounds as run_campaign did
    phase2_rows = 12 * sum(rounds.values())
    assert {kind: len(r) for kind, r in rows.items()} == {"sweep": 2, "phase1": 12, "plan": 1, "phase2": phase2_rows,
                                                         "report": 1}
    assert all(r == ("done", 1) for kind_rows in rows.values() for r in kind_rows)


def test_embedded_default_no_redis(tmp_path, in_process_bundle, capsys, monkeypatch):
    """Also: the first start issues a local key into the data dir, which cef reads."""
    monkeypatch.setenv("CEF_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("CEF_API_KEY", raising=False)
    env = {"CEF_DATA_DIR": str(tmp_path), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "",
           "CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_BROKER_POLL_INTERVAL": "0.1"}
    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service:
        assert (tmp_path / "api-key").stat().st_mode & 0o777 == 0o600
        assert str(tmp_path / "api-key") in (tmp_path / "logs" / "api.log").read_text()
        assert cef_cli(["--url", service.url, "--key", "wrong", "list"]) == 2
        assert "HTTP 401" in capsys.readouterr().err
        spec_file = tmp_path / "spec.json"
        spec_file.write_text(json.dumps(TINY_SPEC))
        assert cef_cli(["--url", service.url, "submit", str(spec_file), "--watch"]) == 0
        captured = capsys.readouterr()
        campaign_id = captured.out.split()[0]
        # Not a terminal: a line per phase, in order, instead of a bar redrawn with \r.
        phases = watch_phases(captured.err)
        order = ["queued", "prepare", "phase1", "phase2", "report", "done"]
        assert phases[-1] == "done" and "\r" not in captured.err
        assert phases == sorted(set(phases), key=order.index), captured.err
        assert cef_cli(["--url", service.url, "download", campaign_id, "--all", "--out", str(tmp_path / "out")]) == 0
        assert len(capsys.readouterr().out.splitlines()) == len(in_process_bundle) == 8  # checksums.json too
        for name, data in in_process_bundle.items():
            assert (tmp_path / "out" / name).read_bytes() == data, name
        assert cef_cli(["--url", service.url, "placement", campaign_id, "--budget", "0.1", "--csv"]) == 0
        assert capsys.readouterr().out.startswith("motion,address,bits,fit\n")
        assert cef_cli(["--url", service.url, "status", "nope"]) == 2
    assert (tmp_path / "cef.sqlite").exists() and (tmp_path / "broker.sqlite").exists()

# Worker, broker, API and database faults: test_faults.py.
