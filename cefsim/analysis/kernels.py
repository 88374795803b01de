"""Numba kernels for Phase 2 SDC-C counting (SPEC §6).

For bit ``b`` of motion ``m`` with critical space ``C_b`` and added space ``A_b`` the
faulty swept space is ``S'_b = (S_m \\ C_b) ∪ A_b``, so for an environment ``E`` (obstacle
voxels) SDC-C holds iff the hits ``H = E ∩ S_m`` are non-empty, ``H ⊆ C_b`` and
``E ∩ A_b = ∅``. Only bits with ``C_b ≠ ∅`` can fault. All sets are ascending int32
voxel arrays in CSR form.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _contains(sorted_arr: np.ndarray, lo: int, hi: int, value: int) -> bool:
    """Binary search for ``value`` in ``sorted_arr[lo:hi]``."""
    end = hi
    while lo < hi:
        mid = (lo + hi) >> 1
        if sorted_arr[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo < end and sorted_arr[lo] == value


@nb.njit(cache=True)
def _position(sorted_arr: np.ndarray, lo: int, hi: int, value: int) -> int:
    """Index of ``value`` in ``sorted_arr[lo:hi]`` (it must be present)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if sorted_arr[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo


@nb.njit(cache=True)
def pair_sdc(
    pair_motion, pair_bit, pair_env,
    swept_indptr, swept_voxels,
    crit_indptr, crit, added_indptr, added,
    env_indptr, env_voxels,
):
    """SDC-C verdict of explicit (bit, environment) pairs by sorted-set merges.

    Parameters
    ----------
    pair_motion : int64 (P,)   motion of each pair's bit
    pair_bit : int64 (P,)      row of the bit in the critical/added CSR
    pair_env : int64 (P,)      environment of each pair
    swept_indptr, swept_voxels : CSR of ``S_m`` (int64 / int32)
    crit_indptr, crit, added_indptr, added : CSR of ``C_b`` and ``A_b`` per bit row
    env_indptr, env_voxels : CSR of obstacle voxels per environment

    Returns
    -------
    bool (P,) — SDC-C per pair.
    """
    out = np.zeros(pair_motion.size, dtype=np.bool_)
    for i in range(pair_motion.size):
        m, b, e = pair_motion[i], pair_bit[i], pair_env[i]
        c0, c1 = crit_indptr[b], crit_indptr[b + 1]
        if c0 == c1:
            continue
        s, s1 = swept_indptr[m], swept_indptr[m + 1]
        o, o1 = env_indptr[e], env_indptr[e + 1]
        hits = 0
        inside = True
        while s < s1 and o < o1 and inside:
            sv, ov = swept_voxels[s], env_voxels[o]
            if sv < ov:
                s += 1
            elif ov < sv:
                o += 1
            else:
                hits += 1
                inside = _contains(crit, c0, c1, sv)
                s += 1
                o += 1
        if hits == 0 or not inside:
            continue
        a, a1 = added_indptr[b], added_indptr[b + 1]
        o = env_indptr[e]
        clear = True
        while a < a1 and o < o1 and clear:
            av, ov = added[a], env_voxels[o]
            if av < ov:
                a += 1
            elif ov < av:
                o += 1
            else:
                clear = False
        out[i] = clear
    return out


@nb.njit(cache=True)
def _build_indices(cand_motion, m0, m1, swept_indptr, swept_voxels, crit_indptr, crit, n_voxels):
    """Inverted indices for :func:`count_sdc_all_envs`.

    Returns ``inv_indptr`` (n_voxels + 1) with ``inv_motion`` / ``inv_lp`` / ``inv_ncand``
    (local motion, position within the motion's swept voxels, candidates holding the
    voxel) of every swept voxel of a motion that has candidates — streamed by the
    environment pass, so it never gathers from the large arrays;
    ``cand_indptr`` (swept positions of the chunk + 1) with ``cand_list`` (candidate rows
    whose ``C_b`` holds that voxel); ``max_crit`` per local motion; ``n_words`` (uint64
    words of a bitset over a motion's swept positions), ``bits_off`` / ``crit_bits``:
    each candidate's ``C_b`` as such a bitset.
    """
    n_local = m1 - m0
    has = np.zeros(n_local, dtype=np.bool_)
    max_crit = np.zeros(n_local, dtype=np.int64)
    for b in range(cand_motion.size):
        lm = cand_motion[b] - m0
        size = crit_indptr[b + 1] - crit_indptr[b]
        has[lm] = has[lm] or size > 0
        if size > max_crit[lm]:
            max_crit[lm] = size
    inv_indptr = np.zeros(n_voxels + 1, dtype=np.int64)
    for lm in range(n_local):
        if has[lm]:
            for p in range(swept_indptr[m0 + lm], swept_indptr[m0 + lm + 1]):
                inv_indptr[swept_voxels[p] + 1] += 1
    for v in range(n_voxels):
        inv_indptr[v + 1] += inv_indptr[v]
    base = swept_indptr[m0]
    n_pos = swept_indptr[m1] - base
    cand_indptr = np.zeros(n_pos + 1, dtype=np.int64)
    pos_of = np.empty(crit.size, dtype=np.int64)
    for b in range(cand_motion.size):
        m = cand_motion[b]
        for j in range(crit_indptr[b], crit_indptr[b + 1]):
            p = _position(swept_voxels, swept_indptr[m], swept_indptr[m + 1], crit[j])
            pos_of[j] = p - base
            cand_indptr[p - base + 1] += 1
    for p in range(n_pos):
        cand_indptr[p + 1] += cand_indptr[p]
    cfill = cand_indptr[:-1].copy()
    cand_list = np.empty(cand_indptr[-1], dtype=np.int64)
    for b in range(cand_motion.size):
        for j in range(crit_indptr[b], crit_indptr[b + 1]):
            cand_list[cfill[pos_of[j]]] = b
            cfill[pos_of[j]] += 1
    fill = inv_indptr[:-1].copy()
    inv_motion = np.empty(inv_indptr[-1], dtype=np.int32)
    inv_lp = np.empty(inv_indptr[-1], dtype=np.int32)
    inv_ncand = np.empty(inv_indptr[-1], dtype=np.int32)
    for lm in range(n_local):
        if has[lm]:
            for p in range(swept_indptr[m0 + lm], swept_indptr[m0 + lm + 1]):
                v = swept_voxels[p]
                inv_motion[fill[v]] = lm
                inv_lp[fill[v]] = p - swept_indptr[m0 + lm]
                inv_ncand[fill[v]] = cand_indptr[p - base + 1] - cand_indptr[p - base]
                fill[v] += 1
    # C_b as a bitset over the local swept positions of its motion
    n_words = np.empty(n_local, dtype=np.int64)
    for lm in range(n_local):
        n_words[lm] = (swept_indptr[m0 + lm + 1] - swept_indptr[m0 + lm] + 63) >> 6
    bits_off = np.zeros(cand_motion.size + 1, dtype=np.int64)
    for b in range(cand_motion.size):
        bits_off[b + 1] = bits_off[b] + n_words[cand_motion[b] - m0]
    crit_bits = np.zeros(bits_off[-1], dtype=np.uint64)
    for b in range(cand_motion.size):
        first = swept_indptr[cand_motion[b]] - base
        for j in range(crit_indptr[b], crit_indptr[b + 1]):
            lp = pos_of[j] - first
            crit_bits[bits_off[b] + (lp >> 6)] |= np.uint64(1) << np.uint64(lp & 63)
    return inv_indptr, inv_motion, inv_lp, inv_ncand, cand_indptr, cand_list, max_crit, n_words, bits_off, crit_bits


@nb.njit(cache=True, parallel=True)
def count_sdc_all_envs(
    cand_motion, m0, m1,
    swept_indptr, swept_voxels,
    crit_indptr, crit, added_indptr, added,
    env_indptr, env_voxels, n_voxels, n_blocks,
):
    """SDC-C counts of candidate bits against every environment.

    Per environment, the hits ``H = E ∩ S_m`` of every motion come from a voxel → motions
    inverted index (cost ``Σ_{v∈E} #motions(v)``). A motion is dismissed as soon as a hit
    lies in no candidate's ``C_b`` or ``|H|`` exceeds its largest ``|C_b|``; otherwise
    only the candidates of the hit voxel with the fewest candidates are checked:
    ``H ⊆ C_b`` on bitsets over the motion's swept positions, then ``E ∩ A_b = ∅`` on a
    dense environment mask.

    Parameters
    ----------
    cand_motion : int64 (B,)  motion of each candidate bit, all in ``[m0, m1)``
    swept_indptr, swept_voxels : CSR of ``S_m`` for all motions
    crit_indptr, crit, added_indptr, added : CSR of ``C_b`` / ``A_b`` per candidate
    env_indptr, env_voxels : CSR of obstacle voxels, E environments
    n_voxels : int  ``G³``
    n_blocks : int  environment blocks processed in parallel

    Returns
    -------
    int64 (B,) — environments giving SDC-C per candidate.
    """
    (inv_indptr, inv_motion, inv_lp, inv_ncand, cand_indptr, cand_list,
     max_crit, n_words, bits_off, crit_bits) = _build_indices(
        cand_motion, m0, m1, swept_indptr, swept_voxels, crit_indptr, crit, n_voxels
    )
    n_env = env_indptr.size - 1
    n_local = m1 - m0
    base = swept_indptr[m0]
    motion_first = swept_indptr[m0:m1] - base
    hit_off = np.zeros(n_local + 1, dtype=np.int64)
    for lm in range(n_local):
        hit_off[lm + 1] = hit_off[lm] + n_words[lm]
    counts = np.zeros((n_blocks, cand_motion.size), dtype=np.int64)
    for blk in nb.prange(n_blocks):
        # per-motion state in one cache line: hit count, best hit position (-1 =
        # dismissed), its candidate count, max |C_b|, bitset offset
        st = np.zeros((n_local, 8), dtype=np.int64)
        st[:, 3] = max_crit
        st[:, 4] = hit_off[:-1]
        hits = np.zeros(hit_off[-1], dtype=np.uint64)  # H as a bitset over swept positions
        touched = np.empty(n_local, dtype=np.int64)
        mask = np.zeros(n_voxels, dtype=np.bool_)
        e_lo = blk * n_env // n_blocks
        e_hi = (blk + 1) * n_env // n_blocks
        for e in range(e_lo, e_hi):
            o0, o1 = env_indptr[e], env_indptr[e + 1]
            nt = 0
            for o in range(o0, o1):
                v = env_voxels[o]
                mask[v] = True
                for j in range(inv_indptr[v], inv_indptr[v + 1]):
                    lm = inv_motion[j]
                    c = st[lm, 0]
                    st[lm, 0] = c + 1
                    if c == 0:
                        touched[nt] = lm
                        nt += 1
                        st[lm, 2] = 1 << 62
                    elif st[lm, 1] < 0:
                        continue
                    n_cand = inv_ncand[j]
                    if n_cand == 0 or c >= st[lm, 3]:
                        st[lm, 1] = -1
                        continue
                    lp = inv_lp[j]
                    if n_cand < st[lm, 2]:
                        st[lm, 1] = lp
                        st[lm, 2] = n_cand
                    hits[st[lm, 4] + (lp >> 6)] |= np.uint64(1) << np.uint64(lp & 63)
            for t in range(nt):
                lm = touched[t]
                st[lm, 0] = 0
                h0, nw = hit_off[lm], n_words[lm]
                if st[lm, 1] >= 0:
                    p = motion_first[lm] + st[lm, 1]
                    for q in range(cand_indptr[p], cand_indptr[p + 1]):
                        b = cand_list[q]
                        c0 = bits_off[b]
                        inside = True
                        for w in range(nw):
                            if hits[h0 + w] & ~crit_bits[c0 + w]:
                                inside = False
                                break
                        if not inside:
                            continue
                        clear = True
                        for j in range(added_indptr[b], added_indptr[b + 1]):
                            if mask[added[j]]:
                                clear = False
                                break
                        if clear:
                            counts[blk, b] += 1
                for w in range(nw):
                    hits[h0 + w] = 0
            for o in range(o0, o1):
                mask[env_voxels[o]] = False
    return counts.sum(axis=0)


@nb.njit(cache=True, inline="always")
def _popcount(x):
    """Set bits of a uint64 (SWAR)."""
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@nb.njit(cache=True, parallel=True)
def count_sdc_env_bitsets(
    cand_motion,
    swept_indptr, swept_voxels,
    crit_indptr, crit, added_indptr, added,
    env_indptr, env_voxels, n_voxels,
):
    """SDC-C counts of candidate bits against every environment, bit by bit.

    Every voxel gets the bitset of the environments that occupy it (``W = ⌈E/64⌉``
    words). For bit ``b`` the environments giving SDC-C are
    ``OR_{v∈C_b} env(v) & ~OR_{v∈S_m\\C_b} env(v) & ~OR_{v∈A_b} env(v)``; cost
    ``(|S_m| + |A_b|)·W`` per bit, so this suits sparse candidate sets (cef-aware
    samples), while :func:`count_sdc_all_envs` suits dense ones (exhaustive).

    Parameters and result as :func:`count_sdc_all_envs` (no motion range needed).
    """
    n_env = env_indptr.size - 1
    W = (n_env + 63) >> 6
    env_bits = np.zeros((n_voxels, W), dtype=np.uint64)
    for e in range(n_env):
        for o in range(env_indptr[e], env_indptr[e + 1]):
            env_bits[env_voxels[o], e >> 6] |= np.uint64(1) << np.uint64(e & 63)
    out = np.zeros(cand_motion.size, dtype=np.int64)
    for b in nb.prange(cand_motion.size):
        c0, c1 = crit_indptr[b], crit_indptr[b + 1]
        if c0 == c1:
            continue
        m = cand_motion[b]
        in_crit = np.zeros(W, dtype=np.uint64)
        elsewhere = np.zeros(W, dtype=np.uint64)
        c = c0
        for p in range(swept_indptr[m], swept_indptr[m + 1]):
            v = swept_voxels[p]
            if c < c1 and crit[c] == v:
                c += 1
                for w in range(W):
                    in_crit[w] |= env_bits[v, w]
            else:
                for w in range(W):
                    elsewhere[w] |= env_bits[v, w]
        for j in range(added_indptr[b], added_indptr[b + 1]):
            for w in range(W):
                elsewhere[w] |= env_bits[added[j], w]
        total = 0
        for w in range(W):
            total += _popcount(in_crit[w] & ~elsewhere[w])
        out[b] = total
    return out


# ---------------------------------------------------------------------------
# A3 / A3_scaled: SDC-C counts straight from the octree words (no C_b / A_b lists).
#
# A flip in reachable node ``p`` only changes the space inside ``p``'s cube, so
# ``S'_b = (S_m \ cube_p) ∪ D_b`` with ``D_b`` the decode of the faulty subtree of ``p``.
# With per-cube environment bitsets (every aligned Morton cube of every level, OR of its
# voxels' environment bitsets) the environments hitting a decoded cube are one lookup,
# and a fault-free subtree reached at its own cube is the cached hit set of its node.
# SDC-C set = hit(S_m) & ~hit(S_m \ cube_p) & ~hit(D_b).


@nb.njit(cache=True, inline="always")
def _morton3(x, y, z, k):
    code = np.int64(0)
    for i in range(k):
        code |= ((x >> i) & 1) << (3 * i) | ((y >> i) & 1) << (3 * i + 1) | ((z >> i) & 1) << (3 * i + 2)
    return code


@nb.njit(cache=True)
def cube_env_bitsets(env_indptr, env_voxels, k):
    """Environment bitsets of every aligned cube: ``(bits (n_cubes, W) uint64, level_off)``;
    the cube of side ``2^L`` with Morton-code origin ``c`` is row ``level_off[L] + (c >> 3L)``."""
    n_env = env_indptr.size - 1
    W = (n_env + 63) >> 6
    G = 1 << k
    level_off = np.zeros(k + 2, dtype=np.int64)
    for L in range(k + 1):
        level_off[L + 1] = level_off[L] + (np.int64(1) << (3 * (k - L)))
    bits = np.zeros((level_off[k + 1], W), dtype=np.uint64)
    mask = G - 1
    for e in range(n_env):
        word = e >> 6
        one = np.uint64(1) << np.uint64(e & 63)
        for o in range(env_indptr[e], env_indptr[e + 1]):
            v = env_voxels[o]
            bits[_morton3(v & mask, (v >> k) & mask, v >> (2 * k), k), word] |= one
    for L in range(k):
        a, b = level_off[L], level_off[L + 1]
        for i in range(level_off[L + 2] - level_off[L + 1]):
            for c in range(8):
                for w in range(W):
                    bits[b + i, w] |= bits[a + 8 * i + c, w]
    return bits, level_off


@nb.njit(cache=True, inline="always")
def _or_into(dst, src):
    for w in range(dst.size):
        dst[w] |= src[w]


@nb.njit(cache=True)
def _octree_site_counts(
    entries, sites_bits, sites_addr, out_counts, cube_bits, level_off, k, address_mask,
    ncube, parent, poct, order, inhit, acc, fh, stack,
):
    """Counts for the listed (address, bit) flips of one motion's entries (see above)."""
    n_entries = entries.size
    G = 1 << k
    # fault-free tree: cube (x, y, z, side, level) per reached entry, parent, octant
    for a in range(n_entries):
        ncube[a, 3] = 0
    ncube[0, 0], ncube[0, 1], ncube[0, 2], ncube[0, 3], ncube[0, 4] = 0, 0, 0, G, k
    parent[0] = -1
    order[0] = 0
    tail = 1
    head = 0
    while head < tail:
        a = order[head]
        head += 1
        w = np.int64(entries[a])
        h = ncube[a, 3] >> 1
        r = 0
        for o in range(8):
            if (w >> 2 * o) & 3 == 1:
                c = ((w >> 16) + r) & address_mask
                r += 1
                if h > 1 and ncube[c, 3] == 0 and c != 0:
                    ncube[c, 0] = ncube[a, 0] + (o & 1) * h
                    ncube[c, 1] = ncube[a, 1] + ((o >> 1) & 1) * h
                    ncube[c, 2] = ncube[a, 2] + ((o >> 2) & 1) * h
                    ncube[c, 3] = h
                    ncube[c, 4] = ncube[a, 4] - 1
                    parent[c] = a
                    poct[c] = o
                    order[tail] = c
                    tail += 1
    # hit set of each reached node's subtree, bottom-up
    for i in range(tail - 1, -1, -1):
        a = order[i]
        row = inhit[a]
        row[:] = 0
        w = np.int64(entries[a])
        h = ncube[a, 3] >> 1
        lev = ncube[a, 4] - 1
        r = 0
        for o in range(8):
            st = (w >> 2 * o) & 3
            if st == 0:
                continue
            if st & 2 or h == 1:
                code = _morton3(ncube[a, 0] + (o & 1) * h, ncube[a, 1] + ((o >> 1) & 1) * h, ncube[a, 2] + ((o >> 2) & 1) * h, k)
                _or_into(row, cube_bits[level_off[lev] + (code >> (3 * lev))])
            else:
                _or_into(row, inhit[((w >> 16) + r) & address_mask])
            if st == 1:
                r += 1
    hit_s = inhit[0]
    for s in range(sites_addr.size):
        p = sites_addr[s]
        if ncube[p, 3] == 0:
            out_counts[s] = 0
            continue
        # acc = hit(S_m) & ~hit(S_m \ cube_p): the other octants of every ancestor
        acc[:] = hit_s
        c = p
        while parent[c] >= 0:
            a = parent[c]
            w = np.int64(entries[a])
            h = ncube[a, 3] >> 1
            lev = ncube[a, 4] - 1
            r = 0
            for o in range(8):
                st = (w >> 2 * o) & 3
                if st == 0:
                    continue
                if o != poct[c]:
                    if st & 2 or h == 1:
                        code = _morton3(ncube[a, 0] + (o & 1) * h, ncube[a, 1] + ((o >> 1) & 1) * h, ncube[a, 2] + ((o >> 2) & 1) * h, k)
                        src = cube_bits[level_off[lev] + (code >> (3 * lev))]
                    else:
                        src = inhit[((w >> 16) + r) & address_mask]
                    for ww in range(acc.size):
                        acc[ww] &= ~src[ww]
                if st == 1:
                    r += 1
            c = a
        any_left = np.uint64(0)
        for ww in range(acc.size):
            any_left |= acc[ww]
        if any_left == 0:
            out_counts[s] = 0
            continue
        # fh = hit(D_b): decode the faulty subtree of p
        faulty = np.int64(entries[p]) ^ (np.int64(1) << sites_bits[s])
        fh[:] = 0
        stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3], stack[0, 4] = p, ncube[p, 0], ncube[p, 1], ncube[p, 2], ncube[p, 3]
        top = 1
        while top:
            top -= 1
            addr, x, y, z, side = stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3], stack[top, 4]
            if addr != p and ncube[addr, 3] == side and ncube[addr, 0] == x and ncube[addr, 1] == y and ncube[addr, 2] == z:
                _or_into(fh, inhit[addr])
                continue
            w = faulty if addr == p else np.int64(entries[addr])
            h = side >> 1
            lev = 0
            while (1 << lev) < h:
                lev += 1
            r = 0
            for o in range(8):
                st = (w >> 2 * o) & 3
                if st == 0:
                    continue
                ox, oy, oz = x + (o & 1) * h, y + ((o >> 1) & 1) * h, z + ((o >> 2) & 1) * h
                if st & 2 or h == 1:
                    code = _morton3(ox, oy, oz, k)
                    _or_into(fh, cube_bits[level_off[lev] + (code >> (3 * lev))])
                else:
                    stack[top, 0] = ((w >> 16) + r) & address_mask
                    stack[top, 1], stack[top, 2], stack[top, 3], stack[top, 4] = ox, oy, oz, h
                    top += 1
                if st == 1:
                    r += 1
        total = 0
        for ww in range(acc.size):
            total += _popcount(acc[ww] & ~fh[ww])
        out_counts[s] = total


