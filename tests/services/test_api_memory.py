"""The API process stays light (SPEC §13): it imports the spec, not the simulator, and
placement maps are computed by a worker, so the API's memory stays flat however many
maps it serves."""

from __future__ import annotations

import copy
import subprocess
import sys

import pytest

from services.client import CefClient
from services.launcher import LocalService

from .conftest import TINY_SPEC

HEAVY = ("numba", "pybullet", "matplotlib", "scipy", "pyarrow", "cefsim.phase1", "cefsim.campaign",
         "cefsim.analysis", "cefsim.environments", "cefsim.motion_set")


def test_api_imports_no_simulator():
    code = ("import sys, services.api.main, services.campaigns.placement; "
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def _peak_rss_kib(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise AssertionError("no VmHWM")


@pytest.mark.integration
def test_api_memory_flat_while_serving_placement(tmp_path, monkeypatch):
    spec = copy.deepcopy(TINY_SPEC)
    spec.update(accelerator="A1", mode="exhaustive")  # the most per-bit rows of the small campaigns
    spec["motion_set"] = {"poses": 96, "motions": 192, "grid": 16, "seed": 5}
    monkeypatch.setenv("CEF_DATA_DIR", str(tmp_path))  # the client reads the local key there
    monkeypatch.delenv("CEF_API_KEY", raising=False)
    env = {"CEF_DATA_DIR": str(tmp_path), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "", "CEF_BROKER_POLL_INTERVAL": "0.1"}
    with LocalService(env, log_dir=tmp_path / "logs") as service, \
            CefClient(service.url) as client:
        campaign_id = client.submit(spec)["id"]
        assert client.wait(campaign_id, timeout=300)["status"] == "succeeded"
        queries = [(h, b) for h in ("cef", "cs_volume", "bit_position", "uniform", "ideal", "access_frequency")
                   for b in (0.01, 0.1, 0.5, 1.0)]
        peaks = []
        for _round in range(3):  # the first computes every map on the worker, the others serve them
            for heuristic, budget in queries:
                result = client.placement(campaign_id, budget, heuristic, density="D2")
                assert result["heuristic"] == heuristic and result["fit_left"] <= result["fit_total"] + 1e-9
            peaks.append(_peak_rss_kib(service.api.pid))
        worker_log = (tmp_path / "logs" / "worker-0.log").read_text()
    assert worker_log.count("cef.placement") >= len(queries)  # computed there, not in the API
    # Serving 48 more maps leaves the API's peak where one round of them put it.
    assert peaks[2] - peaks[0] < 10 * 1024, f"API peak RSS grew by {(peaks[2] - peaks[0]) / 1024:.0f} MiB"
