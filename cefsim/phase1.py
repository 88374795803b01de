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
from dataclasses import dataclass

import numpy as np

from .accelerators import EffectBuffers, Image, access_counts, accelerator_of, motion_slice
from .accelerators.base import Progress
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
    "run_phase1",
    "swept_space",
    "write_bits_parquet",
]

PHASE1_BATCH = 1024  # motions per kernel call (bounds memory, paces progress)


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
class Phase1Result:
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
    site: np.ndarray
    cef: np.ndarray
    cs_volume: np.ndarray

    def cef_groups(self) -> tuple[np.ndarray, np.ndarray]:
        """``(values, counts)`` int64: bits per CEF value, ascending; the zero group
        (value 0, all sites without a row included) comes first."""
        values, counts = np.unique(self.cef[self.cef > 0], return_counts=True)
        zero = self.fault_sites - int(counts.sum())
        return np.concatenate([[0], values]).astype(np.int64), np.concatenate([[zero], counts]).astype(np.int64)

    def locate(self, image: Image) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(motion, address, bit)`` of every row."""
        return image.locate(self.site)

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

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez(
            buf,
            accelerator=np.array(self.accelerator),
            word_bits=np.array(self.word_bits, dtype=np.int64),
            fault_sites=np.array(self.fault_sites, dtype=np.int64),
            motions=np.array(self.motions, dtype=np.int64),
            site=self.site,
            cef=self.cef,
            cs_volume=self.cs_volume,
        )
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Phase1Result":
        with np.load(io.BytesIO(data), allow_pickle=False) as a:
            return cls(
                accelerator=str(a["accelerator"]),
                word_bits=int(a["word_bits"]),
                fault_sites=int(a["fault_sites"]),
                motions=tuple(int(m) for m in a["motions"]),
                site=a["site"].astype(np.int64),
                cef=a["cef"].astype(np.int32),
                cs_volume=a["cs_volume"].astype(np.int32),
            )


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
    total = phase1.fault_sites
    out = {"cef_0": 1.0 - np.count_nonzero(phase1.cef) / total if total else 0.0}
    for t in above:
        out[f"cef_gt_{t}"] = np.count_nonzero(phase1.cef > t) / total if total else 0.0
    return out


def phase1_summary(phase1: Phase1Result) -> dict:
    """JSON-ready summary (``phase1-<acc>.json``): fault sites, CEF groups, fractions."""
    values, counts = phase1.cef_groups()
    return {
        "accelerator": phase1.accelerator,
        "word_bits": phase1.word_bits,
        "fault_sites": int(phase1.fault_sites),
        "rows": int(phase1.site.size),
        "cef_groups": [{"cef": int(v), "bits": int(c)} for v, c in zip(values, counts)],
        "fractions": cef_fractions(phase1),
    }


def write_bits_parquet(path, phase1: Phase1Result, image: Image, sdc_columns: dict | None = None) -> None:
    """Write SPEC §11 ``bits-<acc>.parquet`` to a path or binary file object.

    Parameters
    ----------
    phase1 : the full (merged) Phase 1 result of ``image``.
    sdc_columns : ``{"sdc_<density>": measurements}``, optional
        Phase 2 measurements per column, each with ``site`` (global ids, int64) and
        ``sdc`` (environments giving SDC-C per site), e.g. ``Phase2Counts``. A row whose
        site was not measured is null in that column. Measured sites with a non-zero
        count get a row even without CEF.

    Rows are ordered by (motion, address, bit); columns ``motion``, ``address``, ``bit``,
    ``cef``, ``cs_volume`` (int32) and the ``sdc_*`` columns (int64, nullable).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    require(
        (phase1.accelerator, phase1.fault_sites) == (image.accelerator, image.fault_sites),
        "phase1",
        "the Phase 1 result does not cover this image",
        "the merged Phase 1 result of the same image",
    )
    measured = {
        name: (np.asarray(m.site, dtype=np.int64), np.asarray(m.sdc, dtype=np.int64))
        for name, m in (sdc_columns or {}).items()
    }
    # Rows: Phase 1's sites (ascending, unique; up to 10^8) plus the few measured sites
    # with SDC-C but no Phase-1 row, merged in place of a unique() over everything.
    extra = np.unique(np.concatenate([np.zeros(0, np.int64)] + [s[c > 0] for s, c in measured.values()]))
    extra = extra[~_lookup(phase1.site, extra)[0]]
    rows = np.insert(phase1.site, np.searchsorted(phase1.site, extra), extra) if extra.size else phase1.site
    cef = np.zeros(rows.size, dtype=np.int32)
    cs = np.zeros(rows.size, dtype=np.int32)
    if extra.size:
        has, at = _lookup(phase1.site, rows)
        cef[has], cs[has] = phase1.cef[at], phase1.cs_volume[at]
    else:
        cef[:], cs[:] = phase1.cef, phase1.cs_volume
    motion, address, bit = image.locate(rows)
    columns = {
        "motion": pa.array(motion.astype(np.int32)),
        "address": pa.array(address.astype(np.int32)),
        "bit": pa.array(bit.astype(np.int32)),
        "cef": pa.array(cef),
        "cs_volume": pa.array(cs),
    }
    for name, (s, c) in measured.items():
        # Look the (few) measured sites up among the rows, not every row among them.
        in_rows, at = _lookup(rows, s)
        counts = np.zeros(rows.size, dtype=np.int64)
        counts[at] = c[in_rows]
        unmeasured = np.ones(rows.size, dtype=bool)
        unmeasured[at] = False
        columns[name] = pa.array(counts, mask=unmeasured)
    pq.write_table(pa.table(columns), path)


def _lookup(keys: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For ascending ``keys``: ``(found bool per query, index into keys of the found ones)``."""
    at = np.searchsorted(keys, queries)
    found = at < keys.size
    found[found] = keys[at[found]] == queries[found]
    return found, at[found]
