"""Built-in robots: URDFs in ``data/``, the :class:`Robot` model and batch forward kinematics.

``load_robot(name)`` parses the package URDF once per process. Self-collision and the
reference link poses come from pybullet (:mod:`cefsim.robots.bullet`).
"""

from __future__ import annotations

from functools import lru_cache

from ..errors import require
from .model import DATA_DIR, Boxes, Capsules, Robot, parse_urdf

ROBOTS: tuple[str, ...] = ("jaco2", "puma761", "al5d")

__all__ = ["ROBOTS", "Boxes", "Capsules", "Robot", "load_robot"]


@lru_cache(maxsize=None)
def load_robot(name: str) -> Robot:
    """The built-in robot ``name`` (one of :data:`ROBOTS`)."""
    require(name in ROBOTS, "robot", f"unknown robot {name!r}", " | ".join(ROBOTS))
    return parse_urdf(name, DATA_DIR / f"{name}.urdf")
