"""Hostile uploads against a real cef-api process on SQLite (issue 29, rows 3 and 5):
each is refused (or, for one within the limits, accepted) in seconds while
``GET /v1/healthz`` keeps answering within 1 s, the workspace-filling robot gets its
422 at upload or dry run within 5 s, and the API's own peak RSS stays under 300 MB:
uploads are parsed in a child process, never in the API."""

from __future__ import annotations

import copy
import signal
import threading
import time

import httpx
import numpy as np
import pytest

from tests.cefsim.hostile_files import HOSTILE, filling_base
from tests.cefsim.robot_files import arm_urdf, mesh_files, zip_bytes

from .conftest import TINY_SPEC

pytestmark = pytest.mark.integration
MiB = 1 << 20


def big_mesh_zip() -> bytes:
    """~90 MiB uncompressed, under 20 MiB compressed: a 999,000-face OBJ hand and padding."""
    rng = np.random.default_rng(29)
    vertices = rng.uniform(-0.04, 0.04, (333_000, 3))
    faces = rng.integers(1, len(vertices) + 1, (999_000, 3))
    obj = ("".join(f"v {a:.5f} {b:.5f} {c:.5f}\n" for a, b, c in vertices)
           + "".join(f"f {a} {b} {c}\n" for a, b, c in faces)).encode()
    return zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(), "meshes/hand.obj": obj,
                      "pad.bin": b"\0" * (60 * MiB)})


def peak_rss(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmHWM")


class Prober:
    """GET /v1/healthz every 50 ms from a thread; keeps the slowest answer."""

    def __init__(self, url: str):
        self.url, self.slowest, self.failures = url, 0.0, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx.Client(timeout=5) as http:
            while not self._stop.is_set():
                t = time.monotonic()
                try:
                    ok = http.get(f"{self.url}/v1/healthz").status_code == 200
                except httpx.HTTPError:
                    ok = False
                self.slowest = max(self.slowest, time.monotonic() - t)
                self.failures += not ok
                self._stop.wait(0.05)

    def __enter__(self) -> "Prober":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def test_hostile_uploads_keep_the_api_answering_and_small(tmp_path):
    from services.client import CefClient
    from services.launcher import LocalService

    data = tmp_path / "data"
    with LocalService({"CEF_DATA_DIR": str(data)}, workers=0, log_dir=tmp_path / "logs") as service, \
            CefClient(service.url, data_dir=data) as client:
        auth = client._http.headers.get("Authorization")  # the embedded default's key
        http = httpx.Client(base_url=service.url, headers={"Authorization": auth} if auth else {}, timeout=120)

        def post(payload: bytes, name: str) -> tuple[httpx.Response, float]:
            t = time.monotonic()
            response = http.post("/v1/robots", files={"file": (name, payload, "application/octet-stream")})
            return response, time.monotonic() - t

        with Prober(service.url) as probe:
            for what, payload, name, field, words in HOSTILE:
                response, seconds = post(payload, name)
                assert response.status_code == 422, (what, response.text)
                assert response.json()["detail"][0]["field"] == field, (what, response.text)
                assert seconds < 30, (what, seconds)
            # Row 3: the workspace-filling base. 422 at upload (fills every grid) ...
            response, seconds = post(filling_base(5.0), "a.zip")
            assert response.status_code == 422 and seconds < 5, (response.text, seconds)
            # ... or at the dry run (97 % of the 32³ grid: D4 cannot be reached), within 5 s.
            t = time.monotonic()
            response, _ = post(filling_base(1.2), "a.zip")
            assert response.status_code == 201, response.text
            spec = copy.deepcopy(TINY_SPEC) | {"robot": response.json()["id"]}
            spec["motion_set"]["grid"] = 32
            spec["environments"]["densities"] = ["D4"]
            refused = http.post("/v1/campaigns?dry_run=true", json=spec)
            assert refused.status_code == 422 and "base fills 97 %" in refused.text, refused.text
            assert time.monotonic() - t < 5
            # Row 5: a zip inflating to ~90 MiB of meshes is parsed in the child, not here.
            archive = big_mesh_zip()
            assert len(archive) < 20 * MiB
            response, seconds = post(archive, "big.zip")
            assert response.status_code in (201, 422), response.text
        print(f"healthz slowest {probe.slowest:.3f} s, API peak RSS {peak_rss(service.api.pid) / MiB:.0f} MiB")
        assert probe.failures == 0 and probe.slowest < 1.0, (probe.failures, probe.slowest)
        assert peak_rss(service.api.pid) < 300 * MiB, peak_rss(service.api.pid)
        http.close()
        # Nothing holds the API: SIGTERM stops it at once.
        t = time.monotonic()
        service.api.send_signal(signal.SIGTERM)
        service.api.wait(timeout=15)
        assert time.monotonic() - t < 15
