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
def _indices(urdf_path: str, link_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """pybullet joint index of each actuated joint and pybullet link index of each link."""
    uid, cid = _body(urdf_path), _client["id"]
    joints, links = [], {link_names[0]: -1}
    for j in range(pybullet.getNumJoints(uid, physicsClientId=cid)):
        info = pybullet.getJointInfo(uid, j, physicsClientId=cid)
        links[info[12].decode()] = j
        if info[2] != pybullet.JOINT_FIXED:
            joints.append(j)
    return np.array(joints), np.array([links[name] for name in link_names])


def indices(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """``(joint_ids (dof,), link_ids (L,))`` of the robot in pybullet (base link ``-1``)."""
    body(robot)
    return _indices(str(robot.urdf_path), robot.link_names)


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
        if robot.parent[b] != a and robot.parent[a] != b
    ]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def collision_pairs(robot: Robot) -> np.ndarray:
    """Link pairs checked for self-collision, shape ``(P, 2)``: every two links with
    geometry that are not joined by a joint (joined links touch at the joint by design)."""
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


def link_poses(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Link frames computed by pybullet, shape ``(n, L, 4, 4)``, for ``q`` ``(n, dof)``."""
    uid, cid = body(robot), client()
    link_ids = indices(robot)[1]
    out = np.tile(np.eye(4), (len(q), robot.n_links, 1, 1))
    for i, config in enumerate(np.asarray(q, dtype=np.float64)):
        set_configuration(robot, config)
        states = pybullet.getLinkStates(
            uid, [int(k) for k in link_ids[1:]], computeForwardKinematics=True, physicsClientId=cid
        )
        for k, state in enumerate(states, start=1):
            out[i, k, :3, 3] = state[4]
            out[i, k, :3, :3] = np.reshape(pybullet.getMatrixFromQuaternion(state[5]), (3, 3))
    return out
