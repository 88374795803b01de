"""Multi-cell upset campaigns (SPEC §15) as campaign steps, beside the single-bit ones.

An mcu campaign runs the whole single-bit campaign (its numbers go side by side in the
report) plus, on the same motion ranges:

* Phase 1 (:func:`mcu_phase1_shard`): the event engine (``run_event_phase1``) at the
  spec's interleave and the SEC-DED residual Phase 1 (``run_ecc_phase1``) of the same
  layout → one :class:`McuPart` per motion range, summarized by :class:`McuSummary`
  (mergeable integer counts);
* per density, the sampling plan (:func:`mcu_plan`, from the summaries alone): a
  per-size inclusion threshold on a counter-based hash of the event id, so a shard
  decides which of its rows are measured without knowing the others — the same events
  whatever the sharding. Size 1 is not sampled: its events are the single bits, whose
  ``P(SDC)`` the single-bit Phase 2 of the same density already estimates (CEF strata,
  relative-margin rounds), so the report takes ``P(SDC | 1)``, its interval and its
  per-bit model from there (:func:`mcu_section`'s ``single`` and ``single_models``);
* Phase 2 (:func:`mcu_phase2_shard`): SDC-C of the sampled rows with C ≠ ∅ (unprotected)
  and of the sampled residual rows (under SEC-DED) → :class:`McuCounts` per range;
* the report (:func:`mcu_section`): ``P(SDC | k)``, the SPEC §15 FIT and FIT by size,
  single-bit vs MCU FIT, DUE FIT, SEC-DED without and with interleaving, curves over the
  same heuristics on event-aware scores and SIL plans; read part by part.

Estimates are integer tallies (no float sum depends on the part boundaries), so the same
spec gives the same bytes at any shard count.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from numpy.random import SeedSequence

from .analysis.ecc import due_fit, ecc_event_counts, ecc_event_sdc, run_ecc_phase1
from .analysis.fit import SIL_BOUNDS, fit_rate, sil_level
from .analysis.mitigation import (
    ECC_CHECK_BITS,
    BitProbabilities,
    StreamedProfile,
    add_structure_extra,
    curve_budgets,
    fit_reduction_curve,
    make_ordering,
    plan_summaries,
)
from .analysis.sampling import leveugle_n
from .analysis.stats import effective_size, wilson_interval
from .archive import NpzRecord, array
from .errors import require
from .analysis.event_sdc import event_sdc_counts
from .events import EventPhase1Result, bit_cef, event_flips, event_layout, run_event_phase1
from .events.layout import event_origin
from .accelerators import accelerator_of
from .analysis.mitigation import placement_map
from .analysis.report import applicable_heuristics, density_access, fit_scale, heuristic_ordering, plain
from .events import EventsParquetWriter
from .events.engine import touching_counts
from .phase1 import report_block_motions

MCU_STREAM = 0x4D435032  # seed label of the event sampling hash ("MCP2")
FULL = 1 << 53  # inclusion threshold meaning "every row"


def is_mcu(spec) -> bool:
    return spec.fault_model.kind == "mcu"


def shares(spec) -> dict[int, float]:
    return spec.fault_model.shares()


def sizes(spec) -> list[int]:
    return sorted(shares(spec))


def layout_of(spec, image, interleave: int | None = None):
    return event_layout(image, spec.fault_model.interleave if interleave is None else interleave)


def interleaved(spec) -> int:
    """Interleave of the "SEC-DED + interleaving" option: the spec's, raised to the
    smallest power of two ≥ the largest event size (then every event of the model puts at
    most one cell in a word, all corrected: exact, no measurement)."""
    need = 1 << (max(sizes(spec)) - 1).bit_length()
    return max(int(spec.fault_model.interleave), need)


def secded_check_bits(accelerator: str, word_bits: int) -> int:
    """SPEC §8's check bits for A3/A3_scaled/A4; for A1/A2 (optional ECC) the Hamming
    SEC-DED count: the smallest r with 2^r ≥ B + r + 1, plus one parity bit."""
    if accelerator in ECC_CHECK_BITS:
        return ECC_CHECK_BITS[accelerator]
    r = 1
    while (1 << r) < word_bits + r + 1:
        r += 1
    return r + 1


# --- Phase 1 -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class McuPart(NpzRecord):
    """Event Phase 1 of one motion range: ``events`` (unprotected) and ``ecc`` (the
    residual of SEC-DED on every word, same layout)."""

    events: EventPhase1Result
    ecc: EventPhase1Result

    @property
    def motions(self) -> tuple[int, int]:
        return self.events.motions


def _rows_by_size(p: EventPhase1Result) -> np.ndarray:
    """Rows with C ≠ ∅ (cs_volume > 0) per size of ``p.sizes``."""
    size = p.size[p.cs_volume > 0]
    return np.array([int(np.count_nonzero(size == k)) for k in p.sizes.tolist()], dtype=np.int64)


@dataclass(frozen=True, eq=False)
class McuSummary(NpzRecord):
    """Integer counts of event Phase 1 parts, mergeable (``+``): per size (``sizes``)
    the event sites ``events`` (N_k), the rows with C ≠ ∅ unprotected (``rows``, R_k) and
    under SEC-DED (``ecc_rows``); ``phase1_rows`` all rows (cef or cs_volume > 0)."""

    sizes: np.ndarray = array(np.int64)
    events: np.ndarray = array(np.int64)
    rows: np.ndarray = array(np.int64)
    ecc_rows: np.ndarray = array(np.int64)
    phase1_rows: int

    @classmethod
    def of(cls, part: McuPart) -> "McuSummary":
        e = part.events
        return cls(e.sizes.astype(np.int64), e.events.astype(np.int64), _rows_by_size(e), _rows_by_size(part.ecc),
                   int(e.event.size))

    def __add__(self, other: "McuSummary") -> "McuSummary":
        return McuSummary(self.sizes, self.events + other.events, self.rows + other.rows,
                          self.ecc_rows + other.ecc_rows, self.phase1_rows + other.phase1_rows)

    def to_dict(self) -> dict:
        return {"sizes": self.sizes.tolist(), "events": self.events.tolist(), "rows": self.rows.tolist(),
                "ecc_rows": self.ecc_rows.tolist(), "phase1_rows": self.phase1_rows}

    @classmethod
    def from_dict(cls, d: dict) -> "McuSummary":
        return cls(*(np.array(d[k], dtype=np.int64) for k in ("sizes", "events", "rows", "ecc_rows")), int(d["phase1_rows"]))


def mcu_phase1_shard(spec, image, motion_set, start: int, stop: int, progress=None) -> McuPart:
    """Event Phase 1 (fast engine) and SEC-DED residual Phase 1 of motions ``[start, stop)``
    (``progress(done, total)`` during the event engine, e.g. a cancellation check)."""
    layout = layout_of(spec, image)
    return McuPart(run_event_phase1(image, motion_set, layout, sizes(spec), start, stop, progress),
                   run_ecc_phase1(image, motion_set, layout, sizes(spec), start, stop))


class McuParts:
    """Event Phase 1 kept as its parts (contiguous motion ranges), loaded one at a time."""

    def __init__(self, ranges: Sequence[tuple[int, int]], summaries: Sequence[McuSummary], load: Callable[[int], McuPart]):
        require(len(ranges) == len(summaries) > 0, "parts", "no event Phase 1 parts", "at least one part")
        self.ranges = [(int(a), int(b)) for a, b in ranges]
        self.summaries = list(summaries)
        self.summary = sum(self.summaries[1:], self.summaries[0])
        self._load = load
        self._last: tuple[int, McuPart] | None = None

    @classmethod
    def of(cls, parts: Sequence[McuPart]) -> "McuParts":
        parts = list(parts)
        return cls([p.motions for p in parts], [McuSummary.of(p) for p in parts], parts.__getitem__)

    def __len__(self) -> int:
        return len(self.ranges)

    def part(self, i: int) -> McuPart:
        if self._last is None or self._last[0] != i:
            self._last = None
            self._last = (i, self._load(i))
        return self._last[1]

    def rows_in(self, layout, start: int, stop: int) -> tuple[EventPhase1Result, EventPhase1Result]:
        """Rows (unprotected, under SEC-DED) of motions ``[start, stop)``, from the parts they
        lie in (each read once; views of the part when the range lies in one)."""
        lo, hi = layout.id_range(start, stop)
        pieces, heads = ([], []), [None, None]
        for i, (a, b) in enumerate(self.ranges):
            if a < stop and b > start:
                part = self.part(i)
                for j, p in enumerate((part.events, part.ecc)):
                    heads[j] = p if heads[j] is None else heads[j]
                    first, last = np.searchsorted(p.event, [lo, hi])  # ids ascending: the range is a slice
                    pieces[j].append((p.event[first:last], p.cef[first:last], p.cs_volume[first:last]))
        out = []
        for head, got in zip(heads, pieces):
            cat = (lambda c: got[0][c]) if len(got) == 1 else (lambda c: np.concatenate([q[c] for q in got]))
            out.append(replace(head, motions=(start, stop), event=cat(0), cef=cat(1), cs_volume=cat(2)))
        return out[0], out[1]


# --- Phase 2 plan and shards ---------------------------------------------------------


@dataclass(frozen=True, eq=False)
class McuPlan(NpzRecord):
    """Per-size inclusion thresholds (of 2^53) of rows with C ≠ ∅, unprotected and under
    SEC-DED, and the hash key of one density's event sampling."""

    sizes: list[int]
    threshold: list[int]
    ecc_threshold: list[int]
    target: list[int]
    ecc_target: list[int]
    key: int
    n_environments: int


