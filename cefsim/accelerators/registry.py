"""The accelerators by name: their models (``get_accelerator``, ``accelerator_of``) and
what needs the model of a name: encoding a motion set (``encode_image``) and the CDM
read counts of an image (``access_counts``). Above the models' modules, which never
import it."""

from __future__ import annotations

from functools import cache

import numpy as np

from ..errors import require
from ..grid import check_grid
from ..spec import ADDRESS_BITS_ACCELERATORS, DEFAULT_ADDRESS_BITS
from .base import Accelerator, Image, Progress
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


MOTIONS_PER_STEP = 4096  # motions per progress step


def encode_image(
    accelerator: str, motion_set, progress: Progress = None, address_bits: int | None = None
) -> Image:
    """Encode every motion of ``motion_set`` for ``accelerator`` (SPEC §4).

    ``motion_set`` needs ``grid``, ``swept_indptr`` (int64, M + 1) and ``swept_voxels``
    (int32, ascending per motion). ``address_bits`` is A3's ``a`` (SPEC §4, default 8).
    Raises ``ParameterError`` for a motion the accelerator cannot store (A3: more
    octree nodes than ``2^a`` entries).
    """
    acc = get_accelerator(accelerator, address_bits)
    grid = int(motion_set.grid)
    check_grid(grid)
    indptr = np.asarray(motion_set.swept_indptr, dtype=np.int64)
    voxels = np.asarray(motion_set.swept_voxels, dtype=np.int32)
    n = indptr.size - 1
    words, counts = [], [np.zeros(1, dtype=np.int64)]
    for lo in range(0, n, MOTIONS_PER_STEP):
        hi = min(n, lo + MOTIONS_PER_STEP)
        w, wip = acc.encode_motions(voxels[indptr[lo] : indptr[hi]], indptr[lo : hi + 1] - indptr[lo], grid, lo)
        words.append(w)
        counts.append(np.diff(wip))
        if progress is not None:
            progress(hi, n)
    return Image(
        accelerator=acc.name,
        grid=grid,
        word_bits=acc.word_bits(grid),
        indptr=np.cumsum(np.concatenate(counts)),
        words=np.concatenate(words) if words else np.zeros(0, dtype=np.uint64),
    )


def access_counts(image: Image, motion_set, progress: Progress = None) -> np.ndarray:
    """Reads of every word (int64, aligned with ``image.words``) in one collision query
    per motion, measured by the CDM model.

    Workload: motion ``m`` is queried once with its own swept voxels ``S_m`` as the
    obstacle voxels — the fault-free query of Algorithm 1, deterministic and
    environment-free. A1/A2 read every register once per query (parallel compare);
    A3 counts one entry read per tree level visited per obstacle voxel; A4 reads each
    word holding at least one obstacle voxel once.
    """
    acc = accelerator_of(image)
    reads = np.zeros(image.words.size, dtype=np.int64)
    sip = motion_set.swept_indptr
    for m in range(image.n_motions):
        lo, hi = image.indptr[m], image.indptr[m + 1]
        acc.count_reads(image.words[lo:hi], image.grid, motion_set.swept_voxels[sip[m] : sip[m + 1]], reads[lo:hi])
        if progress is not None and ((m + 1) % MOTIONS_PER_STEP == 0 or m + 1 == image.n_motions):
            progress(m + 1, image.n_motions)
    return reads


# --- shared kernels --------------------------------------------------------------


# Motion chunks per parallel kernel; each chunk reuses one dense G³ scratch map. Kernels
# cached by numba in other modules freeze this value, which only affects load balance.
