""""CEF over X" on hand curves, and the paper's own pooling arithmetic (SPEC §8)."""

import math

import numpy as np
import pytest

from cefsim.analysis.compare import (
    FIXED_FRACTIONS,
    MEAN_GRID,
    PAPER_PER_ACCELERATOR,
    compare_curves,
    fit_left_at,
    geometric_mean,
    per_accelerator,
    pool,
    ratio_at,
    zero_fraction,
)


def test_paper_pooling_reproduces_its_figures():
    pooled = pool(PAPER_PER_ACCELERATOR)
    # by hand: (52.35·2.46·18.89·9.41)^(1/4), (52.35·1.76)^(1/2), (1.90·9.41)^(1/2)
    assert pooled["uniform"]["value"] == pytest.approx((52.35 * 2.46 * 18.89 * 9.41) ** 0.25)
    assert round(pooled["uniform"]["value"], 2) == 12.30
    assert round(pooled["bit_position"]["value"], 2) == 9.60
    assert round(pooled["access_frequency"]["value"], 2) == 4.23
    assert pooled["uniform"]["accelerators"] == ["A1", "A2", "A3_scaled", "A4"]
    assert pooled["access_frequency"]["missing"] == []


def test_pool_skips_missing_accelerators_and_says_so():
    pooled = pool({"uniform": {"A1": 4.0, "A2": 9.0}})
    assert pooled["uniform"]["value"] == pytest.approx(6.0)
    assert pooled["uniform"]["missing"] == ["A3_scaled", "A4"]
    assert pooled["bit_position"]["value"] is None


def test_per_accelerator_is_the_geometric_mean_of_its_curves_then_pooled():
    rows = [("A1", "uniform", 2.0), ("A1", "uniform", 8.0), ("A2", "uniform", 16.0), ("A2", "uniform", None)]
    per = per_accelerator(rows)
    assert per["uniform"] == {"A1": pytest.approx(4.0), "A2": pytest.approx(16.0)}
    assert pool(per)["uniform"]["value"] == pytest.approx(8.0)  # not the mean over the three rows (6.35)
    assert geometric_mean([2.0, 8.0, 16.0]) == pytest.approx(6.3496, abs=1e-4)


CEF = {"fraction": [0.0, 0.1, 0.2, 0.3, 1.0], "fit_left": [100.0, 50.0, 0.0, 0.0, 0.0]}
OTHER = {"fraction": [0.0, 0.1, 0.2, 0.3, 1.0], "fit_left": [100.0, 80.0, 40.0, 0.0, 0.0]}


def test_ratio_on_hand_curves():
    # f = 0.1: 80/50; f = 0.05: linear → cef 75, other 90; f = 0.15: 25 vs 60
    assert ratio_at(CEF, OTHER, [0.1, 0.05, 0.15]).tolist() == pytest.approx([1.6, 1.2, 2.4])
    assert fit_left_at(OTHER, [0.25]).tolist() == [20.0]
    r = ratio_at(CEF, OTHER, [0.25, 0.5])
    assert np.isinf(r[0]) and np.isnan(r[1])  # only cef at 0; both at 0
    assert zero_fraction(CEF) == 0.2 and zero_fraction(OTHER) == 0.3
    assert zero_fraction({"fraction": [0, 1], "fit_left": [1.0, 0.5]}) is None


def test_compare_curves_counts_finite_points_and_fixed_fractions():
    out = compare_curves(CEF, OTHER)
    # finite ratios at f = 0.01 … 0.19: 19 of the 99 grid points
    assert out["points"] == 19 and out["grid_points"] == len(MEAN_GRID) == 99
    f = np.arange(1, 20) / 100
    cef = 100 - 500 * f
    other = np.where(f <= 0.1, 100 - 200 * f, 80 - 400 * (f - 0.1))
    assert out["mean"] == pytest.approx(math.exp(np.mean(np.log(other / cef))))
    assert set(out["at"]) == {f"{x:g}" for x in FIXED_FRACTIONS}
    assert out["at"]["0.1"] == pytest.approx(1.6) and out["at"]["0.2"] is None and out["at"]["0.5"] is None
    assert out["zero_at"] == {"cef": 0.2, "other": 0.3}


def test_ratio_uses_each_curves_own_total():
    # a curve from another model with twice the FIT: reductions, not FIT left, are compared
    doubled = {"fraction": OTHER["fraction"], "fit_left": [2 * x for x in OTHER["fit_left"]]}
    assert ratio_at(CEF, doubled, [0.1]).tolist() == pytest.approx([1.6])


# --- each heuristic's order against its definition (SPEC §8), on a hand case ----------

