"""The former SIL plans' greedy walk (a per-step sort merged by a kernel, bounded memory;
now the baseline ``greedy_techniques`` of bench/plans.py) equals the plain global sort it
replaced, technique for technique, on ties and zeros too; the exact plans never cost more
than it and are feasible exactly when it is."""

from __future__ import annotations

import numpy as np
import pytest

from cefsim.analysis.fit import SIL_BOUNDS
from cefsim.analysis.mitigation import greedy_techniques, mitigation_plans, technique_table


def _reference(f, accelerator, word_bits):
    """The former implementation: one stable argsort over all (step, structure) upgrades."""
    names, area, factor = technique_table(accelerator, word_bits)
    n, total = f.size, float(f.sum())
    gain_step, cost_step = factor[:-1] - factor[1:], area[1:] - area[:-1]
    eff = (f[None, :] * (gain_step / cost_step)[:, None]).ravel()
    order = np.argsort(-eff, kind="stable")
    cum = np.cumsum((f[None, :] * gain_step[:, None]).ravel()[order])
    out = []
    for level, bound in SIL_BOUNDS.items():
        tech = np.zeros(n, dtype=np.int8)
        if total > bound:
            take = min(int(np.searchsorted(cum, (total - bound) * (1 - 1e-12))) + 1, cum.size)
            step, word = np.divmod(order[:take], n)
            np.maximum.at(tech, word, (step + 1).astype(np.int8))
        out.append(tech)
    return out


