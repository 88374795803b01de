"""Robot kinematic and collision model read from the package URDFs, with batch FK in NumPy.

A robot is a serial chain of links. Link 0 is the base; link ``i > 0`` hangs from its
parent by one URDF joint (revolute, continuous or fixed). Collision geometry is made of
two primitives only, which the voxelizer handles exactly:

- capsules: a segment ``p0..p1`` in the link frame and a radius (a sphere is a capsule
  of zero length; URDF capsules lie along the local z of their ``<origin>``, ``length``
  being the cylinder part, as pybullet reads them);
- boxes: a pose in the link frame and half extents.

All lengths are metres, angles radians.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATA_DIR = Path(__file__).with_name("data")


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z), shape ``(3,)`` → rotation, shape ``(3, 3)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def homogeneous(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Rotation ``(3, 3)`` and translation ``(3,)`` → transform ``(4, 4)``."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def _numbers(text: str) -> np.ndarray:
    """URDF numbers → float64 array, read exactly as written. pybullet's URDF importer reads
    them in double precision too (``getJointInfo`` returns joint origin 0.15675 exactly and
    ``getCollisionShapeData`` the exact radii), so no rounding is applied here."""
    return np.array([float(v) for v in text.split()], dtype=np.float64)


def _origin(element: ET.Element | None) -> np.ndarray:
    """The transform of a URDF ``<origin>`` element (identity when absent)."""
    if element is None:
        return np.eye(4)
    rpy = _numbers(element.get("rpy", "0 0 0"))
    return homogeneous(rpy_matrix(rpy), _numbers(element.get("xyz", "0 0 0")))


def axis_rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations about a unit ``axis`` ``(3,)`` by ``angle`` ``(n,)`` → transforms ``(n, 4, 4)``
    (Rodrigues' formula)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    t = np.zeros((angle.shape[0], 4, 4))
    t[:, :3, :3] = np.eye(3) + s * k + (1.0 - c) * (k @ k)
    t[:, 3, 3] = 1.0
    return t


@dataclass(frozen=True)
class Capsules:
    """Capsules in their link frames: ``link`` ``(C,)``, ``p0``/``p1`` ``(C, 3)`` m, ``radius`` ``(C,)`` m."""

    link: np.ndarray
    p0: np.ndarray
    p1: np.ndarray
    radius: np.ndarray


@dataclass(frozen=True)
class Boxes:
    """Boxes in their link frames: ``link`` ``(B,)``, ``pose`` ``(B, 4, 4)``, ``half`` ``(B, 3)`` m."""

    link: np.ndarray
    pose: np.ndarray
    half: np.ndarray


@dataclass(frozen=True, eq=False)
class Robot:
    """A serial robot arm.

    Attributes
    ----------
    name : str
    dof : int
        Number of actuated joints.
    joint_limits : float array, shape (dof, 2)
        ``[lower, upper]`` per joint, rad; continuous joints are limited to ``±π``.
    link_names : tuple of str, length L
        Link 0 is the base.
    parent : int array, shape (L,)
        Parent link of each link, ``-1`` for the base.
    joint_origin : float array, shape (L, 4, 4)
        Pose of each link's joint frame in its parent's frame (identity for the base).
    joint_axis : float array, shape (L, 3)
        Unit joint axis in the joint frame.
    joint_index : int array, shape (L,)
        Index into the configuration vector, ``-1`` for the base and fixed joints.
    capsules, boxes : Capsules, Boxes
        Collision geometry.
    urdf_path : Path
    """

    name: str
    dof: int
    joint_limits: np.ndarray
    link_names: tuple[str, ...]
    parent: np.ndarray
    joint_origin: np.ndarray
    joint_axis: np.ndarray
    joint_index: np.ndarray
    capsules: Capsules
    boxes: Boxes
    urdf_path: Path

    @property
    def n_links(self) -> int:
        """``L``, links including the base and frame-only links."""
        return len(self.link_names)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Link frames in the base frame.

        Parameters
        ----------
        q : float array, shape (n, dof)
            Joint angles, rad.

        Returns
        -------
        float array, shape (n, L, 4, 4)
            Homogeneous transform of every link frame.
        """
        q = np.asarray(q, dtype=np.float64).reshape(-1, self.dof)
        frames = np.empty((q.shape[0], self.n_links, 4, 4))
        frames[:, 0] = np.eye(4)
        for link in range(1, self.n_links):
            t = frames[:, self.parent[link]] @ self.joint_origin[link]
            j = self.joint_index[link]
            frames[:, link] = t if j < 0 else t @ axis_rotations(self.joint_axis[link], q[:, j])
        return frames

    def capsule_segments(self, frames: np.ndarray) -> np.ndarray:
        """Capsule end points in the base frame, shape ``(n, C, 2, 3)``, from ``fk`` frames."""
        t = frames[:, self.capsules.link]
        ends = np.stack([self.capsules.p0, self.capsules.p1], axis=1)  # (C, 2, 3)
        return np.einsum("ncij,ckj->ncki", t[..., :3, :3], ends) + t[:, :, None, :3, 3]

    def box_poses(self, frames: np.ndarray) -> np.ndarray:
        """Box poses in the base frame, shape ``(n, B, 4, 4)``, from ``fk`` frames."""
        return frames[:, self.boxes.link] @ self.boxes.pose

    def link_extent(self) -> np.ndarray:
        """Largest distance of each link's geometry from its own frame origin, shape ``(L,)`` m
        (0 for links without geometry)."""
        extent = np.zeros(self.n_links)
        cap = np.maximum(np.linalg.norm(self.capsules.p0, axis=1), np.linalg.norm(self.capsules.p1, axis=1))
        np.maximum.at(extent, self.capsules.link, cap + self.capsules.radius)
        box = np.linalg.norm(self.boxes.pose[:, :3, 3], axis=1) + np.linalg.norm(self.boxes.half, axis=1)
        np.maximum.at(extent, self.boxes.link, box)
        return extent

    def distal_radius(self) -> np.ndarray:
        """Upper bound on the distance of any geometry point moved by joint ``j`` from that
        joint's origin, shape ``(dof,)`` m.

        Turning joint ``j`` by ``Δ`` rad moves no point of the robot by more than
        ``Δ · distal_radius()[j]``; summing over joints bounds the motion of every point
        along a straight C-space segment (triangle inequality along the chain).
        """
        radius = np.zeros(self.dof)
        extent = self.link_extent()
        offset = np.linalg.norm(self.joint_origin[:, :3, 3], axis=1)
        for link in range(1, self.n_links):
            # Walk up from `link`, accumulating the chain length to each ancestor joint.
            reach, node = extent[link], link
            while node > 0:
                j = self.joint_index[node]
                if j >= 0:
                    radius[j] = max(radius[j], reach)
                reach += offset[node]
                node = self.parent[node]
        return radius

    @property
    def reach_m(self) -> float:
        """Largest distance of any collision-geometry point from the base origin, m.

        An analytic upper bound (chain lengths plus each link's extent), so the geometry
        fits the SPEC §1 cube of side ``2·reach_m`` in every configuration. For these
        straight arms it is attained when the arm is stretched out.
        """
        extent = self.link_extent()
        offset = np.linalg.norm(self.joint_origin[:, :3, 3], axis=1)
        chain = np.zeros(self.n_links)
        for link in range(1, self.n_links):
            chain[link] = chain[self.parent[link]] + offset[link]
        return float(np.max(np.where(extent > 0, chain + extent, 0.0)))

    def geometry_links(self) -> np.ndarray:
        """Indices of links that carry collision geometry, ascending."""
        return np.unique(np.concatenate([self.capsules.link, self.boxes.link]))


