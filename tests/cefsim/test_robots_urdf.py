"""Robots from URDF files and archives (SPEC §16): model, ids, CLI, every refusal."""

import io
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from cefsim.errors import ParameterError
from cefsim.robots import bullet, load_robot, register_robot_file, robot_summary
from cefsim.robots import urdf as urdf_module
from cefsim.robots.urdf import read_source, robot_id, source_from_upload

from .robot_files import arm_urdf, arm_zip, mesh_files, write_arm, zip_bytes


@pytest.fixture(autouse=True)
def robot_dir(tmp_path, monkeypatch):
    import cefsim.robots as robots

    monkeypatch.setenv("CEFSIM_ROBOT_DIR", str(tmp_path / "robots"))
    monkeypatch.setattr(robots, "_registered", {})
    # and no resolver a service test installed in this process (robots.install())
    monkeypatch.setattr(robots, "_resolvers", [])
    return tmp_path / "robots"


def configs(robot, n, seed):
    low, high = robot.joint_limits.T
    return low + (high - low) * np.random.default_rng(seed).random((n, robot.dof))


def test_every_joint_and_shape_kind_matches_pybullet(tmp_path):
    robot = register_robot_file(write_arm(tmp_path / "arm"))
    assert robot.joint_names == ("shoulder", "elbow", "slide", "wrist")  # finger_joint is off the chain
    assert robot.joint_limits[0].tolist() == [-np.pi, np.pi] and robot.joint_limits[2].tolist() == [-0.05, 0.1]
    assert robot.link_names[-1] == "hand" and "finger" in robot.link_names
    q = configs(robot, 1000, 0)
    ours, theirs = robot.fk(q), bullet.link_poses(robot, q)
    assert np.abs(ours - theirs).max() < 1e-9
    # The finger rides along at zero: fixed relative to the forearm.
    fore, finger = robot.link_names.index("fore"), robot.link_names.index("finger")
    relative = np.linalg.inv(ours[:, fore]) @ ours[:, finger]
    assert np.abs(relative - relative[0]).max() < 1e-12


def test_reach_bounds_every_geometry_point(tmp_path):
    from .robot_files import surface_points

    robot = register_robot_file(write_arm(tmp_path / "arm"))
    frames = robot.fk(configs(robot, 500, 1))
    far = max(np.linalg.norm(np.einsum("nij,kj->nki", frames[:, link, :3, :3], p) + frames[:, link, None, :3, 3], axis=-1).max()
              for link, p in surface_points(robot, 50, 0))
    assert far <= robot.reach_m + 1e-9 and far > 0.5 * robot.reach_m


def test_urdf_file_and_zip_have_one_id(tmp_path):
    from_file = register_robot_file(write_arm(tmp_path / "arm"))
    (tmp_path / "arm.zip").write_bytes(arm_zip())
    from_zip = register_robot_file(tmp_path / "arm.zip")
    assert from_file.name == from_zip.name and from_file.name.startswith("urdf-") and len(from_file.name) == 17
    assert load_robot(from_zip.name) is from_file
    # Different content (one mesh byte, or an end link) is a different robot.
    meshes = mesh_files()
    meshes["meshes/hand.obj"] += b"\n# changed\n"
    other = read_source(write_arm(tmp_path / "other", meshes=meshes))
    assert robot_id(other) != from_file.name
    assert robot_id(read_source(tmp_path / "arm.zip", end_link="fore")) != from_file.name


def test_end_link_picks_the_chain(tmp_path):
    robot = register_robot_file(write_arm(tmp_path / "arm"), end_link="finger")
    assert robot.joint_names == ("shoulder", "elbow", "finger_joint")
    with pytest.raises(ParameterError, match="no link 'nope'"):
        register_robot_file(tmp_path / "arm" / "arm.urdf", end_link="nope")


def test_robot_folder_materialized_by_a_resolver(tmp_path, robot_dir):
    """The service's workers put an upload into $CEFSIM_ROBOT_DIR/<id>/ via a resolver."""
    import cefsim.robots as robots

    data = arm_zip()
    rid = robot_id(source_from_upload("arm.zip", data))
    calls = []

    def resolver(name):
        calls.append(name)
        (robot_dir / name).mkdir(parents=True, exist_ok=True)
        (robot_dir / name / "source.zip").write_bytes(data)

    robots._resolvers.append(resolver)
    try:
        assert load_robot(rid).name == rid and calls == [rid]
    finally:
        robots._resolvers.remove(resolver)
    with pytest.raises(ParameterError, match="unknown robot id"):
        load_robot("urdf-000000000000")


