"""POST/GET /v1/robots in process (eager Celery, SQLite): round trip, ownership, refusals."""

from __future__ import annotations

import copy

import pytest

from tests.cefsim.robot_files import arm_urdf, arm_zip, mesh_files, zip_bytes

from .conftest import TINY_SPEC


def stored_robot_count() -> int:
    from sqlalchemy import func, select

    from services.database import session_scope
    from services.robots.models import UploadedRobot

    with session_scope() as db_session:
        return db_session.scalar(select(func.count()).select_from(UploadedRobot))


def upload(client, data: bytes, name="arm.zip", headers=None, **form):
    return client.post("/v1/robots", files={"file": (name, data, "application/octet-stream")}, data=form,
                       headers=headers or {})


@pytest.fixture(scope="module")
def uploaded(client) -> dict:
    response = upload(client, arm_zip())
    assert response.status_code == 201, response.text
    return response.json()


def test_upload_answers_201_with_the_summary(client, uploaded):
    assert uploaded["id"].startswith("urdf-") and uploaded["dof"] == 4
    assert uploaded["joints"] == ["shoulder", "elbow", "slide", "wrist"] and "finger" in uploaded["links"]
    assert uploaded["reach_m"] > 0
    again = upload(client, arm_zip())
    assert again.status_code == 201 and again.json()["id"] == uploaded["id"]
    assert client.get(f"/v1/robots/{uploaded['id']}").json()["dof"] == 4
    listed = client.get("/v1/robots").json()["items"]
    assert [r["id"] for r in listed[:5]] == ["jaco2", "puma761", "al5d", "kuka_iiwa", "panda"]
    assert uploaded["id"] in [r["id"] for r in listed]


def test_another_keys_robot_is_404_and_refused_in_a_campaign(client, uploaded, unit_env):
    other = {"Authorization": f"Bearer {unit_env['other_key']}"}
    assert client.get(f"/v1/robots/{uploaded['id']}", headers=other).status_code == 404
    assert uploaded["id"] not in [r["id"] for r in client.get("/v1/robots", headers=other).json()["items"]]
    spec = {**copy.deepcopy(TINY_SPEC), "robot": uploaded["id"]}
    response = client.post("/v1/campaigns", json=spec, headers=other)
    assert response.status_code == 404 and response.json()["detail"][0]["field"] == "robot"  # SPEC §16: as unknown


def test_campaign_with_an_uploaded_robot_succeeds(client, uploaded):
    spec = copy.deepcopy(TINY_SPEC)
    spec["robot"] = uploaded["id"]
    spec["environments"]["densities"] = ["D1"]
    response = client.post("/v1/campaigns", json=spec)
    assert response.status_code == 202, response.text
    campaign = client.get(response.headers["Location"]).json()
    assert campaign["status"] == "succeeded", campaign
    npz = client.get(f"/v1/campaigns/{campaign['id']}/files/motion_set.npz")
    import io

    import numpy as np

    with np.load(io.BytesIO(npz.content)) as z:
        assert str(z["robot"]) == uploaded["id"] and z["joints"].tolist() == uploaded["joints"]


def bad_uploads():
    big = b"\0" * (101 << 20)
    faces = b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * 10**7
    no_hand = {k: v for k, v in mesh_files().items() if k != "meshes/hand.obj"}
    branch = arm_urdf(extra_links='<link name="other"/>',
                      extra_joints='<joint name="twin" type="revolute"><parent link="frame_only"/><child link="other"/>'
                                   '<axis xyz="0 0 1"/><limit lower="-1" upper="1"/></joint>')
    xxe = ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY x SYSTEM "file:///etc/passwd">]>'
           + arm_urdf().split("?>", 1)[1].replace('name="arm"', 'name="&x;"'))
    return [
        ("xxe", xxe.encode(), "arm.urdf", "urdf"),
        ("zip-slip", zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(), "../../evil.stl": b"x"}), "a.zip", "file"),
        ("zip bomb", zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(), "pad.bin": big}), "a.zip", "file"),
        ("1e7 triangles", zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(), "meshes/hand.obj": faces}), "a.zip", "mesh"),
        ("missing mesh", zip_bytes({"arm.urdf": arm_urdf().encode(), **no_hand}), "a.zip", "mesh"),
        ("branching", zip_bytes({"arm.urdf": branch.encode(), **mesh_files()}), "a.zip", "end_link"),
        ("unknown joint", zip_bytes({"arm.urdf": arm_urdf().replace('type="fixed"', 'type="floating"').encode(),
                                     **mesh_files()}), "a.zip", "joint"),
    ]


@pytest.mark.parametrize(("what", "data", "name", "field"), bad_uploads(), ids=[b[0] for b in bad_uploads()])
def test_bad_uploads_are_422_and_nothing_is_stored(client, what, data, name, field):
    before = stored_robot_count()
    response = upload(client, data, name)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"][0]
    assert detail["field"] == field and detail["message"]
    assert stored_robot_count() == before


@pytest.mark.integration
def test_upload_round_trip_through_real_processes(tmp_path):
    """cef robot upload → id → campaign on real cef-api and cef-worker processes (embedded
    SQLite) → the same report.json as `cefsim run --robot FILE.zip`."""
    import json
    import os
    import subprocess
    import sys

    from services.client import CefClient
    from services.client.cli import main as cef_cli
    from services.launcher import LocalService

    from .conftest import SHARD_MOTIONS

    archive = tmp_path / "arm.zip"
    archive.write_bytes(arm_zip())
    spec = copy.deepcopy(TINY_SPEC)
    spec["environments"]["densities"] = ["D1"]
    env = {"CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_DATA_DIR": str(tmp_path / "data")}
    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service, CefClient(service.url, data_dir=tmp_path / "data") as client:
        robot = client.upload_robot(archive)
        assert [r["id"] for r in client.robots()["items"]][-1] == robot["id"]
        spec["robot"] = robot["id"]
        status = client.wait(client.submit(spec)["id"], timeout=600)
        assert status["status"] == "succeeded", status
        served = client.download(status["id"], "report.json", tmp_path / "served").read_bytes()
        key = client._http.headers["Authorization"].split()[1]
        assert cef_cli(["--url", service.url, "--key", key, "robot", "list"]) == 0
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    run = subprocess.run([sys.executable, "-m", "cefsim.cli", "-q", "run", str(tmp_path / "spec.json"), "--robot", str(archive),
                          "--out", str(tmp_path / "local"), "--no-cache"],
                         capture_output=True, text=True, env={**os.environ, "CEFSIM_ROBOT_DIR": str(tmp_path / "cli-robots")})
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "local" / "report.json").read_bytes() == served
