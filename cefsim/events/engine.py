"""Phase 1 on event sites (SPEC §15): golden path, fast engine and their results.

- :func:`golden_event_effect` applies all flips of an event to a copy of the motion's
  words, then runs the CDM model's collision detection with ``S_m`` as obstacles and
  its decoder, exactly as :func:`cefsim.phase1.golden_fault_effect` does for one bit.
- :func:`run_event_phase1` / :func:`event_effects` ask the kernels of
  :mod:`cefsim.events.kernels` for the exact effect of every event; tests compare them
  with the golden path event by event.
- :func:`flip_effects` is the same engine on arbitrary flip sets (one per "event"),
  used for what SEC-DED lets through (:mod:`cefsim.analysis.ecc`).

Effects are returned as :class:`cefsim.phase1.FaultEffects` whose ``site`` holds event
ids, so the Phase 2 kernels (``cefsim.analysis.kernels``) evaluate events unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..accelerators import EffectBuffers, Image, accelerator_of, motion_slice
from ..accelerators.base import Progress, exposed_directions, output_arrays
from ..accelerators.box import _cover_counts
from ..archive import NpzRecord, array
from ..errors import require
from ..grid import check_grid, exposed_faces, to_mask
from ..phase1 import FaultEffect, FaultEffects, _check_pair, _csr, _sorted_unique, swept_space
from . import kernels
from .layout import (
    EventLayout,
    all_events,
    check_sizes,
    event_counts,
    event_flips,
    events_per_row,
    events_touching,
    valid_events,
)
from .layout import cell_position

EVENT_BATCH = 256  # motions per kernel call with event lists: a batch holds ~10⁶–10⁷ events
A4_BATCH = 1024  # A4 lists no events: its rows (~1 kB a motion) bound a batch, as in single-bit Phase 1
BOX_BATCH = 1024  # A2 lists no events either: its slots (16 B per event site, ~30 kB a motion) bound a batch


# --- golden path ---------------------------------------------------------------------


def golden_flip_effect(image: Image, motion_set, motion: int, flips) -> FaultEffect:
    """Algorithm 1 for a set of flips ``[(address within the motion, bit), …]`` of one
    motion, all applied to the stored words together."""
    acc, grid = accelerator_of(image), image.grid
    swept = swept_space(motion_set, motion)
    words = image.motion_words(motion).copy()
    for address, bit in flips:
        words[address] ^= np.uint64(1) << np.uint64(bit)
    detected = acc.collision_vector(words, grid, swept)  # obstacles = S_m
    critical = swept[~detected]
    added = np.setdiff1d(acc.decode(words, grid), swept).astype(np.int32)
    cef = exposed_faces(critical, to_mask(swept, grid) | to_mask(added, grid), grid)
    return FaultEffect(critical=critical, added=added, cef=cef, cs_volume=int(critical.size))


def golden_event_effect(image: Image, motion_set, layout: EventLayout, event_id: int) -> FaultEffect:
    """Algorithm 1 for one event site: every flip of the event at once."""
    motion = int(layout.locate([event_id])[0][0])
    return golden_flip_effect(image, motion_set, motion, layout.flips(int(event_id)))


# --- fast engine ---------------------------------------------------------------------


def _flip_kernel(image: Image, part, flip_ptr, flip_word, flip_mask, motion_ptr, with_added, out, context=None):
    """Run the accelerator's event kernel on one motion slice; ``flip_word`` local."""
    k = check_grid(part.grid)
    arrays = output_arrays(out)
    name = image.accelerator
    if name == "A1":
        return kernels.voxel_register_events(
            part.words, part.word_indptr, part.voxels, part.voxel_indptr, k, flip_ptr, flip_word, flip_mask, motion_ptr, *arrays
        )
    if name == "A4":
        return kernels.flat_octree_events(
            part.word_indptr, part.voxels, part.voxel_indptr, k, flip_ptr, flip_word, flip_mask, motion_ptr, *arrays
        )
    if name == "A2":
        if context is None:
            context = _context(image, part)
        return kernels.box_register_events(
            part.words, part.word_indptr, part.voxels, part.voxel_indptr, *context, part.grid, k,
            flip_ptr, flip_word, flip_mask, motion_ptr, with_added, *arrays,
        )  # fmt: skip
    acc = accelerator_of(image)  # A3: the address width the image's words carry
    if context is None:
        context = acc.fault_context(part)
    codes, by_code, exposed, cube = context
    return kernels.octree_events(
        part.words, part.word_indptr, part.voxels, part.voxel_indptr, codes, by_code, exposed, cube, part.grid, k,
        acc.entries - 1, int(np.diff(part.voxel_indptr).max(initial=0)),
        flip_ptr, flip_word, flip_mask, motion_ptr, with_added, *arrays,
    )  # fmt: skip


