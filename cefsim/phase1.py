"""Phase 1: the critical space and CEF of every stored bit (SPEC §5, paper Algorithm 1).

Two engines give identical results (tests compare them bit by bit):

- :func:`golden_fault_effect` is Algorithm 1 literally: flip the bit in a copy of the
  motion's words and run the CDM model's collision detection with the motion's own
  swept voxels as obstacles.
- :func:`run_phase1` / :func:`fault_effects` ask each accelerator's fast kernels
  (``cefsim.accelerators``) for the exact effect of every bit without simulation.

A fault site is ``(motion, address, bit)``; its global id is
``(image.indptr[motion] + address) * image.word_bits + bit`` (see ``Image.locate``).
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from .accelerators import EffectBuffers, Image, access_counts, accelerator_of, motion_slice
from .accelerators.base import Progress
from .archive import NpzRecord, array, parquet_writer
from .errors import require
from .grid import exposed_faces, to_mask

__all__ = [
    "FaultEffect",
    "FaultEffects",
    "Phase1Result",
    "access_counts",  # lives with the CDM models; re-exported as part of the Phase 1 API
    "cef_fractions",
    "fault_effects",
    "golden_fault_effect",
    "phase1_summary",
    "Phase1Summary",
    "Phase1Parts",
    "Phase1Index",
    "as_parts",
    "BitsParquetWriter",
    "report_blocks",
    "report_block_motions",
    "run_phase1",
    "swept_space",
    "write_bits_parquet",
]

PHASE1_BATCH = 1024  # motions per kernel call (bounds memory, paces progress)
# Fault sites per report block (see report_blocks): bounds the per-bit temporaries of the
# report's passes (~40 B per Phase-1 row) whatever the campaign.
REPORT_BLOCK_SITES = 1 << 22


# --- golden path ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FaultEffect:
    """Effect of one bit flip: ``critical`` ``C_b`` and ``added`` ``A_b`` (int32 voxels,
    ascending), ``cef`` (exposed faces) and ``cs_volume = |C_b|``."""

    critical: np.ndarray
    added: np.ndarray
    cef: int
    cs_volume: int


def swept_space(motion_set, motion: int) -> np.ndarray:
    """``S_m`` of one motion, int32 voxels ascending."""
    ip = motion_set.swept_indptr
    return np.asarray(motion_set.swept_voxels[ip[motion] : ip[motion + 1]], dtype=np.int32)


def golden_fault_effect(image: Image, motion_set, motion: int, address: int, bit: int) -> FaultEffect:
    """Algorithm 1 for one bit: fault injection into the CDM model."""
    acc, grid = accelerator_of(image), image.grid
    swept = swept_space(motion_set, motion)
    words = image.motion_words(motion).copy()
    words[address] ^= np.uint64(1) << np.uint64(bit)
    detected = acc.collision_vector(words, grid, swept)  # obstacles = S_m
    critical = swept[~detected]
    added = np.setdiff1d(acc.decode(words, grid), swept).astype(np.int32)
    cef = exposed_faces(critical, to_mask(swept, grid) | to_mask(added, grid), grid)
    return FaultEffect(critical=critical, added=added, cef=cef, cs_volume=int(critical.size))


# --- fast engine ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FaultEffects:
    """Effects of many sites, in ascending site order.

    Attributes
    ----------
    site : int64, shape (n,)
        Global site ids, ascending, unique.
    cef, cs_volume : int32, shape (n,)
    critical_indptr, added_indptr : int64, shape (n + 1,)
    critical_voxels, added_voxels : int32
        CSR: ``C_b`` of site ``i`` is ``critical_voxels[critical_indptr[i]:critical_indptr[i+1]]``
        (ascending), likewise ``A_b``.
    """

    site: np.ndarray
    cef: np.ndarray
    cs_volume: np.ndarray
    critical_indptr: np.ndarray
    critical_voxels: np.ndarray
    added_indptr: np.ndarray
    added_voxels: np.ndarray

    def __len__(self) -> int:
        return self.site.size

    def critical(self, i: int) -> np.ndarray:
        return self.critical_voxels[self.critical_indptr[i] : self.critical_indptr[i + 1]]

    def added(self, i: int) -> np.ndarray:
        return self.added_voxels[self.added_indptr[i] : self.added_indptr[i + 1]]


def _check_pair(image: Image, motion_set) -> None:
    require(
        image.n_motions == len(motion_set.swept_indptr) - 1 and image.grid == int(motion_set.grid),
        "motion_set",
        f"the image holds {image.n_motions} motions at G = {image.grid}, the motion set "
        f"{len(motion_set.swept_indptr) - 1} at G = {motion_set.grid}",
        "the motion set the image was encoded from",
    )


def _sorted_unique(values: np.ndarray) -> np.ndarray:
    """``np.unique`` for int arrays, without a copy when already ascending and unique
    (the usual case: Phase 1 rows), and sort-based otherwise (NumPy's hash unique is slow
    for millions of ids)."""
    if values.size and not np.all(values[1:] > values[:-1]):
        values = np.sort(values)
        values = values[np.concatenate([[True], values[1:] != values[:-1]])]
    return values


def _csr(counts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])


def fault_effects(image: Image, motion_set, sites: np.ndarray) -> FaultEffects:
    """Exact ``C_b``, ``A_b``, CEF and CS volume of arbitrary sites (fast engine).

    ``sites`` (global ids, any order, repeats allowed) are returned sorted and unique in
    ``FaultEffects.site``; look one up with ``np.searchsorted(effects.site, s)``.
    """
    _check_pair(image, motion_set)
    sites = _sorted_unique(np.asarray(sites, dtype=np.int64))
    require(
        sites.size == 0 or (sites[0] >= 0 and sites[-1] < image.fault_sites),
        "sites",
        "a site id is outside the image",
        f"0 ≤ site < {image.fault_sites}",
    )
    if sites.size == 0:
        none = np.zeros(0, dtype=np.int32)
        return FaultEffects(sites, none, none, np.zeros(1, np.int64), none, np.zeros(1, np.int64), none)
    acc = accelerator_of(image)
    motions = image.locate(sites[[0, -1]])[0]
    part = motion_slice(image, motion_set, int(motions[0]), int(motions[1]) + 1)
    context = acc.fault_context(part)
    local = sites - part.site_offset
    cef, cs, n_added = acc.site_effects(part, context, local, True, None)
    cip, aip = _csr(cs), _csr(n_added)
    out = EffectBuffers(cip, np.empty(cip[-1], dtype=np.int32), aip, np.empty(aip[-1], dtype=np.int32))
    acc.site_effects(part, context, local, True, out)
    return FaultEffects(sites, cef, cs, cip, out.critical_voxels, aip, out.added_voxels)


@dataclass(frozen=True, eq=False)
class Phase1Result(NpzRecord):
    """CEF and CS volume of every fault site of motions ``[motions[0], motions[1])``.

    Only sites with ``cef > 0`` or ``cs_volume > 0`` have a row; every other site has
    both zero. ``fault_sites`` counts all sites of those motions, unused A3 entries and
    A4 bits of empty voxels included.

    Attributes
    ----------
    site : int64, shape (R,), ascending global site ids.
    cef, cs_volume : int32, shape (R,)
    """

    accelerator: str
    word_bits: int
    fault_sites: int
    motions: tuple[int, int]
    site: np.ndarray = array(np.int64)
    cef: np.ndarray = array(np.int32)
    cs_volume: np.ndarray = array(np.int32)

    def cef_groups(self) -> tuple[np.ndarray, np.ndarray]:
        """``(values, counts)`` int64: bits per CEF value, ascending; the zero group
        (value 0, all sites without a row included) comes first."""
        values, counts = np.unique(self.cef[self.cef > 0], return_counts=True)
        zero = self.fault_sites - int(counts.sum())
        return np.concatenate([[0], values]).astype(np.int64), np.concatenate([[zero], counts]).astype(np.int64)

    def locate(self, image: Image) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(motion, address, bit)`` of every row."""
        return image.locate(self.site)

    def between(self, lo_site: int, hi_site: int) -> "Phase1Result":
        """The rows with ``lo_site ≤ site < hi_site`` (views, no copy); ``motions`` and
        ``fault_sites`` are not narrowed (use :meth:`Phase1Parts.rows_between`)."""
        a, b = np.searchsorted(self.site, [lo_site, hi_site])
        return Phase1Result(self.accelerator, self.word_bits, self.fault_sites, self.motions,
                            self.site[a:b], self.cef[a:b], self.cs_volume[a:b])

    @classmethod
    def merge(cls, parts: list["Phase1Result"]) -> "Phase1Result":
        """Concatenate shard results given in motion order (contiguous ranges)."""
        require(len(parts) > 0, "parts", "nothing to merge", "at least one Phase 1 result")
        for a, b in zip(parts, parts[1:]):
            require(
                a.motions[1] == b.motions[0] and (a.accelerator, a.word_bits) == (b.accelerator, b.word_bits),
                "parts",
                f"shard {b.motions} does not continue shard {a.motions} of the same accelerator",
                "contiguous shards in motion order",
            )
        return cls(
            accelerator=parts[0].accelerator,
            word_bits=parts[0].word_bits,
            fault_sites=sum(p.fault_sites for p in parts),
            motions=(parts[0].motions[0], parts[-1].motions[1]),
            site=np.concatenate([p.site for p in parts]),
            cef=np.concatenate([p.cef for p in parts]),
            cs_volume=np.concatenate([p.cs_volume for p in parts]),
        )


