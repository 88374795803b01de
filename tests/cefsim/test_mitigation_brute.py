"""SIL plans (SPEC §8) are the cheapest: against brute force over every technique assignment
of small cases (and dynamic programming over the extra area for larger ones)."""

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


def _cheapest_dp(f, units, factor, bound):
    """The same optimum by dynamic programming over the extra area in units of 0.05 (the
    latch steps are 3, 17, 30 units): least FIT left per total cost, for 10–300 structures."""
    top = int(units[-1]) * f.size
    best = np.full(top + 1, np.inf)
    best[0] = 0.0
    for x in f:
        new = np.full(top + 1, np.inf)
        for u, r in zip(units.tolist(), factor.tolist()):
            np.minimum(new[u:], best[: top + 1 - u] + x * r, out=new[u:])
        best = new
    ok = np.flatnonzero(np.minimum.accumulate(best) <= bound * (1 + 1e-9))
    return ok[0] * 0.05 if ok.size else None


def _cases(n_cases=120):
    for seed in range(n_cases):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(2, 6))
        yield seed, rng.choice([1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 5000.0], n) * rng.uniform(0.5, 2.0, n)


def _hard_cases(accelerator):
    """Ties and degenerate inputs: equal FIT, zeros, one structure, a bound met exactly by
    some assignment (rescaled so), and 6–8 structures."""
    _, _, factor = TECHNIQUES[accelerator]
    for seed in range(100):
        rng = np.random.default_rng(10_000 + seed)
        kind = seed % 5
        n = int(rng.integers(6, 9)) if kind == 4 else int(rng.integers(1, 6))
        if kind == 0:  # all equal
            f = np.full(n, float(rng.choice([1.0, 10.0, 100.0, 1000.0, 3000.0]))) * rng.uniform(0.5, 2.0)
        elif kind == 1:  # zeros among repeated values
            f = rng.choice([0.0, 0.0, 5.0, 50.0, 500.0, 5000.0], n)
        elif kind == 2:  # one random assignment leaves exactly a SIL bound
            f = rng.choice([1.0, 10.0, 100.0, 1000.0], n) * rng.uniform(0.5, 2.0, n)
            tech = rng.integers(0, factor.size, n)
            f *= SIL_BOUNDS[int(rng.integers(1, 5))] / max(float(np.sum(f * factor[tech])), 1e-300)
        elif kind == 3:  # few distinct values, heavy tail
            f = rng.choice(rng.lognormal(5.0, 2.0, 2), n)
        else:
            f = rng.lognormal(4.0, 2.0, n)
        yield seed, f
    yield "single", np.array([20_000.0])
    yield "nothing", np.array([0.0, 0.0, 0.0])
    yield "just below", np.array([SIL_BOUNDS[4] * (1 + 5e-10), 0.0])


def _check(accelerator, cases):
    """Every plan is feasible exactly when some assignment is, meets the bound, reports its
    own numbers and costs what brute force's cheapest does."""
    wb, area, factor = TECHNIQUES[accelerator]
    plans = 0
    for seed, f in cases:
        for plan in mitigation_plans(f, accelerator=accelerator, word_bits=wb, storage_share=(1.0, 1.0)):
            bound = SIL_BOUNDS[plan.summary["sil_target"]]
            best = _cheapest(f, area, factor, bound)
            s = plan.summary
            assert s["feasible"] == (best is not None), (seed, s)
            plans += 1
            if best is None:
                assert np.all(plan.technique == area.size - 1)  # the strongest everywhere
                continue
            cost = float(np.sum(area[plan.technique] - 1.0))
            left = float(np.sum(f * factor[plan.technique]))
            assert left <= bound * (1 + 1e-9) and s["fit_after"] == pytest.approx(left)
            assert s["area_overhead_percent"] == pytest.approx(100.0 * cost / f.size)
            assert cost == pytest.approx(best, abs=1e-9), (seed, list(f), s["sil_target"], cost, best)
    return plans


def test_latch_table_is_the_papers():
    assert [(a, round(1 / r, 12)) for _, a, r in LATCHES] == [(1.0, 1.0), (1.15, round(1 / 6.3, 12)),
                                                              (2.0, round(1 / 37.0, 12)), (3.5, 1e-6)]


@pytest.mark.parametrize("accelerator", sorted(TECHNIQUES))
def test_plans_are_the_cheapest_by_brute_force(accelerator):
    # formerly (greedy by gain per area) 72 of the 480 latch plans cost more than this
    assert _check(accelerator, _cases()) == 480


@pytest.mark.parametrize("accelerator", sorted(TECHNIQUES))
def test_plans_are_the_cheapest_on_ties_and_degenerate_inputs(accelerator):
    assert _check(accelerator, _hard_cases(accelerator)) == 4 * 103


def test_latch_plans_of_more_structures_match_dynamic_programming():
    wb, area, factor = TECHNIQUES["A1"]
    units = np.round((area - 1.0) / 0.05).astype(int)
    assert np.allclose(units * 0.05, area - 1.0)
    for seed in range(34):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(10, 41)) if seed < 30 else 300  # the last: wide cores, many ties
        f = rng.lognormal(3.0, 2.0, n) if seed % 2 else rng.choice([7.0, 70.0, 700.0], n)
        f *= 10.0 ** rng.uniform(-0.5, 2.5)
        for plan in mitigation_plans(f, accelerator="A1", word_bits=wb, storage_share=(1.0, 1.0)):
            best = _cheapest_dp(f, units, factor, SIL_BOUNDS[plan.summary["sil_target"]])
            assert plan.summary["feasible"] == (best is not None)
            if best is not None:
                assert float(np.sum(area[plan.technique] - 1.0)) == pytest.approx(best, abs=1e-9), (seed, plan.summary)


@pytest.mark.parametrize("bad", [[1.0, -0.5], [np.nan, 1.0], [np.inf, 1.0]])
def test_bad_fit_is_refused_naming_the_field(bad):
    from cefsim.errors import ParameterError

    with pytest.raises(ParameterError, match="fit_per_structure"):
        mitigation_plans(np.array(bad), accelerator="A1", word_bits=15, storage_share=(1.0, 1.0))


def test_plans_within_rounding_of_the_bound_are_the_cheapest():
    """FIT ~10⁶ × SIL 4's bound (everything large needs TMR) plus structures so small that
    whether they are protected moves the FIT left by less than the prefix sums' rounding
    of the total (~1e-15 · 10⁷ FIT): such plans are decided by summing their FIT left
    directly, and still equal brute force (whose sums are of small terms, so accurate)."""
    wb, area, factor = TECHNIQUES["A1"]
    bound = SIL_BOUNDS[4]
    for seed in range(150):
        rng = np.random.default_rng(seed)
        tiny = rng.choice([1e-8, 3e-8, 1e-7, 3e-7], int(rng.integers(1, 3))) * rng.uniform(0.5, 2.0)
        spare = float(np.sum(tiny * factor[rng.integers(0, factor.size, tiny.size)])) * rng.uniform(0.5, 1.5)
        big = rng.uniform(0.5, 1.5, int(rng.integers(1, 5)))
        big *= (bound * (1 + 1e-9) - spare) / factor[-1] / big.sum()
        f = rng.permutation(np.r_[big, tiny])
        (plan,) = mitigation_plans(f, accelerator="A1", word_bits=wb, storage_share=(1.0, 1.0), sil_targets=(4,))
        best = _cheapest(f, area, factor, bound)
        assert plan.summary["feasible"] == (best is not None), seed
        if best is not None:
            assert float(np.sum(area[plan.technique] - 1.0)) == pytest.approx(best, abs=1e-9), (seed, list(f))
