"""Synthetic swept spaces for accelerator tests and benchmarks (no robot needed).

A motion's swept space is a chain of 1–3 capsules (segment + radius, in voxels), like
an arm link sweeping a short arc; sizes are ~100–400 voxels at G = 32.
"""

from types import SimpleNamespace

import numpy as np


def capsule_chain(rng: np.random.Generator, grid: int) -> np.ndarray:
    """One swept space: int32 voxels, ascending, non-empty."""
    centre = np.arange(grid) + 0.5
    start = rng.uniform(0.25, 0.75, 3) * grid
    covered = np.zeros((grid, grid, grid), dtype=bool)  # indexed [z, y, x]
    for _ in range(rng.integers(1, 4)):
        direction = rng.normal(size=3)
        end = np.clip(start + direction / np.linalg.norm(direction) * rng.uniform(0.15, 0.4) * grid, 0, grid)
        radius = rng.uniform(1.0, 2.2) * grid / 32
        lo = np.maximum(np.floor(np.minimum(start, end) - radius - 1).astype(int), 0)
        hi = np.minimum(np.ceil(np.maximum(start, end) + radius + 1).astype(int), grid)
        z, y, x = np.meshgrid(*(centre[lo[i] : hi[i]] for i in (2, 1, 0)), indexing="ij")
        p = np.stack([x, y, z], axis=-1)
        seg = end - start
        t = np.clip(((p - start) @ seg) / max(seg @ seg, 1e-12), 0, 1)
        near = np.linalg.norm(p - (start + t[..., None] * seg), axis=-1) <= max(radius, 0.5)
        covered[lo[2] : hi[2], lo[1] : hi[1], lo[0] : hi[0]] |= near
        start = end
    voxels = np.flatnonzero(covered.ravel()).astype(np.int32)
    return voxels if voxels.size else np.array([rng.integers(grid**3)], dtype=np.int32)


def synthetic_motion_set(n_motions: int, grid: int, seed: int) -> SimpleNamespace:
    """A MotionSet-like object (grid, reach_m, swept_indptr, swept_voxels, n_motions)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, grid, n_motions]))
    swept = [capsule_chain(rng, grid) for _ in range(n_motions)]
    return SimpleNamespace(
        grid=grid,
        reach_m=0.9,
        n_motions=n_motions,
        swept_indptr=np.concatenate([[0], np.cumsum([s.size for s in swept])]).astype(np.int64),
        swept_voxels=np.concatenate(swept),
    )