def _shapes(links: list[ET.Element]) -> tuple[Capsules, Boxes]:
    """Collision primitives of the URDF ``<link>`` elements, in link order."""
    cap_link, p0, p1, radius, box_link, box_pose, half = [], [], [], [], [], [], []
    for index, link in enumerate(links):
        for collision in link.findall("collision"):
            pose = _origin(collision.find("origin"))
            geometry = collision.find("geometry")[0]
            if geometry.tag in ("capsule", "sphere"):
                length = _numbers(geometry.get("length", "0"))[0]
                axis = pose[:3, 2] * (length / 2.0)
                cap_link.append(index)
                p0.append(pose[:3, 3] - axis)
                p1.append(pose[:3, 3] + axis)
                radius.append(_numbers(geometry.get("radius"))[0])
            elif geometry.tag == "box":
                box_link.append(index)
                box_pose.append(pose)
                half.append(_numbers(geometry.get("size")) / 2.0)
            else:
                raise ValueError(f"unsupported collision geometry <{geometry.tag}> in {link.get('name')}")
    capsules = Capsules(
        np.array(cap_link, dtype=np.int64), np.array(p0).reshape(-1, 3), np.array(p1).reshape(-1, 3), np.array(radius)
    )
    boxes = Boxes(np.array(box_link, dtype=np.int64), np.array(box_pose).reshape(-1, 4, 4), np.array(half).reshape(-1, 3))
    return capsules, boxes


def parse_urdf(name: str, path: Path) -> Robot:
    """Read a serial-chain URDF whose joints are listed parent-first."""
    root = ET.parse(path).getroot()
    joints = root.findall("joint")
    child_names = {j.find("child").get("link") for j in joints}
    base = next(link.get("name") for link in root.findall("link") if link.get("name") not in child_names)
    names = [base] + [j.find("child").get("link") for j in joints]
    by_name = {link.get("name"): link for link in root.findall("link")}
    n = len(names)
    parent = np.full(n, -1, dtype=np.int64)
    origin = np.tile(np.eye(4), (n, 1, 1))
    axis = np.zeros((n, 3))
    joint_index = np.full(n, -1, dtype=np.int64)
    limits = []
    for i, joint in enumerate(joints, start=1):
        parent[i] = names.index(joint.find("parent").get("link"))
        origin[i] = _origin(joint.find("origin"))
        kind = joint.get("type")
        if kind == "fixed":
            continue
        a = _numbers(joint.find("axis").get("xyz"))
        axis[i] = a / np.linalg.norm(a)
        joint_index[i] = len(limits)
        if kind == "continuous":
            limits.append((-np.pi, np.pi))
        else:
            limit = joint.find("limit")
            limits.append((_numbers(limit.get("lower"))[0], _numbers(limit.get("upper"))[0]))
    capsules, boxes = _shapes([by_name[nm] for nm in names])
    return Robot(
        name=name,
        dof=len(limits),
        joint_limits=np.array(limits),
        link_names=tuple(names),
        parent=parent,
        joint_origin=origin,
        joint_axis=axis,
        joint_index=joint_index,
        capsules=capsules,
        boxes=boxes,
        urdf_path=path,
    )