def test_cli_robot_check_and_motion_set(tmp_path):
    (tmp_path / "arm.zip").write_bytes(arm_zip())
    env = {"CEFSIM_ROBOT_DIR": str(tmp_path / "robots"), "PATH": "/usr/bin:/bin"}
    import os

    env["PYTHONPATH"] = os.environ.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-m", "cefsim.cli", "robot", "check", str(tmp_path / "arm.zip")],
                         capture_output=True, text=True, env=env, check=True).stdout
    summary = robot_summary(register_robot_file(tmp_path / "arm.zip"))
    assert f"id      {summary['id']}" in out and "dof     4" in out and "joints  shoulder elbow slide wrist" in out
    bad = subprocess.run([sys.executable, "-m", "cefsim.cli", "robot", "check", str(write_arm(tmp_path / "b", arm_urdf().replace('type="fixed"', 'type="floating"')))],
                         capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "joint" in bad.stderr and "floating" in bad.stderr
    ms = subprocess.run([sys.executable, "-m", "cefsim.cli", "-q", "motion-set", "--robot", str(tmp_path / "arm.zip"),
                         "--poses", "8", "--motions", "6", "--grid", "16", "--out", str(tmp_path / "ms.npz")],
                        capture_output=True, text=True, env=env)
    assert ms.returncode == 0, ms.stderr
    with np.load(tmp_path / "ms.npz") as z:
        assert str(z["robot"]) == summary["id"] and z["joints"].tolist() == ["shoulder", "elbow", "slide", "wrist"]


# --- refusals: each names its problem and leaves nothing behind ----------------------


def refused(data: bytes, field: str, words: str, robot_dir, filename="robot.zip"):
    with pytest.raises(ParameterError) as error:
        source = source_from_upload(filename, data)
        from cefsim.robots import robot_from_source

        robot_from_source(source)
    assert error.value.field == field and words in str(error.value), str(error.value)
    assert not robot_dir.exists() or not any(robot_dir.iterdir())


def with_urdf(text: str, meshes=None) -> bytes:
    return zip_bytes({"arm.urdf": text.encode(), **(mesh_files() if meshes is None else meshes)})


def test_xxe_is_refused(robot_dir, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("top secret")
    xxe = f'<?xml version="1.0"?><!DOCTYPE r [<!ENTITY x SYSTEM "file://{secret}">]>' + arm_urdf().split("?>", 1)[1].replace('name="arm"', 'name="&x;"')
    refused(xxe.encode(), "urdf", "DTDs and XML entities are refused", robot_dir, "arm.urdf")
    bomb = '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;">]><robot name="&b;"/>'
    refused(bomb.encode(), "urdf", "DTDs and XML entities are refused", robot_dir, "arm.urdf")


def test_zip_slip_is_refused(robot_dir):
    for name in ("../evil.stl", "/etc/evil.stl", "a/../../evil.stl", "C:/evil.stl"):
        refused(zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(), name: b"x"}), "file", "outside the archive", robot_dir)
    # A mesh reference that climbs out of the archive.
    refused(with_urdf(arm_urdf().replace("meshes/fore.stl", "../../etc/fore.stl")), "mesh", "outside the archive", robot_dir)


def test_zip_bomb_is_refused_from_headers_and_while_extracting(robot_dir):
    big = b"\0" * (101 << 20)
    refused(zip_bytes({"arm.urdf": arm_urdf().encode(), "pad.bin": big}), "file", "100 MiB uncompressed", robot_dir)
    # A header that understates the size: patch the declared size of pad.bin to 1 KiB.
    data = bytearray(zip_bytes({"arm.urdf": arm_urdf().encode(), "pad.bin": big}))
    archive = zipfile.ZipFile(io.BytesIO(bytes(data)))
    info = archive.getinfo("pad.bin")
    central = data.rfind(b"PK\x01\x02" + data[data.find(b"PK\x01\x02") + 4 : data.find(b"PK\x01\x02") + 4] , 0)
    for sig, offset in ((b"PK\x01\x02", 24), (b"PK\x03\x04", 22)):
        start = 0
        while (start := data.find(sig, start)) >= 0:
            size = int.from_bytes(data[start + offset : start + offset + 4], "little")
            if size == info.file_size:
                data[start + offset : start + offset + 4] = (1024).to_bytes(4, "little")
            start += 4
    with pytest.raises(ParameterError) as error:
        urdf_module.read_zip(bytes(data))
    assert error.value.field == "file"
    assert central is not None


def test_size_and_count_limits(robot_dir, monkeypatch):
    refused(b"PK\x03\x04" + b"\0" * (20 << 20), "file", "20 MiB compressed", robot_dir)
    files = {"arm.urdf": arm_urdf().encode(), **mesh_files(), **{f"extra/{i}.txt": b"" for i in range(200)}}
    refused(zip_bytes(files), "file", "at most 200 files", robot_dir)


def test_ten_million_triangles_are_refused(robot_dir):
    faces = b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * 10**7
    meshes = {**mesh_files(), "meshes/hand.obj": faces}
    refused(with_urdf(arm_urdf(), meshes), "mesh", "10,000,000 triangles", robot_dir)


def test_missing_and_unreadable_meshes(robot_dir):
    meshes = mesh_files()
    del meshes["meshes/hand.obj"]
    refused(with_urdf(arm_urdf(), meshes), "mesh", "missing mesh 'package://arm/meshes/hand.obj'", robot_dir)
    refused(with_urdf(arm_urdf(), {**mesh_files(), "meshes/fore.stl": b"solid x\nfacet garbage"}), "mesh", "unreadable mesh", robot_dir)
    refused(with_urdf(arm_urdf().replace("fore.stl", "fore.dae"), {**mesh_files(), "meshes/fore.dae": b"<x/>"}), "mesh", "not STL or OBJ", robot_dir)


def test_branching_chain_unknown_joint_and_no_geometry(robot_dir):
    branch = arm_urdf(extra_links=f'<link name="other"/>',
                      extra_joints='<joint name="twin" type="revolute"><parent link="frame_only"/><child link="other"/>'
                                   '<axis xyz="0 0 1"/><limit lower="-1" upper="1"/></joint>')
    refused(with_urdf(branch), "end_link", "not a chain", robot_dir)
    refused(with_urdf(arm_urdf().replace('type="prismatic"', 'type="planar"')), "joint", "'planar'", robot_dir)
    bare = "".join(part.split("</collision>")[-1] for part in arm_urdf().split("<collision>"))
    refused(with_urdf(bare), "collision", "no collision geometry", robot_dir)
    refused(b"<robot", "urdf", "not well-formed", robot_dir, "arm.urdf")
    refused(b"PK\x03\x04garbage", "file", "not a readable zip", robot_dir)