@pytest.mark.parametrize("accelerator,word_bits", [("A1", 15), ("A2", 30), ("A4", 64)])
@pytest.mark.parametrize("seed", range(4))
def test_merge_equals_global_sort(accelerator, word_bits, seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    # repeated values (ties), zeros, and totals around every SIL bound
    f = rng.choice(rng.exponential(20.0, size=max(1, n // 7)), size=n) * rng.choice([0, 1, 1, 1], size=n)
    f *= 10.0 ** rng.uniform(-1, 3) / max(f.sum(), 1e-300) * 1e3
    greedy = greedy_techniques(f, accelerator=accelerator, word_bits=word_bits)
    for level, old, tech in zip(SIL_BOUNDS, greedy, _reference(f, accelerator, word_bits)):
        assert np.array_equal(old, tech), level
    _, area, factor = technique_table(accelerator, word_bits)
    plans = mitigation_plans(f, accelerator=accelerator, word_bits=word_bits, storage_share=(0.3, 0.4))
    for plan, old in zip(plans, greedy):
        bound = plan.summary["fit_bound"]
        assert plan.summary["feasible"] == (float(np.sum(f * factor[old])) <= bound * (1 + 1e-9))
        assert float(np.sum(area[plan.technique] - 1.0)) <= float(np.sum(area[old] - 1.0)) + 1e-9


def test_curve_ordering_bins_every_bit_as_the_full_ordering():
    """A structure ordering reduced to uint8 curve bins puts every bit in the bin its
    position falls in (budgets are whole structures), at a quarter of the memory."""
    from cefsim.analysis.mitigation import CurveOrdering, Ordering, curve_budgets, structure_order

    rng = np.random.default_rng(5)
    for n_words, word_bits in ((1, 3), (7, 24), (1000, 30), (4097, 64)):
        full = Ordering("uniform", structure_order(rng.random(n_words), 3, "uniform"), word_bits)
        binned = CurveOrdering(full)
        assert isinstance(binned, CurveOrdering) and binned.word_bin.dtype == np.uint8
        budgets = curve_budgets(full)
        assert np.array_equal(curve_budgets(binned), budgets)
        sites = np.arange(n_words * word_bits)
        assert np.array_equal(binned.bins(sites, budgets), full.bins(sites, budgets))
        assert binned.word_bin.nbytes * 4 == full.word_rank.astype(np.int32).nbytes


def _reference_rank(scores, seed, heuristic):
    """The protection order as first written: permutation(n), a stable argsort, rank[perm] = arange."""
    from cefsim.analysis.sampling import stream_rng

    n = scores.size
    perm = stream_rng(seed, "mitigation", "uniform" if heuristic == "uniform" else "ties").permutation(n)
    if heuristic != "uniform":
        perm = perm[np.argsort(-scores[perm], kind="stable")]
    rank = np.empty(n, dtype=np.int64)
    rank[perm] = np.arange(n)
    return rank


@pytest.mark.parametrize("block", [7, 1 << 20])
def test_structure_order_in_blocks_equals_the_plain_sort(monkeypatch, block):
    """Blocked rank assignment, the in-place int32 shuffle, skipping the sort of equal
    scores and sorting only the structures above the lowest score when most share it
    (cs_volume, fit) give the ranks of the plain sort, ties and constant scores included."""
    from cefsim.analysis import mitigation

    monkeypatch.setattr(mitigation, "RANK_BLOCK", block)
    rng = np.random.default_rng(11)
    for n in (0, 1, 5, 64, 1001):
        sparse = np.where(rng.random(n) < 0.8, 0.0, rng.integers(1, 5, n) / 4)  # most at the lowest score, ties above
        cases = {"uniform": np.zeros(n), "cef": rng.integers(0, 4, n).astype(np.int32),
                 "ideal": rng.random(n), "access_frequency": np.broadcast_to(np.float64(300.0), (n,)),
                 "cs_volume": (sparse * 4).astype(np.int64) + 7, "fit": sparse}  # lowest 7 / 0: the sparse path
        for heuristic, scores in cases.items():
            got = mitigation.structure_order(scores, 9, heuristic)
            assert got.dtype == np.int32
            assert np.array_equal(got, _reference_rank(np.asarray(scores, dtype=np.float64), 9, heuristic)), (n, heuristic)
            full = mitigation.Ordering(heuristic, got, 16)
            binned = mitigation.CurveOrdering.from_scores(heuristic, scores, 9, 16)  # no rank array on the way
            assert np.array_equal(binned.word_bin, mitigation.CurveOrdering(full).word_bin), (n, heuristic)
            assert np.array_equal(binned.budgets, mitigation.curve_budgets(full))
        full = mitigation.Ordering("cef", mitigation.structure_order(cases["cef"], 9, "cef"), 16)
        bins = np.searchsorted(mitigation.curve_budgets(full) // 16, full.word_rank, side="right")
        assert np.array_equal(mitigation.CurveOrdering(full).word_bin, bins)


def test_blocked_sum_is_numpys_sum_bit_for_bit():
    """The plans' FIT left and area, summed block by block without the (n,) temporary,
    equal np.sum of the whole expression to the last bit (numpy's pairwise tree)."""
    from cefsim.analysis.mitigation import blocked_sum

    rng = np.random.default_rng(2)
    factor = np.array([1.0, 0.31, 0.017, 0.0])
    for n in (0, 1, 9, 1000, 4099, 65537, 1_000_003):
        f = rng.random(n) * 10.0 ** rng.uniform(-12, 3, n)
        tech = rng.integers(0, 4, n).astype(np.int8)
        whole = float(np.sum(f * factor[tech]))
        for leaf in (8, 128, 129, 4096, 1 << 20):  # 8: numpy's base case of 128 is the smallest leaf
            assert blocked_sum(lambda lo, hi: np.sum(f[lo:hi] * factor[tech[lo:hi]]), n, leaf) == whole, (n, leaf)


class _DenseSortedFit:
    """The plans' sort as first written: every structure's FIT sorted, prefix sums of all."""

    def __init__(self, f):
        from cefsim.analysis.kernels import compensated_prefix_sums

        self.n, self.a = f.size, np.sort(f)
        self.P = np.empty(self.n + 1)
        compensated_prefix_sums(self.a[::-1], self.P)

    def threshold(self, k):
        v = float(self.a[self.n - k])
        return v, k - (self.n - int(np.searchsorted(self.a, v, "right")))

    def segment(self, k0, k1):
        return float(np.sum(self.a[self.n - k1:self.n - k0])) if k1 > k0 else 0.0


def test_sparse_sorted_fit_is_the_dense_sort_bit_for_bit():
    """The plans' sort keeps the positive FIT only; its prefix sums, thresholds, counts and
    pairwise slice sums (over the implied zeros: numpy's tree with virtual zero leaves) are
    the dense sort's, bit for bit, at sizes where the pairwise tree has many leaves."""
    from cefsim.analysis.knapsack import SortedFit

    rng = np.random.default_rng(4)
    factor = np.array([1.0, 0.3, 0.01])
    for n, share in ((1, 0.0), (1000, 0.5), (2_500_003, 0.9), (2_500_003, 0.0), (3000, 1.0)):
        f = rng.random(n) * 10.0 ** rng.uniform(-9, 2, n)
        f[rng.random(n) < share] = 0.0
        f[rng.random(n) < 0.05] = 0.25  # ties
        sparse, dense = SortedFit(f), _DenseSortedFit(f)
        assert sparse.a.size == np.count_nonzero(f) and sparse.total == float(dense.P[n])
        ks = np.unique(np.concatenate([[0, n], rng.integers(0, n + 1, 200), sparse.z + np.arange(-3, 4)]).clip(0, n))
        assert np.array_equal(sparse.prefix(ks), dense.P[ks])
        for k in ks.tolist():
            if 0 < k < n:
                assert sparse.threshold(k) == dense.threshold(k), (n, k)
            x = float(f[k % n])
            assert sparse.count_at_least(x) == int(np.count_nonzero(f >= x))
        zeros = n - sparse.z
        cuts = np.concatenate([rng.integers(0, n + 1, (30, 2)), [[zeros - 5, zeros + 7], [0, n], [zeros, n]]])
        for k0, k1 in np.sort(cuts.clip(0, n), axis=1).tolist():
            assert sparse.segment(k0, k1) == dense.segment(k0, k1), (n, k0, k1)
            k = np.array([k1, k0])
            left = sum(float(factor[t]) * float(np.sum(dense.a[lo:hi])) for t, (lo, hi) in
                       enumerate([(0, n - k1), (n - k1, n - k0), (n - k0, n)]) if hi > lo)
            assert sparse.left_exact(k, factor) == left, (n, k0, k1)