def _target(spec, size: int, rows: int) -> int:
    """Rows of one size to measure: none of size 1 (the single bits, measured by the single-bit Phase 2),
    else all (exhaustive), else ``M`` or Leveugle's n over the size's rows with the spec's
    confidence and error margin (SPEC §6), at most all."""
    if size == 1:
        return 0
    if rows == 0 or spec.mode == "exhaustive":
        return rows
    if spec.M is not None:
        return min(rows, int(spec.M))
    p = spec.expected_p if spec.expected_p is not None else 0.5
    return min(rows, int(math.ceil(leveugle_n(rows, spec.confidence, spec.error_margin, p))))


def _threshold(target: int, rows: int) -> int:
    return FULL if target >= rows else int(math.ceil(target / rows * FULL))


def mcu_plan(spec, label: str, summary: McuSummary, n_environments: int) -> McuPlan:
    """The event sampling plan of one density, from the Phase 1 summary alone."""
    index = spec.density_labels().index(label)
    key = int(SeedSequence([int(spec.seed), index, MCU_STREAM]).generate_state(1, np.uint64)[0])
    ks = summary.sizes.tolist()
    target = [_target(spec, k, int(r)) for k, r in zip(ks, summary.rows)]
    ecc_target = [_target(spec, k, int(r)) for k, r in zip(ks, summary.ecc_rows)]
    return McuPlan(
        sizes=summary.sizes.tolist(),
        threshold=[_threshold(t, int(r)) for t, r in zip(target, summary.rows)],
        ecc_threshold=[_threshold(t, int(r)) for t, r in zip(ecc_target, summary.ecc_rows)],
        target=target, ecc_target=ecc_target, key=key, n_environments=int(n_environments),
    )


def _hash53(ids: np.ndarray, key: int, salt: int) -> np.ndarray:
    """splitmix64 of ``id ^ key`` (+ salt), top 53 bits: a uniform draw per event id."""
    with np.errstate(over="ignore"):
        x = np.asarray(ids, dtype=np.int64).view(np.uint64) ^ np.uint64(key)
        x = x + np.uint64(0x9E3779B97F4A7C15) * np.uint64(salt + 1)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        x = x ^ (x >> np.uint64(31))
    return (x >> np.uint64(11)).astype(np.int64)


