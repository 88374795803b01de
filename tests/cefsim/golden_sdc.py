"""Per-bit SDC-C verdicts from the golden CDM model, independent of Phase 1 and Phase 2:
every bit of every motion is flipped in the stored words and the accelerator's
``collision_vector`` answers every voxel of the grid (Algorithm 1 with all voxels as
obstacles); a bit gives SDC-C in an environment when the fault-free words detect one of
its obstacle voxels and the faulty words none."""

from __future__ import annotations

import numpy as np

from cefsim.accelerators import get_accelerator


def golden_verdicts(image, grid: int, envs) -> tuple[np.ndarray, np.ndarray]:
    """``(sites, verdicts)``: int64 (K,) fault sites with SDC-C in some environment, in
    ascending (motion, address, bit) order, and bool (K, E) their verdict per environment."""
    E, n_vox = int(envs.n_environments), grid**3
    acc, every_voxel = get_accelerator(image.accelerator), np.arange(n_vox, dtype=np.int64)
    obstacle = np.zeros((E, n_vox), dtype=np.int32)
    ip = np.asarray(envs.obstacle_indptr)
    obstacle[np.repeat(np.arange(E), np.diff(ip)), envs.obstacle_voxels] = 1
    sites, verdicts, wb = [], [], image.word_bits
    for m in range(image.n_motions):
        clean = image.motion_words(m)
        swept = acc.collision_vector(clean, grid, every_voxel)
        hits_clean = obstacle[:, swept].sum(axis=1)
        for address in range(clean.size):
            for bit in range(wb):
                faulty = clean.copy()
                faulty[address] ^= np.uint64(1) << np.uint64(bit)
                seen = acc.collision_vector(faulty, grid, every_voxel)
                lost = swept & ~seen
                if not lost.any():
                    continue  # S'_b ⊇ S_m: no environment can give SDC-C
                hits = hits_clean - obstacle[:, lost].sum(axis=1) + obstacle[:, seen & ~swept].sum(axis=1)
                verdict = (hits_clean > 0) & (hits == 0)
                if verdict.any():
                    sites.append((int(image.indptr[m]) + address) * wb + bit)
                    verdicts.append(verdict)
    return np.asarray(sites, dtype=np.int64), np.asarray(verdicts, dtype=bool).reshape(-1, E)