@nb.njit(cache=True, parallel=True)
def count_sdc_octree(sites, words, word_indptr, word_bits, k, address_bits, cube_bits, level_off, n_blocks):
    """SDC-C counts of A3 / A3_scaled fault sites (global ids, ascending) against every
    environment of ``cube_bits`` (from :func:`cube_env_bitsets`); exact, same verdicts as
    the ``C_b`` / ``A_b`` kernels."""
    n = sites.size
    out = np.zeros(n, dtype=np.int64)
    if n == 0:
        return out
    W = cube_bits.shape[1]
    address_mask = (1 << address_bits) - 1
    word = sites // word_bits
    motion = np.searchsorted(word_indptr, word, side="right") - 1
    # motion boundaries within ``sites``
    n_groups = 1
    for i in range(1, n):
        if motion[i] != motion[i - 1]:
            n_groups += 1
    bounds = np.empty(n_groups + 1, dtype=np.int64)
    bounds[0] = 0
    g = 1
    for i in range(1, n):
        if motion[i] != motion[i - 1]:
            bounds[g] = i
            g += 1
    bounds[n_groups] = n
    for blk in nb.prange(n_blocks):
        g0 = blk * n_groups // n_blocks
        g1 = (blk + 1) * n_groups // n_blocks
        max_entries = 1
        for g in range(g0, g1):
            m = motion[bounds[g]]
            max_entries = max(max_entries, word_indptr[m + 1] - word_indptr[m])
        ncube = np.zeros((max_entries, 5), dtype=np.int64)
        parent = np.zeros(max_entries, dtype=np.int64)
        poct = np.zeros(max_entries, dtype=np.int64)
        order = np.zeros(max_entries, dtype=np.int64)
        inhit = np.zeros((max_entries, W), dtype=np.uint64)
        acc = np.zeros(W, dtype=np.uint64)
        fh = np.zeros(W, dtype=np.uint64)
        stack = np.zeros((8 * k + 8, 5), dtype=np.int64)
        for g in range(g0, g1):
            a, b = bounds[g], bounds[g + 1]
            m = motion[a]
            w0, w1 = word_indptr[m], word_indptr[m + 1]
            addr = word[a:b] - w0
            bits = sites[a:b] - word[a:b] * word_bits
            _octree_site_counts(
                words[w0:w1], bits, addr, out[a:b], cube_bits, level_off, k, address_mask,
                ncube[: w1 - w0], parent, poct, order, inhit[: w1 - w0], acc, fh, stack,
            )
    return out


