"""Small URDF robots written by the tests (meshes made with trimesh), and an independent
reader of every link's collision surface points."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import trimesh

from cefsim.robots.model import rpy_matrix

INERTIAL = '<inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>'


def arm_urdf(extra_joints: str = "", extra_links: str = "", base_geometry: str | None = None) -> str:
    """A 4-DOF arm with every joint and shape kind: revolute, continuous, prismatic and fixed
    joints; box, cylinder, sphere, capsule, STL (scaled) and OBJ collision geometry; an
    off-chain 'finger' on a revolute joint that must stay at zero."""
    base = base_geometry or '<box size="0.2 0.2 0.1"/>'
    return f"""<?xml version="1.0"?>
<robot name="arm">
  <link name="base">{INERTIAL}<collision><origin xyz="0 0 0.05"/><geometry>{base}</geometry></collision></link>
  <link name="upper">{INERTIAL}
    <collision><origin xyz="0 0 0.15" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.3"/></geometry></collision>
    <collision><origin xyz="0 0 0.3"/><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <link name="fore">{INERTIAL}
    <collision><origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/><geometry><mesh filename="meshes/fore.stl" scale="0.5 1 2"/></geometry></collision>
  </link>
  <link name="slider">{INERTIAL}
    <collision><origin xyz="0 0 0.02" rpy="0.3 0.2 0.1"/><geometry><capsule radius="0.02" length="0.1"/></geometry></collision>
  </link>
  <link name="frame_only"/>
  <link name="hand">{INERTIAL}
    <collision><origin xyz="0.03 0 0.05"/><geometry><mesh filename="package://arm/meshes/hand.obj"/></geometry></collision>
  </link>
  <link name="finger">{INERTIAL}<collision><geometry><box size="0.01 0.01 0.04"/></geometry></collision></link>
  {extra_links}
  <joint name="shoulder" type="continuous"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0 0 0.35" rpy="1.5707963267948966 0 0.3"/><axis xyz="0 1 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="finger_joint" type="revolute"><parent link="fore"/><child link="finger"/>
    <origin xyz="0.05 0.05 0"/><axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="fore"/><child link="slider"/>
    <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="0.1" effort="1" velocity="1"/></joint>
  <joint name="tool_mount" type="fixed"><parent link="slider"/><child link="frame_only"/>
    <origin xyz="0 0 0.08" rpy="0 0 0.5"/></joint>
  <joint name="wrist" type="revolute"><parent link="frame_only"/><child link="hand"/>
    <origin xyz="0 0 0.06"/><axis xyz="1 0 0"/><limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  {extra_joints}
</robot>
"""


def mesh_files() -> dict[str, bytes]:
    fore = trimesh.creation.cylinder(radius=0.03, height=0.2, sections=12)
    hand = trimesh.creation.icosphere(subdivisions=1, radius=0.04)
    hand.vertices[:, 0] *= 1.5
    return {"meshes/fore.stl": fore.export(file_type="stl"), "meshes/hand.obj": hand.export(file_type="obj").encode()}


def write_arm(folder: Path, urdf: str | None = None, meshes: dict[str, bytes] | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in (mesh_files() if meshes is None else meshes).items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    path = folder / "arm.urdf"
    path.write_text(urdf or arm_urdf())
    return path


def zip_bytes(files: dict[str, bytes], compression=zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buffer.getvalue()


def arm_zip(prefix: str = "arm/") -> bytes:
    files = {prefix + "arm.urdf": arm_urdf().encode(), **{prefix + k: v for k, v in mesh_files().items()}}
    return zip_bytes(files)


def _transform(xyz: str, rpy: str) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(np.array([float(v) for v in rpy.split()]))
    t[:3, 3] = [float(v) for v in xyz.split()]
    return t


def surface_points(robot, n: int, seed: int) -> list[tuple[int, np.ndarray]]:
    """``(link index, points (k, 3) in the link frame)`` on and inside every collision shape,
    read from the URDF pybullet loads (not from the model's own tables): all mesh vertices,
    ``n`` sampled surface points per shape, box corners."""
    rng = np.random.default_rng(seed)
    root = ET.parse(robot.urdf_path).getroot()
    folder = Path(robot.urdf_path).parent
    out = []
    for link in root.findall("link"):
        if link.get("name") not in robot.link_names:
            continue
        index = robot.link_names.index(link.get("name"))
        for collision in link.findall("collision"):
            o = collision.find("origin")
            pose = _transform(o.get("xyz", "0 0 0"), o.get("rpy", "0 0 0")) if o is not None else np.eye(4)
            shape = collision.find("geometry")[0]
            if shape.tag == "mesh":
                ref = shape.get("filename").replace("package://", "")
                path = folder / ref
                mesh = trimesh.load_mesh(path if path.exists() else folder / ref.split("/", 1)[1], process=False)
                scale = np.array([float(v) for v in shape.get("scale", "1 1 1").split()])
                points = np.concatenate([mesh.vertices, trimesh.sample.sample_surface(mesh, n, seed=seed)[0]]) * scale
            elif shape.tag == "box":
                half = np.array([float(v) for v in shape.get("size").split()]) / 2
                corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
                face = rng.uniform(-1, 1, (n, 3))
                face[np.arange(n), rng.integers(0, 3, n)] = rng.choice([-1, 1], n)
                points = np.concatenate([corners, face]) * half
            else:
                r = float(shape.get("radius"))
                length = float(shape.get("length", "0"))
                u = rng.normal(size=(n, 3))
                u /= np.linalg.norm(u, axis=1, keepdims=True)
                z = rng.uniform(-length / 2, length / 2, n)
                if shape.tag == "cylinder":  # side, rims and caps
                    side = np.column_stack([r * u[:, :2] / np.linalg.norm(u[:, :2], axis=1, keepdims=True), z])
                    cap = np.column_stack([r * np.sqrt(rng.random(n))[:, None] * side[:, :2] / r,
                                           rng.choice([-length / 2, length / 2], n)])
                    points = np.concatenate([side, cap])
                else:  # sphere, capsule: the segment swept by a ball
                    points = np.column_stack([np.zeros(n), np.zeros(n), z]) + r * u
            out.append((index, points @ pose[:3, :3].T + pose[:3, 3]))
    return out
