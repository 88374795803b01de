"""Bit-accurate CDM models of the accelerators of SPEC §4 and their memory images.

``get_accelerator(name, address_bits=None)`` returns the model (A3 / A3_scaled at the
given address width, default 8); ``encode_image(name, motion_set, address_bits=None)``
stores a motion set the way that accelerator does (:class:`Image`, SPEC §11
``image-<acc>.npz``); ``accelerator_of(image)`` is the model an image was encoded by
(A3: the address width its words carry, ``word_bits = 16 + a``).
"""

from __future__ import annotations

from functools import cache

from ..errors import require
from ..spec import ADDRESS_BITS_ACCELERATORS, DEFAULT_ADDRESS_BITS
from .base import Accelerator, EffectBuffers, Image, MotionSlice, access_counts, encode_image, motion_slice
from .box import BoxRegisters
from .flat import FlatOctree
from .octree import Octree, OctreeScaled
from .voxel import VoxelRegisters

ACCELERATORS = ("A1", "A2", "A3", "A3_scaled", "A4")

_CLASSES: dict[str, type[Accelerator]] = {
    c.name: c for c in (VoxelRegisters, BoxRegisters, Octree, OctreeScaled, FlatOctree)
}


@cache
def _model(name: str, address_bits: int) -> Accelerator:
    if name in ADDRESS_BITS_ACCELERATORS:
        return _CLASSES[name](address_bits)
    return _CLASSES[name]()


def get_accelerator(name: str, address_bits: int | None = None) -> Accelerator:
    """The CDM model of accelerator ``name`` (one of :data:`ACCELERATORS`).

    ``address_bits`` (SPEC §4 ``a``, 8 to 16) applies to A3 and A3_scaled; ``None`` is
    the default 8, which is also the only value the other accelerators accept.
    """
    require(name in _CLASSES, "accelerator", f"{name!r} is not a known accelerator", " | ".join(ACCELERATORS))
    a = DEFAULT_ADDRESS_BITS if address_bits is None else address_bits
    require(
        name in ADDRESS_BITS_ACCELERATORS or a == DEFAULT_ADDRESS_BITS,
        "accelerator_options.address_bits",
        f"{name} has no address width to set (got {a})",
        f"{DEFAULT_ADDRESS_BITS} (the default) for {name}; 8 to 16 for {', '.join(ADDRESS_BITS_ACCELERATORS)}",
    )
    return _model(name, a)


def accelerator_of(image: Image) -> Accelerator:
    """The model that encoded ``image``: for A3 / A3_scaled the address width follows
    the image's words (``word_bits = 16 + a``)."""
    if image.accelerator in ADDRESS_BITS_ACCELERATORS:
        return get_accelerator(image.accelerator, Octree.address_bits_of(image.word_bits))
    return get_accelerator(image.accelerator)


__all__ = [
    "ACCELERATORS",
    "Accelerator",
    "EffectBuffers",
    "Image",
    "MotionSlice",
    "access_counts",
    "accelerator_of",
    "encode_image",
    "get_accelerator",
    "motion_slice",
]
