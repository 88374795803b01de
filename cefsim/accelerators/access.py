"""Access frequency on a density's environments and A3 CEF shares (SPEC §8).

``environment_access_counts`` replaces the old workload of :func:`.base.access_counts`
(each motion queried with its own swept space, which leaks the answer into the
ranking): every motion is queried once per environment of the density, the
environment's obstacle voxels as input, and each word counts the reads the CDM model
makes of it, following the model's documented read behaviour:

* A1, A2 (parallel compare): every register once per query → ``E`` reads per word.
* A4 (flattened octree): every word once per query → ``E`` reads per word. This follows
  the paper (§6.2: "the access-frequency for all the bits of a flattened octree is the
  same"), not the read counter of :class:`.flat.FlatOctree` (a word read only when it
  holds an obstacle voxel): with that counter the reads depend on the address alone and
  rank words by how often obstacles fall into them, which is not the paper's design.
* A3, A3_scaled: each obstacle voxel descends from the root reading one entry per level;
  it enters the node of a partial octant whenever it lies in the octant's cube, so an
  entry in use is read once per obstacle voxel (of every environment) inside its cube,
  an unused entry never. Computed from the per-voxel obstacle multiplicity summed over
  each node's cube, not by calling ``collision_vector``.

Both functions take one shard (motions ``[start, stop)``) and return per-word counts or
integer totals that merge by concatenation or addition.
"""

from __future__ import annotations

import numpy as np

from ..grid import check_grid
from .base import Image
from .octree import _node_cubes

# every word read once per query: parallel-compare registers (A1, A2), the flattened
# octree as the paper describes it (A4)
EVERY_WORD_PER_QUERY = ("A1", "A2", "A4")
OCTREES = ("A3", "A3_scaled")


def obstacle_multiplicity(env_indptr: np.ndarray, env_voxels: np.ndarray, grid: int) -> np.ndarray:
    """Environments containing each voxel (int64, shape ``(G³,)``)."""
    return np.bincount(np.asarray(env_voxels, dtype=np.int64), minlength=int(grid) ** 3).astype(np.int64)


def _address_mask(image: Image, address_bits: int | None) -> int:
    if address_bits is None:
        address_bits = image.word_bits - 16  # A3 words are 16 + a bits
    return (1 << int(address_bits)) - 1


def node_cubes(image: Image, start: int = 0, stop: int | None = None, address_bits: int | None = None) -> np.ndarray:
    """A3/A3_scaled: cube ``(x, y, z, size)`` of each entry of motions ``[start, stop)`` in
    the fault-free tree (int64, ``(n_words, 4)``), size 0 for entries not in use."""

    stop = image.n_motions if stop is None else int(stop)
    w0, w1 = int(image.indptr[start]), int(image.indptr[stop])
    return _node_cubes(
        np.ascontiguousarray(image.words[w0:w1]), np.asarray(image.indptr[start : stop + 1] - w0, dtype=np.int64),
        int(image.grid), _address_mask(image, address_bits),
    )


def _cube_sums(mult: np.ndarray, cubes: np.ndarray, grid: int) -> np.ndarray:
    """Σ of ``mult`` over each cube (int64 per row of ``cubes``; 0 for size 0), by a 3-D
    summed-area table."""
    g = int(grid)
    table = np.zeros((g + 1, g + 1, g + 1), dtype=np.int64)  # [z, y, x]
    table[1:, 1:, 1:] = mult.reshape(g, g, g).cumsum(0).cumsum(1).cumsum(2)
    x, y, z, s = cubes.T
    X, Y, Z = x + s, y + s, z + s
    total = (table[Z, Y, X] - table[z, Y, X] - table[Z, y, X] - table[Z, Y, x]
             + table[z, y, X] + table[z, Y, x] + table[Z, y, x] - table[z, y, x])
    return np.where(s > 0, total, 0)


def environment_access_counts(
    image: Image, envs, start: int = 0, stop: int | None = None, address_bits: int | None = None
) -> np.ndarray:
    """Reads of every word of motions ``[start, stop)`` over one query per environment.

    Parameters
    ----------
    image : Image
    envs : EnvironmentSet-like
        ``obstacle_indptr`` (int64, E + 1) and ``obstacle_voxels`` (int32).
    start, stop : int
        Motion range (a shard).
    address_bits : int, optional
        A3 address width ``a`` (default: the image's ``word_bits − 16``).

    Returns
    -------
    int64, shape ``(indptr[stop] − indptr[start],)`` — aligned with those words; where a
    query reads every word (A1, A2, A4) a read-only broadcast of ``E`` (no per-word memory).
    """
    stop = image.n_motions if stop is None else int(stop)
    w0, w1 = int(image.indptr[start]), int(image.indptr[stop])
    ip = np.asarray(envs.obstacle_indptr, dtype=np.int64)
    voxels = np.asarray(envs.obstacle_voxels)
    n_env = ip.size - 1
    check_grid(image.grid)
    grid = int(image.grid)
    if image.accelerator in EVERY_WORD_PER_QUERY:
        return np.broadcast_to(np.int64(n_env), (w1 - w0,))
    if image.accelerator in OCTREES:
        return _cube_sums(obstacle_multiplicity(ip, voxels, grid), node_cubes(image, start, stop, address_bits), grid)
    raise ValueError(f"no access model for {image.accelerator}")


def cef_share_counts(phase1, image: Image, above: tuple[int, ...] = (6, 10), address_bits: int | None = None) -> dict:
    """A3/A3_scaled CEF shares of one Phase-1 shard, as mergeable integer counts.

    Returns ``{bits_all, bits_in_use, entries_all, entries_in_use, above: {t:
    {all, in_use}}}``: ``bits_all`` every bit of the shard's ``2^a`` entries per motion,
    ``bits_in_use`` those of the entries the fault-free tree reaches; ``above[t]`` the
    bits with CEF > t (all of them lie in entries in use: an unused entry is never read).
    Shares are ``above[t][...] / bits_...``; shards merge by adding every count.
    """
    lo, hi = int(phase1.motions[0]), int(phase1.motions[1])
    w0 = int(image.indptr[lo])
    in_use = node_cubes(image, lo, hi, address_bits)[:, 3] > 0
    wb = int(image.word_bits)
    cef = np.asarray(phase1.cef)
    word = np.asarray(phase1.site, dtype=np.int64) // wb - w0
    used_row = in_use[word] if word.size else np.zeros(0, dtype=bool)
    return {
        "bits_all": int(in_use.size) * wb,
        "bits_in_use": int(np.count_nonzero(in_use)) * wb,
        "entries_all": int(in_use.size),
        "entries_in_use": int(np.count_nonzero(in_use)),
        "above": {int(t): {"all": int(np.count_nonzero(cef > t)), "in_use": int(np.count_nonzero((cef > t) & used_row))}
                  for t in above},
    }


def merge_share_counts(parts: list[dict]) -> dict:
    """Sum :func:`cef_share_counts` of shards; adds ``share`` ``{t: {all, in_use}}`` fractions."""
    keys = ("bits_all", "bits_in_use", "entries_all", "entries_in_use")
    out = {k: sum(p[k] for p in parts) for k in keys}
    thresholds = sorted({t for p in parts for t in p["above"]})
    out["above"] = {t: {s: sum(p["above"][t][s] for p in parts) for s in ("all", "in_use")} for t in thresholds}
    out["share"] = {
        t: {"all": out["above"][t]["all"] / out["bits_all"] if out["bits_all"] else 0.0,
            "in_use": out["above"][t]["in_use"] / out["bits_in_use"] if out["bits_in_use"] else 0.0}
        for t in thresholds
    }
    return out
