"""pybullet access: one DIRECT client per process, created lazily, one body per robot.

pybullet is the reference for self-collision and, in the tests, for link poses and
point-in-geometry checks. The client is re-created after ``fork`` (a pybullet client
belongs to the process that opened it), so Celery workers and pools are safe.
"""

from __future__ import annotations

import os
from functools import lru_cache

import numpy as np
import pybullet

from .model import Robot

_client: dict[str, int] = {}


def client() -> int:
    """This process's pybullet DIRECT client id."""
    if _client.get("pid") != os.getpid():
        _body.cache_clear()
        _client["id"] = pybullet.connect(pybullet.DIRECT)
        _client["pid"] = os.getpid()
    return _client["id"]


@lru_cache(maxsize=None)
def _body(urdf_path: str) -> int:
    return pybullet.loadURDF(urdf_path, useFixedBase=True, physicsClientId=client())


def body(robot: Robot) -> int:
    """The robot's pybullet body in this process's client (base at the origin)."""
    client()
    return _body(str(robot.urdf_path))


@lru_cache(maxsize=None)
def _indices(urdf_path: str, link_names: tuple[str, ...], joint_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """pybullet joint index of each actuated joint and pybullet link index of each link
    (actuated joints by URDF name when known, else every non-fixed joint in order)."""
    uid, cid = _body(urdf_path), _client["id"]
    joints, by_name, links = [], {}, {link_names[0]: -1}
    for j in range(pybullet.getNumJoints(uid, physicsClientId=cid)):
        info = pybullet.getJointInfo(uid, j, physicsClientId=cid)
        links[info[12].decode()] = j
        by_name[info[1].decode()] = j
        if info[2] != pybullet.JOINT_FIXED:
            joints.append(j)
    if joint_names:
        joints = [by_name[name] for name in joint_names]
    return np.array(joints), np.array([links[name] for name in link_names])


def indices(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """``(joint_ids (dof,), link_ids (L,))`` of the robot in pybullet (base link ``-1``)."""
    body(robot)
    return _indices(str(robot.urdf_path), robot.link_names, robot.joint_names)


def set_configuration(robot: Robot, q: np.ndarray) -> None:
    """Put the pybullet body in configuration ``q`` ``(dof,)`` rad."""
    uid, cid = body(robot), client()
    for j, angle in zip(indices(robot)[0], q):
        pybullet.resetJointState(uid, int(j), float(angle), physicsClientId=cid)


@lru_cache(maxsize=None)
def _pairs(robot: Robot) -> np.ndarray:
    links = robot.geometry_links()
    pairs = [
        (a, b)
        for i, a in enumerate(links)
        for b in links[i + 1 :]
        if robot.parent[b] != a and robot.parent[a] != b and not robot.rigidly_joined(a, b)
    ]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def collision_pairs(robot: Robot) -> np.ndarray:
    """Link pairs checked for self-collision, shape ``(P, 2)``: every two links with
    geometry that are not joined by a joint (joined links touch at the joint by design)
    and not rigidly joined (no actuated joint between them: their contact never changes,
    e.g. a hand and its fingers held at zero)."""
    return _pairs(robot)


def self_colliding(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Whether each configuration self-collides, per pybullet.

    Parameters
    ----------
    q : float array, shape (n, dof), rad

    Returns
    -------
    bool array, shape (n,)
        True where some checked link pair penetrates (signed distance < 0).
    """
    uid, cid = body(robot), client()
    link_ids = indices(robot)[1]
    pairs = link_ids[collision_pairs(robot)]
    out = np.zeros(len(q), dtype=bool)
    for i, config in enumerate(np.asarray(q, dtype=np.float64)):
        set_configuration(robot, config)
        for a, b in pairs:
            points = pybullet.getClosestPoints(
                uid, uid, 0.0, linkIndexA=int(a), linkIndexB=int(b), physicsClientId=cid
            )
            if any(p[8] < 0.0 for p in points):
                out[i] = True
                break
    return out


def quaternion_matrix(quaternion: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` in pybullet order ``(x, y, z, w)`` → rotations ``(..., 3, 3)``, float64."""
    x, y, z, w = np.moveaxis(np.asarray(quaternion, dtype=np.float64), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def link_frames(states) -> np.ndarray:
    """URDF link frames, shape ``(K, 4, 4)``, from ``K`` ``pybullet.getLinkState(s)`` results,
    composed in float64 as ``COM frame · inverse(local inertial frame)``.

    pybullet's own ``worldLinkFramePosition``/``worldLinkFrameOrientation`` (state indices
    4 and 5) are that same product, but ``b3GetLinkState`` in the client library computes it
    with Bullet3Common's ``b3Transform``, whose ``b3Scalar`` is float32 in the pybullet 3.2.7
    wheel (the same holds for ``multiplyTransforms``: 0.15675 comes back as 0.1567499936, the
    value the previous tolerance blamed on URDF parsing). Indices 0-3
    (the COM frame and the local inertial frame) come from the double-precision server
    unchanged. Reproduction: a joint origin ``z = 0.15675`` with an inertial origin offset
    reports index 4 ``z = 0.15675000846``, i.e. 8.5e-9 m off, and orientations off by 1.5e-7,
    while this composition gives 0.15675 to 1e-16.
    """
    pos = np.array([s[0] for s in states], dtype=np.float64).reshape(-1, 3)
    com = quaternion_matrix(np.array([s[1] for s in states]).reshape(-1, 4))
    inertial_pos = np.array([s[2] for s in states], dtype=np.float64).reshape(-1, 3)
    inertial = quaternion_matrix(np.array([s[3] for s in states]).reshape(-1, 4))
    out = np.tile(np.eye(4), (len(pos), 1, 1))
    out[:, :3, :3] = com @ np.swapaxes(inertial, -1, -2)
    out[:, :3, 3] = pos - np.einsum("kij,kj->ki", out[:, :3, :3], inertial_pos)
    return out


def link_poses(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Link frames computed by pybullet, shape ``(n, L, 4, 4)``, for ``q`` ``(n, dof)``
    (URDF link frames, not COM frames, in float64: see :func:`link_frames`)."""
    uid, cid = body(robot), client()
    link_ids = [int(k) for k in indices(robot)[1][1:]]
    out = np.tile(np.eye(4), (len(q), robot.n_links, 1, 1))
    for i, config in enumerate(np.asarray(q, dtype=np.float64)):
        set_configuration(robot, config)
        states = pybullet.getLinkStates(uid, link_ids, computeForwardKinematics=True, physicsClientId=cid)
        out[i, 1:] = link_frames(states)
    return out
