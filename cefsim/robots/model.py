"""Robot kinematic and collision model read from the package URDFs, with batch FK in NumPy.

A robot is a tree of links (SPEC §16). Link 0 is the base; link ``i > 0`` hangs from its
parent by one URDF joint (revolute, continuous, prismatic or fixed). The joints on the
chain from the base to the end link are actuated (the pose columns); every other joint
(fingers, side branches) stays at zero, so its links ride along with their parent.
Collision geometry comes in three kinds, each voxelized conservatively:

- capsules: a segment ``p0..p1`` in the link frame and a radius (a sphere is a capsule
  of zero length; URDF capsules lie along the local z of their ``<origin>``, ``length``
  being the cylinder part, as pybullet reads them);
- boxes: a pose in the link frame and half extents;
- convex solids (meshes and cylinders, :mod:`cefsim.robots.convex`): hull vertices and
  supporting half-spaces in the link frame. pybullet collides a mesh as its convex hull,
  which contains the mesh; a cylinder is bounded by a circumscribed prism.

All lengths are metres, angles radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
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


def _origin(element) -> np.ndarray:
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


@dataclass(frozen=True)
class Convexes:
    """Convex solids in their link frames, packed flat (CSR) for the numba voxelizer.

    Solid ``k`` belongs to link ``link[k]``; its hull vertices are
    ``vertices[vertex_ptr[k]:vertex_ptr[k+1]]`` ``(·, 3)`` m and it lies inside every
    half-space ``normals[f] · x <= offsets[f]`` for ``f`` in ``plane_ptr[k]:plane_ptr[k+1]``
    (unit normals; each offset is the maximum of ``normal · vertex`` over the hull vertices,
    so every plane supports the hull).
    """

    link: np.ndarray
    vertex_ptr: np.ndarray
    vertices: np.ndarray
    plane_ptr: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray

    @classmethod
    def empty(cls) -> Convexes:
        return cls(np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros((0, 3)), np.zeros(1, np.int64),
                   np.zeros((0, 3)), np.zeros(0))

    def __len__(self) -> int:
        return int(self.link.shape[0])


REVOLUTE, PRISMATIC = 0, 1


@dataclass(frozen=True, eq=False)
class Robot:
    """A robot arm: a tree of links whose chain from the base to the end link is actuated.

    Attributes
    ----------
    name : str
        Built-in name or ``urdf-…`` id.
    dof : int
        Number of actuated joints (those on the chain to the end link).
    joint_limits : float array, shape (dof, 2)
        ``[lower, upper]`` per joint, rad (revolute) or m (prismatic); continuous joints
        are limited to ``±π``.
    link_names : tuple of str, length L
        Link 0 is the base; parents come before their children.
    parent : int array, shape (L,)
        Parent link of each link, ``-1`` for the base.
    joint_origin : float array, shape (L, 4, 4)
        Pose of each link's joint frame in its parent's frame (identity for the base).
    joint_axis : float array, shape (L, 3)
        Unit joint axis in the joint frame.
    joint_index : int array, shape (L,)
        Index into the configuration vector, ``-1`` for the base, fixed joints and joints
        off the chain (held at zero).
    capsules, boxes, convexes : Capsules, Boxes, Convexes
        Collision geometry.
    urdf_path : Path
    joint_kind : int array, shape (L,)
        :data:`REVOLUTE` or :data:`PRISMATIC` for actuated links (ignored elsewhere).
    joint_names : tuple of str, length dof
        URDF names of the actuated joints, in configuration order.
    content_sha256 : str
        Hex SHA-256 of the source's canonical content (:func:`cefsim.robots.urdf.canonical_content`).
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
    convexes: Convexes = field(default_factory=Convexes.empty)
    joint_kind: np.ndarray | None = None
    joint_names: tuple[str, ...] = ()
    content_sha256: str = ""

    @property
    def n_links(self) -> int:
        """``L``, links including the base and frame-only links."""
        return len(self.link_names)

    def _prismatic(self, link: int) -> bool:
        return self.joint_kind is not None and self.joint_kind[link] == PRISMATIC

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Link frames in the base frame.

        Parameters
        ----------
        q : float array, shape (n, dof)
            Joint values, rad (revolute) or m (prismatic).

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
            if j < 0:
                frames[:, link] = t
            elif self._prismatic(link):
                shift = np.tile(np.eye(4), (q.shape[0], 1, 1))
                shift[:, :3, 3] = q[:, j, None] * self.joint_axis[link]
                frames[:, link] = t @ shift
            else:
                frames[:, link] = t @ axis_rotations(self.joint_axis[link], q[:, j])
        return frames

    def capsule_segments(self, frames: np.ndarray) -> np.ndarray:
        """Capsule end points in the base frame, shape ``(n, C, 2, 3)``, from ``fk`` frames."""
        t = frames[:, self.capsules.link]
        ends = np.stack([self.capsules.p0, self.capsules.p1], axis=1)  # (C, 2, 3)
        return np.einsum("ncij,ckj->ncki", t[..., :3, :3], ends) + t[:, :, None, :3, 3]

    def box_poses(self, frames: np.ndarray) -> np.ndarray:
        """Box poses in the base frame, shape ``(n, B, 4, 4)``, from ``fk`` frames."""
        return frames[:, self.boxes.link] @ self.boxes.pose

    def convex_poses(self, frames: np.ndarray) -> np.ndarray:
        """Poses of the convex solids' link frames, shape ``(n, K, 4, 4)``, from ``fk`` frames."""
        return frames[:, self.convexes.link]

    def link_extent(self) -> np.ndarray:
        """Largest distance of each link's geometry from its own frame origin, shape ``(L,)`` m
        (0 for links without geometry)."""
        extent = np.zeros(self.n_links)
        cap = np.maximum(np.linalg.norm(self.capsules.p0, axis=1), np.linalg.norm(self.capsules.p1, axis=1))
        np.maximum.at(extent, self.capsules.link, cap + self.capsules.radius)
        box = np.linalg.norm(self.boxes.pose[:, :3, 3], axis=1) + np.linalg.norm(self.boxes.half, axis=1)
        np.maximum.at(extent, self.boxes.link, box)
        c = self.convexes
        if len(c):
            norms = np.linalg.norm(c.vertices, axis=1)
            far = np.maximum.reduceat(norms, c.vertex_ptr[:-1]) if len(norms) else np.zeros(len(c))
            np.maximum.at(extent, c.link, far)
        return extent

    def _offsets(self) -> np.ndarray:
        """Largest distance of each link's frame origin from its parent's, shape ``(L,)`` m
        (a prismatic joint adds its largest travel)."""
        offset = np.linalg.norm(self.joint_origin[:, :3, 3], axis=1)
        for link in range(1, self.n_links):
            if self.joint_index[link] >= 0 and self._prismatic(link):
                offset[link] += np.abs(self.joint_limits[self.joint_index[link]]).max()
        return offset

    def distal_radius(self) -> np.ndarray:
        """Upper bound on how far a unit change of joint ``j`` moves any geometry point,
        shape ``(dof,)`` (m per rad; 1 m per m for a prismatic joint).

        Turning joint ``j`` by ``Δ`` rad moves no point of the robot by more than
        ``Δ · distal_radius()[j]`` (the distance from the joint origin to the farthest
        point it carries); sliding a prismatic joint by ``Δ`` m moves its points by ``Δ``.
        Summing over joints bounds the motion of every point along a straight C-space
        segment (triangle inequality along the chain).
        """
        radius = np.zeros(self.dof)
        extent = self.link_extent()
        offset = self._offsets()
        for link in range(1, self.n_links):
            # Walk up from `link`, accumulating the chain length to each ancestor joint.
            reach, node = extent[link], link
            while node > 0:
                j = self.joint_index[node]
                if j >= 0:
                    radius[j] = max(radius[j], 1.0 if self._prismatic(node) else reach)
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
        offset = self._offsets()
        chain = np.zeros(self.n_links)
        for link in range(1, self.n_links):
            chain[link] = chain[self.parent[link]] + offset[link]
        return float(np.max(np.where(extent > 0, chain + extent, 0.0)))

    def geometry_links(self) -> np.ndarray:
        """Indices of links that carry collision geometry, ascending."""
        return np.unique(np.concatenate([self.capsules.link, self.boxes.link, self.convexes.link]))

    def rigidly_joined(self, a: int, b: int) -> bool:
        """Whether no actuated joint lies on the tree path between links ``a`` and ``b``
        (their relative pose never changes)."""
        def up(link: int) -> list[int]:
            path = [link]
            while path[-1] > 0:
                path.append(int(self.parent[path[-1]]))
            return path

        pa, pb = up(a), up(b)
        common = next(x for x in pa if x in pb)
        moving = [x for x in pa[: pa.index(common)] + pb[: pb.index(common)] if self.joint_index[x] >= 0]
        return not moving
