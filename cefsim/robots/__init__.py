"""Robots: the built-ins and any URDF on a serial chain (SPEC §2, §16).

``load_robot(name)`` returns the :class:`Robot` for

- a paper robot (``jaco2``, ``puma761``, ``al5d``: URDFs in ``data/``);
- ``kuka_iiwa`` or ``panda``: the URDFs and meshes the installed pybullet package ships
  (``pybullet_data``), read in place;
- a ``urdf-…`` id (:mod:`cefsim.robots.urdf`) registered in this process by
  :func:`register_robot_file`, or found in the robot folder ``$CEFSIM_ROBOT_DIR/<id>/``
  (``source.urdf`` or ``source.zip``, and ``end_link`` holding the end link's name if
  one was chosen), which the service's workers fill from the database.

Uploaded sources are unpacked (checked files only) under the robot folder
(default ``~/.cache/cefsim/robots``) for pybullet, which checks self-collision.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

from ..errors import ParameterError, require
from .model import DATA_DIR, Boxes, Capsules, Convexes, Robot
from .urdf import ROBOT_ID, Source, build_robot, read_source, robot_id, unpack

PAPER_ROBOTS: tuple[str, ...] = ("jaco2", "puma761", "al5d")
# name → (path inside pybullet_data, end link); the panda's chain ends at its hand,
# the fingers ride along closed.
PYBULLET_ROBOTS: dict[str, tuple[str, str | None]] = {
    "kuka_iiwa": ("kuka_iiwa/model.urdf", None),
    "panda": ("franka_panda/panda.urdf", "panda_hand"),
}
ROBOTS: tuple[str, ...] = PAPER_ROBOTS + tuple(PYBULLET_ROBOTS)
ROBOT_DIR_ENV = "CEFSIM_ROBOT_DIR"
ROBOT_ALLOWED = " | ".join(ROBOTS) + " | urdf-<12 hex> (a URDF handed in with --robot FILE or uploaded)"

__all__ = ["ROBOTS", "ROBOT_ALLOWED", "Boxes", "Capsules", "Convexes", "Robot", "load_robot", "register_robot_file",
           "robot_dir", "is_robot_id", "robot_content_key", "add_robot_resolver", "robot_summary", "known_content"]

_registered: dict[str, Robot] = {}
_resolvers: list[Callable[[str], None]] = []
_content: dict[str, str] = {}  # robot id → content SHA-256 known without loading it


def known_content(robot_id: str, sha256: str) -> None:
    """Tell :func:`robot_content_key` the content SHA-256 of upload ``robot_id`` (stored
    with it at upload), so artifact keys are computed without parsing the robot."""
    require(is_robot_id(robot_id) and isinstance(sha256, str) and len(sha256) == 64, "robot",
            f"no content hash for {robot_id!r}", "an uploaded robot's id and SHA-256")
    _content[robot_id] = sha256


def add_robot_resolver(resolver: Callable[[str], None]) -> None:
    """Call ``resolver(robot_id)`` for an id found neither registered nor in the robot
    folder; it may write ``source.zip``/``source.urdf`` into ``robot_dir() / robot_id``
    (the service fetches uploads from its database this way, keeping cefsim free of it)."""
    if resolver not in _resolvers:
        _resolvers.append(resolver)


def robot_dir() -> Path:
    """Folder of materialized and unpacked robot sources (``$CEFSIM_ROBOT_DIR``)."""
    return Path(os.environ.get(ROBOT_DIR_ENV) or Path.home() / ".cache" / "cefsim" / "robots")


def is_robot_id(name: str) -> bool:
    return isinstance(name, str) and ROBOT_ID.fullmatch(name) is not None


def robot_from_source(source: Source) -> Robot:
    """Check ``source`` fully, unpack it for pybullet and return its robot (named by its id)."""
    rid = robot_id(source)
    robot = build_robot(rid, source, Path())  # every check before anything is written
    return replace(robot, urdf_path=unpack(source, robot_dir() / rid / "unpacked"))


def register_robot_file(path: str | os.PathLike, end_link: str | None = None) -> Robot:
    """Read a ``.urdf`` (meshes beside it) or ``.zip``, check it and make its id loadable
    by :func:`load_robot` in this process. Raises ``ParameterError`` on bad input."""
    robot = robot_from_source(read_source(path, end_link))
    _registered.setdefault(robot.name, robot)
    return _registered[robot.name]


def _from_robot_dir(name: str) -> Robot | None:
    folder = robot_dir() / name
    for candidate in ("source.zip", "source.urdf"):
        if (folder / candidate).is_file():
            end = folder / "end_link"
            end_link = end.read_text().strip() if end.is_file() else None
            robot = robot_from_source(read_source(folder / candidate, end_link))
            require(robot.name == name, "robot", f"{folder} holds robot {robot.name}, not {name}", "matching content")
            return robot
    return None


@lru_cache(maxsize=None)
def _builtin(name: str) -> Robot:
    if name in PAPER_ROBOTS:
        path = DATA_DIR / f"{name}.urdf"
        return build_robot(name, Source(path.read_bytes(), "", {}, None), path)
    import pybullet_data  # deferred: only the built-in URDFs' meshes need it

    relative, end_link = PYBULLET_ROBOTS[name]
    path = Path(pybullet_data.getDataPath()) / relative
    return build_robot(name, read_source(path, end_link), path)


def robot_content_key(name: str) -> dict[str, str]:
    """What artifact keys add for robot ``name``: nothing for the paper robots (their keys
    predate this and their URDFs ship with cefsim), else the full SHA-256 of the robot's
    content, so two different robots never share a cached artifact."""
    if name in PAPER_ROBOTS:
        return {}
    return {"robot_sha256": _content.get(name) or load_robot(name).content_sha256}


def load_robot(name: str) -> Robot:
    """The robot ``name``: a built-in (:data:`ROBOTS`) or a known ``urdf-…`` id."""
    if name in ROBOTS:
        return _builtin(name)
    require(is_robot_id(name), "robot", f"unknown robot {name!r}", ROBOT_ALLOWED)
    robot = _registered.get(name)
    if robot is None:
        robot = _from_robot_dir(name)
        for resolver in _resolvers if robot is None else ():
            resolver(name)
            robot = _from_robot_dir(name)
            if robot is not None:
                break
        if robot is None:
            raise ParameterError("robot", f"unknown robot id {name!r}: hand in its file (--robot FILE) or upload it",
                                 ROBOT_ALLOWED)
        _registered[name] = robot
    return robot


def robot_summary(robot: Robot) -> dict:
    """The SPEC §16 summary: id, DOF, joints (actuated, in pose-column order), links, reach."""
    return {
        "id": robot.name,
        "dof": robot.dof,
        "joints": list(robot.joint_names),
        "links": list(robot.link_names),
        "reach_m": round(float(robot.reach_m), 6),
    }
