"""Selective mitigation (SPEC §8, paper §3.2, §6.2).

A *structure* is one word of the image (voxel, box, octree entry, 64-bit word); its id is
the global word index ``w = image.indptr[motion] + address`` and fault site ``s`` lies in
word ``s // word_bits``. Per-bit SDC-C probabilities are a :class:`BitProbabilities`: one
``base`` value for every bit plus sparse exceptions, so images of ~10⁹ bits (A4) are never
expanded bit by bit.

Per-bit probabilities (documented choice): exhaustive — each bit its exact fraction;
cef-aware — each bit its CEF group's estimate, measured bits their own measurement, bits
without a Phase-1 row (``C_b = ∅``) exactly 0 and the CEF-0 group's estimate spread over
its bits with ``C_b ≠ ∅``; uniform — each bit its CEF group's estimate (a
single-environment pair says nothing about one bit), the overall estimate for groups no
pair fell into.

Ordering: a heuristic scores structures (``bit_position`` scores bits); higher scores are
protected first; ties break by one seeded random permutation of the structures
(``stream_rng(seed, "mitigation", "ties")``), ``uniform`` is the seeded permutation
``stream_rng(seed, "mitigation", "uniform")`` alone. ``bit_position`` protects the most
significant bit of every field of every structure first, then the next, ...; within one
significance level structures follow the tie permutation and, inside a structure, higher
bits come first.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cost import SPILL_MEMORY_BYTES  # models a second pass keeps in memory; the rest go to local disk
from ..errors import require
from ..spec import HEURISTICS
from .fit import MBIT, SIL_BOUNDS
from .kernels import blocked_sum, greedy_upgrade_counts
from .knapsack import RELATIVE_TOLERANCE, SortedFit, cheapest_counts, techniques_from_counts
from .sampling import stream_rng
from ..phase1 import Phase1Parts

LATCH_ACCELERATORS = ("A1", "A2")
# SEC-DED check bits per word (SPEC §8); corrects every single-bit error.
ECC_CHECK_BITS = {"A3": 7, "A3_scaled": 7, "A4": 8}
# (name, area factor, FIT reduction factor) of the latch-hardening techniques (paper Table).
LATCHES = (("none", 1.0, 1.0), ("RCC", 1.15, 6.3), ("SEUT", 2.0, 37.0), ("TMR", 3.5, 1e6))
CURVE_POINTS = 201


@dataclass(frozen=True)
class BitProbabilities:
    """Per-bit ``P(SDC-C)``: ``base`` for every fault site except ``site[i]`` → ``p[i]``.

    Attributes
    ----------
    base : float
    site : int64 (K,) ascending
    p : float64 (K,)
    fault_sites : int
    """

    base: float
    site: np.ndarray
    p: np.ndarray
    fault_sites: int

    def total(self) -> float:
        """``Σ_b P(SDC-C | b)`` over all fault sites."""
        return self.base * self.fault_sites + float(np.sum(self.p - self.base))


def bit_probabilities(plan, phase1, counts, groups, totals=None) -> BitProbabilities:
    """Per-bit model of one density from Phase-2 results (rules in the module docstring),
    for the bits of one site range (or all of them).

    Parameters
    ----------
    plan : Phase2Plan
    phase1 : Phase1Result  the rows of the range
    counts : Phase2Counts  the measurements of the range
    groups : GroupEstimates
    totals : Phase2Tally, optional  of the whole density (default: ``counts`` are all)
    """
    if plan.mode == "exhaustive":
        keep = counts.sdc > 0
        return BitProbabilities(0.0, counts.site[keep], counts.sdc[keep] / float(plan.n_environments), plan.fault_sites)
    p_group = groups.p_sdc.copy()
    if np.isnan(p_group).any():
        if totals is None:
            overall = float(counts.sdc.sum()) / max(int(counts.n_eval.sum()), 1)
        else:
            overall = float(totals.sdc_total) / max(totals.n_eval, 1)
        p_group = np.where(np.isnan(p_group), overall, p_group)
    # Phase-1 rows reach 10^8 (A1): index them in place rather than copy them.
    row_site = np.asarray(phase1.site, dtype=np.int64)
    row_cef = np.asarray(phase1.cef)
    row_p = p_group[np.searchsorted(groups.cef, row_cef)]
    base = 0.0
    if plan.mode == "cef-aware":
        # bits without a Phase-1 row are exactly 0; the zero group's estimate belongs to
        # its bits with C_b ≠ ∅ (see phase2.zero_group_estimate)
        zero = row_cef == 0
        n_c = int(np.count_nonzero(zero)) if totals is None else totals.zero_rows  # of the whole group
        if n_c:
            row_p[zero] = p_group[0] * groups.bits[0] / n_c
        del zero
        own = counts.sdc / np.maximum(counts.n_eval, 1).astype(np.float64)
        measured_without_row = np.setdiff1d(counts.site, row_site, assume_unique=True)
        if measured_without_row.size:  # measured sites without a Phase-1 row (kept general)
            site = np.union1d(row_site, counts.site)
            p = np.full(site.size, base)
            p[np.searchsorted(site, row_site)] = row_p
        else:  # the usual case: every sampled site is a Phase-1 row
            site, p = row_site, row_p
        p[np.searchsorted(site, counts.site)] = own
    else:
        zero = np.searchsorted(groups.cef, 0)
        base = float(p_group[zero]) if zero < groups.cef.size and groups.cef[zero] == 0 else 0.0
        site, p = row_site, row_p
    keep = p != base
    return BitProbabilities(base, site[keep], p[keep], plan.fault_sites)


class ModelSpill:
    """Per-bit models of consecutive site ranges kept for a second pass, so that pass reads
    neither the Phase-1 parts nor the counts again (from a database they cost a fetch and
    a decode each): the first ``memory_bytes`` in memory, the rest as ``.npy`` files in a
    temporary directory on local disk (``dir``, default the system's), removed by
    :meth:`close` or when the spill is collected."""

    def __init__(self, memory_bytes: int | None = None, dir: str | None = None):
        self.memory_bytes = int(SPILL_MEMORY_BYTES if memory_bytes is None else memory_bytes)
        self.dir = dir
        self._items: list = []
        self._held = 0
        self._tmp: tempfile.TemporaryDirectory | None = None

    def keep(self, models: Iterable[BitProbabilities]) -> Iterator[BitProbabilities]:
        """``models`` passed through, each kept on the way."""
        for model in models:
            self.add(model)
            yield model

    def add(self, model: BitProbabilities) -> None:
        size = model.site.nbytes + model.p.nbytes
        if self._held + size <= self.memory_bytes:
            self._items.append(model)
            self._held += size
            return
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="cefsim-models-", dir=self.dir)
        path = Path(self._tmp.name) / f"{len(self._items)}.npy"
        with open(path, "wb") as f:
            np.save(f, model.site)
            np.save(f, model.p)
        self._items.append((path, model.base, model.fault_sites))

    def __iter__(self) -> Iterator[BitProbabilities]:
        for item in self._items:
            if isinstance(item, BitProbabilities):
                yield item
                continue
            path, base, fault_sites = item
            with open(path, "rb") as f:
                site = np.load(f)
                p = np.load(f)
            yield BitProbabilities(base, site, p, fault_sites)

    def close(self) -> None:
        self._items, self._held = [], 0
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


class DiskArrays:
    """Arrays kept on local disk between the passes that use them, as raw files (their
    dtypes kept here) in a temporary directory (``dir``, default the system's) removed by :meth:`close` or when
    collected: :meth:`put` a whole array or :meth:`append` consecutive blocks of one, and
    :meth:`pop` it back whole."""

    def __init__(self, dir: str | None = None):
        self.dir = dir
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._dtypes: dict[str, np.dtype] = {}

    def _path(self, name: str) -> Path:
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="cefsim-arrays-", dir=self.dir)
        return Path(self._tmp.name) / f"{name}.bin"

    def put(self, name: str, array: np.ndarray) -> None:
        self._path(name).unlink(missing_ok=True)
        self.append(name, array)

    def append(self, name: str, block: np.ndarray) -> None:
        require(self._dtypes.setdefault(name, block.dtype) == block.dtype, "block", f"{block.dtype} after "
                f"{self._dtypes[name]}", "one dtype per array")
        with open(self._path(name), "ab") as f:
            np.ascontiguousarray(block).tofile(f)

    def pop(self, name: str) -> np.ndarray:
        path = self._path(name)
        array = np.fromfile(path, dtype=self._dtypes.pop(name))
        path.unlink()
        return array

    def close(self) -> None:
        self._dtypes.clear()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


class WordSums:
    """:func:`word_sum_arrays` filled block by block in site order (:meth:`add`, every
    block once, as a models' pass reads them) and kept on local disk: :meth:`pop` reads
    one column back whole. The ``cef``/``cs_volume`` orders then need neither a pass of
    their own nor two per-structure arrays held through the models' pass."""

    def __init__(self, image, dir: str | None = None):
        self.disk, self.word_bits, self.n_words = DiskArrays(dir), int(image.word_bits), int(image.indptr[-1])
        self.dtype = word_sum_dtype(image)
        self.done = 0  # words added so far

    def add(self, rows, lo_site: int, hi_site: int) -> None:
        w0, w1 = lo_site // self.word_bits, hi_site // self.word_bits
        require(w0 == self.done, "block", f"words from {w0}", f"the next block (from word {self.done})")
        for name, block in block_word_sums(rows, lo_site, hi_site, self.word_bits):
            self.disk.append(name, block.astype(self.dtype))
        self.done = w1

    def pop(self, name: str) -> np.ndarray:
        require(self.done == self.n_words, "sums", f"{self.done} of {self.n_words} words added", "every block")
        return self.disk.pop(name)

    def close(self) -> None:
        self.disk.close()


def fit_per_probability(bits_cdm: int, fault_sites: int, fit_raw: float, reuse_n: int) -> float:
    """FIT contributed by one fault site of ``P(SDC-C) = 1`` (Eq. 2 divided over the sites)."""
    return float(bits_cdm) / MBIT * float(fit_raw) * float(reuse_n) / float(fault_sites)


def structure_fit(model: BitProbabilities, n_words: int, word_bits: int, scale: float) -> np.ndarray:
    """FIT of each structure (float64, shape ``(n_words,)``): ``scale · Σ_{b∈w} P(b)``."""
    extra = np.bincount(model.site // word_bits, weights=model.p - model.base, minlength=n_words)
    return scale * (model.base * word_bits + extra)


WORD_SUM_COLUMNS = ("cef", "cs_volume")  # Phase-1 columns whose per-structure sums rank a heuristic


def word_sum_arrays(image) -> dict[str, np.ndarray]:
    """Zeroed per-structure sums of the Phase-1 columns ``cef`` and ``cs_volume``, shape
    ``(n_words,)``: int32 where no word's sum can reach 2³¹ (a bit's CEF is at most the
    6·G³ faces of the grid, its CS volume at most G³), int64 otherwise. Exact integers, so
    their orderings equal those of float sums, at half the memory of one float array for
    the pair."""
    return {name: np.zeros(int(image.indptr[-1]), dtype=word_sum_dtype(image)) for name in WORD_SUM_COLUMNS}


def word_sum_dtype(image) -> type:
    """:func:`word_sum_arrays`' integer type: int32 while a word's sum stays below 2³¹."""
    return np.int32 if int(image.word_bits) * 6 * int(image.grid) ** 3 < 2**31 else np.int64


def add_word_sums(sums: dict[str, np.ndarray], rows, lo_site: int, hi_site: int, word_bits: int) -> None:
    """Add the rows of sites ``[lo_site, hi_site)`` (on word boundaries, every row of the
    range) to :func:`word_sum_arrays`."""
    w0, w1 = lo_site // word_bits, hi_site // word_bits
    for name, block in block_word_sums(rows, lo_site, hi_site, word_bits):
        sums[name][w0:w1] = block


def block_word_sums(rows, lo_site: int, hi_site: int, word_bits: int):
    """``(column, Σ per word)`` of each :data:`WORD_SUM_COLUMNS` over the rows of sites
    ``[lo_site, hi_site)`` (on word boundaries; float64 of exact integers, one per word)."""
    w0, w1 = lo_site // word_bits, hi_site // word_bits
    word = np.asarray(rows.site, dtype=np.int64) // word_bits - w0
    for name in WORD_SUM_COLUMNS:
        yield name, np.bincount(word, weights=getattr(rows, name), minlength=w1 - w0)


def word_sums(phase1, image, column: str) -> np.ndarray:
    """``Σ`` of a Phase-1 column (``"cef"``, ``"cs_volume"``) over each structure's bits
    (``(n_words,)``, exact integers), part by part (a word's bits are in one part, so the
    sums do not depend on the parts); both columns come from one pass and are kept on
    the parts object."""

    wb = int(image.word_bits)
    if not isinstance(phase1, Phase1Parts):
        word = np.asarray(phase1.site, dtype=np.int64) // wb
        return np.bincount(word, weights=getattr(phase1, column), minlength=int(image.indptr[-1]))
    memo = phase1.__dict__.setdefault("_word_sums", {})
    if column not in memo:
        memo.clear()  # at most one pass's pair is kept
        out = word_sum_arrays(image)
        for (lo, hi), part in zip(phase1.bounds, phase1):
            add_word_sums(out, part, lo, hi, wb)
        memo.update(out)
    return memo.pop(column)


def box_volumes(words: np.ndarray, grid: int) -> np.ndarray:
    """Voxels covered by each A2 box word (SPEC §4 layout), int64; invalid boxes 0."""
    k = int(grid).bit_length() - 1
    w = np.asarray(words, dtype=np.uint64)
    coord = lambda i: ((w >> np.uint64(i * k)) & np.uint64(grid - 1)).astype(np.int64)
    ext = [coord(i + 3) - coord(i) + 1 for i in range(3)]
    return np.where((ext[0] > 0) & (ext[1] > 0) & (ext[2] > 0), ext[0] * ext[1] * ext[2], 0)


def structure_scores(
    heuristic: str,
    *,
    phase1,
    image,
    word_bits: int,
    access: np.ndarray | None = None,
    ideal: BitProbabilities | None = None,
) -> np.ndarray:
    """Score of every structure for a structure-ranking heuristic (``(n_words,)``, read-only
    where all are equal): float64, or exact integers for ``cef``/``cs_volume`` of Phase-1
    parts (:func:`word_sums`) and ``access_frequency`` (the counts as given).

    ``ideal`` is the per-bit model whose structure sums rank ``ideal`` (exhaustive when
    available). ``uniform`` scores all structures equal (order = seeded permutation).
    """
    n_words = int(image.indptr[-1])
    if heuristic in ("cef", "cs_volume"):
        return word_sums(phase1, image, heuristic)
    if heuristic == "access_frequency":
        require(access is not None, "access", "access counts are needed", "int64 reads per word")
        return np.asarray(access)  # exact integers as they are (a broadcast where all words are read alike)
    if heuristic == "box_volume":
        require(image.accelerator == "A2", "heuristic", "box_volume needs box words", "A2 only")
        return box_volumes(image.words, image.grid).astype(np.float64)
    if heuristic == "ideal":
        require(ideal is not None, "ideal", "a per-bit model is needed", "BitProbabilities")
        return structure_fit(ideal, n_words, word_bits, 1.0)
    require(heuristic == "uniform", "heuristic", f"{heuristic!r} is unknown", " | ".join(HEURISTICS))
    return np.broadcast_to(np.float64(0.0), (n_words,))  # equal scores: no per-structure array


RANK_BLOCK = 1 << 20  # structures per block of the orders' per-structure passes


def structure_order(scores: np.ndarray, seed, heuristic: str, place=None) -> np.ndarray | None:
    """Protection order of structures: descending score, ties by the seeded permutation.

    Returns ``rank`` (int32, int64 beyond 2³¹ structures; ``(n_words,)``): position of each
    structure in the order. With ``place(words, start)`` given, the order is handed to it
    instead — runs of structures at positions ``start, start + 1, …`` — and no rank array
    is built (:meth:`CurveOrdering.from_scores`: 4 B per structure less at the peak).
    """
    n = scores.size
    stream = "uniform" if heuristic == "uniform" else "ties"
    index = np.int32 if n < 2**31 else np.int64  # int32 halves A1's ~10⁸ words
    rank = None
    if place is None:
        rank = np.empty(n, dtype=index)

        def place(words: np.ndarray, start: int) -> None:
            rank[words] = np.arange(start, start + words.size, dtype=index)

    perm = np.arange(n, dtype=index)  # shuffled in place: permutation(n)'s numbers without its int64 array
    stream_rng(seed, "mitigation", stream).shuffle(perm)
    # equal scores (access_frequency where every word is read alike): the stable sort
    # would keep the permutation, so it is skipped
    low = scores.min() if n else None
    if heuristic == "uniform" or not n or low == scores.max():
        _place_in_blocks(perm, 0, place)
        return rank
    lowest = sum(int(np.count_nonzero(scores[start:start + RANK_BLOCK] == low)) for start in range(0, n, RANK_BLOCK))
    if n - lowest <= n // 2:
        _place_above_lowest(scores, perm, low, place)
        return rank
    # one temporary at a time: each is 0.15-0.3 GB for PUMA 761 × A1
    key = scores[perm]
    np.negative(key, out=key)
    by_score = np.argsort(key, kind="stable")
    del key
    perm = perm[by_score]
    del by_score
    _place_in_blocks(perm, 0, place)
    return rank


def _place_in_blocks(order: np.ndarray, start: int, place) -> None:
    """``place`` the structures of ``order`` (at positions from ``start``) a block at a time
    (no (n,) ``arange``)."""
    for i in range(0, order.size, RANK_BLOCK):
        place(order[i:i + RANK_BLOCK], start + i)


def _place_above_lowest(scores: np.ndarray, perm: np.ndarray, low, place) -> None:
    """The stable sort's order when most structures share the lowest score (A4's words
    without Phase-1 rows): the others, in permutation order, sorted by descending score
    (ties keep that order) come first; the lowest follow in permutation order — what the
    stable sort of the whole permuted key gives, with per-structure temporaries for the
    others only."""
    blocks = [perm[start:start + RANK_BLOCK] for start in range(0, perm.size, RANK_BLOCK)]  # views
    words = np.concatenate([block[scores[block] != low] for block in blocks])
    key = scores[words]
    np.negative(key, out=key)
    by_score = np.argsort(key, kind="stable")
    del key
    words = words[by_score]
    del by_score
    _place_in_blocks(words, 0, place)
    placed = words.size
    del words
    for block in blocks:
        lowest = block[scores[block] == low]
        place(lowest, placed)
        placed += lowest.size


@dataclass(frozen=True)
class Ordering:
    """A protection order over bits.

    ``position(site)`` is the index of a fault site in the order; the first ``k`` bits of
    the order are the protected set of budget ``k``. Structure heuristics protect whole
    structures: ``granule = word_bits``; ``bit_position`` has ``granule = 1``.

    Attributes
    ----------
    heuristic : str
    word_rank : int64 (n_words,)  rank of each structure (structure heuristics), or the
        tie rank within a significance level (bit_position)
    word_bits : int
    bit_level : int64 (word_bits,)  significance level of each bit (bit_position)
    bit_slot : int64 (word_bits,)  index of the bit among its level's bits
    level_bits : int64 (L,)  bits per word at each level
    """

    heuristic: str
    word_rank: np.ndarray
    word_bits: int
    bit_level: np.ndarray | None = None
    bit_slot: np.ndarray | None = None
    level_bits: np.ndarray | None = None

    @property
    def granule(self) -> int:
        return 1 if self.bit_level is not None else self.word_bits

    @property
    def n_words(self) -> int:
        return self.word_rank.size

    def position(self, site: np.ndarray) -> np.ndarray:
        """Order position of each fault site (int64)."""
        word, bit = np.divmod(np.asarray(site, dtype=np.int64), self.word_bits)
        if self.bit_level is None:
            return self.word_rank[word].astype(np.int64) * self.word_bits + (self.word_bits - 1 - bit)
        level = self.bit_level[bit]
        offset = np.concatenate([[0], np.cumsum(self.level_bits)])[level] * self.n_words
        return offset + self.word_rank[word].astype(np.int64) * self.level_bits[level] + self.bit_slot[bit]

    def protected_bits(self, fraction: float) -> int:
        """Budget in bits for a fraction of all bits, rounded to whole granules."""
        total_granules = self.n_words * self.word_bits // self.granule
        return int(round(float(fraction) * total_granules)) * self.granule

    def bins(self, site: np.ndarray, budgets: np.ndarray) -> np.ndarray:
        """Budgets (ascending) at or below each site's position: its bin of the curve."""
        return np.searchsorted(budgets, self.position(site), side="right")


class CurveOrdering:
    """A structure ordering kept as what the report's curves need only: the curve-budget
    bin of each structure (uint8, 1 B/word instead of the rank's 4). Budgets of a
    structure ordering are whole structures (``c_j · word_bits``), so a bit at position
    ``r·word_bits + t`` (``t < word_bits``) is past budget ``j`` iff ``c_j ≤ r``: the bin
    depends on the structure's rank alone, and :meth:`bins` equals :meth:`Ordering.bins`."""

    def __init__(self, ordering: Ordering, points: int = CURVE_POINTS):
        require(ordering.granule == ordering.word_bits, "ordering", "bit-granular orders keep their ranks",
                "a structure ordering")
        self._empty(ordering.heuristic, ordering.word_bits, ordering.n_words, points)
        rank = ordering.word_rank
        for start in range(0, rank.size, RANK_BLOCK):  # searchsorted's int64 per block only
            self.word_bin[start:start + RANK_BLOCK] = np.searchsorted(self._cuts, rank[start:start + RANK_BLOCK],
                                                                      side="right")

    @classmethod
    def from_scores(cls, heuristic: str, scores: np.ndarray, seed, word_bits: int,
                    points: int = CURVE_POINTS) -> "CurveOrdering":
        """``CurveOrdering(Ordering(heuristic, structure_order(scores, seed, heuristic), word_bits))``
        without its rank array: the bins are written as :func:`structure_order` places the
        structures."""
        self = cls.__new__(cls)
        self._empty(heuristic, int(word_bits), scores.size, points)
        structure_order(scores, seed, heuristic, self._place)
        return self

    def _empty(self, heuristic: str, word_bits: int, n_words: int, points: int) -> None:
        require(points < 255, "points", f"{points} curve points", "< 255 (uint8 bins)")
        self.heuristic, self.word_bits, self.granule, self.n_words = heuristic, word_bits, word_bits, n_words
        self.budgets = curve_budgets(self, points)
        self._cuts = self.budgets // self.word_bits
        self.word_bin = np.empty(n_words, dtype=np.uint8)

    def _place(self, words: np.ndarray, start: int) -> None:
        """Structures ``words`` at order positions ``start, start + 1, …``."""
        self.word_bin[words] = np.searchsorted(self._cuts, np.arange(start, start + words.size), side="right")

    protected_bits = Ordering.protected_bits

    def bins(self, site: np.ndarray, budgets: np.ndarray) -> np.ndarray:
        require(np.array_equal(budgets, self.budgets), "budgets", "not the budgets this ordering was binned for",
                "its curve budgets")
        return self.word_bin[np.asarray(site, dtype=np.int64) // self.word_bits]


def bit_position_ordering(fields, word_bits: int, seed, n_words: int) -> Ordering:
    """Ordering for ``bit_position``: level = distance from the field's MSB.

    ``fields`` is the accelerator's ``fields(grid)``: ``(name, lo_bit, hi_bit)`` with the
    field occupying bits ``[lo_bit, hi_bit)``.
    """
    level = np.zeros(word_bits, dtype=np.int64)
    for _, lo, hi in fields:
        level[lo:hi] = hi - 1 - np.arange(lo, hi)
    levels = int(level.max()) + 1
    slot = np.zeros(word_bits, dtype=np.int64)
    level_bits = np.zeros(levels, dtype=np.int64)
    for bit in range(word_bits - 1, -1, -1):
        slot[bit] = level_bits[level[bit]]
        level_bits[level[bit]] += 1
    tie = structure_order(np.broadcast_to(np.float64(0.0), (n_words,)), seed, "bit_position")
    return Ordering("bit_position", tie, word_bits, level, slot, level_bits)


def make_ordering(heuristic: str, *, phase1, image, seed, fields=None, access=None, ideal=None, scores=None,
                  curve: bool = False) -> "Ordering | CurveOrdering":
    """The protection order of one heuristic (see :func:`structure_scores`); ``scores``
    (per structure) given replace the heuristic's own (``ideal``: :func:`structure_extra`).
    ``curve``: as the curves need it — structure orders as :class:`CurveOrdering`, built
    without their rank array; ``bit_position`` as it is."""
    wb = int(image.word_bits)
    if heuristic == "bit_position":
        return bit_position_ordering(fields, wb, seed, int(image.indptr[-1]))
    if scores is None:
        scores = structure_scores(heuristic, phase1=phase1, image=image, word_bits=wb, access=access, ideal=ideal)
    if curve:
        return CurveOrdering.from_scores(heuristic, scores, seed, wb)
    return Ordering(heuristic, structure_order(scores, seed, heuristic), wb)


@dataclass(frozen=True)
class ProtectionProfile:
    """Cumulative FIT removed along an ordering, evaluable at any budget.

    ``removed(k) = scale · (k · base + Σ_{position(b) < k} (P(b) − base))``.
    """

    scale: float
    base: float
    n_bits: int
    position: np.ndarray  # int64 (K,) ascending
    cum_extra: np.ndarray  # float64 (K + 1,) prefix sums of P − base in order
    tail_extra: np.ndarray  # float64 (K + 1,) suffix sums of P − base in order
    total_fit: float

    def removed(self, k: np.ndarray) -> np.ndarray:
        k = np.asarray(k, dtype=np.int64)
        idx = np.searchsorted(self.position, k)
        return self.scale * (k * self.base + self.cum_extra[idx])

    def fit_left(self, k: np.ndarray) -> np.ndarray:
        """FIT of the unprotected rest, summed directly (no ``total − removed``
        cancellation, so an exactly safe rest is exactly 0)."""
        k = np.asarray(k, dtype=np.int64)
        idx = np.searchsorted(self.position, k)
        rest = self.cum_extra[-1] - self.cum_extra[idx] if self.base else self.tail_extra[idx]
        return np.maximum(self.scale * ((self.n_bits - k) * self.base + rest), 0.0)


def protection_profile(model: BitProbabilities, ordering: Ordering, scale: float) -> ProtectionProfile:
    """Precompute :class:`ProtectionProfile` of ``model`` under ``ordering``."""
    # At paper scale (A1: 10^8 rows) every temporary is ~0.8 GB: sort once, then build
    # the prefix and suffix sums in place, in the same order of summation.
    pos = ordering.position(model.site)
    order = np.argsort(pos, kind="stable")
    pos = pos[order]
    extra = model.p[order]
    del order
    extra -= model.base
    cum = np.zeros(extra.size + 1)
    np.cumsum(extra, out=cum[1:])
    tail = np.zeros(extra.size + 1)
    np.cumsum(extra[::-1], out=tail[-2::-1])
    n_bits = ordering.n_words * ordering.word_bits
    return ProtectionProfile(scale, model.base, n_bits, pos, cum, tail, scale * model.total())


def curve_budgets(ordering: Ordering, points: int = CURVE_POINTS) -> np.ndarray:
    """Protected bits (int64) at ``points`` fractions evenly spaced in [0, 1]."""
    return np.array([ordering.protected_bits(f) for f in np.linspace(0.0, 1.0, points)], dtype=np.int64)


class StreamedProfile:
    """:class:`ProtectionProfile` at fixed budgets, summed over the bits' site ranges
    (:func:`cefsim.phase1.report_blocks`) so no process holds every bit's model: ``add``
    each range's model, then ``fit_left`` / ``total_fit`` (equal to the profile's up to
    float rounding; the ranges are cut from the image alone, so the sums do not depend on
    sharding)."""

    def __init__(self, ordering: Ordering, budgets: np.ndarray, scale: float, base: float, n_bits: int):
        self.ordering, self.scale, self.base, self.n_bits = ordering, scale, base, int(n_bits)
        self.budgets = np.asarray(budgets, dtype=np.int64)
        self.rest = np.zeros(self.budgets.size)
        self.extra = 0.0

    def add(self, model: BitProbabilities) -> None:
        # Bin each bit by the budgets at or below its position (no sort): the FIT left at
        # budget i is the sum of the bins above i.
        extra = model.p - model.base
        above = self.ordering.bins(model.site, self.budgets)
        bins = np.bincount(above, weights=extra, minlength=self.budgets.size + 1)
        self.rest += np.cumsum(bins[::-1])[::-1][1:]
        self.extra += float(np.sum(extra))

    @property
    def total_fit(self) -> float:
        return self.scale * (self.base * self.n_bits + self.extra)

    def fit_left(self, k: np.ndarray) -> np.ndarray:
        k = np.asarray(k, dtype=np.int64)
        at = np.searchsorted(self.budgets, k)
        require(bool(np.all(self.budgets[np.minimum(at, self.budgets.size - 1)] == k)), "budget",
                "not a budget of this profile", "the budgets it was built for")
        return np.maximum(self.scale * ((self.n_bits - k) * self.base + self.rest[at]), 0.0)


def fit_reduction_curve(profile, ordering: Ordering, points: int = CURVE_POINTS) -> dict:
    """FIT reduction vs protected fraction ``f`` (SPEC §8) on ``points`` budgets in [0, 1]
    (``profile``: :class:`ProtectionProfile` or a :class:`StreamedProfile` of those budgets).

    Returns ``{"fraction", "protected_bits", "fit_left", "reduction"}`` lists;
    ``reduction = FIT / FIT_left`` is ``None`` where nothing is left.
    """
    total_bits = ordering.n_words * ordering.word_bits
    k = curve_budgets(ordering, points)
    left = profile.fit_left(k)
    return {
        "fraction": (k / total_bits).tolist(),
        "protected_bits": k.tolist(),
        "fit_left": left.tolist(),
        "reduction": [profile.total_fit / x if x > 0 else None for x in left.tolist()],
    }


def placement_map(
    model,
    ordering: Ordering,
    image,
    scale: float,
    budget: float | int,
) -> dict:
    """Structures that go into protected memory for a budget (SPEC §8).

    Parameters
    ----------
    model : BitProbabilities, or an iterable of them over consecutive site ranges
    budget : float or int
        A float is a fraction of all bits in [0, 1]; an int is a number of bits. It is
        rounded to whole structures (down for bits, to nearest for a fraction), as the
        curves are.

    Returns
    -------
    dict with ``heuristic``, ``protected_bits``, ``fraction``, ``fit_total``,
    ``fit_left`` and ``rows``: ``{motion, address, bits, fit}`` per structure in
    protection order (``bits`` protected in it, ``fit`` the FIT its protection removes).
    """
    total_bits = ordering.n_words * ordering.word_bits
    if isinstance(budget, (int, np.integer)) and not isinstance(budget, bool):
        require(0 <= budget <= total_bits, "budget", f"{budget} bits", f"0..{total_bits} bits")
        k = int(budget) // ordering.granule * ordering.granule
    else:
        require(0.0 <= float(budget) <= 1.0, "budget", f"{budget} is not a fraction", "0..1 or a bit count")
        k = ordering.protected_bits(float(budget))
    words, bits = _protected_words(ordering, k)
    profile, extra = None, np.zeros(words.size)
    for m in [model] if isinstance(model, BitProbabilities) else model:
        if profile is None:
            profile = StreamedProfile(ordering, np.array([k]), scale, m.base, total_bits)
        profile.add(m)
        extra += _word_bit_extra(m, ordering, words, k)
    removed = scale * (bits * profile.base + extra)
    motion = np.searchsorted(image.indptr, words, side="right") - 1
    rows = [
        {"motion": int(m), "address": int(w - image.indptr[m]), "bits": int(b), "fit": float(f)}
        for m, w, b, f in zip(motion, words, bits, removed)
    ]
    return {
        "heuristic": ordering.heuristic,
        "protected_bits": k,
        "fraction": k / total_bits,
        "fit_total": profile.total_fit,
        "fit_left": float(profile.fit_left(np.array([k]))[0]),
        "rows": rows,
    }


def _protected_words(ordering: Ordering, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Structures touched by the first ``k`` bits of the order and bits protected in each."""
    order = np.argsort(ordering.word_rank)
    if ordering.bit_level is None:
        n = k // ordering.word_bits
        return order[:n], np.full(n, ordering.word_bits, dtype=np.int64)
    bits = np.zeros(ordering.n_words, dtype=np.int64)
    left = k
    for lb in ordering.level_bits.tolist():
        take = min(left, lb * ordering.n_words)
        full, part = divmod(take, lb)
        bits[order[:full]] += lb
        if part:
            bits[order[full]] += part
        left -= take
    words = order[bits[order] > 0]
    return words, bits[words]


def _word_bit_extra(model: BitProbabilities, ordering: Ordering, words: np.ndarray, k: int) -> np.ndarray:
    """``Σ (P − base)`` per listed structure over its bits among the first ``k`` of the order."""
    inside = ordering.position(model.site) < k
    lookup = np.full(ordering.n_words, -1, dtype=np.int64)
    lookup[words] = np.arange(words.size)
    idx = lookup[model.site[inside] // ordering.word_bits]
    ok = idx >= 0
    return np.bincount(idx[ok], weights=(model.p[inside] - model.base)[ok], minlength=words.size)


def structure_extra(models, n_words: int, word_bits: int) -> np.ndarray:
    """``base·word_bits + Σ_{b∈w} (P(b) − base)`` per structure (float64, ``(n_words,)``)
    from the models of consecutive site ranges (on word boundaries); times the FIT scale
    it is :func:`structure_fit`."""
    extra = np.zeros(n_words)
    add_structure_extra(extra, models, word_bits)
    return extra


def add_structure_extra(out: np.ndarray, models, word_bits: int, weight: float = 1.0) -> float:
    """``out += weight · (base·word_bits + Σ_{b∈w} (P(b) − base))`` per structure, in place
    (the base before the sums, so an ``out`` of zeros gets :func:`structure_extra`'s
    floats); returns ``weight · base``. ``models``: consecutive site ranges on word
    boundaries, one ``base``."""
    base = None
    for model in models:
        if base is None:
            base = model.base
            if base:
                out += weight * base * word_bits
        word = model.site // word_bits
        if word.size:
            w0, w1 = int(word[0]), int(word[-1]) + 1
            out[w0:w1] += weight * np.bincount(word - w0, weights=model.p - model.base, minlength=w1 - w0)
    return weight * (base or 0.0)


def technique_table(accelerator: str, word_bits: int) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Techniques available to an accelerator: names, area factors, FIT factors (residual
    FIT = FIT · factor). Latches for A1/A2; SEC-DED ECC (check bits / data bits extra
    area, every single-bit error corrected) for A3/A3_scaled/A4. Index 0 is "none"."""
    if accelerator in LATCH_ACCELERATORS:
        names = tuple(t[0] for t in LATCHES)
        return names, np.array([t[1] for t in LATCHES]), np.array([1.0 / t[2] for t in LATCHES])
    require(accelerator in ECC_CHECK_BITS, "accelerator", f"{accelerator!r} is unknown", "A1 | A2 | A3 | A3_scaled | A4")
    return ("none", "SEC-DED"), np.array([1.0, 1.0 + ECC_CHECK_BITS[accelerator] / word_bits]), np.array([1.0, 0.0])


@dataclass(frozen=True)
class MitigationPlan:
    """Technique per structure for a SIL target.

    Attributes
    ----------
    technique : int8 (n_words,)  index into ``names``
    names : tuple of str
    summary : dict  JSON-ready: target, bounds, FIT before/after, overheads, counts,
        and ``protect_all`` (the strongest technique on every structure).
    """

    technique: np.ndarray
    names: tuple[str, ...]
    summary: dict

    def rows(self, image) -> list[dict]:
        """``{motion, address, technique}`` of every protected structure, word order."""
        words = np.flatnonzero(self.technique > 0)
        motion = np.searchsorted(image.indptr, words, side="right") - 1
        return [
            {"motion": int(m), "address": int(w - image.indptr[m]), "technique": self.names[self.technique[w]]}
            for m, w in zip(motion, words)
        ]


def mitigation_plan(
    fit_per_structure: np.ndarray,
    *,
    accelerator: str,
    word_bits: int,
    storage_share: tuple[float, float],
    sil_target: int,
) -> MitigationPlan:
    """Cheapest technique assignment meeting the SIL target's FIT bound (SPEC §8).

    Exact: the least extra storage area ``Σ (area[t] − 1)`` over all assignments of
    techniques (none → RCC → SEUT → TMR, or none → ECC) with FIT left ``Σ f·factor[t] ≤
    bound·(1 + 1e-9)``, found and proven optimal by :mod:`cefsim.analysis.knapsack`
    (the largest FIT get the strongest techniques; the counts come from a Lagrangian
    core search around the LP optimum). Among equally cheap plans the one leaving the
    least FIT; among equal FIT, lower structure index first. If even the strongest
    technique everywhere misses the bound, every structure gets it (``feasible`` false).

    Overheads are in % of the CDM's total area / power: the storage share (area, power)
    times the extra storage area relative to the unprotected storage (power assumed to
    scale with area, as in the paper).

    Parameters
    ----------
    fit_per_structure : float64 (n_words,)
        FIT of each structure (≥ 0, finite), e.g. :func:`structure_fit`.
    accelerator : str
    word_bits : int
    storage_share : (area, power)
        Fractions of the CDM's area and power in storage.
    sil_target : int
        1..4.
    """
    return mitigation_plans(
        fit_per_structure, accelerator=accelerator, word_bits=word_bits,
        storage_share=storage_share, sil_targets=(sil_target,),
    )[0]


def mitigation_plans(
    fit_per_structure: np.ndarray,
    *,
    accelerator: str,
    word_bits: int,
    storage_share: tuple[float, float],
    sil_targets=tuple(SIL_BOUNDS),
) -> list[MitigationPlan]:
    """:func:`mitigation_plan` for several SIL targets, sharing one sort of the FIT
    (:class:`~cefsim.analysis.knapsack.SortedFit`: 16 B per structure of positive FIT
    while the plans are solved)."""
    return list(_plans(fit_per_structure, accelerator, word_bits, storage_share, sil_targets))


def plan_summaries(fit_per_structure: np.ndarray, *, accelerator: str, word_bits: int,
                   storage_share: tuple[float, float], sil_targets=tuple(SIL_BOUNDS)) -> list[dict]:
    """The summaries of :func:`mitigation_plans`, each plan's techniques (1 B per
    structure) freed before the next is built."""
    return [plan.summary for plan in _plans(fit_per_structure, accelerator, word_bits, storage_share, sil_targets)]


def _plans(fit_per_structure, accelerator, word_bits, storage_share, sil_targets) -> Iterator[MitigationPlan]:
    for level in sil_targets:
        require(level in SIL_BOUNDS, "sil_target", f"{level!r}", "1 | 2 | 3 | 4")
    names, area, factor = technique_table(accelerator, word_bits)
    f = np.asarray(fit_per_structure, dtype=np.float64)
    n = f.size
    total = float(f.sum())
    require(np.isfinite(total) and (n == 0 or float(f.min()) >= 0.0), "fit_per_structure",
            "FIT values must be finite and non-negative", "0 ≤ FIT < ∞ per structure")
    protect_all = {
        "technique": names[-1],
        "fit_after": total * float(factor[-1]),
        "area_overhead_percent": 100.0 * storage_share[0] * float(area[-1] - 1.0),
        "power_overhead_percent": 100.0 * storage_share[1] * float(area[-1] - 1.0),
    }
    counts = {}
    # judged on the summary's own total, so "no upgrade needed" agrees with ``feasible``
    upgrading = [level for level in sil_targets if total > SIL_BOUNDS[level] * (1 + RELATIVE_TOLERANCE)]
    if upgrading:
        sf = SortedFit(f)
        counts = {level: cheapest_counts(sf, area, factor, SIL_BOUNDS[level])[0] for level in upgrading}
        cuts = {level: [sf.threshold(k) if 0 < k < n else (0.0, 0) for k in c.tolist()] for level, c in counts.items()}
        del sf  # the sort's 16 B per structure go before the per-plan arrays
    for level in sil_targets:
        bound = SIL_BOUNDS[level]
        if level in counts and counts[level].any():
            tech = techniques_from_counts(f, counts[level], cuts[level])
        else:
            tech = np.zeros(n, dtype=np.int8)
        left = blocked_sum(lambda lo, hi: np.sum(f[lo:hi] * factor[tech[lo:hi]]), n)
        extra = blocked_sum(lambda lo, hi: np.sum(area[tech[lo:hi]] - 1.0), n) / max(n, 1)
        summary = {
            "sil_target": level,
            "fit_bound": bound,
            "fit_before": total,
            "fit_after": left,
            "feasible": bool(left <= bound * (1 + RELATIVE_TOLERANCE)),
            "area_overhead_percent": 100.0 * storage_share[0] * extra,
            "power_overhead_percent": 100.0 * storage_share[1] * extra,
            "structures": {name: int(np.count_nonzero(tech == i)) for i, name in enumerate(names) if i > 0},
            "protect_all": dict(protect_all),
        }
        yield MitigationPlan(tech, names, summary)
        del tech


def greedy_techniques(fit_per_structure: np.ndarray, *, accelerator: str, word_bits: int,
                      sil_targets=tuple(SIL_BOUNDS)) -> list[np.ndarray]:
    """The former plans' techniques (int8 (n,) per target): upgrades in descending FIT
    gain per area until the bound is met — the LP optimum up to the last upgrade, not
    always the cheapest. Kept as the baseline of ``bench/plans.py`` and its tests."""
    names, area, factor = technique_table(accelerator, word_bits)
    f = np.asarray(fit_per_structure, dtype=np.float64)
    n, total = f.size, float(f.sum())
    gain_step = factor[:-1] - factor[1:]
    ratio = gain_step / (area[1:] - area[:-1])
    index = np.int32 if n < 2**31 else np.int64
    orders = np.empty((ratio.size, n), dtype=index)
    for j, r in enumerate(ratio.tolist()):
        key = f * r
        np.negative(key, out=key)
        orders[j] = np.argsort(key, kind="stable")
        del key
    upgrading = [level for level in sil_targets if total > SIL_BOUNDS[level]]
    targets = np.array([(total - SIL_BOUNDS[level]) * (1 - 1e-12) for level in upgrading], dtype=np.float64)
    by_target = np.argsort(targets, kind="stable")
    counts = greedy_upgrade_counts(f, ratio, gain_step, orders, targets[by_target]) if upgrading else None
    techs = {upgrading[k]: counts[i] for i, k in enumerate(by_target.tolist())}
    return [techs.get(level, np.zeros(n, dtype=np.int8)) for level in sil_targets]