# ---------------------------------------------------------------------------
# A1 exhaustive: environment-major. A flip of bit ``i`` of the register of ``v`` gives
# ``C_b = {v}``, ``A_b = {v ^ 2^i}`` or ∅ (when that voxel is swept), so SDC-C iff
# ``E ∩ S_m = {v}`` and ``v ^ 2^i ∉ E`` (a swept ``v ^ 2^i`` in ``E`` would be a second
# hit). Per environment only motions with exactly one hit can fault.


@nb.njit(cache=True, parallel=True)
def count_sdc_voxel_registers(sites, words, word_indptr, word_bits, m0, m1, env_indptr, env_voxels, n_voxels, n_blocks):
    """SDC-C counts of A1 fault sites (global ids, ascending, all in motions
    ``[m0, m1)``) against every environment; exact, same verdicts as the ``C_b`` /
    ``A_b`` kernels. Motions are split into ``n_blocks`` blocks (balanced by words),
    each scanning every environment through its own voxel → (motion, register) index."""
    out = np.zeros(sites.size, dtype=np.int64)
    if sites.size == 0:
        return out
    n_env = env_indptr.size - 1
    w_lo, w_hi = word_indptr[m0], word_indptr[m1]
    # sites of each word of the range
    site_ptr = np.searchsorted(sites, np.arange(w_lo, w_hi + 1) * word_bits)
    cuts = np.empty(n_blocks + 1, dtype=np.int64)
    for i in range(n_blocks + 1):
        target = w_lo + (w_hi - w_lo) * i // n_blocks
        cuts[i] = np.searchsorted(word_indptr[m0 : m1 + 1], target) + m0
    cuts[0], cuts[n_blocks] = m0, m1
    for blk in nb.prange(n_blocks):
        b0, b1 = cuts[blk], cuts[blk + 1]
        if b0 >= b1:
            continue
        # skip motions without sites
        inv_indptr = np.zeros(n_voxels + 1, dtype=np.int64)
        for m in range(b0, b1):
            if site_ptr[word_indptr[m] - w_lo] == site_ptr[word_indptr[m + 1] - w_lo]:
                continue
            for w in range(word_indptr[m], word_indptr[m + 1]):
                inv_indptr[np.int64(words[w]) + 1] += 1
        for v in range(n_voxels):
            inv_indptr[v + 1] += inv_indptr[v]
        fill = inv_indptr[:-1].copy()
        inv_motion = np.empty(inv_indptr[-1], dtype=np.int32)
        inv_word = np.empty(inv_indptr[-1], dtype=np.int64)
        for m in range(b0, b1):
            if site_ptr[word_indptr[m] - w_lo] == site_ptr[word_indptr[m + 1] - w_lo]:
                continue
            for w in range(word_indptr[m], word_indptr[m + 1]):
                v = np.int64(words[w])
                inv_motion[fill[v]] = m - b0
                inv_word[fill[v]] = w
                fill[v] += 1
        cnt = np.zeros(b1 - b0, dtype=np.int32)
        hit_word = np.zeros(b1 - b0, dtype=np.int64)
        touched = np.empty(b1 - b0, dtype=np.int64)
        mask = np.zeros(n_voxels, dtype=np.bool_)
        for e in range(n_env):
            o0, o1 = env_indptr[e], env_indptr[e + 1]
            nt = 0
            for o in range(o0, o1):
                v = env_voxels[o]
                mask[v] = True
                for j in range(inv_indptr[v], inv_indptr[v + 1]):
                    lm = inv_motion[j]
                    if cnt[lm] == 0:
                        touched[nt] = lm
                        nt += 1
                    cnt[lm] += 1
                    hit_word[lm] = inv_word[j]
            for t in range(nt):
                lm = touched[t]
                if cnt[lm] == 1:
                    w = hit_word[lm]
                    v = np.int64(words[w])
                    for s in range(site_ptr[w - w_lo], site_ptr[w - w_lo + 1]):
                        bit = sites[s] - w * word_bits
                        if not mask[v ^ (np.int64(1) << bit)]:
                            out[s] += 1
                cnt[lm] = 0
            for o in range(o0, o1):
                mask[env_voxels[o]] = False
    return out


