"""cefsim.archive.NpzRecord: the one npz codec of the stored result classes — fields in,
fields out, each member's dtype and dimensions checked against its declaration."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import pytest

from cefsim.analysis.phase2 import Phase2Counts, Phase2Plan
from cefsim.archive import NpzRecord, array
from cefsim.events.engine import EventPhase1Result
from cefsim.mcu import McuCounts, McuPart, McuPlan, McuSummary
from cefsim.motion_set import Roadmap, SweptPart
from cefsim.phase1 import Phase1Result


def _event_result(seed: int) -> EventPhase1Result:
    rng = np.random.default_rng(seed)
    return EventPhase1Result("A2", 48, 2, np.array([1, 2], np.int64), np.array([960, 900], np.int64), (3, 9),
                             np.sort(rng.choice(10**6, 40, replace=False)).astype(np.int64),
                             rng.integers(0, 9, 40).astype(np.int32), rng.integers(0, 90, 40).astype(np.int32))


EXAMPLES = [
    Phase1Result("A4", 64, 12_288, (0, 3), np.array([5, 70, 2**40], np.int64), np.array([1, 0, 3], np.int32),
                 np.array([2, 1, 7], np.int32)),
    _event_result(1),
    McuPart(_event_result(2), _event_result(3)),
    McuSummary(np.array([1, 2], np.int64), np.array([10, 9], np.int64), np.array([4, 3], np.int64),
               np.array([0, 1], np.int64), 7),
    McuPlan([1, 2], [0, 2**52], [0, 7], [0, 5], [0, 1], key=2**64 - 3, n_environments=400),
    McuCounts((0, 9), np.array([8, 16], np.int64), np.array([3, 0], np.int64), np.zeros(0, np.int64),
              np.zeros(0, np.int64), 400),
    Roadmap("jaco2", 32, 1.27, np.linspace(0, 1, 12).reshape(2, 6), np.array([[0, 1]], np.int32), ("j1", "j2")),
    SweptPart(4, 6, np.array([3, 1], np.int64), np.array([1, 5, 9, 2], np.int32)),
    Phase2Plan("cef-aware", "D2", 1000, 48, 400, 0.95, 0.025, np.array([0, 1], np.int64), np.array([900, 100], np.int64),
               np.array([30, 100], np.int64), np.array([3, 7], np.int64), np.zeros(0, np.int64),
               positions=np.array([1, 2], np.int64)),
    Phase2Counts(np.array([3, 7], np.int64), np.array([400, 400], np.int64), np.array([0, 12], np.int64)),
]


def _same(a, b) -> bool:
    if isinstance(a, NpzRecord):
        return type(a) is type(b) and all(_same(getattr(a, k), getattr(b, k)) for k in a.__dataclass_fields__)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("record", EXAMPLES, ids=lambda r: type(r).__name__)
def test_every_result_class_round_trips_field_for_field(record):
    data = record.to_bytes()
    back = type(record).from_bytes(data)
    assert _same(back, record)
    assert back.to_bytes() == data  # and writes the same bytes again


@dataclass(frozen=True)
class Sample(NpzRecord):
    label: str
    n: int
    motions: tuple[int, int]
    values: np.ndarray = array(np.int32)
    grid: np.ndarray = array(np.float64, 2, default_factory=lambda: np.zeros((0, 3)))


def _npz(**members) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **members)
    return buffer.getvalue()


def test_writing_casts_to_the_declared_dtype_and_reading_checks_it():
    back = Sample.from_bytes(Sample("x", 3, (1, 2), np.array([1, 2], np.int64)).to_bytes())
    assert back.values.dtype == np.int32 and back.motions == (1, 2) and back.grid.shape == (0, 3)
    good = {"label": np.array("x"), "n": np.array(3), "motions": np.array([1, 2]), "values": np.array([1], np.int32)}
    assert Sample.from_bytes(_npz(**good)).n == 3
    for member, wrong, said in [("values", np.array([1], np.int64), r"Sample\.values: stored int64 with 1 dimensions, declared int32"),
                                ("values", np.array([[1]], np.int32), r"Sample\.values: stored int32 with 2"),
                                ("n", np.array(3.0), r"Sample\.n: stored float64"),
                                ("label", np.array(4), r"Sample\.label: stored int64"),
                                ("motions", np.array(1), r"Sample\.motions: stored int64 with 0")]:
        with pytest.raises(ValueError, match=said):
            Sample.from_bytes(_npz(**(good | {member: wrong})))
    with pytest.raises(ValueError, match="no member 'values'"):
        Sample.from_bytes(_npz(**{k: v for k, v in good.items() if k != "values"}))


def test_extra_members_travel_beside_the_fields():
    counts = EXAMPLES[-1]
    data = counts.to_bytes(tally_total=np.array([5]))
    assert _same(Phase2Counts.from_bytes(data), counts)
    with np.load(io.BytesIO(data)) as z:
        assert z["tally_total"].tolist() == [5]


def test_a_field_without_an_npz_form_is_refused():
    @dataclass(frozen=True)
    class Bad(NpzRecord):
        values: np.ndarray

    with pytest.raises(TypeError, match="Bad.values: .*archive.array"):
        Bad(np.zeros(1)).to_bytes()
