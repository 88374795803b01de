"""A4 — fully flattened octree in DRAM (SPEC §4).

``G³/64`` 64-bit words per motion; bit ``i`` of word ``w`` is the occupancy of voxel
``64w + i``. The processing-in-memory array reads a word once per query when it holds at
least one obstacle voxel and tests all its bits at once. For bit-position ranking the
word is one 64-bit field: no bit is more significant than another.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..grid import check_grid
from .base import (
    CHUNKS,
    Accelerator,
    MotionSlice,
    chunk_range,
    clear_voxels,
    exposed_face_counts,
    index_voxels,
    output_arrays,
    sites_by_motion,
)


class FlatOctree(Accelerator):
    name = "A4"
    reuse_n = 3600
    storage_share = (0.98, 0.98)

    def word_bits(self, grid: int) -> int:
        return 64

    def fields(self, grid: int) -> list[tuple[str, int, int]]:
        return [("occupancy", 0, 64)]

    def encode_motions(self, voxels, indptr, grid, first_motion=0):
        check_grid(grid)
        words_per_motion = grid**3 // 64
        indptr = np.asarray(indptr, dtype=np.int64)
        words = _pack(np.asarray(voxels, dtype=np.int32), indptr, words_per_motion)
        return words, np.arange(indptr.size, dtype=np.int64) * words_per_motion

    def decode(self, words, grid):
        bits = np.unpackbits(np.asarray(words, dtype="<u8").view(np.uint8), bitorder="little")
        return np.flatnonzero(bits).astype(np.int32)

    def collision_vector(self, words, grid, obstacles, reads=None):
        obstacles = np.asarray(obstacles, dtype=np.int64)
        word = obstacles >> 6
        if reads is not None:
            reads[np.unique(word)] += 1
        return ((words[word] >> (obstacles & 63).astype(np.uint64)) & np.uint64(1)).astype(bool)

    def fault_context(self, part: MotionSlice) -> tuple:
        return (exposed_face_counts(part.voxels, part.voxel_indptr, check_grid(part.grid)),)

    def candidate_sites(self, part, context):
        # Only bits of swept voxels can remove space; the others only add it (CEF 0).
        counts = np.diff(part.voxel_indptr)
        return np.repeat(part.word_indptr[:-1] * 64, counts) + part.voxels

    def site_effects(self, part, context, sites, with_added, out):
        (faces,) = context
        return _site_effects(
            part.word_indptr, part.voxels, part.voxel_indptr, faces, part.grid**3, sites, sites_by_motion(part, sites),
            *output_arrays(out),
        )  # fmt: skip


@njit(cache=True, parallel=True)
def _pack(voxels, indptr, words_per_motion):
    words = np.zeros((indptr.size - 1) * words_per_motion, dtype=np.uint64)
    for m in prange(indptr.size - 1):
        for i in range(indptr[m], indptr[m + 1]):
            v = voxels[i]
            words[m * words_per_motion + (v >> 6)] |= np.uint64(1) << np.uint64(v & 63)
    return words


@njit(cache=True, parallel=True)
def _site_effects(word_indptr, voxels, voxel_indptr, faces, n_voxels, sites, site_ptr, fill, cip, cvox, aip, avox):
    """Bit ``i`` of word ``w`` is voxel ``v = 64w + i`` alone: in ``S_m`` its flip gives
    ``C_b = {v}`` with the voxel's own exposed faces as CEF, else ``A_b = {v}``."""
    cef = np.zeros(sites.size, dtype=np.int32)
    cs = np.zeros(sites.size, dtype=np.int32)
    n_added = np.zeros(sites.size, dtype=np.int32)
    n_motions = word_indptr.size - 1
    for chunk in prange(CHUNKS):
        where = np.full(n_voxels, -1, dtype=np.int32)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            swept = voxels[voxel_indptr[m] : voxel_indptr[m + 1]]
            index_voxels(where, swept)
            for s in range(site_ptr[m], site_ptr[m + 1]):
                v = sites[s] - word_indptr[m] * 64
                i = where[v]
                if i >= 0:
                    cef[s] = faces[voxel_indptr[m] + i]
                    cs[s] = 1
                    if fill:
                        cvox[cip[s]] = v
                else:
                    n_added[s] = 1
                    if fill:
                        avox[aip[s]] = v
            clear_voxels(where, swept)
    return cef, cs, n_added
