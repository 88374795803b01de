"""SEC-DED ECC per word under multi-cell upsets (SPEC §15).

Per word an event flips ``n`` cells: ``n = 1`` is corrected, ``n = 2`` detected (a DUE,
a detected uncorrectable error), ``n ≥ 3`` passes uncorrected (the word keeps its faulty
content, as flipped; a real decoder may miscorrect a third bit, which is not modelled).
An event's outcome under ECC:

- ``CORRECTED``: every word it touches has one flip — no effect;
- ``DUE``: some word has exactly two flips — the read raises an error, counted as DUE
  FIT apart from SDC FIT, whatever the other words hold;
- ``PASSES``: otherwise, and some word has ≥ 3 flips — the flips of those words (the
  *residual*) reach the CDM model and are evaluated like an event.

Check bits are not cells of the row layout (an upset of check bits only is corrected or
detected with its word). Interleaving ``I ≥ 2`` spreads adjacent cells over words, so
e.g. a 3-cell event at ``I = 4`` becomes three corrected single flips.

Rates: an event of size ``k`` has weight ``share_k / N_k`` among the events; the DUE FIT
is ``|bits_CDM|/2^20 · FIT_raw · N · Σ_k share_k · P(DUE | k)``, the SDC FIT under ECC
the SPEC §15 formula with the residual's ``P(SDC | k)``.
"""

from __future__ import annotations

import numpy as np

from ..errors import require
from .fit import fit_rate
from ..events.engine import EVENT_BATCH, EventPhase1Result, box_phase1, candidate_events, flip_cef
from ..events.layout import EventLayout, all_events, check_sizes, event_counts, event_flips
from .event_sdc import flip_sdc_counts

CORRECTED, DUE, PASSES = 0, 1, 2
OUTCOMES = {CORRECTED: "corrected", DUE: "due", PASSES: "passes"}


def word_flip_counts(flip_mask: np.ndarray) -> np.ndarray:
    """Flips per word entry (int64, like ``flip_mask``)."""
    return np.bitwise_count(np.asarray(flip_mask, dtype=np.uint64)).astype(np.int64)


def ecc_outcome(flip_ptr: np.ndarray, flip_mask: np.ndarray) -> np.ndarray:
    """Outcome (int8: ``CORRECTED``, ``DUE``, ``PASSES``) of each event given its flips
    per word (CSR as :func:`cefsim.events.event_flips`)."""
    flip_ptr = np.asarray(flip_ptr, dtype=np.int64)
    n = flip_ptr.size - 1
    per_word = word_flip_counts(flip_mask)
    event = np.repeat(np.arange(n), np.diff(flip_ptr))
    has_two = np.bincount(event, weights=per_word == 2, minlength=n) > 0
    has_many = np.bincount(event, weights=per_word >= 3, minlength=n) > 0
    out = np.full(n, CORRECTED, dtype=np.int8)
    out[has_many] = PASSES
    out[has_two] = DUE
    return out


