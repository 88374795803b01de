"""SIL plans (SPEC §8) against brute force over every technique assignment of small cases."""

import itertools

import numpy as np
import pytest

from cefsim.analysis.fit import SIL_BOUNDS
from cefsim.analysis.mitigation import LATCHES, mitigation_plans

# Written out here from the paper's tables (not read from the code under test): latch area
# factors and FIT reductions, and SEC-DED's 8 check bits on A4's 64-bit word.
TECHNIQUES = {
    "A1": (15, np.array([1.0, 1.15, 2.0, 3.5]), np.array([1.0, 1 / 6.3, 1 / 37.0, 1e-6])),
    "A4": (64, np.array([1.0, 1.0 + 8 / 64]), np.array([1.0, 0.0])),
}


def _cheapest(f, area, factor, bound):
    """Least extra area over every assignment within the FIT bound (None: infeasible)."""
    combos = np.array(list(itertools.product(range(area.size), repeat=f.size)))
    left = (f[None, :] * factor[combos]).sum(axis=1)
    ok = left <= bound * (1 + 1e-9)
    return float((area[combos] - 1.0).sum(axis=1)[ok].min()) if ok.any() else None


def _cases(n_cases=120):
    for seed in range(n_cases):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(2, 6))
        yield seed, rng.choice([1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 5000.0], n) * rng.uniform(0.5, 2.0, n)


def test_latch_table_is_the_papers():
    assert [(a, round(1 / r, 12)) for _, a, r in LATCHES] == [(1.0, 1.0), (1.15, round(1 / 6.3, 12)),
                                                              (2.0, round(1 / 37.0, 12)), (3.5, 1e-6)]


@pytest.mark.parametrize("accelerator", sorted(TECHNIQUES))
def test_plans_are_cheapest_within_one_upgrade_of_brute_force(accelerator):
    wb, area, factor = TECHNIQUES[accelerator]
    step = float(np.max(np.diff(area)))
    worse = exact = 0
    for seed, f in _cases():
        for plan in mitigation_plans(f, accelerator=accelerator, word_bits=wb, storage_share=(1.0, 1.0)):
            bound = SIL_BOUNDS[plan.summary["sil_target"]]
            best = _cheapest(f, area, factor, bound)
            s = plan.summary
            assert s["feasible"] == (best is not None), (seed, s)
            if best is None:
                continue
            cost = float(np.sum(area[plan.technique] - 1.0))
            left = float(np.sum(f * factor[plan.technique]))
            assert left <= bound * (1 + 1e-9) and s["fit_after"] == pytest.approx(left)
            assert s["area_overhead_percent"] == pytest.approx(100.0 * cost / f.size)
            assert cost >= best - 1e-9, (seed, cost, best)  # brute force is the floor
            # greedy by gain per area: the LP optimum up to the last upgrade (docstring)
            assert cost <= best + step + 1e-9, (seed, cost, best)
            exact += cost <= best + 1e-9
            worse += cost > best + 1e-9
    if accelerator == "A4":
        assert worse == 0  # one technique, equal costs: the largest FIT first is optimal
    else:
        # not always the optimum: 408 of 480 plans here are, the rest cost at most 0.57 of
        # one step more (measured; DECISIONS issue 11 "SIL plans against brute force")
        assert exact >= 4 * worse
