"""A2 — box registers (SPEC §4, paper §3.1).

One ``6k``-bit word per box: ``[0,3k)`` the min corner ``(x1, y1, z1)`` laid out as an
A1 word, ``[3k,6k)`` the max corner ``(x2, y2, z2)``. A box covers
``x1≤x≤x2, y1≤y≤y2, z1≤z≤z2`` and nothing when any min exceeds its max. Every register
is compared with every obstacle voxel in parallel, so a query reads each word once.

Box decomposition (deterministic, boxes may overlap):

1. Seed a box at the lowest-index voxel of ``S_m`` that no box covers yet.
2. Grow it one layer at a time. A layer is the slab adjacent to one of the six faces
   (order -x, +x, -y, +y, -z, +z); it qualifies when it lies in the grid and entirely in
   ``S_m``. Take the qualifying layer that adds the most not-yet-covered voxels, then the
   most voxels, then the first in face order; stop when none qualifies, so every box is
   inclusion-maximal inside ``S_m``.
3. Repeat until ``S_m`` is covered. Boxes are stored in the order they were seeded.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..grid import check_grid, index_to_coords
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


class BoxRegisters(Accelerator):
    name = "A2"
    reuse_n = 3600
    storage_share = (0.5, 0.3)

    def word_bits(self, grid: int) -> int:
        return 6 * check_grid(grid)

    def fields(self, grid: int) -> list[tuple[str, int, int]]:
        k = check_grid(grid)
        return [(name, i * k, (i + 1) * k) for i, name in enumerate(("x1", "y1", "z1", "x2", "y2", "z2"))]

    def encode_motions(self, voxels, indptr, grid, first_motion=0):
        k = check_grid(grid)
        indptr = np.asarray(indptr, dtype=np.int64)
        slots, counts = _decompose(np.asarray(voxels, dtype=np.int32), indptr, grid, k)
        # Each motion wrote its boxes at the start of its own voxel range.
        keep = np.arange(slots.size) - np.repeat(indptr[:-1], np.diff(indptr)) < np.repeat(counts, np.diff(indptr))
        return slots[keep], np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    def boxes(self, words: np.ndarray, grid: int) -> np.ndarray:
        """Words → box corners ``(x1, y1, z1, x2, y2, z2)``, int64 shape (n, 6)."""
        k = check_grid(grid)
        shifts = np.arange(6, dtype=np.uint64) * np.uint64(k)
        return ((np.asarray(words, dtype=np.uint64)[:, None] >> shifts) & np.uint64(grid - 1)).astype(np.int64)

    def decode(self, words, grid):
        covered = np.zeros((grid, grid, grid), dtype=bool)  # indexed [z, y, x]
        for x1, y1, z1, x2, y2, z2 in self.boxes(words, grid):
            covered[z1 : z2 + 1, y1 : y2 + 1, x1 : x2 + 1] = True  # empty slice when min > max
        return np.flatnonzero(covered.ravel()).astype(np.int32)

    def count_reads(self, words, grid, obstacles, reads):
        reads += 1  # a parallel compare reads every register once per query

    def collision_vector(self, words, grid, obstacles, reads=None):
        if reads is not None:
            reads += 1
        b = self.boxes(words, grid)
        c = index_to_coords(np.asarray(obstacles), grid)[:, None, :]
        return ((c >= b[None, :, :3]) & (c <= b[None, :, 3:])).all(axis=2).any(axis=1)

    def fault_context(self, part: MotionSlice) -> tuple:
        k = check_grid(part.grid)
        faces = exposed_face_counts(part.voxels, part.voxel_indptr, check_grid(part.grid))
        cover = _cover_counts(part.words, part.word_indptr, part.voxels, part.voxel_indptr, part.grid, k)
        return faces, cover

    def candidate_sites(self, part, context):
        return np.arange(part.n_sites, dtype=np.int64)

    def site_effects(self, part, context, sites, with_added, out):
        faces, cover = context
        return _site_effects(
            part.words, part.word_indptr, part.voxels, part.voxel_indptr, faces, cover, part.grid,
            check_grid(part.grid), sites, sites_by_motion(part, sites), with_added, *output_arrays(out),
        )  # fmt: skip


@njit(cache=True, inline="always")
def _corners(w, k):
    m = (np.int64(1) << k) - 1
    return (w & m, (w >> k) & m, (w >> 2 * k) & m, (w >> 3 * k) & m, (w >> 4 * k) & m, (w >> 5 * k) & m)


@njit(cache=True)
def _layer(inside, covered, lo, hi, d, size):
    """The layer beyond face ``d`` of box ``[lo, hi]``: ``(fits, new_voxels, voxels)``."""
    axis = d >> 1
    c = hi[axis] + 1 if d & 1 else lo[axis] - 1
    if c < 0 or c >= size:
        return False, 0, 0
    x0, x1 = (c, c) if axis == 0 else (lo[0], hi[0])
    y0, y1 = (c, c) if axis == 1 else (lo[1], hi[1])
    z0, z1 = (c, c) if axis == 2 else (lo[2], hi[2])
    new = 0
    total = 0
    for z in range(z0, z1 + 1):
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                v = x + size * (y + size * z)
                if not inside[v]:
                    return False, 0, 0
                total += 1
                if not covered[v]:
                    new += 1
    return True, new, total


@njit(cache=True, parallel=True)
def _decompose(voxels, indptr, size, k):
    """Greedy maximal boxes of each motion (module docstring). Motion ``m`` writes its
    words to ``slots[indptr[m]:indptr[m] + counts[m]]`` (never more boxes than voxels)."""
    slots = np.zeros(voxels.size, dtype=np.uint64)
    counts = np.zeros(indptr.size - 1, dtype=np.int64)
    for m in prange(indptr.size - 1):
        swept = voxels[indptr[m] : indptr[m + 1]]
        inside = np.zeros(size**3, dtype=np.bool_)
        covered = np.zeros(size**3, dtype=np.bool_)
        inside[swept] = True
        n = 0
        for v in swept:
            if covered[v]:
                continue
            lo = np.array([v % size, (v // size) % size, v // (size * size)], dtype=np.int64)
            hi = lo.copy()
            while True:
                best, best_new, best_total = -1, -1, -1
                for d in range(6):
                    fits, new, total = _layer(inside, covered, lo, hi, d, size)
                    if fits and (new > best_new or (new == best_new and total > best_total)):
                        best, best_new, best_total = d, new, total
                if best < 0:
                    break
                if best & 1:
                    hi[best >> 1] += 1
                else:
                    lo[best >> 1] -= 1
            for z in range(lo[2], hi[2] + 1):
                for y in range(lo[1], hi[1] + 1):
                    for x in range(lo[0], hi[0] + 1):
                        covered[x + size * (y + size * z)] = True
            word = np.uint64(0)
            for i in range(3):
                word |= np.uint64(lo[i]) << np.uint64(i * k)
                word |= np.uint64(hi[i]) << np.uint64((i + 3) * k)
            slots[indptr[m] + n] = word
            n += 1
        counts[m] = n
    return slots, counts


@njit(cache=True, parallel=True)
def _cover_counts(words, word_indptr, voxels, voxel_indptr, size, k):
    """Number of fault-free boxes covering each swept voxel, int32 aligned with ``voxels``."""
    cover = np.zeros(voxels.size, dtype=np.int32)
    for m in prange(word_indptr.size - 1):
        swept = voxels[voxel_indptr[m] : voxel_indptr[m + 1]]
        for j in range(word_indptr[m], word_indptr[m + 1]):
            x1, y1, z1, x2, y2, z2 = _corners(np.int64(words[j]), k)
            for z in range(z1, z2 + 1):
                for y in range(y1, y2 + 1):
                    for x in range(x1, x2 + 1):
                        cover[voxel_indptr[m] + np.searchsorted(swept, x + size * (y + size * z))] += 1
    return cover


@njit(cache=True, parallel=True)
def _site_effects(
    words, word_indptr, voxels, voxel_indptr, faces, cover, size, k, sites, site_ptr, with_added, fill, cip, cvox, aip, avox
):
    """A flip changes one corner coordinate, so the box either shrinks or grows.

    Shrinking removes the slab (or, when a min passes its max, the whole box) ``R``:
    ``C_b`` = voxels of ``R`` that no other box covers (cover count 1), ``A_b = ∅``, so
    the CEF is the sum of those voxels' own exposed faces. Growing adds the slab ``R``:
    ``C_b = ∅``, ``A_b = R \\ S_m``.
    """
    wb = 6 * k
    cef = np.zeros(sites.size, dtype=np.int32)
    cs = np.zeros(sites.size, dtype=np.int32)
    n_added = np.zeros(sites.size, dtype=np.int32)
    n_motions = word_indptr.size - 1
    for chunk in prange(CHUNKS):
        where = np.full(size**3, -1, dtype=np.int32)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            off = voxel_indptr[m]
            swept = voxels[off : voxel_indptr[m + 1]]
            index_voxels(where, swept)
            for s in range(site_ptr[m], site_ptr[m + 1]):
                word, bit = divmod(sites[s], wb)
                w = np.int64(words[word])
                old = _corners(w, k)
                new = _corners(w ^ (np.int64(1) << bit), k)
                field = bit // k
                axis = field % 3
                grows = new[field] < old[field] if field < 3 else new[field] > old[field]
                if grows:
                    if not (with_added or fill):
                        continue
                    a, b = (new[field], old[field] - 1) if field < 3 else (old[field] + 1, new[field])
                elif new[0] <= new[3] and new[1] <= new[4] and new[2] <= new[5]:
                    a, b = (old[axis], new[field] - 1) if field < 3 else (new[field] + 1, old[axis + 3])
                else:
                    a, b = old[axis], old[axis + 3]
                x0, x1 = (a, b) if axis == 0 else (old[0], old[3])
                y0, y1 = (a, b) if axis == 1 else (old[1], old[4])
                z0, z1 = (a, b) if axis == 2 else (old[2], old[5])
                n = 0
                for z in range(z0, z1 + 1):
                    for y in range(y0, y1 + 1):
                        for x in range(x0, x1 + 1):
                            v = x + size * (y + size * z)
                            if grows:
                                if where[v] < 0:
                                    if fill:
                                        avox[aip[s] + n] = v
                                    n += 1
                            else:
                                i = where[v]
                                if cover[off + i] == 1:
                                    if fill:
                                        cvox[cip[s] + n] = v
                                    n += 1
                                    cef[s] += faces[off + i]
                if grows:
                    n_added[s] = n
                else:
                    cs[s] = n
            clear_voxels(where, swept)
    return cef, cs, n_added
