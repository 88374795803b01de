"""Bit-accurate CDM models of the accelerators of SPEC §4 and their memory images.

``get_accelerator(name, address_bits=None)`` returns the model (A3 / A3_scaled at the
given address width, default 8); ``encode_image(name, motion_set, address_bits=None)``
stores a motion set the way that accelerator does (:class:`Image`, SPEC §11
``image-<acc>.npz``); ``accelerator_of(image)`` is the model an image was encoded by
(A3: the address width its words carry, ``word_bits = 16 + a``).
"""

from __future__ import annotations

from .base import Accelerator, EffectBuffers, Image, MotionSlice, motion_slice
from .registry import ACCELERATORS, access_counts, accelerator_of, encode_image, get_accelerator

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
