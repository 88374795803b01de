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
    from cefsim.analysis.mitigation import CurveOrdering, Ordering, curve_budgets, curve_ordering, structure_order

    rng = np.random.default_rng(5)
    for n_words, word_bits in ((1, 3), (7, 24), (1000, 30), (4097, 64)):
        full = Ordering("uniform", structure_order(rng.random(n_words), 3, "uniform"), word_bits)
        binned = curve_ordering(full)
        assert isinstance(binned, CurveOrdering) and binned.word_bin.dtype == np.uint8
        budgets = curve_budgets(full)
        assert np.array_equal(curve_budgets(binned), budgets)
        sites = np.arange(n_words * word_bits)
        assert np.array_equal(binned.bins(sites, budgets), full.bins(sites, budgets))
        assert binned.word_bin.nbytes * 4 == full.word_rank.astype(np.int32).nbytes
