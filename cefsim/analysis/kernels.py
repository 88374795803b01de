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

    Returns ``inv_indptr`` (n_voxels + 1) with ``inv_motion`` / ``inv_pos`` (local motion,
    global swept position) of every swept voxel of a motion that has candidates;
    ``cand_indptr`` (swept positions of the chunk + 1) with ``cand_list`` (candidate rows
    whose ``C_b`` holds that voxel); ``max_crit`` per local motion.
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
    fill = inv_indptr[:-1].copy()
    inv_motion = np.empty(inv_indptr[-1], dtype=np.int32)
    inv_pos = np.empty(inv_indptr[-1], dtype=np.int64)
    for lm in range(n_local):
        if has[lm]:
            for p in range(swept_indptr[m0 + lm], swept_indptr[m0 + lm + 1]):
                v = swept_voxels[p]
                inv_motion[fill[v]] = lm
                inv_pos[fill[v]] = p
                fill[v] += 1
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
    return inv_indptr, inv_motion, inv_pos, cand_indptr, cand_list, max_crit


@nb.njit(cache=True, parallel=True)
def count_sdc_all_envs(
    cand_motion, m0, m1,
    swept_indptr, swept_voxels,
    crit_indptr, crit, added_indptr, added,
    env_indptr, env_voxels, n_voxels, n_blocks,
):
    """SDC-C counts of candidate bits against every environment.

    Per environment, the hit count ``|E ∩ S_m|`` and the first hit voxel of every motion
    come from a voxel → motions inverted index (cost ``Σ_{v∈E} #motions(v)``). Only the
    candidates whose ``C_b`` contains the first hit and whose ``|C_b| ≥ |H|`` are checked
    (``|E ∩ C_b| = |H|`` with a dense environment mask, then ``E ∩ A_b = ∅``).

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
    inv_indptr, inv_motion, inv_pos, cand_indptr, cand_list, max_crit = _build_indices(
        cand_motion, m0, m1, swept_indptr, swept_voxels, crit_indptr, crit, n_voxels
    )
    n_env = env_indptr.size - 1
    n_local = m1 - m0
    base = swept_indptr[m0]
    counts = np.zeros((n_blocks, cand_motion.size), dtype=np.int64)
    for blk in nb.prange(n_blocks):
        cnt = np.zeros(n_local, dtype=np.int64)
        first = np.zeros(n_local, dtype=np.int64)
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
                    if cnt[lm] == 0:
                        touched[nt] = lm
                        nt += 1
                        first[lm] = inv_pos[j]
                    cnt[lm] += 1
            for t in range(nt):
                lm = touched[t]
                h = cnt[lm]
                cnt[lm] = 0
                if h > max_crit[lm]:
                    continue
                p = first[lm] - base
                for q in range(cand_indptr[p], cand_indptr[p + 1]):
                    b = cand_list[q]
                    c0, c1 = crit_indptr[b], crit_indptr[b + 1]
                    if c1 - c0 < h:
                        continue
                    k = 0
                    for j in range(c0, c1):
                        if mask[crit[j]]:
                            k += 1
                    if k != h:
                        continue
                    clear = True
                    for j in range(added_indptr[b], added_indptr[b + 1]):
                        if mask[added[j]]:
                            clear = False
                            break
                    if clear:
                        counts[blk, b] += 1
            for o in range(o0, o1):
                mask[env_voxels[o]] = False
    return counts.sum(axis=0)
