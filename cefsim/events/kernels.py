"""Numba kernels: exact effect of a set of flips in one motion's words, per accelerator.

Every kernel takes a motion slice (as the single-bit kernels in
``cefsim.accelerators``), the flips of each event as CSR ``ev_ptr`` (n_events + 1) over
``flip_word`` (word index within the slice, ascending per event) and ``flip_mask``
(uint64 bits flipped), and ``motion_ptr`` (CSR of the events by local motion). They
return ``(cef int32, cs_volume int32, n_added int32)`` and, with ``fill``, write the
critical and added voxels (ascending) into the CSR slots ``cip/cvox`` and ``aip/avox``.
``n_added`` is only exact when ``with_added`` or ``fill`` (A2, A3; zero otherwise).
:func:`flat_octree_phase1` is A4's Phase 1 without an event list: it enumerates the
events touching swept voxels itself. The A3 traversal helpers are the single-bit
kernel's (``cefsim.accelerators.octree``), which take a set of faulty entries.

The arguments follow SPEC §5 with ``S'`` the decoding of the faulty words:
``C = S_m \\ S'``, ``A = S' \\ S_m``, CEF = faces of ``C`` whose neighbour is outside
``S_m ∪ A`` (grid boundary exposed).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..accelerators.base import CHUNKS, chunk_range, clear_voxels, exposed_of, index_voxels, neighbour
from ..accelerators.octree import _added, _detects, _morton, _partials_before, _undetected
from .layout import _valid

MAX_WORDS = 8  # an event of at most 8 cells touches at most 8 words


@njit(cache=True, inline="always")
def _insertion_sort(a, lo, hi):
    for i in range(lo + 1, hi):
        x = a[i]
        j = i
        while j > lo and a[j - 1] > x:
            a[j] = a[j - 1]
            j -= 1
        a[j] = x


@njit(cache=True, inline="always")
def _in_list(a, n, x):
    for i in range(n):
        if a[i] == x:
            return True
    return False


@njit(cache=True, inline="always")
def _listed_effect(crit, nc, add, na, where, k, e, fill, cip, cvox, aip, avox):
    """``(cef, cs_volume, n_added)`` of event ``e`` whose ``C`` and ``A`` are the short
    lists ``crit[:nc]`` and ``add[:na]`` (``where``: the motion's voxel map); a face of
    ``C`` is covered by ``S_m`` or ``A``. With ``fill`` the lists are sorted and written."""
    c = 0
    for i in range(nc):
        for d in range(6):
            u = neighbour(crit[i], d, k)
            if u < 0 or (where[u] < 0 and not _in_list(add, na, u)):
                c += 1
    if fill:
        _insertion_sort(crit, 0, nc)
        _insertion_sort(add, 0, na)
        for i in range(nc):
            cvox[cip[e] + i] = crit[i]
        for i in range(na):
            avox[aip[e] + i] = add[i]
    return c, nc, na


# --- A1: voxel registers -------------------------------------------------------------


@njit(cache=True, parallel=True)
def voxel_register_events(
    words, word_indptr, voxels, voxel_indptr, k, ev_ptr, flip_word, flip_mask, motion_ptr, fill, cip, cvox, aip, avox
):  # fmt: skip
    """Register ``i`` holding ``v_i`` moves to ``v_i' = v_i ^ mask_i``; registers are
    unique, so ``C = {v_i} \\ {v_j'}`` and ``A = {v_j'} \\ S_m``."""
    n_ev = ev_ptr.size - 1
    cef = np.zeros(n_ev, dtype=np.int32)
    cs = np.zeros(n_ev, dtype=np.int32)
    n_added = np.zeros(n_ev, dtype=np.int32)
    n_motions = word_indptr.size - 1
    for chunk in prange(CHUNKS):
        where = np.full(1 << 3 * k, -1, dtype=np.int32)
        old = np.empty(MAX_WORDS, dtype=np.int64)
        new = np.empty(MAX_WORDS, dtype=np.int64)
        crit = np.empty(MAX_WORDS, dtype=np.int64)
        add = np.empty(MAX_WORDS, dtype=np.int64)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            swept = voxels[voxel_indptr[m] : voxel_indptr[m + 1]]
            index_voxels(where, swept)
            for e in range(motion_ptr[m], motion_ptr[m + 1]):
                nw = ev_ptr[e + 1] - ev_ptr[e]
                for j in range(nw):
                    old[j] = np.int64(words[flip_word[ev_ptr[e] + j]])
                    new[j] = old[j] ^ np.int64(flip_mask[ev_ptr[e] + j])
                nc = 0
                for i in range(nw):
                    if not _in_list(new, nw, old[i]):
                        crit[nc] = old[i]
                        nc += 1
                na = 0
                for j in range(nw):
                    if where[new[j]] < 0 and not _in_list(add, na, new[j]):
                        add[na] = new[j]
                        na += 1
                cef[e], cs[e], n_added[e] = _listed_effect(crit, nc, add, na, where, k, e, fill, cip, cvox, aip, avox)
            clear_voxels(where, swept)
    return cef, cs, n_added


# --- A4: flattened octree -----------------------------------------------------------


@njit(cache=True, parallel=True)
def flat_octree_events(
    word_indptr, voxels, voxel_indptr, k, ev_ptr, flip_word, flip_mask, motion_ptr, fill, cip, cvox, aip, avox
):  # fmt: skip
    """Each flipped bit toggles its own voxel: ``C`` the flipped swept voxels, ``A`` the
    others; a face of ``C`` toward a voxel of ``A`` is covered."""
    n_ev = ev_ptr.size - 1
    cef = np.zeros(n_ev, dtype=np.int32)
    cs = np.zeros(n_ev, dtype=np.int32)
    n_added = np.zeros(n_ev, dtype=np.int32)
    n_motions = word_indptr.size - 1
    for chunk in prange(CHUNKS):
        where = np.full(1 << 3 * k, -1, dtype=np.int32)
        crit = np.empty(64, dtype=np.int64)
        add = np.empty(64, dtype=np.int64)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            swept = voxels[voxel_indptr[m] : voxel_indptr[m + 1]]
            index_voxels(where, swept)
            for e in range(motion_ptr[m], motion_ptr[m + 1]):
                nc = 0
                na = 0
                for j in range(ev_ptr[e], ev_ptr[e + 1]):
                    base = (flip_word[j] - word_indptr[m]) * 64
                    mask = np.int64(flip_mask[j])  # bit 63 set makes it negative; & and >> still work
                    b = 0
                    while mask != 0:
                        if mask & 1:
                            v = base + b
                            if where[v] >= 0:
                                crit[nc] = v
                                nc += 1
                            else:
                                add[na] = v
                                na += 1
                        mask = (mask >> 1) & np.int64(0x7FFFFFFFFFFFFFFF)
                        b += 1
                cef[e], cs[e], n_added[e] = _listed_effect(crit, nc, add, na, where, k, e, fill, cip, cvox, aip, avox)
            clear_voxels(where, swept)
    return cef, cs, n_added


@njit(cache=True, inline="always")
def _adjacent(a, b, k):
    """Whether voxels ``a`` and ``b`` share a face (grid of side ``2^k``)."""
    low = (1 << k) - 1
    dx = abs((a & low) - (b & low))
    dy = abs(((a >> k) & low) - ((b >> k) & low))
    dz = abs((a >> 2 * k) - (b >> 2 * k))
    return dx + dy + dz == 1


@njit(cache=True, parallel=True)
def flat_octree_phase1(word_indptr, voxels, voxel_indptr, k, first_rows, interleave, sizes, out_ptr, ids, cef, cs):
    """Phase 1 of A4 without a list of events: every event site of ``sizes`` that flips
    a swept voxel's bit (the others have no effect), in id order, with its CEF and CS
    volume (``flat_octree_events``'s argument). A row's occupied columns are found from
    its words' swept bits; the starts of events touching them follow, and each start's
    event grows one cell at a time through the sizes (an event of size ``s + 1`` is the
    one of size ``s`` and its next cell). CEF: the exposed faces of the flipped swept
    voxels, less one per face between a flipped swept voxel and a flipped empty one (the
    empty one joins ``A`` and covers that face).

    ``first_rows`` (n_motions + 1): global row of each motion's first row;
    ``out_ptr`` (n_motions + 1): motion ``m`` writes at most ``out_ptr[m+1] − out_ptr[m]``
    rows (its swept voxels × the sum of the sizes) from ``out_ptr[m]`` into ``ids``
    (int64), ``cef``, ``cs`` (int32), at least ``out_ptr[-1]`` long. Returns ``n_rows``
    (int64 per motion).
    """
    n_motions = word_indptr.size - 1
    columns = 64 * interleave
    max_size = sizes[-1]
    wanted = np.zeros(max_size + 1, dtype=np.bool_)
    for size in sizes:
        wanted[size] = True
    n_rows = np.zeros(n_motions, dtype=np.int64)
    for chunk in prange(CHUNKS):
        where = np.full(1 << 3 * k, -1, dtype=np.int32)
        faces = np.zeros(1 << 3 * k, dtype=np.int32)  # exposed faces of this motion's swept voxels
        cells = np.empty(MAX_WORDS, dtype=np.int64)
        swept_cell = np.empty(MAX_WORDS, dtype=np.bool_)
        masks = np.zeros(interleave, dtype=np.int64)
        cols = np.empty(columns, dtype=np.int64)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            swept = voxels[voxel_indptr[m] : voxel_indptr[m + 1]]
            index_voxels(where, swept)
            for i in range(swept.size):
                faces[swept[i]] = exposed_of(swept[i], where, k)[1]
            n_words = word_indptr[m + 1] - word_indptr[m]
            n = out_ptr[m]
            i0 = 0
            while i0 < swept.size:
                r = (swept[i0] >> 6) // interleave  # the row of this run of voxels
                i1 = i0
                union = np.int64(0)
                while i1 < swept.size and (swept[i1] >> 6) // interleave == r:
                    bit = np.int64(1) << (swept[i1] & 63)
                    masks[(swept[i1] >> 6) - r * interleave] |= bit
                    union |= bit
                    i1 += 1
                width = min(interleave, n_words - r * interleave)
                n_cols = 0  # occupied columns bit·I + i, ascending
                for b in range(64):
                    if (union >> b) & 1:
                        for i in range(width):
                            if (masks[i] >> b) & 1:
                                cols[n_cols] = b * interleave + i
                                n_cols += 1
                for i in range(width):
                    masks[i] = 0
                last = -1  # starts up to here are done
                for q in range(n_cols):
                    p = cols[q]  # the first occupied column at or after every start below
                    for c in range(max(p - max_size + 1, last + 1, 0), p + 1):
                        nc = 0
                        f = 0
                        w, b = c % interleave, c // interleave  # the next cell: bit b of the row's word w
                        for size in range(1, max_size + 1):
                            if not _valid(c, size, width, columns, interleave):
                                break  # so are the larger sizes
                            v = ((r * interleave + w) << 6) + b
                            w += 1
                            if w == interleave:
                                w, b = 0, b + 1
                            hit = where[v] >= 0
                            if hit:
                                f += faces[v]
                                nc += 1
                            for j in range(size - 1):  # faces between the new cell and the others
                                if swept_cell[j] != hit and _adjacent(cells[j], v, k):
                                    f -= 1
                            cells[size - 1] = v
                            swept_cell[size - 1] = hit
                            if nc > 0 and wanted[size]:  # an event without a swept cell has no effect
                                ids[n] = ((first_rows[m] + r) * columns + c) * 8 + size - 1
                                cef[n], cs[n] = f, nc
                                n += 1
                    last = p
                i0 = i1
            n_rows[m] = n - out_ptr[m]
            clear_voxels(where, swept)
    return n_rows


@njit(cache=True, parallel=True)
def compact_rows_into(out_ptr, n_rows, ids, cef, cs, dst_id, dst_cef, dst_cs, pos):
    """The first ``n_rows[m]`` rows of each motion's slot ``out_ptr[m]:out_ptr[m+1]`` of
    ``ids``/``cef``/``cs``, in order, written to ``dst_*[pos:]``; returns the position
    after them. Motions copy in parallel (the first touch of ``dst``'s pages is most of
    the cost)."""
    at = np.empty(n_rows.size + 1, dtype=np.int64)
    at[0] = pos
    for m in range(n_rows.size):
        at[m + 1] = at[m] + n_rows[m]
    for m in prange(n_rows.size):
        src, dst = out_ptr[m], at[m]
        for i in range(n_rows[m]):
            dst_id[dst + i] = ids[src + i]
            dst_cef[dst + i] = cef[src + i]
            dst_cs[dst + i] = cs[src + i]
    return at[-1]


# --- A2: box registers --------------------------------------------------------------


# A box is a row (x1, y1, z1, x2, y2, z2) of a 2-D int64 array, and the helpers take it
# as ``(array, row)``: a row view (``a[i]``) in these loops costs an atomic incref and
# decref of its array (measured: a quarter of the A2 event kernel's time).


@njit(cache=True, inline="always")
def _box_has(b, i, x, y, z):
    return b[i, 0] <= x <= b[i, 3] and b[i, 1] <= y <= b[i, 4] and b[i, 2] <= z <= b[i, 5]


@njit(cache=True, inline="always")
def _boxes_meet(a, i, b, j):
    return (
        a[i, 0] <= b[j, 3] and b[j, 0] <= a[i, 3] and a[i, 1] <= b[j, 4] and b[j, 1] <= a[i, 4]
        and a[i, 2] <= b[j, 5] and b[j, 2] <= a[i, 5]
    )  # fmt: skip


@njit(cache=True, inline="always")
def _box_difference(o, i, n, j, n_valid, out, first, scratch):
    """Box ``o[i]`` minus box ``n[j]`` (ignored unless ``n_valid``) as at most 6 disjoint
    boxes written to rows ``first…`` of ``out``; returns how many. ``scratch``: int64
    (4, 3) work space (rows lo, hi, inner lo, inner hi; no allocation per event)."""
    empty = not n_valid
    for a in range(3):
        scratch[0, a], scratch[1, a] = o[i, a], o[i, a + 3]
        scratch[2, a], scratch[3, a] = max(o[i, a], n[j, a]), min(o[i, a + 3], n[j, a + 3])
        if scratch[2, a] > scratch[3, a]:
            empty = True
    if empty:
        for b in range(6):
            out[first, b] = o[i, b]
        return 1
    count = first
    for a in range(3):
        if scratch[0, a] < scratch[2, a]:
            for b in range(3):
                out[count, b], out[count, b + 3] = scratch[0, b], scratch[1, b]
            out[count, a + 3] = scratch[2, a] - 1
            count += 1
        if scratch[1, a] > scratch[3, a]:
            for b in range(3):
                out[count, b], out[count, b + 3] = scratch[0, b], scratch[1, b]
            out[count, a] = scratch[3, a] + 1
            count += 1
        scratch[0, a], scratch[1, a] = scratch[2, a], scratch[3, a]
    return count - first


@njit(cache=True, inline="always")
def _copy_boxes(dst, d0, src, s0, n):
    """Rows ``src[s0 : s0 + n]`` into ``dst[d0 : d0 + n]`` (boxes; no views)."""
    for p in range(n):
        for b in range(6):
            dst[d0 + p, b] = src[s0 + p, b]


@njit(cache=True, inline="always")
def _set_corners(b, i, w, k):
    m = (np.int64(1) << k) - 1
    for f in range(6):
        b[i, f] = (w >> (f * k)) & m


@njit(cache=True, inline="always")
def _swept_box(swept, size, k):
    """Origin and extents ``(x0, y0, z0, nx, ny, nz)`` of the bounding box of voxels
    ``swept`` (ids on a ``size``³ grid, ``k = log2 size``) plus one zero layer in front
    (``nx = 1`` when ``swept`` is empty)."""
    x0 = y0 = z0 = size
    x1 = y1 = z1 = -1
    for v in swept:
        x, y, z = v & (size - 1), (v >> k) & (size - 1), v >> 2 * k
        x0, y0, z0 = min(x0, x), min(y0, y), min(z0, z)
        x1, y1, z1 = max(x1, x), max(y1, y), max(z1, z)
    return x0, y0, z0, x1 - x0 + 2, y1 - y0 + 2, z1 - z0 + 2


@njit(cache=True)
def _build_sums(sums, swept, off, cover, faces, size, k):
    """3D summed-area tables over the bounding box of one motion's swept voxels, two
    interleaved per cell (read with :func:`_tab_sum`, ``nt = 2``): table 0 counts voxels
    covered by exactly one box, table 1 sums their exposed faces. Returns the box origin
    and extents ``(x0, y0, z0, nx, ny)``."""
    x0, y0, z0, nx, ny, nz = _swept_box(swept, size, k)
    sums[: 2 * nx * ny * nz] = 0
    for i in range(swept.size):
        if cover[off + i] == 1:
            v = swept[i]
            x, y, z = (v & (size - 1)) - x0 + 1, ((v >> k) & (size - 1)) - y0 + 1, (v >> 2 * k) - z0 + 1
            c = x + nx * (y + ny * z)
            sums[2 * c] += 1
            sums[2 * c + 1] += faces[off + i]
    for t in range(2):
        for z in range(1, nz):
            for y in range(1, ny):
                for x in range(1, nx):
                    c = x + nx * (y + ny * z)
                    sums[2 * c + t] += sums[2 * (c - 1) + t]
        for z in range(1, nz):
            for y in range(1, ny):
                for x in range(1, nx):
                    c = x + nx * (y + ny * z)
                    sums[2 * c + t] += sums[2 * (c - nx) + t]
        for z in range(1, nz):
            for y in range(1, ny):
                for x in range(1, nx):
                    c = x + nx * (y + ny * z)
                    sums[2 * c + t] += sums[2 * (c - nx * ny) + t]
    return x0, y0, z0, nx, ny


@njit(cache=True, inline="always")
def _tab_sum(tab, nt, t, b, i, x0, y0, z0, nx, ny):
    """Sum of table ``t`` (of ``nt`` interleaved per cell) over box ``b[i]`` inside the bounding box."""
    xa, ya, za = b[i, 0] - x0, b[i, 1] - y0, b[i, 2] - z0  # inclusive low, shifted by the zero layer
    xb, yb, zb = b[i, 3] - x0 + 1, b[i, 4] - y0 + 1, b[i, 5] - z0 + 1
    s = nx * ny
    return (
        tab[(xb + nx * yb + s * zb) * nt + t] - tab[(xa + nx * yb + s * zb) * nt + t]
        - tab[(xb + nx * ya + s * zb) * nt + t] - tab[(xb + nx * yb + s * za) * nt + t]
        + tab[(xa + nx * ya + s * zb) * nt + t] + tab[(xa + nx * yb + s * za) * nt + t]
        + tab[(xb + nx * ya + s * za) * nt + t] - tab[(xa + nx * ya + s * za) * nt + t]
    )  # fmt: skip


@njit(cache=True)
def _lost_voxels(old, new, valid, nb, no_added, where, stamp, current, cover, exposed, faces, off, size, k, parts, scratch,
                 others, keepers, grown, crit):  # fmt: skip
    """``(cef, cs_volume)`` of one A2 event by visiting the lost voxels of its boxes
    (``old``/``new``/``valid`` rows ``[:nb]``; ``cover``/``exposed``/``faces`` at
    ``off + where[v]``); writes ``C`` unsorted to ``crit[:cs_volume]``. ``stamp`` marks
    voxels seen in this event (``current``)."""
    nc = 0
    c = 0
    n_grown = 0  # new boxes reaching outside their old box: the only ones holding A
    for j in range(nb):
        if valid[j] and not (
            new[j, 0] >= old[j, 0] and new[j, 1] >= old[j, 1] and new[j, 2] >= old[j, 2]
            and new[j, 3] <= old[j, 3] and new[j, 4] <= old[j, 4] and new[j, 5] <= old[j, 5]
        ):  # fmt: skip
            grown[n_grown] = j
            n_grown += 1
    for j in range(nb):
        n_parts = _box_difference(old, j, new, j, valid[j], parts, 0, scratch)
        for q in range(n_parts):
            # a part lies in old box j, outside new box j: only the other boxes
            # meeting it can hold its voxels (and only then may another box's
            # lost part reach them, so only then are voxels stamped)
            n_old = 0
            n_new = 0
            for jj in range(nb):
                if jj != j and _boxes_meet(parts, q, old, jj):
                    others[n_old] = jj
                    n_old += 1
                if jj != j and valid[jj] and _boxes_meet(parts, q, new, jj):
                    keepers[n_new] = jj
                    n_new += 1
            for z in range(parts[q, 2], parts[q, 5] + 1):
                for y in range(parts[q, 1], parts[q, 4] + 1):
                    for x in range(parts[q, 0], parts[q, 3] + 1):
                        v = x + size * (y + size * z)
                        i = where[v]
                        if n_old == 0:
                            if cover[off + i] > 1:
                                continue
                        else:
                            if stamp[v] == current:
                                continue
                            stamp[v] = current
                            left = cover[off + i] - 1
                            for t in range(n_old):
                                if _box_has(old, others[t], x, y, z):
                                    left -= 1
                            if left > 0:
                                continue
                        kept = False
                        for t in range(n_new):
                            if _box_has(new, keepers[t], x, y, z):
                                kept = True
                        if kept:
                            continue
                        crit[nc] = v
                        nc += 1
                        if no_added:  # A = ∅: the voxel's own exposed faces
                            c += faces[off + i]
                            continue
                        # its exposed faces (toward S_m they are covered) less those
                        # into a grown box: u is outside S_m, so in A iff one holds it
                        c += faces[off + i]
                        near = False
                        for t in range(n_grown):
                            g = grown[t]
                            if (
                                new[g, 0] - 1 <= x <= new[g, 3] + 1 and new[g, 1] - 1 <= y <= new[g, 4] + 1
                                and new[g, 2] - 1 <= z <= new[g, 5] + 1
                            ):  # fmt: skip
                                near = True
                        if not near:
                            continue
                        ex = exposed[off + i]
                        for d in range(6):
                            if not (ex >> d) & 1:
                                continue
                            u = neighbour(v, d, k)
                            if u < 0:
                                continue
                            ux, uy, uz = u & (size - 1), (u >> k) & (size - 1), u >> 2 * k
                            for t in range(n_grown):
                                if _box_has(new, grown[t], ux, uy, uz):
                                    c -= 1
                                    break
    return c, nc


@njit(cache=True, parallel=True)
def box_register_events(
    words, word_indptr, voxels, voxel_indptr, exposed, faces, cover, size, k, ev_ptr, flip_word, flip_mask, motion_ptr,
    with_added, fill, cip, cvox, aip, avox,
):  # fmt: skip
    """Affected boxes lose ``old \\ new`` (all of ``old`` when ``new`` is empty) and gain
    ``new \\ old``. A lost swept voxel is critical when no unaffected box covers it
    (``cover`` minus the affected old boxes holding it is 0) and no new box does;
    ``A = ∪ (new \\ old) \\ S_m``; a voxel outside ``S_m`` is in ``A`` iff a new box
    holds it. Only the changed slabs are visited, each voxel once per event (stamps)."""
    n_ev = ev_ptr.size - 1
    cef = np.zeros(n_ev, dtype=np.int32)
    cs = np.zeros(n_ev, dtype=np.int32)
    n_added = np.zeros(n_ev, dtype=np.int32)
    n_motions = word_indptr.size - 1
    max_voxels = 0
    for m in range(n_motions):
        max_voxels = max(max_voxels, voxel_indptr[m + 1] - voxel_indptr[m])
    for chunk in prange(CHUNKS):
        where = np.full(size**3, -1, dtype=np.int32)
        stamp = np.zeros(size**3, dtype=np.int64)
        current = 0
        old = np.empty((MAX_WORDS, 6), dtype=np.int64)
        new = np.empty((MAX_WORDS, 6), dtype=np.int64)
        valid = np.empty(MAX_WORDS, dtype=np.bool_)
        parts = np.empty((6, 6), dtype=np.int64)
        scratch = np.empty((4, 3), dtype=np.int64)
        others = np.empty(MAX_WORDS, dtype=np.int64)
        keepers = np.empty(MAX_WORDS, dtype=np.int64)
        grown = np.empty(MAX_WORDS, dtype=np.int64)
        crit = np.empty(max(max_voxels, 1), dtype=np.int64)
        sums = np.empty(2 * (size + 1) ** 3, dtype=np.int64)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            off = voxel_indptr[m]
            swept = voxels[off : voxel_indptr[m + 1]]
            index_voxels(where, swept)
            if not fill and motion_ptr[m + 1] > motion_ptr[m] and swept.size:
                x0, y0, z0, nx, ny = _build_sums(sums, swept, off, cover, faces, size, k)
            for e in range(motion_ptr[m], motion_ptr[m + 1]):
                current += 1
                nb = ev_ptr[e + 1] - ev_ptr[e]
                for j in range(nb):
                    w = np.int64(words[flip_word[ev_ptr[e] + j]])
                    _set_corners(old, j, w, k)
                    _set_corners(new, j, w ^ np.int64(flip_mask[ev_ptr[e] + j]), k)
                    valid[j] = new[j, 0] <= new[j, 3] and new[j, 1] <= new[j, 4] and new[j, 2] <= new[j, 5]
                nc = 0
                c = 0
                no_added = True  # every new box empty or inside its old box
                for j in range(nb):
                    if valid[j] and not (
                        new[j, 0] >= old[j, 0] and new[j, 1] >= old[j, 1] and new[j, 2] >= old[j, 2]
                        and new[j, 3] <= old[j, 3] and new[j, 4] <= old[j, 4] and new[j, 5] <= old[j, 5]
                    ):  # fmt: skip
                        no_added = False
                if no_added and not fill:
                    # boxes shrink or vanish: when no lost part of a box meets another old
                    # box of the event (one box: always), a lost voxel is critical iff its
                    # box alone covers it, and the lost parts are disjoint: O(1) per part
                    # from the tables, each voxel with its own faces (A = ∅)
                    apart = True
                    for j in range(nb):
                        n_parts = _box_difference(old, j, new, j, valid[j], parts, 0, scratch)
                        for q in range(n_parts):
                            for jj in range(nb):
                                if jj != j and _boxes_meet(parts, q, old, jj):
                                    apart = False
                            nc += _tab_sum(sums, 2, 0, parts, q, x0, y0, z0, nx, ny)
                            c += _tab_sum(sums, 2, 1, parts, q, x0, y0, z0, nx, ny)
                        if not apart:
                            break
                    if apart:
                        cef[e], cs[e] = c, nc
                        continue
                    nc = 0
                    c = 0
                c, nc = _lost_voxels(old, new, valid, nb, no_added, where, stamp, current, cover, exposed, faces, off, size, k,
                                     parts, scratch, others, keepers, grown, crit)  # fmt: skip
                cef[e], cs[e] = c, nc
                if fill:
                    crit[:nc].sort()
                    for i in range(nc):
                        cvox[cip[e] + i] = crit[i]
                if with_added or fill:
                    na = 0
                    for j in range(nb):
                        if not valid[j]:
                            continue
                        n_parts = _box_difference(new, j, old, j, True, parts, 0, scratch)
                        for q in range(n_parts):
                            for z in range(parts[q, 2], parts[q, 5] + 1):
                                for y in range(parts[q, 1], parts[q, 4] + 1):
                                    for x in range(parts[q, 0], parts[q, 3] + 1):
                                        v = x + size * (y + size * z)
                                        if where[v] >= 0 or stamp[v] == current:
                                            continue
                                        stamp[v] = current  # outside S_m: never a lost voxel
                                        if fill:
                                            avox[aip[e] + na] = v
                                        na += 1
                    n_added[e] = na
                    if fill:
                        avox[aip[e] : aip[e] + na].sort()
            clear_voxels(where, swept)
    return cef, cs, n_added


# A2 Phase 1 without a list of events: tables per cover level -----------------------

BOX_LEVELS = 4  # cover levels with summed-area tables (events with more lost boxes meeting: visited)
_MAX_PIECES = 64  # boxes of a lost intersection or of the grown union (more: visited)


@njit(cache=True, inline="always")
def _intersect(a, i, b, j, out, o):
    """``a[i] ∩ b[j]`` into ``out[o]``; False when empty."""
    for f in range(3):
        lo = max(a[i, f], b[j, f])
        hi = min(a[i, f + 3], b[j, f + 3])
        if lo > hi:
            return False
        out[o, f] = lo
        out[o, f + 3] = hi
    return True


@njit(cache=True)
def _bbox_cells(voxels, voxel_indptr, size, k):
    """Largest ``(nx)(ny)(nz)`` of a motion's swept bounding box plus one zero layer."""
    best = 1
    for m in range(voxel_indptr.size - 1):
        if voxel_indptr[m + 1] > voxel_indptr[m]:
            _, _, _, nx, ny, nz = _swept_box(voxels[voxel_indptr[m] : voxel_indptr[m + 1]], size, k)
            best = max(best, nx * ny * nz)
    return best


@njit(cache=True)
def _build_level_tables(tab, nt, levels, e_levels, swept, cover, exposed, faces, size, k):
    """Summed-area tables over one motion's bounding box, per cover level ``c`` ≤
    ``levels`` (swept voxels covered by exactly ``c`` boxes): table ``2(c−1)`` counts
    them, ``2(c−1)+1`` sums their exposed faces, and for ``c ≤ e_levels`` table
    ``2·levels + 6(c−1) + d`` counts those exposed in direction ``d``. Returns
    ``(x0, y0, z0, nx, ny)``."""
    x0, y0, z0, nx, ny, nz = _swept_box(swept, size, k)
    tab[: nx * ny * nz * nt] = 0
    for i in range(swept.size):
        c = cover[i]
        if c < 1 or c > levels:
            continue
        v = swept[i]
        x, y, z = (v & (size - 1)) - x0 + 1, ((v >> k) & (size - 1)) - y0 + 1, (v >> 2 * k) - z0 + 1
        base = (x + nx * (y + ny * z)) * nt
        tab[base + 2 * (c - 1)] += 1
        tab[base + 2 * (c - 1) + 1] += faces[i]
        if c <= e_levels:
            ex = exposed[i]
            for d in range(6):
                if (ex >> d) & 1:
                    tab[base + 2 * levels + 6 * (c - 1) + d] += 1
    for z in range(1, nz):
        for y in range(1, ny):
            for x in range(2, nx):
                a = (x + nx * (y + ny * z)) * nt
                for t in range(nt):
                    tab[a + t] += tab[a - nt + t]
    for z in range(1, nz):
        for y in range(2, ny):
            for x in range(1, nx):
                a = (x + nx * (y + ny * z)) * nt
                for t in range(nt):
                    tab[a + t] += tab[a - nx * nt + t]
    for z in range(2, nz):
        for y in range(1, ny):
            for x in range(1, nx):
                a = (x + nx * (y + ny * z)) * nt
                for t in range(nt):
                    tab[a + t] += tab[a - nx * ny * nt + t]
    return x0, y0, z0, nx, ny


@njit(cache=True, inline="always")
def _meets_dilated(a, i, b, j):
    """Whether box ``a[i]`` meets box ``b[j]`` grown by one voxel on every side."""
    return (
        a[i, 0] <= b[j, 3] + 1 and b[j, 0] - 1 <= a[i, 3] and a[i, 1] <= b[j, 4] + 1 and b[j, 1] - 1 <= a[i, 4]
        and a[i, 2] <= b[j, 5] + 1 and b[j, 2] - 1 <= a[i, 5]
    )  # fmt: skip


@njit(cache=True, inline="always")
def _face_slab(r, ri, g, gi, d, out, o):
    """The voxels of box ``r[ri]`` whose neighbour in direction ``d`` lies in box
    ``g[gi]``, as box ``out[o]``; False when there are none."""
    axis = d >> 1
    step = -1 if d & 1 else 1  # v + d ∈ g  ⇔  v ∈ g shifted by −d
    for f in range(3):
        shift = step if f == axis else 0
        lo = max(r[ri, f], g[gi, f] + shift)
        hi = min(r[ri, f + 3], g[gi, f + 3] + shift)
        if lo > hi:
            return False
        out[o, f], out[o, f + 3] = lo, hi
    return True


@njit(cache=True, inline="always")
def _level_region(r, ri, lvl, tab, nt, levels, e_levels, x0, y0, z0, nx, ny, union, nu, work):
    """``(cs_volume, cef, exact)`` of the voxels of box ``r[ri]`` at cover level ``lvl``
    outside ``U`` (``union[:nu]``, disjoint boxes): their count, their exposed faces less
    those whose neighbour lies in ``U``; not ``exact`` when that needs a direction table
    above ``e_levels``. ``work``: int64 (3, 6) rows for ``r ∩ u``, a shifted slab and its
    part in ``U``."""
    t_n = 2 * (lvl - 1)
    t_e = 2 * levels + 6 * (lvl - 1)
    nc = _tab_sum(tab, nt, t_n, r, ri, x0, y0, z0, nx, ny)
    c = _tab_sum(tab, nt, t_n + 1, r, ri, x0, y0, z0, nx, ny)
    for u in range(nu):
        if not _meets_dilated(r, ri, union, u):
            continue
        if _intersect(r, ri, union, u, work, 0):  # r ∩ u is not in C
            nc -= _tab_sum(tab, nt, t_n, work, 0, x0, y0, z0, nx, ny)
            c -= _tab_sum(tab, nt, t_n + 1, work, 0, x0, y0, z0, nx, ny)
        for d in range(6):  # faces toward u: those of voxels of r whose neighbour is in u
            if not _face_slab(r, ri, union, u, d, work, 1):
                continue
            if lvl > e_levels:
                return 0, 0, False
            c -= _tab_sum(tab, nt, t_e + d, work, 1, x0, y0, z0, nx, ny)
            for u2 in range(nu):  # ... and not itself in U
                if _intersect(work, 1, union, u2, work, 2):
                    c += _tab_sum(tab, nt, t_e + d, work, 2, x0, y0, z0, nx, ny)
    return nc, c, True


@njit(cache=True, inline="always")
def _table_event(old, new, valid, nb, tab, nt, levels, e_levels, x0, y0, z0, nx, ny, lparts, n_lost, losers, grow, union,
                 pieces, spare, r_a, r_b, regions, region_level, work, box2, scratch):  # fmt: skip
    """``(cef, cs_volume, exact)`` of one A2 event from the level tables, or ``exact``
    False when it needs more levels or pieces than the buffers hold (then visit).

    A swept voxel ``v`` is critical iff the boxes covering it are a set ``T`` of the
    event's boxes that all lose it (``v ∈ ∩_T L_j``, ``L_j = old_j \\ new_j``) and no new
    box gains it (``v ∉ U``, ``U = ∪_j new_j \\ old_j``): ``C`` is the disjoint union over
    ``T`` of ``∩_T L_j \\ U`` restricted to cover count ``|T|``. Its faces are its voxels'
    exposed faces less those toward ``U`` (outside ``S_m``, ``A = U \\ S_m``): per direction
    ``d``, voxels of ``∩_T L_j \\ U`` exposed in ``d`` whose neighbour lies in ``U``. The
    boxes of ``∩_T L_j`` without a voxel of level ``|T|`` are dropped first (an event
    with none left is 0 without building ``U``), then the pieces of ``U`` next to none of
    the rest."""
    n_s = 0
    for j in range(nb):
        n_lost[j] = 0
        if valid[j] and (  # new ⊇ old: nothing lost (a box that only grows, the common case)
            new[j, 0] <= old[j, 0] and new[j, 1] <= old[j, 1] and new[j, 2] <= old[j, 2]
            and new[j, 3] >= old[j, 3] and new[j, 4] >= old[j, 4] and new[j, 5] >= old[j, 5]
        ):  # fmt: skip
            continue
        n_lost[j] = _box_difference(old, j, new, j, valid[j], lparts, 6 * j, scratch)  # rows 6j… of lparts
        if n_lost[j] > 0:
            losers[n_s] = j
            n_s += 1
    if n_s == 0:
        return 0, 0, True
    # the candidate regions: per T, the boxes of R = ∩_T L_j (T = {a}: a's lost parts)
    # holding a voxel of cover level |T|; only they can hold a critical voxel
    n_reg = 0
    for subset in range(1, 1 << n_s):
        lvl = 0
        for i in range(n_s):
            lvl += (subset >> i) & 1
        nr = -1
        for i in range(n_s):
            if not (subset >> i) & 1:
                continue
            a = losers[i]
            if nr < 0:
                _copy_boxes(r_a, 0, lparts, 6 * a, n_lost[a])
                nr = n_lost[a]
                continue
            n_next = 0
            for p in range(nr):
                for q in range(n_lost[a]):
                    if _intersect(r_a, p, lparts, 6 * a + q, r_b, n_next):  # r_b has a spare row
                        n_next += 1
                        if n_next > _MAX_PIECES:
                            return 0, 0, False
            _copy_boxes(r_a, 0, r_b, 0, n_next)
            nr = n_next
            if nr == 0:
                break
        if nr <= 0:
            continue
        if lvl > levels:
            return 0, 0, False
        for p in range(nr):
            if _tab_sum(tab, nt, 2 * (lvl - 1), r_a, p, x0, y0, z0, nx, ny) == 0:
                continue
            if n_reg >= _MAX_PIECES:
                return 0, 0, False
            _copy_boxes(regions, n_reg, r_a, p, 1)
            region_level[n_reg] = lvl
            n_reg += 1
    if n_reg == 0:
        return 0, 0, True
    nu = 0  # U as disjoint boxes
    for j in range(nb):
        if not valid[j] or (
            new[j, 0] >= old[j, 0] and new[j, 1] >= old[j, 1] and new[j, 2] >= old[j, 2]
            and new[j, 3] <= old[j, 3] and new[j, 4] <= old[j, 4] and new[j, 5] <= old[j, 5]
        ):  # fmt: skip
            continue
        ng = _box_difference(new, j, old, j, True, grow, 0, scratch)
        for q in range(ng):
            near = False
            for i in range(n_reg):
                if _meets_dilated(grow, q, regions, i):
                    near = True
                    break
            if not near:
                continue
            # grow[q] minus every box of U so far, as disjoint pieces
            n_p = 1
            _copy_boxes(pieces, 0, grow, q, 1)
            for u in range(nu):
                n_next = 0
                for p in range(n_p):
                    cnt = _box_difference(pieces, p, union, u, True, box2, 0, scratch)
                    if n_next + cnt > _MAX_PIECES:
                        return 0, 0, False
                    _copy_boxes(spare, n_next, box2, 0, cnt)
                    n_next += cnt
                _copy_boxes(pieces, 0, spare, 0, n_next)
                n_p = n_next
                if n_p == 0:
                    break
            if nu + n_p > _MAX_PIECES:
                return 0, 0, False
            _copy_boxes(union, nu, pieces, 0, n_p)
            nu += n_p
    c = 0
    nc = 0
    for i in range(n_reg):
        dn, dc, exact = _level_region(regions, i, region_level[i], tab, nt, levels, e_levels, x0, y0, z0, nx, ny, union,
                                      nu, work)  # fmt: skip
        if not exact:
            return 0, 0, False
        nc += dn
        c += dc
    return c, nc, True


@njit(cache=True, inline="always")
def _single_flip_parts(old, new, valid, lost, gained, col, scratch):
    """Row ``col`` of ``lost``/``gained``: the part box 0 loses (``old \\ new``) and gains
    (``new \\ old``) under a one-bit flip, which moves one coordinate: each is one box or
    none; a first entry > its last marks none."""
    lost[col, 0], lost[col, 3] = 1, 0
    gained[col, 0], gained[col, 3] = 1, 0
    if not valid[0]:  # the box is gone: it loses all of itself
        _copy_boxes(lost, col, old, 0, 1)
        return
    if not (new[0, 0] <= old[0, 0] and new[0, 1] <= old[0, 1] and new[0, 2] <= old[0, 2]
            and new[0, 3] >= old[0, 3] and new[0, 4] >= old[0, 4] and new[0, 5] >= old[0, 5]):  # fmt: skip
        _box_difference(old, 0, new, 0, True, lost, col, scratch)
    if not (new[0, 0] >= old[0, 0] and new[0, 1] >= old[0, 1] and new[0, 2] >= old[0, 2]
            and new[0, 3] <= old[0, 3] and new[0, 4] <= old[0, 4] and new[0, 5] <= old[0, 5]):  # fmt: skip
        _box_difference(new, 0, old, 0, True, gained, col, scratch)


NEVER = 1 << 30  # no contact at any cover level


@njit(cache=True, inline="always")
def _gain_level(gained, b, lost, a, tab, nt, levels, e_levels, x0, y0, z0, nx, ny, work):
    """The lowest cover level ``L`` at which flip ``b``'s gained part changes what flip
    ``a``'s lost part gives: it covers a voxel of that part of level ``L`` (``b``'s box did
    not cover it, and a growing flip loses nothing, so in an event of ``s`` flips such a
    voxel can be critical when ``L ≤ s − 1``), or holds the neighbour across an exposed
    face of one (an empty voxel joining ``A``). ``e_levels + 1`` when they touch but no
    table up to ``e_levels`` shows it, :data:`NEVER` when they do not touch. ``work``: a
    spare row."""
    if not (lost[a, 0] <= lost[a, 3] and gained[b, 0] <= gained[b, 3] and _meets_dilated(gained, b, lost, a)):
        return NEVER
    inside = _intersect(lost, a, gained, b, work, 0)
    for lvl in range(1, e_levels + 1):
        if inside and _tab_sum(tab, nt, 2 * (lvl - 1), work, 0, x0, y0, z0, nx, ny) > 0:
            return lvl
        for d in range(6):
            if _face_slab(lost, a, gained, b, d, work, 1) and _tab_sum(tab, nt, 2 * levels + 6 * (lvl - 1) + d, work, 1, x0,
                                                                       y0, z0, nx, ny) > 0:  # fmt: skip
                return lvl
    return e_levels + 1


@njit(cache=True, inline="always")
def _row_pairs(lost, gained, columns, reach, pair_gain, pair_n, pair_c, tab, nt, levels, e_levels, x0, y0, z0, nx, ny, work):
    """For the one-bit flips of a row, every pair ``(col, col + d)``, ``0 < d < reach``:
    ``pair_gain[col, d]``, the lowest level at which a gain of one meets what the other
    loses (:func:`_gain_level`, either way); ``pair_n``/``pair_c[col, d]``, the voxels of
    cover level 2 both lose and their exposed faces (critical when only these two boxes,
    both flipped, cover them: the pair's term of :func:`_halves_sum`), -1 above
    ``levels``."""
    for col in range(columns):
        for d in range(1, reach):
            b = col + d
            if b >= columns:
                break
            pair_gain[col, d] = min(
                _gain_level(gained, b, lost, col, tab, nt, levels, e_levels, x0, y0, z0, nx, ny, work),
                _gain_level(gained, col, lost, b, tab, nt, levels, e_levels, x0, y0, z0, nx, ny, work),
            )  # fmt: skip
            pair_n[col, d], pair_c[col, d] = 0, 0
            if lost[col, 0] <= lost[col, 3] and lost[b, 0] <= lost[b, 3] and _intersect(lost, col, lost, b, work, 0):
                if levels < 2:
                    pair_n[col, d] = -1
                else:
                    pair_n[col, d] = _tab_sum(tab, nt, 2, work, 0, x0, y0, z0, nx, ny)
                    pair_c[col, d] = _tab_sum(tab, nt, 3, work, 0, x0, y0, z0, nx, ny)


@njit(cache=True, inline="always")
def _halves_sum(lost, col, h, s, pair_gain, pair_n, pair_c, tab, nt, levels, x0, y0, z0, nx, ny, work):
    """``(ok, cef, cs_volume)``: when ``ok``, the event of columns ``col … col + s − 1``
    (one flip per word; ``lost`` rows: the part each one-bit flip loses, a box or none
    when first > last; a one-bit flip only shrinks or only grows its box) is its first
    ``h`` flips' result plus its last ``s − h`` flips' result plus the returned terms.

    No gained part of one half may meet what the other half loses at a level below ``s``
    (``pair_gain`` of :func:`_row_pairs`). Then a voxel critical for a half stays critical
    — only a gain could cover it again — and keeps its faces, and the event's other
    critical voxels are those covered by a set ``T`` of flipped boxes from both halves
    that all lose them: the voxels of cover level ``|T|`` in ``∩_T L_j`` (disjoint over
    ``T``, no gain covers or touches them), counted with their exposed faces from the
    level tables (pairs: ``pair_n``/``pair_c``). Not ``ok`` when such a set is above
    ``levels``."""
    for a in range(col, col + h):
        for b in range(col + h, col + s):
            if pair_gain[a, b - a] <= s - 1:
                return False, 0, 0
    first = (1 << h) - 1  # flips col … col + h − 1 as bits of a subset
    c = 0
    nc = 0
    for subset in range(3, 1 << s):
        if subset & first == 0 or subset & ~first == 0:
            continue  # within one half: in that half's result
        n_t = 0
        lo = -1
        for i in range(s):
            if (subset >> i) & 1:
                n_t += 1
                if lo < 0:
                    lo = i
                hi = i
        if n_t == 2:
            dn = pair_n[col + lo, hi - lo]
            if dn < 0:
                return False, 0, 0
            nc += dn
            c += pair_c[col + lo, hi - lo]
            continue
        n_t = 0
        for i in range(s):
            if (subset >> i) & 1:
                a = col + i
                if lost[a, 0] > lost[a, 3]:
                    n_t = -1  # a member loses nothing
                    break
                if n_t == 0:
                    _copy_boxes(work, 1, lost, a, 1)
                elif not _intersect(work, 1, lost, a, work, 1):
                    n_t = -1
                    break
                n_t += 1
        if n_t < 0:
            continue
        if n_t > levels:
            return False, 0, 0
        nc += _tab_sum(tab, nt, 2 * (n_t - 1), work, 1, x0, y0, z0, nx, ny)
        c += _tab_sum(tab, nt, 2 * (n_t - 1) + 1, work, 1, x0, y0, z0, nx, ny)
    return True, c, nc


@njit(cache=True, parallel=True)
def box_register_phase1(words, word_indptr, voxels, voxel_indptr, size, k, first_rows, interleave, sizes, levels, e_levels,
                        secded, out_ptr, ids, cef, cs):  # fmt: skip
    """Phase 1 of A2 without a list of events: every event site of ``sizes`` in id order
    with ``cs_volume > 0`` (``cef`` is 0 whenever ``C`` is), its CEF and CS volume —
    ``box_register_events``'s result. Per motion: cover counts, exposed directions and
    :func:`_build_level_tables` for cover levels 1…``levels``; each event from the tables
    (:func:`_table_event`), or by visiting its lost voxels when it needs a deeper level.
    At ``interleave ≥ 2`` (no SEC-DED) a row's events are evaluated size by size, from its
    one-bit flips up: an event whose cells lie in distinct words, where no gain of one
    half meets what the other half loses, is the sum of the halves' results and of the
    voxels both halves' flips lose together (:func:`_halves_sum`).
    With ``secded``, SEC-DED on every word first (``cefsim.analysis.ecc``): an event with a
    2-flip word is a DUE (no row), 1-flip words are corrected, the rest (≥ 3 flips) is
    evaluated — ``run_ecc_phase1``'s rows.

    ``first_rows`` (n_motions + 1): global row of each motion's first row; ``out_ptr``
    (n_motions + 1): motion ``m`` writes at most ``out_ptr[m+1] − out_ptr[m]`` rows (its
    event sites) from ``out_ptr[m]`` into ``ids`` (int64), ``cef``, ``cs`` (int32), at
    least ``out_ptr[-1]`` long. Returns ``n_rows`` (int64 per motion).
    """
    n_motions = word_indptr.size - 1
    columns = 6 * k * interleave
    nt = 2 * levels + 6 * e_levels
    cells = _bbox_cells(voxels, voxel_indptr, size, k)
    max_voxels = 1
    for m in range(n_motions):
        max_voxels = max(max_voxels, voxel_indptr[m + 1] - voxel_indptr[m])
    n_rows = np.zeros(n_motions, dtype=np.int64)
    for chunk in prange(CHUNKS):
        where = np.full(size**3, -1, dtype=np.int32)
        stamp = np.zeros(size**3, dtype=np.int64)
        current = 0
        tab = np.empty(cells * nt, dtype=np.int32)
        cover = np.zeros(max_voxels, dtype=np.int32)
        exposed = np.zeros(max_voxels, dtype=np.uint8)
        faces = np.zeros(max_voxels, dtype=np.int8)
        crit = np.empty(max_voxels, dtype=np.int64)
        old = np.empty((MAX_WORDS, 6), dtype=np.int64)
        new = np.empty((MAX_WORDS, 6), dtype=np.int64)
        valid = np.empty(MAX_WORDS, dtype=np.bool_)
        lparts = np.empty((6 * MAX_WORDS, 6), dtype=np.int64)  # box j's lost parts: rows 6j…
        n_lost = np.empty(MAX_WORDS, dtype=np.int64)
        losers = np.empty(MAX_WORDS, dtype=np.int64)
        grow = np.empty((6, 6), dtype=np.int64)
        union = np.empty((_MAX_PIECES, 6), dtype=np.int64)
        pieces = np.empty((_MAX_PIECES, 6), dtype=np.int64)
        spare = np.empty((_MAX_PIECES, 6), dtype=np.int64)
        r_a = np.empty((_MAX_PIECES, 6), dtype=np.int64)
        r_b = np.empty((_MAX_PIECES + 1, 6), dtype=np.int64)
        regions = np.empty((_MAX_PIECES, 6), dtype=np.int64)
        region_level = np.empty(_MAX_PIECES, dtype=np.int64)
        work = np.empty((3, 6), dtype=np.int64)
        box2 = np.empty((6, 6), dtype=np.int64)
        parts = np.empty((6, 6), dtype=np.int64)
        scratch = np.empty((4, 3), dtype=np.int64)
        others = np.empty(MAX_WORDS, dtype=np.int64)
        keepers = np.empty(MAX_WORDS, dtype=np.int64)
        grown = np.empty(MAX_WORDS, dtype=np.int64)
        row_words = np.empty(interleave, dtype=np.int64)
        masks = np.zeros(interleave, dtype=np.int64)
        split = interleave > 1 and not secded
        max_size = 1
        for s in sizes:
            max_size = max(max_size, s)
        need = np.zeros(max_size + 1, dtype=np.bool_)  # sizes a row computes with ``split``
        need[1] = True
        for s in sizes:
            need[s] = True
        passes = np.flatnonzero(need)
        n_tasks = columns * (passes.size if split else sizes.size)
        res_c = np.zeros((columns, max_size + 1), dtype=np.int64)  # a row's events by (column, size): CEF, CS volume
        res_n = np.zeros((columns, max_size + 1), dtype=np.int64)
        lost = np.empty((columns + 6, 6), dtype=np.int64)  # a row's one-bit flips: the box part each loses / gains
        pair_gain = np.empty((columns, max_size), dtype=np.int64)  # a row's pairs of one-bit flips (_row_pairs)
        pair_n = np.empty((columns, max_size), dtype=np.int64)
        pair_c = np.empty((columns, max_size), dtype=np.int64)
        gained = np.empty((columns + 6, 6), dtype=np.int64)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            swept = voxels[voxel_indptr[m] : voxel_indptr[m + 1]]
            n = out_ptr[m]
            if swept.size == 0:
                continue
            index_voxels(where, swept)
            cover[: swept.size] = 0
            for j in range(word_indptr[m], word_indptr[m + 1]):
                _set_corners(old, 0, np.int64(words[j]), k)
                for z in range(old[0, 2], old[0, 5] + 1):
                    for y in range(old[0, 1], old[0, 4] + 1):
                        for x in range(old[0, 0], old[0, 3] + 1):
                            cover[where[x + size * (y + size * z)]] += 1
            for i in range(swept.size):
                exposed[i], faces[i] = exposed_of(swept[i], where, k)
            x0, y0, z0, nx, ny = _build_level_tables(tab, nt, levels, e_levels, swept, cover, exposed, faces, size, k)
            n_words = word_indptr[m + 1] - word_indptr[m]
            for r in range((n_words + interleave - 1) // interleave):
                width = min(interleave, n_words - r * interleave)
                for i in range(width):
                    row_words[i] = np.int64(words[word_indptr[m] + r * interleave + i])
                # with ``split``: every needed size (1, then the event sizes ascending) at every
                # column of the row, kept in ``res_*`` (an event of flips in distinct words is
                # a sum of smaller ones when its halves leave each other alone), then the
                # row's rows in id order; else each event in id order
                col, step = (-1, 0) if split else (0, -1)  # the task's column and pass or size, stepped (no division)
                for task in range(n_tasks):
                    if split and task == columns:  # the one-bit flips are done
                        _row_pairs(lost, gained, columns, min(max_size, interleave), pair_gain, pair_n, pair_c, tab, nt,
                                   levels, e_levels, x0, y0, z0, nx, ny, work)  # fmt: skip
                    if split:
                        col += 1
                        if col == columns:
                            col, step = 0, step + 1
                        s = passes[step]
                        res_c[col, s], res_n[col, s] = 0, 0
                        if s == 1:
                            lost[col, 0], lost[col, 3], gained[col, 0], gained[col, 3] = 1, 0, 1, 0
                    else:
                        step += 1
                        if step == sizes.size:
                            col, step = col + 1, 0
                        s = sizes[step]
                    if not _valid(col, s, width, columns, interleave):
                        continue
                    whole = True
                    c, nc = 0, 0
                    if split and 1 < s <= interleave:
                        for h in range(1, s):
                            if not (need[h] and need[s - h]):
                                continue
                            ok, dc, dn = _halves_sum(lost, col, h, s, pair_gain, pair_n, pair_c, tab, nt, levels, x0, y0,
                                                     z0, nx, ny, work)  # fmt: skip
                            if ok:
                                c = res_c[col, h] + res_c[col + h, s - h] + dc
                                nc = res_n[col, h] + res_n[col + h, s - h] + dn
                                whole = False
                                break
                    if whole:
                        w, b = col % interleave, col // interleave  # column col: bit b of word w
                        for t in range(s):
                            masks[w] |= np.int64(1) << b
                            w += 1
                            if w == interleave:
                                w, b = 0, b + 1
                        nb = 0
                        due = False
                        for i in range(width):
                            if masks[i] != 0 and secded:
                                flips = 0
                                x = masks[i]
                                while x:
                                    flips += x & 1
                                    x >>= 1
                                if flips == 2:
                                    due = True
                                if flips < 3:  # corrected (1) or detected (2): not a flip of the residual
                                    masks[i] = 0
                            if masks[i] != 0:
                                _set_corners(old, nb, row_words[i], k)
                                _set_corners(new, nb, row_words[i] ^ masks[i], k)
                                valid[nb] = new[nb, 0] <= new[nb, 3] and new[nb, 1] <= new[nb, 4] and new[nb, 2] <= new[nb, 5]
                                masks[i] = 0
                                nb += 1
                        if due or nb == 0:
                            continue
                        if s == 1:  # one flip: C is the part it loses at cover 1, no gain covers or touches it
                            _single_flip_parts(old, new, valid, lost, gained, col, scratch)
                            exact = True
                            if lost[col, 0] <= lost[col, 3]:
                                nc = _tab_sum(tab, nt, 0, lost, col, x0, y0, z0, nx, ny)
                                c = _tab_sum(tab, nt, 1, lost, col, x0, y0, z0, nx, ny)
                        else:
                            c, nc, exact = _table_event(old, new, valid, nb, tab, nt, levels, e_levels, x0, y0, z0, nx,
                                                        ny, lparts, n_lost, losers, grow, union, pieces, spare, r_a, r_b,
                                                        regions, region_level, work, box2, scratch)  # fmt: skip
                        if not exact:
                            current += 1
                            no_added = True
                            for j in range(nb):
                                if valid[j] and not (
                                    new[j, 0] >= old[j, 0] and new[j, 1] >= old[j, 1] and new[j, 2] >= old[j, 2]
                                    and new[j, 3] <= old[j, 3] and new[j, 4] <= old[j, 4] and new[j, 5] <= old[j, 5]
                                ):  # fmt: skip
                                    no_added = False
                            c, nc = _lost_voxels(old, new, valid, nb, no_added, where, stamp, current, cover, exposed,
                                                 faces, 0, size, k, parts, scratch, others, keepers, grown, crit)
                    if split:
                        res_c[col, s], res_n[col, s] = c, nc
                    elif nc > 0:
                        ids[n] = ((first_rows[m] + r) * columns + col) * 8 + s - 1
                        cef[n], cs[n] = c, nc
                        n += 1
                if split:
                    for col in range(columns):
                        for s in sizes:
                            if res_n[col, s] > 0:
                                ids[n] = ((first_rows[m] + r) * columns + col) * 8 + s - 1
                                cef[n], cs[n] = res_c[col, s], res_n[col, s]
                                n += 1
            n_rows[m] = n - out_ptr[m]
            clear_voxels(where, swept)
    return n_rows


# --- A3: octree ----------------------------------------------------------------------


@njit(cache=True, inline="always")
def _cube_inside(cube, a, b):
    """Whether the cube of entry ``a`` lies strictly inside the cube of entry ``b``."""
    return (
        cube[a, 3] < cube[b, 3]
        and cube[b, 0] <= cube[a, 0] < cube[b, 0] + cube[b, 3]
        and cube[b, 1] <= cube[a, 1] < cube[b, 1] + cube[b, 3]
        and cube[b, 2] <= cube[a, 2] < cube[b, 2] + cube[b, 3]
    )


@njit(cache=True, parallel=True)
def octree_events(
    words, word_indptr, voxels, voxel_indptr, codes, by_code, exposed, cube, size, k, address_mask, max_voxels,
    ev_ptr, flip_word, flip_mask, motion_ptr, with_added, fill, cip, cvox, aip, avox,
):  # fmt: skip
    """Faulty entries the fault-free traversal never reads change nothing by themselves;
    a voxel's path first meets a faulty entry at the topmost *used* faulty node whose
    cube holds it, so only the cubes of those top nodes ``p`` change. In a top node,
    an octant changed when its state or child address changed or its fault-free
    subtree holds another used faulty entry; its swept voxels are checked by descending
    the faulty tree, every read seeing all faulty entries (the single-bit kernel's
    argument, ``octree._site_effects``, with a set of faulty entries)."""
    n_ev = ev_ptr.size - 1
    cef = np.zeros(n_ev, dtype=np.int32)
    cs = np.zeros(n_ev, dtype=np.int32)
    n_added = np.zeros(n_ev, dtype=np.int32)
    n_motions = word_indptr.size - 1
    for chunk in prange(CHUNKS):
        in_swept = np.zeros(size**3, dtype=np.bool_)
        stack = np.empty((8 * k + 1, 5), dtype=np.int64)
        lost = np.empty(max(max_voxels, 1), dtype=np.int64)
        fa = np.empty(MAX_WORDS, dtype=np.int64)  # faulty entries (address within motion)
        fv = np.empty(MAX_WORDS, dtype=np.int64)
        fg = np.empty(MAX_WORDS, dtype=np.int64)  # their slice word index (cube rows)
        tops = np.empty(MAX_WORDS, dtype=np.int64)
        changed = np.zeros(MAX_WORDS, dtype=np.int64)
        first_motion, stop_motion = chunk_range(n_motions, chunk)
        for m in range(first_motion, stop_motion):
            entries = words[word_indptr[m] : word_indptr[m + 1]]
            v0, v1 = voxel_indptr[m], voxel_indptr[m + 1]
            in_swept[voxels[v0:v1]] = True
            motion_codes = codes[v0:v1]
            for e in range(motion_ptr[m], motion_ptr[m + 1]):
                nf = ev_ptr[e + 1] - ev_ptr[e]
                for j in range(nf):
                    fg[j] = flip_word[ev_ptr[e] + j]
                    fa[j] = fg[j] - word_indptr[m]
                    fv[j] = np.int64(entries[fa[j]]) ^ np.int64(flip_mask[ev_ptr[e] + j])
                nt = 0
                for j in range(nf):
                    if cube[fg[j], 3] == 0:
                        continue
                    top = True
                    for jj in range(nf):
                        if jj != j and cube[fg[jj], 3] > 0 and _cube_inside(cube, fg[j], fg[jj]):
                            top = False
                    if top:
                        tops[nt] = j
                        nt += 1
                if nt == 0:
                    continue
                for t in range(nt):
                    j = tops[t]
                    g = fg[j]
                    w, f = np.int64(entries[fa[j]]), fv[j]
                    half = cube[g, 3] >> 1
                    ch = 0
                    for o in range(8):
                        so, sf = (w >> 2 * o) & 3, (f >> 2 * o) & 3
                        if so != sf:
                            ch |= 1 << o
                        elif so == 1:
                            if ((w >> 16) + _partials_before(w, o)) & address_mask != ((f >> 16) + _partials_before(f, o)) & address_mask:
                                ch |= 1 << o
                            else:
                                ox = cube[g, 0] + (o & 1) * half
                                oy = cube[g, 1] + ((o >> 1) & 1) * half
                                oz = cube[g, 2] + ((o >> 2) & 1) * half
                                for jj in range(nf):
                                    q = fg[jj]
                                    if jj != j and cube[q, 3] > 0 and cube[q, 3] <= half and (
                                        ox <= cube[q, 0] < ox + half and oy <= cube[q, 1] < oy + half and oz <= cube[q, 2] < oz + half
                                    ):
                                        ch |= 1 << o
                    changed[t] = ch
                n = 0
                for t in range(nt):
                    g = fg[tops[t]]
                    first = _morton(cube[g, 0], cube[g, 1], cube[g, 2], k)
                    half = cube[g, 3] >> 1
                    q3 = half * half * half
                    for o in range(8):
                        if not (changed[t] >> o) & 1:
                            continue
                        lo = np.searchsorted(motion_codes, first + o * q3)
                        hi = np.searchsorted(motion_codes, first + (o + 1) * q3)
                        n = _undetected(entries, fa, fv, nf, fa[tops[t]], address_mask, cube[g, 3], first, motion_codes, lo, hi, stack, lost, n)
                c = 0
                for i in range(n):
                    v = by_code[v0 + lost[i]]
                    if fill:
                        cvox[cip[e] + i] = v
                    ex = exposed[v0 + lost[i]]  # faces toward S_m are covered anyway
                    for d in range(6):
                        if not (ex >> d) & 1:
                            continue
                        u = neighbour(v, d, k)
                        if u < 0:
                            c += 1
                            continue
                        covered = False
                        for t in range(nt):
                            g = fg[tops[t]]
                            side = cube[g, 3]
                            half = side >> 1
                            ux = (u & (size - 1)) - cube[g, 0]
                            uy = ((u >> k) & (size - 1)) - cube[g, 1]
                            uz = (u >> 2 * k) - cube[g, 2]
                            if not (0 <= ux < side and 0 <= uy < side and 0 <= uz < side):
                                continue
                            uo = (1 if ux >= half else 0) | (2 if uy >= half else 0) | (4 if uz >= half else 0)
                            covered = (changed[t] >> uo) & 1 and _detects(entries, fa, fv, nf, fa[tops[t]], ux, uy, uz, side, address_mask)
                            break  # top cubes are disjoint
                        if not covered:
                            c += 1
                cef[e], cs[e] = c, n
                if fill:
                    cvox[cip[e] : cip[e] + n].sort()
                if with_added or fill:
                    na = 0
                    for t in range(nt):
                        g = fg[tops[t]]
                        na += _added(
                            entries, fa, fv, nf, fa[tops[t]], cube[g, 0], cube[g, 1], cube[g, 2], cube[g, 3], in_swept,
                            motion_codes, size, k, address_mask, stack, avox, aip[e] + na, fill,
                        )  # fmt: skip
                    n_added[e] = na
                    if fill:
                        avox[aip[e] : aip[e] + na].sort()
            in_swept[voxels[v0:v1]] = False
    return cef, cs, n_added
