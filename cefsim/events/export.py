"""``events-<A>.parquet`` (SPEC §15): one row per event site with a non-zero ``cef`` or
``cs_volume`` or a measured SDC-C, ordered by (motion, row, column, size).

Written shard by shard (shards in motion order) in row groups of a fixed size, like
``cefsim.phase1.BitsParquetWriter`` for bits, so the bytes do not depend on how the
motions were split: columns ``motion``, ``row``, ``column``,
``size``, ``cef``, ``cs_volume`` (int32) and ``sdc_<density>`` (int64, null where the
event was not measured).
"""

from __future__ import annotations

import numpy as np

from ..archive import parquet_writer
from .engine import EventPhase1Result
from .layout import EventLayout
from ..phase1 import BITS_ROW_GROUP


def _lookup(keys: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    at = np.searchsorted(keys, queries)
    found = at < keys.size
    found[found] = keys[at[found]] == queries[found]
    return found, at[found]


class EventsParquetWriter:
    """Stream ``events-<A>.parquet`` to a path or binary file object.

    ``sdc_names`` fixes the ``sdc_<density>`` columns (the schema); call :meth:`write`
    once per shard in motion order, then :meth:`close` (or use ``with``).
    """

    def __init__(self, path, sdc_names: list[str] = ()):
        import pyarrow as pa  # deferred: heavy, only the export needs it

        self._names = list(sdc_names)
        fields = [(n, pa.int32()) for n in ("motion", "row", "column", "size", "cef", "cs_volume")]
        self.schema = pa.schema(fields + [(n, pa.int64()) for n in self._names])
        self._writer = parquet_writer(path, self.schema)
        self._last = -1
        self._pending: list = []
        self._pending_rows = 0
        self._written = 0

    def write(self, phase1: EventPhase1Result, layout: EventLayout, sdc_columns: dict | None = None) -> None:
        """One shard: its Phase 1 rows plus measured events (``{"sdc_<d>": counts}``, each
        with ``event`` int64 and ``sdc`` int64, e.g. ``EventSdcCounts``) of that shard."""
        import pyarrow as pa  # deferred: heavy, only the export needs it

        measured = {
            name: (np.asarray(m.event, dtype=np.int64), np.asarray(m.sdc, dtype=np.int64))
            for name, m in (sdc_columns or {}).items()
        }
        extra = np.unique(np.concatenate([np.zeros(0, np.int64)] + [e[c > 0] for e, c in measured.values()]))
        extra = extra[~_lookup(phase1.event, extra)[0]]
        rows = np.union1d(phase1.event, extra) if extra.size else phase1.event
        if rows.size and rows[0] <= self._last:
            raise ValueError("shards must be written in motion order")
        has, at = _lookup(phase1.event, rows)
        cef = np.zeros(rows.size, dtype=np.int32)
        cs = np.zeros(rows.size, dtype=np.int32)
        cef[has], cs[has] = phase1.cef[at], phase1.cs_volume[at]
        motion, row, column, size = layout.locate(rows)
        columns = {
            "motion": pa.array(motion.astype(np.int32)), "row": pa.array(row.astype(np.int32)),
            "column": pa.array(column.astype(np.int32)), "size": pa.array(size.astype(np.int32)),
            "cef": pa.array(cef), "cs_volume": pa.array(cs),
        }  # fmt: skip
        for name in self._names:
            counts = np.zeros(rows.size, dtype=np.int64)
            unmeasured = np.ones(rows.size, dtype=bool)
            if name in measured:
                e, c = measured[name]
                found, where = _lookup(rows, e)
                counts[where] = c[found]
                unmeasured[where] = False
            columns[name] = pa.array(counts, mask=unmeasured)
        self._pending.append(pa.table(columns, schema=self.schema))
        self._pending_rows += rows.size
        self._flush(final=False)
        if rows.size:
            self._last = int(rows[-1])

    def _flush(self, final: bool) -> None:

        if not self._pending_rows or (not final and self._pending_rows < BITS_ROW_GROUP):
            return
        import pyarrow as pa  # deferred: heavy, only the export needs it

        table = pa.concat_tables(self._pending).combine_chunks()
        n = table.num_rows if final else table.num_rows // BITS_ROW_GROUP * BITS_ROW_GROUP
        self._writer.write_table(table.slice(0, n), row_group_size=BITS_ROW_GROUP)
        self._written += n
        rest = table.slice(n)
        self._pending, self._pending_rows = ([rest], rest.num_rows) if rest.num_rows else ([], 0)

    def close(self) -> None:
        self._flush(final=True)
        if not self._written:
            self._writer.write_table(self.schema.empty_table())
        self._writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_events_parquet(path, phase1: EventPhase1Result, layout: EventLayout, sdc_columns: dict | None = None) -> None:
    """Whole-campaign convenience: one shard, one row group."""
    with EventsParquetWriter(path, sorted(sdc_columns or {})) as writer:
        writer.write(phase1, layout, sdc_columns)