from types import SimpleNamespace  # noqa: E402

from cefsim.analysis.mitigation import make_ordering  # noqa: E402
from cefsim.analysis.sampling import stream_rng  # noqa: E402

WB = 3  # bits per word: field x = bits [0, 2), field y = bit 2
PHASE1 = SimpleNamespace(
    # word 0: one bit of CEF 1; word 1: one of CEF 5; word 2: two of CEF 2; word 3: none
    site=np.array([0, 3, 6, 7]), cef=np.array([1, 5, 2, 2]), cs_volume=np.array([10, 1, 1, 0]),
)
IMAGE = SimpleNamespace(indptr=np.array([0, 4]), word_bits=WB, words=np.zeros(4, np.uint64), accelerator="A1", grid=8)


def _word_order(ordering):
    """Words in protection order, from the positions of their most significant bit."""
    first = ordering.position(np.arange(4) * WB + WB - 1)
    return np.argsort(first).tolist()


def _ties(seed, n=4):
    return stream_rng(seed, "mitigation", "ties").permutation(n)


def test_cef_orders_by_summed_cef_of_the_structure():
    order = make_ordering("cef", phase1=PHASE1, image=IMAGE, seed=3)
    assert _word_order(order) == [1, 2, 0, 3]  # sums 1, 5, 4, 0
    # a structure protects all its bits: the first 3 bits of the order are word 1's
    assert sorted(order.position(np.arange(3, 6)).tolist()) == [0, 1, 2]


def test_cs_volume_orders_by_critical_volume_ties_by_the_seeded_permutation():
    for seed in (3, 4, 5):
        order = _word_order(make_ordering("cs_volume", phase1=PHASE1, image=IMAGE, seed=seed))
        perm = _ties(seed).tolist()
        tie = sorted([1, 2], key=perm.index)  # sums 10, 1, 1, 0
        assert order == [0, *tie, 3]


def test_access_frequency_orders_by_reads():
    access = np.array([3, 9, 9, 1])
    order = _word_order(make_ordering("access_frequency", phase1=PHASE1, image=IMAGE, seed=3, access=access))
    perm = _ties(3).tolist()
    assert order == [*sorted([1, 2], key=perm.index), 0, 3]


def test_bit_position_protects_every_fields_msb_first():
    fields = [("x", 0, 2), ("y", 2, 3)]
    order = make_ordering("bit_position", phase1=PHASE1, image=IMAGE, seed=3, fields=fields)
    sites = np.arange(4 * WB)
    pos = order.position(sites)
    assert sorted(pos.tolist()) == list(range(12))
    first_eight = set(sites[pos < 8] % WB)
    assert first_eight == {1, 2}  # MSB of x (bit 1) and of y (bit 2) in every word
    assert set(sites[pos >= 8] % WB) == {0}


def test_uniform_is_the_seeded_permutation():
    order = make_ordering("uniform", phase1=PHASE1, image=IMAGE, seed=9)
    perm = stream_rng(9, "mitigation", "uniform").permutation(4).tolist()
    assert _word_order(order) == perm


def test_box_volume_orders_by_voxels_the_box_covers():
    # A2 box word on G = 8 (3 bits a coordinate): x0 y0 z0 x1 y1 z1 from bit 0 (SPEC §4)
    def box(lo, hi):
        return sum(int(v) << (3 * i) for i, v in enumerate((*lo, *hi)))

    words = np.array([box((0, 0, 0), (3, 0, 0)),   # 4 voxels
                      box((2, 2, 2), (2, 2, 2)),   # 1
                      box((0, 0, 0), (1, 1, 1)),   # 8
                      box((5, 0, 0), (4, 0, 0))],  # x1 < x0: no box, 0
                     dtype=np.uint64)
    image = SimpleNamespace(indptr=np.array([0, 4]), word_bits=18, words=words, accelerator="A2", grid=8)
    order = make_ordering("box_volume", phase1=PHASE1, image=image, seed=3)
    first = order.position(np.arange(4) * 18 + 17)
    assert np.argsort(first).tolist() == [2, 0, 1, 3]


def test_ideal_orders_by_the_structures_summed_probability():
    from cefsim.analysis.mitigation import BitProbabilities

    # bits 0 (word 0) 0.1; 4, 5 (word 1) 0.5 + 0.3; 9 (word 3) 0.2; word 2 none
    model = BitProbabilities(0.0, np.array([0, 4, 5, 9]), np.array([0.1, 0.5, 0.3, 0.2]), 4 * WB)
    order = make_ordering("ideal", phase1=PHASE1, image=IMAGE, seed=3, ideal=model)
    assert _word_order(order) == [1, 3, 0, 2]