def _sample(p: EventPhase1Result, plan: McuPlan, thresholds: list[int], salt: int) -> np.ndarray:
    ids = p.event[p.cs_volume > 0]
    size = ids % 8 + 1
    thr = np.zeros(9, dtype=np.int64)
    for k, t in zip(plan.sizes, thresholds):
        thr[k] = t
    return ids[_hash53(ids, plan.key, salt) < thr[size]]


@dataclass(frozen=True, eq=False)
class McuCounts(NpzRecord):
    """SDC-C of one motion range's sampled events: ``event``/``sdc`` unprotected,
    ``ecc_event``/``ecc_sdc`` of what SEC-DED lets through (ids ascending)."""

    motions: tuple[int, int]
    event: np.ndarray = array(np.int64)
    sdc: np.ndarray = array(np.int64)
    ecc_event: np.ndarray = array(np.int64)
    ecc_sdc: np.ndarray = array(np.int64)
    n_environments: int


def mcu_phase2_shard(spec, plan: McuPlan, image, motion_set, envs, parts: McuParts, start: int, stop: int) -> McuCounts:
    """SDC-C of the plan's events in motions ``[start, stop)`` against every environment."""
    layout = layout_of(spec, image)
    events, ecc = parts.rows_in(layout, start, stop)
    ids = _sample(events, plan, plan.threshold, 0)
    ecc_ids = _sample(ecc, plan, plan.ecc_threshold, 1)
    sdc = event_sdc_counts(image, motion_set, layout, ids, envs).sdc if ids.size else np.zeros(0, np.int64)
    ecc_sdc = ecc_event_sdc(image, motion_set, layout, ecc_ids, envs)[1] if ecc_ids.size else np.zeros(0, np.int64)
    return McuCounts((start, stop), ids, np.asarray(sdc, np.int64), ecc_ids, np.asarray(ecc_sdc, np.int64),
                     envs.n_environments)


# --- estimates -----------------------------------------------------------------------


def _tally(counts: Sequence[McuCounts] | Callable, plan: McuPlan) -> dict:
    """Integer tallies per size: measured events and their SDC-C sums (both kinds)."""
    n = {k: [0, 0, 0, 0] for k in plan.sizes}  # measured, sdc, ecc measured, ecc sdc
    for c in counts:
        for j, (event, sdc) in enumerate(((c.event, c.sdc), (c.ecc_event, c.ecc_sdc))):
            size = event % 8 + 1
            for k in plan.sizes:
                sel = size == k
                n[k][2 * j] += int(np.count_nonzero(sel))
                n[k][2 * j + 1] += int(sdc[sel].sum())
    return n


def _p_by_size(summary: McuSummary, rows: np.ndarray, measured: dict, n_env: int, confidence: float,
               single_p_sdc: dict | None = None) -> dict:
    """``P(SDC | k)`` per size from integer tallies (the rules of ``p_sdc_by_size``);
    size 1 the single-bit ``P(SDC)`` (``{estimate, ci_low, ci_high}``) when given (the
    unprotected kind: SEC-DED corrects it)."""
    out = {}
    for i, k in enumerate(summary.sizes.tolist()):
        r, n_k = int(rows[i]), int(summary.events[i])
        n, s = measured[k]
        weight = r / n_k if n_k else 0.0
        if k == 1 and single_p_sdc is not None:
            out[1] = {**{key: float(single_p_sdc[key]) for key in ("estimate", "ci_low", "ci_high")}, "events": n_k,
                      "rows": r, "measured": 0, "sdc": 0, "source": "single-bit analysis"}
            continue
        if n == 0:  # nothing measured: 0, bounded by every row failing in every environment
            est, low, high = 0.0, 0.0, (weight if r else 0.0)
        else:
            p_hat = s / (n * max(n_env, 1))
            a, b = wilson_interval(np.array([p_hat]), effective_size(np.array([n]), np.array([max(r, n)])), confidence)
            est, low, high = weight * p_hat, weight * float(a[0]), weight * float(b[0])
        out[int(k)] = {"estimate": est, "ci_low": low, "ci_high": high, "events": n_k, "rows": r, "measured": n,
                       "sdc": int(s)}
    return out


def _fit(bits_cdm, p_by_size, shares_, fit_raw, reuse_n) -> tuple[dict, dict]:
    keys = ("estimate", "ci_low", "ci_high")
    by_size = {k: {key: fit_rate(bits_cdm, shares_.get(k, 0.0) * p[key], fit_raw, reuse_n) for key in keys}
               for k, p in p_by_size.items()}
    p = {key: sum(shares_.get(k, 0.0) * v[key] for k, v in p_by_size.items()) for key in keys}
    return {key: fit_rate(bits_cdm, p[key], fit_raw, reuse_n) for key in keys}, {"by_size": by_size, "p_sdc": p}


def _greedy(fit: np.ndarray, residual: np.ndarray, area: float, share: tuple, name: str, level: int,
            total_scale: float) -> dict:
    """Cheapest set of structures to give one technique (uniform area, residual FIT per
    structure) for a SIL bound: descending gain (stable: lower word first)."""
    bound = SIL_BOUNDS[level]
    gain = (fit - residual) * total_scale
    total = float(fit.sum()) * total_scale
    order = np.argsort(-gain, kind="stable")
    left = total - np.concatenate([[0.0], np.cumsum(gain[order])])
    ok = np.flatnonzero(left <= bound * (1 - 1e-12))
    count = int(ok[0]) if ok.size else fit.size
    if total <= bound:
        count = 0
    after = float(left[count])
    extra = (area - 1.0) * count / max(fit.size, 1)
    return {"technique": name, "sil_target": level, "fit_bound": bound, "fit_before": total, "fit_after": after,
            "feasible": bool(after <= bound * (1 + 1e-9)), "structures": count,
            "area_overhead_percent": 100.0 * share[0] * extra, "power_overhead_percent": 100.0 * share[1] * extra}