def _context(image: Image, part):
    k = check_grid(part.grid)
    if image.accelerator == "A2":
        exposed = exposed_directions(part.voxels, part.voxel_indptr, k)
        return (
            exposed,
            np.bitwise_count(exposed).astype(np.int8),
            _cover_counts(part.words, part.word_indptr, part.voxels, part.voxel_indptr, part.grid, k),
        )
    if image.accelerator in ("A3", "A3_scaled"):
        return accelerator_of(image).fault_context(part)
    return None


def _empty_effects(ids: np.ndarray) -> FaultEffects:
    none = np.zeros(0, dtype=np.int32)
    return FaultEffects(ids, none, none, np.zeros(1, np.int64), none, np.zeros(1, np.int64), none)


def _flip_setup(image: Image, motion_set, flip_ptr, flip_word):
    """The motion slice of ascending flip sets, their CSR by local motion and local words."""
    first_word = flip_word[flip_ptr[:-1][np.diff(flip_ptr) > 0]]
    motion_of = np.searchsorted(image.indptr, first_word, side="right") - 1
    require(bool(np.all(np.diff(motion_of) >= 0)), "flips", "flip sets are not in motion order", "ascending motions")
    part = motion_slice(image, motion_set, int(motion_of[0]), int(motion_of[-1]) + 1)
    # sets per local motion; empty sets take their neighbour's motion (they add nothing)
    n = flip_ptr.size - 1
    nonempty = np.diff(flip_ptr) > 0
    set_motion = np.zeros(n, dtype=np.int64)
    set_motion[nonempty] = motion_of - part.first
    set_motion = np.maximum.accumulate(set_motion)
    motion_ptr = np.searchsorted(set_motion, np.arange(part.n_motions + 1)).astype(np.int64)
    return part, motion_ptr, flip_word - part.word_offset


def flip_cef(image: Image, motion_set, flip_ptr, flip_word, flip_mask) -> tuple[np.ndarray, np.ndarray]:
    """``(cef, cs_volume)`` int32 of flip sets (as :func:`flip_effects`, without the
    voxel lists: what Phase 1 needs)."""
    _check_pair(image, motion_set)
    flip_ptr = np.asarray(flip_ptr, dtype=np.int64)
    flip_word = np.asarray(flip_word, dtype=np.int64)
    n = flip_ptr.size - 1
    if flip_word.size == 0:
        return np.zeros(n, np.int32), np.zeros(n, np.int32)
    part, motion_ptr, local = _flip_setup(image, motion_set, flip_ptr, flip_word)
    cef, cs, _ = _flip_kernel(image, part, flip_ptr, local, np.asarray(flip_mask, dtype=np.uint64), motion_ptr, False, None)
    return cef, cs