class Phase1Parts:
    """Phase 1 of a whole image kept as its parts (contiguous motion ranges, in motion
    order), each loaded only when needed: what every step after Phase 1 reads, so no
    process ever holds all rows (PUMA 761 × A1: ~6·10⁸ rows, ~10 GB).

    Parameters
    ----------
    ranges : [(start, stop)]  motion ranges of the parts, covering ``[0, n_motions)``
    summaries : [Phase1Summary]  one per part
    load : callable(i) -> Phase1Result  part ``i`` (called again whenever it is needed;
        the last part read is kept)
    image_indptr : int64 (M + 1,)  the image's word CSR (site bounds of motion ranges)
    """

    def __init__(self, ranges: Sequence[tuple[int, int]], summaries: Sequence["Phase1Summary"],
                 load: Callable[[int], Phase1Result], image_indptr: np.ndarray):
        require(len(ranges) == len(summaries) > 0, "parts", "no Phase 1 parts", "at least one part")
        for (a, b), (c, d) in zip(ranges, ranges[1:]):
            require(b == c, "parts", f"part ({c}, {d}) does not continue part ({a}, {b})", "contiguous parts")
        self.ranges = [(int(a), int(b)) for a, b in ranges]
        self.summaries = list(summaries)
        self._load = load
        self._last: tuple[int, Phase1Result] | None = None
        self.indptr = np.asarray(image_indptr, dtype=np.int64)
        self.accelerator = self.summaries[0].accelerator
        self.word_bits = int(self.summaries[0].word_bits)
        self.summary = sum(self.summaries[1:], self.summaries[0])
        self.fault_sites = int(self.summary.fault_sites)
        self.motions = (self.ranges[0][0], self.ranges[-1][1])
        self.bounds = [(int(self.indptr[a]) * self.word_bits, int(self.indptr[b]) * self.word_bits) for a, b in self.ranges]

    @classmethod
    def of(cls, parts: Sequence[Phase1Result], image: Image) -> "Phase1Parts":
        """Parts held in memory (tests, small campaigns); a merged result is one part."""
        parts = list(parts)
        return cls([p.motions for p in parts], [Phase1Summary.of(p) for p in parts], parts.__getitem__, image.indptr)

    def __len__(self) -> int:
        return len(self.ranges)

    def part(self, i: int) -> Phase1Result:
        if self._last is None or self._last[0] != i:
            self._last = None  # free the previous part before reading the next
            self._last = (i, self._load(i))
        return self._last[1]

    def __iter__(self) -> Iterator[Phase1Result]:
        return (self.part(i) for i in range(len(self)))

    def cef_groups(self) -> tuple[np.ndarray, np.ndarray]:
        return self.summary.cef_groups()

    def rows_between(self, lo_site: int, hi_site: int) -> Phase1Result:
        """The rows with ``lo_site ≤ site < hi_site``, read from the parts they lie in;
        ``fault_sites`` = ``hi_site − lo_site`` (bounds on word boundaries)."""
        pieces = [self.part(i).between(lo_site, hi_site) for i, (a, b) in enumerate(self.bounds) if a < hi_site and b > lo_site]
        cat = lambda name, dtype: (getattr(pieces[0], name) if len(pieces) == 1 else
                                   np.concatenate([np.zeros(0, dtype)] + [getattr(p, name) for p in pieces]))
        wb = self.word_bits
        first = int(np.searchsorted(self.indptr, lo_site // wb, side="right")) - 1
        last = int(np.searchsorted(self.indptr, hi_site // wb, side="left"))
        return Phase1Result(self.accelerator, wb, int(hi_site - lo_site), (first, last),
                            cat("site", np.int64), cat("cef", np.int32), cat("cs_volume", np.int32))


@dataclass(frozen=True, eq=False)
class Phase1Index:
    """What a store keeps of a Phase 1 besides its parts: their motion ranges and
    summaries (a few KB; ``Phase1Parts(index.ranges, index.summaries, load, indptr)``)."""

    ranges: list[tuple[int, int]]
    summaries: list["Phase1Summary"]

    def to_bytes(self) -> bytes:
        width = max(s.cef_rows.size for s in self.summaries)
        hist = np.zeros((len(self.summaries), width), np.int64)
        for i, s in enumerate(self.summaries):
            hist[i, : s.cef_rows.size] = s.cef_rows
        buf = io.BytesIO()
        np.savez(buf, accelerator=np.array(self.summaries[0].accelerator),
                 word_bits=np.array(self.summaries[0].word_bits, np.int64),
                 ranges=np.array(self.ranges, np.int64).reshape(-1, 2),
                 fault_sites=np.array([s.fault_sites for s in self.summaries], np.int64),
                 rows=np.array([s.rows for s in self.summaries], np.int64), cef_rows=hist)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Phase1Index":
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            acc, wb = str(z["accelerator"]), int(z["word_bits"])
            summaries = [Phase1Summary(acc, wb, int(f), int(r), np.trim_zeros(h, "b") if h.any() else h[:1].copy())
                         for f, r, h in zip(z["fault_sites"], z["rows"], z["cef_rows"])]
            return cls([(int(a), int(b)) for a, b in z["ranges"]], summaries)


def as_parts(phase1: "Phase1Result | Phase1Parts", image: Image) -> Phase1Parts:
    """``phase1`` as :class:`Phase1Parts` (a merged result becomes one part)."""
    return phase1 if isinstance(phase1, Phase1Parts) else Phase1Parts.of([phase1], image)


def report_block_motions(image: Image, block_sites: int | None = None) -> list[tuple[int, int]]:
    """Motion ranges ``[(start, stop)]`` of the report's passes over the bits: about
    ``block_sites`` fault sites each (at least one motion), cut from the image alone —
    so sums over blocks do not depend on how Phase 1 or 2 were sharded."""
    limit = REPORT_BLOCK_SITES if block_sites is None else int(block_sites)
    site_at = np.asarray(image.indptr, dtype=np.int64) * int(image.word_bits)
    out, m, n = [], 0, site_at.size - 1
    while m < n:
        stop = int(np.searchsorted(site_at, site_at[m] + limit, side="right")) - 1
        stop = min(n, max(stop, m + 1))
        out.append((m, stop))
        m = stop
    return out


def report_blocks(image: Image, block_sites: int | None = None) -> list[tuple[int, int]]:
    """Site ranges ``[(lo, hi)]`` of :func:`report_block_motions`."""
    wb = int(image.word_bits)
    blocks = [(int(image.indptr[a]) * wb, int(image.indptr[b]) * wb) for a, b in report_block_motions(image, block_sites)]
    return blocks or [(0, 0)]


def run_phase1(image: Image, motion_set, start: int = 0, stop: int | None = None, progress: Progress = None) -> Phase1Result:
    """Fast Phase 1 over motions ``[start, stop)``: CEF and CS volume of every bit.

    Identical to :func:`golden_fault_effect` on every bit. Sites each accelerator proves
    effect-free (unused A3 entries, A4 bits of empty voxels) are counted in
    ``fault_sites`` without computation.
    """
    _check_pair(image, motion_set)
    stop = image.n_motions if stop is None else stop
    require(0 <= start <= stop <= image.n_motions, "stop", f"motion range [{start}, {stop})", f"0 ≤ start ≤ stop ≤ {image.n_motions}")
    acc = accelerator_of(image)
    sites, cefs, volumes = [np.zeros(0, np.int64)], [np.zeros(0, np.int32)], [np.zeros(0, np.int32)]
    for lo in range(start, stop, PHASE1_BATCH):
        hi = min(stop, lo + PHASE1_BATCH)
        part = motion_slice(image, motion_set, lo, hi)
        context = acc.fault_context(part)
        local = acc.candidate_sites(part, context)
        cef, cs, _ = acc.site_effects(part, context, local, False, None)
        keep = (cef > 0) | (cs > 0)
        sites.append(local[keep] + part.site_offset)
        cefs.append(cef[keep])
        volumes.append(cs[keep])
        if progress is not None:
            progress(hi - start, stop - start)
    return Phase1Result(
        accelerator=image.accelerator,
        word_bits=image.word_bits,
        fault_sites=int(image.indptr[stop] - image.indptr[start]) * image.word_bits,
        motions=(start, stop),
        site=np.concatenate(sites),
        cef=np.concatenate(cefs),
        cs_volume=np.concatenate(volumes),
    )


# --- CEF distribution, summary and SPEC §11 export -----------------------------------


def cef_fractions(phase1: Phase1Result, above: tuple[int, ...] = (6, 10)) -> dict[str, float]:
    """Fraction of all fault sites with CEF 0 (``"cef_0"``) and with CEF above each
    threshold (``"cef_gt_<t>"``)."""
    return Phase1Summary.of(phase1).fractions(above)


@dataclass(frozen=True)
class Phase1Summary:
    """What the CEF groups need of Phase 1, mergeable over shards of any size.

    Attributes
    ----------
    accelerator : str
    word_bits, fault_sites, rows : int
        Fault sites covered, and those with a row (CEF or CS volume > 0).
    cef_rows : int64 (C,)
        Rows with CEF ``c`` at index ``c`` (index 0: rows with CEF 0 but CS volume > 0).
    """

    accelerator: str
    word_bits: int
    fault_sites: int
    rows: int
    cef_rows: np.ndarray

    @classmethod
    def of(cls, part: Phase1Result) -> "Phase1Summary":
        cef = np.asarray(part.cef)
        hist = np.bincount(cef, minlength=1).astype(np.int64) if cef.size else np.zeros(1, np.int64)
        return cls(part.accelerator, int(part.word_bits), int(part.fault_sites), int(cef.size), hist)

    def __add__(self, other: "Phase1Summary") -> "Phase1Summary":
        n = max(self.cef_rows.size, other.cef_rows.size)
        hist = np.zeros(n, np.int64)
        hist[: self.cef_rows.size] += self.cef_rows
        hist[: other.cef_rows.size] += other.cef_rows
        return Phase1Summary(self.accelerator, self.word_bits, self.fault_sites + other.fault_sites,
                             self.rows + other.rows, hist)

    def cef_groups(self) -> tuple[np.ndarray, np.ndarray]:
        """``(values, bits)`` int64 of every CEF group, the zero group first (as
        :meth:`Phase1Result.cef_groups`)."""
        values = np.flatnonzero(self.cef_rows[1:]) + 1
        bits = self.cef_rows[values]
        zero = self.fault_sites - int(bits.sum())
        return np.concatenate([[0], values]).astype(np.int64), np.concatenate([[zero], bits]).astype(np.int64)

    def fractions(self, above: tuple[int, ...] = (6, 10)) -> dict[str, float]:
        total = self.fault_sites
        nonzero = int(self.cef_rows[1:].sum())
        out = {"cef_0": 1.0 - nonzero / total if total else 0.0}
        for t in above:
            out[f"cef_gt_{t}"] = int(self.cef_rows[t + 1 :].sum()) / total if total else 0.0
        return out


def phase1_summary(phase1: Phase1Result | Phase1Summary) -> dict:
    """JSON-ready summary (``phase1-<acc>.json``): fault sites, CEF groups, fractions."""
    summary = phase1 if isinstance(phase1, Phase1Summary) else Phase1Summary.of(phase1)
    values, counts = summary.cef_groups()
    return {
        "accelerator": summary.accelerator,
        "word_bits": summary.word_bits,
        "fault_sites": int(summary.fault_sites),
        "rows": int(summary.rows),
        "cef_groups": [{"cef": int(v), "bits": int(c)} for v, c in zip(values, counts)],
        "fractions": summary.fractions(),
    }


# Rows per parquet row group: pyarrow's default, so that a file written part by part has
# the same bytes as one written from a single table.
BITS_ROW_GROUP = 1024 * 1024


class BitsParquetWriter:
    """Writes SPEC §11 ``bits-<acc>.parquet`` from Phase 1 parts given in motion order
    (bounded memory: one part and one row group at a time).

    Rows are ordered by (motion, address, bit); columns ``motion``, ``address``, ``bit``,
    ``cef``, ``cs_volume`` (int32) and one nullable int64 ``sdc_<density>`` column per
    name in ``sdc_names``. The bytes do not depend on how the motions were split.
    """

    def __init__(self, path, image: Image, sdc_names: list[str] | tuple[str, ...] = (),
                 float_names: list[str] | tuple[str, ...] = ()):
        import pyarrow as pa  # deferred: heavy, only the export needs it

        self._pa = pa
        self.image, self.sdc_names, self.float_names = image, tuple(sdc_names), tuple(float_names)
        fields = [(name, pa.int32()) for name in ("motion", "address", "bit", "cef", "cs_volume")]
        self.schema = pa.schema(fields + [(name, pa.int64()) for name in self.sdc_names]
                                + [(name, pa.float64()) for name in self.float_names])
        self._writer = parquet_writer(path, self.schema)
        self._pending: list = []
        self._pending_rows = 0
        self._next_motion = 0
        self._written = 0

    def write(self, part: Phase1Result, sdc_parts: dict | None = None, floats: dict | None = None) -> None:
        """Add the rows of one Phase 1 part (motions ``part.motions``, continuing the
        previous part) with the Phase 2 measurements of those motions: ``{"sdc_<density>":
        obj with site (int64) and sdc}`` (sites outside the part are ignored). ``floats``:
        ``{name: (site ascending, value)}`` of the ``float_names`` columns (0.0 elsewhere;
        a site with a non-zero value gets a row, e.g. the MCU ``bit_cef``)."""
        pa = self._pa
        lo, hi = part.motions
        require(lo == self._next_motion and part.accelerator == self.image.accelerator, "phase1",
                f"part {part.motions} does not continue at motion {self._next_motion}", "parts in motion order")
        self._next_motion = hi
        first, last = int(self.image.indptr[lo]) * self.image.word_bits, int(self.image.indptr[hi]) * self.image.word_bits
        measured = {}
        for name in self.sdc_names:
            m = (sdc_parts or {}).get(name)
            site = np.zeros(0, np.int64) if m is None else np.asarray(m.site, dtype=np.int64)
            sdc = np.zeros(0, np.int64) if m is None else np.asarray(m.sdc, dtype=np.int64)
            a, b = np.searchsorted(site, [first, last])
            measured[name] = (site[a:b], sdc[a:b])
        site = np.asarray(part.site, dtype=np.int64)
        # Rows: Phase 1's sites (ascending, unique; up to 10^8) plus the few measured sites
        # with SDC-C but no Phase-1 row, merged in place of a unique() over everything.
        valued = {}
        for name in self.float_names:
            vs, vv = (floats or {}).get(name, (np.zeros(0, np.int64), np.zeros(0)))
            vs, vv = np.asarray(vs, dtype=np.int64), np.asarray(vv, dtype=np.float64)
            a, b = np.searchsorted(vs, [first, last])
            valued[name] = (vs[a:b], vv[a:b])
        extra = np.unique(np.concatenate([np.zeros(0, np.int64)] + [s[c > 0] for s, c in measured.values()]
                                         + [s[v != 0] for s, v in valued.values()]))
        extra = extra[~_lookup(site, extra)[0]]
        rows = np.insert(site, np.searchsorted(site, extra), extra) if extra.size else site
        cef = np.zeros(rows.size, dtype=np.int32)
        cs = np.zeros(rows.size, dtype=np.int32)
        if extra.size:
            has, at = _lookup(site, rows)
            cef[has], cs[has] = part.cef[at], part.cs_volume[at]
        else:
            cef[:], cs[:] = part.cef, part.cs_volume
        motion, address, bit = self.image.locate(rows)
        columns = [pa.array(motion.astype(np.int32)), pa.array(address.astype(np.int32)),
                   pa.array(bit.astype(np.int32)), pa.array(cef), pa.array(cs)]
        for name in self.sdc_names:
            s, c = measured[name]
            # Look the (few) measured sites up among the rows, not every row among them.
            in_rows, at = _lookup(rows, s)
            counts = np.zeros(rows.size, dtype=np.int64)
            counts[at] = c[in_rows]
            unmeasured = np.ones(rows.size, dtype=bool)
            unmeasured[at] = False
            columns.append(pa.array(counts, mask=unmeasured))
        for name in self.float_names:
            s, v = valued[name]
            in_rows, at = _lookup(rows, s)
            values = np.zeros(rows.size, dtype=np.float64)
            values[at] = v[in_rows]
            columns.append(pa.array(values))
        self._pending.append(pa.Table.from_arrays(columns, schema=self.schema))
        self._pending_rows += rows.size
        self._flush(final=False)

    def _flush(self, final: bool) -> None:
        if not self._pending_rows or (not final and self._pending_rows < BITS_ROW_GROUP):
            return
        table = self._pa.concat_tables(self._pending).combine_chunks()
        n = table.num_rows if final else table.num_rows // BITS_ROW_GROUP * BITS_ROW_GROUP
        self._writer.write_table(table.slice(0, n), row_group_size=BITS_ROW_GROUP)
        self._written += n
        rest = table.slice(n)
        self._pending, self._pending_rows = ([rest], rest.num_rows) if rest.num_rows else ([], 0)

    def close(self) -> None:
        require(self._next_motion == self.image.indptr.size - 1, "phase1",
                f"parts end at motion {self._next_motion}", f"parts covering all {self.image.indptr.size - 1} motions")
        self._flush(final=True)
        if not self._written:  # as pyarrow writes an empty table: one empty row group
            self._writer.write_table(self.schema.empty_table())
        self._writer.close()


def write_bits_parquet(path, phase1: Phase1Result, image: Image, sdc_columns: dict | None = None) -> None:
    """Write SPEC §11 ``bits-<acc>.parquet`` to a path or binary file object from the
    whole (merged) Phase 1 result of ``image``; see :class:`BitsParquetWriter`.

    ``sdc_columns``: ``{"sdc_<density>": measurements}``, each with ``site`` (global ids,
    int64) and ``sdc`` (environments giving SDC-C per site), e.g. ``Phase2Counts``. A row
    whose site was not measured is null in that column; measured sites with a non-zero
    count get a row even without CEF.
    """
    require(
        (phase1.accelerator, phase1.fault_sites) == (image.accelerator, image.fault_sites),
        "phase1",
        "the Phase 1 result does not cover this image",
        "the merged Phase 1 result of the same image",
    )
    writer = BitsParquetWriter(path, image, list(sdc_columns or {}))
    writer.write(phase1, sdc_columns)
    writer.close()


def _lookup(keys: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For ascending ``keys``: ``(found bool per query, index into keys of the found ones)``."""
    at = np.searchsorted(keys, queries)
    found = at < keys.size
    found[found] = keys[at[found]] == queries[found]
    return found, at[found]