# --- the event-aware per-structure model ---------------------------------------------
#
# Every Phase-1 event row with C ≠ ∅ (cs_volume > 0) gets a P(SDC-C): its own measurement
# if it was measured, else its (size, CEF group) estimate from the integer tallies,
# calibrated so that each size's rows sum to the headline's R_k · P̂_k (SPEC §15), hence
# the model's total FIT is the headline FIT; rows with C = ∅ and events without a row
# are 0. An event's FIT (share_k / N_k · P) is split over the cells it flips (under
# SEC-DED over the cells of its words with ≥ 3 flips). Passes go report block by report
# block (cut from the image alone), each block's rows read from the parts it lies in.

GROUP_SHIFT = 6  # key of a (size, group): size << 6 | group (groups ≤ 32 for int32 CEF)
GROUP_KEYS = 9 << GROUP_SHIFT


def event_group(cef: np.ndarray) -> np.ndarray:
    """CEF group of event rows (int64): 0 for CEF 0, else ``⌊log2 CEF⌋ + 1`` (1; 2–3; 4–7; …).
    Binned, not the single-bit groups' CEF values: events are sampled uniformly per size,
    not per group, so most CEF values get no or one measured row (DECISIONS)."""
    # frexp: cef = f·2^e with 0.5 ≤ f < 1, so e = ⌊log2 cef⌋ + 1 (and e = 0 for cef = 0)
    return np.frexp(np.asarray(cef, dtype=np.float64))[1].astype(np.int64)


