"""Phase 2 on event sites (SPEC §15): SDC-C per event, ``P(SDC | k)`` and the MCU FIT.

SDC-C of event ``e`` in environment ``E``: ``E ∩ S_m ≠ ∅`` and ``E ∩ S'_e = ∅`` — the
single-bit rule with the event's ``C_e`` / ``A_e``, so the counting kernels of
:mod:`cefsim.analysis.kernels` run unchanged on :func:`~cefsim.events.event_effects`.

Only events with ``C_e ≠ ∅`` (a Phase 1 row with ``cs_volume > 0``) can give SDC-C, so
``P(SDC | k) = (R_k / N_k) · mean over those rows of SDC-C / |environments|``, with
``R_k`` such rows among the ``N_k`` event sites of size ``k``; measuring a uniform
sample of the rows estimates the mean (:func:`sample_event_rows`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from numpy.random import SeedSequence, default_rng

from ..errors import require
from ..events.engine import EventPhase1Result, event_effects, flip_effects
from ..events.layout import EventLayout, event_flips
from .fit import fit_rate
from .kernels import count_sdc_all_envs, count_sdc_env_bitsets
from .stats import effective_size, wilson_interval

SAMPLE_STREAM = 0x4D43  # SeedSequence label of event sampling ("MC")
MAX_EVENTS_PER_CHUNK = 1 << 16  # events whose C/A lists are held at once


@dataclass(frozen=True, eq=False)
class EventSdcCounts:
    """Environments giving SDC-C per measured event: ``event`` int64 ascending, ``sdc``
    int64, out of ``n_environments``. Mergeable by concatenation in motion order."""

    event: np.ndarray
    sdc: np.ndarray
    n_environments: int

    @classmethod
    def merge(cls, parts: list["EventSdcCounts"]) -> "EventSdcCounts":
        require(len({p.n_environments for p in parts}) == 1, "parts", "environment counts differ", "one density")
        return cls(np.concatenate([p.event for p in parts]), np.concatenate([p.sdc for p in parts]), parts[0].n_environments)


def _sdc_of_effects(effects, motion, motion_set, envs) -> np.ndarray:
    """SDC-C count per row of ``effects`` (rows in ascending ``motion``)."""
    swept_indptr = np.asarray(motion_set.swept_indptr, dtype=np.int64)
    swept_voxels = np.asarray(motion_set.swept_voxels, dtype=np.int32)
    env_indptr = np.asarray(envs.obstacle_indptr, dtype=np.int64)
    env_voxels = np.asarray(envs.obstacle_voxels, dtype=np.int32)
    n_voxels = int(motion_set.grid) ** 3
    csr = (
        np.asarray(effects.critical_indptr, dtype=np.int64), np.asarray(effects.critical_voxels, dtype=np.int32),
        np.asarray(effects.added_indptr, dtype=np.int64), np.asarray(effects.added_voxels, dtype=np.int32),
    )  # fmt: skip
    if motion.size == 0:
        return np.zeros(0, dtype=np.int64)
    density = env_voxels.size / max(envs.n_environments, 1) / n_voxels
    per_motion = motion.size / np.unique(motion).size
    if per_motion < 256.0 * density:  # the single-bit Phase 2's kernel choice
        return count_sdc_env_bitsets(motion, swept_indptr, swept_voxels, *csr, env_indptr, env_voxels, n_voxels)
    n_blocks = max(1, min(os.cpu_count() or 1, envs.n_environments))
    return count_sdc_all_envs(
        motion, int(motion[0]), int(motion[-1]) + 1, swept_indptr, swept_voxels, *csr, env_indptr, env_voxels, n_voxels, n_blocks
    )


def event_sdc_counts(image, motion_set, layout: EventLayout, ids: np.ndarray, envs) -> EventSdcCounts:
    """SDC-C count of each event site against every environment of ``envs``.

    ``ids`` (any order) may span any motions; they are measured in chunks of at most
    :data:`MAX_EVENTS_PER_CHUNK` events, so memory stays bounded.
    """
    ids = np.unique(np.asarray(ids, dtype=np.int64))
    sdc = np.zeros(ids.size, dtype=np.int64)
    motion = layout.locate(ids)[0]
    for lo in range(0, ids.size, MAX_EVENTS_PER_CHUNK):
        hi = min(ids.size, lo + MAX_EVENTS_PER_CHUNK)
        effects = event_effects(image, motion_set, layout, ids[lo:hi])
        sdc[lo:hi] = _sdc_of_effects(effects, motion[lo:hi], motion_set, envs)
    return EventSdcCounts(ids, sdc, envs.n_environments)


def flip_sdc_counts(image, motion_set, flip_ptr, flip_word, flip_mask, envs) -> np.ndarray:
    """SDC-C count (int64 per set) of arbitrary flip sets in ascending motion order
    (``flip_effects`` conventions); empty sets count 0."""
    flip_ptr = np.asarray(flip_ptr, dtype=np.int64)
    n = flip_ptr.size - 1
    out = np.zeros(n, dtype=np.int64)
    nonempty = np.flatnonzero(np.diff(flip_ptr) > 0)
    if nonempty.size == 0:
        return out
    words = np.asarray(flip_word, dtype=np.int64)
    motion = np.searchsorted(image.indptr, words[flip_ptr[nonempty]], side="right") - 1
    for lo in range(0, nonempty.size, MAX_EVENTS_PER_CHUNK):
        sel = nonempty[lo : lo + MAX_EVENTS_PER_CHUNK]
        starts, stops = flip_ptr[sel], flip_ptr[sel + 1]
        ptr = np.concatenate([[0], np.cumsum(stops - starts)]).astype(np.int64)
        take = np.repeat(starts - ptr[:-1], stops - starts) + np.arange(ptr[-1])  # entries of the chosen sets
        effects = flip_effects(image, motion_set, ptr, words[take], np.asarray(flip_mask, dtype=np.uint64)[take])
        out[sel] = _sdc_of_effects(effects, motion[lo : lo + sel.size], motion_set, envs)
    return out


def sample_event_rows(phase1: EventPhase1Result, per_size: int, seed: int, label: int = 0) -> np.ndarray:
    """Uniform sample without replacement of at most ``per_size`` Phase 1 rows with
    ``cs_volume > 0`` of every size (ids ascending); deterministic from ``seed``."""
    rng = default_rng(SeedSequence([int(seed), SAMPLE_STREAM, int(label)]))
    size = phase1.size
    chosen = []
    for k in phase1.sizes:
        rows = phase1.event[(size == k) & (phase1.cs_volume > 0)]
        chosen.append(rows if rows.size <= per_size else rng.choice(rows, per_size, replace=False))
    return np.sort(np.concatenate(chosen)) if chosen else np.zeros(0, np.int64)


def p_sdc_by_size(phase1: EventPhase1Result, counts: EventSdcCounts, confidence: float = 0.95) -> dict[int, dict]:
    """``P(SDC | k)`` per event size with its interval (SPEC §15, §6 conventions).

    ``counts`` holds a uniform sample (or all) of the rows with ``cs_volume > 0`` (other
    measured events are ignored: they cannot give SDC-C); the
    per-event SDC-C fraction is averaged over them (Wilson interval with the event as
    sampling unit and the finite-population effective size, as per CEF group) and scaled
    by ``R_k / N_k``. Returns ``{k: {estimate, ci_low, ci_high, events, rows, measured}}``.
    """
    size = phase1.size
    rows_with_c = phase1.event[phase1.cs_volume > 0]
    faults = np.isin(counts.event, rows_with_c)  # events outside them cannot give SDC-C
    require(
        bool(np.all(counts.sdc[~faults] == 0)), "counts", "an event without critical space has SDC-C", "counts of these events"
    )
    event, sdc = counts.event[faults], counts.sdc[faults]
    measured_size = event % 8 + 1
    out = {}
    for i, k in enumerate(phase1.sizes.tolist()):
        rows = int(np.count_nonzero((size == k) & (phase1.cs_volume > 0)))
        n_k = int(phase1.events[i])
        frac = sdc[measured_size == k] / max(counts.n_environments, 1)
        n = frac.size
        weight = rows / n_k if n_k else 0.0
        if n == 0:
            p_hat, lo, hi = 0.0, 0.0, (weight if rows else 0.0)
        else:
            p_hat = float(frac.mean())
            low, high = wilson_interval(np.array([p_hat]), effective_size(np.array([n]), np.array([max(rows, n)])), confidence)
            lo, hi = float(low[0]), float(high[0])
        out[int(k)] = {
            "estimate": weight * p_hat, "ci_low": weight * lo, "ci_high": weight * hi,
            "events": n_k, "rows": rows, "measured": n,
        }  # fmt: skip
    return out


def mcu_fit(bits_cdm: int, p_by_size: dict, shares: dict, fit_raw: float, reuse_n: int) -> dict:
    """SPEC §15: ``FIT = |bits_CDM|/2^20 · FIT_raw · N · Σ_k share_k · P(SDC | k)``.

    ``p_by_size`` maps size → ``{estimate, ci_low, ci_high}`` (or a float). Returns
    ``{"fit": {estimate, ci_low, ci_high}, "by_size": {k: {...}}, "p_sdc": {...}}``; the
    per-size entries are each size's share of the FIT (they sum to the total).
    """
    shares = {int(k): float(v) for k, v in shares.items()}
    keys = ("estimate", "ci_low", "ci_high")

    def value(p, key):
        return float(p[key]) if isinstance(p, dict) else float(p)

    by_size = {
        k: {key: fit_rate(bits_cdm, shares.get(int(k), 0.0) * value(p, key), fit_raw, reuse_n) for key in keys}
        for k, p in p_by_size.items()
    }
    p_sdc = {key: sum(shares.get(int(k), 0.0) * value(p, key) for k, p in p_by_size.items()) for key in keys}
    return {"fit": {key: fit_rate(bits_cdm, p_sdc[key], fit_raw, reuse_n) for key in keys}, "by_size": by_size, "p_sdc": p_sdc}


def event_word_shares(layout: EventLayout, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(event index, global word, share)``: each event's flips split over its words
    (share = flips in the word / event size), for per-structure sums."""
    flip_ptr, word, mask = event_flips(layout, ids)
    index = np.repeat(np.arange(np.size(ids)), np.diff(flip_ptr))
    share = np.bitwise_count(mask).astype(np.float64) / (np.asarray(ids, dtype=np.int64)[index] % 8 + 1)
    return index, word, share