@nb.njit(cache=True)
def greedy_upgrade_counts(f, ratio, gain, orders, targets):
    """Walk the technique upgrades of every structure in descending gain per area (as
    ``argsort(-f·ratio[j])`` over index ``j·n + w``, stable) and count, for each target
    (ascending), the upgrades per structure taken until the cumulative FIT gain
    ``Σ f[w]·gain[j]`` first reaches the target (that upgrade included).

    ``orders[j]`` are the structures sorted by ``-f·ratio[j]`` (stable); ``ratio`` is
    strictly decreasing, so a structure's upgrades come in step order and its count is
    its technique. Returns int8 ``(len(targets), n)``; the merge never builds the
    ``S·n`` arrays of a global sort (3·10⁸ entries for PUMA 761 × A1)."""
    S, n = orders.shape
    out = np.zeros((targets.size, n), dtype=np.int8)
    tech = np.zeros(n, dtype=np.int8)
    head = np.zeros(S, dtype=np.int64)
    cum = 0.0
    level = 0
    total = S * n
    taken = 0
    while level < targets.size and taken < total:
        best = -1
        best_key = 0.0
        for j in range(S):
            if head[j] < n:
                key = -(f[orders[j, head[j]]] * ratio[j])
                if best < 0 or key < best_key:  # ties: lower j first (lower global index)
                    best, best_key = j, key
        w = orders[best, head[best]]
        head[best] += 1
        cum += f[w] * gain[best]
        tech[w] += 1
        taken += 1
        while level < targets.size and cum >= targets[level]:
            out[level, :] = tech
            level += 1
    while level < targets.size:  # never reached: everything is upgraded
        out[level, :] = tech
        level += 1
    return out