def _group_keys(ids: np.ndarray, cef: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    """``size << 6 | group`` of each row (int64), ``chunk`` rows at a time (the float
    temporaries of ``event_group`` stay small)."""
    out = np.empty(ids.size, dtype=np.int64)
    for a in range(0, ids.size, chunk):
        b = a + chunk
        out[a:b] = ((ids[a:b] % 8 + 1) << GROUP_SHIFT) | event_group(cef[a:b])
    return out


@dataclass(frozen=True, eq=False)
class GroupTable:
    """One kind's (unprotected or SEC-DED) estimates per (size, CEF group) of the rows with
    C ≠ ∅: ``key`` (size << 6 | group, ascending), their rows ``rows`` (R_kg), measured
    rows ``measured`` (n_kg), SDC-C sum ``sdc`` (s_kg), the P(SDC-C) an unmeasured row of
    the group gets (``p``), and per size (index k) ``weight`` = share_k / N_k and the
    calibration ``factor`` c_k (1.0 where nothing needed it)."""

    key: np.ndarray
    rows: np.ndarray
    measured: np.ndarray
    sdc: np.ndarray
    p: np.ndarray
    weight: np.ndarray
    factor: np.ndarray
    n_environments: int

    def size(self) -> np.ndarray:
        return self.key >> GROUP_SHIFT

    def describe(self) -> dict:
        out = {}
        for k in np.unique(self.size()).tolist():
            sel = self.size() == k
            out[str(k)] = {"groups": int(np.count_nonzero(sel)), "groups_measured": int(np.count_nonzero(self.measured[sel])),
                           "calibration": float(self.factor[k])}
        return out


def group_table(key, rows, measured, sdc, summary: McuSummary, shares_: dict, n_env: int) -> GroupTable:
    """The estimates of :class:`GroupTable` from integer tallies per (size, group).

    Per group ``p̂_kg = s_kg / (n_kg·E)``, the size's ``P̂_k = s_k / (n_k·E)`` for groups
    nothing was measured in (0 if nothing of the size was). The unmeasured rows of size k
    must carry ``U_k = (R_k − n_k)·P̂_k`` (what the headline estimate gives them); the
    groups give them ``M_k = Σ_g (R_kg − n_kg)·p̂_kg``, so each unmeasured row gets
    ``c_k·p̂_kg`` with ``c_k = U_k / M_k``; if ``M_k = 0 < U_k`` (only groups measured at
    0 have unmeasured rows) each gets ``P̂_k``. Then ``Σ_rows P = R_k·P̂_k`` per size."""
    key, rows, measured, sdc = (np.asarray(a, dtype=np.int64) for a in (key, rows, measured, sdc))
    e = float(max(n_env, 1))
    size = key >> GROUP_SHIFT
    p = np.zeros(key.size)
    weight, factor = np.zeros(9), np.ones(9)
    for i, k in enumerate(summary.sizes.tolist()):
        if summary.events[i]:
            weight[k] = shares_.get(k, 0.0) / float(summary.events[i])
        sel = size == k
        r_k, n_k, s_k = int(rows[sel].sum()), int(measured[sel].sum()), int(sdc[sel].sum())
        if n_k == 0:
            continue
        p_k = s_k / (n_k * e)
        raw = np.where(measured[sel] > 0, sdc[sel] / (np.maximum(measured[sel], 1) * e), p_k)
        wanted = (r_k - n_k) * p_k
        given = float(np.sum((rows[sel] - measured[sel]) * raw))
        if given > 0:
            factor[k] = wanted / given
            p[sel] = raw * factor[k]
        elif wanted > 0:
            p[sel] = p_k
            factor[k] = 0.0  # marks the fallback: every unmeasured row the size's estimate
    return GroupTable(key, rows, measured, sdc, p, weight, factor, int(n_env))


@njit(cache=True)
def _spread_rows(ids, value, row_indptr, word_indptr, columns, interleave, word_bits, residual, word_out, bit_out,
                 bit_lo):  # fmt: skip
    """Add each event's ``value`` split over its cells (``residual``: over the cells of
    its words with ≥ 3 of them) to ``word_out[word]`` (if not empty) and ``bit_out[site − bit_lo]`` (if not empty;
    cells in column order, events in the given order)."""
    cw = np.empty(8, np.int64)
    cb = np.empty(8, np.int64)
    ok = np.empty(8, np.bool_)
    motion = 0
    with_words, with_bits = word_out.size > 0, bit_out.size > 0
    for e in range(ids.size):
        v = value[e]
        if v == 0.0:
            continue
        motion, base, column, size = event_origin(ids[e], row_indptr, word_indptr, columns, interleave, motion)
        for t in range(size):
            c = column + t
            cw[t] = base + c % interleave
            cb[t] = c // interleave
            ok[t] = True
        n = size
        if residual:
            n = 0
            for t in range(size):
                m = 0
                for u in range(size):
                    if cw[u] == cw[t]:
                        m += 1
                ok[t] = m >= 3
                if ok[t]:
                    n += 1
            if n == 0:
                continue
        amount = v / n
        for t in range(size):
            if ok[t]:
                if with_words:
                    word_out[cw[t]] += amount
                if with_bits:
                    bit_out[cw[t] * word_bits + cb[t] - bit_lo] += amount


def _counts_stream(counts):
    """``take(stop, hi)`` → the measured ``(event, sdc, ecc_event, ecc_sdc)`` with ids below
    ``hi`` (the first id of motion ``stop``) not taken before, read forward from
    ``counts()`` (motion order, contiguous ranges, any cut) until a piece reaches ``stop``."""
    it = iter(counts())
    buf = [np.zeros(0, np.int64) for _ in range(4)]
    reached = [-1]

    def take(stop: int, hi: int):
        while reached[0] < stop:
            c = next(it, None)
            if c is None:
                break
            reached[0] = int(c.motions[1])
            buf[:] = [np.concatenate([b, np.asarray(x, np.int64)]) for b, x in
                      zip(buf, (c.event, c.sdc, c.ecc_event, c.ecc_sdc))]
        cut, ecc_cut = int(np.searchsorted(buf[0], hi)), int(np.searchsorted(buf[2], hi))
        out = (buf[0][:cut], buf[1][:cut], buf[2][:ecc_cut], buf[3][:ecc_cut])
        buf[:] = [buf[0][cut:], buf[1][cut:], buf[2][ecc_cut:], buf[3][ecc_cut:]]
        return out

    return take


def _blocks(spec, image, parts: McuParts, counts):
    """Per report block (motions ``[a, b)``, :func:`~cefsim.phase1.report_block_motions`):
    ``(a, b, (ids, cef, m_ids, m_sdc), (ecc ids, ecc cef, ecc m_ids, ecc m_sdc))``, the rows with
    C ≠ ∅ and the measurements among them, unprotected and under SEC-DED."""

    layout = layout_of(spec, image)
    take = _counts_stream(counts)
    for a, b in report_block_motions(image):
        rows = parts.rows_in(layout, a, b)
        m = take(b, layout.id_range(a, b)[1])
        out = []
        for p, ids, sdc in zip(rows, m[0::2], m[1::2]):
            keep = p.cs_volume > 0
            out.append((p.event[keep], p.cef[keep], ids, sdc))
        yield a, b, out[0], out[1]


def _tally_groups(blocks) -> tuple[tuple, tuple]:
    """Integer tallies ``(key, R, n, s)`` per (size, group) present, unprotected and under SEC-DED."""
    acc = [np.zeros((3, GROUP_KEYS), np.int64) for _ in range(2)]
    for _, _, *kinds in blocks:
        for table, (ids, cef, m_ids, m_sdc) in zip(acc, kinds):
            key = _group_keys(ids, cef)
            at = np.searchsorted(ids, m_ids)
            require(bool(np.all(at < ids.size) and np.array_equal(ids[np.minimum(at, max(ids.size - 1, 0))], m_ids)),
                    "counts", "a measured event is no Phase-1 row with C ≠ ∅", "events sampled from the rows")
            table[0] += np.bincount(key, minlength=GROUP_KEYS)
            table[1] += np.bincount(key[at], minlength=GROUP_KEYS)
            table[2] += np.bincount(key[at], weights=m_sdc, minlength=GROUP_KEYS).astype(np.int64)  # exact below 2^53
    out = []
    for table in acc:
        key = np.flatnonzero(table[0])
        out.append((key, *table[:, key]))
    return out[0], out[1]


def _row_values(ids, cef, m_ids, m_sdc, table: GroupTable) -> np.ndarray:
    """``share_k / N_k · P`` of each row: its measurement, else its group's estimate."""
    size = ids % 8 + 1
    p = np.zeros(GROUP_KEYS)
    p[table.key] = table.p
    value = table.weight[size] * p[_group_keys(ids, cef)]
    at = np.searchsorted(ids, m_ids)
    value[at] = table.weight[size[at]] * m_sdc / max(table.n_environments, 1)
    return value


class EventModel:
    """One density's event-aware model: the group tables (``table``, ``ecc_table``), the
    per-word FIT / scale unprotected (``word_fit``) and under SEC-DED (``word_ecc``), and
    :meth:`models` (the per-bit model, report block by block). Size 1 is ``share_1 / N_1``
    times the single-bit per-bit model (``single_models()``, as :func:`mcu_section`'s;
    SEC-DED corrects every size-1 event), sizes ≥ 2 their rows' values split over their
    cells (``single_models=None``: those alone); ``base`` is what every bit carries
    (non-zero for uniform campaigns only, as the single-bit model's)."""

    def __init__(self, spec, image, parts: McuParts, plan: McuPlan, counts, single_models: Callable | None):
        self._args = (spec, image, parts, counts)
        summary, shares_ = parts.summary, shares(spec)
        self.single_models = single_models
        n_1 = int(summary.events[summary.sizes.tolist().index(1)]) if 1 in summary.sizes.tolist() else 0
        require(n_1 in (0, int(image.fault_sites)), "parts", "size-1 events are not the image's bits",
                "one size-1 event per fault site")
        # share_1 / N_1 per unit of P(SDC-C)
        self.single_weight = shares_.get(1, 0.0) / n_1 if n_1 and single_models else 0.0
        t, t_ecc = _tally_groups(_blocks(spec, image, parts, counts))
        self.table = group_table(*t, summary, shares_, plan.n_environments)
        self.ecc_table = group_table(*t_ecc, summary, shares_, plan.n_environments)
        for table, rows in ((self.table, summary.rows), (self.ecc_table, summary.ecc_rows)):
            by_size = [int(table.rows[table.size() == k].sum()) for k in summary.sizes.tolist()]
            require(by_size == [int(r) for r in rows], "parts", "event rows differ from the summaries", "the parts' rows")
        n_words = int(image.indptr[-1])
        self.word_fit, self.word_ecc = np.zeros(n_words), np.zeros(n_words)
        none = np.zeros(0)
        for _, _, rows, ecc in _blocks(spec, image, parts, counts):
            self._spread(rows, self.table, False, self.word_fit, none, 0)
            self._spread(ecc, self.ecc_table, True, self.word_ecc, none, 0)
        self.base = 0.0
        if self.single_weight:
            self.base = add_structure_extra(self.word_fit, self.single_models(), int(image.word_bits), self.single_weight)

    def _with_single(self, blocks):
        """``(block, single-bit model of its sites or None)`` per report block."""
        if not self.single_weight:
            return ((block, None) for block in blocks)
        return zip(blocks, self.single_models(), strict=True)

    def _spread(self, rows, table, residual, word_out, bit_out, bit_lo) -> None:
        spec, image = self._args[:2]
        layout = layout_of(spec, image)
        ids = rows[0]
        if ids.size:
            _spread_rows(ids, _row_values(*rows, table), layout.row_indptr, layout.word_indptr, layout.columns,
                         layout.interleave, layout.word_bits, residual, word_out, bit_out, bit_lo)

    def models(self):
        """The unprotected per-bit model (``BitProbabilities`` in FIT / scale), one per
        report block in order (sites ascending, blocks on word boundaries)."""
        spec, image, parts, counts = self._args
        wb, total = int(image.word_bits), int(image.indptr[-1]) * int(image.word_bits)
        for (a, b, rows, _), single in self._with_single(_blocks(spec, image, parts, counts)):
            lo, hi = int(image.indptr[a]) * wb, int(image.indptr[b]) * wb
            bits = np.zeros(hi - lo)
            self._spread(rows, self.table, False, np.zeros(0), bits, lo)
            base = 0.0
            if single is not None:
                base = self.single_weight * single.base
                bits[single.site - lo] += self.single_weight * (single.p - single.base)
                if base:
                    bits += base
            site = np.flatnonzero(bits != base)
            yield BitProbabilities(base, site + lo, bits[site], total)


def mcu_section(spec, image, parts: McuParts, plan: McuPlan, counts, envs, single: dict, single_models: Callable,
                access=None) -> dict:
    """The ``mcu`` entry of one density (JSON types) from the event parts and this
    density's counts (``counts()`` yields its :class:`McuCounts` in motion order; called
    a few times). ``single`` is the density's single-bit section (its FIT goes beside, its
    ``P(SDC)`` is ``P(SDC | 1)``) and ``single_models()`` its per-bit models
    (:func:`cefsim.campaign.single_bit_models`), size 1's part of the event model."""

    bits_cdm, reuse_n, fit_raw, _ = fit_scale(spec, image, single_fault_sites(image))
    shares_ = shares(spec)
    scale = bits_cdm / 2**20 * fit_raw * reuse_n
    summary, n_env, conf = parts.summary, plan.n_environments, spec.confidence
    t = _tally(counts(), plan)
    measured = {k: (v[0], v[1]) for k, v in t.items()}
    ecc_measured = {k: (v[2], v[3]) for k, v in t.items()}
    p_by = _p_by_size(summary, summary.rows, measured, n_env, conf, single["p_sdc"])
    fit, extra = _fit(bits_cdm, p_by, shares_, fit_raw, reuse_n)
    p_ecc = _p_by_size(summary, summary.ecc_rows, ecc_measured, n_env, conf)
    fit_ecc, extra_ecc = _fit(bits_cdm, p_ecc, shares_, fit_raw, reuse_n)
    outcomes = _outcomes(spec, image, parts, None)
    due = due_fit(bits_cdm, outcomes, shares_, fit_raw, reuse_n)
    i2 = interleaved(spec)
    outcomes_i = _outcomes(spec, image, parts, i2) if i2 != spec.fault_model.interleave else outcomes
    due_i = due_fit(bits_cdm, outcomes_i, shares_, fit_raw, reuse_n)
    require(all(c["passes"] == 0 for c in outcomes_i.values()), "fault_model.interleave",
            "an event puts several cells in a word at the interleaved layout", "interleave ≥ largest size")
    fi_runs = sum(v[0] + v[2] for v in t.values()) * n_env
    model, orderings = _event_model(spec, image, parts, plan, counts, envs, access, single_models)
    word_fit, word_ecc = model.word_fit, model.word_ecc
    n_words, wb = int(image.indptr[-1]), int(image.word_bits)
    acc = accelerator_of(image)
    profiles = {name: StreamedProfile(o, curve_budgets(o), scale, model.base, n_words * wb)
                for name, o in orderings.items()}
    for bits in model.models():
        for profile in profiles.values():
            profile.add(bits)
    curves = {name: fit_reduction_curve(profiles[name], o) for name, o in orderings.items()}
    # plans on the FIT's upper end (as sil), per technique family
    factor = fit["ci_high"] / fit["estimate"] if fit["estimate"] > 0 else 1.0
    ecc_factor = fit_ecc["ci_high"] / fit_ecc["estimate"] if fit_ecc["estimate"] > 0 else 1.0
    share = tuple(acc.storage_share)
    check = secded_check_bits(image.accelerator, wb)
    ecc_area = 1.0 + check / wb
    f_hi = word_fit * scale * factor
    families = {
        "secded": [_greedy(f_hi, word_ecc * scale * ecc_factor, ecc_area, share, "SEC-DED", lv, 1.0) for lv in SIL_BOUNDS],
        "secded_interleaved": [_greedy(f_hi, np.zeros(n_words), ecc_area, share, f"SEC-DED + interleave {i2}", lv, 1.0)
                               for lv in SIL_BOUNDS],
    }
    if image.accelerator in ("A1", "A2"):
        families["latches"] = plan_summaries(f_hi, accelerator=image.accelerator, word_bits=wb, storage_share=share)
    else:
        families["tmr"] = [_greedy(f_hi, f_hi * 1e-6, 3.5, share, "TMR", lv, 1.0) for lv in SIL_BOUNDS]
    best = []
    for lv in SIL_BOUNDS:
        options = [(name, plans[lv - 1]) for name, plans in families.items()]
        feasible = [o for o in options if o[1]["feasible"]]
        name, p = min(feasible or options, key=lambda o: (o[1]["area_overhead_percent"], o[1]["fit_after"]))
        if p["feasible"] and p["area_overhead_percent"] == 0:
            name = "none"  # met unprotected: every family's plan protects nothing
        best.append({"sil_target": lv, "family": name, "feasible": p["feasible"], "fit_after": p["fit_after"],
                     "area_overhead_percent": p["area_overhead_percent"]})
    protect_all = {
        "SEC-DED": {"sdc_fit": fit_ecc, "due_fit": due["fit"], "area_overhead_percent": 100 * share[0] * (ecc_area - 1)},
        f"SEC-DED + interleave {i2}": {"sdc_fit": {k: 0.0 for k in fit}, "due_fit": due_i["fit"],
                                       "area_overhead_percent": 100 * share[0] * (ecc_area - 1)},
        "TMR": {"sdc_fit": {k: v * 1e-6 for k, v in fit.items()}, "due_fit": 0.0,
                "area_overhead_percent": 100 * share[0] * 2.5},
    }
    entry = {
        "fault_model": {"sizes": {str(k): v for k, v in shares_.items()}, "interleave": spec.fault_model.interleave},
        "p_sdc_by_size": p_by,
        "p_sdc": extra["p_sdc"],
        "fit": fit,
        "fit_by_size": extra["by_size"],
        "sil": sil_level(fit["ci_high"]),
        "sil_estimate": sil_level(fit["estimate"]),
        "single_bit": {"p_sdc": single["p_sdc"], "fit": single["fit"], "sil": single["sil"]},
        "due": {"fit": due["fit"], "p_due": due["p_due"], "outcomes": outcomes, "interleave": spec.fault_model.interleave},
        "ecc": {
            "without_interleaving": {"interleave": spec.fault_model.interleave, "sdc_fit": fit_ecc,
                                     "p_sdc_by_size": p_ecc, "fit_by_size": extra_ecc["by_size"],
                                     "due_fit": due["fit"], "p_due": due["p_due"], "outcomes": outcomes},
            "with_interleaving": {"interleave": i2, "sdc_fit": {k: 0.0 for k in fit}, "due_fit": due_i["fit"],
                                  "p_due": due_i["p_due"], "outcomes": outcomes_i,
                                  "exact": "every event puts at most one cell in a word: all corrected"},
            "check_bits": check,
        },
        "fi_runs": fi_runs,
        "fi_runs_phase1": int(summary.events.sum()),
        "phase1_rows": summary.phase1_rows,
        "mitigation": {"curves": curves, "plans": families, "best": best, "protect_all": protect_all,
                       "plans_fit": "upper end of the FIT interval, as sil",
                       "scores": ("event FIT split over the cells it flips: every Phase-1 row with C ≠ ∅ its measured "
                                  "P(SDC-C), else its (size, CEF) group's estimate calibrated to the size's P(SDC | k) "
                                  "(the model's FIT is the headline FIT)"),
                       "model": {"unprotected": model.table.describe(), "secded": model.ecc_table.describe()}},
    }
    return plain(entry)


def _measured(parts: McuParts, plan: McuPlan, counts) -> tuple[dict, dict]:
    t = _tally(counts(), plan)
    return {k: (v[0], v[1]) for k, v in t.items()}, {k: (v[2], v[3]) for k, v in t.items()}


def _event_model(spec, image, parts: McuParts, plan: McuPlan, counts, envs, access, single_models: Callable):
    """The :class:`EventModel` of one density and the orderings of every applicable
    heuristic (``cef``/``cs_volume``: word sums of the bits' event-averaged CEF / CS
    volume; ``ideal``: the model's word FIT)."""

    shares_ = shares(spec)
    layout = layout_of(spec, image)
    n_words = int(image.indptr[-1])
    model = EventModel(spec, image, parts, plan, counts, single_models)
    cef_score, cs_score = np.zeros(n_words), np.zeros(n_words)
    for i in range(len(parts)):
        _word_scores(parts.part(i).events, layout, shares_, cef_score, cs_score)
    if envs is not None:
        access = density_access(image, envs)
    orderings = {}
    for name in applicable_heuristics(image.accelerator):
        if name in ("cef", "cs_volume", "ideal"):
            scores = {"cef": cef_score, "cs_volume": cs_score, "ideal": model.word_fit}[name]
            orderings[name] = make_ordering(name, phase1=None, image=image, seed=spec.seed, scores=scores)
        else:
            orderings[name] = heuristic_ordering(name, spec=spec, image=image, phase1=None, access=access)
    return model, orderings


def mcu_placement(spec, image, parts: McuParts, plan: McuPlan, counts, single_models: Callable, heuristic: str,
                  budget, envs=None) -> dict:
    """Placement map (SPEC §8) of an mcu campaign's density: the structures a heuristic
    protects for ``budget``, with the event FIT left — the report's ``mcu`` curves at that
    budget (``single_models``: the density's single-bit per-bit models, size 1's)."""

    allowed = applicable_heuristics(image.accelerator)
    require(heuristic in allowed, "heuristic", f"{heuristic!r} does not apply to {image.accelerator}", ", ".join(allowed))
    bits_cdm, reuse_n, fit_raw, _ = fit_scale(spec, image, single_fault_sites(image))
    model, orderings = _event_model(spec, image, parts, plan, counts, envs, None, single_models)
    return placement_map(model.models(), orderings[heuristic], image, bits_cdm / 2**20 * fit_raw * reuse_n, budget)


def single_fault_sites(image):
    """A stand-in with ``fault_sites`` for :func:`cefsim.analysis.report.fit_scale`."""
    class _Sites:
        fault_sites = int(image.fault_sites)
    return _Sites()


def _outcomes(spec, image, parts: McuParts, interleave: int | None) -> dict:
    layout = layout_of(spec, image, interleave)
    total = None
    for a, b in parts.ranges:
        c = ecc_event_counts(layout, sizes(spec), a, b)
        total = c if total is None else {k: {o: total[k][o] + v for o, v in c[k].items()} for k in c}
    return total


def merge_section(section: dict, mcu: dict) -> dict:
    """The density's report section of an mcu campaign: the §15 numbers (p_sdc, fit, sil)
    in the headline fields, the single-bit ones under ``mcu.single_bit``, and ``mcu``."""
    out = dict(section)
    for key in ("p_sdc", "fit", "sil", "sil_estimate"):
        out[key] = mcu[key]
    out["mcu"] = mcu
    return out


# --- exports -------------------------------------------------------------------------


def events_name(spec) -> str:
    return f"events-{spec.accelerator}.parquet"


class McuCountsParts:
    """One density's :class:`McuCounts` as parts over motion ranges (loaded one at a time)."""

    def __init__(self, ranges: Sequence[tuple[int, int]], load: Callable[[int], McuCounts]):
        self.ranges = [(int(a), int(b)) for a, b in ranges]
        self._load = load

    def __iter__(self):
        return (self._load(i) for i in range(len(self.ranges)))

    def __call__(self):
        return iter(self)

    def between(self, layout, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """``(event, sdc)`` unprotected of motions ``[start, stop)``."""
        lo, hi = layout.id_range(start, stop)
        ev, sdc = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
        for i, (a, b) in enumerate(self.ranges):
            if a < stop and b > start:
                c = self._load(i)
                keep = (c.event >= lo) & (c.event < hi)
                ev.append(c.event[keep])
                sdc.append(c.sdc[keep])
        return np.concatenate(ev), np.concatenate(sdc)


@dataclass(frozen=True, eq=False)
class McuResults:
    """What an mcu campaign adds to its single-bit results."""

    parts: McuParts
    plans: dict  # label -> McuPlan
    counts: dict  # label -> McuCountsParts


@dataclass(frozen=True)
class _Measured:
    event: np.ndarray
    sdc: np.ndarray


def write_events(target, spec, image, mcu: McuResults) -> None:
    """``events-<A>.parquet`` (SPEC §15) Phase-1 part by part, each with the densities'
    measurements of its motions (same bytes however the motions were split into parts
    only if the parts are the same; the parts are the shards' motion ranges)."""

    layout = layout_of(spec, image)
    names = [f"sdc_{label}" for label in mcu.counts]
    with EventsParquetWriter(target, names) as writer:
        for i, (a, b) in enumerate(mcu.parts.ranges):
            cols = {f"sdc_{label}": _Measured(*c.between(layout, a, b)) for label, c in mcu.counts.items()}
            writer.write(mcu.parts.part(i).events, layout, cols)


def bit_cef_part(spec, image, parts: McuParts, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
    """Bit CEF (the average over the events touching the bit, ``bit_cef``) of motions ``[start, stop)``."""
    layout = layout_of(spec, image)
    events, _ = parts.rows_in(layout, start, stop)
    return chunked_bit_cef(events, layout, shares(spec))


BIT_CEF_ROWS = 1 << 18  # event rows whose cells are unpacked at once (~64 B per flipped word each)


def _motion_chunks(p: EventPhase1Result, layout):
    """``p`` cut at motion boundaries into pieces of at most ~``BIT_CEF_ROWS`` rows (a
    motion with more rows is one piece), in order."""
    start, stop = p.motions
    if p.event.size <= BIT_CEF_ROWS:
        yield p
        return
    at = np.searchsorted(p.event, layout.row_indptr[start : stop + 1] * layout.columns * 8)  # rows before each motion
    lo = 0
    while lo < p.event.size:
        cut = int(at[np.searchsorted(at, lo + BIT_CEF_ROWS, side="right") - 1])
        if cut <= lo:  # one motion above the limit: that motion alone (at[-1] = all rows > lo)
            cut = int(at[np.searchsorted(at, lo, side="right")])
        yield replace(p, event=p.event[lo:cut], cef=p.cef[lo:cut], cs_volume=p.cs_volume[lo:cut])
        lo = cut


def chunked_bit_cef(p: EventPhase1Result, layout, shares_: dict) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~cefsim.events.bit_cef` over whole motions of at most ~``BIT_CEF_ROWS`` rows at a
    time (events touch only their own motion's bits, so the pieces are exact and ascending)."""
    pieces = [bit_cef(piece, layout, shares_) for piece in _motion_chunks(p, layout)]
    return np.concatenate([a for a, _ in pieces]), np.concatenate([b for _, b in pieces])


def _word_scores(p: EventPhase1Result, layout, shares_: dict, cef_out: np.ndarray, cs_out: np.ndarray) -> None:
    """Add each word's sums of its bits' event-averaged CEF and CS volume (the rules of
    ``bit_cef``, both columns in one pass over the rows) to ``cef_out`` / ``cs_out``."""

    weight_of = np.array([shares_.get(k, 0.0) for k in range(9)])
    for piece in _motion_chunks(p, layout):
        rows = (piece.cef > 0) | (piece.cs_volume > 0)
        event = piece.event[rows]
        flip_ptr, flip_word, flip_mask = event_flips(layout, event)
        ev = np.repeat(np.arange(event.size), np.diff(flip_ptr))
        bits = np.unpackbits(flip_mask.astype("<u8").view(np.uint8).reshape(-1, 8), axis=1, bitorder="little")
        entry, bit = np.nonzero(bits)
        word, e = flip_word[entry], ev[entry]
        size = event[e] % 8 + 1
        n_touch = np.ones(word.size, dtype=np.int64)
        for k in np.unique(size):
            sel = size == k
            n_touch[sel] = touching_counts(layout, int(k), word[sel], bit[sel])
        w = weight_of[size] / n_touch
        np.add.at(cef_out, word, w * piece.cef[rows][e])
        np.add.at(cs_out, word, w * piece.cs_volume[rows][e])
