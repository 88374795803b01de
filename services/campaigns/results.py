"""A campaign's sharded results, read from the shard rows one part at a time.

Phase 1 stays as the parts its shards wrote (rows of scope ``phase1/<key>``, shared by
every campaign with the same Phase 1) plus a small index under the Phase 1 key (motion
ranges and per-part CEF summaries); Phase 2 counts stay as the parts of each density's
shards (scope ``phase2/<campaign>/<density>``). Nothing merges them: the plan, the report,
placement maps and the bits export read part by part (SPEC §13, bounded memory).
Worker side only (imports the simulator lazily, so the API can import this package).
"""

from __future__ import annotations

from collections import OrderedDict
from threading import Lock

from sqlalchemy import func, select

from cefsim.cost import ROW_BYTES  # a decoded Phase-1 row (the cost model counts the cache with it)

from ..artifacts import service as artifacts
from ..config import get_settings
from ..database import session_scope
from .files import shard_result
from .models import Shard
from .service import ROUND_STRIDE, phase1_scope


def stored_result(*where) -> bytes | None:
    """The result of the shard row matching ``where``, from the row or the file store."""
    with session_scope() as db_session:
        row = db_session.execute(select(Shard.result, Shard.result_path).where(*where)).first()
    return None if row is None else shard_result(*row)


def _result(scope: str, index: int) -> bytes:
    data = stored_result(Shard.scope == scope, Shard.index == index)
    if data is None:
        raise LookupError(f"shard {scope}#{index} has no result")
    return data


def _rows(scope: str) -> list[tuple[int, int, int]]:
    """``(index, start, stop)`` of a scope's rows, in order."""
    with session_scope() as db_session:
        return [tuple(r) for r in db_session.execute(
            select(Shard.index, Shard.start, Shard.stop).where(Shard.scope == scope).order_by(Shard.index))]


def part_summary_key(p1_key: str, index: int) -> str:
    """Artifact key of the summary of Phase 1 part ``index`` (stored beside its row)."""
    return f"{p1_key}/summary/{index}"


def save_part_summary(p1_key: str, index: int, start: int, stop: int, part) -> None:
    """Store the summary of a Phase 1 part as its shard computes it (a few KB), so that
    indexing the Phase 1 reads the summaries, not the parts (GBs at paper scale)."""
    from cefsim.phase1 import Phase1Index, Phase1Summary

    artifacts.save(part_summary_key(p1_key, index), Phase1Index([(start, stop)], [Phase1Summary.of(part)]), cache=False)


def index_phase1(p1_key: str) -> None:
    """Store the Phase 1 index under ``p1_key`` (once) from the parts' stored summaries;
    a part without one (written before summaries were stored) is read and summarized."""
    from cefsim.phase1 import Phase1Index, Phase1Result, Phase1Summary

    with session_scope() as db_session:
        if artifacts.exists(db_session=db_session, key=p1_key):
            return
    scope = phase1_scope(p1_key)
    rows = _rows(scope)
    summaries = []
    for i, _, _ in rows:
        stored = artifacts.load(part_summary_key(p1_key, i), Phase1Index, cache=False)
        summaries.append(stored.summaries[0] if stored is not None
                         else Phase1Summary.of(Phase1Result.from_bytes(_result(scope, i))))
    artifacts.save(p1_key, Phase1Index([(a, b) for _, a, b in rows], summaries))


class _PartCache:
    """Decoded Phase-1 parts kept per process, least recently used first out, within
    ``CEF_PART_CACHE_BYTES``. Only a Phase 1 whose parts all fit is kept: the steps read a
    Phase 1 in passes, which an LRU smaller than it would only churn. A part is keyed by
    its scope, index and motion range; its content follows from them (the Phase 1 key
    holds every input and the code's version), so an entry never goes stale — a Phase 1
    deleted and computed again has the same bytes."""

    def __init__(self):
        self._parts: OrderedDict[tuple, object] = OrderedDict()
        self._bytes = 0
        self._lock = Lock()

    def fits(self, rows: int) -> bool:
        return rows * ROW_BYTES <= get_settings().part_cache_bytes

    def get(self, key: tuple):
        with self._lock:
            entry = self._parts.get(key)
            if entry is None:
                return None
            self._parts.move_to_end(key)
            return entry[0]

    def put(self, key: tuple, part) -> None:
        size = artifacts.footprint(part)
        budget = get_settings().part_cache_bytes
        with self._lock:
            if key in self._parts or size > budget:
                return
            self._parts[key] = (part, size)
            self._bytes += size
            while self._bytes > budget:
                self._bytes -= self._parts.popitem(last=False)[1][1]

    def held_bytes(self) -> int:
        with self._lock:
            return self._bytes

    def clear(self) -> None:
        with self._lock:
            self._parts.clear()
            self._bytes = 0


PART_CACHE = _PartCache()


def phase1_parts(p1_key: str, image):
    """The Phase 1 of ``p1_key`` as ``Phase1Parts`` over its shard rows (decoded parts
    kept in :data:`PART_CACHE` when the whole Phase 1 fits it)."""
    from cefsim.phase1 import Phase1Index, Phase1Parts, Phase1Result

    index = artifacts.load(p1_key, Phase1Index)
    if index is None:
        raise LookupError(f"artifact {p1_key} is missing")
    scope = phase1_scope(p1_key)
    keep = PART_CACHE.fits(sum(int(s.rows) for s in index.summaries))

    def load(i: int):
        key = (scope, i, *index.ranges[i])
        part = PART_CACHE.get(key) if keep else None
        if part is None:
            part = Phase1Result.from_bytes(_result(scope, i))
            if keep:
                PART_CACHE.put(key, part)
        return part

    return Phase1Parts(index.ranges, index.summaries, load, image.indptr)