def ecc_residual(flip_ptr, flip_word, flip_mask) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What SEC-DED lets through: ``(outcome, res_ptr, res_word, res_mask)``, the
    residual flips (words with ≥ 3 flips) of each ``PASSES`` event, empty for the others."""
    flip_ptr = np.asarray(flip_ptr, dtype=np.int64)
    flip_word = np.asarray(flip_word, dtype=np.int64)
    flip_mask = np.asarray(flip_mask, dtype=np.uint64)
    outcome = ecc_outcome(flip_ptr, flip_mask)
    event = np.repeat(np.arange(flip_ptr.size - 1), np.diff(flip_ptr))
    keep = (word_flip_counts(flip_mask) >= 3) & (outcome[event] == PASSES)
    res_ptr = np.concatenate([[0], np.cumsum(np.bincount(event[keep], minlength=flip_ptr.size - 1))]).astype(np.int64)
    return outcome, res_ptr, flip_word[keep], flip_mask[keep]


def ecc_event_counts(layout, sizes, start: int = 0, stop: int | None = None) -> dict[int, dict[str, int]]:
    """Event sites of each size in motions ``[start, stop)`` by ECC outcome:
    ``{k: {"corrected": n, "due": n, "passes": n}}``.

    The outcome depends only on the start column, the size, ``I`` and the words of the
    row, so one representative row per row width is classified and multiplied by the
    number of such rows (no enumeration of the ~10⁹ events of A4).
    """

    stop = layout.n_motions if stop is None else stop
    sizes = check_sizes(sizes)
    I = layout.interleave
    n_words = np.diff(layout.word_indptr[start : stop + 1])
    full = int((n_words // I).sum())
    last = n_words % I
    widths, short_rows = np.unique(last[last > 0], return_counts=True)
    out = {int(k): {name: 0 for name in OUTCOMES.values()} for k in sizes}
    for width, rows in [(I, full)] + list(zip(widths.tolist(), short_rows.tolist())):
        if rows == 0:
            continue
        one_row = EventLayout(layout.accelerator, layout.word_bits, I, np.array([0, width]), np.array([0, 1]))
        ids = all_events(one_row, sizes)
        flip_ptr, _, flip_mask = event_flips(one_row, ids)
        outcome = ecc_outcome(flip_ptr, flip_mask)
        size = ids % 8 + 1
        for k in sizes:
            for code, name in OUTCOMES.items():
                out[int(k)][name] += rows * int(np.count_nonzero((size == k) & (outcome == code)))
    return out


def due_fit(bits_cdm: int, counts: dict, shares: dict, fit_raw: float, reuse_n: int) -> dict:
    """DUE FIT from :func:`ecc_event_counts`: ``{"fit": f, "p_due": {k: P(DUE | k)}}``."""
    shares = {int(k): float(v) for k, v in shares.items()}
    p_due = {k: (c["due"] / sum(c.values()) if sum(c.values()) else 0.0) for k, c in counts.items()}
    p = sum(shares.get(k, 0.0) * v for k, v in p_due.items())
    return {"fit": fit_rate(bits_cdm, p, fit_raw, reuse_n), "p_due": p_due}


def ecc_event_sdc(image, motion_set, layout, ids: np.ndarray, envs) -> tuple[np.ndarray, np.ndarray]:
    """``(outcome int8, sdc int64)`` per event (ids ascending): SDC-C counts of what ECC
    lets through (0 for corrected and DUE events)."""

    ids = np.asarray(ids, dtype=np.int64)
    require(bool(np.all(np.diff(ids) > 0)), "ids", "event ids are not ascending and unique", "sorted unique ids")
    outcome, res_ptr, res_word, res_mask = ecc_residual(*event_flips(layout, ids))
    return outcome, flip_sdc_counts(image, motion_set, res_ptr, res_word, res_mask, envs)


def run_ecc_phase1(image, motion_set, layout, sizes, start: int = 0, stop: int | None = None):
    """Phase 1 under SEC-DED: an :class:`~cefsim.events.EventPhase1Result` whose rows
    are the ``PASSES`` events whose residual has an effect, with the residual's CEF and
    CS volume (``events`` still counts all event sites, so ``p_sdc_by_size`` on it and
    on residual SDC-C counts gives ``P(SDC | k)`` under ECC)."""

    sizes = check_sizes(sizes)
    stop = image.n_motions if stop is None else stop
    counts = event_counts(layout, sizes, start, stop)
    if int(sizes[-1]) <= 2 * layout.interleave:  # no word takes ≥ 3 cells (⌈k / I⌉ ≤ 2): nothing passes
        none = np.zeros(0, np.int32)
        return EventPhase1Result(image.accelerator, image.word_bits, layout.interleave, sizes, counts, (start, stop),
                                 np.zeros(0, np.int64), none, none)
    if image.accelerator == "A2":  # the A2 event kernel applies SEC-DED itself (no event lists)
        event, cef, cs = box_phase1(image, motion_set, layout, sizes, start, stop, secded=True)
        return EventPhase1Result(image.accelerator, image.word_bits, layout.interleave, sizes, counts, (start, stop),
                                 event, cef, cs)
    passable = sizes[(sizes + layout.interleave - 1) // layout.interleave >= 3]  # some word can take ≥ 3 cells
    ids, cefs, volumes = [np.zeros(0, np.int64)], [np.zeros(0, np.int32)], [np.zeros(0, np.int32)]
    for lo in range(start, stop, EVENT_BATCH):
        hi = min(stop, lo + EVENT_BATCH)
        events = candidate_events(image, motion_set, layout, passable, lo, hi)
        outcome, res_ptr, res_word, res_mask = ecc_residual(*event_flips(layout, events))
        passing = np.flatnonzero(outcome == PASSES)
        if passing.size == 0:
            continue
        starts, stops = res_ptr[passing], res_ptr[passing + 1]
        ptr = np.concatenate([[0], np.cumsum(stops - starts)]).astype(np.int64)
        take = np.repeat(starts - ptr[:-1], stops - starts) + np.arange(ptr[-1])  # entries of the chosen sets
        cef, cs = flip_cef(image, motion_set, ptr, res_word[take], res_mask[take])
        keep = (cef > 0) | (cs > 0)
        ids.append(events[passing][keep])
        cefs.append(cef[keep])
        volumes.append(cs[keep])
    return EventPhase1Result(
        accelerator=image.accelerator, word_bits=image.word_bits, interleave=layout.interleave, sizes=sizes,
        events=counts, motions=(start, stop),
        event=np.concatenate(ids), cef=np.concatenate(cefs), cs_volume=np.concatenate(volumes),
    )  # fmt: skip


def word_fit_scores(
    layout, ids: np.ndarray, sdc: np.ndarray, sdc_ecc: np.ndarray, n_environments: int, event_weight: np.ndarray, fit_scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Event-aware per-structure FIT scores for plans and placement.

    Parameters
    ----------
    ids : int64 (n,), ascending measured event sites
    sdc, sdc_ecc : int64 (n,)
        SDC-C counts unprotected and of what SEC-DED lets through (:func:`ecc_event_sdc`).
    event_weight : float64 (n,)
        Events each measured one stands for times its rate share, ``share_k / N_k ·
        R_k / n_k`` for a uniform sample of ``n_k`` of the ``R_k`` rows of size ``k``
        (``share_k / N_k`` when all rows are measured).
    fit_scale : float
        ``|bits_CDM|/2^20 · FIT_raw · N``.

    Returns
    -------
    word : int64 (W,) global word addresses (structure ids of ``cefsim.analysis.mitigation``)
    fit_unprotected, fit_secded : float64 (W,)
        FIT each word contributes without ECC (an event's FIT split over its words by
        their share of its flips) and with SEC-DED on every word (a passing event's FIT
        split over its residual words). Each sums to the total FIT of the events.
        Exact per word for ``I = 1``; with interleaving an event spans words whose
        protection is assumed equal.
    """

    ids = np.asarray(ids, dtype=np.int64)
    flip_ptr, word, mask = event_flips(layout, ids)
    event = np.repeat(np.arange(ids.size), np.diff(flip_ptr))
    flips = word_flip_counts(mask).astype(np.float64)
    rate = fit_scale * np.asarray(event_weight, dtype=np.float64) / max(n_environments, 1)
    unprotected = rate[event] * np.asarray(sdc, dtype=np.float64)[event] * flips / (ids[event] % 8 + 1)
    residual = flips >= 3
    res_flips = np.bincount(event, weights=np.where(residual, flips, 0.0), minlength=ids.size)
    share = np.where(residual, flips / np.maximum(res_flips[event], 1.0), 0.0)
    secded = rate[event] * np.asarray(sdc_ecc, dtype=np.float64)[event] * share
    uniq, inverse = np.unique(word, return_inverse=True)
    return (
        uniq,
        np.bincount(inverse, weights=unprotected, minlength=uniq.size),
        np.bincount(inverse, weights=secded, minlength=uniq.size),
    )