@nb.njit(cache=True)
def compensated_prefix_sums(x, out):
    """``out[k] = Σ_{i<k} x[i]`` (``out`` (n + 1,) float64) by Neumaier-compensated
    summation: each entry within ``~2u·out[k]`` of the exact sum (``u`` the unit
    roundoff) for any ``n``, and made non-decreasing for non-negative ``x``."""
    s = 0.0
    c = 0.0
    out[0] = 0.0
    for i in range(x.size):
        v = x[i]
        t = s + v
        if abs(s) >= abs(v):
            c += (s - t) + v
        else:
            c += (v - t) + s
        s = t
        r = s + c
        out[i + 1] = r if r > out[i] else out[i]


@nb.njit(cache=True, inline="always")
def _plan_left(total, P, g, row, free, k):
    """FIT left from prefix sums of a plan (counts ``row`` with the free step at ``k``;
    ``P`` may stop at the last positive FIT, :class:`~cefsim.analysis.knapsack.SortedFit`)."""
    s = 0.0
    last = P.size - 1
    for j in range(row.size):
        s += P[min(k if j == free else row[j], last)] * g[j]
    return total - s


@nb.njit(cache=True)
def _first_within(total, P, g, row, free, lo, hi, target, hint):
    """Smallest ``k`` in ``[lo, hi]`` with FIT left ``≤ target`` (non-increasing in
    ``k``), else ``hi + 1``; galloping from ``hint`` (neighbouring plans' counts are close)."""
    if lo > hi:
        return hi + 1
    h = min(max(hint, lo), hi)
    if _plan_left(total, P, g, row, free, h) <= target:  # first true is in [lo, h]
        top, step = h, 1  # top: known true
        while True:
            probe = top - step
            if probe < lo:
                bottom = lo - 1
                break
            if _plan_left(total, P, g, row, free, probe) <= target:
                top, step = probe, step * 2
            else:
                bottom = probe
                break
    else:  # first true is in (h, hi + 1]
        bottom, step = h, 1  # bottom: known false
        while True:
            probe = bottom + step
            if probe > hi:
                top = hi + 1
                break
            if _plan_left(total, P, g, row, free, probe) <= target:
                top = probe
                break
            bottom, step = probe, step * 2
    while top - bottom > 1:  # bottom false (or lo − 1), top true (or hi + 1)
        mid = (bottom + top) // 2
        if _plan_left(total, P, g, row, free, mid) <= target:
            top = mid
        else:
            bottom = mid
    return top


