"""Bit-accurate CDM models of the accelerators of SPEC §4 and their memory images.

``get_accelerator(name)`` returns the model; ``encode_image(name, motion_set)`` stores a
motion set the way that accelerator does (:class:`Image`, SPEC §11 ``image-<acc>.npz``).
"""

from __future__ import annotations

from ..errors import require
from .base import Accelerator, EffectBuffers, Image, MotionSlice, access_counts, encode_image, motion_slice
from .box import BoxRegisters
from .flat import FlatOctree
from .octree import Octree, OctreeScaled
from .voxel import VoxelRegisters

ACCELERATORS = ("A1", "A2", "A3", "A3_scaled", "A4")

_MODELS: dict[str, Accelerator] = {
    a.name: a for a in (VoxelRegisters(), BoxRegisters(), Octree(), OctreeScaled(), FlatOctree())
}


def get_accelerator(name: str) -> Accelerator:
    """The CDM model of accelerator ``name`` (one of :data:`ACCELERATORS`)."""
    require(name in _MODELS, "accelerator", f"{name!r} is not a known accelerator", " | ".join(ACCELERATORS))
    return _MODELS[name]


__all__ = [
    "ACCELERATORS",
    "Accelerator",
    "EffectBuffers",
    "Image",
    "MotionSlice",
    "access_counts",
    "encode_image",
    "get_accelerator",
    "motion_slice",
]
