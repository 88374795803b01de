"""Content-addressed cache of geometry artifacts (motion sets, environment sets).

An artifact's key is a SHA-256 of its generation parameters plus
:data:`GEOMETRY_VERSION`; bump the version whenever robot models, sampling or
voxelization change, so stale artifacts are never reused. Files are written to a
temporary name and moved into place with ``os.replace``, so readers (other workers)
never see a partial file.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from .environments import EnvironmentSet, parse_density
from .motion_set import MotionSet
from .robots import robot_content_key

GEOMETRY_VERSION = 2

KINDS: dict[str, type] = {"motion_set": MotionSet, "environments": EnvironmentSet}

T = TypeVar("T")


def artifact_key(kind: str, **parameters) -> str:
    """Hex SHA-256 of ``kind``, the parameters and :data:`GEOMETRY_VERSION`."""
    text = json.dumps({"kind": kind, "geometry_version": GEOMETRY_VERSION, **parameters}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def motion_set_key(robot: str, n_poses: int, n_motions: int, grid: int, seed: int) -> str:
    return artifact_key(
        "motion_set", robot=robot, n_poses=int(n_poses), n_motions=int(n_motions), grid=int(grid), seed=int(seed),
        **robot_content_key(robot),
    )


def environments_key(robot: str, grid: int, density: str | float, count: int, seed: int) -> str:
    """Key of an environment set; ``"D2"`` and ``2.0`` give the same key only if their
    labels match, since the label is stored in the artifact."""
    label, target = parse_density(density)
    return artifact_key(
        "environments", robot=robot, grid=int(grid), label=label, target=target, count=int(count), seed=int(seed),
        **robot_content_key(robot),
    )


class ArtifactStore:
    """Artifacts as ``<root>/<kind>/<key>.npz``."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def path(self, key: str, kind: str) -> Path:
        return self.root / kind / f"{key}.npz"

    def get_or_create(self, key: str, build: Callable[[], T], kind: str | type) -> T:
        """Load the artifact ``key`` of ``kind`` (``"motion_set"``, ``"environments"`` or
        the class itself), or build, save and return it."""
        name = kind if isinstance(kind, str) else next(k for k, c in KINDS.items() if c is kind)
        cls = KINDS[name]
        path = self.path(key, name)
        if path.exists():
            return cls.load(path)  # array by array, not the file's bytes first
        artifact = build()
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{key}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                artifact.write(f)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
        return artifact