@nb.njit(cache=True)
def core_plans(rows, free, lower, upper, P, g, w, total, target_maybe, target_sure, best_cost, best_left):
    """The SIL core search's evaluation of enumerated plans (``cefsim.analysis.knapsack``).

    ``rows`` (m, S) int64 counts per step (the free step's column ignored), the free
    step's bounds ``lower``/``upper`` (m,). Per row the least free count whose FIT left
    (from ``P``) is ``≤ target_maybe`` (possibly feasible) and ``≤ target_sure`` (surely
    feasible), ``upper + 1`` if none. Returns ``(k_maybe, k_sure, best, best_cost,
    best_left, uncertain)``: ``best`` the row of least cost, then least FIT left, then
    first, among sure plans beating ``(best_cost, best_left)`` (−1: none);
    ``uncertain`` (bool (m,)) the rows whose possibly-feasible plan costs less than the
    best sure one (and than ``best_cost``) without being sure.
    """
    m = rows.shape[0]
    k_maybe = np.empty(m, dtype=np.int64)
    k_sure = np.empty(m, dtype=np.int64)
    best = -1
    hint_m, hint_s = lower[0] if m else 0, lower[0] if m else 0
    for i in range(m):
        row = rows[i]
        km = _first_within(total, P, g, row, free, lower[i], upper[i], target_maybe, hint_m)
        ks = _first_within(total, P, g, row, free, max(km, lower[i]), upper[i], target_sure, max(hint_s, km))
        k_maybe[i], k_sure[i] = km, ks
        if km <= upper[i]:
            hint_m = km
        if ks <= upper[i]:
            hint_s = ks
            c = 0
            for j in range(row.size):
                c += w[j] * (ks if j == free else row[j])
            left = _plan_left(total, P, g, row, free, ks)
            if c < best_cost or (c == best_cost and left < best_left):
                best, best_cost, best_left = i, c, left
    uncertain = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        if k_maybe[i] <= upper[i] and k_maybe[i] < k_sure[i]:
            c = 0
            for j in range(rows.shape[1]):
                c += w[j] * (k_maybe[i] if j == free else rows[i, j])
            uncertain[i] = c < best_cost
    return k_maybe, k_sure, best, best_cost, best_left, uncertain


def blocked_sum(block_sum, n: int, leaf: int = 1 << 20) -> float:
    """``np.sum`` of an ``(n,)`` float64 expression, bit for bit, without building it:
    ``block_sum(lo, hi)`` is ``np.sum`` of its ``[lo, hi)`` slice. numpy sums a contiguous
    array pairwise, halving ``[lo, hi)`` at ``(n // 2)`` rounded down to a multiple of 8;
    summing the same tree, each leaf by ``np.sum``, gives the same float (tested). Ranges
    of ≤ 128 are numpy's unrolled base case, so a leaf is never smaller."""
    leaf = max(int(leaf), 128)
    if n <= leaf:
        return float(block_sum(0, n))

    def tree(lo: int, hi: int) -> float:
        if hi - lo <= leaf:
            return float(block_sum(lo, hi))
        half = (hi - lo) // 2
        half -= half % 8
        return tree(lo, lo + half) + tree(lo + half, hi)

    return tree(0, n)