def flip_effects(image: Image, motion_set, flip_ptr, flip_word, flip_mask, labels=None) -> FaultEffects:
    """Exact ``C``, ``A``, CEF and CS volume of arbitrary flip sets (fast engine).

    Parameters
    ----------
    flip_ptr : int64 (n + 1,)
        Set ``e`` owns entries ``flip_ptr[e]:flip_ptr[e+1]``; sets must be in ascending
        motion order and each within one motion (an empty set has no effect).
    flip_word : int64
        Global word address, ascending and distinct within a set.
    flip_mask : uint64
        Bits flipped in that word.
    labels : int64 (n,), optional
        Stored as ``FaultEffects.site`` (default ``arange(n)``).
    """
    _check_pair(image, motion_set)
    flip_ptr = np.asarray(flip_ptr, dtype=np.int64)
    flip_word = np.asarray(flip_word, dtype=np.int64)
    flip_mask = np.asarray(flip_mask, dtype=np.uint64)
    n = flip_ptr.size - 1
    labels = np.arange(n, dtype=np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    if n == 0 or flip_word.size == 0:
        out = _empty_effects(labels)
        return FaultEffects(labels, np.zeros(n, np.int32), np.zeros(n, np.int32), np.zeros(n + 1, np.int64), out.critical_voxels,
                            np.zeros(n + 1, np.int64), out.added_voxels)  # fmt: skip
    part, motion_ptr, local = _flip_setup(image, motion_set, flip_ptr, flip_word)
    context = _context(image, part)
    cef, cs, n_added = _flip_kernel(image, part, flip_ptr, local, flip_mask, motion_ptr, True, None, context)
    cip, aip = _csr(cs), _csr(n_added)
    out = EffectBuffers(cip, np.empty(cip[-1], dtype=np.int32), aip, np.empty(aip[-1], dtype=np.int32))
    _flip_kernel(image, part, flip_ptr, local, flip_mask, motion_ptr, True, out, context)
    return FaultEffects(labels, cef, cs, cip, out.critical_voxels, aip, out.added_voxels)


def event_effects(image: Image, motion_set, layout: EventLayout, ids: np.ndarray) -> FaultEffects:
    """Exact effects of event sites (any order, repeats allowed; returned sorted and
    unique in ``FaultEffects.site``). Ids that are no event site are refused."""
    ids = _sorted_unique(np.asarray(ids, dtype=np.int64))
    require(bool(np.all(valid_events(layout, ids))), "events", "an id is not an event site of this layout", "ids from the event enumeration")
    if ids.size == 0:
        return _empty_effects(ids)
    return flip_effects(image, motion_set, *event_flips(layout, ids), labels=ids)


def candidate_events(image: Image, motion_set, layout: EventLayout, sizes, start: int, stop: int) -> np.ndarray:
    """Event ids of motions ``[start, stop)`` outside of which every event provably has
    no effect: all events for A1/A2; events touching a swept voxel's bit for A4; events
    touching an entry the fault-free traversal reads for A3 (the single-bit engine's
    ``candidate_sites`` argument, applied to each cell)."""
    if image.accelerator in ("A1", "A2"):
        return all_events(layout, sizes, start, stop)
    part = motion_slice(image, motion_set, start, stop)
    if image.accelerator == "A4":
        counts = np.diff(part.voxel_indptr)
        word = np.repeat(image.indptr[start:stop], counts) + (part.voxels.astype(np.int64) >> 6)
        return events_touching(layout, sizes, word, part.voxels.astype(np.int64) & 63)
    cube = accelerator_of(image).fault_context(part)[3]
    used = np.flatnonzero(cube[:, 3] > 0) + part.word_offset
    wb = image.word_bits
    return events_touching(layout, sizes, np.repeat(used, wb), np.tile(np.arange(wb), used.size))


@dataclass(frozen=True, eq=False)
class EventPhase1Result(NpzRecord):
    """CEF and CS volume of every event site of motions ``[motions[0], motions[1])``.

    Only events with ``cef > 0`` or ``cs_volume > 0`` have a row; ``events[i]`` counts
    all event sites of ``sizes[i]`` in those motions (the ``N_k`` of ``P(SDC | k)``).

    Attributes
    ----------
    accelerator : str
    word_bits, interleave : int
    sizes : int64 (S,), ascending
    events : int64 (S,)
    motions : (start, stop)
    event : int64 (R,), ascending event ids (:mod:`cefsim.events.layout`)
    cef, cs_volume : int32 (R,)
    """

    accelerator: str
    word_bits: int
    interleave: int
    sizes: np.ndarray = array(np.int64)
    events: np.ndarray = array(np.int64)
    motions: tuple[int, int]
    event: np.ndarray = array(np.int64)
    cef: np.ndarray = array(np.int32)
    cs_volume: np.ndarray = array(np.int32)

    @property
    def size(self) -> np.ndarray:
        """Event size of every row (int64)."""
        return self.event % 8 + 1

    def cef_groups(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """``(values, counts)`` int64: events of ``size`` per CEF value, zero group first."""
        i = int(np.searchsorted(self.sizes, size))
        require(i < self.sizes.size and self.sizes[i] == size, "size", f"no events of size {size}", f"{self.sizes.tolist()}")
        cef = self.cef[(self.size == size) & (self.cef > 0)]
        values, counts = np.unique(cef, return_counts=True)
        zero = int(self.events[i]) - int(counts.sum())
        return np.concatenate([[0], values]).astype(np.int64), np.concatenate([[zero], counts]).astype(np.int64)

    @classmethod
    def merge(cls, parts: list["EventPhase1Result"]) -> "EventPhase1Result":
        """Concatenate shard results given in motion order (contiguous ranges)."""
        require(len(parts) > 0, "parts", "nothing to merge", "at least one event Phase 1 result")
        for a, b in zip(parts, parts[1:]):
            require(
                a.motions[1] == b.motions[0]
                and (a.accelerator, a.word_bits, a.interleave) == (b.accelerator, b.word_bits, b.interleave)
                and np.array_equal(a.sizes, b.sizes),
                "parts",
                f"shard {b.motions} does not continue shard {a.motions} of the same accelerator and fault model",
                "contiguous shards in motion order",
            )
        p = parts[0]
        return cls(
            accelerator=p.accelerator,
            word_bits=p.word_bits,
            interleave=p.interleave,
            sizes=p.sizes,
            events=np.sum([q.events for q in parts], axis=0).astype(np.int64),
            motions=(p.motions[0], parts[-1].motions[1]),
            event=np.concatenate([q.event for q in parts]),
            cef=np.concatenate([q.cef for q in parts]),
            cs_volume=np.concatenate([q.cs_volume for q in parts]),
        )


def motion_event_counts(layout: EventLayout, sizes: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Event sites of all ``sizes`` of each motion ``[start, stop)`` (int64)."""
    n_words = np.diff(layout.word_indptr[start : stop + 1])
    I = layout.interleave
    full, last = n_words // I, n_words % I
    out = np.zeros(n_words.size, dtype=np.int64)
    for k in sizes.tolist():
        out += full * int(events_per_row(np.array([I]), layout.word_bits, I, k)[0])
        out += np.where(last > 0, events_per_row(last, layout.word_bits, I, k), 0)
    return out


def box_levels(sizes: np.ndarray, interleave: int) -> tuple[int, int]:
    """Cover levels of A2's Phase 1 tables ``(counts and faces, exposed directions)``.

    An event touches at most ``min(size, I)`` boxes, so no critical voxel lies deeper;
    direction tables (needed only beside a growing box) one level less: a level-c voxel
    next to a grown box needs ``c`` losing boxes and another, growing one, unless a word
    takes several flips (both at once). Events beyond the tables are visited (exact).
    """
    levels = min(int(sizes[-1]), interleave, kernels.BOX_LEVELS)
    return levels, max(1, levels - 1)


def _phase1_rows(image: Image, motion_set, layout: EventLayout, sizes: np.ndarray, lo: int, hi: int):
    """``(event, cef, cs_volume)`` of the events of motions ``[lo, hi)`` with an effect."""
    events = candidate_events(image, motion_set, layout, sizes, lo, hi)
    if events.size == 0:
        return events, np.zeros(0, np.int32), np.zeros(0, np.int32)
    part = motion_slice(image, motion_set, lo, hi)
    flip_ptr, flip_word, flip_mask = event_flips(layout, events)
    motion_ptr = np.searchsorted(events, layout.row_indptr[lo : hi + 1] * layout.columns * 8).astype(np.int64)
    cef, cs, _ = _flip_kernel(image, part, flip_ptr, flip_word - part.word_offset, flip_mask, motion_ptr, False, None)
    keep = (cef > 0) | (cs > 0)
    return events[keep], cef[keep], cs[keep]


def box_phase1(image: Image, motion_set, layout: EventLayout, sizes: np.ndarray, start: int, stop: int, progress=None,
               secded: bool = False):  # fmt: skip
    """``(event, cef, cs_volume)`` of A2's events of motions ``[start, stop)`` with an
    effect (with ``secded``: of what SEC-DED on every word lets through). Events are
    enumerated in the kernel, each from per-level tables (``kernels.box_register_phase1``;
    a motion's slot: its event sites, :func:`slotted_rows`)."""
    levels, e_levels = box_levels(sizes, layout.interleave)

    def batch(lo, hi, out_ptr, *scratch):
        part = motion_slice(image, motion_set, lo, hi)
        return kernels.box_register_phase1(
            part.words, part.word_indptr, part.voxels, part.voxel_indptr, part.grid, check_grid(part.grid),
            layout.row_indptr[lo : hi + 1], layout.interleave, sizes, levels, e_levels, secded, out_ptr, *scratch,
        )  # fmt: skip

    return slotted_rows(motion_event_counts(layout, sizes, start, stop), start, stop, BOX_BATCH, batch, progress)


def flat_phase1(image: Image, motion_set, layout: EventLayout, sizes: np.ndarray, start: int, stop: int, progress=None):
    """``(event, cef, cs_volume)`` of A4's events of motions ``[start, stop)`` with an
    effect: enumerated in the kernel from the swept voxels (``kernels.flat_octree_phase1``;
    a motion's slot: its swept voxels × the sum of the sizes, :func:`slotted_rows`)."""

    def batch(lo, hi, out_ptr, *scratch):
        part = motion_slice(image, motion_set, lo, hi)
        return kernels.flat_octree_phase1(
            part.word_indptr, part.voxels, part.voxel_indptr, check_grid(part.grid),
            layout.row_indptr[lo : hi + 1], layout.interleave, sizes, out_ptr, *scratch,
        )  # fmt: skip

    bound = np.diff(np.asarray(motion_set.swept_indptr[start : stop + 1], dtype=np.int64)) * int(sizes.sum())
    return slotted_rows(bound, start, stop, A4_BATCH, batch, progress)


def slotted_rows(bound: np.ndarray, start: int, stop: int, batch_motions: int, batch, progress=None):
    """``(event, cef, cs_volume)`` of a kernel that writes each motion's rows into its own
    slot: ``bound`` (int64, one per motion of ``[start, stop)``) the slots' sizes;
    ``batch(lo, hi, out_ptr, ids, cef, cs)`` runs the kernel on motions ``[lo, hi)`` into
    scratch slots (one scratch reused by every batch) and returns each motion's rows. They
    are compacted straight into arrays sized for every slot, of which only the rows' pages
    are ever touched (no per-batch result and no concatenation: each row is written
    twice, and the pages of first touch — the VM's cost — are those of the scratch and of
    the rows); the result is a view of their first rows."""
    cuts = list(range(start, stop, batch_motions)) + [stop]
    per_batch = [int(bound[a - start : b - start].sum()) for a, b in zip(cuts, cuts[1:])]
    scratch = [np.empty(max(per_batch, default=0), dtype) for dtype in (np.int64, np.int32, np.int32)]
    out = [np.empty(int(bound.sum()), dtype) for dtype in (np.int64, np.int32, np.int32)]
    pos = 0
    for lo, hi in zip(cuts, cuts[1:]):
        out_ptr = np.concatenate([[0], np.cumsum(bound[lo - start : hi - start])]).astype(np.int64)
        n_rows = batch(lo, hi, out_ptr, *scratch)
        pos = kernels.compact_rows_into(out_ptr, n_rows, *scratch, *out, pos)
        if progress is not None:
            progress(hi - start, stop - start)
    return tuple(a[:pos] for a in out)


def run_event_phase1(
    image: Image, motion_set, layout: EventLayout, sizes, start: int = 0, stop: int | None = None, progress: Progress = None
) -> EventPhase1Result:
    """Fast Phase 1 over the event sites of ``sizes`` in motions ``[start, stop)``.

    Identical to :func:`golden_event_effect` on every event; events provably without
    effect (:func:`candidate_events`) are counted in ``events`` without computation.
    """
    _check_pair(image, motion_set)
    sizes = check_sizes(sizes)
    stop = image.n_motions if stop is None else stop
    require(0 <= start <= stop <= image.n_motions, "stop", f"motion range [{start}, {stop})", f"0 ≤ start ≤ stop ≤ {image.n_motions}")
    if image.accelerator in ("A2", "A4"):  # events enumerated in the kernel, written into slots
        phase1 = box_phase1 if image.accelerator == "A2" else flat_phase1
        event, cef, cs = phase1(image, motion_set, layout, sizes, start, stop, progress)
        return EventPhase1Result(image.accelerator, image.word_bits, layout.interleave, sizes,
                                 event_counts(layout, sizes, start, stop), (start, stop), event, cef, cs)
    ids, cefs, volumes = [np.zeros(0, np.int64)], [np.zeros(0, np.int32)], [np.zeros(0, np.int32)]
    batch = A4_BATCH if image.accelerator == "A4" else EVENT_BATCH
    for lo in range(start, stop, batch):
        hi = min(stop, lo + batch)
        rows = _phase1_rows(image, motion_set, layout, sizes, lo, hi)
        for out, part in zip((ids, cefs, volumes), rows):
            out.append(part)
        if progress is not None:
            progress(hi - start, stop - start)
    return EventPhase1Result(
        accelerator=image.accelerator,
        word_bits=image.word_bits,
        interleave=layout.interleave,
        sizes=sizes,
        events=event_counts(layout, sizes, start, stop),
        motions=(start, stop),
        event=np.concatenate(ids),
        cef=np.concatenate(cefs),
        cs_volume=np.concatenate(volumes),
    )


# --- CEF of a bit as the average over the events touching it ------------------------


def touching_counts(layout: EventLayout, size: int, word: np.ndarray, bit: np.ndarray) -> np.ndarray:
    """Number of event sites of ``size`` that flip each given cell (global word, bit)."""

    row, column, width = cell_position(layout, word, bit)
    I, C = layout.interleave, layout.columns
    n = np.zeros(np.shape(row), dtype=np.int64)
    for t in range(size):  # start c = column − t
        c = column - t
        ok = (c >= 0) & (c + size <= C) & ((width >= I) | (c % I + size <= width))
        n += ok
    return n


def bit_cef(phase1: EventPhase1Result, layout: EventLayout, shares: dict) -> tuple[np.ndarray, np.ndarray]:
    """CEF of a bit as the share-weighted average over the events touching it (the
    paper's "average of CEF for different multi-bit fault combinations")::

        CEF(b) = Σ_k share_k · mean{CEF(e) : e of size k flips b}

    With ``{1: 1.0}`` this is the single-bit CEF. Computed from one shard's rows (events
    only touch their own motion's bits).

    Returns ``(site, cef)``: global single-bit site ids (int64, ascending, as in
    ``cefsim.phase1``) of every bit with a non-zero average, and the average (float64).
    """
    shares = {int(k): float(v) for k, v in shares.items()}
    rows = phase1.cef > 0
    event, cef = phase1.event[rows], phase1.cef[rows].astype(np.float64)
    flip_ptr, flip_word, flip_mask = event_flips(layout, event)
    per_word_event = np.repeat(np.arange(event.size), np.diff(flip_ptr))
    bits = np.unpackbits(flip_mask.astype("<u8").view(np.uint8).reshape(-1, 8), axis=1, bitorder="little")
    entry, bit = np.nonzero(bits)
    word = flip_word[entry]
    ev = per_word_event[entry]
    size = event[ev] % 8 + 1
    weight = np.array([shares.get(int(s), 0.0) for s in range(9)])[size]
    n_touch = np.ones(word.size, dtype=np.int64)
    for k in np.unique(size):
        sel = size == k
        n_touch[sel] = touching_counts(layout, int(k), word[sel], bit[sel])
    site = word * layout.word_bits + bit
    value = weight * cef[ev] / n_touch
    uniq, inverse = np.unique(site, return_inverse=True)
    total = np.bincount(inverse, weights=value, minlength=uniq.size)
    keep = total > 0
    return uniq[keep], total[keep]
