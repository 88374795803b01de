"""The ``cef`` commands, flags and choices test_cli_live.py does not run, against a live
service (real cef-api and cef-worker on the embedded default): a robot uploaded with
``cef robot upload --end-link`` and a campaign on it submitted from stdin (``cef submit -``),
``cef list --limit/--offset``, every ``cef report --part``, ``cef placement --heuristic
--density`` (after the API's 503 while the worker builds that map, and its resolution),
a study listed (``cef study list --limit/--offset`` and ``GET /v1/studies``) and each
``cef study report --file``; HEAD on the file routes through uvicorn."""

from __future__ import annotations

import copy
import io
import json
import time

import httpx
import pytest

from services.client.cli import main as cef
from services.launcher import LocalService
from tests.cefsim.robot_files import arm_zip

from .conftest import SHARD_MOTIONS, TINY_SPEC

pytestmark = pytest.mark.integration


def test_cef_flags_live(tmp_path, capsys, monkeypatch):
    data = tmp_path / "data"
    monkeypatch.setenv("CEF_DATA_DIR", str(data))  # cef reads the local key from here
    monkeypatch.delenv("CEF_API_KEY", raising=False)
    monkeypatch.delenv("CEF_URL", raising=False)
    env = {"CEF_DATA_DIR": str(data), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "",
           "CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_BROKER_POLL_INTERVAL": "0.1", "CEF_NUMBA_THREADS": "1",
           # GET /placement answers at once: 503 + Retry-After until the worker stored the map.
           "CEF_PLACEMENT_WAIT": "0"}
    archive = tmp_path / "arm.zip"
    archive.write_bytes(arm_zip())

    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service:
        url = ["--url", service.url]
        key = (data / "api-key").read_text().strip()
        http = httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {key}"}, timeout=60)

        # robot upload: --end-link picks the chain (the slider: 3 joints), the default the deepest link.
        assert cef([*url, "robot", "upload", str(archive), "--end-link", "slider"]) == 0
        out, err = capsys.readouterr()
        short = out.strip()
        assert short.startswith("urdf-") and "dof 3  joints shoulder elbow slide " in err, err
        assert cef([*url, "robot", "upload", str(archive)]) == 0
        out, err = capsys.readouterr()
        robot = out.strip()
        assert robot != short and "dof 4  joints shoulder elbow slide wrist " in err, err
        assert cef([*url, "robot", "list"]) == 0
        listed = capsys.readouterr().out
        assert f"{short}\t3 DOF" in listed and f"{robot}\t4 DOF" in listed and "jaco2\t" in listed

        # submit - : the spec on stdin, naming the uploaded robot.
        spec = copy.deepcopy(TINY_SPEC)
        spec["robot"] = robot
        spec["environments"]["densities"] = ["D1"]
        monkeypatch.setattr("sys.stdin", io.StringIO(json.dumps(spec)))
        assert cef([*url, "submit", "-", "--watch"]) == 0
        out = capsys.readouterr().out
        campaign_id = out.split()[0]
        assert f"{campaign_id}  succeeded" in out.splitlines()[-1], out
        assert http.get(f"/v1/campaigns/{campaign_id}").json()["spec"]["robot"] == robot

        # report --part: each slice is that part of report.json.
        assert cef([*url, "report", campaign_id]) == 0
        report = json.loads(capsys.readouterr().out)
        for part, key_ in (("cef-groups", "cef_groups"), ("sdc", "p_sdc"), ("sil", "sil"), ("mitigation", "mitigation")):
            assert cef([*url, "report", campaign_id, "--part", part]) == 0
            got = json.loads(capsys.readouterr().out)
            assert got["densities"]["D1"] == (report["densities"]["D1"][key_] if part != "sdc" else
                                              {"p_sdc": report["densities"]["D1"]["p_sdc"],
                                               "fi_runs": report["densities"]["D1"]["fi_runs"]}), part

        # placement: 503 + Retry-After while the worker builds the map, then the map.
        heuristic = next(h for h in report["densities"]["D1"]["mitigation"]["curves"] if h != "cef")
        query = {"budget": 0.2, "heuristic": heuristic, "density": "D1"}
        first = http.get(f"/v1/campaigns/{campaign_id}/placement", params=query)
        assert first.status_code == 503, first.text
        assert first.headers["retry-after"] == "5" and first.json()["detail"][0]["field"] == "placement"
        deadline = time.monotonic() + 180
        while (answer := http.get(f"/v1/campaigns/{campaign_id}/placement", params=query)).status_code == 503:
            assert time.monotonic() < deadline, "the placement map was never built"
            time.sleep(0.5)
        assert answer.status_code == 200, answer.text
        assert cef([*url, "placement", campaign_id, "--budget", "0.2", "--heuristic", heuristic, "--density", "D1"]) == 0
        assert json.loads(capsys.readouterr().out) == answer.json()
        assert answer.json()["density"] == "D1"
        assert cef([*url, "placement", campaign_id, "--budget", "0.2", "--density", "D9"]) == 2
        assert "density" in capsys.readouterr().err

        # HEAD on the file routes (uvicorn): GET's headers, no body.
        assert http.get(f"/v1/campaigns/{campaign_id}/files").json()["files"]
        for path in (f"/v1/campaigns/{campaign_id}/files/report.json", f"/v1/campaigns/{campaign_id}/report.html"):
            got, head = http.get(path), http.head(path)
            assert head.status_code == 200 and head.content == b"", (path, head.status_code)
            assert head.headers["content-type"] == got.headers["content-type"]
        head = http.head(f"/v1/campaigns/{campaign_id}/files/report.json")
        assert int(head.headers["content-length"]) == len(http.get(f"/v1/campaigns/{campaign_id}/files/report.json").content)

        # a study of one campaign on jaco2, then the lists with --limit and --offset.
        base = {k: v for k, v in copy.deepcopy(TINY_SPEC).items() if k != "accelerator"}
        base["environments"]["densities"] = ["D1"]
        study_file = tmp_path / "study.json"
        study_file.write_text(json.dumps({"name": "one", "base": base, "axes": {"accelerator": ["A2"]}}))
        assert cef([*url, "study", "submit", str(study_file), "--watch"]) == 0
        study_id = capsys.readouterr().out.split()[0]
        assert cef([*url, "study", "list", "--limit", "1", "--offset", "0"]) == 0
        out = capsys.readouterr().out
        assert out.startswith(f"{study_id}  succeeded  one") and out.rstrip().endswith("(1 of 1)"), out
        assert cef([*url, "study", "list", "--offset", "1"]) == 0
        assert capsys.readouterr().out.strip() == "(0 of 1)"
        page = http.get("/v1/studies", params={"limit": 1}).json()
        assert page["total"] == 1 and [s["id"] for s in page["items"]] == [study_id]

        assert cef([*url, "list", "--limit", "1"]) == 0  # newest first: the study's campaign
        out = capsys.readouterr().out
        assert campaign_id not in out and out.rstrip().endswith("(1 of 2)"), out
        assert cef([*url, "list", "--limit", "1", "--offset", "1"]) == 0
        out = capsys.readouterr().out
        assert out.startswith(f"{campaign_id}  succeeded") and out.rstrip().endswith("(1 of 2)"), out

        for name in ("report.json", "report.html", "table.csv"):
            assert cef([*url, "study", "report", study_id, "--file", name]) == 0
            printed = capsys.readouterr().out
            assert printed.encode() == http.get(f"/v1/studies/{study_id}/{name}").content, name
            head = http.head(f"/v1/studies/{study_id}/{name}")
            assert head.status_code == 200 and head.content == b"", (name, head.status_code)
        http.close()
