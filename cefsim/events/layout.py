"""Physical row layout and event sites of a multi-cell upset (SPEC §15).

A motion's words are stored in physical rows of ``I`` (interleave) consecutive
addresses: row ``r`` holds addresses ``r·I … r·I + I − 1`` (the last row of a motion may
hold fewer, ``w = min(I, W − r·I)`` words). In a row, bit ``j`` of the word at address
``r·I + i`` sits at column ``j·I + i``, so a row has ``C = B·I`` columns (``B`` bits per
word) of which the columns with ``column mod I < w`` exist. A ``k``-cell event covers
columns ``c … c+k−1`` of one row; every start ``c`` with all ``k`` cells inside the row
and on existing words is one event site.

Event ids (int64, global over the image)::

    id = ((row_indptr[motion] + row) · C + column) · 8 + (size − 1)

``row_indptr`` (int64, ``n_motions + 1``) counts the rows of the motions before, so
ascending ids are (motion, row, column, size) order, and a motion range
``[start, stop)`` is the id range ``[row_indptr[start]·C·8, row_indptr[stop]·C·8)``.
Not every id is a site (invalid starts are skipped); :func:`valid_events` tells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import require

MAX_EVENT_SIZE = 8  # SPEC §15 sizes 1–8; also the size stride of the id scheme
MAX_INTERLEAVE = 16
INTERLEAVE_ALLOWED = "a power of two from 1 to 16"


@dataclass(frozen=True, eq=False)
class EventLayout:
    """SPEC §15 rows of one image at interleave ``I``.

    Attributes
    ----------
    accelerator : str
    word_bits : int
        ``B``.
    interleave : int
        ``I``.
    word_indptr : int64, shape (n_motions + 1,)
        The image's ``indptr`` (motion ``m`` owns global addresses
        ``word_indptr[m] … word_indptr[m+1] − 1``).
    row_indptr : int64, shape (n_motions + 1,)
        Motion ``m`` owns global rows ``row_indptr[m] … row_indptr[m+1] − 1``.
    """

    accelerator: str
    word_bits: int
    interleave: int
    word_indptr: np.ndarray
    row_indptr: np.ndarray

    @property
    def columns(self) -> int:
        """``C = B·I`` columns per row."""
        return self.word_bits * self.interleave

    @property
    def n_motions(self) -> int:
        return self.row_indptr.size - 1

    def id_range(self, start: int, stop: int) -> tuple[int, int]:
        """Event ids ``[lo, hi)`` of motions ``[start, stop)``."""
        stride = self.columns * MAX_EVENT_SIZE
        return int(self.row_indptr[start]) * stride, int(self.row_indptr[stop]) * stride

    def event_ids(self, motion, row, column, size) -> np.ndarray:
        """``(motion, row within the motion, column, size)`` → global ids (int64)."""
        g = self.row_indptr[np.asarray(motion, dtype=np.int64)] + np.asarray(row, dtype=np.int64)
        return (g * self.columns + np.asarray(column, dtype=np.int64)) * MAX_EVENT_SIZE + (
            np.asarray(size, dtype=np.int64) - 1
        )

    def locate(self, ids) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Global ids → ``(motion, row within the motion, column, size)`` int64 arrays."""
        ids = np.asarray(ids, dtype=np.int64)
        cell, size_1 = np.divmod(ids, MAX_EVENT_SIZE)
        g, column = np.divmod(cell, self.columns)
        motion = np.searchsorted(self.row_indptr, g, side="right") - 1
        return motion, g - self.row_indptr[motion], column, size_1 + 1

    def row_words(self, motion, row) -> np.ndarray:
        """Words in each given row (``I`` except in a short last row)."""
        motion = np.asarray(motion, dtype=np.int64)
        n_words = self.word_indptr[motion + 1] - self.word_indptr[motion]
        return np.minimum(self.interleave, n_words - np.asarray(row, dtype=np.int64) * self.interleave)

    def flips(self, event_id: int) -> list[tuple[int, int]]:
        """The cells one event flips, ``[(address within its motion, bit), …]`` in column order."""
        motion, row, column, size = (int(x[0]) for x in self.locate([event_id]))
        I = self.interleave
        return [(row * I + (c % I), c // I) for c in range(column, column + size)]


def event_layout(image, interleave: int = 1) -> EventLayout:
    """The SPEC §15 rows of ``image`` (an :class:`~cefsim.accelerators.Image`)."""
    require(
        isinstance(interleave, (int, np.integer)) and 1 <= interleave <= MAX_INTERLEAVE and not interleave & (interleave - 1),
        "fault_model.interleave",
        f"{interleave!r} is not a power of two up to {MAX_INTERLEAVE}",
        INTERLEAVE_ALLOWED,
    )
    n_words = np.diff(np.asarray(image.indptr, dtype=np.int64))
    rows = -(-n_words // interleave)
    return EventLayout(
        accelerator=image.accelerator,
        word_bits=int(image.word_bits),
        interleave=int(interleave),
        word_indptr=np.asarray(image.indptr, dtype=np.int64),
        row_indptr=np.concatenate([[0], np.cumsum(rows)]).astype(np.int64),
    )


def check_sizes(sizes) -> np.ndarray:
    """Event sizes as a sorted unique int64 array, each 1–8."""
    sizes = np.unique(np.asarray(list(sizes), dtype=np.int64))
    require(
        sizes.size > 0 and sizes[0] >= 1 and sizes[-1] <= MAX_EVENT_SIZE,
        "fault_model.sizes",
        f"event sizes {sizes.tolist()} outside 1–{MAX_EVENT_SIZE}",
        f"sizes from 1 to {MAX_EVENT_SIZE}",
    )
    return sizes


def events_per_row(width: np.ndarray, word_bits: int, interleave: int, size: int) -> np.ndarray:
    """Event sites of ``size`` in rows holding ``width`` words (int64, like ``width``).

    A full row has ``B·I − k + 1``; a short row (``w < I``) only has starts whose ``k``
    columns stay on its ``w`` words without wrapping past them: ``B·max(0, w − k + 1)``.
    """
    width = np.asarray(width, dtype=np.int64)
    full = word_bits * interleave - size + 1
    short = word_bits * np.maximum(0, width - size + 1)
    return np.where(width >= interleave, max(full, 0), short)


def event_counts(layout: EventLayout, sizes, start: int = 0, stop: int | None = None) -> np.ndarray:
    """Number of event sites of each size (int64, aligned with ``check_sizes(sizes)``) in
    motions ``[start, stop)``: the population ``N_k`` of SPEC §15's ``P(SDC | k)``."""
    stop = layout.n_motions if stop is None else stop
    sizes = check_sizes(sizes)
    n_words = np.diff(layout.word_indptr[start : stop + 1])
    I = layout.interleave
    full_rows = n_words // I
    last = n_words - full_rows * I  # words in a short last row (0: none)
    out = np.zeros(sizes.size, dtype=np.int64)
    for i, k in enumerate(sizes):
        per_full = int(events_per_row(np.array([I]), layout.word_bits, I, int(k))[0])
        out[i] = int(full_rows.sum()) * per_full + int(events_per_row(last[last > 0], layout.word_bits, I, int(k)).sum())
    return out


@njit(cache=True, inline="always")
def _valid(column, size, width, columns, interleave):
    if column < 0 or column + size > columns:
        return False
    if width >= interleave:
        return True
    return column % interleave + size <= width


def valid_events(layout: EventLayout, ids: np.ndarray) -> np.ndarray:
    """Whether each id is an event site of the layout (bool, like ``ids``)."""
    ids = np.asarray(ids, dtype=np.int64)
    lo, hi = layout.id_range(0, layout.n_motions)
    inside = (ids >= lo) & (ids < hi)
    out = np.zeros(ids.shape, dtype=bool)
    motion, row, column, size = layout.locate(ids[inside])
    width = layout.row_words(motion, row)
    I, C = layout.interleave, layout.columns
    ok = (column + size <= C) & ((width >= I) | (column % I + size <= width))
    out[inside] = ok
    return out


@njit(cache=True)
def _all_events(row_words, columns, interleave, sizes, first_row):
    """Every event site of consecutive rows (``row_words`` words each, global row of the
    first ``first_row``), ascending ids."""
    n = 0
    for r in range(row_words.size):
        for c in range(columns):
            for k in sizes:
                if _valid(c, k, row_words[r], columns, interleave):
                    n += 1
    out = np.empty(n, dtype=np.int64)
    n = 0
    for r in range(row_words.size):
        for c in range(columns):
            for k in sizes:
                if _valid(c, k, row_words[r], columns, interleave):
                    out[n] = ((first_row + r) * columns + c) * 8 + (k - 1)
                    n += 1
    return out


def _row_words_of(layout: EventLayout, start: int, stop: int) -> np.ndarray:
    n_words = np.diff(layout.word_indptr[start : stop + 1])
    rows = np.diff(layout.row_indptr[start : stop + 1])
    motion = np.repeat(np.arange(start, stop), rows)
    row = np.arange(int(rows.sum())) - np.repeat(layout.row_indptr[start:stop] - layout.row_indptr[start], rows)
    return np.minimum(layout.interleave, np.repeat(n_words, rows) - row * layout.interleave).astype(np.int64), motion


def all_events(layout: EventLayout, sizes, start: int = 0, stop: int | None = None) -> np.ndarray:
    """Every event site of ``sizes`` in motions ``[start, stop)`` (int64 ids, ascending)."""
    stop = layout.n_motions if stop is None else stop
    row_words, _ = _row_words_of(layout, start, stop)
    return _all_events(row_words, layout.columns, layout.interleave, check_sizes(sizes), int(layout.row_indptr[start]))


@njit(cache=True)
def _touching(cell_row, cell_col, cell_width, columns, interleave, sizes):
    n_max = cell_row.size * np.sum(sizes)
    out = np.empty(n_max, dtype=np.int64)
    n = 0
    for i in range(cell_row.size):
        for k in sizes:
            for t in range(k):
                c = cell_col[i] - t
                if _valid(c, k, cell_width[i], columns, interleave):
                    out[n] = (cell_row[i] * columns + c) * 8 + (k - 1)
                    n += 1
    out = np.sort(out[:n])
    keep = np.ones(n, dtype=np.bool_)
    for i in range(1, n):
        keep[i] = out[i] != out[i - 1]
    return out[keep]


def cell_position(layout: EventLayout, word: np.ndarray, bit: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Global word addresses and bits → ``(global row, column, words in that row)``."""
    word = np.asarray(word, dtype=np.int64)
    bit = np.asarray(bit, dtype=np.int64)
    motion = np.searchsorted(layout.word_indptr, word, side="right") - 1
    local_row, i = np.divmod(word - layout.word_indptr[motion], layout.interleave)
    width = layout.row_words(motion, local_row)
    return layout.row_indptr[motion] + local_row, bit * layout.interleave + i, width


def events_touching(layout: EventLayout, sizes, word: np.ndarray, bit: np.ndarray) -> np.ndarray:
    """Event sites of ``sizes`` flipping at least one of the given cells (global word
    address, bit), int64 ids ascending and unique."""
    row, column, width = cell_position(layout, word, bit)
    return _touching(row, column, width.astype(np.int64), layout.columns, layout.interleave, check_sizes(sizes))


def event_flips(layout: EventLayout, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flips of each event, one entry per word it touches.

    Returns
    -------
    indptr : int64 (n + 1,)  event ``e`` owns entries ``indptr[e]:indptr[e+1]``
    word : int64             global word address, ascending within an event
    mask : uint64            bits flipped in that word
    """
    ids = np.asarray(ids, dtype=np.int64)
    return _event_flips(ids, layout.row_indptr, layout.word_indptr, layout.columns, layout.interleave)


@njit(cache=True, inline="always")
def event_origin(event_id, row_indptr, word_indptr, columns, interleave, motion):
    """``(motion, base, column, size)`` of an event id: its motion (``motion`` is the
    previous event's, a hint: ids in ascending order decode in O(1) each), the address of
    its row's first word, its first column and its size. Column ``c`` of the row is bit
    ``c // interleave`` of the word at ``base + c % interleave`` (SPEC §15)."""
    size = event_id % 8 + 1
    cell = event_id // 8
    g, column = cell // columns, cell % columns
    if not (row_indptr[motion] <= g < row_indptr[motion + 1]):
        motion = np.searchsorted(row_indptr, g, side="right") - 1
    base = word_indptr[motion] + (g - row_indptr[motion]) * interleave
    return motion, base, column, size


@njit(cache=True)
def _event_flips(ids, row_indptr, word_indptr, columns, interleave):
    n_max = 0
    for e in range(ids.size):
        n_max += min(ids[e] % 8 + 1, interleave)
    indptr = np.zeros(ids.size + 1, dtype=np.int64)
    word = np.empty(n_max, dtype=np.int64)
    mask = np.empty(n_max, dtype=np.uint64)
    n = 0
    motion = 0
    for e in range(ids.size):
        motion, base, column, size = event_origin(ids[e], row_indptr, word_indptr, columns, interleave, motion)
        first = n
        for t in range(size):
            c = column + t
            address = base + c % interleave
            bit = np.uint64(1) << np.uint64(c // interleave)
            found = False
            for j in range(first, n):
                if word[j] == address:
                    mask[j] |= bit
                    found = True
                    break
            if not found:
                j = n  # insertion keeps addresses ascending
                while j > first and word[j - 1] > address:
                    word[j], mask[j] = word[j - 1], mask[j - 1]
                    j -= 1
                word[j], mask[j] = address, bit
                n += 1
        indptr[e + 1] = n
    return indptr, word[:n], mask[:n]
