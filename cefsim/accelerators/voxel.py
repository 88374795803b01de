"""A1 — voxel registers (SPEC §4).

One ``3k``-bit word per voxel of ``S_m``, ascending: ``[0,k)`` x, ``[k,2k)`` y,
``[2k,3k)`` z. Because ``G = 2^k`` that word *is* the voxel's linear index
``x + G·y + G²·z``. The collision circuit compares every obstacle voxel with every
register, all registers in parallel, so a query reads each word once.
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


class VoxelRegisters(Accelerator):
    name = "A1"
    reuse_n = 3600
    storage_share = (0.5, 0.3)

    def word_bits(self, grid: int) -> int:
        return 3 * check_grid(grid)

    def fields(self, grid: int) -> list[tuple[str, int, int]]:
        k = check_grid(grid)
        return [("x", 0, k), ("y", k, 2 * k), ("z", 2 * k, 3 * k)]

    def encode_motions(self, voxels, indptr, grid, first_motion=0):
        check_grid(grid)
        return np.asarray(voxels).astype(np.uint64), np.asarray(indptr, dtype=np.int64).copy()

    def decode(self, words, grid):
        return np.unique(np.asarray(words, dtype=np.uint64)).astype(np.int32)

    def count_reads(self, words, grid, obstacles, reads):
        reads += 1  # a parallel compare reads every register once per query

    def collision_vector(self, words, grid, obstacles, reads=None):
        if reads is not None:
            reads += 1
        return np.isin(np.asarray(obstacles, dtype=np.uint64), words)

    def fault_context(self, part: MotionSlice) -> tuple:
        return (exposed_face_counts(part.voxels, part.voxel_indptr, check_grid(part.grid)),)

    def candidate_sites(self, part, context):
        # Every flip moves a voxel, so every bit matters.
        return np.arange(part.n_sites, dtype=np.int64)

    def site_effects(self, part, context, sites, with_added, out):
        (faces,) = context
        return _site_effects(
            part.words, part.word_indptr, part.voxels, part.voxel_indptr, faces, check_grid(part.grid),
            sites, sites_by_motion(part, sites), *output_arrays(out),
        )  # fmt: skip


@njit(cache=True, parallel=True)
def _site_effects(words, word_indptr, voxels, voxel_indptr, faces, k, sites, site_ptr, fill, cip, cvox, aip, avox):
    """Flipping bit ``b`` of the register holding ``v`` moves it to ``v' = v ^ 2^b``:
    ``C_b = {v}`` (registers are unique), ``A_b = {v'}`` unless ``v' ∈ S_m``. ``v'`` is a
    grid neighbour of ``v`` exactly for the lowest bit of a coordinate; then the face
    between them is covered by ``A_b``."""
    wb = 3 * k
    cef = np.zeros(sites.size, dtype=np.int32)
    cs = np.ones(sites.size, dtype=np.int32)
    n_added = np.zeros(sites.size, dtype=np.int32)
    n_motions = word_indptr.size - 1
    for chunk in prange(CHUNKS):
        where = np.full(1 << wb, -1, dtype=np.int32)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            swept = voxels[voxel_indptr[m] : voxel_indptr[m + 1]]
            index_voxels(where, swept)
            for s in range(site_ptr[m], site_ptr[m + 1]):
                word, bit = divmod(sites[s], wb)
                v = np.int64(words[word])
                moved = v ^ (np.int64(1) << bit)
                added = where[moved] < 0
                cef[s] = faces[voxel_indptr[m] + word - word_indptr[m]] - (1 if added and bit % k == 0 else 0)
                n_added[s] = 1 if added else 0
                if fill:
                    cvox[cip[s]] = v
                    if added:
                        avox[aip[s]] = moved
            clear_voxels(where, swept)
    return cef, cs, n_added