def _density_rows(campaign_id: str, density: str) -> list[tuple[int, int, int, int]]:
    """``(id, index, start, stop)`` of one density's Phase 2 rows of every round, in index
    (round, shard) order."""
    with session_scope() as db_session:
        return [tuple(r) for r in db_session.execute(
            select(Shard.id, Shard.index, Shard.start, Shard.stop)
            .where(Shard.campaign_id == campaign_id, Shard.kind == "phase2", Shard.density == density)
            .order_by(Shard.index))]


def _result_of(row_id: int) -> bytes:
    data = stored_result(Shard.id == row_id)
    if data is None:
        raise LookupError(f"shard {row_id} has no result")
    return data


def phase2_rounds(campaign_id: str, density: str) -> int:
    """Phase-2 rounds whose rows exist for one density (at least 1)."""
    with session_scope() as db_session:
        top = db_session.scalar(select(func.max(Shard.index)).where(
            Shard.campaign_id == campaign_id, Shard.kind == "phase2", Shard.density == density))
    return 1 if top is None else int(top) // ROUND_STRIDE + 1


def counts_parts(campaign_id: str, density: str, image, round: int | None = None):
    """One density's Phase 2 counts as ``Phase2Parts`` over its shard rows: of every round
    (``round=None``, what the report reads) or of one round."""
    from cefsim.analysis.phase2 import Phase2Counts, Phase2Parts
    from cefsim.campaign import site_bounds

    rows = _density_rows(campaign_id, density)
    if round is not None:
        rows = [r for r in rows if r[1] // ROUND_STRIDE == round]
    ids = [row_id for row_id, _, _, _ in rows]
    return Phase2Parts([site_bounds(image, a, b) for _, _, a, b in rows],
                       lambda k: Phase2Counts.from_bytes(_result_of(ids[k])))


# --- multi-cell upsets (SPEC §15): event parts and counts are artifacts beside the rows


def mcu_parts(spec, ms_key: str):
    """An mcu campaign's event Phase 1 as ``McuParts`` over its Phase 1 rows' ranges (each
    part and its summary stored by the Phase 1 shard under ``mcu_phase1_key``)."""
    from cefsim.mcu import McuPart, McuParts, McuSummary

    from ..artifacts.keys import mcu_phase1_key, phase1_key

    ranges = [(a, b) for _, a, b in _rows(phase1_scope(phase1_key(spec, ms_key)))]
    keys = [mcu_phase1_key(spec, ms_key, a, b) for a, b in ranges]
    summaries = [_need(f"{key}/summary", McuSummary) for key in keys]
    return McuParts(ranges, summaries, lambda i: _need(keys[i], McuPart, cache=False))


def mcu_counts_parts(spec, campaign_id: str, density: str):
    """One density's event counts as ``McuCountsParts`` over its round-0 Phase 2 rows."""
    from cefsim.mcu import McuCounts, McuCountsParts

    from ..artifacts.keys import mcu_counts_key

    ranges = [(a, b) for _, index, a, b in _density_rows(campaign_id, density) if index < ROUND_STRIDE]
    keys = [mcu_counts_key(spec, density, a, b) for a, b in ranges]
    return McuCountsParts(ranges, lambda i: _need(keys[i], McuCounts, cache=False))


def mcu_results(spec, ms_key: str, campaign_id: str):
    """What finalize needs of an mcu campaign (``cefsim.mcu.McuResults``), or None."""
    from cefsim.mcu import McuPlan, McuResults, is_mcu

    from ..artifacts.keys import mcu_plan_key

    if not is_mcu(spec):
        return None
    labels = spec.density_labels()
    return McuResults(mcu_parts(spec, ms_key), {d: _need(mcu_plan_key(spec, d), McuPlan) for d in labels},
                      {d: mcu_counts_parts(spec, campaign_id, d) for d in labels})


def _need(key: str, kind, cache: bool = True):
    obj = artifacts.load(key, kind, cache=cache)
    if obj is None:
        raise LookupError(f"artifact {key} is missing")
    return obj


def phase2_totals(campaign_id: str, density: str, plans, phase1, image):
    """Sum of the integer tallies of one density's Phase 2 rows over the rounds of
    ``plans`` (round r's plan at ``plans[r]``): each row's tally is stored beside its
    counts by its shard; a row written before tallies were stored is tallied here."""
    from cefsim.analysis.phase2 import Phase2Counts, Phase2Tally
    from cefsim.campaign import shard_tally

    totals = None
    for row_id, index, start, stop in _density_rows(campaign_id, density):
        data = _result_of(row_id)
        tally = Phase2Tally.from_members(data)
        if tally is None:
            plan = plans[index // ROUND_STRIDE]
            tally = shard_tally(plan, phase1, Phase2Counts.from_bytes(data), image, start, stop)
        totals = tally if totals is None else totals + tally
    return totals
