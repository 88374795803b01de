"""Phase 2: SDC-C probability in three modes (SPEC §6, paper §4.1).

* ``plan_phase2`` fixes, deterministically, what is measured: the sampled fault sites per
  CEF group (``cef-aware``), the (site, environment) pairs (``uniform``) or nothing
  (``exhaustive``: every fault site with ``C_b ≠ ∅`` from Phase 1, every environment).
* ``run_phase2_shard`` measures the plan for the motions ``[start, stop)``; shards merge
  with :meth:`Phase2Counts.merge` into integer counts independent of the sharding.
* ``estimate`` turns counts into the SPEC §11 density entry with intervals, FIT and SIL.

A bit whose critical space is empty can never give SDC-C (``S'_b ⊇ S_m``), so exhaustive
mode enumerates only Phase-1 rows and counts every other (bit, environment) as measured
with no SDC-C; the FI-run count still charges every bit against every environment.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

from ..archive import NpzRecord, array
from ..errors import require
from .fit import fit_summary
from .kernels import (
    count_sdc_all_envs,
    count_sdc_env_bitsets,
    count_sdc_octree,
    count_sdc_voxel_registers,
    cube_env_bitsets,
    pair_sdc,
)
from .sampling import group_sample_sizes, leveugle_n, sample_without_replacement, stream_rng
from .stats import INTERVAL_METHOD, clopper_pearson, effective_size, mover_interval, wilson_interval
from dataclasses import replace
from ..accelerators import accelerator_of
from ..phase1 import as_parts, fault_effects
from .sequential import CefGroups, CefRounds, GroupTally, RoundConfig, UniformRounds, fi_run_counts, group_intervals, margin_report, next_round, next_uniform_round, round_positions, uniform_margin_report, uniform_pairs
from .stats import DESIGN_INTERVAL_METHOD, interval_margin

MODES = ("cef-aware", "uniform", "exhaustive")
# Candidate bits per kernel call; bounds the memory of fault effects and indices.
MAX_CANDIDATES_PER_CHUNK = 4_000_000
# Accelerators whose cef-aware / exhaustive counts come from the octree words directly.
OCTREE_ACCELERATORS = ("A3", "A3_scaled")
# Work blocks of the octree kernel (load balance across threads).
OCTREE_BLOCKS = 256
# Motion blocks of the A1 exhaustive kernel (each scans every environment).
VOXEL_BLOCKS = 8
# Rows per step of the per-group sums.
GROUP_CHUNK = 1 << 22


@dataclass(frozen=True, eq=False)
class Phase2Plan(NpzRecord):
    """What Phase 2 measures for one density.

    Attributes
    ----------
    mode, label : str
        Phase-2 mode and density label.
    fault_sites, word_bits, n_environments : int
    confidence, error_margin : float
    group_cef, group_bits, group_target : int64 (H,)
        CEF value, bits ``N_h`` and bits to measure ``M_h`` of each CEF group (ascending
        CEF, zero group included). ``M_h = N_h`` for exhaustive, 0 for uniform; for the
        CEF-0 group of cef-aware, ``M_0`` is sized for (and drawn from) its bits with
        ``C_b ≠ ∅`` only.
    sites : int64 (S,)
        Measured fault sites, ascending: the cef-aware sample or, for exhaustive, every
        Phase-1 row (each against every environment), or the site of each uniform pair.
    pair_env : int64 (S,) or (0,)
        Environment of each uniform pair (pairs ascending by ``site·E + env``).
    positions : int64 (P,) or (0,)
        cef-aware rounds after the first: the drawn member positions of each group
        (group ``h``'s ``group_target[h]`` positions, groups in order, each ascending),
        which each shard maps to its own sites (:func:`plan_sites`) — deciding a round
        then reads no Phase-1 part; ``sites`` is empty.
    """

    mode: str
    label: str
    fault_sites: int
    word_bits: int
    n_environments: int
    confidence: float
    error_margin: float
    group_cef: np.ndarray = array(np.int64)
    group_bits: np.ndarray = array(np.int64)
    group_target: np.ndarray = array(np.int64)
    sites: np.ndarray = array(np.int64)
    pair_env: np.ndarray = array(np.int64)
    positions: np.ndarray = array(np.int64, default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def deferred(self) -> bool:
        """Sites left to the shards (``positions`` drawn, ``sites`` empty)."""
        return self.positions.size > 0


def plan_sites(plan: Phase2Plan, phase1, image, lo_site: int, hi_site: int) -> np.ndarray:
    """The plan's measured sites in ``[lo_site, hi_site)``, ascending (a deferred plan's
    positions mapped through the Phase-1 parts overlapping the range only)."""
    if not plan.deferred:
        sites = np.asarray(plan.sites, dtype=np.int64)
        lo, hi = np.searchsorted(sites, [lo_site, hi_site])
        return sites[lo:hi]
    require(phase1 is not None, "phase1", "a deferred plan's sites are mapped from Phase 1", "the Phase 1 result")
    split = np.cumsum(np.asarray(plan.group_target, dtype=np.int64))[:-1]
    return _sites_at_positions(_as_parts(phase1, image), plan.group_cef, np.split(plan.positions, split),
                               lo_site, hi_site)


@dataclass(frozen=True, eq=False)
class Phase2Counts(NpzRecord):
    """Integer Phase-2 measurements, one row per measured fault site.

    Attributes
    ----------
    site : int64 (R,)  ascending fault-site ids
    n_eval : int64 (R,)  environments evaluated for the site
    sdc : int64 (R,)  of those, environments giving SDC-C
    """

    site: np.ndarray = array(np.int64)
    n_eval: np.ndarray = array(np.int64)
    sdc: np.ndarray = array(np.int64)

    @classmethod
    def merge(cls, parts: list["Phase2Counts"]) -> "Phase2Counts":
        """Concatenate shard results (any order; rows are re-sorted by site)."""
        site = np.concatenate([p.site for p in parts]) if parts else np.zeros(0, np.int64)
        order = np.argsort(site, kind="stable")
        site = site[order]
        require(bool(np.all(np.diff(site) > 0)), "parts", "shards overlap", "disjoint motion ranges")
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])[order] if parts else site.copy()
        return cls(site=site, n_eval=cat("n_eval"), sdc=cat("sdc"))


def site_motion(indptr: np.ndarray, word_bits: int, sites: np.ndarray) -> np.ndarray:
    """Motion of each fault site (int64, shape of ``sites``), from the image's word CSR."""
    return np.searchsorted(indptr, np.asarray(sites, dtype=np.int64) // word_bits, side="right") - 1


def plan_phase2(
    mode: str,
    phase1,
    image,
    n_environments: int,
    *,
    seed: int | np.random.SeedSequence,
    label: str = "",
    confidence: float = 0.95,
    error_margin: float = 0.025,
    M: int | None = None,
    expected_p: float | None = None,
    m_policy: str = "per-group",
) -> Phase2Plan:
    """Deterministic Phase-2 plan for one density.

    Parameters
    ----------
    mode : {"cef-aware", "uniform", "exhaustive"}
    phase1 : Phase1Result
        Its ``cef_groups()`` define the strata.
    image : Image
        The accelerator image Phase 1 ran on (checked against ``phase1.fault_sites``).
    n_environments : int
        Environments of the density.
    seed : int or numpy.random.SeedSequence
        The density's sampling seed; with ``label`` it names the random streams
        ``stream_rng(seed, "phase2", mode, label, "cef=<v>")`` (one per CEF group, so a
        group's sample does not depend on the others') and
        ``stream_rng(seed, "phase2", "uniform", label)``.
    label : str
        Density label (part of the stream names; may be empty when ``seed`` already
        identifies the density).
    M : int, optional
        Bits per CEF group (cef-aware); ``None`` = Leveugle per ``m_policy``.
    expected_p : float, optional
        Pilot estimate of the proportion for Leveugle; ``None`` = 0.5.
    """
    require(mode in MODES, "mode", f"{mode!r} is unknown", " | ".join(MODES))
    require(n_environments >= 1, "environments.count", f"{n_environments} environments", ">= 1")
    require(
        phase1.fault_sites == image.indptr[-1] * image.word_bits,
        "phase1",
        "Phase 1 result does not belong to this image",
        "the image Phase 1 ran on",
    )
    p = 0.5 if expected_p is None else float(expected_p)
    parts = _as_parts(phase1, image)
    cef, bits = parts.cef_groups()
    empty = np.zeros(0, dtype=np.int64)
    common = dict(
        mode=mode, label=str(label), fault_sites=int(phase1.fault_sites),
        word_bits=int(image.word_bits), n_environments=int(n_environments),
        confidence=float(confidence), error_margin=float(error_margin),
        group_cef=cef, group_bits=bits,
    )
    if mode == "exhaustive":
        # every Phase-1 row against every environment: the shards read the rows themselves
        return Phase2Plan(**common, group_target=bits.copy(), sites=empty, pair_env=empty)
    if mode == "uniform":
        population = int(phase1.fault_sites) * int(n_environments)
        n = min(population, math.ceil(leveugle_n(population, confidence, error_margin, p)))
        ids = sample_without_replacement(stream_rng(seed, "phase2", "uniform", label), population, n)
        return Phase2Plan(
            **common, group_target=np.zeros_like(bits),
            sites=ids // n_environments, pair_env=ids % n_environments,
        )
    # The CEF-0 group is sampled among its bits with C_b ≠ ∅ (its Phase-1 rows): the
    # others provably never give SDC-C (see zero_group_estimate).
    uncertain = bits.copy()
    uncertain[cef == 0] = int(parts.summary.cef_rows[0])
    target = group_sample_sizes(
        cef, uncertain, confidence=confidence, error_margin=error_margin, M=M, expected_p=p, m_policy=m_policy
    )
    # Positions in each group (its members in site order) from the group's own stream;
    # ``choice(N_h, M_h)`` draws the same indices as ``choice(members, M_h)``.
    positions = []
    for value, size, population in zip(cef.tolist(), target.tolist(), uncertain.tolist()):
        rng = stream_rng(seed, "phase2", mode, label, f"cef={value}")
        positions.append(np.sort(rng.choice(population, size=size, replace=False)).astype(np.int64))
    sites = _sites_at_positions(parts, cef, positions)
    return Phase2Plan(**common, group_target=target, sites=sites, pair_env=empty)


def _as_parts(phase1, image):

    return as_parts(phase1, image)


def _sites_at_positions(parts, cef: np.ndarray, positions: list[np.ndarray], lo_site: int = 0,
                        hi_site: int | None = None) -> np.ndarray:
    """Fault sites of the given member positions of each CEF group (group ``h``'s members:
    its Phase-1 rows in site order), ascending; only those in ``[lo_site, hi_site)``,
    reading only the parts that overlap it (where the others' members are is known from
    the part summaries)."""
    hi_site = parts.fault_sites if hi_site is None else int(hi_site)
    cef_index = {int(v): h for h, v in enumerate(cef.tolist())}
    seen = np.zeros(cef.size, dtype=np.int64)  # members of each group in earlier parts
    chosen = [np.zeros(0, np.int64)]
    for i, summary in enumerate(parts.summaries):
        rows = summary.cef_rows
        here = np.zeros(cef.size, dtype=np.int64)
        for value in np.flatnonzero(rows).tolist():
            here[cef_index[value]] = rows[value]
        lo = [int(np.searchsorted(pos, a)) for pos, a in zip(positions, seen)]
        hi = [int(np.searchsorted(pos, a)) for pos, a in zip(positions, seen + here)]
        a_site, b_site = parts.bounds[i]
        if a_site < hi_site and b_site > lo_site and any(b > a for a, b in zip(lo, hi)):
            part = parts.part(i)
            row_cef = np.asarray(part.cef)
            by_cef = np.argsort(row_cef, kind="stable")  # members of each group, site order
            starts = np.searchsorted(row_cef[by_cef], cef)
            for h, (a, b) in enumerate(zip(lo, hi)):
                if b > a:
                    local = positions[h][a:b] - seen[h]
                    chosen.append(np.asarray(part.site, dtype=np.int64)[by_cef[starts[h] + local]])
        seen += here
    sites = np.sort(np.concatenate(chosen))
    return sites[(sites >= lo_site) & (sites < hi_site)]


def _effect_csr(effects) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(crit_indptr, crit, added_indptr, added)`` of a Phase-1 ``FaultEffects``."""
    return (
        np.asarray(effects.critical_indptr, dtype=np.int64),
        np.asarray(effects.critical_voxels, dtype=np.int32),
        np.asarray(effects.added_indptr, dtype=np.int64),
        np.asarray(effects.added_voxels, dtype=np.int32),
    )


def _chunks(motion: np.ndarray, start: int, stop: int, limit: int) -> list[tuple[int, int, int, int]]:
    """Split ascending per-site motions into ``(m0, m1, lo, hi)`` motion ranges holding at
    most ``limit`` sites each (a motion is never split)."""
    bounds = np.searchsorted(motion, np.arange(start, stop + 1))
    out, m0 = [], start
    while m0 < stop:
        m1 = int(np.searchsorted(bounds, bounds[m0 - start] + limit, side="right")) - 1 + start
        m1 = min(stop, max(m1, m0 + 1))
        out.append((m0, m1, int(bounds[m0 - start]), int(bounds[m1 - start])))
        m0 = m1
    return out


def _every_env(n: int, n_environments: int) -> np.ndarray:
    """``n_eval`` of sites measured against every environment: a read-only broadcast
    (no memory for the ~10⁸ rows of A1 exhaustive)."""
    return np.broadcast_to(np.int64(n_environments), (n,))


def prefer_env_bitsets(cand_motion: np.ndarray, density: float) -> bool:
    """Pick the SDC-C kernel (both exact): per motion, the environment pass costs about
    ``4·density·|S_m|·E`` operations whatever its candidate count ``k``, the
    environment-bitset kernel ``k·|S_m|·E/64``; so bitsets win when ``k < 256·density``
    (constants measured on the paper-scale jaco2 set)."""
    if cand_motion.size == 0:
        return True
    k = cand_motion.size / np.unique(cand_motion).size
    return bool(k < 256.0 * density)


def run_phase2_shard(
    plan: Phase2Plan, image, motion_set, envs, start: int = 0, stop: int | None = None, phase1=None
) -> Phase2Counts:
    """Measure ``plan`` for the motions ``[start, stop)``.

    Parameters
    ----------
    plan : Phase2Plan
    image : Image
    motion_set : MotionSet
        ``swept_indptr`` / ``swept_voxels`` give ``S_m``.
    envs : EnvironmentSet
        ``obstacle_indptr`` / ``obstacle_voxels``; ``n_environments`` must match the plan.
    start, stop : int
        Motion range of the shard.
    phase1 : Phase1Result or Phase1Parts
        Exhaustive mode: its rows in the range are the sites measured; a deferred
        cef-aware plan: the parts its positions are mapped through.

    Returns
    -------
    Phase2Counts
        One row per measured site in the range (exhaustive: one per Phase-1 row).
    """

    stop = motion_set.n_motions if stop is None else int(stop)
    require(envs.n_environments == plan.n_environments, "envs", "environment count differs from the plan", f"{plan.n_environments}")
    lo_site = int(image.indptr[start]) * plan.word_bits
    hi_site = int(image.indptr[stop]) * plan.word_bits
    if plan.mode == "exhaustive":
        require(phase1 is not None, "phase1", "exhaustive Phase 2 measures the Phase-1 rows", "the Phase 1 result")
        sites = np.asarray(_as_parts(phase1, image).rows_between(lo_site, hi_site).site, dtype=np.int64)
        lo = hi = 0
    else:
        sites = np.asarray(plan.sites, dtype=np.int64)
        lo, hi = np.searchsorted(sites, [lo_site, hi_site])
        sites = plan_sites(plan, phase1, image, lo_site, hi_site) if plan.deferred else sites[lo:hi]
    swept_indptr = np.asarray(motion_set.swept_indptr, dtype=np.int64)
    swept_voxels = np.asarray(motion_set.swept_voxels, dtype=np.int32)
    env_indptr = np.asarray(envs.obstacle_indptr, dtype=np.int64)
    env_voxels = np.asarray(envs.obstacle_voxels, dtype=np.int32)
    n_voxels = int(motion_set.grid) ** 3
    if plan.mode != "uniform" and image.accelerator in OCTREE_ACCELERATORS:
        # straight from the octree words: no C_b / A_b lists (A_b of upper nodes is huge)

        k = int(motion_set.grid).bit_length() - 1
        cube_bits, level_off = cube_env_bitsets(env_indptr, env_voxels, k)
        sdc = count_sdc_octree(
            sites, np.asarray(image.words, dtype=np.uint64), np.asarray(image.indptr, dtype=np.int64), plan.word_bits,
            k, accelerator_of(image).address_bits, cube_bits, level_off, OCTREE_BLOCKS,
        )
        return Phase2Counts(site=sites, n_eval=_every_env(sites.size, plan.n_environments), sdc=sdc)
    if image.accelerator == "A1" and plan.mode == "exhaustive":
        # environment-major: only motions hit by exactly one obstacle voxel can fault
        sdc = count_sdc_voxel_registers(
            sites, np.asarray(image.words, dtype=np.uint64), np.asarray(image.indptr, dtype=np.int64), plan.word_bits,
            start, stop, env_indptr, env_voxels, n_voxels, VOXEL_BLOCKS,
        )
        return Phase2Counts(site=sites, n_eval=_every_env(sites.size, plan.n_environments), sdc=sdc)
    motion = site_motion(image.indptr, plan.word_bits, sites)
    if plan.mode == "uniform":
        pair_env = np.asarray(plan.pair_env[lo:hi], dtype=np.int64)
        uniq, row = np.unique(sites, return_inverse=True)
        effects = _effect_csr(fault_effects(image, motion_set, uniq))
        verdict = pair_sdc(motion, row.astype(np.int64), pair_env, swept_indptr, swept_voxels, *effects, env_indptr, env_voxels)
        return Phase2Counts(
            site=uniq, n_eval=np.bincount(row, minlength=uniq.size).astype(np.int64),
            sdc=np.bincount(row, weights=verdict, minlength=uniq.size).astype(np.int64),
        )
    sdc = np.zeros(sites.size, dtype=np.int64)
    n_blocks = max(1, min(os.cpu_count() or 1, plan.n_environments))
    density = env_voxels.size / max(plan.n_environments, 1) / n_voxels
    for m0, m1, a, b in _chunks(motion, start, stop, MAX_CANDIDATES_PER_CHUNK):
        if a == b:
            continue
        effects = _effect_csr(fault_effects(image, motion_set, sites[a:b]))
        if prefer_env_bitsets(motion[a:b], density):
            sdc[a:b] = count_sdc_env_bitsets(motion[a:b], swept_indptr, swept_voxels, *effects, env_indptr, env_voxels, n_voxels)
        else:
            sdc[a:b] = count_sdc_all_envs(
                motion[a:b], m0, m1, swept_indptr, swept_voxels, *effects, env_indptr, env_voxels, n_voxels, n_blocks,
            )
    return Phase2Counts(site=sites, n_eval=_every_env(sites.size, plan.n_environments), sdc=sdc)


class Phase2Parts:
    """One density's Phase-2 counts kept as parts (contiguous site ranges, ascending),
    each loaded only when needed (an exhaustive A1 campaign measures ~10⁸ sites).

    Parameters
    ----------
    bounds : [(lo_site, hi_site)]  the site range each part measured
    load : callable(i) -> Phase2Counts
    """

    def __init__(self, bounds, load):
        self.bounds = [(int(a), int(b)) for a, b in bounds]
        self._load = load
        self._last = None

    @classmethod
    def of(cls, parts, bounds) -> "Phase2Parts":
        parts = list(parts)
        return cls(bounds, parts.__getitem__)

    def __len__(self) -> int:
        return len(self.bounds)

    def __iter__(self):
        return (self.part(i) for i in range(len(self)))

    def part(self, i: int) -> Phase2Counts:
        if self._last is None or self._last[0] != i:
            self._last = None
            self._last = (i, self._load(i))
        return self._last[1]

    def rows_between(self, lo_site: int, hi_site: int) -> Phase2Counts:
        """Counts of the sites ``lo_site ≤ site < hi_site``."""
        pieces = []
        for i, (a, b) in enumerate(self.bounds):
            if a < hi_site and b > lo_site:
                c = self.part(i)
                x, y = np.searchsorted(c.site, [lo_site, hi_site])
                pieces.append(Phase2Counts(c.site[x:y], c.n_eval[x:y], c.sdc[x:y]))
        if len(pieces) == 1:
            return pieces[0]
        cat = lambda name: np.concatenate([np.zeros(0, np.int64)] + [np.asarray(getattr(p, name)) for p in pieces])
        site, n_eval, sdc = cat("site"), cat("n_eval"), cat("sdc")
        if site.size and not np.all(np.diff(site) > 0):
            # parts of different rounds overlap in site range: sites ascending, and a site
            # measured in two rounds (uniform pairs of other environments) is one row
            order = np.argsort(site, kind="stable")
            site, n_eval, sdc = site[order], n_eval[order], sdc[order]
            first = np.flatnonzero(np.r_[True, np.diff(site) > 0])
            site = site[first]
            n_eval = np.add.reduceat(n_eval, first).astype(np.int64)
            sdc = np.add.reduceat(sdc, first).astype(np.int64)
        return Phase2Counts(site, n_eval, sdc)


def as_counts_parts(counts, fault_sites: int) -> Phase2Parts:
    """``counts`` as :class:`Phase2Parts` (merged counts become one part)."""
    return counts if isinstance(counts, Phase2Parts) else Phase2Parts.of([counts], [(0, int(fault_sites))])


def site_cef(phase1, sites: np.ndarray) -> np.ndarray:
    """CEF of each fault site (int64); sites without a Phase-1 row have CEF 0."""
    row_site = np.asarray(phase1.site, dtype=np.int64)
    sites = np.asarray(sites, dtype=np.int64)
    if row_site.size == 0:
        return np.zeros(sites.size, dtype=np.int64)
    pos = np.minimum(np.searchsorted(row_site, sites), row_site.size - 1)
    return np.where(row_site[pos] == sites, np.asarray(phase1.cef)[pos].astype(np.int64), 0)


@dataclass(frozen=True)
class Phase2Tally:
    """What the estimates need of one density's counts, summed over site ranges (all
    integers, so the order of the ranges does not matter).

    Attributes
    ----------
    sampled, runs, sdc : int64 (H,)  per CEF group: measured bits (pairs for uniform),
        environments evaluated, SDC-C
    zero_rows, zero_measured, zero_sdc, zero_eval : int  the CEF-0 group's Phase-1 rows
        (``C_b ≠ ∅``), and the measured ones' sites, SDC-C and evaluations
    n_eval, sdc_total : int  over every measured site
    sdc_sq : int64 (H,)  per CEF group: Σ over the measured sites of (SDC-C count)²
        (cef-aware: the design-effect interval of a relative margin; zeros otherwise)
    """

    sampled: np.ndarray
    runs: np.ndarray
    sdc: np.ndarray
    zero_rows: int
    zero_measured: int
    zero_sdc: int
    zero_eval: int
    n_eval: int
    sdc_total: int
    sdc_sq: np.ndarray

    @classmethod
    def of(cls, plan: Phase2Plan, phase1, counts: Phase2Counts) -> "Phase2Tally":
        """Tally of ``counts`` with the Phase-1 rows of the same site range."""
        H = plan.group_cef.size
        sampled, runs, sdc, sdc_sq = (np.zeros(H, dtype=np.int64) for _ in range(4))
        # in chunks: A1 exhaustive has ~10⁸ rows, whose temporaries would cost GiBs
        for a in range(0, counts.site.size, GROUP_CHUNK):
            part = slice(a, a + GROUP_CHUNK)
            g = np.searchsorted(plan.group_cef, site_cef(phase1, counts.site[part]))
            n_eval = np.asarray(counts.n_eval[part], dtype=np.int64)
            sampled += np.bincount(g, weights=n_eval if plan.mode == "uniform" else None, minlength=H).astype(np.int64)
            runs += np.bincount(g, weights=n_eval, minlength=H).astype(np.int64)
            sdc += np.bincount(g, weights=counts.sdc[part], minlength=H).astype(np.int64)
            if plan.mode == "cef-aware":  # exact integers (few sampled rows)
                np.add.at(sdc_sq, g, np.asarray(counts.sdc[part], dtype=np.int64) ** 2)
        zero_rows = np.asarray(phase1.site, dtype=np.int64)[np.asarray(phase1.cef) == 0]
        measured = np.isin(counts.site, zero_rows, assume_unique=True)
        return cls(sampled, runs, sdc, int(zero_rows.size), int(measured.sum()),
                   int(np.asarray(counts.sdc)[measured].sum()), int(np.asarray(counts.n_eval)[measured].sum()),
                   int(np.asarray(counts.n_eval).sum()), int(np.asarray(counts.sdc).sum()), sdc_sq)

    def members(self) -> dict[str, np.ndarray]:
        """Its fields as npz members ``tally_<field>`` (stored beside a shard's counts)."""
        return {f"tally_{f.name}": np.asarray(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_members(cls, data: bytes) -> "Phase2Tally | None":
        """The tally stored with :meth:`members` in an npz, or ``None`` if it has none."""
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            if f"tally_{fields(cls)[0].name}" not in z.files:
                return None
            values = {f.name: z[f"tally_{f.name}"] for f in fields(cls)}
        return cls(**{k: (int(v) if v.ndim == 0 else v) for k, v in values.items()})

    def __add__(self, other: "Phase2Tally") -> "Phase2Tally":
        return Phase2Tally(*(a + b for a, b in zip(
            (getattr(self, f.name) for f in fields(self)), (getattr(other, f.name) for f in fields(other)))))


def density_tally(plan: Phase2Plan, summed: Callable[[], "Phase2Tally | None"], phase1, image,
                  rounds: int) -> "Phase2Tally | None":
    """:func:`tally` of a whole density from ``summed()``, the sum of its shards' tallies
    over every round (each stored beside its counts), without reading the parts — where
    that sum is the tally: cef-aware rounds measure disjoint sites (each continues its groups'
    permutations) and a single round is disjoint by its shards, so every field adds up
    but ``zero_rows``, which each round counts again and is the Phase-1 summary's. Uniform
    rounds may measure a site twice (its pairs with other environments), which the tally
    counts as one row: ``None`` then (and for exhaustive plans, which store no tallies)."""
    if plan.mode == "exhaustive" or (plan.mode == "uniform" and rounds > 1):
        return None
    total = summed()
    if total is None:
        return None

    return replace(total, zero_rows=int(_as_parts(phase1, image).summary.cef_rows[0]))


def tally(plan: Phase2Plan, phase1, counts, image) -> Phase2Tally:
    """:class:`Phase2Tally` of a whole density, read range by range (``phase1``:
    Phase1Result or Phase1Parts; ``counts``: Phase2Counts or Phase2Parts)."""
    parts = _as_parts(phase1, image)
    counts = as_counts_parts(counts, plan.fault_sites)
    # Disjoint ranges (the counts' own, or Phase 1's when rounds overlap) so that every
    # Phase-1 row and every measured site is counted once.
    bounds = counts.bounds
    if any(b[0] < a[1] for a, b in zip(bounds, bounds[1:])):
        bounds = parts.bounds
    total = None
    for lo, hi in bounds:
        t = Phase2Tally.of(plan, parts.rows_between(lo, hi), counts.rows_between(lo, hi))
        total = t if total is None else total + t
    return total


@dataclass(frozen=True)
class GroupEstimates:
    """Per-CEF-group SDC-C estimates (arrays of shape (H,), ascending CEF).

    ``sampled`` counts measured bits (cef-aware, exhaustive) or pairs (uniform);
    ``p_sdc`` is NaN for a uniform group that no pair fell into.
    """

    cef: np.ndarray
    bits: np.ndarray
    sampled: np.ndarray
    sdc: np.ndarray
    p_sdc: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray


def group_estimates(plan: Phase2Plan, phase1=None, counts=None, *, image=None, totals: Phase2Tally | None = None) -> GroupEstimates:
    """Per-group SDC-C probability and interval (rules in :mod:`cefsim.analysis.stats`),
    from ``totals`` or from a merged ``phase1`` and ``counts`` (parts need ``image``)."""
    if totals is None:
        totals = tally(plan, phase1, counts, image) if image is not None else Phase2Tally.of(plan, phase1, counts)
    sampled, runs, sdc = totals.sampled, totals.runs.astype(np.float64), totals.sdc
    E = plan.n_environments
    if plan.mode == "exhaustive":
        # A group without bits (the CEF-0 group when every bit has CEF > 0) weighs nothing
        # in Eq. 1: its p is 0, not 0/0.
        with np.errstate(invalid="ignore", divide="ignore"):
            p = np.where(plan.group_bits > 0, sdc / np.maximum(plan.group_bits * float(E), 1.0), 0.0)
        return GroupEstimates(plan.group_cef, plan.group_bits, plan.group_bits.copy(), sdc, p, p.copy(), p.copy())
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(runs > 0, sdc / np.maximum(runs, 1), np.nan)
    if plan.mode == "uniform":
        low, high = clopper_pearson(sdc, np.maximum(sampled, 1), plan.confidence)
    else:
        n_eff = effective_size(np.maximum(sampled, 1), plan.group_bits)
        low, high = wilson_interval(np.nan_to_num(p), n_eff, plan.confidence)
    low = np.where(sampled > 0, low, np.nan)
    high = np.where(sampled > 0, high, np.nan)
    if plan.mode == "cef-aware" and plan.group_cef.size and plan.group_cef[0] == 0:
        p[0], low[0], high[0] = zero_group_estimate(plan, totals)
    return GroupEstimates(plan.group_cef, plan.group_bits, sampled, sdc, p, low, high)


def zero_group_estimate(plan: Phase2Plan, totals: Phase2Tally) -> tuple[float, float, float]:
    """CEF-0 group of a cef-aware plan, stratified by Phase 1.

    Phase 1 proved that the group's bits without a Phase-1 row have ``C_b = ∅`` and hence
    ``P(SDC-C) = 0`` exactly (``S'_b ⊇ S_m``): they form a fully enumerated stratum. Only
    the zero-CEF bits with ``C_b ≠ ∅`` (``N_c`` of the group's ``N_0``) are sampled; their
    mean ``p_c`` gets the group rule (Wilson, bits as units, finite-population size).
    Returns the group's ``(N_c/N_0)·(p_c, low_c, high_c)``.
    """
    n_c, n_0, m = totals.zero_rows, int(plan.group_bits[0]), totals.zero_measured
    if n_c == 0 or m == 0:
        return 0.0, 0.0, 0.0
    p_c = float(totals.zero_sdc) / float(totals.zero_eval)
    lo, hi = wilson_interval(np.array([p_c]), effective_size(np.array([m]), np.array([n_c])), plan.confidence)
    w = n_c / n_0
    return w * p_c, w * float(lo[0]), w * float(hi[0])


def overall_estimate(plan: Phase2Plan, groups: GroupEstimates, totals: Phase2Tally) -> dict:
    """``{estimate, ci_low, ci_high}`` of ``P(SDC-C_CDM)`` (Eq. 1).

    cef-aware: MOVER over the group intervals with weights ``N_h/N``; uniform:
    Clopper–Pearson of all pairs; exhaustive: exact.
    """
    if plan.mode == "uniform":
        n, k = max(totals.n_eval, 1), totals.sdc_total
        lo, hi = clopper_pearson(np.array([k]), np.array([n]), plan.confidence)
        return {"estimate": k / n, "ci_low": float(lo[0]), "ci_high": float(hi[0])}
    w = groups.bits / float(plan.fault_sites)
    est, lo, hi = mover_interval(w, groups.p_sdc, groups.ci_low, groups.ci_high)
    if plan.mode == "exhaustive":
        return {"estimate": est, "ci_low": est, "ci_high": est}
    return {"estimate": est, "ci_low": lo, "ci_high": hi}


def fi_runs(plan: Phase2Plan, totals: Phase2Tally) -> int:
    """FI runs of the mode: exhaustive ``fault_sites·E``; uniform the pairs; cef-aware
    ``fault_sites`` (Phase 1, one run per bit) plus ``Σ M_h·E``."""
    if plan.mode == "exhaustive":
        return plan.fault_sites * plan.n_environments
    measured = totals.n_eval
    return measured if plan.mode == "uniform" else plan.fault_sites + measured


def estimate(
    plan: Phase2Plan,
    phase1,
    counts,
    *,
    bits_cdm: int,
    fit_raw: float,
    reuse_n: int,
    exact: float | None = None,
    image=None,
    totals: Phase2Tally | None = None,
    rounds: tuple | None = None,
) -> dict:
    """The SPEC §11 ``densities.<label>`` entry (without the report-level extras), from
    ``totals`` or from ``phase1`` and ``counts`` (see :func:`group_estimates`).

    Parameters
    ----------
    exact : float, optional
        Exhaustive ``P(SDC-C_CDM)`` of the same density, for the error fields.
    rounds : (RoundConfig, int, int), optional
        Sampled modes: the density's round configuration, the rounds measured and the
        Phase-1 rows of CEF 0; gives the SPEC §6 fields (``margin``, ``fi_runs`` of Phase 2,
        ``fi_runs_phase1``, ``speedup``, ``speedup_phase2``; a relative cef-aware margin
        judged on the design-effect interval). ``None``: the single-shot entry of before.

    Returns
    -------
    dict with ``mode``, ``environments``, ``p_sdc``, ``fit``, ``sil`` (judged on the FIT
    upper bound), ``sil_estimate``, ``fi_runs``, ``fi_runs_exhaustive``, ``speedup``,
    ``cef_groups`` and, with ``exact``, ``exhaustive`` {``p_sdc``, ``abs_error``,
    ``rel_error``}.
    """
    if totals is None:
        totals = tally(plan, phase1, counts, image) if image is not None else Phase2Tally.of(plan, phase1, counts)
    groups = group_estimates(plan, totals=totals)
    p_sdc = overall_estimate(plan, groups, totals)
    exhaustive_runs = plan.fault_sites * plan.n_environments
    if plan.mode == "exhaustive" or rounds is None:
        runs = fi_runs(plan, totals)
        out = {
            "mode": plan.mode,
            "environments": plan.n_environments,
            "p_sdc": p_sdc,
            **fit_summary(bits_cdm, p_sdc, fit_raw, reuse_n),
            "fi_runs": runs,
            "fi_runs_exhaustive": exhaustive_runs,
            "speedup": exhaustive_runs / runs if runs else None,
            "interval_method": INTERVAL_METHOD,
            "cef_groups": group_rows(groups),
        }
    else:
        out = _sampled_entry(plan, totals, groups, p_sdc, rounds, bits_cdm=bits_cdm, fit_raw=fit_raw, reuse_n=reuse_n)
    if exact is not None:
        err = abs(p_sdc["estimate"] - exact)
        out["exhaustive"] = {"p_sdc": float(exact), "abs_error": err, "rel_error": err / exact if exact > 0 else None}
    return out


def _sampled_entry(plan, totals, groups, p_sdc, rounds, *, bits_cdm, fit_raw, reuse_n) -> dict:
    """Density entry of a sampled mode run in rounds (see :func:`estimate`)."""

    config, n_rounds, zero_rows = rounds
    report, design = rounds_entry(plan, totals, config, n_rounds, zero_rows)
    method = INTERVAL_METHOD
    if plan.mode == "uniform":  # finite-population Clopper-Pearson (exact once every pair was measured)
        p_sdc = {k: report["p_sdc"][k] for k in ("estimate", "ci_low", "ci_high")}
        method = report["p_sdc"]["interval_method"]
    elif design is not None:  # relative margin: design-effect intervals, per group and overall
        p_lib, low, high = design
        low, high = low.copy(), high.copy()
        if plan.group_cef.size and plan.group_cef[0] == 0 and plan.group_bits[0] > 0:
            w = zero_rows / float(plan.group_bits[0])  # as zero_group_estimate
            low[0], high[0] = w * low[0], w * high[0]
        groups = replace_groups(groups, low, high)
        p_sdc = {k: report["p_sdc"][k] for k in ("estimate", "ci_low", "ci_high")}
        method = DESIGN_INTERVAL_METHOD
    margin = interval_margin(p_sdc["estimate"], p_sdc["ci_low"], p_sdc["ci_high"], config.margin, config.error_margin)
    margin.update(rounds=int(n_rounds), max_rounds=int(config.max_rounds), max_fi_runs=config.max_fi_runs,
                  exhausted=bool(report["exhausted"]))
    runs = fi_run_counts(plan.mode, plan.fault_sites, plan.n_environments, totals.n_eval)
    return {
        "mode": plan.mode,
        "environments": plan.n_environments,
        "p_sdc": p_sdc,
        **fit_summary(bits_cdm, p_sdc, fit_raw, reuse_n),
        **runs,
        "margin": margin,
        "interval_method": method,
        "cef_groups": group_rows(groups),
    }


def replace_groups(groups: GroupEstimates, low: np.ndarray, high: np.ndarray) -> GroupEstimates:
    """``groups`` with other intervals (NaN kept where the group's had none: nothing sampled)."""

    none = np.isnan(groups.ci_low) | np.isnan(groups.ci_high)
    return replace(groups, ci_low=np.where(none, np.nan, low), ci_high=np.where(none, np.nan, high))


def group_rows(groups: GroupEstimates) -> list[dict]:
    """SPEC §11 ``cef_groups`` rows; NaN (unsampled uniform group) becomes ``None``."""
    num = lambda x: None if not np.isfinite(x) else float(x)
    return [
        {"cef": int(c), "bits": int(b), "sampled": int(s), "sdc": int(k), "p_sdc": num(p), "ci_low": num(lo), "ci_high": num(hi)}
        for c, b, s, k, p, lo, hi in zip(
            groups.cef, groups.bits, groups.sampled, groups.sdc, groups.p_sdc, groups.ci_low, groups.ci_high
        )
    ]


# --- Phase 2 in rounds (SPEC §6; cefsim.analysis.sequential) -------------------------
#
# Round 0 is the plan above; each later round is a Phase2Plan of its own (same common
# fields; ``group_target`` the bits drawn per group in that round, ``sites`` them; uniform:
# the round's pairs), measured by shards like round 0. A round is decided from the
# integer tallies of the rounds before (small), its positions drawn by the sequential
# library from the seed and mapped to sites part by part, so the rounds — and every
# result — are the same at any shard count.


def round_config(
    mode: str, *, seed, label: str = "", confidence: float, error_margin: float, margin: str, M=None,
    expected_p=None, m_policy: str = "per-group", max_rounds: int, max_fi_runs=None,
):
    """The :class:`~cefsim.analysis.sequential.RoundConfig` of a density's rounds."""

    return RoundConfig(seed=seed, label=str(label), mode=mode, confidence=float(confidence),
                       error_margin=float(error_margin), margin=margin, M=M, expected_p=expected_p,
                       m_policy=m_policy, max_rounds=int(max_rounds), max_fi_runs=max_fi_runs)


def round_sizes(plans) -> tuple:
    """What each round drew: bits per group (cef-aware, int64 (H,)) or pairs (uniform)."""
    return tuple(int(p.sites.size) if p.mode == "uniform" else np.asarray(p.group_target, dtype=np.int64)
                 for p in plans)


def round_state(plan: Phase2Plan, config, zero_rows: int, sizes: tuple, totals: Phase2Tally | None):
    """The sequential library's state after the rounds ``sizes`` whose counts add up to
    ``totals`` (``None``: no round measured yet). ``zero_rows``: Phase-1 rows of CEF 0
    (the CEF-0 group's population, :func:`plan_phase2`)."""

    if plan.mode == "uniform":
        n_eval, sdc = (0, 0) if totals is None else (int(totals.n_eval), int(totals.sdc_total))
        return UniformRounds(plan.fault_sites, plan.n_environments, replace(config, mode="uniform"),
                             tuple(int(s) for s in sizes), n_eval, sdc)
    population = np.asarray(plan.group_bits, dtype=np.int64).copy()
    population[np.asarray(plan.group_cef) == 0] = int(zero_rows)
    groups = CefGroups(plan.group_cef, population, plan.fault_sites, plan.n_environments)
    tally = None if totals is None else GroupTally(totals.sampled, totals.runs, totals.sdc, totals.sdc_sq)
    return CefRounds(groups, config, tuple(np.asarray(s, dtype=np.int64) for s in sizes), tally)


def next_round_plan(plans: list[Phase2Plan], phase1, image, config, totals: Phase2Tally) -> Phase2Plan | None:
    """The plan of the round after ``plans`` (rounds 0…r, whose counts add up to
    ``totals``), or ``None`` when the rounds are over (margin met, a cap, population
    exhausted). Exhaustive campaigns have one round."""

    base = plans[0]
    if base.mode == "exhaustive":
        return None
    parts = _as_parts(phase1, image)
    state = round_state(base, config, int(parts.summary.cef_rows[0]), round_sizes(plans), totals)
    empty = np.zeros(0, dtype=np.int64)
    if base.mode == "uniform":
        size = next_uniform_round(state)
        if size is None:
            return None
        E = base.n_environments
        taken = np.concatenate([np.asarray(p.sites, dtype=np.int64) * E + np.asarray(p.pair_env, dtype=np.int64)
                                for p in plans])
        ids = uniform_pairs(state, int(size), taken)
        return replace(base, sites=ids // E, pair_env=ids % E)
    sizes = next_round(state)
    if sizes is None:
        return None
    positions = round_positions(state, sizes)  # mapped to sites by each shard (plan_sites)
    return replace(base, group_target=np.asarray(sizes, dtype=np.int64), sites=empty, pair_env=empty,
                   positions=np.concatenate([empty] + [np.asarray(p, dtype=np.int64) for p in positions]))


def first_round_plan(plan: Phase2Plan, phase1, image, config) -> Phase2Plan:
    """Round 0: ``plan`` (:func:`plan_phase2`) unless ``max_fi_runs`` trims the pilot, then
    the trimmed draw (the same streams)."""

    if plan.mode == "exhaustive" or config.max_fi_runs is None:
        return plan
    parts = _as_parts(phase1, image)
    state = round_state(plan, config, int(parts.summary.cef_rows[0]), (), None)
    if plan.mode == "uniform":
        size = next_uniform_round(state) or 0
        if size == plan.sites.size:
            return plan

        ids = sample_without_replacement(stream_rng(config.seed, "phase2", "uniform", config.label),
                                         int(plan.fault_sites) * plan.n_environments, int(size))
        return replace(plan, sites=ids // plan.n_environments, pair_env=ids % plan.n_environments)
    sizes = next_round(state)
    sizes = np.zeros_like(plan.group_target) if sizes is None else np.asarray(sizes, dtype=np.int64)
    if np.array_equal(sizes, plan.group_target):
        return plan
    sites = _sites_at_positions(parts, plan.group_cef, round_positions(state, sizes))
    return replace(plan, group_target=sizes, sites=sites)


def rounds_entry(plan: Phase2Plan, totals: Phase2Tally, config, rounds: int, zero_rows: int):
    """The sequential library's view of a finished sampled density: ``(report, groups)``,
    ``report`` the :func:`~cefsim.analysis.sequential.margin_report` (uniform:
    ``uniform_margin_report``) dict, ``groups`` the per-group ``(p, low, high)`` of a
    cef-aware relative margin (design-effect intervals) or ``None``."""

    if plan.mode == "uniform":
        state = round_state(plan, config, zero_rows, (0,) * int(rounds), totals)
        return uniform_margin_report(state), None
    placeholder = (np.zeros(plan.group_cef.size, dtype=np.int64),) * int(rounds)
    state = round_state(plan, config, zero_rows, placeholder, totals)
    groups = None
    if config.margin == "relative":
        groups = group_intervals(state.groups, state.tally, config.confidence, "relative")
    return margin_report(state), groups
